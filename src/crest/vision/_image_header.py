"""Image dimensions from the file header, before anything is decoded (a decompression bomb --
a 875 kB PNG of 30000 x 30000 px -- is refused without allocating its 2.7 GB of pixels).

:func:`image_size` reads PNG, JPEG, BMP and TIFF headers with the standard library only;
:data:`IMAGE_MAX_PIXELS` is crest's limit (docs/engine.md, "Limits").
"""

from __future__ import annotations

import struct

#: at most this many pixels (width x height) per image: 100 Mpx (a 10000 x 10000 px photo, 300 MB decoded)
IMAGE_MAX_PIXELS = 100_000_000
#: JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic ...) that carry the size
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def image_size(data: bytes):
    """``(width, height)`` in pixels from the header of a PNG, JPEG, BMP or TIFF file, else None."""
    try:
        if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
            return struct.unpack(">II", data[16:24])
        if data[:2] == b"\xff\xd8":
            return _jpeg_size(data)
        if data[:2] == b"BM" and len(data) >= 26:
            w, h = struct.unpack("<ii", data[18:26])
            return abs(w), abs(h)
        if data[:4] in (b"II*\x00", b"MM\x00*"):
            return _tiff_size(data)
    except struct.error:  # a header cut short: the decoder reports the file
        return None
    return None


def _jpeg_size(data: bytes):
    i = 2
    n = len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _SOF:
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return w, h
        if marker == 0xDA:  # start of scan before any frame header
            return None
        i += 2 + length
    return None


def _tiff_size(data: bytes):
    e = "<" if data[:2] == b"II" else ">"
    (ifd,) = struct.unpack(e + "I", data[4:8])
    (count,) = struct.unpack(e + "H", data[ifd : ifd + 2])
    size = {}
    for k in range(min(count, 4096)):
        off = ifd + 2 + 12 * k
        tag, typ = struct.unpack(e + "HH", data[off : off + 4])
        if tag in (256, 257):
            value = struct.unpack(e + "H", data[off + 8 : off + 10])[0] if typ == 3 else struct.unpack(e + "I", data[off + 8 : off + 12])[0]
            size[tag] = value
    return (size[256], size[257]) if len(size) == 2 else None


def check_image_size(data: bytes, limit: int = IMAGE_MAX_PIXELS):
    """None if the header's size is within ``limit`` (or unknown), else the reason, naming the bound."""
    size = image_size(data)
    if size is None:
        return None
    w, h = size
    if w * h > limit:
        return f"{w} x {h} px = {w * h / 1e6:.0f} Mpx: more than crest's limit of {limit / 1e6:g} Mpx per image (field image size; refused before decoding)"
    return None
