"""`ambguard monitor` over real Zenoh sessions on loopback: frames in, status at >= 20 Hz and events out,
Health, stale input, strict decoding, incident files. The shell is tested around a stand-in core (a
pure function of the frames, below); the chain rig -> daq -> monitor -> record runs the real core."""

from __future__ import annotations

import contextlib
import math
import threading
import time

import numpy as np
import pytest
from helpers import Inbox, wait_for
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bus import ambguard_pb2 as pb
from bus import codec, keys, session
from bus.service import Service
from bus.session import Publisher
from bus.subscriber import Subscriber
from daq.calibration import Calibration
from daq.simrecord import embedded_for
from monitor import api
from monitor.incident import IncidentCapture
from monitor.node import IncidentWriter, MonitorNode, serve
from rigconfig import load_rig

RIG = load_rig()
CAL = Calibration.from_rig(RIG)
CLEARANCE_M = RIG.tdb("TDB1").clearance_m  # rig YAML: 0.45 mm (paper §2.2)
FS = RIG.controller.sample_rate_hz
N = codec.DEFAULT_BLOCK_SAMPLES


class StandInCore:
    """Not the monitor: a pure function of the frames with the core's interface, for testing the shells.
    CONTACT_START when a block's mean S1S2 radius exceeds the TDB1 clearance, PERSISTENT_CONTACT_ALARM
    once it stayed above for `persist_blocks` blocks, CONTACT_END when it falls back."""

    def __init__(self, rig, settings=None, persist_blocks: int = 10):
        self.clearance = rig.tdb("TDB1").clearance_m
        self.persist_blocks = persist_blocks
        self.above = 0
        self.state = api.FREE
        self.t = 0.0
        self.radius = math.nan
        self.contacts = 0

    def process(self, f: api.FrameInput) -> list[api.MonitorEvent]:
        names = list(f.channel_names)
        r = np.hypot(f.data[names.index("S1S2_x")], f.data[names.index("S1S2_y")])
        self.t = f.t0_s + f.data.shape[1] / f.sample_rate_hz
        self.radius = float(r.mean())
        out = []
        if self.radius > self.clearance:
            self.above += 1
            if self.state == api.FREE:
                self.state = api.TRANSIENT
                self.contacts += 1
                out.append(api.MonitorEvent("CONTACT_START", "WARNING", f.t0_s, "TDB1", "radius over clearance",
                                            self.radius, "m"))
            if self.above == self.persist_blocks:
                self.state = api.PERSISTENT
                out.append(api.MonitorEvent("PERSISTENT_CONTACT_ALARM", "CRITICAL", f.t0_s, "TDB1", "held",
                                            self.radius, "m"))
        else:
            if self.state != api.FREE:
                out.append(api.MonitorEvent("CONTACT_END", "INFO", f.t0_s, "TDB1", "free"))
            self.state, self.above = api.FREE, 0
        return out

    def status(self) -> api.StatusSnapshot:
        nan = math.nan
        s12 = api.PlaneState("S1S2", "sensor", self.radius, self.radius, nan, nan, nan, nan, nan, nan, nan)
        tdb = api.PlaneState("TDB1", "tdb", self.radius, self.radius, nan, nan, nan, nan, nan, nan, nan,
                             contact=self.state)
        return api.StatusSnapshot(self.t, 28.0, "keyphasor", (s12,), (tdb,), self.state, None, (),
                                  {"TDB1": {"contact_events": self.contacts, "contact_time_s": 0.0,
                                            "whirl_cycles_in_contact": 0.0}})

    def stale(self, time_s: float) -> list[api.MonitorEvent]:
        self.state = api.UNKNOWN
        return [api.MonitorEvent("STALE_INPUT", "WARNING", time_s, "", "no frames")]


