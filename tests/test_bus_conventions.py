"""Zenoh conventions of the bus over real sessions on loopback: every publisher declares its protobuf encoding
with the schema name, services answer queries for their last Health (and the monitor's status publisher for
its last status; daq for the rig file and its calibration), so a late joiner asks instead of waiting;
`ambguard ask` uses those queryables; systemd's notify protocol over a real unix datagram socket; RUST_LOG
switches on Zenoh's own log."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from helpers import wait_for, wait_matching

from bus import ambguard_pb2 as pb
from bus import codec, keys, registry
from bus.examples import example_messages
from bus.service import Notifier, Service, ask, config_key, message_type_of
from bus.session import Publisher, encoding_of, free_port, loopback_config
from daq.calibration import Calibration
from rigconfig import load_rig, rig_text

REPO = Path(__file__).resolve().parents[1]
RIG = "test-rig"
PAPER = load_rig()  # the packaged rig: what `ambguard daq` runs with by default


def _status(seq: int) -> pb.MonitorStatus:
    return next(m for m in example_messages(RIG, sequence=seq) if isinstance(m, pb.MonitorStatus))


# -- encoding ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("msg", example_messages(RIG), ids=lambda m: type(m).__name__)
def test_every_publisher_declares_protobuf_with_its_schema_name(sessions, msg):
    a, b = sessions
    mt = type(msg)
    key = keys.health_stats(RIG, "examples") if mt is pb.Health else registry.topic_for(mt).key(RIG)
    seen: list[str] = []
    sub = b.declare_subscriber(key, lambda s: seen.append(str(s.encoding)))
    pub = Publisher(a, key, mt)
    try:
        assert wait_matching(pub)
        pub.put(msg)
        assert wait_for(lambda: seen, 5.0)
    finally:
        pub.close()
        sub.undeclare()
    assert seen[0] == f"application/protobuf;ambguard.v1.{mt.__name__}"
    assert message_type_of(seen[0]) is mt  # and a reader finds the message type from it


def test_an_encoding_that_is_not_ours_names_no_message_type():
    assert message_type_of("application/json") is None
    assert message_type_of("application/protobuf;other.v1.RawBlock") is None
    assert message_type_of("application/protobuf;ambguard.v1.NoSuchMessage") is None
    assert message_type_of(str(encoding_of(pb.Event))) is pb.Event


# -- queryables ---------------------------------------------------------------------------------------------


def test_a_service_answers_for_its_last_health_and_says_when_it_has_none(sessions):
    a, b = sessions
    key = keys.health_stats(RIG, "probe")
    svc = Service(a, RIG, "probe", health_period_s=3600.0)  # no Health by itself within the test
    svc.count("things", 7)
    with svc:
        answers = []
        assert wait_for(lambda: answers.extend(ask(b, key, 1.0)) or answers, 10.0)
        assert answers[0].payload is None and answers[0].key == key
        assert answers[0].error == f"{key}: probe has published nothing on it yet"
        svc.ready()  # everything declared: its first Health, at once
        got = ask(b, key, 2.0)
        assert [x.key for x in got] == [key] and got[0].message_type is pb.Health
        h = codec.decode(pb.Health, got[0].payload, rig_id=RIG)
        assert h.service == "probe" and h.state == pb.SERVICE_STATE_RUNNING and h.counters["things"] == 7
    # stopped: the queryable goes with the token
    assert wait_for(lambda: not ask(b, key, 0.5), 10.0)


def test_a_late_joiner_asks_for_the_last_status_and_events_are_not_kept(sessions):
    a, b = sessions
    svc = Service(a, RIG, "monitor", health_period_s=3600.0)
    with svc:
        status = svc.publisher(keys.status(RIG), pb.MonitorStatus)
        events = svc.publisher(keys.events(RIG), pb.Event)
        sent = [_status(seq) for seq in (1, 2, 3)]
        for msg in sent:
            status.put(msg)
        events.put(next(m for m in example_messages(RIG) if isinstance(m, pb.Event)))
        # b joins now: nothing more is published, yet it learns the current state
        got: list = []
        assert wait_for(lambda: got.extend(ask(b, keys.status(RIG), 1.0)) or got, 10.0)
        assert len(got) == 1 and got[0].key == keys.status(RIG)
        assert got[0].encoding == "application/protobuf;ambguard.v1.MonitorStatus"
        assert codec.decode(pb.MonitorStatus, got[0].payload, rig_id=RIG) == sent[-1]
        assert ask(b, keys.events(RIG), 0.5) == []  # events are not state: nobody answers for them
        # one wildcard query reaches every rig's status and every service's health
        assert svc.publish_health()
        assert {x.key for x in ask(b, f"{keys.ROOT}/*/status", 2.0)} == {keys.status(RIG)}
        assert {x.key for x in ask(b, f"{keys.ROOT}/{RIG}/health/*/stats", 2.0)} == {keys.health_stats(RIG, "monitor")}


def test_a_fixed_answer_carries_its_encoding(sessions):
    a, b = sessions
    svc = Service(a, RIG, "daq", health_period_s=3600.0)
    with svc:
        svc.answer(config_key(RIG, "calibration"), b'{"k": 1}', zenoh.Encoding.APPLICATION_JSON)
        got: list = []
        assert wait_for(lambda: got.extend(ask(b, config_key(RIG, "calibration"), 1.0)) or got, 10.0)
    assert got[0].payload == b'{"k": 1}' and got[0].encoding == "application/json" and got[0].message_type is None


def test_config_key_refuses_an_unknown_item():
    with pytest.raises(ValueError, match="unknown configuration item 'rigs'"):
        config_key(RIG, "rigs")


# -- the notify protocol ----------------------------------------------------------------------------------


class NotifySocket:
    """What systemd listens on: a unix datagram socket (a path, or '@name' in the abstract namespace)."""

    def __init__(self, address: str):
        self.address = address
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind("\0" + address[1:] if address.startswith("@") else address)
        self.sock.settimeout(0.2)
        self.datagrams: list[str] = []

    def receive_until(self, cond, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if cond(self.datagrams):
                return True
            try:
                self.datagrams.append(self.sock.recv(4096).decode())
            except TimeoutError:
                pass
        return cond(self.datagrams)

    def drain(self) -> None:
        """Read what is queued (a sender does not wait for a full queue: it drops, as it should)."""
        self.receive_until(lambda d: False, 0.3)

    def close(self):
        self.sock.close()


def _count(lines: list[str], word: str) -> int:
    return sum(word in d.split("\n") for d in lines)


@pytest.mark.parametrize("abstract", [False, True], ids=["path", "abstract"])
def test_ready_then_a_watchdog_ping_per_health_then_stopping(sessions, tmp_path, abstract):
    a, b = sessions
    address = f"@ambguard-notify-test-{os.getpid()}" if abstract else str(tmp_path / "notify")
    ns = NotifySocket(address)
    health: list = []
    sub = b.declare_subscriber(keys.health_stats(RIG, "probe"), lambda s: health.append(time.monotonic()))
    try:
        with Service(a, RIG, "probe", health_period_s=0.05, notifier=Notifier(address)) as svc:
            # Not ready yet: Health says STARTING and systemd hears nothing (its start timeout decides).
            assert wait_for(lambda: len(health) >= 3, 20.0) and ns.datagrams == []
            svc.ready()
            assert ns.receive_until(lambda d: _count(d, "WATCHDOG=1") >= 3, 20.0), ns.datagrams
        assert ns.receive_until(lambda d: _count(d, "STOPPING=1") == 1, 5.0), ns.datagrams
    finally:
        sub.undeclare()
        ns.close()
    d = ns.datagrams
    assert d[0].split("\n") == ["READY=1", "STATUS=probe running"]  # ready with the Health of ready()
    assert _count(d, "READY=1") == 1
    assert all(x.split("\n")[0] == "WATCHDOG=1" for x in d[1:-1])
    assert d[-1].split("\n")[0] == "STOPPING=1"


def test_without_a_notify_socket_nothing_is_sent_and_a_dead_one_is_counted(tmp_path):
    assert not Notifier(None).enabled and Notifier(None).notify("READY=1") is False
    assert Notifier.from_env({}).address is None
    dead = Notifier(str(tmp_path / "nobody-listens"))
    assert dead.notify("READY=1") is False and dead.errors == 1 and dead.sent == 0


def test_a_listener_that_stops_reading_never_blocks_the_sender(tmp_path):
    ns = NotifySocket(str(tmp_path / "notify"))
    n = Notifier(ns.address)
    try:
        t0 = time.monotonic()
        results = [n.notify("WATCHDOG=1") for _ in range(200)]  # far beyond the queue of an unread socket
        assert time.monotonic() - t0 < 10.0  # bounded; a blocking send would hang here forever
        assert results[0] and not results[-1] and n.sent + n.errors == 200 and n.errors > 0
    finally:
        n.close()
        ns.close()


# -- real processes: daq under a (simulated) systemd, asked by `ambguard ask` -------------------------------


@pytest.fixture(scope="module")
def daq_under_notify(tmp_path_factory):
    """`ambguard daq` as a client of a router session on loopback, with $NOTIFY_SOCKET pointing at a socket
    of ours: what systemd gives a Type=notify unit."""
    d = tmp_path_factory.mktemp("notify")
    ns = NotifySocket(str(d / "notify"))
    port = free_port()
    conf = loopback_config(port)
    conf.insert_json5("mode", '"router"')
    router = zenoh.open(conf)
    bus_args = ["--zenoh-cfg", 'mode:"client"', "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]',
                "--zenoh-cfg", "listen/endpoints:[]"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "NOTIFY_SOCKET": ns.address}
    proc = subprocess.Popen([sys.executable, "-m", "ambguard.cli", "daq", *bus_args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield proc, ns, router, bus_args
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        router.close()
        ns.close()


def test_a_service_process_tells_systemd_it_is_ready_and_alive(daq_under_notify):
    proc, ns, _, _ = daq_under_notify
    assert ns.receive_until(lambda d: _count(d, "WATCHDOG=1") >= 2, 120.0), (ns.datagrams, proc.poll())
    assert ns.datagrams[0].startswith("READY=1\nSTATUS=daq running")


def test_ambguard_ask_reads_what_daq_serves(daq_under_notify):
    proc, ns, router, bus_args = daq_under_notify
    assert ns.receive_until(lambda d: _count(d, "READY=1") == 1, 120.0)

    def ambguard_ask(*args, env=None):
        return subprocess.run([sys.executable, "-m", "ambguard.cli", "ask", *args, *bus_args], cwd=REPO,
                              capture_output=True, text=True, timeout=120, env=env)

    r = ambguard_ask("rig", "--json")
    assert r.returncode == 0, r.stderr
    (answer,) = [json.loads(line) for line in r.stdout.splitlines()]
    assert answer["key"] == config_key(PAPER.rig_id, "rig") and answer["encoding"] == "application/yaml"
    assert answer["text"] == rig_text(PAPER)
    r = ambguard_ask("calibration", "--json")
    assert json.loads(json.loads(r.stdout)["text"]) == json.loads(Calibration.from_rig(PAPER).to_json())
    r = ambguard_ask("health", "--json")
    (h,) = [json.loads(line) for line in r.stdout.splitlines()]
    assert h["key"] == keys.health_stats(PAPER.rig_id, "daq") and h["type"] == "Health"
    assert h["message"]["service"] == "daq" and h["message"]["state"] == "SERVICE_STATE_RUNNING"
    # nothing answers for a rig nobody serves: exit status 1, said on stderr
    r = ambguard_ask("status", "--rig-id", "no-such-rig", "--timeout-s", "0.5")
    assert r.returncode == 1 and "no answer on ambguard/no-such-rig/status" in r.stderr
    r = ambguard_ask("frames/of/a/rig")
    assert r.returncode == 2 and "neither one of all, status" in r.stderr
    # RUST_LOG switches on Zenoh's own log (to stdout); without it only errors would show
    r = ambguard_ask("health", env={**os.environ, "RUST_LOG": "zenoh=info"})
    assert r.returncode == 0 and "Using ZID" in r.stdout
    assert "Using ZID" not in ambguard_ask("health").stdout

    ns.drain()
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert ns.receive_until(lambda d: _count(d, "STOPPING=1") == 1, 5.0)
