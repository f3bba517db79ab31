"""The fast path of raw frames (:func:`appmap.log.ros.decode_image`) against rosbags."""

from __future__ import annotations

import numpy as np
import pytest

from appmap.log import ros


def _either(fn, data: bytes):
    """The fields of a decoded frame, or the reason a skip would be counted under."""
    try:
        return fn(data)
    except Exception as exc:  # noqa: BLE001 - compared, not handled
        return ("error", ros.undecodable_reason(exc))


def _rosbags(data: bytes):
    msg = ros.decode(ros.IMAGE, data)
    return msg.encoding, msg.height, msg.width, msg.step, msg.is_bigendian, bytes(msg.data)


def _fast(data: bytes):
    *fields, pixels = ros.decode_image(data)
    assert isinstance(pixels, np.ndarray) and pixels.dtype == np.uint8
    return (*fields, bytes(pixels))


@pytest.mark.parametrize(("encoding", "height", "width", "channels", "frame_id"), [
    ("rgb8", 4, 5, 3, "camera"), ("mono8", 3, 7, 1, ""), ("mono16", 2, 3, 2, "odd"),
    ("bgr8", 1, 1, 3, "caméra"),
])
def test_decode_image_is_what_rosbags_gives(encoding, height, width, channels, frame_id):
    rng = np.random.default_rng(height * width)
    pixels = rng.integers(0, 256, height * width * channels, dtype=np.uint8).tobytes()
    raw = ros.serialize(ros.image_message(1_234_567_890_123, height, width, encoding,
                                          width * channels, pixels, frame_id=frame_id),
                        ros.IMAGE)
    assert ros._image_le(raw) is not None   # the fast path, not the fallback
    assert _fast(raw) == _rosbags(raw) == (encoding, height, width, width * channels, 0,
                                           pixels)
    # cut anywhere, padded, or any of the first bytes changed: decoded alike or refused alike
    variants = [raw[:i] for i in range(len(raw))] + [raw + bytes(i) for i in range(1, 9)]
    variants += [raw[:i] + bytes([v]) + raw[i + 1:] for i in range(min(64, len(raw)))
                 for v in (0x00, 0x01, 0x80, 0xff)]
    refused = 0
    for data in variants:
        expected = _either(_rosbags, data)
        assert _either(_fast, data) == expected, data
        refused += expected[0] == "error"
    assert refused > len(raw)   # the variants do include malformed messages
