"""`ambguard view`: the live dashboard. Subscribes to one rig on the bus and streams it to a Rerun viewer and/or an .rrd file.

A thin node: Subscribers (bus.subscriber, polled by the node's loop; blocks read by codec.decode_block) hand
decoded messages to `LiveView`, which batches blocks, converts them with dashboards.logging and sends columns
every `--flush-s` (the monitor's numbers and Health's counters less often: FLUSH_S and the periods below); its
lag (wall age of the newest sample sent) and counters go out in the service's Health
(`ambguard/<rig>/health/view/stats`). Sinks: a spawned native viewer (default), `--connect URL`,
`--serve-web` (a web viewer on loopback), `--save FILE.rrd`; any combination. A viewer gets the
min/max envelope of every `--decimate` samples (default 10 with a viewer, 1 with only `--save`).
Servers this node starts bind loopback only.
"""

from __future__ import annotations

import argparse
import gc
import logging
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from pathlib import Path

from bus import ambguard_pb2 as pb
from bus import keys, registry
from bus.service import Service
from bus.session import add_zenoh_args, free_port, session_from_args
from bus.subscriber import RateLimitedLogger
from dashboards import logging as dlog
from dashboards.entities import RigLayout
from dashboards.stream import RerunOut
from rigconfig import add_rig_arg, load_rig

log = logging.getLogger("dashboards.view")
SERVICE = "view"
LATE_MS = 1000  # a flush whose newest sample is older than this counts as late (the view falls behind)
FUTURE_NS = 1_000_000_000  # a header wall time further ahead than this is not believed (the lag would read 0)
# How often each kind of row goes to Rerun. Each send (one entity's columns) costs some 40-80 us of this process's
# CPU whatever its rows, and a rig's view has some 170 entities: sends, not rows, are its cost. So each kind goes
# as often as a dashboard needs to see it: the 10 kHz signals (frames, truth: time series and orbits), states and
# text (contact, alarms, events, commands) 5 times a second, which a plot redrawn at that rate shows as motion and
# an alarm reaches the screen within a human's reaction time; the monitor's status numbers (trend values that the
# monitor itself updates at 20 Hz over windows of several turns) once a second, an operator display's usual
# refresh; the services' Health counters (diagnostics, published once a second) every 5 s.
FLUSH_S, STATUS_FLUSH_S, HEALTH_FLUSH_S = 0.2, 1.0, 5.0


