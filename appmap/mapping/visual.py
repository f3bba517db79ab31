"""Odometry from the panoramas themselves, for a drive logged without wheel odometry.

Between two consecutive frames of one drive the Fourier phase measures the turn to a tenth of
a degree (the verifier's sector-refined heading, :mod:`appmap.localize.verify`: a median error
of 0.06-0.14 degrees a step on ../shared/devsets/a-drive and b-route and on the simulator's
routes and loops); nothing else an appearance-only map has is nearly as good. Integrated with
a constant step forward (a wheeled robot moves the way it faces; a drive's frames come at a
steady pace, and a frame lost on the way is a period the robot went on; when in a turn it
moved, the rotational parallax tells: :class:`VisualOdometry`),
the turns are the drive's dead reckoning: a visual compass at constant speed.
The map is then the pose graph's (:mod:`appmap.mapping.posegraph`) with these steps as its
odometry: the graph learns their noise and closes loops with the appearance's closures as it
does for wheel odometry. Lengths are in steps (the map is known up to its scale, like every
appearance-only map).

Measured against the appearance-only layout (Isomap of the appearance graph, which bends a
drive only where closures pull it; docs/mapping.md): b-route 0.0208 -> 0.0019 in disparity,
a-drive 0.77 -> 0.037, a-grid 0.0047 -> 0.0015. The step's direction from the rotational
parallax (:meth:`~appmap.localize.verify.SpectralVerifier.parallax_gathered`) and its length
from the parallax's size were tried instead of "forward": better on a-drive, worse on a-grid,
corridor1's route and living-room's loop (docs/mapping.md); the parallax only shortens the
steps of a robot that stands still (:data:`STOP_SHARE`) and picks the turn's phase.

Only a drive has such steps: an image set in no particular order (a grid captured place by
place, an importer's folder) has consecutive frames that are not neighbours. :func:`is_drive`
tells them apart on a block of frames; within a drive a step is taken only where the two frames
are consecutive in time and the earlier is among the later one's nearest in appearance
(:meth:`VisualOdometry.step`), and the drive's chain is broken elsewhere.
"""

from __future__ import annotations

import math

import numpy as np

from appmap.mapping.seed import RunningMedian
from appmap.records import Pose2D

__all__ = ["PHASES", "STOP_SHARE", "VisualOdometry", "follows", "is_drive",
           "motion_direction"]

#: A frame follows the one before in one drive when its stamp gap is at most this many times
#: the drive's median gap.
GAP_SLACK = 1.5


def follows(gap_ns: float, median_gap_ns: float | None) -> bool:
    """Whether a frame ``gap_ns`` after the one before follows it in one drive (the appearance
    graph's order prior): a positive gap of at most :data:`GAP_SLACK` times the median gap
    (any positive one before there is a median). The visual odometry bridges longer gaps
    (frames lost on the way, :meth:`VisualOdometry.step`)."""
    return gap_ns > 0 and (median_gap_ns is None or gap_ns <= GAP_SLACK * median_gap_ns)


def is_drive(positions: np.ndarray, k: int) -> bool:
    """Whether a block of frames (their (b, d) position descriptors, in log order) comes from
    one drive: for at least half of them the frame before is among their ``k`` nearest of the
    block's other frames. Frames in no particular order pass that test by chance ``k / (b - 1)``
    of the time (a fifth for 12 of a block of 64), a drive nearly always."""
    x = np.asarray(positions, dtype=np.float64).reshape(len(positions), -1)
    b = len(x)
    if b < 3 or k < 1:
        return False
    sq = np.sum(x * x, axis=1)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (x @ x.T)
    np.fill_diagonal(d2, np.inf)
    kk = min(k, b - 1)
    nearest = np.argpartition(d2, kk - 1, axis=1)[:, :kk]
    before = [(i - 1) in nearest[i] for i in range(1, b)]
    return bool(np.mean(before) >= 0.5)


#: A step counts whole unless its parallax is below this share of the drive's typical moving
#: step's: a stop's parallax is its noise, a moving step's the motion (a-drive with a stop of
#: 40 frames spliced in half way: 0.037 -> 0.251 in disparity with whole steps, 0.015 with
#: this; at a quarter 0.034, but corridor1's grid 0.0022 -> 0.0173, whose steps along the
#: corridor show little parallax; docs/mapping.md).
STOP_SHARE = 0.1
#: When in a frame's turn the robot moved, as fractions of the turn still to come when it
#: stepped: mid-turn (an arc's chord), after the turn (the frame faces the way it came), before
#: it (the frame faces the way it goes next); the first wins ties.
PHASES = (0.5, 0.0, 1.0)


def motion_direction(parallax: np.ndarray) -> np.ndarray:
    """The direction of the motion between two frames in the later one's frame, rad, from
    their rotational parallax ``(a, b) = g (dx, -dy)`` (``g < 0`` under the conventions'
    azimuth, :meth:`~appmap.localize.verify.SpectralVerifier.parallax_gathered`):
    ``atan2(b, -a)``, for (..., 2) parallaxes."""
    p = np.asarray(parallax, dtype=np.float64)
    return np.arctan2(p[..., 1], -p[..., 0])


