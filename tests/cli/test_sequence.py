"""``appmap process --sequence``: the sequence filter through the command line, its matches,
its trajectory (TUM) and its belief in the recording."""

from __future__ import annotations

import csv
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from appmap.log.replay import Replay
from appmap.mapping.quality import align_similarity
from appmap.trajectory import read_tum
from appmap.viz.viewer import rerun_binary
from tests.cli.test_process import OFFICE, appmap

FRAMES = 60


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    """A loop through the office (heading along travel, odometry with drift)."""
    path = tmp_path_factory.mktemp("drive") / "office_loop.mcap"
    out = appmap("record", "sim", "--set", "office", "--trajectory", "loop", "--frames",
                 str(FRAMES), "-o", path)
    assert out.returncode == 0, out.stderr
    return path


@pytest.fixture(scope="module")
def filtered(drive: Path, tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out_dir = tmp_path_factory.mktemp("filtered")
    out = appmap("process", drive, "--map", OFFICE, "--sequence", "--matches",
                 out_dir / "m.csv", "--trajectory", out_dir / "t.tum", "--rrd", out_dir / "r.rrd")
    assert out.returncode == 0, out.stderr
    return out_dir, out


def test_matches_rank_every_frame_by_posterior(filtered) -> None:
    out_dir, out = filtered
    with (out_dir / "m.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    stamps = sorted({int(r["query_time_ns"]) for r in rows})
    assert len(stamps) == FRAMES  # every frame answered
    for stamp in stamps:
        ranks = [int(r["rank"]) for r in rows if int(r["query_time_ns"]) == stamp]
        assert ranks == [1, 2, 3]
    lines = out.stdout.splitlines()
    assert any(line.startswith("sequence filter: recall of the truly nearest node: @1")
               for line in lines), out.stdout
    assert any(line.startswith("single frames: recall") for line in lines), out.stdout
    assert f"sequence: every one of {FRAMES} frames answered" in out.stdout


def test_trajectory_is_the_drive_in_the_map_frame(filtered, drive: Path) -> None:
    """The filtered poses, brought into the true frame by the transform that takes the map's
    nodes onto their ground truth (the office map was built with odometry: a rotation and a
    translation), follow the drive's true poses."""
    out_dir, _ = filtered
    nodes_csv = out_dir / "nodes.csv"
    out = appmap("process", OFFICE, "--nodes", nodes_csv)
    assert out.returncode == 0, out.stderr
    with nodes_csv.open() as fh:
        nodes = {int(r["time_ns"]): (float(r["x"]), float(r["y"])) for r in csv.DictReader(fh)}
    node_truth = {f.stamp_ns: f.truth for f in Replay(OFFICE)}
    stamps = sorted(nodes)
    _, scale, rot, shift = align_similarity(
        np.array([nodes[s] for s in stamps]),
        np.array([(node_truth[s].x, node_truth[s].y) for s in stamps]), allow_reflection=False)
    turn = math.atan2(rot[1, 0], rot[0, 0])

    stamps, tum = read_tum(out_dir / "t.tum")
    poses = list(zip(stamps.tolist(), tum))
    truth = {f.stamp_ns: f.truth for f in Replay(drive)}
    assert [stamp for stamp, _ in poses] == sorted(truth)  # the frames' stamps, exactly
    xy = scale * np.array([(p.x, p.y) for _, p in poses]) @ rot.T + shift
    err = [math.hypot(x - truth[s].x, y - truth[s].y) for (s, _), (x, y) in zip(poses, xy)]
    yaw = [abs(math.remainder(p.yaw_rad + turn - truth[s].yaw_rad, 2 * math.pi))
           for s, p in poses]
    assert np.median(err) < 0.25, np.median(err)
    # the nodes' headings are the map's (odometry yaw, bias-corrected), whose residual drift no
    # single rotation removes: a few degrees
    assert np.degrees(np.median(yaw)) < 10.0, np.degrees(np.median(yaw))


def test_recording_shows_belief_pose_and_single_frame_match(filtered) -> None:
    out_dir, _ = filtered
    rrd = out_dir / "r.rrd"
    rows: dict[str, int] = {}
    sizes = []
    for chunk in RrdReader(rrd).store().stream():
        entity = str(chunk.entity_path)
        rows[entity] = rows.get(entity, 0) + chunk.num_rows
        if entity == "/map/belief":
            batch = chunk.to_record_batch()
            sizes += [len(r) for r in batch.column("Points3D:radii").to_pylist() if r]
    for entity in ("/map/belief", "/map/pose", "/map/single"):
        assert rows.get(entity) == FRAMES, (entity, rows.get(entity))
    # one more: the last frame's candidates again on the final map
    assert rows.get("/map/candidates") == FRAMES + 1, rows.get("/map/candidates")
    assert max(sizes) > 1  # the belief is drawn over several nodes, not only the best one
    out = subprocess.run([rerun_binary(), "rrd", "verify", str(rrd)], capture_output=True,
                         text=True, timeout=120, env={"CI": "1", "PATH": "/usr/bin:/bin"},
                         check=False)
    assert out.returncode == 0, out.stdout + out.stderr


def test_smoother_answers_every_frame(drive: Path, tmp_path: Path) -> None:
    out = appmap("process", drive, "--map", OFFICE, "--sequence", "smooth", "--matches",
                 tmp_path / "m.csv")
    assert out.returncode == 0, out.stderr
    assert "sequence smoother: recall" in out.stdout
    with (tmp_path / "m.csv").open() as fh:
        assert len({r["query_time_ns"] for r in csv.DictReader(fh)}) == FRAMES


@pytest.mark.parametrize("flag", [["--sequence"], ["--trajectory", "t.tum"],
                                  ["--sequence", "viterbi"]])
def test_sequence_without_a_map_or_bad_mode_is_bad_usage(drive: Path, flag: list[str]) -> None:
    args = ["process", drive, *flag]
    if flag[-1] == "viterbi":
        args += ["--map", OFFICE]
    out = appmap(*args)
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    assert "--map" in out.stderr or "viterbi" in out.stderr


def test_evo_reads_the_trajectory_and_gives_its_error(filtered, drive: Path) -> None:
    """evo_ape on the --trajectory of the localization run against the drive's exported truth:
    evo reads both files and, aligned (the map frame is the odometry's), finds the filtered
    poses within a fraction of the 50 cm grid of the truth."""
    from tests.cli.test_export_truth import evo_ape
    out_dir, _ = filtered
    truth = out_dir / "truth.tum"
    out = appmap("export-truth", drive, "-o", truth)
    assert out.returncode == 0, out.stderr
    rmse = evo_ape(truth, out_dir / "t.tum", "-a", home=out_dir)
    assert 0.0 < rmse < 0.3, rmse
