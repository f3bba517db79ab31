"""``appmap evaluate evaluations/generalization.toml``: localization off the data it was tuned on.

The defaults of the pipeline are tuned on the project's simulator.  This study validates them
where they were not tuned, and reports every condition beside a plain reference measured in
the same run on the same logs:

* **sim**: simulated sets and scene seeds, maps on the set's grid under day light, queries at
  random positions and headings under each lighting and through a catadioptric camera (and a
  catadioptric map queried by the panoramic camera);
* **perturb**: the day queries of a few sets perturbed on the query side (calibration errors,
  blur, JPEG, gamma, exposure, vignetting, noise, resolution: :mod:`appmap.evaluation.perturb`),
  against the panoramic map and the catadioptric one, and rendered with the camera higher or
  lower;
* **logs**: pairs of logs from elsewhere (another renderer, a real robot), named in the config;
  a pair whose files are missing is listed as skipped.

A query is correct when its rank-1 node is the map node nearest to its true position (ties
within 1 mm, as ``../shared/devsets/score.py`` counts them); the heading of a correct match is
good within 2 degrees.  The plain reference (:mod:`appmap.evaluation.reference`) is the first
16 DFT moduli of every row of the raw panorama, L2-normalised, nearest neighbour.

A variant of a study measures the same cases with other processing settings: a file holding
only ``[generalization] base = "study.toml"``, ``process = "settings.toml"`` (an
``appmap process --config`` file) and optionally ``report``.

The config (every key optional but the sections one wants)::

    [generalization]
    cache = "~/.cache/appmap/generalization"
    report = "../docs/generalization.md"      # relative to the config file
    process = "variant.toml"                  # optional: an `appmap process --config` file

    [generalization.sim]
    sets = ["office", "kitchen"]
    seeds = [0, 1]
    lightings = ["day", "night", "lamps-off", "dim"]
    queries = 120
    catadioptric = true

    [generalization.perturb]
    sets = ["office"]
    panoramic = ["row-offset=0.5", "blur=1.5"]
    catadioptric = ["mirror-centre=2"]
    camera_height_m = [-0.05, 0.05]

    [[generalization.logs]]
    name = "room A: query vs grid"
    map = "../../shared/devsets/a-grid.mcap"
    query = "../../shared/devsets/a-query.mcap"
    labels = "../../shared/devsets/a-query.lighting.json"   # optional, one label per frame
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from appmap.atomic import atomic_path, atomic_write_text
from appmap.errors import AppmapError, ConfigError
from appmap.params import check_keys, read_toml
from appmap.evaluation.generalization_report import report_markdown
from appmap.evaluation.perturb import Perturbation, parse_perturbation, perturb_log
from appmap.evaluation.sweep import run_tasks
from appmap.viz.sinks import FrameResult, NullSink

__all__ = ["Case", "CaseResult", "GeneralizationConfig", "load_generalization_config",
           "run_generalization", "score_rank1", "is_generalization_config"]

DEFAULT_CACHE = "~/.cache/appmap/generalization"


# --------------------------------------------------------------------------- config


@dataclass(frozen=True)
class SimSection:
    sets: tuple[str, ...] = ()
    seeds: tuple[int, ...] = (0,)
    lightings: tuple[str, ...] = ("day", "night", "lamps-off", "dim")
    queries: int = 120
    catadioptric: bool = True


@dataclass(frozen=True)
class PerturbSection:
    sets: tuple[str, ...] = ()
    panoramic: tuple[Perturbation, ...] = ()
    catadioptric: tuple[Perturbation, ...] = ()
    camera_height_m: tuple[float, ...] = ()
    queries: int = 120


@dataclass(frozen=True)
class LogPair:
    name: str
    map: Path
    query: Path
    labels: Path | None = None


@dataclass(frozen=True)
class GeneralizationConfig:
    cache: Path
    report: Path | None
    process: Path | None
    sim: SimSection
    perturb: PerturbSection
    logs: tuple[LogPair, ...]


def is_generalization_config(path: str | Path) -> bool:
    """True when the TOML file at ``path`` holds a ``[generalization]`` study."""
    try:
        return "generalization" in tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


def _keys(section: str, values: dict, known: set[str]) -> None:
    check_keys(f"[{section}]", values, known)


def load_generalization_config(path: str | Path) -> GeneralizationConfig:
    path = Path(path)
    data = read_toml(path, "evaluation config")
    _keys("top level", data, {"generalization"})
    g = dict(data["generalization"])
    base = path.resolve().parent
    if "base" in g:  # a variant: the base study's cases with other processing settings
        _keys("generalization", g, {"base", "process", "report"})
        study = load_generalization_config(base / g["base"])
        if study.process is not None:
            raise ConfigError(f"{path}: its base {g['base']} is itself a variant")
        process = base / g["process"] if "process" in g else None
        if process is not None:
            from appmap.config import load_config
            load_config(process)
        return GeneralizationConfig(study.cache, base / g["report"] if "report" in g else None,
                                    process, study.sim, study.perturb, study.logs)
    _keys("generalization", g, {"cache", "report", "process", "sim", "perturb", "logs"})
    from recorders.sim.scene import LIGHTINGS
    from recorders.sim.sets import SET_NAMES

    def sets_of(section: str, values: dict) -> tuple[str, ...]:
        sets = tuple(values.get("sets", ()))
        bad = [s for s in sets if s not in SET_NAMES]
        if bad:
            raise ConfigError(f"[{section}] sets: unknown {bad}; known: {list(SET_NAMES)}")
        return sets

    sim_d = dict(g.get("sim", {}))
    _keys("generalization.sim", sim_d, {f for f in SimSection.__dataclass_fields__})
    lightings = tuple(sim_d.get("lightings", SimSection.lightings))
    if bad := [x for x in lightings if x not in LIGHTINGS]:
        raise ConfigError(f"[generalization.sim] lightings: unknown {bad}; known: {LIGHTINGS}")
    sim = SimSection(sets=sets_of("generalization.sim", sim_d),
                     seeds=tuple(int(s) for s in sim_d.get("seeds", (0,))),
                     lightings=lightings, queries=int(sim_d.get("queries", 120)),
                     catadioptric=bool(sim_d.get("catadioptric", True)))
    pert_d = dict(g.get("perturb", {}))
    _keys("generalization.perturb", pert_d, {f for f in PerturbSection.__dataclass_fields__})
    perturb = PerturbSection(
        sets=sets_of("generalization.perturb", pert_d),
        panoramic=tuple(parse_perturbation(t) for t in pert_d.get("panoramic", ())),
        catadioptric=tuple(parse_perturbation(t) for t in pert_d.get("catadioptric", ())),
        camera_height_m=tuple(float(h) for h in pert_d.get("camera_height_m", ())),
        queries=int(pert_d.get("queries", 120)))
    logs = []
    for i, entry in enumerate(g.get("logs", [])):
        _keys(f"generalization.logs[{i}]", entry, {"name", "map", "query", "labels"})
        if not {"map", "query"} <= set(entry):
            raise ConfigError(f"[[generalization.logs]] entry {i} needs map and query")
        labels = entry.get("labels")
        logs.append(LogPair(str(entry.get("name", f"log pair {i}")), base / entry["map"],
                            base / entry["query"], base / labels if labels else None))
    report, process = g.get("report"), g.get("process")
    if process is not None:
        from appmap.config import load_config
        load_config(base / process)  # refused now, not in a worker
    return GeneralizationConfig(cache=Path(str(g.get("cache", DEFAULT_CACHE))).expanduser(),
                                report=base / report if report else None,
                                process=base / process if process else None, sim=sim,
                                perturb=perturb, logs=tuple(logs))


# --------------------------------------------------------------------------- the cases


@dataclass(frozen=True)
class SimLog:
    """A simulated log to record: ``SimOptions`` keyword values."""

    key: tuple[str, ...]
    options: tuple[tuple[str, Any], ...]
    path: Path


@dataclass(frozen=True)
class PerturbedLog:
    key: tuple[str, ...]
    source: Path
    perturbation: Perturbation
    path: Path


@dataclass(frozen=True)
class Case:
    """One localization run: ``query`` against the map built from ``map``."""

    key: tuple[str, ...]
    group: str
    condition: str
    scene: str
    map: Path
    query: Path
    labels: Path | None = None


@dataclass(frozen=True)
class Score:
    """Rank-1 results of one method on one case."""

    queries: int
    correct: int
    heading_good: int
    by_label: tuple[tuple[str, int, int], ...] = ()  # (label, queries, correct)

    @property
    def recall(self) -> float:
        return self.correct / self.queries if self.queries else math.nan

    @property
    def heading_share(self) -> float:
        return self.heading_good / self.correct if self.correct else math.nan


@dataclass(frozen=True)
class CaseResult:
    case: Case
    appmap: Score
    plain: Score
    wall_s: float
    filter: str = ""  #: the illumination filter appmap localized the queries with


def _sim_log(cache: Path, kind: str, **options: Any) -> SimLog:
    items = tuple(sorted(options.items()))
    digest = hashlib.sha1(repr(items).encode()).hexdigest()[:10]
    name = f"{options['set_name']}-{kind}-{digest}.mcap"
    return SimLog(("sim", name), items, cache / "logs" / name)


def _digest(path: Path) -> str:
    stat = path.stat()
    return hashlib.sha1(f"{path.resolve()}:{stat.st_size}:{stat.st_mtime_ns}".encode()
                        ).hexdigest()[:10]


def plan(config: GeneralizationConfig) -> tuple[list[SimLog], list[PerturbedLog], list[Case]]:
    """The logs to record, the logs to perturb and the localization cases."""
    cache = config.cache
    sims: dict[Path, SimLog] = {}
    perturbed: list[PerturbedLog] = []
    cases: list[Case] = []

    def sim(kind: str, **options: Any) -> Path:
        log = _sim_log(cache, kind, **options)
        sims.setdefault(log.path, log)
        return log.path

    s = config.sim
    for name in s.sets:
        for seed in s.seeds:
            scene = f"{name} (seed {seed})"
            grid = sim("map", set_name=name, seed=seed)
            query = dict(set_name=name, seed=seed, trajectory="random", frames=s.queries,
                         heading="random")
            for light in s.lightings:
                q = sim(f"query-{light}", lighting=light, **query)
                cases.append(Case(("sim", name, str(seed), light), "sim", f"{light} light",
                                  scene, grid, q))
            if s.catadioptric:
                q_cata = sim("query-cata", projection="catadioptric", **query)
                cases.append(Case(("sim", name, str(seed), "zcata-query"), "sim",
                                  "catadioptric query, panoramic map", scene, grid, q_cata))
                m_cata = sim("map-cata", set_name=name, seed=seed, projection="catadioptric")
                q_day = sim("query-day", lighting="day", **query)
                cases.append(Case(("sim", name, str(seed), "zcata-map"), "sim",
                                  "panoramic query, catadioptric map", scene, m_cata, q_day))
    p = config.perturb
    for name in p.sets:
        scene = f"{name} (seed 0)"
        grid = sim("map", set_name=name, seed=0)
        m_cata = sim("map-cata", set_name=name, seed=0, projection="catadioptric")
        query = dict(set_name=name, seed=0, trajectory="random", frames=p.queries,
                     heading="random")
        q_day = sim("query-day", lighting="day", **query)
        q_cata = sim("query-cata", projection="catadioptric", **query)
        for source, maps, perturbations in (
                (q_day, (("panoramic map", grid), ("catadioptric map", m_cata)), p.panoramic),
                (q_cata, (("panoramic map", grid),), p.catadioptric)):
            camera = "catadioptric" if source == q_cata else "panoramic"
            for pert in perturbations:
                target = source.with_name(f"{source.stem}-{pert.slug}.mcap")
                perturbed.append(PerturbedLog(("perturb", target.name), source, pert, target))
                for map_name, map_path in maps:
                    cases.append(Case(("perturb", name, camera, pert.slug, map_name), "perturb",
                                      f"{camera} query, {pert.name}, {map_name}", scene,
                                      map_path, target))
        for height in p.camera_height_m:
            q = sim(f"query-height{height:+.3f}", lighting="day", camera_height_m=0.5 + height,
                    **query)
            cases.append(Case(("perturb", name, "panoramic", f"height{height:+.3f}", "grid"),
                              "perturb", f"panoramic query, camera {height * 100:+.0f} cm, "
                              "panoramic map", scene, grid, q))
    for i, pair in enumerate(config.logs):
        cases.append(Case(("logs", f"{i:03d}"), "logs", "all queries", pair.name, pair.map,
                          pair.query, pair.labels))
    return list(sims.values()), perturbed, cases


# --------------------------------------------------------------------------- tasks


def _record(task: SimLog | PerturbedLog) -> Path:
    if task.path.exists():
        return task.path
    task.path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(task.path, suffix=".mcap") as partial:
        if isinstance(task, SimLog):
            from recorders.sim.record import SimOptions, record_sim
            record_sim(SimOptions(**dict(task.options)), partial)
        else:
            perturb_log(task.source, partial, task.perturbation)
    return task.path


def score_rank1(node_truth: np.ndarray, query_truth: np.ndarray, rank1: np.ndarray,
                heading_rad: np.ndarray, labels: list[str] | None = None) -> Score:
    """Score rank-1 nodes against the truth.

    Parameters
    ----------
    node_truth : (n, 3) x, y, yaw of the map nodes (NaN rows never count as nearest)
    query_truth : (q, 3) x, y, yaw of the queries (rows with NaN are not scored)
    rank1 : (q,) int node index of each query's best match (-1: none)
    heading_rad : (q,) estimated query yaw minus node yaw
    labels : one per query, or None
    """
    valid = np.isfinite(node_truth[:, 0])
    correct = np.zeros(len(query_truth), dtype=bool)
    good = np.zeros(len(query_truth), dtype=bool)
    scored = np.isfinite(query_truth[:, 0])
    for i, (x, y, yaw) in enumerate(query_truth):
        if not scored[i] or rank1[i] < 0:
            continue
        d = np.hypot(node_truth[:, 0] - x, node_truth[:, 1] - y)
        d[~valid] = np.inf
        j = int(rank1[i])
        if d[j] <= d.min() + 1e-3:
            correct[i] = True
            err = math.remainder(heading_rad[i] - (yaw - node_truth[j, 2]), 2 * math.pi)
            good[i] = abs(math.degrees(err)) <= 2.0
    by_label = ()
    if labels is not None:
        names = sorted(set(labels))
        lab = np.array(labels)
        by_label = tuple((n, int((scored & (lab == n)).sum()), int((correct & (lab == n)).sum()))
                         for n in names)
    return Score(int(scored.sum()), int(correct.sum()), int(good.sum()), by_label)


def _code_digest() -> str:
    """A digest of the library's source: a map built by other code is built again (the one
    the map cache of ``appmap process --map LOG`` keys its entries by)."""
    from appmap.cache import source_digest
    return source_digest()


def _map_file(map_log: Path, cache: Path, process: Path | None,
              filter_name: str | None = None) -> Path:
    from appmap.config import load_config
    config = load_config(process, filter=filter_name)
    key = _digest(map_log) + config.to_json() + _code_digest()
    digest = hashlib.sha1(key.encode()).hexdigest()[:12]
    return cache / "maps" / f"{map_log.stem}-{digest}.map"


def _filters(process: Path | None) -> tuple[str | None, ...]:
    """The filters a case's map is built with: the process file's, or, where it chooses none,
    each candidate the query's filter is chosen between (as ``appmap process`` chooses it)."""
    from appmap.config import filter_given
    from appmap.localize.lighting import CANDIDATES
    return (None,) if filter_given(process) else CANDIDATES


