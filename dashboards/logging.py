"""Decoded bus messages to Rerun columns: the entity tree of dashboards.entities, two timelines, no I/O.

`Converter` turns FrameBlock, TruthBlock, MonitorStatus, Event, ControllerCommand, CommandAck and
Health into `Rows` (one entity, one archetype, a column of rows with their times); `columns()` makes
the Rerun index and component columns of a `Rows` for `send_columns`, `static_items()` the static
archetypes (series styles, circles, flips, state colours, the units note). The shells (replay, view)
only send what these return.

Timelines: `source_time` (duration, the rig clock: a block's first-sample time + k/fs, an event's or
status's header time, an ack's controller time) and `log_time` (timestamp, wall clock: when the
message was logged; a block's samples are spread back from it at 1/fs, so its last sample carries the
block's log time). Health carries only `log_time`: a service's Health source clock is its own.

High-rate signals (frames, truth) become one row per sample and thing (a plane's x and y, the coil
currents, a truth quantity at every TDB: instances of one row; Rerun's cost is per row), sent as columns
a block (or a run of consecutive blocks) at a time; `decimate=N` replaces each N samples by their min and
max (the live view's envelope). Files keep the full rate (decimate=1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bus import ambguard_pb2 as pb
from bus import codec
from dashboards.entities import UM_PER_M, RigLayout

TL_SOURCE = "source_time"
TL_LOG = "log_time"

SCALARS, POINTS, STRIPS, TEXT, STATE = "scalars", "points2d", "strips2d", "text", "state"

# Rerun TextLog levels by bus Severity.
LEVELS = {pb.SEVERITY_UNSPECIFIED: "INFO", pb.SEVERITY_DEBUG: "DEBUG", pb.SEVERITY_INFO: "INFO",
          pb.SEVERITY_WARNING: "WARN", pb.SEVERITY_ERROR: "ERROR", pb.SEVERITY_CRITICAL: "CRITICAL"}
TEXT_LIMIT = 400  # characters of a peer's text kept in a log line
RAD_TO_DEG = 180.0 / math.pi
# Fields the monitor may add to PlaneStatus (monitor.api.PlaneState has them); used when the bus has them.
_PLANE_FIELDS = frozenset(pb.PlaneStatus.DESCRIPTOR.fields_by_name)


@dataclass(slots=True)
class Rows:
    """Rows of one entity and archetype. Times in ns: `source_ns` on the rig clock (None: log time only),
    `log_ns` since the Unix epoch. `values`: SCALARS (n,) or (n, k) float64 (k instances per row); POINTS
    (n, 2); STRIPS a list of (m, 2) arrays; TEXT and STATE a list of str (`levels` for TEXT). A single
    row (a status number) may hold plain lists instead of arrays: `merge` makes one array of many."""

    entity: str
    kind: str
    source_ns: np.ndarray | None
    log_ns: np.ndarray
    values: np.ndarray | list
    levels: list[str] | None = None

    def __len__(self) -> int:
        return len(self.log_ns)


class Strips:
    """Line strips packed as Rerun stores them: all points (m, 2) float32 and the offsets (n + 1) where each
    strip starts; a sequence of (k, 2) views for whoever reads them one by one."""

    __slots__ = ("points", "offsets")

    def __init__(self, points: np.ndarray, offsets: np.ndarray):
        self.points, self.offsets = points, offsets

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(i)
        return self.points[self.offsets[i]:self.offsets[i + 1]]

    def __iter__(self):
        return (self[i] for i in range(len(self)))


def merge(rows: list[Rows]) -> list[Rows]:
    """Rows of the same entity and kind concatenated (in the order given), so that they go in one send."""
    groups: dict[tuple[str, str, bool], list[Rows]] = {}
    for r in rows:
        key = (r.entity, r.kind, r.source_ns is None)
        g = groups.get(key)
        if g is None:
            groups[key] = [r]
        else:
            g.append(r)
    out = []
    for (entity, kind, no_source), rs in groups.items():
        if len(rs) == 1:
            if len(rs[0]):
                out.append(rs[0])
            continue
        if all(type(r.log_ns) is list and len(r.log_ns) == 1 for r in rs):  # single rows (status numbers)
            src = None if no_source else np.array([r.source_ns[0] for r in rs], dtype=np.int64)
            log = np.array([r.log_ns[0] for r in rs], dtype=np.int64)
            if kind in (SCALARS, POINTS):
                vals = np.array([r.values[0] for r in rs], dtype=np.float64)
                out.append(Rows(entity, kind, src, log, vals.reshape(-1, 2) if kind == POINTS else vals))
                continue
        elif all(type(r.log_ns) is list for r in rs):
            src = None if no_source else np.array([t for r in rs for t in r.source_ns], dtype=np.int64)
            log = np.array([t for r in rs for t in r.log_ns], dtype=np.int64)
        else:
            src = None if no_source else np.concatenate([np.asarray(r.source_ns, dtype=np.int64) for r in rs])
            log = np.concatenate([np.asarray(r.log_ns, dtype=np.int64) for r in rs])
        if kind in (SCALARS, POINTS):
            if all(type(r.values) is list for r in rs):
                vals = np.array([v for r in rs for v in r.values], dtype=np.float64)
            else:
                vals = np.concatenate([np.asarray(r.values, dtype=np.float64) for r in rs])
            if kind == POINTS:
                vals = vals.reshape(-1, 2)
        else:
            vals = [v for r in rs for v in r.values]
        levels = [lv for r in rs for lv in r.levels] if kind == TEXT else None
        out.append(Rows(entity, kind, src, log, vals, levels))
    return out


def envelope(n: int, source_ns: np.ndarray, log_ns: np.ndarray, values: np.ndarray):
    """Each `n` samples as two rows, their minimum and their maximum (per column), at the group's first
    and middle sample times: what a plot at 1/n of the rate must still show (peaks, impacts). n <= 1
    returns the input."""
    m = len(values)
    if n <= 1 or m <= 2:
        return source_ns, log_ns, values
    idx = np.arange(0, m, n)
    mid = np.minimum(idx + n // 2, m - 1)
    lo = np.minimum.reduceat(values, idx, axis=0)
    hi = np.maximum.reduceat(values, idx, axis=0)
    v = np.empty((2 * len(idx),) + values.shape[1:], dtype=values.dtype)
    v[0::2], v[1::2] = lo, hi
    t = np.empty(2 * len(idx), dtype=np.int64)
    t[0::2], t[1::2] = source_ns[idx], source_ns[mid]
    lt = np.empty(2 * len(idx), dtype=np.int64)
    lt[0::2], lt[1::2] = log_ns[idx], log_ns[mid]
    return t, lt, v


INT64_MAX = 2**63 - 1
TIME_LIMIT_S = INT64_MAX / 1e9 / 2  # Rerun's timelines are int64 ns: a time past this (with margin) cannot be shown


def unshowable(msg, log_ns: int = 0) -> str | None:
    """What of a message (a protobuf message or a light codec.Block) the int64 timelines cannot hold, else None:
    the bus contract allows any uint64 sequence and finite time, and one such value would make Rerun refuse
    the whole send it is in (or the int64 arrays overflow before), so it is left out before conversion."""
    h = msg.header
    if h.sequence > INT64_MAX:
        return f"sequence {h.sequence} past int64"
    if not 0 <= log_ns <= INT64_MAX:
        return f"log time {log_ns} ns past int64"
    times = [h.source_time_s]
    if isinstance(msg, pb.CommandAck):
        times += [msg.controller_time_s, msg.expires_at_s]
    for t in times:
        if not -TIME_LIMIT_S < t < TIME_LIMIT_S:  # NaN too
            return f"time {t!r} s outside +-{TIME_LIMIT_S:.3g} s"
    return None


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


def _one(entity: str, kind: str, src_s: float | None, log_ns: int, value) -> Rows:
    """One row as plain lists (a status carries some 70 numbers: arrays per number cost more than the data)."""
    if kind == SCALARS:
        value = float(value)
    elif kind == POINTS:
        value = (float(value[0]), float(value[1]))
    return Rows(entity, kind, None if src_s is None else [_ns(src_s)], [int(log_ns)], [value])


def _text(entity: str, src_s: float | None, log_ns: int, text: str, level: str) -> Rows:
    r = _one(entity, TEXT, src_s, log_ns, text[:TEXT_LIMIT])
    r.levels = [level]
    return r


@dataclass
class _Compensation:
    """One compensation (PSSC or SMC) as the controller's acks say: on from an accepted command, off
    when disabled, cancelled, or when its TTL lapses without a renewal (controller clock)."""

    on: bool = False
    expires_s: float = math.inf
    pending: dict[str, pb.ControllerCommand] = field(default_factory=dict)  # command id -> command


@dataclass
class _Blocks:
    """Consecutive blocks of one layout as arrays: data (B, C, n) float32, per-sample times (B, n) ns."""

    data: np.ndarray
    src: np.ndarray
    log: np.ndarray
    seq: np.ndarray
    row: dict[str, int]

    @classmethod
    def of(cls, msgs: list, log_ns: list[int], samples: list | None = None) -> _Blocks:
        """`samples`: each block's (C, n) samples where the reader has them (codec.decode_block), else None."""
        m0 = msgs[0]
        n, fs, c = int(m0.n_samples), float(m0.sample_rate_hz), len(m0.channel_names)
        if samples is None:
            samples = [None] * len(msgs)
        data = np.stack([np.asarray(m.data, dtype=np.float32).reshape(c, n) if a is None else a
                         for m, a in zip(msgs, samples, strict=True)])
        k = np.arange(n, dtype=np.float64) * (1e9 / fs)
        t0 = np.array([_ns(m.header.source_time_s) for m in msgs], dtype=np.int64)
        src = t0[:, None] + np.round(k).astype(np.int64)[None, :]
        log = np.asarray(log_ns, dtype=np.int64)[:, None] - np.round(k[::-1]).astype(np.int64)[None, :]
        seq = np.array([m.header.sequence for m in msgs], dtype=np.int64)
        return cls(data, src, log, seq, {name: i for i, name in enumerate(m0.channel_names)})


