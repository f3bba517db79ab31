"""Writing ROS 2 MCAP logs (CONVENTIONS section 1), through the ``mcap`` package's writer.

Profile ``ros2``, CDR messages, ``ros2msg`` schemas from the rosbags Humble typestore
(:mod:`appmap.log.ros`), zstd chunks, summary and indexes, and the rosbag2 channel metadata
keys. Each message is flushed to the operating system as its chunk completes, so a recorder
killed mid-run leaves every finished chunk readable.
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.writer import CompressionType, Writer

from appmap.errors import LogError
from appmap.log import ros
from appmap.records import Pose2D

__all__ = ["LogWriter", "CompressionType"]


class LogWriter:
    """Writes a ROS 2 MCAP log (CONVENTIONS section 1).

    Use as a context manager; :meth:`close` writes the summary. Messages are written with
    ``log_time = publish_time = header.stamp``.
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 1 << 20,
                 compression: CompressionType = CompressionType.ZSTD,
                 fsync_every_chunk: bool = False) -> None:
        self.path = Path(path)
        try:
            self._fh: BinaryIO = self.path.open("wb")
        except OSError as exc:
            raise LogError(f"cannot write {self.path}: {exc.strerror}") from None
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=compression)
        self._writer.start(profile="ros2", library="appmap")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: Counter = Counter()
        self._fsync = fsync_every_chunk
        self._last_size = 0
        self.messages_written = 0
        self.closed = False

    # -- low level, also used to copy messages from another log
    def schema_id(self, msgtype: str, data: bytes | None = None, encoding: str = "ros2msg") -> int:
        if msgtype not in self._schemas:
            if data is None:
                data = ros.message_definition(msgtype)
            self._schemas[msgtype] = self._writer.register_schema(msgtype, encoding, data)
        return self._schemas[msgtype]

    def channel_id(self, topic: str, msgtype: str, metadata: dict[str, str] | None = None,
                   schema_data: bytes | None = None, message_encoding: str = "cdr") -> int:
        if topic not in self._channels:
            if metadata is None:
                metadata = {"offered_qos_profiles": ros.QOS_YAML,
                            "topic_type_hash": ros.type_hash(msgtype)}
            self._channels[topic] = self._writer.register_channel(
                topic, message_encoding, self.schema_id(msgtype, schema_data), metadata)
        return self._channels[topic]

    def write_raw(self, channel: int, stamp_ns: int, data: bytes,
                  publish_time_ns: int | None = None) -> None:
        self._sequence[channel] += 1
        self._writer.add_message(channel, log_time=int(stamp_ns), data=data,
                                 publish_time=int(stamp_ns if publish_time_ns is None
                                                  else publish_time_ns),
                                 sequence=self._sequence[channel])
        self.messages_written += 1
        # push completed chunks to the OS at once so a kill loses only the open chunk
        self._fh.flush()
        if self._fsync:
            size = self._fh.tell()
            if size != self._last_size:
                os.fsync(self._fh.fileno())
                self._last_size = size

    def write_message(self, topic: str, msgtype: str, stamp_ns: int, msg: Any) -> None:
        self.write_raw(self.channel_id(topic, msgtype), stamp_ns, ros.serialize(msg, msgtype))

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})
        self._fh.flush()

    # -- the project's message kinds
    def write_image(self, stamp_ns: int, image: np.ndarray, topic: str | None = None,
                    frame_id: str = "camera") -> None:
        from appmap.image.codec import encode_raw
        encoding, step, data = encode_raw(image)
        msg = ros.image_message(stamp_ns, image.shape[0], image.shape[1], encoding, step, data,
                                frame_id)
        self.write_message(topic or ros.DEFAULT_TOPICS[ros.IMAGE], ros.IMAGE, stamp_ns, msg)

    def write_compressed_image(self, stamp_ns: int, data: bytes, fmt: str,
                               topic: str | None = None, frame_id: str = "camera") -> None:
        msg = ros.compressed_image_message(stamp_ns, data, fmt, frame_id)
        self.write_message(topic or ros.DEFAULT_TOPICS[ros.COMPRESSED_IMAGE],
                           ros.COMPRESSED_IMAGE, stamp_ns, msg)

    def write_odometry(self, stamp_ns: int, pose: Pose2D, topic: str | None = None,
                       with_tf: bool = True) -> None:
        self.write_message(topic or ros.DEFAULT_TOPICS[ros.ODOMETRY], ros.ODOMETRY, stamp_ns,
                           ros.odometry_message(stamp_ns, pose))
        if with_tf:
            self.write_message(ros.DEFAULT_TOPICS[ros.TF], ros.TF, stamp_ns,
                               ros.tf_message(stamp_ns, pose))

    def write_truth(self, stamp_ns: int, pose: Pose2D, topic: str | None = None) -> None:
        self.write_message(topic or ros.DEFAULT_TOPICS[ros.POSE_STAMPED], ros.POSE_STAMPED,
                           stamp_ns, ros.pose_stamped_message(stamp_ns, pose))

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
        finally:
            self._fh.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
