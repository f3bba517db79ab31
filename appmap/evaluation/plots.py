"""The PNG plots of an evaluation run (matplotlib, Agg backend): recall, heading error and
cost against each sweep's parameter, the variants, and the mapping times and layouts.

The map layouts are not in the JSON document, so their plots are drawn during the run; the
rest can be redrawn from a saved ``results.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from appmap.atomic import atomic_path
from appmap.evaluation.results import (
    bin_labels,
    bins_of,
    grid_scores,
    grids_of,
    point_records,
    pooled_over,
    records_of,
    sets_of,
    setting_records,
    sweeps_of,
    xi_label,
)

__all__ = ["write_plots"]


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


_GRID_COLOURS = {"A": "tab:blue", "B": "tab:orange", "C": "tab:green", "D": "tab:red"}


def _plot_sweep(doc: dict, sweep: dict, out: Path) -> list[Path]:
    plt = _pyplot()
    sets, grids = sets_of(doc), grids_of(doc)
    name, axis = sweep["name"], sweep["axis"]
    files = []
    recs = records_of(doc, "self", name)
    if not recs:
        return files
    fig, axes = plt.subplots(1, len(sets), figsize=(max(6.5, 4.2 * len(sets)), 3.4),
                             squeeze=False)
    for ax, set_name in zip(axes[0], sets):
        mine = sorted(records_of(doc, "self", name, set_name), key=lambda r: r["axis_value"])
        for g in grids:
            xs = [r["axis_value"] for r in mine if grid_scores(r, g)]
            r1 = [grid_scores(r, g)[0]["recall"][0] for r in mine if grid_scores(r, g)]
            r3 = [grid_scores(r, g)[0]["recall"][-1] for r in mine if grid_scores(r, g)]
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

    bins = bins_of(doc)
    labels = bin_labels(bins)
    shown = [g for g in ("A", "D") if g in grids] or grids[:1]
    fig, axes = plt.subplots(1, len(shown), figsize=(max(6.5, 4.5 * len(shown)), 3.2),
                             squeeze=False)
    values = sorted({r["axis_value"] for r in recs})
    colours = plt.cm.viridis(np.linspace(0, 1, len(labels)))
    for ax, g in zip(axes[0], shown):
        bottom = np.zeros(len(values))
        shares = []
        for v in values:
            pooled = pooled_over(point_records(doc, name, v), g)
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
            mine = sorted(records_of(doc, "self", name, set_name), key=lambda r: r["axis_value"])
            for g in grids:
                xs, ys = [], []
                for r in mine:
                    got = grid_scores(r, g)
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
    grids = [g for g in ("A", "D") if g in grids_of(doc)] or grids_of(doc)[:1]
    fig, axes = plt.subplots(1, len(grids), figsize=(5.5 * len(grids), 3.6), squeeze=False)
    width = 0.8 / max(1, len(compare))
    for ax, g in zip(axes[0], grids):
        for j, c in enumerate(compare):
            ys = []
            for v in names:
                pooled = pooled_over(setting_records(doc, c, v), g)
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
                        label=f"{method} {xi_label(xi)}")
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
                    ax.set_title(f"{method} {xi_label(r.xi)}\ndisp {m.disparity:.2f}"
                                 f"{' FOLDED' if m.folded else ''}", fontsize=7)
            fig.suptitle(f"{set_name} (seed {first_seed}): map (yellow, aligned by a "
                         "similarity) vs true grid (red)", fontsize=8)
            fig.tight_layout()
            files.append(_save(fig, out / f"map_{set_name}.png"))
    return files


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=path.suffix) as tmp:
        fig.savefig(tmp, dpi=72)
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
        for sweep in sweeps_of(document):
            files += _plot_sweep(document, sweep, out)
        files += _plot_variants(document, out)
    files += _plot_mapping(document, mapping_results, out)
    return files
