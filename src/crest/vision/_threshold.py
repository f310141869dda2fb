"""Colour threshold of the painted rod, computed lazily tile by tile.

Only the tiles the tracker visits are converted to HSV, so a 1920x1080 frame
costs a few hundred microseconds instead of a full-frame conversion.
"""

from __future__ import annotations

import cv2
import numpy as np

TILE = 64  # px
_APRON = 4  # px: a 3x3 opening then closing reads 2 + 2 px around each pixel


def hsv_mask(bgr: np.ndarray, low, high) -> np.ndarray:
    """``uint8`` mask (0/255) of the pixels of ``bgr`` (H, W, 3) inside the OpenCV HSV box [low, high]."""
    hsv = cv2.cvtColor(np.ascontiguousarray(bgr), cv2.COLOR_BGR2HSV)
    return cv2.inRange(hsv, np.array(low, np.uint8), np.array(high, np.uint8))


def relative_grey(bgr: np.ndarray, window: int, polarity: str = "dark") -> np.ndarray:
    """Grey level over the local background: the image closed (a dark rod) or opened (a light one)
    with a ``window``-px disc, which removes structures narrower than it -- the rod -- and keeps
    wider ones (a clamp, a pegboard hole); uneven lighting divides out."""
    g = (bgr.mean(axis=2) if bgr.ndim == 3 else bgr).astype(np.float32)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (window, window))
    bg = cv2.morphologyEx(g, cv2.MORPH_CLOSE if polarity == "dark" else cv2.MORPH_OPEN, k)
    return g / np.maximum(bg, 1.0)


def grey_mask(rel: np.ndarray, level: float, polarity: str = "dark") -> np.ndarray:
    """``uint8`` mask (0/255) of the pixels of a relative grey image below (``"dark"``) or above ``level``."""
    m = rel <= level if polarity == "dark" else rel >= level
    return m.astype(np.uint8) * 255


def clean_mask(mask: np.ndarray) -> np.ndarray:
    """Remove isolated speckle (3x3 opening) and fill pinholes (3x3 closing)."""
    k = np.ones((3, 3), np.uint8)
    return cv2.morphologyEx(cv2.morphologyEx(mask, cv2.MORPH_OPEN, k), cv2.MORPH_CLOSE, k)


class LazyMask:
    """The cleaned HSV mask of ``bgr``, evaluated on demand in ``TILE`` x ``TILE`` tiles.

    Each tile is thresholded with a 4-px apron so the morphology is the same as
    on the full frame.  ``crop(x0, y0, x1, y1)`` returns the mask of the pixel
    box ``[x0, x1) x [y0, y1)`` (clipped to the image) and its top-left corner.
    """

    def __init__(self, bgr: np.ndarray, low, high, grey: tuple | None = None):
        self.bgr = bgr
        self.low, self.high = low, high
        self.grey = grey  # (level, polarity, window, close): a threshold of the relative grey instead of the HSV box
        # grey: a dilation that fills the specular stripe and the lit half of a shaded rod
        self.close = grey[3] if grey is not None else 0
        # (a closing by a window-px square reads a window around each pixel)
        self.apron = _APRON + self.close + (grey[2] if grey is not None else 0)
        h, w = bgr.shape[:2]
        self.shape = (h, w)
        self.mask = np.zeros((h, w), np.uint8)
        self.done = np.zeros(((h + TILE - 1) // TILE, (w + TILE - 1) // TILE), bool)

    def _tile(self, ty: int, tx: int) -> None:
        h, w = self.shape
        y0, x0 = ty * TILE, tx * TILE
        y1, x1 = min(y0 + TILE, h), min(x0 + TILE, w)
        a0, b0 = max(y0 - self.apron, 0), max(x0 - self.apron, 0)
        a1, b1 = min(y1 + self.apron, h), min(x1 + self.apron, w)
        tile = self.bgr[a0:a1, b0:b1]
        if self.grey is not None:
            level, polarity, window, _ = self.grey
            m = clean_mask(grey_mask(relative_grey(tile, window, polarity), level, polarity))
        else:
            m = clean_mask(hsv_mask(tile, self.low, self.high))
        if self.close:
            m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.close, self.close)))
        self.mask[y0:y1, x0:x1] = m[y0 - a0 : y1 - a0, x0 - b0 : x1 - b0]
        self.done[ty, tx] = True

    def crop(self, x0: int, y0: int, x1: int, y1: int):
        h, w = self.shape
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            return np.zeros((0, 0), np.uint8), (x0, y0)
        for ty in range(y0 // TILE, (y1 - 1) // TILE + 1):
            for tx in range(x0 // TILE, (x1 - 1) // TILE + 1):
                if not self.done[ty, tx]:
                    self._tile(ty, tx)
        return self.mask[y0:y1, x0:x1], (x0, y0)