def _build_map(map_log: Path, cache: Path, process: Path | None,
               filter_name: str | None = None) -> Path:
    from appmap.config import load_config
    from appmap.mapping.mapfile import save_map
    from appmap.process import Topics, reference_map
    target = _map_file(map_log, cache, process, filter_name)
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        save_map(target, reference_map(map_log, load_config(process, filter=filter_name), None,
                                       Topics()))
    return target


class _Rank1(NullSink):
    """Collects each frame's truth, rank-1 node and heading."""

    def __init__(self) -> None:
        self.truth: list[tuple[float, float, float]] = []
        self.rank1: list[int] = []
        self.heading: list[float] = []

    def frame(self, result: FrameResult) -> None:
        t = result.frame.truth
        self.truth.append((t.x, t.y, t.yaw_rad) if t is not None else (math.nan,) * 3)
        best = result.localization.best if result.localization is not None else None
        self.rank1.append(best.node if best is not None else -1)
        self.heading.append(best.heading_rad if best is not None else math.nan)


def _labels(case: Case, frames: int) -> list[str] | None:
    if case.labels is None:
        return None
    labels = json.loads(case.labels.read_text())
    if not isinstance(labels, list) or len(labels) != frames:
        raise AppmapError(f"{case.labels}: {len(labels)} labels for the {frames} frames of "
                          f"{case.query}")
    return [str(x) for x in labels]


