"""`ambguard sim shock --mcap`: a simulated run written as a recording in the recorder's layout reads
back with the mcap library and `ambguard info`, and replays through `ambguard daq --source replay`
to the same frames it holds."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh
from helpers import Inbox, wait_for
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bus import ambguard_pb2 as pb
from bus import codec, keys, session
from bus.subscriber import Subscriber
from daq import recording, simrecord
from daq.calibration import Calibration
from rigconfig import load_rig, packaged_rig_text

REPO = Path(__file__).resolve().parents[1]
RIG = load_rig()
# A short case: the rig's 10 kHz controller (rig YAML controller.sample_rate_hz) in blocks of 100
# samples (bus codec.DEFAULT_BLOCK_SAMPLES), 1.0 s settle + 1.0 s after the shock, recorded from 0.5 s.
SETTLE_S, DURATION_S, FROM_S = 1.0, 1.0, 0.5
BLOCK_S = codec.DEFAULT_BLOCK_SAMPLES / RIG.controller.sample_rate_hz
N_BLOCKS = int(round((SETTLE_S + DURATION_S - FROM_S) / BLOCK_S))


def _ambguard(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "ambguard.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "PYTHONUNBUFFERED": "1"})


@pytest.fixture(scope="module")
def sim_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "shock-28hz.mcap"
    p = _ambguard("sim", "shock", "--speed", "28", "--settle-s", str(SETTLE_S), "--duration-s", str(DURATION_S),
                  "--mcap", str(path), "--mcap-from-s", str(FROM_S), "--json")
    assert p.returncode == 0, p.stderr
    return path, json.loads(p.stdout)


def _decoded(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        yield from ((ch.topic, sc.name, msg) for sc, ch, _m, msg in reader.iter_decoded_messages())


def test_the_file_reads_back_with_the_mcap_library_with_every_block_once(sim_file):
    path, out = sim_file
    by: dict[str, list] = {}
    for topic, schema, msg in _decoded(path):
        by.setdefault(topic, []).append((schema, msg))
    rid = RIG.rig_id
    assert set(by) == {keys.raw(rid), keys.truth(rid), keys.frames(rid), keys.events(rid)}
    first = int(round(FROM_S / BLOCK_S)) + 1  # the rig node numbers blocks from the run's start
    for key, schema in ((keys.raw(rid), "RawBlock"), (keys.truth(rid), "TruthBlock"),
                        (keys.frames(rid), "FrameBlock")):
        assert {s for s, _ in by[key]} == {f"ambguard.v1.{schema}"}
        assert [m.header.sequence for _, m in by[key]] == list(range(first, first + N_BLOCKS))
    assert [m.raw_sequence for _, m in by[keys.frames(rid)]] == list(range(first, first + N_BLOCKS))
    assert by[keys.raw(rid)][0][1].header.source_time_s == pytest.approx(FROM_S)
    assert all(m.header.producer == "daq" for _, m in by[keys.frames(rid)])
    # the shock the run applied, as the rig node announces it
    (schema, ev), = by[keys.events(rid)]
    assert ev.kind == pb.EVENT_KIND_SHOCK and ev.header.source_time_s == pytest.approx(out["shock_time_s"])
    assert out["mcap"]["messages"][keys.frames(rid)] == N_BLOCKS


def test_the_file_embeds_the_rig_and_calibration_as_the_recorder_does(sim_file):
    path, _ = sim_file
    with open(path, "rb") as f:
        reader = make_reader(f)
        att = {a.name: a.data for a in reader.iter_attachments()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert att[recording.ATTACH_RIG].decode() == packaged_rig_text()
    assert json.loads(att[recording.ATTACH_CALIBRATION]) == json.loads(Calibration.from_rig(RIG).to_json())
    assert att[recording.ATTACH_PROTO].decode() == (REPO / "bus" / "ambguard.proto").read_text()
    assert meta[recording.META_INFO]["rig_id"] == RIG.rig_id and meta[recording.META_INFO]["rig_kind"] == "simulated"
    assert int(meta[recording.META_CONTENTS]["messages"]) == 3 * N_BLOCKS + 1
    assert recording.embedded_of(path)[1] == packaged_rig_text()


def test_ambguard_info_reads_the_file_with_no_gaps_or_decode_errors(sim_file):
    path, _ = sim_file
    p = _ambguard("info", str(path), "--json", timeout=60)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["complete"] and s["decode_errors"] == 0 and s["sequence_gaps"] == 0
    assert s["messages"] == 3 * N_BLOCKS + 1
    assert s["topics"][keys.frames(RIG.rig_id)]["messages"] == N_BLOCKS
    assert s["span"]["source_time_s"] == pytest.approx([FROM_S, SETTLE_S + DURATION_S])
    # log times as a live run at 1x: the span in wall time equals the span in source time (less one block)
    assert s["span"]["duration_s"] == pytest.approx(SETTLE_S + DURATION_S - FROM_S - BLOCK_S, abs=1e-6)


def test_frames_are_daqs_calibration_of_the_raw_blocks_and_within_noise_of_truth(sim_file):
    path, _ = sim_file
    raw, frames, truth = {}, {}, {}
    for topic, _, m in _decoded(path):
        {keys.raw(RIG.rig_id): raw, keys.frames(RIG.rig_id): frames, keys.truth(RIG.rig_id): truth}.get(
            topic, {})[m.header.sequence] = m
    seq = sorted(frames)[len(frames) // 2]
    f, t = codec.block_array(frames[seq]), codec.block_array(truth[seq])
    fn, tn = list(frames[seq].channel_names), list(truth[seq].channel_names)
    # one probe's noise in metres (rig YAML noise_v_rms / sensitivity_v_per_m); 6 sigma bounds a block
    sigma_m = RIG.sensors.noise_v_rms / RIG.sensors.sensitivity_v_per_m
    for name in ("S1S2_x", "S1S2_y", "S3S4_x"):
        err = np.abs(f[fn.index(name)].astype(float) - t[tn.index(name)])
        assert err.max() < 6 * sigma_m and err.max() > 0.5 * sigma_m
    np.testing.assert_array_equal(f[fn.index("AMB1_A")], codec.block_array(raw[seq])[codec.RAW_CHANNEL_NAMES.index("AMB1_A")])


def test_the_file_replays_through_daq_to_the_frames_it_holds(sim_file):
    path, _ = sim_file
    port = session.free_port()
    replay_rig = f"{RIG.rig_id}-replay"
    listener = zenoh.open(session.loopback_config(port))
    got = Inbox()
    sub = Subscriber(listener, keys.frames(replay_rig), pb.FrameBlock, got, rig_id=replay_rig)
    try:
        p = subprocess.run([sys.executable, "-m", "ambguard.cli", "daq", "--source", "replay", "--replay", str(path),
                            "--speed", "max", "--wait-subscribers-s", "10",
                            "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]'],
                           cwd=REPO, capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stdout + p.stderr
        assert wait_for(lambda: len(got) >= N_BLOCKS, 10.0), len(got)
    finally:
        sub.close()
        listener.close()
    recorded = {m.header.sequence: m for topic, _, m in _decoded(path) if topic == keys.frames(RIG.rig_id)}
    replayed = {m.header.sequence: m for m in got.snapshot()}
    assert sorted(replayed) == sorted(recorded)
    for s in list(recorded)[::20]:
        np.testing.assert_array_equal(codec.block_array(replayed[s]), codec.block_array(recorded[s]))
        assert list(replayed[s].channel_faults) == list(recorded[s].channel_faults)


def test_topic_and_truth_subsets_and_bad_options_are_clear(tmp_path):
    path = tmp_path / "small.mcap"
    p = _ambguard("sim", "shock", "--speed", "35", "--settle-s", "1.0", "--duration-s", "1.0", "--mcap", str(path),
                  "--mcap-from-s", "0.5", "--mcap-to-s", "1.5", "--mcap-topics", "frames,truth", "--mcap-truth",
                  "TDB1_fn", "--json")
    assert p.returncode == 0, p.stderr
    topics = {}
    for topic, _, m in _decoded(path):
        topics.setdefault(topic, []).append(m)
    assert set(topics) == {keys.frames(RIG.rig_id), keys.truth(RIG.rig_id)}
    assert list(topics[keys.truth(RIG.rig_id)][0].channel_names) == ["TDB1_fn"]
    # 0.5 .. 1.5 s of source time: 100 blocks of 10 ms
    t0 = [m.header.source_time_s for m in topics[keys.frames(RIG.rig_id)]]
    assert len(t0) == 100 and t0[0] == pytest.approx(0.5) and t0[-1] == pytest.approx(1.49)
    for args, msg in ((["--mcap", str(tmp_path / "x.bin")], "ends in .mcap"),
                      (["--mcap", str(path), "--mcap-truth", "TDB9_fn"], "no truth channel TDB9_fn"),
                      (["--mcap", str(path), "--mcap-topics", "raw,health"], "unknown topic(s) health"),
                      (["--mcap", str(path), "--mcap-from-s", "5"], "--mcap-from-s must be in"),
                      (["--mcap", str(path), "--mcap-from-s", "0.5", "--mcap-to-s", "0.2"], "--mcap-to-s must be after")):
        p = _ambguard("sim", "shock", "--speed", "28", "--settle-s", "1.0", "--duration-s", "1.0", *args, timeout=60)
        assert p.returncode != 0 and msg in p.stderr, p.stderr


def test_sim_messages_put_an_event_after_the_block_it_falls_in():
    n = 350
    run = simrecord.SimRun(0.0, 1e4, np.full((14, n), 10.0), np.zeros((1, n)), ("TDB1_fn",), ("N",))
    ev = simrecord.shock_event(RIG.rig_id, 1, 0.0123, 3.0, 0.012, 0.0)
    out = list(simrecord.sim_messages(RIG, run, events=[(0.0123, ev)], wall_start_ns=10**18))
    kinds = [k.rsplit("/", 1)[-1] for k, _, _ in out]
    # blocks of 100 samples (10 ms): 0.0123 s falls in the second block; the last block is the 50 left
    assert kinds == ["raw", "truth", "frames"] * 2 + ["events"] + ["raw", "truth", "frames"] * 2
    assert out[-1][1].n_samples == 50 and out[-1][2] == 10**18 + 35_000_000


def test_sim_shock_monitor_adds_the_monitor_and_records_its_events_and_status(tmp_path):
    path = tmp_path / "with-monitor.mcap"
    p = _ambguard("sim", "shock", "--speed", "28", "--monitor", "--mcap", str(path), "--mcap-from-s", "1.0",
                  "--mcap-topics", "frames,events,status", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    m = out["monitor"]
    assert {"events", "persistent_contact_alarms", "detection_latency_s", "false_alarms"} <= set(m)
    assert all({"kind", "time_s", "plane"} <= set(e) for e in m["events"])
    # paper §2.3: a 28 Hz shock in the bi-stable band ends in persistent rub, which the monitor alarms
    assert m["persistent_contact_alarms"] >= 1 and m["false_alarms"] == 0 and m["detection_latency_s"] is not None
    counts = out["mcap"]["messages"]
    assert counts[keys.status(RIG.rig_id)] >= 20 * (SETTLE_S_DEFAULT + 2.0 - 1.0) - 1  # 20 Hz of source time
    n_monitor_events = sum(1 for e in m["events"] if e["time_s"] >= 1.0)
    assert counts[keys.events(RIG.rig_id)] == n_monitor_events + 1  # and the rig's SHOCK


SETTLE_S_DEFAULT = 1.6  # sim shock's default --settle-s (2 s after it by default)
