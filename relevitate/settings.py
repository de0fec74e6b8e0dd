"""Supervisor settings: the rig's `relevitation` section plus the supervisor's own chosen numbers, validated.

Every number the rig file gives (paper §4: r1, r2, n, ε, Δt; chosen there: current bound, β rate,
TTL) is taken from it; the rest are chosen here and say why. `Settings.from_rig(rig, **overrides)`
refuses an unknown override or an impossible value with a one-line error naming the key.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from bus import keys
from bus.registry import RELEVITATE

METHODS = ("occ", "smc_hold", "pssc", "smc", "pssc_step")  # every method relevitate.methods knows
MODES = ("auto", "advise", "off")


@dataclass(frozen=True)
class TdbLimits:
    name: str
    clearance_m: float
    plane: str  # the sensor plane nearest the TDB (its radius stands for the TDB's where no estimate exists)


@dataclass(frozen=True)
class Settings:
    # ---- from the rig file (relevitation.*)
    detect_radius_m: float            # r1 (paper §4.1)
    release_radius_m: float           # r2 (paper §4.1)
    window_samples: int               # n (paper §4.1)
    smc_epsilon_per_s: float          # ε (paper §4.2)
    pssc_max_current_a: float         # per-axis bound of the controller (rig, chosen)
    pssc_hold_s: float                # Δt (paper §4.1)
    pssc_phase_rate_rad_per_s: float  # β ramp (rig, chosen)
    command_ttl_s: float              # TTL of every command (rig, chosen)
    coil_current_limit_a: float       # amb.control_current_limit_a
    axis_names: tuple[str, ...]
    tdbs: tuple[TdbLimits, ...]
    tdb: str = "TDB1"                 # the TDB the supervisor releases (the bushing, paper §2.2)
    # ---- chosen here
    methods: tuple[str, ...] = ("occ", "smc_hold", "pssc")  # fall-back order: attempt k uses methods[min(k, len-1)]
    max_attempts: int = 3
    mode: str = "auto"
    issuer: str = RELEVITATE
    # PSSC amplitude as a share of the free-whirl current I_m. The paper uses I_m itself; on the
    # packaged rig that is 2.0-2.8 A, above the 2 A bound, and five times the current that cancels
    # the TDB orbit (rigmodel: 0.17-0.20 I_m), so no β releases the rub during compensation
    # (METHODS.md: 1.5 A never released it; 0.15-0.3 I_m released it at every shock phase).
    pssc_amplitude_scale: float = 0.2
    fade_s: float = 0.5               # fade of the compensation after the hold (METHODS.md: a step end re-contacts)
    fade_shape: str = "cosine"        # "cosine" (raised cosine: no kink at either end) or "linear"
    verify_s: float = 1.0             # contact-free after compensation ended before "recovered" (the judging second)
    settle_tolerance: float = 0.15    # 1X vector back within this share of the free-whirl radius of its baseline point
    baseline_s: float = 0.3           # normal-operation buffer of phasors (the paper's long buffer, ~8 whirl cycles)
    baseline_guard_s: float = 0.05    # newest part of that buffer dropped at contact (it holds the shock's onset)
    baseline_speed_tolerance_hz: float = 0.5
    # Time budgets per attempt, from activation to release (measured releases: OCC < 0.02 s,
    # SMC 0.19-0.20 s, PSSC 0.67-0.8 s from β = 0; a full β turn takes 2π/rate).
    occ_budget_s: float = 0.5
    smc_budget_s: float = 0.8
    pssc_budget_margin_s: float = 0.3  # after one full β turn
    worsen_margin_m: float = 20e-6    # abort when a TDB radius exceeds its clearance by this (≈2 kN on TDB1, 5x the steady rub)
    # Coil interlock: the share of samples with a control current at coil_limit_fraction of the limit, averaged
    # over coil_window_s, above coil_share_limit: abort (the coil is pinned, the bearing has lost authority).
    # Measured shares over 0.1 s: steady rub 0-3 %, the shock's aftermath up to 14 %, PSSC's search at
    # wrong β 20-41 %, SMC before release 16-32 %, SMC left on past release in bursts of 43-61 %. The
    # monitor's COIL_OVERLOAD alarm (5 %) is an alarm, not an interlock.
    coil_limit_fraction: float = 0.98
    coil_window_s: float = 0.1
    coil_share_limit: float = 0.5
    stale_after_s: float = 0.1        # no monitor status for this long (source time): refuse / stop
    ack_timeout_s: float = 0.1        # a command unanswered this long: the controller is not listening
    renew_fraction: float = 0.5       # renew a command once this share of its TTL has passed
    rearm_free_s: float = 1.0         # after a failure: contact-free this long re-arms the supervisor
    # After an abort on contact worsening or the coil limit, the fall-back waits (nothing commanded) until no
    # interlock holds, at most this long: the monitor ends a contact elsewhere over revolutions (measured: TDB3's,
    # spread by the paper's 2 A PSSC, 0.4 s after the cancel), the coil window is coil_window_s.
    fallback_wait_s: float = 1.0

    @classmethod
    def from_rig(cls, rig, **overrides) -> Settings:
        rel = rig.relevitation
        base = dict(
            detect_radius_m=rel.detect_radius_m, release_radius_m=rel.release_radius_m,
            window_samples=rel.window_samples, smc_epsilon_per_s=rel.smc_epsilon_per_s,
            pssc_max_current_a=rel.pssc_max_current_a, pssc_hold_s=rel.pssc_hold_s,
            pssc_phase_rate_rad_per_s=rel.pssc_phase_rate_rad_per_s, command_ttl_s=rel.command_ttl_s,
            coil_current_limit_a=rig.amb.control_current_limit_a, axis_names=tuple(rig.axis_names),
            tdbs=tuple(TdbLimits(t.name, t.clearance_m, _nearest_plane(rig, t.position_m)) for t in rig.tdbs))
        names = {f.name for f in dataclasses.fields(cls)}
        for k in overrides:
            if k not in names:
                raise ValueError(f"relevitate settings: unknown key {k!r}")
        base.update(overrides)
        if isinstance(base.get("methods"), str):
            base["methods"] = (base["methods"],)
        s = cls(**base)
        s.validate()
        return s

    def validate(self) -> None:
        def bad(key, why):
            raise ValueError(f"relevitate settings: {key}: {why}, got {getattr(self, key)!r}")

        for key in ("detect_radius_m", "release_radius_m", "smc_epsilon_per_s", "pssc_max_current_a", "command_ttl_s",
                    "pssc_phase_rate_rad_per_s", "coil_current_limit_a", "verify_s", "baseline_s", "occ_budget_s",
                    "smc_budget_s", "worsen_margin_m", "coil_window_s", "stale_after_s", "ack_timeout_s", "rearm_free_s",
                    "fallback_wait_s"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                bad(key, "must be a finite number > 0")
        for key in ("pssc_hold_s", "fade_s", "baseline_guard_s", "pssc_budget_margin_s"):
            v = getattr(self, key)
            if not (math.isfinite(v) and v >= 0):
                bad(key, "must be a finite number >= 0")
        if not 0 < self.pssc_amplitude_scale <= 1:
            bad("pssc_amplitude_scale", "must lie in (0, 1]")
        if not 0 < self.renew_fraction < 1:
            bad("renew_fraction", "must lie in (0, 1)")
        if not 0 < self.coil_limit_fraction <= 1:
            bad("coil_limit_fraction", "must lie in (0, 1]")
        if not 0 < self.coil_share_limit <= 1:
            bad("coil_share_limit", "must lie in (0, 1]")
        if self.window_samples < 1:
            bad("window_samples", "must be >= 1")
        if self.max_attempts < 1:
            bad("max_attempts", "must be >= 1")
        if not self.methods or any(m not in METHODS for m in self.methods):
            bad("methods", f"must be a non-empty sequence of {', '.join(METHODS)}")
        if self.fade_shape not in ("cosine", "linear"):
            bad("fade_shape", "must be cosine or linear")
        if self.mode not in MODES:
            bad("mode", f"must be one of {', '.join(MODES)}")
        if self.tdb not in {t.name for t in self.tdbs}:
            bad("tdb", f"must name one of the rig's TDBs ({', '.join(t.name for t in self.tdbs)})")
        try:
            keys.validate_name(self.issuer, "issuer")  # it names the command key, cmd/controller/<issuer>
        except ValueError as e:
            bad("issuer", str(e))

    def tdb_limits(self, name: str | None = None) -> TdbLimits:
        name = name or self.tdb
        return next(t for t in self.tdbs if t.name == name)

    def budget_s(self, method: str) -> float:
        if method in ("occ",):
            return self.occ_budget_s
        if method in ("smc", "smc_hold"):
            return self.smc_budget_s
        return 2 * math.pi / self.pssc_phase_rate_rad_per_s + self.pssc_budget_margin_s


def _nearest_plane(rig, z_m: float) -> str:
    return min(rig.sensors.planes, key=lambda p: abs(p.position_m - z_m)).name


def effective_radii(detect_radius_m: float, release_radius_m: float, clearance_m: float,
                    free_radius_m: float | None) -> tuple[float, float]:
    """(r1, r2) that separate this rotor's free whirl from rub, after the paper's own rule (§4.1).

    The paper's r1 sits just below the clearance and r2 "between r1 and the whirling radius in
    non-contact status". Where the rig's r1 is above the measured free whirl (the paper's rig:
    ≈200 µm against 290 µm) they are used as given. The packaged rig whirls at 420 µm at 28 Hz
    against a 450 µm clearance, above both, so the same rule is applied to its own numbers:
    r1 midway between the free whirl and the clearance, r2 midway between the free whirl and r1
    (28 Hz: 435 and 428 µm; the rub sits at 453 µm).
    """
    if free_radius_m is None or not math.isfinite(free_radius_m) or free_radius_m < release_radius_m:
        return detect_radius_m, release_radius_m
    r1 = 0.5 * (free_radius_m + clearance_m)
    return r1, 0.5 * (free_radius_m + r1)
