"""`ambguard info FILE`: a recording's span, channels (topics, schemas), message counts, sequence
gaps and sensor faults, as text or `--json`. Reads unfinished files too, up to the damage."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from daq.recording import summarize


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help=".mcap (or .mcap.active) recording")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def format_text(s: dict) -> str:
    span = s["span"]
    lines = [f"file      {s['file']}" + ("" if s["complete"] else f"  (INCOMPLETE: {s['damage']})"),
             f"span      {span['duration_s']:.3f} s wall"
             + (f", source time {span['source_time_s'][0]:.4f} .. {span['source_time_s'][1]:.4f} s"
                if span["source_time_s"] else ""),
             f"messages  {s['messages']}   sequence gaps {s['sequence_gaps']}   decode errors {s['decode_errors']}",
             "channels:"]
    for topic, t in sorted(s["topics"].items()):
        extra = f"  duplicates {t['duplicates']}" if t.get("duplicates") else ""
        lines.append(f"  {topic:45s} {t['schema']:28s} {t['messages']:8d} msgs  gaps {t['gaps']}{extra}")
    lines.append("sensor faults (frame blocks flagged, per channel):" if s["sensor_faults"] else "sensor faults: none")
    for ch, per in sorted(s["sensor_faults"].items()):
        lines.append(f"  {ch:12s} " + ", ".join(f"{k} {v}" for k, v in sorted(per.items())))
    meta = s["metadata"].get("ambguard", {})
    if meta:
        lines.append(f"recorded  rig {meta.get('rig_id')} ({meta.get('rig_kind')}), ambguard "
                     f"{meta.get('ambguard_version')}, bus schema {meta.get('bus_schema_version')}")
    lines.append("attachments: " + ", ".join(a["name"] for a in s["attachments"]))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if not path.exists():
        print(f"ambguard info: {path}: no such file", file=sys.stderr)
        return 2
    s = summarize(path)
    print(json.dumps(s, indent=1) if args.json else format_text(s))
    return 0 if s["complete"] else 1
