"""The daq node over real Zenoh sessions on loopback: UDP frames (as `ambguard daq` subprocess),
the bus raw stream with bad input (in process), Health counters."""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from helpers import Inbox, wait_for, wait_matching

from bus import ambguard_pb2 as pb
from bus import codec, keys, session
from bus.service import Service
from bus.session import Publisher
from bus.subscriber import Subscriber
from daq import synthetic, udp_frame
from daq.calibration import Calibration
from daq.node import DaqNode
from daq.sources import BusSource
from rigconfig import load_rig

REPO = Path(__file__).resolve().parents[1]
RIG = load_rig()
CAL = Calibration.from_rig(RIG)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn(args, port):
    """`ambguard <args>` connected to the test's session listening on `port`."""
    cmd = [sys.executable, "-m", "ambguard.cli", *args,
           "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]']
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def stop(proc, timeout_s=15.0):
    proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"process did not stop on SIGTERM:\n{out}")
    return proc.returncode, out


def udp_frames(seqs, rig_id=RIG.rig_id, n=50):
    out = {}
    for s in seqs:
        raw, _ = synthetic.block(CAL, s, n=n)
        out[s] = udp_frame.encode(udp_frame.UdpFrame(udp_frame.rig_hash(rig_id), s, s * n / 1e4, 1e4, raw))
    return out


def _judged(health, n_malformed: int) -> bool:
    """The last Health counts the 30 good frames, the malformed datagrams, the other rig's and the two repeats."""
    c = health.snapshot()[-1].counters if health.snapshot() else {}
    return (c.get("frames", 0) >= 30 and c.get("udp_malformed") == n_malformed and c.get("udp_wrong_rig") == 1
            and c.get("udp_duplicates", 0) + c.get("udp_late", 0) == 2)


def test_udp_source_publishes_good_frames_in_order_and_counts_the_bad():
    port = session.free_port()
    uport = free_udp_port()
    listener = zenoh.open(session.loopback_config(port))
    frames, health = Inbox(), Inbox()
    fsub = Subscriber(listener, keys.frames(RIG.rig_id), pb.FrameBlock, frames, rig_id=RIG.rig_id)
    hsub = Subscriber(listener, keys.health_stats(RIG.rig_id, "daq"), pb.Health, health)
    proc = spawn(["daq", "--source", "udp", "--udp-bind", f"127.0.0.1:{uport}", "--reorder-wait-s", "0.2"], port)
    try:
        assert wait_for(lambda: health.snapshot(), 20.0), "daq never reported health"
        good = udp_frames(range(1, 31))
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        dst = ("127.0.0.1", uport)
        bad_crc = bytearray(good[1])
        bad_crc[100] ^= 0xFF
        malformed = [b"", b"garbage", bytes(bad_crc), good[1][:-7], b"AMBF" + b"\0" * 60]
        other_rig = udp_frames([5], rig_id="another-rig")[5]
        order = [1, 2, 4, 3, 3, 5, 7, 6, 8, 9, 10, 12, 11, 13, 14, 15]  # swaps, one duplicate
        for s in order:
            tx.sendto(good[s], dst)
        for m in malformed:
            tx.sendto(m, dst)
        tx.sendto(other_rig, dst)
        tx.sendto(good[2], dst)  # too late: 2 was released long ago
        for s in range(16, 31):
            tx.sendto(good[s], dst)
            time.sleep(0.002)
        assert wait_for(lambda: len(frames.snapshot()) >= 30, 15.0), len(frames.snapshot())
        # Until daq's own counters (its Health on the bus) say it has judged every datagram sent so far:
        # only then is it certain that no further frame (of a duplicate, say) is still on its way.
        assert wait_for(lambda: _judged(health, len(malformed)), 10.0), health.snapshot()[-1].counters
        assert health.snapshot()[-1].counters["frames"] == 30
        got = frames.snapshot()
        assert [f.header.sequence for f in got] == list(range(1, 31))
        assert all(f.header.rig_id == RIG.rig_id and f.header.valid for f in got)
        # calibrated over the wire: x/y equal the synthetic orbit
        _, xy = synthetic.block(CAL, 7, n=50)
        np.testing.assert_allclose(codec.block_array(got[6])[:8], xy, atol=2e-9)
        # keeps running after the bad input: one more good frame still comes through
        tx.sendto(udp_frames([31])[31], dst)
        assert wait_for(lambda: len(frames.snapshot()) == 31, 5.0)
        assert wait_for(lambda: _judged(health, len(malformed)) and health.snapshot()[-1].counters["frames"] == 31, 5.0)
        c = health.snapshot()[-1].counters
        assert c["udp_wrong_rig"] == 1 and c["udp_duplicates"] + c["udp_late"] == 2
        assert c["frames"] == 31 and c["gaps"] == 0
        rc, out = stop(proc)
        assert rc == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
        fsub.close()
        hsub.close()
        listener.close()


