"""Strict encoding and decoding of the bus messages, and numpy views of sample blocks.

Every payload that crosses the bus goes through `decode`, which either returns a message that
satisfies the contract or raises `DecodeError` saying what is wrong. Nothing here knows physics:
the checks are about shape, version, identity and finiteness, never about plausible values.
"""

from __future__ import annotations

import math
import operator
import struct
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple, TypeVar

import numpy as np
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import DecodeError as _PbDecodeError
from google.protobuf.message import Message
from google.protobuf.unknown_fields import UnknownFieldSet

from bus import ambguard_pb2 as pb

SCHEMA_VERSION = 1


class Channel(NamedTuple):
    name: str
    unit: str


# The raw channels every rig (real adapter or sim_rig) delivers, in this order: the eddy-current probe
# voltages, the control current of each AMB axis, the speed and the keyphasor.
PROBE_CHANNELS: tuple[Channel, ...] = tuple(Channel(f"S{i}", "V") for i in range(1, 9))
AMB_AXES: tuple[str, ...] = ("AMB1_A", "AMB1_B", "AMB2_A", "AMB2_B")
RAW_CHANNELS: tuple[Channel, ...] = (
    *PROBE_CHANNELS,
    *(Channel(a, "A") for a in AMB_AXES),
    Channel("speed", "Hz"),
    Channel("keyphasor", "V"),
)
RAW_CHANNEL_NAMES: tuple[str, ...] = tuple(c.name for c in RAW_CHANNELS)
RAW_CHANNEL_UNITS: tuple[str, ...] = tuple(c.unit for c in RAW_CHANNELS)
# Rows of a raw block, from the list above (for code that indexes arrays rather than names).
RAW_PROBES = slice(RAW_CHANNELS.index(PROBE_CHANNELS[0]), RAW_CHANNELS.index(PROBE_CHANNELS[-1]) + 1)
RAW_CURRENTS = slice(RAW_CHANNEL_NAMES.index(AMB_AXES[0]), RAW_CHANNEL_NAMES.index(AMB_AXES[-1]) + 1)
RAW_SPEED = RAW_CHANNEL_NAMES.index("speed")
RAW_KEYPHASOR = RAW_CHANNEL_NAMES.index("keyphasor")
DEFAULT_BLOCK_SAMPLES = 100

# Fault bits of FrameBlock.channel_faults (re-exported so callers need not import the _pb2 module).
FAULT_NONE = pb.CHANNEL_FAULT_NONE
FAULT_OUT_OF_RANGE = pb.CHANNEL_FAULT_OUT_OF_RANGE
FAULT_STUCK = pb.CHANNEL_FAULT_STUCK
FAULT_NAN = pb.CHANNEL_FAULT_NAN
FAULT_DROPOUT = pb.CHANNEL_FAULT_DROPOUT
_FAULT_ALL = FAULT_OUT_OF_RANGE | FAULT_STUCK | FAULT_NAN | FAULT_DROPOUT

MESSAGE_TYPES: tuple[type[Message], ...] = (
    pb.RawBlock,
    pb.FrameBlock,
    pb.TruthBlock,
    pb.MonitorStatus,
    pb.Event,
    pb.ControllerCommand,
    pb.CommandAck,
    pb.Health,
)

# Upper bound on one payload per message type: a bound on what a malformed or hostile peer can make
# us parse. Blocks allow 32 channels x 10,000 samples (1 s at 10 kHz) of float32 plus names.
MAX_PAYLOAD_BYTES: dict[type[Message], int] = {
    pb.RawBlock: 2_000_000,
    pb.FrameBlock: 2_000_000,
    pb.TruthBlock: 2_000_000,
    pb.MonitorStatus: 16_384,
    pb.Event: 16_384,
    pb.ControllerCommand: 4_096,
    pb.CommandAck: 4_096,
    pb.Health: 65_536,
}

BLOCK_TYPES = (pb.RawBlock, pb.FrameBlock, pb.TruthBlock)  # the sample block types (decode_block, encode_block)
_FLOATING = (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT)

M = TypeVar("M", bound=Message)


class DecodeError(ValueError):
    """A payload violates the bus contract; the message says how."""


# ---------------------------------------------------------------------------------------------
# building messages


def make_header(
    rig_id: str,
    sequence: int,
    source_time_s: float,
    producer: str,
    *,
    valid: bool = True,
    wall_time_ns: int | None = None,
) -> pb.Header:
    """A Header at the current schema version; wall time defaults to now (UTC)."""
    return pb.Header(
        schema_version=SCHEMA_VERSION,
        rig_id=rig_id,
        sequence=sequence,
        source_time_s=source_time_s,
        wall_time_ns=time.time_ns() if wall_time_ns is None else wall_time_ns,
        valid=valid,
        producer=producer,
    )


# Samples travel as `repeated float data = 6`, packed: the tag 0x32, a varint byte count, then the
# float32 values little-endian. upb fills the field from such bytes (MergeFromString) and writes it
# (SerializeToString) as memory copies, where going element by element (extend from a list, asarray of
# the container) costs ~50 us and ~4 us per 14 x 100 block. upb writes a block's fields in field-number
# order: header (1), sample_rate_hz (2), the channel list (channel_names 3, units 4), n_samples (5), the
# samples (6), the rest. `_walk` steps through those fields from the front, skipping a channel list seen
# valid before in one comparison, to the samples, so that a numpy array over their bytes is exactly
# the field, and the channel list needs no checking name by name again. The layout is checked once at
# import (_layout_checked); a block type that fails it is built and read element by element.
_DATA_TAG = b"\x32"  # field 6, wire type 2 (length-delimited)
_CACHE_MAX = 256     # entries of each cache below; a peer inventing channel lists must not grow memory
_NAMES_UNITS: dict[tuple, bytes] = {}  # channels -> their channel list serialised (fields 3 and 4)
_DATA_HEADS: dict[int, bytes] = {}     # byte count -> tag and length of the samples field


