"""`ambguard monitor`: the thin node around the monitor core — frames in from `ambguard/<rig>/frames`,
`MonitorStatus` out at `--status-hz` (>= 20 Hz) on `.../status`, `Event`s on `.../events`, Health
like every service; incident files (pre/post-trigger snapshots) on contact events.

The wall clock lives here only: the core sees source time; the node notices that frames stopped
(`--stale-s`), tells the core (`core.stale`, which raises STALE_INPUT) and marks its status
invalid until frames return. Payloads that fail strict decoding are counted by the subscriber
(Health `decode_errors`); a frame the core cannot process is counted (`process_errors`), never a
crash. `--replay FILE` instead runs the core over a recording's frames offline (monitor.replay_cli).
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path

from bus import ambguard_pb2 as pb
from bus import codec, keys
from bus.service import Service
from bus.session import add_zenoh_args, session_from_args
from bus.subscriber import RateLimitedLogger
from daq.recording import Embedded
from monitor import wire
from monitor.frames import from_block
from monitor.incident import DEFAULT_POST_S, DEFAULT_PRE_S, IncidentCapture, Item, write_incident
from rigconfig import Rig, add_rig_arg, load_rig

log = logging.getLogger("monitor.node")
SERVICE = "monitor"
DEFAULT_STATUS_HZ = 25.0   # above the registry's 20 Hz nominal, so the 90 % freq_ok rule holds with margin
DEFAULT_STALE_S = 0.5      # 50 frame periods at the bus's 100 blocks/s (monitor.settings stale_after_s)
MAX_PENDING_INCIDENTS = 8  # incident files waiting for the writer thread; more are dropped and counted


def make_core(rig: Rig, settings=None):
    from monitor.core import MonitorCore

    return MonitorCore(rig, settings)


def warm_up(rig: Rig, settings=None) -> float:
    """Compile the core's block kernel (or load it from numba's cache) on a dummy block of a throwaway
    core, so the first real frame does not stall the node (a cold compile takes 10 s and more); the
    served core is untouched. Returns the seconds it took."""
    import numpy as np

    from bus import codec
    from monitor.api import FrameInput

    t0 = time.perf_counter()
    names = tuple(f"{p.name}_{a}" for p in rig.sensors.planes for a in ("x", "y")) + tuple(codec.AMB_AXES) + (
        "speed", "keyphasor")
    # float32 as bus.codec.block_array gives it: the kernel is compiled per argument type
    core = make_core(rig, settings)
    core.process(FrameInput(0, 0.0, rig.controller.sample_rate_hz, names,
                            np.zeros((len(names), codec.DEFAULT_BLOCK_SAMPLES), np.float32),
                            np.zeros(len(names), np.uint32)))
    # The advisory's speed maps (rigmodel.analytic_cache, a few seconds per TDB when not on disk, kept in memory
    # for the process): else the first frame after detection is armed computes them, and a fleet soak's monitor
    # then took no frames for 7-17 s under load, more than its ring holds (1024 frames: lost).
    core.advisor._bands()
    return time.perf_counter() - t0


def default_stale_s(rig: Rig) -> float:
    """The monitor settings' time without frames after which the node calls the core's `stale`."""
    from monitor.settings import MonitorSettings

    return float(MonitorSettings.from_rig(rig).stale_after_s)


class IncidentWriter:
    """Writes closed incidents in its own thread, so a frame handler never waits on the disk."""

    def __init__(self, directory: Path, embedded: Embedded, wall_clock: Callable[[], float] = time.time):
        self.directory = Path(directory)
        self.embedded = embedded
        self.wall_clock = wall_clock
        self.written: list[Path] = []
        self.dropped = 0
        self.errors = 0
        self._q: queue.Queue = queue.Queue(MAX_PENDING_INCIDENTS)
        self._thread = threading.Thread(target=self._run, name="monitor:incidents", daemon=True)
        self._thread.start()

    def submit(self, inc) -> None:
        try:
            self._q.put_nowait(inc)
        except queue.Full:
            self.dropped += 1
            log.warning("incident at t=%.3f s not written: %d already waiting", inc.trigger_s, MAX_PENDING_INCIDENTS)

    def _run(self) -> None:
        while True:
            inc = self._q.get()
            if inc is None:
                return
            try:
                p = write_incident(self.directory, self.embedded, inc, self.wall_clock())
                self.written.append(p)
                log.info("incident at t=%.3f s (%s): %s", inc.trigger_s,
                         ", ".join(k for _, k, _ in inc.triggers), p)
            except Exception as e:  # a full disk must not stop the monitor: counted, logged
                self.errors += 1
                log.error("incident at t=%.3f s not written: %r", inc.trigger_s, e)

    def close(self, timeout_s: float = 30.0) -> None:
        self._q.put(None)
        self._thread.join(timeout_s)


class MonitorNode:
    """Frames -> core -> events (and incidents); status on a wall-clock timer. `tick`, in the owner's
    loop, first takes every frame queued since the last tick (`on_frame` for each, in this thread),
    then publishes the status when due: one wake-up per status period for all the input, instead of
    one per frame in a subscriber's worker thread (bus.subscriber, `worker=False`: a frame handled
    alone after a sleep costs about twice the CPU of one handled four at a time). An event thus
    leaves at most one status period (40 ms at 25 Hz) after its frame arrived; the status is as
    fresh as before. `on_frame` may also be called directly; one lock keeps the core single-threaded."""

    def __init__(self, svc: Service, core, *, status_hz: float = DEFAULT_STATUS_HZ,
                 stale_s: float = DEFAULT_STALE_S, capture: IncidentCapture | None = None,
                 incidents: IncidentWriter | None = None, clock: Callable[[], float] = time.monotonic):
        if not status_hz >= 20.0:
            raise ValueError(f"status rate must be >= 20 Hz (bus registry), got {status_hz}")
        if not stale_s > 0:
            raise ValueError(f"stale time must be > 0 s, got {stale_s}")
        self.svc = svc
        self.rig_id = svc.rig_id
        self.core = core
        self.status_period_s = 1.0 / status_hz
        self.stale_s = stale_s
        self.capture = capture
        self.incidents = incidents
        self.clock = clock
        self.status_pub = svc.publisher(keys.status(self.rig_id), pb.MonitorStatus)
        self.event_pub = svc.publisher(keys.events(self.rig_id), pb.Event)
        self.frames_key = keys.frames(self.rig_id)
        self.status_key = keys.status(self.rig_id)
        self.events_key = keys.events(self.rig_id)
        self._lock = threading.Lock()
        self._status_seq = 0
        self._event_seq = 0
        self._last_frame_wall: float | None = None
        self._last_source_s = 0.0
        self._next_status = clock()
        self.stale = False
        self.c = {"frames": 0, "events": 0, "statuses": 0, "process_errors": 0, "publish_errors": 0,
                  "stale_episodes": 0, "incidents": 0}
        self.rlog = RateLimitedLogger(log)
        svc.add_counter_source(self.counters)
        self.sub = svc.subscribe(self.frames_key, pb.FrameBlock, self.on_block, name="monitor:frames", worker=False,
                                 blocks=True)

    def counters(self) -> dict[str, int]:
        c = dict(self.c)
        if self.incidents is not None:
            c["incidents_written"] = len(self.incidents.written)
            c["incidents_dropped"] = self.incidents.dropped
            c["incident_errors"] = self.incidents.errors
        return c

    # -- input ---------------------------------------------------------------------------------
    def on_frame(self, msg: pb.FrameBlock) -> None:
        """A decoded FrameBlock message."""
        self._frame(msg, wire.frame_input)

    def on_block(self, block: codec.Block, samples) -> None:
        """A FrameBlock as the subscriber reads it (bus.codec.decode_block: no protobuf message built)."""
        self._frame(block, lambda b: from_block(b, samples))

    def _frame(self, msg, to_input) -> None:
        now = self.clock()
        wall_ns = time.time_ns()
        with self._lock:
            self._last_frame_wall = now
            self._last_source_s = msg.header.source_time_s
            if self.stale:
                self.stale = False
                self.svc.state = pb.SERVICE_STATE_RUNNING
                self.svc.health_message = ""
                log.info("frames again at t=%.3f s", msg.header.source_time_s)
            self.c["frames"] += 1
            if self.capture is not None:
                self._capture(Item(msg.header.source_time_s, self.frames_key, msg, wall_ns))
            try:
                events = self.core.process(to_input(msg))
            except Exception as e:  # a frame the core cannot take is counted; the next one is tried
                self.c["process_errors"] += 1
                self.rlog.warning("process", "frame %d not processed: %r (total %d)", msg.header.sequence, e,
                                  self.c["process_errors"])
                return
            self._publish_events(events)

    def _capture(self, item: Item) -> None:
        for inc in self.capture.push(item):
            self._submit(inc)

    def _submit(self, inc) -> None:
        self.c["incidents"] += 1
        if self.incidents is not None:
            self.incidents.submit(inc)

    def _publish_events(self, events) -> None:
        for e in events:
            self._event_seq += 1
            try:
                msg = wire.event_message(e, self.rig_id, self._event_seq)
                self.event_pub.put(msg)
            except Exception as ex:  # an event the bus refuses (a core bug) is counted, not fatal
                self.c["publish_errors"] += 1
                self.rlog.warning("event", "event %s not published: %r", e.kind, ex)
                continue
            self.c["events"] += 1
            log.log(logging.WARNING if e.severity in ("WARNING", "ERROR", "CRITICAL") else logging.INFO,
                    "%s %s at t=%.4f s: %s", e.kind, e.plane, e.time_s, e.text)
            if self.capture is not None:
                self._capture(Item(e.time_s, self.events_key, msg, msg.header.wall_time_ns))
                if e.kind in wire.CONTACT_EVENT_KINDS:
                    self.capture.trigger(e.time_s, e.kind, e.plane)

    # -- timer ---------------------------------------------------------------------------------
    def tick(self) -> float:
        """Take the frames queued since the last tick, publish the status when due and check for stale
        input; returns seconds until the next tick."""
        self.sub.poll()
        now = self.clock()
        with self._lock:
            if (self._last_frame_wall is not None and not self.stale
                    and now - self._last_frame_wall >= self.stale_s):
                self.stale = True
                self.c["stale_episodes"] += 1
                self.svc.state = pb.SERVICE_STATE_DEGRADED
                self.svc.health_message = f"no frames for {self.stale_s} s"
                log.warning("no frames on %s for %.1f s (last at t=%.3f s)", self.frames_key, self.stale_s,
                            self._last_source_s)
                try:
                    self._publish_events(self.core.stale(self._last_source_s))
                except Exception as e:
                    self.c["process_errors"] += 1
                    self.rlog.warning("stale", "core.stale failed: %r", e)
            if now >= self._next_status:
                self._publish_status()
                # on schedule without drift; after a stall (the next one already due), restart the schedule
                # a period from now: one status for the stall, never a second one straight after it
                nxt = self._next_status + self.status_period_s
                self._next_status = nxt if nxt > now else now + self.status_period_s
            return max(0.0, self._next_status - self.clock())

    def _publish_status(self) -> None:
        if self._last_frame_wall is None:
            return  # nothing known yet: a status of no input would only look like one
        try:
            snap = self.core.status()
            self._status_seq += 1
            msg = wire.status_message(snap, self.rig_id, self._status_seq, valid=not self.stale)
            self.status_pub.put(msg)
        except Exception as e:
            self.c["publish_errors"] += 1
            self.rlog.warning("status", "status not published: %r", e)
            return
        self.c["statuses"] += 1
        if self.capture is not None:
            self._capture(Item(msg.header.source_time_s, self.status_key, msg, msg.header.wall_time_ns))

    def finish(self) -> None:
        """At stop: the open incident is written as it is (cut short)."""
        with self._lock:
            if self.capture is not None:
                for inc in self.capture.flush():
                    self._submit(inc)


# ---------------------------------------------------------------------------------------------


def configure(parser: argparse.ArgumentParser) -> None:
    add_rig_arg(parser)
    parser.add_argument("--rig-id", default=None,
                        help="monitor this rig id instead of the YAML's (e.g. a replay: <id>-replay)")
    parser.add_argument("--status-hz", type=float, default=DEFAULT_STATUS_HZ,
                        help=f"MonitorStatus rate, >= 20 Hz (default {DEFAULT_STATUS_HZ:g})")
    parser.add_argument("--stale-s", type=float, default=None,
                        help="no frames for this long (wall s) raises STALE_INPUT (default: the monitor settings' "
                             "stale_after_s)")
    parser.add_argument("--incident-dir", default="recordings/incidents", metavar="DIR",
                        help="where incident files go (default ./recordings/incidents)")
    parser.add_argument("--no-incidents", action="store_true", help="write no incident files")
    parser.add_argument("--incident-pre-s", type=float, default=None,
                        help="seconds before a contact event in its incident file (default: the rig file's "
                             f"monitor.incident_pre_s, {DEFAULT_PRE_S:g} if it has none)")
    parser.add_argument("--incident-post-s", type=float, default=None,
                        help=f"seconds after it (default: monitor.incident_post_s, {DEFAULT_POST_S:g})")
    parser.add_argument("--duration-s", type=float, default=None, help="stop after this wall time (s)")
    g = parser.add_argument_group("replay", "run the core over a recording offline instead of serving the bus")
    g.add_argument("--replay", metavar="FILE", help="MCAP recording whose frames to run the core over")
    g.add_argument("--json", action="store_true", help="with --replay: print one JSON object")
    add_zenoh_args(parser)


def incident_span_s(rig: Rig, pre_s: float | None = None, post_s: float | None = None) -> tuple[float, float]:
    """Seconds an incident file holds before and after its contact event: the command line's, else the rig
    file's monitor.incident_pre_s / incident_post_s."""
    from monitor.settings import MonitorSettings

    s = MonitorSettings.from_rig(rig)
    return (s.incident_pre_s if pre_s is None else pre_s, s.incident_post_s if post_s is None else post_s)


