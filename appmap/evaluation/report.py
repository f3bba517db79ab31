"""Results of an evaluation as JSON, Markdown tables and PNG plots.

Everything here works on the plain JSON document (:func:`results_document`), so the report
can be regenerated from a saved ``results.json`` alone::

    python -m appmap.evaluation.regenerate docs/results/results.json docs/results.md [--plots]

The plots of the map layouts need the layouts, which are not in the JSON; they are drawn
during the run (:func:`write_plots`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "results_document",
    "deterministic",
    "write_json",
    "read_json",
    "write_plots",
    "markdown_report",
    "write_results_md",
    "evaluation_series",
    "claims",
    "PAPER",
]

log = logging.getLogger(__name__)

SCHEMA = 1
#: Fields holding measured times: left out when runs are compared.
TIMING_FIELDS = ("times", "seconds", "meta")


# -- the JSON document -----------------------------------------------------------------------

def _plain(value: Any) -> Any:
    if is_dataclass(value) and not isinstance(value, type):
        out = {}
        for f in fields(value):
            item = getattr(value, f.name)
            if isinstance(item, np.ndarray):  # layouts and truth: for plots only
                continue
            out[f.name] = _plain(item)
        if "params" in out and isinstance(getattr(value, "params"), tuple):
            out["params"] = {k: _plain(v) for k, v in getattr(value, "params")}
        return out
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def _merge_descriptor(records: list[dict]) -> list[dict]:
    """Join the per-grid records of one setting (rotational PCA runs one task per grid)."""
    merged: dict[tuple, dict] = {}
    for rec in records:
        key = tuple(rec["key"][:-1])
        if key in merged:
            merged[key]["scores"] += rec["scores"]
            merged[key]["times"] += rec["times"]
        else:
            rec = dict(rec, key=list(key))
            merged[key] = rec
    order = "ABCD"
    for rec in merged.values():
        pairs = sorted(zip(rec["scores"], rec["times"]), key=lambda p: order.index(p[0]["grid"]))
        rec["scores"] = [p[0] for p in pairs]
        rec["times"] = [p[1] for p in pairs]
    return [merged[k] for k in sorted(merged)]


def results_document(config: dict, descriptor_results: Iterable, mapping_results: Iterable,
                     meta: dict) -> dict:
    """The JSON document of a run.

    Parameters
    ----------
    config : dict
        The resolved configuration.
    descriptor_results, mapping_results : iterables of result records
    meta : dict
        Command, wall time, workers, machine.

    Returns
    -------
    dict
        ``schema``, ``meta``, ``config``, ``descriptors`` (one record per setting, set and
        variant with its per-grid ``scores`` and ``times``) and ``mapping``.
    """
    desc = _merge_descriptor([_plain(r) for r in descriptor_results])
    return {"schema": SCHEMA, "meta": _plain(meta), "config": _plain(config),
            "descriptors": desc, "mapping": [_plain(r) for r in mapping_results]}


def deterministic(document: Any) -> Any:
    """The document without measured times (what must agree between runs)."""
    if isinstance(document, dict):
        return {k: deterministic(v) for k, v in document.items() if k not in TIMING_FIELDS}
    if isinstance(document, list):
        return [deterministic(v) for v in document]
    return document


def _atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; these are reports to share
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: str | Path, document: dict) -> Path:
    """Write ``document`` (sorted keys, two-space indent) atomically."""
    path = Path(path)
    _atomic_write(path, (json.dumps(document, indent=1, sort_keys=True) + "\n").encode())
    return path


def read_json(path: str | Path) -> dict:
    return json.loads(Path(path).read_text())


# -- lookups ---------------------------------------------------------------------------------

def _records(doc: dict, variant: str | None = None, study: str | None = None,
             set_name: str | None = None) -> list[dict]:
    return [r for r in doc["descriptors"]
            if (variant is None or r["variant"] == variant)
            and (study is None or r["study"] == study)
            and (set_name is None or r["set_name"] == set_name)]


def _grid(rec: dict, grid: str) -> tuple[dict, dict] | None:
    for s, t in zip(rec["scores"], rec["times"]):
        if s["grid"] == grid:
            return s, t
    return None


def _sweeps(doc: dict) -> list[dict]:
    return doc["config"]["descriptors"]["sweeps"]


def _sets(doc: dict) -> list[str]:
    return list(doc["config"]["descriptors"]["sets"])


def _grids(doc: dict) -> list[str]:
    return list(doc["config"]["descriptors"]["grids"])


def _bins(doc: dict) -> list[float]:
    return list(doc["config"]["descriptors"]["heading_bins_deg"])


def _bin_labels(bins: list[float]) -> list[str]:
    labels = []
    for i, b in enumerate(bins):
        labels.append("0°" if i == 0 and b <= 0.5 else f"≤{b:g}°")
    labels.append(f">{bins[-1]:g}°")
    return labels


def _pooled(recs: list[dict], grid: str) -> dict | None:
    """Scores of one grid pooled over sets: recall/precision weighted by queries, heading
    counts summed."""
    rows = [g[0] for r in recs if (g := _grid(r, grid)) is not None]
    if not rows:
        return None
    q = np.array([s["queries"] for s in rows], dtype=float)
    recall = (np.array([s["recall"] for s in rows]) * q[:, None]).sum(0) / q.sum()
    precision = (np.array([s["precision"] for s in rows]) * q[:, None]).sum(0) / q.sum()
    counts = np.array([s["heading_counts"] for s in rows]).sum(0)
    return {"recall": recall.tolist(), "precision": precision.tolist(),
            "heading_counts": counts.tolist(), "queries": int(q.sum()),
            "recall1_min": float(min(s["recall"][0] for s in rows)),
            "map_nodes": int(sum(s["map_nodes"] for s in rows))}


def _share_within(counts: list[int], bins: list[float], limit: float) -> float | None:
    total = sum(counts)
    if not total:
        return None
    upto = [i for i, b in enumerate(bins) if b <= limit + 1e-9]
    return sum(counts[: (upto[-1] + 1)]) / total if upto else 0.0


def _point(doc: dict, sweep_name: str, value: float) -> list[dict]:
    return [r for r in _records(doc, "self", sweep_name)
            if r["axis_value"] is not None and abs(r["axis_value"] - value) < 1e-9]


def _setting(doc: dict, name: str, variant: str = "self") -> list[dict]:
    """Records of a compare entry under a variant; in the self test, a sweep point with the
    same descriptor and parameters stands for it."""
    recs = _records(doc, variant, name)
    if recs or variant != "self":
        return recs
    entry = next((c for c in doc["config"]["descriptors"]["compare"] if c["name"] == name), None)
    if entry is None:
        return []
    params = {k: v for k, v in entry["params"]}
    return [r for r in _records(doc, "self")
            if r["descriptor"] == entry["descriptor"] and r["params"] == params]


def _fmt(value: float | None, digits: int = 3, pct: bool = False) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{100 * value:.1f}%" if pct else f"{value:.{digits}f}"


# -- plots -----------------------------------------------------------------------------------

def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


_GRID_COLOURS = {"A": "tab:blue", "B": "tab:orange", "C": "tab:green", "D": "tab:red"}


def _plot_sweep(doc: dict, sweep: dict, out: Path) -> list[Path]:
    plt = _pyplot()
    sets, grids = _sets(doc), _grids(doc)
    name, axis = sweep["name"], sweep["axis"]
    files = []
    recs = _records(doc, "self", name)
    if not recs:
        return files
    fig, axes = plt.subplots(1, len(sets), figsize=(max(6.5, 4.2 * len(sets)), 3.4),
                             squeeze=False)
    for ax, set_name in zip(axes[0], sets):
        mine = sorted(_records(doc, "self", name, set_name), key=lambda r: r["axis_value"])
        for g in grids:
            xs = [r["axis_value"] for r in mine if _grid(r, g)]
            r1 = [_grid(r, g)[0]["recall"][0] for r in mine if _grid(r, g)]
            r3 = [_grid(r, g)[0]["recall"][-1] for r in mine if _grid(r, g)]
            ax.plot(xs, r1, "o-", color=_GRID_COLOURS[g], label=f"grid {g} @1")
            ax.plot(xs, r3, "x--", color=_GRID_COLOURS[g], alpha=0.6, label=f"grid {g} @3")
        ax.set_title(set_name)
        ax.set_xlabel(axis)
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("recall")
    axes[0][-1].legend(fontsize=6, ncol=2, loc="lower right")
    fig.suptitle(f"{name}: recall at the 1st (solid) and within the 3rd neighbour (dashed)")
    fig.tight_layout()
    files.append(_save(fig, out / f"recall_{name}.png"))

    bins = _bins(doc)
    labels = _bin_labels(bins)
    shown = [g for g in ("A", "D") if g in grids] or grids[:1]
    fig, axes = plt.subplots(1, len(shown), figsize=(max(6.5, 4.5 * len(shown)), 3.2),
                             squeeze=False)
    values = sorted({r["axis_value"] for r in recs})
    colours = plt.cm.viridis(np.linspace(0, 1, len(labels)))
    for ax, g in zip(axes[0], shown):
        bottom = np.zeros(len(values))
        shares = []
        for v in values:
            pooled = _pooled(_point(doc, name, v), g)
            c = np.array(pooled["heading_counts"], float) if pooled else np.zeros(len(labels))
            shares.append(c / c.sum() if c.sum() else c)
        shares = np.array(shares)
        pos = np.arange(len(values))
        for b in range(len(labels)):
            ax.bar(pos, shares[:, b], bottom=bottom, color=colours[b], label=labels[b])
            bottom += shares[:, b]
        ax.set_xticks(pos, [f"{v:g}" for v in values])
        ax.set_xlabel(axis)
        ax.set_title(f"grid {g}")
        ax.set_ylim(0, 1)
    axes[0][0].set_ylabel("share of correct 1st matches")
    axes[0][-1].legend(fontsize=6, title="heading error", title_fontsize=6,
                       bbox_to_anchor=(1.02, 1), loc="upper left")
    fig.suptitle(f"{name}: heading error over correct matches (all sets)")
    fig.tight_layout()
    files.append(_save(fig, out / f"heading_{name}.png"))

    fig, axes = plt.subplots(2, 2, figsize=(9, 6.4))
    panels = (("build_s", "map build time (s)", "times"),
              ("memory_bytes", "map memory (kB)", "scores"),
              ("position_ms", "localization, position (ms / image)", "times"),
              ("pose_ms", "localization, pose (ms / image)", "times"))
    for ax, (field_name, title, part) in zip(axes.flat, panels):
        for set_name, marker in zip(sets, "os^v"):
            mine = sorted(_records(doc, "self", name, set_name), key=lambda r: r["axis_value"])
            for g in grids:
                xs, ys = [], []
                for r in mine:
                    got = _grid(r, g)
                    if got is None:
                        continue
                    value = (got[1] if part == "times" else got[0])[field_name]
                    if value is None:
                        continue
                    xs.append(r["axis_value"])
                    ys.append(value / 1024 if field_name == "memory_bytes" else value)
                ax.plot(xs, ys, marker=marker, color=_GRID_COLOURS[g], alpha=0.8, ms=3,
                        label=f"{set_name} {g}" if field_name == "build_s" else None)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel(axis)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=5, ncol=3)
    fig.suptitle(f"{name}: cost (colour: grid, marker: set)")
    fig.tight_layout()
    files.append(_save(fig, out / f"cost_{name}.png"))
    return files


def _plot_variants(doc: dict, out: Path) -> list[Path]:
    variants = doc["config"]["descriptors"]["variants"]
    if not variants:
        return []
    plt = _pyplot()
    names = ["self"] + [v["name"] for v in variants]
    compare = [c["name"] for c in doc["config"]["descriptors"]["compare"]]
    grids = [g for g in ("A", "D") if g in _grids(doc)] or _grids(doc)[:1]
    fig, axes = plt.subplots(1, len(grids), figsize=(5.5 * len(grids), 3.6), squeeze=False)
    width = 0.8 / max(1, len(compare))
    for ax, g in zip(axes[0], grids):
        for j, c in enumerate(compare):
            ys = []
            for v in names:
                pooled = _pooled(_setting(doc, c, v), g)
                ys.append(pooled["recall"][0] if pooled else np.nan)
            ax.bar(np.arange(len(names)) + j * width, ys, width, label=c)
        ax.set_xticks(np.arange(len(names)) + width * (len(compare) - 1) / 2, names,
                      rotation=30, fontsize=7, ha="right")
        ax.set_ylim(0, 1.02)
        ax.set_title(f"recall@1, grid {g}")
        ax.grid(axis="y", alpha=0.3)
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    return [_save(fig, out / "variants_recall.png")]


def _xi_label(xi: float | None) -> str:
    return "project default" if xi is None else f"ξ={xi:g}"


def _plot_mapping(doc: dict, mapping_results: list | None, out: Path) -> list[Path]:
    records = doc["mapping"]
    if not records:
        return []
    plt = _pyplot()
    files = []
    sets = list(dict.fromkeys(r["set_name"] for r in records))
    xis = list(dict.fromkeys(r["xi"] for r in records))
    colours = dict(zip(xis, ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:grey"]))
    fig, axes = plt.subplots(1, len(sets), figsize=(max(6.5, 3.4 * len(sets)), 3.2),
                             squeeze=False)
    for ax, set_name in zip(axes[0], sets):
        for xi in xis:
            mine = [r for r in records if r["set_name"] == set_name and r["xi"] == xi]
            for method, style in (("batch", "--"), ("incremental", "-")):
                sizes = mine[0][method]["sizes"]
                secs = np.mean([r[method]["seconds"] for r in mine], axis=0)
                ax.plot(sizes, secs, style, marker=".", color=colours[xi],
                        label=f"{method} {_xi_label(xi)}")
        ax.set_title(set_name, fontsize=9)
        ax.set_xlabel("images")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("build time (s)")
    axes[0][-1].legend(fontsize=5)
    fig.suptitle("map build time: batch (dashed) vs incremental (solid), mean over seeds")
    fig.tight_layout()
    files.append(_save(fig, out / "mapping_time.png"))

    if mapping_results:
        first_seed = min(r.seed for r in mapping_results)
        for set_name in sets:
            mine = [r for r in mapping_results
                    if r.set_name == set_name and r.seed == first_seed]
            if not mine:
                continue
            fig, axes = plt.subplots(2, len(mine), figsize=(max(5.0, 2.6 * len(mine)), 5.0),
                                     squeeze=False)
            for col, r in enumerate(mine):
                for row, method in enumerate(("batch", "incremental")):
                    ax = axes[row][col]
                    m = getattr(r, method)
                    ax.scatter(m.layout[:, 0], m.layout[:, 1], s=28, facecolor="gold",
                               edgecolor="k", linewidths=0.3, label="map")
                    ax.scatter(r.truth[:, 0], r.truth[:, 1], s=5, color="red", label="grid")
                    ax.set_aspect("equal")
                    ax.set_xticks([])
                    ax.set_yticks([])
                    ax.set_title(f"{method} {_xi_label(r.xi)}\ndisp {m.disparity:.2f}"
                                 f"{' FOLDED' if m.folded else ''}", fontsize=7)
            fig.suptitle(f"{set_name} (seed {first_seed}): map (yellow, aligned by a "
                         "similarity) vs true grid (red)", fontsize=8)
            fig.tight_layout()
            files.append(_save(fig, out / f"map_{set_name}.png"))
    return files


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=72)
    _pyplot().close(fig)
    return path


def write_plots(document: dict, out_dir: str | Path, mapping_results: list | None = None
                ) -> list[Path]:
    """Draw every plot of a run into ``out_dir`` (matplotlib, Agg backend).

    Parameters
    ----------
    document : dict
        The JSON document.
    out_dir : Path
    mapping_results : list of MappingResult or None
        For the map-against-grid plots (their layouts are not in the JSON).

    Returns
    -------
    list of Path
    """
    out = Path(out_dir)
    files: list[Path] = []
    if document["descriptors"]:
        for sweep in _sweeps(document):
            files += _plot_sweep(document, sweep, out)
        files += _plot_variants(document, out)
    files += _plot_mapping(document, mapping_results, out)
    return files


# -- the papers' figures ---------------------------------------------------------------------

#: What the seeds publish, in the words of the second (descriptors) and first (mapping) seed.
PAPER = {
    "fourier_recall": "above 92% recall with no more than 15 coefficients per row, all grids",
    "fourier_heading_A": "grid A, 5 coefficients: error ≤ 2° in all correct matches",
    "fourier_heading_D": "grid D, at most 5 coefficients: error ≤ 5° for 92% of correct "
                         "locations",
    "gist_recall": "above 88% at the nearest neighbour in all grids, about 98% within the "
                   "first three",
    "gist_heading": "16 vertical cells: almost all orientations without error; failures "
                    "(> 20°) on grid D",
    "pca_recall": "8 rotations (grid A): worst position recovery; 16 rotations and 100 "
                  "eigenvectors notably better (grids B-D)",
    "pca_heading_8": "8 rotations, grid A: error ≤ 1° in 70%, the rest ≥ 10°",
    "pca_heading_16": "16 rotations: ≤ 2° in 82%, 64%, 79% of correct locations on grids "
                      "B, C, D; the rest ≥ 10°",
    "cost": "map build: rotational PCA the slowest, Fourier the fastest; memory: Gist the "
            "most compact, PCA the largest",
    "mapping_time": "incremental faster than batch; batch time grows about exponentially "
                    "with the images",
    "mapping_folds": "batch: false minima appear often; incremental: a correct map always",
    "mapping_shape": "incremental approximates the real shape better (office set, ξ = 0.1)",
}


def _sweep_of(doc: dict, descriptor: str, axis: str) -> dict | None:
    return next((s for s in _sweeps(doc) if s["descriptor"] == descriptor and s["axis"] == axis),
                None)


def _axis_values(doc: dict, sweep: dict) -> list[float]:
    return sorted({r["axis_value"] for r in _records(doc, "self", sweep["name"])})


def claims(doc: dict) -> list[tuple[str, str, str]]:
    """(what, paper, measured) rows of the comparison table, from a run's JSON document."""
    rows: list[tuple[str, str, str]] = []
    bins = _bins(doc)
    grids = _grids(doc)
    fourier = _sweep_of(doc, "fourier", "coefficients")
    if fourier:
        values = _axis_values(doc, fourier)
        per_grid = []
        for g in grids:
            fewest = next((v for v in values
                           if (got := [_grid(r, g)[0]["recall"][0]
                                       for r in _point(doc, fourier["name"], v) if _grid(r, g)])
                           and min(got) >= 0.92), None)
            per_grid.append(f"{g} {'%g' % fewest if fewest is not None else 'never'}")
        per_set = []
        for set_name in _sets(doc):
            fewest = None
            for v in values:
                got = [_grid(r, g)[0]["recall"][0] for r in _point(doc, fourier["name"], v)
                       if r["set_name"] == set_name for g in grids if _grid(r, g)]
                if got and min(got) >= 0.92:
                    fewest = v
                    break
            per_set.append(f"{set_name} {'%g' % fewest if fewest is not None else 'never'}")
        text = ("fewest coefficients with recall@1 ≥ 92% on every set, per grid: "
                + ", ".join(per_grid) + "; on every grid, per set: " + ", ".join(per_set))
        upto15 = [v for v in values if v <= 15]
        if upto15:
            worst = min(((_grid(r, g)[0]["recall"][0], r["set_name"], g)
                         for r in _point(doc, fourier["name"], max(upto15))
                         for g in grids if _grid(r, g)), default=None)
            if worst:
                text += (f"; lowest recall@1 at {max(upto15):g} coefficients: "
                         f"{_fmt(worst[0], pct=True)} ({worst[1]}, grid {worst[2]})")
        rows.append(("Fourier signature, recall@1 against coefficients per row",
                     PAPER["fourier_recall"], text))
        for g, limit, key in (("A", 2.0, "fourier_heading_A"), ("D", 5.0, "fourier_heading_D")):
            if g not in grids:
                continue
            v = 5.0 if 5.0 in values else (values[0] if values else None)
            pooled = _pooled(_point(doc, fourier["name"], v), g) if v is not None else None
            share = _share_within(pooled["heading_counts"], bins, limit) if pooled else None
            rows.append((f"Fourier signature, {v:g} coefficients, grid {g}: heading error "
                         f"≤ {limit:g}°", PAPER[key],
                         f"{_fmt(share, pct=True)} of {sum(pooled['heading_counts'])} correct "
                         f"matches" if pooled else "–"))
    gist_entry = next((c for c in doc["config"]["descriptors"]["compare"]
                       if c["descriptor"] == "gist"), None)
    if gist_entry:
        recs = _setting(doc, gist_entry["name"])
        parts = []
        for g in grids:
            pooled = _pooled(recs, g)
            if pooled:
                parts.append(f"{g}: @1 {_fmt(pooled['recall'][0], pct=True)} (lowest set "
                             f"{_fmt(pooled['recall1_min'], pct=True)}), @3 "
                             f"{_fmt(pooled['recall'][-1], pct=True)}")
        rows.append((f"Gist-Gabor ({gist_entry['name']}), recall", PAPER["gist_recall"],
                     "; ".join(parts)))
        parts = []
        for g in grids:
            pooled = _pooled(recs, g)
            if pooled and sum(pooled["heading_counts"]):
                c = pooled["heading_counts"]
                parts.append(f"{g}: {_fmt(c[0] / sum(c), pct=True)} below 0.5°, "
                             f"{_fmt(c[-1] / sum(c), pct=True)} above {bins[-1]:g}°")
        rows.append((f"Gist-Gabor ({gist_entry['name']}), heading", PAPER["gist_heading"],
                     "; ".join(parts)))
    pca = _sweep_of(doc, "pca", "rotations")
    if pca:
        values = _axis_values(doc, pca)
        parts = []
        for v in values:
            cells = []
            for g in grids:
                pooled = _pooled(_point(doc, pca["name"], v), g)
                if pooled:
                    cells.append(f"{g} {_fmt(pooled['recall'][0], pct=True)}")
            parts.append(f"{v:g} rotations: " + ", ".join(cells))
        rows.append(("Rotational PCA, recall@1 against rotations", PAPER["pca_recall"],
                     "; ".join(parts)))
        for v, limit, key, shown in ((8.0, 1.0, "pca_heading_8", ("A",)),
                                     (16.0, 2.0, "pca_heading_16", ("B", "C", "D"))):
            if v not in values:
                continue
            cells = []
            for g in shown:
                pooled = _pooled(_point(doc, pca["name"], v), g)
                if pooled and sum(pooled["heading_counts"]):
                    c = pooled["heading_counts"]
                    cells.append(f"{g}: {_fmt(_share_within(c, bins, limit), pct=True)} ≤ "
                                 f"{limit:g}°, {_fmt(c[-1] / sum(c), pct=True)} > {bins[-1]:g}°")
            rows.append((f"Rotational PCA, {v:g} rotations, heading", PAPER[key],
                         "; ".join(cells)))
    cost_parts = []
    for c in doc["config"]["descriptors"]["compare"]:
        recs = _setting(doc, c["name"])
        got = [_grid(r, "A") for r in recs if _grid(r, "A")]
        if got:
            build = np.mean([t["build_s"] for _, t in got])
            memory = np.mean([s["memory_bytes"] for s, _ in got]) / 1024
            cost_parts.append(f"{c['name']}: build {build:.3f} s, {memory:.0f} kB")
    if cost_parts:
        rows.append(("Map build time and memory, grid A (mean over sets)", PAPER["cost"],
                     "; ".join(cost_parts)))
    rows += _mapping_claims(doc)
    return rows


