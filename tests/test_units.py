"""`ambguard units`: a topology's services as systemd units and a compose file. The committed demo files equal what
the command generates (regenerate on purpose: `ambguard units deploy/topology/demo.yaml -o deploy/systemd`, and
`-f compose -o deploy/compose`); ExecStart survives systemd's quoting and specifiers; systemd itself accepts the
units (`systemd-analyze verify`, where installed); the plant topology places every service on a host with an
identity the router knows."""

from __future__ import annotations

import re
import shutil
import subprocess
import textwrap
from pathlib import Path

import pytest
import yaml

from ambguard import units
from ambguard.cli import COMMANDS, main
from ambguard.router import IDENTITIES, ROUTER
from ambguard.topology import TopologyError, load_topology, parse_topology

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "deploy" / "topology" / "demo.yaml"
PLANT = REPO / "deploy" / "topology" / "plant.yaml"
PLANT_HOSTS = ("amb-router", "amb-rig", "amb-daq", "amb-mon", "amb-hmi")


def unit_sections(text: str) -> dict[str, list[tuple[str, str]]]:
    """A unit file's sections as (key, value) lists (keys may repeat, as Environment= does)."""
    out: dict[str, list[tuple[str, str]]] = {}
    section = None
    for line in text.splitlines():
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            out[section] = []
            continue
        k, _, v = line.partition("=")
        out[section].append((k, v))
    return out


def value(sections, section: str, key: str) -> str:
    (v,) = [v for k, v in sections[section] if k == key]
    return v


def exec_words(line: str) -> list[str]:
    """ExecStart= as systemd reads it (systemd.service(5), "Command lines"): words split at whitespace, double or
    single quotes group, backslash escapes; then `%%` -> `%` and `$$` -> `$` (other specifiers kept as written)."""
    words, cur, quote, i, in_word = [], [], None, 0, False
    while i < len(line):
        c = line[i]
        if c == "\\" and i + 1 < len(line):
            cur.append(line[i + 1])
            i += 2
            in_word = True
            continue
        if quote:
            if c == quote:
                quote = None
            else:
                cur.append(c)
        elif c in "\"'":
            quote, in_word = c, True
        elif c.isspace():
            if in_word:
                words.append("".join(cur))
                cur, in_word = [], False
        else:
            cur.append(c)
            in_word = True
        i += 1
    assert quote is None, f"unbalanced quote in {line!r}"
    if in_word:
        words.append("".join(cur))
    return [re.sub(r"%%", "%", w).replace("$$", "$") for w in words]


# -- the committed files ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt,out", [("systemd", "deploy/systemd"), ("compose", "deploy/compose")])
def test_the_committed_demo_files_are_what_the_command_generates(monkeypatch, fmt, out):
    monkeypatch.chdir(REPO)  # the files name the command as typed, relative paths
    assert main(["units", "deploy/topology/demo.yaml", "-f", fmt, "-o", out, "--check"]) == 0, (
        f"regenerate: ambguard units deploy/topology/demo.yaml -f {fmt} -o {out}")


def test_check_names_a_changed_and_a_missing_file(tmp_path, capsys):
    assert main(["units", str(DEMO), "-o", str(tmp_path)]) == 0
    (tmp_path / "ambguard-demo-daq.service").write_text("edited\n")
    (tmp_path / "ambguard-demo-rig.service").unlink()
    (tmp_path / "ambguard-demo-old.service").write_text("a service the topology no longer has\n")
    assert main(["units", str(DEMO), "-o", str(tmp_path), "--check"]) == 1
    err = capsys.readouterr().err
    for name in ("ambguard-demo-daq.service", "ambguard-demo-rig.service", "ambguard-demo-old.service"):
        assert f"{tmp_path / name} differs" in err


