"""The deploy files come from the one grant table; the table covers the bus; the certificates are what
rustls and the ACL need; `ambguard router` and `ambguard certs` behave as commands."""

from __future__ import annotations

import datetime as dt
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from helpers import wait_for

from ambguard import router as acl
from ambguard.certs import make_certs
from ambguard.cli import main
from bus import keys, registry
from bus.session import free_port, listen_endpoints, make_config

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"


def test_committed_deploy_files_equal_the_generated_ones():
    # If this fails: `ambguard router generate` (from the repository root) and commit the result.
    assert acl.stale_files(DEPLOY) == []


def test_check_mode_names_a_stale_file_and_generate_repairs_it(tmp_path, capsys):
    d = tmp_path / "deploy"
    (d / "zenoh").mkdir(parents=True)
    (d / "README.md").write_text(f"# deploy\n\n{acl.TABLE_BEGIN}\nold table\n{acl.TABLE_END}\nafter\n")
    assert main(["router", "generate", "--deploy", str(d)]) == 0
    assert main(["router", "generate", "--deploy", str(d), "--check"]) == 0
    (d / "zenoh" / "router.json5").write_text("{}")
    assert main(["router", "generate", "--deploy", str(d), "--check"]) == 1
    assert "router.json5 differs" in capsys.readouterr().err
    assert main(["router", "generate", "--deploy", str(d)]) == 0 and acl.stale_files(d) == []
    text = (d / "README.md").read_text()
    assert "old table" not in text and text.endswith(f"{acl.TABLE_END}\nafter\n") and "| `operator` |" in text


def test_generate_refuses_a_folder_that_is_not_the_deploy_folder(tmp_path, capsys):
    assert main(["router", "generate", "--deploy", str(tmp_path)]) == 2
    assert "is not the deploy folder" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_the_readme_table_is_the_grant_table():
    text = (DEPLOY / "README.md").read_text()
    assert acl.TABLE_BEGIN + "\n" + acl.grants_table() + acl.TABLE_END in text


