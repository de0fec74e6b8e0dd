"""Benchmark runner: discovers bench/bench_*.py, runs each module's `run() -> list[dict]` and prints
every figure as one JSON line. Figures are ratios against a baseline measured in the same run,
never wall-clock limits (the machine is shared). Every figure has `name`, `value` and `unit`."""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import subprocess
import sys
import time
import traceback
from pathlib import Path


def discover() -> list[str]:
    here = Path(__file__).resolve().parent
    return sorted(m.name for m in pkgutil.iter_modules([str(here)]) if m.name.startswith("bench_"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    p.add_argument("-k", metavar="NAME", action="append", default=[],
                   help="run only modules whose name contains NAME (repeatable)")
    p.add_argument("--list", action="store_true", help="list the benchmark modules and exit")
    p.add_argument("--one", metavar="MODULE", help=argparse.SUPPRESS)  # run one module in this process
    args = p.parse_args(argv)
    if args.one:
        return run_modules([args.one])
    names = [n for n in discover() if not args.k or any(k in n for k in args.k)]
    if args.list:
        print("\n".join(names))
        return 0
    if not names:
        print(f"no benchmark matches {args.k}", file=sys.stderr)
        return 2
    # Each module in its own process, so one module's leftovers (Zenoh runtime threads, caches,
    # memory) do not slow the next; baselines and ratios stay within a module's own process.
    failed = 0
    for name in names:
        failed += subprocess.run([sys.executable, "-m", "bench", "--one", name]).returncode != 0
    return 1 if failed else 0


def run_modules(names: list[str]) -> int:
    failed = 0
    for name in names:
        t0 = time.perf_counter()
        try:
            figures = importlib.import_module(f"bench.{name}").run()
            for fig in figures:
                missing = {"name", "value", "unit"} - set(fig)
                if missing:
                    raise ValueError(f"figure {fig} lacks {sorted(missing)}")
        except Exception:
            failed += 1
            traceback.print_exc()
            print(json.dumps({"bench": name, "error": traceback.format_exc(limit=1).strip()}), flush=True)
            continue
        for fig in figures:
            print(json.dumps({"bench": name, **fig}), flush=True)
        print(f"# {name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
