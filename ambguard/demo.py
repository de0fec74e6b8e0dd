"""`ambguard demo`: the paper's story in one command. The demo topology (simulated rig, daq, monitor,
relevitate, recorder and the Rerun view, each its own process on loopback Zenoh) runs the machine at
30 Hz; the demo sends the paper's shock once the supervisor is armed, the monitor flags the persistent
rub, relevitate recovers it through the controller's command port; everything stops, the incident report
is written from the recording, and a short account of the incident is printed, ending in RECOVERED (exit
0) or NOT RECOVERED (exit 1)."""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from rigconfig import add_rig_arg, load_rig

REQUIRED = ("rig", "daq", "record", "monitor", "relevitate")  # what the story needs of a topology
MAX_LIVE_LINES = 40           # event lines printed while the demo runs (a bouncing rotor makes many)
LIVE_KINDS = ("CONTACT_START", "PERSISTENT_CONTACT_ALARM", "CONTACT_END", "RELEVITATION_START",
              "RELEVITATION_RELEASED", "RELEVITATION_END", "RELEVITATION_FAILED", "RELEVITATION_ABORT", "REFUSED")


def configure(parser: argparse.ArgumentParser) -> None:
    from relevitate.settings import METHODS

    add_rig_arg(parser)
    parser.add_argument("--out", default="demo-out", help="folder for the recording, the .rrd, the report and the "
                                                         "service logs (default ./demo-out)")
    parser.add_argument("--speed-hz", type=float, default=30.0,
                        help="rotor speed (default 30 Hz, inside the bi-stable band, paper §2.3)")
    parser.add_argument("--method", default="occ", metavar="M[,M..]",
                        help=f"re-levitation method, or a fall-back list, of {', '.join(METHODS)} (default occ)")
    parser.add_argument("--shock-at-s", type=float, default=2.0,
                        help="simulated time of the shock (default 2 s; later if the supervisor arms later)")
    parser.add_argument("--duration-s", type=float, default=8.0, help="simulated seconds to run (default 8)")
    parser.add_argument("--pace", default="1", help="simulated seconds per wall second (default 1: real time)")
    parser.add_argument("--topology", metavar="PATH", default=None,
                        help="topology file (default: the packaged demo topology, deploy/topology/demo.yaml)")
    parser.add_argument("--no-viewer", action="store_true",
                        help="with a display, do not open the Rerun viewer on the .rrd at the end")
    parser.add_argument("--endpoints", action="store_true", help="only print the rig and its bus endpoints")


def print_rig(rig) -> None:
    from bus.registry import TOPICS, endpoints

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


def _check_args(args, rig) -> str | None:
    from relevitate.settings import METHODS

    methods = [m.strip() for m in args.method.split(",")]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        return f"--method: unknown {', '.join(repr(m) for m in bad)} (known: {', '.join(METHODS)})"
    if not (0 < args.speed_hz <= rig.speed.max_hz):
        return f"--speed-hz must lie in (0, speed.max_hz = {rig.speed.max_hz:g}] Hz, got {args.speed_hz:g}"
    if not (math.isfinite(args.duration_s) and args.duration_s > 0):
        return f"--duration-s must be > 0, got {args.duration_s}"
    if not (math.isfinite(args.shock_at_s) and 0 < args.shock_at_s < args.duration_s - 1.0):
        return f"--shock-at-s must lie in (0, duration - 1 s) = (0, {args.duration_s - 1.0:g}), got {args.shock_at_s}"
    return None


def _pace(args) -> float:
    return math.inf if args.pace == "max" else float(args.pace)


