"""Ten minutes of contact-free running at 15, 28 and 35 Hz with sensor noise: no contact event of any kind.

Streamed in 1 s chunks (sim_rig -> daq -> monitor) so that memory stays flat. 28 Hz is the hardest case: the
free orbit at TDB1 is within 30 µm of the clearance and the (u, v) detect distance is only 26 µm.
"""

from __future__ import annotations

import time

import pytest
from test_monitor_runs import FS, calibration, rig

from daq.calibration import DaqCore
from monitor.core import MonitorCore
from monitor.frames import frames_from_raw
from sim_rig.simulator import Simulator

DURATION_S = 600.0  # the monitor's requirement: ten minutes of steady running
CONTACT = {"CONTACT_START", "PERSISTENT_CONTACT_ALARM", "BOUNCING", "BACKWARD_WHIRL", "CONTACT_END",
           "DETECTION_NOT_ARMED", "KEYPHASOR_FAULT", "SENSOR_FAULT"}


@pytest.mark.parametrize("speed_hz", [15.0, 28.0, 35.0])
def test_ten_minutes_of_contact_free_whirl_raise_no_contact_event(speed_hz):
    t_wall = time.perf_counter()
    sim = Simulator(rig(), seed=int(speed_hz) * 7, speed_hz=speed_hz)
    daq = DaqCore(calibration())
    core = MonitorCore(rig())
    bad, seq, worst = [], 0, 0.0
    for k in range(int(DURATION_S)):
        b = sim.advance(int(FS))
        for f in frames_from_raw(calibration(), b.raw, b.t0_s, FS, daq=daq, first_sequence=seq):
            bad += [e for e in core.process(f) if e.kind in CONTACT]
            seq += 1
        if k >= 2:
            tr, plan = core.trackers[0], core._plans[0]
            worst = max(worst, tr.last_distance_m / plan.uv_detect_m if plan.uv_usable else 0.0)
    status = core.status()
    assert not bad, [(e.kind, e.plane, e.time_s, e.text) for e in bad[:5]]
    assert all(t.contact == "FREE" and t.armed for t in status.tdbs)
    assert status.keyphasor["doubled"] == status.keyphasor["missing"] == 0 and status.sequence_gaps == 0
    assert status.time_s == pytest.approx(DURATION_S, abs=1e-3)
    assert worst < 0.25  # the 1X point stays far inside the detect distance (a drifting reference would not)
    print(f"\n{speed_hz} Hz, {DURATION_S:.0f} s: no contact event; largest sampled |P - E| / d_on at TDB1 "
          f"{worst:.3f}; wall {time.perf_counter() - t_wall:.0f} s")