def frame(rig_id: str, seq: int, radius_m: float) -> pb.FrameBlock:
    """A calibrated block of a circular 28 Hz orbit of `radius_m` on every plane (no physics)."""
    t = (seq * N + np.arange(N)) / FS
    w = 2 * np.pi * 28.0
    data = np.zeros((len(CAL.frame_channels), N))
    for p in range(len(CAL.planes)):
        data[2 * p], data[2 * p + 1] = radius_m * np.cos(w * t), radius_m * np.sin(w * t)
    names = [c.name for c in CAL.frame_channels]
    data[names.index("speed")] = 28.0
    return codec.frame_block(codec.make_header(rig_id, seq, seq * N / FS, "daq"), FS, data, CAL.frame_channels,
                             raw_sequence=seq)


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@contextlib.contextmanager
def _node_on_a_fake_clock(rig_id: str, stale_s: float):
    """A monitor node (stand-in core, 25 Hz status) on a real loopback session, timed by a FakeClock; its
    first frame taken at t = 0. Yields (service, node, clock)."""
    a, b = session.loopback_sessions(2)
    try:
        clock = FakeClock()
        with Service(b, rig_id, "monitor") as svc:
            node = MonitorNode(svc, StandInCore(RIG), status_hz=25.0, stale_s=stale_s, clock=clock)
            node.on_frame(frame(rig_id, 1, 2e-4))
            yield svc, node, clock
    finally:
        a.close()
        b.close()


def test_status_rate_follows_the_wall_clock_and_input_going_stale_is_an_event():
    """The node's timer on an injected clock: 25 statuses per second; 1 s without frames raises
    STALE_INPUT once, marks the status invalid and Health DEGRADED, and frames clear it."""
    rig_id = "monitor-timer-test"
    with _node_on_a_fake_clock(rig_id, stale_s=1.0) as (svc, node, clock):
        published = []
        node.status_pub.put = published.append  # count what the timer publishes, on the fake clock
        events = []
        node.event_pub.put = events.append
        for _ in range(200):  # 2 s in 10 ms steps; no frames after the first
            node.tick()
            clock.t += 0.01
        # 25 Hz for 2 s: 50 statuses (+1 for the first tick at t = 0)
        assert len(published) in (50, 51)
        assert [e.kind for e in events] == [pb.EVENT_KIND_STALE_INPUT]
        assert all(m.header.valid for m in published[:25]) and not published[-1].header.valid
        assert svc.state == pb.SERVICE_STATE_DEGRADED and node.counters()["stale_episodes"] == 1
        node.on_frame(frame(rig_id, 2, 2e-4))
        node.tick()
        assert svc.state == pb.SERVICE_STATE_RUNNING and node.stale is False
        with pytest.raises(ValueError, match=">= 20 Hz"):
            MonitorNode(svc, StandInCore(RIG), status_hz=10.0)


def test_after_a_stall_the_status_resumes_at_its_rate_without_a_burst():
    """A tick loop that stalls for 0.5 s publishes one status when it resumes and the next a full period
    (40 ms at 25 Hz) later: over the stall the rate drops, it never exceeds 25 Hz."""
    with _node_on_a_fake_clock("monitor-stall-test", stale_s=10.0) as (_svc, node, clock):
        at = []
        node.status_pub.put = lambda m: at.append(round(clock.t, 3))
        for t in [0.0, 0.04, 0.08, 0.58, 0.58, 0.59, 0.6, 0.61, 0.62, 0.63]:  # 0.08 -> 0.58: the stall
            clock.t = t
            node.tick()
        assert at == [0.0, 0.04, 0.08, 0.58, 0.62]
        gaps = [y - x for x, y in zip(at, at[1:], strict=False)]
        assert min(gaps) >= 0.04 - 1e-9  # never faster than 25 Hz


