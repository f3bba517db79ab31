"""``python -m appmap.evaluation.regenerate RESULTS.json OUT.md [--plots]``: rebuild the
Markdown report (and, with ``--plots``, the plots) of a saved run from its JSON alone."""

from __future__ import annotations

import argparse
from pathlib import Path

from appmap.evaluation.markdown import write_results_md
from appmap.evaluation.plots import write_plots
from appmap.evaluation.results import read_json

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m appmap.evaluation.regenerate",
                                     description="Regenerate the Markdown report of a run.")
    parser.add_argument("results_json")
    parser.add_argument("results_md")
    parser.add_argument("--plots", action="store_true",
                        help="also redraw the plots beside the JSON (all but the map layouts, "
                             "which the JSON does not hold)")
    args = parser.parse_args(argv)
    if args.plots:
        write_plots(read_json(args.results_json), Path(args.results_json).parent)
    write_results_md(args.results_json, args.results_md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
