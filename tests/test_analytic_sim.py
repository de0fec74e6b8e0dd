"""Analytic steady rub against the time simulation (sim_rig.scenarios, which `ambguard sim shock/sweep` wrap).

Numbers measured on the paper rig (set G) with the committed simulator (sim_rig/CALIBRATION.md):
shock at 28 Hz, gravity off, steady TDB1 force 353.6 N against the analytic 356.2 N (−0.7 %); at
30 Hz 462.5 N against 468.7 N (−1.3 %). With gravity on the force linearisation makes the loop the
bias-point law, so the same roots apply. Sweeps 20→36→20 Hz at the default 0.1 Hz/s: bi-stable about
27.6–32.1 Hz inside the map's rub band 22.0–32.29 Hz; at 1 Hz/s the run-up rub outlives the band's
end (32.46 Hz), the lag of a ramped passage through the saddle-node where the two roots merge.
"""

from __future__ import annotations

import numpy as np
import pytest

from rigconfig import load_rig
from rigmodel import analytic
from sim_rig import scenarios

RIG = load_rig()
RIG_NOGRAV = RIG.model_copy(update={"gravity_m_per_s2": 0.0, "tdb_centres_on_static_equilibrium": False})


@pytest.mark.parametrize("speed", [28.0, 30.0])
@pytest.mark.parametrize("rig", [RIG_NOGRAV, RIG], ids=["gravity-off", "gravity-on"])
def test_shock_settles_on_the_analytic_rub_force(rig, speed):
    # The steady TDB1 normal force after the shock agrees with the root it settles on within 10 %.
    r = scenarios.shock_run(rig, speed, shock_phase_deg=0.0, seed=1)
    assert r.persistent_contact
    roots = analytic.steady_rub(RIG, speed, gravity=False).roots
    nearest = min(roots, key=lambda x: abs(x.normal_force_n - r.steady_contact_force_n))
    assert nearest is max(roots, key=lambda x: x.normal_force_n)  # the upper root is the stable rub
    assert r.steady_contact_force_n == pytest.approx(nearest.normal_force_n, rel=0.10)


@pytest.fixture(scope="module")
def band_map():
    m = analytic.rub_map(RIG_NOGRAV, np.arange(15.0, 40.01, 0.25))
    assert len(m.bands_hz) == 1
    return m.bands_hz[0]


@pytest.mark.parametrize("rig", [RIG_NOGRAV, RIG], ids=["gravity-off", "gravity-on"])
def test_map_band_brackets_the_quasi_steady_sweep_bistable_band(rig, band_map):
    sweep = scenarios.sweep_run(rig, start_hz=20.0, top_hz=36.0)  # the default ramp of `ambguard sim sweep`
    assert sweep.bistable_band_hz is not None
    lo, hi = sweep.bistable_band_hz
    assert lo <= 28.0 and hi >= 30.0
    assert band_map[0] <= lo and hi <= band_map[1], (band_map, sweep.bistable_band_hz)


def test_a_fast_ramp_carries_the_rub_past_the_analytic_band(band_map):
    # At 1 Hz/s the run-up rub lasts beyond the speed where the rub roots merge (ramp lag at a
    # saddle-node), which is why the cross-check uses the quasi-steady default ramp.
    fast = scenarios.sweep_run(RIG_NOGRAV, 1.0, start_hz=20.0, top_hz=36.0)
    slow = scenarios.sweep_run(RIG_NOGRAV, start_hz=20.0, top_hz=36.0)
    assert fast.contact_runup_hz[1] > band_map[1] > slow.contact_runup_hz[1]
