"""What the benchmarks share: the table's measurements, timing, the machine description,
child processes with one thread, and simulated logs rendered once and reused."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from appmap.atomic import atomic_path
from benchmarks import THREAD_VARIABLES

__all__ = ["ROOT", "DEFAULT_CACHE", "Measurement", "at_least", "at_most", "pin_threads",
           "best_of", "child_env", "sim_log", "load_average", "machine"]

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CACHE = Path(tempfile.gettempdir()) / "appmap-bench"


@dataclass(frozen=True)
class Measurement:
    """One number of the table.

    ``target`` is the goal as text (``">= 50000"``, ``"<= 1"``) or empty; ``met`` is None
    when there is no target.
    """

    section: str
    name: str
    value: float
    unit: str
    target: str = ""
    met: bool | None = None
    note: str = ""

    def formatted(self) -> str:
        v = self.value
        if v != v:  # NaN: not measured
            return "n/a"
        if abs(v) >= 1000:
            return f"{v:,.0f}"
        if abs(v) >= 100:
            return f"{v:.0f}"
        if abs(v) >= 10:
            return f"{v:.1f}"
        if abs(v) >= 1:
            return f"{v:.2f}"
        return f"{v:.3g}"


def at_least(section: str, name: str, value: float, unit: str, goal: float,
             note: str = "") -> Measurement:
    return Measurement(section, name, value, unit, f">= {goal:g}", value >= goal, note)


def at_most(section: str, name: str, value: float, unit: str, goal: float,
            note: str = "") -> Measurement:
    return Measurement(section, name, value, unit, f"<= {goal:g}", value <= goal, note)


def pin_threads() -> None:
    """One thread for BLAS/OpenMP (already set in the environment) and for OpenCV."""
    import cv2
    cv2.setNumThreads(1)


def best_of(func: Callable[[], object], repeat: int = 3, warmup: bool = True) -> float:
    """Best wall time (s) of ``repeat`` calls, after one warm-up call."""
    if warmup:
        func()
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        func()
        best = min(best, time.perf_counter() - start)
    return best


def child_env() -> dict[str, str]:
    """The environment for child processes: one thread, the repository importable, and
    Python's bytecode cache on (an installed package has its modules compiled; a shell with
    ``PYTHONDONTWRITEBYTECODE`` set would have every child compile appmap's sixty-odd modules
    again, 0.1-0.2 s a process, which the plain reference's one file does not pay)."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    for var in THREAD_VARIABLES:
        env[var] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    env.setdefault("CI", "1")
    return env


def sim_log(cache: Path, set_name: str, *, frames: int | None = None,
            trajectory: str = "grid", seed: int = 0, lighting: str = "day",
            drift: str | None = None) -> Path:
    """A simulated log rendered once into ``cache`` (``appmap record sim``) and reused;
    ``drift``: its ``--odometry-drift`` (None: the recorder's default)."""
    cache.mkdir(parents=True, exist_ok=True)
    tag = f"{set_name}_{trajectory}_{frames or 'all'}_s{seed}"
    if lighting != "day":
        tag += f"_{lighting}"
    if drift is not None:
        tag += f"_{drift}"
    path = cache / f"{tag}.mcap"
    if path.exists():
        return path
    print(f"rendering {path.name} ...", file=sys.stderr, flush=True)
    with atomic_path(path, suffix=".mcap") as part:
        cmd = [sys.executable, "-m", "appmap", "record", "sim", "--set", set_name,
               "--trajectory", trajectory, "--seed", str(seed), "--lighting", lighting,
               "-o", str(part)]
        if frames is not None:
            cmd += ["--frames", str(frames)]
        if drift is not None:
            cmd += ["--odometry-drift", drift]
        subprocess.run(cmd, check=True, env=child_env(), stdout=subprocess.DEVNULL)
    return path


# --------------------------------------------------------------------------- the machine


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> str:
    try:
        return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return "unknown"


def machine() -> list[tuple[str, str]]:
    """(what, value) lines describing the machine and the numerical stack."""
    import numpy as np
    import scipy
    from threadpoolctl import threadpool_info

    blas = []
    for info in threadpool_info():
        if info.get("user_api") == "blas":
            path = Path(info.get("filepath", ""))
            owner = path.parent.name.removesuffix(".libs")  # the wheel that bundles it
            blas.append(f"{owner}: {info.get('internal_api')} {info.get('version')} "
                        f"({info.get('architecture', '?')} kernels, {info.get('num_threads')} "
                        f"thread(s))")
    try:
        import cv2
        cv = cv2.__version__
    except ImportError:
        cv = "absent"
    try:
        import rerun
        rr = rerun.__version__
    except ImportError:
        rr = "absent"
    total_kb = 0
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                total_kb = int(line.split()[1])
    except OSError:
        pass
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                           capture_output=True, text=True).stdout.rstrip()
    return [
        ("CPU", _cpu_model()),
        ("cores", f"{os.cpu_count()} logical"),
        ("memory", f"{total_kb / 2**20:.1f} GiB" if total_kb else "unknown"),
        ("OS", f"{platform.system()} {platform.release()}"),
        ("Python", platform.python_version()),
        ("numpy", np.__version__),
        ("BLAS", "; ".join(blas) or "unknown"),
        ("scipy", scipy.__version__),
        ("OpenCV", cv),
        ("rerun-sdk", rr),
        ("threads", ", ".join(f"{v}={os.environ.get(v)}" for v in THREAD_VARIABLES)
         + ", cv2.setNumThreads(1)"),
        ("OPENBLAS_CORETYPE", os.environ.get("OPENBLAS_CORETYPE", "unset")),
        ("commit", commit + (" with uncommitted changes to " + ", ".join(
            line[3:] for line in dirty.splitlines()[:6]) if dirty else "")),
    ]
