"""The layering of the packages, read from the source (every import statement, at module level
or inside a function, relative ones resolved), not by importing anything:

* the core (``appmap`` but for ``cli``, ``evaluation`` and the viewer side of ``viz``) imports
  neither the layers above it nor ``recorders``; of ``appmap.viz`` it sees only the sink
  protocol (``appmap.viz.sinks``), so the algorithms are free of viewer code;
* ``recorders`` build on the core, not on the CLI, the evaluation or the viewer;
* ``appmap.viz`` (the viewer side) does not import the CLI, the evaluation or the recorders;
* ``appmap.evaluation`` does not import the CLI; ``appmap.cli`` is on top;
* nothing in ``appmap`` or ``recorders`` imports ``tests`` or ``benchmarks``;
* each outside library with one owner is imported there only (Rerun: the bridge; click: the
  CLI; matplotlib: the evaluation's plots; Dask: the evaluation's task runner).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

from tests.conftest import ROOT

PACKAGES = ("appmap", "recorders")
SINKS = "appmap.viz.sinks"

#: Library (top-level import name) -> the modules (or packages) allowed to import it.
OWNERS = {
    "rerun": ("appmap.viz.rerun_bridge",),
    "click": ("appmap.cli",),
    "matplotlib": ("appmap.evaluation.plots",),
    "distributed": ("appmap.evaluation.sweep",),
    "dask": ("appmap.evaluation.sweep",),
}


@dataclass(frozen=True)
class Import:
    module: str  # the importing module
    target: str  # what it imports (a module, or a module's attribute)
    path: Path
    line: int

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.module} imports {self.target}"


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path, root: Path) -> list[Import]:
    """Every import of one file: ``import a.b`` gives ``a.b``; ``from a import b`` gives
    ``a`` and ``a.b`` (``b`` may be a submodule); relative imports resolved against the
    file's package."""
    module = module_name(path, root)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [Import(module, a.name, path, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if node.module:
                found.append(Import(module, source, path, node.lineno))
            found += [Import(module, f"{source}.{a.name}", path, node.lineno)
                      for a in node.names if a.name != "*"]
    return found


def layer(module: str) -> str:
    if _within(module, "appmap.cli") or module == "appmap.__main__":
        return "cli"
    if _within(module, "appmap.evaluation"):
        return "evaluation"
    if _within(module, "appmap.viz") and module != SINKS:
        return "viz"
    if _within(module, "recorders"):
        return "recorders"
    return "core"


def _viewer(target: str) -> bool:
    return _within(target, "appmap.viz") and not _within(target, SINKS) and target != "appmap.viz"


#: Layer -> what it must not import (a predicate on the imported name).
FORBIDDEN = {
    "core": lambda t: (_within(t, "appmap.cli") or _within(t, "appmap.evaluation")
                       or _viewer(t) or _within(t, "recorders")),
    "recorders": lambda t: (_within(t, "appmap.cli") or _within(t, "appmap.evaluation")
                            or _viewer(t)),
    "viz": lambda t: (_within(t, "appmap.cli") or _within(t, "appmap.evaluation")
                      or _within(t, "recorders")),
    "evaluation": lambda t: _within(t, "appmap.cli"),
    "cli": lambda t: False,
}


def violations(root: Path) -> list[str]:
    """What breaks the layering in the tree at ``root`` (its ``appmap`` and ``recorders``)."""
    found = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            for imp in imports(path, root):
                who = layer(imp.module)
                if FORBIDDEN[who](imp.target):
                    found.append(f"{imp} (the {who} layer must not)")
                if _within(imp.target, "tests") or _within(imp.target, "benchmarks"):
                    found.append(f"{imp} (the package must not depend on them)")
                top = imp.target.split(".")[0]
                if top in OWNERS and not any(_within(imp.module, o) for o in OWNERS[top]):
                    found.append(f"{imp} (only {', '.join(OWNERS[top])} may)")
    return found


def test_the_packages_keep_their_layers():
    assert violations(ROOT) == []


def test_the_check_finds_what_breaks_the_layers(tmp_path):
    """The check can fail: a small tree with one breach of each kind."""
    files = {
        "appmap/__init__.py": "",
        "appmap/log/__init__.py": "",
        "appmap/log/scan.py": ("from appmap.viz.sinks import Sink\n"
                               "def f():\n    from ..evaluation import markdown\n"),
        "appmap/mapping/__init__.py": "import recorders.sim\nfrom appmap.viz import viewer\n",
        "appmap/viz/__init__.py": "",
        "appmap/viz/sinks.py": "import rerun\n",
        "appmap/evaluation/__init__.py": "from appmap import cli\nimport matplotlib.pyplot\n",
        "appmap/evaluation/plots.py": "import matplotlib.pyplot\n",
        "appmap/cli/__init__.py": "import click\nfrom appmap.evaluation import plots\n",
        "recorders/__init__.py": "",
        "recorders/sim.py": "from appmap.log import scan\nfrom tests.synthetic import x\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    found = violations(tmp_path)
    expected = [
        "appmap.evaluation imports appmap.cli",
        "appmap.evaluation imports matplotlib.pyplot (only",
        "appmap.log.scan imports appmap.evaluation.markdown (the core",
        "appmap.mapping imports recorders.sim (the core",
        "appmap.mapping imports appmap.viz.viewer (the core",
        "appmap.viz.sinks imports rerun (only",
        "recorders.sim imports tests.synthetic (the package",
    ]
    for text in expected:
        assert any(text in f for f in found), (text, found)
    # the sink protocol, the owners' own imports and the CLI on top are allowed
    allowed = ["appmap.log.scan imports appmap.viz.sinks", "appmap.cli imports",
               "appmap.evaluation.plots imports", "recorders.sim imports appmap.log"]
    for text in allowed:
        assert not any(text in f for f in found), (text, found)
