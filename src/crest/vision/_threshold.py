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

    def __init__(self, bgr: np.ndarray, low, high):
        self.bgr = bgr
        self.low, self.high = low, high
        h, w = bgr.shape[:2]
        self.shape = (h, w)
        self.mask = np.zeros((h, w), np.uint8)
        self.done = np.zeros(((h + TILE - 1) // TILE, (w + TILE - 1) // TILE), bool)

    def _tile(self, ty: int, tx: int) -> None:
        h, w = self.shape
        y0, x0 = ty * TILE, tx * TILE
        y1, x1 = min(y0 + TILE, h), min(x0 + TILE, w)
        a0, b0 = max(y0 - _APRON, 0), max(x0 - _APRON, 0)
        a1, b1 = min(y1 + _APRON, h), min(x1 + _APRON, w)
        m = clean_mask(hsv_mask(self.bgr[a0:a1, b0:b1], self.low, self.high))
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
