"""A fleet on one router: its rig files and topology, the recorder of many rigs (a file set per rig, each with its
own rig file embedded, from a list or from every rig on the bus), and a short fleet of two rigs launched and
measured as `make soak` measures it."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
import zenoh
from helpers import Inbox, wait_for

from ambguard import fleet
from ambguard.cli import main
from ambguard.topology import DEFAULT_SERVICE_ARGS, parse_topology
from bus import ambguard_pb2 as pb
from bus import keys
from bus.service import Service, config_key
from bus.session import free_port, loopback_config
from bus.subscriber import Subscriber
from daq import recording, synthetic
from daq.calibration import Calibration
from rigconfig import load_rig, parse_rig, rig_text

REPO = Path(__file__).resolve().parents[1]
PAPER = load_rig()
CAL = Calibration.from_rig(PAPER)


# -- files ----------------------------------------------------------------------------------------------------


def test_fleet_rig_files_differ_from_the_base_only_in_their_rig_id():
    base = rig_text(PAPER)
    text = fleet.fleet_rig_text(base, "rig-07")
    rig = parse_rig(text, "rig-07.yaml")
    assert rig.rig_id == "rig-07" and rig.tdbs == PAPER.tdbs and rig.amb == PAPER.amb
    changed = [(a, b) for a, b in zip(base.splitlines(), text.splitlines(), strict=True) if a != b]
    assert changed == [(f"rig_id: {PAPER.rig_id}", "rig_id: rig-07")]


def test_a_base_rig_file_needs_one_top_level_rig_id():
    with pytest.raises(ValueError, match="exactly one top-level `rig_id:` line"):
        fleet.fleet_rig_text("kind: simulated\n", "rig-01")
    with pytest.raises(ValueError, match="--rigs must be 1..99"):
        fleet.rig_ids(0)


def test_the_fleet_topology_starts_the_recorder_then_each_rig_chain_then_the_view():
    topo = parse_topology(fleet.fleet_topology_text(3, "/rigs"), "fleet.yaml")
    assert topo.order() == ["record", "daq-01", "monitor-01", "rig-01", "daq-02", "monitor-02", "rig-02",
                            "daq-03", "monitor-03", "rig-03", "view"]
    rec = topo.services["record"]
    assert rec.args[rec.args.index("--rig-id") + 1] == "rig-01,rig-02,rig-03"
    for i in (1, 2, 3):
        rid = f"rig-{i:02d}"
        for name in (f"daq-{i:02d}", f"monitor-{i:02d}", f"rig-{i:02d}"):
            assert topo.services[name].rig_id == rid
            assert "${rigs}/" + f"{rid}.yaml" in topo.services[name].args
        assert topo.services[f"rig-{i:02d}"].ready.token == "sim_rig"
    # one rig's services connect as that rig's identity (ambguard/router.py), the recorder and the view as every rig's
    assert {n: s.identity for n, s in topo.services.items()} == {
        "record": "record", "view": "view",
        **{f"{k}-0{i}": f"rig-0{i}.{k}" for i in (1, 2, 3) for k in ("daq", "monitor", "rig")}}
    assert topo.bus.service_args == DEFAULT_SERVICE_ARGS  # the launcher's open router: no authentication
    assert "view" not in parse_topology(fleet.fleet_topology_text(2, "/rigs", view=False), "f.yaml").services


def test_a_fleet_behind_the_acl_router_connects_each_service_as_its_identity():
    topo = parse_topology(fleet.fleet_topology_text(2, "/rigs", certs_dir="/fleet/certs"), "fleet.yaml")
    assert topo.variables["certs"] == "/fleet/certs"
    for name, s in topo.services.items():
        i = s.args.index("--zenoh-config")
        assert s.args[i + 1] == f"${{certs}}/{s.identity}-usrpwd.json5", name
    args = topo.bus.service_args
    assert 'connect/endpoints:["tcp/127.0.0.1:${port}"]' in args and 'mode:"client"' not in args  # the file says client


def test_write_fleet_writes_rig_files_the_topology_finds(tmp_path):
    path = fleet.write_fleet(2, tmp_path)
    doc = yaml.safe_load(path.read_text())
    assert doc["variables"]["rigs"] == str((tmp_path / "rigs").resolve())
    assert [load_rig(tmp_path / "rigs" / f"rig-0{i}.yaml").rig_id for i in (1, 2)] == ["rig-01", "rig-02"]


def test_the_soak_arithmetic():
    # a straight line of 2 MB per minute, sampled every 5 s
    ts = [5.0 * i for i in range(13)]
    assert fleet.slope_per_min(ts, [100 + 2 * t / 60 for t in ts]) == pytest.approx(2.0)
    assert fleet.slope_per_min([1.0], [5.0]) == 0.0
    assert fleet.percentile(list(range(1, 101)), 99) == 99 and fleet.percentile([3.0], 99) == 3.0
    assert math.isnan(fleet.percentile([], 50))


def test_the_latency_reads_a_message_header_off_its_payload():
    from bus import codec
    from bus.examples import example_messages

    for m in example_messages("rig-07", 41):
        assert fleet.header_of(codec.encode(m)) == m.header, type(m).__name__
    assert fleet.header_of(b"") is None and fleet.header_of(b"\x12\x00") is None  # no header first
    assert fleet.header_of(b"\x0a\x7f\x08") is None  # a header longer than the payload


def test_cpu_per_second_of_data_and_per_rig():
    # the paper rig: 100-sample blocks at its 10 kHz (rig YAML controller.sample_rate_hz) are 10 ms each
    def h(blocks):
        return pb.Health(counters={"blocks_published": blocks})

    before = {("rig-01", "sim_rig"): h(1000), ("rig-02", "sim_rig"): h(1000)}
    after = {("rig-01", "sim_rig"): h(3000), ("rig-02", "sim_rig"): h(2000)}  # over 20 s: 1x and 0.5x
    rates = fleet.data_rates(before, after, ["rig-01", "rig-02", "rig-03"], 20.0)
    assert rates == {"rig-01": pytest.approx(1.0), "rig-02": pytest.approx(0.5)}  # rig-03: no Health, left out
    S = fleet.ServiceFigures
    services = [S("rig-01", "rig", "rig-01", cpu_percent_of_data=10.0), S("daq-01", "daq", "rig-01", cpu_percent_of_data=8.0),
                S("monitor-01", "monitor", "rig-01", cpu_percent_of_data=6.0),
                S("rig-02", "rig", "rig-02", cpu_percent_of_data=10.0), S("daq-02", "daq", "rig-02", cpu_percent_of_data=8.0),
                S("monitor-02", "monitor", "rig-02", cpu_percent_of_data=6.0),
                S("record", "record", "rig-01", cpu_percent_of_data=12.0), S("router+launcher", "router", "",
                                                                             cpu_percent_of_data=8.0),
                S("view", "view", "rig-01", cpu_percent_of_data=30.0)]  # one per fleet: not a rig's
    per_rig, fit = fleet.rig_cpu(services, 2, 2)
    assert per_rig == pytest.approx(24.0 + 10.0) and fit == pytest.approx(200.0 / 34.0)
    services[0].cpu_percent_of_data = math.nan  # a service without figures: no estimate
    assert all(math.isnan(x) for x in fleet.rig_cpu(services, 2, 2))


# -- the recorder of many rigs ---------------------------------------------------------------------------------


@pytest.fixture
def router():
    port = free_port()
    conf = loopback_config(port)
    conf.insert_json5("mode", '"router"')
    s = zenoh.open(conf)
    yield s, port
    s.close()


def spawn_recorder(out, port, *args):
    cmd = [sys.executable, "-m", "ambguard.cli", "record", "-o", str(out), "--flush-s", "0.5", *args,
           "--zenoh-cfg", 'mode:"client"', "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]',
           "--zenoh-cfg", "listen/endpoints:[]"]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def stop(proc) -> str:
    proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"recorder did not stop:\n{out}")
    assert proc.returncode == 0, out
    return out


def received_besides_own_health(inbox: Inbox) -> int:
    """What the recorder received of a rig, less its own Health messages of that rig (it records those too)."""
    last = inbox.snapshot()[-1:]
    return last[0].counters.get("received", 0) - (last[0].header.sequence - 1) if last else 0


def recorded(out: Path, rig_id: str) -> tuple[str, dict[str, list[int]]]:
    """The embedded rig file of the rig's one finished file and the sequence numbers per topic in it."""
    (run_dir,) = out.glob(f"run-*Z-{rig_id}")
    (f,) = run_dir.glob("*.mcap")
    _, rig_yaml = recording.embedded_of(f)
    seqs: dict[str, list[int]] = {}
    for topic, mt, m in recording.iter_messages(f):
        if mt is not None and mt is not pb.Health:
            seqs.setdefault(topic, []).append(mt.FromString(m.data).header.sequence)
    return rig_yaml, seqs