def test_demo_units_run_the_stanzas_with_the_plant_bus_arguments():
    topo = load_topology(DEMO)
    files = units.generate(topo)
    assert set(files) == {f"ambguard-demo-{n}.service" for n in ("monitor", "relevitate", "record", "view", "daq", "rig")} | {
        "ambguard-demo.target"}
    for name, spec in topo.services.items():
        s = unit_sections(files[units.unit_name(topo, name)])
        argv = exec_words(value(s, "Service", "ExecStart"))
        ident = spec.identity
        assert argv[:2] == [units.Site().exec_path, spec.command]
        assert argv[-6:] == ["--zenoh-config", f"/etc/ambguard/zenoh/clients/{ident}.json5",
                             "--zenoh-cfg", 'connect/endpoints:["tls/amb-router:7447"]',
                             "--zenoh-cfg", f'transport/link/tls/connect_private_key:"%d/{ident}-key.pem"']
        assert "--rig" in argv and argv[argv.index("--rig") + 1] == "/etc/ambguard/rigs/paper-rig.yaml"
        assert value(s, "Service", "LoadCredential") == f"{ident}-key.pem:/etc/ambguard/zenoh/certs/{ident}-key.pem"
        # every service of the demo runs a bus Service: notify with a watchdog of 10 Health periods
        assert value(s, "Service", "Type") == "notify" and value(s, "Service", "WatchdogSec") == "10s"
        assert value(s, "Service", "Restart") == {"never": "no"}[spec.restart]
        assert value(s, "Service", "DynamicUser") == "yes"
        lim = units.LIMITS[spec.command]
        assert (value(s, "Service", "MemoryMax"), value(s, "Service", "CPUQuota"), value(s, "Service", "TasksMax")) == (
            lim.memory_max, f"{lim.cpu_percent}%", str(lim.tasks_max))
        assert value(s, "Service", "TimeoutStopSec") == f"{spec.stop_timeout_s:g}s"
        assert value(s, "Install", "WantedBy") == "ambguard-demo.target"
    rec = exec_words(value(unit_sections(files["ambguard-demo-record.service"]), "Service", "ExecStart"))
    assert rec[rec.index("-o") + 1] == "%S/ambguard/record/recordings"  # ${out}: the unit's own state folder
    daq = unit_sections(files["ambguard-demo-daq.service"])
    assert value(daq, "Unit", "After").split() == ["network-online.target", "ambguard-demo-monitor.service",
                                                    "ambguard-demo-record.service", "ambguard-demo-view.service"]
    rel = exec_words(value(unit_sections(files["ambguard-demo-relevitate.service"]), "Service", "ExecStart"))
    assert rel[rel.index("--method") + 1] == "occ"  # the topology's default method
    target = unit_sections(files["ambguard-demo.target"])
    assert value(target, "Unit", "Wants").split() == [units.unit_name(topo, n) for n in topo.order()]


def test_exec_start_keeps_every_argument_literal_through_systemd_quoting():
    topo = parse_topology(textwrap.dedent("""\
        schema_version: 1
        name: odd
        variables: {label: "50% of $HOME; it's \\\\ \\"quoted\\""}
        services:
          daq:
            command: daq
            args: [--rig, "${rig}", --note, "${label}", --cost, "$$5 and 10%", --empty, ""]
            restart: on-failure
            identity: daq
        """), "odd.yaml")
    site = units.Site(rig="/srv/rigs/my rig.yaml")
    s = unit_sections(units.generate(topo, site=site)["ambguard-odd-daq.service"])
    argv = exec_words(value(s, "Service", "ExecStart"))
    assert argv[1:10] == ["daq", "--rig", "/srv/rigs/my rig.yaml", "--note", "50% of $HOME; it's \\ \"quoted\"",
                          "--cost", "$5 and 10%", "--empty", ""]
    assert value(s, "Service", "Restart") == "on-failure"


