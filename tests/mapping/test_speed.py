"""The odometry's speed (appmap.mapping.speed) and the pose graph that takes its steps."""

from __future__ import annotations

import math

import numpy as np

from appmap.mapping import OdometryParams
from appmap.mapping.posegraph import PoseGraph
from appmap.mapping.quality import evaluate_map
from appmap.mapping.speed import smooth_speeds
from tests.synthetic import serpentine


def test_a_steady_pace_gets_its_mean_step_everywhere():
    rng = np.random.default_rng(0)
    steps = 0.1 + rng.normal(0.0, 0.008, 200)
    smooth = smooth_speeds(steps).lengths
    assert np.std(steps - 0.1) > 0.007
    assert np.ptp(smooth) < 1e-4 and abs(float(np.mean(smooth)) - 0.1) < 0.002


def test_a_varying_pace_is_followed_with_less_noise():
    rng = np.random.default_rng(1)
    t = np.arange(300)
    pace = 0.1 * (1.0 + 0.6 * np.sin(2 * math.pi * t / 70))
    steps = pace + rng.normal(0.0, 0.008, len(t))
    smooth = smooth_speeds(steps).lengths
    assert np.std(smooth - pace) < 0.7 * np.std(steps - pace)
    assert np.corrcoef(smooth, pace)[0, 1] > 0.98


def test_a_stop_stays_a_stop():
    """A robot that stood still for 40 steps: the speed before and after is the speed it had,
    not a ramp into the stop, and the stop stays (nearly) zero."""
    rng = np.random.default_rng(2)
    pace = np.r_[np.full(80, 0.1), np.zeros(40), np.full(80, 0.1)]
    steps = pace + np.where(pace > 0, rng.normal(0.0, 0.008, len(pace)), 0.0)
    smooth = smooth_speeds(steps).lengths
    assert np.all(smooth[80:120] < 0.003)
    assert np.all(np.abs(smooth[70:80] - 0.1) < 0.01)
    assert np.all(np.abs(smooth[120:130] - 0.1) < 0.01)
    assert np.std(smooth - pace) < 0.5 * np.std(steps - pace)


def test_a_single_long_step_is_a_measurement_error():
    rng = np.random.default_rng(4)
    steps = 0.1 + rng.normal(0.0, 0.004, 200)
    steps[50] += 0.1
    assert abs(smooth_speeds(steps).lengths[50] - 0.1) < 0.005


def test_odometry_paired_by_the_nearest_sample_keeps_its_travel():
    """Two frames without a sample of their own take their neighbours' (a zero step, a triple
    one, a zero one): the smoothed steps spread the triple back and keep the travel."""
    rng = np.random.default_rng(5)
    steps = 0.1 + rng.normal(0.0, 0.002, 200)
    steps[40:43] = (0.0, 0.3, 0.0)
    smooth = smooth_speeds(steps).lengths
    assert np.all(np.abs(smooth[38:45] - 0.1) < 0.01)
    assert abs(smooth.sum() - steps.sum()) < 0.002 * steps.sum()   # the weighted mean: 0.1 %


def test_short_or_constant_steps_are_kept():
    assert smooth_speeds(np.array([0.1, 0.2, 0.1])).lengths.tolist() == [0.1, 0.2, 0.1]
    assert smooth_speeds(np.full(20, 0.05)).lengths.tolist() == [0.05] * 20


def _drive(graph: PoseGraph, odom: np.ndarray) -> np.ndarray:
    near, near_d = np.zeros(0, np.int64), np.zeros(0)
    for t, pose in enumerate(odom):
        graph.add(tuple(pose), 0.05 if t else None, None, near, near_d, None)
    graph.solve(final=True)
    return graph.poses[:, :2]


