"""`ambguard router`: the plant's Zenoh router, and its access control generated from one table (GRANTS).

Topology (DESIGN.md): one router enforces the ACL; every service is its client with scouting off, so
no link bypasses it. The router's ACL is default deny; `GRANTS` says, per bus identity, which topics
it may put and which it may subscribe to, which liveliness tokens it declares, and whether it watches
the others'. From that one table come the committed deploy files (`ambguard router generate`, checked
equal by tests/test_security_deploy.py) and the table in deploy/README.md.

Identities are authenticated by the router, not claimed: by the common name of the client's mTLS
certificate (deploy/zenoh/router.json5, TLS on every link), or, where TLS is off, by Zenoh's usrpwd
user (deploy/zenoh/router-usrpwd.json5, loopback only). How a grant becomes Zenoh ACL rules:

- may put K:        ingress `put` on K from that identity; it may also serve K (ingress
                    `declare_queryable` and `reply`: bus.service answers for the last message); for a
                    topic with a key per sender (registry `sender_key`: the controller's commands) K is
                    the identity's own, `cmd/controller/<role>`, so the key names who sent a command;
- may subscribe K:  ingress `declare_subscriber` on K, and egress `put` on K to it; it may also ask K
                    (ingress `query`, egress `reply`), as may the server of K;
- answers / asks:   the same for query-only keys (daq serves config/rig and config/calibration);
- its own health:   ingress `liveliness_token` on health/<service>, put and serve health/<service>/stats;
- watches health:   ingress `declare_liveliness_subscriber` and `liveliness_query` on health/*, egress
                    `liveliness_token` on health/*;
- every identity is told where subscribers and queryables are, and is handed queries (egress
  `declare_subscriber`, `declare_queryable`, `query` on ambguard/**): a declaration carries no data,
  a query was already judged at its asker's ingress, and a reply is judged twice (the server may
  reply only on what it serves, the asker receive only what it may ask). Without the declarations a
  client's write-side filter would keep a put on the client, so that the client, not the router,
  would seem to enforce the ACL; with them a client sends, and the router's ingress rule decides.

Everything else (deletes, any key outside the table) is denied. Rules match by inclusion: a
subscription or query on `ambguard/**` is not included in any rule and is refused, so no identity
can reach beyond its grants with a wildcard.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from bus import keys, registry

log = logging.getLogger("ambguard.router")

ROUTER = "router"
# Identities: the TLS common name or usrpwd user of each client, and the router's own certificate.
IDENTITIES = ("rig", "daq", "record", "monitor", "relevitate", "view", "operator", ROUTER)
ALL_RIGS = "*"
# In a fleet (several rigs on one router) the roles that serve one rig have an identity per rig,
# `<rig id>.<role>` (rig_identity), whose grants name that rig's keys only; the others serve every rig.
PER_RIG = ("rig", "daq", "monitor", "relevitate")
SCOPE_SEP = "."
HEALTH = "health"  # the per-service Health stats topic (registry.HEALTH_TOPIC), as a grant's topic name
DEFAULT_PORT = 7447


def rig_identity(role: str, rig_id: str) -> str:
    """The identity of `role` on one rig of a fleet: `<rig id>.<role>`, e.g. `rig-01.daq`.

    Why a dot: the role is what follows the last dot (roles have none; rig ids may), so an identity
    splits one way; a dot is a character of an X.509 PrintableString (the common name) and of a DNS
    name (the leaf's subject alternative name carries the identity as a dNSName); it is not the `:`
    of the usrpwd dictionary's `user:password` lines; and a Zenoh ACL subject is any string. `@` is
    neither a PrintableString nor a DNS-name character."""
    if role not in PER_RIG:
        raise ValueError(f"{role!r} has no identity per rig; the per-rig roles are {', '.join(PER_RIG)}")
    return f"{keys.validate_name(rig_id)}{SCOPE_SEP}{role}"


def split_identity(identity: str) -> tuple[str, str | None]:
    """(role, rig id) of an identity: ('daq', 'rig-01') for `rig-01.daq`, ('record', None) for `record`."""
    if isinstance(identity, str) and identity in IDENTITIES:
        return identity, None
    rig, sep, role = identity.rpartition(SCOPE_SEP) if isinstance(identity, str) else ("", "", "")
    if sep and role in PER_RIG:
        try:
            return role, keys.validate_name(rig)
        except ValueError:
            pass
    raise ValueError(f"unknown identity {identity!r}; the bus identities are {', '.join(IDENTITIES)}, "
                     f"and <rig id>{SCOPE_SEP}<role> for a rig of a fleet (roles {', '.join(PER_RIG)})")


def validate_identity(identity: str) -> str:
    """An identity is one of IDENTITIES, or a per-rig role scoped to a rig (`rig-01.daq`)."""
    split_identity(identity)
    return identity


def fleet_identities(rigs) -> list[str]:
    """Every identity of a fleet's router: the roles that serve every rig, each per-rig role of each rig
    (grouped by rig), and the router's."""
    rigs = validate_rigs(rigs)
    return ([i for i in IDENTITIES if i not in PER_RIG and i != ROUTER]
            + [rig_identity(role, r) for r in rigs for role in PER_RIG] + [ROUTER])


def validate_rigs(rigs) -> list[str]:
    """A fleet's rig ids: at least one, each a valid rig id, none twice."""
    rigs = list(rigs)
    if not rigs:
        raise ValueError("a fleet needs at least one rig id")
    for r in rigs:
        keys.validate_name(r)
    dup = sorted({r for r in rigs if rigs.count(r) > 1})
    if dup:
        raise ValueError(f"rig id {dup[0]!r} is listed twice")
    return rigs


def parse_rigs(text: str) -> list[str]:
    """'rig-01,rig-02' (commas or spaces) -> the validated list."""
    return validate_rigs([x for x in re.split(r"[,\s]+", text.strip()) if x])


def rigs_of(identities) -> list[str]:
    """The rigs that per-rig identities name, in order of first appearance. A per-rig role without a rig
    among them is an error: on a fleet's router it would be nobody."""
    rigs: list[str] = []
    plain = []
    for ident in identities:
        role, rig = split_identity(ident)
        if rig is None and role in PER_RIG:
            plain.append(ident)
        elif rig is not None and rig not in rigs:
            rigs.append(rig)
    if rigs and plain:
        raise ValueError(f"identity {plain[0]!r} is for every rig, but the others are per rig: name it "
                         f"<rig id>{SCOPE_SEP}{plain[0]} (e.g. {rig_identity(plain[0], rigs[0])})")
    return rigs


@dataclass(frozen=True)
class Grant:
    """What one identity may do on the bus, by registry topic name (`HEALTH`: every service's stats)."""

    purpose: str
    put: tuple[str, ...] = ()        # it publishes, and answers queries for the last message (bus.service)
    subscribe: tuple[str, ...] = ()  # it receives, and may ask for the last message
    services: tuple[str, ...] = ()   # bus service names whose liveliness token and Health stats it declares
    watch_health: bool = False       # sees every service's liveliness token
    answers: tuple[str, ...] = ()    # query-only keys it serves (CONFIG topics)
    asks: tuple[str, ...] = ()       # query-only keys it may ask


# Query-only keys (bus.service.config_key): what daq serves about a rig.
CONFIG = {"config_rig": "rig", "config_calibration": "calibration"}

# The one table. Topic names are bus.registry's (and CONFIG's); a service's health names are its `SERVICE`.
GRANTS: dict[str, Grant] = {
    "rig": Grant("the AMB controller: simulated rig (sim_rig) or the real controller's adapter",
                 put=("raw", "truth", "ack_controller", "events"), subscribe=("cmd_controller",),
                 services=("sim_rig", "rig")),
    "daq": Grant("acquisition: raw blocks in, calibrated frames out",
                 put=("frames", "events"), subscribe=("raw",), services=("daq",),
                 answers=("config_rig", "config_calibration")),
    "record": Grant("the MCAP recorder: every recorded topic in",
                    put=("events",), subscribe=tuple(n for n, t in registry.TOPICS.items() if t.recorded) + (HEALTH,),
                    services=("record",), asks=("config_rig",)),
    "monitor": Grant("condition monitoring: frames in, status and events out",
                     put=("status", "events"), subscribe=("frames",), services=("monitor",)),
    "relevitate": Grant("the re-levitation supervisor: the one automatic commander",
                        put=("cmd_controller", "events", "ack_relevitate"),
                        subscribe=("frames", "status", "events", "ack_controller", "cmd_relevitate"),
                        services=("relevitate",), watch_health=True),
    "view": Grant("dashboards: read-only, everything but the raw volts",
                  subscribe=("truth", "frames", "status", "events", "cmd_controller", "ack_controller",
                             "cmd_relevitate", "ack_relevitate", HEALTH),
                  services=("view",), watch_health=True, asks=("config_rig", "config_calibration")),
    "operator": Grant("the operator's tool: speed and shock on a simulated rig (the controller refuses them on "
                      "a real one); the one switch of relevitate's mode (auto / advise / off)",
                      put=("cmd_controller", "events", "cmd_relevitate"),
                      subscribe=("status", "events", "ack_controller", "ack_relevitate", HEALTH),
                      services=("operator",), watch_health=True, asks=("config_rig", "config_calibration")),
    ROUTER: Grant("the router itself: its certificate serves TLS; as a client it may do nothing"),
}


def topology_identities(path) -> list[str]:
    """The identities a topology file's services declare, each once in file order, then the router's.
    A service without one, or with one no router knows, is an error naming its stanza."""
    from ambguard.topology import TopologyError, load_topology

    topo = load_topology(path)
    out: list[str] = []
    for name, spec in topo.services.items():
        where = f"services.{name}.identity"
        if spec.identity is None:
            raise TopologyError(topo.source_file, where, "no identity: the certificate and router policy a service "
                                                         "connects with (e.g. record, or rig-01.daq)")
        try:
            validate_identity(spec.identity)
        except ValueError as e:
            raise TopologyError(topo.source_file, where, str(e)) from None
        if spec.identity not in out:
            out.append(spec.identity)
    if ROUTER not in out:
        out.append(ROUTER)
    try:
        rigs_of(out)
    except ValueError as e:
        raise TopologyError(topo.source_file, "services", str(e)) from None
    return out


# -- key expressions ----------------------------------------------------------------------------


def topic_key(topic: str, rig: str = ALL_RIGS, sender: str | None = None) -> str:
    """Key expression of a registry topic (or HEALTH) for `rig` ('*': every rig on this router). With `sender`
    (a role), the key that role puts the topic on: its own for a topic with a key per sender (the controller's
    commands: `cmd/controller/<role>`), the topic's key for the others."""
    if topic == HEALTH:
        suffix = "health/*/stats"
    elif topic in CONFIG:
        suffix = f"config/{CONFIG[topic]}"
    elif topic in registry.TOPICS:
        probe, t = "x", registry.TOPICS[topic]
        key = t.key(probe) if sender is None or t.sender_key is None else t.sender_key(probe, sender)
        suffix = key[len(keys.prefix(probe)) + 1:]
    else:
        raise ValueError(f"unknown topic {topic!r}; topics: {', '.join([*registry.TOPICS, HEALTH, *CONFIG])}")
    return f"{_prefix(rig)}/{suffix}"


def _prefix(rig: str) -> str:
    return f"{keys.ROOT}/*" if rig == ALL_RIGS else keys.prefix(rig)


def token_key(service: str, rig: str = ALL_RIGS) -> str:
    return f"{_prefix(rig)}/health/{keys.validate_name(service, 'service name')}"


def stats_key(service: str, rig: str = ALL_RIGS) -> str:
    return f"{token_key(service, rig)}/stats"


# -- the ACL ------------------------------------------------------------------------------------


def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> dict:
    return {"id": rule_id, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": key_exprs}


def access_control(grants: Mapping[str, Grant] = GRANTS, rig: str = ALL_RIGS, rigs=None) -> dict:
    """The router's `access_control` section: default deny, the grants as allow rules, each identity a
    subject by certificate common name and by usrpwd user (pure).

    Without `rigs`: one identity per role (IDENTITIES), its keys those of `rig` ('*': every rig on the
    router; the committed single-rig files). With `rigs` (a fleet): each per-rig role (PER_RIG) has an
    identity per listed rig, `<rig id>.<role>`, whose keys are that rig's only, and no identity of its
    own for every rig; the other roles (the recorder, the view, the operator's tool) keep theirs, with
    the keys of `rig`."""
    rules: list[dict] = []
    policies: list[dict] = []
    subjects: list[dict] = []
    announce = "announce"
    rules.append(_rule(announce, ["declare_subscriber", "declare_queryable", "query"], "egress", [f"{keys.ROOT}/**"]))
    scoped = validate_rigs(rigs) if rigs is not None else None
    for role, g in grants.items():
        validate_identity(role)
        if scoped is not None and role in PER_RIG:
            for r in scoped:
                _policy(rig_identity(role, r), g, r, announce, rules, subjects, policies)
        else:
            _policy(role, g, rig, announce, rules, subjects, policies)
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _policy(ident: str, g: Grant, rig: str, announce: str, rules: list, subjects: list, policies: list) -> None:
    """The rules, subjects and policy of one identity whose grant `g` names the keys of `rig`."""
    mine: list[str] = []

    def add(suffix: str, messages: list[str], flow: str, key_exprs: list[str]) -> None:
        if key_exprs:
            rid = f"{ident}-{suffix}"
            rules.append(_rule(rid, messages, flow, key_exprs))
            mine.append(rid)

    role = split_identity(ident)[0]  # the sender of its own keys (cmd/controller/<role>): in a fleet, too
    put_keys = [topic_key(t, rig, role) for t in g.put] + [stats_key(s, rig) for s in g.services]
    serve_keys = put_keys + [topic_key(t, rig) for t in g.answers]
    sub_keys = [topic_key(t, rig) for t in g.subscribe]
    ask_keys = sub_keys + [topic_key(t, rig) for t in g.asks] + serve_keys
    add("put", ["put"], "ingress", put_keys)
    add("serve", ["declare_queryable", "reply"], "ingress", serve_keys)
    add("subscribe", ["declare_subscriber"], "ingress", sub_keys)
    add("receive", ["put"], "egress", sub_keys)
    add("ask", ["query"], "ingress", ask_keys)
    add("answers", ["reply"], "egress", ask_keys)
    add("token", ["liveliness_token"], "ingress", [token_key(s, rig) for s in g.services])
    if g.watch_health:
        every = [f"{_prefix(rig)}/health/*"]
        add("watch", ["declare_liveliness_subscriber", "liveliness_query"], "ingress", every)
        add("watch-tokens", ["liveliness_token"], "egress", every)
    subjects += [{"id": f"{ident}-cert", "cert_common_names": [ident]}, {"id": f"{ident}-user", "usernames": [ident]}]
    mine.insert(0, announce)
    policies.append({"id": ident, "rules": mine, "subjects": [f"{ident}-cert", f"{ident}-user"]})


def grants_table(grants: Mapping[str, Grant] = GRANTS, rig: str = "<rig>") -> str:
    """Markdown: identity, may put, may subscribe, liveliness (the table in deploy/README.md)."""
    def ks(topics, services=(), sender=None) -> str:
        names = [topic_key(t, "x", sender).removeprefix("ambguard/x/") for t in topics] + \
            [f"health/{s}/stats" for s in services]
        return "<br>".join(f"`{n}`" for n in names) or "—"

    def also(what: str, topics) -> str:
        return f"<br>{what} " + ", ".join(f"`{topic_key(t, 'x').removeprefix('ambguard/x/')}`" for t in topics) \
            if topics else ""

    lines = [f"Keys below `ambguard/{rig}/`. What a service may put it may also answer queries for (its last "
             "message); what it may subscribe to it may also ask for. Query-only keys are marked *answers* / *asks*. "
             f"On a fleet's router (`ambguard router generate --rigs`) the roles marked *per rig* have an identity per "
             f"rig, `{rig}{SCOPE_SEP}<role>`, with that rig's keys only, and none for every rig. A commander puts on its "
             "own command key, `cmd/controller/<its role>`; the controller refuses a command whose `issuer` is not "
             "that role.", "",
             "| identity | role | may put | may subscribe | liveliness |",
             "|---|---|---|---|---|"]
    for ident, g in grants.items():
        puts = ks(g.put, g.services, ident) + also("*answers*", g.answers)
        subs = ks(g.subscribe) + also("*asks*", g.asks)
        live = []
        if g.services:
            live.append("declares " + ", ".join(f"`health/{s}`" for s in g.services))
        if g.watch_health:
            live.append("watches `health/*`")
        name = f"`{ident}`<br>*per rig*: `{rig}{SCOPE_SEP}{ident}`" if ident in PER_RIG else f"`{ident}`"
        lines.append(f"| {name} | {g.purpose} | {puts} | {subs} | {'; '.join(live) or '—'} |")
    return "\n".join(lines) + "\n"


# -- deploy files -------------------------------------------------------------------------------

CERTS = "certs"  # where `ambguard certs` writes, relative to deploy/zenoh (bus.session resolves paths per file)
HEADER = ("// Generated by `ambguard router generate` from the grant table in ambguard/router.py: do not edit;\n"
          "// change the table and regenerate (tests/test_security_deploy.py checks this file equals the output).\n")
SCOUTING_OFF = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def router_config(*, tls: bool = True, listen: list[str] | None = None, certs: str = CERTS,
                  grants: Mapping[str, Grant] = GRANTS, rig: str = ALL_RIGS, rigs=None) -> dict:
    """The router's config. TLS: mTLS on every link, identities by certificate CN, listening on every
    interface. Without TLS: tcp with usrpwd on loopback only (usrpwd authenticates but does not encrypt)."""
    if tls:
        listen = listen if listen is not None else [f"tls/[::]:{DEFAULT_PORT}"]
        link = {"protocols": ["tls"],
                "tls": {"root_ca_certificate": f"{certs}/ca.pem", "listen_certificate": f"{certs}/{ROUTER}.pem",
                        "listen_private_key": f"{certs}/{ROUTER}-key.pem", "enable_mtls": True,
                        "close_link_on_expiration": True}}
        transport = {"link": link}
    else:
        listen = listen if listen is not None else [f"tcp/127.0.0.1:{DEFAULT_PORT}"]
        transport = {"link": {"protocols": ["tcp"]}, "auth": {"usrpwd": {"dictionary_file": f"{certs}/passwords.txt"}}}
    return {"mode": "router", "listen": {"endpoints": listen}, "connect": {"endpoints": []},
            "scouting": SCOUTING_OFF, "adminspace": {"enabled": False}, "transport": transport,
            "access_control": access_control(grants, rig, rigs)}


def client_config(identity: str, *, connect: list[str] | None = None, certs: str = f"../{CERTS}") -> dict:
    """A service's TLS client config: its certificate and key, the CA, scouting off, no listener."""
    validate_identity(identity)
    connect = connect if connect is not None else [f"tls/127.0.0.1:{DEFAULT_PORT}"]
    return {"mode": "client", "connect": {"endpoints": connect}, "listen": {"endpoints": []}, "scouting": SCOUTING_OFF,
            "transport": {"link": {"protocols": ["tls"],
                                   "tls": {"root_ca_certificate": f"{certs}/ca.pem",
                                           "connect_certificate": f"{certs}/{identity}.pem",
                                           "connect_private_key": f"{certs}/{identity}-key.pem",
                                           "enable_mtls": True, "verify_name_on_connect": True}}}}


def _inline(obj) -> str:
    if isinstance(obj, dict):
        return "{ " + ", ".join(f"{json.dumps(k)}: {_inline(v)}" for k, v in obj.items()) + " }" if obj else "{}"
    if isinstance(obj, list):
        return "[" + ", ".join(_inline(v) for v in obj) + "]"
    return json.dumps(obj)


def _dump(obj, indent: int = 0, width: int = 118) -> str:
    """JSON (valid JSON5) with lists of scalars and small flat objects on one line."""
    def flat(v) -> bool:
        return not isinstance(v, (dict, list)) or (isinstance(v, list) and all(not isinstance(x, (dict, list)) for x in v))

    if flat(obj) or (isinstance(obj, dict) and all(flat(v) for v in obj.values()) and indent + len(_inline(obj)) <= width):
        return _inline(obj)
    pad, inner = " " * indent, " " * (indent + 2)
    if isinstance(obj, list):
        return "[\n" + ",\n".join(inner + _dump(v, indent + 2, width) for v in obj) + f",\n{pad}]"
    return "{\n" + ",\n".join(f"{inner}{json.dumps(k)}: {_dump(v, indent + 2, width)}" for k, v in obj.items()) + f",\n{pad}}}"


def _json5(comment: str, obj: dict, header: str = HEADER) -> str:
    return header + "".join(f"// {line}\n" for line in comment.splitlines()) + _dump(obj) + "\n"


TABLE_BEGIN = "<!-- acl-table: generated by `ambguard router generate`; do not edit -->"
TABLE_END = "<!-- /acl-table -->"


def deploy_files(readme_text: str) -> dict[str, str]:
    """Every generated deploy file, path relative to deploy/ -> text (pure); deploy/README.md is
    `readme_text` with its ACL table section replaced."""
    files = {
        "zenoh/router.json5": _json5(
            "The plant router: `ambguard router run --zenoh-config deploy/zenoh/router.json5`.\n"
            "mTLS on every link; a client's identity is its certificate's common name. Certificates: `ambguard certs "
            "deploy/zenoh/certs`\n(paths below are relative to this file).", router_config(tls=True)),
        "zenoh/router-usrpwd.json5": _json5(
            "A router without TLS: tcp on loopback, identities by usrpwd user (passwords.txt from `ambguard certs`).\n"
            "usrpwd authenticates but does not encrypt: never listen beyond loopback with it.", router_config(tls=False)),
    }
    for ident in IDENTITIES:
        if ident == ROUTER:
            continue
        files[f"zenoh/clients/{ident}.json5"] = _json5(
            f"The `{ident}` service as a TLS client of the plant router: `--zenoh-config deploy/zenoh/clients/{ident}.json5`,\n"
            "router address per host with --zenoh-cfg 'connect/endpoints:[\"tls/amb-router:7447\"]' (a name in the router's\n"
            "certificate: `ambguard certs DIR --router-name amb-router`).", client_config(ident))
    files["README.md"] = with_table(readme_text)
    return files


def fleet_files(rigs, how: str) -> dict[str, str]:
    """A fleet's router configs and every identity's TLS client config, path relative to the zenoh folder
    they go to (the layout of deploy/zenoh: certificates in its certs/), for the rig ids `rigs` (pure).
    `how` is the command that made them, for their header."""
    rigs = validate_rigs(rigs)
    header = (f"// Generated by `{how}` from the grant table in ambguard/router.py: do not edit;\n"
              "// change the rig list and regenerate.\n")
    listed = ", ".join(rigs)
    files = {
        "router.json5": _json5(
            f"A fleet's router (rigs {listed}): `ambguard router run --zenoh-config router.json5`. mTLS on every link;\n"
            "a client's identity is its certificate's common name: <rig id>.<role> for rig, daq, monitor and\n"
            "relevitate (that rig's keys only), record, view and operator for every rig.\n"
            f"Certificates: `ambguard certs certs --rigs {','.join(rigs)}` (paths below are relative to this file).",
            router_config(tls=True, rigs=rigs), header),
        "router-usrpwd.json5": _json5(
            f"A fleet's router without TLS (rigs {listed}): tcp on loopback, identities by usrpwd user\n"
            "(passwords.txt from `ambguard certs`). usrpwd authenticates but does not encrypt: loopback only.",
            router_config(tls=False, rigs=rigs), header),
    }
    for ident in fleet_identities(rigs):
        if ident == ROUTER:
            continue
        files[f"clients/{ident}.json5"] = _json5(
            f"The `{ident}` identity as a TLS client of the fleet's router: `--zenoh-config clients/{ident}.json5`,\n"
            "router address with --zenoh-cfg 'connect/endpoints:[\"tls/amb-router:7447\"]'.", client_config(ident), header)
    return files


def write_files(directory: str | Path, files: Mapping[str, str]) -> list[str]:
    """Write every file of `files` (relative path -> text) under `directory` that differs; return those written."""
    d = Path(directory)
    written = []
    for rel, text in files.items():
        p = d / rel
        if p.exists() and p.read_text(encoding="utf-8") == text:
            continue
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
        written.append(rel)
    return written


def differing(directory: str | Path, files: Mapping[str, str]) -> list[str]:
    d = Path(directory)
    return [rel for rel, text in files.items()
            if not (d / rel).exists() or (d / rel).read_text(encoding="utf-8") != text]


def with_table(readme_text: str) -> str:
    """`readme_text` with the text between TABLE_BEGIN and TABLE_END replaced by the grants table."""
    start, end = readme_text.find(TABLE_BEGIN), readme_text.find(TABLE_END)
    if start < 0 or end < start:
        raise ValueError(f"deploy/README.md has no ACL table section ({TABLE_BEGIN} ... {TABLE_END})")
    return readme_text[:start] + TABLE_BEGIN + "\n" + grants_table() + readme_text[end:]


def _readme(deploy_dir: Path) -> str:
    readme = deploy_dir / "README.md"
    if not readme.is_file():
        raise ValueError(f"{deploy_dir} is not the deploy folder: it has no README.md (run from the repository root "
                         "or pass --deploy DIR)")
    return readme.read_text(encoding="utf-8")


def stale_files(deploy_dir: str | Path) -> list[str]:
    """Generated files under `deploy_dir` that differ from what the table generates (missing included)."""
    return differing(deploy_dir, deploy_files(_readme(Path(deploy_dir))))


def write_deploy(deploy_dir: str | Path) -> list[str]:
    """Write every generated file that differs; return those written."""
    return write_files(deploy_dir, deploy_files(_readme(Path(deploy_dir))))


def _generate_fleet(args: argparse.Namespace) -> int:
    what = f"--rigs {args.rigs}" if args.rigs is not None else f"--topology {args.topology}"
    if args.out is None:
        print(f"ambguard router generate {what}: --out DIR is required (the fleet's zenoh folder; the committed "
              "deploy/zenoh files are the single-rig ones)", file=sys.stderr)
        return 2
    try:
        if args.rigs is not None:
            rigs = parse_rigs(args.rigs)
        else:
            rigs = rigs_of(topology_identities(args.topology))
            if not rigs:
                raise ValueError(f"{args.topology} declares no per-rig identity (<rig id>.<role>); its router is the "
                                 "single-rig one, deploy/zenoh/router.json5")
        files = fleet_files(rigs, f"ambguard router generate --rigs {','.join(rigs)} -o DIR")
        if args.check:
            stale = differing(args.out, files)
            for rel in stale:
                print(f"ambguard router generate --check: {Path(args.out) / rel} differs", file=sys.stderr)
            return 1 if stale else 0
        for rel in write_files(args.out, files):
            print(f"wrote {Path(args.out) / rel}")
    except (OSError, ValueError) as e:
        print(f"ambguard router generate: {e}", file=sys.stderr)
        return 2
    return 0


# -- the running router ------------------------------------------------------------------------


def open_router(config_file: str | None, overrides=()):
    """A Zenoh session in router mode from `config_file` (+ overrides). Refuses any other mode, and an
    access_control section that is off: a plant router without its ACL would let anyone command."""
    from bus.session import listen_endpoints, make_config, open_config, use_router_runtime

    use_router_runtime()
    conf = make_config(config_file, overrides)
    mode = json.loads(conf.get_json("mode"))
    if mode != "router":
        raise ValueError(f"{config_file or 'the config'}: mode must be \"router\", got {mode!r}")
    if json.loads(conf.get_json("access_control/enabled")) is not True:
        raise ValueError(f"{config_file or 'the config'}: access_control is not enabled; "
                         "the plant router runs with its ACL (deploy/zenoh/router.json5)")
    session = open_config(conf)
    log.info("router %s listening on %s with access control (default %s)", session.info.zid(),
             ", ".join(listen_endpoints(conf)), json.loads(conf.get_json("access_control/default_permission")))
    return session


def configure(parser: argparse.ArgumentParser) -> None:
    from bus.session import add_zenoh_args

    sub = parser.add_subparsers(dest="router_command", metavar="ACTION")
    sub.required = True
    run_p = sub.add_parser("run", help="run the router (until SIGTERM/SIGINT)",
                           description="Run the plant's Zenoh router with its access control.")
    add_zenoh_args(run_p)
    gen = sub.add_parser("generate", help="write the deploy files from the grant table (or --check them)",
                         description="Regenerate deploy/zenoh/router*.json5, deploy/zenoh/clients/*.json5 and the ACL "
                                     "table of deploy/README.md from ambguard/router.py's GRANTS; with --rigs or "
                                     "--topology, a fleet's router configs and client configs in --out DIR.")
    gen.add_argument("--deploy", default="deploy", metavar="DIR", help="the deploy folder (default: deploy)")
    gen.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file differs")
    which = gen.add_mutually_exclusive_group()
    which.add_argument("--rigs", metavar="RIG,RIG", default=None,
                       help="a fleet's rig ids: rig, daq, monitor and relevitate get an identity per rig "
                            "(<rig id>.<role>) with that rig's keys only")
    which.add_argument("--topology", metavar="FILE", default=None,
                       help="a fleet's rig ids from the per-rig identities its services declare")
    gen.add_argument("-o", "--out", metavar="DIR", default=None,
                     help="with --rigs/--topology: the zenoh folder to write (router.json5, router-usrpwd.json5, "
                          "clients/; certificates go to its certs/)")
    sub.add_parser("table", help="print the ACL table (markdown)")


def run(args: argparse.Namespace) -> int:
    if args.router_command == "table":
        print(grants_table(), end="")
        return 0
    if args.router_command == "generate" and (args.rigs is not None or args.topology is not None):
        return _generate_fleet(args)
    if args.router_command == "generate":
        try:
            if args.check:
                stale = stale_files(args.deploy)
                for rel in stale:
                    print(f"ambguard router generate --check: {Path(args.deploy) / rel} differs from the grant table",
                          file=sys.stderr)
                return 1 if stale else 0
            for rel in write_deploy(args.deploy):
                print(f"wrote {Path(args.deploy) / rel}")
        except (OSError, ValueError) as e:
            print(f"ambguard router generate: {e}", file=sys.stderr)
            return 2
        return 0
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not args.zenoh_config:
        print("ambguard router run: --zenoh-config FILE is required (the plant router: deploy/zenoh/router.json5)",
              file=sys.stderr)
        return 2
    try:
        session = open_router(args.zenoh_config, args.zenoh_cfg)
    except ValueError as e:
        print(f"ambguard router run: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # zenoh.ZError: a listener that cannot bind, a certificate that does not load
        print(f"ambguard router run: cannot start: {e}", file=sys.stderr)
        return 3
    from bus.service import stop_on_signals

    stop = threading.Event()
    stop_on_signals(stop, name="stop:router")
    with session:
        print("router ready", flush=True)
        while not stop.wait(0.5):  # a bounded wait, so the signal handler's flag is seen promptly
            pass
    log.info("router stopped")
    return 0
