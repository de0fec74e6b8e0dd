"""The service registry: each bus topic's message type, key, nominal rate, QoS and recording flag,
and the liveness checks derived from it (after openpilot's cereal/services.py and SubMaster)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from google.protobuf.message import Message

from bus import ambguard_pb2 as pb
from bus import keys

# Sample blocks: 10 kHz / 100 samples per block = 100 blocks/s.
BLOCK_RATE_HZ = 100.0


@dataclass(frozen=True)
class Topic:
    name: str
    msg_type: type[Message]
    key: Callable[[str], str]   # rig_id -> key expression
    rate_hz: float              # nominal; 0 for sporadic topics (no frequency check)
    recorded: bool              # daq's MCAP recorder writes it
    # Delivery: high-rate data DROP under congestion so that a slow subscriber never blocks a
    # producer (loss shows as sequence gaps); commands, acks and events BLOCK (reliable, rare).
    drop_when_congested: bool
    # A topic with a key per sender: (rig_id, sender) -> the key one sender puts on; `key` is then the selector
    # of every sender's. The controller's commands: the sender is the issuer, bound to its identity by the ACL.
    sender_key: Callable[[str, str], str] | None = None


TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic("raw", pb.RawBlock, keys.raw, BLOCK_RATE_HZ, True, True),
        Topic("frames", pb.FrameBlock, keys.frames, BLOCK_RATE_HZ, True, True),
        Topic("truth", pb.TruthBlock, keys.truth, BLOCK_RATE_HZ, True, True),
        Topic("status", pb.MonitorStatus, keys.status, 20.0, True, True),
        Topic("events", pb.Event, keys.events, 0.0, True, False),
        Topic("cmd_controller", pb.ControllerCommand, keys.cmd_controller_all, 0.0, True, False, keys.cmd_controller),
        Topic("ack_controller", pb.CommandAck, keys.ack_controller, 0.0, True, False),
        # The operator's mode switch of relevitate and its acknowledgement: the command envelope and ack of the
        # controller's port (body `mode`) on keys of their own; recorded, so a recording says who switched what.
        Topic("cmd_relevitate", pb.ControllerCommand, keys.cmd_relevitate, 0.0, True, False),
        Topic("ack_relevitate", pb.CommandAck, keys.ack_relevitate, 0.0, True, False),
    )
}

# The commanders' roles: each one's command key is cmd/controller/<role> and its identity's role is the same name.
RELEVITATE = "relevitate"  # the re-levitation supervisor, the one automatic commander
OPERATOR = "operator"      # the operator's tool; also the one switch of relevitate's mode (cmd/relevitate)

# What each commander may tell the AMB controller (the body of a ControllerCommand on its own key,
# cmd/controller/<issuer>, which the router's ACL gives to that identity alone): relevitate compensates and
# cancels; the operator's tool moves a simulated rig (speed, shock) and may cancel everything, the one safe
# action. Any other issuer, or any other body, the controller refuses (sim_rig.commands.CommandBook).
CONTROLLER_GRANTS: dict[str, frozenset[str]] = {
    RELEVITATE: frozenset({"pssc", "smc", "cancel_all"}),
    OPERATOR: frozenset({"speed", "shock", "cancel_all"}),
}

HEALTH_RATE_HZ = 1.0
HEALTH_TOPIC = Topic("health", pb.Health, lambda rig: f"{keys.prefix(rig)}/health/*/stats",
                     HEALTH_RATE_HZ, True, True)


def topic_for(msg_type: type[Message]) -> Topic:
    """The registry entry of a message type (Health maps to the per-service stats topic); a type carried on
    several topics (ControllerCommand, CommandAck) maps to its first, whose QoS the others share."""
    if msg_type is pb.Health:
        return HEALTH_TOPIC
    for t in TOPICS.values():
        if t.msg_type is msg_type:
            return t
    raise KeyError(f"{msg_type.__name__} has no bus topic")


def endpoints(rig_id: str) -> dict[str, str]:
    """Every key expression of a rig, by topic name (for `ambguard demo` and docs)."""
    out = {name: t.key(rig_id) for name, t in TOPICS.items()}
    out["health_token"] = f"{keys.prefix(rig_id)}/health/<service>"
    out["health_stats"] = f"{keys.prefix(rig_id)}/health/<service>/stats"
    return out


class Liveness:
    """Is a topic alive and on rate? Pure: the caller passes the (monotonic) time.

    alive = a message arrived within 10 nominal periods; freq_ok = the rate measured over the
    recent window is at least 90 % of nominal (openpilot SubMaster's rules). Sporadic topics
    (rate 0) are always freq_ok and alive once seen.
    """

    ALIVE_PERIODS = 10
    FREQ_OK_FRACTION = 0.9

    def __init__(self, rate_hz: float, window_s: float | None = None):
        self.rate_hz = rate_hz
        self.window_s = window_s if window_s is not None else (
            max(1.0, 10.0 / rate_hz) if rate_hz > 0 else 1.0)
        self._times: list[float] = []
        self.count = 0

    def update(self, t_s: float) -> None:
        self.count += 1
        self._times.append(t_s)
        cutoff = t_s - self.window_s
        if self._times[0] < cutoff:
            self._times = [x for x in self._times if x >= cutoff]

    def alive(self, now_s: float) -> bool:
        if not self._times:
            return False
        if self.rate_hz <= 0:
            return True
        return now_s - self._times[-1] <= self.ALIVE_PERIODS / self.rate_hz

    def freq_hz(self, now_s: float) -> float:
        recent = [x for x in self._times if x >= now_s - self.window_s]
        return len(recent) / self.window_s

    def freq_ok(self, now_s: float) -> bool:
        if self.rate_hz <= 0:
            return True
        return self.freq_hz(now_s) >= self.FREQ_OK_FRACTION * self.rate_hz
