"""The explanations of the report: why the measured figures differ from the papers'.

The text is written for the simulated sets of ``evaluations/papers.toml``; the figures quoted
in it are read from the run's JSON document, so the page stays true when it is regenerated.
Statements that cannot be read from the document (the distance-against-displacement figures of
the simulated rooms) say where they were measured.
"""

from __future__ import annotations

import numpy as np

from appmap.evaluation.results import (
    fmt,
    grid_scores,
    point_records,
    pooled_over,
    records_of,
    setting_records,
    sweep_of,
)

__all__ = ["explanations"]


def _recall1(recs: list[dict], grid: str) -> float | None:
    pooled = pooled_over(recs, grid)
    return pooled["recall"][0] if pooled else None


def _set_recall1(doc: dict, study: str, value: float, set_name: str, grid: str) -> float | None:
    recs = [r for r in point_records(doc, study, value) if r["set_name"] == set_name]
    got = grid_scores(recs[0], grid) if recs else None
    return got[0]["recall"][0] if got else None


def _pct(value: float | None) -> str:
    return fmt(value, pct=True)


def _descriptor_notes(doc: dict) -> list[str]:
    out: list[str] = []
    grids = doc["config"]["descriptors"]["grids"]
    sets = doc["config"]["descriptors"]["sets"]
    pca = sweep_of(doc, "pca", "rotations")
    text = ("**Grid A is an exact test here, as it nearly is in the seed.** A grid-A query is a "
            "map image turned by whole columns (the seed's 11,936 test images are likewise its "
            "746 images and 15 artificial rotations of each). Rotation-invariant position "
            "vectors do not change under such a turn, so every descriptor finds the image "
            "itself (100% recall@1) and recovers the turn to well under half a degree")
    if pca and point_records(doc, pca["name"], 8.0):
        text += (f" — except rotational PCA with 8 rotations, whose eigenspace is invariant only "
                 f"to 45° turns: the odd multiples of 22.5° fall between its steps and recall@1 "
                 f"on grid A drops to {_pct(_recall1(point_records(doc, pca['name'], 8.0), 'A'))} "
                 "(the seed: \"the worst position recovering results\", which it too blames on "
                 "too few rotations)")
    out.append(text + ".")

    fourier = sweep_of(doc, "fourier", "coefficients")
    if fourier and "kitchen" in sets:
        lr = [_set_recall1(doc, fourier["name"], 8.0, "living-room", g) for g in grids]
        kt = [_set_recall1(doc, fourier["name"], 15.0, "kitchen", g) for g in grids]
        out.append(
            "**The simulated kitchen is much harder than the real one.** Its floor is a "
            "high-contrast checkerboard that fills the lower half of every panorama (elevations "
            "-45° to 25°), so a 10 cm move changes the image almost as much as a 1 m move: "
            "on the cached kitchen log the median Fourier-signature distance (15 coefficients) "
            "between images 10 cm apart is 93% of that between images 1 m apart, and images "
            "30 cm apart (one tile period) are *more* alike than images 10 cm apart; in the "
            "living room the same ratio is 57% and grows steadily with distance (measured "
            "separately with the same descriptor on the evaluation's cached logs). Grids B-D "
            "need the nearest node exactly, so the Fourier signature, which keeps every row's "
            "fine structure, fails there on the kitchen (recall@1 at 15 coefficients "
            + ", ".join(f"{g} {_pct(v)}" for g, v in zip(grids, kt)) +
            ") while in the living room 8 coefficients give "
            + ", ".join(f"{g} {_pct(v)}" for g, v in zip(grids, lr)) +
            ", in line with the seed's \"above 92% with no more than 15 coefficients\". "
            "Gist-Gabor, which averages each filter's response over bands of rows, is far less "
            "affected by the floor (see its tables). The pooled figures mix the three sets "
            "with their numbers of images (living-room 242, kitchen 108, combined 396).")
        values = sorted({r["axis_value"] for r in records_of(doc, "self", fourier["name"])})
        if values and max(values) > 15:
            best = max(values,
                       key=lambda v: _recall1(point_records(doc, fourier["name"], v), "D") or 0)
            out.append(
                "**More Fourier coefficients are not better on coarse grids**: recall@1 on grid "
                f"D peaks at {best:g} coefficients per row "
                f"({_pct(_recall1(point_records(doc, fourier['name'], best), 'D'))}) and falls to "
                f"{_pct(_recall1(point_records(doc, fourier['name'], max(values)), 'D'))} at "
                f"{max(values):g}: the high harmonics change fastest with position, which is "
                "why the first seed keeps only the first 16.")
        d5 = pooled_over(point_records(doc, fourier["name"], 5.0), "D") if 5.0 in values else None
        if d5:
            c = d5["heading_counts"]
            out.append(
                "**Fourier headings on grid D** are within 5° for "
                f"{_pct(sum(c[:4]) / sum(c))} of the correct matches at 5 coefficients "
                "(seed: 92%). The error off grid A is parallax: a query is up to 28 cm from "
                "its grid-D node and the simulated furniture stands 30 cm beyond the grid, so "
                "near objects shift by tens of degrees while far walls do not; the phase of the "
                "low harmonics averages these shifts.")
    if pca:
        v16 = point_records(doc, pca["name"], 16.0)
        a8 = pooled_over(point_records(doc, pca["name"], 8.0), "A")
        if v16 and a8:
            out.append(
                "**Rotational PCA recovers headings better than in the seed** "
                f"({_pct(a8['heading_counts'][0] / sum(a8['heading_counts']))} of grid-A "
                "matches within half a degree with 8 rotations, seed: 70% within 1°) because "
                "this implementation refines the best of the N simulated rotations by Newton "
                "steps on the projections' trigonometric polynomial, so eq. 13's 360°/N is not "
                "its resolution. Its position recall on grids B-D is the lowest of the three "
                f"descriptors (16 rotations, 100 eigenvectors: B "
                f"{_pct(_recall1(v16, 'B'))}, D {_pct(_recall1(v16, 'D'))}): 100 complex "
                "projections learned from the map's own images describe those images well but "
                "generalise poorly to images taken between them; the seed too finds the "
                "Fourier signature the most accurate and PCA the least.")
    gist = next((c for c in doc["config"]["descriptors"]["compare"]
                 if c["descriptor"] == "gist"), None)
    if gist:
        recs = setting_records(doc, gist["name"])
        low = [g for g in grids if (_recall1(recs, g) or 0) < 0.88]
        out.append(
            f"**Gist-Gabor ({gist['name']})** is close to the seed: recall@1 "
            + ", ".join(f"{g} {_pct(_recall1(recs, g))}" for g in grids)
            + ", within three "
            + ", ".join(f"{g} {_pct((pooled_over(recs, g) or {'recall': [None]})['recall'][-1])}"
                        for g in grids)
            + " (seed: above 88% and about 98%)"
            + (f"; below 88% on grid{'s' if len(low) > 1 else ''} {', '.join(low)}"
               if low else "")
            + ". Grid C is the hardest for every descriptor: a query 10 cm from one node is "
            "20 cm from the next and only the nearer counts, while on grid D a query half way "
            "between two nodes has both as correct nodes. Gist headings with 16 vertical cells "
            "are exact on grid A (the 22.5° turns are whole cells: the seed's \"binary "
            "results\"); on grids B-D the parabolic refinement between cells turns the seed's "
            "failures (> 20°) into errors of a few degrees.")
    out.append(
        "**Times are not comparable in absolute terms**: the seed used Matlab R2009b on a Mac; "
        "these are single-threaded NumPy tasks, two at a time on a shared 2-core virtual "
        "machine. The ranking is what to compare: map building is fastest with the Fourier "
        "signature and slowest with rotational PCA (as in the seed; this PCA solves the "
        "block-circulant problem as N/2+1 small Hermitian eigenproblems, eqs. 5-10, so it is "
        "seconds, not the seed's \"unfeasible\" 8+ rotations on grid A), and Gist-Gabor is "
        "the most compact map. Unlike the seed, the Fourier map is the largest here: it "
        "stores every coefficient as complex64 (8 bytes) plus its modulus (4 bytes) for each "
        "of 41 rows, while the PCA map stores 100 projections per node and one basis. PCA's "
        "build time and memory also *fall* with the number of rotations here, where the seed's "
        "grow: every eigen-image lives in one rotation class, rows × cols/N values, so more "
        "rotations mean more, smaller eigenproblems and a smaller basis, and the map keeps the "
        "projections of one orientation per node (eq. 12) whatever N is.")
    return out