class LiveView:
    """Messages in from any thread (`on_message`), Rerun out on `tick()` when the flush period is due.
    The clock is passed in (wall ns: lag is measured against the producers' header wall time)."""

    def __init__(self, layout: RigLayout, out: RerunOut, *, decimate: int = 10, flush_s: float = FLUSH_S,
                 status_flush_s: float = STATUS_FLUSH_S, health_flush_s: float = HEALTH_FLUSH_S, clock=time.time_ns,
                 max_pending_blocks: int = 2000):
        self.conv = dlog.Converter(layout, decimate=decimate)
        dlog.warm()  # the first flush must not pay for the imports and reference types
        self.batcher = dlog.BlockBatcher(max_blocks=10**9)  # drained on each flush
        self.out = out
        self.flush_ns = int(flush_s * 1e9)
        # The status's numbers (some 70 entities at 20 Hz) go out less often than blocks, states and text: each
        # send costs about the same whatever its rows (bench_dashboards), so fewer, fuller sends.
        self.status_flush_ns = int(max(status_flush_s, flush_s) * 1e9)
        self._slow: list[dlog.Rows] = []
        self._next_slow_ns = 0
        # Health's counters (some 80 entities of one rig's services, each a row a second) less often still: they
        # are a service's diagnostics, not the rig's state; a service's state and message go with every flush.
        self.health_flush_ns = int(max(health_flush_s, flush_s) * 1e9)
        self._health: list[dlog.Rows] = []
        self._next_health_ns = 0
        self.clock = clock
        self.max_pending_blocks = max_pending_blocks
        self._lock = threading.Lock()
        self._rows: list[dlog.Rows] = []
        self._newest_wall_ns = 0
        self._next_ns = 0
        # convert_errors: messages the codec let through that the conversion could not show (a sequence past
        # int64, a time that is no number): each is left out and counted, the view goes on; send_errors: sends
        # Rerun refused, their rows dropped
        self.c = {"messages": 0, "blocks": 0, "rows_sent": 0, "flushes": 0, "lag_ms": 0, "lag_max_ms": 0,
                  "late_flushes": 0, "dropped_blocks": 0, "flush_us_max": 0, "flush_cpu_us_max": 0,
                  "convert_errors": 0, "send_errors": 0}
        self.rlog = RateLimitedLogger(log)

    def on_message(self, msg) -> None:
        now = self.clock()
        with self._lock:
            self.c["messages"] += 1
            why = dlog.unshowable(msg)
            if why is not None:  # left out before it is batched: it would spoil its batch's send
                self._convert_failed(msg, ValueError(why))
                return
            if isinstance(msg, (pb.FrameBlock, pb.TruthBlock)):
                if len(self.batcher) >= self.max_pending_blocks:  # the sender is stuck: shed, never block the bus
                    self.c["dropped_blocks"] += 1
                    return
                self.batcher.add(msg, now)
                self.c["blocks"] += 1
                if msg.header.wall_time_ns <= now + FUTURE_NS:
                    self._newest_wall_ns = max(self._newest_wall_ns, msg.header.wall_time_ns)
            else:
                try:
                    rows = self.conv.message(msg, now)
                except Exception as e:
                    self._convert_failed(msg, e)
                    return
                for r in rows:
                    if r.kind not in (dlog.SCALARS, dlog.POINTS):
                        self._rows.append(r)
                    elif r.source_ns is None:  # log time only: Health's counters
                        self._health.append(r)
                    else:
                        self._slow.append(r)

    def on_block(self, block, samples) -> None:
        """A FrameBlock or TruthBlock as the subscriber's `blocks=True` hands it over (codec.decode_block): its
        codec.Block and its (C, n) samples, a view of the payload, batched as they are (no protobuf message)."""
        now = self.clock()
        with self._lock:
            self.c["messages"] += 1
            why = dlog.unshowable(block)
            if why is not None:
                self._convert_failed(block, ValueError(why))
                return
            if len(self.batcher) >= self.max_pending_blocks:
                self.c["dropped_blocks"] += 1
                return
            self.batcher.add(block, now, samples)
            self.c["blocks"] += 1
            if block.header.wall_time_ns <= now + FUTURE_NS:
                self._newest_wall_ns = max(self._newest_wall_ns, block.header.wall_time_ns)

    def _convert_failed(self, msg, e: Exception) -> None:
        """Under the lock."""
        self.c["convert_errors"] += 1
        self.rlog.warning(f"convert:{type(msg).__name__}", "%s %d from %s not shown: %r (total %d)",
                          type(msg).__name__, msg.header.sequence, msg.header.producer, e, self.c["convert_errors"])

    def _blocks(self, run: tuple) -> list:
        """Rows of a run of blocks (the batcher's parallel lists: messages first); a run that does not convert
        is converted block by block, leaving out the blocks that fail (under the lock)."""
        try:
            return self.conv.blocks(*run)
        except Exception:
            pass
        rows = []
        for i, m in enumerate(run[0]):
            try:
                rows.extend(self.conv.blocks(*(part if part is None else part[i:i + 1] for part in run)))
            except Exception as e:
                self._convert_failed(m, e)
        return rows

    def tick(self, force: bool = False) -> bool:
        """Convert and send what came since the last flush, if the period is due (or `force`)."""
        now = self.clock()
        if not force and now < self._next_ns:
            return False
        self._next_ns = now + self.flush_ns
        t0, c0 = time.perf_counter(), time.thread_time()  # wall and this thread's CPU: a loaded host shows as the gap
        with self._lock:
            runs = self.batcher.drain()
            rows, self._rows = self._rows, []
            if force or now >= self._next_slow_ns:
                self._next_slow_ns = now + self.status_flush_ns
                rows.extend(self._slow)
                self._slow = []
            if force or now >= self._next_health_ns:
                self._next_health_ns = now + self.health_flush_ns
                rows.extend(self._health)
                self._health = []
            for run in runs:
                rows.extend(self._blocks(run))
            newest = self._newest_wall_ns
        if rows:
            try:
                self.out.add(rows)
                self.out.flush()
            except Exception as e:  # what Rerun refused is dropped (flush empties its buffer first) and counted
                with self._lock:
                    self.c["send_errors"] += 1
                self.rlog.warning("send", "rows not sent to Rerun: %r (total %d)", e, self.c["send_errors"])
        with self._lock:
            self.c["flushes"] += 1
            self.c["rows_sent"] = self.out.rows_sent
            if runs and newest:
                lag = max(0, (self.clock() - newest) // 1_000_000)
                self.c["lag_ms"] = int(lag)
                self.c["lag_max_ms"] = max(self.c["lag_max_ms"], int(lag))
                self.c["late_flushes"] += lag > LATE_MS
            self.c["flush_us_max"] = max(self.c["flush_us_max"], int((time.perf_counter() - t0) * 1e6))
            self.c["flush_cpu_us_max"] = max(self.c["flush_cpu_us_max"], int((time.thread_time() - c0) * 1e6))
        return True

    def counters(self) -> dict[str, int]:
        with self._lock:
            return dict(self.c)


def subscriptions(rig_id: str) -> list[tuple[str, type]]:
    """What the view shows: every recorded topic of the rig but the raw volts."""
    subs = [(t.key(rig_id), t.msg_type) for t in registry.TOPICS.values() if t.msg_type is not pb.RawBlock]
    subs.append((registry.HEALTH_TOPIC.key(rig_id), pb.Health))
    return subs


# ---------------------------------------------------------------------------------------------
# the node


def configure(parser: argparse.ArgumentParser) -> None:
    add_rig_arg(parser)
    parser.add_argument("--rig-id", default=None, help="watch this rig id instead of the YAML's (e.g. <id>-replay)")
    g = parser.add_argument_group("viewer", "where the dashboard goes (default: a spawned native viewer)")
    g.add_argument("--spawn", action="store_true", help="spawn a native Rerun viewer (loopback)")
    g.add_argument("--connect", metavar="URL", default=None,
                   help="stream to a running viewer or server, e.g. rerun+http://127.0.0.1:9876/proxy")
    g.add_argument("--serve-web", action="store_true", help="host a web viewer on loopback (URL printed)")
    g.add_argument("--web-port", type=int, default=0, help="port of --serve-web's page (default: a free one)")
    g.add_argument("--save", metavar="FILE.rrd", default=None, help="also (or only) write the dashboard to this file")
    parser.add_argument("--decimate", type=int, default=None, metavar="N",
                        help="min/max envelope of each N samples of the 10 kHz signals (default 10 with a viewer, "
                             "1 with only --save)")
    parser.add_argument("--flush-s", type=float, default=FLUSH_S,
                        help=f"send blocks, states and text to Rerun this often (s, default {FLUSH_S}; the monitor's "
                             f"numbers go every {STATUS_FLUSH_S:g} s, Health's counters every {HEALTH_FLUSH_S:g} s)")
    parser.add_argument("--duration-s", type=float, default=None, help="stop after this time (s)")
    add_zenoh_args(parser)


def file_sink(path: str | Path):
    """The .rrd file a live view writes: Rerun's FileSink without the footer. With the footer (Rerun's default) the
    sink keeps every chunk's manifest in memory until the file closes, a growth without bound in a view that runs
    for days: 37 MB per minute of the rig's data with this view (bench.soak_memory), 28 MB/min in the fleet soak.
    The file without it is a complete recording; only random access is slower until `rerun rrd optimize` adds it."""
    import rerun as rr

    return rr.FileSink(str(path), write_footer=False)


def _rerun_cli() -> str:
    """The Rerun viewer binary itself (the `rerun` script on PATH is a Python wrapper whose child a signal to
    it would leave running)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).with_name("rerun" + (".exe" if sys.platform.startswith("win") else ""))
    return str(exe) if exe.exists() else "rerun"


def _wait_port(port: int, timeout_s: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.1)
    return False


def _sinks(args, children: list) -> tuple[list, list[str]]:
    """Rerun sinks for the arguments, the servers they need started (loopback), and lines to print."""
    import rerun as rr

    sinks, notes = [], []
    viewer = args.spawn or args.connect or args.serve_web or not args.save
    if args.spawn or (viewer and not args.connect and not args.serve_web):
        port = free_port()
        # the user's window: left open when the view stops (as rerun.spawn detaches it)
        children.append((subprocess.Popen([_rerun_cli(), "--bind", "127.0.0.1", "--port", str(port)],
                                          start_new_session=True), True))
        if not _wait_port(port):
            raise RuntimeError(f"the spawned Rerun viewer did not listen on 127.0.0.1:{port}")
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
        notes.append(f"viewer spawned on rerun+http://127.0.0.1:{port}/proxy")
    if args.serve_web:
        grpc_port, web_port = free_port(), args.web_port or free_port()
        children.append((subprocess.Popen([_rerun_cli(), "--bind", "127.0.0.1", "--serve-web", "--port", str(grpc_port),
                                           "--web-viewer-port", str(web_port)],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL), False))
        if not _wait_port(grpc_port):
            raise RuntimeError(f"the Rerun web server did not listen on 127.0.0.1:{grpc_port}")
        url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        sinks.append(rr.GrpcSink(url))
        notes.append(f"web viewer: http://127.0.0.1:{web_port}/?url={urllib.parse.quote(url, safe='')}")
    if args.connect:
        sinks.append(rr.GrpcSink(args.connect))
        notes.append(f"streaming to {args.connect}")
    if args.save:
        sinks.append(file_sink(args.save))
        notes.append(f"saving to {args.save} (without the footer index: `rerun rrd optimize` adds it)")
    return sinks, notes


def run(args: argparse.Namespace) -> int:
    import rerun as rr

    from dashboards import blueprint as bp

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    name = "ambguard view"
    rig = load_rig(args.rig)
    rig_id = keys.validate_name(args.rig_id or rig.rig_id)
    if not 0 < args.flush_s <= 5.0:
        print(f"{name}: --flush-s must be in (0, 5] s, got {args.flush_s}", file=sys.stderr)
        return 2
    viewer = args.spawn or args.connect or args.serve_web or not args.save
    decimate = args.decimate if args.decimate is not None else (10 if viewer else 1)
    if decimate < 1:
        print(f"{name}: --decimate must be >= 1, got {decimate}", file=sys.stderr)
        return 2
    layout = RigLayout.from_rig(rig, rig_id)
    children: list[tuple[subprocess.Popen, bool]] = []  # (process, keep running after the view stops)
    rec = rr.RecordingStream(f"ambguard-live-{rig_id}", send_properties=True)
    try:
        try:
            sinks, notes = _sinks(args, children)
        except RuntimeError as e:
            print(f"{name}: {e}", file=sys.stderr)
            return 3
        rec.set_sinks(*sinks, default_blueprint=bp.blueprint(layout, live=True))
        rec.send_recording_name(f"{rig_id} live")
        out = RerunOut(rec, max_rows=10**9)  # LiveView flushes on its own period
        out.static(dlog.static_items(layout, speed_max_hz=rig.speed.max_hz))
        view = LiveView(layout, out, decimate=decimate, flush_s=args.flush_s)
        with session_from_args(args, holds_samples=True) as session:
            svc = Service(session, rig_id, SERVICE)
            svc.install_signal_handlers()
            svc.add_counter_source(view.counters)
            with svc:
                # No worker thread per topic: the loop takes what each ring holds before it flushes, one wake-up
                # for all of it (frames and truth come at 100 a second each; bus.subscriber, worker=False).
                # Blocks read by codec.decode_block (bus.subscriber, blocks=True): no protobuf message built, the
                # samples a view of the payload until the flush converts them.
                subs = [svc.subscribe(key, mt, view.on_block, capacity=4096, worker=False, blocks=True)
                        if mt in (pb.FrameBlock, pb.TruthBlock) else
                        svc.subscribe(key, mt, view.on_message, capacity=4096, worker=False)
                        for key, mt in subscriptions(rig_id)]
                for n in notes:
                    print(f"view {rig_id}: {n}", flush=True)
                svc.ready()
                deadline = None if args.duration_s is None else time.monotonic() + args.duration_s
                # gc.freeze: what start-up built (modules, Rerun, Zenoh, the static items: most of the heap) is
                # left out of every later collection, which otherwise walks all of it for the conversion's garbage
                gc.collect()
                gc.freeze()
                # wake-ups: each takes what the rings hold; a flush comes at most half its period late
                while not svc.stop_event.wait(min(args.flush_s / 2, 0.1)):
                    for sub in subs:
                        sub.poll()
                    view.tick()
                    if deadline is not None and time.monotonic() >= deadline:
                        break
            view.tick(force=True)  # what the subscribers drained on stop
        out.add(view.conv.finish(time.time_ns()))
        out.flush()
        rec.flush()
        c = view.counters()
        print(f"view {rig_id}: {c['messages']} messages, {c['rows_sent']} rows, lag max {c['lag_max_ms']} ms, "
              f"{c['late_flushes']} late flushes, {c['dropped_blocks']} blocks shed", flush=True)
    finally:
        rec.disconnect()
        for ch, keep in children:
            if keep:
                continue
            ch.terminate()
            try:
                ch.wait(5)
            except subprocess.TimeoutExpired:
                ch.kill()
    return 0
