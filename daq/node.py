"""`ambguard daq`: the thin node around daq.calibration — one source (bus, UDP or MCAP replay) in,
calibrated FrameBlocks and Health out (plus, for a replay, the raw and truth blocks re-keyed to the
replay rig id so that a replay never mixes with live data)."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path

import zenoh

from bus import ambguard_pb2 as pb
from bus import codec, keys
from bus.service import Service, config_key
from bus.session import add_zenoh_args, session_from_args
from bus.subscriber import RateLimitedLogger
from daq import recording
from daq.calibration import Calibration, CheckLimits, DaqCore, Frame, warm_up
from daq.reorder import ReorderWindow, Resync
from daq.sources import ReplaySource, Source, UdpSource
from rigconfig import Rig, add_rig_arg, load_rig, parse_rig, rig_text

log = logging.getLogger("daq.node")
SERVICE = "daq"
U64_MAX = 2**64 - 1  # FrameBlock gap fields are uint64: a count beyond saturates, never overflows
EXIT_DAMAGED_REPLAY = 1  # a replay of a damaged recording ran, but not all of it
EVENT_MIN_INTERVAL_S = 1.0  # resync events at most this often; the ones held back are counted in the next


def frame_message(rig_id: str, f: Frame, channels, *, raw_valid: bool = True) -> pb.FrameBlock:
    """The FrameBlock of a calibrated block. Its header carries the raw block's sequence number, so
    that loss upstream stays visible downstream and a replay reproduces the live frames exactly."""
    return codec.frame_block(
        codec.make_header(rig_id, f.sequence, f.source_time_s, SERVICE, valid=f.valid and raw_valid),
        f.sample_rate_hz, f.data, channels, channel_faults=f.channel_faults.tolist(),
        gap_before=min(f.gap_before, U64_MAX), gaps_total=min(f.gaps_total, U64_MAX), raw_sequence=f.sequence)


def frame_payload(rig_id: str, f: Frame, channels: tuple[codec.Channel, ...], *, raw_valid: bool = True) -> bytes:
    """`codec.encode(frame_message(...))` without building the message (codec.encode_block): the same
    bytes. `channels` a tuple, the same one each time (the codec knows it valid by identity)."""
    return codec.encode_block(
        pb.FrameBlock, codec.make_header(rig_id, f.sequence, f.source_time_s, SERVICE, valid=f.valid and raw_valid),
        f.sample_rate_hz, f.data, channels, channel_faults=f.channel_faults.tolist(),
        gap_before=min(f.gap_before, U64_MAX), gaps_total=min(f.gaps_total, U64_MAX), raw_sequence=f.sequence)


class BusIntake(Source):
    """The rig's raw stream on the bus (`ambguard/<rig>/raw`), as BusSource, read as payloads: each one
    decoded by `codec.decode_block` (no protobuf message built) and handed on as (Block, samples,
    lossless). Zenoh passes the samples over in a bounded FIFO that holds its receiving thread while
    full: a producer that publishes losslessly (congestion control BLOCK: the simulated rig at --pace
    max, a replay) is slowed to daq's pace instead of losing blocks here (`lossless` then is true, and
    daq's frames of it are lossless too); one that DROPs under congestion (a real rig's adapter) loses
    what the router cannot deliver, seen as sequence gaps. Counters as BusSource's."""

    name = "bus"
    CAPACITY = 256  # blocks: ~2.5 s at the rig's rate, 0.2 s at --pace max

    def __init__(self, session: zenoh.Session, rig_id: str, capacity: int = CAPACITY):
        self.session = session
        self.rig_id = rig_id
        self.capacity = capacity
        self.received = 0
        self.decoded = 0
        self.decode_errors = 0
        self.handler_errors = 0
        self.rlog = RateLimitedLogger(log)

    def run(self, emit, stop: threading.Event) -> None:
        sub = self.session.declare_subscriber(keys.raw(self.rig_id), zenoh.handlers.FifoChannel(self.capacity))
        worker = threading.Thread(target=self._drain, args=(sub.handler.recv, emit), name="daq:raw", daemon=True)
        worker.start()
        try:
            stop.wait()
        finally:
            try:
                sub.undeclare()  # ends recv() in the worker once the FIFO is empty
            except zenoh.ZError:
                pass
            worker.join(5.0)

    def _drain(self, recv, emit) -> None:
        block_cc = zenoh.CongestionControl.BLOCK
        while True:
            try:
                sample = recv()
            except zenoh.ZError:
                return
            self.received += 1
            try:
                block, data = codec.decode_block(pb.RawBlock, sample.payload.to_bytes(), rig_id=self.rig_id)
            except codec.DecodeError as e:
                self.decode_errors += 1
                self.rlog.warning("decode", "decode error on raw: %s (total %d)", e, self.decode_errors)
                continue
            self.decoded += 1
            try:
                emit(block, data, sample.congestion_control == block_cc)
            except Exception as e:  # a handler bug must not end the intake; it is counted
                self.handler_errors += 1
                self.rlog.log(logging.ERROR, "handler", "handler failed on raw: %r (total %d)", e, self.handler_errors)

    def counters(self) -> dict[str, int]:
        return {"raw_received": self.received, "raw_decoded": self.decoded, "raw_decode_errors": self.decode_errors,
                "raw_handler_errors": self.handler_errors}


