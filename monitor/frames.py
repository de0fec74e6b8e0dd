"""FrameInput from what the monitor is fed: a daq Frame (in-process runs), a decoded bus FrameBlock (the node,
a replay), or raw rig blocks run through daq's calibration and checks (what the bus would carry)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from bus import codec
from daq.calibration import Calibration, DaqCore, Frame
from monitor.api import FrameInput


def from_daq_frame(frame: Frame, channel_names: Sequence[str]) -> FrameInput:
    """A daq.calibration.Frame; `channel_names` = Calibration.frame_channels' names (the frame's row order)."""
    return FrameInput(sequence=int(frame.sequence), t0_s=float(frame.source_time_s),
                      sample_rate_hz=float(frame.sample_rate_hz), channel_names=tuple(channel_names),
                      data=frame.data, channel_faults=np.asarray(frame.channel_faults, dtype=np.uint32),
                      gap_before=int(frame.gap_before))


def from_frame_block(msg) -> FrameInput:
    """A decoded bus FrameBlock (bus.codec.decode, strict): samples through bus.codec.block_array."""
    return FrameInput(sequence=int(msg.header.sequence), t0_s=float(msg.header.source_time_s),
                      sample_rate_hz=float(msg.sample_rate_hz), channel_names=tuple(msg.channel_names),
                      data=codec.block_array(msg), channel_faults=np.asarray(msg.channel_faults, dtype=np.uint32),
                      gap_before=int(msg.gap_before))


def from_block(block: codec.Block, samples: np.ndarray) -> FrameInput:
    """A FrameBlock as bus.codec.decode_block gives it (the node's subscriber): the same FrameInput as
    `from_frame_block` of the decoded message, its samples a copy of its own (float32, writable)."""
    h = block.header
    return FrameInput(sequence=int(h.sequence), t0_s=float(h.source_time_s), sample_rate_hz=float(block.sample_rate_hz),
                      channel_names=block.channel_names, data=samples.copy(),
                      channel_faults=np.array(block.channel_faults, dtype=np.uint32), gap_before=int(block.gap_before))


def frames_from_raw(cal: Calibration, raw: np.ndarray, t0_s: float, sample_rate_hz: float, *,
                    raw_names: Sequence[str] = codec.RAW_CHANNEL_NAMES, block: int = codec.DEFAULT_BLOCK_SAMPLES,
                    daq: DaqCore | None = None, first_sequence: int = 0) -> Iterator[FrameInput]:
    """Raw channels (rows in `raw_names` order, e.g. a simulated rig's volts) cut into bus-sized blocks and
    calibrated/checked by daq, as FrameInputs: what the monitor sees on the bus. Pass the same `daq` across
    calls to continue a stream (its sensor checks carry state across blocks)."""
    daq = daq if daq is not None else DaqCore(cal)
    names = tuple(c.name for c in cal.frame_channels)
    raw = np.asarray(raw)
    n = raw.shape[1]
    for i, a in enumerate(range(0, n, block)):
        b = min(a + block, n)
        f = daq.process(first_sequence + i, t0_s + a / sample_rate_hz, sample_rate_hz, raw_names, raw[:, a:b])
        yield from_daq_frame(f, names)