def _mapping_groups(doc: dict) -> dict[tuple[str, Any], list[dict]]:
    groups: dict[tuple[str, Any], list[dict]] = defaultdict(list)
    for r in doc["mapping"]:
        groups[(r["set_name"], r["xi"])].append(r)
    return groups


def _mapping_claims(doc: dict) -> list[tuple[str, str, str]]:
    if not doc["mapping"]:
        return []
    groups = _mapping_groups(doc)
    xis = list(dict.fromkeys(r["xi"] for r in doc["mapping"]))
    rows = []
    parts = []
    for xi in xis:
        faster = total = 0
        for (s, x), recs in groups.items():
            if x != xi:
                continue
            for r in recs:
                total += 1
                faster += r["incremental"]["seconds"][-1] < r["batch"]["seconds"][-1]
        parts.append(f"{_xi_label(xi)}: incremental faster in {faster}/{total} maps")
    rows.append(("Build time of the whole set, incremental vs batch", PAPER["mapping_time"],
                 "; ".join(parts)))
    parts = []
    for xi in xis:
        b = sum(r["batch"]["folded"] for r in doc["mapping"] if r["xi"] == xi)
        i = sum(r["incremental"]["folded"] for r in doc["mapping"] if r["xi"] == xi)
        n = sum(1 for r in doc["mapping"] if r["xi"] == xi)
        parts.append(f"{_xi_label(xi)}: batch {b}/{n}, incremental {i}/{n} folded")
    rows.append(("False minima (detect_folds verdicts over sets × seeds)",
                 PAPER["mapping_folds"], "; ".join(parts)))
    parts = []
    for xi in xis:
        better = sum(r["incremental"]["disparity"] < r["batch"]["disparity"]
                     for r in doc["mapping"] if r["xi"] == xi)
        n = sum(1 for r in doc["mapping"] if r["xi"] == xi)
        office = [r for r in doc["mapping"] if r["xi"] == xi and r["set_name"] == "office"]
        extra = ""
        if office:
            extra = (f" (office: batch {np.mean([r['batch']['disparity'] for r in office]):.2f},"
                     f" incremental "
                     f"{np.mean([r['incremental']['disparity'] for r in office]):.2f})")
        parts.append(f"{_xi_label(xi)}: incremental lower disparity in {better}/{n}{extra}")
    rows.append(("Map shape (Procrustes disparity, lower is better)", PAPER["mapping_shape"],
                 "; ".join(parts)))
    return rows