def test_a_service_that_runs_a_bus_service_is_type_notify_and_only_those():
    import importlib

    from bus.service import Service as BusService

    for command, (module_name, _) in COMMANDS.items():
        uses = getattr(importlib.import_module(module_name), "Service", None) is BusService
        assert (command in units.NOTIFYING) == uses, f"{command} ({module_name}): runs a bus Service: {uses}"


def test_units_need_an_identity_the_router_knows():
    base = "schema_version: 1\nname: t\nservices:\n  daq:\n    command: daq\n"
    with pytest.raises(TopologyError, match=r"services\.daq\.identity: a unit needs an identity"):
        units.generate(parse_topology(base, "t.yaml"))
    with pytest.raises(TopologyError, match=r"services\.daq\.identity: 'sim_rig' is not an identity"):
        units.generate(parse_topology(base + "    identity: sim_rig\n", "t.yaml"))
    with pytest.raises(TopologyError, match=r"'router' is not an identity of the router's grant table for a client"):
        units.generate(parse_topology(base + "    identity: router\n", "t.yaml"))


def test_a_variable_override_must_name_a_variable(capsys):
    assert main(["units", str(DEMO), "-o", "unused", "--set", "sped_hz=30", "--check"]) == 2
    assert "variables.sped_hz: not a variable of this topology (variables: speed_hz, duration_s, pace, seed, method)" in (
        capsys.readouterr().err)
    topo = load_topology(DEMO)
    s = unit_sections(units.generate(topo, overrides={"speed_hz": "30"})["ambguard-demo-rig.service"])
    argv = exec_words(value(s, "Service", "ExecStart"))
    assert argv[argv.index("--speed-hz") + 1] == "30"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
@pytest.mark.parametrize("host", [None, *PLANT_HOSTS])
def test_systemd_accepts_the_units(tmp_path, host):
    import sys

    ambguard_exe = Path(sys.executable).with_name("ambguard")  # verify wants an executable that exists
    topo = load_topology(DEMO if host is None else PLANT)
    files = units.generate(topo, host=host, site=units.Site(exec_path=str(ambguard_exe)))
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", *sorted(files)], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr


# -- the plant ------------------------------------------------------------------------------------------------------


def test_the_plant_places_each_service_on_a_host_with_an_identity_and_a_client_config():
    topo = load_topology(PLANT)
    assert {s.host for s in topo.services.values()} == set(PLANT_HOSTS)
    for name, spec in topo.services.items():
        assert spec.identity in IDENTITIES, name
        if spec.command == units.ROUTER_COMMAND:
            assert spec.identity == ROUTER and (REPO / "deploy" / "zenoh" / "router.json5").exists()
        else:
            assert (REPO / "deploy" / "zenoh" / "clients" / f"{spec.identity}.json5").exists(), name
        assert spec.restart in ("always", "on-failure")
    assert topo.order() == ["router", "rig", "record", "daq", "monitor", "relevitate", "view"]


def test_one_host_gets_only_its_services_and_a_comment_for_the_others():
    topo = load_topology(PLANT)
    files = units.generate(topo, host="amb-daq")
    assert set(files) == {"ambguard-plant-record.service", "ambguard-plant-daq.service", "ambguard-plant.target"}
    mon = units.generate(topo, host="amb-mon")["ambguard-plant-monitor.service"]
    assert "# After daq (on amb-daq): another host's service, ordered by the bus, not by systemd." in mon
    assert value(unit_sections(mon), "Unit", "After") == "network-online.target"
    router = unit_sections(units.generate(topo, host="amb-router")["ambguard-plant-router.service"])
    assert value(router, "Service", "Type") == "simple" and "WatchdogSec" not in dict(router["Service"])
    assert exec_words(value(router, "Service", "ExecStart"))[1:] == [
        "router", "run", "--zenoh-config", "/etc/ambguard/zenoh/router.json5",
        "--zenoh-cfg", 'transport/link/tls/listen_private_key:"%d/router-key.pem"']
    with pytest.raises(TopologyError, match=r"no service is placed on host 'amb-x' \(hosts: amb-daq, amb-hmi, amb-mon"):
        units.generate(topo, host="amb-x")


