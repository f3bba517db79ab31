"""Pixels in and out of ROS image messages (raw ``sensor_msgs/Image`` fields and compressed
bytes). Decoded images are (H, W) grey or (H, W, 3) RGB, uint8 or uint16."""

from __future__ import annotations

import cv2
import numpy as np

from appmap.errors import AppmapError

__all__ = ["FrameDecodeError", "decode_raw", "decode_compressed", "encode_raw",
           "encode_compressed", "RAW_ENCODINGS"]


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
    """Pixels of a ``sensor_msgs/msg/CompressedImage`` (jpeg or png)."""
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size == 0:
        raise FrameDecodeError("compressed image is empty")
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
