"""The operator's switch of relevitate on the bus, over real Zenoh sessions (peers on loopback, scouting off).

relevitate's node runs on one session with its Service; the test's session is the monitor (statuses on the status
key), the controller's listener (every command on cmd/controller/*) and the operator (`set_mode_over_bus`, the
function behind `ambguard relevitate --set-mode`). The supervisor's method is SMC (the paper's §4.2): it needs
neither frames nor a baseline, so a persistent contact in the statuses alone makes it command.

- mode off: relevitate acknowledges it, says it in its Health and in an event naming who asked, and commands
  nothing on a persistent contact; mode auto again: it acts on that same contact;
- a command on cmd/relevitate that is not a mode is refused and acknowledged as refused;
- `ambguard relevitate --set-mode advise` (its own process) gets relevitate's acknowledgement and exits 0.
"""

from __future__ import annotations

import subprocess
import sys

import pytest
import zenoh
from helpers import Inbox, wait_for
from test_relevitate_supervisor import rub, status, tdb

from bus import ambguard_pb2 as pb
from bus import codec, keys
from bus.service import Service, ask
from bus.session import Publisher, free_port, loopback_config
from bus.subscriber import Subscriber
from monitor import wire
from relevitate.node import OPERATOR, RelevitateNode, set_mode_over_bus
from relevitate.settings import Settings
from relevitate.supervisor import ARMED, IDLE, Supervisor
from rigconfig import load_rig

RIG = load_rig()
RIG_ID = RIG.rig_id
PERIOD_S = 0.04  # the monitor's status period (monitor.settings), the supervisor's step


class Bus:
    def __init__(self):
        self.port = free_port()
        self.s_rel = zenoh.open(loopback_config(self.port))
        self.s_test = zenoh.open(loopback_config(0, [self.port]))
        self.svc = Service(self.s_rel, RIG_ID, "relevitate", health_period_s=0.2)
        self.svc.start()
        sup = Supervisor(Settings.from_rig(RIG, methods=("smc",), max_attempts=1, ack_timeout_s=5.0))
        self.node = RelevitateNode(self.svc, RIG, sup, stale_s=30.0)
        self.commands, self.events = Inbox(), Inbox()
        self.subs = [Subscriber(self.s_test, keys.cmd_controller_all(RIG_ID), pb.ControllerCommand, self.commands,
                                rig_id=RIG_ID),
                     Subscriber(self.s_test, keys.events(RIG_ID), pb.Event, self.events, rig_id=RIG_ID)]
        self.status_pub = Publisher(self.s_test, keys.status(RIG_ID), pb.MonitorStatus)
        self.t = 0.0
        self.seq = 0
        assert wait_for(lambda: self.status_pub.matching, 10)

    def feed(self, plane, n: int) -> None:
        """n statuses, one status period apart in source time; returns once the node has handled them all."""
        want = self.node.c["statuses"] + n
        for _ in range(n):
            self.t += PERIOD_S
            self.seq += 1
            self.status_pub.put(wire.status_message(status(self.t, plane), RIG_ID, self.seq))
        assert wait_for(lambda: self.node.c["statuses"] >= want, 10), self.node.counters()

    def mode_events(self) -> list[pb.Event]:
        return [e for e in self.events.snapshot() if e.header.producer == "relevitate"
                and e.kind == pb.EVENT_KIND_SUPERVISOR_STATE and "operator mode" in e.text]

    def health_message(self) -> str:
        got = [a for a in ask(self.s_test, keys.health_stats(RIG_ID, "relevitate"), 2.0) if a.payload]
        return codec.decode(pb.Health, got[0].payload).message if got else "<no health>"

    def close(self) -> None:
        for s in self.subs:
            s.close()
        self.status_pub.close()
        self.svc.stop()
        self.s_test.close()
        self.s_rel.close()


@pytest.fixture
def bus():
    b = Bus()
    yield b
    b.close()


def test_mode_off_commands_nothing_on_a_persistent_contact_and_auto_acts_on_it(bus):
    bus.feed(tdb(), 10)
    assert bus.node.state == ARMED

    ack = set_mode_over_bus(bus.s_test, RIG_ID, "off", reason="TDB inspection")
    assert ack is not None and ack.accepted and "mode off" in ack.reason, ack
    assert bus.node.state == IDLE
    assert wait_for(lambda: bus.mode_events(), 5)
    off = bus.mode_events()[0]
    assert "operator mode off" in off.text and f"asked by {OPERATOR}" in off.text and "TDB inspection" in off.text
    assert wait_for(lambda: "mode off" in bus.health_message(), 5), bus.health_message()

    bus.feed(rub(), 25)  # 1 s of persistent contact: in auto the supervisor starts SMC on the first one
    assert bus.node.state == IDLE
    ack = set_mode_over_bus(bus.s_test, RIG_ID, "auto")
    assert ack is not None and ack.accepted, ack
    # The ack left relevitate after anything it commanded while off, on the same link at the same priority.
    assert bus.commands.snapshot() == []

    bus.feed(rub(), 3)
    assert wait_for(lambda: bus.commands.snapshot(), 5), bus.node.counters()
    first = bus.commands.snapshot()[0]
    assert first.WhichOneof("body") == "smc" and first.smc.enabled and first.issuer == "relevitate"
    assert wait_for(lambda: len(bus.mode_events()) == 2, 5)
    assert "operator mode auto (was off)" in bus.mode_events()[1].text
    assert wait_for(lambda: "mode" not in bus.health_message(), 5), bus.health_message()


def test_a_command_that_is_not_a_mode_is_refused(bus):
    acks = Inbox()
    sub = Subscriber(bus.s_test, keys.ack_relevitate(RIG_ID), pb.CommandAck, acks, rig_id=RIG_ID)
    pub = Publisher(bus.s_test, keys.cmd_relevitate(RIG_ID), pb.ControllerCommand)
    try:
        assert wait_for(lambda: pub.matching, 10)
        pub.put(pb.ControllerCommand(header=codec.make_header(RIG_ID, 1, 0.0, "operator"), command_id="c1",
                                     issuer="operator", ttl_s=1.0, cancel_all=pb.CancelAll()))
        assert wait_for(lambda: len(acks) == 1, 5)
        a = acks.snapshot()[0]
        assert a.command_id == "c1" and not a.accepted and "cancel_all" in a.reason
        assert bus.node.c["mode_refused"] == 1 and bus.node.sup.mode == "auto"
    finally:
        pub.close()
        sub.close()


def test_the_cli_switch_waits_for_the_acknowledgement(bus):
    r = subprocess.run([sys.executable, "-m", "ambguard.cli", "relevitate", "--set-mode", "advise", "--reason",
                        "commissioning", "--timeout-s", "30", "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{bus.port}"]'],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "accepted: mode advise" in r.stdout
    assert bus.node.sup.mode == "advise"
    assert wait_for(lambda: bus.mode_events(), 5)
    assert "commissioning" in bus.mode_events()[0].text