def run(args: argparse.Namespace) -> int:
    rig = load_rig(args.rig)
    print_rig(rig)
    if args.endpoints:
        return 0
    problem = _check_args(args, rig)
    if problem:
        print(f"ambguard demo: {problem}", file=sys.stderr)
        return 2
    from ambguard.topology import Launch, LaunchError, load_topology

    topo = load_topology(args.topology)
    missing = [n for n in REQUIRED if n not in topo.services]
    if missing:
        print(f"ambguard demo: {topo.source_file}: the demo needs services {', '.join(REQUIRED)}; "
              f"missing: {', '.join(missing)}", file=sys.stderr)
        return 2
    out = Path(args.out)
    t_start = time.time()
    rrd = out / "live.rrd"
    launch = Launch(topo, out=out, rig=args.rig,
                    variables={"speed_hz": args.speed_hz, "duration_s": args.duration_s, "pace": args.pace,
                               "method": args.method},
                    report=lambda line: print(f"[demo] {line}", flush=True))
    print(f"\n[demo] starting {', '.join(topo.order())} (topology {topo.source_file}) on loopback Zenoh, clients of "
          f"the launcher on tcp/127.0.0.1:{launch.port}; the simulated rig at {args.speed_hz:g} Hz for "
          f"{args.duration_s:g} s (pace {args.pace}), re-levitation method {args.method}", flush=True)
    wall = {"start": time.monotonic()}
    try:
        with launch:
            wall["up"] = time.monotonic()
            live = LiveEvents(launch.session, rig.rig_id)
            try:
                rc = _shock_and_wait(launch, rig, args, live)
                if rc != 0:
                    print(f"[demo] the rig exited with {rc}; see {launch.log_path('rig')}", file=sys.stderr)
                    return 1
                _wait_drained(launch)
            finally:
                live.close()
            print("[demo] the rig's run is over; stopping the services (each after those that start after it)", flush=True)
            wall["run"] = time.monotonic()
        wall["stopped"] = time.monotonic()
        failed = launch.failed
        if failed:  # the story may still be whole: told, then the run fails
            print(f"[demo] services failed (exit status): {failed}; see their logs in {launch.log_dir}",
                  file=sys.stderr)
    except LaunchError as e:
        print(f"[demo] {e}", file=sys.stderr)
        return 1
    files = sorted(f for f in (out / "recordings").glob("**/*.mcap") if f.stat().st_mtime >= t_start - 1.0)
    if not files:
        print(f"[demo] no recording was written; see {out / 'record.log'}", file=sys.stderr)
        return 1
    ok, why = account(rig, files, out, rrd if "view" in topo.services else None, args, wall)
    if ok:
        print(f"\n[demo] RECOVERED: the shock threw the rotor into persistent rub at {args.speed_hz:g} Hz; it is "
              f"levitated again, free of every TDB with no compensation running, over the last second of the run"
              + (f"; but not every service stopped cleanly (exit status {failed})" if failed else ""), flush=True)
        return 1 if failed else 0
    print(f"\n[demo] NOT RECOVERED: {'; '.join(why)}", flush=True)
    return 1


