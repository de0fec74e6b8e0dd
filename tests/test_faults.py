"""Faults during a run, every service its own process on loopback Zenoh (ambguard.topology.Launch):
rig (pace 1) -> daq -> record, monitor, relevitate. Each of record, daq, monitor, relevitate and the rig in turn
is killed with SIGKILL and started again with the same command line while the others run on:

- the others keep running: each publishes Health after the kill, the monitor its status (a stale one while daq
  is dead), and their processes are alive at the end;
- the restarted service resumes: its token is back and it publishes again (record: a new file that reads
  back with the mcap library; daq: frames; monitor: status; relevitate: Health counting statuses again; the
  rig: a new simulation from t = 0, framed by daq and watched by a monitor still RUNNING);
- the recorder loses nothing it received and marks what it missed: its finished file holds exactly what its
  final Health says it wrote, every raw block of each of the rig's two runs once and in order, the
  frames' gap across daq's death, and a SEQUENCE_GAP event for each producer that started over; the
  killed recorder's file is salvaged by `recover` up to its last flush.

relevitate killed during a compensation is tests/test_relevitate_node.py's case. The router restart is
tests/test_faults_router.py.
"""

from __future__ import annotations

import os
import subprocess
import threading
import time
from pathlib import Path

import pytest
from helpers import chain_topology, wait_for
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from ambguard.topology import Launch, parse_topology
from bus import ambguard_pb2 as pb
from bus import codec, keys
from daq import recording
from rigconfig import load_rig

RIG = load_rig()
RIG_ID = RIG.rig_id
HEALTH_PERIOD_S = 1.0  # bus.registry.HEALTH_RATE_HZ
START_S = 90.0   # a process started again: imports, session, token (seconds on a loaded machine)
FLOW_S = 60.0    # until its output flows again (the monitor compiles on its first frame when uncached)

TOPOLOGY = chain_topology("faults", ("record", "monitor", "relevitate"))
VICTIMS = ("record", "daq", "monitor", "relevitate", "rig")
TOKENS = {"record": "record", "daq": "daq", "monitor": "monitor", "relevitate": "relevitate", "rig": "sim_rig"}