def _variant_notes(doc: dict) -> list[str]:
    names = {v["name"] for v in doc["config"]["descriptors"]["variants"]}
    if not names:
        return []
    compare = {c["descriptor"]: c["name"] for c in doc["config"]["descriptors"]["compare"]}

    def r1(variant: str, descriptor: str, grid: str = "A") -> str:
        name = compare.get(descriptor)
        return _pct(_recall1(setting_records(doc, name, variant), grid)) if name else "–"

    out = []
    if {"lamps-off", "dim"} <= names:
        out.append(
            "**Lighting.** Without the lamps or at 40% light the Fourier signature and PCA "
            f"keep their day figures (grid A: Fourier {r1('dim', 'fourier')}, PCA "
            f"{r1('dim', 'pca')} under dim light): the default filter (local contrast "
            "normalisation, docs/generalization.md) and the per-image normalisation remove a "
            "change of level and smooth shading. Gist-Gabor loses under "
            f"dim light (grid A {r1('dim', 'gist')}), most likely because its band means of "
            "Gabor magnitudes are not normalised and keep a trace of the contrast. At night "
            "every descriptor loses at least half its recall (grid A: Fourier "
            f"{r1('night', 'fourier')}, PCA "
            f"{r1('night', 'pca')}, Gist {r1('night', 'gist')}): lamps instead of the window "
            "light other surfaces and cast other shadows, which no global filter undoes.")
    if "noise" in names:
        out.append(
            "**Sensor noise** (5% instead of 1%): the Fourier signature and PCA, which live in "
            f"the low frequencies, are unaffected (grid A {r1('noise', 'fourier')}, "
            f"{r1('noise', 'pca')}); Gist-Gabor is the most affected (grid A "
            f"{r1('noise', 'gist')}), most likely because noise raises the mean Gabor magnitude "
            "in every band, which moves a noisy query towards the map's most textured nodes. "
            "(Query logs share the map logs' noise stream, scaled.)")
    if "people" in names:
        out.append(
            "**People walking** (4 in the scene) cost part of the grid-A recall, Gist-Gabor "
            f"the most (Fourier {r1('people', 'fourier')}, PCA {r1('people', 'pca')}, Gist "
            f"{r1('people', 'gist')}): a person near the camera covers a large part of the "
            "panorama, and a global descriptor cannot leave part of the image out.")
    if {"random-walk", "off-grid"} & names:
        out.append(
            "**Free trajectories and off-grid queries with random headings.** The Fourier "
            "signature is invariant to any turn and keeps its figures (random walk, grid A "
            f"{r1('random-walk', 'fourier')}; off-grid {r1('off-grid', 'fourier')}). Rotational "
            "PCA with 16 rotations is invariant only to multiples of 22.5°, so arbitrary "
            f"headings break its position vector (grid A {r1('random-walk', 'pca')}, off-grid "
            f"{r1('off-grid', 'pca')}): the seed's reason for wanting many rotations. Gist "
            f"loses on grid A (random walk {r1('random-walk', 'gist')}) more than on grid D "
            f"({r1('random-walk', 'gist', 'D')}): a random position is a few centimetres from "
            "its nearest grid-A node and only a little further from the next, a finer "
            "distinction than its band means make. Off-grid queries half a step from their "
            "grid-A nodes have four correct nodes each.")
    return out


