"""The simulated rig on a real Zenoh session: raw/truth blocks, and the controller's command port asserted in sample time."""

from __future__ import annotations

import queue
import threading
import time

import numpy as np
import pytest
from helpers import wait_matching, wait_subscribed

from bus import ambguard_pb2 as pb
from bus import codec, keys
from bus.service import Service
from bus.session import Publisher
from bus.subscriber import Subscriber
from rigconfig import load_rig
from sim_rig.commands import CommandBook, Limits
from sim_rig.node import ControllerPort, serve, warm_up
from sim_rig.simulator import Simulator

RIG = load_rig()
TS = 1.0 / RIG.controller.sample_rate_hz


class RigThread:
    """The node's serve loop in a thread on session `a` (the same code `ambguard rig` runs)."""

    def __init__(self, session, simulated=True, pace=3.0, duration_s=4.0, **sim_kw):
        self.sim = Simulator(RIG, seed=1, speed_hz=28.0, **sim_kw)
        warm_up(self.sim)
        self.book = CommandBook(Limits.from_rig(RIG), simulated=simulated)
        self.svc = Service(session, RIG.rig_id, "sim_rig", source_clock=lambda: self.sim.time_s)
        self.svc.start()
        self.port = ControllerPort(self.svc, self.book)
        self.thread = threading.Thread(target=serve, args=(self.svc, self.sim, self.book, self.port, RIG.rig_id,
                                                           pace, 100, duration_s), daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.svc.request_stop()
        self.thread.join(30)
        self.svc.stop()


def _collect(session, key, msg_type):
    q: queue.SimpleQueue = queue.SimpleQueue()
    return Subscriber(session, key, msg_type, q.put, rig_id=RIG.rig_id), q


def _drain(q, until, timeout_s=20.0):
    out = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not until(out):
        try:
            out.append(q.get(timeout=0.1))
        except queue.Empty:
            pass
    return out


def _cmd(cid, ttl, body, issuer="relevitate"):
    return pb.ControllerCommand(header=codec.make_header(RIG.rig_id, 1, 0.0, issuer), command_id=cid, issuer=issuer,
                                ttl_s=ttl, **body)


def _pssc(amp):
    return {"pssc": pb.PsscCommand(enabled=True, axes=[pb.PsscAxis(axis=a, amplitude_a=amp, phase_rad=0.0)
                                                        for a in RIG.axis_names])}


def test_rig_publishes_raw_and_truth_blocks_in_sequence(sessions):
    a, b = sessions
    raw_sub, raw_q = _collect(b, keys.raw(RIG.rig_id), pb.RawBlock)
    truth_sub, truth_q = _collect(b, keys.truth(RIG.rig_id), pb.TruthBlock)
    assert wait_subscribed(a, keys.raw(RIG.rig_id), keys.truth(RIG.rig_id)), "no route to the subscribers"
    # Paced (here 3x real time) as a rig runs; at --pace max the DROP policy may shed blocks by design.
    with RigThread(a, pace=3.0, duration_s=1.0) as rig:
        raws = _drain(raw_q, lambda o: len(o) >= 100)
        truths = _drain(truth_q, lambda o: len(o) >= 100)
    assert [m.header.sequence for m in raws] == list(range(1, 101))  # none lost on healthy loopback
    assert len(truths) == 100 and all(m.truth for m in truths)
    first = codec.block_array(raws[0])
    assert first.shape == (len(codec.RAW_CHANNELS), 100) and list(raws[0].channel_names) == list(codec.RAW_CHANNEL_NAMES)
    # Source time is the rig's clock: block k starts at (k-1)·100 samples.
    assert raws[10].header.source_time_s == pytest.approx(10 * 100 * TS)
    # Speed channel carries the set speed; probes sit near the configured offset voltage.
    assert np.allclose(codec.block_array(raws[-1])[codec.RAW_SPEED], 28.0)
    assert abs(float(np.median(first[codec.RAW_PROBES])) - RIG.sensors.offset_v) < 5.0
    assert rig.svc.counters["blocks_published"] == 100
    raw_sub.close()
    truth_sub.close()


def test_commands_beyond_limits_rejected_and_pssc_lapses_within_its_ttl(sessions):
    a, b = sessions
    ack_sub, ack_q = _collect(b, keys.ack_controller(RIG.rig_id), pb.CommandAck)
    truth_sub, truth_q = _collect(b, keys.truth(RIG.rig_id), pb.TruthBlock)
    cmd_pub = Publisher(b, keys.cmd_controller(RIG.rig_id, "relevitate"), pb.ControllerCommand)
    assert wait_subscribed(a, keys.ack_controller(RIG.rig_id), keys.truth(RIG.rig_id)), "no route to the subscribers"
    ttl = 0.25
    with RigThread(a, pace=2.0, duration_s=3.0):
        assert wait_matching(cmd_pub), "the controller port never subscribed to commands"
        cmd_pub.put(_cmd("too-big", ttl, _pssc(RIG.relevitation.pssc_max_current_a + 0.5)))
        cmd_pub.put(_cmd("ok", ttl, _pssc(0.3)))
        acks = _drain(ack_q, lambda o: len(o) >= 2)
        truths = _drain(truth_q, lambda o: bool(o) and o[-1].header.source_time_s > acks[-1].expires_at_s + 0.2)
    by_id = {m.command_id: m for m in acks}
    assert not by_id["too-big"].accepted and "amplitude" in by_id["too-big"].reason
    ok = by_id["ok"]
    assert ok.accepted and ok.expires_at_s == pytest.approx(ok.controller_time_s + ttl)
    # In the controller's sample time: the PSSC current is on after acceptance and off from the expiry sample.
    t = np.concatenate([m.header.source_time_s + np.arange(m.n_samples) * TS for m in truths])
    arr = np.concatenate([codec.block_array(m) for m in truths], axis=1)
    names = list(truths[0].channel_names)
    pssc = arr[names.index("pssc_AMB1_A")]
    on = (t >= ok.controller_time_s) & (t < ok.expires_at_s - TS / 2)
    assert np.max(np.abs(pssc[on])) == pytest.approx(0.3, rel=0.02)
    assert np.all(pssc[t >= ok.expires_at_s - TS / 2] == 0.0)
    assert np.all(pssc[t < ok.controller_time_s - TS / 2] == 0.0)
    ack_sub.close()
    truth_sub.close()
    cmd_pub.close()


def test_shock_refused_by_a_non_simulated_controller(sessions):
    a, b = sessions
    ack_sub, ack_q = _collect(b, keys.ack_controller(RIG.rig_id), pb.CommandAck)
    cmd_pub = Publisher(b, keys.cmd_controller(RIG.rig_id, "operator"), pb.ControllerCommand)
    assert wait_subscribed(a, keys.ack_controller(RIG.rig_id)), "no route to the ack subscriber"
    with RigThread(a, simulated=False, pace=2.0, duration_s=2.0):
        assert wait_matching(cmd_pub), "the controller port never subscribed to commands"
        cmd_pub.put(_cmd("shock", 1.0, {"shock": pb.ShockCommand(amplitude_a=3.0, duration_s=0.012, phase_deg=0.0)},
                         issuer="operator"))
        acks = _drain(ack_q, lambda o: len(o) >= 1)
    assert acks and not acks[0].accepted and acks[0].reason.startswith("refused")
    ack_sub.close()
    cmd_pub.close()


def test_a_command_claiming_another_issuer_is_refused_and_applies_nothing(sessions):
    """On the operator's key a 0.3 A PSSC claims issuer relevitate: refused with the reason, answered to the
    operator (the sender its key names), raised as COMMAND_REJECTED, and no PSSC current in the simulator's
    truth over its would-be TTL. The same PSSC under the operator's own name is refused too: its grant
    (bus.registry.CONTROLLER_GRANTS) has speed, shock and cancel all, not compensation. The operator's own
    cancel all after them is accepted (the port was listening)."""
    a, b = sessions
    rig_id = RIG.rig_id
    ack_sub, ack_q = _collect(b, keys.ack_controller(rig_id), pb.CommandAck)
    ev_sub, ev_q = _collect(b, keys.events(rig_id), pb.Event)
    truth_sub, truth_q = _collect(b, keys.truth(rig_id), pb.TruthBlock)
    cmd_pub = Publisher(b, keys.cmd_controller(rig_id, "operator"), pb.ControllerCommand)
    assert wait_subscribed(a, keys.ack_controller(rig_id), keys.events(rig_id), keys.truth(rig_id)), "no routes"
    ttl = 0.25
    with RigThread(a, pace=2.0, duration_s=2.0) as rig:
        assert wait_matching(cmd_pub), "the controller port never subscribed to commands"
        cmd_pub.put(_cmd("spoof", ttl, _pssc(0.3), issuer="relevitate"))
        cmd_pub.put(_cmd("own-pssc", ttl, _pssc(0.3), issuer="operator"))
        cmd_pub.put(_cmd("own", ttl, {"cancel_all": pb.CancelAll()}, issuer="operator"))
        acks = _drain(ack_q, lambda o: len(o) >= 3)
        truths = _drain(truth_q, lambda o: bool(o) and o[-1].header.source_time_s > acks[-1].controller_time_s + 2 * ttl)
        events = _drain(ev_q, lambda o: sum(e.kind == pb.EVENT_KIND_COMMAND_REJECTED for e in o) >= 2, 5.0)
        counters = rig.port.counters()
    by_id = {m.command_id: m for m in acks}
    spoof = by_id["spoof"]
    assert (spoof.issuer, spoof.accepted) == ("operator", False)
    assert spoof.reason == ("rejected: issuer relevitate is not the sender operator (a commander puts on its own key, "
                            "cmd/controller/<issuer>)")
    own_pssc = by_id["own-pssc"]
    assert (own_pssc.issuer, own_pssc.accepted) == ("operator", False)
    assert own_pssc.reason == "rejected: operator may not send pssc commands (it may send: cancel_all, shock, speed)"
    assert (by_id["own"].issuer, by_id["own"].accepted) == ("operator", True)
    rejected = [e for e in events if e.kind == pb.EVENT_KIND_COMMAND_REJECTED]
    assert len(rejected) == 2 and rejected[0].text.startswith("spoof from operator: rejected: issuer relevitate")
    assert rejected[1].text.startswith("own-pssc from operator: rejected: operator may not send pssc")
    assert counters["commands_wrong_issuer"] == 1 and counters["commands_received"] == 3
    names = list(truths[0].channel_names)
    arr = np.concatenate([codec.block_array(m) for m in truths], axis=1)
    pssc_rows = [names.index(f"pssc_{ax}") for ax in RIG.axis_names]
    assert arr.shape[1] >= 2 * ttl / TS and np.all(arr[pssc_rows] == 0.0)  # no compensation, on any axis
    for s in (ack_sub, ev_sub, truth_sub, cmd_pub):
        s.close()


def test_warm_up_leaves_the_simulation_exactly_where_it_was():
    cold = Simulator(RIG, seed=7, speed_hz=28.0)
    warm = Simulator(RIG, seed=7, speed_hz=28.0)
    warm_up(warm)
    a, b = cold.advance(300), warm.advance(300)
    assert a.t0_s == b.t0_s == 0.0
    np.testing.assert_array_equal(a.raw, b.raw)  # same state and the same noise sequence
    np.testing.assert_array_equal(a.truth, b.truth)


class _FakeSim:
    """Records, per simulated sample, whether PSSC was on and which shocks were armed (no physics)."""

    def __init__(self, ts=TS):
        self.ts, self.k, self.pssc_on, self.per_sample, self.armed = ts, 0, False, [], []

    @property
    def time_s(self):
        return self.k * self.ts

    def set_pssc(self, amplitudes_a, phases_rad, enabled):
        assert len(amplitudes_a) == len(RIG.axis_names)
        self.pssc_on = enabled

    def set_smc(self, enabled, epsilon=None):
        pass

    def trigger_shock(self, phase_deg, at_time_s=None, amplitude_a=None, duration_s=None):
        self.armed.append((self.time_s, at_time_s))

    def advance(self, n):
        self.per_sample += [self.pssc_on] * n
        self.k += n
        return n


class _FakeService:
    """What ControllerPort needs of a Service, without a session: commands are fed to its queue."""

    rig_id, name = RIG.rig_id, "sim_rig"

    def __init__(self):
        self.counters, self.sent = {}, []

    def publisher(self, key, msg_type):
        return type("Pub", (), {"put": lambda _self, msg: self.sent.append(msg)})()

    def subscribe(self, key, msg_type, handler):
        pass

    def count(self, name, n=1):
        self.counters[name] = self.counters.get(name, 0) + n


def _port():
    from sim_rig.node import ControllerPort

    book = CommandBook(Limits.from_rig(RIG), simulated=True)
    return book, ControllerPort(_FakeService(), book)


def test_a_ttl_shorter_than_a_block_stops_compensation_on_its_sample_and_is_counted():
    from sim_rig.node import advance_block

    sim = _FakeSim()
    book, port = _port()
    port._queue.put(_cmd("short", 35 * TS, _pssc(0.3)))  # 35 samples: lapses inside the first block
    assert sum(advance_block(sim, book, port, 100)) == 100
    assert sim.per_sample == [True] * 35 + [False] * 65
    assert port.svc.counters["commands_lapsed"] == 1 and book.pssc is None


def test_a_scheduled_shock_is_armed_in_its_block_and_cancel_all_withdraws_it_before():
    from sim_rig.node import advance_block

    sim = _FakeSim()
    book, port = _port()
    shock = pb.ShockCommand(amplitude_a=1.0, duration_s=0.012, phase_deg=0.0, at_time_s=250 * TS)
    port._queue.put(_cmd("s1", RIG.relevitation.max_command_ttl_s, {"shock": shock}, issuer="operator"))
    advance_block(sim, book, port, 100)
    assert sim.armed == [] and len(book.pending_shocks) == 1  # due in the third block, still cancellable
    advance_block(sim, book, port, 100)
    advance_block(sim, book, port, 100)
    assert sim.armed == [(200 * TS, 250 * TS)]
    sim2 = _FakeSim()
    book2, port2 = _port()
    port2._queue.put(_cmd("s1", RIG.relevitation.max_command_ttl_s, {"shock": shock}, issuer="operator"))
    advance_block(sim2, book2, port2, 100)
    port2._queue.put(_cmd("c", 0.1, {"cancel_all": pb.CancelAll()}))
    for _ in range(3):
        advance_block(sim2, book2, port2, 100)
    assert sim2.armed == [] and book2.pending_shocks == []


def test_a_command_flood_is_refused_beyond_the_queue_bound_and_every_command_answered(sessions):
    from sim_rig.node import MAX_PENDING_COMMANDS

    a, b = sessions
    ack_sub, ack_q = _collect(b, keys.ack_controller(RIG.rig_id), pb.CommandAck)
    cmd_pub = Publisher(b, keys.cmd_controller(RIG.rig_id, "relevitate"), pb.ControllerCommand)
    svc = Service(a, RIG.rig_id, "sim_rig")
    with svc:
        port = ControllerPort(svc, CommandBook(Limits.from_rig(RIG), simulated=True))
        assert wait_matching(cmd_pub) and wait_subscribed(a, keys.ack_controller(RIG.rig_id)), "no routes"
        n = MAX_PENDING_COMMANDS + 40
        for i in range(n):  # nobody polls: the controller loop is stalled
            cmd_pub.put(_cmd(f"f{i}", 0.5, _pssc(0.1)))
        busy = _drain(ack_q, lambda o: len(o) >= n - MAX_PENDING_COMMANDS)
        port.poll(1.0)  # the loop comes back and judges what it queued
        judged = _drain(ack_q, lambda o: len(o) >= MAX_PENDING_COMMANDS)
    assert len(busy) == n - MAX_PENDING_COMMANDS and all("busy" in m.reason and not m.accepted for m in busy)
    assert len(judged) == MAX_PENDING_COMMANDS and all(m.accepted for m in judged)
    assert {m.command_id for m in busy + judged} == {f"f{i}" for i in range(n)}  # every command answered
    ack_sub.close()
    cmd_pub.close()
