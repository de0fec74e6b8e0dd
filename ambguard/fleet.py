"""`ambguard fleet`: N simulated rigs, each with its daq and monitor, one recorder and one view for all, through one
Zenoh router on this machine; and the soak that says how many rigs the machine carries without loss.

    ambguard fleet write --rigs 4 -o runs/fleet        # runs/fleet/fleet.yaml and runs/fleet/rigs/rig-01.yaml ...
    ambguard fleet run --rigs 4 -o runs/fleet --duration-s 60
    ambguard fleet soak --rigs 2,4,6,8,10 --minutes 10 -o runs/soak        (`make soak`, SOAK_MIN=2 SOAK_RIGS="2 4")

The rig files are the base rig's (`--rig`, default the packaged paper rig) with their own `rig_id` (rig-01, ...).
The topology (ambguard/topology.py) starts the recorder first (one process: `record --rig-id rig-01,rig-02,...
--rig-dir`, a run folder and file set per rig, each with its own rig file embedded), then per rig its daq, its
monitor and the rig (paced at `--pace`, 1 = real time), then the view. The view shows one rig (`ambguard view`
watches one) and writes it to an .rrd file: its load is that of a dashboard. The launcher's own session is the
router (tcp on loopback); every service is its client. With `--acl` that router enforces the fleet's access control
(ambguard/router.py, generated for the fleet's rig ids): each service connects as its identity, one per rig for the
rig, daq and monitor (`rig-01.rig`, `rig-01.daq`, `rig-01.monitor`: that rig's keys only), `record` and `view` for
every rig, authenticated by usrpwd user on loopback with the passwords `ambguard certs` wrote to OUT/certs.

The soak runs the fleet for `--minutes` per N and measures, per N:
- lost sequence numbers per rig (target 0) in the window: the growth of the gaps daq counted in the raw stream,
  the monitor in the frames and the recorder in everything of the rig (from Health at the window's start and the
  final Health at stop), and the raw blocks the rig published after the last one daq received; what was lost
  before the window (start-up: a monitor compiles its kernel on its first frame) is given apart. The window
  starts SETTLE_S after every monitor published its first status;
- memory per service: RSS from /proc at the start of the window and at its end, and its growth per minute (least
  squares over the samples after the first fifth of the window);
- CPU per service: user + system time over the window from /proc, in % of one core, and per second of the
  rig's data (CPU seconds over the simulated seconds the rig published in the window, from its Health: on a
  loaded machine a rig that falls behind 1x makes less data, and the first figure then flatters the services);
  from it the CPU of one rig at 1x (its rig, daq and monitor, and its share of the recorder and the router)
  and the rigs the machine's cores would carry at that rate, the view's share left aside (an estimate: the
  soak's own table of N says what held);
- latency from a rig block to the monitor's status: the status's header wall time minus the wall time the rig put
  in the header of the block whose last sample the status is at (both this machine's clock). A status is due every
  50 ms (20 Hz), so this includes up to one status period of waiting;
then the largest N that held: zero loss, and at --pace 1 the rigs at MIN_DATA_RATE of real time or more.
Figures on a machine shared with other work are pessimistic: the
table carries the load average and the CPU the rest of the machine used.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from ambguard.router import PER_RIG, rig_identity
from ambguard.topology import Launch, LaunchError, parse_topology
from rigconfig import load_rig, parse_rig, rig_text

DEFAULT_RIGS = (1, 2, 4, 6, 8, 10)
SAMPLE_EVERY_S = 5.0     # /proc samples of every service
DRAIN_S = 3.0            # after the window: the last blocks reach daq, the monitor and the recorder
SETTLE_S = 10.0          # after every monitor has published a status: start-up is over
SETTLE_LIMIT_S = 180.0
POLL_S = 0.05              # the latency thread's sleep when its rings are empty (4096 deep: 30 s of a rig)
MAX_BLOCK_SAMPLES = 10_000  # a block of at most 1 s at 10 kHz (bus.codec's payload bound, the monitor's limit)
# Final Health counters (service token, counter) whose growth is loss: the sequence gaps each consumer saw.
LOSS_COUNTERS = (("daq", "gaps", "daq_raw_gaps"), ("monitor", "gaps", "monitor_frame_gaps"),
                 ("record", "gaps", "record_gaps"), ("record", "queue_overflows", "record_overflows"))
_RIG_ID_LINE = re.compile(r"^rig_id:[ \t]*\S.*$", re.M)
# The view (a dashboard, DROP on every input) yields the cores to the rigs, daq, monitors, recorder and router
# when the fleet loads the machine: its rows can wait, a rig's blocks cannot.
VIEW_NICE = 10
# At --pace 1 the rigs' mean data rate (simulated over wall seconds) must be at least this for N to hold.
MIN_DATA_RATE = 0.98
# A rig's recording at 1x (raw, truth, frames, status, health, zstd): 432 MB per rig in 10 minutes of
# `ambguard fleet soak --rigs 10` (0.72 MB/s); the disk must hold DISK_MARGIN times what a soak records.
RECORD_BYTES_PER_RIG_S = 0.72e6
DISK_MARGIN = 1.2
CERTS = "certs"  # with --acl: the fleet's certificates and usrpwd files, below the output folder


def rig_ids(n: int) -> list[str]:
    if not 1 <= n <= 99:
        raise ValueError(f"--rigs must be 1..99, got {n}")
    return [f"rig-{i:02d}" for i in range(1, n + 1)]


def fleet_rig_text(base_text: str, rig_id: str) -> str:
    """The base rig file with its top-level `rig_id` replaced (everything else, comments too, kept)."""
    if len(_RIG_ID_LINE.findall(base_text)) != 1:
        raise ValueError("the base rig file must have exactly one top-level `rig_id:` line")
    return _RIG_ID_LINE.sub(f"rig_id: {rig_id}", base_text)


def fleet_topology_text(n: int, rigs_dir: str, *, pace: str = "1", speed_hz: float = 28.0, view: bool = True,
                        block_samples: int | None = None, certs_dir: str | None = None) -> str:
    """The fleet's topology (YAML text; pure). `block_samples`: the rigs' samples per block, when not the bus
    contract's (registry: 100 blocks/s): for measuring what fewer, larger messages would save. Each service's
    `identity` is its rig's for the rig, daq and monitor (`rig-01.daq`). `certs_dir`: the services connect to
    the launcher's router as their identity, with its usrpwd client file there (`fleet run --acl`)."""
    ids = rig_ids(n)
    if block_samples is not None and not 1 <= block_samples <= MAX_BLOCK_SAMPLES:
        raise ValueError(f"--block-samples must be 1..{MAX_BLOCK_SAMPLES}, got {block_samples}")
    more = [] if block_samples is None else ["--block-samples", str(block_samples)]
    services: dict = {
        "record": {"command": "record", "rig_id": ids[0],
                   "args": ["--rig", f"${{rigs}}/{ids[0]}.yaml", "--rig-id", ",".join(ids), "--rig-dir", "${rigs}",
                            "-o", "${out}/recordings"],
                   "stop_timeout_s": 60, "identity": "record"},
    }
    for i, rid in enumerate(ids, start=1):
        n2 = rid.removeprefix("rig-")
        rig_file = f"${{rigs}}/{rid}.yaml"
        services[f"daq-{n2}"] = {"command": "daq", "rig_id": rid, "args": ["--rig", rig_file], "after": ["record"],
                                 "ready": {"token": "daq"}, "identity": "daq"}
        services[f"monitor-{n2}"] = {"command": "monitor", "rig_id": rid,
                                     "args": ["--rig", rig_file, "--incident-dir", f"${{out}}/incidents/{rid}"],
                                     "ready": {"token": "monitor"}, "identity": "monitor"}
        services[f"rig-{n2}"] = {"command": "rig", "rig_id": rid,
                                 "args": ["--rig", rig_file, "--pace", "${pace}", "--speed-hz", "${speed_hz}",
                                          "--seed", str(i), *more],
                                 "after": [f"daq-{n2}", f"monitor-{n2}"],
                                 "ready": {"token": "sim_rig", "publishes": "raw", "timeout_s": 300}, "identity": "rig"}
    if view:
        services["view"] = {"command": "view", "rig_id": ids[0],
                            "args": ["--rig", f"${{rigs}}/{ids[0]}.yaml", "--save", f"${{out}}/view-{ids[0]}.rrd",
                                     "--decimate", "10"],
                            "after": [f"rig-{ids[0].removeprefix('rig-')}"],
                            # niced, it starts slowly while the rigs' services start on a loaded machine
                            "ready": {"token": "view", "timeout_s": 300},
                            "identity": "view", "nice": VIEW_NICE}
    for spec in services.values():  # the services of one rig connect as that rig's identity
        if spec["identity"] in PER_RIG:
            spec["identity"] = rig_identity(spec["identity"], spec["rig_id"])
    variables: dict = {"rigs": rigs_dir, "pace": pace, "speed_hz": speed_hz}
    bus = {}
    if certs_dir is not None:
        for spec in services.values():
            spec["args"] = [*spec["args"], "--zenoh-config", f"${{certs}}/{spec['identity']}-usrpwd.json5"]
        variables["certs"] = certs_dir
        bus = {"bus": {"service_args": acl_service_args()}}
    doc = {"schema_version": 1, "name": "fleet",
           "description": f"{n} simulated rigs, each with its daq and monitor; one recorder and one view; one router",
           "variables": variables, **bus, "services": services}
    head = (f"# Generated by `ambguard fleet write --rigs {n}`: {n} simulated rigs through one router on this machine.\n"
            "# `ambguard fleet run` launches it (ambguard/topology.py); `ambguard units` makes its service units.\n")
    return head + yaml.safe_dump(doc, sort_keys=False, width=120)


