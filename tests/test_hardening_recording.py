"""Recordings and their tools against damage and careless use, on real MCAP files and (for the
recorder, the replay and the rig) real Zenoh sessions: damaged chunks skipped, not stopped at; what
is no recording said so; FIFOs and closed pipes; producer restarts measured in time."""

from __future__ import annotations

import functools
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from io import BytesIO
from pathlib import Path

import pytest
import zenoh
from helpers import wait_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk

from ambguard.cli import main
from bus import ambguard_pb2 as pb
from bus import codec, keys, session
from bus.service import Service
from bus.subscriber import Subscriber
from daq import recording, synthetic
from daq.calibration import Calibration
from daq.info_cli import format_text
from daq.recording import Embedded, NotARecording, RotatingRecorder, Salvage, stream_tolerant
from rigconfig import load_rig, rig_text

REPO = Path(__file__).resolve().parents[1]
RIG_YAML = REPO / "deploy" / "rigs" / "paper-rig.yaml"
RIG = load_rig()
CAL = Calibration.from_rig(RIG)
N_BLOCKS = 300
CHUNK_BYTES = 64 * 1024  # small chunks (the recorder's default is 4 MiB): many chunks in a small file


def cli(*args, timeout=60, **kw):
    return subprocess.run([sys.executable, "-m", "ambguard.cli", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, **kw)


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    """A finished recording of N_BLOCKS raw blocks (sequence 0..N-1), 10 ms apart in log time."""
    root = tmp_path_factory.mktemp("rec")
    rec = RotatingRecorder(root, Embedded(RIG.rig_id, RIG.kind, rig_text(RIG), CAL.to_json()), chunk_size=CHUNK_BYTES)
    for seq in range(N_BLOCKS):
        raw, _ = synthetic.block(CAL, seq, noise_v=RIG.sensors.noise_v_rms)
        msg = synthetic.raw_message(RIG.rig_id, seq, raw)
        rec.write(keys.raw(RIG.rig_id), msg, codec.encode(msg), 1_700_000_000_000_000_000 + seq * 10_000_000)
    rec.close()
    return rec.finished[0]


@functools.lru_cache(maxsize=4)
def chunks(path: Path) -> list[tuple[int, int, list[int]]]:
    """(start offset, record length, raw sequences inside) of every chunk, from the intact file's
    summary index, each chunk decoded on its own with the mcap library."""
    data = path.read_bytes()
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    out = []
    for ci in summary.chunk_indexes:
        body = data[ci.chunk_start_offset + 9:ci.chunk_start_offset + ci.chunk_length]
        chunk = Chunk.read(ReadDataStream(BytesIO(body)))
        seqs = [pb.RawBlock.FromString(r.data).header.sequence for r in breakup_chunk(chunk, validate_crc=True)
                if isinstance(r, McapMessage)]
        out.append((ci.chunk_start_offset, ci.chunk_length, seqs))
    assert sorted(q for *_, qs in out for q in qs) == list(range(N_BLOCKS))
    return out


def read_sequences(path: Path) -> tuple[list[int], Salvage]:
    s = Salvage()
    seqs = [pb.RawBlock.FromString(m.data).header.sequence for m in stream_tolerant(path, s)]
    return seqs, s


def test_recover_skips_a_damaged_chunk_and_keeps_every_other(good, tmp_path):
    # Before: one flipped 64-byte block at 10 % of the file stopped recover at that chunk: it kept
    # 35 of 500 blocks (the same case by script).
    data = bytearray(good.read_bytes())
    table = chunks(good)
    start, length, lost = table[len(table) // 4]
    off = start + length // 2
    data[off:off + 64] = bytes(b ^ 0xFF for b in data[off:off + 64])
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(data)
    out = tmp_path / "fixed.mcap"
    r = cli("recover", bad, "-o", out, "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert [d["offset"] for d in report["skipped"]] == [start] and "crc" in report["skipped"][0]["reason"].lower()
    seqs, s = read_sequences(out)
    assert seqs == [q for q in range(N_BLOCKS) if q not in lost] and s.complete and not s.skipped
    info = cli("info", bad)
    assert info.returncode == 1 and "skipped" in info.stdout and "DAMAGED" in info.stdout


@pytest.mark.parametrize("finished", [True, False], ids=["with-index", "killed-writer"])
def test_a_broken_record_length_is_passed_by_the_index_or_a_scan(good, tmp_path, finished):
    data = bytearray(good.read_bytes())
    table = chunks(good)
    start, _length, lost = table[2]
    data[start + 1:start + 9] = (2**62).to_bytes(8, "little")  # the chunk's length: far past the end
    if not finished:  # a killed writer leaves no summary, no index, no footer
        data = data[:table[-1][0] + table[-1][1]]
    bad = tmp_path / "broken-length.mcap"
    bad.write_bytes(data)
    seqs, s = read_sequences(bad)
    assert seqs == [q for q in range(N_BLOCKS) if q not in lost]
    assert len(s.skipped) == 1 and s.skipped[0]["offset"] == start and s.complete == finished


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frac=st.floats(0.0, 1.0), width=st.integers(1, 64), seed=st.integers(0, 2**32 - 1))
def test_any_damaged_stretch_costs_only_the_chunks_it_touches(good, tmp_path, frac, width, seed):
    data = bytearray(good.read_bytes())
    table = chunks(good)
    off = min(int(frac * len(data)), len(data) - width)
    rng = random.Random(seed)
    for i in range(off, off + width):
        data[i] = rng.randrange(256)
    bad = tmp_path / f"fuzz-{seed}.mcap"
    bad.write_bytes(data)
    try:
        seqs, s = read_sequences(bad)
    except NotARecording:  # the stretch hit the magic: said, not guessed
        assert off < len(recording.MCAP_MAGIC)
        return
    untouched = [q for start, length, qs in table if off + width <= start or start + length <= off for q in qs]
    assert set(untouched) <= set(seqs)  # nothing outside the damage is lost
    assert set(seqs) <= set(range(N_BLOCKS)) and seqs == sorted(seqs)  # nothing invented, order kept


@pytest.mark.parametrize("kind", ["empty", "text", "random", "fifo", "folder"])
def test_what_is_not_a_recording_is_said_so_by_info_recover_and_replay(tmp_path, kind, capsys):
    # Before: info/recover on a FIFO hung; a text or random file "replayed" 0 frames with exit 0
    # (with --rig) or was "embeds no rig.yaml" (without).
    p = tmp_path / f"{kind}.mcap"
    if kind == "text":
        p.write_text("hello, this is not a recording\n")
    elif kind == "random":
        p.write_bytes(random.Random(3).randbytes(5000))
    elif kind == "fifo":
        os.mkfifo(p)
    elif kind == "folder":
        p.mkdir()
    else:
        p.write_bytes(b"")
    for args in (["info", str(p)], ["recover", str(p), "-o", str(tmp_path / "out.mcap")]):
        if kind == "fifo":  # in a process of its own: a read that blocks fails on the timeout, not the suite
            r = cli(*args, timeout=30)
            rc, err = r.returncode, r.stderr
        else:
            capsys.readouterr()
            rc, err = main(args), capsys.readouterr().err
        assert rc == 2 and "not an MCAP recording" in err, (args, err)
    for rig in ([], ["--rig", RIG_YAML]) if kind == "text" else (["--rig", RIG_YAML],):
        r = cli("daq", "--source", "replay", "--replay", p, "--speed", "max", "--wait-subscribers-s", "0", *rig,
                timeout=60)
        # a replay takes a run folder too: an empty one is said to be empty
        said = "no .mcap files in this folder" if kind == "folder" else "not an MCAP recording"
        assert r.returncode != 0 and said in r.stderr and "embeds no rig.yaml" not in r.stderr, r.stderr


@pytest.mark.parametrize("damage", ["truncated", "crc"])
def test_a_damaged_recording_replays_what_is_readable_with_a_warning_and_exit_1(good, tmp_path, damage):
    # Before: a truncated or CRC-damaged recording replayed part of itself with exit 0 and no warning.
    data = bytearray(good.read_bytes())
    table = chunks(good)
    if damage == "truncated":
        data = data[:len(data) // 2]
    else:
        start, length, _ = table[len(table) // 2]
        data[start + length - 100] ^= 0x01  # one bit in the compressed data: the chunk's CRC fails
    bad = tmp_path / f"{damage}.mcap"
    bad.write_bytes(data)
    r = cli("daq", "--source", "replay", "--replay", bad, "--speed", "max", "--wait-subscribers-s", "0", timeout=120)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "warning" in r.stderr and "damaged" in r.stderr and "recover" in r.stderr
    readable, _ = read_sequences(bad)
    assert f"'replay_raw': {len(readable)}" in r.stdout and 0 < len(readable) < N_BLOCKS


def test_info_into_a_closed_pipe_is_no_traceback(good):
    # Before: `ambguard info F | head` (a reader that leaves early) ended in a BrokenPipeError traceback.
    p = subprocess.Popen([sys.executable, "-m", "ambguard.cli", "info", str(good), "--json"], cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # the reader is gone before anything is written
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 0 and "Traceback" not in err and "BrokenPipe" not in err, err


def test_a_producer_restart_is_recorded_as_a_gap_in_time(tmp_path):
    # Before: a producer that restarted its sequence after a silence left "gaps 0" in info, no
    # event and no counter: the silence was invisible.
    rig_id = "restart-rig"
    port = session.free_port()
    listener = zenoh.open(session.loopback_config(port))
    health = []
    hsub = Subscriber(listener, keys.health_stats(rig_id, "record"), pb.Health, health.append)
    cmd = [sys.executable, "-m", "ambguard.cli", "record", "-o", str(tmp_path), "--rig-id", rig_id,
           "--flush-s", "0.2", "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]']
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    silence_s = 1.5
    try:
        first = zenoh.open(session.loopback_config(0, [port]))  # the producer's first life
        rig = synthetic.SyntheticRig(first, rig_id, CAL)
        assert wait_for(lambda: rig.raw_pub.matching and rig.truth_pub.matching, 20.0), "recorder not subscribed"
        time.sleep(0.2)
        rig.publish(100, rate_hz=200.0)
        rig.close()
        first.close()
        time.sleep(silence_s)
        second = zenoh.open(session.loopback_config(0, [port]))  # a new process: sequence from 0 again
        rig = synthetic.SyntheticRig(second, rig_id, CAL)
        assert wait_for(lambda: rig.raw_pub.matching, 20.0)
        time.sleep(0.2)
        rig.publish(100, rate_hz=200.0)
        assert wait_for(lambda: health and health[-1].counters["producer_restarts"] >= 2, 10.0)
        c = health[-1].counters
        rig.close()
        second.close()
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        hsub.close()
        listener.close()
    assert c["producer_restarts"] == 2  # raw and truth
    assert 2 * silence_s * 1000 <= c["restart_silence_ms"] < 2 * (silence_s + 2.0) * 1000
    (path,) = tmp_path.glob("run-*/*.mcap")
    s = recording.summarize(path)
    assert sorted(r["topic"] for r in s["restarts"]) == sorted([keys.raw(rig_id), keys.truth(rig_id)])
    assert all(r["from_sequence"] == 99 and r["to_sequence"] == 0 and r["silent_s"] >= silence_s for r in s["restarts"])
    events = [pb.Event.FromString(m.data) for t, mt, m in recording.iter_messages(path) if t == keys.events(rig_id)]
    assert len(events) == 1 and events[0].kind == pb.EVENT_KIND_SEQUENCE_GAP and events[0].value >= silence_s
    text = format_text(s)
    assert "restarts 2" in text and "restart   " + keys.raw(rig_id) in text and "without data" in text


def test_a_started_rig_waits_for_its_first_subscriber_and_loses_no_block(sessions):
    # Before: a (re)started rig published at once, and its first blocks were lost while its peers
    # connected (its serve loop did not wait).
    from sim_rig.commands import CommandBook, Limits
    from sim_rig.node import ControllerPort, serve, warm_up
    from sim_rig.simulator import Simulator

    a, b = sessions
    sim = Simulator(RIG, seed=1, speed_hz=28.0)
    warm_up(sim)
    book = CommandBook(Limits.from_rig(RIG), simulated=True)
    svc = Service(a, RIG.rig_id, "sim_rig", source_clock=lambda: sim.time_s)
    got = []
    with svc:
        port = ControllerPort(svc, book)
        t = threading.Thread(target=serve, args=(svc, sim, book, port, RIG.rig_id, 2.0, 100, 0.5),
                             kwargs={"wait_subscribers_s": 10.0}, daemon=True)
        t.start()
        time.sleep(1.0)  # the subscriber comes a second late
        sub = Subscriber(b, keys.raw(RIG.rig_id), pb.RawBlock, got.append, rig_id=RIG.rig_id)
        t.join(20)
        assert wait_for(lambda: len(got) >= 50, 10.0)
        sub.close()
    assert [m.header.sequence for m in got] == list(range(1, 51))
