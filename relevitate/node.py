"""`ambguard relevitate`: the thin node around the re-levitation supervisor.

In: the monitor's `MonitorStatus` on `ambguard/<rig>/status` and its `Event`s on `.../events` (decoded
back into monitor.api's StatusSnapshot and MonitorEvent), daq's frames on `.../frames` (the 1X tracker:
control-current phasors, phase, SMC replica), the controller's `CommandAck`s on `.../ack/controller`, and the
operator's mode switch on `.../cmd/relevitate` (a `ControllerCommand` with body `mode`; the ACL lets only the
operator identity put there).
Out: `ControllerCommand`s on `.../cmd/controller/relevitate` (its own command key, named by its issuer), the
supervisor's events on `.../events` (producer `relevitate`, one bus EventKind per supervisor kind), a `CommandAck`
on `.../ack/relevitate` for every mode command, Health like every service (its message names a mode other than
auto, and who set it).

The operator's switch: `ambguard relevitate --set-mode off|advise|auto [--reason TEXT]` puts a mode command and
waits for relevitate's ack (`set_mode_over_bus`). The mode holds until the next one; a restarted relevitate
starts in its `--mode`. Every mode change is a SUPERVISOR_STATE event whose text names who asked (the command's
issuer) and why (its reason); switched off or to advise while compensating, the compensation is cancelled
at once (CancelAll), not left to its TTL.

Clock: the supervisor runs on the controller's clock as the node last saw it (the latest status's
source time: frames may run ahead of it); a command's header carries that time (the controller's replay horizon). The wall
clock lives here only: when nothing arrives for `--stale-s`, the node steps the supervisor with the
controller time it would have reached, so the supervisor finds its status stale and cancels; and
every command carries the supervisor's TTL, so a killed node leaves nothing running at the controller.

Command ids on the wire get a suffix of this process (`relevitate-7.<run>`): the controller refuses a
repeated (issuer, id), and a restarted node's supervisor numbers its commands from 1 again.

Stopping (SIGTERM): once the service's stop event is set, a frame or status a subscriber still hands over is
counted (`left_at_stop`) and not handled (tracking a frame takes 2-8 ms; every command sent lapses by its TTL
at the controller anyway). After the session is closed the process leaves its heap to the OS (`gc.freeze`): the
interpreter's collections at exit (finalize_modules) took 0.2 s of CPU, and on the shared 2-core host under
load 1-19 s of wall time, which made a demo's relevitate outlast the launcher's 20 s stop timeout
(relevitate/METHODS.md, "Stopping").
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable

from bus import ambguard_pb2 as pb
from bus import codec, keys
from bus.registry import OPERATOR  # the bus identity whose grant alone puts on cmd/relevitate (ambguard/router.py)
from bus.service import Service
from bus.session import Publisher, add_zenoh_args, session_from_args
from bus.subscriber import RateLimitedLogger, Subscriber, escape
from monitor import api, wire
from relevitate.commands import Ack, PsscBody, SmcBody, to_proto
from relevitate.settings import METHODS, Settings
from relevitate.supervisor import COMPENSATING, EVENT_KINDS, HOLDING, Supervisor
from relevitate.tracker import SyncTracker
from rigconfig import Rig, add_rig_arg, load_rig

log = logging.getLogger("relevitate.node")
SERVICE = "relevitate"
PRODUCER = "relevitate"
MODES = ("auto", "advise", "off")
MODE_OF_WIRE = {pb.SUPERVISOR_MODE_AUTO: "auto", pb.SUPERVISOR_MODE_ADVISE: "advise", pb.SUPERVISOR_MODE_OFF: "off"}
WIRE_MODE = {v: k for k, v in MODE_OF_WIRE.items()}
DEFAULT_MODE_TIMEOUT_S = 5.0  # the operator's wait for relevitate's ack: a bus round trip, and a service starting
NOTE_CHARS = 120  # of an issuer or reason carried into an event or the health message (escaped, the rest counted)
DEFAULT_ACK_TIMEOUT_S = 0.3  # a command's ack crosses the bus and is judged at the next status (0.04 s); under the TTL
DEFAULT_STALE_S = 0.5  # wall seconds without input (status, frames) before the supervisor is told

# Every supervisor event kind is a bus EventKind of the same name (bus/ambguard.proto).
BUS_KINDS = {k: pb.EventKind.Value(f"EVENT_KIND_{k}") for k in EVENT_KINDS}

# ---------------------------------------------------------------------------------------------- decoding

_PLANE_DOUBLES = ("radius_m", "mean_radius_m", "amp_1x_m", "phase_1x_rad", "amp_2x_m", "phase_2x_rad", "u_m",
                  "v_m", "forward_ratio")
_PLANE_OPTIONAL = ("backward_share", "clearance_m", "free_u_m", "free_v_m", "distance_m", "detect_distance_m",
                   "detect_radius_m", "release_radius_m")
_PLANE_KIND = {pb.PLANE_KIND_SENSOR: "sensor", pb.PLANE_KIND_TDB: "tdb"}
_SPEED_SOURCE = {pb.SPEED_SOURCE_KEYPHASOR: "keyphasor", pb.SPEED_SOURCE_SPEED_CHANNEL: "speed_channel"}
_SEVERITY = {v: k for k, v in wire.SEVERITIES.items()}


def _suffix(enum, value: int, prefix: str) -> str:
    return enum.Name(value).removeprefix(prefix)


def plane_state(m: pb.PlaneStatus) -> api.PlaneState:
    """monitor.wire.plane_status inverted: a value the monitor did not know (its plane `valid` false, the
    value absent) comes back as NaN."""
    d = {}
    for name in _PLANE_DOUBLES:
        v = float(getattr(m, name))
        d[name] = v if (m.valid or v != 0.0) else math.nan
    for name in _PLANE_OPTIONAL:
        d[name] = float(getattr(m, name)) if m.HasField(name) else math.nan
    return api.PlaneState(plane=m.plane, kind=_PLANE_KIND.get(m.kind, "sensor"),
                          contact=_suffix(pb.ContactState, m.contact, "CONTACT_STATE_"),
                          mode=_suffix(pb.ContactMode, m.mode, "CONTACT_MODE_").lower(),
                          zone=_suffix(pb.IsoZone, m.zone, "ISO_ZONE_"), sensor_fault=bool(m.sensor_fault),
                          armed=bool(m.armed), **d)


def status_snapshot(m: pb.MonitorStatus) -> api.StatusSnapshot:
    """monitor.wire.status_message inverted (what the supervisor reads of it). A status the monitor
    marked invalid (input gone stale) comes back with `stale` set."""
    adv = None
    if m.HasField("advisory"):
        a = m.advisory
        band = (a.band_lo_hz, a.band_hi_hz) if (a.band_lo_hz or a.band_hi_hz) else None
        adv = api.Advisory(bool(a.in_bistable_band), band,
                           a.predicted_rub_force_n if a.HasField("predicted_rub_force_n") else None)
    kp = {}
    if m.HasField("keyphasor"):
        k = m.keyphasor
        kp = {n: int(getattr(k, n)) for n in ("edges", "doubled", "missing", "irregular", "lost")}
        kp.update(fault=bool(k.fault), locked=bool(k.locked))
    duty = {d.tdb: {"contact_events": d.contact_events, "contact_time_s": d.contact_time_s,
                    "whirl_cycles_in_contact": d.whirl_cycles_in_contact} for d in m.duty}
    return api.StatusSnapshot(time_s=m.header.source_time_s, speed_hz=m.speed_hz,
                              speed_source=_SPEED_SOURCE.get(m.speed_source, "keyphasor"),
                              planes=tuple(plane_state(p) for p in m.planes),
                              tdbs=tuple(plane_state(p) for p in m.tdbs),
                              contact=_suffix(pb.ContactState, m.contact, "CONTACT_STATE_"), advisory=adv,
                              active_alarms=tuple(m.active_alarms), duty=duty, keyphasor=kp,
                              stale=bool(m.stale) or not m.header.valid, sequence_gaps=m.sequence_gaps,
                              frames=m.frames)


def monitor_event(m: pb.Event) -> api.MonitorEvent | None:
    """A monitor Event back into a MonitorEvent; None for a kind the monitor does not raise."""
    kind = wire.KIND_NAMES.get(m.kind)
    if kind is None:
        return None
    return api.MonitorEvent(kind, _SEVERITY.get(m.severity, "INFO"), m.header.source_time_s, m.plane, m.text,
                            m.value if m.unit else math.nan, m.unit)


def event_message(e, rig_id: str, sequence: int, plane: str) -> pb.Event:
    """A SupervisorEvent as a bus Event: its kind one to one, the state change and method in the text."""
    v = float(e.value)
    has = math.isfinite(v)
    what = f"{e.previous_state}→{e.state}" if e.previous_state != e.state else e.state
    if e.method:
        what += f", {e.method}" + (f" #{e.attempt}" if e.attempt else "")
    return pb.Event(header=codec.make_header(rig_id, sequence, e.time_s, PRODUCER), kind=BUS_KINDS[e.kind],
                    severity=wire.SEVERITIES[e.severity], plane=plane, text=f"{e.text} [{what}]",
                    value=v if has else 0.0, unit=e.unit if has else "")


# ---------------------------------------------------------------------------------------------- the node


class RelevitateNode:
    """Handlers run in the subscribers' worker threads; one lock keeps the supervisor and tracker
    single-threaded. Frames feed the tracker; the supervisor steps on every status, at its time, with the
    tracker's latest 1X sample and the events and acks that arrived since (the monitor's status period,
    0.04 s, is the closed loop's status_period_s)."""

    def __init__(self, svc: Service, rig: Rig, supervisor: Supervisor, *, stale_s: float = DEFAULT_STALE_S,
                 clock: Callable[[], float] = time.monotonic, run_token: str | None = None):
        if not stale_s > 0:
            raise ValueError(f"stale time must be > 0 s, got {stale_s}")
        self.svc = svc
        self.rig_id = svc.rig_id
        self.rig = rig
        self.sup = supervisor
        self.tracker = SyncTracker(rig)
        self.stale_s = stale_s
        self.clock = clock
        self.token = run_token or format(time.time_ns() // 1_000_000 % (36 ** 8), "x")
        self.cmd_pub = svc.publisher(keys.cmd_controller(self.rig_id, supervisor.s.issuer), pb.ControllerCommand)
        self.event_pub = svc.publisher(keys.events(self.rig_id), pb.Event)
        self.mode_ack_pub = svc.publisher(keys.ack_relevitate(self.rig_id), pb.CommandAck)
        self._mode_note = "" if supervisor.mode == "auto" else f"mode {supervisor.mode} (--mode at start)"
        self._stale_note = ""
        self._mode_ack_seq = 0
        self._lock = threading.Lock()
        self._status: api.StatusSnapshot | None = None
        self._events: list[api.MonitorEvent] = []
        self._acks: list[Ack] = []
        self._sent: dict[str, object] = {}  # supervisor command id -> body, until acked
        self._smc_on = False
        self._now_s: float | None = None    # the controller clock as last seen: the latest status time
        self._sync = None                   # the tracker's latest 1X sample, not yet handed on
        self._last_input_wall: float | None = None
        self._stale = False
        self._cmd_seq = 0
        self._event_seq = 0
        self.recovered = 0
        self.c = {"frames": 0, "statuses": 0, "monitor_events": 0, "acks": 0, "commands": 0, "events": 0,
                  "process_errors": 0, "publish_errors": 0, "stale_episodes": 0, "recovered": 0, "failed": 0,
                  "left_at_stop": 0, "mode_commands": 0, "mode_refused": 0}
        self._stopping = svc.stop_event.is_set  # set first thing in Service.stop, before the subscribers close
        self.rlog = RateLimitedLogger(log)
        svc.add_counter_source(self.counters)
        svc.subscribe(keys.status(self.rig_id), pb.MonitorStatus, self.on_status, name="relevitate:status")
        svc.subscribe(keys.events(self.rig_id), pb.Event, self.on_event, name="relevitate:events")
        svc.subscribe(keys.ack_controller(self.rig_id), pb.CommandAck, self.on_ack, name="relevitate:acks")
        svc.subscribe(keys.frames(self.rig_id), pb.FrameBlock, self.on_frame, name="relevitate:frames")
        svc.subscribe(keys.cmd_relevitate(self.rig_id), pb.ControllerCommand, self.on_mode_command,
                      name="relevitate:mode")
        self._show_health()

    def counters(self) -> dict[str, int]:
        return dict(self.c)

    @property
    def state(self) -> str:
        return self.sup.state

    # -- input ---------------------------------------------------------------------------------
    def _seen(self, source_s: float) -> None:
        self._last_input_wall = self.clock()
        self._now_s = source_s if self._now_s is None else max(self._now_s, source_s)
        if self._stale:
            self._stale = False
            self.svc.state = pb.SERVICE_STATE_RUNNING
            self._stale_note = ""
            self._show_health()

    def _show_health(self) -> None:
        """Health's message: input gone stale, and the operator's mode when it is not auto."""
        self.svc.health_message = "; ".join(n for n in (self._stale_note, self._mode_note) if n)

    def on_status(self, msg: pb.MonitorStatus) -> None:
        if self._stopping():
            self.c["left_at_stop"] += 1
            return
        with self._lock:
            try:
                self._status = status_snapshot(msg)
            except Exception as e:
                self.c["process_errors"] += 1
                self.rlog.warning("status", "status %d not decoded: %r", msg.header.sequence, e)
                return
            self.c["statuses"] += 1
            self._seen(msg.header.source_time_s)
            sync, self._sync = self._sync, None
            self._step(self._now_s, sync)

    def on_event(self, msg: pb.Event) -> None:
        if msg.header.producer == PRODUCER:
            return  # our own
        e = monitor_event(msg)
        if e is None:
            return
        with self._lock:
            self.c["monitor_events"] += 1
            self._events.append(e)

    def on_ack(self, msg: pb.CommandAck) -> None:
        suffix = f".{self.token}"
        if not msg.command_id.endswith(suffix):
            return  # another issuer's, or an earlier run's
        a = Ack.from_proto(msg)
        a = Ack(a.command_id[: -len(suffix)], a.accepted, a.reason, a.controller_time_s, a.expires_at_s)
        with self._lock:
            self.c["acks"] += 1
            self._acks.append(a)
            body = self._sent.pop(a.command_id, None)
            if a.accepted and body is not None:
                self._follow_smc(body, a.controller_time_s)

    def _follow_smc(self, body, t_s: float) -> None:
        """The tracker's SMC replica follows what the controller accepted of ours."""
        on = isinstance(body, SmcBody) and body.enabled
        if on and not self._smc_on:
            self.tracker.set_smc(True, body.epsilon_per_s, t_s)
        elif not on and self._smc_on and not isinstance(body, PsscBody):
            self.tracker.set_smc(False)
        self._smc_on = on or (self._smc_on and isinstance(body, PsscBody))

    def on_frame(self, msg: pb.FrameBlock) -> None:
        if self._stopping():
            self.c["left_at_stop"] += 1
            return
        with self._lock:
            self.c["frames"] += 1
            try:
                sync = self.tracker.process(wire.frame_input(msg))
            except Exception as e:
                self.c["process_errors"] += 1
                self.rlog.warning("frame", "frame %d not tracked: %r", msg.header.sequence, e)
                return
            self._last_input_wall = self.clock()
            self._sync = sync  # handed to the supervisor with the next status

    # -- supervisor ----------------------------------------------------------------------------
    def _step(self, now_s: float, sync=None) -> None:
        status, self._status = self._status, None
        events, self._events = self._events, []
        acks, self._acks = self._acks, []
        try:
            out = self.sup.update(now_s, status=status, events=events, sync=sync, acks=acks)
        except Exception as e:  # a supervisor bug must not kill the port: counted; TTLs end what was sent
            self.c["process_errors"] += 1
            self.rlog.warning("supervisor", "supervisor step at t=%.3f s failed: %r", now_s, e)
            return
        self._publish(out, now_s)

    def _publish(self, out, now_s: float) -> None:
        """A supervisor output onto the bus: its commands (stamped with the controller time as last seen), then
        its events."""
        if self._smc_on and self.sup.state not in (COMPENSATING, HOLDING):
            self.tracker.set_smc(False)
            self._smc_on = False
        for cmd in out.commands:
            self._cmd_seq += 1
            msg = to_proto(cmd, self.rig_id, self._cmd_seq, wall_time_ns=time.time_ns())
            msg.command_id = f"{cmd.command_id}.{self.token}"
            msg.header.source_time_s = now_s  # the controller clock as last seen (its replay horizon)
            try:
                self.cmd_pub.put(msg)
            except Exception as e:
                self.c["publish_errors"] += 1
                self.rlog.warning("command", "command %s not sent: %r", msg.command_id, e)
                continue
            self._sent[cmd.command_id] = cmd.body
            self.c["commands"] += 1
        for e in out.events:
            self._event_seq += 1
            if e.kind == "RELEVITATION_END" and e.state == "recovered":
                self.c["recovered"] += 1
            elif e.kind == "RELEVITATION_FAILED":
                self.c["failed"] += 1
            try:
                self.event_pub.put(event_message(e, self.rig_id, self._event_seq, self.sup.s.tdb))
            except Exception as ex:
                self.c["publish_errors"] += 1
                self.rlog.warning("event", "event %s not published: %r", e.kind, ex)
                continue
            self.c["events"] += 1
            log.log(logging.WARNING if e.severity in ("WARNING", "ERROR", "CRITICAL") else logging.INFO,
                    "%s at t=%.4f s [%s→%s]: %s", e.kind, e.time_s, e.previous_state, e.state, e.text)

    def tick(self) -> float:
        """Wall-clock watch: no input for stale_s steps the supervisor at the controller time it would
        have reached (it then finds its status stale and stops what it runs). Seconds to the next tick."""
        with self._lock:
            if self._last_input_wall is None or self._now_s is None:
                return 0.05
            idle = self.clock() - self._last_input_wall
            if idle >= self.stale_s:
                if not self._stale:
                    self._stale = True
                    self.c["stale_episodes"] += 1
                    self.svc.state = pb.SERVICE_STATE_DEGRADED
                    self._stale_note = f"no monitor status or frames for {self.stale_s} s"
                    self._show_health()
                    log.warning("no input for %.1f s (last at t=%.3f s)", self.stale_s, self._now_s)
                self._step(self._now_s + idle)
            return 0.05

    def set_mode(self, mode: str, by: str = "", reason: str = "") -> str:
        """The operator switch (auto / advise / off), at the controller time as last seen: what it stops (a
        CancelAll while acting) is sent at once and its events published, as a step's are. Returns the state."""
        with self._lock:
            now = self._now_s or 0.0
            self._publish(self.sup.set_mode(mode, now, by=by, reason=reason), now)
            self._mode_note = "" if mode == "auto" else f"mode {mode} (set by {by or 'this process'}" + (
                f": {reason})" if reason else ")")
            self._show_health()
            return self.sup.state

    def on_mode_command(self, msg: pb.ControllerCommand) -> None:
        """A mode command from the bus: applied (or refused, with the reason) and acknowledged on ack/relevitate."""
        body = msg.WhichOneof("body")
        mode = MODE_OF_WIRE.get(msg.mode.mode) if body == "mode" else None
        if body != "mode":
            why = f"refused: relevitate takes only a mode on {keys.cmd_relevitate(self.rig_id)}, not {body}"
        elif mode is None:
            why = f"refused: mode {pb.SupervisorMode.Name(msg.mode.mode)}: one of {', '.join(MODES)}"
        if mode is None:
            self.c["mode_refused"] += 1
            self.rlog.warning("mode", "mode command %s from %s %s", msg.command_id, msg.issuer, why)
            self._mode_ack(msg, False, why)
            return
        by, reason = escape(msg.issuer, NOTE_CHARS), escape(msg.mode.reason, NOTE_CHARS)
        if self._stopping():
            self._mode_ack(msg, False, "refused: relevitate is stopping")
            return
        state = self.set_mode(mode, by, reason)
        self.c["mode_commands"] += 1
        log.info("mode %s set by %s%s (command %s): supervisor %s", mode, by, f" ({reason})" if reason else "",
                 escape(msg.command_id, NOTE_CHARS), state)
        self._mode_ack(msg, True, f"accepted: mode {mode}, supervisor {state}")

    def _mode_ack(self, cmd: pb.ControllerCommand, accepted: bool, reason: str) -> None:
        with self._lock:
            self._mode_ack_seq += 1
            now = self._now_s or 0.0
            msg = pb.CommandAck(header=codec.make_header(self.rig_id, self._mode_ack_seq, now, PRODUCER),
                                command_id=cmd.command_id, issuer=cmd.issuer, accepted=accepted, reason=reason,
                                controller_time_s=now)
            try:
                self.mode_ack_pub.put(msg)
            except Exception as e:  # e.g. an id and issuer that with the reason exceed an ack's size
                self.c["publish_errors"] += 1
                self.rlog.warning("mode_ack", "ack of mode command %s not sent: %r", cmd.command_id, e)


# ---------------------------------------------------------------------------------------------- the operator's switch


def mode_command(rig_id: str, mode: str, *, issuer: str = OPERATOR, reason: str = "", command_id: str | None = None,
                 timeout_s: float = DEFAULT_MODE_TIMEOUT_S, sequence: int = 1) -> pb.ControllerCommand:
    """The mode command `ambguard relevitate --set-mode` puts on cmd/relevitate (pure)."""
    if mode not in WIRE_MODE:
        raise ValueError(f"relevitate mode must be one of {', '.join(MODES)}, got {mode!r}")
    if not timeout_s > 0:
        raise ValueError(f"mode command timeout must be > 0 s, got {timeout_s}")
    cid = command_id or f"mode-{mode}-{time.time_ns():x}"
    return pb.ControllerCommand(header=codec.make_header(rig_id, sequence, 0.0, issuer), command_id=cid,
                                issuer=issuer, ttl_s=timeout_s,
                                mode=pb.ModeCommand(mode=WIRE_MODE[mode], reason=reason))


def set_mode_over_bus(session, rig_id: str, mode: str, *, issuer: str = OPERATOR, reason: str = "",
                      timeout_s: float = DEFAULT_MODE_TIMEOUT_S, resend_s: float = 1.0) -> pb.CommandAck | None:
    """Put a mode command for relevitate on `rig_id` and wait for its ack: the CommandAck, or None when none came
    within `timeout_s`. The command is put again every `resend_s` until answered (applying a mode twice changes
    nothing), so one lost to a route not yet set up on a fresh session is not the end of it."""
    msg = mode_command(rig_id, mode, issuer=issuer, reason=reason, timeout_s=timeout_s)
    got: list[pb.CommandAck] = []
    done = threading.Event()

    def on_ack(a: pb.CommandAck) -> None:
        if a.command_id == msg.command_id and a.issuer == msg.issuer and not got:
            got.append(a)
            done.set()

    sub = Subscriber(session, keys.ack_relevitate(rig_id), pb.CommandAck, on_ack, rig_id=rig_id,
                     name="mode:ack")
    pub = Publisher(session, keys.cmd_relevitate(rig_id), pb.ControllerCommand)
    try:
        deadline = time.monotonic() + timeout_s
        while not pub.matching and time.monotonic() < deadline:  # relevitate's subscriber known to this session
            time.sleep(0.02)
        while not done.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                break
            pub.put(msg)
            done.wait(min(resend_s, left))
    finally:
        pub.close()
        sub.close()
    return got[0] if got else None


# ---------------------------------------------------------------------------------------------- CLI


def configure(parser: argparse.ArgumentParser) -> None:
    add_rig_arg(parser)
    parser.add_argument("--rig-id", default=None, help="act on this rig id instead of the YAML's")
    parser.add_argument("--mode", choices=MODES, default="auto",
                        help="auto: act; advise: decide and report (ADVICE events), send nothing; off: idle "
                             "(default auto)")
    parser.add_argument("--method", default=None, metavar="M[,M..]",
                        help=f"method, or a fall-back list tried in order, of {', '.join(METHODS)} (default: the "
                             "supervisor settings', relevitate/METHODS.md)")
    parser.add_argument("--stale-s", type=float, default=DEFAULT_STALE_S,
                        help=f"wall seconds without status or frames before the supervisor stops (default "
                             f"{DEFAULT_STALE_S:g})")
    parser.add_argument("--ack-timeout-s", type=float, default=DEFAULT_ACK_TIMEOUT_S,
                        help="controller time a command may stay unanswered before the attempt stops (default "
                             f"{DEFAULT_ACK_TIMEOUT_S:g}: the bus round trip command -> ack, judged at the next "
                             "status, not the in-process loop's 0.1)")
    parser.add_argument("--duration-s", type=float, default=None, help="stop after this wall time (s)")
    op = parser.add_argument_group("the operator's switch (instead of running the service)")
    op.add_argument("--set-mode", choices=MODES, default=None,
                    help="tell the running relevitate of this rig to switch to this mode (off: no automatic "
                         "re-levitation, e.g. for maintenance; auto: back on) and wait for its acknowledgement")
    op.add_argument("--reason", default="", help="why, carried into relevitate's event and health (--set-mode)")
    op.add_argument("--issuer", default=OPERATOR,
                    help=f"who asks (default {OPERATOR}: the identity whose grant puts on cmd/relevitate)")
    op.add_argument("--timeout-s", type=float, default=DEFAULT_MODE_TIMEOUT_S,
                    help=f"wait this long for the acknowledgement (default {DEFAULT_MODE_TIMEOUT_S:g} s)")
    add_zenoh_args(parser)


def settings_from_args(args, rig: Rig) -> Settings:
    if not 0 < args.ack_timeout_s:
        raise SystemExit(f"ambguard relevitate: --ack-timeout-s must be > 0, got {args.ack_timeout_s}")
    over: dict = {"mode": args.mode, "ack_timeout_s": args.ack_timeout_s}
    if args.method:
        methods = tuple(m.strip() for m in args.method.split(",") if m.strip())
        bad = [m for m in methods if m not in METHODS]
        if bad or not methods:
            raise SystemExit(f"ambguard relevitate: --method: unknown {', '.join(bad) or repr(args.method)} "
                             f"(known: {', '.join(METHODS)})")
        over.update(methods=methods, max_attempts=len(methods))
    return Settings.from_rig(rig, **over)


def run_set_mode(args: argparse.Namespace) -> int:
    """`--set-mode`: 0 when relevitate accepted the mode, 1 when it refused, 2 when nothing answered."""
    if not args.timeout_s > 0:
        raise SystemExit(f"ambguard relevitate: --timeout-s must be > 0, got {args.timeout_s}")
    try:
        keys.validate_name(args.issuer, "issuer")
    except ValueError as e:
        raise SystemExit(f"ambguard relevitate: --issuer: {e}") from None
    rig_id = keys.validate_name(args.rig_id or load_rig(args.rig).rig_id)
    with session_from_args(args) as session:
        ack = set_mode_over_bus(session, rig_id, args.set_mode, issuer=args.issuer, reason=args.reason,
                                timeout_s=args.timeout_s)
    if ack is None:
        print(f"ambguard relevitate --set-mode {args.set_mode}: no acknowledgement from relevitate on "
              f"{keys.ack_relevitate(rig_id)} within {args.timeout_s:g} s (is it running, and may {args.issuer} "
              f"put on {keys.cmd_relevitate(rig_id)}?)", file=sys.stderr)
        return 2
    print(f"relevitate on {rig_id}: {ack.reason}", flush=True)
    return 0 if ack.accepted else 1


def run(args: argparse.Namespace) -> int:
    if args.set_mode is not None:
        return run_set_mode(args)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not args.stale_s > 0:
        raise SystemExit(f"ambguard relevitate: --stale-s must be > 0, got {args.stale_s}")
    rig = load_rig(args.rig)
    rig_id = keys.validate_name(args.rig_id or rig.rig_id)
    s = settings_from_args(args, rig)
    from relevitate.model import CompensationModel

    model = CompensationModel(rig, s.tdb)
    with session_from_args(args) as session:
        svc = Service(session, rig_id, SERVICE)
        svc.install_signal_handlers()
        with svc:
            node = RelevitateNode(svc, rig, Supervisor(s, model), stale_s=args.stale_s,
                                  run_token=f"{os.getpid():x}{time.time_ns() // 1_000_000 % 0xFFFFFF:x}")
            print(f"relevitate: {keys.status(rig_id)}, {keys.events(rig_id)}, {keys.frames(rig_id)} -> "
                  f"{keys.cmd_controller(rig_id, s.issuer)}; mode {s.mode}, methods {','.join(s.methods)}", flush=True)
            svc.ready()
            deadline = None if args.duration_s is None else time.monotonic() + args.duration_s
            while not svc.stop_event.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                svc.stop_event.wait(min(node.tick(), 0.05))
        print(f"relevitate: counters {node.counters()}", flush=True)
    # Everything is closed: what is left is the heap, which the interpreter's exit would collect module by module.
    gc.freeze()
    return 0