def _run_case(case: Case, cache: Path, process: Path | None) -> CaseResult:
    from appmap.config import load_config
    from appmap.evaluation.reference import plain_localize
    from appmap.mapping.mapfile import load_map
    from appmap.process import run
    from appmap.process import Topics, choose_lighting
    started = time.perf_counter()
    filters = _filters(process)
    configs = {name: load_config(process, filter=name) for name in filters}
    references = {name: load_map(_build_map(case.map, cache, process, name)) for name in filters}
    chosen = filters[0]
    if len(filters) > 1:
        chosen = choose_lighting(case.query, references, configs, None, Topics()).filter
    sink = _Rank1()
    reference = references[chosen]
    run(case.query, configs[chosen], reference=reference, sink=sink)
    labels = _labels(case, len(sink.truth))
    ours = score_rank1(np.asarray(reference.truth), np.array(sink.truth),
                       np.array(sink.rank1), np.array(sink.heading), labels)
    plain = plain_localize(case.map, case.query)
    plain_score = score_rank1(plain.map_truth, plain.query_truth, plain.rank1, plain.heading_rad,
                              labels)
    return CaseResult(case, ours, plain_score, time.perf_counter() - started,
                      configs[chosen].filter)


# --------------------------------------------------------------------------- running


@dataclass(frozen=True)
class _MapTask:
    key: tuple[str, ...]
    map_log: Path
    cache: Path
    process: Path | None
    filter_name: str | None = None


