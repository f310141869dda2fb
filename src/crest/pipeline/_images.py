"""A rod-image dataset's images: finding them (``DATASET/images/<case>.<ext>``) and reading them.

Shared by ``crest segment``, the camera calibration and the report, so none of them
imports another for it.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from ..schemas import CrestInputError, check_case_id
from ..vision import SegmentError
from ..vision._image_header import check_image_size

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@contextmanager
def _quiet_stderr():
    """Silence C libraries (libpng, libjpeg) that print to fd 2 while decoding a bad file."""
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def read_image(path: Path) -> np.ndarray:
    """8-bit BGR image (H, W, 3); grey images are expanded.  Raises ``SegmentError`` with the reason."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise SegmentError(f"cannot read the file: {e.strerror or e}") from None
    if not data:
        raise SegmentError("the image file is empty")
    too_big = check_image_size(data)
    if too_big:
        raise SegmentError(too_big)
    ext = path.suffix.lower()
    if ext == ".png" and data.startswith(b"\x89PNG") and b"IEND" not in data[-32:]:
        raise SegmentError("truncated PNG (no IEND chunk at the end)")
    if ext in (".jpg", ".jpeg") and data.startswith(b"\xff\xd8") and b"\xff\xd9" not in data[-16:]:
        raise SegmentError("truncated JPEG (no end-of-image marker)")
    with _quiet_stderr():
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise SegmentError(f"cannot decode the file as an image (corrupt, truncated, or not a {ext[1:].upper()} image)")
    return img


def find_images(images_dir: Path):
    """``[(case, path)]`` sorted by case, and ``[(case, reason)]`` for unusable file names."""
    if not images_dir.is_dir():
        raise CrestInputError(images_dir, "folder not found (kind rod-image needs DATASET/images/ with one image per case)")
    found, bad = {}, []
    for p in sorted(images_dir.iterdir()):
        if p.suffix.lower() not in IMAGE_EXTENSIONS or p.name.startswith("."):
            continue
        if p.is_symlink() and not p.exists():
            bad.append((p.stem, f"{p.as_posix()}: case {p.stem!r}: broken symbolic link (to {os.readlink(p)})"))
            continue
        if not p.is_file():
            if p.exists() and not p.is_dir():  # a device, a FIFO: never read (a link to /dev/zero), never dropped
                bad.append((p.stem, f"{p.as_posix()}: case {p.stem!r}: not a regular file (a device or a pipe); crest reads image files only"))
            continue
        case = p.stem
        try:
            check_case_id(case, p)
        except CrestInputError as e:
            bad.append((case, str(e)))
            continue
        found.setdefault(case, []).append(p)
    cases = []
    for case, paths in sorted(found.items()):
        if len(paths) > 1:
            bad.append((case, f"{images_dir.as_posix()}: case {case!r}: more than one image: {', '.join(q.name for q in paths)}"))
        else:
            cases.append((case, paths[0]))
    if not cases and not bad:
        raise CrestInputError(images_dir, f"no images ({' '.join(IMAGE_EXTENSIONS)})")
    return cases, bad