def acl_service_args() -> list[str]:
    """The bus arguments of a service behind the fleet's ACL router, after its usrpwd client file: the launcher's
    port, and the session defaults a service without a config file gets (bus.session.SESSION_DEFAULTS)."""
    from bus.session import SESSION_DEFAULTS

    args = ["--zenoh-cfg", 'connect/endpoints:["tcp/127.0.0.1:${port}"]']
    for key, value in SESSION_DEFAULTS.items():
        args += ["--zenoh-cfg", f"{key}:{value}"]
    return args


def fleet_launch(topo, out: Path, *, report=None) -> Launch:
    """The launcher of a fleet's topology; one written with `acl` gets the fleet's ACL router (usrpwd on loopback,
    the rigs its services' identities name) as the launcher's own session."""
    from ambguard.router import rigs_of, router_config
    from bus.session import free_port

    if "certs" not in topo.variables:
        return Launch(topo, out=out, report=report)
    port = free_port()
    rigs = rigs_of(s.identity for s in topo.services.values())
    conf = router_config(tls=False, listen=[f"tcp/127.0.0.1:{port}"], certs=str(topo.variables["certs"]), rigs=rigs)
    return Launch(topo, out=out, port=port, report=report, router_config=conf)


def write_fleet(n: int, out: Path, *, base_rig: str | None = None, pace: str = "1", speed_hz: float = 28.0,
                view: bool = True, block_samples: int | None = None, acl: bool = False) -> Path:
    """The rig files and the topology under `out`; returns the topology's path. `acl`: also the certificates and
    usrpwd files of its identities in `out`/certs (a new CA each time), for the launcher's ACL router."""
    base = load_rig(base_rig)
    text = rig_text(base)
    rigs = out / "rigs"
    rigs.mkdir(parents=True, exist_ok=True)
    for rid in rig_ids(n):
        t = fleet_rig_text(text, rid)
        parse_rig(t, f"{rid}.yaml")  # validated before anything runs it
        (rigs / f"{rid}.yaml").write_text(t, encoding="utf-8")
    path = out / "fleet.yaml"
    certs = (out / CERTS).resolve() if acl else None
    topo_text = fleet_topology_text(n, str(rigs.resolve()), pace=pace, speed_hz=speed_hz, view=view,
                                    block_samples=block_samples, certs_dir=None if certs is None else str(certs))
    parse_topology(topo_text, path)
    path.write_text(topo_text, encoding="utf-8")
    if certs is not None:
        from ambguard.certs import make_certs
        from ambguard.router import topology_identities

        make_certs(certs, identities=topology_identities(path))
    return path


