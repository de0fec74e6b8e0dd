"""Shaft angle from the keyphasor and the 1X orbit per sensor plane (monitor.keyphasor, monitor.orbit)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from test_monitor_runs import FS, free_run, monitor_over, truth_1x

from monitor.api import FrameInput

AMP_TOL = 0.02                # the monitor's requirement: 1X amplitude within 2 % of truth
PHASE_TOL_RAD = math.radians(2.0)  # and phase within 2°


@pytest.mark.parametrize("speed_hz", [15.0, 28.0, 35.0])
def test_contact_free_1x_matches_truth_at_every_sensor_plane(speed_hz):
    run = free_run(speed_hz)
    events, status, _, _ = monitor_over(run.frames)
    out = []
    for p in status.planes:
        # Truth: the simulator's displacements demodulated on its own rotor angle over the last 2 s.
        c = truth_1x(run, p.plane, run.t_s[-1] - 2.0)
        assert abs(p.amp_1x_m - abs(c)) <= AMP_TOL * abs(c), (p.plane, p.amp_1x_m, abs(c))
        dphi = math.remainder(p.phase_1x_rad - math.atan2(c.imag, c.real), 2 * math.pi)
        assert abs(dphi) <= PHASE_TOL_RAD, (p.plane, math.degrees(dphi))
        assert p.forward_ratio > 0.95 and p.u_m == pytest.approx(p.amp_1x_m * math.cos(p.phase_1x_rad))
        out.append(f"{p.plane} {100 * (p.amp_1x_m / abs(c) - 1):+.2f} % {math.degrees(dphi):+.2f}°")
    print(f"\n{speed_hz} Hz 1X vs truth: " + ", ".join(out))
    assert status.speed_source == "keyphasor" and status.speed_hz == pytest.approx(speed_hz, abs=0.01)
    assert status.keyphasor["doubled"] == status.keyphasor["missing"] == 0


def _with_keyphasor(frames, edit):
    """Frames whose keyphasor row is edit(full keyphasor signal)."""
    row = frames[0].channel_names.index("keyphasor")
    kp = np.concatenate([f.data[row] for f in frames]).astype(np.float64)
    kp = edit(kp)
    out, a = [], 0
    for f in frames:
        d = f.data.copy()
        n = d.shape[1]
        d[row] = kp[a:a + n]
        a += n
        out.append(replace(f, data=d))
    return out


def _pulse_starts(kp):
    return np.flatnonzero((kp[1:] > 2.5) & (kp[:-1] <= 2.5)) + 1


def _phase_track(frames, plane="S1S2"):
    _, _, sts, _ = monitor_over(frames, statuses=True)
    i = [p.plane for p in sts[-1].planes].index(plane)
    return np.array([s.planes[i].phase_1x_rad for s in sts]), sts


@pytest.mark.parametrize("fault", ["doubled", "missing"])
def test_one_doubled_or_missing_keyphasor_pulse_moves_the_1x_phase_by_at_most_2_degrees(fault):
    run = free_run(28.0)
    clean, _ = _phase_track(run.frames)

    def edit(kp):
        s = _pulse_starts(kp)
        k = s[np.searchsorted(s, int(2.5 * FS))]  # a pulse 2.5 s in, in the steady whirl
        if fault == "doubled":
            kp[k + 140:k + 150] = 5.0   # a second 1 ms pulse 0.39 turn after the true one
        else:
            kp[k:k + 20] = 0.0          # the pulse (about 10° = 10 samples at 28 Hz) is gone
        return kp

    bad, sts = _phase_track(_with_keyphasor(run.frames, edit))
    after = slice(int(2.0 * FS / 100), None)
    diff = np.abs(np.angle(np.exp(1j * (bad[after] - clean[after]))))
    assert np.nanmax(diff) <= PHASE_TOL_RAD, math.degrees(np.nanmax(diff))
    print(f"\none {fault} pulse: largest change of the S1S2 1X phase {math.degrees(np.nanmax(diff)):.2f}°")
    kp = sts[-1].keyphasor
    assert kp[fault] == 1 and not kp["fault"]  # counted, not a fault
    assert sts[-1].speed_source == "keyphasor"


def test_persistent_bad_pulses_raise_keyphasor_fault_then_ok_with_the_speed_channel_meanwhile():
    run = free_run(28.0)

    def edit(kp):
        s = _pulse_starts(kp)
        for k in s[(s > 1.5 * FS) & (s < 2.0 * FS)][::2]:
            kp[k:k + 20] = 0.0          # every other pulse missing for half a second
        return kp

    events, status, sts, _ = monitor_over(_with_keyphasor(run.frames, edit), statuses=True)
    kinds = [(e.kind, round(e.time_s, 2)) for e in events if e.kind.startswith("KEYPHASOR")]
    assert [k for k, _ in kinds] == ["KEYPHASOR_FAULT", "KEYPHASOR_OK"], kinds
    t_fault, t_ok = kinds[0][1], kinds[1][1]
    assert 1.5 < t_fault < 2.0 < t_ok
    during = [s for s in sts if t_fault + 0.05 < s.time_s < t_ok - 0.05]
    assert during and all(s.speed_source == "speed_channel" for s in during)
    assert status.speed_source == "keyphasor" and status.keyphasor["missing"] >= 6


def test_a_dead_keyphasor_gives_speed_channel_turns_and_no_phase_reference():
    run = free_run(28.0)
    frames = _with_keyphasor(run.frames, lambda kp: np.zeros_like(kp))
    events, status, _, _ = monitor_over(frames)
    assert status.speed_source == "speed_channel" and status.speed_hz == pytest.approx(28.0, abs=1e-6)
    s12 = status.planes[0]
    c = truth_1x(run, "S1S2", run.t_s[-1] - 2.0)
    assert s12.amp_1x_m == pytest.approx(abs(c), rel=AMP_TOL)  # the amplitude needs no phase reference
    # Without a phase reference the (u, v) criterion is off; at 28 Hz radius alone does not separate.
    not_armed = [e for e in events if e.kind == "DETECTION_NOT_ARMED" and e.plane == "TDB1"]
    assert not_armed and "keyphasor" in not_armed[0].text
    assert status.tdbs[0].armed is False and status.tdbs[0].contact == "UNKNOWN"


def test_frame_input_rows_are_used_by_name_not_position():
    run = free_run(28.0)
    order = list(range(len(run.frames[0].channel_names)))[::-1]
    flipped = [FrameInput(f.sequence, f.t0_s, f.sample_rate_hz, tuple(f.channel_names[i] for i in order),
                          f.data[order], f.channel_faults[order], f.gap_before) for f in run.frames]
    a = monitor_over(run.frames)[1]
    b = monitor_over(flipped)[1]
    assert [p.amp_1x_m for p in a.planes + a.tdbs] == [p.amp_1x_m for p in b.planes + b.tdbs]
