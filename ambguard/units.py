"""`ambguard units`: a topology's services as systemd units or as a compose file, for one host of a plant or all.

    ambguard units deploy/topology/plant.yaml --host amb-daq -o /etc/systemd/system   # one host's units
    ambguard units deploy/topology/demo.yaml -o deploy/systemd                        # the committed demo units
    ambguard units deploy/topology/demo.yaml -f compose -o deploy/compose             # <topology>.compose.yaml

A unit runs `ambguard <command> <args>` of its stanza, `${...}` filled for the target host (`--rig`, `--etc`,
`--set NAME=VALUE`; `${out}` is the unit's own state folder), with the bus arguments of a plant instead of the
launcher's: the client config of the stanza's identity (`<etc>/zenoh/clients/<identity>.json5`, from
deploy/zenoh/), the router's address (`--router`), and the identity's private key handed over by systemd
(LoadCredential=, read from the credentials folder `%d`; a compose secret in a container), so no other
service's user can read it. The router stanza (`command: router`) gets `<etc>/zenoh/router.json5` and its key.

systemd: a service that runs a bus Service (NOTIFYING) is `Type=notify` and tells systemd READY=1 once it has
declared all it subscribes and publishes (bus.service.Service.ready) and WATCHDOG=1 with every Health after;
`WatchdogSec` is 10 Health periods, the registry's rule for a topic that is no longer alive, so a service
whose health loop stopped is killed and, with `restart: on-failure|always`, restarted. Others are
`Type=simple`. Each unit runs as its own dynamic user (DynamicUser=, with StateDirectory= and CacheDirectory=
of its own), has MemoryMax=, CPUQuota= and TasksMax= (LIMITS), and is part of `ambguard-<topology>.target`.
`after:` on the same host becomes After= and Wants= (a failed recorder does not keep daq from feeding the
monitor); on another host it is a comment: the bus orders that, not systemd.

compose: the same commands, limits and restart policy, one container each.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import yaml

from ambguard.topology import _REF, LOCAL_HOSTS, Service, Topology, TopologyError, load_topology
from bus import registry

FORMATS = ("systemd", "compose")
ROUTER_COMMAND = "router"
# Commands that run a bus.service.Service: they speak the notify protocol (READY=1, WATCHDOG=1).
NOTIFYING = frozenset({"rig", "daq", "monitor", "record", "view", "relevitate"})
WATCHDOG_S = round(registry.Liveness.ALIVE_PERIODS / registry.HEALTH_RATE_HZ)  # 10 missed Health periods
RESTART_SEC_S = 2
START_LIMIT_BURST = 5          # restarts within START_LIMIT_INTERVAL_S, then systemd gives up (the unit fails)
START_LIMIT_INTERVAL_S = 300
# A recorder fed at 2x real time grew 1.65 MB per minute of data with glibc's default arenas and 0.32 with 2
# (python -m bench.soak_memory --only record-bus --minutes 10 --pace 2): the growth was native, not Python's.
MALLOC_ARENAS = 2
STATE = "/var/lib/ambguard"    # a container's state folder (a volume); a unit's is %S/ambguard/<service>


@dataclass(frozen=True)
class Limits:
    memory_max: str      # systemd MemoryMax= (K, M, G suffixes)
    cpu_percent: int     # CPUQuota=, % of one core
    tasks_max: int       # TasksMax= (threads count: Zenoh's runtime, numba, the worker threads)


# Per command. `ambguard fleet soak --rigs "2 4" --minutes 2` (one rig per daq/monitor/rig at 1x) measured RSS
# of at most: daq 183 MB, monitor 363 MB, rig 328 MB, the recorder 242 MB with 2 rigs and 348 MB with 4, the view
# 317 MB and growing ~20-30 MB/min; threads 14-26 per process. Memory is about three times that (the view's
# twice its 10-minute growth), CPU what one rig at 1x used (daq, monitor, rig 3-9 % of a core each) with room
# for a burst, tasks a few times the threads (numpy's thread pool grows with the host's cores).
LIMITS: dict[str, Limits] = {
    "rig": Limits("1G", 100, 128),
    "daq": Limits("512M", 50, 128),
    "monitor": Limits("1G", 50, 128),
    "record": Limits("1G", 100, 128),
    "view": Limits("2G", 100, 256),
    "relevitate": Limits("1G", 50, 128),
    ROUTER_COMMAND: Limits("512M", 100, 256),
}
DEFAULT_LIMITS = Limits("1G", 100, 128)


@dataclass(frozen=True)
class Site:
    """Where things are on the target hosts."""

    exec_path: str = "/opt/ambguard/bin/ambguard"
    etc: str = "/etc/ambguard"               # holds rigs/ and zenoh/ (a copy of deploy/zenoh/ with its certs/)
    rig: str | None = None                   # the rig file on the hosts; default <etc>/rigs/<rig_id>.yaml
    rig_id: str = "paper-rig"
    router: str = "tls/amb-router:7447"      # the router's endpoint, as a name in its certificate
    image: str = "ambguard:0.1.0"

    @property
    def rig_path(self) -> str:
        return self.rig or f"{self.etc}/rigs/{self.rig_id}.yaml"

    @property
    def zenoh_dir(self) -> str:
        return f"{self.etc}/zenoh"

    @property
    def router_port(self) -> str:
        m = re.search(r":(\d+)$", self.router)
        return m.group(1) if m else "7447"


def unit_name(topo: Topology, service: str) -> str:
    return f"ambguard-{topo.name}-{service}.service"


def target_name(topo: Topology) -> str:
    return f"ambguard-{topo.name}.target"


def selected(topo: Topology, host: str | None) -> list[str]:
    """The services placed on `host` (all with None), in start order."""
    names = [n for n in topo.order() if host is None or topo.services[n].host == host
             or (host in LOCAL_HOSTS and topo.services[n].host in LOCAL_HOSTS)]
    if not names:
        hosts = sorted({s.host for s in topo.services.values()})
        raise TopologyError(topo.source_file, "services", f"no service is placed on host {host!r} (hosts: {', '.join(hosts)})")
    return names


def _identity(topo: Topology, name: str) -> str:
    """The stanza's identity: one of the grant table's, or in a fleet `<rig id>.<role>` for a per-rig role
    (its client config `<etc>/zenoh/clients/<identity>.json5` from `ambguard router generate --rigs`)."""
    from ambguard.router import IDENTITIES, PER_RIG, ROUTER, split_identity

    spec = topo.services[name]
    want = ROUTER if spec.command == ROUTER_COMMAND else None
    ident = spec.identity
    known = ", ".join(i for i in IDENTITIES if (i == ROUTER) == (want == ROUTER))
    if want is None:
        known += f"; in a fleet <rig id>.<role> for {', '.join(PER_RIG)}"
    if ident is None:
        raise TopologyError(topo.source_file, f"services.{name}.identity",
                            f"a unit needs an identity, the client config and certificate it connects with (one of {known})")
    try:
        split_identity(ident)
        known_ident = True
    except ValueError:
        known_ident = False
    if not known_ident or (ident == ROUTER) != (want == ROUTER):
        raise TopologyError(topo.source_file, f"services.{name}.identity",
                            f"{ident!r} is not an identity of the router's grant table for a "
                            f"{'router' if want else 'client'} (identities: {known})")
    return ident


# -- argv ----------------------------------------------------------------------------------------------------

_SPEC = "\x00"  # marks a systemd specifier inside a value (%S, %C, %d); escaped text never contains it


def _values(topo: Topology, site: Site, name: str, target: str, overrides: Mapping[str, str]) -> dict[str, str]:
    unknown = sorted(set(overrides) - set(topo.variables))
    if unknown:
        raise TopologyError(topo.source_file, f"variables.{unknown[0]}",
                            f"not a variable of this topology (variables: {', '.join(topo.variables) or 'none'})")
    values = {k: str(v) for k, v in topo.variables.items()}
    values.update(overrides)
    out = f"{_SPEC}S/ambguard/{name}" if target == "systemd" else STATE
    values.update({"rig": site.rig_path, "rig_id": site.rig_id, "port": site.router_port, "out": out})
    values["rig_id"] = service_rig_id(topo, name, site, values)
    return values


def service_rig_id(topo: Topology, name: str, site: Site, values: Mapping[str, str] | None = None) -> str:
    """The rig id a service serves: its stanza's `rig_id` (variables filled in), else the site's."""
    from ambguard.topology import substitute

    rid = topo.services[name].rig_id
    if rid is None:
        return site.rig_id
    if values is None:
        values = {**{k: str(v) for k, v in topo.variables.items()}, "rig_id": site.rig_id}
    return substitute(rid, values)


def _fill(text: str, values: Mapping[str, str], escape) -> str:
    """`${name}` -> values[name] and `$$` -> `$`, with `escape` applied to every character that came from the file
    or a value, so that systemd or compose takes them literally (a `_SPEC` marker in a value survives)."""
    out, pos = [], 0
    for m in _REF.finditer(text):
        out.append(escape(text[pos:m.start()]))
        out.append(escape("$") if m.group(1) is None else escape(values[m.group(1)]))
        pos = m.end()
    out.append(escape(text[pos:]))
    return "".join(out)


def _bus_args(topo: Topology, site: Site, name: str, target: str) -> tuple[list[str], tuple[str, str] | None]:
    """The plant's bus arguments of a service and the private key it needs (credential name, file on the host)."""
    spec = topo.services[name]
    ident = _identity(topo, name)
    z = site.zenoh_dir
    key_file = f"{ident}-key.pem"
    key_at = f"{_SPEC}d/{key_file}" if target == "systemd" else f"/run/secrets/{key_file}"
    if spec.command == ROUTER_COMMAND:
        args = ["--zenoh-config", f"{z}/router.json5",
                "--zenoh-cfg", f'transport/link/tls/listen_private_key:"{key_at}"']
    else:
        args = ["--zenoh-config", f"{z}/clients/{ident}.json5",
                "--zenoh-cfg", f'connect/endpoints:["{site.router}"]',
                "--zenoh-cfg", f'transport/link/tls/connect_private_key:"{key_at}"']
    return args, (key_file, f"{z}/certs/{key_file}")


