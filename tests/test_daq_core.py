"""daq pure cores without a bus: calibration, sensor checks, reorder window, UDP frame codec."""

import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import codec
from daq import udp_frame
from daq.calibration import Calibration, CheckLimits, DaqCore, naive_calibrate
from daq.reorder import ReorderWindow
from rigconfig import load_rig

RIG = load_rig()
CAL = Calibration.from_rig(RIG)
FS = 10_000.0
N = 100


def synthetic_raw(x_m, y_m, rng=None, noise_v=0.0):
    """(14, N) raw block whose 8 probes see displacements x_m[p], y_m[p] (arrays per plane)."""
    n = x_m.shape[1]
    raw = np.zeros((len(codec.RAW_CHANNELS), n), dtype=np.float64)
    for p in range(len(CAL.planes)):
        raw[2 * p:2 * p + 2] = CAL.probe_volts(x_m[p], y_m[p], p)
    if rng is not None:
        raw[codec.RAW_PROBES] += rng.normal(0, noise_v, (len(codec.PROBE_CHANNELS), n))
    raw[codec.RAW_CURRENTS] = 0.7
    raw[codec.RAW_SPEED] = 28.0
    raw[codec.RAW_KEYPHASOR] = np.where(np.arange(n) % 50 == 0, 5.0, 0.0)
    return raw.astype(np.float32)


def orbit(n=N, k0=0, radius_m=2e-4, phase=0.0):
    t = (k0 + np.arange(n)) / FS
    w = 2 * np.pi * 28.0
    x = np.stack([radius_m * np.cos(w * t + phase + p) for p in range(4)])
    y = np.stack([radius_m * np.sin(w * t + phase + p) - 1.5e-4 for p in range(4)])
    return x, y


def test_probe_geometry_matches_the_yaml_angles():
    # S1 at +45 deg reads (x + y)/sqrt(2); a pure +x displacement of 1e-4 m moves it +sens*7.07e-5 V.
    v = CAL.probe_volts(np.array([1e-4]), np.array([0.0]), 0)
    assert v[0, 0] == pytest.approx(RIG.sensors.offset_v + RIG.sensors.sensitivity_v_per_m * 1e-4 / np.sqrt(2))
    assert v[1, 0] == pytest.approx(RIG.sensors.offset_v + RIG.sensors.sensitivity_v_per_m * 1e-4 * np.sin(np.deg2rad(-45)))


def test_calibrated_xy_equal_known_displacements_within_float32_quantisation():
    x, y = orbit()
    frame = DaqCore(CAL).process(1, 0.0, FS, codec.RAW_CHANNEL_NAMES, synthetic_raw(x, y))
    assert frame.valid and frame.gap_before == 0
    names = [c.name for c in CAL.frame_channels]
    # float32 at 10 V has a step of 9.5e-7 V, i.e. 1.2e-10 m at 7874 V/m: 1e-9 m is generous.
    for p, pl in enumerate(CAL.planes):
        np.testing.assert_allclose(frame.data[names.index(f"{pl.name}_x")], x[p], atol=1e-9)
        np.testing.assert_allclose(frame.data[names.index(f"{pl.name}_y")], y[p], atol=1e-9)
    np.testing.assert_array_equal(frame.data[names.index("speed")], 28.0)


def test_calibrated_xy_agree_within_the_sensor_noise():
    rng = np.random.default_rng(1)
    noise = RIG.sensors.noise_v_rms
    core = DaqCore(CAL)
    errs = []
    for k in range(20):
        x, y = orbit(k0=k * N)
        f = core.process(k, k * N / FS, FS, codec.RAW_CHANNEL_NAMES, synthetic_raw(x, y, rng, noise))
        assert f.valid
        errs.append(f.data[0] - x[0])
    # x = (d0 + d1)/sqrt(2) noise rms = noise/sens (the 2x2 inverse of a 90 deg pair is orthonormal).
    expected = noise / RIG.sensors.sensitivity_v_per_m
    assert np.std(np.concatenate(errs)) == pytest.approx(expected, rel=0.1)


@pytest.mark.parametrize("fault, bit", [
    ("range", codec.FAULT_OUT_OF_RANGE), ("nan", codec.FAULT_NAN), ("zero", codec.FAULT_DROPOUT)])