class BlockBatcher:
    """Gathers blocks per layout (block_key) into runs of up to `max_blocks` for Converter.blocks: each run is
    (messages, log times, samples), the samples a block's (C, n) array when given (else None)."""

    def __init__(self, max_blocks: int = 100):
        self.max_blocks = max_blocks
        self._runs: dict[tuple, tuple[list, list, list]] = {}

    def add(self, msg, log_ns: int, samples: np.ndarray | None = None) -> list[tuple[list, list, list]]:
        """Runs now full (usually none)."""
        key = block_key(msg)
        run = self._runs.get(key)
        if run is None:
            run = self._runs[key] = ([], [], [])
        run[0].append(msg)
        run[1].append(int(log_ns))
        run[2].append(samples)
        if len(run[0]) >= self.max_blocks:
            del self._runs[key]
            return [run]
        return []

    def drain(self) -> list[tuple[list, list, list]]:
        runs, self._runs = list(self._runs.values()), {}
        return runs

    def __len__(self) -> int:
        return sum(len(r[0]) for r in self._runs.values())


def _instances(b: _Blocks, channels: tuple[str, ...]) -> np.ndarray | None:
    """(B * n, k) float64 of the named channels, one column per name in the order given (NaN where a block
    lacks one); None if it has none of them."""
    idx = [b.row.get(c) for c in channels]
    if all(i is None for i in idx):
        return None
    if all(i is not None for i in idx):
        return b.data[:, idx, :].transpose(0, 2, 1).reshape(-1, len(idx)).astype(np.float64)
    out = np.full((b.data.shape[0] * b.data.shape[2], len(idx)), np.nan)
    for j, i in enumerate(idx):
        if i is not None:
            out[:, j] = b.data[:, i, :].ravel()
    return out


def _type(msg) -> type:
    """A message's bus type; a light block (bus.codec.Block, as daq.mcapread hands it) says its own."""
    return msg.msg_type if isinstance(msg, codec.Block) else type(msg)


def block_key(msg) -> tuple | None:
    """Blocks with equal keys can be converted together (Converter.blocks); None: not a block. A block is a
    FrameBlock or TruthBlock message, or its light form (bus.codec.Block)."""
    t = _type(msg)
    if t is pb.FrameBlock or t is pb.TruthBlock:
        return (t, tuple(msg.channel_names), int(msg.n_samples), float(msg.sample_rate_hz))
    return None


