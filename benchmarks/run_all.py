"""Every benchmark in one command: prints a table of measured numbers against the targets and
writes ``docs/benchmarks.md`` with the machine it ran on.

Run from the repository root::

    python -m benchmarks.run_all                 # everything (about 15 minutes on 2 cores)
    python -m benchmarks.run_all --quick         # smaller logs and maps, no 10k-frame runs
    python -m benchmarks.run_all --only replay --only localize

Numerical libraries are held to one thread (set by the package before numpy is imported, and
in every child process); each timing is the best of ``--repeat`` runs (default 3), because the
machine may be shared: the load average before and after is recorded with the results.
Simulated logs are rendered once into ``--cache`` (default ``$TMPDIR/appmap-bench``) and reused.
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.common import (
    DEFAULT_CACHE,
    ROOT,
    Measurement,
    at_least,
    at_most,
    best_of,
    child_env,
    load_average,
    machine,
    pin_threads,
)
from tests.synthetic import smooth_panoramas

# --------------------------------------------------------------------------- the report


NOTES = """## Reading the numbers

* **Versus** (`benchmarks/bench_versus.py`) times whole processes in the same run: the plain
  reference script `benchmarks/plain_reference.py` (rosbags, the Fourier signature of the
  rows, nearest neighbours by one matrix product, a dense heading search) and
  `appmap process QUERY --map MAP --matches OUT.csv` -- cold (an empty map cache), warm (the
  map log's descriptors cached) and against a saved map -- in turn, median of the repeats.
  Both CSVs are scored alike against the ground truth. *Mapping-speed* is
  `appmap process LOG` with odometry, one run per size.
* **Replay fps** is the steady state, from the end of the first frame to the end of the
  last, in a fresh process; start-up (the log's first pass, making the pipeline and the sink)
  and imports are given apart, and *whole run* counts everything from the call of
  `appmap.process.run` to the recording being closed. *Mapping* runs insert every frame into
  the map (the default); *localizing* runs match every frame against a fixed map made from
  the same log, which shows what the stages other than mapping cost.
* **Localization** latency is one query at a time, as the pipeline asks. The PCA index is
  approximate: its agreement with the exact scan is measured on Fourier signatures of
  simulated panoramas (a 10,000-frame random drive as the map, a second drive as queries).
  The 100,000-node map is synthetic (no log of that length is rendered).
* **Memory**: the localizing replays' peak RSS should not grow with the log; a mapping replay
  keeps every frame as a node, so it grows by the bytes per node and by nothing else.
* **Hostile** logs (`benchmarks/bench_hostile.py`): `appmap process` on the image-bomb log
  of issue 19 (catadioptric 400 x 400, 6 frames, every other one a 20000 x 20000 PNG of zeros
  or a 335-byte JPEG claiming that size); the bombs are sized from their headers and skipped
  undecoded. Peak RSS is the child's own (`os.wait4`); before the header check it was 900 MB.
* A missed target says what bounds it in the details below: the Fourier signature is one
  single-precision matrix product (56 x 256 by 256 x 32 per panorama) and the
  *DFT sgemm alone* row bounds it; insertion cost is the topological map's
  (`appmap/mapping/`); both slow down with the machine's load.
"""

SECTIONS = ("versus", "descriptors", "localize", "mapping", "mapping-speed", "pca", "replay",
            "memory", "hostile")


def _table(rows: list[Measurement]) -> list[str]:
    out = ["| section | measurement | value | unit | target | met | note |",
           "| --- | --- | ---: | --- | --- | --- | --- |"]
    for m in rows:
        met = "" if m.met is None else ("yes" if m.met else "**no**")
        out.append(f"| {m.section} | {m.name} | {m.formatted()} | {m.unit} | {m.target} | "
                   f"{met} | {m.note} |")
    return out


def print_table(rows: list[Measurement]) -> None:
    name_w = max([len(m.name) for m in rows] + [10])
    print(f"\n{'section':<12} {'measurement':<{name_w}} {'value':>12} {'unit':<14} "
          f"{'target':<12} met")
    for m in rows:
        met = "" if m.met is None else ("yes" if m.met else "NO")
        print(f"{m.section:<12} {m.name:<{name_w}} {m.formatted():>12} {m.unit:<14} "
              f"{m.target:<12} {met}")


def write_report(path: Path, rows: list[Measurement], details: dict[str, str],
                 host: list[tuple[str, str]], loads: tuple[str, str], command: str,
                 seconds: float) -> None:
    lines = [
        "# Benchmarks",
        "",
        f"Written by `{command}` on {datetime.datetime.now().isoformat(timespec='minutes')} "
        f"in {seconds / 60:.1f} minutes. Single-threaded numerical libraries; every timing is "
        "the best of the repeats. The machine was shared with other jobs while this ran: "
        "read the load average with the numbers.",
        "",
        "## Machine",
        "",
        "| | |",
        "| --- | --- |",
    ]
    lines += [f"| {k} | {v} |" for k, v in host]
    lines += [f"| load average (1, 5, 15 min) at start | {loads[0]} |",
              f"| load average at end | {loads[1]} |", ""]
    lines += ["## Results", ""] + _table(rows) + ["", NOTES, ""]
    for section in SECTIONS:
        if section in details and details[section].strip():
            lines += [f"## Details: {section}", "", "```", details[section].rstrip(), "```", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))


# --------------------------------------------------------------------------- sections


class _Capture:
    """Collects the lines a section prints, and echoes them."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def __call__(self, text: str = "") -> None:
        print(text, flush=True)
        self.lines.append(text)

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


def descriptors_section(repeat: int, quick: bool, out) -> list[Measurement]:
    """Images per second of each descriptor and of the homomorphic filter (56 x 256)."""
    import numpy as np

    from appmap.descriptors.fourier import FourierParams, FourierSignature
    from appmap.descriptors.gist import GistGabor, GistParams
    from appmap.descriptors.pca import PCAParams, RotationalPCA
    from appmap.image.homomorphic import PRESETS, HomomorphicFilter

    base = smooth_panoramas(746)
    many = np.concatenate([base] * (2 if quick else 8))  # 5,968 panoramas
    rows = []

    def rate(name: str, func, count: int, target: float | None = None, note: str = ""):
        per_s = count / best_of(func, repeat)
        out(f"{name:<34} {per_s:>12,.0f} images/s  {note}")
        if target is None:
            rows.append(Measurement("descriptors", name, per_s, "images/s", note=note))
        else:
            rows.append(at_least("descriptors", name, per_s, "images/s", target, note))

    out(f"Throughput on 56x256 float32 panoramas, one core, best of {repeat}")
    for preset, params in PRESETS.items():
        filt = HomomorphicFilter(params, (56, 256))
        rate(f"homomorphic filter [{preset}]", lambda f=filt: f.apply(many), len(many),
             note=f"batch of {len(many)}")
    one = HomomorphicFilter(PRESETS["robust"], (56, 256))
    rate("homomorphic filter [robust], 1 at a time", lambda: [one(p) for p in base[:200]], 200,
         note="as the pipeline calls it")
    fourier = FourierSignature(FourierParams(coefficients=16))
    rate("Fourier signature K=16", lambda: fourier.describe(many), len(many), 50_000,
         note=f"batch of {len(many)}")
    basis = fourier._dft_matrix(256)
    flat = many.reshape(-1, 256)
    product = np.empty((flat.shape[0], basis.shape[1]), dtype=np.float32)
    gemm_s = best_of(lambda: np.matmul(flat, basis, out=product), repeat)
    gflops = len(many) * 56 * 256 * basis.shape[1] * 2 / gemm_s / 1e9
    out(f"{'  of which the DFT sgemm alone':<34} {len(many) / gemm_s:>12,.0f} images/s  "
        f"({gflops:.0f} GFLOP/s single precision)")
    rows.append(Measurement("descriptors", "Fourier: the DFT sgemm alone", len(many) / gemm_s,
                            "images/s", note=f"{gflops:.0f} GFLOP/s; bounds the descriptor"))
    rate("Fourier signature K=16, 1 at a time", lambda: [fourier.describe(p[None])
                                                         for p in base[:200]], 200,
         note="as the pipeline calls it")
    gist = GistGabor(GistParams())
    rate("gist 2x4 Gabor", lambda: gist.describe(base), len(base), note="batch of 746")
    pca = RotationalPCA(PCAParams(rotations=256, components=100))
    pca.fit(base)
    rate("rotational PCA N=256 k=100 describe", lambda: pca.describe(base), len(base),
         note="batch of 746")
    return rows


def pca_section(repeat: int, quick: bool, out) -> list[Measurement]:
    """Rotational PCA build (fit) time against the number of rotations, 746 images."""
    import numpy as np

    from appmap.descriptors.pca import PCAParams, RotationalPCA

    images = smooth_panoramas(746)
    rows = []
    out(f"Rotational PCA fit on {len(images)} panoramas of 56x256, k = 100, best of {repeat}")
    out(f"{'rotations N':>11} {'fit s':>8}  eigenproblems")
    rotations = (8, 32, 256) if quick else (8, 16, 32, 64, 128, 256)
    for n_rot in rotations:
        seconds = best_of(lambda n_rot=n_rot: RotationalPCA(
            PCAParams(rotations=n_rot, components=100)).fit(images), repeat, warmup=False)
        dim = 56 * 256 // n_rot
        kind = f"{n_rot // 2 + 1} x {min(dim, len(images))}^2" + (
            " (Gram)" if len(images) < dim else "")
        out(f"{n_rot:>11} {seconds:>8.2f}  {kind}")
        name = f"rotational PCA fit, N = {n_rot}"
        if n_rot == 256:
            rows.append(at_most("pca", name + " (full rotation)", seconds, "s", 5.0,
                                "746 images"))
        else:
            rows.append(Measurement("pca", name, seconds, "s", note=kind))
    del np
    return rows


def mapping_section(quick: bool, out) -> list[Measurement]:
    """Insertion cost against map size and total time, from bench_mapping.py."""
    import re
    nodes = 2000 if quick else 10_000
    cmd = [sys.executable, "-m", "benchmarks.bench_mapping", "--only", "insert", "--nodes",
           str(nodes)]
    done = subprocess.run(cmd, capture_output=True, text=True, env=child_env(), cwd=ROOT)
    for line in done.stdout.splitlines():
        out(line)
    if done.returncode:
        out(f"bench_mapping.py failed ({done.returncode}): {done.stderr[-2000:]}")
        return [Measurement("mapping", "insertion into a 10,000-node map", float("nan"), "ms",
                            "<= 5", False, "bench_mapping.py failed")]
    text = done.stdout
    median = re.search(r"last (\d+) insertions without a global pass: median ([\d.]+) ms"
                       r"(?: wall, ([\d.]+) ms cpu)?", text)
    total = re.search(r"nodes, total ([\d.]+) s", text)
    rows = []
    if median:
        rows.append(at_most("mapping", f"insertion into a {nodes:,}-node map (median)",
                            float(median.group(2)), "ms", 5.0,
                            f"wall; last {median.group(1)} insertions without a global pass"))
        if median.group(3):
            rows.append(Measurement("mapping", "the same, CPU time of the process",
                                    float(median.group(3)), "ms",
                                    note="wall minus time lost to other jobs"))
    header = next((line for line in text.splitlines() if line.strip().startswith("map size")),
                  None)
    last_bin = [line.split() for line in text.splitlines()
                if re.match(r"^\s*\d+-\d+\s", line)]
    if header and last_bin:
        names = [h.strip() for h in re.split(r"\s{2,}", header.strip())]
        values = dict(zip(names, last_bin[-1]))  # columns of the last map-size bin
        mean_all = values.get("mean incl. global ms")
        if mean_all is not None:
            rows.append(Measurement("mapping", f"insertion, {last_bin[-1][0]} nodes, mean "
                                    "incl. global passes", float(mean_all), "ms",
                                    note=f"{values.get('global passes', '?')} global passes"))
    if total:
        rows.append(Measurement("mapping", f"total build, {nodes:,} insertions",
                                float(total.group(1)), "s", note="bench_mapping.py, odometry"))
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=SECTIONS, action="append")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--quick", action="store_true",
                        help="smaller logs and maps (a smoke run, not for the report)")
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    parser.add_argument("--output", type=Path, default=ROOT / "docs" / "benchmarks.md")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    pin_threads()
    only = [s for s in SECTIONS if s in set(args.only or SECTIONS)]
    start = time.perf_counter()
    load_start = load_average()
    host = machine()
    print("\n".join(f"{k}: {v}" for k, v in host))
    print(f"load average: {load_start}", flush=True)

    from benchmarks import (
        bench_hostile,
        bench_localize,
        bench_memory,
        bench_replay,
        bench_versus,
    )

    runners = {
        "versus": lambda out: (bench_versus.measure(args.cache, args.repeat, args.quick, out=out)
                               + bench_versus.measure_signature(args.repeat, out=out)),
        "mapping-speed": lambda out: bench_versus.measure_mapping(args.cache, args.quick,
                                                                  out=out),
        "descriptors": lambda out: descriptors_section(args.repeat, args.quick, out),
        "localize": lambda out: bench_localize.measure(args.cache, args.repeat, args.quick,
                                                       out=out),
        "mapping": lambda out: mapping_section(args.quick, out),
        "pca": lambda out: pca_section(args.repeat, args.quick, out),
        "replay": lambda out: bench_replay.measure(args.cache, args.repeat, out=out),
        "memory": lambda out: bench_memory.measure(args.cache, args.quick, out=out),
        "hostile": lambda out: bench_hostile.measure(args.repeat, out=out),
    }
    rows: list[Measurement] = []
    details: dict[str, str] = {}
    for section in only:
        print(f"\n===== {section} (load average {load_average()})", flush=True)
        capture = _Capture()
        section_start = time.perf_counter()
        rows += runners[section](capture)
        capture(f"({section}: {time.perf_counter() - section_start:.0f} s, load average "
                f"after {load_average()})")
        details[section] = capture.text
    load_end = load_average()
    print_table(rows)
    command = "python -m benchmarks.run_all" + (" " + " ".join(argv if argv is not None
                                                                else sys.argv[1:])).rstrip()
    if not args.no_write:
        write_report(args.output, rows, details, host, (load_start, load_end), command.strip(),
                     time.perf_counter() - start)
        print(f"\nwrote {args.output}")


if __name__ == "__main__":
    main()