class Watch:
    """When (monotonic) each key of the rig was last put on the bus, and every Event. A Zenoh callback
    keeps only the arrival time (no decoding of the 100 Hz blocks in the test)."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.arrivals: dict[str, list[float]] = {}
        self.events: list[pb.Event] = []
        self.subs = [session.declare_subscriber(f"{keys.prefix(RIG_ID)}/**", self._on)]

    def _on(self, sample) -> None:
        key, now = str(sample.key_expr), time.monotonic()
        with self.lock:
            self.arrivals.setdefault(key, []).append(now)
        if key == keys.events(RIG_ID):
            try:
                ev = codec.decode(pb.Event, sample.payload.to_bytes(), rig_id=RIG_ID)
            except codec.DecodeError:
                return
            with self.lock:
                self.events.append(ev)

    def count_after(self, key: str, t: float) -> int:
        with self.lock:
            return sum(x > t for x in self.arrivals.get(key, ()))

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _restart(run: Launch, name: str) -> None:
    """The service's process again, with the same command line and log (appended)."""
    r = run.services[name]
    with open(r.log_path, "ab") as log:
        r.proc = subprocess.Popen(r.argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                  env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _resumed(run: Launch, watch: Watch, name: str, t: float, out: Path) -> bool:
    """Has the restarted `name` (started at monotonic `t`) published its output again?"""
    if not run.alive(name):
        return False
    if name == "daq":
        return watch.count_after(keys.frames(RIG_ID), t) >= 10
    if name == "monitor":
        return watch.count_after(keys.status(RIG_ID), t) >= 5
    if name == "relevitate":
        h = run.health(name)
        return (watch.count_after(keys.health_stats(RIG_ID, name), t) >= 1 and h is not None
                and h.counters.get("statuses", 0) > 0)
    if name == "rig":  # a new simulation, from t = 0: its blocks framed by daq and watched by the monitor again
        h = run.health("monitor")
        return (watch.count_after(keys.raw(RIG_ID), t) >= 10 and watch.count_after(keys.frames(RIG_ID), t) >= 10
                and watch.count_after(keys.status(RIG_ID), t) >= 5 and h is not None
                and h.state == pb.SERVICE_STATE_RUNNING)
    if name == "record":
        h = run.health(name)
        return (len(sorted(out.glob("recordings/run-*"))) == 2 and h is not None
                and h.counters.get("written", 0) > 0 and watch.count_after(keys.health_stats(RIG_ID, name), t) >= 1)
    raise AssertionError(name)


def _read_finished(path: Path) -> list[tuple[str, object]]:
    """(topic, decoded message) of a finished recording, with the mcap library (its summary must be there)."""
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None, f"{path} is not a finished MCAP file"
        return [(ch.topic, m) for _s, ch, _r, m in reader.iter_decoded_messages()]


@pytest.fixture(scope="module")
def faults(tmp_path_factory):
    """The run with its four kills and restarts; what was measured along it."""
    out = tmp_path_factory.mktemp("faults")
    downtime: dict[str, float] = {}
    kept_on: dict[str, dict[str, int]] = {}
    with Launch(parse_topology(TOPOLOGY), out=out) as run:
        watch = Watch(run.session)
        try:
            assert wait_for(lambda: watch.count_after(keys.status(RIG_ID), 0.0) >= 5, FLOW_S), run.tail("monitor")
            for victim in VICTIMS:
                proc = run.services[victim].proc
                t_kill = time.monotonic()
                proc.kill()
                assert proc.wait(10) == -9
                assert wait_for(lambda v=victim: not run.alive(v), 10), f"{victim}'s token outlived its process"
                # The others publish on: two Health periods of each, after the kill.
                others = [n for n in TOKENS if n != victim]

                def healthy_after(t=t_kill, others=others, victim=victim):
                    status_on = victim == "monitor" or watch.count_after(keys.status(RIG_ID), t) >= 20  # 20 Hz
                    return status_on and all(watch.count_after(keys.health_stats(RIG_ID, TOKENS[o]), t) >= 2
                                             for o in others)
                assert wait_for(healthy_after, 10 * HEALTH_PERIOD_S), (victim, watch.count_after(keys.status(RIG_ID), t_kill), {
                    o: watch.count_after(keys.health_stats(RIG_ID, TOKENS[o]), t_kill) for o in others})
                kept_on[victim] = {o: watch.count_after(keys.health_stats(RIG_ID, TOKENS[o]), t_kill) for o in others}
                t_restart = time.monotonic()
                _restart(run, victim)
                assert wait_for(lambda v=victim, t=t_restart: _resumed(run, watch, v, t, out), START_S + FLOW_S), \
                    run.tail(victim)
                downtime[victim] = time.monotonic() - t_kill
            alive = {n: r.proc.poll() is None for n, r in run.services.items()}
            events = list(watch.events)
        finally:
            watch.close()
    yield {"out": out, "run": run, "alive": alive, "events": events, "downtime": downtime, "kept_on": kept_on}


def test_every_service_runs_on_while_another_is_killed_and_each_resumes_after_its_restart(faults):
    run = faults["run"]
    assert all(faults["alive"].values()), faults["alive"]
    assert set(faults["downtime"]) == set(VICTIMS)
    # each stopped cleanly at the end, restarted ones included
    assert not run.failed, {n: run.tail(n) for n in run.failed}
    print("\nkill -> output again, s:", {k: round(v, 1) for k, v in faults["downtime"].items()})


def test_the_restarted_recorder_wrote_a_new_file_holding_everything_it_received(faults):
    out, run = faults["out"], faults["run"]
    first_dir, second_dir = sorted(out.glob("recordings/run-*"))
    files = sorted(second_dir.glob("*.mcap"))
    assert files and not list(second_dir.glob("*.active")), list(second_dir.iterdir())
    msgs = [m for f in files for m in _read_finished(f)]
    final = run.health("record")  # its last Health, sent after the file was finished
    assert final.state == pb.SERVICE_STATE_STOPPING
    assert final.counters["decode_errors"] == 0
    assert len(msgs) == final.counters["written"] == final.counters["received"]
    by_topic: dict[str, list] = {}
    for topic, m in msgs:
        by_topic.setdefault(topic, []).append(m)
    # the rig never stopped: every raw block once, in order, across daq's, monitor's and relevitate's deaths
    # the rig's two runs (killed last): each one's raw blocks once, in order, across the others' deaths
    raw = [m.header.sequence for m in by_topic[keys.raw(RIG_ID)]]
    cut = next(i for i in range(1, len(raw)) if raw[i] < raw[i - 1])
    for run_seq in (raw[:cut], raw[cut:]):
        assert run_seq == list(range(run_seq[0], run_seq[0] + len(run_seq))), "raw blocks lost or repeated"
    assert raw[cut] <= 1  # the new simulation's first block (sequences start at 0 or 1)
    # daq's death is a hole in the frames (their sequence is the raw block's), which the recorder counted
    frames = [m.header.sequence for m in by_topic[keys.frames(RIG_ID)]]
    holes = sum(b - a - 1 for a, b in zip(frames, frames[1:], strict=False) if b > a + 1)
    assert holes > 0 and final.counters["gaps"] >= holes
    # each producer that started over (its Health, the monitor's status) is announced and recorded
    gaps = [m.text for m in by_topic[keys.events(RIG_ID)]
            if m.kind == pb.EVENT_KIND_SEQUENCE_GAP and m.header.producer == "record"]
    for name in ("daq", "monitor", "relevitate", "sim_rig"):
        assert any(t.startswith(f"{name} restarted on ") for t in gaps), (name, gaps)
    assert final.counters["producer_restarts"] >= 4


def test_the_killed_recorders_file_is_salvaged_up_to_its_last_flush(faults, tmp_path):
    first_dir = sorted(faults["out"].glob("recordings/run-*"))[0]
    active = list(first_dir.glob("*.mcap.active"))
    assert len(active) == 1, list(first_dir.iterdir())
    fixed = tmp_path / "first.mcap"
    report = recording.recover(active[0], fixed)
    assert not report["complete"] and report["messages"] > 0
    raw = [m.header.sequence for topic, m in _read_finished(fixed) if topic == keys.raw(RIG_ID)]
    assert raw and raw == list(range(raw[0], raw[0] + len(raw)))
