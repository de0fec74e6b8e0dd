"""Dashboards benchmarks: replay of a recording into an .rrd as a multiple of real time (the full 10 kHz stream:
frames, truth, status, events), against one rr.log per sample measured in the same run; and the live view's CPU
cost per second of data.

The recording is a simulated shock run (`ambguard sim shock --mcap`, 28 Hz, the paper's 3 A shock), made once
per run. Speeds are source seconds per wall second (x real time); `cpu_x` uses the process's CPU time (all
threads: Rerun encodes in its own), which the shared machine disturbs less than wall time.

`replay_full_rate_cpu_breakdown` says where that replay's CPU goes, in ms per second of data: the replay's own
thread step by step, and Rerun's threads (its file writer encodes the Arrow chunks and LZ4-compresses them).
On two cores x real time is at most 2000 / (all CPU) and 1000 / (the larger of the two parts): the 100x goal
needs 20 ms or less per second of data in all, and Rerun's threads alone take 20-28 (dashboards/README.md).
`marginal_cpu_x` takes off a replay of the first 20 ms, which still reads and decodes the whole file: the
reading is mostly taken off with the start-up, so that figure flatters.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SETTLE_S, DURATION_S = 1.4, 2.6  # 4 s of data: contact-free, the shock, persistent rub (paper §2.3, 28 Hz)


def _make_recording(path: Path, topics: str) -> None:
    subprocess.run([sys.executable, "-m", "ambguard.cli", "sim", "shock", "--speed", "28", "--seed", "0",
                    "--settle-s", str(SETTLE_S), "--duration-s", str(DURATION_S), "--monitor", "--mcap", str(path),
                    "--mcap-topics", topics], cwd=REPO, check=True, capture_output=True, timeout=900)


def _without_truth(src: Path, dst: Path) -> None:
    """The same run as a real rig's recording would hold it: no truth."""
    from bus import ambguard_pb2 as pb
    from bus import codec
    from daq import recording, simrecord
    from rigconfig import load_rig

    msgs = [(topic, codec.decode(mt, rec.data), rec.log_time) for topic, mt, rec in recording.iter_messages(src)
            if mt is not None and mt is not pb.TruthBlock]
    simrecord.write_recording(dst, simrecord.embedded_for(load_rig()), msgs)


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def _replay(files, out: Path, **kw) -> dict:
    """Whole-file speeds (wall, CPU of all threads) and the marginal CPU speed: the start-up (rig file, Rerun
    stream, blueprint, static items), measured by a replay of the first 20 ms, taken off."""
    from dashboards import replay as rp

    _, _, cpu0 = _timed(lambda: rp.replay(files, out, span=(None, 0.02), **kw))
    s, wall, cpu = _timed(lambda: rp.replay(files, out, **kw))
    span = s.source_span_s[1] - s.source_span_s[0]
    return {"value": round(span / wall, 1), "cpu_x": round(span / cpu, 1),
            "marginal_cpu_x": round((span - 0.02) / max(cpu - cpu0, 1e-9), 1), "startup_cpu_s": round(cpu0, 3),
            "source_s": round(span, 3), "rows": s.rows, "rows_per_cpu_s": int(s.rows / cpu)}


