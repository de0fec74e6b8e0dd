"""`ambguard replay` end to end: a simulated shock run recorded by `ambguard sim shock --mcap`, with controller
commands, acks and health added, replayed into an .rrd that Rerun's own reader (rerun.chunk.RrdReader) reads
back: every view of the blueprint finds its entities, with the row counts the recording implies, on both
timelines; spans (--from/--to, --incident), a folder of rotated files, a truncated then recovered file."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from bus import ambguard_pb2 as pb
from bus import codec, keys
from daq import recording, simrecord
from dashboards import blueprint as bp
from dashboards import logging as dlog
from dashboards.entities import RigLayout
from rigconfig import load_rig

REPO = Path(__file__).resolve().parents[1]
RIG = load_rig()
LAYOUT = RigLayout.from_rig(RIG)
P = LAYOUT.paths
FS = RIG.controller.sample_rate_hz  # 10 kHz (paper §4.1)
BLOCK = codec.DEFAULT_BLOCK_SAMPLES  # 100 samples per block
# The run: the monitor fixtures' shape (tools/make_monitor_fixtures.py): 1.4 s contact-free, the paper's shock
# at 28 Hz (inside the bi-stable band, §2.3: persistent rub), recorded from 0.35 s, after the monitor's 1 s
# start-up, to 1.95 s (past the persistent-contact alarm).
SIM = ["sim", "shock", "--speed", "28", "--seed", "0", "--settle-s", "1.4", "--duration-s", "1",
       "--mcap-from-s", "0.35", "--mcap-to-s", "1.95", "--mcap-topics", "frames,truth,events,status", "--monitor"]


def ambguard(*args, check=True, timeout=600) -> subprocess.CompletedProcess:
    """The command as a user runs it: its own process."""
    p = subprocess.run([sys.executable, "-m", "ambguard.cli", *args], cwd=REPO, capture_output=True, text=True,
                       timeout=timeout)
    if check and p.returncode != 0:
        raise AssertionError(f"ambguard {' '.join(args)} -> {p.returncode}\n{p.stdout}\n{p.stderr}")
    return p


def ambguard_here(capsys, *args, check=True) -> subprocess.CompletedProcess:
    """The same command line run in this process (no interpreter start-up and imports per call)."""
    from ambguard.cli import main

    capsys.readouterr()
    rc = main(list(args))
    out = capsys.readouterr()
    if check and rc != 0:
        raise AssertionError(f"ambguard {' '.join(args)} -> {rc}\n{out.out}\n{out.err}")
    return subprocess.CompletedProcess(args, rc, out.out, out.err)


def sim_recording(tmp_path_factory) -> Path:
    """The simulated run with controller traffic, made once per test session (the modules that need it share it
    through the session's temporary folder)."""
    d = tmp_path_factory.getbasetemp() / "dashboards-sim"
    done = d / "shock-28hz.mcap"
    if not done.exists():
        d.mkdir(exist_ok=True)
        sim = d / "shock-28hz-sim.mcap"
        ambguard(*SIM, "--mcap", str(sim))
        with_controller_traffic(sim, done)
    return done


def messages(path) -> list[tuple[str, object, int]]:
    out = []
    for topic, mt, rec in recording.iter_messages(path):
        if mt is not None:
            out.append((topic, codec.decode(mt, rec.data), rec.log_time))
    return out


def with_controller_traffic(src: Path, dst: Path) -> Path:
    """The simulated run plus what a supervisor and the controller would add around its alarm: PSSC on with
    two renewals, one rejected command, then silence so that the last one lapses (TTL 0.1 s, chosen below the
    rig's 0.5 s relevitation.command_ttl_s so that the lapse falls inside the recording); and daq's Health.
    Written as a real recording (simrecord)."""
    rid = RIG.rig_id
    msgs = [(t, m, ln) for t, m, ln in messages(src)]
    alarm = next(m for _, m, _ in msgs if isinstance(m, pb.Event) and m.kind == pb.EVENT_KIND_PERSISTENT_CONTACT_ALARM)
    t_a = alarm.header.source_time_s
    log_at = {round(m.header.source_time_s, 4): ln for _, m, ln in msgs if isinstance(m, pb.FrameBlock)}
    extra, seq = [], 0
    ttl = 0.1
    for k, (dt, amp) in enumerate(((0.01, 0.5), (0.06, 0.8), (0.11, 1.2))):
        seq += 1
        t = t_a + dt
        cmd = pb.ControllerCommand(header=codec.make_header(rid, seq, t, "relevitate"), command_id=f"p{k}",
                                   issuer="relevitate", ttl_s=ttl,
                                   pssc=pb.PsscCommand(enabled=True, axes=[
                                       pb.PsscAxis(axis=a, amplitude_a=amp, phase_rad=0.5 * k) for a in codec.AMB_AXES]))
        ack = pb.CommandAck(header=codec.make_header(rid, seq, t, "sim_rig"), command_id=f"p{k}", issuer="relevitate",
                            accepted=True, controller_time_s=t, expires_at_s=t + ttl)
        extra += [(t, keys.cmd_controller(rid, "relevitate"), cmd), (t, keys.ack_controller(rid), ack)]
    bad = pb.ControllerCommand(header=codec.make_header(rid, 9, t_a + 0.05, "relevitate"), command_id="bad",
                               issuer="relevitate", ttl_s=9.0, smc=pb.SmcCommand(enabled=True, epsilon=10.0))
    nack = pb.CommandAck(header=codec.make_header(rid, 9, t_a + 0.05, "sim_rig"), command_id="bad", issuer="relevitate",
                         accepted=False, reason="ttl_s 9 exceeds relevitation.max_command_ttl_s 5", controller_time_s=t_a + 0.05)
    extra += [(t_a + 0.05, keys.cmd_controller(rid, "relevitate"), bad), (t_a + 0.05, keys.ack_controller(rid), nack)]
    for k, (dt, on) in enumerate(((0.15, True), (0.18, False))):  # SMC on, then off by command
        t = t_a + dt
        cmd = pb.ControllerCommand(header=codec.make_header(rid, 20 + k, t, "relevitate"), command_id=f"s{k}",
                                   issuer="relevitate", ttl_s=ttl,
                                   smc=pb.SmcCommand(enabled=on, epsilon=RIG.relevitation.smc_epsilon_per_s))
        ack = pb.CommandAck(header=codec.make_header(rid, 20 + k, t, "sim_rig"), command_id=f"s{k}", issuer="relevitate",
                            accepted=True, controller_time_s=t, expires_at_s=t + ttl)
        extra += [(t, keys.cmd_controller(rid, "relevitate"), cmd), (t, keys.ack_controller(rid), ack)]
    first = min(log_at)
    for i in range(2):
        t = first + 0.5 + i
        extra.append((t, keys.health_stats(rid, "daq"), pb.Health(
            header=codec.make_header(rid, i + 1, 1.8e9 + i, "daq"), service="daq", state=pb.SERVICE_STATE_RUNNING,
            counters={"frames": 100 * (i + 1), "gaps": 0})))
    merged = []
    extra.sort(key=lambda e: e[0])
    j = 0
    for topic, m, ln in msgs:
        t = m.header.source_time_s
        while j < len(extra) and extra[j][0] <= t:
            te, key, em = extra[j]
            em.header.wall_time_ns = ln
            merged.append((key, em, ln))
            j += 1
        merged.append((topic, m, ln))
    return simrecord.write_recording(dst, simrecord.embedded_for(RIG), merged)


@pytest.fixture(scope="module")
def run_mcap(tmp_path_factory) -> Path:
    return sim_recording(tmp_path_factory)


@pytest.fixture(scope="module")
def expected(run_mcap):
    """What the recording holds, counted straight from it (the numbers every check below compares to)."""
    msgs = messages(run_mcap)
    frames = [m for _, m, _ in msgs if isinstance(m, pb.FrameBlock)]
    statuses = [m for _, m, _ in msgs if isinstance(m, pb.MonitorStatus)]
    return {"msgs": msgs, "frames": frames, "truth": [m for _, m, _ in msgs if isinstance(m, pb.TruthBlock)],
            "status": statuses, "events": [m for _, m, _ in msgs if isinstance(m, pb.Event)],
            "tdb_valid": Counter(p.plane for s in statuses if s.header.valid for p in s.tdbs if p.valid),
            "plane_valid": Counter(p.plane for s in statuses if s.header.valid for p in s.planes if p.valid)}


def read_rrd(path: Path):
    """(rows per entity and timeline, static entities, views of the blueprint) of an .rrd, by Rerun's reader."""
    r = rr.chunk.RrdReader(path)
    rows: dict[str, Counter] = {}
    static: set[str] = set()
    for ch in r.stream():
        if ch.is_static:
            static.add(ch.entity_path)
            continue
        c = rows.setdefault(ch.entity_path, Counter())
        for tl in ch.timeline_names:
            c[tl] += ch.num_rows
    views: dict[str, dict] = {}
    for ch in r.stream(store=r.blueprints()[0]):
        e = ch.entity_path
        if not e.startswith("/view/"):
            continue
        vid = e.split("/")[2]
        rb = ch.to_record_batch()
        d = views.setdefault(vid, {})
        for col in rb.schema.names:
            if col in ("ViewBlueprint:space_origin", "ViewBlueprint:display_name", "ViewBlueprint:class_identifier"):
                d[col.split(":")[1]] = rb.column(col).to_pylist()[-1][0]
            elif col == "ViewContents:query":
                d["query"] = rb.column(col).to_pylist()[-1]
    return rows, static, views


def source_times(path: Path, entity: str) -> np.ndarray:
    """Every source_time of an entity's rows, sorted (ns)."""
    out = []
    for ch in rr.chunk.RrdReader(path).stream():
        if ch.entity_path == entity and not ch.is_static:
            out.append(np.asarray(ch.to_record_batch().column(dlog.TL_SOURCE).cast("int64")))
    return np.sort(np.concatenate(out)) if out else np.array([], dtype=np.int64)


def resolve(query: list[str], origin: str, entities) -> set[str]:
    """The entities a view's contents query includes (its `+ path` / `path/**` rules, `$origin` expanded)."""
    hit = set()
    for rule in query:
        rule = rule.strip()
        if rule.startswith("-"):
            continue
        rule = rule.lstrip("+ ").replace("$origin", origin)
        for e in entities:
            if rule.endswith("/**") and (e == rule[:-3] or e.startswith(rule[:-2])):
                hit.add(e)
            elif "*" in rule.split("/")[-2:-1] or rule.endswith("/*/state"):
                head, tail = rule.split("/*/")
                if e.startswith(head + "/") and e.endswith("/" + tail) and e.count("/") == rule.count("/"):
                    hit.add(e)
            elif e == rule:
                hit.add(e)
    return hit


@pytest.fixture(scope="module")
def replayed(run_mcap, tmp_path_factory):
    out = tmp_path_factory.mktemp("rrd") / "run.rrd"
    p = ambguard("replay", str(run_mcap), "-o", str(out), "--json")
    return out, json.loads(p.stdout), p.stderr


def test_replay_writes_every_sample_on_both_timelines(replayed, expected):
    out, summary, stderr = replayed
    rows, static, _ = read_rrd(out)
    n_samples = sum(f.n_samples for f in expected["frames"])
    assert n_samples == len(expected["frames"]) * BLOCK
    for plane in LAYOUT.planes:  # x and y: one row per sample, two instances
        e = "/" + P.plane_xy(plane)
        assert rows[e] == Counter({dlog.TL_SOURCE: n_samples, dlog.TL_LOG: n_samples}), e
        assert rows["/" + P.orbit(plane, "path_um")][dlog.TL_SOURCE] == len(expected["frames"])  # one strip a block
    assert rows["/" + P.currents][dlog.TL_LOG] == n_samples  # the four coil currents, one row per sample
    n_truth = sum(t.n_samples for t in expected["truth"])
    for q in ("radius_um", "contact_force_n"):  # every TDB in one row per sample
        assert rows["/" + P.truth_tdbs(q)][dlog.TL_SOURCE] == n_truth
    assert rows["/" + P.speed("channel_hz")][dlog.TL_SOURCE] == len(expected["frames"])  # one mean a block
    assert "progress" not in stderr or "replay [" in stderr
    assert summary["counts"]["FrameBlock"] == len(expected["frames"])


def test_sample_times_are_block_start_plus_k_over_fs(replayed, expected):
    out, _, _ = replayed
    t = source_times(out, "/" + P.plane_xy("S1S2"))
    f0 = expected["frames"][0]
    assert t[0] == round(f0.header.source_time_s * 1e9)
    steps = np.diff(t)
    assert np.all(np.abs(steps - 1e9 / FS) <= 1)  # 100 µs apart, to the ns rounding, across block edges too


def test_status_events_and_compensation_rows_match_the_recording(replayed, expected):
    out, _, _ = replayed
    rows, static, _ = read_rrd(out)
    n_status = len(expected["status"])
    for tdb in LAYOUT.tdbs:
        for q in ("r1_um", "r2_um", "clearance_um"):  # the threshold lines: one point per status
            assert rows["/" + P.tdb(tdb, q)] == Counter({dlog.TL_SOURCE: n_status, dlog.TL_LOG: n_status})
        assert rows["/" + P.tdb(tdb, "radius_um")][dlog.TL_SOURCE] == expected["tdb_valid"][tdb]
        assert rows["/" + P.uv("tdb", tdb) + "/point_um"][dlog.TL_SOURCE] == expected["tdb_valid"][tdb]
    for plane in LAYOUT.planes:
        assert rows["/" + P.plane(plane, "amp_1x_um")][dlog.TL_LOG] == expected["plane_valid"][plane]
        assert rows["/" + P.runup(plane, "bode_amp_um/points")][dlog.TL_SOURCE] == expected["plane_valid"][plane]
    assert rows["/" + P.events][dlog.TL_SOURCE] == len(expected["events"])
    # 3 PSSC and 2 SMC commands with their acks, plus the rejected pair: 12 lines in the command log
    assert rows["/" + P.commands][dlog.TL_SOURCE] == 12
    assert rows["/" + P.compensation("smc/state")][dlog.TL_SOURCE] == 2  # on, off
    assert rows["/" + P.compensation("smc/epsilon_per_s")][dlog.TL_SOURCE] == 1
    # PSSC on at the first accepted ack, off when the last one's TTL lapsed: two state rows
    assert rows["/" + P.compensation("pssc/state")][dlog.TL_SOURCE] == 2
    for axis in LAYOUT.axes:
        assert rows["/" + P.compensation(f"pssc/{axis}/amplitude_a")][dlog.TL_SOURCE] == 3
    # Health: log time only (a service's own clock is not the rig's)
    assert rows["/" + P.health("daq", "frames")] == Counter({dlog.TL_LOG: 2})
    assert "/" + P.orbit("S1S2", "clearance_um") in static and "/" + P.orbit("S1S2") in static


def test_every_view_of_the_blueprint_finds_its_entities(replayed):
    out, _, _ = replayed
    rows, static, views = read_rrd(out)
    specs = [v for tab in bp.views(LAYOUT).values() for v in tab]
    assert len(views) == len(specs)  # the blueprint in the file is the one in code
    assert {v["display_name"] for v in views.values()} == {s.name for s in specs}
    data_entities = set(rows)
    for v in views.values():
        hit = resolve(v["query"], v["space_origin"], data_entities | static)
        if v["class_identifier"] == "TextDocument":  # the units note: static by nature
            assert hit & static, v
            continue
        with_data = [e for e in hit if e in data_entities and sum(rows[e].values())]
        assert with_data, f"view {v['display_name']!r} ({v['query']} at {v['space_origin']}) shows nothing"
        for e in with_data:  # everything but Health is on both timelines, with the same rows
            if "/health/" not in e:
                assert rows[e][dlog.TL_SOURCE] == rows[e][dlog.TL_LOG] > 0, (v["display_name"], e, rows[e])


def test_from_to_keeps_the_blocks_of_the_span(run_mcap, expected, tmp_path, capsys):
    frames = expected["frames"]
    t_from, t_to = 1.0, 1.5
    out = tmp_path / "span.rrd"
    ambguard_here(capsys, "replay", str(run_mcap), "-o", str(out), "--from", str(t_from), "--to", str(t_to), "--quiet")
    kept = [f for f in frames if f.header.source_time_s + f.n_samples / f.sample_rate_hz >= t_from
            and f.header.source_time_s <= t_to]
    t = source_times(out, "/" + P.plane_xy("S1S2"))
    assert len(t) == len(kept) * BLOCK
    assert t[0] >= round((t_from - BLOCK / FS) * 1e9) and t[-1] <= round((t_to + BLOCK / FS) * 1e9)
    rows, _, _ = read_rrd(out)
    in_span = [e for e in expected["events"] if t_from <= e.header.source_time_s <= t_to]
    assert rows.get("/" + P.events, Counter())[dlog.TL_SOURCE] == len(in_span)


def test_incident_replays_the_span_around_the_contact_event(run_mcap, expected, tmp_path, capsys):
    start = next(e for e in expected["events"] if e.kind == pb.EVENT_KIND_CONTACT_START)
    out = tmp_path / "incident.rrd"
    p = ambguard_here(capsys, "replay", str(run_mcap), "-o", str(out), "--incident", "1", "--pre-s", "0.2",
                      "--post-s", "0.1", "--json", "--quiet")
    inc = json.loads(p.stdout)["incident"]
    assert inc["tdb"] == start.plane and inc["start_s"] == pytest.approx(start.header.source_time_s)
    assert inc["end_s"] is None  # persistent rub: no CONTACT_END before the file ends
    t = source_times(out, "/" + P.plane_xy("S1S2"))
    assert t[0] >= round((start.header.source_time_s - 0.2 - BLOCK / FS) * 1e9)
    assert t[0] < round((start.header.source_time_s - 0.2 + BLOCK / FS) * 1e9)
    bad = ambguard_here(capsys, "replay", str(run_mcap), "-o", str(tmp_path / "x.rrd"), "--incident", "5", check=False)
    assert bad.returncode == 2 and "incident 5 asked for, the recording holds 1" in bad.stderr


def test_rotated_files_in_a_folder_replay_as_one(expected, tmp_path, capsys):
    msgs = [(t, m, ln) for t, m, ln in expected["msgs"]]
    half = len(msgs) // 2
    run = tmp_path / "run-20260101T000000Z-paper-rig"
    run.mkdir()
    simrecord.write_recording(run / "paper-rig-20260101T000000-0001.mcap", simrecord.embedded_for(RIG), msgs[:half])
    simrecord.write_recording(run / "paper-rig-20260101T000010-0002.mcap", simrecord.embedded_for(RIG), msgs[half:])
    out = tmp_path / "folder.rrd"
    ambguard_here(capsys, "replay", str(run), "-o", str(out), "--quiet")
    rows, _, _ = read_rrd(out)
    assert rows["/" + P.plane_xy("S3S4")][dlog.TL_SOURCE] == len(expected["frames"]) * BLOCK
    nothing = ambguard_here(capsys, "replay", str(tmp_path), "-o", str(tmp_path / "y.rrd"), check=False)
    assert nothing.returncode == 2 and "give one of them" in nothing.stderr


def test_truncated_then_recovered_file_replays_what_survived(run_mcap, tmp_path, capsys):
    data = run_mcap.read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])  # a writer killed 60 % through: no summary, a torn chunk
    fixed = tmp_path / "killed.recovered.mcap"
    report = recording.recover(cut, fixed)
    assert not report["complete"]
    n_frames = sum(1 for _, mt, _ in recording.iter_messages(fixed) if mt is pb.FrameBlock)
    assert 0 < n_frames
    out = tmp_path / "recovered.rrd"
    ambguard_here(capsys, "replay", str(fixed), "-o", str(out), "--quiet")
    rows, _, _ = read_rrd(out)
    assert rows["/" + P.plane_xy("S1S2")][dlog.TL_SOURCE] == n_frames * BLOCK
    # the torn file itself: replayed as far as readable, said so, exit status 1
    p = ambguard_here(capsys, "replay", str(cut), "-o", str(tmp_path / "torn.rrd"), "--quiet", check=False)
    assert p.returncode == 1 and "damaged recording" in p.stderr
    rows, _, _ = read_rrd(tmp_path / "torn.rrd")
    assert rows["/" + P.plane_xy("S1S2")][dlog.TL_SOURCE] == n_frames * BLOCK


