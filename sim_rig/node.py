"""`ambguard rig`: the simulated rig on the bus: paced raw blocks and truth, and the AMB controller's command port.

The node publishes exactly what a real controller's data port would (RawBlock on `raw`), plus
simulation truth on its own key. It never blocks on a slow subscriber (data publishers use DROP;
a subscriber that misses blocks sees sequence gaps). Commands arrive on `cmd/controller/<issuer>` (a key
per commander, which the router's ACL gives to that identity alone; a command whose `issuer` is not its key's
is refused), are judged by the pure `CommandBook` at the controller's own clock (simulation time) between blocks,
and every one is answered on `ack/controller`. A TTL that lapses inside a block splits the block
so the compensation stops on the exact sample; a scheduled shock is armed in the block it falls in.
"""

from __future__ import annotations

import argparse
import logging
import math
import queue
import threading
import time
from collections import deque

import numpy as np
import zenoh

from bus import ambguard_pb2 as pb
from bus import codec, keys
from bus.service import Service
from bus.session import add_zenoh_args, session_from_args
from bus.subscriber import RateLimitedLogger, escape
from rigconfig import add_rig_arg, load_rig
from sim_rig.commands import IDENT_MAX_CHARS, CommandBook, Limits, identity_problem, peek_identity

log = logging.getLogger("sim_rig.node")

SERVICE = "sim_rig"
MAX_CATCH_UP_S = 0.05  # wall seconds behind schedule that the pacer still catches up
MAX_PENDING_COMMANDS = 64  # commands waiting for the next block boundary (10 ms); more is a flood
# The command port's intake and its answers, chosen: a supervisor renews at tens of Hz, so 1,000
# individual acks a second (burst 1,000) is far above any honest load; beyond it a flood is
# answered in aggregate, one overload ack per issuer per second for at most 16 issuers (the rest
# and the unanswerable go into one event a second). At most 1,000 + 16 acks/s leave the port.
INTAKE_CAPACITY = 4096       # payloads received but not yet read by the intake thread
ACK_RATE_HZ = 1000.0
ACK_BURST = 1000
OVERLOAD_ISSUERS = 16
REPORT_PERIOD_S = 1.0
ECHO_MAX_CHARS = 256         # an id or issuer up to this long is echoed in a rejection; longer is unanswerable
REASON_MAX_CHARS = 300
_NOT_YET = object()  # ControllerPort.applied before the first block


class TokenBucket:
    """`rate_hz` tokens a second, at most `burst` saved. Pure: the clock is passed in."""

    def __init__(self, rate_hz: float, burst: int, now_s: float):
        self.rate_hz, self.burst = rate_hz, burst
        self.tokens, self.t = float(burst), now_s

    def take(self, now_s: float) -> bool:
        self.tokens = min(self.burst, self.tokens + (now_s - self.t) * self.rate_hz)
        self.t = now_s
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def answerable(command_id: str | None, issuer: str | None) -> bool:
    """A rejection can be addressed to the sender: both read, non-empty and short enough to echo."""
    return bool(command_id) and bool(issuer) and len(command_id) <= ECHO_MAX_CHARS and len(issuer) <= ECHO_MAX_CHARS


def warm_up(sim) -> None:
    """Load the compiled loop and build the speed tables before the first block is due, so the
    stream starts on time; the simulator's state is restored afterwards."""
    state = sim.save_state()
    rng = sim.rng.bit_generator.state
    sim.advance(1)
    sim.load_state(state)
    sim.rng.bit_generator.state = rng