def _breakdown(files, out: Path) -> dict:
    """Where a full-rate replay's CPU goes: dashboards.replay.replay run as it is, its steps timed in this thread
    (time.thread_time around each call): reading (the reader's iteration: tolerant read, zstd, CRC, strict
    decode), converting (Converter, BlockBatcher, merge), sending (Arrow columns and send_columns), the start-up
    (rig file, Rerun stream and file sink with the blueprint, static items); the rest of this thread is the
    replay's own loop. Rerun's threads (file writer: Arrow IPC encoding, LZ4, the writes; batcher) are the
    process's CPU less this thread's. Each in ms of CPU per second of data (1000 / x real time)."""
    import rerun as rr

    from daq import mcapread
    from dashboards import blueprint as bp
    from dashboards import logging as dlog
    from dashboards import replay as rp
    from dashboards import stream

    acc: dict[str, float] = {}

    def timed(step, fn):
        def wrapper(*a, **kw):
            t = time.thread_time()
            try:
                return fn(*a, **kw)
            finally:
                acc[step] = acc.get(step, 0.0) + time.thread_time() - t
        return wrapper

    orig_iter = mcapread.Reader.__iter__

    def timed_iter(self):
        it = orig_iter(self)
        while True:
            t = time.thread_time()
            m = next(it, None)
            acc["read"] = acc.get("read", 0.0) + time.thread_time() - t
            if m is None:
                return
            yield m

    patches = [(mcapread.Reader, "__iter__", timed_iter)]
    patches += [(dlog.Converter, n, timed("convert", getattr(dlog.Converter, n))) for n in ("blocks", "message", "finish")]
    patches += [(dlog.BlockBatcher, n, timed("convert", getattr(dlog.BlockBatcher, n))) for n in ("add", "drain")]
    patches += [(dlog, "merge", timed("convert", dlog.merge)), (dlog, "columns", timed("send", dlog.columns)),
                (rr.RecordingStream, "send_columns", timed("send", rr.RecordingStream.send_columns)),
                (rp, "layout_for", timed("start-up", rp.layout_for)),
                (rr.RecordingStream, "save", timed("start-up", rr.RecordingStream.save)),
                (bp, "blueprint", timed("start-up", bp.blueprint)),
                (rr.RecordingStream, "flush", timed("flush_and_close", rr.RecordingStream.flush)),
                (rr.RecordingStream, "disconnect", timed("flush_and_close", rr.RecordingStream.disconnect)),
                (stream.RerunOut, "static", timed("start-up", stream.RerunOut.static)),
                (dlog, "static_items", timed("start-up", dlog.static_items))]
    saved = [(obj, name, obj.__dict__[name]) for obj, name, _ in patches]
    try:
        for obj, name, fn in patches:
            setattr(obj, name, fn)
        t, c = time.thread_time(), time.process_time()
        s = rp.replay(files, out)
        t, c = time.thread_time() - t, time.process_time() - c
    finally:
        for obj, name, fn in saved:
            setattr(obj, name, fn)
    span = s.source_span_s[1] - s.source_span_s[0]
    ms = {k: round(v / span * 1e3, 1) for k, v in acc.items()}
    return {"value": round(c / span * 1e3, 1), "this_thread": round(t / span * 1e3, 1), **ms,
            "loop_and_rest": round((t - sum(acc.values())) / span * 1e3, 1),
            "rerun_threads": round((c - t) / span * 1e3, 1)}


def _rerun_only(files, out: Path) -> dict:
    """The Rerun side alone: the replay's rows converted first (not timed), then sent as the replay sends them
    into a file sink, flushed and closed: the ceiling the encoder puts on a replay of this layout (CPU of all
    threads per second of data)."""
    import rerun as rr

    from dashboards import logging as dlog
    from dashboards import replay as rp

    reader = rp.Reader(files)
    msgs = list(reader)
    conv = dlog.Converter(rp.layout_for(reader))
    batcher = dlog.BlockBatcher(rp.BATCH_BLOCKS)
    rows, lo, hi = [], None, None
    for m in msgs:
        if m.samples is not None:
            for run in batcher.add(m.msg, m.log_ns, m.samples):
                rows += conv.blocks(*run)
            t = m.msg.header.source_time_s
            lo, hi = t if lo is None else lo, t + m.msg.n_samples / m.msg.sample_rate_hz
        else:
            rows += conv.message(m.msg, m.log_ns)
    for run in batcher.drain():
        rows += conv.blocks(*run)
    blocks = [r for r in rows if len(r) > 1000]
    cols = [(r.entity, *dlog.columns(r)) for r in blocks + dlog.merge([r for r in rows if len(r) <= 1000])]

    def go():
        rec = rr.RecordingStream("ambguard-bench-rerun-only")
        rec.save(str(out))
        for entity, indexes, columns in cols:
            rec.send_columns(entity, indexes=indexes, columns=columns)
        rec.flush()
        rec.disconnect()

    _, wall, cpu = _timed(go)
    n = sum(len(r) for r in rows)
    return {"value": round((hi - lo) / cpu, 1), "wall_x": round((hi - lo) / wall, 1), "rows": n,
            "ns_per_row_cpu": round(cpu / n * 1e9)}