# -- Markdown --------------------------------------------------------------------------------

def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _params_text(params: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in sorted(params.items())) or "defaults"


def _sweep_tables(doc: dict) -> list[str]:
    out = []
    grids = _grids(doc)
    bins = _bins(doc)
    labels = _bin_labels(bins)
    k = int(doc["config"]["descriptors"]["neighbours"])
    for sweep in _sweeps(doc):
        name, axis = sweep["name"], sweep["axis"]
        values = _axis_values(doc, sweep)
        if not values:
            continue
        out.append(f"### {name} ({sweep['descriptor']}, {axis} varied)\n")
        points = [r["params"] for r in _records(doc, "self", name)]
        if points:
            fixed = {k2: v for k2, v in points[0].items()
                     if k2 != axis and all(p.get(k2) == v for p in points)}
            out.append(f"Parameters common to all points: {_params_text(fixed)}. Plots: "
                       f"[recall](results/recall_{name}.png), "
                       f"[heading](results/heading_{name}.png), "
                       f"[cost](results/cost_{name}.png).\n")
        header = [axis] + [f"{g} @1 / @{k}" for g in grids] + ["lowest set @1 (grid)"]
        rows = []
        for v in values:
            cells = [f"{v:g}"]
            worst = (None, None)
            for g in grids:
                pooled = _pooled(_point(doc, name, v), g)
                cells.append(f"{_fmt(pooled['recall'][0], pct=True)} / "
                             f"{_fmt(pooled['recall'][-1], pct=True)}" if pooled else "–")
                if pooled and (worst[0] is None or pooled["recall1_min"] < worst[0]):
                    worst = (pooled["recall1_min"], g)
            cells.append(f"{_fmt(worst[0], pct=True)} ({worst[1]})" if worst[0] is not None
                         else "–")
            rows.append(cells)
        out.append("Recall at the 1st neighbour / within the first "
                   f"{k} (all sets pooled, weighted by queries):\n")
        out.append(_table(header, rows) + "\n")
        header = [axis, "grid"] + labels + ["correct"]
        rows = []
        for v in values:
            for g in [g for g in ("A", "D") if g in grids]:
                pooled = _pooled(_point(doc, name, v), g)
                if not pooled:
                    continue
                c = pooled["heading_counts"]
                total = sum(c)
                rows.append([f"{v:g}", g] + [_fmt(x / total if total else None, pct=True)
                                             for x in c] + [str(total)])
        out.append("Heading error over correct 1st matches (all sets):\n")
        out.append(_table(header, rows) + "\n")
        header = [axis, "grid", "nodes", "build s", "memory kB", "position ms", "pose ms"]
        rows = []
        sets = _sets(doc)
        for v in values:
            for g in grids:
                got = [(_grid(r, g)) for r in _point(doc, name, v) if _grid(r, g)]
                if not got:
                    continue
                nodes = sum(s["map_nodes"] for s, _ in got)
                rows.append([f"{v:g}", g, str(nodes),
                             _fmt(sum(t["build_s"] for _, t in got), 3),
                             _fmt(sum(s["memory_bytes"] for s, _ in got) / 1024, 0),
                             _fmt(_nanmean([t["position_ms"] for _, t in got]), 3),
                             _fmt(_nanmean([t["pose_ms"] for _, t in got]), 3)])
        out.append(f"Cost: build time and memory summed over the {len(sets)} set(s) "
                   f"({', '.join(sets)}); localization time per query image, mean over "
                   "sets:\n")
        out.append(_table(header, rows) + "\n")
        out.append("<details><summary>Per set</summary>\n")
        header = ["set", axis] + [f"{g} @1 / @{k}" for g in grids] + \
            [f"{g} P@{k}" for g in grids]
        rows = []
        for set_name in sets:
            for v in values:
                recs = [r for r in _point(doc, name, v) if r["set_name"] == set_name]
                cells = [set_name, f"{v:g}"]
                prec = []
                for g in grids:
                    got = _grid(recs[0], g) if recs else None
                    cells.append(f"{_fmt(got[0]['recall'][0], pct=True)} / "
                                 f"{_fmt(got[0]['recall'][-1], pct=True)}" if got else "–")
                    prec.append(_fmt(got[0]["precision"][-1], pct=True) if got else "–")
                rows.append(cells + prec)
        out.append("\n" + _table(header, rows) + "\n\n</details>\n")
    return out


