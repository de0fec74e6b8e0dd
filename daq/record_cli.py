"""`ambguard record`: the recorder process. Subscribes to every recorded topic of a rig, decodes
strictly, writes the original payloads to rotating MCAP files (daq.recording), publishes Health.

Its own process so that a failure of daq never stops the recording and vice versa. Each recorded
topic arrives in a Zenoh ring channel: Zenoh fills it without Python, so nothing the recorder does
holds up a network thread or makes it wait for the GIL (a slow subscriber must never slow a producer:
the data topics DROP under congestion by design, DESIGN.md). One writer thread takes the samples off
the rings, decodes them strictly and owns the MCAP file. It must keep up: a ring that overflows drops
its oldest samples, which the sequence tracking counts as gaps (counters `gaps`, and `ambguard info` on
the file). A write failure (full disk, unwritable folder) stops the recorder with exit status 3 and a
message on stderr: silence would lose data unnoticed.
"""

from __future__ import annotations

import argparse
import logging
import queue
import sys
import threading
import time
from pathlib import Path

import zenoh

from bus import ambguard_pb2 as pb
from bus import codec, keys, registry
from bus.service import Service, ask, config_key, stop_on_signals
from bus.session import add_zenoh_args, session_from_args
from bus.subscriber import RateLimitedLogger, SequenceTracker
from daq.calibration import Calibration
from daq.recording import Embedded, RecorderError, RotatingRecorder
from rigconfig import ConfigError, Rig, add_rig_arg, load_rig, parse_rig, rig_text

log = logging.getLogger("daq.record")
SERVICE = "record"
EXIT_WRITE_FAILED = 3
RESTART_EVENT_GAP_NS = 5_000_000_000  # one restart event per producer within 5 s (its raw, truth, health)


def recorded_subscriptions(rig_id: str) -> list[tuple[str, type]]:
    """(key expression, message type) of every topic the registry marks recorded."""
    subs = [(t.key(rig_id), t.msg_type) for t in registry.TOPICS.values() if t.recorded]
    if registry.HEALTH_TOPIC.recorded:
        subs.append((registry.HEALTH_TOPIC.key(rig_id), pb.Health))
    return subs