def test_a_faulted_probe_is_flagged_and_its_plane_never_converted(fault, bit):
    x, y = orbit()
    raw = synthetic_raw(x, y)
    value = {"range": 19.9, "nan": np.nan, "zero": 0.0}[fault]
    raw[codec.RAW_CHANNEL_NAMES.index("S3"), 37] = value  # one sample
    f = DaqCore(CAL).process(1, 0.0, FS, codec.RAW_CHANNEL_NAMES, raw)
    assert f.probe_faults[2] == bit and not f.probe_faults[[0, 1, 3, 4, 5, 6, 7]].any()
    assert f.channel_faults[2] == f.channel_faults[3] == bit
    assert np.isnan(f.data[2:4]).all()           # plane S3S4 withheld entirely
    assert np.isfinite(f.data[[0, 1, 4, 5, 6, 7]]).all() and not f.channel_faults[[0, 1, 4, 5, 6, 7]].any()
    assert not f.valid
    # The frame satisfies the strict bus contract.
    msg = codec.frame_block(codec.make_header("r", 1, 0.0, "daq"), FS, f.data, CAL.frame_channels,
                            channel_faults=f.channel_faults.tolist())
    codec.decode(type(msg), codec.encode(msg))


def test_a_stuck_probe_is_found_across_block_boundaries():
    core = DaqCore(CAL, CheckLimits(stuck_window_samples=150))
    x, y = orbit(n=300)
    raw = synthetic_raw(x, y)
    raw[codec.RAW_CHANNEL_NAMES.index("S6"), 60:] = 10.2  # S6 freezes at sample 60: 240 equal samples over the two blocks
    first = core.process(1, 0.0, FS, codec.RAW_CHANNEL_NAMES, raw[:, :150])
    assert not first.probe_faults.any()  # 90 equal samples so far: not yet stuck
    second = core.process(2, 0.015, FS, codec.RAW_CHANNEL_NAMES, raw[:, 150:])
    assert second.probe_faults[5] == codec.FAULT_STUCK and second.probe_faults.sum() == codec.FAULT_STUCK
    assert np.isnan(second.data[4:6]).all()
    assert core.fault_blocks == {"S6:stuck": 1}


def test_a_missing_channel_is_a_dropout_and_gaps_are_counted():
    core = DaqCore(CAL)
    x, y = orbit()
    raw = synthetic_raw(x, y)
    keep = [i for i, n in enumerate(codec.RAW_CHANNEL_NAMES) if n not in ("S8", "speed")]
    names = [codec.RAW_CHANNEL_NAMES[i] for i in keep]
    core.process(10, 0.0, FS, names, raw[keep])
    f = core.process(13, 0.03, FS, names, raw[keep])
    assert f.probe_faults[7] == codec.FAULT_DROPOUT
    names_out = [c.name for c in CAL.frame_channels]
    assert f.channel_faults[names_out.index("speed")] == codec.FAULT_DROPOUT
    assert f.gap_before == 2 and f.gaps_total == 2


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from([0.0, np.nan, np.inf, -1e30, 1e30, 10.0, 25.0]), min_size=1, max_size=20),
       st.integers(0, 13))
def test_hostile_samples_never_escape_as_unflagged_non_finite_values(values, channel):
    x, y = orbit()
    raw = synthetic_raw(x, y)
    raw[channel, :len(values)] = values
    f = DaqCore(CAL).process(1, 0.0, FS, codec.RAW_CHANNEL_NAMES, raw)
    bad = ~np.isfinite(f.data).all(axis=1)
    assert not (bad & (f.channel_faults == 0)).any()  # the bus contract: NaN only in a faulted channel
    # Every calibrated displacement comes from in-range probes only: bounded by the linear range.
    ok = f.channel_faults[:8] == 0
    assert (np.abs(f.data[:8][ok]) < 2e-3).all()


def test_naive_baseline_agrees_with_the_vectorised_calibration():
    x, y = orbit()
    raw = synthetic_raw(x, y)
    f = DaqCore(CAL).process(1, 0.0, FS, codec.RAW_CHANNEL_NAMES, raw)
    np.testing.assert_allclose(np.array(naive_calibrate(CAL, codec.RAW_CHANNEL_NAMES, raw)), f.data[:8],
                               atol=1e-9)


# -- reorder window -------------------------------------------------------------------------


