"""`ambguard relevitate` over real Zenoh sessions, every service its own process (ambguard.topology.Launch):
rig (pace 1) -> daq -> monitor -> relevitate -> the rig's controller command port, at 28 Hz.

One run, two shocks (the rig's own, paper §2.3: 3 A for 12 ms, at phase 0, which locks the rotor in rub at
28 Hz, relevitate/METHODS.md): after the first, the node recovers the rotor (its RELEVITATION_END event in
state recovered, and truth TDB1_fn back to 0 and staying there); after the second, the node is killed
(SIGKILL) while the controller runs its compensation, and the controller's compensation (truth pssc_*
channels) is zero within the command TTL (rig file: relevitation.command_ttl_s) of the kill.

Pure decoding (MonitorStatus -> StatusSnapshot) is checked against monitor.wire's encoding below.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from helpers import Truth, wait_for

from ambguard.topology import Launch, parse_topology
from bus import ambguard_pb2 as pb
from bus import codec, keys
from bus.session import Publisher
from bus.subscriber import Subscriber
from monitor import api, wire
from relevitate.node import BUS_KINDS, status_snapshot
from relevitate.supervisor import EVENT_KINDS
from rigconfig import load_rig

RIG = load_rig()
RIG_ID = RIG.rig_id
TTL_S = RIG.relevitation.command_ttl_s  # rig file: 0.5 s
FS = RIG.controller.sample_rate_hz
BLOCK_S = codec.DEFAULT_BLOCK_SAMPLES / FS  # the rig applies a command (and lapses it) within a block

TOPOLOGY = """
schema_version: 1
name: relevitate-test
description: rig -> daq -> monitor -> relevitate -> rig on loopback Zenoh
variables:
  speed_hz: 28.0
bus:
  service_args: [--zenoh-cfg, 'mode:"client"', --zenoh-cfg, 'connect/endpoints:["tcp/127.0.0.1:${port}"]',
                 --zenoh-cfg, "listen/endpoints:[]"]
services:
  monitor:
    command: monitor
    args: [--rig, "${rig}", --no-incidents]
  relevitate:
    command: relevitate
    args: [--rig, "${rig}", --method, occ]
  daq:
    command: daq
    args: [--rig, "${rig}"]
    after: [monitor, relevitate]
  rig:
    command: rig
    args: [--rig, "${rig}", --speed-hz, "${speed_hz}", --duration-s, "60", --pace, "1"]
    after: [daq]
    ready:
      token: sim_rig
      publishes: raw
      timeout_s: 180