class VisualOdometry:
    """The drive's poses from its turns, one frame at a time (module docstring).

    :meth:`step` takes each frame's stamp, its turn from the frame before (None where the two
    are not neighbours) and its rotational parallax against it, and returns the frame's pose;
    :attr:`broke` says whether the chain broke there.

    The step is one unit forward (shorter where the parallax shows the robot barely moved,
    :data:`STOP_SHARE`); after a gap of ``n`` frame periods (frames lost: a camera that drops
    frames, a log cut), up to ``n`` units, as far as the parallax's size shows against the
    drive's typical step (at least one: the time says how far the robot could have gone at its
    pace, the parallax how far it went; frames that stopped coming while it stood still are one
    step). Before, a gap of more than :data:`GAP_SLACK` periods broke the chain, and every
    break left its frame alone, tied to the rest by closures and a loose prior only (a-drive
    with 30 of its 200 frames lost: 0.119 / 0.769 in disparity / neighbours, now 0.030 /
    0.944; docs/mapping.md). The step goes along the heading at some point of the turn: where
    a robot turns in place between frames (a grid's row ends) it matters whether it turned before or
    after it moved, and logs differ (the simulator's grids face the next position, the
    devsets' a-grid the way it came). The parallax tells: the step's direction in the frame
    is ``atan2(b, -a)`` (``(a, b) = g (dx, -dy)``, ``g < 0`` under the conventions' azimuth,
    :meth:`~appmap.localize.verify.SpectralVerifier.parallax_gathered`). Each step votes, by
    the size of its turn (a small turn cannot tell the phases apart), for the phase of
    :data:`PHASES` nearest to what its parallax shows, and every step follows the log's vote
    so far (scratch /tmp/s20/vo.py, the phases alone and voted: hall grid after-the-turn
    0.056, before 0.0010, voted 0.0010; a-grid 0.0035 / 0.031 / 0.0035; seed-7 loop hall
    0.0049 / 0.0046 / 0.0027; per step instead of voted: a-grid 0.0099).
    """

    def __init__(self) -> None:
        self.pose: Pose2D | None = None
        self._stamp: int | None = None
        self._gaps = RunningMedian()
        self._votes = np.zeros(len(PHASES))
        self._sizes = RunningMedian()   # the steps' parallax magnitudes
        #: the last :meth:`step` broke the chain: its frame starts a new one
        self.broke = False

    def consecutive(self, stamp_ns: int) -> bool:
        """The frame comes after the one before. However long the gap, the two may be one
        step apart (frames lost on the way, :meth:`step`); whether they are neighbours the
        appearance tells (the caller's test)."""
        return self._stamp is not None and stamp_ns > self._stamp

    def periods(self, stamp_ns: int) -> int:
        """Frame periods from the frame before to one at ``stamp_ns``: its gap in median gaps,
        rounded, at least 1 (more where frames were lost on the way)."""
        if self._stamp is None or not self._gaps.count:
            return 1
        return max(1, round((stamp_ns - self._stamp) / self._gaps.median()))

    def step(self, stamp_ns: int, turn_rad: float | None,
             parallax: np.ndarray | None = None) -> Pose2D:
        """The frame's pose: the pose before turned by ``turn_rad`` (the frame's yaw less the
        one before's) and moved one step (class docstring); the first frame at the origin.
        Without a turn (the two frames are not neighbours) the chain breaks there
        (:attr:`broke`): this frame starts a chain of its own, placed where the one before
        left off (where is arbitrary: the pose graph ties a new chain only loosely). Before,
        the breaking frame had no pose and was left alone, and the chain began at the frame
        after it (sim loop kitchen with 30 of its frames lost: 0.0370 -> 0.0017 in
        disparity; docs/mapping.md)."""
        periods = self.periods(stamp_ns)
        if self._stamp is not None and stamp_ns > self._stamp:
            self._gaps.push(float(stamp_ns - self._stamp))
        self._stamp = stamp_ns
        if self.pose is None:
            self.pose = Pose2D(0.0, 0.0, 0.0)
            return self.pose
        self.broke = turn_rad is None or not math.isfinite(turn_rad)
        if self.broke:
            return self.pose
        turn = math.remainder(turn_rad, 2.0 * math.pi)
        length = float(periods)
        if parallax is not None and np.all(np.isfinite(parallax)):
            direction = float(motion_direction(parallax))
            miss = [abs(math.remainder(direction + f * turn, 2.0 * math.pi)) for f in PHASES]
            self._votes[int(np.argmin(miss))] += abs(turn)
            size = math.hypot(parallax[0], parallax[1])
            typical = self._sizes.scale()
            if typical is not None:
                if size < STOP_SHARE * typical:   # standing (still)
                    length = size / (STOP_SHARE * typical)
                elif periods > 1:   # as far as the parallax shows, no farther than the time
                    length = min(float(periods), max(1.0, size / typical))
            if periods == 1 and length == 1.0:   # the typical step is a moving one's, of
                self._sizes.push(size)           # one period: a stop does not become the norm
        phase = PHASES[int(np.argmax(self._votes))]
        yaw = math.remainder(self.pose.yaw_rad + turn, 2.0 * math.pi)
        heading = yaw - phase * turn
        self.pose = Pose2D(self.pose.x + length * math.cos(heading),
                           self.pose.y + length * math.sin(heading), yaw)
        return self.pose