def test_node_publishes_events_and_status_counts_bad_payloads_and_writes_an_incident(tmp_path):
    rig_id = "monitor-node-test"
    a, b = session.loopback_sessions(2)
    inc_dir = tmp_path / "incidents"
    try:
        svc = Service(b, rig_id, "monitor", health_period_s=0.2)
        writer = IncidentWriter(inc_dir, embedded_for(RIG, rig_id))
        statuses, events, health = Inbox(), Inbox(), Inbox()
        with svc:
            node = MonitorNode(svc, StandInCore(RIG), stale_s=0.5, capture=IncidentCapture(0.2, 0.3),
                               incidents=writer)
            loop = threading.Thread(target=serve, args=(svc, node), daemon=True)
            loop.start()
            subs = [Subscriber(a, keys.status(rig_id), pb.MonitorStatus, statuses, rig_id=rig_id),
                    Subscriber(a, keys.events(rig_id), pb.Event, events, rig_id=rig_id),
                    Subscriber(a, keys.health_stats(rig_id, "monitor"), pb.Health, health)]
            # Lossless (BLOCK): the test counts every frame the node got; DROP is for a producer that must
            # never wait, and under load it lost a frame here.
            pub = Publisher(a, keys.frames(rig_id), pb.FrameBlock, drop_when_congested=False)
            seq = 0
            # route set-up: free-whirl frames until statuses come back
            deadline = time.monotonic() + 10
            while not statuses.snapshot() and time.monotonic() < deadline:
                seq += 1
                pub.put(frame(rig_id, seq, 2e-4))
                time.sleep(0.01)
            assert statuses.snapshot(), "no status"
            pub.put_bytes(b"\x0a\x03bad")                                          # does not parse
            pub.put_bytes(codec.encode(frame("another-rig", 1, 2e-4)))             # wrong rig
            for _ in range(30):
                seq += 1
                pub.put(frame(rig_id, seq, 2e-4))
                time.sleep(0.005)
            t_contact = (seq + 1) * N / FS
            for r in [6e-4] * 40 + [2e-4] * 40:  # 0.4 s over the clearance, then free again
                seq += 1
                pub.put(frame(rig_id, seq, r))
                time.sleep(0.005)
            # Contact events only: a loaded machine may also pause the stream long enough for a STALE_INPUT.
            contact_kinds = (pb.EVENT_KIND_CONTACT_START, pb.EVENT_KIND_PERSISTENT_CONTACT_ALARM, pb.EVENT_KIND_CONTACT_END)

            def contact_events():
                return [e for e in events.snapshot() if e.kind in contact_kinds]

            assert wait_for(lambda: len(contact_events()) >= 3, 10.0), events.snapshot()
            ev = contact_events()
            kinds = [(e.kind, e.plane) for e in ev]
            assert kinds[:3] == [(pb.EVENT_KIND_CONTACT_START, "TDB1"), (pb.EVENT_KIND_PERSISTENT_CONTACT_ALARM, "TDB1"),
                                 (pb.EVENT_KIND_CONTACT_END, "TDB1")]
            assert ev[0].header.source_time_s == pytest.approx(t_contact) and ev[0].header.producer == "monitor"
            assert ev[1].header.source_time_s == pytest.approx(t_contact + 9 * N / FS)  # the 10th block over
            assert ev[0].value == pytest.approx(6e-4, rel=1e-6) and ev[0].unit == "m"
            # a status from the contact: the stand-in's TDB plane, strictly decoded
            assert wait_for(lambda: any(s.contact == pb.CONTACT_STATE_PERSISTENT for s in statuses.snapshot()), 5.0)
            st = next(s for s in statuses.snapshot() if s.contact == pb.CONTACT_STATE_PERSISTENT)
            assert st.tdbs[0].plane == "TDB1" and st.tdbs[0].kind == pb.PLANE_KIND_TDB and not st.tdbs[0].valid
            # frames stop: STALE_INPUT (the node's wall clock) after 0.5 s
            assert wait_for(lambda: any(e.kind == pb.EVENT_KIND_STALE_INPUT for e in events.snapshot()), 5.0)
            assert wait_for(lambda: health.snapshot() and health.snapshot()[-1].state == pb.SERVICE_STATE_DEGRADED, 5.0)
            h = health.snapshot()[-1]
            # the garbage and the other rig's frame: strict decode errors, counted, not processed
            assert h.counters["decode_errors"] == 2 and h.counters["frames"] == seq
            assert h.counters["process_errors"] == 0 and h.counters["events"] == 4
            for s in subs:
                s.close()
            pub.close()
        node.finish()
        writer.close()
        loop.join(5)
    finally:
        a.close()
        b.close()
    # one incident: CONTACT_START and the alarm 0.09 s later in one file, 0.2 s before to 0.3 s after
    (path,) = sorted(inc_dir.glob("*.mcap"))
    assert writer.written == [path] and "-contact_start.mcap" in path.name
    frames_t, ev_kinds, topics = [], [], set()
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for _sc, ch, _m, msg in r.iter_decoded_messages():
            topics.add(ch.topic)
            if ch.topic == keys.frames(rig_id):
                frames_t.append(msg.header.source_time_s)
            elif ch.topic == keys.events(rig_id):
                ev_kinds.append(msg.kind)
        att = {x.name for x in r.iter_attachments()}
    assert topics == {keys.frames(rig_id), keys.events(rig_id), keys.status(rig_id)}
    assert frames_t[0] == pytest.approx(t_contact - 0.2) and frames_t[-1] == pytest.approx(t_contact + 0.3)
    assert len(frames_t) == 51 and frames_t == sorted(frames_t)  # every 10 ms block of the window, once
    # CONTACT_END came 0.4 s after the start: past the window
    assert ev_kinds == [pb.EVENT_KIND_CONTACT_START, pb.EVENT_KIND_PERSISTENT_CONTACT_ALARM]
    assert {"rig.yaml", "calibration.json", "ambguard.proto"} <= att