# -- measuring ------------------------------------------------------------------------------------------------------


def proc_sample(pid: int) -> tuple[float, float] | None:
    """(CPU seconds used so far, user + system; RSS in MB) of a process from /proc, None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/status") as f:
            rss_kb = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
    except (OSError, StopIteration, IndexError, ValueError):
        return None
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks, rss_kb / 1024.0


def machine_cpu_s() -> float:
    """CPU seconds the whole machine has been busy (all cores; /proc/stat, idle and iowait left out)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    return (sum(v) - v[3] - v[4]) / os.sysconf("SC_CLK_TCK")


def slope_per_min(ts: list[float], ys: list[float]) -> float:
    """Least-squares slope of ys over ts (s), per minute; 0 with fewer than 2 points."""
    if len(ts) < 2:
        return 0.0
    mt, my = sum(ts) / len(ts), sum(ys) / len(ys)
    var = sum((t - mt) ** 2 for t in ts)
    return 60.0 * sum((t - mt) * (y - my) for t, y in zip(ts, ys, strict=True)) / var if var > 0 else 0.0


def percentile(xs: list[float], q: float) -> float:
    if not xs:
        return math.nan
    s = sorted(xs)
    k = min(len(s) - 1, max(0, math.ceil(q / 100 * len(s)) - 1))
    return s[k]


def header_of(payload: bytes):
    """The Header of a bus message (field 1, first on the wire as upb writes it) without parsing the rest:
    a few microseconds where the whole 5.8 kB raw block took tens. None if the payload does not start so."""
    from bus import ambguard_pb2 as pb

    if len(payload) < 2 or payload[0] != 0x0A:
        return None
    n, shift, pos = 0, 0, 1
    while pos < len(payload) and shift < 35:
        b = payload[pos]
        n |= (b & 0x7F) << shift
        pos += 1
        if not b & 0x80:
            break
        shift += 7
    if pos + n > len(payload):
        return None
    return pb.Header.FromString(payload[pos:pos + n])