def test_a_recorder_of_a_rig_list_keeps_one_file_set_per_rig(router, tmp_path):
    s, port = router
    rigs_dir = tmp_path / "rigs"
    rigs_dir.mkdir()
    texts = {rid: fleet.fleet_rig_text(rig_text(PAPER), rid) for rid in ("fa", "fb")}
    for rid, t in texts.items():
        (rigs_dir / f"{rid}.yaml").write_text(t)
    proc = spawn_recorder(tmp_path / "out", port, "--rig-id", "fa,fb", "--rig-dir", str(rigs_dir))
    inboxes = {rid: Inbox() for rid in texts}
    subs = [Subscriber(s, keys.health_stats(rid, "record"), pb.Health, inboxes[rid], rig_id=rid) for rid in texts]
    try:
        sims = {rid: synthetic.SyntheticRig(s, rid, CAL) for rid in texts}
        for sim in sims.values():
            assert wait_for(lambda sim=sim: sim.raw_pub.matching and sim.truth_pub.matching, 60.0), proc.poll()
        sent = {"fa": sims["fa"].publish(40, rate_hz=200.0), "fb": sims["fb"].publish(25, rate_hz=200.0)}
        for rid, n in (("fa", 80), ("fb", 50)):  # raw and truth
            assert wait_for(lambda rid=rid, n=n: received_besides_own_health(inboxes[rid]) >= n, 30.0), rid
        out = stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        for sub in subs:
            sub.close()
    for rid in texts:
        rig_yaml, seqs = recorded(tmp_path / "out", rid)
        assert rig_yaml == texts[rid]  # its own rig file, its own id
        assert set(seqs) == {keys.raw(rid), keys.truth(rid)}  # nothing of the other rig
        assert seqs[keys.raw(rid)] == sent[rid] == seqs[keys.truth(rid)]
        assert f"recording {rid} into" in out


