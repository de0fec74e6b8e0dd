"""Zenoh session setup: the embedded loopback default, config files with KEY:VALUE overrides, and
publishers with the bus's delivery policy.

Default (no arguments): a *peer* listening on tcp/127.0.0.1 with multicast scouting off — no router,
nothing on the LAN, works in CI sandboxes. A plant deployment passes its identity's client config,
`--zenoh-config deploy/zenoh/clients/<identity>.json5` (mode "client", mTLS to the router, scouting
off; relative certificate paths are resolved against the config file's folder), and may override
single keys with `--zenoh-cfg 'connect/endpoints:["tls/amb-router:7447"]'` (value in JSON5).
A listener beyond loopback without TLS is logged as a warning when the session opens.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import logging
import os
import socket
from collections.abc import Iterable, Sequence
from pathlib import Path

import zenoh
from google.protobuf.message import Message

from bus import codec, registry

log = logging.getLogger("bus.session")
LOOPBACK = "127.0.0.1"
ZENOH_LOG_DEFAULT = "error"  # Zenoh's log level when RUST_LOG is unset
_zenoh_log_ready = False


def free_port() -> int:
    """A TCP port on loopback that is free right now (the OS picks; tests use one per session)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


# Transport settings every service's session gets unless its config file or a --zenoh-cfg says otherwise.
# Zenoh's transmit queue holds 2 batches per priority by default, and a batch leaves after at most 1 ms
# (batching time limit), so at a rig's block rate a batch holds one or two blocks: the queue is a few
# milliseconds of data. A process that is not scheduled for longer (two cores shared by the rig, daq, the
# recorder and the router) then drops what it publishes with congestion control DROP, or stalls a BLOCK
# publisher. 16 batches (Zenoh's largest) ride out such a stall; memory is allocated as used (lazy).
SESSION_DEFAULTS: dict[str, str] = {
    "transport/link/tx/queue/size/data": "16",
}

# The session overrides of a consumer that holds samples in deep rings and may fall behind (the recorder, the
# view): shared memory off. Zenoh's default puts every message above 3 kB (raw, truth, frames) into a 16 MB
# pool of the publisher's that subscribers on the same host read in place, each process confirming the buffers
# it holds from a watchdog thread. A consumer that falls behind holds thousands of them, and one not scheduled
# in time (a saturated machine: "Watchdog Confirmator: timer overrun") has them reclaimed and rewritten under
# it: the recorder of a saturated 10-rig fleet read payloads that did not parse and blocks from a minute
# before. Without shared memory its link carries the payloads, each the subscriber's own copy. Given before
# the command line's --zenoh-cfg, which may say otherwise.
HOLDING_CONSUMER_OVERRIDES = ("transport/shared_memory/enabled:false",)


# Zenoh's thread pools (its tokio runtimes), for every process that opens a session through this module: one
# thread for the reception tasks (rx) instead of Zenoh's two. A client has one link to the router, so a second rx
# thread only takes turns with the first, and on two cores shared by a fleet's dozens of processes each hand-over
# is a context switch (perf: a third of the router's samples were the kernel switching its rx/tx threads). Read by
# Zenoh when its first session opens, so it is set when this module is imported; a ZENOH_RUNTIME in the
# environment wins (Zenoh's syntax, e.g. '(rx: (worker_threads: 2))').
ZENOH_RUNTIME_DEFAULT = "(rx: (worker_threads: 1))"
# A router's: its accepted links are polled by Zenoh's acceptor thread (acc); their reception runs on that thread
# too instead of being handed to an rx thread per read (perf: rx 40 %, tx 31 %, acc 18 % of the launcher's router).
ZENOH_RUNTIME_ROUTER = "(rx: (handover: acc))"
_RUNTIME_GIVEN = os.environ.get("ZENOH_RUNTIME")  # the environment's own, which wins over both
os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME_DEFAULT)


def use_router_runtime() -> None:
    """Before a process opens its router session: Zenoh's runtime as ZENOH_RUNTIME_ROUTER (unless the environment
    gave one). Without effect once a session of this process has opened (Zenoh reads it once)."""
    if _RUNTIME_GIVEN is None:
        os.environ["ZENOH_RUNTIME"] = ZENOH_RUNTIME_ROUTER


def client_environment() -> dict[str, str]:
    """This process's environment for a service it starts: the clients' ZENOH_RUNTIME, whatever this one uses."""
    return {**os.environ, "ZENOH_RUNTIME": _RUNTIME_GIVEN or ZENOH_RUNTIME_DEFAULT}


def apply_session_defaults(conf: zenoh.Config) -> zenoh.Config:
    for key, value in SESSION_DEFAULTS.items():
        conf.insert_json5(key, value)
    return conf