class Recorder:
    """Bus -> one ring channel per recorded topic -> writer thread -> RotatingRecorder. Counters for
    Health. `q` takes (key, message type, payload, log time ns) handed in besides the bus (tests, tools);
    `queue_overflows` counts what it refused when full."""

    RING_CAPACITY = 8192  # samples per topic: ~5 s of raw at 15x real time (daq's frames, truth alike)
    BATCH = 64            # samples taken off one ring before the next ring's turn
    # The writer's nap when every ring is empty. Each wake-up polls every ring (a GIL hand-over and a context
    # switch each time): at 2 ms, three writers' polling cost more than the recording itself. 10 ms holds ~150
    # samples per ring at 15x real time (RING_CAPACITY: 8192); a message's log time is when it is taken off
    # its ring, so it lags its arrival by up to this nap.
    IDLE_S = 0.010
    DRAIN_LIMIT_S = 10.0  # on stop: what is still arriving after this long is not waited for

    def __init__(self, session: zenoh.Session, rig_id: str, writer: RotatingRecorder, *,
                 queue_capacity: int = 20_000, events=None, ring_capacity: int = RING_CAPACITY):
        self.session = session
        self.rig_id = rig_id
        self.writer = writer
        self.events = events  # Publisher of Event: producer restarts are announced (and so recorded)
        self.q: queue.Queue = queue.Queue(queue_capacity)
        self.ring_capacity = ring_capacity
        # gaps: sequence numbers never seen, in gap_events runs (a ring overflowing loses thousands in a
        # row, a publisher's or router's Zenoh queue tens); idle_ms: the writer's naps, all rings empty
        self.counters = {"received": 0, "written": 0, "decode_errors": 0, "queue_overflows": 0,
                         "gaps": 0, "gap_events": 0, "producer_restarts": 0, "restart_silence_ms": 0, "idle_ms": 0}
        self.sequences = SequenceTracker()
        self._last_ns: dict[str, int] = {}          # stream -> log time of its last message
        self._restart_event_ns: dict[str, int] = {}  # producer -> log time of its last restart event
        self._event_seq = 0
        self._idle_s = 0.0
        self.error: RecorderError | None = None
        self.rlog = RateLimitedLogger(log)
        self._subs = []
        self._rings: list[tuple] = []  # (ring handler, message type, key unless a wildcard)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="record-writer", daemon=True)

    def start(self) -> None:
        for key, mt in recorded_subscriptions(self.rig_id):
            sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(self.ring_capacity))
            self._subs.append(sub)
            self._rings.append((sub.handler, mt, None if "*" in key else key))
        self._thread.start()

    def put(self, key: str, msg_type: type, payload: bytes, log_time_ns: int) -> None:
        """Hand in one payload besides the bus."""
        try:
            self.q.put_nowait((key, msg_type, payload, log_time_ns))
        except queue.Full:
            self.counters["queue_overflows"] += 1

    def _take(self) -> int:
        """One turn over the rings (at most BATCH samples each) and the queue; how many were recorded."""
        n = 0
        for ring, mt, key in self._rings:
            for _ in range(self.BATCH):
                try:
                    sample = ring.try_recv()
                except zenoh.ZError:  # the ring is gone (undeclared): nothing more comes
                    break
                if sample is None:
                    break
                self._record(key or str(sample.key_expr), mt, sample.payload.to_bytes(), time.time_ns())
                n += 1
        while n < self.BATCH:
            try:
                key, mt, payload, t_ns = self.q.get_nowait()
            except queue.Empty:
                break
            self._record(key, mt, payload, t_ns)
            n += 1
        return n

    def _run(self) -> None:
        try:
            deadline = None
            while True:
                n = self._take()
                if self._stop.is_set():  # stop(): until a turn finds nothing (or the producers go on)
                    deadline = deadline or time.monotonic() + self.DRAIN_LIMIT_S
                    if not n or time.monotonic() >= deadline:
                        break
                self.writer.tick()
                if not n:
                    t = time.monotonic()
                    time.sleep(self.IDLE_S)
                    self._idle_s += time.monotonic() - t
                    self.counters["idle_ms"] = int(self._idle_s * 1000)
        except RecorderError as e:
            self.error = e
            log.critical("recorder stopped: %s", e)
        except Exception as e:  # a bug must not end the recording silently with exit status 0
            self.error = RecorderError(f"writer failed: {e!r}")
            log.critical("recorder stopped: writer failed", exc_info=True)

    def _record(self, key: str, mt: type, payload: bytes, t_ns: int) -> None:
        self.counters["received"] += 1
        try:
            msg = codec.decode(mt, payload, rig_id=self.rig_id)
        except codec.DecodeError as e:
            self.counters["decode_errors"] += 1
            self.rlog.warning(f"decode:{key}", "not recorded, decode error on %s: %s", key, e)
            return
        except Exception as e:  # a decoder bug on a hostile payload: not recorded, counted; the recording goes on
            self.counters["decode_errors"] += 1
            self.rlog.log(logging.ERROR, f"decoder:{key}", "not recorded, decoder failed on %s: %r", key, e)
            return
        h = msg.header
        stream = f"{key}|{h.producer}"
        expected = self.sequences.expected.get(stream)
        missing = self.sequences.update(stream, h.sequence)
        if missing:
            self.counters["gaps"] += missing
            self.counters["gap_events"] += 1
        if expected is not None and h.sequence < expected - 1:
            self._restarted(key, h, expected - 1, (t_ns - self._last_ns.get(stream, t_ns)) / 1e9, t_ns)
        if len(self._last_ns) > 4096:  # a peer inventing producers must not grow memory
            self._last_ns.clear()
        self._last_ns[stream] = t_ns
        self.writer.write(key, msg, payload, t_ns)
        self.counters["written"] += 1

    def _restarted(self, key: str, h, last_seq: int, silent_s: float, t_ns: int) -> None:
        """A producer started its sequence over: what it lost is measured by the clock (the time
        without data on that stream), counted, and announced once per producer restart as a
        SEQUENCE_GAP event, which the recorder then records like any other."""
        self.counters["producer_restarts"] += 1
        self.counters["restart_silence_ms"] += max(0, int(silent_s * 1000))
        text = (f"{h.producer} restarted on {key}: sequence {last_seq} -> {h.sequence} "
                f"after {silent_s:.3f} s without data")
        self.rlog.warning(f"restart:{h.producer}", "%s", text)
        last = self._restart_event_ns.get(h.producer)
        if self.events is None or (last is not None and t_ns - last < RESTART_EVENT_GAP_NS):
            return  # raw, truth and health of one restart: one event
        self._restart_event_ns[h.producer] = t_ns
        self._event_seq += 1
        try:
            self.events.put(pb.Event(header=codec.make_header(self.rig_id, self._event_seq, h.source_time_s, SERVICE),
                                     kind=pb.EVENT_KIND_SEQUENCE_GAP, severity=pb.SEVERITY_WARNING, text=text,
                                     value=silent_s, unit="s"))
        except Exception as e:  # the recording goes on without the announcement
            self.rlog.warning("restart-event", "restart event not sent: %r", e)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self, reason: str = "stopped") -> None:
        """Drain the rings and the queue into the file, undeclare the inputs, finish the file (renamed
        to .mcap). A ring is emptied before it is undeclared: undeclaring drops what it holds."""
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(30.0)
        for s in self._subs:
            try:
                s.undeclare()
            except zenoh.ZError:
                pass
        if self._thread.is_alive():
            # Still draining: finishing the file from this thread would race the writer (the MCAP
            # writer is single-threaded). The file stays `.mcap.active`, salvageable by `recover`.
            self.error = RecorderError("writer still draining after 30 s; file left unfinished "
                                       f"({self.writer.current.path if self.writer.current else '?'})")
            return
        if self.error is None:
            try:
                self.writer.close(reason)
            except RecorderError as e:
                self.error = e


