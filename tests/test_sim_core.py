"""Simulated rig core: AMB law, consistency, the PID law in the compiled loop, accuracy, and the calibration to the paper."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import reference_pid_currents, set_e

from bus import codec
from rigconfig import load_rig
from rigmodel import amb, analytic, pid
from rigmodel.critical import first_critical_speeds
from sim_rig import channels as ch
from sim_rig import kernel as kn
from sim_rig.scenarios import shock_run, sweep_run
from sim_rig.simulator import RAW_NAMES, Simulator, run


@pytest.fixture(scope="module")
def rig():
    return load_rig()


def test_amb_linearised_at_bias_gives_paper_numbers_and_saturates_near_1500_n(rig):
    k = amb.constants_for(rig.amb)
    kx, ki = amb.linearise(k)
    assert kx == pytest.approx(2e6, rel=1e-6)  # paper §2.2: open-loop negative stiffness 2e6 N/m
    assert ki == pytest.approx(487.0, rel=1e-6)  # paper §2.2: current gain 487 N/A
    # paper §2.2: peak force about 1,500 N at the full control current; tanh caps it at k_f/k_s/c².
    assert float(amb.force(0.0, rig.amb.control_current_limit_a, k)) == pytest.approx(1500.0, rel=1e-3)
    cap = k.kf / k.ks / k.gap_m**2
    assert float(amb.force(0.0, rig.amb.control_current_limit_a, k)) < cap
    # Saturation: the last 10 % of current buys far less force than the linear gain would.
    f9 = float(amb.force(0.0, 0.9 * rig.amb.control_current_limit_a, k))
    assert 1500.0 - f9 < 0.5 * ki * 0.1 * rig.amb.control_current_limit_a


def test_kernel_tanh_matches_math_tanh():
    # The compiled loop's tanh (one exp) against libm over the coil-term range (k_s(I0 ± I_c)² ≤ 1.4),
    # the friction law's range and the saturation switch at |z| = 20.
    from sim_rig.kernel import _tanh

    z = np.concatenate([np.linspace(-30.0, 30.0, 60001), np.linspace(-1e-3, 1e-3, 2001), [19.999, 20.0, 20.001]])
    got = np.array([_tanh(float(v)) for v in z])
    assert np.max(np.abs(got - np.tanh(z))) < 4e-16


def _eqs_3_to_5(dx, dy, vx, vy, spin_rad_s, radius_m, t, exponent):
    """The contact law written out from the paper for a rotor centre at (dx, dy) moving at (vx, vy) relative to a
    bushing at rest: δ and f_n (Fig. 7b's law, k δ^n + c δ̇, never pulling), Eq. 5's slip velocity, Eq. 4's
    smooth Coulomb friction and Eq. 3's force on the rotor. Eq. 4 is taken with the sign that opposes the slip
    (f_t = +μ f_n tanh(v_r/v_s) along Eq. 3's (sin α, −cos α)), the convention of Eqs. 16–17."""
    alpha = math.atan2(dy, dx)  # Eq. 5: α = arctan((y_r − y_b)/(x_r − x_b)), in its quadrant
    delta = math.hypot(dx, dy) - t.clearance_m
    if delta <= 0:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    ddelta = vx * math.cos(alpha) + vy * math.sin(alpha)
    fn = max(0.0, t.contact_stiffness_n_per_m * delta**exponent + t.contact_damping_n_s_per_m * ddelta)
    vr = spin_rad_s * radius_m + (vy * math.cos(alpha) - vx * math.sin(alpha))  # Eq. 5
    ft = math.tanh(vr / t.friction_velocity_tolerance_m_per_s) * t.friction_coefficient * fn  # Eq. 4
    fx = -math.cos(alpha) * fn + math.sin(alpha) * ft  # Eq. 3
    fy = -math.sin(alpha) * fn - math.cos(alpha) * ft
    return delta, fn, ft, fx, fy


# (dx, dy, vx, vy) in m and m/s relative to the TDB1 centre, spin in rad/s (28 Hz forward, or at rest), the force
# exponent, and which part of the law the state exercises.
CONTACT_STATES = [
    (3.9e-4, 2.5e-4, -0.02, 0.03, 2 * math.pi * 28.0, 1.0, "sliding"),  # forward rub 13 µm deep: tanh ≈ 1
    (-3.0e-4, -3.5e-4, -0.004, 0.003, 0.0, 1.0, "partial slip"),  # at rest, whirling backward: v_r/v_s ≈ −0.5
    (0.0, -4.6e-4, 0.0, 0.0, 2 * math.pi * 28.0, 1.5, "sliding"),  # straight down, Hertz-like exponent
    (4.55e-4, 0.0, -0.5, 0.2, 2 * math.pi * 28.0, 1.0, "no pull"),  # 5 µm in but leaving fast: k δ + c δ̇ < 0
    (3.0e-4, 3.0e-4, 0.1, 0.1, 2 * math.pi * 28.0, 1.0, "free"),  # 424 µm from the centre, inside the clearance
]


@pytest.mark.parametrize("state", CONTACT_STATES, ids=[f"{i}-{s[-1]}" for i, s in enumerate(CONTACT_STATES)])
def test_contact_law_alone_is_eqs_3_to_5(rig, state):
    """The compiled contact law the loop inlines (sim_rig.kernel.contact_force), called alone, against Eqs. 3–5
    on TDB1's parameters from the rig YAML (clearance, stiffness, damping, μ, v_s)."""
    dx, dy, vx, vy, spin, exponent, kind = state
    t = rig.tdb("TDB1")
    radius = rig.shaft.outer_diameter_m / 2
    got = kn.contact_force(dx, dy, vx, vy, spin * radius, t.clearance_m, t.contact_stiffness_n_per_m,
                           t.contact_damping_n_s_per_m, t.friction_coefficient,
                           t.friction_velocity_tolerance_m_per_s, exponent)
    assert got == pytest.approx(_eqs_3_to_5(dx, dy, vx, vy, spin, radius, t, exponent), rel=1e-12, abs=1e-12)
    delta, fn, ft, fx, fy = got
    mu = t.friction_coefficient
    if kind == "free":
        assert got == (0.0, 0.0, 0.0, 0.0, 0.0)
    elif kind == "no pull":
        assert delta > 0 and (fn, ft, fx, fy) == (0.0, 0.0, 0.0, 0.0)
    else:
        assert delta > 0 and fn > 0
        assert math.hypot(fx, fy) == pytest.approx(math.hypot(fn, ft), rel=1e-12)  # Eq. 3 is a rotation
        # The friction opposes the slip: its power against the contact point's slip velocity is negative.
        a = math.atan2(dy, dx)
        slip = spin * radius + vy * math.cos(a) - vx * math.sin(a)  # along (−sin α, cos α)
        assert (-math.sin(a) * fx + math.cos(a) * fy) * slip < 0
        if kind == "sliding":
            assert ft == pytest.approx(mu * fn, rel=1e-9)
        else:
            assert 0.3 * mu * fn < abs(ft) < 0.7 * mu * fn


def test_raw_channels_are_the_bus_order():
    from bus import codec

    assert RAW_NAMES == codec.RAW_CHANNEL_NAMES


def test_named_rows_name_the_channels_they_index(rig):
    # The kernel's row constants, computed from the two channel lists, against the names the blocks carry.
    names, units = ch.truth_channels(rig)
    assert len(names) == len(units) == ch.N_TRUTH and len(RAW_NAMES) == ch.N_RAW
    for i, t in enumerate(rig.tdbs):
        row = ch.TRUTH_TDB + ch.TDB_STRIDE * i
        assert [names[row + f] for f in (ch.TDB_X, ch.TDB_Y, ch.TDB_PENETRATION, ch.TDB_FN, ch.TDB_FT)] == [
            f"{t.name}_{f}" for f in ("x", "y", "penetration", "fn", "ft")]
    for i, p in enumerate(rig.sensors.planes):
        row = ch.TRUTH_PLANE + ch.PLANE_STRIDE * i
        assert (names[row + ch.PLANE_X], names[row + ch.PLANE_Y]) == (f"{p.name}_x", f"{p.name}_y")
        assert [RAW_NAMES[ch.RAW_PROBE + 2 * i + k] for k in range(2)] == [pr.name for pr in p.probes]
    assert [names[k] for k in range(ch.TRUTH_PLANES.start, ch.TRUTH_PLANES.stop)] == [
        f"{p.name}_{a}" for p in rig.sensors.planes for a in ("x", "y")]
    for i, b in enumerate(rig.amb.bearings):
        row = ch.TRUTH_AMB_FORCE + ch.AMB_FORCE_STRIDE * i
        assert (names[row + ch.AMB_FX], names[row + ch.AMB_FY]) == (f"{b.name}_fx", f"{b.name}_fy")
    for ax, axis in enumerate(codec.AMB_AXES):
        assert RAW_NAMES[ch.RAW_CURRENT + ax] == axis
        assert (names[ch.TRUTH_PSSC + ax], names[ch.TRUTH_SMC + ax]) == (f"pssc_{axis}", f"smc_{axis}")
    assert (names[ch.TRUTH_ANGLE], names[ch.TRUTH_SHOCK_CURRENT]) == ("angle", "shock_current")
    assert (RAW_NAMES[ch.RAW_SPEED], RAW_NAMES[ch.RAW_KEYPHASOR]) == ("speed", "keyphasor")
    # numba's cache is keyed on kernel.py alone: the machine code must have been built with these numbers.
    assert kn._compiled_layout() == kn.LAYOUT


_LAYOUT_PROBE = """
import sys
import bus.codec as c
if sys.argv[1] == "swapped":  # as if the contract had reordered two raw channels
    c.RAW_SPEED, c.RAW_KEYPHASOR = c.RAW_KEYPHASOR, c.RAW_SPEED
import sim_rig.kernel as kn
assert kn._compiled_layout() == kn.LAYOUT
kn.contact_force(4.6e-4, 0.0, 0.0, 0.0, 1.0, 4.5e-4, 1e8, 1e3, 0.15, 0.01, 1.0)
print(sum(kn.contact_force.stats.cache_hits.values()))
"""


def test_a_numba_cache_built_for_another_channel_layout_is_dropped(tmp_path):
    # numba keys its cache on kernel.py alone; the kernel drops what was compiled for another layout.
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}

    def cache_hits(layout):
        out = subprocess.run([sys.executable, "-c", _LAYOUT_PROBE, layout], env=env, capture_output=True, text=True,
                             timeout=300, check=True)
        return int(out.stdout.split()[-1])

    assert cache_hits("bus") == 0  # compiled and cached
    assert cache_hits("bus") == 1  # loaded from the cache
    assert cache_hits("swapped") == 0  # another layout: the cached code is not used


def test_levitated_rotor_without_unbalance_shock_or_gravity_stays_at_rest(rig):
    sim = Simulator(rig, gravity=False, unbalance=False, noise=False, speed_hz=30.0)
    b = run(sim, 1.0)
    assert np.abs(b.truth[ch.TRUTH_PLANES]).max() < 1e-12
    assert np.abs(b.raw[ch.RAW_CURRENTS]).max() < 1e-9
    # With gravity the same holds at the static equilibrium (sag exact in the reduced basis).
    sim = Simulator(rig, gravity=True, unbalance=False, noise=False, speed_hz=30.0)
    b = run(sim, 1.0)
    assert np.abs(b.truth[ch.TRUTH_PLANES]).max() < 1e-9
    assert np.allclose(b.raw[ch.RAW_CURRENTS], sim.static.axis_currents_a[:, None], atol=1e-6)


def test_compiled_loop_implements_the_pid_law_of_pid_py():
    """Recompute the currents from the recorded AMB-plane probe volts with pid.coefficients' difference equations."""
    rig = set_e()  # the plain PID on the coil currents (the paper rig linearises Eq. 2: test_force_linearisation)
    sim = Simulator(rig, speed_hz=22.0, seed=3)
    b = run(sim, 0.5)
    c = pid.coefficients(rig.controller)
    se = rig.sensors
    # The AMB planes S3S4 and S5S6 sit at the bearings with their probes on the control axes (both ±45°).
    for ax, (axis, probe) in enumerate(zip(codec.AMB_AXES, ("S3", "S4", "S5", "S6"), strict=True)):
        y = (b.channel(probe) - se.offset_v) / se.sensitivity_v_per_m
        u = reference_pid_currents(y, c, -sim.static.axis_currents_a[ax], rig.amb.control_current_limit_a)
        assert np.allclose(u, b.channel(axis), atol=1e-9)


def _with_opposing_unbalance(rig, disk="Disk3", of="Disk2"):
    """The rig with a second unbalance on `disk`: the amount of `of`'s, at the opposite phase."""
    u = next(d for d in rig.disks if d.name == of).unbalance
    opposing = u.model_copy(update={"phase_rad": u.phase_rad + math.pi})
    return rig.model_copy(update={"disks": tuple(d.model_copy(update={"unbalance": opposing}) if d.name == disk else d
                                                 for d in rig.disks)})


@pytest.mark.parametrize("second", [False, True], ids=["Disk2 only", "Disk2 and opposing Disk3"])
def test_every_disk_unbalance_drives_the_orbit_rigmodel_analytic_predicts(rig, second):
    """Eq. 6 on every unbalanced disk's node: with a second, opposing unbalance on Disk3 (Disk2's 0.01 kg·m of the
    rig YAML at phase + π) the contact-free orbit at 35 Hz shrinks from 238 µm to 9.5 µm at TDB1
    (rigmodel.analytic, bias point); the simulator, gravity and noise off, agrees within 1 % at every TDB and
    at the outboard plane S7S8 (measured: within 0.3 %, and 0.03 % with Disk2 alone)."""
    r = _with_opposing_unbalance(rig) if second else rig
    assert sum(d.unbalance is not None for d in r.disks) == (2 if second else 1)
    want = {p.name: p.semi_major_m for p in analytic.steady_rub(r, 35.0, gravity=False, currents=False).contact_free}
    b = run(Simulator(r, gravity=False, noise=False, speed_hz=35.0, unbalance_ramp_s=0.2), 1.5)
    for name in (*(t.name for t in r.tdbs), "S7S8"):
        radius = np.hypot(b.channel(f"{name}_x"), b.channel(f"{name}_y"))[-5000:]  # the last 0.5 s
        assert radius.max() == pytest.approx(want[name], rel=0.01), name
        assert radius.min() == pytest.approx(want[name], rel=0.01), name
    assert (want["TDB1"] < 10e-6) if second else (want["TDB1"] > 200e-6)  # the two orbits are not alike


def test_keyphasor_pulses_once_per_revolution(rig):
    b = run(Simulator(rig, speed_hz=25.0, noise=False), 1.0)
    kp = b.channel("keyphasor")
    rising = np.count_nonzero((kp[1:] > 2.5) & (kp[:-1] < 2.5)) + int(kp[0] > 2.5)
    assert rising in (25, 26)  # 25 Hz for 1 s


@pytest.fixture(scope="module")
def rub28(rig):
    return shock_run(rig, 28.0, 0.0, duration_s=2.0, noise=False)


def test_halving_the_step_changes_the_rub_by_less_than_the_stated_error(rig, rub28):
    half = shock_run(rig, 28.0, 0.0, duration_s=2.0, noise=False, n_sub=2)
    r1 = np.hypot(rub28.block.channel("TDB1_x"), rub28.block.channel("TDB1_y"))[-10000:]
    r2 = np.hypot(half.block.channel("TDB1_x"), half.block.channel("TDB1_y"))[-10000:]
    # Stated error (CALIBRATION.md): < 1 % RMS of the TDB1 radius and of the mean contact force.
    assert np.sqrt(np.mean((r1 - r2) ** 2)) / np.sqrt(np.mean(r2**2)) < 0.01
    assert abs(rub28.steady_contact_force_n / half.steady_contact_force_n - 1) < 0.01


def test_fast_path_matches_converged_full_fe_reference_within_one_percent(rig, rub28):
    ref = shock_run(rig, 28.0, 0.0, duration_s=2.0, noise=False, cutoff_hz=None, n_sub=2)
    r1 = np.hypot(rub28.block.channel("TDB1_x"), rub28.block.channel("TDB1_y"))[-10000:]
    r2 = np.hypot(ref.block.channel("TDB1_x"), ref.block.channel("TDB1_y"))[-10000:]
    assert np.sqrt(np.mean((r1 - r2) ** 2)) / np.sqrt(np.mean(r2**2)) < 0.01  # within 1 % of the converged reference
    assert abs(rub28.steady_contact_force_n / ref.steady_contact_force_n - 1) < 0.01


def test_first_flexural_criticals_against_the_paper(rig):
    """paper §2.2: first forward flexural critical 25.3 Hz, backward 26.5 Hz. The model gives forward 24.23 Hz
    (−4.2 %) and backward 24.22 Hz (−8.6 %): the tolerances below are those deviations rounded up, no better.
    Its forward/backward split is 0.01 Hz against the paper's 1.2 Hz, with the backward critical below the
    forward one, as the disks' gyroscopic moments give on an isotropic support; the paper's backward critical
    above the forward needs something the model lacks (anisotropic or cross-coupled supports, say). So the
    split is pinned here as the model's, not the paper's."""
    cs = first_critical_speeds(rig, gravity=True)
    assert cs["backward_hz"] is not None
    assert abs(cs["forward_hz"] / 25.3 - 1) < 0.05
    assert abs(cs["backward_hz"] / 26.5 - 1) < 0.09
    assert 0.0 <= cs["forward_hz"] - cs["backward_hz"] < 0.05  # the paper: 26.5 − 25.3 = −1.2 Hz


def test_sweep_shows_a_bistable_band_containing_28_to_30_hz(rig):
    r = sweep_run(rig, 1.0)
    # paper §2.2/§3.3: contact-free below ~20 Hz and above ~35 Hz; bi-stable band 26–33 Hz (model)
    assert r.bistable_band_hz is not None
    lo, hi = r.bistable_band_hz
    assert lo <= 28.0 and hi >= 30.0
    assert 18.0 < r.contact_runup_hz[0] < 25.0 and r.contact_runup_hz[1] < 35.0
    assert r.contact_coastdown_hz[1] < 28.0
    # Run-up contact really is a rub at the clearance (paper Fig. 9a: radius ≈ 0.45 mm at TDB1).
    mid = (r.speed_up > 28.0) & (r.speed_up < 30.0)
    assert np.median(r.radius_up_m[mid]) == pytest.approx(rig.tdb("TDB1").clearance_m, rel=0.05)


PHASES = [0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0]


@pytest.fixture(scope="module")
def shock_table(rig):
    return {(sp, ph): shock_run(rig, sp, ph, duration_s=2.0, settle_s=1.6, seed=1)
            for sp in (28.0, 30.0, 35.0) for ph in PHASES}


@pytest.mark.parametrize("speed", [28.0, 30.0])
def test_shock_in_bistable_band_ends_in_persistent_forward_rub_for_all_8_phases(shock_table, speed):
    """paper §2.3 (Fig. 4a) and §3.3 (Fig. 10a–c): shock at 28/30 Hz → persistent forward synchronous rub."""
    for ph in PHASES:
        r = shock_table[(speed, ph)]
        assert r.shock_time_s is not None and r.shock_time_s >= 1.6 - 1e-9
        assert r.persistent_contact, (speed, ph, r.contact_fraction)
        b = r.block
        x, y = b.channel("TDB1_x")[-10000:], b.channel("TDB1_y")[-10000:]
        # Forward and synchronous: the contact point turns with the rotor (angular rate = +2π·speed).
        ang = np.unwrap(np.arctan2(y, x))
        whirl_hz = (ang[-1] - ang[0]) / (2 * np.pi) / (len(ang) / b.sample_rate_hz)
        assert whirl_hz == pytest.approx(speed, rel=0.02)


def test_shock_at_35_hz_ends_contact_free_for_all_8_phases(shock_table):
    """paper §2.3 (Fig. 4c) and §3.3 (Fig. 10d–f): at 35 Hz only transient contact."""
    for ph in PHASES:
        r = shock_table[(35.0, ph)]
        assert r.contact_fraction == 0.0, (ph, r.contact_fraction)
        assert 0.0 < r.contact_after_shock_s < 0.5  # the shock did make contact, briefly


def test_pssc_phasor_adds_synchronous_current():
    rig = set_e()  # plain PID: the PSSC phasor lands on the coil current as it is
    sim = Simulator(rig, gravity=False, unbalance=False, noise=False, speed_hz=30.0)
    sim.set_pssc([1.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0], True)
    b = run(sim, 0.02)
    ang = b.channel("angle")
    # First sample: the PID has seen nothing yet, so the current is exactly I_m·cos(φ + β).
    assert b.channel("AMB1_A")[0] == pytest.approx(np.cos(ang[0] + 0.5), abs=1e-12)
    sim.set_pssc([0.0] * 4, [0.0] * 4, False)
    assert sim.st[kn.PSSC_ON] == 0.0