def _nanmean(values: list) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def _variant_tables(doc: dict) -> list[str]:
    variants = doc["config"]["descriptors"]["variants"]
    if not variants:
        return []
    grids = _grids(doc)
    bins = _bins(doc)
    out = ["## Beyond the papers: other conditions\n",
           "The map is built from the day-light images of each set's grid; the queries are "
           "recorded in the same simulated scene under other conditions. Recall@1 (and the "
           "share of correct 1st matches with a heading error ≤ 2°), pooled over the sets "
           "listed. Plot: [variants](results/variants_recall.png).\n"]
    rows = []
    for v in [{"name": "self", "query": {}, "rotations": doc["config"]["descriptors"]
               ["rotations"]}] + variants:
        q = {k: val for k, val in v["query"].items()} if v["query"] else {}
        desc = ", ".join(f"{k}={val}" for k, val in q.items()
                         if val not in ("day", 0.01, 0, "grid", "fixed", [0.0, 0.0], None))
        for c in doc["config"]["descriptors"]["compare"]:
            if v["name"] != "self" and v.get("descriptors") and c["name"] not in v["descriptors"]:
                continue
            recs = _setting(doc, c["name"], v["name"])
            if not recs:
                continue
            cells = [v["name"], desc or "the map's own images", str(v["rotations"]), c["name"]]
            for g in grids:
                pooled = _pooled(recs, g)
                if pooled:
                    share = _share_within(pooled["heading_counts"], bins, 2.0)
                    cells.append(f"{_fmt(pooled['recall'][0], pct=True)} "
                                 f"({_fmt(share, pct=True)})")
                else:
                    cells.append("–")
            rows.append(cells)
    out.append(_table(["variant", "queries", "rotations", "descriptor"] +
                      [f"grid {g}" for g in grids], rows) + "\n")
    return out


