"""`ambguard view --save` as its own process on real loopback Zenoh: a recorded run's frames, truth, status and
events published at the rig's pace (100 blocks/s each of frames and truth: the 10 kHz stream) all reach the
.rrd, one row per sample on both timelines, and the view's Health reports its lag and that it shed nothing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import rerun as rr
import zenoh
from helpers import Inbox, wait_for
from test_dashboards_replay import REPO, messages, read_rrd, sim_recording

from bus import ambguard_pb2 as pb
from bus import codec, keys, session
from bus.session import Publisher
from bus.subscriber import Subscriber
from dashboards import logging as dlog
from dashboards.entities import RigLayout
from rigconfig import load_rig

RIG_ID = "view-test"
RIG = load_rig()
P = RigLayout.from_rig(RIG, RIG_ID).paths
TOPICS = {pb.FrameBlock: keys.frames, pb.TruthBlock: keys.truth, pb.MonitorStatus: keys.status, pb.Event: keys.events}


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the live view writes none (dashboards/README.md)
def test_view_saves_every_sample_it_is_sent_and_reports_its_lag(tmp_path_factory, tmp_path):
    mcap = sim_recording(tmp_path_factory)
    msgs = [m for _, m, _ in messages(mcap) if type(m) in TOPICS]
    t_first = msgs[0].header.source_time_s
    port = session.free_port()
    s = zenoh.open(session.loopback_config(port))
    out = tmp_path / "live.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "ambguard.cli", "view", "--save", str(out), "--rig-id", RIG_ID,
                             "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]'], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    health = Inbox()
    hsub = Subscriber(s, keys.health_stats(RIG_ID, "view"), pb.Health, health, rig_id=RIG_ID)
    pubs = {t: Publisher(s, k(RIG_ID), t) for t, k in TOPICS.items()}
    try:
        for p in pubs.values():
            assert wait_for(lambda p=p: p.matching, 60.0), f"the view never subscribed to {p.key}"
        # the rig's pace: each message when its source time comes (10 kHz data, 100 blocks/s per topic)
        t0 = time.monotonic()
        for m in msgs:
            delay = (m.header.source_time_s - t_first) - (time.monotonic() - t0)
            if delay > 0:
                time.sleep(delay)
            m.header.rig_id = RIG_ID
            m.header.wall_time_ns = time.time_ns()
            pubs[type(m)].put(m)
        n_blocks = sum(isinstance(m, (pb.FrameBlock, pb.TruthBlock)) for m in msgs)

        def shown_all() -> bool:
            last = health.snapshot()[-1:]
            return bool(last) and last[0].counters.get("messages", 0) >= len(msgs)
        assert wait_for(shown_all, 30.0), health.snapshot()[-1:]
        proc.send_signal(signal.SIGTERM)
        log, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        hsub.close()
        for p in pubs.values():
            p.close()
        s.close()
    assert proc.returncode == 0, log
    c = health.snapshot()[-1].counters
    assert c["blocks"] == n_blocks and c["dropped_blocks"] == 0 and c["gaps"] == 0
    assert "lag_ms" in c and "lag_max_ms" in c and c["flushes"] > 0
    rows, _, _ = read_rrd(out)
    frames = [m for m in msgs if isinstance(m, pb.FrameBlock)]
    n = sum(f.n_samples for f in frames)
    for plane in ("S1S2", "S7S8"):
        assert rows["/" + P.plane_xy(plane)] == {dlog.TL_SOURCE: n, dlog.TL_LOG: n}  # --save only: full rate
    statuses = [m for m in msgs if isinstance(m, pb.MonitorStatus)]
    assert rows["/" + P.tdb("TDB1", "r1_um")][dlog.TL_SOURCE] == len(statuses)
    assert rows["/" + P.events][dlog.TL_LOG] == sum(isinstance(m, pb.Event) for m in msgs)
    assert rows["/" + P.health("view", "lag_ms")][dlog.TL_LOG] >= 1  # its own Health, seen on the bus, shown too


def _chunks(path) -> tuple[dict[str, int], dict[str, list]]:
    """Sends per entity (the live view's file holds one chunk per send) and every row of each entity, sorted."""
    sends: dict[str, int] = {}
    rows: dict[str, list] = {}
    for ch in rr.chunk.RrdReader(path).stream():
        if ch.is_static:
            continue
        e = ch.entity_path
        sends[e] = sends.get(e, 0) + 1
        rb = ch.to_record_batch()
        cols = [c for c in rb.schema.names if not c.startswith("rerun.controls")]
        rows.setdefault(e, []).extend(zip(*(rb.column(c).cast("int64").to_pylist() if c in (dlog.TL_SOURCE, dlog.TL_LOG)
                                            else rb.column(c).to_pylist() for c in cols), strict=True))
    return sends, {e: sorted(v, key=repr) for e, v in rows.items()}


def _live(path, msgs, *, blocks: bool, **periods) -> None:
    """A LiveView into a real Rerun file, fed `msgs` with its clock at each one's source time (so it flushes as
    live, on the periods given): blocks as protobuf messages, or as `codec.decode_block` reads their payloads."""
    from dashboards.stream import RerunOut
    from dashboards.view import LiveView, file_sink

    layout = RigLayout.from_rig(RIG)
    rec = rr.RecordingStream("view-periods-test")
    rec.set_sinks(file_sink(path))
    out = RerunOut(rec, max_rows=10**9)
    now = [0]
    view = LiveView(layout, out, decimate=10, clock=lambda: now[0], **periods)
    base = 1_800_000_000_000_000_000
    for m in msgs:
        now[0] = base + int(m.header.source_time_s * 1e9)
        if blocks and isinstance(m, (pb.FrameBlock, pb.TruthBlock)):
            view.on_block(*codec.decode_block(type(m), codec.encode(m)))
        else:
            view.on_message(m)
        view.tick()
    view.tick(force=True)
    rec.flush()
    rec.disconnect()


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_each_kind_goes_on_its_own_period_and_the_rows_are_those_of_one_send_per_flush(tmp_path_factory, tmp_path):
    """The default periods (blocks, states, text every FLUSH_S; the monitor's numbers every STATUS_FLUSH_S; Health's
    counters every HEALTH_FLUSH_S) against everything every 0.1 s, and blocks read from their payloads against
    protobuf messages: the same rows per entity, each row the same, only fewer sends."""
    from dashboards import view as V

    msgs = [m for _, m, _ in messages(sim_recording(tmp_path_factory))]
    # the Health in this recording is on the daq's clock: put it on the rig's so that the clock above follows it
    for m in msgs:
        if isinstance(m, pb.Health):
            m.header.source_time_s = msgs[0].header.source_time_s + m.header.sequence - 0.5
    msgs.sort(key=lambda m: m.header.source_time_s)
    every = tmp_path / "every.rrd"
    _live(every, msgs, blocks=False, flush_s=0.1, status_flush_s=0.1, health_flush_s=0.1)
    periods = tmp_path / "periods.rrd"
    _live(periods, msgs, blocks=True)
    sends_every, rows_every = _chunks(every)
    sends, rows = _chunks(periods)
    assert rows == rows_every
    span_s = msgs[-1].header.source_time_s - msgs[0].header.source_time_s
    p = RigLayout.from_rig(RIG).paths
    xy, r1, health = "/" + p.plane_xy("S1S2"), "/" + p.tdb("TDB1", "r1_um"), "/" + p.health("daq", "frames")
    assert sends_every[xy] >= span_s / 0.1 - 1 and sends_every[r1] >= span_s / 0.1 - 1  # the reference: every flush
    # ours: one per period (and the forced one at the end), whatever the rows
    assert span_s / V.FLUSH_S - 1 <= sends[xy] <= span_s / V.FLUSH_S + 2
    assert sends[r1] <= span_s / V.STATUS_FLUSH_S + 2
    assert sends_every[health] == 2 and sends[health] == 1  # two Health a second apart: one send of 5 s
