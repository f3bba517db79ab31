"""Every descriptor through the real pipeline, and saved maps through the CLI."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import DATA
from tests.cli.test_process import appmap, read_matches

OFFICE = DATA / "office.mcap"
OFFICE_CATA = DATA / "office_catadioptric.mcap"


@pytest.mark.parametrize("descriptor, params, heading_tol", [
    ("fourier", [], 2.0),
    ("pca", ["--param", "rotations=64", "--param", "components=40"], 6.0),
    ("gist", [], 12.0),
])
def test_each_descriptor_localizes_catadioptric_against_panoramic(
        tmp_path: Path, descriptor: str, params: list[str], heading_tol: float) -> None:
    matches = tmp_path / "m.csv"
    out = appmap("process", OFFICE_CATA, "--map", OFFICE, "--descriptor", descriptor,
                 *params, "--matches", matches)
    assert out.returncode == 0, out.stderr
    rank1 = [r for r in read_matches(matches) if r["rank"] == "1"]
    right = [r for r in rank1 if r["map_time_ns"] == r["query_time_ns"]]
    assert len(right) >= 0.8 * len(rank1), out.stderr
    assert sum(abs(float(r["heading_deg"])) <= heading_tol for r in right) >= 0.9 * len(right)


def test_saved_map_round_trip_and_parameter_check(tmp_path: Path) -> None:
    saved = tmp_path / "office.map"
    out = appmap("process", OFFICE, "--save-map", saved)
    assert out.returncode == 0, out.stderr
    matches = tmp_path / "m.csv"
    out = appmap("process", OFFICE, "--map", saved, "--matches", matches)
    assert out.returncode == 0, out.stderr
    rank1 = [r for r in read_matches(matches) if r["rank"] == "1"]
    assert all(r["map_time_ns"] == r["query_time_ns"] for r in rank1) and len(rank1) == 48
    out = appmap("process", OFFICE, "--map", saved, "--param", "coefficients=8")
    assert out.returncode == 2, out.stderr  # bad usage: the flag contradicts the map
    assert "was made with --param coefficients=16" in out.stderr
    assert "Traceback" not in out.stderr


def test_saved_pca_map_keeps_its_basis_and_its_settings(tmp_path: Path) -> None:
    """A map saved with --descriptor pca and --param values localizes queries that repeat
    none of them (the map brings its own settings), or that repeat them."""
    saved = tmp_path / "pca.map"
    args = ["--descriptor", "pca", "--param", "rotations=32", "--param", "components=30"]
    assert appmap("process", OFFICE, *args, "--save-map", saved).returncode == 0
    for query_args in ([], args):
        matches = tmp_path / "m.csv"
        out = appmap("process", OFFICE, "--map", saved, *query_args, "--matches", matches)
        assert out.returncode == 0, out.stderr
        rank1 = [r for r in read_matches(matches) if r["rank"] == "1"]
        assert sum(r["map_time_ns"] == r["query_time_ns"] for r in rank1) == 48
    out = appmap("process", OFFICE, "--map", saved, "--descriptor", "fourier")
    assert out.returncode == 2 and "was made with --descriptor pca" in out.stderr


def test_route_on_a_saved_map(tmp_path: Path) -> None:
    saved = tmp_path / "office.map"
    assert appmap("process", OFFICE, "--save-map", saved).returncode == 0
    out = appmap("route", saved, "--from", "0", "--to", "47")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[0] == "node,time_ns,x,y"
    assert lines[1].startswith("0,") and lines[-1].startswith("47,")
    out = appmap("route", saved, "--from", "0", "--to", "4700")
    assert out.returncode == 1 and "neither a node index" in out.stderr
