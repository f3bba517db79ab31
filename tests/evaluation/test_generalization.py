"""The generalization study: perturbations as real logs, and the margin over the plain reference."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from appmap.image.camera import CameraModel
from appmap.errors import ConfigError
from appmap.evaluation.generalization import run_generalization, score_rank1
from appmap.evaluation.perturb import parse_perturbation, perturb_frame, perturb_log
from appmap.log.replay import Replay
from tests.conftest import DATA



def test_perturbed_frames_move_as_named() -> None:
    camera = CameraModel.panoramic(56, 256, -35.0, 35.0)
    image = np.zeros((56, 256), np.float32)
    image[20] = 1.0  # one bright row
    rng = np.random.default_rng(0)
    down = perturb_frame(image, camera, parse_perturbation("row-offset=1"), rng)
    assert int(np.argmax(down[:, 0])) == 21
    pitch = 70.0 / 55
    up = perturb_frame(image, camera, parse_perturbation(f"elevation={-2 * pitch}"), rng)
    assert int(np.argmax(up[:, 0])) == 18
    column = np.zeros((56, 256), np.float32)
    column[:, 100] = 1.0
    right = perturb_frame(column, camera, parse_perturbation("column-offset=0.5"), rng)
    assert right[0, 100] == pytest.approx(right[0, 101], abs=0.05)  # half way between
    bright = perturb_frame(np.full((56, 256), 0.6, np.float32), camera,
                           parse_perturbation("exposure=2"), rng)
    assert float(bright.max()) == 1.0  # clipped at full scale
    small = perturb_frame(image, camera, parse_perturbation("resolution=25x120"), rng)
    assert small.shape == (25, 120)
    with pytest.raises(ConfigError, match="KIND=VALUE"):
        parse_perturbation("blur")
    with pytest.raises(ConfigError, match="unknown perturbation"):
        parse_perturbation("smear=2")


def test_perturbed_logs_keep_stamps_and_poses_and_change_the_record(tmp_path: Path) -> None:
    source = DATA / "office_catadioptric.mcap"
    out = perturb_log(source, tmp_path / "centre.mcap", parse_perturbation("mirror-centre=2"))
    a, b = Replay(source), Replay(out)
    assert b.camera.center_x == a.camera.center_x + 2 and b.camera.center_y == a.camera.center_y - 2
    frames_a, frames_b = list(a), list(b)
    assert [f.stamp_ns for f in frames_a] == [f.stamp_ns for f in frames_b]
    def poses(frames, kind):  # yaw goes through a quaternion: equal to the last bits
        return np.array([[p.x, p.y, p.yaw_rad] for p in (getattr(f, kind) for f in frames)])
    for kind in ("truth", "odom"):
        np.testing.assert_allclose(poses(frames_b, kind), poses(frames_a, kind), atol=1e-12)
    np.testing.assert_array_equal(frames_a[0].image, frames_b[0].image)  # only the record moved
    res = perturb_log(DATA / "office.mcap", tmp_path / "res.mcap",
                      parse_perturbation("resolution=25x120"))
    assert Replay(res).camera.image_shape == (25, 120)
    assert next(iter(Replay(res))).image.shape[:2] == (25, 120)
    with pytest.raises(ConfigError, match="does not apply"):
        perturb_log(DATA / "office.mcap", tmp_path / "x.mcap", parse_perturbation("mirror-radii=3"))


def test_score_rank1_counts_ties_within_a_millimetre_and_good_headings() -> None:
    nodes = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.5], [0.2, 0.0, 0.0], [np.nan] * 3])
    queries = np.array([[0.05, 0.0, 0.1], [0.16, 0.0, 1.0], [0.2, 0.0, 0.0]])
    rank1 = np.array([1, 1, 3])
    heading = np.array([0.1 - 0.5, 0.3, 0.0])
    score = score_rank1(nodes, queries, rank1, heading, ["a", "b", "a"])
    # query 0 is equally near nodes 0 and 1 (a tie): correct, heading exact; query 1's nearest
    # is node 2; query 2 matched a node without truth
    assert (score.queries, score.correct, score.heading_good) == (3, 1, 1)
    assert score.by_label == (("a", 2, 1), ("b", 1, 0))
    assert score.recall == pytest.approx(1 / 3) and score.heading_share == 1.0


def test_perturbation_suite_keeps_a_margin_over_the_plain_reference(tmp_path: Path) -> None:
    """The issue's discipline on a small set: calibration errors, imaging and another camera,
    each no worse than the plain reference less 0.02, measured in the same run."""
    config = tmp_path / "small.toml"
    config.write_text(f"""
[generalization]
cache = "{tmp_path / 'cache'}"
report = "report.md"

[generalization.sim]
sets = ["office"]
lightings = ["day", "dim"]
queries = 30

[generalization.perturb]
sets = ["office"]
queries = 30
panoramic = ["row-offset=0.5", "elevation=2", "blur=1.5", "jpeg=50", "exposure=2",
             "resolution=25x120"]
catadioptric = ["mirror-centre=2", "mirror-radii=-3"]

[[generalization.logs]]
name = "not here"
map = "missing.mcap"
query = "missing-too.mcap"
""")
    summary = run_generalization(config, tmp_path / "out", workers=1)
    results = summary.results
    assert len(results) == 4 + 6 * 2 + 2
    assert len(summary.skipped) == 1 and "not here" in summary.skipped[0]
    for r in results:
        assert r.appmap.queries == 30 and r.plain.queries == 30
        assert r.appmap.recall >= r.plain.recall - 0.02, (r.case.condition, r.appmap, r.plain)
        assert r.appmap.recall >= 0.75, r.case.condition
    # where the plain reference breaks (exposure, another camera), appmap holds
    cross = [r for r in results if r.case.condition.startswith("catadioptric query")]
    assert all(r.appmap.recall - r.plain.recall >= 0.1 for r in cross)
    report = (tmp_path / "report.md").read_text()
    assert report == (tmp_path / "out" / "generalization.md").read_text()
    assert report.count("| office (seed 0) |") == len(results)
    doc = json.loads((tmp_path / "out" / "results.json").read_text())
    assert len(doc["results"]) == len(results)
    assert all(math.isfinite(r["appmap"]["recall"]) for r in doc["results"])
