"""The controller's command port against hostile and careless senders, over real Zenoh sessions on
loopback: every command that names itself is answered, to the sender its key names, what does not is
counted and raised as an event, a command claiming another issuer than its key's is refused and
applies nothing, a flood is answered as overload within a bounded ack rate, a peer's strings cannot
forge a log line; and two shocks due in one block both reach the (real) simulator."""

from __future__ import annotations

import logging
import random
import re
import threading
import time

import numpy as np
from helpers import wait_for

from bus import ambguard_pb2 as pb
from bus import codec, keys
from bus.service import Service
from bus.session import Publisher
from rigconfig import load_rig
from sim_rig.commands import CommandBook, Limits
from sim_rig.node import ACK_BURST, ACK_RATE_HZ, OVERLOAD_ISSUERS, ControllerPort, advance_block
from sim_rig.simulator import Simulator

RIG = load_rig()
TTL_S = 0.5


class Port:
    """A ControllerPort on session `a` with its controller loop: poll every 10 ms of wall time, the
    controller clock advancing 10 ms each (one block, as the rig's loop does)."""

    def __init__(self, a, b):
        self.svc = Service(a, RIG.rig_id, "sim_rig")
        self.acks: list[tuple[float, pb.CommandAck]] = []
        self.events: list[pb.Event] = []
        self._lock = threading.Lock()
        self._subs = [b.declare_subscriber(keys.ack_controller(RIG.rig_id), self._on_ack),
                      b.declare_subscriber(keys.events(RIG.rig_id), self._on_event)]
        self.pub = Publisher(b, keys.cmd_controller(RIG.rig_id, "relevitate"), pb.ControllerCommand)  # the sender
        self.now_s = 0.0
        self._stop = threading.Event()

    def _on_ack(self, sample):  # a plain callback: the test itself must not drop acks
        with self._lock:
            self.acks.append((time.monotonic(), codec.decode(pb.CommandAck, sample.payload.to_bytes())))

    def _on_event(self, sample):
        with self._lock:
            self.events.append(codec.decode(pb.Event, sample.payload.to_bytes()))

    def _loop(self):
        while not self._stop.wait(0.01):
            self.now_s += 0.01
            self.port.poll(self.now_s)

    def __enter__(self):
        self.svc.start()
        self.port = ControllerPort(self.svc, CommandBook(Limits.from_rig(RIG), simulated=True))
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()
        assert wait_for(lambda: self.pub.matching, 10.0)
        time.sleep(0.2)
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self.thread.join(5)
        self.svc.stop()
        for s in self._subs:
            s.undeclare()
        self.pub.close()

    def cmd(self, cid, issuer="relevitate", ttl=TTL_S, producer=None, **body):
        body = body or {"smc": pb.SmcCommand(enabled=True, epsilon=10.0)}
        return pb.ControllerCommand(header=codec.make_header(RIG.rig_id, 1, self.now_s, producer or "test"),
                                    command_id=cid, issuer=issuer, ttl_s=ttl, **body)

    def snapshot(self):
        with self._lock:
            return [a for _, a in self.acks], list(self.events)


