"""The map on real (simulated-image) logs: the whole pipeline, Fourier signatures of the
homomorphic-filtered panoramas, drifting wheel odometry, ground truth.

Goals (issue 14): with odometry, Procrustes disparity <= 0.005 and 4-neighbour preservation
>= 0.95 on simulator grids, never worse than dead reckoning; appearance only, at least as
good as Isomap on the same descriptor distances. Reached on hall, office, the random walk
and kitchen (where the map keeps dead reckoning; docs/mapping.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from appmap.config import load_config
from appmap.mapping.quality import evaluate_map
from appmap.mapping.quality import typical_step
from appmap.process import run
from tests.conftest import DATA, ROOT
from recorders.sim.record import SimOptions, record_sim

OFFICE = DATA / "office.mcap"


def _quality(log: Path, use_odometry: bool):
    config = load_config(None, use_odometry=use_odometry)
    summary = run(log, config).summary
    truth = np.asarray(summary.truth_xy)
    step = typical_step(truth)
    xy = np.asarray(summary.node_xy)
    return (evaluate_map(xy, truth, step=step, allow_reflection=not use_odometry),
            truth, step, summary)


@pytest.fixture(scope="module")
def hall_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sim") / "hall.mcap"
    record_sim(SimOptions(set_name="hall"), path)
    return path


@pytest.mark.parametrize("log_name", ["office", "hall"])
def test_map_with_odometry_beats_dead_reckoning(log_name, hall_log):
    log = OFFICE if log_name == "office" else hall_log
    quality, truth, step, summary = _quality(log, True)
    # measured: hall 0.0008 / 1.000 (dead reckoning 0.0022); office 0.0005 / 1.000 (dead
    # reckoning 0.0084: its closures are verified by their ranges, the calibration's floor
    # learnt, while their headings, two steps apart, are not)
    assert quality.disparity <= 0.005
    assert quality.neighbours >= 0.95
    assert quality.scale == pytest.approx(1.0, abs=0.1)  # metres, from the odometry
    assert any("Procrustes disparity" in line for line in summary.lines)


def test_dead_reckoning_is_what_the_map_improves_on(hall_log):
    """Where closures can be verified (hall; office by their ranges) the map is better than
    the odometry."""
    from appmap.log.replay import Replay
    for log, floor in ((OFFICE, 0.005), (hall_log, 0.0015)):
        replay = Replay(log)
        odom = np.array([f.odom.xy for f in replay])
        truth = np.array([(f.truth.x, f.truth.y) for f in replay])
        dead = evaluate_map(odom, truth, step=typical_step(truth), allow_reflection=False)
        assert dead.disparity > floor  # the drift the map has to correct is there
        mapped, _, _, _ = _quality(log, True)
        assert mapped.disparity < dead.disparity


def _mapped_and_dead_reckoning(log):
    """Map quality with odometry and that of the log's odometry alone."""
    from appmap.log.replay import Replay
    replay = Replay(log)
    odom = np.array([f.odom.xy for f in replay])
    truth = np.array([(f.truth.x, f.truth.y) for f in replay])
    dead = evaluate_map(odom, truth, step=typical_step(truth), allow_reflection=False)
    return _quality(log, True)[0], dead


def test_map_with_odometry_beats_dead_reckoning_on_a_random_walk(tmp_path):
    """Revisits off the grid: loop closures a fraction of a step long, below anything the
    distance-to-metres calibration learnt (docs/mapping.md). Before the loop-closure floor
    was fitted with the heading bias their rest lengths were too long and the map ended
    worse than its own odometry (0.0025 / 0.803 against 0.0009 / 0.969)."""
    log = tmp_path / "hall_random.mcap"
    record_sim(SimOptions(set_name="hall", trajectory="random", frames=400), log)
    quality, dead = _mapped_and_dead_reckoning(log)
    # measured: map 0.0003 / 0.989, dead reckoning 0.0009 / 0.969
    assert quality.disparity <= 0.005 and quality.neighbours >= 0.95
    assert quality.disparity < dead.disparity
    assert quality.neighbours > dead.neighbours


def test_map_with_odometry_is_no_worse_where_descriptors_saturate(tmp_path):
    """kitchen: one-step descriptor distances vary 180-710 along the drive and saturate within
    a step. The former map's fitted curves once ended at 0.0053 / 0.993 here, worse than dead
    reckoning; the pose graph verifies its closures and keeps none it cannot."""
    log = tmp_path / "kitchen.mcap"
    record_sim(SimOptions(set_name="kitchen"), log)
    quality, dead = _mapped_and_dead_reckoning(log)
    # measured: map 0.0022 / 1.000, dead reckoning 0.0022 / 1.000: kitchen's headings two
    # steps apart or more are no measurement (median errors of 20-75 deg), its ranges alias
    # (the frames within one step's descriptor distance are three steps apart in median), so
    # no closure is verified and the map is the odometry; the former map's 0.0018 came from
    # fitting the simulator's heading bias
    assert quality.disparity <= 0.005 and quality.neighbours >= 0.95
    assert quality.disparity <= dead.disparity + 1e-9


def test_appearance_only_map_is_finite_and_connected(hall_log):
    quality, _, _, summary = _quality(hall_log, False)
    assert np.all(np.isfinite(summary.node_xy))
    # a drive: mapped by its visual odometry (appmap.mapping.visual), measured 0.0002 /
    # 1.000; the appearance layout (order_prior = false) 0.037 / 0.923 (Isomap of the
    # adaptive graph refined by local stress; Isomap alone 0.050 / 0.811; scikit-learn's
    # Isomap k = 8 on the same descriptors 0.141 / 0.745)
    assert summary.map_edges > 0 and quality.disparity < 0.005
    assert quality.disparity < 0.05
    assert quality.neighbours > 0.85


def test_the_seeds_own_map_is_one_config_file_away(hall_log):
    """configs/seed_map.toml gives the seed's incremental map as published; on hall it is
    well behind the default map (measured 0.15 / 0.72 against 0.042 / 0.90)."""
    seed_file = ROOT / "configs" / "seed_map.toml"
    config = load_config(seed_file)
    assert config.map.method == "seed" and config.map.seed.k == 8
    assert config.map.seed.global_period == 0 and config.map.seed.local.damping == 1.0
    summary = run(hall_log, config).summary
    truth = np.asarray(summary.truth_xy)
    seed = evaluate_map(np.asarray(summary.node_xy), truth, step=typical_step(truth))
    default, _, _, _ = _quality(hall_log, False)
    assert np.all(np.isfinite(summary.node_xy))
    assert default.disparity < 0.5 * seed.disparity
    assert default.neighbours > seed.neighbours
