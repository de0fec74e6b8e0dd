"""Topology files and the launcher: one-line schema errors naming file and key, start order, variables,
and launches of real `ambguard` processes on loopback Zenoh whose readiness is seen on the bus."""

from __future__ import annotations

import os
import re
import textwrap
from pathlib import Path

import pytest
import zenoh

from ambguard.topology import (
    Launch,
    LaunchError,
    TopologyError,
    json_schema,
    launch_values,
    load_topology,
    parse_topology,
    start_order,
    substitute,
)
from bus import ambguard_pb2 as pb
from bus import keys
from bus.session import make_config
from rigconfig import ConfigError, load_rig

REPO = Path(__file__).resolve().parents[1]
RIG = load_rig()

# A small valid topology; each error case below changes one line of it.
BASE = """\
schema_version: 1
name: small
variables:
  seed: 0
services:
  record:
    command: record
    args: [-o, "${out}/recordings"]
    ready:
      timeout_s: 60
  daq:
    command: daq
    after: [record]
    ready:
      health_counters: [raw_received]
"""


def _parse(text: str, name: str = "small.yaml"):
    return parse_topology(textwrap.dedent(text), name)


def test_the_packaged_demo_topology_and_its_deploy_link():
    topo = load_topology()
    assert topo.name == "demo" and topo.order() == ["monitor", "relevitate", "record", "view", "daq", "rig"]
    link = REPO / "deploy" / "topology" / "demo.yaml"
    assert link.is_symlink() and not os.path.isabs(os.readlink(link))
    assert link.resolve() == (REPO / "ambguard" / "topologies" / "demo.yaml").resolve()
    assert load_topology(link).services == topo.services
    assert topo.services["rig"].ready.token == "sim_rig"  # sim_rig.node's service name on the bus


def test_the_json_schema_lists_the_stanza_keys():
    schema = json_schema()
    assert "services" in schema["properties"]
    assert {"command", "args", "after", "ready", "restart", "host", "identity"} <= set(schema["$defs"]["Service"]["properties"])


@pytest.mark.parametrize(("old", "new", "key", "words"), [
    ("name: small", "name: small\nservces: {}", "servces", "unknown key (allowed: schema_version, name,"),
    ("      timeout_s: 60", "      timeout_s: 60\n      tokn: x", "services.record.ready.tokn", "unknown key"),
    ("    after: [record]", "    after: [recorder]", "services.daq.after[0]", "unknown service 'recorder'"),
    ("    after: [record]", "    after: [daq]", "services.daq.after[0]", "cannot start after itself"),
    ("      timeout_s: 60", "      timeout_s: 60\n    after: [daq]", "services.record.after",
     "dependency cycle record -> daq -> record"),
    ("    command: daq", "    command: daqq", "services.daq.command", "unknown ambguard subcommand 'daqq'"),
    ('    args: [-o, "${out}/recordings"]', '    args: [-o, "${outdir}"]', "services.record.args[1]",
     "unknown variable ${outdir}"),
    ('    args: [-o, "${out}/recordings"]', "    args: [--flush-s, 0.5]", "services.record.args[1]",
     "valid string, got 0.5"),
    ("      timeout_s: 60", "      timeout_s: 60\n    restart: no", "services.record.restart",
     "write 'never'"),
    ("      timeout_s: 60", "      publishes: fames", "services.record.ready.publishes", "unknown topic 'fames'"),
    ("      timeout_s: 60", "      subscriber: truth", "services.record.ready.subscriber", "unknown key"),
    ("      timeout_s: 60", "      timeout_s: 60\n    stop_timeout_s: 0", "services.record.stop_timeout_s",
     "greater than 0"),
    ("      timeout_s: 60", "      timeout_s: 60\n    host: 'plant host'", "services.record.host",
     "not a host name"),
    ("  seed: 0", "  port: 7447", "variables.port", "set by the launcher"),
    ("  seed: 0", "  seed: [0]", "variables.seed", "expected a string or a number"),
    ("schema_version: 1", "schema_version: 2", "schema_version", "unsupported version 2"),
    ("  daq:\n", "  record:\n    command: daq\n  daq:\n", "line 11", "duplicate key 'record'"),
])
def test_a_schema_error_is_one_line_naming_the_file_and_the_key(old, new, key, words):
    assert old in BASE
    with pytest.raises(TopologyError) as ei:
        _parse(BASE.replace(old, new, 1))
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(f"small.yaml: {key}: "), msg
    assert words in msg, msg
    assert isinstance(ei.value, ConfigError)  # `ambguard` reports it as a configuration error (exit 2)


def test_start_order_follows_after_then_file_order():
    topo = _parse(BASE.replace("  daq:\n", """\
  view:
    command: info
    after: [daq]
  daq:
""").replace("  record:\n", "  daq2:\n    command: daq\n    ready: {token: daq2}\n  record:\n"))
    assert list(topo.services) == ["daq2", "record", "view", "daq"]
    assert start_order(topo) == ["daq2", "record", "daq", "view"]


def test_stanzas_share_settings_through_an_x_anchor_and_override_them():
    topo = _parse("""\
        schema_version: 1
        name: shared
        x-service: &service {stop_timeout_s: 5, identity: svc}
        services:
          daq: {<<: *service, command: daq}
          record: {<<: *service, command: record, stop_timeout_s: 40}
        """)
    assert topo.services["daq"].stop_timeout_s == 5 and topo.services["record"].stop_timeout_s == 40
    assert topo.services["record"].identity == "svc"