def _mapping_tables(doc: dict) -> list[str]:
    if not doc["mapping"]:
        return []
    m = doc["config"]["mapping"]
    out = ["## Mapping: batch vs incremental (first seed)\n",
           f"Fourier signature ({m['coefficients']} coefficients per row) of the filtered "
           f"{m['rows']}×{m['cols']} panoramas, appearance only. Times are for the whole set, mean over seeds; disparity and "
           "4-neighbour preservation are means over seeds; *folded* counts the maps "
           "`detect_folds` flags as false minima. Plots: [time](results/mapping_time.png), "
           "maps vs grid: " + ", ".join(
               f"[{s}](results/map_{s}.png)"
               for s in dict.fromkeys(r["set_name"] for r in doc["mapping"])) + ".\n"]
    rows = []
    for (set_name, xi), recs in _mapping_groups(doc).items():
        for method in ("batch", "incremental"):
            m = [r[method] for r in recs]
            rows.append([set_name, str(recs[0]["images"]), _xi_label(xi), method,
                         _fmt(float(np.mean([x["seconds"][-1] for x in m])), 2),
                         _fmt(float(np.mean([x["disparity"] for x in m])), 3),
                         _fmt(float(np.mean([x["neighbours"] for x in m])), 3),
                         f"{sum(x['folded'] for x in m)}/{len(m)}"])
    out.append(_table(["set", "images", "relaxation", "method", "time s", "disparity",
                       "4-neighbours", "folded"], rows) + "\n")
    return out


