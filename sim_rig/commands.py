"""The AMB controller's command book: bounds every command, acks it, and lapses compensation on its TTL.

Pure: the controller's own clock (simulation time for the simulated rig) is passed in, so a test
asserts TTL behaviour in sample time. Policy, chosen for a real plant:
- Compensation (PSSC phasors, SMC estimator) is active only while its latest command is alive:
  each accepted command replaces the previous one of its kind and lives `ttl_s` from the moment
  the controller accepted it; a supervisor renews it, and if it falls silent the controller drops
  the compensation by itself at `expires_at_s`. `enabled: false` or CancelAll ends it at once.
- Speed and shock are machine actions, not compensation, and only a simulated rig accepts them
  (a real controller adapter constructed with `simulated=False` refuses them). A speed command
  sets a persistent set-point; its TTL bounds only how long it may wait to be applied (here: at
  once). A shock scheduled later than its TTL is refused.
- Each issuer may send only the bodies its grant names (`bus.registry.CONTROLLER_GRANTS`: relevitate
  PSSC, SMC and CancelAll; the operator's tool speed, shock and CancelAll); any other is refused, so
  the tool that shocks a simulated rig cannot compensate under its own name.
- Every command must name its issuer and carry an id, each 1-64 characters of [A-Za-z0-9._:-]
  (nothing that can split a log line or bloat a record). A repeated (issuer, id) is refused, so a
  re-sent packet cannot double an action.
- Replay horizon: a command carries the controller time it was issued at (`header.source_time_s`,
  the issuer's latest view of the controller clock). One issued more than `max_command_ttl_s`
  before the controller's now is refused as stale, one more than that ahead as not yet issued.
  Accepted ids are remembered until their horizon has passed (not a fixed count), so a replayed
  packet is refused either as a duplicate (within the horizon) or as stale (after it): no age of
  replay is accepted again. If `SEEN_MEMORY` accepted commands are still inside the horizon, new
  ones are refused as a flood rather than forgetting any.
- Shocks are kept in time order and handed out one at a time (`take_actions(max_shocks=1)`): the
  simulated shock driver holds one pulse, and two due in one block must both happen.
"""

from __future__ import annotations

import heapq
import math
import re
from dataclasses import dataclass, field

from bus import ambguard_pb2 as pb
from bus.registry import CONTROLLER_GRANTS

# Bounds not in the rig file, chosen: the SMC estimator ε stays within the range of the paper's
# Fig. 18 study (a larger ε widens the notch until it distorts the loop); a shock pulse longer
# than 0.1 s is a step, not a shock.
SMC_MAX_EPSILON_PER_S = 100.0
SHOCK_MAX_DURATION_S = 0.1
SEEN_MEMORY = 4096  # accepted (issuer, command_id) pairs inside the replay horizon, at most
IDENT_MAX_CHARS = 64
_IDENT_RE = re.compile(rf"[A-Za-z0-9._:-]{{1,{IDENT_MAX_CHARS}}}")


def identity_problem(command_id: str, issuer: str) -> str | None:
    """Why a command's id or issuer is unacceptable, or None. The value is never quoted in the
    reason (it may be anything a peer sent)."""
    for what, v in (("issuer", issuer), ("command_id", command_id)):
        if not v:
            return f"rejected: {what} is empty"
        if not _IDENT_RE.fullmatch(v):
            return (f"rejected: {what} must be 1-{IDENT_MAX_CHARS} characters of A-Z a-z 0-9 . _ : - "
                    f"(got {len(v)} characters)")
    return None


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    v = shift = 0
    while shift < 64:
        b = buf[i]  # IndexError past the end: the caller stops there
        i += 1
        v |= (b & 0x7F) << shift
        if b < 0x80:
            return v, i
        shift += 7
    raise ValueError("varint longer than 10 bytes")