"""


class Events:
    def __init__(self):
        self.lock = threading.Lock()
        self.items: list[pb.Event] = []

    def __call__(self, msg: pb.Event) -> None:
        with self.lock:
            self.items.append(msg)

    def of(self, producer: str, kind: str) -> list[pb.Event]:
        k = pb.EventKind.Value(f"EVENT_KIND_{kind}")
        with self.lock:
            return [e for e in self.items if e.header.producer == producer and e.kind == k]


def _shock(pub: Publisher, n: int, now_s: float) -> None:
    pub.put(pb.ControllerCommand(
        header=codec.make_header(RIG_ID, n, now_s, "operator"), command_id=f"shock-{n}", issuer="operator", ttl_s=1.0,
        shock=pb.ShockCommand(amplitude_a=RIG.shock.amplitude_a, duration_s=RIG.shock.duration_s, phase_deg=0.0)))


def test_supervisor_event_kinds_are_bus_event_kinds():
    assert set(BUS_KINDS) == set(EVENT_KINDS)
    assert len(set(BUS_KINDS.values())) == len(EVENT_KINDS)


def test_status_decodes_back_to_the_monitors_snapshot():
    tdb = api.PlaneState("TDB1", "tdb", 4.2e-4, 4.1e-4, 4.0e-4, 1.0, 1e-6, 0.5, 3e-4, -2e-4, 0.9,
                         contact=api.PERSISTENT, mode=api.MODE_FORWARD_RUB, zone="B", armed=True,
                         backward_share=0.1, clearance_m=4.5e-4, free_u_m=1e-4, free_v_m=2e-4, distance_m=3e-4,
                         detect_distance_m=1e-4, detect_radius_m=4.35e-4, release_radius_m=4.28e-4)
    plane = api.PlaneState("S1S2", "sensor", math.nan, 1e-4, 1e-4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, sensor_fault=True)
    snap = api.StatusSnapshot(12.5, 28.0, "keyphasor", (plane,), (tdb,), api.PERSISTENT, None, ("TDB1:ALERT:radius",),
                              keyphasor={"edges": 3, "doubled": 0, "missing": 0, "irregular": 0, "lost": 0,
                                         "fault": False, "locked": True})
    back = status_snapshot(pb.MonitorStatus.FromString(
        wire.status_message(snap, RIG_ID, 1).SerializeToString()))
    assert back.time_s == 12.5 and back.speed_hz == 28.0 and back.contact == api.PERSISTENT
    assert back.tdbs[0] == tdb
    assert back.planes[0].sensor_fault and math.isnan(back.planes[0].radius_m)  # unknown on the bus -> NaN
    assert back.active_alarms == snap.active_alarms and back.keyphasor == snap.keyphasor
    stale = status_snapshot(wire.status_message(snap, RIG_ID, 2, valid=False))
    assert stale.stale


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    out = tmp_path_factory.mktemp("relevitate")
    with Launch(parse_topology(TOPOLOGY), out=out) as run:
        truth, events = Truth(), Events()
        subs = [Subscriber(run.session, keys.truth(RIG_ID), pb.TruthBlock, truth, rig_id=RIG_ID),
                Subscriber(run.session, keys.events(RIG_ID), pb.Event, events, rig_id=RIG_ID)]
        pub = Publisher(run.session, keys.cmd_controller(RIG_ID, "operator"), pb.ControllerCommand)  # _shock's issuer
        try:
            yield run, truth, events, pub
        finally:
            for s in subs:
                s.close()
            pub.close()


def test_node_recovers_the_rotor_and_a_killed_node_leaves_no_compensation(chain):
    run, truth, events, pub = chain
    # Armed: the monitor has the free whirl and the supervisor a fresh status.
    assert wait_for(lambda: any("armed" in e.text for e in events.of("relevitate", "SUPERVISOR_STATE")), 30), \
        run.tail("relevitate")
    assert wait_for(lambda: truth.now_s() >= 2.0, 30)
    t_shock = truth.now_s()
    _shock(pub, 1, t_shock)
    # 1. Detected (monitor), compensated and recovered (relevitate).
    assert wait_for(lambda: events.of("monitor", "PERSISTENT_CONTACT_ALARM"), 15), run.tail("monitor")
    assert wait_for(lambda: events.of("relevitate", "RELEVITATION_END"), 15), run.tail("relevitate")
    end = events.of("relevitate", "RELEVITATION_END")[0]
    assert "→recovered" in end.text, end.text
    t_end = end.header.source_time_s
    assert wait_for(lambda: truth.now_s() >= t_end + 1.0, 10)
    t, fn, pssc = truth.arrays()
    after = t >= t_shock
    assert np.any(fn[after] > 0)  # the shock did put the rotor on the TDB
    comp = np.flatnonzero(pssc > 0)
    assert comp.size and t[comp[0]] > t_shock  # compensation came after the shock ...
    t_comp_end = t[comp[-1]]
    assert t_comp_end < t_end  # ... and ended before the supervisor called it recovered
    assert not np.any(fn[t > t_comp_end] > 0), "re-contact after the compensation ended"  # free and staying free

    # 2. Shock again; kill relevitate while the controller compensates.
    assert wait_for(lambda: any("re-armed" in e.text or "→armed" in e.text
                                for e in events.of("relevitate", "SUPERVISOR_STATE")
                                if e.header.source_time_s > t_end), 10), run.tail("relevitate")
    n_start = len(events.of("relevitate", "RELEVITATION_START"))
    _shock(pub, 2, truth.now_s())
    assert wait_for(lambda: len(events.of("relevitate", "RELEVITATION_START")) > n_start, 15), run.tail("relevitate")

    def compensating():
        t, _, p = truth.arrays()
        return t.size and t[-1] > t_comp_end and p[-1] > 0
    assert wait_for(compensating, 5, poll_s=0.002)
    proc = run.services["relevitate"].proc
    proc.kill()
    t_kill = truth.now_s()  # the rig's clock as last seen; its own is at most a bus hop ahead
    assert proc.wait(10) != 0
    assert wait_for(lambda: truth.now_s() >= t_kill + TTL_S + 0.5, 10)
    t, _, pssc = truth.arrays()
    assert np.any(pssc[(t >= t_kill - BLOCK_S) & (t <= t_kill)] > 0)  # it was compensating when killed
    last_on = t[np.flatnonzero(pssc > 0)[-1]]
    # Its last command was issued at the latest at the kill; the controller lapses it TTL later, on its sample.
    # Margin: one block (the rig's command granularity) and the bus lag of the truth we read (0.05 s).
    assert last_on <= t_kill + TTL_S + BLOCK_S + 0.05, (last_on, t_kill)
    assert not np.any(pssc[t > last_on])
