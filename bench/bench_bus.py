"""Bus benchmarks: codec throughput of a raw block against the element-by-element codec it replaced
and against naive JSON, and loopback publish->receive latency and loss of raw blocks at the 10 kHz
sample rate over two sessions.

The codec's figures are medians over paired rounds. On the shared machine one process's speed shifts
by up to ~1.9x within a run, for the baseline and the fast path alike (each figure gives the range of
its rounds: within one run the baseline spanned 9.9k-16.4k blocks/s, within another the fast path
160k-300k). The former
figure, the best rate of each of five rounds of 0.5 s divided (legacy, proto, fast, json in turn, no
warm-up), took each side's best from whichever round caught a fast spell: over six runs of one codec
it read 15.3-25.6. Here a warm-up round is not counted, each of 11 rounds of 0.25 s times the baseline
and the fast path back to back, their order swapped every round, and a ratio is the median of the
rounds' own ratios: 18.1-19.8 over the same six runs (load average 1.7-2.5;
`python -m bench -k bench_bus`, the two versions alternated). The best-of ratio over the same rounds
is still given (`raw_block_fast_path_vs_legacy_best_of`, 18.2-19.7 there) to compare; the median is
the figure, as a fast spell in one half of one pair moves it least."""

from __future__ import annotations

import json
import math
import statistics
import threading
import time

import numpy as np
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.unknown_fields import UnknownFieldSet

from bus import ambguard_pb2 as pb
from bus import codec, keys, registry, session
from bus.subscriber import Subscriber

RIG = "bench-rig"
N_SAMPLES = 100
SAMPLE_RATE_HZ = 10_000.0
ROUNDS = 11  # codec rounds counted, each timing every roundtrip for SLICE_S of CPU time
SLICE_S = 0.25


# ---------------------------------------------------------------------------------------------
# The codec's block path before the fast path (kept as the baseline): samples in and out of the upb
# container element by element, and validation by walking ListFields.


def _legacy_raw_block(header, sample_rate_hz, data, channels=codec.RAW_CHANNELS):
    msg = pb.RawBlock()
    arr = np.asarray(data, dtype=np.float32)
    msg.header.CopyFrom(header)
    msg.sample_rate_hz = sample_rate_hz
    msg.channel_names.extend([c.name for c in channels])
    msg.units.extend([c.unit for c in channels])
    msg.n_samples = arr.shape[1]
    msg.data.extend(arr.ravel(order="C").tolist())
    return msg


def _legacy_check_generic(msg, path, skip_data):
    unknown = UnknownFieldSet(msg)
    if len(unknown):
        raise codec.DecodeError(f"{path}: unknown fields")
    for fd, value in msg.ListFields():
        name = f"{path}.{fd.name}"
        if skip_data and fd.name == "data":
            continue
        if fd.type == FieldDescriptor.TYPE_MESSAGE:
            if fd.message_type.GetOptions().map_entry:
                continue
            items = value if fd.is_repeated else (value,)
            for i, sub in enumerate(items):
                _legacy_check_generic(sub, f"{name}[{i}]" if fd.is_repeated else name, False)
        elif fd.type in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
            for v in (value if fd.is_repeated else (value,)):
                if not math.isfinite(v):
                    raise codec.DecodeError(f"{name}: {v} is not finite")
        elif fd.type == FieldDescriptor.TYPE_ENUM:
            for v in (value if fd.is_repeated else (value,)):
                if v not in fd.enum_type.values_by_number:
                    raise codec.DecodeError(f"{name}: {v} is not a {fd.enum_type.name} value")


def _legacy_validate_raw(msg, rig_id=None):
    _legacy_check_generic(msg, "RawBlock", True)
    codec._check_header(msg, "RawBlock", rig_id)  # unchanged by the fast path
    n_ch = len(msg.channel_names)
    if n_ch == 0 or len(msg.units) != n_ch or len(set(msg.channel_names)) != n_ch or not all(msg.channel_names):
        raise codec.DecodeError("RawBlock: channels")
    if msg.n_samples == 0 or len(msg.data) != n_ch * msg.n_samples or not (msg.sample_rate_hz > 0):
        raise codec.DecodeError("RawBlock: shape")


