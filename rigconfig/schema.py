"""The rig file's schema: strict, frozen pydantic models, one per YAML section, with every physical rule.

Field names carry their SI unit; the YAML uses exactly these names. Strict means a number is a
number (no "2.0" strings, no true for 1), an integer is an integer, unknown keys are errors. Rules
within one section are validators of that section's model; rules across sections (positions on the
shaft, TDB clearance against the AMB air gap, unique names, the model's TDB layout) are `Rig`'s.
A rule raises `rule(key, problem)`, which rigconfig.loader turns into "FILE: dotted.key: problem".
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, PrivateAttr, field_validator, model_validator
from pydantic_core import PydanticCustomError

from bus.keys import validate_name

SCHEMA_VERSION = 1

# The compiled model's contact rows are TDB1..TDB3 in this order (sim_rig.model ROW_TDB, one x/y pair
# each); TDB1 is the bearing the analysis, the scenarios and the plots name (rigmodel.analytic
# steady_rub(tdb="TDB1"), sim_rig.scenarios' "TDB1_fn", rigmodel.critical's tdbs[0]). The kernel applies
# the same contact law to every kind, so `kind` is descriptive and not part of this rule.
MODEL_TDB_NAMES = ("TDB1", "TDB2", "TDB3")
# Dense eigenproblems of the FE model grow as n³: whirl_modes took 0.5 s at the paper's 15 elements and
# 42 s at 400 (two shared cores), the critical-speed search calls it on a grid. 200 is 13x the paper's mesh.
MAX_ELEMENTS = 200
MAX_DISKS = 64

# Attribute docstrings become the JSON Schema's descriptions; a key's title is the key itself.
_CONFIG = ConfigDict(strict=True, extra="forbid", frozen=True, allow_inf_nan=False, use_attribute_docstrings=True,
                     field_title_generator=lambda name, _info: name)


def rule(key: str, problem: str) -> PydanticCustomError:
    """A broken rule at `key` (relative to the model that checks it), as pydantic's error type `rig_rule`."""
    return PydanticCustomError("rig_rule", "{problem}", {"key": key, "problem": problem})


def _as_tuple(n: int | None = None, problem: str = "expected a list of {n} items, got {got}", *, lo: int = 0,
              hi: int | None = None):
    """YAML lists become tuples (strict mode takes only tuples); a length other than n (or outside lo..hi)
    is an error before any item is looked at."""
    lo, hi = (n, n) if n is not None else (lo, hi)

    def convert(v: Any):
        if isinstance(v, list):
            v = tuple(v)
        if isinstance(v, tuple) and not (lo <= len(v) and (hi is None or len(v) <= hi)):
            raise PydanticCustomError("list_length", problem, {"n": n, "lo": lo, "hi": hi, "got": len(v)})
        return v

    return BeforeValidator(convert)


Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]


class _Section(BaseModel):
    model_config = _CONFIG

    def model_copy(self, *, update: dict[str, Any] | None = None, deep: bool = False):
        """pydantic's copy (no validation, as dataclasses.replace was), but an unknown name is a TypeError
        instead of a silent extra attribute."""
        unknown = sorted(set(update or ()) - set(type(self).model_fields))
        if unknown:
            raise TypeError(f"{type(self).__name__} has no field {unknown[0]!r}")
        return super().model_copy(update=update, deep=deep)


class Shaft(_Section):
    length_m: Pos
    outer_diameter_m: Pos
    inner_diameter_m: NonNeg
    youngs_modulus_pa: Pos
    poisson_ratio: Annotated[float, Field(ge=0, lt=0.5)]
    density_kg_m3: Pos
    n_elements: Annotated[int, Field(ge=1, json_schema_extra={"maximum": MAX_ELEMENTS}, description=(
        f"Beam elements (the mesher adds nodes at components); at most {MAX_ELEMENTS}, what the FE model solves "
        "in reasonable time (the paper uses 15)."))]
    damping_alpha_per_s: NonNeg
    """Rayleigh damping C = alpha*M + beta*K (structural damping of the free shaft)."""
    damping_beta_s: NonNeg

    @field_validator("n_elements")
    @classmethod
    def _bounded_mesh(cls, v: int) -> int:
        if v > MAX_ELEMENTS:
            raise PydanticCustomError(
                "mesh_size", "must be <= {max} (the FE model's dense eigenproblems grow as n³; the paper uses 15), got {got}",
                {"max": MAX_ELEMENTS, "got": v})
        return v

    @model_validator(mode="after")
    def _bore(self):
        if not self.inner_diameter_m < self.outer_diameter_m:
            raise rule("inner_diameter_m", f"must be in [0, outer_diameter_m), got {self.inner_diameter_m}")
        return self