def test_planned_plant_services_become_valid_stanzas_once_their_command_exists():
    raw = yaml.safe_load(PLANT.read_text())
    planned = raw["x-planned"]
    assert set(planned) == {"adapter"}
    for name, stanza in planned.items():
        if stanza["command"] not in COMMANDS:
            continue  # declared only: a controller adapter does not exist yet
        doc = {k: v for k, v in raw.items() if k != "x-planned"}
        doc["services"] = {**doc["services"], name: stanza}
        topo = parse_topology(yaml.safe_dump(doc), f"plant.yaml + x-planned.{name}")
        assert units.generate(topo, host=stanza["host"])  # and it has a unit: move it into services


# -- compose --------------------------------------------------------------------------------------------------


def test_the_compose_file_runs_the_same_commands_with_limits_secrets_and_restart():
    topo = load_topology(PLANT)
    doc = yaml.safe_load(units.generate(topo, "compose")["plant.compose.yaml"])
    assert list(doc["services"]) == topo.order()
    for name, spec in topo.services.items():
        c = doc["services"][name]
        assert c["command"] == units.service_argv(topo, name, units.Site(), "compose")
        assert c["command"][-1] == f'transport/link/tls/{"listen" if name == "router" else "connect"}_private_key:' \
                                   f'"/run/secrets/{spec.identity}-key.pem"'
        assert c["restart"] == spec.restart
        lim = units.LIMITS[spec.command]
        assert (c["mem_limit"], c["cpus"], c["pids_limit"]) == (lim.memory_max.lower(), lim.cpu_percent / 100, lim.tasks_max)
        assert c["secrets"] == [{"source": f"{spec.identity}-key.pem", "target": f"{spec.identity}-key.pem", "mode": 0o400}]
        assert doc["secrets"][f"{spec.identity}-key.pem"] == {"file": f"/etc/ambguard/zenoh/certs/{spec.identity}-key.pem"}
        assert c["read_only"] is True and c["user"] == "ambguard"
        assert ("healthcheck" in c) == (spec.command in units.NOTIFYING)
    assert doc["services"]["daq"]["depends_on"] == {"record": {"condition": "service_started"}}
    assert "depends_on" not in doc["services"]["record"]
    # one host's file leaves out what runs elsewhere, the dependency on it too
    mon = yaml.safe_load(units.generate(topo, "compose", host="amb-mon")["plant.compose.yaml"])
    assert list(mon["services"]) == ["monitor", "relevitate"] and "depends_on" not in mon["services"]["monitor"]
    assert mon["services"]["relevitate"]["depends_on"] == {"monitor": {"condition": "service_started"}}


def test_a_niced_service_gets_nice_in_its_unit_and_the_same_cpu_weight_in_compose():
    doc = yaml.safe_load(PLANT.read_text())
    doc["services"]["view"]["nice"] = 10
    topo = parse_topology(yaml.safe_dump(doc), "plant.yaml + view nice 10")
    files = units.generate(topo)
    for name in topo.services:
        service = unit_sections(files[units.unit_name(topo, name)])["Service"]
        assert [v for k, v in service if k == "Nice"] == (["10"] if name == "view" else [])
    compose = yaml.safe_load(units.generate(topo, "compose")["plant.compose.yaml"])["services"]
    # sched_prio_to_weight (kernel/sched/core.c): a nice-10 task weighs 110 against 1024 at nice 0
    assert compose["view"]["cpu_shares"] == 110
    assert all("cpu_shares" not in c for n, c in compose.items() if n != "view")
    doc["services"]["view"]["nice"] = 20
    with pytest.raises(TopologyError, match=r"services\.view\.nice"):
        parse_topology(yaml.safe_dump(doc), "plant.yaml + view nice 20")