class DaqNode:
    """Source -> DaqCore -> FrameBlock publisher. `on_raw` runs in the source's thread."""

    def __init__(self, svc: Service, cal: Calibration, source: Source, *,
                 limits: CheckLimits | None = None, republish_raw: bool = False, lossless: bool = False):
        self.svc = svc
        self.rig_id = svc.rig_id
        self.cal = cal
        self.source = source
        self.core = DaqCore(cal, limits or CheckLimits())
        self.channels = cal.frame_channels
        # A live source must never be held up by a slow subscriber (DROP, loss shows as gaps); a finite
        # source (a replay) has no deadline, and losing recorded data is worse than slowing down.
        qos = {"drop_when_congested": False} if lossless else {}
        self.frames = svc.publisher(keys.frames(self.rig_id), pb.FrameBlock, **qos)
        self._frames_lossless = self.frames if lossless else None  # for blocks that came losslessly (BusIntake)
        self.raw_out = svc.publisher(keys.raw(self.rig_id), pb.RawBlock, **qos) if republish_raw else None
        self.truth_out = svc.publisher(keys.truth(self.rig_id), pb.TruthBlock, **qos) if republish_raw else None
        self.events = svc.publisher(keys.events(self.rig_id), pb.Event)
        self.published = 0
        self.invalid_frames = 0
        self.process_errors = 0
        self.resyncs = 0
        self._event_seq = 0
        self._last_event_s: float | None = None
        self._events_held = 0
        self.clock = time.monotonic
        self.rlog = RateLimitedLogger(log)
        svc.add_counter_source(self.counters, replace_subscribers=True)  # Health reports the node's counters
        if isinstance(source, UdpSource):
            source.on_resync = self.on_resync

    def counters(self) -> dict[str, int]:
        c = {"blocks": self.core.blocks, "frames": self.published, "invalid_frames": self.invalid_frames,
             "gaps": self.core.gaps_total, "sequence_resets": sum(self.core.sequences.resets.values()),
             "process_errors": self.process_errors, "sequence_resyncs": self.resyncs, **self.source.counters()}
        c.update({f"fault:{k}": v for k, v in self.core.fault_blocks.items()})
        return c

    def on_raw(self, raw: pb.RawBlock) -> None:
        """One raw block as a protobuf message (UDP, replay, BusSource)."""
        try:
            h = raw.header
            f = self.core.process(h.sequence, h.source_time_s, raw.sample_rate_hz, tuple(raw.channel_names),
                                  codec.block_array(raw))
            payload = frame_payload(self.rig_id, f, self.channels, raw_valid=h.valid)
            if self.raw_out is not None:
                self.raw_out.put(raw)
            self.frames.put_encoded(payload)
        except Exception as e:  # a block we cannot turn into a frame is counted; it must not end
            # the UDP or replay source thread (daq would stop, with exit status 0)
            self.process_errors += 1
            self.rlog.warning("process", "block %s not processed: %r (total %d)", raw.header.sequence, e,
                              self.process_errors)
            return
        self.published += 1
        self.invalid_frames += not (f.valid and h.valid)

    def on_block(self, raw: codec.Block, data, lossless: bool = False) -> None:
        """One raw block as `codec.decode_block` gives it (BusIntake): the same frame as `on_raw`, with
        no protobuf message built on the way. A block that came losslessly (its producer blocks rather
        than drop) gives a lossless frame."""
        try:
            h = raw.header
            f = self.core.process(h.sequence, h.source_time_s, raw.sample_rate_hz, raw.channel_names, data)
            payload = frame_payload(self.rig_id, f, self.channels, raw_valid=h.valid)
            if self.raw_out is not None:
                self.raw_out.put(raw.message())
            self._frames_for(lossless).put_encoded(payload)
        except Exception as e:  # counted, as on_raw
            self.process_errors += 1
            self.rlog.warning("process", "block %s not processed: %r (total %d)", raw.header.sequence, e,
                              self.process_errors)
            return
        self.published += 1
        self.invalid_frames += not (f.valid and h.valid)

    def _frames_for(self, lossless: bool):
        if not lossless:
            return self.frames
        if self._frames_lossless is None:
            self._frames_lossless = self.svc.publisher(keys.frames(self.rig_id), pb.FrameBlock,
                                                       drop_when_congested=False, latest=False)
        return self._frames_lossless

    def on_resync(self, r: Resync, source_time_s: float) -> None:
        """The source left its sequence track (controller restart or renumbering): the frames
        after it are no gap, and the jump is an event (rate-limited: a flapping sender must not
        flood the event topic)."""
        self.core.sequences.expected.pop("raw", None)
        self.resyncs += 1
        now = self.clock()
        if self._last_event_s is not None and now - self._last_event_s < EVENT_MIN_INTERVAL_S:
            self._events_held += 1
            return
        self._last_event_s = now
        held, self._events_held = self._events_held, 0
        what = "controller restart" if r.restart else "sequence jump"
        text = (f"{what}: raw sequence resynchronised from {r.expected} to {r.adopted}"
                + (f" ({held} more since the last event)" if held else ""))
        self._event_seq += 1
        try:
            self.events.put(pb.Event(
                header=codec.make_header(self.rig_id, self._event_seq, source_time_s, SERVICE),
                kind=pb.EVENT_KIND_SEQUENCE_GAP, severity=pb.SEVERITY_WARNING, text=text,
                value=float(r.distance), unit="frames"))
        except Exception as e:  # an event we cannot send must not stop the frames
            self.rlog.warning("event", "resync event not sent: %r", e)

    def on_truth(self, msg: pb.TruthBlock) -> None:
        if self.truth_out is not None:
            self.truth_out.put(msg)

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """For a finite source: give subscribers up to `timeout_s` to appear on frames (and on the
        re-keyed raw stream of a replay) before the first block, so a short replay is not lost to
        route set-up. Zenoh's matching status says when a subscriber is there."""
        pubs = [p for p in (self.frames, self.raw_out) if p is not None]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(p.matching for p in pubs):
                time.sleep(0.1)  # matching is declared slightly before the route carries data
                return True
            time.sleep(0.02)
        return False


