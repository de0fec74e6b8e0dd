"""`ambguard recover FILE [-o OUT]`: salvage a recording whose writer was killed (read chunk by
chunk until the damage, rewrite what was read as a valid, finished MCAP file)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from daq.recording import ACTIVE_SUFFIX, DONE_SUFFIX, RecorderError, recover


def default_output(src: Path) -> Path:
    name = src.name
    for suffix in (ACTIVE_SUFFIX, DONE_SUFFIX):
        if name.endswith(suffix):
            name = name.removesuffix(suffix)
            break
    return src.with_name(name + ".recovered" + DONE_SUFFIX)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="damaged .mcap or .mcap.active file")
    parser.add_argument("-o", "--out", metavar="OUT", default=None,
                        help="output file (default: FILE without .mcap[.active] + .recovered.mcap)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    src = Path(args.file)
    if not src.exists():
        print(f"ambguard recover: {src}: no such file", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else default_output(src)
    if out.resolve() == src.resolve():
        print("ambguard recover: OUT must differ from FILE", file=sys.stderr)
        return 2
    try:
        report = recover(src, out)
    except (RecorderError, OSError) as e:
        print(f"ambguard recover: {e}", file=sys.stderr)
        return 1
    report["output"] = str(out)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        state = "complete file" if report["complete"] else f"stopped at damage ({report['stopped_by']})"
        print(f"recovered {report['messages']} messages from {src} ({state}) into {out}")
    return 0