class Latency:
    """Rig block -> monitor status latency of each rig, from the bus: every raw block's header (its first
    sample's index -> the rig's wall time) and every status (at its last sample: the monitor's wall time), both
    read off the header alone (`header_of`), the block's length known (`block_samples` at `sample_rate_hz`).
    Ring channels, drained by a thread: nothing in the router's network threads waits for Python."""

    def __init__(self, session, ids: list[str], keep_blocks: int = 2000, *, block_samples: int | None = None,
                 sample_rate_hz: float = 1e4):
        import zenoh

        from bus import codec, keys

        self.ids = ids
        self.block_samples = block_samples or codec.DEFAULT_BLOCK_SAMPLES
        self.sample_rate_hz = sample_rate_hz
        self._subs = []
        for rid in ids:
            for kind, key in (("raw", keys.raw(rid)), ("status", keys.status(rid))):
                sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(4096))
                self._subs.append((rid, kind, sub))
        self.blocks: dict[str, dict[int, int]] = {rid: {} for rid in ids}
        self._order: dict[str, deque] = {rid: deque() for rid in ids}
        self.keep = keep_blocks
        self.samples: dict[str, list[float]] = {rid: [] for rid in ids}  # ms
        self.unmatched = {rid: 0 for rid in ids}
        self.recording = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="latency", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import zenoh

        fs, n = self.sample_rate_hz, self.block_samples
        while not self._stop.is_set():
            busy = False
            for rid, kind, sub in self._subs:
                for _ in range(512):
                    try:
                        s = sub.handler.try_recv()
                    except zenoh.ZError:
                        break
                    if s is None:
                        break
                    busy = True
                    if kind != "raw" and not self.recording:
                        continue
                    h = header_of(s.payload.to_bytes())
                    if h is None:
                        continue
                    if kind == "raw":
                        end = round(h.source_time_s * fs) + n - 1
                        self.blocks[rid][end] = h.wall_time_ns
                        self._order[rid].append(end)
                        if len(self._order[rid]) > self.keep:
                            self.blocks[rid].pop(self._order[rid].popleft(), None)
                    else:
                        # the status is at the last sample the monitor processed
                        w = self.blocks[rid].get(round(h.source_time_s * fs))
                        if w is None:
                            self.unmatched[rid] += 1
                        else:
                            self.samples[rid].append((h.wall_time_ns - w) / 1e6)
            if not busy:
                # the figures come from the headers, not from when they are read: a slow poll costs nothing but
                # the launcher's (the router's) CPU, which a 10 ms poll spent on 100 wake-ups a second
                time.sleep(POLL_S)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        for _, _, sub in self._subs:
            sub.undeclare()


@dataclass
class ServiceFigures:
    name: str
    command: str
    rig_id: str
    cpu_percent: float = math.nan
    cpu_percent_of_data: float = math.nan   # CPU s per second of data (its rig's, or the fleet's mean), in %
    rss_start_mb: float = math.nan
    rss_end_mb: float = math.nan
    rss_max_mb: float = math.nan
    rss_growth_mb_per_min: float = math.nan


@dataclass
class SoakResult:
    rigs: int
    minutes: float
    ok: bool = True
    problem: str = ""
    lost: dict[str, int] = field(default_factory=dict)              # rig -> lost sequence numbers in the window
    lost_at_start: dict[str, int] = field(default_factory=dict)     # rig -> lost before the window (start-up)
    lost_detail: dict[str, dict[str, int]] = field(default_factory=dict)
    latency_ms: dict[str, float] = field(default_factory=dict)       # p50, p99, max over all rigs
    latency_p99_per_rig_ms: dict[str, float] = field(default_factory=dict)
    statuses_matched: int = 0
    statuses_unmatched: int = 0
    services: list[ServiceFigures] = field(default_factory=list)
    fleet_cpu_percent: float = math.nan     # our services and the launcher/router, % of one core
    data_rate: float = math.nan             # simulated seconds per wall second, mean over the rigs (1 at 1x)
    rig_cpu_percent: float = math.nan       # CPU of one rig at 1x data: its services + its share of record, router
    rigs_per_cores: float = math.nan        # cores * 100 over rig_cpu_percent (the view left aside)
    machine_cpu_percent: float = math.nan   # the whole machine, % of one core
    load_avg: tuple = ()
    cores: int = 0
    acl: bool = False                       # through the fleet's ACL router, each service as its identity

    real_time: bool = False                 # the rigs ran at --pace 1: then they must keep MIN_DATA_RATE

    @property
    def fell_behind(self) -> bool:
        """At --pace 1, the rigs published less than MIN_DATA_RATE of real time: a simulated rig that falls behind
        publishes less than a real one would, so the machine did not carry N."""
        return self.real_time and self.data_rate < MIN_DATA_RATE

    @property
    def holds(self) -> bool:
        return self.ok and sum(self.lost.values()) == 0 and not self.fell_behind

    @property
    def why_not(self) -> str:
        if self.problem:
            return self.problem
        return f"the rigs kept {self.data_rate:.3f}x of real time (< {MIN_DATA_RATE:g})" if self.fell_behind else ""