def test_a_frame_the_core_cannot_process_is_counted_and_the_next_still_processed():
    rig_id = "monitor-error-test"
    a, b = session.loopback_sessions(2)
    try:
        svc = Service(b, rig_id, "monitor")
        with svc:
            core = StandInCore(RIG)
            node = MonitorNode(svc, core)
            real = core.process
            core.process = lambda f: (_ for _ in ()).throw(IndexError("a bug in the core"))
            node.on_frame(frame(rig_id, 1, 6e-4))
            core.process = real
            sent = []
            node.event_pub.put = sent.append
            node.on_frame(frame(rig_id, 2, 6e-4))
            assert node.counters()["process_errors"] == 1 and [e.kind for e in sent] == [pb.EVENT_KIND_CONTACT_START]
    finally:
        a.close()
        b.close()


# ---- the chain over real processes: rig -> daq -> monitor, recorded


CHAIN_SIM_S = 4.0     # simulated seconds the rig runs
CHAIN_SHOCK_S = 1.6   # rig clock of the shock: sim_rig's default settle before it (unbalance ramped in by 1 s)


def _spawn(*args):
    import os
    import subprocess
    import sys
    from pathlib import Path

    return subprocess.Popen([sys.executable, "-m", "ambguard.cli", *args], cwd=Path(__file__).resolve().parents[1],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _tokens(s, rig_id):
    return {keys.service_from_token(str(r.ok.key_expr))
            for r in s.liveliness().get(keys.health_tokens_all(rig_id), timeout=1.0) if r.ok}


def test_chain_rig_daq_monitor_flags_the_28hz_shock_rub_and_the_recorder_keeps_status_and_events(tmp_path):
    """Paper §2.3: a shock at 28 Hz (inside the bi-stable band) ends in persistent forward rub; the
    monitor, fed by daq from the simulated rig, raises PERSISTENT_CONTACT_ALARM on the bus, the
    recorder records it with the status stream, and the monitor writes the incident."""
    import signal

    from bus.registry import TOPICS

    assert TOPICS["status"].recorded and TOPICS["events"].recorded  # what the recorder subscribes to
    rig_id = RIG.rig_id
    port = session.free_port()
    hub = __import__("zenoh").open(session.loopback_config(port))
    connect = f'connect/endpoints:["tcp/127.0.0.1:{port}"]'
    events, truth = Inbox(), Inbox()
    subs = [Subscriber(hub, keys.events(rig_id), pb.Event, events, rig_id=rig_id),
            Subscriber(hub, keys.truth(rig_id), pb.TruthBlock, truth, rig_id=rig_id)]
    rec_dir, inc_dir = tmp_path / "rec", tmp_path / "incidents"
    procs = {"record": _spawn("record", "-o", str(rec_dir), "--zenoh-cfg", connect),
             "daq": _spawn("daq", "--zenoh-cfg", connect),
             "monitor": _spawn("monitor", "--incident-dir", str(inc_dir), "--incident-pre-s", "1.0",
                               "--incident-post-s", "1.0", "--zenoh-cfg", connect)}
    try:
        assert wait_for(lambda: {"record", "daq", "monitor"} <= _tokens(hub, rig_id), 60.0, 0.2), \
            {k: p.poll() for k, p in procs.items()}
        time.sleep(1.0)  # subscriptions propagate between the peers
        procs["rig"] = _spawn("rig", "--pace", "1", "--duration-s", str(CHAIN_SIM_S), "--seed", "0",
                              "--zenoh-cfg", connect)
        assert wait_for(lambda: len(truth) > 0, 60.0), "the rig never published"
        cmd_pub = Publisher(hub, keys.cmd_controller(rig_id, "operator"), pb.ControllerCommand)
        now_s = truth.snapshot()[-1].header.source_time_s
        assert now_s < CHAIN_SHOCK_S - 0.5, now_s
        cmd_pub.put(pb.ControllerCommand(
            header=codec.make_header(rig_id, 1, now_s, "operator"), command_id="shock-1", issuer="operator",
            ttl_s=RIG.relevitation.max_command_ttl_s,
            shock=pb.ShockCommand(amplitude_a=RIG.shock.amplitude_a, duration_s=RIG.shock.duration_s, phase_deg=0.0,
                                  at_time_s=CHAIN_SHOCK_S)))
        out, _ = procs["rig"].communicate(timeout=120)
        assert procs["rig"].returncode == 0, out
        assert wait_for(lambda: any(e.kind == pb.EVENT_KIND_PERSISTENT_CONTACT_ALARM for e in events.snapshot()),
                        20.0), [(e.kind, e.header.source_time_s) for e in events.snapshot()]
        time.sleep(1.5)  # the recorder writes the last messages
        logs = {}
        for name in ("monitor", "daq", "record"):
            procs[name].send_signal(signal.SIGTERM)
            logs[name] = procs[name].communicate(timeout=60)[0]
            assert procs[name].returncode == 0, (name, logs[name])
        cmd_pub.close()
    finally:
        for s in subs:
            s.close()
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        hub.close()
    ev = events.snapshot()
    alarm = next(e for e in ev if e.kind == pb.EVENT_KIND_PERSISTENT_CONTACT_ALARM)
    shock = next(e for e in ev if e.kind == pb.EVENT_KIND_SHOCK)
    assert alarm.header.producer == "monitor" and alarm.header.source_time_s > shock.header.source_time_s >= 1.5
    (rec,) = sorted(rec_dir.glob("**/*.mcap"))
    by: dict[str, list] = {}
    with open(rec, "rb") as f:
        for _sc, ch, _m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            by.setdefault(ch.topic, []).append(msg)
    recorded = [e.kind for e in by[keys.events(rig_id)]]
    assert pb.EVENT_KIND_PERSISTENT_CONTACT_ALARM in recorded and pb.EVENT_KIND_SHOCK in recorded
    st = by[keys.status(rig_id)]
    # the monitor's status at >= 20 Hz (bus registry) for the time frames flowed
    assert len(st) >= 0.9 * 20 * CHAIN_SIM_S, len(st)
    assert any(s.contact == pb.CONTACT_STATE_PERSISTENT for s in st)
    assert {p.plane for p in st[-1].tdbs} == {t.name for t in RIG.tdbs}
    incidents = sorted(inc_dir.glob("*.mcap"))
    assert incidents, logs["monitor"]


def test_the_real_cores_status_and_events_pass_the_strict_codec():
    """Every status of the core over a simulated 28 Hz shock (sim_rig -> daq frames) encodes and decodes
    strictly, with every TDB and sensor plane of the rig, and every event maps to a bus Event."""
    from monitor.core import MonitorCore
    from monitor.frames import frames_from_raw
    from monitor.wire import event_message, status_message
    from sim_rig.simulator import Simulator

    sim = Simulator(RIG, seed=0, speed_hz=28.0)
    sim.trigger_shock(0.0, at_time_s=1.2)
    b = sim.advance(int(round(2.0 * FS)))
    core = MonitorCore(RIG)
    kinds = set()
    for k, f in enumerate(frames_from_raw(CAL, b.raw, b.t0_s, FS)):
        for e in core.process(f):
            kinds.add(e.kind)
            codec.decode(pb.Event, codec.encode(event_message(e, RIG.rig_id, 1)), rig_id=RIG.rig_id)
        if k % 5 == 0:
            st = codec.decode(pb.MonitorStatus, codec.encode(status_message(core.status(), RIG.rig_id, k + 1)),
                              rig_id=RIG.rig_id)
    assert {p.plane for p in st.planes} == {p.name for p in RIG.sensors.planes}
    assert {p.plane for p in st.tdbs} == {t.name for t in RIG.tdbs} == {d.tdb for d in st.duty}
    # the last status taken: after the 196th frame
    assert st.frames == 196 and st.keyphasor.locked and st.speed_source == pb.SPEED_SOURCE_KEYPHASOR
    assert st.tdbs[0].HasField("free_u_m") and st.tdbs[0].HasField("clearance_m")
    assert "CONTACT_START" in kinds  # the shock at 1.2 s reached TDB1
