"""ROS 2 messages: the one module that speaks CDR, through the ``rosbags`` Humble typestore.

It names the message types the project reads and writes, decodes them (fast paths for raw
frames and for the planar pose of odometry and ground-truth messages), and builds the messages
the writer serializes, so that :mod:`appmap.log.writer` and :mod:`appmap.log.replay` never
touch the typestore themselves. The typestore is built the first time it is needed (building
it takes a tenth of a second, longer than reading a log of a thousand raw frames by the fast
paths).
"""

from __future__ import annotations

import functools
import math
import re
import struct
from typing import Any

import numpy as np

from appmap.records import Pose2D

__all__ = [
    "IMAGE", "COMPRESSED_IMAGE", "ODOMETRY", "POSE_STAMPED", "TF", "DEFAULT_TOPICS",
    "QOS_YAML", "normalize_type", "ros_type", "decode", "serialize", "message_definition",
    "type_hash", "undecodable_reason", "yaw_from_quaternion", "pose_of", "decode_pose",
    "decode_image", "header", "image_message", "compressed_image_message", "odometry_message",
    "tf_message", "pose_stamped_message",
]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF = "tf2_msgs/msg/TFMessage"

DEFAULT_TOPICS = {
    IMAGE: "/camera/omni/image_raw",
    COMPRESSED_IMAGE: "/camera/omni/image_raw/compressed",
    ODOMETRY: "/odom",
    POSE_STAMPED: "/ground_truth/pose",
    TF: "/tf",
}



@functools.cache
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_HUMBLE)


def _t(msgtype: str) -> Any:
    return _typestore().types[msgtype]


#: rosbag2's serialization of a reliable, volatile, keep-last QoS profile (what
#: ``ros2 bag record`` writes for an ordinary sensor publisher).
QOS_YAML = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
    "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  avoid_ros_namespace_conventions: false"
)