def loopback_config(listen_port: int | None = None, connect_ports: Iterable[int] = ()) -> zenoh.Config:
    """A peer on loopback, multicast scouting off, with SESSION_DEFAULTS; listens on `listen_port`
    (0/None: OS-chosen) and connects to the peers listening on `connect_ports`."""
    conf = apply_session_defaults(zenoh.Config())
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/{LOOPBACK}:{listen_port or 0}"]))
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/{LOOPBACK}:{p}" for p in connect_ports]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def parse_override(item: str) -> tuple[str, str]:
    """'KEY:VALUE' -> (key, json5 value); the key is a Zenoh config path like `connect/endpoints`."""
    key, sep, value = item.partition(":")
    if not sep or not key.strip() or not value.strip():
        raise ValueError(f"--zenoh-cfg expects KEY:VALUE (value in JSON5), got {item!r}")
    return key.strip(), value.strip()


# Config keys that name files. In a config file a relative path is taken relative to that file, so that
# deploy/zenoh/clients/daq.json5 finds deploy/zenoh/certs/ from any working directory (Zenoh itself
# would read it relative to the process's). Overrides and absolute paths are used as given.
FILE_KEYS = tuple(f"transport/link/tls/{k}" for k in (
    "root_ca_certificate", "listen_certificate", "listen_private_key", "connect_certificate", "connect_private_key",
)) + ("transport/auth/usrpwd/dictionary_file", "transport/auth/pubkey/public_key_file",
      "transport/auth/pubkey/private_key_file", "transport/auth/pubkey/known_keys_file")


def _resolve_files(conf: zenoh.Config, base: Path) -> None:
    for key in FILE_KEYS:
        value = json.loads(conf.get_json(key))
        if isinstance(value, str) and value and not Path(value).is_absolute():
            conf.insert_json5(key, json.dumps(str((base / value).resolve())))


def make_config(config_file: str | None = None, overrides: Sequence[str] = ()) -> zenoh.Config:
    """The loopback default, or `config_file` (its relative file paths resolved against its folder);
    then each 'KEY:VALUE' override in order."""
    if config_file:
        try:
            conf = zenoh.Config.from_file(config_file)
        except Exception as e:  # ZError: say which file
            raise ValueError(f"--zenoh-config {config_file}: {e}") from None
        _resolve_files(conf, Path(config_file).resolve().parent)
    else:
        conf = loopback_config()
    for item in overrides:
        key, value = parse_override(item)
        try:
            conf.insert_json5(key, value)
        except Exception as e:  # zenoh raises ZError; say which override was wrong
            raise ValueError(f"--zenoh-cfg {item!r}: {e}") from None
    return conf


_SECURE_PROTOCOLS = frozenset({"tls", "quic"})      # encrypted and, with mTLS, authenticated
_LOCAL_PROTOCOLS = frozenset({"unixsock-stream", "unixpipe", "vsock"})  # never on a network interface


def _endpoint_host(endpoint: str) -> tuple[str, str]:
    """('tcp', '0.0.0.0') from 'tcp/0.0.0.0:7447#iface=eth0' or 'tcp/[::]:7447'."""
    proto, _, rest = endpoint.partition("/")
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    if addr.startswith("["):
        host = addr[1:addr.find("]")] if "]" in addr else addr[1:]
    else:
        host = addr.rsplit(":", 1)[0] if ":" in addr else addr
    return proto.lower(), host


def _is_loopback(host: str) -> bool:
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to any interface


def listen_endpoints(conf: zenoh.Config) -> list[str]:
    """The endpoints this config listens on, for its mode (Zenoh keeps per-mode defaults)."""
    value = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(value, dict):
        mode = json.loads(conf.get_json("mode")) or "peer"
        value = value.get(mode) or []
    return [str(e) for e in value or []]


def insecure_listeners(conf: zenoh.Config) -> list[str]:
    """Listen endpoints reachable beyond this host without TLS: a cleartext, unauthenticated way in."""
    out = []
    for e in listen_endpoints(conf):
        proto, host = _endpoint_host(e)
        if proto in _SECURE_PROTOCOLS or proto in _LOCAL_PROTOCOLS or _is_loopback(host):
            continue
        out.append(e)
    return out


def open_config(conf: zenoh.Config) -> zenoh.Session:
    """zenoh.open, after a warning for every listener beyond loopback without TLS."""
    for e in insecure_listeners(conf):
        log.warning("listening on %s without TLS: anyone who reaches this address can connect and, unless a router's "
                    "ACL denies it, publish (use tls/ with mTLS, or bind 127.0.0.1)", e)
    return zenoh.open(conf)