class Unbalance(_Section):
    amount_kg_m: NonNeg
    phase_rad: float


class Disk(_Section):
    name: str
    position_m: float
    mass_kg: Pos
    radius_m: Pos
    width_m: Pos
    unbalance: Unbalance | None = None


class AmbBearing(_Section):
    name: str
    position_m: float
    kp_scale: Pos = 1.0
    """Multiplier on the controller's Kp for both axes of this AMB (mode shape); 1.0 runs the common gains."""
    kd_scale: NonNeg = 1.0
    """Multiplier on the controller's Kd for both axes of this AMB."""


class Amb(_Section):
    bias_current_a: Pos
    negative_stiffness_n_per_m: Pos
    current_gain_n_per_a: Pos
    peak_force_n: Pos
    air_gap_m: Pos
    control_current_limit_a: Pos
    axis_angles_deg: Annotated[tuple[float, float], _as_tuple(2)]
    """Directions of the two control axes of each bearing, degrees from vertical (x horizontal, y up)."""
    bearings: Annotated[tuple[AmbBearing, ...], _as_tuple(2, "this build models two radial AMBs, got {got}"),
                        Field(json_schema_extra={"minItems": 2, "maxItems": 2})]

    @model_validator(mode="after")
    def _rules(self):
        if self.control_current_limit_a > self.bias_current_a:
            raise rule("control_current_limit_a", "must not exceed the bias current (a coil current cannot reverse)")
        if abs(abs(self.axis_angles_deg[0] - self.axis_angles_deg[1]) - 90.0) > 1e-9:
            raise rule("axis_angles_deg", "the two control axes must be perpendicular")
        return self


class Controller(_Section):
    sample_rate_hz: Pos
    kp_a_per_m: Pos
    ki_a_per_m_s: NonNeg
    kd_a_s_per_m: NonNeg
    derivative_filter_hz: Pos
    preload_integrators: bool
    """Integrators start at the current that carries the static weight (the controller's own state after
    lift-off), so a simulation does not begin with a drop."""
    operating_point_compensation: bool = False
    """Gain scheduling at the static operating point (rigmodel.amb.operating_point_compensation): each axis's
    PID output scaled by k_i(bias)/k_i(I_static), plus a position-proportional current cancelling
    k_x(I_static) - k_x(bias), so the gravity-point loop equals the bias-point loop. Off: the plain PID."""
    force_linearisation: bool = False
    """Exact force linearisation (rigmodel.amb.linearised_current): per axis and sample the coil current is
    solved from Eq. 2 so that the magnet delivers the bias-point linear force k_x·γ + k_i·u, clipped at the
    current limit. Excludes operating_point_compensation (it does the same job exactly)."""

    @model_validator(mode="after")
    def _rules(self):
        if self.force_linearisation and self.operating_point_compensation:
            raise rule("force_linearisation",
                       "excludes operating_point_compensation (choose one way to reach the bias-point loop)")
        if self.derivative_filter_hz >= self.sample_rate_hz / 2:
            raise rule("derivative_filter_hz", "must be below the Nyquist frequency")
        return self


class Tdb(_Section):
    name: str
    kind: Literal["bushing", "rolling"]
    position_m: float
    clearance_m: Pos
    contact_stiffness_n_per_m: Pos
    contact_damping_n_s_per_m: NonNeg
    friction_coefficient: Annotated[float, Field(ge=0, lt=1)]
    friction_velocity_tolerance_m_per_s: Pos
    force_exponent: Pos
    """Exponent of the empirical force/deflection law f = k * delta**n (paper Fig. 7b); 1.0 is linear."""


class Probe(_Section):
    name: str
    angle_deg: float
    """From vertical, positive towards +x."""


class SensorPlane(_Section):
    name: str
    position_m: float
    probes: Annotated[tuple[Probe, Probe], _as_tuple(2)]

    @model_validator(mode="after")
    def _perpendicular(self):
        a0, a1 = (pr.angle_deg for pr in self.probes)
        if abs(abs(a0 - a1) - 90.0) > 1e-9:
            raise rule("probes", "the two probes of a plane must be perpendicular")
        return self