def test_a_recorder_of_every_rig_finds_a_new_rig_and_asks_its_daq_for_the_rig_file(router, tmp_path):
    s, port = router
    rid = "fz"
    text = fleet.fleet_rig_text(rig_text(PAPER), rid)
    proc = spawn_recorder(tmp_path / "out", port, "--rig-id", "*")
    inbox = Inbox()
    sub = Subscriber(s, keys.health_stats(rid, "record"), pb.Health, inbox, rig_id=rid)
    try:
        # what the recorder meets: a daq of rig fz that publishes Health and serves its rig file
        svc = Service(s, rid, "daq", health_period_s=0.2)
        svc.answer(config_key(rid, "rig"), text.encode(), zenoh.Encoding.APPLICATION_YAML)
        with svc:
            sim = synthetic.SyntheticRig(s, rid, CAL)
            assert wait_for(lambda: sim.raw_pub.matching, 60.0), proc.poll()  # it found the rig and subscribed
            sent = sim.publish(30, rate_hz=200.0)
            assert wait_for(lambda: received_besides_own_health(inbox) >= 60, 30.0)  # raw and truth
            out = stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        sub.close()
    rig_yaml, seqs = recorded(tmp_path / "out", rid)
    assert rig_yaml == text and seqs[keys.raw(rid)] == sent
    assert f"recording {rid} into" in out


