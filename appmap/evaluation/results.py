"""The JSON document of an evaluation run, and the lookups the plots and the report read it
with.

Everything downstream works on this plain document (:func:`results_document`), so the report
can be regenerated from a saved ``results.json`` alone (:mod:`appmap.evaluation.regenerate`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from appmap.atomic import atomic_write_text
from appmap.params import to_plain

__all__ = [
    "results_document",
    "deterministic",
    "write_json",
    "read_json",
    "evaluation_series",
    "json_value",
    "records_of",
    "grid_scores",
    "sweeps_of",
    "sets_of",
    "grids_of",
    "bins_of",
    "bin_labels",
    "pooled_over",
    "share_within",
    "point_records",
    "setting_records",
    "sweep_of",
    "axis_values",
    "xi_label",
    "fmt",
]

SCHEMA = 1
#: Fields holding measured times: left out when runs are compared.
TIMING_FIELDS = ("times", "seconds", "meta")


def json_value(value: Any) -> Any:
    """A result record (or a list, a table of them) as a value of the JSON document:
    :func:`appmap.params.to_plain` with non-finite floats as null, and a record's ``params``
    pairs as a table."""
    if is_dataclass(value) and not isinstance(value, type):
        out = {f.name: json_value(getattr(value, f.name)) for f in fields(value)
               if not isinstance(getattr(value, f.name), np.ndarray)}  # layouts: plots only
        if "params" in out and isinstance(value.params, tuple):
            out["params"] = {k: json_value(v) for k, v in value.params}
        return out
    if isinstance(value, dict):
        return {str(k): json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_value(v) for v in value]
    return to_plain(value, strict_json=True)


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
    desc = _merge_descriptor([json_value(r) for r in descriptor_results])
    return {"schema": SCHEMA, "meta": json_value(meta), "config": json_value(config),
            "descriptors": desc, "mapping": [json_value(r) for r in mapping_results]}


def deterministic(document: Any) -> Any:
    """The document without measured times (what must agree between runs)."""
    if isinstance(document, dict):
        return {k: deterministic(v) for k, v in document.items() if k not in TIMING_FIELDS}
    if isinstance(document, list):
        return [deterministic(v) for v in document]
    return document


def write_json(path: str | Path, document: dict) -> Path:
    """Write ``document`` (sorted keys, two-space indent) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(document, indent=1, sort_keys=True) + "\n")
    return path


def read_json(path: str | Path) -> dict:
    return json.loads(Path(path).read_text())


# -- lookups: the records of a setting, pooled scores, formatting ------------------------

def records_of(doc: dict, variant: str | None = None, study: str | None = None,
             set_name: str | None = None) -> list[dict]:
    return [r for r in doc["descriptors"]
            if (variant is None or r["variant"] == variant)
            and (study is None or r["study"] == study)
            and (set_name is None or r["set_name"] == set_name)]


def grid_scores(rec: dict, grid: str) -> tuple[dict, dict] | None:
    for s, t in zip(rec["scores"], rec["times"]):
        if s["grid"] == grid:
            return s, t
    return None


def sweeps_of(doc: dict) -> list[dict]:
    return doc["config"]["descriptors"]["sweeps"]


def sets_of(doc: dict) -> list[str]:
    return list(doc["config"]["descriptors"]["sets"])


def grids_of(doc: dict) -> list[str]:
    return list(doc["config"]["descriptors"]["grids"])


def bins_of(doc: dict) -> list[float]:
    return list(doc["config"]["descriptors"]["heading_bins_deg"])


def bin_labels(bins: list[float]) -> list[str]:
    labels = []
    for i, b in enumerate(bins):
        labels.append("0°" if i == 0 and b <= 0.5 else f"≤{b:g}°")
    labels.append(f">{bins[-1]:g}°")
    return labels


def pooled_over(recs: list[dict], grid: str) -> dict | None:
    """Scores of one grid pooled over sets: recall/precision weighted by queries, heading
    counts summed."""
    rows = [g[0] for r in recs if (g := grid_scores(r, grid)) is not None]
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


def share_within(counts: list[int], bins: list[float], limit: float) -> float | None:
    total = sum(counts)
    if not total:
        return None
    upto = [i for i, b in enumerate(bins) if b <= limit + 1e-9]
    return sum(counts[: (upto[-1] + 1)]) / total if upto else 0.0


def point_records(doc: dict, sweep_name: str, value: float) -> list[dict]:
    return [r for r in records_of(doc, "self", sweep_name)
            if r["axis_value"] is not None and abs(r["axis_value"] - value) < 1e-9]


def setting_records(doc: dict, name: str, variant: str = "self") -> list[dict]:
    """Records of a compare entry under a variant; in the self test, a sweep point with the
    same descriptor and parameters stands for it."""
    recs = records_of(doc, variant, name)
    if recs or variant != "self":
        return recs
    entry = next((c for c in doc["config"]["descriptors"]["compare"] if c["name"] == name), None)
    if entry is None:
        return []
    params = {k: v for k, v in entry["params"]}
    return [r for r in records_of(doc, "self")
            if r["descriptor"] == entry["descriptor"] and r["params"] == params]


def fmt(value: float | None, digits: int = 3, pct: bool = False) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{100 * value:.1f}%" if pct else f"{value:.{digits}f}"


def sweep_of(doc: dict, descriptor: str, axis: str) -> dict | None:
    return next((s for s in sweeps_of(doc) if s["descriptor"] == descriptor and s["axis"] == axis),
                None)


def axis_values(doc: dict, sweep: dict) -> list[float]:
    return sorted({r["axis_value"] for r in records_of(doc, "self", sweep["name"])})


def xi_label(xi: float | None) -> str:
    return "project default" if xi is None else f"ξ={xi:g}"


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
    for sweep in sweeps_of(document) if document["descriptors"] else []:
        for set_name in sets_of(document):
            recs = sorted(records_of(document, "self", sweep["name"], set_name),
                          key=lambda r: r["axis_value"])
            for g in grids_of(document):
                got = [(r["axis_value"], grid_scores(r, g)) for r in recs if grid_scores(r, g)]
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