def run(args: argparse.Namespace) -> int:
    if args.replay:
        from monitor import replay_cli

        return replay_cli.run(args)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.json:
        raise SystemExit("ambguard monitor: --json goes with --replay FILE")
    if not args.status_hz >= 20.0:
        raise SystemExit(f"ambguard monitor: --status-hz must be >= 20 (the bus registry's status rate), "
                         f"got {args.status_hz}")
    if args.stale_s is not None and not args.stale_s > 0:
        raise SystemExit(f"ambguard monitor: --stale-s must be > 0, got {args.stale_s}")
    if not all(v is None or v >= 0 for v in (args.incident_pre_s, args.incident_post_s)):
        raise SystemExit("ambguard monitor: --incident-pre-s and --incident-post-s must be >= 0")
    rig = load_rig(args.rig)
    pre_s, post_s = incident_span_s(rig, args.incident_pre_s, args.incident_post_s)
    rig_id = keys.validate_name(args.rig_id or rig.rig_id)
    core = make_core(rig)
    log.info("core kernel ready in %.1f s", warm_up(rig))  # before the liveliness token says the node is up
    stale_s = args.stale_s if args.stale_s is not None else default_stale_s(rig)
    from daq.simrecord import embedded_for

    with session_from_args(args) as session:
        svc = Service(session, rig_id, SERVICE)
        svc.install_signal_handlers()
        writer = None if args.no_incidents else IncidentWriter(Path(args.incident_dir), embedded_for(rig, rig_id))
        capture = None if args.no_incidents else IncidentCapture(pre_s, post_s)
        with svc:
            node = MonitorNode(svc, core, status_hz=args.status_hz, stale_s=stale_s, capture=capture,
                               incidents=writer)
            print(f"monitor: {keys.frames(rig_id)} -> {keys.status(rig_id)}, {keys.events(rig_id)}", flush=True)
            svc.ready()
            serve(svc, node, args.duration_s)
        node.finish()
        if writer is not None:
            writer.close()
        print(f"monitor: counters {node.counters()}", flush=True)
    return 0


def serve(svc: Service, node: MonitorNode, duration_s: float | None = None) -> None:
    """The owner's loop: the node's timer until stop (signal, request_stop) or `duration_s`."""
    deadline = None if duration_s is None else time.monotonic() + duration_s
    while not svc.stop_event.is_set():
        if deadline is not None and time.monotonic() >= deadline:
            break
        svc.stop_event.wait(min(node.tick(), 0.05))