class Sensors(_Section):
    """Eddy-current probes: volts = offset_v + sensitivity_v_per_m * (displacement along the probe axis)."""

    sensitivity_v_per_m: Pos
    offset_v: float
    range_v: Annotated[tuple[float, float], _as_tuple(2)]
    noise_v_rms: NonNeg
    planes: Annotated[tuple[SensorPlane, ...], _as_tuple(4, "expected 4 measurement planes (8 probes), got {got}"),
                      Field(json_schema_extra={"minItems": 4, "maxItems": 4})]

    @model_validator(mode="after")
    def _offset_in_range(self):
        lo, hi = self.range_v
        if not lo < self.offset_v < hi:
            raise rule("offset_v", f"must lie inside range_v [{lo}, {hi}]")
        return self


class Shock(_Section):
    amplitude_a: NonNeg
    duration_s: Pos


class Speed(_Section):
    max_hz: Pos
    max_ramp_hz_per_s: Pos


class Relevitation(_Section):
    detect_radius_m: float
    """r1"""
    release_radius_m: Pos
    """r2"""
    window_samples: Annotated[int, Field(ge=1)]
    """n"""
    smc_epsilon_per_s: Pos
    pssc_max_current_a: Pos
    pssc_hold_s: Pos
    pssc_phase_rate_rad_per_s: Pos
    command_ttl_s: Pos
    max_command_ttl_s: Pos

    @model_validator(mode="after")
    def _rules(self):
        if not self.release_radius_m < self.detect_radius_m:
            raise rule("release_radius_m", "r2 must be below r1 (detect_radius_m)")
        if self.command_ttl_s > self.max_command_ttl_s:
            raise rule("command_ttl_s", "must not exceed max_command_ttl_s")
        return self


Fraction = Annotated[float, Field(gt=0, lt=1)]
Seconds = NonNeg
Turns = Annotated[int, Field(ge=1)]