def _legacy_encode(msg):
    _legacy_validate_raw(msg)
    return msg.SerializeToString()


def _legacy_decode_raw(payload, rig_id=None):
    msg = pb.RawBlock()
    msg.ParseFromString(bytes(payload))
    _legacy_validate_raw(msg, rig_id)
    return msg


def _legacy_block_array(msg):
    return np.asarray(msg.data, dtype=np.float32).reshape(len(msg.channel_names), msg.n_samples)


def _block(seq: int, data: np.ndarray) -> pb.RawBlock:
    h = codec.make_header(RIG, seq, seq * N_SAMPLES / SAMPLE_RATE_HZ, "bench")
    return codec.raw_block(h, SAMPLE_RATE_HZ, data)


def _rate(fn, min_time_s: float = 1.0, clock=time.perf_counter) -> float:
    """Calls per second of fn, over at least min_time_s of `clock`."""
    n, t0 = 0, clock()
    while True:
        for _ in range(50):
            fn()
        n += 50
        dt = clock() - t0
        if dt >= min_time_s:
            return n / dt


def bench_codec() -> list[dict]:
    data = np.random.default_rng(0).standard_normal((len(codec.RAW_CHANNELS), N_SAMPLES)).astype(np.float32)
    h = codec.make_header(RIG, 1, 0.0, "bench")

    def legacy_roundtrip():  # the baseline: the codec's element-by-element path before the fast path
        payload = _legacy_encode(_legacy_raw_block(h, SAMPLE_RATE_HZ, data))
        out = _legacy_block_array(_legacy_decode_raw(payload, rig_id=RIG))
        assert out.shape == data.shape

    def proto_roundtrip():  # what every caller does: build, encode, decode, block_array
        payload = codec.encode(codec.raw_block(h, SAMPLE_RATE_HZ, data))
        out = codec.block_array(codec.decode(pb.RawBlock, payload, rig_id=RIG))
        assert out.shape == data.shape

    def fast_roundtrip():  # encode_block (no message built) and decode_block (the samples as a view)
        payload = codec.encode_block(pb.RawBlock, h, SAMPLE_RATE_HZ, data, codec.RAW_CHANNELS)
        _msg, out = codec.decode_block(pb.RawBlock, payload, rig_id=RIG)
        assert out.shape == data.shape

    def json_roundtrip():  # the naive baseline: lists of floats in JSON, no validation
        payload = json.dumps({"rig_id": RIG, "sequence": 1, "sample_rate_hz": SAMPLE_RATE_HZ,
                              "channel_names": list(codec.RAW_CHANNEL_NAMES),
                              "units": list(codec.RAW_CHANNEL_UNITS), "data": data.tolist()})
        out = np.asarray(json.loads(payload)["data"], dtype=np.float32)
        assert out.shape == data.shape

    fast = codec.encode_block(pb.RawBlock, h, SAMPLE_RATE_HZ, data, codec.RAW_CHANNELS)
    assert fast == codec.encode(codec.raw_block(h, SAMPLE_RATE_HZ, data))  # the same bytes on the wire,
    assert fast == _legacy_encode(_legacy_raw_block(h, SAMPLE_RATE_HZ, data))  # as before
    # Rates in this process's CPU time (wall time counts the other processes' turns), in rounds: one
    # warm-up round, not counted, then ROUNDS rounds of SLICE_S each, the baseline and the fast path
    # adjacent in either order (see the module's docstring).
    order = (("legacy", legacy_roundtrip), ("fast", fast_roundtrip), ("proto", proto_roundtrip),
             ("json", json_roundtrip))
    for _name, fn in order:
        _rate(fn, 0.1, time.process_time)
    rounds: list[dict[str, float]] = []
    for i in range(ROUNDS):
        rounds.append({name: _rate(fn, SLICE_S, time.process_time) for name, fn in (order if i % 2 else order[::-1])})

    def median_rate(name: str) -> dict:
        """The median rate over the rounds, with the range of the rounds' rates (the machine's drift)."""
        each = [r[name] for r in rounds]
        return {"unit": "blocks/s", "value": round(statistics.median(each)), "statistic": "median of rounds",
                "rounds_min": round(min(each)), "rounds_max": round(max(each))}

    def paired(num: str, den: str, digits: int = 1, **extra) -> dict:
        """The median over the rounds of num/den in each, with the range of the rounds' ratios."""
        each = [r[num] / r[den] for r in rounds]
        return {"unit": "ratio", "value": round(statistics.median(each), digits), "statistic": "median of rounds",
                "rounds": len(each), "rounds_min": round(min(each), digits), "rounds_max": round(max(each), digits),
                **extra}

    size = len(fast)
    return [
        {"name": "raw_block_encode_decode", **median_rate("proto"),
         "block": f"{len(codec.RAW_CHANNELS)}x{N_SAMPLES}", "bytes": size},
        {"name": "raw_block_encode_block_decode_block", **median_rate("fast"),
         "note": "encode_block (bytes from the array, no message built) + decode_block (samples as a view)"},
        {"name": "raw_block_legacy_encode_decode_baseline", **median_rate("legacy"),
         "note": "the element-by-element codec the fast path replaced (tolist/extend, ListFields walk, asarray)"},
        {"name": "raw_block_codec_vs_legacy", **paired("proto", "legacy"),
         "note": "raw_block + encode + decode + block_array, as every caller does"},
        {"name": "raw_block_fast_path_vs_legacy", **paired("fast", "legacy"), "note": "encode_block + decode_block"},
        {"name": "raw_block_fast_path_vs_legacy_best_of", "unit": "ratio",
         "value": round(max(r["fast"] for r in rounds) / max(r["legacy"] for r in rounds), 1),
         "statistic": "best round of each, divided (the former figure)", "rounds": len(rounds)},
        {"name": "raw_block_json_encode_decode", **median_rate("json")},
        {"name": "raw_block_proto_vs_json", **paired("proto", "json", 2), "needed_blocks_per_s": registry.BLOCK_RATE_HZ},
    ]


