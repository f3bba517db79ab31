"""The ground truth of a log: every sample of its ``geometry_msgs/PoseStamped`` topic, without
reading a frame (``appmap export-truth``)."""

from __future__ import annotations

from pathlib import Path

from appmap.errors import LogError
from appmap.log import ros
from appmap.log.bag import open_log
from appmap.records import Pose2D

__all__ = ["read_truth"]


def read_truth(path: str | Path, topic: str | None = None) -> list[tuple[int, Pose2D]]:
    """(log time ns, pose) of every ground-truth sample, in time order (the first of
    duplicated stamps; samples with NaN left out).

    Parameters
    ----------
    path : a log file or ROS 2 bag folder
    topic : the PoseStamped topic; found by type when None (it must then be the only one)

    Raises
    ------
    LogError
        No such topic, several candidates, or none at all (naming the topics there are).
    """
    scanner = open_log(path)
    samples: dict[int, list[tuple[int, Pose2D]]] = {}
    for channel, log_time, _, data in scanner.messages():
        if channel.msgtype != ros.POSE_STAMPED or (topic is not None and channel.topic != topic):
            continue
        try:
            pose = ros.decode_pose(channel.msgtype, data)
        except Exception:  # noqa: BLE001 - a message that does not deserialize
            continue
        if pose is not None:
            samples.setdefault(channel.id, []).append((log_time, pose))
    candidates = [c for c in scanner.channels.values() if c.msgtype == ros.POSE_STAMPED
                  and (topic is None or c.topic == topic)]
    if not candidates:
        there = ", ".join(f"{c.topic} ({c.msgtype})" for c in scanner.channels.values())
        wanted = f"topic {topic}" if topic else f"{ros.POSE_STAMPED} topic"
        raise LogError(f"{path} has no ground truth ({wanted}); topics: {there or 'none'}"
                       + ("" if topic else "; choose one with --truth-topic"))
    if len(candidates) > 1:
        raise LogError(f"{path} has several ground-truth topics "
                       f"({', '.join(c.topic for c in candidates)}); choose one with "
                       "--truth-topic")
    out: list[tuple[int, Pose2D]] = []
    for stamp, pose in sorted(samples.get(candidates[0].id, []), key=lambda s: s[0]):
        if not out or stamp != out[-1][0]:
            out.append((stamp, pose))
    return out
