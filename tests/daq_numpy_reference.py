"""The numpy formulation of daq's calibration core that the compiled kernel (daq.kernel) replaced, kept as
the reference the kernel is tested against (tests/test_daq_kernel.py): the same checks and numbers in many
whole-block numpy operations. Not used by any service."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bus import codec
from bus.subscriber import SequenceTracker
from daq.calibration import Calibration, CheckLimits, Frame, tally_fault_blocks


class SensorChecks:
    """Per-channel fault bits of consecutive blocks. Keeps, per probe, the last value and how many
    samples it has been unchanged, so a stuck probe is found across block boundaries."""

    def __init__(self, cal: Calibration, limits: CheckLimits | None = None):
        limits = limits or CheckLimits()
        if limits.stuck_window_samples < 2:
            raise ValueError("stuck_window_samples must be >= 2")
        self.cal = cal
        self.limits = limits
        n = len(cal.probe_names)
        self._last = np.full(n, np.nan)
        self._run = np.zeros(n, dtype=np.int64)  # trailing unchanged transitions per probe

    def probes(self, volts: np.ndarray, present: np.ndarray) -> np.ndarray:
        """Fault masks (uint32, one per probe) of a (probes, N) block; `present[i]` False means the
        channel was missing from the block (all of it a dropout)."""
        lo, hi = self.cal.range_v
        v = np.asarray(volts, dtype=np.float64)
        faults = np.zeros(v.shape[0], dtype=np.uint32)
        finite = np.isfinite(v)
        faults[~finite.all(axis=1)] |= codec.FAULT_NAN
        zero = v == 0.0  # a driver or ADC reports exactly 0 V for a lost probe or sample
        faults[zero.any(axis=1)] |= codec.FAULT_DROPOUT
        with np.errstate(invalid="ignore"):
            outside = finite & ~zero & ((v < lo) | (v > hi))
        faults[outside.any(axis=1)] |= codec.FAULT_OUT_OF_RANGE
        faults[self._stuck(v)] |= codec.FAULT_STUCK
        faults[~present] = codec.FAULT_DROPOUT
        return faults

    def _stuck(self, v: np.ndarray) -> np.ndarray:
        n_probes, n = v.shape
        need = self.limits.stuck_window_samples - 1  # unchanged transitions in a stuck window
        ext = np.concatenate([self._last[:, None], v], axis=1)
        with np.errstate(invalid="ignore"):
            changed = ~(np.abs(np.diff(ext, axis=1)) <= self.limits.stuck_tolerance_v)
        # NaN compares unequal, so a NaN breaks a run (and is flagged NAN on its own).
        out = np.zeros(n_probes, dtype=bool)
        # A live probe changes at every sample: only rows with an unchanged step need the run scan.
        quiet_rows = np.flatnonzero(~changed.all(axis=1))
        self._run[:] = np.where(changed.all(axis=1), 0, self._run)
        for i in quiet_rows:
            idx = np.flatnonzero(changed[i])
            if idx.size == 0:
                run_max = self._run[i] + n
                self._run[i] = run_max
            else:
                runs = [self._run[i] + idx[0]]
                if idx.size > 1:
                    runs.append(int(np.max(np.diff(idx))) - 1)
                self._run[i] = n - 1 - idx[-1]
                runs.append(self._run[i])
                run_max = max(runs)
            out[i] = run_max >= need
        self._last = ext[:, -1].copy()
        return out


class NumpyDaqCore:
    """daq.calibration.DaqCore as it was before the compiled kernel: calibration + checks + gap counting."""

    def __init__(self, cal: Calibration, limits: CheckLimits | None = None):
        self.cal = cal
        self.checks = SensorChecks(cal, limits)
        self.sequences = SequenceTracker()
        self.blocks = 0
        self.fault_blocks: dict[str, int] = {}
        k = 2 * len(cal.planes)
        self._volts_to_xy = np.zeros((k, k))
        for p, pl in enumerate(cal.planes):
            self._volts_to_xy[2 * p:2 * p + 2, 2 * p:2 * p + 2] = pl.volts_to_xy_per_v

    @property
    def gaps_total(self) -> int:
        return self.sequences.total_gaps

    def process(self, sequence: int, source_time_s: float, sample_rate_hz: float,
                channel_names: Sequence[str], data: np.ndarray) -> Frame:
        raw = np.asarray(data, dtype=np.float32)
        n = raw.shape[1]
        pos = {nm: i for i, nm in enumerate(channel_names)}
        probe_idx = np.array([pos.get(nm, -1) for nm in self.cal.probe_names])
        other_idx = np.array([pos.get(c.name, -1) for c in self.cal.passthrough])
        present = probe_idx >= 0
        volts = np.where(present[:, None], raw[np.maximum(probe_idx, 0)], np.nan)
        probe_faults = self.checks.probes(volts, present)

        base = 2 * len(self.cal.planes)
        out = np.empty((base + len(self.cal.passthrough), n), dtype=np.float32)
        faults = np.zeros(out.shape[0], dtype=np.uint32)
        # Non-finite volts are zeroed first: in the block-diagonal product 0 * NaN would spread a
        # NaN to every plane. Their own plane is withheld below.
        dv = np.where(np.isfinite(volts), volts - self.cal.offset_v, 0.0)
        out[:base] = self._volts_to_xy @ dv
        plane_faults = np.repeat(probe_faults[0::2] | probe_faults[1::2], 2)
        out[:base][plane_faults != 0] = np.nan  # never a displacement from a faulted probe
        faults[:base] = plane_faults
        have = other_idx >= 0
        out[base:] = np.where(have[:, None], raw[np.maximum(other_idx, 0)], np.nan)
        faults[base:] = np.where(have, np.where(np.isfinite(out[base:]).all(axis=1), 0, codec.FAULT_NAN),
                                 codec.FAULT_DROPOUT)

        gap = self.sequences.update("raw", int(sequence))
        self.blocks += 1
        tally_fault_blocks(self.fault_blocks, self.cal.probe_names, probe_faults)
        return Frame(int(sequence), float(source_time_s), float(sample_rate_hz), out, faults,
                     probe_faults, gap, self.gaps_total)