def _systemd_escape(text: str) -> str:
    return text.replace("%", "%%").replace("$", "$$")


def _compose_escape(text: str) -> str:
    return text.replace("$", "$$")


def _systemd_quote(arg: str) -> str:
    """One ExecStart= word: bare if plain, else double-quoted with \\ and \" escaped (systemd.service(5))."""
    if arg and not re.search(r"[\s\"'\\;]", arg):
        return arg
    return '"' + arg.replace("\\", "\\\\").replace('"', '\\"') + '"'


def service_argv(topo: Topology, name: str, site: Site, target: str, overrides: Mapping[str, str] = {}) -> list[str]:
    """`ambguard <command> <args> <bus args>` for `target` ("systemd": escaped for ExecStart, specifiers kept;
    "compose": escaped for compose's interpolation)."""
    spec = topo.services[name]
    values = _values(topo, site, name, target, overrides)
    escape = _systemd_escape if target == "systemd" else _compose_escape
    bus, _ = _bus_args(topo, site, name, target)
    argv = [spec.command, *(_fill(a, values, escape) for a in spec.args), *(escape(a) for a in bus)]
    return [a.replace(_SPEC, "%") for a in argv]


# -- systemd -------------------------------------------------------------------------------------------------


def _header(topo: Topology, how: str) -> str:
    return (f"# Generated by `ambguard units` from topology {topo.name} ({Path(topo.source_file).name}): do not edit;\n"
            f"# regenerate with `{how}`.\n")


