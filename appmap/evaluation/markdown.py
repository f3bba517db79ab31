"""The Markdown report of an evaluation run: the papers' figures beside the measured ones
(:func:`claims`), the definitions, and the tables of every sweep, variant and mapping study.
"""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from appmap.atomic import atomic_write_text
from appmap.evaluation.results import (
    axis_values,
    bin_labels,
    bins_of,
    fmt,
    grid_scores,
    grids_of,
    point_records,
    pooled_over,
    read_json,
    records_of,
    sets_of,
    setting_records,
    share_within,
    sweep_of,
    sweeps_of,
    xi_label,
)

__all__ = ["markdown_report", "write_results_md", "claims", "PAPER"]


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


def claims(doc: dict) -> list[tuple[str, str, str]]:
    """(what, paper, measured) rows of the comparison table, from a run's JSON document."""
    rows: list[tuple[str, str, str]] = []
    bins = bins_of(doc)
    grids = grids_of(doc)
    fourier = sweep_of(doc, "fourier", "coefficients")
    if fourier:
        values = axis_values(doc, fourier)
        per_grid = []
        for g in grids:
            fewest = next((v for v in values
                           if (got := [grid_scores(r, g)[0]["recall"][0]
                                       for r in point_records(doc, fourier["name"], v)
                                       if grid_scores(r, g)])
                           and min(got) >= 0.92), None)
            per_grid.append(f"{g} {f'{fewest:g}' if fewest is not None else 'never'}")
        per_set = []
        for set_name in sets_of(doc):
            fewest = None
            for v in values:
                got = [grid_scores(r, g)[0]["recall"][0]
                       for r in point_records(doc, fourier["name"], v)
                       if r["set_name"] == set_name for g in grids if grid_scores(r, g)]
                if got and min(got) >= 0.92:
                    fewest = v
                    break
            per_set.append(f"{set_name} {f'{fewest:g}' if fewest is not None else 'never'}")
        text = ("fewest coefficients with recall@1 ≥ 92% on every set, per grid: "
                + ", ".join(per_grid) + "; on every grid, per set: " + ", ".join(per_set))
        upto15 = [v for v in values if v <= 15]
        if upto15:
            worst = min(((grid_scores(r, g)[0]["recall"][0], r["set_name"], g)
                         for r in point_records(doc, fourier["name"], max(upto15))
                         for g in grids if grid_scores(r, g)), default=None)
            if worst:
                text += (f"; lowest recall@1 at {max(upto15):g} coefficients: "
                         f"{fmt(worst[0], pct=True)} ({worst[1]}, grid {worst[2]})")
        rows.append(("Fourier signature, recall@1 against coefficients per row",
                     PAPER["fourier_recall"], text))
        for g, limit, key in (("A", 2.0, "fourier_heading_A"), ("D", 5.0, "fourier_heading_D")):
            if g not in grids:
                continue
            v = 5.0 if 5.0 in values else (values[0] if values else None)
            pooled = (pooled_over(point_records(doc, fourier["name"], v), g)
                      if v is not None else None)
            share = share_within(pooled["heading_counts"], bins, limit) if pooled else None
            rows.append((f"Fourier signature, {v:g} coefficients, grid {g}: heading error "
                         f"≤ {limit:g}°", PAPER[key],
                         f"{fmt(share, pct=True)} of {sum(pooled['heading_counts'])} correct "
                         f"matches" if pooled else "–"))
    gist_entry = next((c for c in doc["config"]["descriptors"]["compare"]
                       if c["descriptor"] == "gist"), None)
    if gist_entry:
        recs = setting_records(doc, gist_entry["name"])
        parts = []
        for g in grids:
            pooled = pooled_over(recs, g)
            if pooled:
                parts.append(f"{g}: @1 {fmt(pooled['recall'][0], pct=True)} (lowest set "
                             f"{fmt(pooled['recall1_min'], pct=True)}), @3 "
                             f"{fmt(pooled['recall'][-1], pct=True)}")
        rows.append((f"Gist-Gabor ({gist_entry['name']}), recall", PAPER["gist_recall"],
                     "; ".join(parts)))
        parts = []
        for g in grids:
            pooled = pooled_over(recs, g)
            if pooled and sum(pooled["heading_counts"]):
                c = pooled["heading_counts"]
                parts.append(f"{g}: {fmt(c[0] / sum(c), pct=True)} below 0.5°, "
                             f"{fmt(c[-1] / sum(c), pct=True)} above {bins[-1]:g}°")
        rows.append((f"Gist-Gabor ({gist_entry['name']}), heading", PAPER["gist_heading"],
                     "; ".join(parts)))
    pca = sweep_of(doc, "pca", "rotations")
    if pca:
        values = axis_values(doc, pca)
        parts = []
        for v in values:
            cells = []
            for g in grids:
                pooled = pooled_over(point_records(doc, pca["name"], v), g)
                if pooled:
                    cells.append(f"{g} {fmt(pooled['recall'][0], pct=True)}")
            parts.append(f"{v:g} rotations: " + ", ".join(cells))
        rows.append(("Rotational PCA, recall@1 against rotations", PAPER["pca_recall"],
                     "; ".join(parts)))
        for v, limit, key, shown in ((8.0, 1.0, "pca_heading_8", ("A",)),
                                     (16.0, 2.0, "pca_heading_16", ("B", "C", "D"))):
            if v not in values:
                continue
            cells = []
            for g in shown:
                pooled = pooled_over(point_records(doc, pca["name"], v), g)
                if pooled and sum(pooled["heading_counts"]):
                    c = pooled["heading_counts"]
                    cells.append(f"{g}: {fmt(share_within(c, bins, limit), pct=True)} ≤ "
                                 f"{limit:g}°, {fmt(c[-1] / sum(c), pct=True)} > {bins[-1]:g}°")
            rows.append((f"Rotational PCA, {v:g} rotations, heading", PAPER[key],
                         "; ".join(cells)))
    cost_parts = []
    for c in doc["config"]["descriptors"]["compare"]:
        recs = setting_records(doc, c["name"])
        got = [grid_scores(r, "A") for r in recs if grid_scores(r, "A")]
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
        for (_s, x), recs in groups.items():
            if x != xi:
                continue
            for r in recs:
                total += 1
                faster += r["incremental"]["seconds"][-1] < r["batch"]["seconds"][-1]
        parts.append(f"{xi_label(xi)}: incremental faster in {faster}/{total} maps")
    rows.append(("Build time of the whole set, incremental vs batch", PAPER["mapping_time"],
                 "; ".join(parts)))
    parts = []
    for xi in xis:
        b = sum(r["batch"]["folded"] for r in doc["mapping"] if r["xi"] == xi)
        i = sum(r["incremental"]["folded"] for r in doc["mapping"] if r["xi"] == xi)
        n = sum(1 for r in doc["mapping"] if r["xi"] == xi)
        parts.append(f"{xi_label(xi)}: batch {b}/{n}, incremental {i}/{n} folded")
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
        parts.append(f"{xi_label(xi)}: incremental lower disparity in {better}/{n}{extra}")
    rows.append(("Map shape (Procrustes disparity, lower is better)", PAPER["mapping_shape"],
                 "; ".join(parts)))
    return rows


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _params_text(params: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in sorted(params.items())) or "defaults"


