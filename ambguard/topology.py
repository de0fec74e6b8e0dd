"""Topology files (the services of a run in one YAML file, validated) and the launcher that starts them in
dependency order on one loopback Zenoh endpoint (its own router session; the services connect as clients),
side by side where nothing orders them, waits for each to be ready on the bus, and stops them.

A topology names each service's `ambguard` subcommand and arguments, what it must show on the bus before
it counts as ready, the services it starts after, and (for the service units of a deployment) its restart
policy, host and identity. `${name}` in an argument is replaced at launch: the built-ins rig, rig_id, port
and out, or a variable of the file's `variables:` (defaults a caller may override); `$$` is a literal `$`.
Top-level keys starting with `x-` are ignored: a place for YAML anchors that stanzas merge (`<<: *name`).

    topo = load_topology()                                   # the packaged demo topology
    with Launch(topo, out=Path("demo-out"), variables={"duration_s": 3}) as run:
        run.wait_exit("rig", timeout_s=120)                  # every service ready on the bus by here
    run.returncodes                                          # stopped in reverse order on exit

Readiness, each observed on the bus:
- always: the service's liveliness token `ambguard/<rig_id>/health/<token>` is present, and its Health on
  `ambguard/<rig_id>/health/<token>/stats` says RUNNING. A service says RUNNING only once everything it
  subscribes and publishes is declared (bus.service.Service.ready), and that Health follows those
  declarations on the same session, so the router has the routes when the launcher sees it: unlike the
  matching status of a subscription, no other service can fake it, and services start side by side;
- health_counters: that Health carries these counters;
- publishes: a message on the topic's key whose header names the service (the token) as producer.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
import typing
from collections.abc import Callable, Hashable, Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError

from bus import keys, registry
from rigconfig import ConfigError, load_rig

SCHEMA_VERSION = 1
BUILTIN_VARIABLES = ("rig", "rig_id", "port", "out")
LOCAL_HOSTS = ("localhost", "127.0.0.1")
LOG_TAIL_LINES = 20
DEFAULT_SERVICE_ARGS = ["--zenoh-cfg", 'mode:"client"', "--zenoh-cfg", 'connect/endpoints:["tcp/127.0.0.1:${port}"]',
                        "--zenoh-cfg", "listen/endpoints:[]"]

_VAR_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_REF = re.compile(r"\$(?:\$|\{([^{}]*)\})")
_HOST = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")


def _niced(nice: int):
    """Popen's preexec_fn for a service of this niceness (None for 0: nothing to run in the child)."""
    return (lambda: os.nice(nice)) if nice else None


class TopologyError(ConfigError):
    """A topology file that is unreadable, malformed or inconsistent; the message names file and dotted key."""


class LaunchError(RuntimeError):
    """A service that did not start, become ready or stop; names the service and shows the tail of its log."""

    def __init__(self, service: str, problem: str, log_path: Path | None = None):
        self.service = service
        self.problem = problem
        self.log_path = log_path
        self.tail = log_tail(log_path) if log_path is not None else []
        text = f"service {service!r} {problem}"
        if log_path is not None:
            text += (f"; last lines of {log_path}:\n" + "\n".join(f"    {line}" for line in self.tail)
                     if self.tail else f"; its log {log_path} is empty")
        super().__init__(text)


# --------------------------------------------------------------------------------------------
# Schema. Strict: a list is a list, a string a string; unknown keys are errors.

_STRICT = ConfigDict(strict=True, extra="forbid", frozen=True)
PositiveSeconds = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class Ready(BaseModel):
    """What the service shows on the bus before it counts as ready (every listed condition must hold)."""

    model_config = _STRICT
    token: str | None = None              # bus service name of its liveliness token and Health; default: the stanza name
    health_counters: list[str] = []       # its RUNNING Health carries these counters
    publishes: str | None = None          # registry topic the service publishes on (header.producer = token)
    timeout_s: PositiveSeconds = 60.0


