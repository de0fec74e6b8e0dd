"""Re-levitation safety over real Zenoh sessions: the rig node (its serve loop and controller command port), daq,
the monitor and relevitate each on its own peer session on loopback (scouting off), in this process, so the
simulator can carry a probe fault; a trusted listener on a fifth session sees every command, ack, event and
truth block.

- A command beyond the limits is never sent: with the paper's PSSC amplitude (I_d = I_m, paper Eq. 18), which on
  this rig is 2.0-2.8 A against the controller's 2 A bound (rig file: relevitation.pssc_max_current_a), every
  command relevitate puts on the command key stays within the bound and is accepted (at the bound the contact
  spreads to TDB3: the attempt is aborted, and nothing is compensated until TDB3's contact has ended and the
  fall-back, occ, starts); and the controller refuses that unbounded phasor when it is put on the command key
  directly, and compensates nothing.
- With a probe of the TDB plane lost (daq: DROPOUT) the persistent rub after the shock is not acted on, and
  relevitate's event says why.
- At 35 Hz the shock's bounce is transient (paper §2.3): relevitate is armed and commands nothing.
- The operator's switch to off while compensating sends CancelAll at once: the compensation stops on that block,
  not a TTL later.

Pure counterparts (the supervisor, with the rig's CommandBook where it judges; no bus) are below too: the
bounded phasor at the limit, the fall-back after worsening, the normal-operation baseline after a status that
was not FREE.
Runs at pace 1 (the monitor's status is on the wall clock): 3-7 s per chain, 25-60 s for the file.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from helpers import Inbox, Truth, wait_for, wait_subscribed
from test_relevitate_supervisor import armed_supervisor, rub, tdb

from bus import ambguard_pb2 as pb
from bus import codec, keys
from bus.registry import CONTROLLER_GRANTS
from bus.service import Service
from bus.session import Publisher, loopback_sessions
from bus.subscriber import Subscriber
from daq.calibration import Calibration
from daq.node import DaqNode
from daq.sources import BusSource
from monitor import node as monitor_node
from monitor.api import FREE, PERSISTENT, UNKNOWN
from relevitate.commands import CancelAllBody, PsscBody, to_proto
from relevitate.model import CompensationModel
from relevitate.node import RelevitateNode
from relevitate.settings import Settings
from relevitate.supervisor import ARMED, COMPENSATING, FAILED, Supervisor
from rigconfig import load_rig
from sim_rig import node as rig_node
from sim_rig.commands import CommandBook, Limits
from sim_rig.simulator import Simulator

RIG = load_rig()
RIG_ID = RIG.rig_id
FS = RIG.controller.sample_rate_hz
LIMIT_A = RIG.relevitation.pssc_max_current_a    # rig file: 2 A per axis
TTL_S = RIG.relevitation.command_ttl_s            # rig file: 0.5 s
BLOCK_S = codec.DEFAULT_BLOCK_SAMPLES / FS        # the rig takes commands at block boundaries
PROBE = {n: i for i, n in enumerate(codec.RAW_CHANNEL_NAMES)}
PAPER_PSSC = {"methods": ("pssc", "occ"), "max_attempts": 2, "pssc_amplitude_scale": 1.0}  # the paper's I_d = I_m
# Wall time without input before the monitor and relevitate call it stale (default 0.5 s each). All five services
# share this one process: on the shared machine (load 10+ on 2 cores, measured) it is starved for 0.5 s at times,
# and relevitate then rightly stops ("monitor status stale"). Staleness is not what these tests are about.
STALL_S = 2.0
ACK_TIMEOUT_S = 1.0  # the same: the node's default 0.3 s of controller time was seen run out (a no_ack abort)
_MODEL = None


def model() -> CompensationModel:
    global _MODEL
    _MODEL = _MODEL or CompensationModel(RIG)
    return _MODEL


class ProbeFaultSim(Simulator):
    """The simulator with a lost probe: its raw channel reads exactly 0 V over [t0, t1) (daq flags DROPOUT)."""

    def __init__(self, *a, dropout: tuple[str, float, float] | None = None, **kw):
        super().__init__(*a, **kw)
        self.dropout = dropout

    def advance(self, n_samples: int):
        b = super().advance(n_samples)
        if self.dropout is not None:
            probe, t0, t1 = self.dropout
            t = b.t0_s + np.arange(b.raw.shape[1]) / b.sample_rate_hz
            b.raw[PROBE[probe], (t >= t0) & (t < t1)] = 0.0
        return b


class Chain:
    """rig -> daq -> monitor -> relevitate -> the rig's command port, in threads of this process, every service on
    its own loopback peer session; `commands`, `acks`, `events` and `truth` are what a fifth session received."""

    def __init__(self, speed_hz: float = 28.0, settings: dict | None = None, dropout=None):
        self.speed_hz = speed_hz
        self.settings = Settings.from_rig(RIG, **{"ack_timeout_s": ACK_TIMEOUT_S, **(settings or {})})
        self.dropout = dropout
        self.threads: list[threading.Thread] = []
        self.services: list[Service] = []
        self.closers: list = []

    def _service(self, session, name, **kw) -> Service:
        svc = Service(session, RIG_ID, name, **kw)
        svc.start()
        self.services.append(svc)
        return svc

    def _thread(self, target, *args) -> None:
        th = threading.Thread(target=target, args=args, daemon=True)
        self.threads.append(th)

    def __enter__(self):
        self.sessions = s_rig, s_daq, s_mon, s_rel, s_test = loopback_sessions(5)
        try:
            self._start(s_rig, s_daq, s_mon, s_rel, s_test)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _start(self, s_rig, s_daq, s_mon, s_rel, s_test) -> None:
        # the listener first, so it misses nothing
        self.commands, self.acks, self.events, self.truth = Inbox(), Inbox(), Inbox(), Truth()
        for key, typ, h in ((keys.cmd_controller_all(RIG_ID), pb.ControllerCommand, self.commands),
                            (keys.ack_controller(RIG_ID), pb.CommandAck, self.acks),
                            (keys.events(RIG_ID), pb.Event, self.events),
                            (keys.truth(RIG_ID), pb.TruthBlock, self.truth)):
            sub = Subscriber(s_test, key, typ, h, rig_id=RIG_ID)
            self.closers.append(sub.close)
        self.pub = Publisher(s_test, keys.cmd_controller(RIG_ID, "test"), pb.ControllerCommand)  # the shocks' issuer
        self.closers.append(self.pub.close)
        # relevitate
        svc = self._service(s_rel, "relevitate")
        self.rel = RelevitateNode(svc, RIG, Supervisor(self.settings, model()), run_token="safety", stale_s=STALL_S)
        self._thread(self._tick, svc, self.rel)
        # monitor
        svc = self._service(s_mon, "monitor")
        self.mon = monitor_node.MonitorNode(svc, monitor_node.make_core(RIG), stale_s=STALL_S)
        self._thread(monitor_node.serve, svc, self.mon)
        # daq
        svc = self._service(s_daq, "daq")
        src = BusSource(s_daq, RIG_ID)
        self.daq = DaqNode(svc, Calibration.from_rig(RIG), src)
        self._thread(src.run, self.daq.on_raw, svc.stop_event)
        # the rig
        self.sim = ProbeFaultSim(RIG, seed=0, speed_hz=self.speed_hz, dropout=self.dropout)
        rig_node.warm_up(self.sim)
        # The test is a commander of this controller besides relevitate: it shocks the rig, as the operator's
        # tool would, and puts a phasor beyond the bound, as a faulty supervisor could.
        book = CommandBook(Limits.from_rig(RIG), simulated=True,
                           grants={**CONTROLLER_GRANTS, "test": frozenset({"shock", "pssc"})})
        svc = self._service(s_rig, "sim_rig", source_clock=lambda: self.sim.time_s)
        self.port = rig_node.ControllerPort(svc, book)
        self.closers.append(self.port.close)
        for th in self.threads:
            th.start()
        # every route in place before the first block: each publisher's session sees its subscribers
        for session, ks in ((s_rig, (keys.raw(RIG_ID), keys.truth(RIG_ID), keys.ack_controller(RIG_ID))),
                            (s_daq, (keys.frames(RIG_ID),)), (s_mon, (keys.status(RIG_ID), keys.events(RIG_ID))),
                            (s_rel, (keys.cmd_controller(RIG_ID, "relevitate"), keys.events(RIG_ID))),
                            (s_test, (keys.cmd_controller(RIG_ID, "test"),))):
            assert wait_subscribed(session, *ks, timeout_s=20), f"no route for {ks}"
        th = threading.Thread(target=rig_node.serve, args=(svc, self.sim, book, self.port, RIG_ID, 1.0,
                                                           codec.DEFAULT_BLOCK_SAMPLES, None), daemon=True)
        self.threads.append(th)
        th.start()

    @staticmethod
    def _tick(svc, node) -> None:
        while not svc.stop_event.is_set():
            svc.stop_event.wait(min(node.tick(), 0.05))

    def __exit__(self, *exc):
        for svc in reversed(self.services):
            svc.request_stop()
        for th in self.threads:
            th.join(15)
        for close in self.closers:
            close()
        for svc in reversed(self.services):
            svc.stop()
        for s in getattr(self, "sessions", ()):
            s.close()

    # -- what the listener saw ------------------------------------------------------------------------------
    def of(self, producer: str, kind: str) -> list[pb.Event]:
        k = pb.EventKind.Value(f"EVENT_KIND_{kind}")
        return [e for e in self.events.snapshot() if e.header.producer == producer and e.kind == k]

    def relevitate_commands(self) -> list[pb.ControllerCommand]:
        return [c for c in self.commands.snapshot() if c.issuer == self.settings.issuer]

    def wait_armed(self, timeout_s: float = 30.0) -> None:
        assert wait_for(lambda: self.rel.state == ARMED and self.rel.sup.baseline() is not None, timeout_s), \
            (self.rel.state, [e.text for e in self.of("relevitate", "SUPERVISOR_STATE")])

    def shock(self, n: int = 1) -> float:
        now = self.truth.now_s()
        self.pub.put(pb.ControllerCommand(
            header=codec.make_header(RIG_ID, n, now, "test"), command_id=f"shock-{n}", issuer="test", ttl_s=1.0,
            shock=pb.ShockCommand(amplitude_a=RIG.shock.amplitude_a, duration_s=RIG.shock.duration_s,
                                  phase_deg=0.0)))
        return now


def _amplitudes(cmd: pb.ControllerCommand) -> list[float]:
    return [a.amplitude_a for a in cmd.pssc.axes] if cmd.WhichOneof("body") == "pssc" else []


# ---------------------------------------------------------------------------------------------- pure


def test_the_paper_pssc_amplitude_is_bounded_and_every_command_passes_the_controllers_check():
    # Paper Eq. 18: I_d = I_m e^{iβ}. The free-whirl currents here are 2.0-2.8 A (test_relevitate_supervisor's
    # I_M, demodulated from the simulator), above the 2 A bound: the method bounds the phasor to it, and a
    # phasor scaled to the bound must not come out of abs() a few ulps beyond it (the controller refuses that).
    f = armed_supervisor(model(), **PAPER_PSSC)
    assert np.max(np.abs(f.sup.baseline()[0])) > LIMIT_A
    f.run(0.3, rub())
    book = CommandBook(Limits.from_rig(RIG), simulated=True)
    sent = [(t, c) for t, c in f.commands if isinstance(c.body, PsscBody) and c.body.enabled]
    assert len(sent) >= 2
    for i, (t, c) in enumerate(f.commands):
        d = book.submit(to_proto(c, RIG_ID, i + 1), t)
        assert d.accepted, d.reason
    peaks = [max(a.amplitude_a for a in c.body.axes) for _, c in sent]
    assert max(peaks) <= LIMIT_A and min(peaks) == pytest.approx(LIMIT_A, rel=1e-12)  # at the bound, never past it


# ---------------------------------------------------------------------------------------------- over the bus


@pytest.fixture(scope="module")
def paper_pssc_chain():
    with Chain(28.0, PAPER_PSSC) as c:
        c.wait_armed()
        yield c


def test_the_controller_refuses_the_unbounded_phasor_put_on_the_command_key(paper_pssc_chain):
    c = paper_pssc_chain
    im = c.rel.sup.baseline()[0]  # what the paper's PSSC would command at β = 0: I_m, measured here
    assert np.max(np.abs(im)) > LIMIT_A
    body = PsscBody.from_phasors(RIG.axis_names, im)
    now = c.truth.now_s()
    c.pub.put(pb.ControllerCommand(
        header=codec.make_header(RIG_ID, 1, now, "test"), command_id="beyond-1", issuer="test", ttl_s=TTL_S,
        pssc=pb.PsscCommand(enabled=True, axes=[pb.PsscAxis(axis=a.axis, amplitude_a=a.amplitude_a,
                                                            phase_rad=a.phase_rad) for a in body.axes])))
    assert wait_for(lambda: any(a.command_id == "beyond-1" for a in c.acks.snapshot()), 10)
    ack = next(a for a in c.acks.snapshot() if a.command_id == "beyond-1")
    assert not ack.accepted and f"outside [0, {LIMIT_A}] A" in ack.reason, ack.reason
    assert wait_for(lambda: any("beyond-1" in e.text for e in c.of("sim_rig", "COMMAND_REJECTED")), 10)
    # nothing compensated: the truth's PSSC current stays zero for the TTL the command asked for, and after
    t_ack = ack.controller_time_s
    assert wait_for(lambda: c.truth.now_s() >= t_ack + TTL_S + 0.1, 10)
    t, _, pssc = c.truth.arrays()
    assert not np.any(pssc[t >= now - BLOCK_S])
    assert c.relevitate_commands() == [] and c.rel.state == ARMED  # relevitate took no part in it


def test_the_node_sends_only_commands_within_the_limit_when_its_method_asks_for_more(paper_pssc_chain):
    c = paper_pssc_chain
    c.wait_armed()
    assert np.max(np.abs(c.rel.sup.baseline()[0])) > LIMIT_A  # the method will ask for more than the bound
    t_shock = c.shock()
    assert wait_for(lambda: c.of("relevitate", "RELEVITATION_START"), 15), \
        [e.text for e in c.events.snapshot()][-10:]
    # the attempts run until the incident is closed: recovered, failed, or stopped
    def closed():
        return (c.of("relevitate", "RELEVITATION_FAILED") or c.of("relevitate", "RELEVITATION_END")
                or any("stopped:" in e.text for e in c.of("relevitate", "RELEVITATION_ABORT")))
    assert wait_for(closed, 30), [e.text for e in c.of("relevitate", "RELEVITATION_ABORT")]
    assert wait_for(lambda: len(c.relevitate_commands()) == c.rel.c["commands"] == c.rel.c["acks"], 5)
    cmds = c.relevitate_commands()
    amps = [a for cmd in cmds for a in _amplitudes(cmd)]
    assert amps and max(amps) <= LIMIT_A, max(amps)
    assert max(amps) == pytest.approx(LIMIT_A, rel=1e-12)  # the method did ask for more: bounded to the limit
    ids = {cmd.command_id for cmd in cmds}
    acks = [a for a in c.acks.snapshot() if a.command_id in ids]
    assert len(acks) == len(ids) and all(a.accepted for a in acks), [a.reason for a in acks if not a.accepted]
    assert not c.of("relevitate", "COMMAND_REJECTED")
    assert not [e for e in c.of("sim_rig", "COMMAND_REJECTED") if "relevitate" in e.text]
    # and the controller put out no more than that
    t, fn, pssc = c.truth.arrays()
    assert np.any(fn[t > t_shock] > 0) and np.any(pssc > 0) and pssc.max() <= LIMIT_A
    # The attempt ended in an abort with an alarm (measured: the contact spread to TDB3 at the 2 A bound, as in
    # process) and everything was cancelled; the controller's compensation stopped there.
    # The first attempt ended in an abort with an alarm (measured: the contact spread to TDB3 at the 2 A bound, as
    # in process), everything cancelled, nothing compensated until the fall-back (occ) started. (It then recovered
    # the rotor, measured; not asserted here: under heavy load the bus pipeline's lag, command to the rig and status
    # back, was seen to exceed what occ's 0.5 s budget leaves. In process: 16/16, METHODS.md.)
    abort = c.of("relevitate", "RELEVITATION_ABORT")
    assert abort and all(e.severity == pb.SEVERITY_ERROR for e in abort), [e.text for e in abort]
    kinds = [cmd.WhichOneof("body") for cmd in cmds]
    k = kinds.index("cancel_all")
    at = {a.command_id: a.controller_time_s for a in acks}
    t_cancel = at[cmds[k].command_id]
    t_next = at[cmds[k + 1].command_id] if k + 1 < len(cmds) else np.inf
    assert not np.any(pssc[(t >= t_cancel) & (t < t_next)])


def test_a_lost_probe_on_the_tdb_plane_means_no_command_and_an_alarm_saying_why():
    t_f0, t_f1 = 2.5, 5.0  # the dropout of S1 (plane S1S2, next to TDB1), simulated time
    with Chain(28.0, dropout=("S1", t_f0, t_f1)) as c:
        c.wait_armed()
        assert wait_for(lambda: c.truth.now_s() >= t_f0 + 0.2, 15)
        t_shock = c.shock()
        assert wait_for(lambda: c.truth.now_s() >= t_f1 - 0.05, 15)
        faults = c.of("monitor", "SENSOR_FAULT")
        assert faults and faults[0].plane == "S1S2" and "dropout" in faults[0].text, [e.text for e in faults]
        why = [e for e in c.of("relevitate", "SUPERVISOR_STATE") if "sensor fault on S1S2" in e.text]
        assert why and why[0].severity == pb.SEVERITY_WARNING and "→idle" in why[0].text, \
            [e.text for e in c.of("relevitate", "SUPERVISOR_STATE")]
        t, fn, _ = c.truth.arrays()
        rubbing = (t > t_shock + 1.0) & (t < t_f1)
        assert np.mean(fn[rubbing] > 0) > 0.9  # the rotor is in persistent rub all the while ...
        assert c.relevitate_commands() == [] and not c.of("relevitate", "RELEVITATION_START")  # ... untouched
        # With the probe back (SENSOR_OK), the monitor detects the rub again and relevitate acts on it.
        assert wait_for(lambda: c.of("relevitate", "RELEVITATION_START"), 15), \
            [e.text for e in c.events.snapshot()][-8:]
        assert c.of("monitor", "SENSOR_OK")
        assert min(cmd.header.source_time_s for cmd in c.relevitate_commands()) >= t_f1


def test_at_35_hz_the_transient_bounce_is_not_acted_on():
    with Chain(35.0) as c:
        c.wait_armed()
        t_shock = c.shock()
        assert wait_for(lambda: c.truth.now_s() >= t_shock + 2.5, 15)
        t, fn, pssc = c.truth.arrays()
        assert np.any(fn[t > t_shock] > 0)  # the shock did put the rotor on the TDB ...
        assert not np.any(fn[t > t_shock + 1.5])  # ... for a transient only (paper §2.3)
        assert c.rel.state == ARMED and c.relevitate_commands() == [] and not np.any(pssc)
        assert not c.of("monitor", "PERSISTENT_CONTACT_ALARM")


def test_the_operators_off_while_compensating_cancels_at_once_not_at_the_ttl():
    # pssc (its phase search: 0.67-0.8 s to release, then 0.6 s of hold and fade, METHODS.md) gives the time to
    # see its compensation in the truth before the switch.
    with Chain(28.0, {"methods": ("pssc",), "max_attempts": 1}) as c:
        c.wait_armed()
        c.shock()
        assert wait_for(lambda: c.of("relevitate", "RELEVITATION_START"), 15), [e.text for e in c.events.snapshot()]
        assert wait_for(lambda: np.any(c.truth.arrays()[2] > 0), 5, poll_s=0.002)
        assert c.rel.state in (COMPENSATING, "holding")
        c.rel.set_mode("off")
        assert c.rel.state == "idle"
        assert wait_for(lambda: any(cmd.WhichOneof("body") == "cancel_all" for cmd in c.relevitate_commands()), 5)
        cancel = next(cmd for cmd in c.relevitate_commands() if cmd.WhichOneof("body") == "cancel_all")
        assert wait_for(lambda: any(a.command_id == cancel.command_id for a in c.acks.snapshot()), 5)
        ack = next(a for a in c.acks.snapshot() if a.command_id == cancel.command_id)
        assert ack.accepted
        assert wait_for(lambda: any("operator mode off" in e.text for e in c.of("relevitate", "SUPERVISOR_STATE")), 5)
        assert wait_for(lambda: c.truth.now_s() >= ack.controller_time_s + 0.1, 10)
        t, _, pssc = c.truth.arrays()
        assert np.any(pssc[t < ack.controller_time_s] > 0)  # it was compensating ...
        assert not np.any(pssc[t >= ack.controller_time_s])  # ... and stopped on the cancel's block, not TTL later
        n = len(c.relevitate_commands())
        assert wait_for(lambda: c.truth.now_s() >= ack.controller_time_s + 1.0, 10)
        assert len(c.relevitate_commands()) == n  # off: nothing more, though the rub persists


# ---------------------------------------------------------------------------------------------- pure: fall-back


def _spread():
    return (tdb(PERSISTENT, 705e-6, 702e-6, plane="TDB3"),)  # TDB3's clearance is 700 µm (rig file)


def test_after_contact_spread_the_fall_back_waits_for_the_interlock_to_clear_commanding_nothing():
    f = armed_supervisor(model(), methods=("pssc", "occ"), max_attempts=2)
    f.step(rub())
    f.step(rub(), others=_spread())
    assert f.sup.incident.attempts[0].result == "worsened"
    n = len(f.commands)
    assert isinstance(f.commands[-1][1].body, CancelAllBody)
    f.run(0.4, rub(), others=_spread())  # the monitor still reports TDB3 persistent (measured: 0.40 s after cancel)
    assert len(f.commands) == n and f.sup.state == COMPENSATING and len(f.sup.incident.attempts) == 1
    f.step(rub(), others=(tdb(FREE, 350e-6, 350e-6, plane="TDB3"),))
    assert [a.method for a in f.sup.incident.attempts] == ["pssc", "occ"]
    assert f.events[-1].kind == "RELEVITATION_START" and isinstance(f.commands[-1][1].body, PsscBody)


def test_an_interlock_that_outlasts_the_fall_back_wait_fails_the_incident():
    f = armed_supervisor(model(), methods=("pssc", "occ"), max_attempts=2)
    f.step(rub())
    f.step(rub(), others=_spread())
    n = len(f.commands)
    f.run(f.sup.s.fallback_wait_s + 0.05, rub(), others=_spread())
    assert f.sup.state == FAILED and len(f.commands) == n and len(f.sup.incidents[-1].attempts) == 1
    assert "no fall-back to occ" in f.events[-1].text and f.events[-1].severity == "CRITICAL"


def test_one_status_that_is_not_free_does_not_leave_pssc_without_its_baseline():
    # The buffer of normal operation restarts once the rotor has been free for baseline_s after anything but FREE;
    # a persistent contact detected while the new buffer is still short acts on the last full one.
    f = armed_supervisor(model(), methods=("pssc", "occ"), max_attempts=2)
    im, w, r = f.sup.baseline()
    f.step(tdb(UNKNOWN))
    for _ in range(int(round((f.sup.s.baseline_s + 0.2) / 0.01))):
        f.step(tdb())
        got = f.sup.baseline()
        assert got is not None, f.t
        np.testing.assert_allclose(got[0], im, rtol=1e-9)
    f.step(rub())
    assert f.events[-1].kind == "RELEVITATION_START" and f.sup.incident.attempts[0].method == "pssc"
