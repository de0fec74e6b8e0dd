"""Bus benchmarks: codec throughput of a raw block against naive JSON, and loopback
publish->receive latency and loss of raw blocks at the 10 kHz sample rate over two sessions."""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from bus import ambguard_pb2 as pb
from bus import codec, keys, registry, session
from bus.subscriber import Subscriber

RIG = "bench-rig"
N_SAMPLES = 100
SAMPLE_RATE_HZ = 10_000.0


def _block(seq: int, data: np.ndarray) -> pb.RawBlock:
    h = codec.make_header(RIG, seq, seq * N_SAMPLES / SAMPLE_RATE_HZ, "bench")
    return codec.raw_block(h, SAMPLE_RATE_HZ, data)


def _rate(fn, min_time_s: float = 1.0) -> float:
    """Calls per second of fn, over at least min_time_s."""
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(50):
            fn()
        n += 50
        dt = time.perf_counter() - t0
        if dt >= min_time_s:
            return n / dt


def bench_codec() -> list[dict]:
    data = np.random.default_rng(0).standard_normal((len(codec.RAW_CHANNELS), N_SAMPLES)).astype(np.float32)
    h = codec.make_header(RIG, 1, 0.0, "bench")

    def proto_roundtrip():
        payload = codec.encode(codec.raw_block(h, SAMPLE_RATE_HZ, data))
        out = codec.block_array(codec.decode(pb.RawBlock, payload, rig_id=RIG))
        assert out.shape == data.shape

    def json_roundtrip():  # the naive baseline: lists of floats in JSON, no validation
        payload = json.dumps({"rig_id": RIG, "sequence": 1, "sample_rate_hz": SAMPLE_RATE_HZ,
                              "channel_names": list(codec.RAW_CHANNEL_NAMES),
                              "units": list(codec.RAW_CHANNEL_UNITS), "data": data.tolist()})
        out = np.asarray(json.loads(payload)["data"], dtype=np.float32)
        assert out.shape == data.shape

    proto_rate = _rate(proto_roundtrip)
    json_rate = _rate(json_roundtrip)
    size = len(codec.encode(codec.raw_block(h, SAMPLE_RATE_HZ, data)))
    return [
        {"name": "raw_block_encode_decode", "unit": "blocks/s", "value": round(proto_rate),
         "block": f"{len(codec.RAW_CHANNELS)}x{N_SAMPLES}", "bytes": size},
        {"name": "raw_block_json_encode_decode", "unit": "blocks/s", "value": round(json_rate)},
        {"name": "raw_block_proto_vs_json", "unit": "ratio", "value": round(proto_rate / json_rate, 2),
         "needed_blocks_per_s": registry.BLOCK_RATE_HZ},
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