ALL_RIGS = "*"
DISCOVERY_KEY = f"{keys.ROOT}/*/health/*/stats"  # every service's Health: a rig appears with its first service
CONFIG_RETRY_S = 2.0  # a rig whose file is not known yet: asked again this often


def parse_rig_ids(text: str | None) -> list[str] | None:
    """--rig-id: None (the rig file's id), one id, a comma-separated list, or '*' (every rig: returns [])."""
    if text is None:
        return None
    if text.strip() == ALL_RIGS:
        return []
    ids = [t.strip() for t in text.split(",")]
    for t in ids:
        keys.validate_name(t)
    if len(set(ids)) != len(ids):
        raise ValueError(f"--rig-id lists a rig twice: {text!r}")
    return ids


class RigFiles:
    """Where a rig's YAML comes from, for the file set of each rig recorded: the --rig file (its own id, or the
    one id given), else `<rig-dir>/<id>.yaml`, else the rig's daq, asked on the bus (`config_key(id, "rig")`)."""

    def __init__(self, session: zenoh.Session, rig: Rig, rig_dir: Path | None, single_id: str | None = None):
        self.session = session
        self.rig = rig
        self.rig_dir = rig_dir
        self.single_id = single_id
        self._asked: dict[str, float] = {}

    def find(self, rig_id: str, now_s: float) -> Rig | None:
        if rig_id in (self.rig.rig_id, self.single_id):
            return self.rig
        if self.rig_dir is not None and (self.rig_dir / f"{rig_id}.yaml").exists():
            rig = load_rig(self.rig_dir / f"{rig_id}.yaml")
            if rig.rig_id != rig_id:
                raise ConfigError(rig.source_file, "rig_id", f"is {rig.rig_id!r}, but the file is named for {rig_id!r}")
            return rig
        if now_s - self._asked.get(rig_id, -CONFIG_RETRY_S) < CONFIG_RETRY_S:
            return None
        self._asked[rig_id] = now_s
        for a in ask(self.session, config_key(rig_id, "rig"), timeout_s=1.0):
            if a.error is None and a.payload:
                return parse_rig(a.payload.decode("utf-8"), f"{a.key} (asked of daq)")
        log.warning("no rig file for %s yet (not %s, none in --rig-dir, its daq did not answer); asking again in %g s",
                    rig_id, self.rig.rig_id, CONFIG_RETRY_S)
        return None


class RigRecording:
    """One rig's recording: its Service (token, Health under its rig id), Recorder and file set."""

    def __init__(self, session: zenoh.Session, rig_id: str, rig: Rig, args: argparse.Namespace):
        embedded = Embedded(rig_id, rig.kind, rig_text(rig), Calibration.from_rig(rig).to_json())
        self.writer = RotatingRecorder(
            Path(args.out), embedded, rotate_bytes=int(args.rotate_mb * 2**20), rotate_s=args.rotate_s,
            flush_interval_s=args.flush_s,
            max_total_bytes=None if args.retain_gb is None else int(args.retain_gb * 2**30),
            max_age_s=None if args.retain_days is None else args.retain_days * 86400.0)
        self.rig_id = rig_id
        self.svc = Service(session, rig_id, SERVICE)
        self.rec = Recorder(session, rig_id, self.writer, events=self.svc.publisher(keys.events(rig_id), pb.Event))
        self.svc.add_counter_source(lambda: dict(self.rec.counters), replace_subscribers=True)

    def start(self) -> None:
        self.svc.start()
        self.rec.start()
        self.svc.ready()
        print(f"recording {self.rig_id} into {self.writer.run_dir}", flush=True)

    def stop(self) -> None:
        self.rec.stop("stopped")
        self.svc.stop()