def test_a_rig_list_refuses_a_rig_twice():
    r = subprocess.run([sys.executable, "-m", "ambguard.cli", "record", "--rig-id", "a,b,a", "-o", "unused"], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--rig-id lists a rig twice: 'a,b,a'" in r.stderr


# -- a fleet, launched and measured ----------------------------------------------------------------------------


def test_a_fleet_of_two_rigs_runs_through_one_acl_router_and_is_measured(tmp_path):
    """Through the fleet's ACL router (`fleet soak --acl`): each rig's rig, daq and monitor as that rig's
    identity, the recorder as every rig's; nothing lost, every rig's data recorded."""
    lines: list[str] = []
    res = fleet.soak_once(2, 0.25, tmp_path, view=False, acl=True, report=lines.append)
    assert res.ok and res.acl, (res.problem, lines)
    assert (tmp_path / "rigs-02" / "certs" / "rig-02.daq-usrpwd.json5").exists()
    ids = ["rig-01", "rig-02"]
    assert set(res.lost) == set(ids) == set(res.lost_at_start)
    assert all(res.lost_detail[r]["blocks_published"] > 0 for r in ids)
    names = {f.name for f in res.services}
    assert names == {"record", "router+launcher", *(f"{k}-0{i}" for k in ("daq", "monitor", "rig") for i in (1, 2))}
    assert all(f.cpu_percent > 0 and f.rss_end_mb > 50 for f in res.services)  # a Python process with numpy: > 50 MB
    assert res.statuses_matched > 0 and 0 < res.latency_ms["p50"] <= res.latency_ms["p99"] <= res.latency_ms["max"]
    # one file set per rig, each holding that rig's status from its monitor
    for rid in ids:
        _, seqs = recorded(tmp_path / "rigs-02" / "recordings", rid)
        assert keys.raw(rid) in seqs and keys.status(rid) in seqs
    table = fleet.summary_table([res])
    assert table.splitlines()[2].startswith("| 2 | 0.25 | ")


def test_a_fleet_whose_rigs_fell_behind_real_time_does_not_hold():
    """No sequence number lost is not enough at --pace 1: rigs that published less than MIN_DATA_RATE of real
    time were not carried by the machine (at another pace the rate says nothing)."""
    kept = fleet.SoakResult(rigs=10, minutes=10, lost={"rig-01": 0}, data_rate=1.0, real_time=True)
    behind = fleet.SoakResult(rigs=10, minutes=10, lost={"rig-01": 0}, data_rate=0.95, real_time=True)
    as_fast = fleet.SoakResult(rigs=10, minutes=10, lost={"rig-01": 0}, data_rate=0.95, real_time=False)
    assert kept.holds and as_fast.holds and not behind.holds
    assert fleet.MIN_DATA_RATE > 0.95
    row = fleet.summary_table([behind]).splitlines()[2]
    assert row.endswith("| NO: the rigs kept 0.950x of real time (< 0.98) |"), row


def test_a_soak_that_would_fill_the_disk_is_refused_before_it_starts(tmp_path):
    """A recorder that fills the disk stops with exit status 3 minutes into a soak: the soak checks first, from
    the disk the output folder is on (shutil.disk_usage), at RECORD_BYTES_PER_RIG_S per rig."""
    import shutil

    free = shutil.disk_usage(tmp_path).free
    assert fleet.recording_bytes([1, 2], 10) == int(3 * 600 * fleet.RECORD_BYTES_PER_RIG_S)
    assert fleet.disk_problem(tmp_path / "soak", [1], 1) is None  # 43 MB: any test machine has that
    too_long = math.ceil(free / (fleet.RECORD_BYTES_PER_RIG_S * 60)) + 1  # minutes of one rig that outgrow it
    problem = fleet.disk_problem(tmp_path / "soak", [1], too_long)
    assert problem and "GB free" in problem and "another -o" in problem
    assert main(["fleet", "soak", "--rigs", "1", "--minutes", str(too_long), "-o", str(tmp_path / "soak")]) == 2
    assert not (tmp_path / "soak").exists()
