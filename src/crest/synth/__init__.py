"""Synthetic lab data: photo-like renders of rods for virtual benches."""

from ._render import RenderOptions, encode_image, render_rod_image

__all__ = ["RenderOptions", "encode_image", "render_rod_image"]