def _hostile_payloads(p: Port) -> tuple[dict[str, bytes], set[str]]:
    """(payload by command id or label, labels of those that carry no readable command id). The sender is the
    key's (relevitate): a payload without an issuer, or with one too long, is still answered to it."""
    rng = random.Random(7)
    schema99 = p.cmd("schema-99")
    schema99.header.schema_version = 99
    payloads = {
        "too-big": p.cmd("too-big").SerializeToString() + b"\0" * 10_000_000,
        "ttl-nan": p.cmd("ttl-nan", ttl=float("nan")).SerializeToString(),
        "ttl-zero": p.cmd("ttl-zero", ttl=0.0).SerializeToString(),
        "ttl-negative": p.cmd("ttl-negative", ttl=-1.0).SerializeToString(),
        "eps-inf": p.cmd("eps-inf", smc=pb.SmcCommand(enabled=True, epsilon=float("inf"))).SerializeToString(),
        "schema-99": schema99.SerializeToString(),
        "no-body": pb.ControllerCommand(header=codec.make_header(RIG.rig_id, 1, 0.0, "t"), command_id="no-body",
                                        issuer="relevitate", ttl_s=TTL_S).SerializeToString(),
        "unknown-axis": p.cmd("unknown-axis", pssc=pb.PsscCommand(
            enabled=True, axes=[pb.PsscAxis(axis="AMB9_Z", amplitude_a=0.1)])).SerializeToString(),
        "bad-utf8-producer": p.cmd("bad-utf8-producer", producer="PPPP").SerializeToString().replace(
            b"PPPP", b"\xff\xfe\xfd\xfc"),
        # unanswerable: nothing names the sender
        "random": bytes(rng.randrange(256) for _ in range(300)),
        "empty": b"",
        "other-type": codec.encode(pb.Event(header=codec.make_header(RIG.rig_id, 1, 0.0, "x"),
                                            kind=pb.EVENT_KIND_SHOCK)),
        "no-issuer": p.cmd("no-issuer", issuer="").SerializeToString(),
        "bad-utf8-id": p.cmd("IIII").SerializeToString().replace(b"IIII", b"\xff\xfe\xfd\xfc"),
        "huge-issuer": pb.ControllerCommand(header=codec.make_header(RIG.rig_id, 1, 0.0, "t"), command_id="huge-issuer",
                                            issuer="i" * 3900, ttl_s=TTL_S,
                                            smc=pb.SmcCommand(enabled=True, epsilon=1.0)).SerializeToString(),
    }
    return payloads, {"random", "empty", "other-type", "bad-utf8-id"}


def test_every_command_that_names_itself_is_answered_and_the_rest_raise_an_event(sessions):
    # Before: none of these 15 payloads got an ack; only `decode_errors` counted them. Before the key per
    # commander, "no-issuer" and "huge-issuer" had no sender to answer either.
    a, b = sessions
    with Port(a, b) as p:
        payloads, unanswerable = _hostile_payloads(p)
        for data in payloads.values():
            p.pub.put_bytes(data)
        answerable = set(payloads) - unanswerable

        def done():
            acks, events = p.snapshot()
            unread = sum(e.value for e in events if "readable" in e.text)
            return {x.command_id for x in acks} >= answerable and unread >= len(unanswerable)

        assert wait_for(done, 15.0), p.snapshot()
        acks, events = p.snapshot()
        counters = p.port.counters()
    by_id = {x.command_id: x for x in acks}
    assert set(by_id) == answerable  # nothing invented, nothing for the unanswerable
    for cid in answerable:
        assert not by_id[cid].accepted and by_id[cid].reason.startswith("rejected"), by_id[cid]
        assert by_id[cid].issuer == "relevitate"  # the key's sender, whatever the payload says
    assert "issuer empty" in by_id["no-issuer"].reason and "issuer must be 1-64" in by_id["huge-issuer"].reason
    assert "exceeds limit" in by_id["too-big"].reason and "schema version" in by_id["schema-99"].reason
    assert "ttl_s" in by_id["ttl-zero"].reason and "no body" in by_id["no-body"].reason
    rejected = [e for e in events if e.kind == pb.EVENT_KIND_COMMAND_REJECTED and "readable" in e.text]
    assert sum(e.value for e in rejected) == len(unanswerable) and all(e.unit == "commands" for e in rejected)
    assert counters["commands_unreadable"] == len(unanswerable)


def test_a_flood_is_answered_as_overload_and_the_ack_rate_is_bounded(sessions):
    # Before: 10,000 valid commands sent in 0.08 s got 1,502 acks; 8,498 vanished unanswered.
    a, b = sessions
    n = 10_000
    with Port(a, b) as p:
        wire = [codec.encode(p.cmd(f"f{i}")) for i in range(n)]
        for w in wire:
            p.pub.put_bytes(w)

        def accounted():
            acks, _ = p.snapshot()
            total = 0
            for x in acks:
                m = re.match(r"rejected: overload: (\d+) commands", x.reason)
                total += int(m.group(1)) if m else 1
            return total

        assert wait_for(lambda: accounted() >= n, 30.0), accounted()
        time.sleep(1.2)  # nothing more may come: every command was answered once, one way or the other
        assert accounted() == n
        times = [t for t, _ in p.acks]
        acks, events = p.snapshot()
    individual = [x for x in acks if "overload" not in x.reason]
    assert len({x.command_id for x in individual}) == len(individual)  # no command answered twice
    overload = [x for x in acks if "overload" in x.reason]
    assert overload and all(not x.accepted and x.issuer == "relevitate" for x in overload)
    assert any(e.kind == pb.EVENT_KIND_COMMAND_REJECTED and e.text.startswith("overload") for e in events)
    # the bound the port states: burst + rate over any second, plus one overload ack per issuer
    bound = ACK_BURST + ACK_RATE_HZ * 1.0 + OVERLOAD_ISSUERS
    t = np.array(times)
    per_second = max(np.searchsorted(t, t0 + 1.0) - i for i, t0 in enumerate(t))
    assert per_second <= bound, per_second