def test_variables_are_substituted_at_launch_and_only_declared_ones_overridden():
    topo = _parse(BASE)
    values = launch_values(topo, {"rig": "r.yaml", "rig_id": "r", "port": "7447", "out": "o"}, {"seed": 3})
    assert values["seed"] == "3"
    assert substitute("${out}/x-${seed}:$${port}", values) == "o/x-3:${port}"
    with pytest.raises(TopologyError, match="variables.speed: not a variable of this topology"):
        launch_values(topo, {}, {"speed": 1})
    with pytest.raises(TopologyError, match="variables.seed: expected a string or a finite number"):
        launch_values(topo, {}, {"seed": float("nan")})


def test_a_service_placed_on_another_host_is_refused_by_the_local_launcher(tmp_path):
    topo = _parse(BASE.replace("    after: [record]", "    after: [record]\n    host: amb-node-2"))
    with pytest.raises(LaunchError, match="'daq' is placed on host 'amb-node-2'"):
        Launch(topo, out=tmp_path)


def _stopped_at(log: Path, service: str) -> str:
    m = re.search(rf"^(\S+ \S+) bus.service INFO {service} stopped$", log.read_text(), re.M)
    assert m, log.read_text()
    return m.group(1)


def _nice_of(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat[stat.rindex(")") + 2:].split()[16])  # field 19 of proc(5): nice


def test_a_small_topology_becomes_ready_on_the_bus_and_stops_cleanly_in_reverse_order(tmp_path):
    lines = []
    niced = BASE.replace("    command: daq\n", "    command: daq\n    nice: 7\n")
    launch = Launch(_parse(niced), out=tmp_path, report=lines.append)
    with launch as run:
        # daq runs at the stanza's niceness (on top of this process's), the recorder at this process's
        own = os.nice(0)
        assert _nice_of(run.services["daq"].proc.pid) == min(19, own + 7)
        assert _nice_of(run.services["record"].proc.pid) == own
        # Seen by a client of its own: both services' tokens are on the bus once the launch returns.
        with zenoh.open(make_config(None, ['mode:"client"', f'connect/endpoints:["tcp/127.0.0.1:{run.port}"]'])) as s:
            def tokens():
                return {str(r.ok.key_expr) for r in s.liveliness().get(keys.health_tokens_all(RIG.rig_id), timeout=2.0)
                        if r.ok}
            assert tokens() >= {keys.health_token(RIG.rig_id, "record"), keys.health_token(RIG.rig_id, "daq")}
        assert run.alive("record") and "raw_received" in run.health("daq").counters
    assert launch.returncodes == {"daq": 0, "record": 0} and not launch.killed and not launch.failed
    assert [line.split()[0] for line in lines] == ["record", "daq"]
    # Both ended by their own clean-stop path (a kill prints neither line), daq before the recorder.
    assert "daq: 0 frames" in (tmp_path / "daq.log").read_text()
    assert "recorded" in (tmp_path / "record.log").read_text()
    assert _stopped_at(tmp_path / "daq.log", "daq") <= _stopped_at(tmp_path / "record.log", "record")
    assert len(list(tmp_path.glob("recordings/run-*/*.mcap"))) == 1 and not list(tmp_path.glob("**/*.active"))


def test_a_service_that_fails_to_start_is_named_with_its_log_tail_and_the_others_are_stopped(tmp_path):
    (tmp_path / "a-file").write_text("not a folder")
    # daq starts first, so that the failure has a running service to stop
    topo = _parse(textwrap.dedent(f"""\
        schema_version: 1
        name: failing
        services:
          daq:
            command: daq
            ready: {{health_counters: [raw_received]}}
          record:
            command: record
            args: [-o, "{tmp_path}/a-file/rec"]
            after: [daq]
        """))
    launch = Launch(topo, out=tmp_path)
    with pytest.raises(LaunchError) as ei:
        with launch:
            pass
    e = ei.value
    assert e.service == "record"
    assert str(e).startswith("service 'record' exited with status 3 before it was ready")  # record's write-failure status
    assert any("cannot create run folder" in line for line in e.tail), e.tail
    assert str(tmp_path / "record.log") in str(e)
    assert launch.returncodes == {"record": 3, "daq": 0}  # the one already running was stopped cleanly


def test_a_service_that_never_becomes_ready_times_out_by_name(tmp_path):
    # daq without a rig on the bus publishes no frames: the wait ends at its timeout, naming what was missing (8 s: a
    # loaded machine takes seconds to start the process and declare its token).
    topo = _parse("""\
        schema_version: 1
        name: never-ready
        services:
          daq:
            command: daq
            ready: {publishes: frames, timeout_s: 8}
        """)
    launch = Launch(topo, out=tmp_path)
    with pytest.raises(LaunchError) as ei:
        launch.start()
    msg = str(ei.value)
    assert msg.startswith(f"service 'daq' was not ready within 8 s (waiting for a FrameBlock from daq on "
                          f"{keys.frames(RIG.rig_id)})"), msg
    assert any("daq: bus source ->" in line for line in ei.value.tail), ei.value.tail
    assert launch.returncodes == {"daq": 0}


def test_services_that_nothing_orders_start_side_by_side_and_stop_together(tmp_path):
    # record and daq (no `after`): the second is started before the first is ready, each is ready on its
    # own Health (RUNNING only once it has declared its subscriptions), and both get their stop signal
    # before either exits (a sequential stop would wait for one before signalling the other).
    topo = _parse(BASE.replace("    after: [record]\n", ""))
    launch = Launch(topo, out=tmp_path)
    with launch as run:
        rec, daq = run.services["record"], run.services["daq"]
        assert daq.started_s < rec.started_s + rec.ready_after_s
        assert run.health("record").state == run.health("daq").state == pb.SERVICE_STATE_RUNNING
    assert launch.returncodes == {"daq": 0, "record": 0} and not launch.killed
    assert max(rec.signalled_s, daq.signalled_s) < min(rec.exited_s, daq.exited_s)
