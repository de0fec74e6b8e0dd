"""The paper's two experiments as pure functions on the simulator: run-up/coast-down sweep (§2.2, §3.3) and shock (§2.3).

Contact at TDB1 means a positive penetration (f_n > 0) in a sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim_rig.simulator import SimBlock, Simulator, run

# Default sweep ramp: slow enough to be quasi-steady. Near the top of the bi-stable band the run-up rub
# ends in a saddle-node, whose passage lags by about 0.5·(ramp/(Hz/s))^(2/3) Hz on the paper rig
# (1 Hz/s: 0.5 Hz; 0.1 Hz/s: 0.1 Hz; sim_rig/CALIBRATION.md).
DEFAULT_SWEEP_RAMP_HZ_PER_S = 0.1


@dataclass
class ShockResult:
    speed_hz: float
    shock_phase_deg: float
    shock_time_s: float | None
    contact_fraction: float  # share of the last second's samples with TDB1 in contact
    persistent_contact: bool  # contact_fraction ≥ 0.9
    steady_contact_force_n: float  # mean TDB1 normal force over the last second
    contact_after_shock_s: float  # how long contact lasted after the shock if it ended, else the run
    block: SimBlock

    def summary(self) -> dict:
        return {"speed_hz": self.speed_hz, "shock_phase_deg": self.shock_phase_deg,
                "shock_time_s": self.shock_time_s, "contact_fraction": self.contact_fraction,
                "persistent_contact": self.persistent_contact,
                "steady_contact_force_n": self.steady_contact_force_n,
                "contact_after_shock_s": self.contact_after_shock_s}


def shock_run(rig, speed_hz: float, shock_phase_deg: float = 0.0, duration_s: float = 2.0, settle_s: float = 1.6,
              seed: int = 0, progress=None, **sim_kw) -> ShockResult:
    """Contact-free whirl at constant speed (unbalance ramped in over the first second), the shock at the
    first keyphasor-relative phase after `settle_s`, then `duration_s` seconds; the last second is judged."""
    sim = Simulator(rig, seed=seed, speed_hz=speed_hz, **sim_kw)
    sim.trigger_shock(shock_phase_deg, at_time_s=settle_s)
    b = run(sim, settle_s + duration_s, progress=progress)
    fs = b.sample_rate_hz
    fn = b.channel("TDB1_fn")
    last = fn[-int(round(fs)):]
    frac = float(np.mean(last > 0))
    t_sh = sim.shock_time_s
    i0 = int(round((t_sh or settle_s) * fs))
    after = np.nonzero(fn[i0:] > 0)[0]
    dur = float((after[-1] + 1) / fs) if after.size else 0.0
    return ShockResult(speed_hz, shock_phase_deg, t_sh, frac, frac >= 0.9, float(last.mean()), dur, b)


@dataclass
class SweepResult:
    ramp_hz_per_s: float
    contact_runup_hz: list | None
    contact_coastdown_hz: list | None
    bistable_band_hz: list | None
    speed_up: np.ndarray
    radius_up_m: np.ndarray
    radius_s12_up_m: np.ndarray
    contact_up: np.ndarray
    speed_down: np.ndarray
    radius_down_m: np.ndarray
    radius_s12_down_m: np.ndarray
    contact_down: np.ndarray

    def summary(self) -> dict:
        return {"ramp_hz_per_s": self.ramp_hz_per_s, "contact_runup_hz": self.contact_runup_hz,
                "contact_coastdown_hz": self.contact_coastdown_hz, "bistable_band_hz": self.bistable_band_hz}


def _span(speed, contact):
    if not contact.any():
        return None
    s = speed[contact]
    return [round(float(s.min()), 2), round(float(s.max()), 2)]


def sweep_run(rig, ramp_hz_per_s: float = DEFAULT_SWEEP_RAMP_HZ_PER_S, start_hz: float = 0.0, top_hz: float = 40.0, seed: int = 0,
              bin_hz: float = 0.1, progress=None, **sim_kw) -> SweepResult:
    """Run-up start→top at the ramp, then coast-down top→start at the same rate (paper §2.2, §3.3)."""
    sim = Simulator(rig, seed=seed, speed_hz=start_hz, **sim_kw)
    # The unbalance ramps in over the first second at the start speed before the run-up begins.
    settle = 1.0
    leg = (top_hz - start_hz) / ramp_hz_per_s
    total = 2 * settle + 2 * leg

    def prog(share, base, part):
        if progress:
            progress(base + share * part)

    pre = run(sim, settle, progress=lambda x: prog(x, 0.0, settle / total))
    del pre
    sim.set_speed(top_hz, ramp_hz_per_s)
    up = run(sim, leg + settle, progress=lambda x: prog(x, settle / total, (leg + settle) / total))
    sim.set_speed(start_hz, ramp_hz_per_s)
    down = run(sim, leg, progress=lambda x: prog(x, (leg + 2 * settle) / total, leg / total))

    def legdata(b):
        sp = b.channel("speed")
        r = np.hypot(b.channel("TDB1_x"), b.channel("TDB1_y"))
        r12 = np.hypot(b.channel("S1S2_x"), b.channel("S1S2_y"))
        c = b.channel("TDB1_fn") > 0
        return sp, r, r12, c

    su, ru, r12u, cu = legdata(up)
    sd, rd, r12d, cd = legdata(down)
    bins = np.arange(start_hz, top_hz + bin_hz, bin_hz)
    iu = np.clip(np.digitize(su, bins) - 1, 0, len(bins) - 1)
    idn = np.clip(np.digitize(sd, bins) - 1, 0, len(bins) - 1)
    cu_b = np.zeros(len(bins), bool)
    cd_b = np.zeros(len(bins), bool)
    np.logical_or.at(cu_b, iu, cu)
    np.logical_or.at(cd_b, idn, cd)
    bist = cu_b & ~cd_b
    band = None
    if bist.any():
        # The longest contiguous run of bi-stable bins.
        best, cur_start, best_rng = 0, None, None
        for i, v in enumerate(np.append(bist, False)):
            if v and cur_start is None:
                cur_start = i
            if not v and cur_start is not None:
                if i - cur_start > best:
                    best, best_rng = i - cur_start, (cur_start, i - 1)
                cur_start = None
        band = [round(float(bins[best_rng[0]]), 2), round(float(bins[best_rng[1]] + bin_hz), 2)]
    return SweepResult(ramp_hz_per_s, _span(su, cu), _span(sd, cd), band, su, ru, r12u, cu, sd, rd, r12d, cd)