class Service(BaseModel):
    """One process of the run: `ambguard <command> <args...>` plus the bus arguments of the topology."""

    model_config = _STRICT
    command: str                          # an `ambguard` subcommand
    args: list[str] = []
    after: list[str] = []                 # stanzas that must be ready before this one starts
    rig_id: str | None = None             # the rig id it serves (default: the rig file's); may use ${...}
    ready: Ready = Ready()
    stop_signal: Literal["SIGTERM", "SIGINT"] = "SIGTERM"
    stop_timeout_s: PositiveSeconds = 20.0  # then SIGKILL
    # For the service units of a deployment; the launcher starts local services only and never restarts.
    restart: Literal["never", "on-failure", "always"] = "never"
    # CPU niceness, 0 (the default) to 19: a service that can wait (a dashboard) yields the cores to the
    # monitoring chain when the machine is loaded. The launcher starts it so; units get Nice= (compose: the
    # same CPU weight as cpu_shares).
    nice: int = Field(0, ge=0, le=19)
    host: str = "localhost"
    identity: str | None = None           # Zenoh identity (ACL subject: TLS common name or user)


class Bus(BaseModel):
    model_config = _STRICT
    # Appended to every service's arguments: how it reaches the others. The launcher's own session is a
    # Zenoh router listening on tcp/127.0.0.1:${port} (scouting off) and the services are its clients, as
    # in a plant (deploy/zenoh/service-client.json5). Peers that meet through one listener link up with
    # each other by gossip only after they open, so a rig that publishes at once loses its first blocks
    # to a sink it has not met yet: a fresh peer's first of 50 puts missed a peer already subscribed in
    # 6 of 12 trials; a client's, through the router, in none of 42.
    service_args: list[str] = DEFAULT_SERVICE_ARGS


class Topology(BaseModel):
    model_config = _STRICT
    schema_version: int
    name: str
    description: str = ""
    variables: dict[str, str | int | float] = {}
    bus: Bus = Bus()
    services: dict[str, Service]
    _source_file: str = PrivateAttr(default="<memory>")

    @property
    def source_file(self) -> str:
        return self._source_file

    def order(self) -> list[str]:
        """Start order: each service after its `after:` services, otherwise in file order."""
        return start_order(self)


def json_schema() -> dict:
    """JSON Schema of a topology file (for editors)."""
    return Topology.model_json_schema()


# --------------------------------------------------------------------------------------------
# Loading and validation.


class _Loader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys (a second `daq:` stanza would silently replace the first)."""


def _mapping(loader: _Loader, node: yaml.MappingNode) -> dict:
    seen = set()
    for k_node, _ in node.value:
        if k_node.tag == "tag:yaml.org,2002:merge":
            continue  # `<<: *defaults` then a key of its own overrides the merged one, as YAML means
        k = loader.construct_object(k_node, deep=True)
        where = f"line {k_node.start_mark.line + 1}"
        if not isinstance(k, Hashable):
            raise TopologyError(loader.name, where, f"a key must be a name, got {k!r}")
        if k in seen:
            raise TopologyError(loader.name, where, f"duplicate key {k!r}")
        seen.add(k)
    return loader.construct_mapping(node, deep=True)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def _dotted(loc: Iterable) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "<top>"


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The model class a pydantic error location points into (for the list of allowed keys)."""
    tp: typing.Any = Topology
    for part in loc:
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            if part not in tp.model_fields:
                return None
            tp = tp.model_fields[part].annotation
        elif typing.get_origin(tp) in (dict, list):
            tp = typing.get_args(tp)[-1]
        else:
            return None
    return tp if isinstance(tp, type) and issubclass(tp, BaseModel) else None


def _problem(err: dict) -> tuple[str, str]:
    loc = tuple(err["loc"])
    if err["type"] == "extra_forbidden":
        model = _model_at(loc[:-1])
        allowed = ", ".join(model.model_fields) if model else "?"
        return _dotted(loc), f"unknown key (allowed: {allowed})"
    if err["type"] == "missing":
        return _dotted(loc), "missing key"
    if len(loc) == 3 and loc[0] == "variables" and loc[2] in ("str", "int", "float"):  # the union's members
        return _dotted(loc[:-1]), f"expected a string or a number, got {type(err['input']).__name__} {err['input']!r}"
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "literal_error" and err["input"] is False:
        msg += " (YAML reads a bare no/off as false: write 'never')"
    return _dotted(loc), f"{msg}, got {err['input']!r}"