def test_the_committed_configs_load_as_zenoh_configs():
    for p in sorted((DEPLOY / "zenoh").rglob("*.json5")):
        conf = make_config(str(p))
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False, p
    for p in sorted((DEPLOY / "zenoh" / "clients").glob("*.json5")):
        conf = make_config(str(p))  # a client that listened would be a way in that bypasses the router
        assert json.loads(conf.get_json("mode")) == "client" and listen_endpoints(conf) == [], p
        assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"], p
    router = make_config(str(DEPLOY / "zenoh" / "router.json5"))
    assert json.loads(router.get_json("access_control/default_permission")) == "deny"
    assert json.loads(router.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(router.get_json("transport/link/protocols")) == ["tls"]


def test_every_topic_has_an_owner_and_a_reader():
    """Each registry topic is put by someone and subscribed by someone, and the command key only by
    relevitate and operator; raw, truth and acks only by the rig."""
    puts = {t: {i for i, g in acl.GRANTS.items() if t in g.put} for t in registry.TOPICS}
    subs = {t: {i for i, g in acl.GRANTS.items() if t in g.subscribe} for t in registry.TOPICS}
    assert all(puts[t] for t in registry.TOPICS) and all(subs[t] for t in registry.TOPICS)
    assert puts["cmd_controller"] == {"relevitate", "operator"}
    assert puts["raw"] == puts["truth"] == puts["ack_controller"] == {"rig"}
    assert subs["cmd_controller"] >= {"rig"} and not (subs["cmd_controller"] & puts["cmd_controller"])
    for g in acl.GRANTS.values():
        for t in g.put + g.subscribe:
            acl.topic_key(t)  # every name in the table is a topic


def _command_puts(ac: dict) -> dict[str, list[str]]:
    """Policy id -> the command keys its put rules name."""
    rules = {r["id"]: r for r in ac["rules"]}
    return {p["id"]: [k for rid in p["rules"] if rules[rid]["messages"] == ["put"] and rules[rid]["flows"] == ["ingress"]
                      for k in rules[rid]["key_exprs"] if "/cmd/controller" in k] for p in ac["policies"]}


def test_each_commander_may_put_on_its_own_command_key_only():
    """The issuer is bound to the identity: relevitate puts on cmd/controller/relevitate, operator on
    cmd/controller/operator, nobody else on any; in a fleet rig-01.relevitate on rig-01's only. The
    controller (and the recorder, the view) subscribe to every commander's key, cmd/controller/*."""
    single = _command_puts(acl.access_control(rig="paper-rig"))
    assert single == {i: ([keys.cmd_controller("paper-rig", i)] if i in ("relevitate", "operator") else [])
                      for i in acl.IDENTITIES}
    fleet = _command_puts(acl.access_control(rigs=["rig-01", "rig-02"]))
    assert {i: k for i, k in fleet.items() if k} == {
        "operator": ["ambguard/*/cmd/controller/operator"],
        "rig-01.relevitate": [keys.cmd_controller("rig-01", "relevitate")],
        "rig-02.relevitate": [keys.cmd_controller("rig-02", "relevitate")]}
    assert acl.topic_key("cmd_controller", "paper-rig") == keys.cmd_controller_all("paper-rig")


def test_services_health_names_are_their_bus_service_names():
    from daq.node import SERVICE as DAQ
    from daq.record_cli import SERVICE as RECORD
    from monitor.node import SERVICE as MONITOR
    from sim_rig.node import SERVICE as SIM_RIG

    for ident, name in (("rig", SIM_RIG), ("daq", DAQ), ("record", RECORD), ("monitor", MONITOR)):
        assert name in acl.GRANTS[ident].services


def _generic(key: str, rig_id: str) -> str:
    return key.replace(f"ambguard/{rig_id}/", "ambguard/*/")


def test_the_recorder_and_the_view_may_subscribe_to_what_they_do():
    from daq.record_cli import recorded_subscriptions
    from dashboards.view import subscriptions

    for ident, subs in (("record", recorded_subscriptions("paper-rig")), ("view", subscriptions("paper-rig"))):
        allowed = [acl.topic_key(t) for t in acl.GRANTS[ident].subscribe]
        for key, _ in subs:
            assert _generic(key, "paper-rig") in allowed, (ident, key)
    assert "raw" not in acl.GRANTS["view"].subscribe  # what it does not need it may not read


def test_services_health_and_config_keys_are_the_bus_ones():
    from bus.service import config_key
    from relevitate.node import SERVICE as RELEVITATE

    assert RELEVITATE in acl.GRANTS["relevitate"].services
    for topic, item in acl.CONFIG.items():
        assert acl.topic_key(topic, "paper-rig") == config_key("paper-rig", item)
    assert acl.topic_key(acl.HEALTH, "paper-rig") == registry.HEALTH_TOPIC.key("paper-rig")


def test_acl_keys_are_per_rig_when_asked():
    rules = acl.access_control(rig="paper-rig")["rules"]
    put = next(r for r in rules if r["id"] == "relevitate-put")
    assert put["key_exprs"][0] == keys.cmd_controller("paper-rig", "relevitate")
    with pytest.raises(ValueError, match="rig id"):
        acl.access_control(rig="a/b")


def test_per_rig_identities_name_their_rig_and_role():
    assert acl.rig_identity("daq", "rig-01") == "rig-01.daq"
    assert acl.split_identity("rig-01.daq") == ("daq", "rig-01")
    assert acl.split_identity("hall.b.rig") == ("rig", "hall.b")  # a rig id with a dot: the role follows the last
    assert acl.split_identity("record") == ("record", None)
    for bad in ("rig-01.record", "rig-01.", ".daq", "rig/01.daq", "rig-01.daq.x"):
        with pytest.raises(ValueError, match="unknown identity"):
            acl.validate_identity(bad)
    with pytest.raises(ValueError, match="no identity per rig"):
        acl.rig_identity("view", "rig-01")
    with pytest.raises(ValueError, match="listed twice"):
        acl.fleet_identities(["a", "a"])
    assert acl.parse_rigs("rig-01, rig-02") == ["rig-01", "rig-02"]
    with pytest.raises(ValueError, match="'daq' is for every rig"):
        acl.rigs_of(["rig-01.daq", "daq"])


def test_a_fleets_acl_gives_each_per_rig_identity_its_rigs_keys_only():
    """Every key of a per-rig identity's rules is below its rig's prefix; the fleet-wide identities keep
    `ambguard/*/`; the every-rig per-rig roles have no policy at all; the single-rig ACL is unchanged."""
    rigs = ["rig-01", "rig-02"]
    ac = acl.access_control(rigs=rigs)
    rules = {r["id"]: r for r in ac["rules"]}
    policies = {p["id"]: p for p in ac["policies"]}
    assert set(policies) == set(acl.fleet_identities(rigs))
    for ident, p in policies.items():
        role, rig = acl.split_identity(ident)
        subjects = {s["id"]: s for s in ac["subjects"]}
        assert [subjects[s].get("cert_common_names", subjects[s].get("usernames")) for s in p["subjects"]] == [[ident]] * 2
        for rid in p["rules"][1:]:  # after the shared `announce`
            for k in rules[rid]["key_exprs"]:
                want = f"ambguard/{rig}/" if role in acl.PER_RIG else "ambguard/*/"
                assert k.startswith(want), (ident, rid, k)
    assert "rig-01.daq" in policies and "daq" not in policies and "record" in policies
    assert rules["rig-02.rig-put"]["key_exprs"][0] == keys.raw("rig-02")
    assert acl.access_control() == acl.access_control(rigs=None)  # the committed files' ACL


def test_generate_for_a_fleet_writes_its_configs_in_out_and_checks_them(tmp_path, capsys):
    out = tmp_path / "zenoh"
    assert main(["router", "generate", "--rigs", "rig-01,rig-02"]) == 2
    assert "--out DIR is required" in capsys.readouterr().err
    assert main(["router", "generate", "--rigs", "rig-01,rig-01", "-o", str(out)]) == 2
    assert "'rig-01' is listed twice" in capsys.readouterr().err
    assert main(["router", "generate", "--rigs", "rig-01,rig-02", "-o", str(out)]) == 0
    assert main(["router", "generate", "--rigs", "rig-01,rig-02", "-o", str(out), "--check"]) == 0
    assert sorted(p.name for p in (out / "clients").iterdir()) == sorted(
        f"{i}.json5" for i in acl.fleet_identities(["rig-01", "rig-02"]) if i != acl.ROUTER)
    conf = make_config(str(out / "clients" / "rig-02.monitor.json5"))
    assert json.loads(conf.get_json("transport/link/tls/connect_certificate")) == str(out / "certs" / "rig-02.monitor.pem")
    router = make_config(str(out / "router.json5"))
    assert "rig-02.monitor" in [p["id"] for p in json.loads(router.get_json("access_control/policies"))]
    assert main(["router", "generate", "--rigs", "rig-01", "-o", str(out), "--check"]) == 1  # another fleet


def test_generate_for_a_fleet_from_its_topology_equals_the_list(tmp_path, capsys):
    from ambguard import fleet

    topo = fleet.write_fleet(2, tmp_path / "f", view=False)
    assert main(["router", "generate", "--topology", str(topo), "-o", str(tmp_path / "z")]) == 0
    assert main(["router", "generate", "--rigs", "rig-01,rig-02", "-o", str(tmp_path / "z"), "--check"]) == 0
    assert main(["router", "generate", "--topology", str(DEPLOY / "topology" / "plant.yaml"), "-o", str(tmp_path)]) == 2
    assert "declares no per-rig identity" in capsys.readouterr().err


def test_certs_for_a_fleet_from_a_list_or_a_topology(tmp_path, capsys):
    from ambguard import fleet

    assert main(["certs", str(tmp_path / "a"), "--rigs", "rig-01,rig-02"]) == 0
    names = {p.name.removesuffix(".pem") for p in (tmp_path / "a").glob("*.pem") if not p.name.endswith("-key.pem")}
    assert names == {"ca", *acl.fleet_identities(["rig-01", "rig-02"])}
    cert = _cert(tmp_path / "a" / "rig-02.daq.pem")
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "rig-02.daq"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["rig-02.daq"]  # a valid DNS name: the dot form
    users = [line.split(":")[0] for line in (tmp_path / "a" / "passwords.txt").read_text().splitlines()]
    assert "rig-01.rig" in users and "rig" not in users
    topo = fleet.write_fleet(2, tmp_path / "f", view=False)
    assert main(["certs", str(tmp_path / "b"), "--topology", str(topo)]) == 0
    names = {p.name.removesuffix(".pem") for p in (tmp_path / "b").glob("*.pem") if not p.name.endswith("-key.pem")}
    assert names == {"ca", "record", "router", *(f"rig-0{i}.{r}" for i in (1, 2) for r in ("rig", "daq", "monitor"))}
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema_version: 1\nname: x\nservices:\n  a: {command: daq, identity: rig-01.view}\n")
    assert main(["certs", str(tmp_path / "c"), "--topology", str(bad)]) == 2
    assert "services.a.identity" in capsys.readouterr().err and not (tmp_path / "c").exists()
    assert main(["certs", str(tmp_path / "d"), "--rigs", "a/b"]) == 2


def test_a_fleets_units_connect_each_service_as_its_identity(tmp_path):
    """`ambguard units` of a fleet's topology: each unit gets its identity's client config and key, the names
    `ambguard router generate --rigs` and `ambguard certs --rigs` write."""
    from ambguard import fleet, units
    from ambguard.topology import load_topology

    files = units.generate(load_topology(fleet.write_fleet(2, tmp_path, view=False)))
    daq = files["ambguard-fleet-daq-02.service"]
    assert "/etc/ambguard/zenoh/clients/rig-02.daq.json5" in daq
    assert "LoadCredential=rig-02.daq-key.pem:/etc/ambguard/zenoh/certs/rig-02.daq-key.pem" in daq
    assert "/etc/ambguard/zenoh/clients/record.json5" in files["ambguard-fleet-record.service"]
    names = {f"clients/{i}.json5" for i in acl.fleet_identities(["rig-01", "rig-02"])}
    assert {f"clients/{line.split('clients/')[1].split('.json5')[0]}.json5"
            for text in files.values() for line in text.splitlines() if "clients/" in line} <= names


def test_unknown_identities_and_topics_are_clear_errors():
    with pytest.raises(ValueError, match="unknown identity 'mallory'"):
        acl.validate_identity("mallory")
    with pytest.raises(ValueError, match="unknown topic 'cmd'"):
        acl.topic_key("cmd")


# -- certificates -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def issued(tmp_path_factory):
    return make_certs(tmp_path_factory.mktemp("certs"), router_names=["amb-router", "10.1.2.3"], days=30)


def _cert(p: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(p.read_bytes())


def test_each_identity_has_a_leaf_with_its_common_name_signed_by_the_ca(issued):
    ca = _cert(issued.ca_cert)
    assert set(issued.certs) == set(acl.IDENTITIES)
    for ident, (c, _k) in issued.certs.items():
        cert = _cert(c)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == ident
        cert.verify_directly_issued_by(ca)
        assert cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is False  # rustls: no CA leaf
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in eku and ExtendedKeyUsageOID.SERVER_AUTH in eku
        # 30 days asked, 5 min of clock slack before now
        assert cert.not_valid_after_utc - cert.not_valid_before_utc == dt.timedelta(days=30, minutes=5)


def test_the_router_certificate_names_what_clients_dial(issued):
    san = _cert(issued.certs[acl.ROUTER][0]).extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {"router", "localhost", "amb-router"} <= set(san.get_values_for_type(x509.DNSName))
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "::1", "10.1.2.3"}


def test_keys_and_passwords_are_private(issued):
    d = issued.ca_cert.parent
    private = [issued.ca_key, issued.passwords, *(k for _, k in issued.certs.values()), *issued.usrpwd_clients.values()]
    for p in private:
        assert (p.stat().st_mode & 0o777) == 0o600, p
    assert (issued.ca_cert.stat().st_mode & 0o077) == 0o044
    users = [line.split(":")[0] for line in (d / "passwords.txt").read_text().splitlines()]
    assert users == list(acl.IDENTITIES)
    assert len({line.split(":")[1] for line in (d / "passwords.txt").read_text().splitlines()}) == len(users)


def test_usrpwd_client_files_are_zenoh_client_configs(issued):
    conf = make_config(str(issued.usrpwd_clients["daq"]))
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "daq"


def test_certs_command_writes_the_folder_and_rejects_bad_input(tmp_path, capsys):
    assert main(["certs", str(tmp_path / "c")]) == 0
    assert (tmp_path / "c" / "relevitate.pem").exists() and (tmp_path / "c" / "passwords.txt").exists()
    assert main(["certs", str(tmp_path / "d"), "--days", "0"]) == 2
    assert "whole number of days >= 1" in capsys.readouterr().err
    assert main(["certs", str(tmp_path / "e"), "--router-name", "a b"]) == 2


# -- the router command -------------------------------------------------------------------------


def test_router_refuses_a_config_without_router_mode_or_without_its_acl(tmp_path, capsys):
    peer = tmp_path / "peer.json5"
    peer.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:0"] } }')
    assert main(["router", "run", "--zenoh-config", str(peer)]) == 2
    assert 'mode must be "router"' in capsys.readouterr().err
    open_acl = tmp_path / "open.json5"
    open_acl.write_text('{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:0"] } }')
    assert main(["router", "run", "--zenoh-config", str(open_acl)]) == 2
    assert "access_control is not enabled" in capsys.readouterr().err
    assert main(["router", "run"]) == 2
    assert "--zenoh-config FILE is required" in capsys.readouterr().err


def test_router_run_serves_the_committed_config_until_sigterm(issued):
    """`ambguard router run` as a process with deploy/zenoh/router.json5 on a loopback port: a client with
    its certificate connects, and SIGTERM ends the router with status 0."""
    d = issued.ca_cert.parent
    port = free_port()
    cmd = [sys.executable, "-m", "ambguard.cli", "router", "run", "--zenoh-config", str(DEPLOY / "zenoh" / "router.json5"),
           "--zenoh-cfg", f'listen/endpoints:["tls/127.0.0.1:{port}"]',
           "--zenoh-cfg", f'transport/link/tls/root_ca_certificate:"{d / "ca.pem"}"',
           "--zenoh-cfg", f'transport/link/tls/listen_certificate:"{d / "router.pem"}"',
           "--zenoh-cfg", f'transport/link/tls/listen_private_key:"{d / "router-key.pem"}"']
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert proc.stdout.readline().strip() == "router ready"
        conf = make_config(str(DEPLOY / "zenoh" / "clients" / "monitor.json5"), [
            f'connect/endpoints:["tls/127.0.0.1:{port}"]',
            f'transport/link/tls/root_ca_certificate:"{d / "ca.pem"}"',
            f'transport/link/tls/connect_certificate:"{d / "monitor.pem"}"',
            f'transport/link/tls/connect_private_key:"{d / "monitor-key.pem"}"'])
        with zenoh.open(conf) as s:
            assert wait_for(lambda: len(s.info.routers_zid()) == 1, 10.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def test_router_table_prints_the_grants(capsys):
    assert main(["router", "table"]) == 0
    assert capsys.readouterr().out == acl.grants_table()


def test_generated_files_do_not_depend_on_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert acl.stale_files(DEPLOY) == []
