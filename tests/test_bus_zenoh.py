"""The bus over real Zenoh sessions on loopback (peers, multicast scouting off, a fresh port each)."""

import logging
import os
import queue
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from helpers import Inbox, wait_for, wait_matching

from bus import ambguard_pb2 as pb
from bus import codec, keys, registry, session
from bus.examples import example_messages
from bus.service import Service
from bus.subscriber import RateLimitedLogger, Subscriber

RIG = "test-rig"
REPO = Path(__file__).resolve().parents[1]


def _connect(pub, sub, probe, timeout_s=5.0):
    """Once the publisher sees the subscriber (Zenoh matching status), publish `probe` and wait until it is decoded."""
    assert wait_matching(pub, timeout_s), f"no route to {sub.key} within {timeout_s} s"
    pub.put(probe)
    assert wait_for(lambda: sub.decoded > 0, timeout_s), f"{sub.key}: the probe did not arrive"


@pytest.mark.parametrize("msg", example_messages(RIG), ids=lambda m: type(m).__name__)
def test_every_message_type_round_trips_between_two_sessions(sessions, msg):
    a, b = sessions
    topic = registry.topic_for(type(msg))
    key = keys.health_stats(RIG, "examples") if type(msg) is pb.Health else topic.key(RIG)
    inbox = Inbox()
    with Subscriber(b, key, type(msg), inbox, rig_id=RIG) as sub:
        pub = session.Publisher(a, key, type(msg))
        _connect(pub, sub, msg)
        pub.close()
    assert inbox.items[0] == msg
    assert sub.decode_errors == 0