def _restart(spec: Service) -> str:
    return {"never": "no", "on-failure": "on-failure", "always": "always"}[spec.restart]


def _help(command: str) -> str:
    from ambguard.cli import COMMANDS

    return COMMANDS[command][1] if command in COMMANDS else command


def systemd_unit(topo: Topology, name: str, site: Site, names_here: list[str], how: str,
                 overrides: Mapping[str, str] = {}) -> str:
    spec = topo.services[name]
    ident = _identity(topo, name)
    limits = LIMITS.get(spec.command, DEFAULT_LIMITS)
    argv = service_argv(topo, name, site, "systemd", overrides)
    _, (cred, cred_file) = _bus_args(topo, site, name, "systemd")
    local_after = [unit_name(topo, d) for d in spec.after if d in names_here]
    remote_after = [f"{d} (on {topo.services[d].host})" for d in spec.after if d not in names_here]
    notify = spec.command in NOTIFYING
    lines = [_header(topo, how).rstrip("\n"), "[Unit]",
             f"Description=ambguard {topo.name}: {name} ({_help(spec.command)})",
             f"PartOf={target_name(topo)}",
             "After=" + " ".join(["network-online.target", *local_after]),
             "Wants=" + " ".join(["network-online.target", *local_after])]
    if remote_after:
        lines.append(f"# After {', '.join(remote_after)}: another host's service, ordered by the bus, not by systemd.")
    lines += [f"StartLimitIntervalSec={START_LIMIT_INTERVAL_S}", f"StartLimitBurst={START_LIMIT_BURST}", "", "[Service]"]
    if notify:
        lines += ["# READY=1 once all it subscribes and publishes is declared, WATCHDOG=1 with each Health (bus.service).",
                  "Type=notify", "NotifyAccess=main", f"WatchdogSec={WATCHDOG_S}s"]
    else:
        lines += ["Type=simple"]
    lines += [f"TimeoutStartSec={spec.ready.timeout_s:g}s", f"TimeoutStopSec={spec.stop_timeout_s:g}s",
              f"KillSignal={spec.stop_signal}", f"Restart={_restart(spec)}", f"RestartSec={RESTART_SEC_S}s",
              "ExecStart=" + " ".join(_systemd_quote(a) for a in [site.exec_path, *argv]),
              "Environment=PYTHONUNBUFFERED=1", f"Environment=NUMBA_CACHE_DIR=%C/ambguard/{name}",
              f"# glibc's per-thread malloc arenas hold freed native memory (Zenoh's threads): {MALLOC_ARENAS}.",
              f"Environment=MALLOC_ARENA_MAX={MALLOC_ARENAS}",
              f"# Its own user; only it reads its key ({ident}'s), handed over by systemd in %d.",
              "DynamicUser=yes", f"StateDirectory=ambguard/{name}", f"CacheDirectory=ambguard/{name}",
              f"WorkingDirectory=%S/ambguard/{name}", f"LoadCredential={cred}:{cred_file}",
              f"MemoryMax={limits.memory_max}", f"CPUQuota={limits.cpu_percent}%", f"TasksMax={limits.tasks_max}",
              *([f"Nice={spec.nice}"] if spec.nice else []),
              "NoNewPrivileges=yes", "ProtectSystem=strict", "ProtectHome=yes", "PrivateTmp=yes", "PrivateDevices=yes",
              "ProtectKernelTunables=yes", "ProtectKernelModules=yes", "ProtectControlGroups=yes",
              "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6", "LockPersonality=yes", "UMask=0027",
              "", "[Install]", f"WantedBy={target_name(topo)}", ""]
    return "\n".join(lines)


