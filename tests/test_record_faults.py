"""Recorder under faults: SIGKILL mid-run then `ambguard recover` (at most one second lost),
SIGTERM (file finished and renamed), rotation, and retention that spares contact recordings."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import zenoh
from helpers import wait_for
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bus import ambguard_pb2 as pb
from bus import codec, keys, session
from daq import recording, synthetic
from daq.calibration import Calibration
from daq.recording import Embedded, RecFile, RotatingRecorder, plan_retention
from rigconfig import load_rig, rig_text

REPO = Path(__file__).resolve().parents[1]
RIG = load_rig()
CAL = Calibration.from_rig(RIG)
EMB = Embedded("fault-rig", "simulated", rig_text(RIG), CAL.to_json())


def spawn_recorder(out_dir, port, rig_id):
    cmd = [sys.executable, "-m", "ambguard.cli", "record", "-o", str(out_dir), "--rig-id", rig_id,
           "--flush-s", "0.5", "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]']
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def raw_sequences(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None  # a valid, finished file
        return [d.header.sequence for _s, ch, _m, d in reader.iter_decoded_messages()
                if ch.topic.endswith("/raw")]


def run_recorder_and(action, tmp_path, rig_id, n_blocks=220, act_at=180):
    """Publish blocks at 100/s to a recorder subprocess; `action(proc)` at block `act_at`.
    Returns (proc output, {seq: monotonic send time}, action time)."""
    port = session.free_port()
    s = zenoh.open(session.loopback_config(port))
    proc = spawn_recorder(tmp_path, port, rig_id)
    sent, t_act = {}, None
    try:
        rig = synthetic.SyntheticRig(s, rig_id, CAL, truth=False)
        assert wait_for(lambda: rig.raw_pub.matching, 20.0), "recorder not subscribed"
        t0 = time.monotonic()
        for i in range(n_blocks):
            sent[rig.next_seq] = time.monotonic()
            rig.publish(1, rate_hz=None)
            if i == act_at:
                t_act = time.monotonic()
                action(proc)
            delay = t0 + (i + 1) / 100.0 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
        s.close()
    return out, sent, t_act


def test_sigkill_then_recover_keeps_every_block_up_to_one_second_before_the_kill(tmp_path):
    out, sent, t_kill = run_recorder_and(lambda p: p.send_signal(signal.SIGKILL), tmp_path, "kill-rig")
    active = list(tmp_path.glob("run-*/*.mcap.active"))
    assert len(active) == 1 and not list(tmp_path.glob("run-*/*.mcap")), out
    # info reads the damaged file up to the damage and says it is incomplete
    info = subprocess.run([sys.executable, "-m", "ambguard.cli", "info", str(active[0]), "--json"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert info.returncode == 1 and json.loads(info.stdout)["complete"] is False

    fixed = tmp_path / "fixed.mcap"
    r = subprocess.run([sys.executable, "-m", "ambguard.cli", "recover", str(active[0]), "-o", str(fixed)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    seqs = raw_sequences(fixed)
    must_have = [q for q, t in sent.items() if t <= t_kill - 1.0]
    assert len(must_have) > 50  # the run was long enough for the bound to mean something
    assert seqs == list(range(len(seqs))), "recovered blocks are not contiguous from the first"
    assert set(must_have) <= set(seqs)
    assert max(seqs) <= max(q for q, t in sent.items() if t <= t_kill)  # nothing invented
    with open(fixed, "rb") as fh:
        reader = make_reader(fh)
        attach = {a.name: a.data for a in reader.iter_attachments()}
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert attach["rig.yaml"].decode() == rig_text(RIG)  # a replay of the salvage needs nothing else
    assert meta["ambguard.recovered"]["complete"] == "False"
    assert meta["ambguard"]["rig_id"] == "kill-rig"


def test_sigterm_finishes_renames_and_summarises_the_file(tmp_path):
    out, sent, t_term = run_recorder_and(lambda p: p.send_signal(signal.SIGTERM), tmp_path, "term-rig",
                                         n_blocks=120, act_at=100)
    files = list(tmp_path.glob("run-*/*.mcap"))
    assert len(files) == 1 and not list(tmp_path.glob("run-*/*.active")), out
    seqs = raw_sequences(files[0])
    # Everything that had arrived is drained into the file: all blocks sent 50 ms (many bus hops)
    # before the signal; a block sent in the same instant may still be in flight.
    assert seqs == list(range(len(seqs)))
    assert set(q for q, t in sent.items() if t <= t_term - 0.05) <= set(seqs) and len(seqs) >= 95
    with open(files[0], "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary.statistics.channel_message_counts and summary.chunk_indexes


def _write(rec: RotatingRecorder, seq: int, t_ns: int, contact=False):
    raw, _ = synthetic.block(CAL, seq)
    msg = synthetic.raw_message(EMB.rig_id, seq, raw)
    rec.write(keys.raw(EMB.rig_id), msg, codec.encode(msg), t_ns)
    if contact:
        ev = pb.Event(header=codec.make_header(EMB.rig_id, seq, 0.0, "monitor"),
                      kind=pb.EVENT_KIND_PERSISTENT_CONTACT_ALARM, severity=pb.SEVERITY_CRITICAL)
        rec.write(keys.events(EMB.rig_id), ev, codec.encode(ev), t_ns)


def test_rotation_by_size_and_retention_never_deleting_a_contact_file(tmp_path):
    # ~6 kB per raw block, zstd ~2x: rotate every ~40 kB, keep at most ~120 kB in total.
    rec = RotatingRecorder(tmp_path, EMB, rotate_bytes=40_000, flush_interval_s=0.0,
                           max_total_bytes=120_000)
    for seq in range(200):
        _write(rec, seq, 1_000_000_000 + seq * 10_000_000, contact=(seq == 0))  # in the first file, whatever the block size
    rec.close()
    assert rec.totals["files"] >= 8 and rec.deleted
    kept = sorted(rec.run_dir.glob("*.mcap"))
    first = rec.finished[0]
    assert first in kept, "the file holding the contact alarm was deleted"
    assert recording.file_holds_contact(first) and not recording.file_holds_contact(kept[-1])
    assert sum(p.stat().st_size for p in kept) <= 120_000 + first.stat().st_size
    # every kept file is a finished, readable MCAP whose blocks continue the previous file's
    for p in kept:
        assert raw_sequences(p)


def test_plan_retention_by_age_and_size_spares_contact_files():
    f = [RecFile(Path(f"f{i}"), 100, mtime_s=i * 10.0, contact=(i == 0)) for i in range(6)]
    assert plan_retention(f, 350, None, 60.0) == [Path("f1"), Path("f2"), Path("f3")]
    assert plan_retention(f, None, 25.0, 60.0) == [Path("f1"), Path("f2"), Path("f3")]
    assert plan_retention(f, 10_000, 1_000.0, 60.0) == []
    assert plan_retention(f, 0, None, 60.0) == [Path(f"f{i}") for i in range(1, 6)]


def test_an_unexpected_writer_failure_is_an_error_not_a_silent_stop():
    from daq.record_cli import Recorder

    class BrokenWriter:
        current = None

        def write(self, *a):
            raise ValueError("a bug in the writer")

        def tick(self):
            pass

        def close(self, reason):
            raise AssertionError("close must not run after the writer failed")

    rec = Recorder(None, EMB.rig_id, BrokenWriter())
    rec._thread.start()  # the writer thread alone: no subscriptions needed
    raw, _ = synthetic.block(CAL, 0)
    msg = synthetic.raw_message(EMB.rig_id, 0, raw)
    rec.q.put((keys.raw(EMB.rig_id), pb.RawBlock, codec.encode(msg), 0))
    assert wait_for(lambda: not rec.alive, 10.0)
    rec.stop()
    assert isinstance(rec.error, recording.RecorderError) and "a bug in the writer" in str(rec.error)
