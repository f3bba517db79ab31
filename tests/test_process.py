"""The replay in blocks against frame by frame, the descriptors-only map, and the map cache."""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from appmap.cache import MapCache
from appmap.config import load_config
from appmap.process import (
    MATCHES_HEADER,
    CsvOut,
    Topics,
    describe_log,
    reference_map,
    run,
)
from tests.conftest import DATA

OFFICE = DATA / "office.mcap"
OFFICE_CATA = DATA / "office_catadioptric.mcap"


def _matches(tmp_path: Path, log: Path, block: int, **options) -> tuple[bytes, object]:
    out_path = tmp_path / f"m-{block}.csv"
    out = CsvOut(out_path, MATCHES_HEADER)
    result = run(log, options.pop("config", load_config()), matches=out, block=block, **options)
    out.commit()
    return out_path.read_bytes(), result


@pytest.fixture(scope="module")
def office_nodes():
    return describe_log(OFFICE, load_config(), None, Topics())


def test_localizing_in_blocks_writes_the_csv_frame_by_frame_writes(tmp_path: Path,
                                                                    office_nodes) -> None:
    csvs = {block: _matches(tmp_path, OFFICE_CATA, block, reference=office_nodes)[0]
            for block in (1, 7, 64)}
    assert csvs[1] == csvs[7] == csvs[64]
    assert csvs[1].count(b"\n") == 1 + 3 * 48


def test_mapping_in_blocks_builds_the_map_frame_by_frame_builds(tmp_path: Path) -> None:
    one, r1 = _matches(tmp_path, OFFICE, 1)
    many, r2 = _matches(tmp_path, OFFICE, 5)
    assert one == many and one.count(b"\n") > 1
    np.testing.assert_array_equal(r1.pipeline.node_xy(), r2.pipeline.node_xy())
    np.testing.assert_array_equal(r1.pipeline.node_edges(), r2.pipeline.node_edges())
    assert r1.summary.lines == r2.summary.lines


def test_descriptors_only_map_holds_the_nodes_the_built_map_holds(office_nodes) -> None:
    built = reference_map(OFFICE, load_config(), None, Topics())
    for name in ("position", "orientation", "stamps_ns", "truth", "verify"):
        np.testing.assert_array_equal(getattr(office_nodes, name), getattr(built, name))
    assert office_nodes.params == built.params
    assert np.isnan(office_nodes.xy).all() and len(office_nodes.edges) == 0
    assert np.isfinite(built.xy).all() and len(built.edges) > 0


def test_localizing_against_descriptors_only_gives_the_full_maps_matches(
        tmp_path: Path, office_nodes) -> None:
    built = reference_map(OFFICE, load_config(), None, Topics())
    only, result = _matches(tmp_path, OFFICE_CATA, 64, reference=office_nodes)
    full, _ = _matches(tmp_path, OFFICE_CATA, 64, reference=built)
    assert only == full
    assert any("descriptors only" in line for line in result.summary.lines)


def test_map_cache_keeps_a_built_map_by_log_and_settings(tmp_path: Path,
                                                          office_nodes) -> None:
    cache = MapCache(tmp_path / "cache")
    log = shutil.copy(OFFICE, tmp_path / "office.mcap")
    config = load_config()
    first = reference_map(log, config, None, Topics(), layout=False, cache=cache)
    assert len(cache.entries()) == 1
    np.testing.assert_array_equal(first.verify, office_nodes.verify)
    entry = cache.entries()[0]
    again = reference_map(log, load_config(k=5), None, Topics(), layout=False, cache=cache)
    assert cache.entries() == [entry]          # k does not shape the map: the same entry
    for name in ("position", "orientation", "stamps_ns", "truth", "verify", "xy"):
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))
    assert again.params == first.params and again.state == first.state
    # other settings, another log (same name, other bytes), the laid-out map: new entries
    reference_map(log, load_config(filter="paper"), None, Topics(), layout=False, cache=cache)
    assert len(cache.entries()) == 2
    with open(log, "r+b") as fh:   # one byte of a frame's pixels changed
        fh.seek(len(fh.read()) // 2)
        byte = fh.read(1)
        fh.seek(-1, io.SEEK_CUR)
        fh.write(bytes([byte[0] ^ 1]))
    reference_map(log, config, None, Topics(), layout=False, cache=cache)
    assert len(cache.entries()) == 3
    laid_out = reference_map(log, config, None, Topics(), cache=cache)
    assert len(cache.entries()) == 4 and np.isfinite(laid_out.xy).all()
    # the laid-out map also serves a run that needs only the descriptors
    served = reference_map(log, config, None, Topics(), layout=False, cache=cache)
    np.testing.assert_array_equal(served.xy, laid_out.xy)
    assert cache.clear()[0] == 4 and cache.entries() == []


def test_cache_commands(tmp_path: Path) -> None:
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "xdg"), "CI": "1"}

    def appmap(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "appmap", *args], capture_output=True,
                              text=True, env=env, timeout=300, check=False,
                              cwd=Path(__file__).resolve().parents[1])

    root = tmp_path / "xdg" / "appmap" / "maps"
    assert appmap("cache", "path").stdout.strip() == str(root)
    matches = tmp_path / "m.csv"
    out = appmap("process", str(OFFICE_CATA), "--map", str(OFFICE), "--matches", str(matches),
                 "--no-progress")
    assert out.returncode == 0, out.stderr
    # the map's descriptors under each filter the query's is chosen between
    assert len(list(root.glob("*.npz"))) == 2 and "filter: contrast" in out.stderr
    first = matches.read_bytes()
    out = appmap("process", str(OFFICE_CATA), "--map", str(OFFICE), "--matches", str(matches),
                 "--no-progress")
    assert out.returncode == 0 and matches.read_bytes() == first
    out = appmap("cache", "clear")
    assert out.returncode == 0 and "removed 2" in out.stderr
    assert not list(root.glob("*.npz"))


def test_the_snapshots_edge_set_is_the_maps_distinct_pairs_and_a_snapshot_stays_as_given() -> None:
    """The pipeline's per-frame edge set (append-only, snapshots view its first rows): after
    any sequence of adds and removes it holds each distinct pair ``i < j`` once, and a
    snapshot taken earlier does not change when pairs are added or removed later."""
    from appmap.pipeline import _EdgeSet

    rng = np.random.default_rng(5)
    edges, truth, kept = _EdgeSet(), set(), []
    for t in range(1, 600):
        j = rng.integers(0, t, 4)
        ends = (np.append(j, t - 1), np.full(5, t))
        edges.add(*(ends if t % 2 else ends[::-1]))      # repeats, and (j, t) or (t, j) alike
        truth |= {(int(a), t) for a in np.append(j, t - 1)}
        if t % 97 == 0:
            gone = np.array(sorted(truth))[rng.choice(len(truth), 20, replace=False)]
            edges.remove(gone)
            truth -= {tuple(p) for p in gone.tolist()}
        snap = edges.pairs
        assert not snap.flags.writeable
        kept.append((snap, snap.copy()))
    got = edges.pairs
    assert len(got) == len(truth) and set(map(tuple, got.tolist())) == truth
    for snap, copy in kept:
        np.testing.assert_array_equal(snap, copy)
