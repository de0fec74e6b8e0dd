"""Calibration and sensor checks: raw probe volts to x/y metres per plane, per-channel fault flags.

Pure: numpy in, numpy/dataclasses out, no I/O, deterministic. The node (daq.node) feeds blocks in
arrival order and turns `Frame`s into FrameBlocks.

Probe model (rig YAML `sensors`): volts = offset_v + sensitivity_v_per_m * d, where d is the
displacement along the probe axis, d = x sin(a) + y cos(a), a the probe angle from vertical
(x horizontal, y up). The two probes of a plane give a 2x2 system that is inverted once.

A faulted probe is never turned into a displacement: both x and y of its plane are NaN for the
whole block and carry the probe's fault bits (the bus contract accepts NaN only in a faulted channel).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from bus import codec
from bus.codec import Channel
from bus.subscriber import SequenceTracker
from rigconfig import Rig
from rigmodel.geometry import axis_unit_vectors

FAULT_NAMES = {
    codec.FAULT_OUT_OF_RANGE: "out_of_range",
    codec.FAULT_STUCK: "stuck",
    codec.FAULT_NAN: "nan",
    codec.FAULT_DROPOUT: "dropout",
}
# Channels daq passes through unchanged (already SI: A, Hz; the keyphasor stays volts because
# turning pulses into a shaft angle is signal analysis, which belongs to monitor).
PASSTHROUGH_CHANNELS: tuple[Channel, ...] = tuple(c for c in codec.RAW_CHANNELS if c not in codec.PROBE_CHANNELS)


@dataclass(frozen=True)
class PlaneCalibration:
    name: str
    probes: tuple[str, str]
    angles_deg: tuple[float, float]
    # xy_m = volts_to_xy_per_v @ (volts - offset_v); the inverse of the probe geometry over sensitivity.
    volts_to_xy_per_v: np.ndarray = field(compare=False)


@dataclass(frozen=True)
class Calibration:
    offset_v: float
    sensitivity_v_per_m: float
    range_v: tuple[float, float]
    planes: tuple[PlaneCalibration, ...]
    passthrough: tuple[Channel, ...] = PASSTHROUGH_CHANNELS

    @classmethod
    def from_rig(cls, rig: Rig) -> Calibration:
        s = rig.sensors
        planes = []
        for pl in s.planes:
            geometry = axis_unit_vectors([pr.angle_deg for pr in pl.probes])  # rows: probe; d = geometry @ [x, y]
            planes.append(PlaneCalibration(
                pl.name, tuple(pr.name for pr in pl.probes), tuple(pr.angle_deg for pr in pl.probes),
                np.linalg.inv(geometry) / s.sensitivity_v_per_m))
        return cls(s.offset_v, s.sensitivity_v_per_m, tuple(s.range_v), tuple(planes))

    @property
    def probe_names(self) -> tuple[str, ...]:
        return tuple(p for pl in self.planes for p in pl.probes)

    @property
    def frame_channels(self) -> tuple[Channel, ...]:
        xy = tuple(Channel(f"{pl.name}_{ax}", "m") for pl in self.planes for ax in ("x", "y"))
        return xy + self.passthrough

    def to_json(self) -> str:
        """What a recording embeds so that a replay can check or redo the calibration."""
        return json.dumps({
            "model": "volts = offset_v + sensitivity_v_per_m * (x sin(a) + y cos(a)), a from vertical",
            "offset_v": self.offset_v, "sensitivity_v_per_m": self.sensitivity_v_per_m,
            "range_v": list(self.range_v),
            "planes": [{"name": p.name, "probes": list(p.probes), "angles_deg": list(p.angles_deg),
                        "volts_to_xy_per_v": p.volts_to_xy_per_v.tolist()} for p in self.planes],
            "frame_channels": [[c.name, c.unit] for c in self.frame_channels],
        }, indent=1)

    def probe_volts(self, x_m: np.ndarray, y_m: np.ndarray, plane: int) -> np.ndarray:
        """The forward model (tests, synthetic sources): (2, N) probe volts of a plane."""
        u = axis_unit_vectors(self.planes[plane].angles_deg)
        d = np.outer(u[:, 0], x_m) + np.outer(u[:, 1], y_m)
        return self.offset_v + self.sensitivity_v_per_m * d


@dataclass(frozen=True)
class CheckLimits:
    # STUCK: this many consecutive samples within stuck_tolerance_v of each other. 500 samples are
    # 50 ms at 10 kHz, more than one revolution above 20 Hz; a live probe with 5 mV noise never
    # holds a float32 value that long.
    stuck_window_samples: int = 500
    stuck_tolerance_v: float = 0.0


@dataclass(frozen=True)
class Frame:
    """One calibrated block: (channels, N) float32 in `Calibration.frame_channels` order."""

    sequence: int
    source_time_s: float
    sample_rate_hz: float
    data: np.ndarray
    channel_faults: np.ndarray  # uint32 per frame channel
    probe_faults: np.ndarray    # uint32 per probe (before mapping to planes)
    gap_before: int
    gaps_total: int

    @property
    def valid(self) -> bool:
        return not self.channel_faults.any()


_KERNEL = None


def _kernel():
    """daq.kernel, imported with the first core rather than with this module: the tools that only need a
    Calibration (record, info) start without loading numba. A module global, not an attribute of the
    core, so that a core can still be deep-copied."""
    global _KERNEL
    if _KERNEL is None:
        from daq import kernel

        _KERNEL = kernel
    return _KERNEL


class DaqCore:
    """Calibration + checks + sequence-gap counting for a stream of raw blocks in order.

    The per-sample work is one call of the compiled daq.kernel.calibrate_block per block. The checks
    keep, per probe, the last value and how many samples it has been unchanged, so a stuck probe is
    found across block boundaries."""

    def __init__(self, cal: Calibration, limits: CheckLimits = CheckLimits()):
        if limits.stuck_window_samples < 2:
            raise ValueError("stuck_window_samples must be >= 2")
        K = _kernel()
        self.cal = cal
        self.limits = limits
        self.sequences = SequenceTracker()
        self.blocks = 0
        self.fault_blocks: dict[str, int] = {}  # "<channel>:<fault>" -> blocks flagged
        self._index_cache: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray, int]] = {}
        n_probes = len(cal.probe_names)
        if any(len(pl.probes) != K.PROBES_PER_PLANE for pl in cal.planes):
            raise ValueError(f"every sensor plane needs {K.PROBES_PER_PLANE} probes")
        self._prm = np.zeros(K.N_PRM)
        self._prm[K.P_OFFSET_V] = cal.offset_v
        self._prm[K.P_RANGE_LO_V], self._prm[K.P_RANGE_HI_V] = cal.range_v
        self._prm[K.P_STUCK_TOLERANCE_V] = limits.stuck_tolerance_v
        self._prm[K.P_STUCK_TRANSITIONS] = limits.stuck_window_samples - 1  # unchanged transitions in a stuck window
        self._volts_to_xy = np.ascontiguousarray(np.stack([pl.volts_to_xy_per_v for pl in cal.planes]), dtype=np.float64)
        self._last_v = np.full(n_probes, np.nan)         # per probe: the last sample seen
        self._run = np.zeros(n_probes, dtype=np.int64)   # per probe: trailing unchanged transitions
        self._n_rows = len(cal.frame_channels)

    @property
    def gaps_total(self) -> int:
        return self.sequences.total_gaps

    def _indices(self, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, int]:
        """Row of each probe and pass-through channel in a raw block (kernel.MISSING: missing), and the
        number of rows the block needs for them."""
        got = self._index_cache.get(names)
        if got is None:
            pos = {n: i for i, n in enumerate(names)}
            missing = _kernel().MISSING
            probes = np.array([pos.get(n, missing) for n in self.cal.probe_names], dtype=np.int64)
            other = np.array([pos.get(c.name, missing) for c in self.cal.passthrough], dtype=np.int64)
            rows = 1 + max(int(probes.max(initial=-1)), int(other.max(initial=-1)))
            if len(self._index_cache) >= 16:  # a peer sending ever new layouts must not grow memory
                self._index_cache.clear()
            got = self._index_cache[names] = (probes, other, rows)
        return got

    def process(self, sequence: int, source_time_s: float, sample_rate_hz: float,
                channel_names: Sequence[str], data: np.ndarray) -> Frame:
        raw = np.ascontiguousarray(data, dtype=np.float32)  # C order: one compiled variant per writability
        if raw.ndim != 2:
            raise ValueError(f"raw block must be 2-D (channels, samples), got shape {raw.shape}")
        probe_row, other_row, rows = self._indices(tuple(channel_names))
        if rows > raw.shape[0]:
            raise ValueError(f"raw block has {raw.shape[0]} rows, its channel names need {rows}")
        n = raw.shape[1]
        out = np.empty((self._n_rows, n), dtype=np.float32)
        faults = np.empty(self._n_rows, dtype=np.uint32)
        probe_faults = np.empty(len(probe_row), dtype=np.uint32)
        any_fault = _kernel().calibrate_block(raw, probe_row, other_row, self._prm, self._volts_to_xy, self._last_v,
                                             self._run, out, faults, probe_faults)

        gap = self.sequences.update("raw", int(sequence))
        self.blocks += 1
        if any_fault:
            tally_fault_blocks(self.fault_blocks, self.cal.probe_names, probe_faults)
        return Frame(int(sequence), float(source_time_s), float(sample_rate_hz), out, faults,
                     probe_faults, gap, self.gaps_total)


def tally_fault_blocks(counts: dict[str, int], probe_names: Sequence[str], probe_faults: np.ndarray) -> None:
    """Count one block per probe and fault kind it is flagged with (`<probe>:<kind>`, FAULT_NAMES)."""
    for i in np.flatnonzero(probe_faults):
        for bit, label in FAULT_NAMES.items():
            if probe_faults[i] & bit:
                key = f"{probe_names[i]}:{label}"
                counts[key] = counts.get(key, 0) + 1


def warm_up(cal: Calibration, limits: CheckLimits = CheckLimits()) -> float:
    """Compile the block kernel (or load it from numba's cache) on zero blocks of a throwaway core, so the
    first real block does not stall daq (a cold compile takes seconds). Both variants daq feeds it: a
    read-only block (bus.codec.decode_block's view of the payload) and a writable one (block_array, UDP).
    Returns the seconds it took."""
    t0 = time.perf_counter()
    core = DaqCore(cal, limits)
    block = np.zeros((len(codec.RAW_CHANNELS), codec.DEFAULT_BLOCK_SAMPLES), dtype=np.float32)
    core.process(0, 0.0, 1.0, codec.RAW_CHANNEL_NAMES, block)
    block.flags.writeable = False
    core.process(1, 0.0, 1.0, codec.RAW_CHANNEL_NAMES, block)
    return time.perf_counter() - t0


def naive_calibrate(cal: Calibration, channel_names: Sequence[str], data) -> list[list[float]]:
    """Per-sample pure-Python calibration, the benchmark baseline (no checks): what a first
    implementation without numpy would do."""
    pos = {n: i for i, n in enumerate(channel_names)}
    rows = []
    for pl in cal.planes:
        m = pl.volts_to_xy_per_v.tolist()
        r0, r1 = data[pos[pl.probes[0]]], data[pos[pl.probes[1]]]
        xs, ys = [], []
        for k in range(len(r0)):
            a, b = float(r0[k]) - cal.offset_v, float(r1[k]) - cal.offset_v
            xs.append(m[0][0] * a + m[0][1] * b)
            ys.append(m[1][0] * a + m[1][1] * b)
        rows += [xs, ys]
    return rows