def peek_identity(payload: bytes, max_fields: int = 64) -> tuple[str | None, str | None]:
    """(command_id, issuer) read leniently from a ControllerCommand's wire bytes that the strict
    decoder refused (wrong values, unknown fields, truncation, bad UTF-8 elsewhere): the top-level
    fields 2 and 3 as UTF-8, None where absent or unreadable. Bounded: at most `max_fields`
    top-level fields are walked, nothing nested is parsed."""
    found: dict[int, str | None] = {2: None, 3: None}
    i = 0
    try:
        for _ in range(max_fields):
            if i >= len(payload):
                break
            key, i = _varint(payload, i)
            number, wire = key >> 3, key & 7
            if wire == 0:
                _, i = _varint(payload, i)
            elif wire == 1:
                i += 8
            elif wire == 5:
                i += 4
            elif wire == 2:
                n, i = _varint(payload, i)
                if i + n > len(payload):
                    break
                if number in found and found[number] is None:
                    try:
                        found[number] = payload[i:i + n].decode("utf-8")
                    except UnicodeDecodeError:
                        pass
                i += n
            else:
                break  # groups or garbage: nothing further can be trusted
    except (IndexError, ValueError):
        pass
    return found[2], found[3]


@dataclass(frozen=True)
class Limits:
    axis_names: tuple[str, ...]
    pssc_max_current_a: float
    shock_max_current_a: float
    max_speed_hz: float
    max_ramp_hz_per_s: float
    max_ttl_s: float
    smc_max_epsilon_per_s: float = SMC_MAX_EPSILON_PER_S

    @classmethod
    def from_rig(cls, rig) -> Limits:
        return cls(axis_names=rig.axis_names, pssc_max_current_a=rig.relevitation.pssc_max_current_a,
                   shock_max_current_a=rig.amb.control_current_limit_a, max_speed_hz=rig.speed.max_hz,
                   max_ramp_hz_per_s=rig.speed.max_ramp_hz_per_s,
                   max_ttl_s=rig.relevitation.max_command_ttl_s)


@dataclass(frozen=True)
class Decision:
    accepted: bool
    reason: str
    expires_at_s: float = 0.0  # 0: nothing to expire (rejected, or a one-off action)


@dataclass(frozen=True)
class Pssc:
    amplitudes_a: tuple[float, ...]  # per axis, in Limits.axis_names order
    phases_rad: tuple[float, ...]
    issuer: str
    command_id: str
    expires_at_s: float


@dataclass(frozen=True)
class Smc:
    epsilon_per_s: float
    issuer: str
    command_id: str
    expires_at_s: float


@dataclass(frozen=True)
class SpeedSetpoint:
    setpoint_hz: float
    ramp_hz_per_s: float


@dataclass(frozen=True)
class ShockRequest:
    amplitude_a: float
    duration_s: float
    phase_deg: float
    at_time_s: float | None
    due_s: float = 0.0  # controller time it is due: at_time_s, or the acceptance time if unscheduled