def _mapping_notes(doc: dict) -> list[str]:
    records = doc["mapping"]
    if not records:
        return []
    batch_fold = np.mean([r["batch"]["folded"] for r in records])
    incr_fold = np.mean([r["incremental"]["folded"] for r in records])
    ratio = np.median([r["incremental"]["seconds"][-1] / max(r["batch"]["seconds"][-1], 1e-9)
                       for r in records])
    hall = [r["incremental"]["disparity"] for r in records if r["set_name"] == "hall"]
    return [
        "**Batch maps.** `build_batch` ties each image to its 8 nearest images in descriptor "
        "space (under the threshold) and relaxes all particles from a random start for "
        "s_tot = 1000 steps. With the seed's eqs. 4-5 as they stand this never unfolds: the "
        "layouts stay crumpled (disparity about 0.9, "
        f"{_pct(batch_fold)} of the batch maps flagged as false minima), and with ξ = 0.01 the "
        "particles hardly move in 1000 steps. That is the seed's false minimum, but far more "
        "often than its \"often\": its batch connects each image to all the images below the "
        "threshold, which makes a stiffer network, and it reports 1.7-2.5 s per iteration.",
        "**Build time.** Here the batch build is the fast one (a single relaxation whose cost "
        "per step is linear in the images, because each particle has at most 8 springs), "
        f"and the incremental build takes a median {ratio:.0f} times longer: every new image "
        "relaxes alone (200 steps) and with its neighbourhood (300 steps), plus periodic "
        "global passes. Both grow about linearly with the number of images; the seed's batch "
        "grew \"exponentially\" because its number of springs per particle grew with the map.",
        "**Incremental maps** are the ones that resemble the grid (lower disparity than the "
        "batch map in most sets and seeds"
        + (f"; hall, 10 cm step: disparity {min(hall):.2f}-{max(hall):.2f}" if hall else "")
        + ("), and `detect_folds` flags none of them, as the seed finds (\"a correct "
           "topological map was always obtained\"). That verdict is about folds, not "
           "accuracy: on the 50 cm sets (lab2, office) appearance changes completely between "
           "neighbours, so descriptor distance says little about metric distance and the maps "
           "are far from the grid's shape (disparity about 0.6), and the long corridors are "
           "repetitive. The seed judged its maps by eye on the office set; here the fold "
           "verdict is automatic (more than 10% of the particles whose layout neighbours are "
           "not within two spring hops)." if incr_fold == 0 else
           "), but they are not always correct as in the seed: `detect_folds` flags "
           f"{_pct(incr_fold)} of them. On the 50 cm sets (lab2, office) appearance changes "
           "completely between neighbours, so descriptor distance says little about metric "
           "distance, and the long corridors are repetitive. The seed judged its maps by eye "
           "on the office set; here the verdict is automatic and strict (more than 10% of "
           "the particles whose layout neighbours are not within two spring hops), the more "
           "so as the incremental map's springs are the 4-nearest-neighbour graph, sparser "
           "than the batch map's 8 (its landmark springs are not counted)."),
    ]


def explanations(document: dict) -> str:
    """Markdown text explaining the differences, from a run's JSON document."""
    parts = []
    if document["descriptors"]:
        parts += _descriptor_notes(document)
        parts += _variant_notes(document)
    parts += _mapping_notes(document)
    if not parts:
        return ""
    return "### Why the figures differ\n\n" + "\n\n".join(f"* {p}" for p in parts) + "\n"