_DEFINITIONS = """\
## What is measured

* **Correct match.** For a query image at true position *p*, the correct map nodes are those
  nearest to *p* by ground truth: every node whose true distance to *p* is within 1 cm of the
  smallest (a query half way between two nodes of a coarse grid has two correct nodes).
* **Recall@k** (eq. 19) = queries with a correct node among their first *k* candidates /
  queries (each query has one correct place, so "#total correct matches" = #queries).
  **Precision@k** (eq. 20, as in Gil et al. 2009) = correct nodes among the first *k*
  candidates of all queries / (*k* × queries); precision@1 = recall@1 without ties.
  The seed's "precision at the nearest neighbour / within three" corresponds to recall@1 and
  recall@3 here.
* **Test images**: every image of the set, each in {rotations} orientations: the working
  panorama rolled by whole columns, `np.roll(p, -s * cols // {rotations}, axis=1)`, i.e. the
  robot turned counter-clockwise by *s* × {step:g}°; its true heading relative to a node is its
  yaw plus that angle minus the node's yaw (all yaws are 0: every image faces +x).
* **Heading error** over the queries whose 1st candidate is correct, wrapped to ±180°; bins
  with the upper edges {bins} (the first bin, "0°", is below {first:g}°).
* **Memory**: bytes of what the map stores, every node's position vector and orientation
  record (Fourier: moduli float32 and complex64 coefficients; PCA: moduli and complex
  projections; Gist: band means and vertical cells) plus what the descriptor learned from the
  map (PCA: eigen-images, mean, classes, eigenvalues).
* **Build time**: fitting (PCA) plus describing the map's images and filling the store.
  **Localization time**: one query image at a time, describing it and finding its nearest
  nodes (position), plus the heading against the 1st candidate (pose); mean over
  {timing} queries. Times are wall-clock on a shared 2-core machine, single-threaded per
  task with other work running beside; read them as relative.
"""