@dataclass
class CommandBook:
    limits: Limits
    simulated: bool
    # issuer -> the command bodies it may send; the contract's table unless a controller is given its own
    grants: dict[str, frozenset[str]] = field(default_factory=lambda: dict(CONTROLLER_GRANTS))
    pssc: Pssc | None = None
    smc: Smc | None = None
    # Actions for the rig to take once (speed set-points and shocks), in order of acceptance. A
    # scheduled shock stays here until it is due, so CancelAll can still withdraw it.
    pending_speed: SpeedSetpoint | None = None
    pending_shocks: list[ShockRequest] = field(default_factory=list)
    # (issuer, command_id) of the accepted commands whose replay horizon has not passed: a set to
    # look up, a heap of (horizon end, key) for the order in which they may be forgotten.
    _seen: set = field(default_factory=set)
    _seen_until: list = field(default_factory=list)

    @property
    def horizon_s(self) -> float:
        return self.limits.max_ttl_s

    def submit(self, cmd: pb.ControllerCommand, now_s: float) -> Decision:
        """Validate and apply one command at controller time `now_s`."""
        self._forget(now_s)
        d = self._check_common(cmd, now_s)
        if d is not None:
            return d
        kind = cmd.WhichOneof("body")
        d = self._check_grant(cmd.issuer, kind)
        if d is not None:
            return d
        expires = now_s + cmd.ttl_s
        if kind == "pssc":
            d = self._pssc(cmd, expires)
        elif kind == "smc":
            d = self._smc(cmd, expires)
        elif kind == "speed":
            d = self._speed(cmd)
        elif kind == "shock":
            d = self._shock(cmd, now_s, expires)
        elif kind == "cancel_all":
            self.pssc = None
            self.smc = None
            self.pending_shocks.clear()
            d = Decision(True, "accepted: compensation and pending shocks cancelled", now_s)
        else:
            d = Decision(False, "rejected: command has no body (pssc, smc, speed, shock or cancel_all)")
        if d.accepted:
            key = (cmd.issuer, cmd.command_id)
            self._seen.add(key)
            # stale from then on: the larger of issue time and now, plus the horizon
            heapq.heappush(self._seen_until, (max(cmd.header.source_time_s, now_s) + self.horizon_s, key))
        return d

    def _forget(self, now_s: float) -> None:
        while self._seen_until and self._seen_until[0][0] < now_s:
            self._seen.discard(heapq.heappop(self._seen_until)[1])

    def expire(self, now_s: float) -> list[str]:
        """Drop compensation whose TTL lapsed by `now_s`; returns the lapsed command ids."""
        out = []
        if self.pssc is not None and now_s >= self.pssc.expires_at_s:
            out.append(self.pssc.command_id)
            self.pssc = None
        if self.smc is not None and now_s >= self.smc.expires_at_s:
            out.append(self.smc.command_id)
            self.smc = None
        return out

    def next_expiry_s(self) -> float:
        times = [c.expires_at_s for c in (self.pssc, self.smc) if c is not None]
        return min(times) if times else math.inf

    def take_actions(self, until_s: float = math.inf,
                     max_shocks: int | None = None) -> tuple[SpeedSetpoint | None, list[ShockRequest]]:
        """The pending speed set-point, and the shocks due before controller time `until_s` (an
        unscheduled shock is due at once), earliest first and at most `max_shocks` of them; the
        others stay pending."""
        speed, self.pending_speed = self.pending_speed, None
        due = [s for s in self.pending_shocks if self._due(s, until_s)][:max_shocks]
        self.pending_shocks = [s for s in self.pending_shocks if s not in due]
        return speed, due

    def shock_due(self, until_s: float) -> bool:
        return any(self._due(s, until_s) for s in self.pending_shocks)

    @staticmethod
    def _due(s: ShockRequest, until_s: float) -> bool:
        return s.at_time_s is None or s.at_time_s < until_s

    # -- checks ---------------------------------------------------------------------------------
    def _check_common(self, cmd: pb.ControllerCommand, now_s: float) -> Decision | None:
        problem = identity_problem(cmd.command_id, cmd.issuer)
        if problem is not None:
            return Decision(False, problem)
        if (cmd.issuer, cmd.command_id) in self._seen:
            return Decision(False, f"rejected: duplicate command_id {cmd.command_id!r} from {cmd.issuer!r}")
        if not cmd.HasField("header"):
            return Decision(False, "rejected: no header (its source_time_s says when the command was issued)")
        issued, h = cmd.header.source_time_s, self.horizon_s
        if not (math.isfinite(issued) and now_s - h <= issued):
            return Decision(False, f"rejected: stale: issued at {issued} s, more than the replay horizon "
                                   f"({h} s) before controller time {now_s:.4f} s")
        if issued > now_s + h:
            return Decision(False, f"rejected: issued at {issued} s, more than {h} s after controller time "
                                   f"{now_s:.4f} s")
        if len(self._seen) >= SEEN_MEMORY:
            return Decision(False, f"rejected: controller busy: {SEEN_MEMORY} commands accepted within the "
                                   f"replay horizon ({h} s)")
        if not (math.isfinite(cmd.ttl_s) and 0 < cmd.ttl_s <= self.limits.max_ttl_s):
            return Decision(False, f"rejected: ttl_s {cmd.ttl_s} outside (0, {self.limits.max_ttl_s}] s")
        return None

    def _check_grant(self, issuer: str, kind: str | None) -> Decision | None:
        if kind is None:
            return None  # answered below
        granted = self.grants.get(issuer)
        if granted is None:
            return Decision(False, f"rejected: {issuer} is not a commander of this controller "
                                   f"(commanders: {', '.join(sorted(self.grants))})")
        if kind not in granted:
            return Decision(False, f"rejected: {issuer} may not send {kind} commands "
                                   f"(it may send: {', '.join(sorted(granted))})")
        return None

    def _pssc(self, cmd, expires: float) -> Decision:
        p = cmd.pssc
        if not p.enabled:
            self.pssc = None
            return Decision(True, "accepted: PSSC off", expires)
        n = len(self.limits.axis_names)
        amps = [0.0] * n
        phases = [0.0] * n
        seen = set()
        for ax in p.axes:
            if ax.axis not in self.limits.axis_names:
                return Decision(False, f"rejected: unknown axis {ax.axis!r} (axes: {', '.join(self.limits.axis_names)})")
            if ax.axis in seen:
                return Decision(False, f"rejected: axis {ax.axis} given twice")
            seen.add(ax.axis)
            if not (math.isfinite(ax.amplitude_a) and math.isfinite(ax.phase_rad)):
                return Decision(False, f"rejected: axis {ax.axis}: amplitude and phase must be finite")
            if not 0 <= ax.amplitude_a <= self.limits.pssc_max_current_a:
                return Decision(False, f"rejected: axis {ax.axis}: amplitude {ax.amplitude_a} A outside "
                                       f"[0, {self.limits.pssc_max_current_a}] A")
            i = self.limits.axis_names.index(ax.axis)
            amps[i], phases[i] = ax.amplitude_a, ax.phase_rad
        if not seen:
            return Decision(False, "rejected: PSSC enabled with no axes")
        self.pssc = Pssc(tuple(amps), tuple(phases), cmd.issuer, cmd.command_id, expires)
        return Decision(True, "accepted: PSSC on", expires)

    def _smc(self, cmd, expires: float) -> Decision:
        s = cmd.smc
        if not s.enabled:
            self.smc = None
            return Decision(True, "accepted: SMC off", expires)
        if not (math.isfinite(s.epsilon) and 0 < s.epsilon <= self.limits.smc_max_epsilon_per_s):
            return Decision(False, f"rejected: SMC epsilon {s.epsilon} outside (0, {self.limits.smc_max_epsilon_per_s}] 1/s")
        self.smc = Smc(s.epsilon, cmd.issuer, cmd.command_id, expires)
        return Decision(True, "accepted: SMC on", expires)

    def _speed(self, cmd) -> Decision:
        if not self.simulated:
            return Decision(False, "refused: speed commands are accepted only by a simulated rig")
        s = cmd.speed
        if not (math.isfinite(s.setpoint_hz) and 0 <= s.setpoint_hz <= self.limits.max_speed_hz):
            return Decision(False, f"rejected: speed set-point {s.setpoint_hz} Hz outside [0, {self.limits.max_speed_hz}] Hz")
        if not (math.isfinite(s.ramp_hz_per_s) and 0 < s.ramp_hz_per_s <= self.limits.max_ramp_hz_per_s):
            return Decision(False, f"rejected: ramp {s.ramp_hz_per_s} Hz/s outside (0, {self.limits.max_ramp_hz_per_s}] Hz/s")
        self.pending_speed = SpeedSetpoint(s.setpoint_hz, s.ramp_hz_per_s)
        return Decision(True, "accepted: speed set-point")

    def _shock(self, cmd, now_s: float, expires: float) -> Decision:
        if not self.simulated:
            return Decision(False, "refused: shock commands are accepted only by a simulated rig")
        s = cmd.shock
        if not (math.isfinite(s.amplitude_a) and 0 < s.amplitude_a <= self.limits.shock_max_current_a):
            lim = self.limits.shock_max_current_a
            return Decision(False, f"rejected: shock amplitude {s.amplitude_a} A outside (0, {lim}] A")
        if not (math.isfinite(s.duration_s) and 0 < s.duration_s <= SHOCK_MAX_DURATION_S):
            return Decision(False, f"rejected: shock duration {s.duration_s} s outside (0, {SHOCK_MAX_DURATION_S}] s")
        if not math.isfinite(s.phase_deg):
            return Decision(False, "rejected: shock phase must be finite")
        at = s.at_time_s if s.HasField("at_time_s") else None
        if at is not None and not (math.isfinite(at) and now_s <= at <= expires):
            return Decision(False, f"rejected: shock time {at} s outside [now {now_s:.4f}, now + ttl {expires:.4f}] s")
        req = ShockRequest(s.amplitude_a, s.duration_s, s.phase_deg, at, at if at is not None else now_s)
        self.pending_shocks.append(req)
        self.pending_shocks.sort(key=lambda r: r.due_s)  # stable: equal times keep acceptance order
        return Decision(True, "accepted: shock scheduled", at if at is not None else now_s)
