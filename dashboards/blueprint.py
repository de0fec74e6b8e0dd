"""One Rerun blueprint per rig, in code: what a plant engineer looks at, live and after the fact.

Tabs: Overview (orbits at the sensor planes with the TDB clearance and r1/r2 circles, radius at each
TDB plane with its r1/r2 lines, speed, contact/alarm/compensation states, events), Orbits and (u, v)
(fixed frame and rotating frame per plane), 1X and run-up (amplitude and phase vs time, Bode and polar
vs speed), AMB and compensation (coil currents, PSSC β and amplitude, SMC, commands), Truth (simulation
truth only, labelled so), Health. `views(layout)` lists every view (kind, name, origin, contents) so
that a test can check each against a recording.
"""

from __future__ import annotations

from dataclasses import dataclass

from dashboards.entities import RigLayout
from dashboards.logging import TL_LOG, TL_SOURCE

ORBIT_WINDOW_S = 0.1     # orbits: the last 0.1 s (about 3 turns at 28 Hz), as a scope's persistence
UV_WINDOW_S = 2.0        # (u, v): the last 2 s of 1X points (40 at the monitor's 20 Hz)
LIVE_WINDOW_S = 10.0     # live time series: the last 10 s


@dataclass(frozen=True)
class ViewSpec:
    kind: str          # "orbit", "uv", "bode", "series", "state", "text", "document"
    name: str
    origin: str
    contents: tuple[str, ...]  # entity path expressions (absolute, or relative to $origin)
    window_s: float | None = None  # cursor-relative window, None: the whole timeline


def _rel(origin: str, path: str) -> str:
    return "$origin/" + path.removeprefix(origin + "/")


def views(layout: RigLayout, *, live: bool = False) -> dict[str, list[ViewSpec]]:
    """The views of each tab, in order (pure: no Rerun objects)."""
    p = layout.paths
    ts_window = LIVE_WINDOW_S if live else None
    V = ViewSpec

    def series(name: str, *paths: str) -> ViewSpec:
        return V("series", name, f"/{p.rig}", tuple(f"/{x}" for x in paths), ts_window)

    def orbit(plane: str) -> ViewSpec:
        o = f"/{p.rig}/planes/{plane}"
        return V("orbit", f"{plane} orbit (x, y)", o, ("$origin/orbit/**",), ORBIT_WINDOW_S)

    def uv(group: str, name: str) -> ViewSpec:
        o = f"/{p.rig}/{group}/{name}"
        return V("uv", f"{name} 1X (u, v), rotating frame", o, ("$origin/uv/**",), UV_WINDOW_S)

    def tdb_radius(tdb: str) -> ViewSpec:
        return series(f"{tdb} radius vs r1/r2", *(p.tdb(tdb, q) for q in ("radius_um", "mean_radius_um", "r1_um",
                                                                        "r2_um", "clearance_um")))

    states = [p.status("contact"), *(p.tdb(t, "contact") for t in layout.tdbs), p.status("alarms"),
              p.compensation("pssc/state"), p.compensation("smc/state"), p.status("advisory/bistable")]
    overview = [
        *(orbit(pl) for pl in layout.planes),
        *(tdb_radius(t) for t in layout.tdbs),
        series("speed", p.speed("channel_hz"), p.speed("monitor_hz")),
        V("state", "contact, alarms, compensation", f"/{p.rig}", tuple(f"/{s}" for s in states), ts_window),
        V("text", "events", f"/{p.events}", ("$origin",)),
    ]
    orbits = [*(orbit(pl) for pl in layout.planes), *(uv("planes", pl) for pl in layout.planes),
              *(uv("tdb", t) for t in layout.tdbs)]
    onex = [
        series("1X amplitude", *(p.plane(pl, "amp_1x_um") for pl in layout.planes),
               *(p.tdb(t, "amp_1x_um") for t in layout.tdbs)),
        series("1X phase", *(p.plane(pl, "phase_1x_deg") for pl in layout.planes),
               *(p.tdb(t, "phase_1x_deg") for t in layout.tdbs)),
        *(V("bode", f"{pl} Bode: 1X amplitude vs speed", f"/{p.runup(pl)}", ("$origin/bode_amp_um/**",))
          for pl in layout.planes),
        *(V("bode", f"{pl} Bode: 1X phase vs speed", f"/{p.runup(pl)}", ("$origin/bode_phase_deg/**",))
          for pl in layout.planes),
        *(V("bode", f"{pl} polar: 1X vector", f"/{p.runup(pl)}", ("$origin/polar_um/**",)) for pl in layout.planes),
    ]
    amb = [
        series("AMB control currents", p.currents),
        series("PSSC amplitude", *(p.compensation(f"pssc/{a}/amplitude_a") for a in layout.axes)),
        series("PSSC β", *(p.compensation(f"pssc/{a}/beta_deg") for a in layout.axes)),
        series("SMC ε", p.compensation("smc/epsilon_per_s")),
        V("state", "compensation on/off", f"/{p.rig}",
          (f"/{p.compensation('pssc/state')}", f"/{p.compensation('smc/state')}"), ts_window),
        V("text", "controller commands and acks", f"/{p.commands}", ("$origin",)),
    ]
    truth = [
        series("TRUTH radius at the TDBs vs r1/r2", p.truth_tdbs("radius_um"),
               *(p.tdb(t, q) for t in layout.tdbs for q in ("r1_um", "r2_um", "clearance_um"))),
        series("TRUTH contact force at the TDBs", p.truth_tdbs("contact_force_n")),
        *(V("orbit", f"TRUTH {t} orbit (x, y)", f"/{p.truth_tdb(t, '')}".rstrip("/"), ("$origin/orbit/**",),
            ORBIT_WINDOW_S) for t in layout.tdbs),
        series("TRUTH compensation the controller added", p.truth("compensation/pssc_a"), p.truth("compensation/smc_um")),
    ]
    health = [
        V("series", "service counters", f"/{p.rig}/health", ("$origin/**",), ts_window),
        V("state", "service states", f"/{p.rig}/health", ("$origin/*/state",), ts_window),
        V("document", "about this view", f"/{p.rig}/about", ("$origin",)),
    ]
    return {"Overview": overview, "Orbits and (u, v)": orbits, "1X and run-up": onex,
            "AMB and compensation": amb, "Truth (simulation)": truth, "Health": health}


