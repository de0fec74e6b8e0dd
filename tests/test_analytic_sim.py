"""Analytic steady rub against the time simulation (sim_rig.scenarios, which `ambguard sim shock/sweep` wrap).

Numbers measured on the paper rig (set E) with the committed simulator: shock at 28 Hz, gravity off,
steady TDB1 force 471 N at every shock phase tried (0/90/180/270°) against the analytic 432.6 N
(+9 %); gravity on 539 N against 474 N at the gravity point (+14 %, outside 10 %: the weight's DC
current moves the nonlinear AMB operating point, DESIGN.md). Sweeps 15→40→15 Hz at 1 Hz/s:
bi-stable 29.0–35.3 Hz (gravity off) and 27.8–31.0 Hz (gravity on), inside the map's rub bands
22.2–40.5 Hz and 21.6–38.7 Hz.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ambguard.config import load_rig
from sim_rig import analytic

scenarios = pytest.importorskip("sim_rig.scenarios")

pytestmark = pytest.mark.slow

RIG_E = load_rig()
RIG_E_NOGRAV = dataclasses.replace(RIG_E, gravity_m_per_s2=0.0, tdb_centres_on_static_equilibrium=False)


def test_shock_at_28hz_settles_on_the_analytic_rub_force_without_gravity():
    r = scenarios.shock_run(RIG_E_NOGRAV, 28.0, shock_phase_deg=0.0)
    assert r.persistent_contact
    roots = analytic.steady_rub(RIG_E_NOGRAV, 28.0).roots
    nearest = min(roots, key=lambda x: abs(x.normal_force_n - r.steady_contact_force_n))
    assert r.steady_contact_force_n == pytest.approx(nearest.normal_force_n, rel=0.10)


@pytest.mark.parametrize("rig", [RIG_E_NOGRAV, RIG_E], ids=["gravity-off", "gravity-on"])
def test_map_band_brackets_the_sweep_bistable_band(rig):
    sweep = scenarios.sweep_run(rig, ramp_hz_per_s=1.0, start_hz=15.0, top_hz=40.0)
    assert sweep.bistable_band_hz is not None
    lo, hi = sweep.bistable_band_hz
    m = analytic.rub_map(rig, np.arange(15.0, 45.01, 0.25), gravity=rig.gravity_m_per_s2 > 0)
    assert any(a <= lo and b >= hi for a, b in m.bands_hz), (m.bands_hz, sweep.bistable_band_hz)
