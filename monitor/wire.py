"""The monitor's data on the bus: FrameBlock -> FrameInput in, StatusSnapshot -> MonitorStatus and
MonitorEvent -> Event out, one to one (bus/README.md, "Monitor status and events"). Pure.

The bus carries only finite doubles: a PlaneState number the core does not know (NaN) goes as 0
with the plane's `valid` false, an event without a number as value 0 and an empty unit.
"""

from __future__ import annotations

import math

from bus import ambguard_pb2 as pb
from bus import codec
from monitor import api
from monitor.frames import from_frame_block as frame_input  # noqa: F401 - FrameBlock -> FrameInput, the core's own

PRODUCER = "monitor"

SEVERITIES = {"DEBUG": pb.SEVERITY_DEBUG, "INFO": pb.SEVERITY_INFO, "WARNING": pb.SEVERITY_WARNING,
              "ERROR": pb.SEVERITY_ERROR, "CRITICAL": pb.SEVERITY_CRITICAL}
EVENT_KINDS = {k: pb.EventKind.Value(f"EVENT_KIND_{k}") for k in api.EVENT_KINDS}
KIND_NAMES = {v: k for k, v in EVENT_KINDS.items()}
CONTACT_EVENT_KINDS = frozenset({"CONTACT_START", "PERSISTENT_CONTACT_ALARM"})  # daq.recording.CONTACT_KINDS

_PLANE_DOUBLES = ("radius_m", "mean_radius_m", "amp_1x_m", "phase_1x_rad", "amp_2x_m", "phase_2x_rad", "u_m",
                  "v_m", "forward_ratio")
# What the contact decision compares: absent on the bus where it does not apply (NaN inside).
_PLANE_OPTIONAL = ("backward_share", "clearance_m", "free_u_m", "free_v_m", "distance_m", "detect_distance_m",
                   "detect_radius_m", "release_radius_m")
_KEYPHASOR_COUNTS = ("edges", "doubled", "missing", "irregular", "lost")
_SPEED_SOURCES = {"keyphasor": pb.SPEED_SOURCE_KEYPHASOR, "speed_channel": pb.SPEED_SOURCE_SPEED_CHANNEL}
_PLANE_KINDS = {"sensor": pb.PLANE_KIND_SENSOR, "tdb": pb.PLANE_KIND_TDB}


def _enum(table: dict, value: str, what: str) -> int:
    try:
        return table[value]
    except KeyError:
        raise ValueError(f"monitor {what} {value!r} has no bus value (known: {', '.join(map(str, table))})") from None


def _value(enum, table: dict, prefix: str, name: str) -> int:
    """`enum.Value(prefix + name)`, looked up in `table` (name -> number) first."""
    v = table.get(name)
    return enum.Value(prefix + name) if v is None else v  # an unknown name: the enum's own error


_CONTACTS = {n.removeprefix("CONTACT_STATE_"): v for n, v in pb.ContactState.items()}
_MODES = {n.removeprefix("CONTACT_MODE_"): v for n, v in pb.ContactMode.items()}
_ZONES = {n.removeprefix("ISO_ZONE_"): v for n, v in pb.IsoZone.items()}


def _plane_fields(p: api.PlaneState) -> dict:
    """A PlaneStatus's fields as keyword arguments: the message is built in one call (or added to its
    status's list in place) rather than field by field, the same fields set to the same values."""
    kw = {"plane": p.plane, "kind": _enum(_PLANE_KINDS, p.kind, "plane kind"),
          "contact": _value(pb.ContactState, _CONTACTS, "CONTACT_STATE_", p.contact),
          "mode": _value(pb.ContactMode, _MODES, "CONTACT_MODE_", p.mode.upper()),
          "zone": _value(pb.IsoZone, _ZONES, "ISO_ZONE_", p.zone),
          "sensor_fault": bool(p.sensor_fault), "armed": bool(p.armed)}
    valid = True
    isfinite = math.isfinite
    for name in _PLANE_DOUBLES:
        v = float(getattr(p, name))
        if isfinite(v):
            kw[name] = v
        else:
            valid = False
    kw["valid"] = valid
    for name in _PLANE_OPTIONAL:
        v = getattr(p, name, None)
        if v is not None:
            v = float(v)
            if isfinite(v):
                kw[name] = v
    return kw