def systemd_target(topo: Topology, names_here: list[str], host: str | None, how: str) -> str:
    where = f"on {host}" if host else "of the topology"
    units = " ".join(unit_name(topo, n) for n in names_here)
    return "\n".join([_header(topo, how).rstrip("\n"), "[Unit]",
                      f"Description=ambguard {topo.name}: every service {where}", f"Wants={units}",
                      "After=network-online.target", "", "[Install]", "WantedBy=multi-user.target", ""])


# -- compose -------------------------------------------------------------------------------------------------


# Linux's CFS weight of a task per niceness 0..19 (sched_prio_to_weight in kernel/sched/core.c); 1024, the
# weight of nice 0, is also a container's default cpu_shares.
NICE_WEIGHTS = (1024, 820, 655, 526, 423, 335, 272, 215, 172, 137, 110, 87, 70, 56, 45, 36, 29, 23, 18, 15)


def cpu_shares(nice: int) -> int:
    """A container's CPU weight that its processes would have at this niceness against others at 0."""
    return NICE_WEIGHTS[nice]


def compose_file(topo: Topology, names_here: list[str], site: Site, how: str, overrides: Mapping[str, str] = {}) -> str:
    services: dict = {}
    secrets: dict = {}
    volumes: dict = {}
    for name in names_here:
        spec = topo.services[name]
        limits = LIMITS.get(spec.command, DEFAULT_LIMITS)
        argv = service_argv(topo, name, site, "compose", overrides)
        _, (cred, cred_file) = _bus_args(topo, site, name, "compose")
        secrets[cred] = {"file": cred_file}
        volumes[f"{name}-state"] = {}
        svc: dict = {"image": site.image, "command": argv,
                     "restart": {"never": "no", "on-failure": "on-failure", "always": "always"}[spec.restart]}
        deps = {d: {"condition": "service_started"} for d in spec.after if d in names_here}
        if deps:
            svc["depends_on"] = deps
        svc |= {"user": "ambguard", "read_only": True, "tmpfs": ["/tmp"],
                "environment": {"PYTHONUNBUFFERED": "1", "NUMBA_CACHE_DIR": f"{STATE}/numba",
                                "MALLOC_ARENA_MAX": str(MALLOC_ARENAS)},
                "volumes": [f"{site.etc}:{site.etc}:ro", f"{name}-state:{STATE}"],
                "secrets": [{"source": cred, "target": cred, "mode": 0o400}],
                "mem_limit": limits.memory_max.lower(), "cpus": round(limits.cpu_percent / 100, 2),
                "pids_limit": limits.tasks_max, "stop_signal": spec.stop_signal,
                "stop_grace_period": f"{spec.stop_timeout_s:g}s"}
        if spec.nice:
            svc["cpu_shares"] = cpu_shares(spec.nice)
        if spec.command in NOTIFYING:
            rig_id = _values(topo, site, name, "compose", overrides)["rig_id"]
            token = spec.ready.token or name
            bus, _ = _bus_args(topo, site, name, "compose")
            svc["healthcheck"] = {
                # its last Health, asked on the bus (the router must grant the identity that query)
                "test": ["CMD", "ambguard", "ask", f"ambguard/{rig_id}/health/{token}/stats", "--timeout-s", "5",
                         *(_compose_escape(a) for a in bus)],
                "interval": "30s", "timeout": "10s", "start_period": f"{spec.ready.timeout_s:g}s", "retries": 3}
        services[name] = svc
    doc = {"name": f"ambguard-{topo.name}", "services": services, "volumes": volumes, "secrets": secrets}
    return _header(topo, how) + yaml.safe_dump(doc, sort_keys=False, width=120, default_flow_style=False)


