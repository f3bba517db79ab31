"""Frames out of a log: topic discovery, the camera model, pose pairing, bad-frame handling.

A :class:`Replay` reads a log in two streaming passes: the first collects the small messages
(odometry, ground truth) and the frame stamps, the second decodes frames one at a time and
pairs each with the odometry and ground truth interpolated at its log time. Memory stays flat
in the number of frames.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from appmap.errors import CameraModelError, LogError
from appmap.image.camera import METADATA_NAME, CameraModel
from appmap.image.codec import FrameDecodeError, decode_compressed, decode_raw, image_size
from appmap.log import ros
from appmap.log.damage import Damage
from appmap.log.bag import open_log
from appmap.log.scan import ChannelInfo
from appmap.records import Frame, Pose2D

__all__ = ["Replay", "PoseTrack", "ReadReport"]

log = logging.getLogger(__name__)

IMAGE_TYPES = (ros.IMAGE, ros.COMPRESSED_IMAGE)
_REORDER = 32  # frames held back to sort out-of-order stamps
#: decompressed chunks kept from the first pass for the frames' (64 MB: the whole of a log of
#: 1,500 raw 256 x 56 colour frames; of a longer one, its start)
_KEEP_BYTES = 64 << 20


@dataclass
class ReadReport:
    """Counts of what a replay read, skipped and lost, with a reason for each skip."""

    frames_in_log: int = 0
    frames_used: int = 0
    skipped: Counter = field(default_factory=Counter)
    reordered: int = 0
    damage: Damage | None = None

    def restart(self) -> None:
        """Forget what a pass over the frames counted (a replay read again from the start:
        what was read ahead, to fit a descriptor or choose a filter, is not counted twice)."""
        self.frames_used = 0
        self.skipped.clear()
        self.reordered = 0

    def skip(self, reason: str) -> None:
        if reason not in self.skipped:
            log.warning("skipping frame: %s", reason)
        self.skipped[reason] += 1

    @property
    def frames_skipped(self) -> int:
        return sum(self.skipped.values())


class PoseTrack:
    """Time-sorted planar poses; looks up the pose at a time by interpolation.

    ``frames_ns`` (the frames' stamps, any order): a sample on one side only (no sample on
    the other within tolerance) is the pose of the frame nearest to it, not of a frame
    farther off; the frame beside a gap in the samples then has none, where before it took
    its neighbour's pose, a whole frame period off (a robot turning there: a step with the
    turn of the period next to it; ../shared/devsets/a-grid without odometry in frames
    87-90: 0.57 in disparity). Without it, the nearest sample within tolerance."""

    def __init__(self, stamps_ns: list[int], poses: list[Pose2D], tolerance_ns: int,
                 frames_ns: list[int] | None = None) -> None:
        order = np.argsort(np.asarray(stamps_ns, dtype=np.int64), kind="stable")
        stamps = np.asarray(stamps_ns, dtype=np.int64)[order]
        xyz = np.array([[poses[i].x, poses[i].y, poses[i].yaw_rad] for i in order],
                       dtype=np.float64).reshape(-1, 3)
        keep = np.ones(len(stamps), dtype=bool)
        keep[1:] = np.diff(stamps) > 0  # duplicated stamps: keep the first
        self.stamps = stamps[keep]
        self.values = xyz[keep]
        if len(self.values):
            self.values[:, 2] = np.unwrap(self.values[:, 2])
        self.tolerance_ns = tolerance_ns
        self.frames = None if frames_ns is None else np.unique(np.asarray(frames_ns, np.int64))

    def __len__(self) -> int:
        return len(self.stamps)

    def at(self, stamp_ns: int) -> Pose2D | None:
        """The pose at ``stamp_ns``: interpolated between the samples around it when both are
        within tolerance, else the nearest within tolerance, else None."""
        n = len(self.stamps)
        if n == 0:
            return None
        k = int(np.searchsorted(self.stamps, stamp_ns))
        before = k - 1 if k > 0 else None
        after = k if k < n else None
        tol = self.tolerance_ns
        ok_b = before is not None and stamp_ns - self.stamps[before] <= tol
        ok_a = after is not None and self.stamps[after] - stamp_ns <= tol
        if ok_a and self.stamps[after] == stamp_ns:
            v = self.values[after]
        elif ok_b and ok_a:
            t0, t1 = self.stamps[before], self.stamps[after]
            w = (stamp_ns - t0) / (t1 - t0)
            v = (1 - w) * self.values[before] + w * self.values[after]
        elif ok_b and self._nearest_frame(self.stamps[before], stamp_ns):
            v = self.values[before]
        elif ok_a and self._nearest_frame(self.stamps[after], stamp_ns):
            v = self.values[after]
        else:
            return None
        yaw = math.remainder(float(v[2]), 2 * math.pi)
        return Pose2D(float(v[0]), float(v[1]), yaw)

    def _nearest_frame(self, sample_ns: int, stamp_ns: int) -> bool:
        """Whether no frame lies nearer the sample at ``sample_ns`` than the one at
        ``stamp_ns`` (always, without the frames' stamps)."""
        if self.frames is None or len(self.frames) == 0:
            return True
        k = int(np.searchsorted(self.frames, sample_ns))
        near = [int(self.frames[i]) for i in (k - 1, k) if 0 <= i < len(self.frames)]
        return abs(stamp_ns - sample_ns) <= min(abs(f - sample_ns) for f in near)


def _pick(channels: list[ChannelInfo], counts: Counter, types: tuple[str, ...],
          wanted: str | None, what: str, present: str) -> ChannelInfo | None:
    if wanted is not None:
        for ch in channels:
            if ch.topic == wanted:
                if ch.msgtype not in types:
                    raise LogError(f"topic {wanted} has type {ch.msgtype}, not {' or '.join(types)}"
                                   f" as {what} needs; topics in the log: {present}")
                return ch
        raise LogError(f"topic {wanted} is not in the log; topics in the log: {present}")
    candidates = [ch for ch in channels if ch.msgtype in types]
    if not candidates:
        return None
    defaults = {ros.DEFAULT_TOPICS[t] for t in types}
    for ch in candidates:
        if ch.topic in defaults and counts[ch.id]:
            return ch
    best = max(candidates, key=lambda ch: counts[ch.id])
    if len(candidates) > 1:
        log.info("several %s topics; using %s (%d messages)", what, best.topic, counts[best.id])
    return best


def _check_size(width: int, height: int, expected: tuple[int, int]) -> None:
    if (height, width) != expected:
        raise FrameDecodeError(f"frame size {width}x{height} differs from the camera model's "
                               f"{expected[1]}x{expected[0]}")


class Replay:
    """The frames of one log, paired with odometry and ground truth.

    Parameters
    ----------
    path : log file
    camera : camera model to use when the log has no ``appmap.camera`` record (or to override it)
    image_topic, odom_topic, truth_topic : topic names; found by type when None
    tolerance_ns : how far in time a pose sample may be from a frame to pair with it
    use_odometry : when False, odometry is not read
    """

    def __init__(self, path: str | Path, camera: CameraModel | None = None, *,
                 image_topic: str | None = None, odom_topic: str | None = None,
                 truth_topic: str | None = None, tolerance_ns: int = 200_000_000,
                 use_odometry: bool = True) -> None:
        self.path = Path(path)
        self.report = ReadReport()
        scanner = open_log(self.path)  # a file, or a ROS 2 bag folder of split files
        self._scanner = scanner
        counts: Counter = Counter()
        small: dict[int, tuple[list[int], list[Pose2D]]] = {}
        bad_pose: Counter = Counter()
        image_ids: set[int] = set()
        image_times: dict[int, list[int]] = {}

        # pass 1: everything but frame payloads; its decompressed chunks are kept (up to
        # _KEEP_BYTES) for the frames' pass, which then need not decompress them again
        scanner.keep_chunks(_KEEP_BYTES)
        for channel, log_time, _, data in scanner.messages():
            counts[channel.id] += 1
            if channel.msgtype in IMAGE_TYPES:
                image_ids.add(channel.id)
                image_times.setdefault(channel.id, []).append(log_time)
                continue
            if channel.msgtype in (ros.ODOMETRY, ros.POSE_STAMPED):
                try:
                    pose = ros.decode_pose(channel.msgtype, data)
                except Exception:  # noqa: BLE001 - a message that does not deserialize
                    scanner.damage.undecodable[channel.topic] += 1
                    continue
                if pose is None:
                    bad_pose[channel.topic] += 1
                    continue
                stamps, poses = small.setdefault(channel.id, ([], []))
                stamps.append(log_time)
                poses.append(pose)
        scanner.keep_chunks(0)
        self.damage = scanner.damage
        self.report.damage = self.damage
        channels = list(scanner.channels.values())
        self.counts = counts
        self.channels = channels
        present = ", ".join(f"{c.topic} ({c.msgtype or 'no schema'}, {counts[c.id]})"
                            for c in channels) or "none"
        if not channels:
            raise LogError(f"{self.path} holds no readable channels: the log is empty or "
                           "damaged before its first message")
        image = _pick(channels, counts, IMAGE_TYPES, image_topic, "frames", present)
        if image is None:
            raise LogError(f"{self.path} has no camera frames (sensor_msgs/msg/Image or "
                           f"CompressedImage); topics in the log: {present}; choose one with "
                           "--image-topic")
        self.image_channel = image
        odom = (_pick(channels, counts, (ros.ODOMETRY,), odom_topic, "odometry", present)
                if use_odometry else None)
        truth = _pick(channels, counts, (ros.POSE_STAMPED,), truth_topic, "ground truth",
                      present)
        for topic, n in bad_pose.items():
            log.warning("%d pose sample(s) on %s with NaN/infinite values ignored", n, topic)
        self.odometry = PoseTrack(*small.get(odom.id, ([], [])), tolerance_ns,
                                  image_times.get(image.id, [])) if odom else None
        self.truth = PoseTrack(*small.get(truth.id, ([], [])), tolerance_ns) if truth else None
        self.odom_topic = odom.topic if odom else None
        self.truth_topic = truth.topic if truth else None
        self.report.frames_in_log = counts[image.id]
        if self.damage.any:
            log.warning("%s: %s", self.path.name, self.damage.describe())

        record = scanner.metadata.get(METADATA_NAME)
        if camera is None:
            if record is None:
                raise CameraModelError(
                    f"{self.path} has no '{METADATA_NAME}' metadata record; give the camera "
                    "model with --camera FILE (TOML/JSON with the CONVENTIONS keys)")
            camera = CameraModel.from_mapping(record, source=f"{self.path}: {METADATA_NAME}")
        self.camera = camera

    @property
    def has_truth(self) -> bool:
        return self.truth is not None and len(self.truth) > 0

    def __len__(self) -> int:
        return self.report.frames_in_log

    def _decode(self, data: bytes, expected: tuple[int, int]) -> np.ndarray:
        """The pixels of one frame message; a compressed frame is sized from its header first,
        and not decoded when that size is not the camera model's."""
        msgtype = self.image_channel.msgtype
        if msgtype == ros.IMAGE:
            image = decode_raw(*ros.decode_image(data))
        else:
            msg = ros.decode(msgtype, data)
            _check_size(*image_size(msg.data), expected)
            image = decode_compressed(msg.format, msg.data)
        _check_size(image.shape[1], image.shape[0], expected)
        return image

    def __iter__(self) -> Iterator[Frame]:
        """Frames in log-time order; unusable ones are skipped and counted in :attr:`report`.

        Frames out of order are put back in order through a small reorder buffer; a frame
        older than one already yielded, or with a stamp already seen, is skipped.
        """
        expected = self.camera.image_shape
        buffer: list[tuple[int, int, bytes]] = []
        seen_order = 0
        last_yielded = -1
        last_seen: int | None = None
        index = 0
        reordered = 0

        def emit(stamp: int, payload: bytes) -> Frame | None:
            nonlocal index
            frame = self._frame(index, stamp, payload, expected)
            if frame is not None:
                index += 1
            return frame

        for _, log_time, _, data in self._scanner.messages({self.image_channel.id}):
            if log_time <= last_yielded or any(b[0] == log_time for b in buffer):
                self.report.skip("duplicated or late out-of-order time stamp")
                continue
            if last_seen is not None and log_time < last_seen:
                reordered += 1
            last_seen = log_time if last_seen is None else max(last_seen, log_time)
            heapq.heappush(buffer, (log_time, seen_order, data))
            seen_order += 1
            if len(buffer) > _REORDER:
                stamp, _, payload = heapq.heappop(buffer)
                last_yielded = stamp
                if (frame := emit(stamp, payload)) is not None:
                    yield frame
        while buffer:
            stamp, _, payload = heapq.heappop(buffer)
            if (frame := emit(stamp, payload)) is not None:
                yield frame
        if reordered:
            log.warning("%d frame(s) were out of time order in the log and were sorted", reordered)
        self.report.reordered = reordered

    def _frame(self, index: int, stamp: int, payload: bytes,
               expected: tuple[int, int]) -> Frame | None:
        try:
            image = self._decode(payload, expected)
        except FrameDecodeError as exc:
            self.report.skip(str(exc))
            return None
        except Exception as exc:  # noqa: BLE001 - CDR that does not deserialize
            self.report.skip(ros.undecodable_reason(exc))
            return None
        odom = self.odometry.at(stamp) if self.odometry is not None else None
        truth = self.truth.at(stamp) if self.truth is not None else None
        self.report.frames_used += 1
        return Frame(index=index, stamp_ns=stamp, image=image, odom=odom, truth=truth)