def _ranges(made: dict, window_s: float | None) -> list:
    """Visible time ranges on both timelines: the last `window_s` before the cursor, or (None) everything up to it;
    built once per window for a blueprint (`made`), its views share them (building them is the cost)."""
    got = made.get(window_s)
    if got is None:
        import rerun.blueprint as rrb

        start = (rrb.TimeRangeBoundary.infinite() if window_s is None
                 else rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s))
        got = made[window_s] = [rrb.VisibleTimeRange(tl, start=start, end=rrb.TimeRangeBoundary.cursor_relative())
                                for tl in (TL_SOURCE, TL_LOG)]
    return got


def _view(v: ViewSpec, made: dict):
    import rerun.blueprint as rrb

    ranges = None if v.window_s is None else _ranges(made, v.window_s)
    contents = list(v.contents)
    if v.kind in ("orbit", "uv", "bode"):
        if v.kind == "bode":  # the curve of the whole run up to the cursor
            ranges = _ranges(made, None)
        return rrb.Spatial2DView(origin=v.origin, contents=contents, name=v.name, time_ranges=ranges)
    if v.kind == "series":
        return rrb.TimeSeriesView(origin=v.origin, contents=contents, name=v.name, time_ranges=ranges,
                                  plot_legend=rrb.PlotLegend(visible=True))
    if v.kind == "state":
        return rrb.StateTimelineView(origin=v.origin, contents=contents, name=v.name, time_ranges=ranges)
    if v.kind == "text":
        return rrb.TextLogView(origin=v.origin, contents=contents, name=v.name)
    if v.kind == "document":
        return rrb.TextDocumentView(origin=v.origin, contents=contents, name=v.name)
    raise ValueError(f"unknown view kind {v.kind!r}")


def blueprint(layout: RigLayout, *, live: bool = False):
    """The rig's blueprint (a `rerun.blueprint.Blueprint`); `live` shows the last 10 s in time series."""
    import rerun.blueprint as rrb

    tabs = views(layout, live=live)
    made: dict = {}  # time ranges shared by the views
    n_pl, n_tdb = len(layout.planes), len(layout.tdbs)
    ov = [_view(v, made) for v in tabs["Overview"]]
    overview = rrb.Vertical(
        rrb.Horizontal(*ov[:n_pl], name="orbits"),
        rrb.Horizontal(*ov[n_pl:n_pl + n_tdb], name="TDB radius"),
        rrb.Horizontal(*ov[n_pl + n_tdb:], name="speed, states, events"),
        row_shares=[2, 2, 1.5], name="Overview")
    orbits = rrb.Grid(*(_view(v, made) for v in tabs["Orbits and (u, v)"]), grid_columns=max(n_pl, n_tdb),
                      name="Orbits and (u, v)")
    onex_v = [_view(v, made) for v in tabs["1X and run-up"]]
    onex = rrb.Vertical(rrb.Horizontal(*onex_v[:2]), rrb.Grid(*onex_v[2:], grid_columns=n_pl), row_shares=[1, 3],
                        name="1X and run-up")
    amb_v = [_view(v, made) for v in tabs["AMB and compensation"]]
    amb = rrb.Vertical(amb_v[0], rrb.Horizontal(*amb_v[1:4]), rrb.Horizontal(*amb_v[4:]), name="AMB and compensation")
    tr_v = [_view(v, made) for v in tabs["Truth (simulation)"]]
    truth = rrb.Vertical(rrb.Horizontal(*tr_v[:2]), rrb.Horizontal(*tr_v[2:2 + n_tdb]),
                         rrb.Horizontal(*tr_v[2 + n_tdb:]), name="Truth (simulation)")
    health = rrb.Horizontal(*(_view(v, made) for v in tabs["Health"]), name="Health")
    return rrb.Blueprint(rrb.Tabs(overview, orbits, onex, amb, truth, health, active_tab=0),
                         rrb.TimePanel(state="expanded", timeline=TL_SOURCE), collapse_panels=False)