def _counter(h, name: str) -> int:
    return int(h.counters.get(name, 0)) if h is not None else 0


PER_RIG_COMMANDS = frozenset({"rig", "daq", "monitor"})  # one per rig; the recorder and the router serve all
SHARED_COMMANDS = frozenset({"record", "router"})        # their CPU grows with the rigs; the view's does not


def data_rates(before: dict, after: dict, ids: list[str], span_s: float, base_rig: str | None = None,
               block_samples: int | None = None) -> dict:
    """Simulated seconds each rig published per wall second between two Health snapshots ((rig, service) ->
    Health), from its `blocks_published` (blocks of `block_samples`, default codec.DEFAULT_BLOCK_SAMPLES, at the
    rig's sample rate); rigs without both snapshots are left out."""
    from bus import codec

    block_s = (block_samples or codec.DEFAULT_BLOCK_SAMPLES) / load_rig(base_rig).controller.sample_rate_hz
    out = {}
    for rid in ids:
        a, b = before.get((rid, "sim_rig")), after.get((rid, "sim_rig"))
        if a is not None and b is not None:
            out[rid] = (_counter(b, "blocks_published") - _counter(a, "blocks_published")) * block_s / span_s
    return out


def rig_cpu(services: list[ServiceFigures], n: int, cores: int) -> tuple[float, float]:
    """(CPU % of one rig at 1x: the mean of the rigs' own services plus 1/n of the recorder and the router;
    how many such rigs `cores` cores carry). The view is left out: one per fleet, not per rig."""
    own = sum(f.cpu_percent_of_data for f in services if f.command in PER_RIG_COMMANDS) / n
    shared = sum(f.cpu_percent_of_data for f in services if f.command in SHARED_COMMANDS) / n
    per_rig = own + shared
    if not per_rig > 0:  # also NaN: a service without figures
        return math.nan, math.nan
    return per_rig, 100.0 * cores / per_rig


