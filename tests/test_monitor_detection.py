"""Persistent-contact detection on simulated shock runs and long contact-free runs (monitor.contact).

Runs: tests/test_monitor_runs.py (sim_rig -> daq -> frames, the paper's shock, 8 phases per speed).
"""

from __future__ import annotations

import math

import pytest
from test_monitor_runs import PHASES_DEG, monitor_over, shock_runs, steady_rub_onset

ONSET_TOLERANCE_S = 0.25  # the monitor's requirement: PERSISTENT within 0.25 s of the truth's onset of steady rub


def _first(events, kind, plane="TDB1"):
    return next((e for e in events if e.kind == kind and e.plane == plane), None)


@pytest.mark.parametrize("speed_hz", [28.0, 30.0])
def test_shock_in_the_bistable_band_is_flagged_persistent_near_the_onset_of_steady_rub(speed_hz):
    # Paper §2.3/§3.3: the 3 A, 12 ms shock at 28 and 30 Hz locks the rotor in persistent forward rub.
    rows = []
    for run in shock_runs(speed_hz):
        events, status, _, _ = monitor_over(run.frames)
        onset = steady_rub_onset(run)
        assert onset is not None, f"phase {run.phase_deg}: the simulation did not settle in rub"
        alarm = _first(events, "PERSISTENT_CONTACT_ALARM")
        start = _first(events, "CONTACT_START")
        assert start is not None and alarm is not None, f"phase {run.phase_deg}: {[e.kind for e in events]}"
        rows.append((run.phase_deg, alarm.time_s - onset))
        assert run.shock_time_s < start.time_s <= alarm.time_s
        assert abs(alarm.time_s - onset) <= ONSET_TOLERANCE_S, (run.phase_deg, alarm.time_s, onset)
        tdb1 = status.tdbs[0]
        assert tdb1.contact == "PERSISTENT" and tdb1.mode == "forward_rub"
        # The shock also knocks the rotor briefly onto TDB2/TDB3 (1-4 ms in the truth): a contact event there
        # must have truth contact at that TDB in the 0.2 s before it.
        for e in events:
            if e.kind == "CONTACT_START" and e.plane != "TDB1":
                fn = run.truth[f"{e.plane}_fn"]
                near = (run.t_s > e.time_s - 0.2) & (run.t_s <= e.time_s)
                assert (fn[near] > 0).any(), f"phase {run.phase_deg}: {e.plane} contact without truth contact"
    assert len(rows) == len(PHASES_DEG)
    print(f"\n{speed_hz} Hz: PERSISTENT minus truth onset per phase (s):",
          ", ".join(f"{p:.0f}°: {d:+.3f}" for p, d in rows))


def test_shock_at_35_hz_is_transient_only():
    # Paper §2.3/§3.3: at 35 Hz (outside the bi-stable band) the same shock gives a transient contact only.
    for run in shock_runs(35.0):
        events, status, _, _ = monitor_over(run.frames)
        kinds = [e.kind for e in events if e.plane == "TDB1"]
        assert "CONTACT_START" in kinds, f"phase {run.phase_deg}: the bounce was not seen as contact: {kinds}"
        assert "PERSISTENT_CONTACT_ALARM" not in kinds, f"phase {run.phase_deg}"
        assert "CONTACT_END" in kinds, f"phase {run.phase_deg}: contact never released"
        assert "BOUNCING" in kinds, f"phase {run.phase_deg}: the bounce was not called bouncing: {kinds}"
        assert status.tdbs[0].contact == "FREE"
        end = _first(events, "CONTACT_END")
        assert end.time_s - run.shock_time_s < 1.0
        assert math.isfinite(status.duty["TDB1"]["contact_time_s"])


def test_run_up_into_the_band_arms_detection_on_the_way_and_finds_the_rub():
    # Paper §2.2/§3.3: on run-up the rotor is in contact from ~22 Hz through the bi-stable band (sim_rig/
    # CALIBRATION.md: run-up contact 22.0-31.8 Hz). Below 27.75 Hz the model's free orbit at TDB1 does not
    # fit the clearance: not armed; armed on the way up, the monitor then sees the rub it is in.
    import numpy as np
    from test_monitor_runs import FS, calibration, rig

    from monitor.frames import frames_from_raw
    from sim_rig.simulator import Simulator

    sim = Simulator(rig(), seed=4, speed_hz=26.0)
    parts = [sim.advance(int(1.5 * FS))]
    sim.set_speed(29.0, 1.0)
    parts.append(sim.advance(int(4.5 * FS)))
    raw = np.concatenate([p.raw for p in parts], axis=1)
    fn = np.concatenate([p.channel("TDB1_fn") for p in parts])
    assert np.mean(fn[-int(FS):] > 0) > 0.9  # truth: persistent rub at the end
    events, status, _, _ = monitor_over(list(frames_from_raw(calibration(), raw, 0.0, FS)))
    tdb1 = [(e.kind, round(e.time_s, 2)) for e in events if e.plane == "TDB1"]
    kinds = [k for k, _ in tdb1]
    assert kinds.index("DETECTION_NOT_ARMED") < kinds.index("DETECTION_ARMED") < kinds.index("CONTACT_START")
    t_armed = dict(tdb1)["DETECTION_ARMED"]
    assert 1.5 + (27.75 - 26.0) <= t_armed <= 1.5 + (28.25 - 26.0) + 0.5  # 1 Hz/s ramp from 1.5 s, 0.5 s debounce
    assert "PERSISTENT_CONTACT_ALARM" in kinds and status.tdbs[0].contact == "PERSISTENT"