def configure(parser: argparse.ArgumentParser) -> None:
    add_rig_arg(parser)
    parser.add_argument("--rig-id", default=None,
                        help="record this rig id instead of the YAML's (e.g. a replay: <id>-replay); a comma-separated "
                             "list of rig ids; or '*', every rig on the bus, each from its first service's Health on. "
                             "Each rig gets its own run folder and files, with its own rig file embedded")
    parser.add_argument("--rig-dir", default=None, metavar="DIR",
                        help="with a list or '*': the rig files, named <rig id>.yaml (else each rig's daq is asked "
                             "for its file on the bus)")
    parser.add_argument("-o", "--out", default="recordings", metavar="DIR",
                        help="root folder; each run gets its own folder in it (default: ./recordings)")
    parser.add_argument("--rotate-mb", type=float, default=256.0, help="start a new file after this size (MB)")
    parser.add_argument("--rotate-s", type=float, default=600.0, help="start a new file after this time (s)")
    parser.add_argument("--flush-s", type=float, default=0.5,
                        help="close a chunk and fsync at least this often (s); bounds the loss on a kill")
    parser.add_argument("--retain-gb", type=float, default=None,
                        help="delete the oldest files beyond this total (GB), never one holding contact")
    parser.add_argument("--retain-days", type=float, default=None,
                        help="delete files older than this (days), never one holding contact")
    parser.add_argument("--duration-s", type=float, default=None, help="stop after this time (s)")
    add_zenoh_args(parser)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    rig = load_rig(args.rig)
    try:
        ids = parse_rig_ids(args.rig_id)
    except ValueError as e:
        print(f"ambguard record: {e}", file=sys.stderr)
        return 2
    if not 0 < args.flush_s <= 1.0:
        print("ambguard record: --flush-s must be in (0, 1] s (at most one second may be lost)", file=sys.stderr)
        return 2
    single = ids is None or len(ids) == 1
    wanted = [rig.rig_id] if ids is None else ids  # [] = every rig on the bus
    rig_dir = Path(args.rig_dir) if args.rig_dir else None
    with session_from_args(args, holds_samples=True) as session:
        files = RigFiles(session, rig, rig_dir, single_id=wanted[0] if single else None)
        stop = threading.Event()
        stop_on_signals(stop, name="stop:record")
        seen: set[str] = set(wanted)
        seen_lock = threading.Lock()
        discovery = None
        if not wanted:
            def on_health(sample: zenoh.Sample) -> None:
                parts = str(sample.key_expr).split("/")
                if len(parts) == 5:
                    with seen_lock:
                        seen.add(parts[1])
            discovery = session.declare_subscriber(DISCOVERY_KEY, on_health)
        recordings: dict[str, RigRecording] = {}
        failed: str | None = None
        deadline = None if args.duration_s is None else time.monotonic() + args.duration_s
        try:
            while True:
                with seen_lock:
                    pending = sorted(seen - set(recordings))
                for rig_id in pending:
                    try:
                        keys.validate_name(rig_id)
                        found = files.find(rig_id, time.monotonic())
                    except (ValueError, ConfigError) as e:
                        log.error("rig %s not recorded: %s", rig_id, e)
                        with seen_lock:
                            seen.discard(rig_id)
                        continue
                    if found is None:
                        continue
                    try:
                        r = RigRecording(session, rig_id, found, args)
                    except RecorderError as e:
                        failed = str(e)
                        break
                    r.start()
                    recordings[rig_id] = r
                if failed or stop.wait(0.2):
                    break
                dead = [r for r in recordings.values() if not r.rec.alive]
                if dead or (deadline is not None and time.monotonic() >= deadline):
                    break
        finally:
            if discovery is not None:
                discovery.undeclare()
            for r in recordings.values():
                r.stop()
    if failed:
        print(f"ambguard record: {failed}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    errors = [(r.rig_id, r.rec.error) for r in recordings.values() if r.rec.error is not None]
    for rig_id, err in errors:
        print(f"ambguard record: FAILED: {rig_id}: {err}" if not single else f"ambguard record: FAILED: {err}",
              file=sys.stderr)
    for r in recordings.values():
        print(f"recorded {r.rec.counters['written']} messages into {len(r.writer.finished)} file(s) in "
              f"{r.writer.run_dir}", flush=True)
    return EXIT_WRITE_FAILED if errors else 0
