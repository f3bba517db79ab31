"""Visual odometry for maps without wheel odometry (appmap.mapping.visual): a drive mapped by
its turns, an image set in no order left to the appearance layout."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from appmap.config import load_config
from appmap.log.replay import Replay
from appmap.log.writer import LogWriter
from appmap.image.camera import METADATA_NAME
from appmap.mapping.quality import evaluate_map, typical_step
from appmap.mapping.visual import VisualOdometry, is_drive
from appmap.process import run
from recorders.sim.record import SimOptions, record_sim
from tests.synthetic import position_features, serpentine


def test_a_drive_is_told_from_an_image_set_in_no_order():
    xy = serpentine(12, 8, 0.1)
    desc = position_features(xy, d=256, sigma_m=0.3, noise=0.002)
    assert is_drive(desc[:64], 12)
    order = np.random.default_rng(3).permutation(len(xy))
    assert not is_drive(desc[order][:64], 12)
    assert not is_drive(desc[:2], 12)          # too few frames to tell


def test_the_turns_are_integrated_and_a_break_starts_a_chain():
    """A square of side 2 whose frames face the way they came (the parallax of every step
    straight ahead: ``(a, b) = g (1, 0)``, ``g < 0``): the steps follow the turns after them."""
    vo = VisualOdometry()
    ahead = np.array([-0.05, 0.0])
    poses = [vo.step(0, None)]                   # the first frame: the origin
    for t, turn in enumerate([0.0, math.pi / 2] * 4, start=1):
        poses.append(vo.step(t * 100, turn, ahead))
    assert poses[0].xy.tolist() == [0.0, 0.0]
    assert [round(v, 9) for v in poses[2].xy] == [1.0, 1.0]
    end = poses[-1]
    assert abs(end.x) < 1e-9 and abs(end.y) < 1e-9 and abs(end.yaw_rad) < 1e-9
    assert vo.consecutive(900) and vo.consecutive(900 + 500)   # lost frames: a step yet
    assert not vo.consecutive(800)                               # no later than the last
    broken = vo.step(900, None)                  # no turn: the chain breaks
    assert vo.broke and broken.xy.tolist() == pytest.approx([0.0, 0.0], abs=1e-9)  # left off
    after = vo.step(1000, 0.0)                   # and goes on from there
    assert not vo.broke and after.xy.tolist() == pytest.approx([1.0, 0.0])


def test_the_parallax_tells_when_in_the_turn_the_robot_moved():
    """Frames that face the way they go next (each step's parallax points the way the frame
    before faced): after one vote the steps go along the heading before each turn."""
    vo = VisualOdometry()
    vo.step(0, None)
    turn = math.pi / 2
    # the step was along the heading before the turn: at -turn in the frame's own terms
    before = -0.05 * np.array([math.cos(-turn), -math.sin(-turn)])
    p = vo.step(100, turn, before)
    assert p.xy.tolist() == pytest.approx([1.0, 0.0]) and p.yaw_rad == pytest.approx(turn)
    p = vo.step(200, 0.0, before)                # no turn: no vote, the same phase
    assert p.xy.tolist() == pytest.approx([1.0, 1.0])


def _quality(result):
    truth = np.asarray(result.summary.truth_xy)
    return evaluate_map(result.summary.node_xy, truth, step=typical_step(truth),
                        allow_reflection=True)


@pytest.fixture(scope="module")
def route_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sim") / "route.mcap"
    record_sim(SimOptions(set_name="corridor2", trajectory="route", frames=160,
                          scene_seed=0), path)
    return path


def test_a_drive_without_odometry_is_mapped_by_its_turns(route_log, tmp_path):
    """A route driven once, no wheel odometry used: the map follows the drive's turns (the
    pose graph over visual steps), where the appearance layout straightens it; a log without
    odometry maps the same as --no-odometry."""
    visual = run(route_log, load_config(None, use_odometry=False))
    assert visual.pipeline.visual is not None and visual.pipeline.map.mode == "posegraph"
    config = load_config(None, use_odometry=False)
    layout_config = dataclasses.replace(config, map=dataclasses.replace(
        config.map, appearance=dataclasses.replace(config.map.appearance, order_prior=False)))
    layout = run(route_log, layout_config)
    assert layout.pipeline.visual is None and layout.pipeline.map.mode == "appearance"
    q_visual, q_layout = _quality(visual), _quality(layout)
    assert q_visual.disparity < 0.01
    assert q_visual.disparity < 0.5 * q_layout.disparity
    # the same log without its odometry
    bare = tmp_path / "bare.mcap"
    replay = Replay(route_log)
    with LogWriter(bare) as w:
        w.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for frame in replay:
            w.write_image(frame.stamp_ns, np.asarray(frame.image))
            w.write_truth(frame.stamp_ns, frame.truth)
    without = run(bare, load_config())
    np.testing.assert_array_equal(without.summary.node_xy, visual.summary.node_xy)


def test_frames_in_no_order_keep_the_appearance_layout(tmp_path):
    """A grid's frames written in random order: no drive, so no visual odometry."""
    grid = tmp_path / "grid.mcap"
    record_sim(SimOptions(set_name="hall", scene_seed=0), grid)
    replay = Replay(grid)
    frames = list(replay)
    order = np.random.default_rng(5).permutation(len(frames))
    shuffled = tmp_path / "shuffled.mcap"
    with LogWriter(shuffled) as w:
        w.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for i, k in enumerate(order):
            stamp = frames[0].stamp_ns + i * (frames[1].stamp_ns - frames[0].stamp_ns)
            w.write_image(stamp, np.asarray(frames[k].image))
            w.write_truth(stamp, frames[k].truth)
    result = run(shuffled, load_config(None, use_odometry=False))
    assert result.pipeline.visual is None and result.pipeline.map.mode == "appearance"


