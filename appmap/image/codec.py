"""Pixels in and out of ROS image messages (raw ``sensor_msgs/Image`` fields and compressed
bytes) and image files. Decoded images are (H, W) grey or (H, W, 3) RGB, uint8 or uint16.

Compressed images are sized from their header before they are decoded (:func:`image_size`):
a PNG of zeros compresses a thousandfold, and a JPEG of 300 bytes can claim 20000 x 20000
pixels, which OpenCV would allocate (its own limit is 2^30 pixels). The header readers are
written here, a few lines per format, because what must be read is exactly what OpenCV's
decoders allocate by (the IHDR chunk for libpng, the first frame header for libjpeg, the
first IFD for libtiff), with none of the policies of other image libraries (EXIF rotation,
their own bomb limits).
"""

from __future__ import annotations

import mmap
import re
import struct
from pathlib import Path

import cv2
import numpy as np

from appmap.image.camera import MAX_FRAME_PIXELS
from appmap.errors import AppmapError

__all__ = ["FrameDecodeError", "decode_raw", "decode_compressed", "encode_raw",
           "encode_compressed", "image_size", "image_file_size", "RAW_ENCODINGS"]


class FrameDecodeError(AppmapError):
    """One frame that cannot be turned into pixels (the frame is skipped, not the log)."""


# encoding -> (dtype, channels, channel order as given)
RAW_ENCODINGS: dict[str, tuple[type, int, str]] = {
    "mono8": (np.uint8, 1, "L"), "8uc1": (np.uint8, 1, "L"),
    "mono16": (np.uint16, 1, "L"), "16uc1": (np.uint16, 1, "L"),
    "rgb8": (np.uint8, 3, "RGB"), "bgr8": (np.uint8, 3, "BGR"), "8uc3": (np.uint8, 3, "BGR"),
    "rgba8": (np.uint8, 4, "RGBA"), "bgra8": (np.uint8, 4, "BGRA"),
}


def decode_raw(encoding: str, height: int, width: int, step: int, is_bigendian: int,
               data: np.ndarray | bytes) -> np.ndarray:
    """Pixels of a raw ``sensor_msgs/msg/Image``."""
    key = encoding.strip().lower()
    if key not in RAW_ENCODINGS:
        raise FrameDecodeError(f"unsupported image encoding {encoding!r}")
    dtype, channels, order = RAW_ENCODINGS[key]
    itemsize = np.dtype(dtype).itemsize
    row_bytes = width * channels * itemsize
    if height <= 0 or width <= 0 or step < row_bytes:
        raise FrameDecodeError(f"bad image geometry {width}x{height}, step {step}")
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size < step * height:
        raise FrameDecodeError(f"image data has {buf.size} bytes, {step * height} expected")
    rows = buf[: step * height].reshape(height, step)[:, :row_bytes]
    dt = np.dtype(dtype).newbyteorder(">" if is_bigendian else "<")
    img = np.ascontiguousarray(rows).view(dt).reshape(height, width, channels)
    img = img.astype(dtype, copy=False)
    if channels == 1:
        return img[:, :, 0]
    if order.startswith("BGR"):
        img = img[:, :, 2::-1]
    return np.ascontiguousarray(img[:, :, :3])


def decode_compressed(fmt: str, data: np.ndarray | bytes) -> np.ndarray:
    """Pixels of a ``sensor_msgs/msg/CompressedImage`` (jpeg or png; PNM, BMP and TIFF too).

    The size is read from the header first: an image over ``MAX_FRAME_PIXELS`` is refused
    (:class:`FrameDecodeError`) without being decoded.
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size == 0:
        raise FrameDecodeError("compressed image is empty")
    check_pixels(*image_size(buf))
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FrameDecodeError(f"cannot decode compressed image (format {fmt!r})")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        img = np.ascontiguousarray(img[:, :, ::-1])
    return img


def encode_raw(image: np.ndarray) -> tuple[str, int, bytes]:
    """(encoding, step, bytes) for an (H, W) or (H, W, 3) RGB uint8/uint16 image."""
    if image.ndim == 2 and image.dtype == np.uint8:
        encoding = "mono8"
    elif image.ndim == 2 and image.dtype == np.uint16:
        encoding = "mono16"
    elif image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        encoding = "rgb8"
    else:
        raise FrameDecodeError(f"cannot store an image of shape {image.shape}, {image.dtype}")
    data = np.ascontiguousarray(image).astype(image.dtype.newbyteorder("<"), copy=False)
    step = image.shape[1] * (1 if image.ndim == 2 else 3) * image.dtype.itemsize
    return encoding, step, data.tobytes()


def encode_compressed(image: np.ndarray, fmt: str = "png", quality: int = 90) -> bytes:
    """JPEG or PNG bytes of an (H, W) or (H, W, 3) RGB image."""
    bgr = image[:, :, ::-1] if image.ndim == 3 else image
    ext = {"png": ".png", "jpeg": ".jpg", "jpg": ".jpg"}.get(fmt.lower())
    if ext is None:
        raise FrameDecodeError(f"unsupported compressed format {fmt!r}; use jpeg or png")
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if ext == ".jpg" else []
    ok, out = cv2.imencode(ext, np.ascontiguousarray(bgr), params)
    if not ok:
        raise FrameDecodeError(f"cannot encode image as {fmt}")
    return out.tobytes()


# --------------------------------------------------------------------------- sizes from headers


def check_pixels(width: int, height: int, what: str = "image") -> None:
    """Refuse an image over ``MAX_FRAME_PIXELS`` (before it is decoded)."""
    if width * height > MAX_FRAME_PIXELS:
        raise FrameDecodeError(f"{what} of {width}x{height} is over the limit of "
                               f"{MAX_FRAME_PIXELS} pixels; not decoded")


def image_size(data: bytes | mmap.mmap | np.ndarray | memoryview) -> tuple[int, int]:
    """(width, height) of PNG, JPEG, PNM, BMP or TIFF bytes, read from the header alone.

    Raises
    ------
    FrameDecodeError
        Another format, or a header that is cut short or damaged.
    """
    if not isinstance(data, (bytes, mmap.mmap)):
        data = memoryview(data).cast("B").tobytes()
    head = data[:8]
    for name, magic, reader in _HEADERS:  # noqa: B007 - name and reader are used after the break
        if magic.match(head):
            break
    else:
        raise FrameDecodeError("cannot decode an image that is not PNG, JPEG, PNM, BMP or TIFF "
                               f"(first bytes {head[:4].hex() or 'none'}): its size is not "
                               "known before decoding")
    try:
        width, height = reader(data)
    except (struct.error, IndexError, ValueError):
        width = height = 0
    if width <= 0 or height <= 0:
        raise FrameDecodeError(f"cannot decode image: its {name} header is damaged or cut "
                               "short (no image size)")
    return width, height


def image_file_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of an image file from its header (the file is mapped, not read)."""
    with Path(path).open("rb") as fh:
        if fh.seek(0, 2) == 0:
            raise FrameDecodeError(f"{path} is empty")
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as view:
            return image_size(view)