class Converter:
    """Decoded messages of one rig in, `Rows` out. Pure (no clock, no I/O); it keeps only what a
    stream needs: the last orbit point per plane (a path without gaps), the last state per state
    entity (a state is logged when it changes), the compensation each accepted command started."""

    def __init__(self, layout: RigLayout, *, decimate: int = 1):
        if decimate < 1:
            raise ValueError(f"decimate must be >= 1, got {decimate}")
        self.layout = layout
        self.p = layout.paths
        self.decimate = int(decimate)
        self._last_point: dict[str, tuple[int, np.ndarray]] = {}  # orbit entity -> (next sequence, last point)
        self._states: dict[str, str] = {}
        self._comp = {"pssc": _Compensation(), "smc": _Compensation()}
        self._commands: dict[tuple[str, str], pb.ControllerCommand] = {}
        self.latest_source_s = -math.inf
        self.counts: dict[str, int] = {}

    # -- dispatch -------------------------------------------------------------------------------
    def message(self, msg, log_ns: int) -> list[Rows]:
        """Rows of any bus message this tree shows (RawBlock: none, the dashboards show calibrated frames)."""
        t = type(msg)
        handler = _HANDLERS.get(t)
        if handler is None:
            return []
        if t not in (pb.FrameBlock, pb.TruthBlock):  # blocks are counted by blocks()
            self.counts[t.DESCRIPTOR.name] = self.counts.get(t.DESCRIPTOR.name, 0) + 1
        # A compensation whose TTL ran out before this message's time ended there, even if this
        # message renews it: the lapse first, then the message.
        out = [] if t is pb.Health else self._lapse(
            msg.controller_time_s if t is pb.CommandAck else msg.header.source_time_s, int(log_ns))
        out.extend(handler(self, msg, int(log_ns)))
        return out

    def finish(self, log_ns: int) -> list[Rows]:
        """Compensation whose TTL ran out before the last message seen: its end is logged."""
        return self._lapse(self.latest_source_s, log_ns)

    # -- state helpers --------------------------------------------------------------------------
    def _state(self, entity: str, src_s: float | None, log_ns: int, state: str) -> list[Rows]:
        if self._states.get(entity) == state:
            return []
        self._states[entity] = state
        return [_one(entity, STATE, src_s, log_ns, state)]

    def _series(self, entity: str, src: np.ndarray, log: np.ndarray, v: np.ndarray) -> list[Rows]:
        """Rows of a sampled series, (n,) or (n, k) with k instances per row. A row with no finite value is
        left out (a withheld plane: never drawn as zero); a non-finite instance in a row that has finite ones
        stays NaN, which Rerun's time series draws as a gap in that series only."""
        ok = np.isfinite(v) if v.ndim == 1 else np.isfinite(v).any(axis=1)
        if not ok.all():
            src, log, v = src[ok], log[ok], v[ok]
        if not len(v):
            return []
        src, log, v = envelope(self.decimate, src, log, v)
        return [Rows(entity, SCALARS, src, log, v)]

    def _paths(self, entity: str, b: _Blocks, xy_um: np.ndarray) -> list[Rows]:
        """One line strip per block (B, n, 2), each joined to the previous block's last point when no
        block is missing between them, so that the orbit is drawn without gaps."""
        nb = len(b.seq)
        finite = np.isfinite(xy_um).all(axis=2)            # (B, n)
        ext = np.empty((nb, xy_um.shape[1] + 1, 2), dtype=np.float32)
        ext[:, 1:] = xy_um
        ext[1:, 0] = xy_um[:-1, -1]
        prev = self._last_point.get(entity)
        joined = np.zeros(nb, dtype=bool)
        joined[1:] = (b.seq[1:] == b.seq[:-1] + 1) & finite[:-1, -1]
        if prev is not None:
            ext[0, 0] = prev[1]
            joined[0] = prev[0] == b.seq[0]
        joined &= finite[:, 0]
        if finite.all():  # the usual case: every block's strip, packed in one go
            m = ext.shape[1]
            if joined[1:].all():  # no block missing inside the run: the points as they lie (the first maybe unjoined)
                skip = 0 if joined[0] else 1
                points = ext.reshape(-1, 2)[skip:]
                offsets = np.arange(0, nb * m + 1, m, dtype=np.int32) - skip
                offsets[0] = 0
            else:
                mask = np.ones(ext.shape[:2], dtype=bool)
                mask[:, 0] = joined
                points = ext[mask]
                offsets = np.zeros(nb + 1, dtype=np.int32)
                np.cumsum(mask.sum(axis=1), out=offsets[1:])
            self._last_point[entity] = (int(b.seq[-1]) + 1, xy_um[-1, -1].astype(np.float32))
            return [Rows(entity, STRIPS, b.src[:, 0], b.log[:, -1], Strips(points, offsets))]
        strips, keep = [], []
        for i in range(nb):
            if finite[i].all():
                strips.append(ext[i] if joined[i] else ext[i, 1:])
            elif finite[i].any():
                strips.append(xy_um[i][finite[i]].astype(np.float32))
            else:
                continue
            keep.append(i)
        if finite[-1, -1]:
            self._last_point[entity] = (int(b.seq[-1]) + 1, xy_um[-1, -1].astype(np.float32))
        else:
            self._last_point.pop(entity, None)
        if not keep:
            return []
        return [Rows(entity, STRIPS, b.src[keep, 0], b.log[keep, -1], strips)]

    # -- high-rate blocks -----------------------------------------------------------------------
    def blocks(self, msgs: list, log_ns: list[int], samples: list | None = None) -> list[Rows]:
        """Rows of consecutive FrameBlocks or TruthBlocks (one type, one channel layout, one length:
        BlockBatcher cuts a stream into such runs): one Rows per entity for all of them. `samples`: the
        blocks' (C, n) arrays where the reader has them (daq.mcapread), else read from the messages."""
        if not msgs:
            return []
        b = _Blocks.of(msgs, log_ns, samples)
        self.latest_source_s = max(self.latest_source_s, float(b.src[-1, -1]) / 1e9)
        t = _type(msgs[0])
        self.counts[t.DESCRIPTOR.name] = self.counts.get(t.DESCRIPTOR.name, 0) + len(msgs)
        return self._frames(b) if t is pb.FrameBlock else self._truth(b)

    def frames(self, msg: pb.FrameBlock, log_ns: int) -> list[Rows]:
        return self.blocks([msg], [log_ns])

    def truth(self, msg: pb.TruthBlock, log_ns: int) -> list[Rows]:
        return self.blocks([msg], [log_ns])

    def _frames(self, b: _Blocks) -> list[Rows]:
        p, out = self.p, []
        src, log = b.src.ravel(), b.log.ravel()
        for plane in self.layout.planes:
            ix, iy = b.row.get(f"{plane}_x"), b.row.get(f"{plane}_y")
            if ix is None or iy is None:
                continue
            xy = b.data[:, (ix, iy), :].transpose(0, 2, 1) * UM_PER_M     # (B, n, 2)
            out += self._series(p.plane_xy(plane), src, log, xy.reshape(-1, 2))
            out += self._paths(p.orbit(plane, "path_um"), b, xy)
        cur = _instances(b, self.layout.axes)
        if cur is not None:
            out += self._series(p.currents, src, log, cur)
        i = b.row.get("speed")
        if i is not None:
            with np.errstate(all="ignore"):
                mean = np.nanmean(b.data[:, i, :], axis=1) if np.isnan(b.data[:, i, :]).any() else b.data[:, i, :].mean(axis=1)
            ok = np.isfinite(mean)
            if ok.any():
                out.append(Rows(p.speed("channel_hz"), SCALARS, b.src[ok, 0], b.log[ok, 0], mean[ok].astype(np.float64)))
        return out

    def _truth(self, b: _Blocks) -> list[Rows]:
        p, out = self.p, []
        src, log = b.src.ravel(), b.log.ravel()
        tdbs = self.layout.tdbs
        radius = np.full((len(src), len(tdbs)), np.nan)
        for j, tdb in enumerate(tdbs):
            ix, iy = b.row.get(f"{tdb}_x"), b.row.get(f"{tdb}_y")
            if ix is not None and iy is not None:
                xy = b.data[:, (ix, iy), :].transpose(0, 2, 1) * UM_PER_M
                radius[:, j] = np.hypot(xy[:, :, 0], xy[:, :, 1]).ravel()
                out += self._paths(p.truth_tdb(tdb, "orbit/path_um"), b, xy)
        out += self._series(p.truth_tdbs("radius_um"), src, log, radius)
        force = _instances(b, tuple(f"{t}_fn" for t in tdbs))
        if force is not None:
            out += self._series(p.truth_tdbs("contact_force_n"), src, log, force)
        for group, scale, name in (("pssc", 1.0, "pssc_a"), ("smc", UM_PER_M, "smc_um")):
            idx = [b.row.get(f"{group}_{a}") for a in self.layout.axes]
            if all(i is not None for i in idx):
                v = b.data[:, idx, :].transpose(0, 2, 1).reshape(-1, len(idx)) * scale
                out += self._series(p.truth(f"compensation/{name}"), src, log, v)
        return out

    # -- monitor --------------------------------------------------------------------------------
    def status(self, msg: pb.MonitorStatus, log_ns: int) -> list[Rows]:
        p, lay = self.p, self.layout
        t = msg.header.source_time_s
        self.latest_source_s = max(self.latest_source_s, t)
        out: list[Rows] = []
        t_ns, log_ns = _ns(t), int(log_ns)

        def num(entity: str, value: float) -> None:  # _one, without its conversions per number
            out.append(Rows(entity, SCALARS, [t_ns], [log_ns], [float(value)]))

        stale = not msg.header.valid
        contact = "STALE INPUT" if stale else pb.ContactState.Name(msg.contact).removeprefix("CONTACT_STATE_")
        out += self._state(p.status("contact"), t, log_ns, contact)
        out += self._state(p.status("alarms"), t, log_ns, ", ".join(sorted(msg.active_alarms)) or "none")
        if msg.speed_hz > 0 and not stale:
            num(p.speed("monitor_hz"), msg.speed_hz)
        if msg.HasField("advisory"):
            a = msg.advisory
            band = (f"in bi-stable band {a.band_lo_hz:.1f}-{a.band_hi_hz:.1f} Hz" if a.in_bistable_band
                    and a.HasField("band_lo_hz") else "in bi-stable band" if a.in_bistable_band else "outside")
            out += self._state(p.status("advisory/bistable"), t, log_ns, band)
            if a.HasField("predicted_rub_force_n"):
                num(p.status("advisory/predicted_rub_force_n"), a.predicted_rub_force_n)
        for ps in msg.planes:
            if ps.plane not in lay.planes:
                continue
            out += self._state(p.plane(ps.plane, "zone"), t, log_ns, pb.IsoZone.Name(ps.zone).removeprefix("ISO_ZONE_"))
            if ps.valid and not stale:
                self._plane_numbers(out, num, "planes", ps, t, log_ns, msg.speed_hz)
        for ps in msg.tdbs:
            if ps.plane not in lay.tdbs:
                continue
            out += self._state(p.tdb(ps.plane, "contact"), t, log_ns,
                               pb.ContactState.Name(ps.contact).removeprefix("CONTACT_STATE_"))
            out += self._state(p.tdb(ps.plane, "mode"), t, log_ns, pb.ContactMode.Name(ps.mode).removeprefix("CONTACT_MODE_"))
            r1, r2 = self._thresholds(ps)
            num(p.tdb(ps.plane, "r1_um"), r1 * UM_PER_M)
            num(p.tdb(ps.plane, "r2_um"), r2 * UM_PER_M)
            num(p.tdb(ps.plane, "clearance_um"), lay.clearance_m[ps.plane] * UM_PER_M)
            if ps.valid and not stale:
                self._plane_numbers(out, num, "tdb", ps, t, log_ns, msg.speed_hz)
        for d in msg.duty:
            if d.tdb in lay.tdbs:
                num(p.tdb(d.tdb, "duty/contact_time_s"), d.contact_time_s)
                num(p.tdb(d.tdb, "duty/whirl_cycles"), d.whirl_cycles_in_contact)
        return out

    def _thresholds(self, ps: pb.PlaneStatus) -> tuple[float, float]:
        """r1, r2 at this plane: the monitor's speed-dependent ones when the bus carries them, else the rig's."""
        r1, r2 = self.layout.detect_radius_m, self.layout.release_radius_m
        if "detect_radius_m" in _PLANE_FIELDS and getattr(ps, "detect_radius_m", 0.0) > 0:
            r1 = ps.detect_radius_m
        if "release_radius_m" in _PLANE_FIELDS and getattr(ps, "release_radius_m", 0.0) > 0:
            r2 = ps.release_radius_m
        return r1, r2

    def _plane_numbers(self, out, num, group: str, ps: pb.PlaneStatus, t: float, log_ns: int, speed_hz: float) -> None:
        p = self.p
        q = (lambda name: p.plane(ps.plane, name)) if group == "planes" else (lambda name: p.tdb(ps.plane, name))
        num(q("radius_um"), ps.radius_m * UM_PER_M)
        num(q("mean_radius_um"), ps.mean_radius_m * UM_PER_M)
        num(q("amp_1x_um"), ps.amp_1x_m * UM_PER_M)
        num(q("phase_1x_deg"), ps.phase_1x_rad * RAD_TO_DEG)
        num(q("amp_2x_um"), ps.amp_2x_m * UM_PER_M)
        out.append(_one(f"{p.uv(group, ps.plane)}/point_um", POINTS, t, log_ns, (ps.u_m * UM_PER_M, ps.v_m * UM_PER_M)))
        if group == "planes" and speed_hz > 0:
            amp_um = ps.amp_1x_m * UM_PER_M
            out.append(_one(p.runup(ps.plane, "bode_amp_um/points"), POINTS, t, log_ns, (speed_hz, amp_um)))
            out.append(_one(p.runup(ps.plane, "bode_phase_deg/points"), POINTS, t, log_ns,
                            (speed_hz, ps.phase_1x_rad * RAD_TO_DEG)))
            out.append(_one(p.runup(ps.plane, "polar_um/points"), POINTS, t, log_ns,
                            (amp_um * math.cos(ps.phase_1x_rad), amp_um * math.sin(ps.phase_1x_rad))))

    def event(self, msg: pb.Event, log_ns: int) -> list[Rows]:
        t = msg.header.source_time_s
        self.latest_source_s = max(self.latest_source_s, t)
        kind = pb.EventKind.Name(msg.kind).removeprefix("EVENT_KIND_")
        where = f" [{msg.plane}]" if msg.plane else ""
        text = f"{kind}{where} {msg.text}" + (f" ({msg.header.producer})" if msg.header.producer else "")
        return [_text(self.p.events, t, log_ns, text, LEVELS.get(msg.severity, "INFO"))]

    # -- controller -----------------------------------------------------------------------------
    def command(self, msg: pb.ControllerCommand, log_ns: int) -> list[Rows]:
        t = msg.header.source_time_s
        body = msg.WhichOneof("body")
        if len(self._commands) > 4096:  # the controller's own horizon bound: a flood must not grow memory
            self._commands.clear()
        self._commands[(msg.issuer, msg.command_id)] = msg
        return [_text(self.p.commands, t, log_ns, f"command {msg.command_id} from {msg.issuer}: "
                      f"{describe_body(msg)} (ttl {msg.ttl_s:g} s)", "DEBUG" if body in ("pssc", "smc") else "INFO")]

    def ack(self, msg: pb.CommandAck, log_ns: int) -> list[Rows]:
        t = msg.controller_time_s
        self.latest_source_s = max(self.latest_source_s, t)
        cmd = self._commands.pop((msg.issuer, msg.command_id), None)
        if not msg.accepted:
            return [_text(self.p.commands, t, log_ns, f"rejected {msg.command_id} from {msg.issuer}: {msg.reason}", "WARN")]
        out = [_text(self.p.commands, t, log_ns, f"accepted {msg.command_id} from {msg.issuer} until "
                     f"{msg.expires_at_s:.3f} s", "DEBUG")]
        if cmd is None:
            return out
        body = cmd.WhichOneof("body")
        if body == "cancel_all":
            for kind in self._comp:
                out += self._switch(kind, False, t, log_ns, "off (cancelled)")
        elif body == "pssc":
            out += self._switch("pssc", cmd.pssc.enabled, t, log_ns, None, msg.expires_at_s)
            if cmd.pssc.enabled:
                for a in cmd.pssc.axes:
                    out.append(_one(self.p.compensation(f"pssc/{a.axis}/amplitude_a"), SCALARS, t, log_ns, a.amplitude_a))
                    out.append(_one(self.p.compensation(f"pssc/{a.axis}/beta_deg"), SCALARS, t, log_ns,
                                    a.phase_rad * RAD_TO_DEG))
        elif body == "smc":
            out += self._switch("smc", cmd.smc.enabled, t, log_ns, None, msg.expires_at_s)
            if cmd.smc.enabled:
                out.append(_one(self.p.compensation("smc/epsilon_per_s"), SCALARS, t, log_ns, cmd.smc.epsilon))
        return out

    def _switch(self, kind: str, on: bool, t: float, log_ns: int, label: str | None,
                expires_s: float = math.inf) -> list[Rows]:
        c = self._comp[kind]
        c.on, c.expires_s = on, (expires_s if on else math.inf)
        return self._state(self.p.compensation(f"{kind}/state"), t, log_ns, label or ("on" if on else "off"))

    def _lapse(self, now_s: float, log_ns: int) -> list[Rows]:
        out = []
        for kind, c in self._comp.items():
            if c.on and now_s >= c.expires_s:
                t = c.expires_s
                out += self._switch(kind, False, t, log_ns, "off (TTL lapsed)")
        return out

    # -- services -------------------------------------------------------------------------------
    def health(self, msg: pb.Health, log_ns: int) -> list[Rows]:
        svc = msg.service
        out = self._state(self.p.health(svc, "state"), None, log_ns,
                          pb.ServiceState.Name(msg.state).removeprefix("SERVICE_STATE_"))
        for name, value in sorted(msg.counters.items()):
            out.append(_one(self.p.health(svc, name), SCALARS, None, log_ns, float(value)))
        if msg.message and self._states.get(self.p.health(svc, "message")) != msg.message:
            self._states[self.p.health(svc, "message")] = msg.message
            out.append(_text(self.p.health(svc, "message"), None, log_ns, msg.message, "INFO"))
        return out