def soak_once(n: int, minutes: float, out: Path, *, pace: str = "1", view: bool = True, base_rig: str | None = None,
              block_samples: int | None = None, acl: bool = False, report=print) -> SoakResult:
    """One fleet of `n` rigs for `minutes` of measurement (after every service is ready); `acl`: through the
    fleet's ACL router, each service as its identity."""
    res = SoakResult(rigs=n, minutes=minutes, cores=os.cpu_count() or 0, acl=acl)
    run_dir = out / f"rigs-{n:02d}"
    topo_path = write_fleet(n, run_dir, base_rig=base_rig, pace=pace, view=view, block_samples=block_samples, acl=acl)
    from ambguard.topology import load_topology

    topo = load_topology(topo_path)
    ids = rig_ids(n)
    launch = fleet_launch(topo, run_dir, report=lambda line: report(f"[fleet {n}] {line}"))
    samples: dict[str, list[tuple[float, float, float]]] = {}  # name -> (t, cpu_s, rss_mb)
    t_start = launch_t0 = time.monotonic()
    lat = None
    baseline: dict = {}  # (rig, service) -> Health at the window's start
    try:
        launch.start()
        report(f"[fleet {n}] all {len(launch.services)} services ready after {time.monotonic() - launch_t0:.0f} s; "
               f"measuring for {minutes:g} min")
        lat = Latency(launch.session, ids, block_samples=block_samples,
                      sample_rate_hz=load_rig(base_rig).controller.sample_rate_hz)
        _settle(launch, ids, report, n)
        with launch._bus.changed:  # every (rig, service)'s Health: the recorder has one per rig
            baseline = dict(launch._bus.health)
        t_baseline = time.monotonic()
        lat.recording = True
        me = os.getpid()
        procs = {name: r.proc.pid for name, r in launch.services.items()} | {"router+launcher": me}
        t_start = time.monotonic()
        m0 = machine_cpu_s()
        end = t_start + minutes * 60.0
        next_progress = t_start + 60.0
        while True:
            now = time.monotonic()
            for name, pid in procs.items():
                s = proc_sample(pid)
                if s is not None:
                    samples.setdefault(name, []).append((now - t_start, *s))
            dead = [name for name, r in launch.services.items() if r.proc.poll() is not None]
            if dead:
                res.ok, res.problem = False, f"{', '.join(dead)} exited during the soak"
                break
            if now >= end:
                break
            if now >= next_progress:
                report(f"[fleet {n}] {(now - t_start) / 60:.0f} of {minutes:g} min, load {os.getloadavg()[0]:.1f}")
                next_progress += 60.0
            time.sleep(min(SAMPLE_EVERY_S, max(0.0, end - now)))
        window_s = time.monotonic() - t_start
        with launch._bus.changed:
            at_end = dict(launch._bus.health)
        res.machine_cpu_percent = 100.0 * (machine_cpu_s() - m0) / window_s
        res.load_avg = tuple(round(x, 2) for x in os.getloadavg())
        lat.recording = False
        time.sleep(DRAIN_S)
    except LaunchError as e:
        res.ok, res.problem = False, str(e).splitlines()[0]
        window_s = max(1e-9, time.monotonic() - t_start)
        at_end, t_baseline = {}, t_start
    finally:
        if lat is not None:
            lat.close()
        launch.stop()  # each rig before its monitor and daq, the recorder last: final Health of every one
    # figures
    rate = data_rates(baseline, at_end, ids, max(1e-9, window_s + t_start - t_baseline), base_rig, block_samples)
    res.data_rate = sum(rate.values()) / len(rate) if rate else math.nan
    res.real_time = pace == "1"
    total_cpu = 0.0
    for name, pts in samples.items():
        cmd = topo.services[name].command if name in topo.services else "router"
        rid = (topo.services[name].rig_id or "") if name in topo.services else ""
        f = ServiceFigures(name, cmd, rid)
        if len(pts) >= 2:
            f.cpu_percent = 100.0 * (pts[-1][1] - pts[0][1]) / max(1e-9, pts[-1][0] - pts[0][0])
            total_cpu += f.cpu_percent
            r = rate.get(rid, res.data_rate) if cmd in PER_RIG_COMMANDS else res.data_rate
            if r > 0:
                f.cpu_percent_of_data = f.cpu_percent / r
        f.rss_start_mb, f.rss_end_mb = pts[0][2], pts[-1][2]
        f.rss_max_mb = max(p[2] for p in pts)
        tail = [p for p in pts if p[0] >= 0.2 * pts[-1][0]]
        f.rss_growth_mb_per_min = slope_per_min([p[0] for p in tail], [p[2] for p in tail])
        res.services.append(f)
    res.fleet_cpu_percent = total_cpu
    res.rig_cpu_percent, res.rigs_per_cores = rig_cpu(res.services, n, res.cores)
    health = launch._bus.health  # the last (final) Health of every (rig, service)
    for rid in ids:
        daq, rig = health.get((rid, "daq")), health.get((rid, "sim_rig"))
        detail, start = {}, 0
        for token, counter, label in LOSS_COUNTERS:
            before = _counter(baseline.get((rid, token)), counter)
            detail[label] = _counter(health.get((rid, token)), counter) - before
            start += before
        # published after the last block daq received (what it missed before that is in its gaps)
        detail["raw_tail_lost"] = max(0, _counter(rig, "blocks_published") - _counter(daq, "blocks")
                                      - _counter(daq, "gaps"))
        res.lost_detail[rid] = detail | {"blocks_published": _counter(rig, "blocks_published")}
        res.lost[rid] = sum(detail.values())
        res.lost_at_start[rid] = start
        if rig is None or daq is None:
            res.ok, res.problem = False, res.problem or f"no final Health of {rid}'s rig or daq"
    if lat is not None:
        every = [x for rid in ids for x in lat.samples[rid]]
        res.statuses_matched, res.statuses_unmatched = len(every), sum(lat.unmatched.values())
        res.latency_ms = {"p50": percentile(every, 50), "p99": percentile(every, 99),
                          "max": max(every) if every else math.nan}
        res.latency_p99_per_rig_ms = {rid: percentile(lat.samples[rid], 99) for rid in ids}
    failed = launch.failed
    if failed and res.ok:
        res.ok, res.problem = False, f"exit statuses {failed}"
    return res