def _sweep_tables(doc: dict) -> list[str]:
    out = []
    grids = grids_of(doc)
    bins = bins_of(doc)
    labels = bin_labels(bins)
    k = int(doc["config"]["descriptors"]["neighbours"])
    for sweep in sweeps_of(doc):
        name, axis = sweep["name"], sweep["axis"]
        values = axis_values(doc, sweep)
        if not values:
            continue
        out.append(f"### {name} ({sweep['descriptor']}, {axis} varied)\n")
        points = [r["params"] for r in records_of(doc, "self", name)]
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
                pooled = pooled_over(point_records(doc, name, v), g)
                cells.append(f"{fmt(pooled['recall'][0], pct=True)} / "
                             f"{fmt(pooled['recall'][-1], pct=True)}" if pooled else "–")
                if pooled and (worst[0] is None or pooled["recall1_min"] < worst[0]):
                    worst = (pooled["recall1_min"], g)
            cells.append(f"{fmt(worst[0], pct=True)} ({worst[1]})" if worst[0] is not None
                         else "–")
            rows.append(cells)
        out.append("Recall at the 1st neighbour / within the first "
                   f"{k} (all sets pooled, weighted by queries):\n")
        out.append(_table(header, rows) + "\n")
        header = [axis, "grid"] + labels + ["correct"]
        rows = []
        for v in values:
            for g in [g for g in ("A", "D") if g in grids]:
                pooled = pooled_over(point_records(doc, name, v), g)
                if not pooled:
                    continue
                c = pooled["heading_counts"]
                total = sum(c)
                rows.append([f"{v:g}", g] + [fmt(x / total if total else None, pct=True)
                                             for x in c] + [str(total)])
        out.append("Heading error over correct 1st matches (all sets):\n")
        out.append(_table(header, rows) + "\n")
        header = [axis, "grid", "nodes", "build s", "memory kB", "position ms", "pose ms"]
        rows = []
        sets = sets_of(doc)
        for v in values:
            for g in grids:
                got = [(grid_scores(r, g)) for r in point_records(doc, name, v)
                       if grid_scores(r, g)]
                if not got:
                    continue
                nodes = sum(s["map_nodes"] for s, _ in got)
                rows.append([f"{v:g}", g, str(nodes),
                             fmt(sum(t["build_s"] for _, t in got), 3),
                             fmt(sum(s["memory_bytes"] for s, _ in got) / 1024, 0),
                             fmt(_nanmean([t["position_ms"] for _, t in got]), 3),
                             fmt(_nanmean([t["pose_ms"] for _, t in got]), 3)])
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
                recs = [r for r in point_records(doc, name, v) if r["set_name"] == set_name]
                cells = [set_name, f"{v:g}"]
                prec = []
                for g in grids:
                    got = grid_scores(recs[0], g) if recs else None
                    cells.append(f"{fmt(got[0]['recall'][0], pct=True)} / "
                                 f"{fmt(got[0]['recall'][-1], pct=True)}" if got else "–")
                    prec.append(fmt(got[0]["precision"][-1], pct=True) if got else "–")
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
    grids = grids_of(doc)
    bins = bins_of(doc)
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
            recs = setting_records(doc, c["name"], v["name"])
            if not recs:
                continue
            cells = [v["name"], desc or "the map's own images", str(v["rotations"]), c["name"]]
            for g in grids:
                pooled = pooled_over(recs, g)
                if pooled:
                    share = share_within(pooled["heading_counts"], bins, 2.0)
                    cells.append(f"{fmt(pooled['recall'][0], pct=True)} "
                                 f"({fmt(share, pct=True)})")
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
           f"{m['rows']}×{m['cols']} panoramas, appearance only. Times are for the whole set, "
           "mean over seeds; disparity and 4-neighbour preservation are means over seeds; "
           "*folded* counts the maps `detect_folds` flags as false minima. "
           "Plots: [time](results/mapping_time.png), maps vs grid: " + ", ".join(
               f"[{s}](results/map_{s}.png)"
               for s in dict.fromkeys(r["set_name"] for r in doc["mapping"])) + ".\n"]
    rows = []
    for (set_name, xi), recs in _mapping_groups(doc).items():
        for method in ("batch", "incremental"):
            m = [r[method] for r in recs]
            rows.append([set_name, str(recs[0]["images"]), xi_label(xi), method,
                         fmt(float(np.mean([x["seconds"][-1] for x in m])), 2),
                         fmt(float(np.mean([x["disparity"] for x in m])), 3),
                         fmt(float(np.mean([x["neighbours"] for x in m])), 3),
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
    md_path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(md_path, markdown_report(document, plots=Path(plots).as_posix()))
    return md_path
