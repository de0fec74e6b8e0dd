"""A subscriber that falls behind still reads what was published: in a session with the overrides the recorder
and the view open theirs with (bus.session.HOLDING_CONSUMER_OVERRIDES) a payload is the subscriber's own
copy. Zenoh's shared-memory default would hand a same-host subscriber buffers of the publisher's pool to
read in place, reclaimed when its process does not confirm them in time; here the subscriber's process is
stopped (SIGSTOP) while 6,000 blocks go out, more than that pool's 16 MB, and every payload it then takes
off its ring must be intact and in order."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import zenoh

from bus.session import HOLDING_CONSUMER_OVERRIDES, free_port, loopback_config, make_config

REPO = Path(__file__).resolve().parents[1]
KEY = "shm-check/raw"
BLOCK_BYTES = 5800   # a raw block's size on the wire (100 samples of 14 float32 channels and a header)
STOPPED_BLOCKS = 6000  # 35 MB while the subscriber is stopped: twice Zenoh's 16 MB shared-memory pool

CONSUMER = textwrap.dedent(f"""
    import hashlib, json, sys
    import zenoh
    from bus.session import HOLDING_CONSUMER_OVERRIDES, make_config
    s = zenoh.open(make_config(None, [*HOLDING_CONSUMER_OVERRIDES, f'connect/endpoints:["tcp/127.0.0.1:{{sys.argv[1]}}"]']))
    sub = s.declare_subscriber({KEY!r}, zenoh.handlers.RingChannel(20000))
    print("ready", flush=True)
    sys.stdin.readline()
    got = corrupt = backwards = 0
    last = -1
    for _ in range(100000):
        x = sub.handler.try_recv()
        if x is None:
            break
        b = x.payload.to_bytes()
        head = b[:8]
        seq = int.from_bytes(head, "little")
        ok = b[8:40] == hashlib.sha256(head).digest() and b[40:] == bytes([seq % 251]) * (len(b) - 40)
        got += 1
        corrupt += not ok
        if ok:
            backwards += seq < last
            last = seq
    print(json.dumps({{"received": got, "corrupt": corrupt, "backwards": backwards, "last": last}}), flush=True)
""")


def payload(seq: int) -> bytes:
    """8 bytes of sequence, its sha256, then a byte that depends on it: any rewrite shows."""
    head = seq.to_bytes(8, "little")
    return head + hashlib.sha256(head).digest() + bytes([seq % 251]) * (BLOCK_BYTES - 40)


def test_a_holding_consumer_has_shared_memory_off_unless_its_command_line_says_otherwise():
    conf = make_config(None, list(HOLDING_CONSUMER_OVERRIDES))
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    later = make_config(None, [*HOLDING_CONSUMER_OVERRIDES, "transport/shared_memory/enabled:true"])
    assert json.loads(later.get_json("transport/shared_memory/enabled")) is True


def test_a_stopped_subscriber_reads_every_payload_intact_and_in_order(tmp_path):
    port = free_port()
    with zenoh.open(loopback_config(port)) as s:
        pub = s.declare_publisher(KEY, congestion_control=zenoh.CongestionControl.DROP)
        consumer = subprocess.Popen([sys.executable, "-c", CONSUMER, str(port)], cwd=REPO, stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
        try:
            assert consumer.stdout.readline().strip() == "ready"
            deadline = time.monotonic() + 20
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.05)
            assert pub.matching_status.matching
            time.sleep(0.3)  # the route is declared slightly before it carries data
            seq = 0
            for _ in range(200):
                pub.put(payload(seq))
                seq += 1
                time.sleep(0.002)
            os.kill(consumer.pid, signal.SIGSTOP)
            try:
                for _ in range(STOPPED_BLOCKS):
                    pub.put(payload(seq))
                    seq += 1
                    time.sleep(0.0005)
                time.sleep(3.0)  # longer than the pool's watchdog lets an unconfirmed buffer live
            finally:
                os.kill(consumer.pid, signal.SIGCONT)
            time.sleep(1.0)
            for _ in range(200):
                pub.put(payload(seq))
                seq += 1
                time.sleep(0.002)
            time.sleep(1.0)
            out, _ = consumer.communicate("go\n", timeout=60)
        finally:
            if consumer.poll() is None:
                consumer.kill()
                consumer.wait(10)
    got = json.loads(out.strip().splitlines()[-1])
    # DROP may lose blocks while the subscriber is stopped (its socket full); what it got is intact and in order
    assert got["corrupt"] == 0 and got["backwards"] == 0, got
    assert got["received"] >= 400 and got["last"] == seq - 1, got