def open_session(config_file: str | None = None, overrides: Sequence[str] = ()) -> zenoh.Session:
    return open_config(make_config(config_file, overrides))


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="Zenoh JSON5 config (e.g. client mode against a router); "
                        "default: a peer on loopback with multicast scouting off")
    g.add_argument("--zenoh-cfg", metavar="KEY:VALUE", action="append", default=[],
                   help="override one Zenoh config key with a JSON5 value (repeatable), "
                        "e.g. 'connect/endpoints:[\"tcp/127.0.0.1:7447\"]'")


def init_zenoh_log(default_level: str = ZENOH_LOG_DEFAULT) -> None:
    """Zenoh's own log (Rust `tracing`, to stdout) at `RUST_LOG` if set, else `default_level`; once per process.
    `RUST_LOG=zenoh=debug ambguard daq ...` shows links, routes and ACL decisions."""
    global _zenoh_log_ready
    if not _zenoh_log_ready:
        zenoh.init_log_from_env_or(default_level)
        _zenoh_log_ready = True


def session_from_args(args: argparse.Namespace, *, holds_samples: bool = False) -> zenoh.Session:
    """The session of a service's command line; `holds_samples`: a consumer that keeps samples in deep rings and
    may fall behind (HOLDING_CONSUMER_OVERRIDES)."""
    init_zenoh_log()
    pre = list(HOLDING_CONSUMER_OVERRIDES) if holds_samples else []
    return open_session(getattr(args, "zenoh_config", None), pre + (getattr(args, "zenoh_cfg", []) or []))


def loopback_sessions(n: int = 2) -> list[zenoh.Session]:
    """`n` peer sessions on loopback that find each other without scouting: the first listens on
    a free port, the others connect to it. For tests and benchmarks; close them when done."""
    init_zenoh_log()
    port = free_port()
    first = zenoh.open(loopback_config(port))
    return [first] + [zenoh.open(loopback_config(0, [port])) for _ in range(n - 1)]


# ---------------------------------------------------------------------------------------------


def encoding_of(msg_type: type[Message]) -> zenoh.Encoding:
    """The Zenoh encoding of a bus message: protobuf, its full schema name as the schema
    (`application/protobuf;ambguard.v1.RawBlock`), so a generic tool knows what a payload is."""
    return zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(msg_type.DESCRIPTOR.full_name)


class Publisher:
    """Encodes (strictly) and puts messages of one type on one key, with the registry's QoS:
    DROP for high-rate data so a slow subscriber never blocks the producer, BLOCK for
    commands/acks/events, which are rare and must not be lost to a momentary full queue.
    Every sample carries the message's encoding (`encoding_of`). With `keep_last` the last payload
    put is kept (`last`), for a queryable that answers a late joiner with it (bus.service)."""

    def __init__(self, session: zenoh.Session, key: str, msg_type: type[Message], *,
                 drop_when_congested: bool | None = None, keep_last: bool = False):
        self.key = key
        self.msg_type = msg_type
        self.encoding = encoding_of(msg_type)
        self.keep_last = keep_last
        self.last: bytes | None = None
        try:
            bulk = registry.topic_for(msg_type).drop_when_congested  # high-rate data
        except KeyError:  # a type the registry has no topic for: as its congestion control says
            if drop_when_congested is None:
                raise
            bulk = drop_when_congested
        if drop_when_congested is None:
            drop_when_congested = bulk
        cc = zenoh.CongestionControl.DROP if drop_when_congested else zenoh.CongestionControl.BLOCK
        # Priority by what the topic carries, whatever the congestion control: bulk data that a producer
        # publishes losslessly (a replay, the simulated rig at full speed) must not take the queue of
        # commands, acks and events.
        prio = zenoh.Priority.DATA if bulk else zenoh.Priority.INTERACTIVE_HIGH
        self._pub = session.declare_publisher(key, encoding=self.encoding, congestion_control=cc, priority=prio,
                                              reliability=zenoh.Reliability.RELIABLE)
        self.count = 0

    def put(self, msg: Message) -> None:
        if type(msg) is not self.msg_type:
            raise TypeError(f"{self.key} carries {self.msg_type.__name__}, not {type(msg).__name__}")
        payload = codec.encode(msg)
        self._pub.put(payload)
        if self.keep_last:
            self.last = payload
        self.count += 1

    @property
    def matching(self) -> bool:
        """True while at least one subscriber matches this key (Zenoh's matching status)."""
        return bool(self._pub.matching_status.matching)

    def put_encoded(self, payload: bytes) -> None:
        """Put a payload already encoded strictly for this type (`codec.encode_block`: the block's bytes
        without building its message), counted and kept as `put` does."""
        self._pub.put(payload)
        if self.keep_last:
            self.last = payload
        self.count += 1

    def put_bytes(self, payload: bytes) -> None:
        """Unchecked raw payload (tests of the decoders' strictness; replay of recorded bytes)."""
        self._pub.put(payload)

    def close(self) -> None:
        self._pub.undeclare()