def plane_status(p: api.PlaneState) -> pb.PlaneStatus:
    return pb.PlaneStatus(**_plane_fields(p))


def _finite_or_none(v) -> float | None:
    return None if v is None or not math.isfinite(float(v)) else float(v)


def status_message(s: api.StatusSnapshot, rig_id: str, sequence: int, *, valid: bool = True,
                   wall_time_ns: int | None = None) -> pb.MonitorStatus:
    """The MonitorStatus of a snapshot; `valid` false marks a status whose input has gone stale."""
    msg = pb.MonitorStatus(
        header=codec.make_header(rig_id, sequence, s.time_s, PRODUCER, valid=valid, wall_time_ns=wall_time_ns),
        speed_hz=s.speed_hz if math.isfinite(s.speed_hz) else 0.0,
        speed_source=_enum(_SPEED_SOURCES, s.speed_source, "speed source"),
        contact=_value(pb.ContactState, _CONTACTS, "CONTACT_STATE_", s.contact),
        active_alarms=list(s.active_alarms))
    add = msg.planes.add
    for p in s.planes:
        add(**_plane_fields(p))
    add = msg.tdbs.add
    for p in s.tdbs:
        add(**_plane_fields(p))
    if s.advisory is not None:
        a = s.advisory
        adv = msg.advisory
        adv.in_bistable_band = bool(a.in_bistable_band)
        if a.band_hz is not None:
            adv.band_lo_hz, adv.band_hi_hz = float(a.band_hz[0]), float(a.band_hz[1])
        f = _finite_or_none(a.predicted_rub_force_n)
        if f is not None:
            adv.predicted_rub_force_n = f
    kp = getattr(s, "keyphasor", None) or {}
    if kp:
        msg.keyphasor.SetInParent()
        for name in _KEYPHASOR_COUNTS:
            setattr(msg.keyphasor, name, int(kp.get(name, 0)))
        msg.keyphasor.fault = bool(kp.get("fault", False))
        msg.keyphasor.locked = bool(kp.get("locked", False))
    msg.stale = bool(getattr(s, "stale", False))
    msg.sequence_gaps = int(getattr(s, "sequence_gaps", 0))
    msg.frames = int(getattr(s, "frames", 0))
    for tdb, d in sorted(s.duty.items()):
        msg.duty.add(tdb=tdb, contact_events=int(d.get("contact_events", 0)),
                     contact_time_s=float(d.get("contact_time_s", 0.0)),
                     whirl_cycles_in_contact=float(d.get("whirl_cycles_in_contact", 0.0)))
    return msg


def event_message(e: api.MonitorEvent, rig_id: str, sequence: int, *, producer: str = PRODUCER,
                  wall_time_ns: int | None = None) -> pb.Event:
    value = float(e.value)
    has = math.isfinite(value)
    return pb.Event(header=codec.make_header(rig_id, sequence, e.time_s, producer, wall_time_ns=wall_time_ns),
                    kind=_enum(EVENT_KINDS, e.kind, "event kind"), severity=_enum(SEVERITIES, e.severity, "severity"),
                    plane=e.plane, text=e.text, value=value if has else 0.0, unit=e.unit if has else "")


def event_json(e: api.MonitorEvent) -> dict:
    """An event as the replay and sim commands print it."""
    v = float(e.value)
    return {"kind": e.kind, "time_s": e.time_s, "plane": e.plane, "severity": e.severity, "text": e.text,
            "value": v if math.isfinite(v) else None, "unit": e.unit}