_HANDLERS = {pb.FrameBlock: Converter.frames, pb.TruthBlock: Converter.truth, pb.MonitorStatus: Converter.status,
             pb.Event: Converter.event, pb.ControllerCommand: Converter.command, pb.CommandAck: Converter.ack,
             pb.Health: Converter.health}


def describe_body(msg: pb.ControllerCommand) -> str:
    body = msg.WhichOneof("body")
    if body == "pssc":
        if not msg.pssc.enabled:
            return "PSSC off"
        return "PSSC " + ", ".join(f"{a.axis} {a.amplitude_a:.3f} A at β {a.phase_rad * RAD_TO_DEG:.1f}°"
                                   for a in msg.pssc.axes)
    if body == "smc":
        return f"SMC {'on, ε ' + format(msg.smc.epsilon, 'g') + ' 1/s' if msg.smc.enabled else 'off'}"
    if body == "speed":
        return f"speed {msg.speed.setpoint_hz:g} Hz at {msg.speed.ramp_hz_per_s:g} Hz/s"
    if body == "shock":
        return f"shock {msg.shock.amplitude_a:g} A for {msg.shock.duration_s * 1e3:g} ms"
    return body or "no body"


# ---------------------------------------------------------------------------------------------
# Rerun columns (pure: builds the objects, sends nothing)


