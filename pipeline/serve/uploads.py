"""Checks of uploaded images, before anything is decoded or stored.

- :func:`read_body`: the request body read in chunks, refused (413) as soon as it exceeds
  the limit, and before reading anything when ``Content-Length`` already says so;
- :func:`sniff`: the image type from the first bytes (PNG, JPEG, WebP), never from the name
  or the ``Content-Type`` the client sent;
- :func:`image_size`: width and height read from the header (PNG ``IHDR``, JPEG ``SOFn``,
  WebP ``VP8 ``/``VP8L``/``VP8X``), so a decompression bomb (a small file that inflates to
  billions of pixels) is refused before it is decoded;
- :func:`decode_photo` / :func:`decode_mask`: decoded with OpenCV once the header passed
  the pixel limit, then checked by the same functions as ``hdhair run`` (size, mask shape).
"""
from __future__ import annotations

import re
import struct
from typing import Tuple

import numpy as np

#: largest image accepted, in pixels (width x height): 40 megapixels
MAX_PIXELS = 40_000_000
#: types accepted: sniffed name -> file extension
TYPES = {"png": ".png", "jpeg": ".jpg", "webp": ".webp"}


class UploadError(ValueError):
    """An upload refused; ``status`` is the HTTP status to answer (400, 413, 415)."""

    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


async def read_body(request, limit: int) -> bytes:
    """The body of ``request`` (a Starlette request), at most ``limit`` bytes: 413 at once
    when ``Content-Length`` says more, and as soon as the stream passes it otherwise."""
    mb = limit / 1e6
    cl = request.headers.get("content-length")
    if cl is not None:
        if not cl.isdigit():
            raise UploadError("bad Content-Length header")
        if int(cl) > limit:
            raise UploadError(f"upload of {int(cl) / 1e6:.1f} MB is over the limit of {mb:g} MB", 413)
    buf = bytearray()
    async for chunk in request.stream():
        buf += chunk
        if len(buf) > limit:
            raise UploadError(f"upload is over the limit of {mb:g} MB", 413)
    return bytes(buf)


def check_file_name(name) -> None:
    """A client's file name is never used for storage; one that holds a path (or control
    characters) is refused as a sign of a hostile or broken client."""
    if name is None:
        return
    if "/" in name or "\\" in name or name in (".", "..") or re.search(r"[\x00-\x1f]", name):
        raise UploadError(f"the file name {name!r} holds a path: send the file under a plain name")


def sniff(data: bytes) -> str:
    """The image type of ``data`` ("png", "jpeg", "webp") from its signature; UploadError
    (415) when it is none of them."""
    if not data:
        raise UploadError("the file is empty (0 bytes)")
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if data.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if len(data) >= 12 and data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    raise UploadError("not an image: PNG, JPEG or WebP expected (the type is read from the file's bytes)", 415)


def _png_size(d: bytes) -> Tuple[int, int]:
    if len(d) < 24 or d[12:16] != b"IHDR":
        raise UploadError("not a readable PNG: no IHDR header")
    return struct.unpack(">II", d[16:24])


def _jpeg_size(d: bytes) -> Tuple[int, int]:
    i = 2
    while i + 4 <= len(d):
        if d[i] != 0xFF:
            raise UploadError("not a readable JPEG: bad marker")
        marker = d[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length
            i += 2
            continue
        seg = struct.unpack(">H", d[i + 2:i + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # start of frame
            if i + 9 > len(d):
                break
            h, w = struct.unpack(">HH", d[i + 5:i + 9])
            return w, h
        if marker == 0xD9 or seg < 2:
            break
        i += 2 + seg
    raise UploadError("not a readable JPEG: no frame header")


def _webp_size(d: bytes) -> Tuple[int, int]:
    kind = d[12:16]
    if kind == b"VP8 " and len(d) >= 30 and d[23:26] == b"\x9d\x01\x2a":
        w, h = struct.unpack("<HH", d[26:30])
        return w & 0x3FFF, h & 0x3FFF
    if kind == b"VP8L" and len(d) >= 25 and d[20] == 0x2F:
        b = int.from_bytes(d[21:25], "little")
        return (b & 0x3FFF) + 1, ((b >> 14) & 0x3FFF) + 1
    if kind == b"VP8X" and len(d) >= 30:
        return int.from_bytes(d[24:27], "little") + 1, int.from_bytes(d[27:30], "little") + 1
    raise UploadError("not a readable WebP: unknown header")


def image_size(data: bytes, kind: str) -> Tuple[int, int]:
    """``(width, height)`` from the header of ``data`` of type ``kind``."""
    return {"png": _png_size, "jpeg": _jpeg_size, "webp": _webp_size}[kind](data)


def check_header(data: bytes, what: str, max_pixels: int = MAX_PIXELS) -> Tuple[str, int, int]:
    """``(kind, width, height)`` of an uploaded image after the type and pixel-limit checks."""
    try:
        kind = sniff(data)
    except UploadError as exc:
        raise UploadError(f"{what}: {exc}", exc.status) from None
    try:
        w, h = image_size(data, kind)
    except UploadError as exc:
        raise UploadError(f"{what}: {exc}") from None
    if w < 1 or h < 1:
        raise UploadError(f"{what}: the image header says {w}x{h} px")
    if w * h > max_pixels:
        raise UploadError(f"{what}: {w}x{h} px is over the limit of {max_pixels / 1e6:g} megapixels", 413)
    return kind, w, h


def _decode(data: bytes, flags, what: str, size: Tuple[int, int]) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise UploadError(f"{what}: the file is not a readable image (truncated or corrupt)")
    if (img.shape[1], img.shape[0]) != size:
        raise UploadError(f"{what}: decoded {img.shape[1]}x{img.shape[0]} px, the header said {size[0]}x{size[1]}")
    return img


def decode_photo(data: bytes, max_pixels: int = MAX_PIXELS) -> Tuple[str, np.ndarray]:
    """``(kind, (H, W, 3) uint8 RGB)`` of an uploaded photo; UploadError names the problem."""
    import cv2

    from pipeline.photo.preprocess import PreprocessError, load_photo

    kind, w, h = check_header(data, "photo", max_pixels)
    img = _decode(data, cv2.IMREAD_COLOR, "photo", (w, h))
    try:
        return kind, load_photo(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    except PreprocessError as exc:
        raise UploadError(f"photo: {exc}") from None


def decode_mask(data: bytes, photo_hw: Tuple[int, int], max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """(H, W) bool hair mask of an upload (white = hair, > 127), of the photo's size."""
    import cv2

    from pipeline.photo.preprocess import MaskError, load_mask

    _, w, h = check_header(data, "mask", max_pixels)
    if (h, w) != tuple(photo_hw):
        raise UploadError(f"mask: {w}x{h} px does not match the photo's {photo_hw[1]}x{photo_hw[0]} px")
    m = _decode(data, cv2.IMREAD_GRAYSCALE, "mask", (w, h)) > 127
    try:
        m = load_mask(m, photo_hw)
    except MaskError as exc:
        raise UploadError(f"mask: {exc}") from None
    if m.all():
        raise UploadError("mask: every pixel is white (hair): a hair mask is white on the hair and black elsewhere")
    return m
