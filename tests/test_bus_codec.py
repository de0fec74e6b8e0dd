"""Strict codec: round trips, and every kind of bad payload rejected with DecodeError."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from bus import ambguard_pb2 as pb
from bus import codec
from bus.examples import FRAME_CHANNELS, example_messages

RIG = "test-rig"


def _raw(data=None, n_samples=100):
    if data is None:
        data = np.arange(len(codec.RAW_CHANNELS) * n_samples, dtype=np.float32).reshape(
            len(codec.RAW_CHANNELS), n_samples)
    return codec.raw_block(codec.make_header(RIG, 7, 1.5, "sim_rig"), 10_000.0, data)


@pytest.mark.parametrize("msg", example_messages(RIG), ids=lambda m: type(m).__name__)
def test_every_message_type_round_trips(msg):
    assert codec.decode(type(msg), codec.encode(msg), rig_id=RIG) == msg


def _spoiled(msg):
    """`msg` and copies spoiled as the generic checks look for: a NaN double, an enum number the schema does not
    name and an unknown field, at the top level and (where the type has them) inside a nested or repeated message."""
    out = [msg]
    for fd in msg.DESCRIPTOR.fields:
        bad = type(msg)()
        bad.CopyFrom(msg)
        if fd.type == fd.TYPE_DOUBLE and not fd.is_repeated:
            setattr(bad, fd.name, math.nan)
        elif fd.type == fd.TYPE_ENUM and not fd.is_repeated:
            setattr(bad, fd.name, 999)
        elif fd.type == fd.TYPE_MESSAGE and fd.is_repeated and len(getattr(msg, fd.name)) and not \
                fd.message_type.GetOptions().map_entry:
            getattr(bad, fd.name)[0].MergeFromString(b"\xf8\x3f\x01")  # field 1023, varint 1: unknown
        elif fd.type == fd.TYPE_MESSAGE and not fd.is_repeated and msg.HasField(fd.name):
            getattr(bad, fd.name).MergeFromString(b"\xf8\x3f\x01")
        else:
            continue
        out.append(bad)
    return out


@pytest.mark.parametrize("msg", [m for m in example_messages(RIG) if type(m) not in codec._BLOCK_PLANS],
                         ids=lambda m: type(m).__name__)
def test_validate_by_plan_judges_as_the_generic_checks(msg):
    # validate reads a type's plan made once from its descriptor; _check_generic, the rules read off the descriptor
    # message by message, is the reference: the same verdict, the same first error
    name = type(msg).DESCRIPTOR.name
    plan = codec._plan(type(msg).DESCRIPTOR)
    for k, m in enumerate(_spoiled(msg)):
        generic = _first_error(codec._check_generic, m, name, False)
        assert _first_error(codec._check_plan, m, plan, name) == generic
        assert (generic is None) == (k == 0)  # the example passes, each spoiled copy fails
        assert _first_error(codec.validate, m) == generic  # the generic checks come before the specific ones


def _first_error(check, *args):
    try:
        check(*args)
    except codec.DecodeError as e:
        return str(e)
    return None


def test_raw_block_decodes_to_channel_major_float32_array():
    data = np.random.default_rng(0).standard_normal((14, 100)).astype(np.float32)
    arr = codec.block_array(codec.decode(pb.RawBlock, codec.encode(_raw(data))))
    assert arr.dtype == np.float32 and arr.shape == (14, 100)
    np.testing.assert_array_equal(arr, data)


def test_raw_channels_are_the_fourteen_of_the_contract():
    assert codec.RAW_CHANNEL_NAMES[:8] == tuple(f"S{i}" for i in range(1, 9))
    assert codec.RAW_CHANNEL_NAMES[8:] == ("AMB1_A", "AMB1_B", "AMB2_A", "AMB2_B", "speed", "keyphasor")
    assert set(codec.RAW_CHANNEL_UNITS[:8]) == {"V"} and codec.RAW_CHANNEL_UNITS[12] == "Hz"


def _bad(msg_type, payload, match, **kw):
    with pytest.raises(codec.DecodeError, match=match):
        codec.decode(msg_type, payload, **kw)


def test_rejects_empty_truncated_and_garbage():
    good = codec.encode(_raw())
    _bad(pb.RawBlock, b"", "empty payload")
    _bad(pb.RawBlock, good[:-5], "does not parse")
    _bad(pb.RawBlock, b"\xff" * 64, "does not parse")


def test_rejects_oversize_before_parsing():
    good = codec.encode(_raw())
    _bad(pb.RawBlock, good, "exceeds limit 100", max_bytes=100)
    cmd = [m for m in example_messages(RIG) if isinstance(m, pb.ControllerCommand)][0]
    cmd.command_id = "x" * 5000
    with pytest.raises(codec.DecodeError, match="exceeds limit"):
        codec.encode(cmd)
    _bad(pb.ControllerCommand, cmd.SerializeToString(), "exceeds limit 4096")


def test_rejects_wrong_version_and_wrong_rig():
    msg = _raw()
    msg.header.schema_version = 2
    _bad(pb.RawBlock, msg.SerializeToString(), "wrong schema version 2")
    _bad(pb.RawBlock, codec.encode(_raw()), "wrong rig 'test-rig'", rig_id="other-rig")


def test_rejects_wrong_shape():
    msg = _raw()
    del msg.data[-1]
    _bad(pb.RawBlock, msg.SerializeToString(), r"data length 1399 != channels x n_samples \(14 x 100")
    msg = _raw()
    del msg.units[-1]
    _bad(pb.RawBlock, msg.SerializeToString(), "13 units for 14 channels")


def test_rejects_unknown_fields_even_in_the_header():
    good = codec.encode(_raw())
    # field 127, varint 1: not in the schema
    _bad(pb.RawBlock, good + bytes([0xF8, 0x07, 0x01]), r"unknown fields \(numbers \[127\]\)")
    hdr = codec.make_header(RIG, 1, 0.0, "x").SerializeToString() + bytes([0xF8, 0x07, 0x01])
    ev = pb.Event(kind=pb.EVENT_KIND_SHOCK).SerializeToString() + bytes([0x0A, len(hdr)]) + hdr
    _bad(pb.Event, ev, r"Event.header: unknown fields")


def test_rejects_nan_where_not_allowed_and_allows_flagged_nan():
    status = [m for m in example_messages(RIG) if isinstance(m, pb.MonitorStatus)][0]
    status.planes[0].mean_radius_m = math.nan
    _bad(pb.MonitorStatus, status.SerializeToString(), r"planes\[0\].mean_radius_m: nan is not finite")
    data = np.zeros((len(FRAME_CHANNELS), 10), np.float32)
    data[2, 3] = np.nan
    h = codec.make_header(RIG, 1, 0.0, "daq")
    unflagged = codec.frame_block(h, 1e4, data, FRAME_CHANNELS)
    _bad(pb.FrameBlock, unflagged.SerializeToString(), r"unflagged channels \['P34_x'\]")
    faults = [0] * len(FRAME_CHANNELS)
    faults[2] = codec.FAULT_NAN
    flagged = codec.frame_block(h, 1e4, data, FRAME_CHANNELS, channel_faults=faults)
    assert codec.decode(pb.FrameBlock, codec.encode(flagged)).channel_faults[2] == codec.FAULT_NAN


def test_rejects_commands_without_identity_body_or_ttl():
    base = [m for m in example_messages(RIG) if isinstance(m, pb.ControllerCommand)][0]
    for field, value, match in [("issuer", "", "issuer empty"), ("command_id", "", "command_id empty"),
                                ("ttl_s", 0.0, "ttl_s 0.0 must be > 0")]:
        m = pb.ControllerCommand()
        m.CopyFrom(base)
        setattr(m, field, value)
        _bad(pb.ControllerCommand, m.SerializeToString(), match)
    m = pb.ControllerCommand()
    m.CopyFrom(base)
    m.ClearField("smc")
    _bad(pb.ControllerCommand, m.SerializeToString(), "no body")


def test_truth_block_must_say_truth():
    truth = [m for m in example_messages(RIG) if isinstance(m, pb.TruthBlock)][0]
    truth.truth = False
    _bad(pb.TruthBlock, truth.SerializeToString(), "truth flag is false")


def test_encode_refuses_invalid_messages():
    with pytest.raises(codec.DecodeError, match="header missing"):
        codec.encode(pb.Event(kind=pb.EVENT_KIND_SHOCK))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(arrays(np.float32, st.tuples(st.integers(1, 16), st.integers(1, 200)),
              elements=st.floats(width=32, allow_nan=False, allow_infinity=False)))
def test_random_blocks_round_trip_exactly_at_float32(data):
    channels = [codec.Channel(f"c{i}", "V") for i in range(data.shape[0])]
    msg = codec.raw_block(codec.make_header(RIG, 1, 0.0, "p"), 10_000.0, data, channels)
    out = codec.block_array(codec.decode(pb.RawBlock, codec.encode(msg)))
    assert out.shape == data.shape
    np.testing.assert_array_equal(out.view(np.uint32), data.view(np.uint32))  # bit-exact, incl. -0.0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512), st.sampled_from(codec.MESSAGE_TYPES))
def test_random_bytes_never_crash(payload, msg_type):
    try:
        msg = codec.decode(msg_type, payload)
    except codec.DecodeError:
        return
    codec.validate(msg)  # anything accepted satisfies the contract
    assert msg.header.schema_version == codec.SCHEMA_VERSION


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 5776), st.integers(0, 255))
def test_corrupted_valid_block_decodes_or_raises(pos, byte):
    good = bytearray(codec.encode(_raw()))
    good[pos % len(good)] = byte
    try:
        msg = codec.decode(pb.RawBlock, bytes(good))
    except codec.DecodeError:
        return
    assert codec.block_array(msg).shape == (len(msg.channel_names), msg.n_samples)


def test_messages_decode_from_mcap_by_their_embedded_schema_alone(tmp_path):
    """MCAP carries the schema: a reader that builds classes from it (as Foxglove and the mcap
    CLI do) decodes our blocks without importing bus."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    from mcap_protobuf.writer import Writer

    msgs = example_messages(RIG)
    path = tmp_path / "bus.mcap"
    with path.open("wb") as f, Writer(f) as w:
        for i, m in enumerate(msgs):
            w.write_message(topic=f"/{type(m).__name__}", message=m, log_time=i, publish_time=i)
    with path.open("rb") as f:
        decoded = [(s.name, m) for s, _, _, m in
                   make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert [name for name, _ in decoded] == [type(m).DESCRIPTOR.full_name for m in msgs]
    raw_back = decoded[0][1]
    assert list(raw_back.data) == list(msgs[0].data) and list(raw_back.channel_names)[-1] == "keyphasor"