class _Index:
    """A prebuilt Arrow index column (rerun's TimeColumnLike protocol): no per-element Python."""

    __slots__ = ("_name", "_array")

    def __init__(self, name: str, array):
        self._name, self._array = name, array

    def timeline_name(self) -> str:
        return self._name

    def as_arrow_array(self):
        return self._array


class _Column:
    """A prebuilt Arrow component column (rerun's ComponentColumn protocol)."""

    __slots__ = ("_descriptor", "_array")

    def __init__(self, descriptor, array):
        self._descriptor, self._array = descriptor, array

    def component_descriptor(self):
        return self._descriptor

    def as_arrow_array(self):
        return self._array


_REFERENCE: dict[str, list] = {}


def _reference(kind: str) -> list:
    """[(descriptor, Arrow type)] of the components rerun itself builds for a kind, once: the columns below are
    built straight in Arrow with these (no per-element Python), and a test holds them equal to rerun's."""
    ref = _REFERENCE.get(kind)
    if ref is None:
        import rerun as rr

        cols = {SCALARS: lambda: rr.Scalars.columns(scalars=[0.0]),
                POINTS: lambda: rr.Points2D.columns(positions=np.zeros((1, 2), np.float32)),
                STRIPS: lambda: rr.LineStrips2D.columns(strips=[np.zeros((2, 2), np.float32)]),
                TEXT: lambda: rr.TextLog.columns(text=["x"], level=["INFO"]),
                STATE: lambda: rr.StateChange.columns(state=["x"])}[kind]()
        ref = _REFERENCE[kind] = [(c.component_descriptor(), c.as_arrow_array().type) for c in cols]
    return ref