def parse_speed(text: str) -> float | None:
    if text == "max":
        return None
    v = float(text.rstrip("xX"))
    if not v > 0:
        raise argparse.ArgumentTypeError(f"speed must be > 0 or 'max', got {text!r}")
    return v


def configure(parser: argparse.ArgumentParser) -> None:
    add_rig_arg(parser)
    parser.add_argument("--source", choices=("bus", "udp", "replay"), default="bus",
                        help="bus: the rig's raw stream; udp: frames from a real controller; "
                             "replay: an MCAP recording (default: bus)")
    parser.add_argument("--udp-bind", type=parse_bind, default="127.0.0.1:47100", metavar="HOST:PORT",
                        help="where UDP frames arrive (default 127.0.0.1:47100)")
    parser.add_argument("--reorder-depth", type=int, default=8, help="UDP reorder window, frames")
    parser.add_argument("--reorder-wait-s", type=float, default=0.05,
                        help="longest a UDP frame waits for a missing predecessor (s)")
    parser.add_argument("--replay", metavar="PATH",
                        help="MCAP recording to replay (with --source replay): a file, or a run folder of rotated files")
    parser.add_argument("--speed", type=parse_speed, default=1.0, metavar="1|N|max",
                        help="replay pace: 1 (real time), N times faster, or max")
    parser.add_argument("--as", dest="as_rig", metavar="RIG_ID", default=None,
                        help="rig id to publish a replay under (default: the recorded id + '-replay')")
    parser.add_argument("--wait-subscribers-s", type=float, default=2.0,
                        help="replay: wait up to this long for a frames subscriber before starting")
    parser.add_argument("--stuck-window", type=int, default=CheckLimits.stuck_window_samples,
                        help="samples without change that flag a probe as stuck")
    add_zenoh_args(parser)


