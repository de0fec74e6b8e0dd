"""`ambguard monitor --replay`: the core over a recording's frames, its events and the score against
truth; process replay of the committed fixtures (tests/fixtures/monitor, made by
tools/make_monitor_fixtures.py) against their stored reference events."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_monitor_node import FS, RIG, N, StandInCore, frame

from bus import codec, keys
from daq import simrecord
from monitor import scoring
from monitor.replay_cli import replay_file

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "tests" / "fixtures" / "monitor"
TIME_TOL_S = 1e-6  # a replay is deterministic: same frames, same core, same event times (float noise only)


# ---- scoring against truth (monitor.scoring), pure


def _turns(shares, per_turn=100, fs=1e4):
    """Truth of revolutions of `per_turn` samples whose contact shares are `shares` (contact first)."""
    angle = np.tile(np.linspace(0, 2 * np.pi, per_turn, endpoint=False), len(shares))
    fn = np.concatenate([np.r_[np.ones(int(round(s * per_turn))), np.zeros(per_turn - int(round(s * per_turn)))]
                         for s in shares])
    return angle, fn


def test_steady_rub_is_three_turns_in_contact_on_90_percent_and_transient_impacts_are_not():
    # shares per turn: impacts (0.3, 0.5), one turn at 0.95 then 0.4 (too short), then rub from turn 5
    angle, fn = _turns([0.0, 0.3, 0.5, 0.95, 0.4, 0.92, 1.0, 1.0, 0.95, 1.0, 1.0])
    r = scoring.Revolutions(("TDB1",))
    for i0 in range(0, len(fn), 37):  # block by block, blocks cutting revolutions anywhere
        r.push(i0 / 1e4, 1e4, angle[i0:i0 + 37], fn[None, i0:i0 + 37])
    # whole revolutions: turns 0..9 start at the first wrap (0.01 s); turn 10 is still open
    assert r.episodes("TDB1") == [(pytest.approx(0.05), pytest.approx(0.10))]
    assert r.episodes("TDB1", after_s=0.07) == [(pytest.approx(0.07), pytest.approx(0.10))]


def test_onset_agrees_with_the_cores_test_rule_when_the_rub_lasts_to_the_end():
    from test_monitor_runs import Run, steady_rub_onset

    angle, fn = _turns([0.0, 0.0, 0.0, 0.5, 0.85, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    run = Run([], {"angle": angle, "TDB1_fn": fn}, 0.0, shock_time_s=0.0)
    sc = scoring.TruthScorer(["TDB1"])
    for i0 in range(0, len(fn), 100):
        sc.push(i0 / 1e4, 1e4, ["angle", "TDB1_fn"], np.stack([angle[i0:i0 + 100], fn[i0:i0 + 100]]))
    assert sc.score([]).steady_rub_onset_s == pytest.approx(steady_rub_onset(run)) == 0.05


def test_latency_false_and_missed_alarms():
    episodes = {"TDB1": [(1.0, 2.0), (5.0, 6.0)], "TDB2": []}
    s = scoring.score(episodes, [(1.2, "TDB1"), (1.3, "TDB1"), (3.0, "TDB1"), (5.5, "TDB2")])
    # 1.2 detects the first episode (latency 0.2 s); 3.0 is in no episode; 5.5 names TDB2, which never rubbed
    assert s.steady_rub_onset_s == 1.0 and s.detection_latency_s == pytest.approx(0.2)
    assert s.false_alarms == 2 and s.missed_episodes == 1 and s.persistent_contact_alarms == 4
    early = scoring.score({"TDB1": [(1.0, 2.0)]}, [(0.8, "")])  # within LEAD_S before, any plane
    assert early.detection_latency_s == pytest.approx(-0.2) and early.false_alarms == 0
    none = scoring.score({"TDB1": []}, [])
    assert none.steady_rub_onset_s is None and none.detection_latency_s is None


# ---- the replay loop around a stand-in core


def _synthetic_recording(path: Path, onset_block: int = 40, n_blocks: int = 100) -> Path:
    """Frames of a free orbit, then of one over the clearance from `onset_block`, with truth TDB1_fn > 0
    from the same block and a rotor angle of one revolution per block: what the replay loop needs."""
    rid = RIG.rig_id
    msgs = []
    angle = np.linspace(0, 2 * np.pi, N, endpoint=False)
    for seq in range(1, n_blocks + 1):
        over = seq >= onset_block
        f = frame(rid, seq, 6e-4 if over else 2e-4)
        t = codec.truth_block(codec.make_header(rid, seq, f.header.source_time_s, "sim_rig"), FS,
                              np.stack([angle, np.full(N, 300.0 if over else 0.0)]),
                              [codec.Channel("angle", "rad"), codec.Channel("TDB1_fn", "N")])
        ns = 10**18 + seq * 10**7
        msgs += [(keys.truth(rid), t, ns), (keys.frames(rid), f, ns)]
    return simrecord.write_recording(path, simrecord.embedded_for(RIG), msgs)


def test_replay_runs_the_core_over_the_frames_and_scores_against_truth(tmp_path):
    path = _synthetic_recording(tmp_path / "synthetic.mcap")
    r = replay_file(path, core_factory=StandInCore)
    onset = 40 * N / FS
    assert [(e["kind"], e["plane"]) for e in r["events"]] == [("CONTACT_START", "TDB1"),
                                                              ("PERSISTENT_CONTACT_ALARM", "TDB1")]
    assert r["events"][0]["time_s"] == pytest.approx(onset)
    # the stand-in alarms on its 10th block over the clearance: 9 blocks of 10 ms after the onset
    assert r["truth"]["steady_rub_onset_s"] == pytest.approx(onset)
    assert r["detection_latency_s"] == pytest.approx(9 * N / FS)
    assert r["false_alarms"] == 0 and r["persistent_contact_alarms"] == 1 and r["frames"] == 100
    assert r["final_contact"] == "PERSISTENT" and r["source_time_s"] == pytest.approx([N / FS, 101 * N / FS])
    json.dumps(r)


def test_a_run_folder_of_rotated_files_replays_as_the_one_file_would(tmp_path):
    whole = replay_file(_synthetic_recording(tmp_path / "whole.mcap"), core_factory=StandInCore)
    from daq import mcapread

    msgs = [(m.topic, m.msg, m.log_ns) for m in mcapread.Reader([tmp_path / "whole.mcap"])]
    run = tmp_path / "run-20260101T000000Z-paper-rig"
    run.mkdir()
    half = len(msgs) // 2  # cut mid-run: the persistent contact spans both files
    simrecord.write_recording(run / "paper-rig-20260101T000000-0001.mcap", simrecord.embedded_for(RIG), msgs[:half])
    simrecord.write_recording(run / "paper-rig-20260101T000001-0002.mcap", simrecord.embedded_for(RIG), msgs[half:])
    r = replay_file(run, core_factory=StandInCore)
    assert r["frames"] == whole["frames"] == 100
    assert r["events"] == whole["events"] and r["detection_latency_s"] == whole["detection_latency_s"]


def test_a_recording_without_truth_has_no_latency(tmp_path):
    rid = RIG.rig_id
    msgs = [(keys.frames(rid), frame(rid, s, 6e-4), 10**18 + s) for s in range(1, 21)]
    path = simrecord.write_recording(tmp_path / "no-truth.mcap", simrecord.embedded_for(RIG), msgs)
    r = replay_file(path, core_factory=StandInCore)
    assert r["truth"] is None and r["detection_latency_s"] is None and r["persistent_contact_alarms"] == 1


def test_replay_of_a_missing_or_frameless_file_is_a_clear_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "ambguard.cli", "monitor", "--replay", str(tmp_path / "nope.mcap")],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "no such recording" in p.stderr
    (tmp_path / "empty-run").mkdir()
    p = subprocess.run([sys.executable, "-m", "ambguard.cli", "monitor", "--replay", str(tmp_path / "empty-run")],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "no .mcap files in this folder" in p.stderr and "Traceback" not in p.stderr


# ---- process replay: the real core over the committed fixtures


REFERENCES = sorted(FIXTURES.glob("*.events.json"))


def test_replay_of_a_run_folder_from_the_command_line(tmp_path):
    """`ambguard monitor --replay FOLDER` reads a run folder as the recorder writes it (here one file)."""
    ref_path = next(r for r in REFERENCES if json.loads(r.read_text())["expect"] == "persistent")
    ref = json.loads(ref_path.read_text())
    run = tmp_path / "run-20260101T000000Z-paper-rig"
    run.mkdir()
    shutil.copy(ref_path.with_name(ref["fixture"]), run / "paper-rig-20260101T000000-0001.mcap")
    p = subprocess.run([sys.executable, "-m", "ambguard.cli", "monitor", "--replay", str(run), "--json"],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    assert [(e["kind"], e["plane"]) for e in got["events"]] == [(e["kind"], e["plane"]) for e in ref["replay"]["events"]]


@pytest.mark.parametrize("ref_path", REFERENCES, ids=lambda p: p.name.removesuffix(".events.json"))
def test_replay_of_a_fixture_gives_its_reference_events(ref_path):
    ref = json.loads(ref_path.read_text())
    mcap = ref_path.with_name(ref["fixture"])
    assert mcap.stat().st_size < 1_000_000, "fixtures stay under 1 MB"
    p = subprocess.run([sys.executable, "-m", "ambguard.cli", "monitor", "--replay", str(mcap), "--json"],
                       cwd=REPO, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    want = ref["replay"]
    assert [(e["kind"], e["plane"]) for e in got["events"]] == [(e["kind"], e["plane"]) for e in want["events"]]
    for g, w in zip(got["events"], want["events"], strict=True):
        assert g["time_s"] == pytest.approx(w["time_s"], abs=TIME_TOL_S), (g, w)
    for k in ("persistent_contact_alarms", "false_alarms", "final_contact"):
        assert got[k] == want[k], k
    if want["detection_latency_s"] is None:
        assert got["detection_latency_s"] is None
    else:
        assert got["detection_latency_s"] == pytest.approx(want["detection_latency_s"], abs=TIME_TOL_S)
    # what each case is for (paper §2.3 / Fig. 4): the 28 Hz shock ends in persistent rub and is alarmed,
    # the 35 Hz shock only bounces and is not
    if ref["expect"] == "persistent":
        assert got["persistent_contact_alarms"] >= 1 and got["detection_latency_s"] is not None
    else:
        assert got["persistent_contact_alarms"] == 0
    assert got["false_alarms"] == 0


def test_fixture_references_name_their_files_and_the_command_that_made_them():
    for ref_path in REFERENCES:
        ref = json.loads(ref_path.read_text())
        assert ref_path.with_name(ref["fixture"]).is_file(), ref_path
        assert ref["command"][:3] == ["ambguard", "sim", "shock"] and "--mcap" in ref["command"]