def _png_size(data) -> tuple[int, int]:
    # the IHDR chunk comes first: length 13, type, width, height (big-endian)
    length, tag, width, height = struct.unpack_from(">I4sII", data, 8)
    return (width, height) if length == 13 and tag == b"IHDR" else (0, 0)


# libjpeg's frame headers (SOF0-3, 5-7, 9-11, 13-15) and its markers without a length
_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
# a marker as libjpeg's next_marker finds one: other bytes skipped, then 0xFF fill bytes, then
# a code that is neither 0xFF nor 0 (0xFF 0x00 is a stuffed zero, skipped too)
_MARKER = re.compile(rb"\xff+([\x01-\xfe])")


def _jpeg_size(data) -> tuple[int, int]:
    """The size in the first frame header (SOF), found through the markers as libjpeg does."""
    pos = 2
    while found := _MARKER.search(data, pos):
        marker, pos = found.group(1)[0], found.end()
        if marker in _STANDALONE:
            continue
        if marker in (0xD8, 0xD9, 0xDA):      # a second SOI, EOI or the scan: no frame header
            break
        if marker in _SOF:
            height, width = struct.unpack_from(">HH", data, pos + 3)
            return width, height
        (length,) = struct.unpack_from(">H", data, pos)
        if length < 2:
            break
        pos += length
    return 0, 0


def _pnm_size(data) -> tuple[int, int]:
    # "P5 <width> <height> ...", whitespace and # comments between (OpenCV's PxM reader)
    found = re.match(rb"P[1-6](?:\s|#[^\n]*\n)+(\d{1,10})(?:\s|#[^\n]*\n)+(\d{1,10})",
                     data[: 1 << 16])
    return (int(found.group(1)), int(found.group(2))) if found else (0, 0)


def _bmp_size(data) -> tuple[int, int]:
    (header,) = struct.unpack_from("<I", data, 14)
    if header == 12:                       # OS/2 BITMAPCOREHEADER
        return struct.unpack_from("<HH", data, 18)
    if header < 36:
        return 0, 0
    width, height = struct.unpack_from("<ii", data, 18)
    return width, abs(height)              # a negative height is a top-down bitmap


def _tiff_size(data) -> tuple[int, int]:
    """ImageWidth (256) and ImageLength (257) of the first IFD, classic or BigTIFF."""
    order = "<" if data[:2] == b"II" else ">"
    big = struct.unpack_from(order + "H", data, 2)[0] == 43
    if big:
        (ifd,) = struct.unpack_from(order + "Q", data, 8)
        count_fmt, entry_fmt, entry_size = "Q", "HHQ", 20
    else:
        (ifd,) = struct.unpack_from(order + "I", data, 4)
        count_fmt, entry_fmt, entry_size = "H", "HHI", 12
    (count,) = struct.unpack_from(order + count_fmt, data, ifd)
    first = ifd + struct.calcsize(order + count_fmt)
    size = {}
    for i in range(min(count, 4096)):
        at = first + i * entry_size
        tag, kind, _ = struct.unpack_from(order + entry_fmt, data, at)
        if tag in (256, 257):
            value_at = at + struct.calcsize(order + entry_fmt)
            fmt = {3: "H", 4: "I", 16: "Q"}.get(kind)
            if fmt is None:
                return 0, 0
            size[tag] = struct.unpack_from(order + fmt, data, value_at)[0]
            if len(size) == 2:
                return size[256], size[257]
    return 0, 0


_HEADERS = (
    ("PNG", re.compile(rb"\x89PNG\r\n\x1a\n"), _png_size),
    ("JPEG", re.compile(rb"\xff\xd8"), _jpeg_size),
    ("PNM", re.compile(rb"P[1-6]\s"), _pnm_size),
    ("BMP", re.compile(rb"BM"), _bmp_size),
    ("TIFF", re.compile(rb"II[*+]\x00|MM\x00[*+]"), _tiff_size),
)