def test_not_a_recording_is_one_line(tmp_path):
    f = tmp_path / "notes.mcap"
    f.write_text("hello")
    p = ambguard("replay", str(f), check=False)
    assert p.returncode == 2 and "not an MCAP recording" in p.stderr and p.stderr.count("\n") == 1


def test_a_time_or_sequence_the_timelines_cannot_hold_is_left_out_not_the_replay(tmp_path):
    # The bus contract allows any uint64 sequence and any finite time; Rerun's timelines are int64 ns.
    from daq.calibration import Calibration
    from dashboards import replay as rp

    channels = Calibration.from_rig(RIG).frame_channels
    rid, log0 = RIG.rig_id, 1_800_000_000 * 10**9
    msgs = []
    for s in range(20):
        seq = 2**64 - 1 if s == 7 else s + 1  # block 7: a sequence past int64
        f = codec.frame_block(codec.make_header(rid, seq, s * BLOCK / FS, "daq"), FS,
                              np.zeros((len(channels), BLOCK), np.float32), channels)
        msgs.append((keys.frames(rid), f, log0 + s * 10**7))
    far = pb.Event(header=codec.make_header(rid, 1, 1e300, "monitor"), kind=pb.EVENT_KIND_SHOCK, text="far")
    near = pb.Event(header=codec.make_header(rid, 2, 0.05, "monitor"), kind=pb.EVENT_KIND_SHOCK, text="near")
    msgs += [(keys.events(rid), far, log0 + 10**8), (keys.events(rid), near, log0 + 10**8)]
    path = simrecord.write_recording(tmp_path / "odd.mcap", simrecord.embedded_for(RIG), msgs)
    s = rp.replay(rp.recording_files(path), tmp_path / "odd.rrd")
    assert s.unshowable == 2 and s.counts["FrameBlock"] == 19
    rows, _, _ = read_rrd(tmp_path / "odd.rrd")
    assert rows["/" + P.plane_xy("S1S2")][dlog.TL_SOURCE] == 19 * BLOCK and rows["/" + P.events][dlog.TL_SOURCE] == 1