@dataclass(frozen=True)
class _CaseTask:
    key: tuple[str, ...]
    case: Case
    cache: Path
    process: Path | None


def _task(task: SimLog | PerturbedLog | _MapTask | _CaseTask) -> Any:
    if isinstance(task, _MapTask):
        return _build_map(task.map_log, task.cache, task.process, task.filter_name)
    if isinstance(task, _CaseTask):
        return _run_case(task.case, task.cache, task.process)
    return _record(task)


@dataclass(frozen=True)
class GeneralizationSummary:
    results: tuple[CaseResult, ...]
    skipped: tuple[str, ...]
    report: str
    files: tuple[Path, ...]
    wall_s: float
    lines: tuple[str, ...] = field(default=())


def run_generalization(config_path: str | Path, out_dir: str | Path, workers: int | None = None,
                       progress=None) -> GeneralizationSummary:
    """Run the study a config describes; write ``results.json`` and ``generalization.md`` into
    ``out_dir`` (and the Markdown also to ``report`` when the config names one)."""
    started = time.perf_counter()
    config = load_generalization_config(config_path)
    sims, perturbed, cases = plan(config)
    skipped = []
    kept = []
    for case in cases:  # the simulated and perturbed logs are made below; others must exist
        missing = [str(p) for p in (case.map, case.query, case.labels)
                   if case.group == "logs" and p is not None and not p.exists()]
        if missing:
            skipped.append(f"{case.scene} ({case.condition}): {', '.join(missing)} not found")
        else:
            kept.append(case)
    maps = sorted({c.map for c in kept})
    filters = _filters(config.process)
    total = len(sims) + len(perturbed) + len(maps) * len(filters) + len(kept)
    done = 0

    def stage(tasks: list) -> list:
        nonlocal done
        base = done

        def tick(n: int, _total: int) -> None:
            if progress is not None:
                progress(base + n, total)
        out = run_tasks(tasks, _task, workers=workers, progress=tick)
        done = base + len(tasks)
        return out

    stage(sims)
    stage(perturbed)
    stage([_MapTask(("map", str(m), str(f)), m, config.cache, config.process, f)
           for m in maps for f in filters])
    results = stage([_CaseTask(c.key, c, config.cache, config.process) for c in kept])
    wall = time.perf_counter() - started
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    command = f"appmap evaluate {config_path} -o {out_dir}"
    text = report_markdown(results, skipped, command, wall)
    files = [out / "generalization.md", out / "results.json"]
    atomic_write_text(files[0], text)
    atomic_write_text(files[1], json.dumps(
        {"command": command, "wall_s": wall, "skipped": skipped,
         "results": [_result_json(r) for r in results]}, indent=1) + "\n")
    if config.report is not None:
        atomic_write_text(config.report, text)
        files.append(config.report)
    worst = min(results, key=lambda r: r.appmap.recall - r.plain.recall, default=None)
    lines = [f"{len(results)} cases in {wall:.0f} s ({len(skipped)} skipped); report: "
             f"{config.report or files[0]}"]
    if worst is not None:
        lines.append(f"smallest margin over the plain reference: "
                     f"{worst.appmap.recall - worst.plain.recall:+.2f} "
                     f"({worst.case.scene} {worst.case.condition})".replace("  ", " "))
    return GeneralizationSummary(tuple(results), tuple(skipped), text, tuple(files), wall,
                                 tuple(lines))


def _result_json(r: CaseResult) -> dict:
    case = asdict(r.case)
    case = {k: (str(v) if isinstance(v, Path) else v) for k, v in case.items()}
    return {"case": case, "appmap": {**asdict(r.appmap), "recall": r.appmap.recall,
                                     "heading_share": r.appmap.heading_share},
            "plain": {**asdict(r.plain), "recall": r.plain.recall,
                      "heading_share": r.plain.heading_share}, "wall_s": r.wall_s,
            "filter": r.filter}