def markdown_report(document: dict, plots: str = "results") -> str:
    """The Markdown report of a run: the papers' figures beside the measured ones, then the
    tables.

    Parameters
    ----------
    document : dict
        The JSON document of the run.
    plots : str
        Folder of the PNGs relative to the Markdown file.
    """
    meta = document.get("meta", {})
    cfg = document["config"]
    d = cfg["descriptors"]
    out = ["# Evaluation results\n",
           "Generated by `appmap.evaluation` from "
           f"`{meta.get('results_json', 'results.json')}`; regenerate this page with "
           f"`python -m appmap.evaluation.regenerate {meta.get('results_json', 'results.json')} "
           f"{meta.get('results_md', 'results.md')}` (`--plots` redraws the plots too).\n"]
    command = meta.get("command")
    if command:
        out.append(f"Full run: `{command}` (without the CLI: `python -m appmap.evaluation "
                   f"{meta.get('config_arg', 'CONFIG')} -o {meta.get('out_arg', 'OUT')}`), "
                   f"wall time {meta.get('wall_s', 0) / 60:.1f} min with "
                   f"{meta.get('workers', '?')} worker(s) on a {meta.get('cpu_count', '?')}-CPU "
                   f"machine ({meta.get('tasks', '?')} tasks"
                   + (f", code at revision `{meta['revision']}`" if meta.get("revision") else "")
                   + f", finished {meta.get('finished', '?')}).\n")
    out.append(_notes_header(document))
    out.append("## The papers' figures beside the measured ones\n")
    rows = [[what, paper, measured] for what, paper, measured in claims(document)]
    out.append(_table(["what", "paper", "measured here"], rows) + "\n")
    out.append(_explanations(document))
    if document["descriptors"]:
        out.append(_DEFINITIONS.format(rotations=d["rotations"], step=360 / d["rotations"],
                                       bins=", ".join(f"{b:g}°" for b in d["heading_bins_deg"]),
                                       first=d["heading_bins_deg"][0],
                                       timing=d["timing_queries"]))
        out.append("## Descriptor comparison (second seed)\n")
        out.append(f"Sets: {', '.join(d['sets'])}; maps on grids {', '.join(d['grids'])} "
                   f"(1-4 × the set's step); working panoramas {d['rows']}×{d['cols']}, "
                   f"homomorphic filter `{d['filter']}`"
                   + (f"; every {d['query_stride']}-th image as a query"
                      if d["query_stride"] > 1 else "") + ".\n")
        out += _sweep_tables(document)
        out += _variant_tables(document)
    out += _mapping_tables(document)
    text = "\n".join(out)
    return text.replace("](results/", f"]({plots}/") if plots != "results" else text