def _baseline_per_sample(files, out: Path, span_s: float) -> tuple[float, float, int]:
    """One rr.log per sample (set_time per sample) of the frames' 12 signals over the first `span_s`: the
    naive way, the same data as the replay's x/y and currents."""
    import rerun as rr

    from bus import ambguard_pb2 as pb
    from bus import codec
    from dashboards import replay as rp

    frames = []
    for m in rp.Reader(files):
        if isinstance(m.msg, pb.FrameBlock):
            frames.append(m.msg)
        if len(frames) * 100 >= span_s * 1e4:
            break
    rec = rr.RecordingStream("ambguard-bench-baseline")
    rec.save(str(out))

    def go():
        n = 0
        for f in frames:
            data = codec.block_array(f).astype(np.float64)
            names = list(f.channel_names)
            for k in range(f.n_samples):
                t = f.header.source_time_s + k / f.sample_rate_hz
                rec.set_time("source_time", duration=t)
                for i, name in enumerate(names[:12]):
                    rec.log(f"rig/{name}", rr.Scalars(data[i, k]))
                n += 1
        rec.flush()
        rec.disconnect()
        return n

    n, wall, cpu = _timed(go)
    return n / 1e4 / wall, n / 1e4 / cpu, n


def _live_cpu(files, decimate: int) -> tuple[float, float]:
    """LiveView fed a recording's messages as the bus would hand them, its clock following the data's source
    time (so it flushes every 0.1 s of data, the status numbers every 0.5 s, as live), sending to a file sink:
    CPU seconds per second of data (all threads), and the source seconds covered."""
    import rerun as rr

    from bus import ambguard_pb2 as pb
    from dashboards import logging as dlog
    from dashboards import replay as rp
    from dashboards.stream import RerunOut
    from dashboards.view import LiveView

    reader = rp.Reader(files)
    msgs = [m.msg for m in reader]
    layout = rp.layout_for(reader)
    clock = [0]
    with tempfile.TemporaryDirectory() as tmp:
        rec = rr.RecordingStream("ambguard-bench-live")
        rec.save(str(Path(tmp) / "live.rrd"))
        out = RerunOut(rec, max_rows=10**9)
        out.static(dlog.static_items(layout))
        view = LiveView(layout, out, decimate=decimate, flush_s=0.1, clock=lambda: clock[0])
        blocks = 0
        t_lo, t_hi = None, None

        def go():
            nonlocal blocks, t_lo, t_hi
            base = time.time_ns()
            for m in msgs:
                clock[0] = base + int(m.header.source_time_s * 1e9)
                view.on_message(m)
                view.tick()
                if isinstance(m, pb.FrameBlock):
                    blocks += 1
                    t = m.header.source_time_s
                    t_lo = t if t_lo is None else t_lo
                    t_hi = t + m.n_samples / m.sample_rate_hz
            view.tick(force=True)
            rec.flush()
            rec.disconnect()

        _, _wall, cpu = _timed(go)
    span = t_hi - t_lo
    return cpu / span, span


