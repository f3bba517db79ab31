"""What a new user meets (issue 17): the README's own examples, the exit-status contract,
messages that name flags, outputs, seeds and help. Real commands on small real logs."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from appmap.image.camera import METADATA_NAME
from appmap.log.replay import Replay
from appmap.log.writer import LogWriter
from tests.conftest import DATA

OFFICE = DATA / "office.mcap"
ROOT = Path(__file__).resolve().parents[2]
# this checkout's code also from another working directory (a relative PYTHONPATH would not)
ENV = {**os.environ, "CI": "1",
       "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}


def appmap(*args: object, umask: int | None = None, timeout: float = 300,
           cwd: Path | None = None) -> subprocess.CompletedProcess:
    preexec = (lambda: os.umask(umask)) if umask is not None else None
    return subprocess.run([sys.executable, "-m", "appmap", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=ENV,
                          preexec_fn=preexec, cwd=cwd)


def frames_folder(folder: Path, n: int = 10) -> Path:
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        assert cv2.imwrite(str(folder / f"f_{i:03d}.png"),
                           (rng.random((32, 128)) * 255).astype(np.uint8))
    return folder


CAMERA_FLAGS = ("--projection", "panoramic", "--elevation-min", "-45", "--elevation-max", "25",
                "--fps", "10")


# ------------------------------------------------------------------ 1: the README's CSV example

def test_odometry_csv_with_times_from_zero_is_aligned_to_the_first_frame(tmp_path: Path) -> None:
    """`record camera 'frames/*.png' --odometry csv:odom.csv`: frames carry the recording
    time, the CSV counts from 0; every frame gets odometry (auto), -v after the subcommand
    says how the times were taken; --odometry-times epoch refuses the CSV with exit 1."""
    frames_folder(tmp_path / "frames")
    (tmp_path / "odom.csv").write_text(
        "time,x,y,yaw\n" + "".join(f"{0.1 * k:.1f},{0.01 * k:.2f},0,0\n" for k in range(20)))
    out = appmap("record", "camera", "frames/*.png", *CAMERA_FLAGS, "--odometry",
                 "csv:odom.csv", "-o", "cam.mcap", "-v", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "10 frames, 10 odometry poses" in out.stdout
    assert "taken as counted from the first frame" in out.stderr
    frames = list(Replay(tmp_path / "cam.mcap"))
    assert all(f.odom is not None for f in frames)
    assert frames[5].odom.x == pytest.approx(0.05, abs=1e-6)
    out = appmap("record", "camera", "frames/*.png", *CAMERA_FLAGS, "--odometry",
                 "csv:odom.csv", "--odometry-times", "epoch", "-o", "epoch.mcap", cwd=tmp_path)
    assert out.returncode == 1
    assert "has no odometry" in out.stderr and "--odometry-times relative" in out.stderr
    assert "Traceback" not in out.stderr


# ------------------------------------------------------------------ 5: one no-odometry rule

def test_a_log_without_odometry_maps_as_no_odometry_says(tmp_path: Path) -> None:
    """A log with no odometry topic (a camera recording, an import) gives the same map and
    summary as the same frames with --no-odometry."""
    bare = tmp_path / "bare.mcap"
    replay = Replay(OFFICE)
    with LogWriter(bare) as writer:
        writer.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for frame in replay:
            writer.write_image(frame.stamp_ns, frame.image)
            writer.write_truth(frame.stamp_ns, frame.truth)
    runs = []
    for log, flags in ((bare, ()), (OFFICE, ("--no-odometry",))):
        nodes = tmp_path / f"{log.stem}.csv"
        out = appmap("process", log, *flags, "--nodes", nodes)
        assert out.returncode == 0, out.stderr
        runs.append((out.stdout, nodes.read_text()))
    assert runs[0] == runs[1]
    assert "after scaling" in runs[0][0]  # summarised as an appearance-only map


# ------------------------------------------------------------------ 6: maps that are not maps

def test_route_and_map_refuse_other_files_in_one_line(tmp_path: Path) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("not a map\n")
    for args, said in ((("route", notes, "--from", "0", "--to", "1"), "not a saved appmap map"),
                       (("route", OFFICE, "--from", "0", "--to", "1"),
                        "an MCAP log, not a saved map"),
                       (("process", OFFICE, "--map", notes),
                        "neither an MCAP log nor a saved map")):
        out = appmap(*args)
        assert out.returncode == 1, out.stderr
        assert said in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
        assert "pickle" not in out.stderr


# ------------------------------------------------------------------ 7: bad usage exits 2

@pytest.mark.parametrize("args, flag", [
    (("record", "sim", "--set", "nowhere", "-o", "x.mcap"), "--set"),
    (("record", "sim", "--set", "office", "--lighting", "noon", "-o", "x.mcap"), "--lighting"),
    (("process", OFFICE, "--filter", "sepia"), "--filter"),
    (("process", OFFICE, "--param", "colour=1"), "--param"),
    (("process", OFFICE, "--descriptor", "sift"), "--descriptor"),
    (("record", "folder", "frames", "-o", "x.mcap"), "--elevation-min"),
    (("record", "folder", "frames", "--elevation-min", "30", "--elevation-max", "10", "-o",
      "x.mcap"), "--elevation-min"),
    (("record", "bob", "frames", "-o", "x.mcap"), "--elevation-min"),
    (("record", "bielefeld", "x.db", "--unit-m", "-1", "-o", "x.mcap"), "--unit-m"),
])
def test_bad_values_are_bad_usage(tmp_path: Path, args: tuple, flag: str) -> None:
    frames_folder(tmp_path / "frames", 2)
    out = appmap(*args, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert flag in out.stderr and "Traceback" not in out.stderr


# ------------------------------------------------------------------ 9, 10, 11: outputs

def test_summary_on_stdout_outputs_follow_the_umask_and_v_after_the_command(
        tmp_path: Path) -> None:
    outputs = [tmp_path / "m.csv", tmp_path / "n.csv", tmp_path / "o.map"]
    out = appmap("process", OFFICE, "-v", "--matches", outputs[0], "--nodes", outputs[1],
                 "--save-map", outputs[2], umask=0o022)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("frames: 48 used, 0 skipped")
    assert "frames:" not in out.stderr
    for path in outputs:
        assert stat.S_IMODE(path.stat().st_mode) == 0o644, path
    # building a map, frames match earlier nodes a step away: no heading "error" verdict
    assert "within 2 deg" not in out.stdout and "parallax" in out.stdout
    out = appmap("process", OFFICE, "--map", outputs[2], "--nodes", outputs[1], umask=0o077)
    assert out.returncode == 0 and stat.S_IMODE(outputs[1].stat().st_mode) == 0o600
    assert "within 2 deg" in out.stdout  # against a map, headings are judged


def test_sim_seed_is_the_noise_and_scene_seed_the_room(tmp_path: Path) -> None:
    common = ("record", "sim", "--set", "office", "--rows", "8", "--cols", "32", "--noise",
              "0", "--no-progress")
    logs = {}
    for name, flags in (("a", ("--seed", "0")), ("b", ("--seed", "1")),
                        ("c", ("--seed", "0", "--scene-seed", "1"))):
        logs[name] = tmp_path / f"{name}.mcap"
        out = appmap(*common, *flags, "-o", logs[name])
        assert out.returncode == 0, out.stderr
        assert out.stdout.startswith(f"wrote {logs[name]}: 48 frames")
    a, b, c = (list(Replay(logs[k])) for k in "abc")
    assert all((x.image == y.image).all() for x, y in zip(a, b))  # same room, same poses
    assert any(x.odom != y.odom for x, y in zip(a, b))            # other odometry noise
    assert not all((x.image == z.image).all() for x, z in zip(a, c))  # another room


def test_sim_reports_progress() -> None:
    from recorders.sim.record import SimOptions, record_sim
    calls: list[tuple[int, int]] = []
    import tempfile
    with tempfile.TemporaryDirectory() as folder:
        record_sim(SimOptions("office", rows=8, cols=32, noise=0.0), Path(folder) / "s.mcap",
                   progress=lambda done, total: calls.append((done, total)))
    assert calls == [(i, 48) for i in range(1, 49)]


# ------------------------------------------------------------------ 12: help

@pytest.mark.parametrize("args, said", [
    (("record", "sim"), ["night", "lamps-off", "--scene-seed", "Noise seed", "azimuth"]),
    (("record", "camera"), ["time_ns", "seconds", "--odometry-times", "radians"]),
    (("record", "bielefeld"), ["vertRes", "horizon", "centimetres"]),
    (("record", "bob"), ["[mm]", "millimetres", "--camera FILE"]),
    (("process",), ["heading_deg", "bag folder", "night"]),
])
def test_help_says_what_values_mean(args: tuple, said: list[str]) -> None:
    out = appmap(*args, "--help")
    assert out.returncode == 0
    text = " ".join(out.stdout.split())
    missing = [s for s in said if s not in text]
    assert not missing, missing


# ------------------------------------------------------------------ 13: the README stands alone

def test_the_readme_links_only_what_a_clone_has() -> None:
    import re
    text = (ROOT / "README.md").read_text()
    assert "../shared" not in text
    links = re.findall(r"\]\(([^)#]+)\)", text) + re.findall(r"`(docs/[\w./-]+\.md)`", text)
    local = [link for link in links if "://" not in link]
    assert "docs/conventions.md" in local
    missing = [link for link in local if not (ROOT / link).exists()]
    assert not missing, missing
    assert "venv" in text  # a plain pip install needs a virtual environment on most systems
    conventions = (ROOT / "docs" / "conventions.md").read_text()
    for needed in ("appmap.camera", "elevation_max_deg", "centre", "time_ns,x,y",
                   "query_time_ns,rank,map_time_ns,distance,heading_deg", "Exit status",
                   "metadata.yaml", "stamp_s x y z qx qy qz qw"):
        assert needed in conventions, needed


def test_a_map_made_otherwise_names_only_what_differs() -> None:
    from appmap.config import load_config
    from appmap.errors import MapFileError
    from appmap.process import check_compatible
    made = load_config().identity()
    wanted = load_config(descriptor_params={"coefficients": 8}).identity()
    with pytest.raises(MapFileError) as caught:
        check_compatible(made, wanted, "office.map")
    message = str(caught.value)
    assert "descriptor_params.coefficients: map 16, query 8" in message
    assert "heading_grid" not in message  # not the whole parameter table
    check_compatible(made, load_config().identity(), "office.map")  # the same: no error