def _notes_header(doc: dict) -> str:
    return ("All images are rendered by this project's simulator (`recorders/sim`), not the "
            "seeds' real Bielefeld and laboratory images: the scenes are textured boxes with "
            "synthetic lighting, the sets have the papers' grid sizes and steps, and every image "
            "faces +x like the papers' sets. Differences from the papers are explained below "
            "the table.\n")


def _explanations(doc: dict) -> str:
    from appmap.evaluation.notes import explanations
    return explanations(doc)


def write_results_md(json_path: str | Path, md_path: str | Path) -> Path:
    """(Re)generate the Markdown report of a saved run.

    Parameters
    ----------
    json_path : Path
        The run's ``results.json`` (its PNGs beside it).
    md_path : Path
        Where the report goes; links to the PNGs are made relative to it.

    Returns
    -------
    Path
    """
    json_path, md_path = Path(json_path), Path(md_path)
    document = read_json(json_path)
    plots = os.path.relpath(json_path.resolve().parent, md_path.resolve().parent)
    _atomic_write(md_path, markdown_report(document, plots=Path(plots).as_posix()).encode())
    return md_path


# -- plain series for a viewer ---------------------------------------------------------------

def evaluation_series(document: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The run's curves as plain arrays, for a viewer bridge (``appmap.viz.rerun_bridge``).

    Returns
    -------
    dict
        Entity-like path -> (x, y) float64 arrays, e.g.
        ``descriptors/fourier-coefficients/living-room/A/recall@1`` (x: the swept parameter)
        and ``mapping/office/xi0.1/incremental/seconds`` (x: images).
    """
    series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for sweep in _sweeps(document) if document["descriptors"] else []:
        for set_name in _sets(document):
            recs = sorted(_records(document, "self", sweep["name"], set_name),
                          key=lambda r: r["axis_value"])
            for g in _grids(document):
                got = [(r["axis_value"], _grid(r, g)) for r in recs if _grid(r, g)]
                if not got:
                    continue
                x = np.array([v for v, _ in got], dtype=np.float64)
                base = f"descriptors/{sweep['name']}/{set_name}/{g}"
                for k in range(len(got[0][1][0]["recall"])):
                    series[f"{base}/recall@{k + 1}"] = (
                        x, np.array([s["recall"][k] for _, (s, _) in got], dtype=np.float64))
                series[f"{base}/memory_bytes"] = (
                    x, np.array([s["memory_bytes"] for _, (s, _) in got], dtype=np.float64))
                for name in ("build_s", "position_ms", "pose_ms"):
                    series[f"{base}/{name}"] = (x, np.array(
                        [np.nan if t[name] is None else t[name] for _, (_, t) in got],
                        dtype=np.float64))
    for r in document["mapping"]:
        label = "default" if r["xi"] is None else f"xi{r['xi']:g}"
        for method in ("batch", "incremental"):
            key = f"mapping/{r['set_name']}/{label}/seed{r['seed']}/{method}/seconds"
            series[key] = (np.array(r[method]["sizes"], dtype=np.float64),
                           np.array(r[method]["seconds"], dtype=np.float64))
    return series