def _replay_rig(args) -> tuple[Rig, str]:
    if not Path(args.replay).exists():
        raise SystemExit(f"ambguard daq: {args.replay}: no such recording")
    from daq import mcapread

    try:  # a run folder's files each embed the same rig: the first one's says it
        info, rig_yaml = recording.embedded_of(mcapread.recording_files(args.replay)[0])
    except (recording.NotARecording, mcapread.RecordingError) as e:
        raise SystemExit(f"ambguard daq: {e}") from None
    if args.rig is not None:
        rig = load_rig(args.rig)
    elif rig_yaml is not None:
        rig = parse_rig(rig_yaml, f"{args.replay} (embedded rig.yaml)")
    else:
        raise SystemExit(f"ambguard daq: {args.replay} embeds no rig.yaml; pass --rig")
    recorded = info.get("rig_id", rig.rig_id)
    return rig, keys.validate_name(args.as_rig or f"{recorded}-replay")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.source == "replay":
        if not args.replay:
            print("ambguard daq: --source replay needs --replay FILE|FOLDER", file=sys.stderr)
            return 2
        rig, rig_id = _replay_rig(args)
    else:
        rig = load_rig(args.rig)
        rig_id = rig.rig_id
    cal = Calibration.from_rig(rig)
    limits = CheckLimits(stuck_window_samples=args.stuck_window)
    log.info("calibration kernel ready in %.1f s", warm_up(cal, limits))  # before the node says it is up
    with session_from_args(args) as session:
        svc = Service(session, rig_id, SERVICE)
        svc.install_signal_handlers()
        # A newcomer (a recorder of many rigs, a view, `ambguard ask`) asks daq for the rig's file and calibration.
        svc.answer(config_key(rig_id, "rig"), rig_text(rig).encode("utf-8"), zenoh.Encoding.APPLICATION_YAML)
        svc.answer(config_key(rig_id, "calibration"), cal.to_json().encode("utf-8"), zenoh.Encoding.APPLICATION_JSON)
        source = _make_source(args, session, rig_id)
        replay = args.source == "replay"
        node = DaqNode(svc, cal, source, limits=limits, republish_raw=replay, lossless=replay)
        if isinstance(source, ReplaySource):
            source.on_truth = node.on_truth
        with svc:
            print(f"daq: {source.name} source -> {keys.frames(rig_id)}", flush=True)
            svc.ready()
            if source.finite:
                node.wait_for_subscribers(args.wait_subscribers_s)
            emit = node.on_block if isinstance(source, BusIntake) else node.on_raw
            worker = threading.Thread(target=source.run, args=(emit, svc.stop_event),
                                      name=f"daq:{source.name}", daemon=True)
            worker.start()
            while worker.is_alive() and not svc.stop_event.wait(0.1):
                pass
            svc.stop_event.set()
            worker.join(5.0)
        print(f"daq: {node.published} frames, {node.core.gaps_total} gaps, counters {node.counters()}",
              flush=True)
    if isinstance(source, ReplaySource) and source.damage:
        print(f"ambguard daq: warning: {args.replay} is damaged, replayed only what was readable "
              f"({source.replayed} raw blocks): {source.damage}; `ambguard recover` salvages it",
              file=sys.stderr)
        return EXIT_DAMAGED_REPLAY
    return 0


def parse_bind(text: str) -> tuple[str, int]:
    """'HOST:PORT' (or ':PORT', loopback) for --udp-bind."""
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}") from None
    if not 0 < p < 65536:
        raise argparse.ArgumentTypeError(f"port {p} outside 1..65535 in {text!r}")
    return host or "127.0.0.1", p


def _make_source(args, session: zenoh.Session, rig_id: str) -> Source:
    if args.source == "bus":
        return BusIntake(session, rig_id)
    if args.source == "udp":
        host, port = args.udp_bind
        return UdpSource(rig_id, host, port,
                         window=ReorderWindow(depth=args.reorder_depth, max_wait_s=args.reorder_wait_s))
    return ReplaySource(args.replay, rig_id, args.speed)