# -- files ---------------------------------------------------------------------------------------------------


def generate(topo: Topology, fmt: str = "systemd", host: str | None = None, site: Site = Site(),
             overrides: Mapping[str, str] = {}, how: str | None = None) -> dict[str, str]:
    """File name -> text of every file the topology's services on `host` (all with None) need (pure)."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r} (formats: {', '.join(FORMATS)})")
    names = selected(topo, host)
    how = how or f"ambguard units {topo.source_file}" + (f" --host {host}" if host else "")
    if fmt == "compose":
        return {f"{topo.name}.compose.yaml": compose_file(topo, names, site, how, overrides)}
    files = {unit_name(topo, n): systemd_unit(topo, n, site, names, how, overrides) for n in names}
    files[target_name(topo)] = systemd_target(topo, names, host, how)
    return files


def stale(files: Mapping[str, str], out: Path, topo: Topology, fmt: str) -> list[str]:
    """What differs in `out`: files missing or changed, and generated files of this topology no longer wanted."""
    out = Path(out)
    bad = [n for n, text in files.items() if not (out / n).exists() or (out / n).read_text(encoding="utf-8") != text]
    pattern = f"ambguard-{topo.name}-*.service" if fmt == "systemd" else f"{topo.name}.compose.yaml"
    bad += sorted(p.name for p in out.glob(pattern) if p.name not in files)
    return bad


def command_line(args: argparse.Namespace) -> str:
    """The command that generates these files, as typed (the options left at their defaults omitted)."""
    import shlex

    d = Site()
    parts = ["ambguard", "units", args.topology]
    if args.format != "systemd":
        parts += ["-f", args.format]
    if args.host:
        parts += ["--host", args.host]
    for opt, value, default in (("--exec", args.exec_path, d.exec_path), ("--etc", args.etc, d.etc),
                                ("--rig", args.rig, None), ("--rig-id", args.rig_id, d.rig_id),
                                ("--router", args.router, d.router), ("--image", args.image, d.image)):
        if value != default:
            parts += [opt, value]
    for item in args.variables:
        parts += ["--set", item]
    parts += ["-o", args.out]
    return " ".join(shlex.quote(p) for p in parts)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("topology", metavar="TOPOLOGY", help="topology file (e.g. deploy/topology/plant.yaml)")
    parser.add_argument("-o", "--out", metavar="DIR", required=True, help="folder to write the files into")
    parser.add_argument("-f", "--format", choices=FORMATS, default="systemd",
                        help="systemd: a unit per service and a target; compose: one compose file (default systemd)")
    parser.add_argument("--host", default=None, help="only the services placed on this host (default: all)")
    d = Site()
    parser.add_argument("--exec", dest="exec_path", default=d.exec_path, help=f"the ambguard executable (default {d.exec_path})")
    parser.add_argument("--etc", default=d.etc, help=f"configuration folder on the hosts: rigs/, zenoh/ (default {d.etc})")
    parser.add_argument("--rig", default=None, help="the rig file on the hosts (default <etc>/rigs/<rig id>.yaml)")
    parser.add_argument("--rig-id", default=d.rig_id, help=f"the rig id for ${{rig_id}} (default {d.rig_id})")
    parser.add_argument("--router", default=d.router, help=f"the router's endpoint (default {d.router})")
    parser.add_argument("--image", default=d.image, help=f"compose: the container image (default {d.image})")
    parser.add_argument("--set", dest="variables", action="append", default=[], metavar="NAME=VALUE",
                        help="override a variable of the topology (repeatable)")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file in DIR differs")


def run(args: argparse.Namespace) -> int:
    from bus import keys

    overrides = {}
    for item in args.variables:
        k, sep, v = item.partition("=")
        if not sep or not k:
            print(f"ambguard units: --set expects NAME=VALUE, got {item!r}", file=sys.stderr)
            return 2
        overrides[k] = v
    try:
        keys.validate_name(args.rig_id)
    except ValueError as e:
        print(f"ambguard units: --rig-id: {e}", file=sys.stderr)
        return 2
    topo = load_topology(args.topology)
    site = Site(exec_path=args.exec_path, etc=args.etc.rstrip("/") or "/", rig=args.rig, rig_id=args.rig_id,
                router=args.router, image=args.image)
    files = generate(topo, args.format, args.host, site, overrides, how=command_line(args))
    out = Path(args.out)
    if args.check:
        bad = stale(files, out, topo, args.format)
        for name in bad:
            print(f"ambguard units --check: {out / name} differs from what {args.topology} generates", file=sys.stderr)
        return 1 if bad else 0
    out.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (out / name).write_text(text, encoding="utf-8")
        print(f"wrote {out / name}")
    return 0