def test_the_pose_graph_takes_the_odometrys_steps_smoothed():
    """A grid driven at a steady pace whose wheel odometry measures every step with 8 % of
    white noise (and nothing else wrong): the map from the smoothed steps is nearer the truth
    than dead reckoning; a visual odometry's steps (``measured_steps=False``) are taken as
    they are."""
    xy = serpentine(12, 8, 0.1)
    d = np.diff(xy, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    yaw = np.concatenate([yaw[:1], yaw])
    rng = np.random.default_rng(3)
    odom = np.zeros((len(xy), 3))
    odom[0] = (xy[0, 0], xy[0, 1], yaw[0])
    for t in range(1, len(xy)):
        length = 0.1 * (1.0 + 0.08 * rng.normal())
        odom[t] = (odom[t - 1, 0] + length * math.cos(yaw[t]),
                   odom[t - 1, 1] + length * math.sin(yaw[t]), yaw[t])
    dead = evaluate_map(odom[:, :2], xy, step=0.1).disparity
    smoothed = evaluate_map(_drive(PoseGraph(OdometryParams()), odom), xy, step=0.1).disparity
    as_given = _drive(PoseGraph(OdometryParams(), measured_steps=False), odom)
    assert smoothed < 0.2 * dead
    assert np.allclose(as_given, odom[:, :2], atol=1e-6)


def restart(odom: np.ndarray, at: int) -> np.ndarray:
    """``odom`` (n, 3) restarted from zero at frame ``at``: from there on in a new odometry
    frame placed at the robot, turned with it."""
    o0 = odom[at]
    c, s = math.cos(-o0[2]), math.sin(-o0[2])
    out = odom.copy()
    d = odom[at:, :2] - o0[:2]
    out[at:, 0] = c * d[:, 0] - s * d[:, 1]
    out[at:, 1] = s * d[:, 0] + c * d[:, 1]
    out[at:, 2] = odom[at:, 2] - o0[2]
    return out


def test_an_odometry_that_restarts_mid_log_is_mapped_across_the_restart():
    """The odometry restarts from zero at frame 30 (a driver restart: its pose jumps back to
    the origin in one frame period, in a frame turned with the robot). The step across the
    restart is one no wheel could measure, in length and in turn against the Fourier phase:
    it is taken from the panoramas instead, and the map is about the one of the intact log;
    the steps of a log with nothing broken are all kept."""
    from tests.mapping.test_topomap import build, fourier_features, headings_along, odometry

    xy = serpentine(10, 6, 0.1)
    yaw = headings_along(xy)
    odom = odometry(xy, yaw, seed=2, walk_deg=0.3)
    restarted = restart(odom, 30)
    desc = fourier_features(xy)
    intact = evaluate_map(build(desc, odom, yaw).positions, xy, step=0.1).disparity
    mapped = evaluate_map(build(desc, restarted, yaw).positions, xy, step=0.1).disparity
    dead = evaluate_map(restarted[:, :2], xy, step=0.1).disparity
    assert dead > 0.1
    assert mapped < max(2.0 * intact, 0.005)
    assert build(desc, restarted, yaw).pose_graph.broken_steps.tolist() == [30]
    assert build(desc, odom, yaw).pose_graph.broken_steps.size == 0


def test_an_odometry_that_restarts_within_a_gap_is_mapped_across_it():
    """The usual way a driver restarts: its odometry stops for a few frames (frames 28-31
    logged without it) and comes back from zero. The step across the gap is tested as one of
    a single period is, its turn against the Fourier phase summed over the gap's frames:
    the map is about the one of the log with the gap alone."""
    from tests.mapping.test_topomap import build, fourier_features, headings_along, odometry

    xy = serpentine(10, 6, 0.1)
    yaw = headings_along(xy)
    odom = odometry(xy, yaw, seed=2, walk_deg=0.3)
    restarted = restart(odom, 32)
    gap = range(28, 32)
    with_gap = [None if t in gap else odom[t] for t in range(len(odom))]
    broken = [None if t in gap else restarted[t] for t in range(len(odom))]
    desc = fourier_features(xy)
    intact = evaluate_map(build(desc, with_gap, yaw).positions, xy, step=0.1).disparity
    mapped = evaluate_map(build(desc, broken, yaw).positions, xy, step=0.1).disparity
    assert mapped < max(2.0 * intact, 0.005), (mapped, intact)


def test_frames_without_odometry_are_stepped_by_their_phase_turns():
    """The frames of an odometry gap across a row end (28-31: two 90-degree turns) are
    placed by the steps the panoramas give them (phase turn, the pace around, the odometry's
    way of turning), not by their closures alone: the whole map, the gap's frames included,
    as good as with every frame's odometry."""
    from tests.mapping.test_topomap import build, fourier_features, headings_along, odometry

    xy = serpentine(10, 6, 0.1)
    yaw = headings_along(xy)
    odom = odometry(xy, yaw, seed=2, walk_deg=0.3)
    desc = fourier_features(xy)
    with_gap = [None if 28 <= t < 32 else odom[t] for t in range(len(odom))]
    tmap = build(desc, with_gap, yaw)
    whole = evaluate_map(build(desc, odom, yaw).positions, xy, step=0.1).disparity
    gap = evaluate_map(tmap.positions, xy, step=0.1).disparity
    err = np.hypot(*(tmap.positions[28:32] - tmap.positions[27] - (xy[28:32] - xy[27])).T)
    assert gap < max(2.0 * whole, 0.001), (gap, whole)
    assert err.max() < 0.03, err