def test_bad_payloads_are_counted_logged_and_do_not_stop_the_subscriber(sessions, caplog):
    a, b = sessions
    caplog.set_level(logging.WARNING, logger="bus.subscriber")
    good = [m for m in example_messages(RIG) if isinstance(m, pb.RawBlock)][0]
    good_bytes = codec.encode(good)
    wrong_version = pb.RawBlock()
    wrong_version.CopyFrom(good)
    wrong_version.header.schema_version = 99
    wrong_shape = pb.RawBlock()
    wrong_shape.CopyFrom(good)
    wrong_shape.n_samples = 99
    bad = {
        "truncated": (good_bytes[: len(good_bytes) // 2], "does not parse"),
        "oversized": (good_bytes * 400, "exceeds limit"),
        "wrong version": (wrong_version.SerializeToString(), "wrong schema version 99"),
        "wrong shape": (wrong_shape.SerializeToString(), "data length 1400 != channels x n_samples"),
        "garbage": (b"\x07garbage\xff\xff\xff", "does not parse"),
    }
    inbox = Inbox()
    # interval 0: every error logs, so each kind's line can be checked
    rlog = RateLimitedLogger(logging.getLogger("bus.subscriber"), interval_s=0.0)
    with Subscriber(b, keys.raw(RIG), pb.RawBlock, inbox, rig_id=RIG, rate_limited=rlog) as sub:
        pub = session.Publisher(a, keys.raw(RIG), pb.RawBlock, drop_when_congested=False)
        _connect(pub, sub, good)
        before = len(inbox)
        for payload, _ in bad.values():
            pub.put_bytes(payload)
        good.header.sequence = 1000
        pub.put(good)
        assert wait_for(lambda: len(inbox) > before and sub.decode_errors == len(bad))
        pub.close()
    assert sub.decode_errors == len(bad)
    assert inbox.items[-1].header.sequence == 1000  # still receiving after the errors
    text = "\n".join(r.getMessage() for r in caplog.records)
    for name, (_, reason) in bad.items():
        assert reason in text, f"{name}: {reason!r} not logged"


def test_a_flood_of_bad_messages_gives_a_bounded_log(sessions, caplog):
    a, b = sessions
    caplog.set_level(logging.WARNING, logger="bus.subscriber")
    inbox = Inbox()
    good = [m for m in example_messages(RIG) if isinstance(m, pb.Event)][0]
    with Subscriber(b, keys.events(RIG), pb.Event, inbox, rig_id=RIG) as sub:  # default 5 s interval
        pub = session.Publisher(a, keys.events(RIG), pb.Event)  # BLOCK: none of the 1000 lost
        _connect(pub, sub, good)
        for _ in range(1000):
            pub.put_bytes(b"\xff\xfe bad")
        assert wait_for(lambda: sub.decode_errors == 1000, 10.0)
        pub.close()
    lines = [r for r in caplog.records if "decode error" in r.getMessage()]
    assert 1 <= len(lines) <= 3  # one at the start, at most one more per 5 s of this ~1 s test
    assert sub.rlog.suppressed(f"decode:{keys.events(RIG)}") >= 997


def test_sequence_gaps_are_counted(sessions):
    a, b = sessions
    msgs = {m.header.sequence: m for m in (example_messages(RIG, s)[0] for s in (1, 2, 3, 6, 7, 10))}
    inbox = Inbox()
    with Subscriber(b, keys.raw(RIG), pb.RawBlock, inbox, rig_id=RIG) as sub:
        pub = session.Publisher(a, keys.raw(RIG), pb.RawBlock, drop_when_congested=False)
        _connect(pub, sub, msgs[1])
        for s in (2, 3, 6, 7, 10):
            pub.put(msgs[s])
        assert wait_for(lambda: len(inbox) >= 6 and inbox.items[-1].header.sequence == 10)
        pub.close()
    received = [m.header.sequence for m in inbox.items]
    assert received[-5:] == [2, 3, 6, 7, 10]
    assert sub.gaps == 2 + 2  # 4,5 and 8,9


def test_a_subscriber_without_a_worker_hands_over_in_the_owners_thread_when_polled(sessions):
    """worker=False: nothing is handled until poll(), which takes everything queued in the caller's
    thread (decoded, gap-counted, bad payloads counted as with a worker); close() hands over the rest."""
    a, b = sessions
    msgs = {s: example_messages(RIG, s)[0] for s in (1, 2, 3, 6, 7)}
    threads = []
    sub = Subscriber(b, keys.raw(RIG), pb.RawBlock, lambda m: threads.append((m.header.sequence, threading.get_ident())),
                     rig_id=RIG, worker=False)
    try:
        pub = session.Publisher(a, keys.raw(RIG), pb.RawBlock, drop_when_congested=False)
        assert wait_matching(pub, 5.0)
        pub.put(msgs[1])
        assert wait_for(lambda: sub.poll() == 1, 5.0)
        for s in (2, 3):
            pub.put(msgs[s])
        pub.put_bytes(b"\x0a\x03bad")
        time.sleep(0.3)
        assert [s for s, _ in threads] == [1]  # queued, not handled: no thread of the subscriber's own
        assert wait_for(lambda: sub.poll() > 0 and sub.received == 4, 5.0)
        assert [s for s, _ in threads] == [1, 2, 3] and sub.decode_errors == 1
        assert {t for _, t in threads} == {threading.get_ident()}
        seen = Inbox()
        # a witness in the same session: it has a sample when `sub`'s ring has it
        with Subscriber(b, keys.raw(RIG), pb.RawBlock, seen, rig_id=RIG) as witness:
            for s in (6, 7):
                pub.put(msgs[s])
            assert wait_for(lambda: [m.header.sequence for m in seen.items][-1:] == [7], 5.0), witness.counters()
        pub.close()
        sub.close()  # 6 and 7 reached this session: close() hands them over
    finally:
        sub.close()
    assert [s for s, _ in threads] == [1, 2, 3, 6, 7] and sub.gaps == 2  # 4 and 5
    with pytest.raises(RuntimeError, match="without a worker"):
        with Subscriber(b, keys.raw(RIG), pb.RawBlock, threads.append) as worker_sub:
            worker_sub.poll()


def test_a_block_subscriber_hands_over_the_decoded_block_and_its_samples(sessions):
    """blocks=True: the handler gets codec.decode_block's Block and samples, equal to the message `decode`
    gives; a bad payload or another rig's block is a decode error as without it; only block types."""
    a, b = sessions
    msgs = [example_messages(RIG, s)[0] for s in (1, 2, 4)]  # RawBlocks; 3 is missing
    got = []
    sub = Subscriber(b, keys.raw(RIG), pb.RawBlock, lambda blk, x: got.append((blk, x)), rig_id=RIG, worker=False,
                     blocks=True)
    try:
        pub = session.Publisher(a, keys.raw(RIG), pb.RawBlock, drop_when_congested=False)
        assert wait_matching(pub, 5.0)
        for m in msgs:
            pub.put(m)
        pub.put_bytes(b"\x0a\x03bad")
        pub.put(example_messages("other-rig", 5)[0])
        assert wait_for(lambda: sub.poll() >= 0 and sub.received == 5, 5.0), sub.counters()
        pub.close()
    finally:
        sub.close()
    assert sub.decoded == 3 and sub.decode_errors == 2 and sub.gaps == 1
    for m, (blk, x) in zip(msgs, got, strict=True):
        assert isinstance(blk, codec.Block) and blk.message() == m
        assert blk.header == m.header and blk.channel_names == tuple(m.channel_names)
        np.testing.assert_array_equal(x, codec.block_array(m))
    with pytest.raises(TypeError, match="sample block types"):
        Subscriber(b, keys.events(RIG), pb.Event, got.append, blocks=True)


def test_messages_from_another_rig_are_rejected(sessions):
    a, b = sessions
    inbox = Inbox()
    mine, theirs = example_messages(RIG)[4], example_messages("other-rig")[4]
    with Subscriber(b, keys.events(RIG), pb.Event, inbox, rig_id=RIG) as sub:
        pub = session.Publisher(a, keys.events(RIG), pb.Event)
        _connect(pub, sub, mine)
        pub.put(theirs)
        assert wait_for(lambda: sub.decode_errors == 1)
        pub.close()
    assert "wrong rig 'other-rig'" in sub.last_error


def test_a_slow_handler_does_not_block_the_publisher(sessions):
    a, b = sessions
    release = threading.Event()
    raw = example_messages(RIG)[0]

    def slow(_msg):
        release.wait(5.0)

    with Subscriber(b, keys.raw(RIG), pb.RawBlock, slow, rig_id=RIG, capacity=8) as sub:
        pub = session.Publisher(a, keys.raw(RIG), pb.RawBlock)
        _connect(pub, sub, raw)  # the worker is now stuck in the handler
        # Baseline in the same run: the same puts to a key nobody subscribes to.
        free = session.Publisher(a, keys.frames(RIG), pb.RawBlock, drop_when_congested=True)
        t0 = time.perf_counter()
        for _ in range(500):
            free.put(raw)
        t_free = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(500):
            pub.put(raw)
        t_slow = time.perf_counter() - t0
        release.set()
        pub.close()
        free.close()
    assert t_slow < 20 * t_free + 0.5  # a blocked producer would wait 5 s on the handler


CHILD = textwrap.dedent("""
    import sys, zenoh
    from bus.service import Service
    from bus.session import loopback_config
    with zenoh.open(loopback_config(0, [int(sys.argv[1])])) as s:
        svc = Service(s, "test-rig", "child", health_period_s=0.1)
        svc.install_signal_handlers()
        with svc:
            svc.ready()
            print("ready", flush=True)
            svc.stop_event.wait(30)
        print("stopped", flush=True)
""")


def test_liveliness_token_follows_a_service_process_through_sigterm():
    port = session.free_port()
    with zenoh.open(session.loopback_config(port)) as s:
        token_changes: queue.SimpleQueue = queue.SimpleQueue()
        changes = s.liveliness().declare_subscriber(keys.health_tokens_all(RIG), token_changes.put, history=True)
        health = Inbox()
        hsub = Subscriber(s, keys.health_stats(RIG, "child"), pb.Health, health, rig_id=RIG)
        env = dict(os.environ, PYTHONPATH=str(REPO))
        proc = subprocess.Popen([sys.executable, "-c", CHILD, str(port)], cwd=REPO, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            def next_change(timeout_s):
                try:
                    return token_changes.get(timeout=timeout_s)
                except queue.Empty:
                    return None

            put = next_change(15.0)
            assert put is not None, "token never appeared"
            assert str(put.key_expr) == keys.health_token(RIG, "child")
            assert put.kind == zenoh.SampleKind.PUT
            replies = list(s.liveliness().get(keys.health_tokens_all(RIG), timeout=2.0))
            assert [str(r.ok.key_expr) for r in replies if r.ok] == [keys.health_token(RIG, "child")]
            assert wait_for(lambda: len(health) >= 2, 5.0), "no health messages"
            assert health.items[-1].state == pb.SERVICE_STATE_RUNNING

            proc.send_signal(signal.SIGTERM)
            gone = next_change(10.0)
            assert gone is not None and gone.kind == zenoh.SampleKind.DELETE
            out, err = proc.communicate(timeout=10)
            assert proc.returncode == 0, err
            assert out.split() == ["ready", "stopped"]
            assert wait_for(lambda: health.items[-1].state == pb.SERVICE_STATE_STOPPING, 2.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
            hsub.close()
            changes.undeclare()


def test_service_in_process_stops_on_request_and_drops_token(sessions):
    a, b = sessions
    svc = Service(a, RIG, "inproc", health_period_s=0.05)
    with svc:
        assert wait_for(lambda: any(r.ok for r in b.liveliness().get(keys.health_token(RIG, "inproc"),
                                                                     timeout=0.5)), 5.0)
        threading.Timer(0.1, svc.request_stop).start()
        assert svc.stop_event.wait(5.0)
    assert wait_for(lambda: not any(r.ok for r in b.liveliness().get(keys.health_token(RIG, "inproc"),
                                                                     timeout=0.5)), 5.0)


def test_a_later_counter_source_does_not_bring_back_replaced_subscriber_counters():
    svc = Service(None, "counter-rig", "svc")  # counters need no session
    svc._subs.append(type("Sub", (), {"counters": lambda self: {"received": 7}})())
    svc.add_counter_source(lambda: {"blocks": 3}, replace_subscribers=True)
    svc.add_counter_source(lambda: {"extra": 1})
    assert svc.all_counters() == {"blocks": 3, "extra": 1}


STOP_UNDER_LOCK = textwrap.dedent("""
    import os, signal, sys, threading
    from bus.service import Service
    svc = Service(None, "test-rig", "child")
    svc.install_signal_handlers()
    # CPython's Event waits and sets under a plain Lock (its Condition's): the signal comes while this, the
    # main thread, holds it, as it does for an instant inside every Event.wait(timeout) of a service loop.
    with svc.stop_event._cond:
        os.kill(os.getpid(), signal.SIGTERM)  # the handler runs here, in this thread, under the lock
    print("stopped" if svc.stop_event.wait(30) else "not stopped", flush=True)
""")


def test_a_stop_signal_while_the_main_thread_holds_the_stop_events_lock_still_stops():
    # A handler that set the event itself would wait for the lock its own thread holds: the child hung.
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-c", STOP_UNDER_LOCK], cwd=REPO, env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "stopped", (r.stdout, r.stderr)


RUNTIME_CHILD = textwrap.dedent("""
    import glob, json, os, sys, time
    import zenoh
    from bus import session
    if sys.argv[1] == "router":  # as the launcher opens its router: a router on loopback, then a client of it
        session.use_router_runtime()
        port = session.free_port()
        conf = session.loopback_config(port)
        conf.insert_json5("mode", '"router"')
        a = zenoh.open(conf)
        c = session.loopback_config(0, [port])
        c.insert_json5("mode", '"client"')
        c.insert_json5("listen/endpoints", "[]")
        b = zenoh.open(c)
        assert session.client_environment()["ZENOH_RUNTIME"] == (os.environ.get("GIVEN") or session.ZENOH_RUNTIME_DEFAULT)
    else:
        a, b = session.loopback_sessions(2)
    ring = b.declare_subscriber("ambguard/runtime-check", zenoh.handlers.RingChannel(16))
    got = None
    for _ in range(200):  # until the route is up: at most 200 x 25 ms
        a.put("ambguard/runtime-check", b"x")
        time.sleep(0.025)
        s = ring.handler.try_recv()
        if s is not None:
            got = s.payload.to_bytes()
            break
    names = sorted(open(p).read().strip() for p in glob.glob(f"/proc/{os.getpid()}/task/*/comm"))
    print(os.environ["ZENOH_RUNTIME"], "|", got, "|", " ".join(names), flush=True)
    a.close(); b.close()
""")


def _runtime_child(role: str, given: str | None) -> tuple[str, str, list[str]]:
    """(ZENOH_RUNTIME, what arrived, the rx threads) of a child process with two sessions as `role`."""
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"} | {"PYTHONPATH": str(REPO)}
    if given:
        env["ZENOH_RUNTIME"] = env["GIVEN"] = given
    r = subprocess.run([sys.executable, "-c", RUNTIME_CHILD, role], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    runtime, got, threads = (p.strip() for p in r.stdout.split("|"))
    return runtime, got, sorted(t for t in threads.split() if t.startswith("rx-"))


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="thread names from /proc")
@pytest.mark.parametrize("given", [None, "(rx: (worker_threads: 2))"])
def test_sessions_receive_on_one_zenoh_thread_unless_the_environment_says_otherwise(given):
    runtime, got, rx = _runtime_child("peers", given)
    assert got == "b'x'"  # data flows, both sessions' links received on the one thread
    if given is None:
        assert runtime == session.ZENOH_RUNTIME_DEFAULT and rx == ["rx-0"], rx
    else:  # Zenoh's own two rx threads, as asked
        assert runtime == given and rx == ["rx-0", "rx-1"], rx


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="thread names from /proc")
@pytest.mark.parametrize("given", [None, "(rx: (worker_threads: 2))"])
def test_a_router_receives_on_its_acceptor_thread_and_starts_services_with_the_clients_runtime(given):
    runtime, got, rx = _runtime_child("router", given)  # the child also checks client_environment()
    assert got == "b'x'"
    if given is None:
        assert runtime == session.ZENOH_RUNTIME_ROUTER and rx == [], rx
    else:
        assert runtime == given and rx == ["rx-0", "rx-1"], rx
