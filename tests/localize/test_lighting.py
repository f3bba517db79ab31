"""The illumination filter chosen from the query log itself (appmap.localize.lighting), on real
simulator logs through the real command line: a night query against a daylight map is
localized with the night filter, a day query with the default contrast filter, and a filter the
user names is kept."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from appmap.evaluation.generalization import _filters
from appmap.localize.lighting import CANDIDATES, choose_filter
from appmap.log.replay import Replay
from recorders.sim.record import SimOptions, record_sim

ENV = {**os.environ, "CI": "1"}


@pytest.fixture(scope="module")
def hall(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("lighting")
    logs = {"map": root / "map.mcap", "night": root / "night.mcap", "day": root / "day.mcap"}
    record_sim(SimOptions(set_name="hall"), logs["map"])
    record_sim(SimOptions(set_name="hall", trajectory="random", frames=40, lighting="night"),
               logs["night"])
    record_sim(SimOptions(set_name="hall", trajectory="random", frames=40, seed=3, scene_seed=0),
               logs["day"])
    return logs


def appmap(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "appmap", *map(str, args)], capture_output=True,
                          text=True, timeout=300, env=ENV)


def truth(path: Path) -> dict[int, tuple[float, float]]:
    """Each frame's true position, by its stamp (the log's ground truth as the replay pairs it)."""
    return {f.stamp_ns: (f.truth.x, f.truth.y) for f in Replay(path)}


def recall_at_1(matches: Path, map_log: Path, query_log: Path) -> float:
    """Share of queries whose rank-1 node is the map node nearest to their true position."""
    nodes, queries = truth(map_log), truth(query_log)
    stamps = np.array(sorted(nodes))
    xy = np.array([nodes[s] for s in stamps])
    with matches.open() as fh:
        rank1 = {int(r["query_time_ns"]): int(r["map_time_ns"])
                 for r in csv.DictReader(fh) if r["rank"] == "1"}
    right = []
    for q, node in rank1.items():
        d = np.hypot(*(xy - np.array(queries[q])).T)
        right.append(np.hypot(*(np.array(nodes[node]) - queries[q])) <= d.min() + 1e-3)
    return float(np.mean(right))


def test_a_night_query_gets_the_night_filter_and_a_day_query_the_default(hall, tmp_path):
    got = {}
    for query in ("night", "day"):
        out = tmp_path / f"{query}.csv"
        run = appmap("process", hall[query], "--map", hall["map"], "--matches", out)
        assert run.returncode == 0, run.stderr
        chosen = [line for line in run.stderr.splitlines() if line.startswith("filter: ")]
        assert len(chosen) == 1, run.stderr
        got[query] = (chosen[0].split()[1], recall_at_1(out, hall["map"], hall[query]))
    assert got["night"][0] == "night"
    assert got["day"][0] == "contrast"
    # the night filter is what finds the night queries: with the default they are lost
    forced = tmp_path / "forced.csv"
    run = appmap("process", hall["night"], "--map", hall["map"], "--filter", "contrast",
                 "--matches", forced)
    assert run.returncode == 0, run.stderr
    assert "filter: " not in run.stderr  # a filter the user names is kept, not chosen
    assert got["night"][1] >= recall_at_1(forced, hall["map"], hall["night"]) + 0.3
    assert got["night"][1] >= 0.8 and got["day"][1] >= 0.8


def test_the_default_wins_a_tie_and_a_missing_score():
    assert choose_filter({"contrast": 0.2, "night": 0.2}) == CANDIDATES[0] == "contrast"
    assert choose_filter({"contrast": 0.1, "night": 0.3}) == "night"
    assert choose_filter({"contrast": 0.1}) == "contrast"
    assert choose_filter({}) == "contrast"


def test_the_study_chooses_as_the_command_line_does(tmp_path):
    # a process file that names a filter keeps it; one that does not chooses between the two
    named = tmp_path / "named.toml"
    named.write_text('[filter]\npreset = "night"\n')
    other = tmp_path / "other.toml"
    other.write_text("[localize]\nverify = true\n")
    assert _filters(named) == (None,)
    assert _filters(other) == CANDIDATES
    assert _filters(None) == CANDIDATES
