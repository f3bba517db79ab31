"""``python -m appmap.evaluation CONFIG -o OUT``: the evaluation without the click CLI."""

from __future__ import annotations

import argparse
import logging
import sys

from appmap.errors import AppmapError
from appmap.evaluation import evaluate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m appmap.evaluation",
                                     description="Run an evaluation config.")
    parser.add_argument("config")
    parser.add_argument("-o", "--out", required=True, help="output folder")
    parser.add_argument("--scheduler", help="address of a running Dask scheduler")
    parser.add_argument("--workers", type=int, help="local worker processes")
    parser.add_argument("--rrd", help="also write a Rerun recording")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")

    def progress(done: int, total: int) -> None:
        sys.stderr.write(f"\r{done}/{total} tasks")
        sys.stderr.flush()
        if done == total:
            sys.stderr.write("\n")

    try:
        summary = evaluate(args.config, args.out, scheduler=args.scheduler,
                           workers=args.workers, rrd=args.rrd, progress=progress)
    except AppmapError as exc:
        sys.stderr.write(f"\nerror: {exc}\n")
        return 1
    sys.stdout.write("\n".join(summary.lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
