"""`ambguard demo`: the end-to-end demonstration (for now: the loaded rig and its bus endpoints)."""

from __future__ import annotations

import argparse

from ambguard.config import add_rig_arg, load_rig


def configure(parser: argparse.ArgumentParser) -> None:
    add_rig_arg(parser)


def run(args: argparse.Namespace) -> int:
    from bus.registry import TOPICS, endpoints

    rig = load_rig(args.rig)
    print(f"rig {rig.rig_id} ({rig.kind}) from {rig.source_file}")
    print(f"  {rig.description}")
    print(f"  shaft {rig.shaft.length_m} m, {len(rig.disks)} disks, AMBs at "
          + ", ".join(f"{b.name} {b.position_m} m" for b in rig.amb.bearings))
    print("  TDBs: " + ", ".join(f"{t.name} {t.kind} {t.clearance_m * 1e3:.2f} mm at {t.position_m} m" for t in rig.tdbs))
    print("  probes: " + ", ".join(f"{p.name}@{p.position_m} m" for p in rig.sensors.planes))
    print("bus endpoints:")
    for name, key in endpoints(rig.rig_id).items():
        rate = TOPICS[name].rate_hz if name in TOPICS else None
        print(f"  {name:15s} {key}" + (f"  ({rate:g}/s)" if rate else ""))
    return 0