def _settle(launch: Launch, ids: list[str], report, n: int) -> None:
    """Until every rig's monitor has published a status (its kernel compiled, its first frames processed), then
    SETTLE_S more: the window measures the running fleet, not its start."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < SETTLE_LIMIT_S:
        with launch._bus.changed:
            ok = all(_counter(launch._bus.health.get((rid, "monitor")), "statuses") > 0 for rid in ids)
        if ok:
            break
        time.sleep(0.5)
    report(f"[fleet {n}] every monitor publishing after {time.monotonic() - t0:.0f} s; settling {SETTLE_S:g} s")
    time.sleep(SETTLE_S)


# -- the table --------------------------------------------------------------------------------------------------


def _f(x: float, fmt: str = ".1f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def service_table(r: SoakResult) -> str:
    rows = ["| service | rig | CPU % of a core | CPU % per s of data | RSS start MB | RSS end MB | RSS max MB | "
            "growth MB/min |", "|---|---|---|---|---|---|---|---|"]
    for f in sorted(r.services, key=lambda f: (f.command, f.rig_id, f.name)):
        rows.append(f"| {f.name} | {f.rig_id or '-'} | {_f(f.cpu_percent)} | {_f(f.cpu_percent_of_data)} | "
                    f"{_f(f.rss_start_mb, '.0f')} | {_f(f.rss_end_mb, '.0f')} | {_f(f.rss_max_mb, '.0f')} | "
                    f"{_f(f.rss_growth_mb_per_min, '.2f')} |")
    return "\n".join(rows)


def summary_table(results: list[SoakResult]) -> str:
    rows = ["| rigs | minutes | lost seq in window (total, worst rig) | lost at start-up | p50 / p99 / max ms rig "
            "block -> status | fleet CPU % | data rate x | CPU % per rig at 1x | rigs per cores | machine CPU % | "
            "load avg 1/5/15 | holds |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        worst = max(r.lost.values()) if r.lost else 0
        lat = r.latency_ms
        rows.append(f"| {r.rigs} | {r.minutes:g} | {sum(r.lost.values())}, {worst} | {sum(r.lost_at_start.values())} | "
                    f"{_f(lat.get('p50', math.nan), '.0f')} / {_f(lat.get('p99', math.nan), '.0f')} / "
                    f"{_f(lat.get('max', math.nan), '.0f')} | {_f(r.fleet_cpu_percent, '.0f')} | "
                    f"{_f(r.data_rate, '.2f')} | {_f(r.rig_cpu_percent)} | {_f(r.rigs_per_cores)} on {r.cores} | "
                    f"{_f(r.machine_cpu_percent, '.0f')} | {'/'.join(str(x) for x in r.load_avg) or '-'} | "
                    f"{'yes' if r.holds else 'NO' + (': ' + r.why_not if r.why_not else '')} |")
    return "\n".join(rows)


def soak(ns: list[int], minutes: float, out: Path, *, pace: str = "1", view: bool = True, base_rig: str | None = None,
         keep_going: bool = False, block_samples: int | None = None, acl: bool = False,
         report=print) -> list[SoakResult]:
    """Each N in turn (stopping after the first that loses data, unless keep_going); results also in soak.jsonl."""
    out.mkdir(parents=True, exist_ok=True)
    results = []
    with open(out / "soak.jsonl", "a", encoding="utf-8") as log_file:
        for n in ns:
            r = soak_once(n, minutes, out, pace=pace, view=view, base_rig=base_rig, block_samples=block_samples,
                          acl=acl, report=report)
            results.append(r)
            log_file.write(json.dumps(asdict(r) | {"holds": r.holds}, default=str) + "\n")
            log_file.flush()
            report(f"\n## {n} rigs, {minutes:g} min\n\n" + service_table(r) + "\n\nlost in the window per rig: "
                   + ", ".join(f"{rid} {v}" for rid, v in r.lost.items()) + "; at start-up: "
                   + ", ".join(f"{rid} {v}" for rid, v in r.lost_at_start.items()) + "\n")
            if not r.holds and not keep_going:
                break
    held = [r.rigs for r in results if r.holds]
    report("\n## fleet soak" + (" (through the fleet's ACL router)" if acl else "") + "\n\n" + summary_table(results))
    report(f"\nlargest N with zero loss: {max(held) if held else 'none'} (of {', '.join(map(str, ns))} tried; "
           f"{os.cpu_count()} cores, shared with whatever else ran: figures under load are pessimistic)")
    return results


# -- CLI ------------------------------------------------------------------------------------------------------------


def recording_bytes(ns: list[int], minutes: float) -> int:
    """What the soak's recordings take on disk at most (every N run, at 1x): RECORD_BYTES_PER_RIG_S per rig."""
    return int(sum(ns) * minutes * 60 * RECORD_BYTES_PER_RIG_S)