def warm() -> None:
    """Build the reference types (and import what columns() needs) now, not in the first flush."""
    import pyarrow  # noqa: F401

    for kind in (SCALARS, POINTS, STRIPS, TEXT, STATE):
        _reference(kind)
    _types()


class _Types:
    """The Arrow types columns() uses, made once (a type built per send costs as much as a small column)."""

    def __init__(self):
        import pyarrow as pa

        self.log, self.source = pa.timestamp("ns"), pa.duration("ns")
        self.f64, self.f32, self.i32 = pa.float64(), pa.float32(), pa.int32()


_TYPES: _Types | None = None
_OFFSETS: dict[tuple[int, int], object] = {}  # (rows, step) -> the int32 offsets array 0, step, ..., rows * step
_OFFSETS_MAX = 512  # distinct (rows, step) kept: the sends of a live view repeat a few dozen sizes


def _types() -> _Types:
    global _TYPES
    if _TYPES is None:
        _TYPES = _Types()
    return _TYPES


def _buffer_array(arrow_type, values: np.ndarray):
    import pyarrow as pa

    values = np.ascontiguousarray(values)
    return pa.Array.from_buffers(arrow_type, len(values), [None, pa.py_buffer(values)])


def _offsets(n: int, step: int = 1):
    """Arrow arrays are immutable: one offsets array serves every column of the same length and step."""
    key = (n, step)
    a = _OFFSETS.get(key)
    if a is None:
        if len(_OFFSETS) >= _OFFSETS_MAX:
            _OFFSETS.clear()
        a = _OFFSETS[key] = _buffer_array(_types().i32, np.arange(0, n * step + 1, step, dtype=np.int32))
    return a


def columns(rows: Rows) -> tuple[list, list]:
    """(indexes, columns) for `RecordingStream.send_columns(rows.entity, indexes=..., columns=...)`."""
    import pyarrow as pa

    n = len(rows)
    ty = _types()
    indexes = [_Index(TL_LOG, _buffer_array(ty.log, np.asarray(rows.log_ns, dtype=np.int64)))]
    if rows.source_ns is not None:
        indexes.insert(0, _Index(TL_SOURCE, _buffer_array(ty.source, np.asarray(rows.source_ns, dtype=np.int64))))
    ref = _reference(rows.kind)
    if rows.kind == SCALARS:
        v = np.asarray(rows.values, dtype=np.float64)
        k = 1 if v.ndim == 1 else v.shape[1]
        (desc, t), = ref
        cols = [_Column(desc, pa.ListArray.from_arrays(_offsets(n, k), _buffer_array(ty.f64, v.ravel()), type=t))]
    elif rows.kind == POINTS:
        (desc, t), = ref
        pts = pa.FixedSizeListArray.from_arrays(_buffer_array(ty.f32, np.asarray(rows.values, np.float32).ravel()),
                                                type=t.value_type)
        cols = [_Column(desc, pa.ListArray.from_arrays(_offsets(n), pts, type=t))]
    elif rows.kind == STRIPS:
        (desc, t), = ref
        if isinstance(rows.values, Strips):
            flat, offsets = rows.values.points.astype(np.float32, copy=False).ravel(), rows.values.offsets
        else:
            lens = np.fromiter((len(x) for x in rows.values), dtype=np.int32, count=n)
            flat = np.concatenate(rows.values).astype(np.float32, copy=False).ravel()
            offsets = np.concatenate([[0], np.cumsum(lens)]).astype(np.int32)
        pts = pa.FixedSizeListArray.from_arrays(_buffer_array(ty.f32, flat), type=t.value_type.value_type)
        strips = pa.ListArray.from_arrays(_buffer_array(ty.i32, offsets), pts, type=t.value_type)
        cols = [_Column(desc, pa.ListArray.from_arrays(_offsets(n), strips, type=t))]
    elif rows.kind in (TEXT, STATE):
        texts = [list(rows.values)] + ([list(rows.levels or ["INFO"] * n)] if rows.kind == TEXT else [])
        cols = [_Column(desc, pa.ListArray.from_arrays(_offsets(n), pa.array(x, type=t.value_type), type=t))
                for (desc, t), x in zip(ref, texts, strict=True)]
    else:
        raise ValueError(f"unknown rows kind {rows.kind!r}")
    return indexes, cols


# ---------------------------------------------------------------------------------------------
# static: styles, reference circles, flips, state colours, the units note

# Colours (RGB) used across the views.
C_X, C_Y, C_R = (31, 119, 180), (255, 127, 14), (44, 160, 44)
C_R1, C_R2, C_CLEAR = (255, 165, 0), (46, 204, 113), (214, 39, 40)
C_AXES = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189))
C_TRUTH = (150, 150, 150)
# One colour per plane (sensor planes, then TDBs) where several planes share a plot.
C_PLANES = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (214, 39, 40), (140, 86, 75),
            (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))