class LiveEvents:
    """The monitor's and relevitate's events as they come: printed (the story's steps) and kept."""

    def __init__(self, session, rig_id: str):
        from bus import ambguard_pb2 as pb
        from bus import keys
        from bus.subscriber import Subscriber

        self.lock = threading.Lock()
        self.changed = threading.Condition(self.lock)
        self.items: list = []
        self.printed = 0
        self._live = {pb.EventKind.Value(f"EVENT_KIND_{k}") for k in LIVE_KINDS}
        self._sub = Subscriber(session, keys.events(rig_id), pb.Event, self._on_event, rig_id=rig_id)

    def _on_event(self, msg) -> None:
        from bus import ambguard_pb2 as pb
        from bus.subscriber import escape

        with self.changed:
            self.items.append(msg)
            self.changed.notify_all()
            show = msg.kind in self._live and self.printed < MAX_LIVE_LINES
            if show:
                self.printed += 1
        if show:
            kind = pb.EventKind.Name(msg.kind).removeprefix("EVENT_KIND_")
            print(f"[demo] t = {msg.header.source_time_s:6.3f} s  {escape(msg.header.producer):10s} {kind} "
                  f"{escape(msg.plane)}: {escape(msg.text, 160)}", flush=True)

    def wait(self, predicate, timeout_s: float):
        """The first kept event satisfying `predicate`, waiting up to `timeout_s`; None if none came."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while True:
                for e in self.items:
                    if predicate(e):
                        return e
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.changed.wait(min(left, 0.5))

    def close(self) -> None:
        self._sub.close()


def _armed(e) -> bool:
    from bus import ambguard_pb2 as pb

    return (e.header.producer == "relevitate" and e.kind == pb.EVENT_KIND_SUPERVISOR_STATE
            and "armed" in e.text and "not armed" not in e.text)


def _shock_and_wait(launch, rig, args, live: LiveEvents) -> int:
    """Once the supervisor is armed: send the shock while rig time lies in its TTL window, print the acks,
    wait for the rig to finish its run."""
    from bus import ambguard_pb2 as pb
    from bus import codec, keys
    from bus.registry import OPERATOR  # the shock is the operator's command: its key and issuer
    from bus.session import Publisher

    session = launch.session
    acks = []
    ack_sub = session.declare_subscriber(keys.ack_controller(rig.rig_id),
                                         lambda s: acks.append(codec.decode(pb.CommandAck, s.payload.to_bytes())))
    cmd = Publisher(session, keys.cmd_controller(rig.rig_id, OPERATOR), pb.ControllerCommand)
    pace = _pace(args)
    wall = (lambda sim_s: sim_s / pace) if math.isfinite(pace) else (lambda sim_s: 0.0)
    armed = live.wait(_armed, 30.0 + 3 * wall(args.shock_at_s))
    shock_at_s = args.shock_at_s
    if armed is None:
        print("[demo] WARNING: the supervisor did not say it is armed; shocking anyway (it will likely refuse)",
              flush=True)
    else:
        print(f"[demo] t = {armed.header.source_time_s:6.3f} s  relevitate armed (monitor has the free whirl)",
              flush=True)
        shock_at_s = max(shock_at_s, armed.header.source_time_s + 0.2)
    ttl_s = rig.relevitation.max_command_ttl_s
    shock = pb.ControllerCommand(
        header=codec.make_header(rig.rig_id, 1, 0.0, "demo"), command_id="demo-shock-1", issuer=OPERATOR, ttl_s=ttl_s,
        shock=pb.ShockCommand(amplitude_a=rig.shock.amplitude_a, duration_s=rig.shock.duration_s, phase_deg=0.0,
                              at_time_s=shock_at_s))
    # The controller takes a shock scheduled within [now, now + TTL] of its own clock: wait until the
    # rig's blocks on the bus say its time has come that far.
    lead_s = max(0.0, shock_at_s - ttl_s * 0.5)
    if lead_s > 0:
        _wait_rig_time(launch, rig.rig_id, lead_s, args)
    cmd.put(shock)
    print(f"[demo] shock command sent: {rig.shock.amplitude_a} A half-sine, {rig.shock.duration_s * 1e3:.0f} ms, "
          f"at t = {shock_at_s:.3f} s on both AMBs (paper §2.3)", flush=True)
    rc = launch.wait_exit("rig", timeout_s=60.0 + wall(args.duration_s) * 3)
    for a in acks:
        if a.command_id == shock.command_id:
            print(f"[demo] controller ack {a.command_id}: {'accepted' if a.accepted else 'REJECTED'} ({a.reason}) "
                  f"at t = {a.controller_time_s:.3f} s")
    others = [a for a in acks if a.command_id != shock.command_id]
    if others:
        print(f"[demo] controller acks of relevitate's commands: {sum(a.accepted for a in others)} accepted, "
              f"{sum(not a.accepted for a in others)} rejected")
    ack_sub.undeclare()
    cmd.close()
    return rc


def _wait_rig_time(launch, rig_id: str, t_s: float, args) -> None:
    from ambguard.topology import LaunchError
    from bus import ambguard_pb2 as pb
    from bus import codec, keys

    reached = threading.Event()

    def on_raw(sample) -> None:
        try:
            block = codec.decode(pb.RawBlock, sample.payload.to_bytes(), rig_id=rig_id)
        except codec.DecodeError:
            return
        if block.header.source_time_s >= t_s:
            reached.set()

    sub = launch.session.declare_subscriber(keys.raw(rig_id), on_raw)
    try:
        pace = _pace(args)
        limit_s = 30.0 + (t_s / pace if math.isfinite(pace) else 0.0) * 3
        if not reached.wait(limit_s):
            raise LaunchError("rig", f"its blocks did not reach t = {t_s} s within {limit_s:g} s", launch.log_path("rig"))
    finally:
        sub.undeclare()


def _wait_drained(launch) -> None:
    """After the rig's last block: until daq has published a frame for every block (its Health says so),
    so that stopping daq and then the recorder loses nothing."""
    from bus import ambguard_pb2 as pb

    final = launch.wait_health("rig", lambda h: h.state == pb.SERVICE_STATE_STOPPING, 10.0)
    n = final.counters["blocks_published"]
    launch.wait_health("daq", lambda h: h.counters.get("frames", 0) >= n, 15.0)


# ---------------------------------------------------------------------------------------------
# the account, from the recording


def read_back(files, rig) -> dict:
    """Of the recording: the supervisor's and the monitor's events, the controller acks, and the truth a
    verdict needs (every TDB's normal force, the compensation channels)."""
    from bus import ambguard_pb2 as pb
    from bus import codec, keys
    from daq.recording import iter_messages

    tdbs = [t.name for t in rig.tdbs]
    events, acks, t_parts, fn_parts, comp_parts = [], [], [], [], []
    fs = None
    for path in files:
        for topic, mt, m in iter_messages(path):
            if mt is pb.Event and topic == keys.events(rig.rig_id):
                events.append(codec.decode(pb.Event, m.data))
            elif mt is pb.CommandAck:
                acks.append(codec.decode(pb.CommandAck, m.data))
            elif mt is pb.TruthBlock and topic == keys.truth(rig.rig_id):
                msg = codec.decode(pb.TruthBlock, m.data)
                a = codec.block_array(msg)
                names = list(msg.channel_names)
                fs = msg.sample_rate_hz
                t_parts.append(msg.header.source_time_s + np.arange(msg.n_samples) / fs)
                # per TDB: normal and friction force, journal position (relevitate.metrics.contact_metrics)
                fn_parts.append(a[[names.index(f"{t}_{q}") for t in tdbs for q in ("fn", "ft", "x", "y")]]
                                .reshape(len(tdbs), 4, msg.n_samples))
                comp = [i for i, n in enumerate(names) if n.startswith(("pssc_", "smc_"))]
                comp_parts.append(np.max(np.abs(a[comp]), axis=0) if comp else np.zeros(msg.n_samples))
    events.sort(key=lambda e: e.header.source_time_s)
    if not t_parts:
        return {"events": events, "acks": acks, "t": None}
    order = np.argsort(np.concatenate([p[:1] for p in t_parts]), kind="stable")
    return {"events": events, "acks": acks, "fs": fs, "tdbs": tdbs,
            "t": np.concatenate([t_parts[i] for i in order]),
            "tdb": np.concatenate([fn_parts[i] for i in order], axis=2).astype(np.float64),  # (tdb, fn/ft/x/y, n)
            "comp": np.concatenate([comp_parts[i] for i in order])}


def _first(events, producer: str, kind: str, after_s: float = -math.inf):
    from bus import ambguard_pb2 as pb

    k = pb.EventKind.Value(f"EVENT_KIND_{kind}")
    return next((e for e in events if e.header.producer == producer and e.kind == k
                 and e.header.source_time_s >= after_s), None)


def verdict(d: dict, shock_s: float, judge_s: float = 1.0) -> tuple[bool, list[str]]:
    """Recovered: the supervisor called it so (RELEVITATION_END, state recovered), and truth agrees: no
    contact at any TDB and no compensation running in the last `judge_s` of the run (contact-free for the
    whole last second, judged after compensation has ended, as `sim shock --relevitate` judges). The
    reasons, when not."""
    why = []
    end = _first(d["events"], "relevitate", "RELEVITATION_END", shock_s)
    if end is None or "→recovered" not in end.text:
        failed = _first(d["events"], "relevitate", "RELEVITATION_FAILED", shock_s)
        why.append("relevitate did not report a recovery" + (f" ({failed.text})" if failed is not None else ""))
    if d["t"] is None:
        return False, why + ["the recording holds no truth to judge by"]
    t = d["t"]
    last = t > t[-1] - judge_s
    if t[-1] - shock_s < judge_s:
        why.append(f"the run ended {t[-1] - shock_s:.2f} s after the shock: nothing to judge")
    in_contact = [name for name, fn in zip(d["tdbs"], d["tdb"][:, 0], strict=True) if np.any(fn[last] > 0)]
    if in_contact:
        why.append(f"truth: contact at {', '.join(in_contact)} in the last {judge_s:g} s")
    if np.any(d["comp"][last] != 0):
        why.append(f"truth: compensation still running in the last {judge_s:g} s")
    return not why, why


def _metric(inc: dict | None, name: str) -> str:
    if inc is None or name not in inc["metrics"]:
        return "—"
    m = inc["metrics"][name]
    if m["value"] is None:
        return f"— ({m['source']})"
    digits = {"s": 3, "cycles": 1, "J": 1, "A": 2}.get(m["unit"], 3)
    return f"{m['value']:.{digits}f} {m['unit']} ({m['source']})"


def account(rig, files, out: Path, rrd: Path | None, args, wall: dict | None = None) -> tuple[bool, list[str]]:
    """Read the recording back, write the incident report, print the account; the verdict and its reasons."""
    from dashboards.report import build

    d = read_back(files, rig)
    shock_ack = next((a for a in d["acks"] if a.command_id == "demo-shock-1" and a.accepted), None)
    shock_s = args.shock_at_s
    if shock_ack is not None:
        shock_s = max(shock_s, shock_ack.controller_time_s)
    t0 = time.perf_counter()
    report = build(files, out / "report")
    report_s = time.perf_counter() - t0
    incs = report["incidents"]
    inc = next((i for i in incs if i["alarm_s"] is not None), incs[0] if incs else None)
    ev = d["events"]
    alarm = _first(ev, "monitor", "PERSISTENT_CONTACT_ALARM", shock_s - 0.5)
    start = _first(ev, "relevitate", "RELEVITATION_START", shock_s - 0.5)
    released = _first(ev, "relevitate", "RELEVITATION_RELEASED", shock_s - 0.5)
    end = _first(ev, "relevitate", "RELEVITATION_END", shock_s - 0.5) or _first(
        ev, "relevitate", "RELEVITATION_FAILED", shock_s - 0.5)
    tdb = inc["tdb"] if inc is not None else rig.tdbs[0].name
    cm = None
    if d["t"] is not None:
        from relevitate.metrics import contact_metrics

        after = d["t"] >= shock_s
        fn, ft, x, y = d["tdb"][d["tdbs"].index(tdb)][:, after]
        journal_radius_m = rig.shaft.outer_diameter_m / 2.0  # the shaft at the TDB (dashboards.entities)
        cm = contact_metrics(d["fs"], fn, ft, x, y, args.speed_hz, journal_radius_m)

    print(f"\n[demo] the incident, read back from the recording and its report ({report_s:.1f} s to write):")
    print(f"  shock              {rig.shock.amplitude_a:g} A half-sine for {rig.shock.duration_s * 1e3:.0f} ms at "
          f"t = {shock_s:.3f} s, rotor at {args.speed_hz:g} Hz"
          + ("" if shock_ack is not None else "  (NO accepted ack of the shock in the recording)"))
    if alarm is not None:
        print(f"  detected           persistent rub at {alarm.plane} by monitor at t = {alarm.header.source_time_s:.3f} s "
              f"({alarm.header.source_time_s - shock_s:.3f} s after the shock)")
    else:
        print("  detected           NO persistent-contact alarm from monitor")
    print(f"  detection latency  {_metric(inc, 'detection latency')}")
    if start is not None:
        print(f"  method             {start.text}")
    else:
        print(f"  method             {args.method}: NO re-levitation started")
    if released is not None:
        print(f"  released           t = {released.header.source_time_s:.3f} s: {released.text}")
    print(f"  time to free       {_metric(inc, 'time to free')}")
    if cm is not None:
        print(f"  contact            {cm.contact_time_s:.3f} s at {tdb} after the shock, {cm.whirl_cycles_in_contact:.1f} "
              f"whirl cycles, peak force {cm.peak_contact_force_n:.0f} N (truth)")
    print(f"  whirl cycles       {_metric(inc, 'whirl cycles in contact')} in contact over the incident")
    print(f"  friction work      {_metric(inc, 'friction work')}")
    print(f"  peak compensation  {_metric(inc, 'peak compensation current')}")
    if end is not None:
        print(f"  relevitate         t = {end.header.source_time_s:.3f} s: {end.text}")
    if wall and {"start", "up", "run", "stopped"} <= set(wall):
        print(f"\n[demo] wall time: services up in {wall['up'] - wall['start']:.1f} s, the run {wall['run'] - wall['up']:.1f} s, "
              f"stopping {wall['stopped'] - wall['run']:.1f} s, reading back and the report "
              f"{time.monotonic() - wall['stopped']:.1f} s")
    print("\n[demo] files:")
    for f in files:
        print(f"  recording (MCAP)   {f} ({f.stat().st_size / 1e6:.1f} MB)")
    if rrd is not None:
        print(f"  Rerun view (.rrd)  {rrd} ({rrd.stat().st_size / 1e6:.1f} MB): {_open_viewer(rrd, args)}"
              if rrd.exists() else f"  Rerun view (.rrd)  MISSING: {rrd} (see {out / 'view.log'})")
    print(f"  incident report    {report['report']} ({len(incs)} incident{'s' * (len(incs) != 1)})")
    print(f"  service logs       {out}/<service>.log")
    ok, why = verdict(d, shock_s)
    if rrd is not None and not rrd.exists():
        ok, why = False, why + ["the view wrote no .rrd"]
    return ok, why


def _open_viewer(rrd: Path, args) -> str:
    """With a display, the Rerun viewer on the saved dashboard (left open; the demo does not wait).
    What to tell the reader."""
    watch = f"watch it with `rerun {rrd}`"
    if args.no_viewer or not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return watch
    from dashboards.view import _rerun_cli

    exe = _rerun_cli()
    if shutil.which(exe) is None and not Path(exe).exists():
        return watch
    try:
        subprocess.Popen([exe, str(rrd)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError as e:
        return f"{watch} (the viewer did not start: {e})"
    return "opened in the Rerun viewer"