def disk_problem(out: Path, ns: list[int], minutes: float) -> str | None:
    """Why the soak cannot start for lack of disk, or None: a recorder that fills the disk stops (exit 3), and the
    soak with it, after minutes of running."""
    import shutil

    need = recording_bytes(ns, minutes)
    where = out if out.exists() else next((p for p in out.resolve().parents if p.exists()), Path("/"))
    free = shutil.disk_usage(where).free
    if free < need * DISK_MARGIN:
        return (f"its recordings need about {need / 1e9:.1f} GB ({sum(ns)} rig runs of {minutes:g} min at "
                f"{RECORD_BYTES_PER_RIG_S / 1e6:.2f} MB/s per rig), {DISK_MARGIN:g}x that free; {where} has "
                f"{free / 1e9:.1f} GB free: free some, or choose another -o")
    return None


def _rig_list(text: str) -> list[int]:
    try:
        ns = [int(x) for x in re.split(r"[,\s]+", text.strip()) if x]
        for n in ns:
            rig_ids(n)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"--rigs: {e}") from None
    if not ns:
        raise argparse.ArgumentTypeError("--rigs: at least one number")
    return ns


def configure(parser: argparse.ArgumentParser) -> None:
    from rigconfig import add_rig_arg

    sub = parser.add_subparsers(dest="fleet_command", metavar="ACTION")
    sub.required = True
    for action, help_text in (("write", "write the fleet's rig files and topology"),
                              ("run", "write and launch the fleet until --duration-s or SIGINT"),
                              ("soak", "run the fleet for each N of --rigs and print the soak table")):
        p = sub.add_parser(action, help=help_text, description=help_text)
        if action == "soak":
            p.add_argument("--rigs", type=_rig_list, default=list(DEFAULT_RIGS),
                           help="how many rigs, one soak each, e.g. '2,4,6' (default 1,2,4,6,8,10)")
            p.add_argument("--minutes", type=float, default=10.0, help="measurement window per N (default 10)")
            p.add_argument("--keep-going", action="store_true", help="go on to larger N after one that lost data")
        else:
            p.add_argument("--rigs", type=int, required=True, help="how many simulated rigs")
        if action == "run":
            p.add_argument("--duration-s", type=float, default=None, help="stop after this long (s)")
        p.add_argument("-o", "--out", default="runs/fleet", metavar="DIR", help="output folder (default runs/fleet)")
        p.add_argument("--pace", default="1", help="simulated seconds per wall second (default 1: real time)")
        p.add_argument("--no-view", action="store_true", help="without the view")
        p.add_argument("--acl", action="store_true",
                       help="through a router with the fleet's access control: every service as its own identity "
                            "(per rig: rig-01.daq, ...), usrpwd on loopback, its files in OUT/certs")
        p.add_argument("--block-samples", type=int, default=None,
                       help="samples per rig block (default the bus contract's 100, 100 blocks/s); larger blocks are "
                            "outside the contract: for measuring what fewer messages would save")
        add_rig_arg(p)


def run(args: argparse.Namespace) -> int:
    from bus.session import init_zenoh_log

    init_zenoh_log()  # RUST_LOG for the launcher's router too
    out = Path(args.out)
    if args.fleet_command == "soak":
        if not args.minutes > 0:
            print(f"ambguard fleet soak: --minutes must be > 0, got {args.minutes}", file=sys.stderr)
            return 2
        if args.block_samples is not None and not 1 <= args.block_samples <= MAX_BLOCK_SAMPLES:
            print(f"ambguard fleet soak: --block-samples must be 1..{MAX_BLOCK_SAMPLES}, got {args.block_samples}",
                  file=sys.stderr)
            return 2
        problem = disk_problem(out, args.rigs, args.minutes)
        if problem:
            print(f"ambguard fleet soak: {problem}", file=sys.stderr)
            return 2
        results = soak(args.rigs, args.minutes, out, pace=args.pace, view=not args.no_view, base_rig=args.rig,
                       keep_going=args.keep_going, block_samples=args.block_samples, acl=args.acl,
                       report=lambda line: print(line, flush=True))
        return 0 if any(r.holds for r in results) else 1
    try:
        path = write_fleet(args.rigs, out, base_rig=args.rig, pace=args.pace, view=not args.no_view,
                           block_samples=args.block_samples, acl=args.acl)
    except ValueError as e:
        print(f"ambguard fleet: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path} and {args.rigs} rig file(s) in {out / 'rigs'}", flush=True)
    if args.fleet_command == "write":
        return 0
    from ambguard.topology import load_topology
    from bus.service import stop_on_signals

    stop = threading.Event()
    stop_on_signals(stop, name="stop:fleet")
    try:
        with fleet_launch(load_topology(path), out, report=lambda line: print(f"[fleet] {line}", flush=True)) as launch:
            print(f"[fleet] {len(launch.services)} services up; logs in {out}", flush=True)
            stop.wait(args.duration_s)
    except LaunchError as e:
        print(f"ambguard fleet run: {e}", file=sys.stderr)
        return 1
    return 0