def _live_lag(files, tmp: Path, *extra: str) -> dict:
    """`ambguard view --save` as its own process on loopback Zenoh, fed the recording's frames, truth, status and
    events at the rig's pace (each when its source time comes): its own Health at the end (lag, sheds)."""
    import os
    import signal

    import zenoh

    from bus import ambguard_pb2 as pb
    from bus import keys, session
    from bus.session import Publisher
    from bus.subscriber import Subscriber
    from dashboards import replay as rp

    rid = "bench-view"
    topics = {pb.FrameBlock: keys.frames, pb.TruthBlock: keys.truth, pb.MonitorStatus: keys.status, pb.Event: keys.events}
    msgs = [m.msg for m in rp.Reader(files) if type(m.msg) in topics]
    port = session.free_port()
    s = zenoh.open(session.loopback_config(port))
    proc = subprocess.Popen([sys.executable, "-m", "ambguard.cli", "view", "--save", str(tmp / "live.rrd"), "--rig-id", rid,
                             *extra, "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]'], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    health: list = []
    hsub = Subscriber(s, keys.health_stats(rid, "view"), pb.Health, health.append, rig_id=rid)
    pubs = {t: Publisher(s, k(rid), t) for t, k in topics.items()}
    try:
        deadline = time.monotonic() + 60
        while not all(p.matching for p in pubs.values()) and time.monotonic() < deadline:
            time.sleep(0.05)
        t0, tf = time.monotonic(), msgs[0].header.source_time_s
        for m in msgs:
            d = (m.header.source_time_s - tf) - (time.monotonic() - t0)
            if d > 0:
                time.sleep(d)
            m.header.rig_id = rid
            m.header.wall_time_ns = time.time_ns()
            pubs[type(m)].put(m)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (health and health[-1].counters.get("messages", 0) >= len(msgs)):
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
        hsub.close()
        for p in pubs.values():
            p.close()
        s.close()
    c = health[-1].counters if health else {}
    return {"lag_max_ms": c.get("lag_max_ms"), "late_flushes": c.get("late_flushes"), "dropped_blocks": c.get("dropped_blocks"),
            "gaps": c.get("gaps"), "blocks": c.get("blocks"), "flush_ms_max": round(c.get("flush_us_max", 0) / 1e3, 1),
            "flush_cpu_ms_max": round(c.get("flush_cpu_us_max", 0) / 1e3, 1)}


def run() -> list[dict]:
    from dashboards import replay as rp

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        full, plant = tmp / "sim.mcap", tmp / "plant.mcap"
        _make_recording(full, "raw,frames,truth,status,events")
        _without_truth(full, plant)
        files, plant_files = rp.recording_files(full), rp.recording_files(plant)
        rp.replay(files, tmp / "warm.rrd", span=(None, 0.5))  # imports and first calls out of the figures
        full_r = _replay(files, tmp / "full.rrd")
        parts = [_breakdown(files, tmp / "parts.rrd") for _ in range(3)]
        parts = min(parts, key=lambda p: p["value"])  # the least disturbed of three
        plant_r = _replay(plant_files, tmp / "plant.rrd")
        dec_r = _replay(files, tmp / "dec.rrd", decimate=10)
        span = full_r["source_s"]
        rerun_only = _rerun_only(files, tmp / "rerun-only.rrd")
        _, read_wall, read_cpu = _timed(lambda: sum(1 for _ in rp.Reader(files)))
        base_x, base_cpu_x, base_n = _baseline_per_sample(files, tmp / "base.rrd", 0.05)
        live10, live_span = _live_cpu(files, 10)
        live1, _ = _live_cpu(files, 1)
        lag = _live_lag(files, tmp)
    return [
        {"name": "replay_full_rate", "unit": "x real time", **full_r,
         "note": "frames, truth, status, events at 10 kHz into an .rrd with the blueprint; goal >= 100x"},
        {"name": "replay_full_rate_cpu_breakdown", "unit": "ms CPU per s of data", **parts,
         "note": "where replay_full_rate's CPU goes, the least of three replays: this thread's steps, Rerun's threads"},
        {"name": "replay_plant_recording", "unit": "x real time", **plant_r, "note": "no truth (a real rig's recording)"},
        {"name": "replay_decimate_10", "unit": "x real time", **dec_r, "note": "min/max envelope of 10 samples"},
        {"name": "rerun_send_and_encode_only", "unit": "x real time (CPU)", **rerun_only,
         "note": "the replay's rows prebuilt, then send_columns into rr.save, flush, close: the Rerun side's ceiling"},
        {"name": "read_decode_only", "unit": "x real time", "value": round(span / read_wall, 1),
         "cpu_x": round(span / read_cpu, 1), "note": "daq.mcapread.Reader (tolerant read, strict decode), no Rerun"},
        {"name": "per_sample_rr_log_baseline", "unit": "x real time", "value": round(base_x, 2),
         "cpu_x": round(base_cpu_x, 2), "samples": base_n, "note": "one rr.log per sample, 12 frame signals"},
        {"name": "replay_vs_per_sample_rr_log", "unit": "ratio", "value": round(full_r["value"] / base_x, 1),
         "cpu_ratio": round(full_r["cpu_x"] / base_cpu_x, 1)},
        {"name": "live_view_cpu_decimate_10", "unit": "CPU s per s of data", "value": round(live10, 3),
         "source_s": round(live_span, 3), "note": "LiveView, a flush per 0.1 s of data, file sink"},
        {"name": "live_view_cpu_full_rate", "unit": "CPU s per s of data", "value": round(live1, 3)},
        {"name": "live_view_lag_max", "unit": "ms", "value": lag["lag_max_ms"], **lag,
         "note": "ambguard view --save over loopback Zenoh at the rig's pace (10 kHz), its own Health; on a loaded "
                 "host the wall time of a flush far exceeds its CPU time (descheduled)"},
    ]


if __name__ == "__main__":
    import json

    for fig in run():
        print(json.dumps(fig))