class Monitor(_Section):
    """The condition monitor's settings (monitor.settings.MonitorSettings, one key per field). Optional: a rig
    file without this section, or without a key of it, runs these defaults. Lengths are fractions of the
    bearing's clearance (tdbs[].clearance_m; per sensor plane the clearance of the nearest TDB, Cmin), so the
    numbers carry over to a rig with other clearances; times are seconds of source time; turns are shaft
    revolutions (synchronous whirl: one whirl cycle per revolution). The detection window is
    relevitation.window_samples (the paper's n). How the contact thresholds follow from the rig model and these
    fractions: monitor/contact.py."""

    # ---- speed range
    min_speed_hz: Pos = 1.0
    """Below this speed no 1X analysis (a revolution lasts > 1 s) and no keyphasor fault."""

    # ---- keyphasor
    keyphasor_high_v: float = 3.5
    """Schmitt-trigger upper threshold on the keyphasor pulse (a 0/5 V pulse: TTL-like levels); the edge is
    timed at the mean of the two thresholds."""
    keyphasor_low_v: float = 1.5
    """Schmitt-trigger lower threshold; below keyphasor_high_v."""
    keyphasor_tolerance: Annotated[float, Field(gt=0, lt=0.5)] = 0.25
    """A pulse interval is one turn within ±this of the expected period; shorter: a doubled pulse (rejected);
    k turns ± this: k − 1 missing pulses (filled in)."""
    keyphasor_lost_turns: Annotated[float, Field(gt=1)] = 3.5
    """No pulse for this many expected periods: keyphasor lost, the speed channel gives the angle."""
    keyphasor_fault_anomalies: Turns = 3
    """KEYPHASOR_FAULT when this many rejected or missing pulses fall within keyphasor_fault_window_turns."""
    keyphasor_fault_window_turns: Turns = 20
    keyphasor_ok_turns: Turns = 20
    """KEYPHASOR_OK after this many clean turns."""
    speed_average_turns: Turns = 8
    """Turns averaged for the speed that selects the model's thresholds."""
    keyphasor_offset_rad: float = 0.0
    """Angle from the keyphasor mark to the rig model's unbalance reference; the commissioning baseline learns
    what this leaves."""

    # ---- contact thresholds (monitor.contact): E the model's free-whirl 1X point at the TDB, D its distance to
    # the nearest rub root on the clearance circle c (c − |E| without a root), at the running speed
    uv_detect_fraction: Fraction = 0.5
    """Contact evidence when the 1X point is farther than this × D from E."""
    uv_release_fraction: Fraction = 0.5
    """Released when it is back within this × the detect distance (below 1: the release threshold lies below
    the detection threshold)."""
    near_clearance_fraction: Annotated[float, Field(gt=0, lt=0.5)] = 0.05
    """(u, v) evidence needs the turn's largest TDB radius ≥ (1 − this) × c (the rotor reached the bushing)."""
    min_uv_separation_fraction: Fraction = 0.02
    """The (u, v) criterion is armed when its detect distance is ≥ this × c."""
    min_radius_separation_fraction: Fraction = 0.15
    """The radius criterion (the paper's r1/r2) is armed when c − |E| ≥ this × c."""
    radius_detect_fraction: Fraction = 0.75
    """r1 = |E| + this × (c − |E|) ("slightly less than the clearance", paper §4.1); the release radius
    r2 = (r1 + |E|)/2 lies below r1 ("a middle value between r1 and the whirling radius", §4.1)."""

    # ---- contact state machine
    contact_confirm_turns: Turns = 2
    """CONTACT_START after evidence in this many consecutive turns..."""
    sensor_fault_hold_s: Seconds = 0.06
    """...and no sensor fault within this time after the first of them (daq flags a stuck probe after 50 ms)."""
    persistent_cycles: Turns = 4
    """PERSISTENT_CONTACT_ALARM after this many consecutive whirl cycles on the clearance circle, off E,
    forward, synchronous and smooth."""
    circle_tolerance_fraction: Fraction = 0.05
    """On the circle: | |P| − c | ≤ this × c."""
    sync_tolerance_deg: Annotated[float, Field(gt=0, lt=180)] = 10.0
    """Synchronous: the 1X phase moved ≤ this in the turn."""
    forward_ratio_min: Annotated[float, Field(gt=0, le=1)] = 0.8
    """Forward: the forward share of the 1X whirl ≥ this."""
    ripple_tolerance_fraction: Fraction = 0.05
    """Smooth: the turn's radius ripple ≤ this × c; above it for bounce_revolutions turns: BOUNCING."""
    release_s: Seconds = 0.3
    """CONTACT_END after the evidence stays below the release thresholds this long."""
    bounce_revolutions: Turns = 2
    backward_revolutions: Turns = 4
    """BACKWARD_WHIRL after this many turns with the backward share of the full spectrum above backward_share_min."""
    backward_share_min: Annotated[float, Field(ge=0.5, lt=1)] = 0.6
    """Backward whirl: the backward components dominate (≥ 0.5)."""

    # ---- commissioning baseline (a complex gain on E learnt from free whirl)
    baseline_min_revolutions: Turns = 20
    baseline_weight: Annotated[float, Field(gt=0, le=1)] = 0.05
    """Exponential average weight (0.05: ~20 turns)."""
    baseline_steady_fraction: Fraction = 0.01
    """A turn is steady when the 1X point moved ≤ this × c since the last one."""

    # ---- machinery protection (monitor.alarms)
    zone_fractions: Annotated[tuple[Pos, Pos, Pos], _as_tuple(3)] = (0.3, 0.4, 0.5)
    """Zone boundaries A/B, B/C, C/D of the displacement as fractions of Cmin, increasing (after ISO 14839-2's
    zones A–D; the standard's own numbers are not checked here, see monitor/README.md)."""
    alert_fraction: Pos = 0.95
    """Alert level on the mean radius and the 1X amplitude, × Cmin; below danger_fraction."""
    danger_fraction: Pos = 1.0
    """Danger level, × Cmin."""
    alarm_hysteresis: Annotated[float, Field(ge=0, lt=0.5)] = 0.05
    """A level clears below (1 − this) × level."""
    alert_delay_s: Seconds = 1.0
    """A level must hold this long to alarm (API 670-style time delay)."""
    danger_delay_s: Seconds = 0.5
    zone_delay_s: Seconds = 1.0
    clear_delay_s: Seconds = 1.0
    coil_overload_fraction: Annotated[float, Field(gt=0, le=1)] = 0.98
    """Coil overload: |control current| ≥ this × amb.control_current_limit_a ..."""
    coil_overload_share: Annotated[float, Field(gt=0, le=1)] = 0.05
    """... in more than this share of the detection window ..."""
    coil_overload_delay_s: Seconds = 0.1
    """... for this long."""
    overspeed_fraction: Annotated[float, Field(ge=1)] = 1.02
    """Over-speed above this × speed.max_hz ..."""
    overspeed_delay_s: Seconds = 0.1
    """... for this long."""
    startup_inhibit_s: Seconds = 1.0
    """No alarm and no contact detection for this long after the first frame."""

    # ---- advisory, records, node
    bistable_dwell_s: Seconds = 5.0
    """BISTABLE_RISK after this long inside a bi-stable band of the model's steady-rub map."""
    runup_bin_hz: Pos = 0.25
    """Resolution of the run-up/coast-down (Bode/polar) record."""
    stale_after_s: Pos = 0.5
    """STALE_INPUT after this long without frames (the node's clock)."""
    incident_pre_s: Seconds = 2.0
    """An incident file (ambguard monitor --incident-dir) holds this long before its contact event ..."""
    incident_post_s: Seconds = 3.0
    """... and this long after it."""

    @model_validator(mode="after")
    def _rules(self):
        if not self.keyphasor_low_v < self.keyphasor_high_v:
            raise rule("keyphasor_low_v", f"must be below keyphasor_high_v ({self.keyphasor_high_v}), got {self.keyphasor_low_v}")
        if not self.keyphasor_lost_turns > 1 + self.keyphasor_tolerance:
            raise rule("keyphasor_lost_turns", f"must exceed 1 + keyphasor_tolerance ({1 + self.keyphasor_tolerance:g}), "
                                               f"got {self.keyphasor_lost_turns}")
        if self.keyphasor_fault_anomalies > self.keyphasor_fault_window_turns:
            raise rule("keyphasor_fault_anomalies", f"must not exceed keyphasor_fault_window_turns "
                       f"({self.keyphasor_fault_window_turns}), got {self.keyphasor_fault_anomalies}")
        z = self.zone_fractions
        if not z[0] < z[1] < z[2]:
            raise rule("zone_fractions", f"the zone boundaries A/B < B/C < C/D must increase, got {list(z)}")
        if not self.alert_fraction < self.danger_fraction:
            raise rule("alert_fraction", f"the alert level must be below danger_fraction ({self.danger_fraction}), "
                                         f"got {self.alert_fraction}")
        return self


