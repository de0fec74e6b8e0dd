"""`ambguard record` as a subprocess over real loopback Zenoh: a synthetic rig's blocks, events,
commands and acks land in an MCAP file that the mcap library reads back and decodes from the
embedded schemas alone; `ambguard info` summarises it. Kill and stop behaviour is in
test_record_faults.py."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from helpers import Inbox, wait_for
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bus import ambguard_pb2 as pb
from bus import codec, keys, session
from bus.session import Publisher
from bus.subscriber import Subscriber
from daq import synthetic
from daq.calibration import Calibration
from rigconfig import load_rig, rig_text

REPO = Path(__file__).resolve().parents[1]
RIG = load_rig()
CAL = Calibration.from_rig(RIG)


def spawn_recorder(out_dir, port, *extra, rig_id=None):
    cmd = [sys.executable, "-m", "ambguard.cli", "record", "-o", str(out_dir), *extra,
           "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]']
    if rig_id:
        cmd += ["--rig-id", rig_id]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def wait_matching(pub: Publisher, timeout_s=20.0) -> None:
    """Until the recorder has subscribed to `pub`'s key (Zenoh matching status)."""
    assert wait_for(lambda: pub.matching, timeout_s), f"nobody subscribed to {pub.key}"


def _received_besides_own_health(health) -> int:
    """Messages the recorder has received, less its own Health messages (it records those too): a Health
    message's sequence number counts the ones it published before, each received at most once."""
    last = health.snapshot()[-1:]
    return last[0].counters.get("received", 0) - (last[0].header.sequence - 1) if last else 0


def test_recorder_writes_every_block_once_with_schemas_and_rig_config(tmp_path):
    rig_id = "rec-test"
    port = session.free_port()
    s = zenoh.open(session.loopback_config(port))
    proc = spawn_recorder(tmp_path, port, "--flush-s", "0.5", rig_id=rig_id)
    health = Inbox()
    hsub = Subscriber(s, keys.health_stats(rig_id, "record"), pb.Health, health, rig_id=rig_id)
    try:
        rig = synthetic.SyntheticRig(s, rig_id, CAL)
        ev_pub = Publisher(s, keys.events(rig_id), pb.Event)
        cmd_pub = Publisher(s, keys.cmd_controller(rig_id, "relevitate"), pb.ControllerCommand)
        ack_pub = Publisher(s, keys.ack_controller(rig_id), pb.CommandAck)
        for p in (rig.raw_pub, rig.truth_pub, ev_pub, cmd_pub, ack_pub):
            wait_matching(p)
        sent = rig.publish(100, rate_hz=200.0)
        h = codec.make_header(rig_id, 1, 0.3, "monitor")
        ev_pub.put(pb.Event(header=h, kind=pb.EVENT_KIND_CONTACT_START, severity=pb.SEVERITY_WARNING,
                            plane="S1S2", text="contact", value=3e-4, unit="m"))
        cmd_pub.put(pb.ControllerCommand(header=codec.make_header(rig_id, 1, 0.3, "relevitate"),
                                         command_id="c1", issuer="relevitate", ttl_s=0.5,
                                         smc=pb.SmcCommand(enabled=True, epsilon=10.0)))
        ack_pub.put(pb.CommandAck(header=codec.make_header(rig_id, 1, 0.3, "sim_rig"), command_id="c1",
                                  issuer="relevitate", accepted=True))
        rawpub_bad = rig.raw_pub
        rawpub_bad.put_bytes(b"not a block")  # counted by the recorder, never written
        sent += rig.publish(100, rate_hz=200.0)
        # Until the recorder's Health says it has received all 404 messages sent (200 raw, 200 truth, the
        # event, command, ack and the bad block); SIGTERM drops its subscriptions, so a later one is lost.
        assert wait_for(lambda: _received_besides_own_health(health) >= 404, 20.0), health.snapshot()[-1:]
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
        hsub.close()
        s.close()

    files = list(tmp_path.glob("run-*/*.mcap"))
    assert len(files) == 1 and not list(tmp_path.glob("run-*/*.active")), out
    with open(files[0], "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count >= 203
        schemas = {sc.name for sc in summary.schemas.values()}
        assert {"ambguard.v1.RawBlock", "ambguard.v1.TruthBlock", "ambguard.v1.Event",
                "ambguard.v1.ControllerCommand", "ambguard.v1.CommandAck"} <= schemas
        by_topic: dict[str, list] = {}
        for _schema, channel, _m, decoded in reader.iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append(decoded)  # decoded from the file's schema
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attach = {a.name: a.data for a in reader.iter_attachments()}
    raw_seqs = [m.header.sequence for m in by_topic[keys.raw(rig_id)]]
    assert sorted(raw_seqs) == sent  # every sequence number exactly once
    assert [m.header.sequence for m in by_topic[keys.truth(rig_id)]] == sent
    assert by_topic[keys.events(rig_id)][0].kind == pb.EVENT_KIND_CONTACT_START
    assert by_topic[keys.cmd_controller(rig_id, "relevitate")][0].command_id == "c1"  # its channel: the commander's key
    assert any(t.startswith(f"ambguard/{rig_id}/health/record") for t in by_topic)
    assert attach["rig.yaml"].decode() == rig_text(RIG)
    assert json.loads(attach["calibration.json"])["sensitivity_v_per_m"] == RIG.sensors.sensitivity_v_per_m
    assert "message RawBlock" in attach["ambguard.proto"].decode()
    assert meta["ambguard"]["rig_id"] == rig_id and meta["ambguard"]["bus_schema_version"] == "1"
    assert meta["ambguard.contents"]["contact_events"] == "1"
    assert "json" in meta["ambguard.calibration"]

    info = subprocess.run([sys.executable, "-m", "ambguard.cli", "info", str(files[0]), "--json"], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    s = json.loads(info.stdout)
    assert s["topics"][keys.raw(rig_id)]["messages"] == 200 and s["sequence_gaps"] == 0
    assert s["topics"][keys.raw(rig_id)]["schema"] == "ambguard.v1.RawBlock"
    assert s["span"]["duration_s"] > 0.5 and s["span"]["source_time_s"][1] == pytest.approx(2.0)
    text = subprocess.run([sys.executable, "-m", "ambguard.cli", "info", str(files[0])], cwd=REPO,
                          capture_output=True, text=True, timeout=60).stdout
    assert keys.raw(rig_id) in text and "sequence gaps 0" in text


def test_an_unwritable_output_folder_is_a_loud_error(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    r = subprocess.run([sys.executable, "-m", "ambguard.cli", "record", "-o", str(blocker / "rec")],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 3
    assert "cannot create run folder" in r.stderr and str(blocker) in r.stderr


@pytest.fixture
def tiny_disk(tmp_path):
    """A 256 KiB tmpfs: a disk that really fills up (needs root and mount; skipped where unavailable)."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_full_disk_stops_the_recorder_loudly(tiny_disk):
    rig_id = "full-disk"
    port = session.free_port()
    s = zenoh.open(session.loopback_config(port))
    proc = spawn_recorder(tiny_disk, port, "--flush-s", "0.2", rig_id=rig_id)
    try:
        rig = synthetic.SyntheticRig(s, rig_id, CAL)
        wait_matching(rig.raw_pub)
        # Noisy blocks compress poorly: 600 raw + truth blocks are several MB, far beyond 256 KiB.
        for _ in range(6):
            if proc.poll() is not None:
                break
            rig.publish(100, rate_hz=500.0)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        s.close()
    assert proc.returncode == 3, out  # the recorder's write-failure exit status (README)
    assert "No space left on device" in out, out  # the OS error is named, not swallowed