class ControllerPort:
    """Commands in, acks out, for a controller whose clock is `clock()`; pure book underneath.

    Every payload on `cmd/controller/*` is taken by a Zenoh callback that only copies it, with the key it
    came on, into a bounded intake (never a ring that drops silently). The key's last chunk is the sender
    (`cmd/controller/<issuer>`: the ACL lets each commanding identity put on its own only, and Zenoh gives a
    subscriber no other trustworthy sender identity): every answer of the intake is addressed to it, and a
    command whose `issuer` is another is refused (its ack and a COMMAND_REJECTED event). An intake thread
    decodes each payload strictly and
    - queues a valid command for the controller loop, which judges it at the next block boundary
      (`poll(now_s)`, where the controller's state changes) and acks it;
    - answers at once what it can address but not accept: a payload that fails the strict decode
      but whose command id reads leniently (`peek_identity`), an issuer not the key's, a full queue ("busy");
    - counts what it cannot address (no readable id, or a sender too long to echo) and reports it as a
      COMMAND_REJECTED event, at most one a second.
    Individual acks are paid from a token bucket (`ACK_RATE_HZ`, `ACK_BURST`): past it a flood is
    answered per issuer, one overload ack a second, and counted, never dropped unsaid.
    """

    def __init__(self, svc: Service, book: CommandBook, clock=time.monotonic):
        self.svc = svc
        self.book = book
        self.clock = clock
        self._queue: queue.Queue[pb.ControllerCommand] = queue.Queue(maxsize=MAX_PENDING_COMMANDS)
        self._ack = svc.publisher(keys.ack_controller(svc.rig_id), pb.CommandAck)
        self._events = svc.publisher(keys.events(svc.rig_id), pb.Event)
        self._seq = 0
        self._event_seq = 0
        self._lock = threading.Lock()  # acks and events come from the loop and from the intake thread
        self._now_s = 0.0  # controller time of the last poll (for acks sent from the intake thread)
        self._rlog = RateLimitedLogger(log)
        self._bucket = TokenBucket(ACK_RATE_HZ, ACK_BURST, clock())
        self.shocks = ShockDriver()
        # the book's PSSC and SMC commands last set on the simulator (_apply): a new command is a new object
        self.applied: tuple = (_NOT_YET, _NOT_YET)
        self._intake: deque[tuple[bytes, int, str]] = deque()  # payload, its size, the sender its key names
        self._intake_lock = threading.Lock()
        self._wake = threading.Event()
        self._closed = threading.Event()
        # per-period tallies of what was not answered one by one
        self._overload: dict[str, list] = {}  # issuer -> [count, first id, last id]
        self._overload_other = 0              # past OVERLOAD_ISSUERS issuers
        self._unreadable = 0
        self._unreadable_last = ""
        self.counts = {"commands_received": 0, "commands_unreadable": 0, "commands_overload": 0,
                       "commands_intake_full": 0, "commands_wrong_issuer": 0, "acks_sent": 0}
        self._sub = None
        session = getattr(svc, "session", None)
        if session is not None:
            self._sub = session.declare_subscriber(keys.cmd_controller_all(svc.rig_id), self._on_sample)
            svc.add_input(self)
        self._thread = threading.Thread(target=self._run, name="sim_rig:commands", daemon=True)
        self._thread.start()

    # -- intake (Zenoh callback, then the intake thread) --------------------------------------
    def _on_sample(self, sample) -> None:
        """Zenoh's thread: copy and hand over, nothing more (a slow callback throttles the bus)."""
        n = len(sample.payload)
        data = sample.payload.to_bytes()[:codec.MAX_PAYLOAD_BYTES[pb.ControllerCommand] + 1]
        self.submit_payload(data, str(sample.key_expr), n)

    def submit_payload(self, data: bytes, key: str, n_bytes: int | None = None) -> None:
        """One payload as it arrived on command key `key` (thread-safe). Past INTAKE_CAPACITY waiting
        payloads the command is tallied as overload at once (answered in the next overload report)."""
        n = len(data) if n_bytes is None else n_bytes
        sender = keys.cmd_controller_issuer(key)
        with self._intake_lock:
            self.counts["commands_received"] += 1
            if len(self._intake) < INTAKE_CAPACITY:
                self._intake.append((data, n, sender))
                full = False
            else:
                self.counts["commands_intake_full"] += 1
                full = True
        if full:
            self._tally_overload(peek_identity(data)[0], sender)
        self._wake.set()

    def _run(self) -> None:
        next_report = self.clock() + REPORT_PERIOD_S
        while not self._closed.is_set() or self._intake:
            # a payload (submit_payload) and close both set the event: no need to wake up before the report
            self._wake.wait(min(REPORT_PERIOD_S, max(0.0, next_report - self.clock())))
            self._wake.clear()
            while True:
                with self._intake_lock:
                    if not self._intake:
                        break
                    data, n, sender = self._intake.popleft()
                try:
                    self._take(data, n, sender)
                except Exception as e:  # a bug here must not silence the port
                    self._rlog.log(logging.ERROR, "intake", "command intake failed: %r", e)
            now = self.clock()
            if now >= next_report or self._closed.is_set():
                next_report = now + REPORT_PERIOD_S
                self._report()

    def _take(self, data: bytes, n: int, sender: str) -> None:
        """One payload from `sender` (its key's last chunk): every answer goes to the sender, so that a
        command claiming another's issuer can neither act nor draw an answer addressed to that other."""
        limit = codec.MAX_PAYLOAD_BYTES[pb.ControllerCommand]
        try:
            if n > limit:
                raise codec.DecodeError(f"ControllerCommand: payload of {n} bytes exceeds limit {limit}")
            cmd = codec.decode(pb.ControllerCommand, data, rig_id=self.svc.rig_id)
        except codec.DecodeError as e:
            cid = peek_identity(data)[0]
            reason = f"rejected: does not decode: {e}"
            if answerable(cid, sender):
                self._answer(cid, sender, reason)
            else:
                self._count_unreadable(str(e))
            return
        problem = identity_problem(cmd.command_id, cmd.issuer)
        spoofed = problem is None and cmd.issuer != sender
        if spoofed:
            with self._intake_lock:
                self.counts["commands_wrong_issuer"] += 1
            problem = (f"rejected: issuer {cmd.issuer} is not the sender {escape(sender, IDENT_MAX_CHARS)} (a commander "
                       "puts on its own key, cmd/controller/<issuer>)")
        if problem is not None:
            if not answerable(cmd.command_id, sender):
                self._count_unreadable(problem)
            elif self._answer(cmd.command_id, sender, problem) and spoofed:
                self.event(pb.EVENT_KIND_COMMAND_REJECTED, pb.SEVERITY_WARNING, self._now_s,
                           f"{escape(cmd.command_id)} from {escape(sender)}: {problem}")
            return
        if not self._bucket.take(self.clock()):
            self._tally_overload(cmd.command_id, sender)
            return
        try:
            self._queue.put_nowait(cmd)
        except queue.Full:
            reason = f"rejected: controller busy ({MAX_PENDING_COMMANDS} commands pending)"
            self._send_ack(cmd.command_id, cmd.issuer, False, reason, self._now_s, 0.0)
            self.svc.count("commands_rejected")
            self._rlog.warning("queue-full", "command %s from %s: %s", cmd.command_id, cmd.issuer, reason)

    def _answer(self, command_id: str, issuer: str, reason: str) -> bool:
        """A rejection at the intake, paid from the ack budget (else tallied as overload: False)."""
        if not self._bucket.take(self.clock()):
            self._tally_overload(command_id, issuer)
            return False
        reason = reason[:REASON_MAX_CHARS]
        self._send_ack(command_id, issuer, False, reason, self._now_s, 0.0)
        self.svc.count("commands_rejected")
        self._rlog.warning("intake-rejected", "command %s from %s: %s", command_id, issuer, reason)
        return True

    def _tally_overload(self, command_id: str | None, issuer: str | None) -> None:
        with self._intake_lock:
            self.counts["commands_overload"] += 1
            if not answerable(command_id, issuer):
                self._overload_other += 1
                return
            t = self._overload.get(issuer)
            if t is None:
                if len(self._overload) >= OVERLOAD_ISSUERS:
                    self._overload_other += 1
                    return
                t = self._overload[issuer] = [0, command_id, command_id]
            t[0] += 1
            t[2] = command_id

    def _count_unreadable(self, why: str) -> None:
        with self._intake_lock:
            self.counts["commands_unreadable"] += 1
            self._unreadable += 1
            self._unreadable_last = why
        self._rlog.warning("unreadable", "command without a readable id and issuer, not answerable: %s", why)

    def _report(self) -> None:
        """Once a period: one overload ack per tallied issuer, and the events for what was not
        answered one by one."""
        with self._intake_lock:
            overload, self._overload = self._overload, {}
            other, self._overload_other = self._overload_other, 0
            unreadable, self._unreadable = self._unreadable, 0
            last = self._unreadable_last
        now_s = self._now_s
        for issuer, (count, first, last_id) in overload.items():
            reason = (f"rejected: overload: {count} commands from this issuer in the last {REPORT_PERIOD_S:g} s "
                      f"were not judged (ids {first} .. {last_id}; the port answers {ACK_RATE_HZ:g} a second)")
            self._send_ack(last_id, issuer, False, reason[:REASON_MAX_CHARS], now_s, 0.0)
        total = sum(t[0] for t in overload.values()) + other
        if total:
            self.svc.count("commands_rejected", total)
            self.event(pb.EVENT_KIND_COMMAND_REJECTED, pb.SEVERITY_WARNING, now_s,
                       f"overload: {total} commands not judged in the last {REPORT_PERIOD_S:g} s "
                       f"({other} of them not answerable one by one)", float(total), "commands")
            self._rlog.warning("overload", "command overload: %d not judged in %.0f s", total, REPORT_PERIOD_S)
        if unreadable:
            self.svc.count("commands_rejected", unreadable)
            self.event(pb.EVENT_KIND_COMMAND_REJECTED, pb.SEVERITY_WARNING, now_s,
                       f"{unreadable} commands without a readable command id and issuer in the last "
                       f"{REPORT_PERIOD_S:g} s; last: {escape(last)}", float(unreadable), "commands")

    def counters(self) -> dict[str, int]:
        with self._intake_lock:
            return dict(self.counts)

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop taking commands; what was received is still read and answered, then the thread ends."""
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except zenoh.ZError:
                pass
            self._sub = None
        self._closed.set()
        self._wake.set()
        self._thread.join(timeout_s)

    # -- answers --------------------------------------------------------------------------------
    def _send_ack(self, command_id: str, issuer: str, accepted: bool, reason: str, now_s: float,
                  expires_at_s: float) -> None:
        with self._lock:
            self._seq += 1
            seq = self._seq
            self.counts["acks_sent"] += 1
        try:
            self._ack.put(pb.CommandAck(header=codec.make_header(self.svc.rig_id, seq, now_s, self.svc.name),
                                        command_id=command_id, issuer=issuer, accepted=accepted,
                                        reason=reason, controller_time_s=now_s, expires_at_s=expires_at_s))
        except Exception as e:  # e.g. session closing: the answer is lost, the port is not
            self._rlog.warning("ack", "ack for %s not sent: %r", command_id, e)

    def poll(self, now_s: float) -> list[str]:
        """Judge every queued command at controller time `now_s`, ack each; then lapse TTLs."""
        self._now_s = now_s
        while True:
            try:
                cmd = self._queue.get_nowait()
            except queue.Empty:
                break
            d = self.book.submit(cmd, now_s)
            self._send_ack(cmd.command_id, cmd.issuer, d.accepted, d.reason, now_s, d.expires_at_s)
            self.svc.count("commands_accepted" if d.accepted else "commands_rejected")
            if not d.accepted:
                self._rlog.warning("rejected", "command %s from %s: %s", cmd.command_id, cmd.issuer, d.reason)
                self.event(pb.EVENT_KIND_COMMAND_REJECTED, pb.SEVERITY_WARNING, now_s,
                           f"{escape(cmd.command_id)} from {escape(cmd.issuer)}: {d.reason}")
        return self.expire(now_s)

    def expire(self, now_s: float) -> list[str]:
        """Lapse the compensation whose TTL ended by `now_s`; counted and logged."""
        lapsed = self.book.expire(now_s)
        if lapsed:
            self.svc.count("commands_lapsed", len(lapsed))
            log.info("commands lapsed on their TTL at t=%.4f s: %s", now_s, escape(", ".join(lapsed)))
        return lapsed

    def event(self, kind: int, severity: int, now_s: float, text: str, value: float = 0.0, unit: str = "") -> None:
        with self._lock:
            self._event_seq += 1
            seq = self._event_seq
        try:
            self._events.put(pb.Event(header=codec.make_header(self.svc.rig_id, seq, now_s, self.svc.name),
                                      kind=kind, severity=severity, text=text, value=value, unit=unit))
        except Exception as e:
            self._rlog.warning("event", "event not sent: %r", e)


class ShockDriver:
    """The simulated shock driver holds one pulse: a second armed before the first has fired and
    ended would overwrite it. This tracks the pulse armed last (from the simulator's own record of
    when it fired) so the node arms the next only when the driver is free."""

    def __init__(self):
        self._armed: tuple[float, float] | None = None  # (arm time, duration) of the last armed pulse

    def arm(self, now_s: float, at_time_s: float | None, duration_s: float) -> None:
        self._armed = (now_s if at_time_s is None else max(now_s, at_time_s), duration_s)

    def busy_until(self, sim, now_s: float) -> float | None:
        """None: free. Else the controller time it is free again (inf: armed, not yet fired)."""
        if self._armed is None:
            return None
        arm_t, dur = self._armed
        fired = sim.shock_time_s
        if fired is None or fired < arm_t - 1e-9:
            return math.inf
        if now_s >= fired + dur:
            self._armed = None
            return None
        return fired + dur


SHOCK_WAIT_SAMPLES = 10  # while a pulse is armed but not fired (it waits for its keyphasor phase), step this far


def _apply(book: CommandBook, sim, port: ControllerPort, now_s: float, until_s: float, shock_ok: bool = True) -> None:
    """Set the simulator's compensation inputs from the book's live commands, and run the one-off
    actions due before `until_s` (the end of the stretch about to be simulated): at most one
    shock, and only when `shock_ok` (the driver is free). The compensation inputs are set when the book's
    commands changed since they were last set (a command, a lapse), not at every block."""
    pssc, smc = book.pssc, book.smc
    if port.applied[0] is not pssc or port.applied[1] is not smc:
        if pssc is not None:
            sim.set_pssc(np.array(pssc.amplitudes_a), np.array(pssc.phases_rad), True)
        else:
            n_axes = len(book.limits.axis_names)
            sim.set_pssc(np.zeros(n_axes), np.zeros(n_axes), False)
        if smc is not None:
            sim.set_smc(True, smc.epsilon_per_s)
        else:
            sim.set_smc(False)
        port.applied = (pssc, smc)
    speed, shocks = book.take_actions(until_s, max_shocks=1 if shock_ok else 0)
    if speed is not None:
        sim.set_speed(speed.setpoint_hz, speed.ramp_hz_per_s)
    for s in shocks:
        sim.trigger_shock(s.phase_deg, at_time_s=s.at_time_s, amplitude_a=s.amplitude_a, duration_s=s.duration_s)
        port.shocks.arm(now_s, s.at_time_s, s.duration_s)
        port.event(pb.EVENT_KIND_SHOCK, pb.SEVERITY_WARNING, now_s,
                   f"shock {s.amplitude_a} A for {s.duration_s * 1e3:.1f} ms at phase {s.phase_deg}°", s.amplitude_a, "A")


def advance_block(sim, book: CommandBook, port: ControllerPort, n_samples: int):
    """Advance one block, splitting it where a command's TTL lapses so compensation ends on its
    sample, and where a further due shock must wait for the one before it to end."""
    ts = sim.ts
    # The simulation clock is a float sum of steps: judge expiry with a millionth of a sample of
    # slack so a TTL that ends exactly on a sample ends on that sample, not one later. The split
    # below uses the same slack, so a TTL a hair past a sample boundary is not run one sample long.
    slack = 1e-6
    parts = []
    done = 0
    while done < n_samples:
        now = sim.time_s
        if done == 0:
            port.poll(now)  # commands are taken at block boundaries
        port.expire(now + slack * ts)  # inside a block only TTLs and shocks can change anything
        left = n_samples - done
        until = now + (left - slack) * ts
        busy = port.shocks.busy_until(sim, now)
        _apply(book, sim, port, now, until, shock_ok=busy is None)
        nxt = book.next_expiry_s()
        step = left
        if math.isfinite(nxt):
            k = math.ceil((nxt - now) / ts - slack)
            step = max(1, min(left, k))
        if book.shock_due(until):  # another shock waits for the driver: come back when it is free
            busy = port.shocks.busy_until(sim, now)
            k = SHOCK_WAIT_SAMPLES if busy is None or not math.isfinite(busy) else math.ceil((busy - now) / ts - slack)
            step = max(1, min(step, k))
        parts.append(sim.advance(step))
        done += step
    return parts


def _block_arrays(parts) -> tuple[np.ndarray, np.ndarray]:
    """The block's raw and truth samples as float32 (the wire's type), the parts joined when it was split."""
    if len(parts) == 1:
        return parts[0].raw.astype(np.float32), parts[0].truth.astype(np.float32)
    return (np.concatenate([p.raw for p in parts], axis=1, dtype=np.float32),
            np.concatenate([p.truth for p in parts], axis=1, dtype=np.float32))


def configure(parser: argparse.ArgumentParser) -> None:
    add_rig_arg(parser)
    add_zenoh_args(parser)
    parser.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    parser.add_argument("--pace", type=parse_pace, default="1",
                        help="simulated seconds per wall second: 1, N, or max (default 1); at max, raw and "
                             "truth wait for the bus when it is congested instead of dropping blocks")
    parser.add_argument("--speed-hz", type=float, default=28.0, help="initial rotor speed (default 28 Hz)")
    parser.add_argument("--duration-s", type=float, default=None, help="stop after this much simulated time")
    parser.add_argument("--block-samples", type=int, default=codec.DEFAULT_BLOCK_SAMPLES,
                        help="samples per published block (default 100)")
    parser.add_argument("--no-gravity", action="store_true", help="simulate without gravity")
    parser.add_argument("--wait-subscribers-s", type=float, default=2.0,
                        help="before the first block, wait up to this long for a subscriber on raw, so a (re)started "
                             "rig's first blocks are not lost while its peers connect (default 2 s; 0: do not wait)")


def parse_pace(text: str) -> float:
    if text == "max":
        return math.inf
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--pace must be a positive number or 'max', got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"--pace must be > 0, got {text!r}")
    return v


def run(args: argparse.Namespace) -> int:
    from sim_rig.simulator import Simulator

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    rig = load_rig(args.rig)
    pace = args.pace
    if args.block_samples < 1:
        raise SystemExit(f"ambguard rig: --block-samples must be >= 1, got {args.block_samples}")
    if not 0 <= args.speed_hz <= rig.speed.max_hz:
        raise SystemExit(f"ambguard rig: --speed-hz must be in [0, {rig.speed.max_hz}] Hz (the rig's speed.max_hz), "
                         f"got {args.speed_hz}")
    if args.duration_s is not None and not args.duration_s > 0:
        raise SystemExit(f"ambguard rig: --duration-s must be > 0, got {args.duration_s}")
    sim = Simulator(rig, seed=args.seed, gravity=not args.no_gravity, speed_hz=args.speed_hz)
    book = CommandBook(Limits.from_rig(rig), simulated=True)
    warm_up(sim)
    with session_from_args(args) as session:
        svc = Service(session, rig.rig_id, SERVICE, source_clock=lambda: sim.time_s)
        svc.install_signal_handlers()
        with svc:
            port = ControllerPort(svc, book)
            serve(svc, sim, book, port, rig.rig_id, pace, args.block_samples, args.duration_s,
                  wait_subscribers_s=args.wait_subscribers_s)
    return 0


def serve(svc: Service, sim, book: CommandBook, port: ControllerPort, rig_id: str, pace: float,
          n_samples: int, duration_s: float | None, *, wait_subscribers_s: float = 0.0) -> None:
    # A real controller never waits for a slow consumer (its data DROP under congestion). At --pace max
    # the simulated rig has no clock to keep: it waits for the bus instead (BLOCK), so its consumers set
    # its pace (daq's bus intake holds it back while it is behind) and nothing it publishes is dropped.
    lossless = not math.isfinite(pace)
    raw_pub = svc.publisher(keys.raw(rig_id), pb.RawBlock, drop_when_congested=not lossless)
    truth_pub = svc.publisher(keys.truth(rig_id), pb.TruthBlock, drop_when_congested=not lossless)
    svc.ready()  # the command port (subscribed before serve) and both outputs are declared
    # Simulation time starts with the first block, so waiting here loses nothing of the run, and a
    # recorder or daq sees it from sequence 1 instead of after its routes were set up.
    deadline = time.monotonic() + wait_subscribers_s
    while not raw_pub.matching and time.monotonic() < deadline and not svc.stop_event.wait(0.02):
        pass
    if wait_subscribers_s > 0 and raw_pub.matching:
        svc.stop_event.wait(0.1)  # matching is declared slightly before the route carries data (as daq's replay)
    # One tuple each, the same every block: encode_block knows a channel list valid by identity.
    raw_channels = tuple(codec.RAW_CHANNELS)
    truth_channels = tuple(codec.Channel(n, u) for n, u in zip(sim.truth_names, sim.truth_units, strict=True))
    t_start = sim.time_s
    wall0 = time.monotonic()
    seq = 0
    while not svc.stop_event.is_set():
        if duration_s is not None and sim.time_s - t_start >= duration_s - 1e-12:
            break
        t0 = sim.time_s
        parts = advance_block(sim, book, port, n_samples)
        raw, truth = _block_arrays(parts)
        seq += 1
        # Raw and truth share one header (the same sequence, time and wall time); encode_block writes the
        # bytes encode(raw_block(...)) would, without building the messages.
        header = codec.make_header(rig_id, seq, t0, SERVICE)
        rate_hz = 1.0 / sim.ts
        raw_pub.put_encoded(codec.encode_block(pb.RawBlock, header, rate_hz, raw, raw_channels))
        truth_pub.put_encoded(codec.encode_block(pb.TruthBlock, header, rate_hz, truth, truth_channels))
        svc.count("blocks_published")
        if math.isfinite(pace):
            # Pace against an anchor, not the last block, so small delays are caught up (no drift);
            # but a stall longer than MAX_CATCH_UP_S re-anchors instead of bursting, as a real rig
            # never delivers faster than its rate (a burst would only be shed by the DROP policy).
            lag = wall0 + (sim.time_s - t_start) / pace - time.monotonic()
            if lag > 0:
                svc.stop_event.wait(lag)
            elif lag < -MAX_CATCH_UP_S:
                wall0 -= lag
                svc.count("pace_resyncs")
