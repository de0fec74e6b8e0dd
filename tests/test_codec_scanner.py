"""The block scanner (bus.codec: a sample block read straight off its bytes, no protobuf message built)
against the strict path (upb parse, then every contract check): it takes every block upb writes, gives
the same fields and samples, and on any payload a peer may send — fields spoiled, repeated, re-ordered,
unknown, truncated — the same outcome: the same values, or the same DecodeError."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_codec_fastpath import _fields, _reference, blocks

from bus import ambguard_pb2 as pb
from bus import codec

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _strict(msg_type, wire, rig_id):
    """The strict path alone: upb's parse, then _check_block_message."""
    msg, wire = codec._parse(msg_type, wire, None)
    flat = codec._check_block_message(msg, rig_id, wire, True)
    return _fields(msg), np.asarray(flat, np.float32).tobytes(), msg


def _outcome(fn):
    try:
        return ("ok", fn())
    except codec.DecodeError as e:
        return ("DecodeError", str(e))


def _fast(msg_type, wire, rig_id):
    block, arr = codec.decode_block(msg_type, wire, rig_id=rig_id)
    assert not arr.flags.writeable and arr.shape == (len(block.channel_names), block.n_samples)
    return _fields(block), arr.tobytes(), block.message()


def _split(wire: bytes) -> list[bytes]:
    """The top-level fields of a serialisation, each with its tag (a plain protobuf reader, not the codec's)."""
    out, pos = [], 0
    while pos < len(wire):
        start = pos
        key, pos = _varint(wire, pos)
        kind = key & 7
        if kind == 0:
            _, pos = _varint(wire, pos)
        elif kind == 1:
            pos += 8
        elif kind == 2:
            size, pos = _varint(wire, pos)
            pos += size
        elif kind == 5:
            pos += 4
        else:
            raise AssertionError(f"wire type {kind}")
        out.append(wire[start:pos])
    return out


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, pos
        shift += 7


def _key(number: int, kind: int) -> bytes:
    return codec._varint(number << 3 | kind)


SPOILS = ["none", "byte", "truncate", "unknown_top", "unknown_header", "repeat_field", "move_field", "version",
          "nonminimal_n", "header_twice", "rate_nan", "extra_name", "split_samples", "zero_field"]