def bench_loopback(duration_s: float = 5.0) -> list[dict]:
    data = np.random.default_rng(1).standard_normal((len(codec.RAW_CHANNELS), N_SAMPLES)).astype(np.float32)
    a, b = session.loopback_sessions(2)
    latencies: list[float] = []
    seqs: list[int] = []
    lock = threading.Lock()

    def on_block(msg: pb.RawBlock) -> None:
        # wall_time_ns is stamped at build time just before put: same host, same clock
        lat = (time.time_ns() - msg.header.wall_time_ns) * 1e-6
        with lock:
            latencies.append(lat)
            seqs.append(msg.header.sequence)

    try:
        sub = Subscriber(b, keys.raw(RIG), pb.RawBlock, on_block, rig_id=RIG)
        pub = session.Publisher(a, keys.raw(RIG), pb.RawBlock)
        # warm-up: until the route exists (these sequence numbers are not counted)
        deadline = time.monotonic() + 10.0
        while sub.decoded == 0 and time.monotonic() < deadline:
            pub.put(_block(0, data))
            time.sleep(0.05)
        with lock:
            latencies.clear()
            seqs.clear()
        period_s = N_SAMPLES / SAMPLE_RATE_HZ
        n = int(round(duration_s / period_s))
        t0 = time.perf_counter()
        for i in range(1, n + 1):  # paced like a rig: one block per 10 ms of sample time
            pub.put(_block(i, data))
            delay = t0 + i * period_s - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and (not seqs or seqs[-1] < n):
            time.sleep(0.01)
        pub.close()
        sub.close()
    finally:
        a.close()
        b.close()
    got = set(seqs)
    lost = sorted(set(range(1, n + 1)) - got)
    lat = np.asarray(latencies)
    return [
        {"name": "loopback_raw_latency_median", "unit": "ms", "value": round(float(np.median(lat)), 3),
         "blocks": n, "rate_blocks_per_s": registry.BLOCK_RATE_HZ, "duration_s": duration_s},
        {"name": "loopback_raw_latency_p99", "unit": "ms",
         "value": round(float(np.percentile(lat, 99)), 3)},
        {"name": "loopback_raw_lost", "unit": "blocks", "value": len(lost), "first_lost": lost[:10],
         "gaps_seen_by_subscriber": sub.gaps, "decode_errors": sub.decode_errors},
    ]


def run() -> list[dict]:
    return bench_codec() + bench_loopback()