def test_a_stop_barely_moves_the_pose():
    """Frames whose parallax is far below the drive's typical step's (the robot stood still,
    the parallax is noise) count as a fraction of a step."""
    vo = VisualOdometry()
    vo.step(0, None)
    moving, still = np.array([-0.05, 0.0]), np.array([-0.0002, 0.0001])
    for t in range(1, 11):
        p = vo.step(t * 100, 0.0, moving)
    assert p.x == pytest.approx(10.0)
    for t in range(11, 41):                      # 30 frames standing still
        p = vo.step(t * 100, 0.0, still)
    assert p.x - 10.0 < 30 * 0.1                 # not 30 steps
    p = vo.step(4100, 0.0, moving)               # moving again: whole steps
    assert vo.step(4200, 0.0, moving).x - p.x == pytest.approx(1.0)


def test_dropped_frames_count_as_the_time_they_took():
    """A steady camera that lost frames: a gap of n frame periods is n steps at the drive's
    pace, as far as the parallax shows the robot moved (no farther than one step where it
    shows one: frames that stopped coming while the robot stood)."""
    vo = VisualOdometry()
    vo.step(0, None)
    moving = np.array([-0.05, 0.0])
    for t in range(1, 11):
        p = vo.step(t * 100, 0.0, moving)
    assert vo.consecutive(1000 + 300)
    p = vo.step(1300, 0.0, 3 * moving)             # two frames lost: three periods, three steps
    assert p.x == pytest.approx(13.0)
    p = vo.step(1700, 0.0, moving)                 # four periods, the parallax of one step
    assert p.x == pytest.approx(14.0)
    p = vo.step(1800, 0.0, moving)                 # and on at the pace
    assert p.x == pytest.approx(15.0)


@pytest.mark.parametrize("lost", [(12, 13), tuple(range(12, 18))])
def test_a_drive_that_lost_frames_is_mapped_as_one(route_log, tmp_path, lost):
    """The route with two (six) frames in every 25 lost, their stamps missing: one chain, mapped
    about as well as the whole drive. (Where the neighbour test per period matters, b-route
    after six lost frames, is measured by ``benchmarks/eval_lost_frames.py``: this simulated
    route keeps one chain either way.)"""
    replay = Replay(route_log)
    frames = list(replay)
    lossy = tmp_path / "lossy.mcap"
    with LogWriter(lossy) as w:
        w.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for i, frame in enumerate(frames):
            if i % 25 in lost:
                continue
            w.write_image(frame.stamp_ns, np.asarray(frame.image))
            w.write_truth(frame.stamp_ns, frame.truth)
    whole = run(route_log, load_config(None, use_odometry=False))
    lost = run(lossy, load_config(None, use_odometry=False))
    graph = lost.pipeline.map.pose_graph
    chains = np.flatnonzero(graph._chain[: graph.n] == np.arange(graph.n))
    assert chains.tolist() == [0]
    assert _quality(lost).disparity < max(2.0 * _quality(whole).disparity, 0.002)
