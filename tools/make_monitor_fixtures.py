"""Regenerate the monitor's process-replay fixtures (tests/fixtures/monitor): short simulated shock cases
written as recordings by `ambguard sim shock --mcap`, and the reference events `ambguard monitor
--replay` gives on them. Run only on purpose (a changed simulator or core changes the references):

    python -m tools.make_monitor_fixtures              # re-simulate and re-reference every case
    python -m tools.make_monitor_fixtures --refs-only  # keep the recordings, re-reference them

Each file stays under 1 MB (frames run at about 0.47 MB per simulated second): frames, events and the truth
that the score needs (TDB1 normal force, rotor angle, shock current: monitor.scoring) from 0.35 s to 1.95 s of
a run whose shock comes at the first keyphasor after 1.4 s (1.43 s at 28 Hz). The monitor inhibits contact
detection for its first second (monitor.settings startup_inhibit_s), so the window opens a second before the
shock; it closes 0.5 s after it, past the 28 Hz rub's persistent alarm. Prints one JSON line per case.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "tests" / "fixtures" / "monitor"
SETTLE_S = 1.4     # contact-free run before the shock (the unbalance is ramped in by 1 s)
DURATION_S = 1.2   # simulated after the shock: its last second (judged by sim shock) is past the transient; the file ends sooner
FROM_S, TO_S = 0.35, 1.95  # the recorded window of source time
MAX_BYTES = 1_000_000

# (name, speed Hz, what the paper says the shock does there: §2.3, Fig. 4 / Fig. 10)
CASES = (
    ("shock-28hz", 28.0, "persistent"),  # in the bi-stable band: persistent forward rub
    ("bounce-35hz", 35.0, "transient"),  # above it: transient contact, then contact-free again
)


def _ambguard(*args: str, timeout_s: float = 600) -> str:
    p = subprocess.run([sys.executable, "-m", "ambguard.cli", *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=timeout_s)
    if p.returncode != 0:
        raise SystemExit(f"ambguard {' '.join(args)} failed ({p.returncode}):\n{p.stderr}")
    return p.stdout


def make(name: str, speed_hz: float, expect: str, refs_only: bool) -> dict:
    mcap = OUT / f"{name}.mcap"
    command = ["ambguard", "sim", "shock", "--speed", f"{speed_hz:g}", "--seed", "0", "--settle-s", f"{SETTLE_S:g}",
               "--duration-s", f"{DURATION_S:g}", "--mcap", f"tests/fixtures/monitor/{mcap.name}",
               "--mcap-from-s", f"{FROM_S:g}", "--mcap-to-s", f"{TO_S:g}", "--mcap-topics", "frames,truth,events",
               "--mcap-truth", "TDB1_fn,angle,shock_current", "--json"]
    if not refs_only or not mcap.exists():
        sim = json.loads(_ambguard(*command[1:]))
    else:
        sim = None
    size = mcap.stat().st_size
    if size >= MAX_BYTES:
        raise SystemExit(f"{mcap}: {size} bytes, over the {MAX_BYTES} a fixture may take; shorten the window")
    replay = json.loads(_ambguard("monitor", "--replay", str(mcap), "--json"))
    keep = ("events", "event_counts", "persistent_contact_alarms", "detection_latency_s", "false_alarms", "truth",
            "frames", "source_time_s", "final_contact", "final_tdbs")
    ref = {"fixture": mcap.name, "command": command, "expect": expect,
           "time_tolerance_s": 1e-6, "replay": {k: replay[k] for k in keep}}
    if sim is not None:
        ref["sim_summary"] = {k: v for k, v in sim.items() if k != "mcap"}
    elif (OUT / f"{name}.events.json").exists():
        ref["sim_summary"] = json.loads((OUT / f"{name}.events.json").read_text()).get("sim_summary")
    (OUT / f"{name}.events.json").write_text(json.dumps(ref, indent=1) + "\n")
    return {"case": name, "bytes": size, "events": len(replay["events"]),
            "persistent_contact_alarms": replay["persistent_contact_alarms"],
            "detection_latency_s": replay["detection_latency_s"], "false_alarms": replay["false_alarms"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--refs-only", action="store_true", help="keep the recordings, only re-run the monitor over them")
    ap.add_argument("--case", choices=[c[0] for c in CASES], action="append", help="only this case (repeatable)")
    args = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    for name, speed, expect in CASES:
        if args.case and name not in args.case:
            continue
        print(json.dumps(make(name, speed, expect, args.refs_only)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