def _varint(n: int) -> bytes:
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _varint_len(n: int) -> int:
    return max(1, (n.bit_length() + 6) // 7)


def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, pos
        shift += 7


def _data_head(n_bytes: int) -> bytes:
    head = _DATA_HEADS.get(n_bytes)
    if head is None:
        if len(_DATA_HEADS) >= _CACHE_MAX:
            _DATA_HEADS.clear()
        head = _DATA_HEADS[n_bytes] = _DATA_TAG + _varint(n_bytes)
    return head


def _names_units(channels: Sequence[Channel]) -> bytes:
    """The channel list serialised (same field numbers in every block type), cached per list."""
    key = tuple(channels)
    wire = _NAMES_UNITS.get(key)
    if wire is None:
        wire = pb.RawBlock(channel_names=[c.name for c in channels], units=[c.unit for c in channels]).SerializeToString()
        if len(_NAMES_UNITS) >= _CACHE_MAX:
            _NAMES_UNITS.clear()
        _NAMES_UNITS[key] = wire
    return wire


def _block_rows(data: np.ndarray, channels: Sequence[Channel]) -> np.ndarray:
    arr = np.asarray(data, dtype=np.float32)
    if arr.ndim != 2:
        raise ValueError(f"block data must be (channels, samples), got shape {arr.shape}")
    if arr.shape[0] != len(channels):
        raise ValueError(f"{arr.shape[0]} data rows for {len(channels)} channel names and {len(channels)} units")
    return arr


def _fill_block(msg, header: pb.Header, sample_rate_hz: float, data: np.ndarray, channels: Sequence[Channel]):
    arr = _block_rows(data, channels)
    if _FAST_VIEW[type(msg)]:
        body = arr.astype(_F32_LE, copy=False).tobytes()  # C order: channel-major
        msg.MergeFromString(_names_units(channels) + _data_head(len(body)) + body)
    else:
        msg.channel_names.extend([c.name for c in channels])
        msg.units.extend([c.unit for c in channels])
        msg.data.extend(arr.ravel().tolist())
    msg.header.CopyFrom(header)
    msg.sample_rate_hz = sample_rate_hz
    msg.n_samples = arr.shape[1]
    return msg


def raw_block(
    header: pb.Header,
    sample_rate_hz: float,
    data: np.ndarray,
    channels: Sequence[Channel] = RAW_CHANNELS,
) -> pb.RawBlock:
    """A RawBlock from a (channels, samples) array; rows in the order of `channels`."""
    return _fill_block(pb.RawBlock(), header, sample_rate_hz, data, channels)


def truth_block(
    header: pb.Header, sample_rate_hz: float, data: np.ndarray, channels: Sequence[Channel]
) -> pb.TruthBlock:
    """A TruthBlock (simulation truth) from a (channels, samples) array."""
    msg = _fill_block(pb.TruthBlock(), header, sample_rate_hz, data, channels)
    msg.truth = True
    return msg


def frame_block(
    header: pb.Header,
    sample_rate_hz: float,
    data: np.ndarray,
    channels: Sequence[Channel],
    *,
    channel_faults: Sequence[int] | None = None,
    gap_before: int = 0,
    gaps_total: int = 0,
    raw_sequence: int = 0,
) -> pb.FrameBlock:
    """A calibrated FrameBlock; `channel_faults` holds one FAULT_* bitmask per channel."""
    msg = _fill_block(pb.FrameBlock(), header, sample_rate_hz, data, channels)
    msg.channel_faults.extend([0] * len(channels) if channel_faults is None else channel_faults)
    msg.gap_before = gap_before
    msg.gaps_total = gaps_total
    msg.raw_sequence = raw_sequence
    return msg


_F32_LE = np.dtype("<f4")
# Channel lists that passed the channel checks, serialised (fields 3 and 4, as upb writes them), by
# length: {length: {bytes: (names, units)}}. Replaced, never changed in place (readers in other threads).
_KNOWN_CHANNELS: dict[int, dict[bytes, tuple[int, int]]] = {}


def _remember_channels(listed: bytes, n_names: int, n_units: int) -> None:
    global _KNOWN_CHANNELS
    known = {} if sum(map(len, _KNOWN_CHANNELS.values())) >= _CACHE_MAX else _KNOWN_CHANNELS
    _KNOWN_CHANNELS = {**known, len(listed): {**known.get(len(listed), {}), listed: (n_names, n_units)}}


def _walk(wire: bytes, n_names: int, n_units: int, n_values: int,
          known: dict[int, dict[bytes, tuple[int, int]]] | None = None) -> tuple[bool, int]:
    """Walk a block's top-level fields in `wire` from the front as upb writes them: header (1), sample
    rate (2), the channel list (3, 4), n_samples (5), the samples (6). Each step starts where a field
    starts, so nothing inside a field (a name's bytes) can pass for a field. Returns (the message's
    channel list is one seen valid before: its bytes are one of those and its counts are theirs, so no
    name or unit lies elsewhere; the offset of the samples, if that field holds all `n_values`, else -1).
    A payload laid out otherwise (another writer, fields out of order) gives (False, -1). `known`:
    the channel lists to look for (default: those seen valid)."""
    n = len(wire)
    pos = 0
    if n > 1 and wire[0] == 0x0A:  # the header; its length in one byte or more
        pos = 2 + wire[1] if wire[1] < 0x80 else sum(_read_varint(wire, 1))
    if pos < n and wire[pos] == 0x11:  # sample_rate_hz: 8 bytes
        pos += 9
    for size, lists in (_KNOWN_CHANNELS if known is None else known).items():
        counts = lists.get(wire[pos:pos + size])
        if counts is not None:
            break
    else:
        return False, -1
    if counts != (n_names, n_units):
        return False, -1
    pos += size
    if pos + 1 < n and wire[pos] == 0x28:  # n_samples
        pos = pos + 2 if wire[pos + 1] < 0x80 else _read_varint(wire, pos + 1)[1]
    if pos + 1 >= n or wire[pos] != 0x32:
        return True, -1
    n_bytes, pos = _read_varint(wire, pos + 1)
    return True, (pos if n_bytes == 4 * n_values and pos + n_bytes <= n else -1)


def _samples(msg, wire: bytes | None, offset: int) -> np.ndarray:
    """The samples of a block, flat: a read-only view of `wire` at `offset` (from _walk), else a copy
    out of the container."""
    if offset >= 0:
        return np.frombuffer(wire, dtype=_F32_LE, count=len(msg.data), offset=offset)
    return np.asarray(msg.data, dtype=np.float32)


def block_array(msg: pb.RawBlock | pb.FrameBlock | pb.TruthBlock) -> np.ndarray:
    """The samples of a block as a (channels, samples) float32 array of its own: numpy reads the upb
    container in C, ~2 us for 14 x 100 (decode_block gives a view of the payload instead)."""
    return np.asarray(msg.data, dtype=np.float32).reshape(len(msg.channel_names), msg.n_samples)


def _layout_checked(t: type[Message]) -> bool:
    """Does block type `t` have the fields the fast paths assume, and does upb write them so?"""
    by_number = {f.number: f for f in t.DESCRIPTOR.fields}
    expect = {1: ("header", FieldDescriptor.TYPE_MESSAGE), 2: ("sample_rate_hz", FieldDescriptor.TYPE_DOUBLE),
              3: ("channel_names", FieldDescriptor.TYPE_STRING), 4: ("units", FieldDescriptor.TYPE_STRING),
              5: ("n_samples", FieldDescriptor.TYPE_UINT32), 6: ("data", FieldDescriptor.TYPE_FLOAT)}
    if any(n not in by_number or (by_number[n].name, by_number[n].type) != e for n, e in expect.items()):
        return False
    if not by_number[6].is_packed or any(f.is_repeated for n, f in by_number.items() if n in (1, 2, 5)):
        return False
    channels = [Channel("layout-check-a", "V"), Channel("layout-check-b", "A")]
    listed = _names_units(channels)
    msg = t(channel_names=[c.name for c in channels], units=[c.unit for c in channels], n_samples=40,
            sample_rate_hz=1e4)
    msg.header.producer = "p" * 200  # a header longer than 127 bytes: a two-byte length
    msg.data.extend(float(i) - 20.5 for i in range(80))
    wire = msg.SerializeToString()
    pos = 1 + _varint_len(msg.header.ByteSize()) + msg.header.ByteSize() + 9
    if wire[pos:pos + len(listed)] != listed:
        return False
    known, offset = _walk(wire, 2, 2, 80, {len(listed): {listed: (2, 2)}})
    return known and offset > 0 and np.frombuffer(wire, _F32_LE, 80, offset).tolist() == list(msg.data)


_FAST_VIEW: dict[type[Message], bool] = {t: _layout_checked(t) for t in BLOCK_TYPES}


# ---------------------------------------------------------------------------------------------
# validation


def _check_generic(msg: Message, path: str, skip_data: bool) -> None:
    """Unknown fields anywhere and non-finite scalars (doubles) are contract violations."""
    unknown = UnknownFieldSet(msg)
    if len(unknown):
        raise DecodeError(f"{path}: unknown fields (numbers {sorted({f.field_number for f in unknown})})")
    for fd, value in msg.ListFields():
        name = f"{path}.{fd.name}"
        if skip_data and fd.name == "data":
            continue
        if fd.type == FieldDescriptor.TYPE_MESSAGE:
            if fd.message_type.GetOptions().map_entry:
                continue  # maps of scalars (Health.counters): nothing to check
            items = value if fd.is_repeated else (value,)
            for i, sub in enumerate(items):
                _check_generic(sub, f"{name}[{i}]" if fd.is_repeated
                               else name, False)
        elif fd.type in _FLOATING:
            items = value if fd.is_repeated else (value,)
            for v in items:
                if not math.isfinite(v):
                    raise DecodeError(f"{name}: {v} is not finite")
        elif fd.type == FieldDescriptor.TYPE_ENUM:
            # proto3 enums are open: a number the schema does not name parses; the contract rejects it
            known = fd.enum_type.values_by_number
            for v in (value if fd.is_repeated else (value,)):
                if v not in known:
                    raise DecodeError(f"{name}: {v} is not a {fd.enum_type.name} value")


def _check_header(msg: Message, type_name: str, rig_id: str | None) -> None:
    if not msg.HasField("header"):
        raise DecodeError(f"{type_name}: header missing")
    _check_header_fields(msg.header, type_name, rig_id)


def _check_header_fields(h: pb.Header, type_name: str, rig_id: str | None) -> None:
    if h.schema_version != SCHEMA_VERSION:
        raise DecodeError(
            f"{type_name}: wrong schema version {h.schema_version} (expected {SCHEMA_VERSION})"
        )
    if not h.rig_id:
        raise DecodeError(f"{type_name}: header.rig_id empty")
    if rig_id is not None and h.rig_id != rig_id:
        raise DecodeError(f"{type_name}: wrong rig {h.rig_id!r} (expected {rig_id!r})")
    if not h.producer:
        raise DecodeError(f"{type_name}: header.producer empty")


def _check_monitor_status(msg: pb.MonitorStatus) -> None:
    """Planes named once each, sensor planes in `planes` and TDB planes in `tdbs`, at most one duty
    entry per TDB of the status, alarms named, an advisory band given by both ends in order."""
    seen: set[str] = set()
    for field, wrong in (("planes", pb.PLANE_KIND_TDB), ("tdbs", pb.PLANE_KIND_SENSOR)):
        for i, p in enumerate(getattr(msg, field)):
            if not p.plane:
                raise DecodeError(f"MonitorStatus.{field}[{i}]: plane name empty")
            if p.plane in seen:
                raise DecodeError(f"MonitorStatus.{field}[{i}]: plane {p.plane!r} repeated")
            seen.add(p.plane)
            if p.kind == wrong:
                raise DecodeError(f"MonitorStatus.{field}[{i}]: plane {p.plane!r} of kind "
                                  f"{pb.PlaneKind.Name(p.kind)} in {field}")
    tdbs = {p.plane for p in msg.tdbs}
    duty = [d.tdb for d in msg.duty]
    if len(set(duty)) != len(duty) or not set(duty) <= tdbs:
        raise DecodeError(f"MonitorStatus.duty: TDBs {duty} not distinct of the status's TDBs {sorted(tdbs)}")
    if not all(msg.active_alarms):
        raise DecodeError("MonitorStatus.active_alarms: empty alarm name")
    if msg.HasField("advisory"):
        a = msg.advisory
        if a.HasField("band_lo_hz") != a.HasField("band_hi_hz"):
            raise DecodeError("MonitorStatus.advisory: band needs both band_lo_hz and band_hi_hz")
        if a.HasField("band_lo_hz") and not a.band_lo_hz <= a.band_hi_hz:
            raise DecodeError(f"MonitorStatus.advisory: band {a.band_lo_hz} .. {a.band_hi_hz} Hz reversed")


def _check_specific(msg: Message, rig_id: str | None) -> None:
    """The per-type rules of every message type but the sample blocks (_check_block_message)."""
    t = type(msg)
    name = t.DESCRIPTOR.name
    _check_header(msg, name, rig_id)
    if t is pb.Event:
        if msg.kind == pb.EVENT_KIND_UNSPECIFIED:
            raise DecodeError("Event: kind unspecified")
    elif t is pb.MonitorStatus:
        _check_monitor_status(msg)
    elif t is pb.ControllerCommand:
        if not msg.command_id:
            raise DecodeError("ControllerCommand: command_id empty")
        if not msg.issuer:
            raise DecodeError("ControllerCommand: issuer empty")
        if not (msg.ttl_s > 0):
            raise DecodeError(f"ControllerCommand: ttl_s {msg.ttl_s} must be > 0")
        body = msg.WhichOneof("body")
        if body is None:
            raise DecodeError("ControllerCommand: no body (pssc/smc/speed/shock/cancel_all)")
        if body == "pssc":
            axes = [a.axis for a in msg.pssc.axes]
            if len(axes) > len(AMB_AXES) or len(set(axes)) != len(axes) or not set(axes) <= set(AMB_AXES):
                raise DecodeError(f"ControllerCommand.pssc: axes {axes} not distinct of {AMB_AXES}")
    elif t is pb.CommandAck:
        if not msg.command_id:
            raise DecodeError("CommandAck: command_id empty")
        if not msg.issuer:
            raise DecodeError("CommandAck: issuer empty")
    elif t is pb.Health:
        if not msg.service:
            raise DecodeError("Health: service empty")


class _Plan(NamedTuple):
    """What _check_generic reads of one message type, in field-number order (as ListFields lists
    them), taken from the descriptor once: (field, kind, repeated, detail) with kind "float", "enum"
    (detail: the known numbers and the enum's name) or "message" (detail: its plan)."""

    fields: tuple[tuple[str, str, bool, object], ...]


def _plan(d, skip: frozenset[str] = frozenset()) -> _Plan:
    out = []
    for fd in sorted(d.fields, key=lambda f: f.number):
        if fd.name in skip:
            continue
        if fd.type == FieldDescriptor.TYPE_MESSAGE:
            if not fd.message_type.GetOptions().map_entry:  # maps of scalars: nothing to check
                out.append((fd.name, "message", fd.is_repeated, _plan(fd.message_type)))
        elif fd.type in _FLOATING:
            out.append((fd.name, "float", fd.is_repeated, None))
        elif fd.type == FieldDescriptor.TYPE_ENUM:
            out.append((fd.name, "enum", fd.is_repeated,
                        (frozenset(fd.enum_type.values_by_number), fd.enum_type.name)))
    return _Plan(tuple(out))


class _Quick(NamedTuple):
    """A plan's rules at a glance: its single float fields read in one call (their sum is finite only if
    every one is: a NaN or an infinity makes it not), its single enum fields with their known numbers,
    and its other fields (repeated ones, messages) as the plan lists them."""

    floats: Callable[[Message], tuple] | None
    enums: tuple[tuple[str, frozenset], ...]
    rest: tuple[tuple[str, str, bool, object], ...]


_QUICK: dict[int, tuple[_Plan, _Quick]] = {}  # id(plan) -> (the plan, kept so that the id stays its own; its _Quick)


def _quick(plan: _Plan) -> _Quick:
    floats = tuple(f[0] for f in plan.fields if f[1] == "float" and not f[2])
    read = None
    if len(floats) > 1:
        read = operator.attrgetter(*floats)
    elif floats:
        read = lambda m, name=floats[0]: (getattr(m, name),)  # noqa: E731
    got = _Quick(read, tuple((f[0], f[3][0]) for f in plan.fields if f[1] == "enum" and not f[2]),
                 tuple(f for f in plan.fields if f[2] or f[1] == "message"))
    _QUICK[id(plan)] = (plan, got)
    return got


def _check_plan(msg: Message, plan: _Plan, path: str) -> None:
    """_check_generic by a plan: the same rules, order and messages. When the single float and enum
    fields all pass at a glance (_Quick) only the others are gone through; else every field in the
    plan's order, so the first to fail is named as before."""
    unknown = UnknownFieldSet(msg)
    if len(unknown):
        raise DecodeError(f"{path}: unknown fields (numbers {sorted({f.field_number for f in unknown})})")
    got = _QUICK.get(id(plan))
    q = _quick(plan) if got is None else got[1]
    fields = q.rest
    if (q.floats is not None and not math.isfinite(sum(q.floats(msg)))) or \
            not all(getattr(msg, name) in known for name, known in q.enums):
        fields = plan.fields
    for name, kind, repeated, detail in fields:
        if kind == "message":
            if repeated:
                for i, item in enumerate(getattr(msg, name)):
                    _check_plan(item, detail, f"{path}.{name}[{i}]")
            elif msg.HasField(name):
                _check_plan(getattr(msg, name), detail, f"{path}.{name}")
            continue
        for v in (getattr(msg, name) if repeated else (getattr(msg, name),)):
            if kind == "float":
                if not math.isfinite(v):
                    raise DecodeError(f"{path}.{name}: {v} is not finite")
            elif v not in detail[0]:
                raise DecodeError(f"{path}.{name}: {v} is not a {detail[1]} value")


# The generic checks of a block (its data aside) as planned; what _check_block_generic does by hand.
_BLOCK_PLANS: dict[type[Message], _Plan] = {t: _plan(t.DESCRIPTOR, frozenset({"data"})) for t in BLOCK_TYPES}
_SIMPLE_BLOCK_PLAN = _Plan((("header", "message", False, _Plan((("source_time_s", "float", False, None),))),
                            ("sample_rate_hz", "float", False, None)))
_BLOCK_PLANS_SIMPLE = all(p == _SIMPLE_BLOCK_PLAN for p in _BLOCK_PLANS.values())
def _unknown(msg: Message, path: str) -> None:
    unknown = UnknownFieldSet(msg)
    if len(unknown):
        raise DecodeError(f"{path}: unknown fields (numbers {sorted({f.field_number for f in unknown})})")


def _check_block_message(msg, rig_id: str | None, wire: bytes | None, want_samples: bool) -> np.ndarray | None:
    """The whole contract of a sample block, in the order and with the messages of the generic checks
    (_check_generic: by hand for the plan of today's schema), the header's and then the block's own,
    reading `wire`, a serialisation of the block (the payload it was parsed from, or its own, made here
    if not given): a channel list seen valid before is not checked name by name again (_walk), and
    the samples, where needed, are an array over those bytes. Returns the flat samples if they were
    read or wanted (read-only where they are a view)."""
    t = type(msg)
    name = t.DESCRIPTOR.name
    rate = msg.sample_rate_hz
    if not _BLOCK_PLANS_SIMPLE:  # the schema grew: go by the plan
        _check_plan(msg, _BLOCK_PLANS[t], name)
        _check_header(msg, name, rig_id)
    else:
        _unknown(msg, name)
        has_header = msg.HasField("header")
        if has_header:
            h = msg.header
            _unknown(h, f"{name}.header")
            if not math.isfinite(h.source_time_s):
                raise DecodeError(f"{name}.header.source_time_s: {h.source_time_s} is not finite")
        if not math.isfinite(rate):
            raise DecodeError(f"{name}.sample_rate_hz: {rate} is not finite")
        if not has_header:
            raise DecodeError(f"{name}: header missing")
        _check_header_fields(h, name, rig_id)
    names = msg.channel_names
    n_ch, n_units, n_values, n = len(names), len(msg.units), len(msg.data), msg.n_samples
    known, offset = False, -1
    fast = _FAST_VIEW[t]
    if fast:
        if wire is None:
            wire = msg.SerializeToString()
        known, offset = _walk(wire, n_ch, n_units, n_values)
    if not known:
        if n_ch == 0:
            raise DecodeError(f"{name}: no channels")
        if n_units != n_ch:
            raise DecodeError(f"{name}: {n_units} units for {n_ch} channels")
        if len(set(names)) != n_ch or not all(names):
            raise DecodeError(f"{name}: channel names empty or repeated: {list(names)}")
    if n == 0:
        raise DecodeError(f"{name}: n_samples is 0")
    if n_values != n_ch * n:
        raise DecodeError(f"{name}: data length {n_values} != channels x n_samples ({n_ch} x {n} = {n_ch * n})")
    if not (rate > 0):  # also catches NaN; infinity caught above
        raise DecodeError(f"{name}: sample_rate_hz {rate} must be > 0")
    if not known and fast:
        listed = pb.RawBlock(channel_names=names, units=msg.units).SerializeToString()
        if listed not in _KNOWN_CHANNELS.get(len(listed), ()):
            _remember_channels(listed, n_ch, n_units)
    if t is pb.RawBlock:  # NaN allowed in raw data: a real rig reports dropouts so; daq flags them
        return _samples(msg, wire, offset) if want_samples else None
    if t is pb.TruthBlock:
        if not msg.truth:
            raise DecodeError("TruthBlock: truth flag is false")
        flat = _samples(msg, wire, offset)
        if not np.isfinite(flat).all():
            raise DecodeError("TruthBlock: data not finite")
        return flat
    faults = msg.channel_faults
    if len(faults) != n_ch:
        raise DecodeError(f"FrameBlock: {len(faults)} fault masks for {n_ch} channels")
    bits = 0
    for f in faults:
        bits |= f
    if bits & ~_FAULT_ALL:
        raise DecodeError(f"FrameBlock: unknown fault bits in {list(faults)}")
    # A calibrated channel may carry NaN only where daq says why: any fault bit (a faulted probe's
    # plane is withheld as NaN, never turned into a displacement).
    flat = _samples(msg, wire, offset)
    if not np.isfinite(flat).all():
        bad = ~np.isfinite(flat.reshape(n_ch, n)).all(axis=1)
        unexplained = bad & (np.asarray(faults, dtype=np.uint32) == 0)
        if unexplained.any():
            chans = [names[i] for i in np.flatnonzero(unexplained)]
            raise DecodeError(f"FrameBlock: non-finite samples in unflagged channels {chans}")
    return flat


def validate(msg: Message, *, rig_id: str | None = None) -> None:
    """Raise DecodeError unless `msg` satisfies the contract (optionally for one rig)."""
    if type(msg) not in MAX_PAYLOAD_BYTES:
        raise DecodeError(f"{type(msg).__name__} is not a bus message type")
    t = type(msg)
    if t in _BLOCK_PLANS:
        _check_block_message(msg, rig_id, None, False)
        return
    # _check_generic by the type's plan (made once): the same checks, order and messages without asking the
    # descriptor about every field of every message (a MonitorStatus, 25 a second per monitor: 33 us not 85)
    plan = _PLANS.get(t)
    if plan is None:
        plan = _PLANS[t] = _plan(t.DESCRIPTOR)
    _check_plan(msg, plan, t.DESCRIPTOR.name)
    _check_specific(msg, rig_id)


_PLANS: dict[type[Message], _Plan] = {}  # the bus message types' plans (MAX_PAYLOAD_BYTES: a bounded set)


# ---------------------------------------------------------------------------------------------
# the block scanner: a valid sample block read straight off its bytes
#
# The blocks are the bus's bulk (100 per second per stream, 14 x 100 samples each). upb writes their
# top-level fields in field-number order, proto3 leaving out fields at their default: header (1),
# sample_rate_hz (2), channel_names (3) and units (4), n_samples (5), the packed samples (6), then
# channel_faults (7, packed), gap_before (8), gaps_total (9), raw_sequence (10) of a FrameBlock or
# truth (7) of a TruthBlock. `_scan` reads a payload laid out so in one pass from the front, each step
# starting where the previous field ended, and returns its contents only if every byte belongs to a field
# it knows and the whole contract holds. The header alone is parsed by upb (a varint or a string read
# in Python costs more than upb's whole header). Anything else — another field order, a field twice,
# an unknown field, a varint it does not expect, any contract violation — gives None, and the caller
# takes the strict path (upb parse, then _check_block_message), which decodes or says what is wrong. So
# the scanner can only make decoding faster, never accept what the strict path refuses: the tests
# check that with hypothesis on valid, spoiled and re-ordered serialisations.

_HEADER_FROM = pb.Header.FromString
_UFS = UnknownFieldSet
_UNPACK_D = struct.Struct("<d").unpack_from
_PACK_D = struct.Struct("<d").pack
_TUPLE_NEW = tuple.__new__
_isfinite = math.isfinite
_INF = math.inf
_RAW, _TRUTH = pb.RawBlock, pb.TruthBlock
U64_MAX = 2**64 - 1
_FAULT_BYTES_KNOWN = bytes(range(_FAULT_ALL + 1))  # one-byte fault masks with known bits only
# Channel lists that passed the channel checks, serialised (fields 3 and 4) -> (names, units) as
# tuples; their lengths; the last list each block type was seen with. Replaced, never changed in
# place (readers in other threads); bounded: a peer inventing channel lists must not grow memory.
_LISTS: dict[bytes, tuple[tuple[str, ...], tuple[str, ...]]] = {}
_LIST_SIZES: tuple[int, ...] = ()
_LAST_LIST: dict[type[Message], tuple[bytes, tuple[str, ...], tuple[str, ...]]] = {}
# The last run from the rate to the samples' length each block type was seen with, valid: (those bytes,
# rate, names, units, n_samples, the samples' byte count, the array's shape); the raw blocks' also as
# _RAW_STREAM, for decode_block: (the bytes from the header's end to the samples' end, the run, its length,
# shape, rate, names, units, n_samples), None where a block of it might exceed the size limit.
_LAST_MID: dict[type[Message], tuple] = {}
_RAW_STREAM: tuple | None = None
_SMALL_VARINTS = tuple(_varint(i) for i in range(1 << 14))  # one- and two-byte varints, ready made


def _varint_at(buf: bytes, pos: int) -> tuple[int, int]:
    """(value, position after it) of the varint at `pos`; IndexError past the end."""
    b = buf[pos]
    if b < 0x80:
        return b, pos + 1
    value, shift = b & 0x7F, 7
    pos += 1
    while True:
        b = buf[pos]
        pos += 1
        if b < 0x80:
            return value | (b << shift), pos
        value |= (b & 0x7F) << shift
        shift += 7


def _varint_bytes(n: int) -> bytes:
    return _SMALL_VARINTS[n] if n < 16384 else _varint(n)


_ZEROS: dict[tuple[int, str], np.ndarray] = {}  # (size, dtype) -> zeros, for _all_finite


def _all_finite(data: np.ndarray) -> bool:
    """Every sample finite? In one call for floating samples: the dot product with zeros is 0 if they all
    are and NaN if one is NaN or infinite (x * 0 is NaN only for those), and never overflows."""
    dt = data.dtype
    if dt.kind != "f":
        return bool(np.isfinite(data).all())
    key = (data.size, dt.str)
    zeros = _ZEROS.get(key)
    if zeros is None:
        if len(_ZEROS) >= _CACHE_MAX:
            _ZEROS.clear()
        zeros = _ZEROS[key] = np.zeros(data.size, dt)
    return not math.isnan(np.vdot(data, zeros))


def _nan_explained(data: np.ndarray, faults: bytes) -> bool:
    """A frame's samples are finite in every channel whose fault mask (one byte each) is 0."""
    if not faults.strip(b"\x00"):  # no channel flagged: every sample finite
        return _all_finite(data)
    finite = np.isfinite(data).all(axis=1)
    return bool(finite.all()) or not (~finite & (np.frombuffer(faults, np.uint8) == 0)).any()


def _remember_list(listed: bytes, names: tuple[str, ...], units: tuple[str, ...]) -> None:
    global _LISTS, _LIST_SIZES
    known = {} if len(_LISTS) >= _CACHE_MAX else _LISTS
    _LISTS = {**known, listed: (names, units)}
    _LIST_SIZES = tuple(sorted({len(k) for k in _LISTS}))


def _read_list(wire: bytes, pos: int) -> tuple[bytes, tuple[str, ...], tuple[str, ...]] | None:
    """The channel list (fields 3 and 4, in any interleaving) from `pos`: (its bytes, names, units) if it
    is valid (names non-empty and distinct, one unit each), else None."""
    start, n = pos, len(wire)
    names: list[str] = []
    units: list[str] = []
    while pos < n:
        tag = wire[pos]
        if tag == 0x1A:
            into = names
        elif tag == 0x22:
            into = units
        else:
            break
        size, pos = _varint_at(wire, pos + 1)
        if pos + size > n:
            return None
        into.append(wire[pos:pos + size].decode("utf-8"))  # upb refuses invalid UTF-8 in a string too
        pos += size
    n_ch = len(names)
    if n_ch == 0 or len(units) != n_ch or len(set(names)) != n_ch or not all(names):
        return None
    listed = wire[start:pos]
    out = (listed, tuple(names), tuple(units))
    _remember_list(*out)
    return out


def _scan(t: type[Message], wire: bytes, rig_id: str | None):
    """A valid block `t` laid out as upb writes one: (its Block, offset of the samples, their shape).
    None: not so laid out, or not valid; the strict path decides."""
    global _RAW_STREAM
    try:
        n = len(wire)
        hl = wire[1]
        if wire[0] != 0x0A:
            return None
        if hl < 0x80:
            hs = 2
        else:
            hl, hs = _varint_at(wire, 1)
        he = hs + hl
        if he + 9 > n or wire[he] != 0x11:
            return None
        try:
            h = _HEADER_FROM(wire[hs:he])
        except _PbDecodeError:
            return None
        if (len(UnknownFieldSet(h)) or h.schema_version != SCHEMA_VERSION or not h.producer
                or not _isfinite(h.source_time_s)):
            return None
        r = h.rig_id
        if not r or (rig_id is not None and r != rig_id):
            return None
        # The fields between the header and the samples (rate, channel list, n_samples, the samples' tag
        # and length) are the same bytes in every block of a stream: one comparison with the last
        # such run of this block type, seen valid, reads them all.
        mid = _LAST_MID.get(t)
        if mid is not None and wire.startswith(mid[0], he):
            _, rate, names, units, ns, nb, shape = mid
            ds = he + len(mid[0])
        else:
            rate = _UNPACK_D(wire, he + 1)[0]
            if not 0.0 < rate < _INF:
                return None
            pos = he + 9
            last = _LAST_LIST.get(t)
            if last is not None and wire.startswith(last[0], pos):
                listed, names, units = last
            else:
                for size in _LIST_SIZES:
                    listed = wire[pos:pos + size]
                    got = _LISTS.get(listed)
                    if got is not None and wire[pos + size] not in (0x1A, 0x22):
                        names, units = got
                        break
                else:
                    read = _read_list(wire, pos)
                    if read is None:
                        return None
                    listed, names, units = read
                _LAST_LIST[t] = (listed, names, units)
            pos += len(listed)
            ns = wire[pos + 1]
            if wire[pos] != 0x28:
                return None
            if ns < 0x80:
                pos += 2
            else:
                ns, pos = _varint_at(wire, pos + 1)
            nb = wire[pos + 1]
            if wire[pos] != 0x32:
                return None
            if nb < 0x80:
                ds = pos + 2
            elif wire[pos + 2] < 0x80:
                nb, ds = (nb & 0x7F) | (wire[pos + 2] << 7), pos + 3
            else:
                nb, ds = _varint_at(wire, pos + 1)
            n_ch = len(names)
            if ns == 0 or nb != 4 * n_ch * ns:
                return None
            shape = (n_ch, ns)
            _LAST_MID[t] = mid = (wire[he:ds], rate, names, units, ns, nb, shape)
            if t is _RAW:
                after = ds - he + nb  # decode_block takes headers of one length byte: at most 127 bytes
                _RAW_STREAM = ((after, mid[0], ds - he, shape, rate, names, units, ns)
                               if 2 + 127 + after <= MAX_PAYLOAD_BYTES[_RAW] else None)
        n_ch = len(names)
        pos = ds + nb
        if pos > n:
            return None
        if t is _RAW:  # NaN allowed in raw data (a real rig's dropout): daq flags it
            if pos != n:
                return None
            return _TUPLE_NEW(Block, (t, h, rate, names, units, ns, (), 0, 0, 0, wire)), ds, shape
        flat = np.frombuffer(wire, _F32_LE, n_ch * ns, ds)
        if t is _TRUTH:
            if pos + 2 != n or wire[pos] != 0x38 or wire[pos + 1] != 0x01:
                return None
            if not _all_finite(flat):
                return None
            return _TUPLE_NEW(Block, (t, h, rate, names, units, ns, (), 0, 0, 0, wire)), ds, shape
        # FrameBlock: one byte per fault mask (known bits only), then the gap fields if not 0
        if wire[pos] != 0x3A or wire[pos + 1] != n_ch:
            return None
        faults = wire[pos + 2:pos + 2 + n_ch]
        if faults.translate(None, _FAULT_BYTES_KNOWN):
            return None
        pos += 2 + n_ch
        extra = [0, 0, 0]
        for i, tag in enumerate((0x40, 0x48, 0x50)):
            if pos < n and wire[pos] == tag:
                extra[i], pos = _varint_at(wire, pos + 1)
        if pos != n or max(extra) > U64_MAX:
            return None
        if not _nan_explained(flat.reshape(n_ch, ns), faults):
            return None
        return _TUPLE_NEW(Block, (t, h, rate, names, units, ns, tuple(faults), *extra, wire)), ds, shape
    except (IndexError, UnicodeDecodeError):
        return None


class Block(NamedTuple):
    """A decoded sample block (`decode_block`) without building its protobuf message: its fields as
    plain values (the channel lists as tuples), the header as the protobuf Header it is, the type, and
    the payload it was decoded from. `message()` parses the payload into the protobuf message.
    channel_faults and the gap fields are a FrameBlock's (empty / 0 otherwise), truth a TruthBlock's."""

    msg_type: type[Message]
    header: pb.Header
    sample_rate_hz: float
    channel_names: tuple[str, ...]
    units: tuple[str, ...]
    n_samples: int
    channel_faults: tuple[int, ...]
    gap_before: int
    gaps_total: int
    raw_sequence: int
    payload: bytes

    @property
    def truth(self) -> bool:
        return self.msg_type is pb.TruthBlock

    def message(self) -> Message:
        """The protobuf message (RawBlock, FrameBlock or TruthBlock) of the payload."""
        return self.msg_type.FromString(self.payload)


def _block_of(msg, wire: bytes) -> Block:
    frame = type(msg) is pb.FrameBlock
    return Block(type(msg), msg.header, msg.sample_rate_hz, tuple(msg.channel_names), tuple(msg.units),
                 msg.n_samples, tuple(msg.channel_faults) if frame else (), msg.gap_before if frame else 0,
                 msg.gaps_total if frame else 0, msg.raw_sequence if frame else 0, wire)


def _scan_checked(t: type[Message]) -> bool:
    """Does `_scan` read what upb writes for block type `t`, to the same values? Checked once at import
    on blocks with every optional field set and unset; a type that fails is always decoded strictly."""
    if not (_FAST_VIEW[t] and _BLOCK_PLANS_SIMPLE):
        return False
    by_number = {f.number: (f.name, f.type, f.is_repeated) for f in t.DESCRIPTOR.fields}
    tail = {pb.RawBlock: {}, pb.TruthBlock: {7: ("truth", FieldDescriptor.TYPE_BOOL, False)},
            pb.FrameBlock: {7: ("channel_faults", FieldDescriptor.TYPE_UINT32, True),
                            8: ("gap_before", FieldDescriptor.TYPE_UINT64, False),
                            9: ("gaps_total", FieldDescriptor.TYPE_UINT64, False),
                            10: ("raw_sequence", FieldDescriptor.TYPE_UINT64, False)}}[t]
    if {k: v for k, v in by_number.items() if k > 6} != tail:
        return False
    if t is pb.FrameBlock and not t.DESCRIPTOR.fields_by_number[7].is_packed:
        return False
    hd = pb.Header.DESCRIPTOR.fields_by_number
    if [(hd[i].name, hd[i].type) for i in sorted(hd)] != [
            ("schema_version", FieldDescriptor.TYPE_UINT32), ("rig_id", FieldDescriptor.TYPE_STRING),
            ("sequence", FieldDescriptor.TYPE_UINT64), ("source_time_s", FieldDescriptor.TYPE_DOUBLE),
            ("wall_time_ns", FieldDescriptor.TYPE_INT64), ("valid", FieldDescriptor.TYPE_BOOL),
            ("producer", FieldDescriptor.TYPE_STRING)]:
        return False
    for big in (False, True):
        msg = t(sample_rate_hz=1e4, channel_names=["scan-check-a", "scan-check-b"], units=["V", "A"], n_samples=3)
        msg.header.CopyFrom(make_header("scan-check", 2**40 if big else 0, 1.5 if big else 0.0,
                                        "p" * (200 if big else 1), valid=big, wall_time_ns=-5 if big else 0))
        msg.data.extend([0.5, -1.0, 2.0, 3.0, 4.0, 5.0])
        if t is pb.TruthBlock:
            msg.truth = True
        if t is pb.FrameBlock:
            msg.channel_faults.extend([_FAULT_ALL, 0] if big else [0, 0])
            if big:
                msg.gap_before, msg.gaps_total, msg.raw_sequence = 3, 2**63, U64_MAX
        wire = msg.SerializeToString()
        got = _scan(t, wire, "scan-check")
        if got is None:
            return False
        (_, h, rate, names, units, ns, faults, gb, gt, rs, _), ds, shape = got
        frame = t is pb.FrameBlock
        if (h != msg.header or rate != msg.sample_rate_hz or list(names) != list(msg.channel_names)
                or list(units) != list(msg.units) or ns != msg.n_samples or shape != (2, 3)
                or np.frombuffer(wire, _F32_LE, 6, ds).tolist() != list(msg.data)
                or (frame and (list(faults) != list(msg.channel_faults)
                               or (gb, gt, rs) != (msg.gap_before, msg.gaps_total, msg.raw_sequence)))):
            return False
    return True


_FAST_SCAN: dict[type[Message], bool] = {t: _scan_checked(t) for t in BLOCK_TYPES}
_FAST_LIMIT: dict[type[Message], int] = {t: MAX_PAYLOAD_BYTES[t] for t in BLOCK_TYPES if _FAST_SCAN[t]}
_LISTS, _LIST_SIZES, _LAST_LIST, _LAST_MID, _RAW_STREAM = {}, (), {}, {}, None  # forget the check's lists


# ---------------------------------------------------------------------------------------------
# wire


def encode(msg: Message) -> bytes:
    """Serialise a message after validating it: a producer cannot put a bad message on the bus.
    Raises DecodeError (the one contract error) if it violates the contract or is oversize."""
    t = type(msg)
    if t in _BLOCK_PLANS:
        data = msg.SerializeToString()
        if not (_FAST_SCAN[t] and _scan(t, data, None) is not None):  # valid at a glance, or the checks say
            _check_block_message(msg, None, data, False)  # the samples checked as an array over `data`
    else:
        validate(msg)
        data = msg.SerializeToString()
    limit = MAX_PAYLOAD_BYTES[t]
    if len(data) > limit:
        raise DecodeError(f"{t.DESCRIPTOR.name}: {len(data)} bytes exceeds limit {limit}")
    return data


_RATE_TYPES = (float, int, np.float64, np.float32)
_BUILDERS = {pb.RawBlock: raw_block, pb.TruthBlock: truth_block, pb.FrameBlock: frame_block}
_NDARRAY = np.ndarray
_HEADER = pb.Header
# Channel tuples seen valid by encode_block: id -> (the tuple, its list serialised, {(rate, n_samples): the
# bytes from the rate to the samples' length}); the tuple is held, so its id is not reused while it is
# here. Only tuples (immutable) are remembered by identity.
_ENC_LISTS: dict[int, tuple[tuple, bytes, dict]] = {}
# The last stream encode_block wrote of each block type, valid: (the channel tuple, the array's shape, the
# rate and its type, the bytes from the rate to the samples' length, the size limit). A block of the same
# stream needs its header checked and its tail made only.
_ENC_LAST: dict[type[Message], tuple] = {}
_HEADS = tuple(b"\x0a" + _varint(i) for i in range(128))  # the header's tag and length (one byte)
_JOIN = b"".join
_TAIL_TRUTH = b"\x38\x01"  # truth = true


def encode_block(
    msg_type: type[Message],
    header: pb.Header,
    sample_rate_hz: float,
    data: np.ndarray,
    channels: Sequence[Channel],
    *,
    channel_faults: Sequence[int] | None = None,
    gap_before: int = 0,
    gaps_total: int = 0,
    raw_sequence: int = 0,
) -> bytes:
    """`encode(raw_block(...))` (truth_block, frame_block: by `msg_type`) without building the
    message: the same bytes, the same checks and errors, in under 2 us for a float32 array and
    a channel tuple seen before. The frame fields (channel_faults, gap_before, gaps_total, raw_sequence)
    are FrameBlock's only."""
    last = _ENC_LAST.get(msg_type)
    h = header
    if (last is not None and last[0] is channels and type(data) is _NDARRAY and data.shape == last[1]
            and type(sample_rate_hz) is last[3] and sample_rate_hz == last[2] and data.dtype is _F32_LE
            and type(h) is _HEADER and not len(_UFS(h)) and h.schema_version == SCHEMA_VERSION and h.rig_id
            and h.producer and _isfinite(h.source_time_s)):
        if msg_type is _RAW and channel_faults is None and not (gap_before or gaps_total or raw_sequence):
            tail = b""
        else:
            tail = _fast_tail(msg_type, data, last[1][0], channel_faults, gap_before, gaps_total, raw_sequence)
        hdr = h.SerializePartialToString()  # proto3 has no required fields: SerializeToString's bytes
        hl = len(hdr)
        if tail is not None and hl < 128:
            try:  # the array's own buffer where it is C-contiguous (bytes.join refuses any other)
                wire = _JOIN((_HEADS[hl], hdr, last[4], data, tail))
            except TypeError:
                wire = _JOIN((_HEADS[hl], hdr, last[4], data.tobytes(), tail))
            if len(wire) <= last[5]:
                return wire
    if (type(data) is _NDARRAY and type(header) is _HEADER and data.ndim == 2 and data.dtype == _F32_LE
            and _FAST_SCAN.get(msg_type) and type(sample_rate_hz) in _RATE_TYPES and 0 < sample_rate_hz < _INF):
        entry = _ENC_LISTS.get(id(channels)) if type(channels) is tuple else None
        if entry is not None and entry[0] is channels:
            listed, mids = entry[1], entry[2]
        else:
            listed, mids = _valid_list(channels), {}  # b"": not valid, or not plain Channels: the checks decide
            if listed and type(channels) is tuple:
                if len(_ENC_LISTS) >= _CACHE_MAX:
                    _ENC_LISTS.clear()
                _ENC_LISTS[id(channels)] = (channels, listed, mids)
        n_ch, n = data.shape
        h = header
        if (listed and n and n_ch == len(channels) and not len(UnknownFieldSet(h))
                and h.schema_version == SCHEMA_VERSION and h.rig_id and h.producer and _isfinite(h.source_time_s)):
            if msg_type is _RAW and channel_faults is None and not (gap_before or gaps_total or raw_sequence):
                tail = b""
            else:
                tail = _fast_tail(msg_type, data, n_ch, channel_faults, gap_before, gaps_total, raw_sequence)
            if tail is not None:
                hdr = h.SerializeToString()
                # rate, channel list, n_samples and the samples' tag and length: the same for a stream
                mid = mids.get((sample_rate_hz, n))
                if mid is None:
                    mid = b"".join((b"\x11", _PACK_D(sample_rate_hz), listed, b"\x28", _varint(n), b"\x32",
                                    _varint(4 * n_ch * n)))
                    if len(mids) >= 16:
                        mids.clear()
                    mids[(sample_rate_hz, n)] = mid
                hl = len(hdr)
                wire = b"".join((b"\x0a", _SMALL_VARINTS[hl] if hl < 16384 else _varint(hl), hdr, mid, data.tobytes(),
                                 tail))
                limit = MAX_PAYLOAD_BYTES[msg_type]
                if len(wire) <= limit:
                    if type(channels) is tuple:  # remembered in _ENC_LISTS: held, immutable
                        _ENC_LAST[msg_type] = (channels, data.shape, sample_rate_hz, type(sample_rate_hz), mid, limit)
                    return wire
    return _encode_block_checked(msg_type, header, sample_rate_hz, data, channels, channel_faults=channel_faults,
                                 gap_before=gap_before, gaps_total=gaps_total, raw_sequence=raw_sequence)


def _valid_list(channels) -> bytes:
    """The serialised channel list of `channels` if they are Channels and valid (remembered as valid),
    else b""."""
    if not all(type(c) is Channel and type(c.name) is str and type(c.unit) is str for c in channels):
        return b""
    listed = _names_units(channels)
    if listed not in _LISTS:
        names = tuple(c.name for c in channels)
        if not names or len(set(names)) != len(names) or not all(names):
            return b""
        _remember_list(listed, names, tuple(c.unit for c in channels))
    return listed


def _fast_tail(t, data: np.ndarray, n_ch: int, channel_faults, gap_before, gaps_total, raw_sequence) -> bytes | None:
    """The fields after the samples of a valid block, or None where encode_block's checks must decide."""
    if t is pb.RawBlock:
        return b"" if channel_faults is None and not (gap_before or gaps_total or raw_sequence) else None
    if t is pb.TruthBlock:
        if channel_faults is not None or gap_before or gaps_total or raw_sequence:
            return None
        return _TAIL_TRUTH if _all_finite(data.ravel()) else None
    if channel_faults is None:
        faults = bytes(n_ch)
    elif type(channel_faults) is list or type(channel_faults) is tuple:
        try:
            faults = bytes(channel_faults)
        except (TypeError, ValueError):
            return None
        if len(faults) != n_ch or faults.translate(None, _FAULT_BYTES_KNOWN):
            return None
    else:
        return None
    parts = [b"\x3a", _SMALL_VARINTS[n_ch], faults]
    for tag, v in ((b"\x40", gap_before), (b"\x48", gaps_total), (b"\x50", raw_sequence)):
        if type(v) is not int or not 0 <= v <= U64_MAX:
            return None
        if v:
            parts += (tag, _varint_bytes(v))
    if not _nan_explained(data, faults):
        return None
    return b"".join(parts)


def _encode_block_checked(
    msg_type: type[Message],
    header: pb.Header,
    sample_rate_hz: float,
    data: np.ndarray,
    channels: Sequence[Channel],
    *,
    channel_faults: Sequence[int] | None = None,
    gap_before: int = 0,
    gaps_total: int = 0,
    raw_sequence: int = 0,
) -> bytes:
    """encode_block's checks, in the order and with the errors of `encode(builder(...))`, then the bytes."""
    builder = _BUILDERS.get(msg_type)
    if builder is None:
        raise TypeError(f"{msg_type!r} is not a sample block type")
    frame = msg_type is pb.FrameBlock
    if not frame and (channel_faults is not None or gap_before or gaps_total or raw_sequence):
        raise TypeError(f"{msg_type.DESCRIPTOR.name} has no frame fields (channel_faults, gaps, raw_sequence)")
    if (not (_FAST_VIEW[msg_type] and _BLOCK_PLANS_SIMPLE) or type(header) is not pb.Header
            or type(sample_rate_hz) not in _RATE_TYPES):  # anything unusual: as the builder takes it
        kw = dict(channel_faults=channel_faults, gap_before=gap_before, gaps_total=gaps_total,
                  raw_sequence=raw_sequence) if frame else {}
        return encode(builder(header, sample_rate_hz, data, channels, **kw))
    arr = _block_rows(data, channels)
    name = msg_type.DESCRIPTOR.name
    tail = b""
    if frame:  # first, as frame_block fails on a value out of range or of the wrong type
        rest = pb.FrameBlock(channel_faults=[0] * len(channels) if channel_faults is None else channel_faults,
                             gap_before=gap_before, gaps_total=gaps_total, raw_sequence=raw_sequence)
        faults = rest.channel_faults
        tail = rest.SerializeToString()
    elif msg_type is pb.TruthBlock:
        tail = b"\x38\x01"  # truth = true
    hdr = header.SerializeToString()
    rate = struct.pack("<d", sample_rate_hz)  # a value frame_block could not store fails here too
    # the checks of _check_block_message, in its order, on what the message would hold
    unknown = UnknownFieldSet(header)
    if len(unknown):
        raise DecodeError(f"{name}.header: unknown fields (numbers {sorted({f.field_number for f in unknown})})")
    if not math.isfinite(header.source_time_s):
        raise DecodeError(f"{name}.header.source_time_s: {header.source_time_s} is not finite")
    if not math.isfinite(sample_rate_hz):
        raise DecodeError(f"{name}.sample_rate_hz: {float(sample_rate_hz)} is not finite")
    _check_header_fields(header, name, None)
    listed = _names_units(channels)
    n_ch, n = arr.shape
    known = listed in _KNOWN_CHANNELS.get(len(listed), ())
    if not known:
        names = [c.name for c in channels]
        if n_ch == 0:
            raise DecodeError(f"{name}: no channels")
        if len(set(names)) != n_ch or not all(names):
            raise DecodeError(f"{name}: channel names empty or repeated: {names}")
    if n == 0:
        raise DecodeError(f"{name}: n_samples is 0")
    if not (sample_rate_hz > 0):
        raise DecodeError(f"{name}: sample_rate_hz {float(sample_rate_hz)} must be > 0")
    if not known:
        _remember_channels(listed, n_ch, n_ch)
    if listed not in _LISTS:
        _remember_list(listed, tuple(c.name for c in channels), tuple(c.unit for c in channels))
    if msg_type is pb.TruthBlock:
        if not np.isfinite(arr).all():
            raise DecodeError("TruthBlock: data not finite")
    elif frame:
        if len(faults) != n_ch:
            raise DecodeError(f"FrameBlock: {len(faults)} fault masks for {n_ch} channels")
        bits = 0
        for f in faults:
            bits |= f
        if bits & ~_FAULT_ALL:
            raise DecodeError(f"FrameBlock: unknown fault bits in {list(faults)}")
        if not np.isfinite(arr).all():
            unexplained = ~np.isfinite(arr).all(axis=1) & (np.asarray(faults, dtype=np.uint32) == 0)
            if unexplained.any():
                chans = [channels[i].name for i in np.flatnonzero(unexplained)]
                raise DecodeError(f"FrameBlock: non-finite samples in unflagged channels {chans}")
    body = arr.astype(_F32_LE, copy=False).tobytes()
    wire = b"".join((b"\x0a", _varint(len(hdr)), hdr, b"\x11", rate, listed, b"\x28", _varint(n),
                     _data_head(len(body)), body, tail))
    limit = MAX_PAYLOAD_BYTES[msg_type]
    if len(wire) > limit:
        raise DecodeError(f"{name}: {len(wire)} bytes exceeds limit {limit}")
    return wire


def _parse(msg_type: type[M], payload: bytes | bytearray | memoryview, max_bytes: int | None) -> tuple[M, bytes]:
    wire = _payload_bytes(msg_type, payload, max_bytes)
    msg = msg_type()
    try:
        msg.ParseFromString(wire)
    except (_PbDecodeError, RuntimeError, ValueError) as e:
        raise DecodeError(f"{msg_type.DESCRIPTOR.name}: does not parse ({len(payload)} bytes): {e}") from None
    return msg, wire


def _payload_bytes(msg_type: type[Message], payload: bytes | bytearray | memoryview, max_bytes: int | None) -> bytes:
    if msg_type not in MAX_PAYLOAD_BYTES:
        raise TypeError(f"{msg_type!r} is not a bus message type")
    limit = MAX_PAYLOAD_BYTES[msg_type] if max_bytes is None else max_bytes
    n = len(payload)
    if n > limit:
        raise DecodeError(f"{msg_type.DESCRIPTOR.name}: payload of {n} bytes exceeds limit {limit}")
    if n == 0:
        raise DecodeError(f"{msg_type.DESCRIPTOR.name}: empty payload")
    return payload if type(payload) is bytes else bytes(payload)


def decode(
    msg_type: type[M],
    payload: bytes | bytearray | memoryview,
    *,
    rig_id: str | None = None,
    max_bytes: int | None = None,
) -> M:
    """Parse and validate one payload; raise DecodeError saying what is wrong."""
    if _FAST_SCAN.get(msg_type):
        wire = _payload_bytes(msg_type, payload, max_bytes)
        if _scan(msg_type, wire, rig_id) is not None:  # valid: upb only builds the message
            return msg_type.FromString(wire)
        msg, wire = _parse(msg_type, wire, max_bytes)
    else:
        msg, wire = _parse(msg_type, payload, max_bytes)
    if msg_type in _BLOCK_PLANS:
        _check_block_message(msg, rig_id, wire, False)
    else:
        validate(msg, rig_id=rig_id)
    return msg


_F32_2D = np.ndarray


def decode_block(
    msg_type: type[M],
    payload: bytes | bytearray | memoryview,
    *,
    rig_id: str | None = None,
    max_bytes: int | None = None,
) -> tuple[Block, np.ndarray]:
    """`decode` for a sample block without building its protobuf message: the block's fields as a
    `Block` (channel names and units as tuples; `.message()` gives the protobuf message) and its samples
    as a (channels, samples) float32 array, read-only (copy it to write): a view of the payload's bytes
    where they are laid out as upb writes them, else a copy; the same values as `block_array(decode(...))`.
    The same checks and errors as `decode`."""
    if msg_type is _RAW and type(payload) is bytes and max_bytes is None:
        # A raw block of the stream last seen (_scan's hit, for the bulk of the bus): a header of one
        # length byte, then the stream's bytes from the rate to the samples' length, then the samples
        # to the end (within the size limit: _RAW_STREAM is only set so); upb parses the header.
        s = _RAW_STREAM
        if s is not None:
            after, run, run_len, shape, rate, names, units, ns = s
            he = len(payload) - after  # where the header ends, if this is such a block
            if 1 < he < 130 and payload[1] == he - 2 and payload[0] == 0x0A and payload.startswith(run, he):
                try:
                    h = _HEADER_FROM(payload[2:he])
                except _PbDecodeError:
                    h = None
                if (h is not None and not len(_UFS(h)) and h.schema_version == SCHEMA_VERSION and h.producer
                        and _isfinite(h.source_time_s)):
                    r = h.rig_id
                    if r and (rig_id is None or r == rig_id):
                        return (_TUPLE_NEW(Block, (_RAW, h, rate, names, units, ns, (), 0, 0, 0, payload)),
                                _F32_2D(shape, _F32_LE, payload, he + run_len))
    if type(payload) is bytes and max_bytes is None and 0 < len(payload) <= _FAST_LIMIT.get(msg_type, 0):
        got = _scan(msg_type, payload, rig_id)
        if got is not None:
            block, ds, shape = got
            return block, _F32_2D(shape, _F32_LE, payload, ds)
    if msg_type not in _BLOCK_PLANS:
        raise TypeError(f"{msg_type!r} is not a sample block type")
    wire = _payload_bytes(msg_type, payload, max_bytes)
    got = _scan(msg_type, wire, rig_id) if _FAST_SCAN[msg_type] else None
    if got is not None:
        block, ds, shape = got
        return block, _F32_2D(shape, _F32_LE, wire, ds)
    msg, wire = _parse(msg_type, wire, max_bytes)
    flat = _check_block_message(msg, rig_id, wire, True)
    if flat.flags.writeable:  # a copy out of the container: read-only too, as the view is
        flat.flags.writeable = False
    return _block_of(msg, wire), flat.reshape(len(msg.channel_names), msg.n_samples)