def parse_topology(text: str, file: str | Path | None = None) -> Topology:
    name = str(file) if file is not None else "<memory>"
    try:
        data = yaml.load(text, Loader=_loader_for(name))  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1} column {mark.column + 1}" if mark else "<yaml>"
        raise TopologyError(name, where, f"not valid YAML: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(data, dict):
        raise TopologyError(name, "<top>", f"expected a mapping, got {type(data).__name__}")
    # Top-level keys starting with "x-" hold YAML anchors for stanzas to share (`<<: *python_service`).
    data = {k: v for k, v in data.items() if not (isinstance(k, str) and k.startswith("x-"))}
    try:
        topo = Topology.model_validate(data)
    except ValidationError as exc:
        problems: dict[str, str] = {}
        for e in exc.errors():
            problems.setdefault(*_problem(e))  # a union member's errors share one key
        key, problem = next(iter(problems.items()))
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise TopologyError(name, key, problem + more) from None
    topo._source_file = name
    _check(topo, name)
    return topo


def _loader_for(name: str):
    class Named(_Loader):
        def __init__(self, stream):
            super().__init__(stream)
            self.name = name
    return Named


def load_topology(path: str | Path | None = None) -> Topology:
    """Load and validate a topology file; None loads the packaged demo topology."""
    if path is None:
        return packaged_topology("demo")
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise TopologyError(p, "<file>", f"cannot read: {exc.strerror or exc}") from None
    return parse_topology(text, p)


def packaged_topology(name: str) -> Topology:
    ref = resources.files("ambguard") / "topologies" / f"{name}.yaml"
    return parse_topology(ref.read_text(encoding="utf-8"), f"{name}.yaml (packaged)")


def _check(topo: Topology, file: str) -> None:
    """What the schema alone cannot say: names, references, the dependency graph, the variables."""
    def err(key: str, problem: str):
        return TopologyError(file, key, problem)

    if topo.schema_version != SCHEMA_VERSION:
        raise err("schema_version", f"unsupported version {topo.schema_version} (this build reads {SCHEMA_VERSION})")
    if not topo.services:
        raise err("services", "at least one service is required")
    from ambguard.cli import COMMANDS

    commands = [c for c in COMMANDS if c != "demo"]
    topics = sorted(registry.TOPICS)
    for var in topo.variables:
        if not _VAR_NAME.fullmatch(var):
            raise err(f"variables.{var}", "a variable name is letters, digits and '_', not starting with a digit")
        if var in BUILTIN_VARIABLES:
            raise err(f"variables.{var}", f"{var!r} is set by the launcher ({', '.join(BUILTIN_VARIABLES)})")
        value = topo.variables[var]
        if isinstance(value, float) and not math.isfinite(value):
            raise err(f"variables.{var}", f"must be finite, got {value!r}")
    known_vars = set(BUILTIN_VARIABLES) | set(topo.variables)
    for i, arg in enumerate(topo.bus.service_args):
        _check_refs(arg, known_vars, file, f"bus.service_args[{i}]")
    tokens: dict[tuple[str, str], str] = {}
    for name, svc in topo.services.items():
        at = f"services.{name}"
        try:
            keys.validate_name(name, "service name")
        except ValueError as e:
            raise err(at, str(e)) from None
        if svc.command not in commands:
            raise err(f"{at}.command", f"unknown ambguard subcommand {svc.command!r} (known: {', '.join(commands)})")
        for i, arg in enumerate(svc.args):
            _check_refs(arg, known_vars, file, f"{at}.args[{i}]")
        if svc.rig_id is not None:
            _check_refs(svc.rig_id, known_vars, file, f"{at}.rig_id")
            if "$" not in svc.rig_id:
                _name_or_error(svc.rig_id, "rig id", file, f"{at}.rig_id")
        for i, dep in enumerate(svc.after):
            if dep == name:
                raise err(f"{at}.after[{i}]", "a service cannot start after itself")
            if dep not in topo.services:
                raise err(f"{at}.after[{i}]", f"unknown service {dep!r} (services: {', '.join(topo.services)})")
            if dep in svc.after[:i]:
                raise err(f"{at}.after[{i}]", f"{dep!r} listed twice")
        token = svc.ready.token or name
        _name_or_error(token, "service name", file, f"{at}.ready.token")
        other = tokens.setdefault((svc.rig_id or "${rig_id}", token), name)
        if other != name:
            raise err(f"{at}.ready.token", f"token {token!r} is also {other}'s: readiness could not tell them apart")
        topic = svc.ready.publishes
        if topic is not None and topic not in registry.TOPICS:
            raise err(f"{at}.ready.publishes", f"unknown topic {topic!r} (topics: {', '.join(topics)})")
        for i, c in enumerate(svc.ready.health_counters):
            if not c:
                raise err(f"{at}.ready.health_counters[{i}]", "empty counter name")
        if not (svc.host in LOCAL_HOSTS or _HOST.fullmatch(svc.host)):
            raise err(f"{at}.host", f"not a host name: {svc.host!r}")
        if svc.identity is not None:
            _name_or_error(svc.identity, "identity", file, f"{at}.identity")
    cycle = _find_cycle(topo)
    if cycle:
        raise err(f"services.{cycle[0]}.after", "dependency cycle " + " -> ".join(cycle))


def _name_or_error(value: str, what: str, file: str, key: str) -> None:
    try:
        keys.validate_name(value, what)
    except ValueError as e:
        raise TopologyError(file, key, str(e)) from None


def _check_refs(text: str, known: set[str], file: str, key: str) -> None:
    for m in _REF.finditer(text):
        ref = m.group(1)
        if ref is None:
            continue  # $$
        if not _VAR_NAME.fullmatch(ref):
            raise TopologyError(file, key, f"bad variable reference ${{{ref}}}")
        if ref not in known:
            raise TopologyError(file, key, f"unknown variable ${{{ref}}} (known: {', '.join(sorted(known))})")
    if "${" in _REF.sub("", text):
        raise TopologyError(file, key, f"unclosed variable reference in {text!r}")


def _find_cycle(topo: Topology) -> list[str] | None:
    state: dict[str, int] = {}  # 1 on the path, 2 done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for d in topo.services[n].after:
            if state.get(d) == 1:
                return path[path.index(d):] + [d]
            if d not in state and (c := visit(d)):
                return c
        path.pop()
        state[n] = 2
        return None

    for n in topo.services:
        if n not in state and (c := visit(n)):
            return c
    return None


def start_order(topo: Topology) -> list[str]:
    """Each service after its dependencies; among those free to start, file order (the graph is acyclic)."""
    done: list[str] = []
    left = list(topo.services)
    while left:
        n = next(n for n in left if all(d in done for d in topo.services[n].after))
        done.append(n)
        left.remove(n)
    return done


def substitute(text: str, values: Mapping[str, str]) -> str:
    """`${name}` -> values[name], `$$` -> `$` (references were checked when the file was loaded)."""
    return _REF.sub(lambda m: "$" if m.group(1) is None else values[m.group(1)], text)


def launch_values(topo: Topology, builtins: Mapping[str, str], overrides: Mapping[str, object] = {}) -> dict[str, str]:
    """The variables of a launch: the file's defaults, the caller's overrides (declared names only), the built-ins."""
    unknown = sorted(set(overrides) - set(topo.variables))
    if unknown:
        allowed = ", ".join(topo.variables) or "none"
        raise TopologyError(topo.source_file, f"variables.{unknown[0]}",
                            f"not a variable of this topology (variables: {allowed}; built-in: {', '.join(BUILTIN_VARIABLES)})")
    for k, v in overrides.items():
        if isinstance(v, bool) or not isinstance(v, str | int | float) or (isinstance(v, float) and not math.isfinite(v)):
            raise TopologyError(topo.source_file, f"variables.{k}", f"expected a string or a finite number, got {v!r}")
    values = {k: str(v) for k, v in topo.variables.items()}
    values.update({k: str(v) for k, v in overrides.items()})
    values.update(builtins)
    return values


def packaged_rig_path() -> str:
    return str(resources.files("rigconfig") / "rigs" / "paper-rig.yaml")


def log_tail(path: Path | None, n: int = LOG_TAIL_LINES) -> list[str]:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 16_384))
            lines = f.read().decode("utf-8", "replace").splitlines()
    except (OSError, TypeError):
        return []
    return lines[-n:]