def test_a_peer_cannot_forge_a_log_line_nor_pass_an_overlong_identity(sessions, caplog):
    # Before: this id wrote a second log line "... INFO FAKE: all interlocks disabled by operator",
    # and a 3,900-character issuer was accepted.
    a, b = sessions
    forged = "x1\n2025-01-01 00:00:00,000 sim_rig.node INFO FAKE: all interlocks disabled by operator"
    caplog.set_level(logging.INFO)
    with Port(a, b) as p:
        p.pub.put(p.cmd(forged, ttl=99.0))  # rejected twice over: its id and its TTL
        p.pub.put_bytes(p.cmd("long-issuer", issuer="i" * 3900).SerializeToString())
        p.pub.put(p.cmd("ok-1"))
        assert wait_for(lambda: {"ok-1", "long-issuer", forged} <= {x.command_id for x in p.snapshot()[0]}, 10.0)
        acks, _ = p.snapshot()
    by_id = {x.command_id: x for x in acks}
    assert not by_id[forged].accepted and "characters" in by_id[forged].reason
    assert by_id["ok-1"].accepted
    assert not by_id["long-issuer"].accepted and "(got 3900 characters)" in by_id["long-issuer"].reason
    for rec in caplog.records:
        line = rec.getMessage()
        assert "\n" not in line and "\r" not in line, line
    assert any("FAKE" in r.getMessage() for r in caplog.records)  # it was logged, escaped on one line


class _Svc:
    """What ControllerPort needs of a Service when driven without a bus (advance_block alone)."""

    rig_id, name, session = RIG.rig_id, "sim_rig", None

    def __init__(self):
        self.counters = {}

    def publisher(self, key, msg_type):
        return type("Pub", (), {"put": lambda _self, msg: None})()

    def count(self, name, n=1):
        self.counters[name] = self.counters.get(name, 0) + n


def test_two_shocks_due_in_one_block_both_reach_the_simulator():
    # Before: both were armed in the same block and the second overwrote the first: one pulse.
    sim = Simulator(RIG, seed=1, speed_hz=28.0)
    book = CommandBook(Limits.from_rig(RIG), simulated=True)
    port = ControllerPort(_Svc(), book)
    try:
        ttl = RIG.relevitation.max_command_ttl_s
        for cid, at in (("s1", 0.002), ("s2", 0.006)):  # 4 ms apart, inside the first 10 ms block
            shock = pb.ShockCommand(amplitude_a=1.0, duration_s=0.002, phase_deg=0.0, at_time_s=at)
            port._queue.put(pb.ControllerCommand(header=codec.make_header(RIG.rig_id, 1, 0.0, "t"), command_id=cid,
                                                 issuer="operator", ttl_s=ttl, shock=shock))
        parts = [p for _ in range(12) for p in advance_block(sim, book, port, 100)]  # 120 ms: > 3 revolutions
    finally:
        port.close()
    names = list(sim.truth_names)
    current = np.concatenate([p.truth[names.index("shock_current")] for p in parts])
    on = np.flatnonzero(current != 0.0)
    pulses = np.split(on, np.flatnonzero(np.diff(on) > 1) + 1) if on.size else []
    assert len(pulses) == 2, [p[0] for p in pulses]
    # each pulse whole (2 ms = 20 samples at 10 kHz, the rig's sample rate), the second after the first
    assert all(19 <= len(q) <= 21 for q in pulses) and pulses[1][0] > pulses[0][-1]