def test_bus_source_calibrates_flags_bad_sensors_and_survives_malformed_messages():
    rig_id = "daq-bus-test"
    a, b = session.loopback_sessions(2)
    try:
        svc = Service(b, rig_id, "daq", health_period_s=0.2)
        src = BusSource(b, rig_id)
        node = DaqNode(svc, CAL, src)
        frames = Inbox()
        with svc:
            fsub = Subscriber(a, keys.frames(rig_id), pb.FrameBlock, frames, rig_id=rig_id)
            worker = threading.Thread(target=src.run, args=(node.on_raw, svc.stop_event), daemon=True)
            worker.start()
            rawpub = Publisher(a, keys.raw(rig_id), pb.RawBlock)
            # Routes both ways: daq's raw subscriber (declared in the source thread) and the frames subscriber.
            assert wait_matching(rawpub) and wait_matching(node.frames), "no routes between the sessions"
            raw, _ = synthetic.block(CAL, 0)
            rawpub.put(synthetic.raw_message(rig_id, 0, raw))
            seq = 1
            assert wait_for(lambda: frames.snapshot(), 5.0), "no frames"
            n0 = len(frames.snapshot())
            rawpub.put_bytes(b"\x08\x01garbage")                    # does not parse
            rawpub.put_bytes(codec.encode(synthetic.raw_message("other-rig", 1, raw)))  # wrong rig
            bad = synthetic.raw_message(rig_id, seq, raw)
            bad.data[5] = 1.0                                       # length ok, schema ok ...
            bad.n_samples = 99                                      # ... but size mismatch
            rawpub.put_bytes(bad.SerializeToString())
            raw, _ = synthetic.block(CAL, seq)
            raw[0, 10] = 25.0                                       # S1 out of range
            raw[5, :] = np.nan                                      # S6 dropout as NaN
            rawpub.put(synthetic.raw_message(rig_id, seq, raw))
            seq += 2                                                # one block lost
            raw, _ = synthetic.block(CAL, seq)
            rawpub.put(synthetic.raw_message(rig_id, seq, raw))
            assert wait_for(lambda: len(frames.snapshot()) == n0 + 2, 5.0)
            flagged, after = frames.snapshot()[-2:]
            assert flagged.channel_faults[0] & codec.FAULT_OUT_OF_RANGE and flagged.channel_faults[1]
            assert flagged.channel_faults[4] & codec.FAULT_NAN and flagged.channel_faults[5]
            assert not any(flagged.channel_faults[2:4]) and not any(flagged.channel_faults[6:])
            arr = codec.block_array(flagged)
            assert np.isnan(arr[[0, 1, 4, 5]]).all() and np.isfinite(arr[[2, 3, 6, 7]]).all()
            assert not flagged.header.valid and after.header.valid
            assert after.gap_before == 1 and after.gaps_total == 1
            assert src.counters()["raw_decode_errors"] == 3
            c = node.counters()
            assert c["fault:S1:out_of_range"] == 1 and c["fault:S6:nan"] == 1 and c["gaps"] == 1
            json.dumps(c)
            fsub.close()
            rawpub.close()
        worker.join(5)
        assert not worker.is_alive()
    finally:
        a.close()
        b.close()


def test_a_block_the_core_cannot_process_is_counted_and_the_next_still_published():
    class Svc:
        rig_id = RIG.rig_id

        def __init__(self):
            self.sent = []

        def publisher(self, key, msg_type, **kw):
            return type("Pub", (), {"put": lambda _self, msg: self.sent.append(msg),
                                    "put_encoded": lambda _self, payload: self.sent.append(payload)})()

        def add_counter_source(self, *a, **kw):
            pass

    svc = Svc()
    node = DaqNode(svc, CAL, BusSource(None, RIG.rig_id))
    raw, _ = synthetic.block(CAL, 0)
    good = synthetic.raw_message(RIG.rig_id, 0, raw)
    real_process = node.core.process

    def broken(*a):
        raise IndexError("a bug in the core")

    node.core.process = broken
    node.on_raw(good)  # an unexpected exception type: counted, not raised into the source thread
    node.core.process = real_process
    node.on_raw(synthetic.raw_message(RIG.rig_id, 1, synthetic.block(CAL, 1)[0]))
    assert node.process_errors == 1 and node.published == 1 and len(svc.sent) == 1