def normalize_type(name: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type`` (other tools sometimes drop the ``msg`` part)."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


def ros_type(msgtype: str) -> Any:
    """The message class of a ROS 2 Humble type, e.g. ``ros_type(IMAGE)(...)``."""
    return _t(msgtype)


def decode(msgtype: str, data: bytes) -> Any:
    """Deserialize CDR ``data`` of a ROS 2 type known to the Humble typestore."""
    return _typestore().deserialize_cdr(data, msgtype)


def serialize(msg: Any, msgtype: str) -> bytes:
    """The little-endian CDR bytes of a message."""
    return bytes(_typestore().serialize_cdr(msg, msgtype))


def message_definition(msgtype: str) -> bytes:
    """The ``ros2msg`` schema text of a type (what rosbag2 stores as a channel's schema)."""
    text, _ = _typestore().generate_msgdef(msgtype, ros_version=2)
    return text.encode()


def type_hash(msgtype: str) -> str:
    """The RIHS01 type hash rosbag2 records in a channel's metadata."""
    return _typestore().hash_rihs01(msgtype)


_CDR_LENGTH = re.compile(r"Invalid (string|sequence) length")


def undecodable_reason(exc: Exception) -> str:
    """Why a message did not deserialize, in words alike for every message with the fault
    (so that skips are counted by reason): a string or sequence whose CDR length prefix runs
    past the end of the message (rosbags checks every one), or any other malformation."""
    found = _CDR_LENGTH.match(str(exc))
    if found:
        return (f"message does not deserialize: a CDR {found.group(1)} length is larger than "
                "the message")
    return "message does not deserialize"


# --------------------------------------------------------------------------- reading poses


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Rotation about +z (radians) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pose_of(msgtype: str, msg: Any) -> Pose2D | None:
    """The planar pose in an Odometry or PoseStamped message; None when not finite."""
    pose = msg.pose.pose if msgtype == ODOMETRY else msg.pose
    p, q = pose.position, pose.orientation
    return _planar(p.x, p.y, q.x, q.y, q.z, q.w)


def _planar(px: float, py: float, qx: float, qy: float, qz: float, qw: float) -> Pose2D | None:
    if not all(math.isfinite(v) for v in (px, py, qx, qy, qz, qw)):
        return None
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if norm < 1e-9:
        return None
    return Pose2D(float(px), float(py), yaw_from_quaternion(qx, qy, qz, qw))


_CDR_LE = b"\x00\x01\x00\x00"
_POSE_DOUBLES = struct.Struct("<3d4d")  # position x y z, orientation x y z w


def _skip_string(data: bytes, pos: int) -> int:
    """Offset after a CDR string starting (4-aligned, relative to byte 4) at ``pos``."""
    pos += -(pos - 4) % 4
    (length,) = struct.unpack_from("<I", data, pos)
    return pos + 4 + length


def decode_pose(msgtype: str, data: bytes) -> Pose2D | None:
    """The planar pose of a CDR-encoded Odometry or PoseStamped message.

    Little-endian CDR is read straight from the bytes (header stamp, frame id, the child frame
    id of an Odometry, then the seven doubles of the pose): a tenth of the cost of a full
    deserialization, which made the larger part of a log's first pass. Anything else goes
    through rosbags (:func:`decode` and :func:`pose_of`), which raises on malformed data.
    """
    try:
        if data[:4] == _CDR_LE:
            pos = _skip_string(data, 12)               # after stamp (8 bytes) + frame_id
            if msgtype == ODOMETRY:
                pos = _skip_string(data, pos)          # child_frame_id
            pos += -(pos - 4) % 8
            # a message cut short anywhere is left to rosbags (which refuses it): an Odometry
            # has its pose covariance and twist (78 doubles) after the pose
            if pos + (56 + 78 * 8 if msgtype == ODOMETRY else 56) <= len(data):
                px, py, _, qx, qy, qz, qw = _POSE_DOUBLES.unpack_from(data, pos)
                return _planar(px, py, qx, qy, qz, qw)
    except struct.error:
        pass
    return pose_of(msgtype, decode(msgtype, data))


def decode_image(data: bytes) -> tuple[str, int, int, int, int, np.ndarray]:
    """``(encoding, height, width, step, is_bigendian, data)`` of a CDR-encoded raw
    ``sensor_msgs/msg/Image``, ``data`` the pixel bytes as a uint8 array over ``data``.

    Little-endian CDR is read straight from the bytes, with every check rosbags makes (string
    lengths and terminators, UTF-8 text, the pixel sequence within the message, no bytes left
    over but padding), so the fields are those :func:`decode` gives; a message that fails any
    of them, or is big-endian, goes through rosbags, which raises as it did.
    """
    fields = _image_le(data)
    if fields is not None:
        return fields
    msg = decode(IMAGE, data)
    return msg.encoding, msg.height, msg.width, msg.step, msg.is_bigendian, msg.data


def _cdr_string(body: bytes, pos: int) -> tuple[str, int] | None:
    """(text, offset after it) of the CDR string at ``pos`` of ``body`` (the message after its
    4-byte encapsulation header), or None where rosbags' ``check_string`` would refuse it."""
    (length,) = struct.unpack_from("<I", body, pos)
    end = pos + 4 + length
    if length < 1 or end > len(body) or body[end - 1] != 0:
        return None
    return bytes(body[pos + 4:end - 1]).decode(), end


def _image_le(data: bytes) -> tuple[str, int, int, int, int, np.ndarray] | None:
    if len(data) < 4 or bytes(data[:2]) != b"\x00\x01":
        return None
    body = memoryview(data)[4:]
    try:
        found = _cdr_string(body, 8)                   # after stamp (8 bytes): frame_id
        if found is None:
            return None
        pos = (found[1] + 3) & -4
        height, width = struct.unpack_from("<II", body, pos)
        found = _cdr_string(body, pos + 8)
        if found is None:
            return None
        encoding, pos = found
        is_bigendian = body[pos]
        pos = (pos + 1 + 3) & -4
        step, size = struct.unpack_from("<II", body, pos)
        pos += 8
    except (struct.error, UnicodeDecodeError, IndexError):
        return None
    if pos + size > len(body) or pos + size + 4 + 3 < len(data):
        return None
    pixels = np.frombuffer(data, dtype=np.uint8, count=size, offset=4 + pos)
    return encoding, height, width, step, is_bigendian, pixels


# --------------------------------------------------------------------------- building messages


def header(stamp_ns: int, frame_id: str) -> Any:
    """A ``std_msgs/msg/Header`` at ``stamp_ns`` (integer nanoseconds since the epoch)."""
    stamp = _t("builtin_interfaces/msg/Time")(sec=int(stamp_ns // 1_000_000_000),
                                              nanosec=int(stamp_ns % 1_000_000_000))
    return _t("std_msgs/msg/Header")(stamp=stamp, frame_id=frame_id)


def _quaternion(yaw_rad: float) -> Any:
    return _t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(yaw_rad / 2.0),
                                              w=math.cos(yaw_rad / 2.0))


def _pose(pose: Pose2D) -> Any:
    return _t("geometry_msgs/msg/Pose")(
        position=_t("geometry_msgs/msg/Point")(x=float(pose.x), y=float(pose.y), z=0.0),
        orientation=_quaternion(pose.yaw_rad))


def image_message(stamp_ns: int, height: int, width: int, encoding: str, step: int,
                  data: bytes, frame_id: str = "camera") -> Any:
    """A raw ``sensor_msgs/msg/Image`` (little-endian pixel data)."""
    return _t(IMAGE)(header=header(stamp_ns, frame_id), height=height, width=width,
                     encoding=encoding, is_bigendian=0, step=step,
                     data=np.frombuffer(data, dtype=np.uint8))


def compressed_image_message(stamp_ns: int, data: bytes, fmt: str,
                             frame_id: str = "camera") -> Any:
    """A ``sensor_msgs/msg/CompressedImage`` of ``fmt`` (jpeg, png) bytes."""
    return _t(COMPRESSED_IMAGE)(header=header(stamp_ns, frame_id), format=fmt,
                                data=np.frombuffer(data, dtype=np.uint8))


def odometry_message(stamp_ns: int, pose: Pose2D) -> Any:
    """A ``nav_msgs/msg/Odometry`` of ``base_link`` in ``odom``, zero covariance and twist."""
    cov = np.zeros(36, dtype=np.float64)
    zero = _t("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=0.0)
    return _t(ODOMETRY)(
        header=header(stamp_ns, "odom"), child_frame_id="base_link",
        pose=_t("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(pose), covariance=cov),
        twist=_t("geometry_msgs/msg/TwistWithCovariance")(
            twist=_t("geometry_msgs/msg/Twist")(linear=zero, angular=zero), covariance=cov))


def tf_message(stamp_ns: int, pose: Pose2D) -> Any:
    """A ``tf2_msgs/msg/TFMessage`` of the ``odom`` -> ``base_link`` transform."""
    transform = _t("geometry_msgs/msg/TransformStamped")(
        header=header(stamp_ns, "odom"), child_frame_id="base_link",
        transform=_t("geometry_msgs/msg/Transform")(
            translation=_t("geometry_msgs/msg/Vector3")(x=float(pose.x), y=float(pose.y),
                                                        z=0.0),
            rotation=_quaternion(pose.yaw_rad)))
    return _t(TF)(transforms=[transform])


def pose_stamped_message(stamp_ns: int, pose: Pose2D, frame_id: str = "map") -> Any:
    """A ``geometry_msgs/msg/PoseStamped`` (ground truth in ``map``)."""
    return _t(POSE_STAMPED)(header=header(stamp_ns, frame_id), pose=_pose(pose))