def tdb_layout_problem(names: tuple[str, ...]) -> tuple[str, str] | None:
    """The model's TDB layout rule (MODEL_TDB_NAMES): None, or (key relative to the rig, problem)."""
    why = f"this build models the touchdown bearings {', '.join(MODEL_TDB_NAMES)} in that order (the simulator's contact rows)"
    if len(names) != len(MODEL_TDB_NAMES):
        return "tdbs", f"{why}, got {len(names)}: {', '.join(names) or 'none'}"
    for i, (got, name) in enumerate(zip(names, MODEL_TDB_NAMES, strict=True)):
        if got != name:
            return f"tdbs[{i}].name", f"must be {name!r}, got {got!r}: {why}"
    return None


class Rig(_Section):
    """One rig: the YAML file's top level. Compared, hashed and dumped without where it came from."""

    schema_version: Annotated[int, Field(json_schema_extra={"const": SCHEMA_VERSION})]
    rig_id: str
    """The rig's key-expression chunk on the bus (bus.keys.validate_name)."""
    kind: Literal["simulated", "real"]
    description: str
    gravity_m_per_s2: NonNeg
    tdb_centres_on_static_equilibrium: bool
    """Place the TDB centres on the levitated static equilibrium (the sag), as a real rig is aligned."""
    shaft: Shaft
    disks: Annotated[tuple[Disk, ...], _as_tuple(problem="expected {lo} to {hi} disks, got {got}", lo=1, hi=MAX_DISKS),
                     Field(json_schema_extra={"minItems": 1, "maxItems": MAX_DISKS})]
    amb: Amb
    controller: Controller
    tdbs: Annotated[tuple[Tdb, ...], _as_tuple(), Field(
        json_schema_extra={"minItems": len(MODEL_TDB_NAMES), "maxItems": len(MODEL_TDB_NAMES)},
        description=f"Exactly {', '.join(MODEL_TDB_NAMES)}, in that order (the simulator's contact rows).")]
    sensors: Sensors
    shock: Shock
    speed: Speed
    relevitation: Relevitation
    monitor: Monitor = Monitor()
    """The condition monitor's settings; optional, every key defaults (see the section's keys)."""

    _source_file: str = PrivateAttr("<memory>")
    # The YAML exactly as it was loaded: what recordings embed (the file may change afterwards).
    _source_text: str = PrivateAttr("")

    @property
    def source_file(self) -> str:
        return self._source_file

    @property
    def source_text(self) -> str:
        return self._source_text

    def __eq__(self, other: object) -> bool:
        # Fields only: where a rig was read from does not make it another rig.
        if not isinstance(other, Rig):
            return NotImplemented
        return self.__dict__ == other.__dict__

    def model_copy(self, *, update: dict[str, Any] | None = None, deep: bool = False):
        """A copy; a changed copy no longer is what its source text says, so it forgets that text (rig_text
        then dumps the copy's own values)."""
        copied = super().model_copy(update=update, deep=deep)
        if update:
            copied._source_text = ""
        return copied

    @field_validator("schema_version")
    @classmethod
    def _version(cls, v: int) -> int:
        if v != SCHEMA_VERSION:
            raise PydanticCustomError("schema_version", "unsupported version {v} (this build reads {want})",
                                      {"v": v, "want": SCHEMA_VERSION})
        return v

    @field_validator("rig_id")
    @classmethod
    def _bus_key_chunk(cls, v: str) -> str:
        try:
            return validate_name(v)  # the bus's rule, so the config refuses exactly what the bus refuses
        except ValueError as exc:
            raise PydanticCustomError("rig_id", "must be a bus key-expression chunk: {why}", {"why": str(exc)}) from None

    @model_validator(mode="after")
    def _across_sections(self):
        L = self.shaft.length_m
        names: set[str] = set()

        def on_shaft(key: str, z: float):
            if not 0 <= z <= L:
                raise rule(key, f"position {z} m is outside the shaft [0, {L}] m")

        def unique(key: str, name: str):
            if name in names:
                raise rule(key, f"duplicate component name {name!r}")
            names.add(name)

        for i, d in enumerate(self.disks):
            unique(f"disks[{i}].name", d.name)
            on_shaft(f"disks[{i}].position_m", d.position_m)
            if d.radius_m <= self.shaft.outer_diameter_m / 2:
                raise rule(f"disks[{i}].radius_m", "a disk must be larger than the shaft")
        for i, b in enumerate(self.amb.bearings):
            unique(f"amb.bearings[{i}].name", b.name)
            on_shaft(f"amb.bearings[{i}].position_m", b.position_m)
        for i, t in enumerate(self.tdbs):
            unique(f"tdbs[{i}].name", t.name)
            on_shaft(f"tdbs[{i}].position_m", t.position_m)
            if t.clearance_m >= self.amb.air_gap_m:
                raise rule(f"tdbs[{i}].clearance_m", "must be smaller than the AMB air gap, or the rotor hits the laminations")
        layout = tdb_layout_problem(tuple(t.name for t in self.tdbs))
        if layout:
            raise rule(*layout)
        for i, p in enumerate(self.sensors.planes):
            unique(f"sensors.planes[{i}].name", p.name)
            on_shaft(f"sensors.planes[{i}].position_m", p.position_m)
            for j, pr in enumerate(p.probes):
                unique(f"sensors.planes[{i}].probes[{j}].name", pr.name)
        if self.relevitation.pssc_max_current_a > self.amb.control_current_limit_a:
            raise rule("relevitation.pssc_max_current_a", "must not exceed amb.control_current_limit_a")
        if not self.monitor.min_speed_hz < self.speed.max_hz:
            raise rule("monitor.min_speed_hz",
                       f"must be below speed.max_hz ({self.speed.max_hz}), got {self.monitor.min_speed_hz}")
        return self

    # Convenience look-ups used across services.
    def tdb(self, name: str) -> Tdb:
        for t in self.tdbs:
            if t.name == name:
                return t
        raise KeyError(name)

    def plane(self, name: str) -> SensorPlane:
        for p in self.sensors.planes:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def probe_names(self) -> tuple[str, ...]:
        return tuple(pr.name for pl in self.sensors.planes for pr in pl.probes)

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(f"{b.name}_{ax}" for b in self.amb.bearings for ax in ("A", "B"))
