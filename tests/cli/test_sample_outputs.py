"""Behaviour pinned: the README's commands on the shipped sample logs print the same summaries
and write the same CSVs as the files under ``tests/data/sample-outputs/``.

Those files were written by the code before the package was laid out anew (commit 48cd462),
with::

    PYTHONPATH=. python -m tests.cli.test_sample_outputs tests/data/sample-outputs [ROOT]

(``ROOT``: the checkout whose code and sample logs to run, by default this one.)

A change that is meant to change what these commands give (a better map, another default)
rewrites them the same way, in the same commit, and says why; a change of layout or of speed
must leave them as they are. Where two branches meet, write them from the one whose behaviour
is the reference (``ROOT`` a checkout of it) and run the test on the merged tree. Text is
compared exactly; a CSV number to within one and a half units of its last printed digit (the
last digits of a float may differ between machines' maths libraries), everything else exactly;
but the laid-out map's node positions (``process.nodes.csv``, ``route.txt``) to within
:data:`LAYOUT_MM` millimetres: they are a least-squares solution fed by float32 descriptors,
whose last bits differ between CPUs' BLAS kernels (the same log gave nodes 0.7 mm apart on an
AMD EPYC and the machine the files were first written on), and a millimetre is far below what
the map's measures (RMSE, disparity) resolve on a 50 cm grid.
"""

from __future__ import annotations

import csv
import math
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tests.conftest import ROOT, TEST_DATA

EXPECTED = TEST_DATA / "sample-outputs"
#: Tolerance of a laid-out node position, millimetres (see the module docstring).
LAYOUT_MM = 2.0

#: name -> (command-line arguments, files it writes); ``{out}`` is the output folder. Paths
#: of the inputs are relative to the repository root, where the commands run.
CASES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "info": (("info", "data/office.mcap"), ()),
    "process": (("process", "data/office.mcap", "--nodes", "{out}/nodes.csv",
                 "--matches", "{out}/matches.csv", "--save-map", "{out}/office.map"),
                ("nodes.csv", "matches.csv")),
    "process-no-odometry": (("process", "data/office.mcap", "--no-odometry",
                             "--nodes", "{out}/nodes.csv"), ("nodes.csv",)),
    "localize": (("process", "data/office_catadioptric.mcap", "--map", "data/office.mcap",
                  "--matches", "{out}/matches.csv"), ("matches.csv",)),
    "gist": (("process", "data/office.mcap", "--descriptor", "gist", "--param",
              "vertical_cells=16", "--nodes", "{out}/nodes.csv"), ("nodes.csv",)),
}


def appmap(args: tuple[str, ...], root: Path = ROOT) -> subprocess.CompletedProcess:
    """``python -m appmap ARGS`` with the code of ``root``, run in ``root``."""
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(root)}
    return subprocess.run([sys.executable, "-m", "appmap", *args], cwd=root, env=env,
                          capture_output=True, text=True, timeout=600)


def _without_warnings(text: str) -> str:
    """``text`` less Python warnings (``path:line: SomeWarning: ...`` and the indented source
    line after it), which depend on the versions of the libraries installed."""
    kept, skipping = [], False
    for line in text.splitlines(keepends=True):
        if re.match(r"\S.*:\d+: \w*Warning: ", line):
            skipping = True
            continue
        if skipping and line.startswith((" ", "\t")):
            continue
        skipping = False
        kept.append(line)
    return "".join(kept)


def run_case(name: str, out: Path, root: Path = ROOT) -> dict[str, str]:
    """Run one case with its outputs in ``out``; the printed text and the files written."""
    args, files = CASES[name]
    out.mkdir(parents=True, exist_ok=True)
    done = appmap(tuple(a.format(out=out) for a in args), root)
    assert done.returncode == 0, done.stderr
    text = done.stdout + _without_warnings(done.stderr)  # the summary is on stderr
    got = {f"{name}.txt": text.replace(str(out), "{out}")}
    for file in files:
        got[f"{name}.{file}"] = (out / file).read_text()
    return got


def _same_numbers(got: str, expected: str, tolerance: float) -> bool:
    """The same text but for numbers with a decimal point, each within ``tolerance``."""
    number = re.compile(r"-?\d+\.\d+")
    if number.sub("#", got) != number.sub("#", expected):
        return False
    a, b = number.findall(got), number.findall(expected)
    return all(abs(float(u) - float(v)) <= tolerance for u, v in zip(a, b))


def _same_csv(got: str, expected: str, layout: bool = False) -> bool:
    """``layout``: the file of a laid-out map, its positions within :data:`LAYOUT_MM`."""
    if layout:
        return _same_numbers(got, expected, LAYOUT_MM / 1000.0)
    a, b = list(csv.reader(got.splitlines())), list(csv.reader(expected.splitlines()))
    if len(a) != len(b) or any(len(x) != len(y) for x, y in zip(a, b)):
        return False
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            if u == v:
                continue
            if "." not in v:  # integers (stamps, ranks, nodes) and words: exactly
                return False
            try:
                # within one and a half units of the expected value's last printed digit
                digits = len(v.partition(".")[2]) if "e" not in v.lower() else 0
                tolerance = 1.5 * 10.0 ** -digits if digits else 0.0
                if not math.isclose(float(u), float(v), rel_tol=1e-9, abs_tol=tolerance):
                    return False
            except ValueError:
                return False
    return True


@pytest.mark.parametrize("name", sorted(CASES))
def test_sample_outputs_are_unchanged(name: str, tmp_path: Path) -> None:
    got = run_case(name, tmp_path)
    for file, text in got.items():
        expected = (EXPECTED / file).read_text()
        if file.endswith(".csv"):
            assert _same_csv(text, expected, layout=file == "process.nodes.csv"), \
                f"{file} differs from {EXPECTED / file}"
        else:
            assert text == expected, file


ROUTE = ("route", "{map}", "--from", "0", "--to", "47")


def test_a_saved_map_localizes_as_the_log_it_was_built_from(tmp_path: Path) -> None:
    """``--save-map`` then ``--map office.map``: the same matches as ``--map office.mcap``;
    and ``appmap route`` on the saved map prints the route it printed before."""
    run_case("process", tmp_path / "built")
    saved = tmp_path / "built" / "office.map"
    done = appmap(("process", "data/office_catadioptric.mcap", "--map", str(saved),
                   "--matches", str(tmp_path / "m.csv")))
    assert done.returncode == 0, done.stderr
    assert _same_csv((tmp_path / "m.csv").read_text(),
                     (EXPECTED / "localize.matches.csv").read_text())
    done = appmap(tuple(a.format(map=saved) for a in ROUTE))
    assert done.returncode == 0, done.stderr
    assert _same_numbers(done.stdout, (EXPECTED / "route.txt").read_text(), LAYOUT_MM / 1000.0)


def main(argv: list[str]) -> int:
    """Write every case's expected outputs into the folder ``argv[0]``, running the checkout
    ``argv[1]`` (default: this one)."""
    target = Path(argv[0]).resolve()
    root = Path(argv[1]).resolve() if len(argv) > 1 else ROOT
    target.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name in sorted(CASES):
            for file, text in run_case(name, Path(tmp) / name, root).items():
                (target / file).write_text(text)
                print(target / file)
        done = appmap(tuple(a.format(map=Path(tmp) / "process" / "office.map") for a in ROUTE),
                      root)
        assert done.returncode == 0, done.stderr
        (target / "route.txt").write_text(done.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