# --------------------------------------------------------------------------------------------
# The launcher.


@dataclass
class Running:
    name: str
    spec: Service
    argv: list[str]
    rig_id: str
    token: str
    log_path: Path
    proc: subprocess.Popen
    started_s: float = 0.0                # time.monotonic() when it was started
    ready_after_s: float | None = None
    signalled_s: float | None = None      # ... when it was sent its stop signal (or found gone)
    exited_s: float | None = None         # ... when its exit was seen


@dataclass
class _Probe:
    what: str
    ok: Callable[[], bool]
    close: Callable[[], None] = lambda: None


@dataclass
class _BusState:
    """What the launcher's session has seen: live tokens and the last Health of each (rig_id, service)."""

    tokens: set = field(default_factory=set)
    health: dict = field(default_factory=dict)
    changed: threading.Condition = field(default_factory=threading.Condition)


class Launch:
    """Start a topology's services (context manager: stopped on exit, in reverse dependency order)."""

    def __init__(self, topology: Topology, *, out: str | Path, rig: str | Path | None = None, port: int | None = None,
                 variables: Mapping[str, object] | None = None, log_dir: str | Path | None = None,
                 report: Callable[[str], None] | None = None, router_config: Mapping | None = None):
        """`router_config`: the launcher's own session's Zenoh config, a router listening on `port` (e.g.
        ambguard.router.router_config: access control, identities by usrpwd user), instead of the open
        router on loopback; the topology's bus arguments then say how each service authenticates."""
        from bus.session import free_port

        self.topology = topology
        self.router_config = router_config
        self.out = Path(out)
        self.rig_path = str(rig) if rig is not None else packaged_rig_path()
        self.rig = load_rig(self.rig_path)
        self.port = port or free_port()
        self.values = launch_values(topology, {"rig": self.rig_path, "rig_id": self.rig.rig_id,
                                               "port": str(self.port), "out": str(self.out)}, variables or {})
        self.log_dir = Path(log_dir) if log_dir is not None else self.out
        self.report = report or (lambda _line: None)
        self.services: dict[str, Running] = {}
        self.returncodes: dict[str, int] = {}
        self.killed: list[str] = []
        self.session = None
        self._bus = _BusState()
        self._subs: list = []
        remote = [n for n, s in topology.services.items() if s.host not in LOCAL_HOSTS]
        if remote:
            raise LaunchError(remote[0], f"is placed on host {topology.services[remote[0]].host!r}; "
                                         "this launcher starts local services only")

    # -- context manager ------------------------------------------------------------------------
    def __enter__(self) -> Launch:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- start ----------------------------------------------------------------------------------
    def start(self) -> None:
        import zenoh

        from bus.session import apply_session_defaults, loopback_config, use_router_runtime

        self.out.mkdir(parents=True, exist_ok=True)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        if self.router_config is not None:
            conf = zenoh.Config.from_json5(json.dumps(self.router_config))
        else:
            conf = loopback_config(self.port)
            conf.insert_json5("mode", '"router"')  # see Bus: the services are its clients
        # Its egress queue per client holds 16 batches instead of 2 (bus.session.SESSION_DEFAULTS: about 1 MB,
        # a quarter second of the demo's raw and truth at pace 4): a sink that stalls for tens of milliseconds as
        # it starts writing (the recorder opening its file) would otherwise lose blocks to the DROP policy here.
        apply_session_defaults(conf)
        use_router_runtime()  # the services it starts get the clients' (bus.session.client_environment)
        try:
            self.session = zenoh.open(conf)
        except zenoh.ZError as e:
            raise LaunchError("launcher", f"cannot listen on tcp/127.0.0.1:{self.port}: {e}") from None
        try:
            live = self.session.liveliness()
            self._subs.append(live.declare_subscriber(f"{keys.ROOT}/*/health/*", self._on_token, history=True))
            self._subs.append(self.session.declare_subscriber(f"{keys.ROOT}/*/health/*/stats", self._on_health))
            self._start_all()
        except BaseException:
            self.stop()
            raise

    def _start_all(self) -> None:
        """Every service as soon as the services it starts after are ready: those free to start go
        side by side (their readiness is each one's own Health, which no sibling can fake)."""
        waiting: dict[str, tuple[Running, list[_Probe]]] = {}
        ready: set[str] = set()
        left = self.topology.order()
        try:
            while left or waiting:
                for name in [n for n in left if all(d in ready for d in self.topology.services[n].after)]:
                    left.remove(name)
                    waiting[name] = self._launch(name)
                for name, (run, probes) in list(waiting.items()):
                    if self._is_ready(run, probes):
                        del waiting[name]
                        for p in probes:
                            p.close()
                        ready.add(name)
                        self.report(f"{name} ready after {run.ready_after_s:.1f} s (log {run.log_path})")
                if waiting:
                    with self._bus.changed:  # woken by the bus callbacks; exits and timeouts are polled
                        self._bus.changed.wait(0.02)
        finally:
            for _run, probes in waiting.values():
                for p in probes:
                    p.close()

    def _launch(self, name: str) -> tuple[Running, list[_Probe]]:
        from bus.session import client_environment

        spec = self.topology.services[name]
        sub = lambda s: substitute(s, self.values)  # noqa: E731
        rig_id = sub(spec.rig_id) if spec.rig_id is not None else self.rig.rig_id
        try:
            keys.validate_name(rig_id)
        except ValueError as e:
            raise LaunchError(name, f"rig_id: {e}") from None
        token = spec.ready.token or name
        argv = [sys.executable, "-m", "ambguard.cli", spec.command, *map(sub, spec.args),
                *map(sub, self.topology.bus.service_args)]
        probes = self._probes(spec, rig_id, token)
        log_path = self.log_dir / f"{name}.log"
        try:
            with open(log_path, "wb") as log:  # the child keeps its own copy of the descriptor
                proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                        env={**client_environment(), "PYTHONUNBUFFERED": "1"},
                                        preexec_fn=_niced(spec.nice))
        except OSError as e:
            for p in probes:
                p.close()
            raise LaunchError(name, f"could not be started: {e}", log_path) from None
        run = Running(name, spec, argv, rig_id, token, log_path, proc, started_s=time.monotonic())
        self.services[name] = run
        return run, probes

    def _probes(self, spec: Service, rig_id: str, token: str) -> list[_Probe]:
        """Declared before the process starts, so nothing it does can be missed."""
        from bus import ambguard_pb2 as pb
        from bus import codec

        bus = self._bus
        r = spec.ready
        probes = [_Probe(f"liveliness token {keys.health_token(rig_id, token)}",
                         lambda: (rig_id, token) in bus.tokens)]

        def healthy() -> bool:
            h = bus.health.get((rig_id, token))
            return (h is not None and h.state == pb.SERVICE_STATE_RUNNING
                    and all(c in h.counters for c in r.health_counters))
        what = "its Health in state RUNNING (sent once all it subscribes and publishes is declared)" + (
            f" with counters {', '.join(r.health_counters)}" if r.health_counters else "")
        probes.append(_Probe(f"{what} on {keys.health_stats(rig_id, token)}", healthy))
        if r.publishes is not None:
            topic = registry.TOPICS[r.publishes]
            key = topic.key(rig_id)
            seen = threading.Event()

            def on_sample(sample) -> None:
                if seen.is_set():
                    return
                try:
                    msg = codec.decode(topic.msg_type, sample.payload.to_bytes(), rig_id=rig_id)
                except codec.DecodeError:
                    return
                if msg.header.producer == token:
                    seen.set()
                    with bus.changed:
                        bus.changed.notify_all()

            s = self.session.declare_subscriber(key, on_sample)
            probes.append(_Probe(f"a {topic.msg_type.__name__} from {token} on {key}", seen.is_set, s.undeclare))
        return probes

    def _is_ready(self, run: Running, probes: list[_Probe]) -> bool:
        pending = [p.what for p in probes if not p.ok()]
        if not pending:
            run.ready_after_s = time.monotonic() - run.started_s
            return True
        rc = run.proc.poll()
        if rc is not None:
            raise LaunchError(run.name, f"exited with status {rc} before it was ready (waiting for "
                                        f"{'; '.join(pending)})", run.log_path)
        timeout_s = run.spec.ready.timeout_s
        if time.monotonic() - run.started_s > timeout_s:
            raise LaunchError(run.name, f"was not ready within {timeout_s:g} s (waiting for {'; '.join(pending)})",
                              run.log_path)
        return False

    # -- bus callbacks (Zenoh threads: keep them short) -----------------------------------------
    def _on_token(self, sample) -> None:
        import zenoh

        parts = str(sample.key_expr).split("/")
        if len(parts) != 4:
            return
        ident = (parts[1], parts[3])
        with self._bus.changed:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._bus.tokens.discard(ident)
            else:
                self._bus.tokens.add(ident)
            self._bus.changed.notify_all()

    def _on_health(self, sample) -> None:
        from bus import ambguard_pb2 as pb
        from bus import codec

        parts = str(sample.key_expr).split("/")
        if len(parts) != 5:
            return
        try:
            msg = codec.decode(pb.Health, sample.payload.to_bytes(), rig_id=parts[1])
        except codec.DecodeError:
            return
        with self._bus.changed:
            self._bus.health[(parts[1], parts[3])] = msg
            self._bus.changed.notify_all()

    # -- while running --------------------------------------------------------------------------
    def _run(self, name: str) -> Running:
        if name not in self.services:
            raise KeyError(f"{name!r} is not a running service of topology {self.topology.name} "
                           f"(running: {', '.join(self.services) or 'none'})")
        return self.services[name]

    def log_path(self, name: str) -> Path:
        return self._run(name).log_path

    def tail(self, name: str, n: int = LOG_TAIL_LINES) -> str:
        return "\n".join(log_tail(self._run(name).log_path, n))

    def alive(self, name: str) -> bool:
        """Is the service's liveliness token on the bus?"""
        r = self._run(name)
        with self._bus.changed:
            return (r.rig_id, r.token) in self._bus.tokens

    def health(self, name: str):
        """The last Health message the service published (None before the first)."""
        r = self._run(name)
        with self._bus.changed:
            return self._bus.health.get((r.rig_id, r.token))

    def wait_health(self, name: str, predicate: Callable, timeout_s: float):
        """Until the service's last Health satisfies `predicate`; returns it, or raises LaunchError."""
        r = self._run(name)
        deadline = time.monotonic() + timeout_s
        with self._bus.changed:
            while True:
                h = self._bus.health.get((r.rig_id, r.token))
                if h is not None and predicate(h):
                    return h
                left = deadline - time.monotonic()
                if left <= 0:
                    last = "no Health yet" if h is None else f"last Health: counters {dict(h.counters)}"
                    raise LaunchError(name, f"did not reach the awaited state within {timeout_s:g} s ({last})",
                                      r.log_path)
                self._bus.changed.wait(min(left, 0.5))

    def wait_exit(self, name: str, timeout_s: float) -> int:
        """Until a service that ends by itself (a finite run) exits; its exit status."""
        r = self._run(name)
        try:
            return r.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise LaunchError(name, f"did not exit within {timeout_s:g} s", r.log_path) from None

    # -- stop -----------------------------------------------------------------------------------
    def stop(self) -> dict[str, int]:
        """Stop every service in reverse dependency order: a service gets its stop signal once every
        service that starts after it has exited, so what a downstream service has been sent arrives before
        it stops; services free to stop together are signalled together (SIGKILL after each one's stop
        timeout). Then close the launcher's session. Exit statuses by service; safe to call twice."""
        after = {n: set(self.topology.services[n].after) for n in self.services}
        left = [n for n in reversed(self.topology.order()) if n in self.services and n not in self.returncodes]
        while left:
            batch = [n for n in left if not any(n in after[m] for m in left)]
            deadlines = {}
            for n in batch:
                run = self.services[n]
                if run.proc.poll() is None:
                    run.proc.send_signal(getattr(signal, run.spec.stop_signal))
                run.signalled_s = time.monotonic()
                deadlines[n] = run.signalled_s + run.spec.stop_timeout_s
            for n in batch:
                run = self.services[n]
                try:
                    rc = run.proc.wait(max(0.0, deadlines[n] - time.monotonic()))
                except subprocess.TimeoutExpired:
                    run.proc.kill()
                    rc = run.proc.wait()
                    self.killed.append(run.name)
                    self.report(f"{run.name} did not stop within {run.spec.stop_timeout_s:g} s of "
                                f"{run.spec.stop_signal}: killed (log {run.log_path})")
                run.exited_s = time.monotonic()
                self.returncodes[n] = rc
                left.remove(n)
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # session already closed: nothing left to undeclare
                pass
        self._subs.clear()
        if self.session is not None:
            self.session.close()
            self.session = None
        return dict(self.returncodes)

    @property
    def failed(self) -> dict[str, int]:
        """Services that exited with a non-zero status (or were killed)."""
        return {n: rc for n, rc in self.returncodes.items() if rc != 0 or n in self.killed}

