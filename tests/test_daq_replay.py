"""MCAP replay: `ambguard daq --source replay` republishes a recording's frames in order, under the
replay rig id, with the original sequence numbers and the calibration embedded in the file; the
replay source paces by recorded time."""

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh
from helpers import Inbox, wait_for

from bus import ambguard_pb2 as pb
from bus import codec, keys, session
from bus.subscriber import Subscriber
from daq import synthetic
from daq.calibration import Calibration, DaqCore
from daq.node import frame_message
from daq.recording import Embedded, RotatingRecorder
from daq.sources import ReplaySource
from rigconfig import load_rig, rig_text

REPO = Path(__file__).resolve().parents[1]
RIG = load_rig()
CAL = Calibration.from_rig(RIG)
N_BLOCKS = 150
T0_NS = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A recording as live daq + record would leave it: raw, truth and the frames daq computed,
    one block per 10 ms of log time, a faulted probe in blocks 40-41 and a lost block (90)."""
    root = tmp_path_factory.mktemp("rec")
    rec = RotatingRecorder(root, Embedded(RIG.rig_id, RIG.kind, rig_text(RIG), CAL.to_json()))
    core = DaqCore(CAL)
    frames = []
    for seq in range(N_BLOCKS):
        if seq == 90:
            continue
        raw, xy = synthetic.block(CAL, seq, noise_v=RIG.sensors.noise_v_rms)
        if seq in (40, 41):
            raw[2, 5:9] = 19.8
        t_ns = T0_NS + seq * 10_000_000
        for key, msg in ((keys.raw(RIG.rig_id), synthetic.raw_message(RIG.rig_id, seq, raw)),
                         (keys.truth(RIG.rig_id), synthetic.truth_message(CAL, RIG.rig_id, seq, xy))):
            rec.write(key, msg, codec.encode(msg), t_ns)
        f = frame_message(RIG.rig_id, core.process(seq, seq * 0.01, 1e4, codec.RAW_CHANNEL_NAMES, raw),
                          CAL.frame_channels)
        rec.write(keys.frames(RIG.rig_id), f, codec.encode(f), t_ns + 100_000)
        frames.append(f)
    rec.close()
    (path,) = rec.finished
    return path, frames


@pytest.mark.parametrize("what", ["file", "run folder"])
def test_replay_republishes_the_recorded_frames_in_order_under_the_replay_id(recording, what):
    path, recorded = recording
    path = path if what == "file" else path.parent  # the recorder's run folder holds the one file
    replay_id = f"{RIG.rig_id}-replay"
    port = session.free_port()
    s = zenoh.open(session.loopback_config(port))
    frames, live, raw = Inbox(), Inbox(), Inbox()
    subs = [Subscriber(s, keys.frames(replay_id), pb.FrameBlock, frames, rig_id=replay_id),
            Subscriber(s, keys.raw(replay_id), pb.RawBlock, raw, rig_id=replay_id),
            Subscriber(s, f"ambguard/{RIG.rig_id}/**", pb.FrameBlock, live)]
    cmd = [sys.executable, "-m", "ambguard.cli", "daq", "--source", "replay", "--replay", str(path),
           "--speed", "10", "--wait-subscribers-s", "20",
           "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]']
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        out, _ = proc.communicate(timeout=60)  # a finite source: daq exits when the file ends
        # The last blocks may still be on their way: wait for them (bounded), not for a fixed time.
        wait_for(lambda: len(frames) >= len(recorded) and len(raw) >= len(recorded), 10.0)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"replay did not finish:\n{out}")
    finally:
        for sub in subs:
            sub.close()
        s.close()
    assert proc.returncode == 0, out
    got = frames.snapshot()
    assert [f.header.sequence for f in got] == [f.header.sequence for f in recorded], out
    assert all(f.header.rig_id == replay_id for f in got)
    assert not live.snapshot() and subs[2].received == 0  # nothing under the live rig id
    for g, r in zip(got, recorded, strict=True):
        np.testing.assert_array_equal(codec.block_array(g), codec.block_array(r))  # NaN where withheld
        assert list(g.channel_faults) == list(r.channel_faults) and g.header.valid == r.header.valid
        assert (g.gap_before, g.gaps_total, g.raw_sequence) == (r.gap_before, r.gaps_total, r.raw_sequence)
    assert got[90].gap_before == 1 and not got[40].header.valid
    assert [m.header.sequence for m in raw.snapshot()] == [f.header.sequence for f in recorded], out


@pytest.mark.parametrize("speed", [4.0, None])
def test_replay_source_paces_by_recorded_time(recording, speed):
    path, recorded = recording
    got, truth = [], []
    # A clock that only the source's sleeps advance: the pacing is checked exactly, and a busy
    # machine (decode time) cannot make the test fail.
    now = [0.0]

    def sleep(dt):
        assert dt > 0
        now[0] += dt

    src = ReplaySource(path, "paced-replay", speed, on_truth=truth.append, clock=lambda: now[0], sleep=sleep)
    src.run(got.append, threading.Event())
    # the raw blocks span (N_BLOCKS - 1) x 10 ms of log time (fixture): 1.49 s / 4 at 4x; none at max
    span_s = (N_BLOCKS - 1) * 0.010
    assert now[0] == pytest.approx(span_s / speed if speed else 0.0, abs=1e-9)
    assert [m.header.sequence for m in got] == [f.header.sequence for f in recorded]
    assert {m.header.rig_id for m in got + truth} == {"paced-replay"} and len(truth) == len(got)