POINT_RADIUS_UM = 6.0  # (u, v) and run-up points: visible at a clearance's scale
CONTACT_COLORS = {"UNKNOWN": (128, 128, 128), "FREE": (46, 204, 113), "TRANSIENT": (255, 165, 0),
                  "PERSISTENT": (214, 39, 40), "STALE INPUT": (90, 90, 90)}


def _rgba(colours) -> np.ndarray:
    """RGB tuples as Rerun's packed 0xRRGGBBAA colours: what its colour conversion does fastest (the static
    items are some 370 archetypes; their colours were half of building them)."""
    c = np.asarray(colours, dtype=np.uint32).reshape(-1, 3)
    return (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | np.uint32(255)


def _circle(radius_um: float, label: str, color, label_deg: float = 45.0) -> list:
    """A reference circle (its label on the circle at `label_deg`, so that concentric circles' labels
    do not pile up at the centre): an Ellipses2D and a labelled Points2D, as one entity's components."""
    import rerun as rr

    a = math.radians(label_deg)
    return [rr.Ellipses2D(half_sizes=[[radius_um, radius_um]], centers=[[0.0, 0.0]], colors=_rgba([color]), line_radii=[1.0]),
            rr.Points2D([[radius_um * math.cos(a), radius_um * math.sin(a)]], labels=[label], colors=_rgba([color]),
                        radii=[2.0], show_labels=True)]


def _flip(scale_x: float = 1.0):
    """Rerun's 2D views draw y down; this parent transform draws the rig's y (up) up, data left as logged."""
    import rerun as rr

    return rr.Transform3D(scale=[scale_x, -1.0, 1.0])


def static_items(layout: RigLayout, *, speed_max_hz: float = 100.0) -> list[tuple[str, object]]:
    """(entity, archetype) to log once, static: series names with units and colours, the clearance
    and r1/r2 circles, the y-up flips of the 2D views, Bode axes, state colours, and a units note."""
    import rerun as rr

    p, out = layout.paths, []
    r1, r2 = layout.detect_radius_m * UM_PER_M, layout.release_radius_m * UM_PER_M
    made: dict[tuple, object] = {}

    def once(make, *args):
        """One archetype for every entity that shows the same (a clearance circle is drawn in four views, the
        y-up flip in most 2D ones): building them is what costs, logging one twice does not."""
        key = (make, *args)
        if key not in made:
            made[key] = make(*args)
        return made[key]

    def line(entity: str, name: str, color, width: float = 1.0) -> None:
        out.append((entity, rr.SeriesLines(names=[name], colors=_rgba([color]), widths=[width])))

    colour = {n: C_PLANES[i % len(C_PLANES)] for i, n in enumerate((*layout.planes, *layout.tdbs))}
    for plane in layout.planes:
        tdb = layout.plane_tdb[plane]
        clear = layout.clearance_m[tdb] * UM_PER_M
        out.append((p.plane_xy(plane), rr.SeriesLines(names=[f"{plane} x (µm)", f"{plane} y (µm)"], colors=_rgba([C_X, C_Y]))))
        line(p.plane(plane, "radius_um"), f"{plane} radius (µm, monitor)", C_R)
        line(p.plane(plane, "mean_radius_um"), f"{plane} mean radius (µm, monitor)", (0, 100, 0))
        line(p.plane(plane, "amp_1x_um"), f"{plane} 1X amplitude (µm)", colour[plane])
        line(p.plane(plane, "amp_2x_um"), f"{plane} 2X amplitude (µm)", (120, 120, 200))
        line(p.plane(plane, "phase_1x_deg"), f"{plane} 1X phase (°)", colour[plane])
        for q in ("bode_amp_um/points", "bode_phase_deg/points", "polar_um/points"):
            out.append((p.runup(plane, q), rr.Points2D.from_fields(radii=[POINT_RADIUS_UM / 2], colors=_rgba([colour[plane]]))))
        out.append((f"{p.uv('planes', plane)}/point_um", rr.Points2D.from_fields(radii=[POINT_RADIUS_UM],
                                                                                 colors=_rgba([colour[plane]]))))
        out.append((p.orbit(plane), once(_flip)))
        out.append((p.orbit(plane, "clearance_um"), once(_circle, clear, f"{tdb} clearance {clear:.0f} µm", C_CLEAR)))
        out.append((p.orbit(plane, "r1_um"), once(_circle, r1, f"r1 {r1:.0f} µm", C_R1, 25.0)))
        out.append((p.orbit(plane, "r2_um"), once(_circle, r2, f"r2 {r2:.0f} µm", C_R2, 5.0)))
        out.append((p.orbit(plane, "path_um"), rr.LineStrips2D.from_fields(colors=_rgba([C_X]), radii=[1.0])))
        out.append((p.uv("planes", plane), once(_flip)))
        out.append((f"{p.uv('planes', plane)}/clearance_um", once(_circle, clear, f"{tdb} clearance {clear:.0f} µm", C_CLEAR)))
        # Bode: speed (Hz) scaled so that 0..max speed spans about 0..clearance on screen.
        sx = max(clear, 100.0) / max(speed_max_hz, 1.0)
        out.append((p.runup(plane, "bode_amp_um"), once(_flip, sx)))
        out.append((p.runup(plane, "bode_phase_deg"), rr.Transform3D(scale=[360.0 / max(speed_max_hz, 1.0), -1.0, 1.0])))
        out.append((p.runup(plane, "polar_um"), once(_flip)))
        out.append((p.runup(plane, "polar_um/clearance_um"), once(_circle, clear, f"{tdb} clearance {clear:.0f} µm", C_CLEAR)))
        for q, ymax, unit in (("bode_amp_um", clear, "µm"), ("bode_phase_deg", 180.0, "°")):
            ymin = 0.0 if unit == "µm" else -180.0
            lift = 0.04 * (ymax - ymin)  # tick labels just above the axis, inside the view
            ticks = [(f, ymin + lift) for f in np.linspace(0, speed_max_hz, 6)[1:]]
            out.append((p.runup(plane, f"{q}/axes"), rr.LineStrips2D(
                strips=[[[0, ymin], [speed_max_hz, ymin]], [[0, ymin], [0, ymax]]], colors=_rgba([(160, 160, 160)]))))
            out.append((p.runup(plane, f"{q}/ticks"), rr.Points2D(
                ticks + [(0.0, ymax)], labels=[f"{f:.0f} Hz" for f, _ in ticks] + [f"{ymax:.0f} {unit}"],
                colors=_rgba([(160, 160, 160)]), radii=[0.5], show_labels=True)))
    for tdb in layout.tdbs:
        clear = layout.clearance_m[tdb] * UM_PER_M
        line(p.tdb(tdb, "radius_um"), f"{tdb} radius (µm, monitor estimate)", C_R, 1.5)
        line(p.tdb(tdb, "mean_radius_um"), f"{tdb} mean radius (µm, monitor)", (0, 100, 0))
        line(p.tdb(tdb, "r1_um"), "r1 detect (µm)", C_R1)
        line(p.tdb(tdb, "r2_um"), "r2 release (µm)", C_R2)
        line(p.tdb(tdb, "clearance_um"), f"{tdb} clearance (µm)", C_CLEAR)
        line(p.tdb(tdb, "amp_1x_um"), f"{tdb} 1X amplitude (µm)", colour[tdb])
        line(p.tdb(tdb, "amp_2x_um"), f"{tdb} 2X amplitude (µm)", (120, 120, 200))
        line(p.tdb(tdb, "phase_1x_deg"), f"{tdb} 1X phase (°)", colour[tdb])
        out.append((f"{p.uv('tdb', tdb)}/point_um", rr.Points2D.from_fields(radii=[POINT_RADIUS_UM],
                                                                           colors=_rgba([colour[tdb]]))))
        line(p.tdb(tdb, "duty/contact_time_s"), f"{tdb} contact time (s)", C_CLEAR)
        line(p.tdb(tdb, "duty/whirl_cycles"), f"{tdb} whirl cycles in contact", C_Y)
        out.append((p.uv("tdb", tdb), once(_flip)))
        out.append((f"{p.uv('tdb', tdb)}/clearance_um", once(_circle, clear, f"{tdb} clearance {clear:.0f} µm", C_CLEAR)))
        out.append((p.tdb(tdb, "contact"), rr.StateConfiguration(values=list(CONTACT_COLORS),
                                                                 colors=_rgba(list(CONTACT_COLORS.values())))))
        out.append((p.truth_tdb(tdb, "orbit"), once(_flip)))
        out.append((p.truth_tdb(tdb, "orbit/clearance_um"), once(_circle, clear, f"{tdb} clearance {clear:.0f} µm", C_CLEAR)))
        out.append((p.truth_tdb(tdb, "orbit/r1_um"), once(_circle, r1, f"r1 {r1:.0f} µm", C_R1, 25.0)))
        out.append((p.truth_tdb(tdb, "orbit/r2_um"), once(_circle, r2, f"r2 {r2:.0f} µm", C_R2, 5.0)))
        out.append((p.truth_tdb(tdb, "orbit/path_um"), rr.LineStrips2D.from_fields(colors=_rgba([C_TRUTH]), radii=[1.0])))
    tdb_colours = [colour[t] for t in layout.tdbs]
    out.append((p.truth_tdbs("radius_um"), rr.SeriesLines(names=[f"TRUTH {t} radius (µm)" for t in layout.tdbs],
                                                          colors=_rgba(tdb_colours))))
    out.append((p.truth_tdbs("contact_force_n"), rr.SeriesLines(
        names=[f"TRUTH {t} normal contact force (N)" for t in layout.tdbs], colors=_rgba(tdb_colours))))
    out.append((p.currents, rr.SeriesLines(names=[f"{a} control current (A)" for a in layout.axes],
                                           colors=_rgba(list(C_AXES[:len(layout.axes)])))))
    for axis, color in zip(layout.axes, C_AXES, strict=False):
        line(p.compensation(f"pssc/{axis}/amplitude_a"), f"PSSC {axis} amplitude (A)", color)
        line(p.compensation(f"pssc/{axis}/beta_deg"), f"PSSC {axis} β (°)", color)
    out.append((p.truth("compensation/pssc_a"), rr.SeriesLines(names=[f"TRUTH PSSC {a} (A)" for a in layout.axes],
                                                                colors=_rgba(list(C_AXES[:len(layout.axes)])))))
    out.append((p.truth("compensation/smc_um"), rr.SeriesLines(names=[f"TRUTH SMC {a} term (µm)" for a in layout.axes],
                                                                colors=_rgba(list(C_AXES[:len(layout.axes)])))))
    line(p.compensation("smc/epsilon_per_s"), "SMC ε (1/s)", C_Y)
    line(p.speed("channel_hz"), "speed, drive channel (Hz)", C_X)
    line(p.speed("monitor_hz"), "speed, monitor (Hz)", C_Y)
    line(p.status("advisory/predicted_rub_force_n"), "predicted steady rub force (N, rig model)", C_CLEAR)
    out.append((p.status("contact"), rr.StateConfiguration(values=list(CONTACT_COLORS),
                                                           colors=_rgba(list(CONTACT_COLORS.values())))))
    for kind in ("pssc", "smc"):
        out.append((p.compensation(f"{kind}/state"), rr.StateConfiguration(
            values=["on", "off", "off (TTL lapsed)", "off (cancelled)"],
            colors=_rgba([(214, 39, 40), (128, 128, 128), (128, 128, 128), (128, 128, 128)]))))
    out.append((f"{p.rig}/about", rr.TextDocument(units_note(layout), media_type="text/markdown")))
    return out


def units_note(layout: RigLayout) -> str:
    tdbs = ", ".join(f"{t} {layout.clearance_m[t] * UM_PER_M:.0f} µm" for t in layout.tdbs)
    return (f"# {layout.rig_id}\n\n"
            "Units are the last part of each entity name: `_um` micrometres, `_deg` degrees, `_a` amperes, "
            "`_n` newtons, `_hz` hertz, `_s` seconds.\n\n"
            "Timelines: `source_time` is the rig clock (a block's first-sample time + k/fs), `log_time` the wall "
            "clock when the message was logged.\n\n"
            f"- Sensor planes {', '.join(layout.planes)}: x, y every sample (daq frames); radius, mean radius, 1X/2X "
            "and the (u, v) point from the monitor's status.\n"
            f"- TDB planes {', '.join(layout.tdbs)} (clearances {tdbs}): radius estimated by the monitor; "
            f"r1 {layout.detect_radius_m * UM_PER_M:.0f} µm / r2 {layout.release_radius_m * UM_PER_M:.0f} µm "
            "from the rig file (relevitation.detect_radius_m / release_radius_m) unless the monitor sends its own.\n"
            "- 2D views draw y up (the rig's y is vertical, up).\n"
            "- Everything under `truth/` is simulation truth (sim_rig only), never a measurement.\n")