def _spoil(wire: bytes, how: str, draw) -> bytes:
    fields = _split(wire)
    i = draw(st.integers(0, len(fields) - 1))
    if how == "byte":
        k = draw(st.integers(0, len(wire) - 1))
        return wire[:k] + bytes([draw(st.integers(0, 255))]) + wire[k + 1:]
    if how == "truncate":
        return wire[:draw(st.integers(1, len(wire) - 1))]
    if how == "unknown_top":  # a field number the schema does not have, of any wire type, anywhere
        number, kind = draw(st.integers(11, 2**29 - 1)), draw(st.sampled_from([0, 1, 2, 5]))
        body = {0: b"\x05", 1: b"\x00" * 8, 2: b"\x02ab", 5: b"\x00" * 4}[kind]
        return b"".join(fields[:i] + [_key(number, kind) + body] + fields[i:])
    if how == "unknown_header":
        h = _split(fields[0][2:] if fields[0][1] < 0x80 else fields[0][3:])
        h.insert(draw(st.integers(0, len(h))), _key(draw(st.integers(8, 100)), 0) + b"\x01")
        body = b"".join(h)
        return b"\x0a" + codec._varint(len(body)) + body + b"".join(fields[1:])
    if how == "repeat_field":  # protobuf: the last value of a scalar wins, repeated fields append
        return b"".join(fields + [fields[i]])
    if how == "move_field":
        f = fields.pop(i)
        k = draw(st.integers(0, len(fields)))
        return b"".join(fields[:k] + [f] + fields[k:])
    if how == "version":  # another schema version, 0 written out included
        h = _split(fields[0][2:] if fields[0][1] < 0x80 else fields[0][3:])
        h[0] = b"\x08" + bytes([draw(st.integers(0, 127))])
        body = b"".join(h)
        return b"\x0a" + codec._varint(len(body)) + body + b"".join(fields[1:])
    if how == "nonminimal_n":  # n_samples as a longer varint than needed: the same number
        for k, f in enumerate(fields):
            if f[0] == 0x28:
                n, _ = _varint(f, 1)
                fields[k] = b"\x28" + bytes([(n & 0x7F) | 0x80]) + codec._varint(n >> 7)
        return b"".join(fields)
    if how == "header_twice":  # sub-messages merge
        return b"".join([fields[0]] + fields)
    if how == "rate_nan":
        return b"".join([f if f[0] != 0x11 else b"\x11" + np.float64(np.nan).tobytes() for f in fields])
    if how == "extra_name":
        return b"".join(fields[:i] + [b"\x1a\x02S1"] + fields[i:])
    if how == "split_samples":  # the packed samples in two fields: protobuf appends them
        for k, f in enumerate(fields):
            if f[0] == 0x32:
                size, start = _varint(f, 1)
                cut = start + 4 * draw(st.integers(0, size // 4))
                a, b = f[start:cut], f[cut:]
                fields[k:k + 1] = [b"\x32" + codec._varint(len(a)) + a, b"\x32" + codec._varint(len(b)) + b]
                break
        return b"".join(fields)
    if how == "zero_field":  # a field at its default written out (a writer other than upb may)
        return b"".join(fields + [draw(st.sampled_from([b"\x40\x00", b"\x28\x00", b"\x38\x00", b"\x11" + bytes(8)]))])
    return wire


@SETTINGS
@given(blocks(finite=False))
def test_the_scanner_takes_every_valid_block_upb_writes(block):
    msg_type, h, rate, data, channels, frame = block
    old = _reference(msg_type, h, rate, data, channels, **frame)
    wire = old.SerializeToString()
    strict = _outcome(lambda: _strict(msg_type, wire, None))
    if strict[0] != "ok":  # e.g. NaN in an unflagged frame channel, empty rig id
        assert codec._scan(msg_type, wire, None) is None
        return
    got = codec._scan(msg_type, wire, None)
    assert got is not None, "a valid block as upb writes it went the slow way"
    assert _fields(got[0]) == strict[1][0]
    assert _fast(msg_type, wire, None)[:2] == strict[1][:2]
    assert codec.decode(msg_type, wire) == old


@SETTINGS
@given(blocks(finite=False), st.sampled_from(SPOILS), st.sampled_from([None, "own", "other"]), st.data())
def test_fast_and_strict_decoding_agree_on_any_payload(block, how, rig, draw):
    msg_type, h, rate, data, channels, frame = block
    wire = _spoil(_reference(msg_type, h, rate, data, channels, **frame).SerializeToString(), how, draw.draw)
    rig_id = {None: None, "own": h.rig_id, "other": h.rig_id + "x"}[rig]
    strict = _outcome(lambda: _strict(msg_type, wire, rig_id))
    for _ in range(2):  # the channel list not yet seen valid, then seen
        assert _outcome(lambda: _fast(msg_type, wire, rig_id)) == strict
        decoded = _outcome(lambda: codec.decode(msg_type, wire, rig_id=rig_id))
        assert decoded == (strict if strict[0] != "ok" else ("ok", strict[1][2]))


def test_a_block_gives_its_message_and_its_fields():
    h = codec.make_header("rig-a", 41, 2.5, "daq", valid=False)
    faults = [0] * 3
    faults[1] = codec.FAULT_STUCK
    chans = (codec.Channel("x", "m"), codec.Channel("y", "m"), codec.Channel("z", "m"))
    data = np.arange(12, dtype=np.float32).reshape(3, 4)
    wire = codec.encode_block(pb.FrameBlock, h, 1e4, data, chans, channel_faults=faults, gap_before=2,
                              gaps_total=5, raw_sequence=41)
    block, arr = codec.decode_block(pb.FrameBlock, wire, rig_id="rig-a")
    assert block.channel_names == ("x", "y", "z") and block.units == ("m", "m", "m")
    assert block.channel_faults == (0, codec.FAULT_STUCK, 0)
    assert (block.gap_before, block.gaps_total, block.raw_sequence) == (2, 5, 41)
    assert block.header.sequence == 41 and block.header.valid is False and not block.truth
    assert block.message() == codec.decode(pb.FrameBlock, wire)
    np.testing.assert_array_equal(arr, data)


def test_the_scanner_serves_every_block_type():
    """If a schema change breaks what the scanner reads, every block is decoded the strict way (correct,
    ~3x slower) and this test says so: the scanner must then be updated, not silently lost."""
    assert all(codec._FAST_SCAN[t] for t in (pb.RawBlock, pb.TruthBlock, pb.FrameBlock))


@SETTINGS
@given(blocks(finite=False), st.sampled_from(SPOILS), st.sampled_from([None, "own", "other"]), st.data())
def test_a_stream_seen_valid_lets_no_spoiled_block_of_it_through(block, how, rig, draw):
    """decode_block remembers the last valid stream (for a raw block: its bytes from the rate to the samples'
    length) and reads a block of it in one comparison: a payload of that stream spoiled anywhere, the
    header included, still gets the strict path's outcome."""
    msg_type, h, rate, data, channels, frame = block
    good = _reference(msg_type, h, rate, data, channels, **frame).SerializeToString()
    rig_id = {None: None, "own": h.rig_id, "other": h.rig_id + "x"}[rig]
    if _outcome(lambda: _strict(msg_type, good, None))[0] == "ok":
        codec.decode_block(msg_type, good)  # the stream is the one seen last from here on
        if msg_type is pb.RawBlock:
            assert codec._RAW_STREAM is not None and good.startswith(codec._RAW_STREAM[1], good[1] + 2)
    wire = _spoil(good, how, draw.draw)
    assert _outcome(lambda: _fast(msg_type, wire, rig_id)) == _outcome(lambda: _strict(msg_type, wire, rig_id))
