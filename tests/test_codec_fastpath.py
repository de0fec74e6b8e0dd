"""The codec's block fast path (samples as bytes, not element by element; a channel list seen valid once
not checked name by name again) against the element-by-element path it replaced: the same bytes on the
wire, the same messages and arrays out of any valid serialisation, the same contract errors."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from bus import ambguard_pb2 as pb
from bus import codec
from bus.examples import FRAME_CHANNELS

RIG = "test-rig"
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _reference(msg_type, header, rate, data, channels, **frame):
    """A block built element by element, as the codec built them before the fast path."""
    msg = msg_type()
    msg.header.CopyFrom(header)
    msg.sample_rate_hz = rate
    msg.channel_names.extend([c.name for c in channels])
    msg.units.extend([c.unit for c in channels])
    msg.n_samples = data.shape[1]
    msg.data.extend(np.asarray(data, np.float32).ravel().tolist())
    if msg_type is pb.TruthBlock:
        msg.truth = True
    if msg_type is pb.FrameBlock:
        msg.channel_faults.extend(frame.get("channel_faults") or [0] * len(channels))
        for k in ("gap_before", "gaps_total", "raw_sequence"):
            setattr(msg, k, frame.get(k, 0))
    return msg


BUILDERS = {pb.RawBlock: codec.raw_block, pb.TruthBlock: codec.truth_block, pb.FrameBlock: codec.frame_block}
names = st.text(st.characters(min_codepoint=32, max_codepoint=0x2FFF), min_size=1, max_size=12)
headers = st.builds(lambda seq, t, wall, valid, rig, prod: codec.make_header(rig, seq, t, prod, valid=valid,
                                                                            wall_time_ns=wall),
                    st.integers(0, 2**64 - 1), st.floats(-1e9, 1e9), st.integers(-2**63, 2**63 - 1),
                    st.booleans(), names, names)


@st.composite
def blocks(draw, finite=True):
    msg_type = draw(st.sampled_from(list(BUILDERS)))
    n_ch = draw(st.integers(1, 20))
    chans = draw(st.lists(names, min_size=n_ch, max_size=n_ch, unique=True))
    channels = [codec.Channel(n, draw(st.sampled_from(["V", "A", "m", "Hz", "µm"]))) for n in chans]
    data = draw(arrays(np.float32, (n_ch, draw(st.integers(1, 300))),
                       elements=st.floats(width=32, allow_nan=not finite, allow_infinity=not finite)))
    frame = {}
    if msg_type is pb.FrameBlock:
        faults = draw(st.lists(st.sampled_from([0, 1, 2, 4, 8, 15]), min_size=n_ch, max_size=n_ch))
        frame = {"channel_faults": faults, "gap_before": draw(st.integers(0, 2**64 - 1)),
                 "gaps_total": draw(st.integers(0, 2**40)), "raw_sequence": draw(st.integers(0, 2**64 - 1))}
    return msg_type, draw(headers), draw(st.floats(1.0, 1e6)), data, channels, frame


@SETTINGS
@given(blocks())
def test_fast_encodings_are_the_old_bytes_and_parse_to_the_old_message(block):
    msg_type, h, rate, data, channels, frame = block
    old = _reference(msg_type, h, rate, data, channels, **frame)
    old_wire = old.SerializeToString()
    built = BUILDERS[msg_type](h, rate, data, channels, **frame)
    assert built.SerializeToString() == old_wire
    fast = codec.encode(built)
    assert fast == old_wire == codec.encode_block(msg_type, h, rate, data, channels, **frame)
    plain = msg_type()
    plain.ParseFromString(fast)  # any protobuf reader: plain upb, no codec
    assert plain == old


def _shuffled(wire: bytes, msg_type, order_seed: int) -> bytes:
    """The same message as top-level fields in another order, the samples split in two packed fields:
    still a valid serialisation (protobuf merges repeated fields in order, takes any field order)."""
    msg = msg_type()
    msg.ParseFromString(wire)
    values = list(msg.data)
    k = len(values) // 2
    parts = []
    for fd, value in msg.ListFields():
        if fd.name == "data":
            continue
        one = msg_type()
        if fd.is_repeated:
            getattr(one, fd.name).extend(value)
        elif fd.type == fd.TYPE_MESSAGE:
            getattr(one, fd.name).CopyFrom(value)
        else:
            setattr(one, fd.name, value)
        parts.append(one.SerializeToString())
    rng = np.random.default_rng(order_seed)
    parts = [parts[i] for i in rng.permutation(len(parts))]
    first, second = (msg_type(data=chunk).SerializeToString() for chunk in (values[:k], values[k:]))
    i, j = sorted(rng.integers(0, len(parts) + 1, 2))
    return b"".join(parts[:i] + [first] + parts[i:j] + [second] + parts[j:])  # the samples in their order


@SETTINGS
@given(blocks(), st.integers(0, 2**32 - 1))
def test_fast_decode_of_any_valid_serialisation_gives_the_old_array(block, seed):
    msg_type, h, rate, data, channels, frame = block
    assume(h.rig_id and h.producer)
    old = _reference(msg_type, h, rate, data, channels, **frame)
    for wire in (old.SerializeToString(), _shuffled(old.SerializeToString(), msg_type, seed)):
        block, arr = codec.decode_block(msg_type, wire)
        assert block.message() == old and block.payload == wire
        assert _fields(block) == _fields(old)
        assert not arr.flags.writeable and arr.dtype == np.float32
        np.testing.assert_array_equal(arr.view(np.uint32), data.view(np.uint32))  # bit-exact, incl. -0.0
        np.testing.assert_array_equal(codec.block_array(codec.decode(msg_type, wire)), data)


def _fields(m) -> tuple:
    """What a Block and the protobuf block it stands for both hold, as plain values."""
    frame = getattr(m, "msg_type", type(m)) is pb.FrameBlock
    return (m.header.SerializeToString(), m.sample_rate_hz, tuple(m.channel_names), tuple(m.units), m.n_samples,
            tuple(m.channel_faults) if frame else (), *((m.gap_before, m.gaps_total, m.raw_sequence) if frame else (0, 0, 0)),
            getattr(m, "truth", False))


def _outcome(fn):
    try:
        return ("ok", fn())
    except (codec.DecodeError, ValueError, TypeError) as e:
        return (type(e).__name__, str(e))


@SETTINGS
@given(blocks(finite=False), st.data())
def test_encode_block_takes_and_refuses_what_encode_of_the_built_block_does(block, draw):
    msg_type, h, rate, data, channels, frame = block
    # spoil some of it the ways a producer can: empty or repeated names, a bad header or rate, no samples
    spoil = draw.draw(st.sampled_from(["none", "dup", "empty", "rig", "producer", "version", "time", "rate",
                                       "rate0", "nsamples", "faults", "bits", "rows"]))
    if spoil == "dup" and len(channels) > 1:
        channels = [channels[0], *channels[:-1]]
    elif spoil == "empty":
        channels = [codec.Channel("", "V"), *channels[1:]]
    elif spoil in ("rig", "producer"):
        setattr(h, "rig_id" if spoil == "rig" else "producer", "")
    elif spoil == "version":
        h.schema_version = 2
    elif spoil == "time":
        h.source_time_s = math.nan
    elif spoil in ("rate", "rate0"):
        rate = math.inf if spoil == "rate" else -1.0
    elif spoil == "nsamples":
        data = data[:, :0]
    elif spoil == "faults" and msg_type is pb.FrameBlock:
        frame["channel_faults"] = frame["channel_faults"][:-1]
    elif spoil == "bits" and msg_type is pb.FrameBlock:
        frame["channel_faults"] = [16] * len(channels)
    elif spoil == "rows":
        data = data[:-1]
    expect = _outcome(lambda: codec.encode(BUILDERS[msg_type](h, rate, data, channels, **frame)))
    assert _outcome(lambda: codec.encode_block(msg_type, h, rate, data, channels, **frame)) == expect
    if expect[0] == "ok":  # and what decodes strictly again is the same to the fast decode
        assert codec.decode_block(msg_type, expect[1])[0].message() == codec.decode(msg_type, expect[1])


def test_nan_rules_as_before_raw_any_frame_only_where_flagged_truth_never():
    h = codec.make_header(RIG, 1, 0.0, "daq")
    raw = np.zeros((len(codec.RAW_CHANNELS), 10), np.float32)
    raw[3, 4], raw[5, 0] = np.nan, np.inf
    assert np.isnan(codec.decode_block(pb.RawBlock, codec.encode_block(pb.RawBlock, h, 1e4, raw,
                                                                         codec.RAW_CHANNELS))[1][3, 4])
    frames = np.zeros((len(FRAME_CHANNELS), 10), np.float32)
    frames[2, 3] = np.nan
    with pytest.raises(codec.DecodeError, match=r"unflagged channels \['P34_x'\]"):
        codec.encode_block(pb.FrameBlock, h, 1e4, frames, FRAME_CHANNELS)
    for bit in (codec.FAULT_OUT_OF_RANGE, codec.FAULT_STUCK, codec.FAULT_NAN, codec.FAULT_DROPOUT):
        faults = [0] * len(FRAME_CHANNELS)
        faults[2] = bit
        wire = codec.encode_block(pb.FrameBlock, h, 1e4, frames, FRAME_CHANNELS, channel_faults=faults)
        assert np.isnan(codec.decode_block(pb.FrameBlock, wire)[1][2, 3])
    msg = codec.frame_block(h, 1e4, frames, FRAME_CHANNELS, channel_faults=faults)
    msg.channel_faults[2] = 0  # a peer that drops the flag
    with pytest.raises(codec.DecodeError, match="unflagged"):
        codec.decode_block(pb.FrameBlock, msg.SerializeToString())
    truth = np.zeros((3, 10), np.float32)
    truth[1, 1] = np.inf
    ch = [codec.Channel(f"t{i}", "N") for i in range(3)]
    with pytest.raises(codec.DecodeError, match="TruthBlock: data not finite"):
        codec.encode_block(pb.TruthBlock, h, 1e4, truth, ch)
    with pytest.raises(codec.DecodeError, match="TruthBlock: data not finite"):
        codec.decode(pb.TruthBlock, codec.truth_block(h, 1e4, truth, ch).SerializeToString())


def _raw_wire(**hdr) -> bytes:
    data = np.arange(14 * 100, dtype=np.float32).reshape(14, 100)
    return codec.encode_block(pb.RawBlock, codec.make_header(RIG, 7, 1.5, "sim_rig", **hdr), 1e4, data,
                              codec.RAW_CHANNELS)


def test_a_known_channel_list_does_not_let_unknown_fields_or_bad_headers_through():
    good = _raw_wire()
    codec.decode_block(pb.RawBlock, good)  # the channel list is known from here on
    with pytest.raises(codec.DecodeError, match=r"RawBlock: unknown fields \(numbers \[127\]\)"):
        codec.decode_block(pb.RawBlock, good + bytes([0xF8, 0x07, 0x01]))
    msg = pb.RawBlock.FromString(good)
    msg.header.source_time_s = math.nan
    with pytest.raises(codec.DecodeError, match="RawBlock.header.source_time_s: nan is not finite"):
        codec.decode_block(pb.RawBlock, msg.SerializeToString())
    hdr = msg.header.SerializeToString() + bytes([0xF8, 0x07, 0x01])
    with pytest.raises(codec.DecodeError, match=r"RawBlock.header: unknown fields"):
        codec.decode(pb.RawBlock, bytes([0x0A, len(hdr)]) + hdr + good)


def test_a_known_channel_list_plus_a_name_elsewhere_is_checked_again():
    good = _raw_wire()
    codec.decode(pb.RawBlock, good)
    again = good + pb.RawBlock(channel_names=["S1"], units=["V"]).SerializeToString()  # S1 a second time
    with pytest.raises(codec.DecodeError, match="channel names empty or repeated"):
        codec.decode_block(pb.RawBlock, again)
    more = good + pb.RawBlock(channel_names=["S9"], units=["V"]).SerializeToString()
    with pytest.raises(codec.DecodeError, match="data length 1400 != channels x n_samples"):
        codec.decode(pb.RawBlock, more)


def test_samples_inside_a_name_are_not_taken_for_the_samples():
    """Channel names whose bytes read as a whole samples field (tag 0x32, length 32, eight ASCII floats),
    first and last: the array is what the message holds, not those bytes."""
    h = codec.make_header(RIG, 1, 0.0, "p")
    data = np.zeros((2, 4), np.float32)
    fake = "2 " + "ABCD" * 8  # b"\x32\x20" + 32 bytes: the head of a 32-byte samples field, then 8 floats
    assert np.frombuffer(fake[2:].encode(), np.float32).size == data.size
    for names in (["a", fake], [fake, "a"]):
        msg = pb.TruthBlock(header=h, sample_rate_hz=1e4, channel_names=names, units=["V", "V"], n_samples=4,
                            truth=True)
        msg.data.extend(data.ravel().tolist())
        for _ in range(2):  # the channel list unknown, then known
            block, arr = codec.decode_block(pb.TruthBlock, msg.SerializeToString())
            np.testing.assert_array_equal(arr, data)
            np.testing.assert_array_equal(codec.block_array(block.message()), data)
            assert block.channel_names == tuple(names)


def test_channel_lists_seen_are_bounded():
    h = codec.make_header(RIG, 1, 0.0, "p")
    for i in range(3 * codec._CACHE_MAX):
        codec.decode(pb.RawBlock, codec.encode_block(pb.RawBlock, h, 1e4, np.zeros((1, 2), np.float32),
                                                       [codec.Channel(f"c{i}", "V")]))
    assert sum(map(len, codec._KNOWN_CHANNELS.values())) <= codec._CACHE_MAX
    assert len(codec._NAMES_UNITS) <= codec._CACHE_MAX


def test_the_fast_layout_holds_for_every_block_type():
    """If a schema change breaks the layout the fast path reads, it falls back element by element and
    this test says so (the fast path must then be updated, not silently lost)."""
    assert all(codec._FAST_VIEW[t] for t in (pb.RawBlock, pb.TruthBlock, pb.FrameBlock))
    assert codec._BLOCK_PLANS_SIMPLE


def test_block_array_is_writable_and_decode_block_refuses_other_types():
    msg = codec.decode(pb.RawBlock, _raw_wire())
    a = codec.block_array(msg)
    a[0, 0] = -1.0
    assert msg.data[0] == 0.0
    with pytest.raises(TypeError, match="not a sample block type"):
        codec.decode_block(pb.Event, b"\x08\x01")
    with pytest.raises(TypeError, match="no frame fields"):
        codec.encode_block(pb.RawBlock, codec.make_header(RIG, 1, 0.0, "p"), 1e4, np.zeros((1, 1)),
                           [codec.Channel("a", "V")], gap_before=1)


@SETTINGS
@given(blocks(finite=False), st.data())
def test_encode_block_of_a_stream_seen_takes_and_refuses_what_encode_does(block, draw):
    """encode_block remembers the last stream it wrote (channel tuple, shape, rate): a block of the same
    stream with a spoiled header, samples or frame fields, or a non-contiguous array, still gets the
    outcome of `encode` of the built block."""
    msg_type, h, rate, data, channels, frame = block
    channels = tuple(channels)  # a tuple is remembered by identity
    first = _outcome(lambda: codec.encode_block(msg_type, h, rate, data, channels, **frame))
    if first[0] == "ok":
        assert codec._ENC_LAST[msg_type][0] is channels
    h = pb.Header.FromString(h.SerializeToString())
    spoil = draw.draw(st.sampled_from(["none", "rig", "producer", "version", "time", "unknown", "fortran",
                                       "strided", "nan", "faults", "bits", "gap", "float64"]))
    if spoil in ("rig", "producer"):
        setattr(h, "rig_id" if spoil == "rig" else "producer", "")
    elif spoil == "version":
        h.schema_version = draw.draw(st.sampled_from([0, 2]))
    elif spoil == "time":
        h.source_time_s = draw.draw(st.sampled_from([math.nan, math.inf, -math.inf]))
    elif spoil == "unknown":  # a header parsed from a newer producer's payload
        h = pb.Header.FromString(h.SerializeToString() + bytes([0xF8, 0x07, 0x01]))
    elif spoil == "fortran":
        data = np.asfortranarray(data)
    elif spoil == "strided":
        data = np.repeat(data, 2, axis=1)[:, ::2]
    elif spoil == "nan":
        data = data.copy()
        data[draw.draw(st.integers(0, data.shape[0] - 1)), 0] = np.nan
    elif spoil == "faults" and msg_type is pb.FrameBlock:
        frame["channel_faults"] = frame["channel_faults"][:-1]
    elif spoil == "bits" and msg_type is pb.FrameBlock:
        frame["channel_faults"] = [16] * len(channels)
    elif spoil == "gap" and msg_type is pb.FrameBlock:
        frame["gap_before"] = draw.draw(st.sampled_from([0, 1, -1, 2**64]))
    elif spoil == "float64":
        data = data.astype(np.float64)
    expect = _outcome(lambda: codec.encode(BUILDERS[msg_type](h, rate, data, list(channels), **frame)))
    assert _outcome(lambda: codec.encode_block(msg_type, h, rate, data, channels, **frame)) == expect


def test_a_raw_stream_seen_valid_still_has_each_header_checked():
    """decode_block reads a raw block of the last stream seen valid in one comparison after the header:
    the header of each block is still checked in full (the same errors as decode)."""
    good = _raw_wire()
    codec.decode_block(pb.RawBlock, good)
    assert good.startswith(codec._RAW_STREAM[1], good[1] + 2)
    h = pb.Header.FromString(good[2:2 + good[1]])

    def with_header(**fields) -> bytes:
        one = pb.Header()
        one.CopyFrom(h)
        for k, v in fields.items():
            setattr(one, k, v)
        return one.SerializeToString()

    bad = {"unknown": h.SerializeToString() + b"\x40\x01", "version": with_header(schema_version=2),
           "rig": with_header(rig_id=""), "producer": with_header(producer=""),
           "time": with_header(source_time_s=math.nan), "twice": h.SerializeToString() + b"\x08\x02"}
    for what, hdr in bad.items():
        wire = bytes([0x0A, len(hdr)]) + hdr + good[2 + good[1]:]
        expect = _outcome(lambda w=wire: codec.decode(pb.RawBlock, w))
        assert expect[0] == "DecodeError", what
        assert _outcome(lambda w=wire: codec.decode_block(pb.RawBlock, w)) == expect, what
    with pytest.raises(codec.DecodeError, match="wrong rig"):
        codec.decode_block(pb.RawBlock, good, rig_id=RIG + "x")
    for wire in (good[:-1], good + b"\x00", good[:1]):
        assert _outcome(lambda w=wire: codec.decode_block(pb.RawBlock, w)) == _outcome(
            lambda w=wire: codec.decode(pb.RawBlock, w))
    assert codec.decode_block(pb.RawBlock, good, rig_id=RIG)[0].payload is good


@pytest.mark.parametrize("dtype", [np.float32, np.float64, ">f4", np.float16])
def test_the_finite_check_agrees_with_isfinite_at_every_sample_even_at_the_largest_values(dtype):
    """codec._all_finite (the scanner's and encode_block's check, one dot product with zeros) against
    numpy's isfinite: the largest finite values of the type (their squares or sums would overflow) pass,
    one NaN or infinity at any sample of a (channels, samples) block fails."""
    big = np.full((3, 5), np.finfo(dtype).max, dtype=dtype)
    big[1] *= -1
    assert codec._all_finite(big) and codec._all_finite(big.ravel()) and codec._all_finite(big[:, ::2])
    for bad in (np.nan, np.inf, -np.inf):
        for i in range(big.size):
            x = big.copy()
            x.flat[i] = bad
            assert not codec._all_finite(x) and not codec._all_finite(x.ravel())
    assert codec._all_finite(np.arange(6).reshape(2, 3))  # integers: always finite