def test_reorder_window_releases_in_order_and_drops_late_and_duplicates():
    w = ReorderWindow(depth=4, max_wait_s=1.0)
    out = []
    for seq in [1, 3, 2, 2, 5, 4, 1, 6]:
        out += [s for s, _ in w.push(seq, seq, 0.0)]
    assert out == [1, 2, 3, 4, 5, 6]
    # The second 2 is a duplicate at once; the old 1, 5 behind (more than depth 4), is held as a
    # candidate track of its own until `confirm` (3) on-track frames outvote it: a duplicate too.
    assert w.duplicates == 1 and w.candidates == 1
    w.push(7, 7, 0.0)
    w.push(8, 8, 0.0)
    assert w.candidates == 0 and w.duplicates == 2 and w.late == 0
    w.push(10, 10, 0.0)
    assert w.push(10, 10, 0.0) == [] and w.duplicates == 3  # a copy of one still waiting
    assert [s for s, _ in w.poll(2.0)] == [10] and w.skipped == 1
    assert w.push(9, 9, 2.0) == [] and w.late == 1  # 9 was given up: late, not a duplicate


def test_reorder_window_gives_up_on_a_lost_frame_when_full_or_after_the_wait():
    w = ReorderWindow(depth=2, max_wait_s=0.05)
    assert w.push(1, "a", 0.0) == [(1, "a")]
    assert w.push(3, "c", 0.0) == [] and w.push(4, "d", 0.0) == []
    assert w.push(5, "e", 0.0) == [] and w.candidates == 1  # beyond the window: held apart
    assert [s for s, _ in w.poll(0.06)] == [3, 4, 5]  # 2 given up after the wait; 5 joins
    assert w.skipped == 1
    assert w.push(9, "i", 0.07) == [] and w.push(10, "j", 0.07) == []
    assert [s for s, _ in w.push(11, "k", 0.07)] == [9, 10, 11]  # a 3-frame loss burst, confirmed
    assert w.skipped == 4 and w.resyncs == 0
    assert w.push(13, "m", 1.0) == []
    assert w.poll(1.01) == [] and [s for s, _ in w.poll(1.06)] == [13]
    assert w.skipped == 5 and w.waiting == 0


def test_reorder_window_restarts_when_the_producer_restarts():
    w = ReorderWindow(depth=4, confirm=3)
    w.push(50_000, 0, 0.0)
    assert w.push(0, 0, 0.0) == [] and w.push(1, 1, 0.0) == []  # held until `confirm` agree
    assert [s for s, _ in w.push(2, 2, 0.0)] == [0, 1, 2] and w.restarts == w.resyncs == 1
    assert w.resync_at.pop(0).expected == 50_001


# -- UDP frame codec ------------------------------------------------------------------------


def _frame(seq=7, n=25):
    data = np.arange(14 * n, dtype=np.float32).reshape(14, n)
    return udp_frame.UdpFrame(udp_frame.rig_hash("paper-rig"), seq, 1.25, FS, data)


def test_udp_frame_round_trips_with_the_documented_layout():
    f = _frame()
    b = udp_frame.encode(f)
    assert len(b) == 40 + 14 * 25 * 4 + 4
    assert b[:4] == b"AMBF" and b[4] == 1
    assert struct.unpack_from("<Q", b, 12)[0] == 7
    assert struct.unpack_from("<f", b, 40 + 4 * (3 * 25 + 2))[0] == f.data[3, 2]  # channel-major
    assert struct.unpack_from("<I", b, len(b) - 4)[0] == zlib.crc32(b[:-4])
    g = udp_frame.decode(b, expect_rig_hash=f.rig_hash, expect_channels=14)
    assert g.sequence == 7 and g.source_time_s == 1.25 and g.sample_rate_hz == FS
    np.testing.assert_array_equal(g.data, f.data)


@pytest.mark.parametrize("mutate, why", [
    (lambda b: b[:30], "short"),
    (lambda b: b"XXXX" + b[4:], "magic"),
    (lambda b: b[:4] + b"\x02" + b[5:], "version"),
    (lambda b: b[:-5] + bytes([b[-5] ^ 1]) + b[-4:], "CRC"),
    (lambda b: b[:-4], "length"),
    (lambda b: b + b"\0", "length"),
])
def test_udp_frame_decode_rejects_malformed_datagrams(mutate, why):
    with pytest.raises(udp_frame.FrameError, match=why):
        udp_frame.decode(mutate(udp_frame.encode(_frame())))


def test_udp_frame_decode_rejects_another_rig_and_wrong_channel_count():
    b = udp_frame.encode(_frame())
    with pytest.raises(udp_frame.FrameError, match="rig hash"):
        udp_frame.decode(b, expect_rig_hash=udp_frame.rig_hash("other"))
    with pytest.raises(udp_frame.FrameError, match="channels"):
        udp_frame.decode(b, expect_channels=12)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_udp_frame_decode_never_crashes_on_garbage(data):
    try:
        udp_frame.decode(data)
    except udp_frame.FrameError:
        pass
