"""The evaluation: a small config end to end, local against Dask, and its measuring pieces."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from appmap.descriptors.registry import make_descriptor
from appmap.errors import AppmapError, ConfigError
from appmap.evaluation import evaluate
from appmap.evaluation.config import load_evaluation_config, parse_evaluation_config
from appmap.evaluation.datasets import LogSpec, log_path
from appmap.evaluation.descriptors import (
    correct_nodes,
    heading_histogram,
    rank_nodes,
    recall_precision,
    rotate_panoramas,
    subgrid_nodes,
)
from appmap.evaluation.plan import plan_logs, plan_tasks, run_task
from appmap.evaluation.report import (
    _plain,
    deterministic,
    markdown_report,
    read_json,
    write_results_md,
)
from appmap.evaluation.sweep import run_tasks
from recorders.sim.sets import get_set, grid_positions
from tests.conftest import ROOT
from tests.synthetic import smooth_panorama

SMALL = ROOT / "evaluations" / "small.toml"


def _config_file(tmp: Path, cache: Path) -> Path:
    """small.toml with its cache in ``cache``."""
    text = SMALL.read_text()
    line = 'cache = "~/.cache/appmap/evaluation"'
    assert line in text
    path = tmp / "small.toml"
    path.write_text(text.replace(line, f"cache = {json.dumps(str(cache))}"))
    return path


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evaluation")
    cache = tmp / "cache"
    config = _config_file(tmp, cache)
    calls = []
    import appmap.viz.rerun_bridge as bridge
    rrd = tmp / "evaluation.rrd" if hasattr(bridge, "send_evaluation") else None
    summary = evaluate(config, tmp / "out", workers=2, rrd=rrd,
                       progress=lambda d, t: calls.append((d, t)))
    return summary, config, cache, calls


# -- end to end ------------------------------------------------------------------------------

def test_small_evaluation_writes_json_markdown_and_plots(small_run):
    summary, _, _, calls = small_run
    out = summary.out_dir
    for name in ("results.json", "results.md", "config.json", "recall_fourier-coefficients.png",
                 "heading_gist-vertical-cells.png", "cost_fourier-coefficients.png",
                 "variants_recall.png", "mapping_time.png", "map_office.png"):
        assert (out / name).is_file(), name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert calls[-1][0] == calls[-1][1] and [d for d, _ in calls] == sorted(d for d, _ in calls)
    doc = read_json(out / "results.json")
    assert doc == json.loads(json.dumps(summary.document))
    text = (out / "results.md").read_text()
    assert "The papers' figures beside the measured ones" in text
    assert "python -m appmap.evaluation.regenerate" in text
    assert "(./recall_fourier-coefficients.png)" in text
    rrd = [f for f in summary.files if f.suffix == ".rrd"]
    if rrd:
        assert rrd[0].is_file() and rrd[0].stat().st_size > 0


def test_small_evaluation_numbers_are_sane(small_run):
    summary, *_ = small_run
    doc = summary.document
    fourier = [r for r in doc["descriptors"] if r["variant"] == "self"
               and r["descriptor"] == "fourier"]
    assert {r["axis_value"] for r in fourier} == {4.0, 8.0}
    for rec in fourier:
        a = next(s for s in rec["scores"] if s["grid"] == "A")
        # the grid-A self test: every query is a map image turned by whole columns
        assert a["recall"][0] == 1.0
        assert a["queries"] == 48 * 8 and a["map_nodes"] == 48
        assert sum(a["heading_counts"]) == a["queries"]
        assert a["heading_counts"][0] == a["queries"]  # all headings within half a degree
        b = next(s for s in rec["scores"] if s["grid"] == "B")
        assert b["map_nodes"] == 12
        assert 0 < b["recall"][0] <= b["recall"][1] <= b["recall"][2] <= 1
        assert b["precision"][0] >= b["recall"][0] - 1e-12  # ties make precision@1 larger
        assert all(0 < p <= 1 for p in b["precision"])
        # position: square-rooted moduli of k = 1 .. K-1 (float32); orientation: k = 0 .. K-1
        # (complex64), per row and node
        k = int(rec["params"]["coefficients"])
        assert a["memory_bytes"] == 48 * 28 * ((k - 1) * 4 + k * 8)
    night = [r for r in doc["descriptors"] if r["variant"] == "night"]
    assert {r["study"] for r in night} == {"fourier-8", "gist-4x1"}
    assert all(r["rotations"] == 4 for r in night)
    for r in night:
        assert all(0 <= s["recall"][0] <= 1 for s in r["scores"])
    (mapping,) = doc["mapping"]
    assert mapping["images"] == 48 and mapping["xi"] == 0.1
    for method in ("batch", "incremental"):
        m = mapping[method]
        assert 0 <= m["disparity"] <= 1 and 0 <= m["neighbours"] <= 1
        assert isinstance(m["folded"], bool)
        assert m["sizes"][-1] == 48 and len(m["seconds"]) == len(m["sizes"])
    assert summary.lines and "descriptor" in summary.lines[0]
    series = summary.series()
    x, y = series["descriptors/fourier-coefficients/office/A/recall@1"]
    assert x.tolist() == [4.0, 8.0] and y.tolist() == [1.0, 1.0]


def test_report_regenerates_from_json(small_run, tmp_path):
    summary, *_ = small_run
    target = tmp_path / "docs" / "results.md"
    write_results_md(summary.results_json, target)
    text = target.read_text()
    rel = Path(__import__("os").path.relpath(summary.out_dir, target.parent)).as_posix()
    assert f"({rel}/recall_fourier-coefficients.png)" in text
    assert markdown_report(summary.document, plots=".").split("\n")[5:] == \
        summary.results_md.read_text().split("\n")[5:]


def test_local_and_dask_runs_agree(small_run):
    distributed = pytest.importorskip(
        "distributed", reason="dask[distributed] is not installed: pip install 'dask[distributed]'")
    _, config_path, cache, _ = small_run
    config = load_evaluation_config(config_path)
    plan = plan_logs(config)
    paths = {t.spec: log_path(t.spec, config.cache, {}) for t in plan.prepare}
    tasks = plan_tasks(config, paths)
    chosen = [t for t in tasks if t.key[0] == "map"]
    chosen += [t for t in tasks if t.key[0] == "desc" and t.key[1] == "night"]
    chosen += [t for t in tasks if t.key[0] == "desc" and t.key[3] == "fourier-coefficients"]
    local = run_tasks(chosen, run_task, workers=2)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        done = []
        remote = run_tasks(chosen, run_task, scheduler=cluster.scheduler_address,
                           progress=lambda d, t: done.append(d))
    assert done[-1] == len(chosen)
    assert [r.key for r in local] == sorted(t.key for t in chosen)
    assert deterministic(_plain(local)) == deterministic(_plain(remote))
    one = run_tasks(chosen, run_task, workers=1)
    assert deterministic(_plain(one)) == deterministic(_plain(local))


def test_rrd_without_the_bridge_function_is_refused_before_running(tmp_path):
    import appmap.viz.rerun_bridge as bridge
    if hasattr(bridge, "send_evaluation"):
        pytest.skip("the Rerun bridge has send_evaluation")
    with pytest.raises(AppmapError, match="send_evaluation"):
        evaluate(SMALL, tmp_path / "out", rrd=tmp_path / "x.rrd")
    assert not (tmp_path / "out").exists()


def test_the_package_imports_no_viewer_cli_or_plotting_library():
    code = ("import sys, appmap.evaluation, appmap.evaluation.regenerate; "
            "bad = [m for m in ('rerun', 'click', 'matplotlib', 'distributed') "
            "if m in sys.modules]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


# -- pieces ----------------------------------------------------------------------------------

def test_rotation_convention_matches_the_descriptors_heading():
    pano = smooth_panorama(28, 128, seed=3).astype(np.float32) / 255
    for name in ("fourier", "gist", "pca"):
        desc = make_descriptor(name, {"vertical_cells": 16} if name == "gist" else
                               ({"rotations": 16} if name == "pca" else {}))
        if desc.needs_fit:
            desc.fit(pano[None])
        turned = rotate_panoramas(pano[None], 3, 16)  # 3 * 22.5 = 67.5 degrees CCW
        assert np.array_equal(turned[0], np.roll(pano, -3 * 8, axis=1))
        ref, query = desc.describe(pano[None]), desc.describe(turned)
        heading = math.degrees(desc.heading_rad(query.orientation[0], ref.orientation[0]))
        assert heading == pytest.approx(67.5, abs=0.5), name


def test_recall_and_precision_with_ties():
    node_xy = np.array([[0.0, 0.0], [0.2, 0.0], [0.4, 0.0]])
    query_xy = np.array([[0.0, 0.0], [0.1, 0.0], [0.4, 0.0]])  # the middle one ties 0 and 1
    correct = correct_nodes(query_xy, node_xy)
    assert correct.tolist() == [[True, False, False], [True, True, False], [False, False, True]]
    ranked = np.array([[0, 1, 2], [2, 1, 0], [1, 0, 2]])
    recall, precision = recall_precision(ranked, correct)
    assert recall == pytest.approx((1 / 3, 2 / 3, 1.0))
    assert precision == pytest.approx((1 / 3, 2 / 6, 4 / 9))


def test_rank_nodes_orders_by_distance_and_keeps_ties_stable():
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [3.0, 0.0]])
    ranked = rank_nodes(np.array([[0.9, 0.0], [2.9, 0.0]]), nodes, 3)
    assert ranked.tolist() == [[1, 2, 0], [3, 1, 2]]


def test_heading_histogram_bins_are_closed_on_the_right():
    counts = heading_histogram(np.array([0.0, 0.5, 0.51, -1.0, 2.0, 3.0, 10.0, 11.0, -170.0]),
                               (0.5, 1.0, 2.0, 5.0, 10.0))
    assert counts == (2, 2, 1, 1, 1, 2)


def test_subgrids_have_the_papers_image_counts():
    # seed 001, Table 1 (its 118 for the combined area's grid B is 18 x 6 = 108 here)
    expected = {"living-room": (242, 66, 32, 18), "kitchen": (108, 30, 12, 9),
                "combined": (396, 108, 48, 27)}
    for name, counts in expected.items():
        image_set = get_set(name)
        xy = grid_positions(image_set).xy
        got = tuple(subgrid_nodes(xy, image_set.step_m, g).size for g in "ABCD")
        assert got == counts, name
        for g, step in zip("ABCD", (0.1, 0.2, 0.3, 0.4)):
            sub = grid_positions(image_set, step_m=step).xy
            mine = xy[subgrid_nodes(xy, image_set.step_m, g)]
            assert sorted(map(tuple, np.round(mine, 6))) == sorted(map(tuple, np.round(sub, 6)))


def test_config_refuses_unknown_keys_and_bad_values(tmp_path):
    base = tomllib.loads(SMALL.read_text())
    with pytest.raises(ConfigError, match="unknown key"):
        parse_evaluation_config({**base, "extra": {}})
    bad = json.loads(json.dumps(base))
    bad["descriptors"]["sweep"][0]["colour"] = 1
    with pytest.raises(ConfigError, match="colour"):
        parse_evaluation_config(bad)
    bad = json.loads(json.dumps(base))
    bad["descriptors"]["sweep"][0]["values"] = [0]
    with pytest.raises(ConfigError, match="coefficients"):
        parse_evaluation_config(bad)
    bad = json.loads(json.dumps(base))
    bad["descriptors"]["variants"][0]["query"] = {"lighting": "disco"}
    with pytest.raises(ConfigError, match="disco"):
        parse_evaluation_config(bad)
    bad = json.loads(json.dumps(base))
    bad["mapping"]["incremental"] = {"no_such_key": 1}
    with pytest.raises(ConfigError, match="no_such_key"):
        parse_evaluation_config(bad)
    bad = json.loads(json.dumps(base))
    bad["descriptors"]["rotations"] = 7
    with pytest.raises(ConfigError, match="divide"):
        parse_evaluation_config(bad)
    with pytest.raises(ConfigError, match="no such"):
        load_evaluation_config(tmp_path / "missing.toml")


def test_papers_config_plans_the_papers_experiments():
    config = load_evaluation_config(ROOT / "evaluations" / "papers.toml")
    plan = plan_logs(config)
    paths = {t.spec: Path("/nonexistent") / t.spec.key for t in plan.prepare}
    tasks = plan_tasks(config, paths)
    assert config.descriptors.sets == ("living-room", "kitchen", "combined")
    assert config.descriptors.rotations == 16 and config.mapping.xi == (0.5, 0.1, 0.01)
    maps = [t for t in tasks if t.key[0] == "map"]
    assert {t.set_name for t in maps} == {"lab1", "lab2", "office", "hall", "corridor1",
                                          "corridor2"}
    assert {t.xi for t in maps} == {0.5, 0.1, 0.01, None}
    labels = {t.spec.label for t in plan.prepare}
    assert "living-room" in labels and "living-room:lighting=night" in labels
    assert LogSpec("office", seed=2).label == "office:seed=2"
