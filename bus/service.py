"""Service lifecycle on the bus: liveliness token, ~1 Hz health, queryables for late joiners, systemd's
notify protocol, SIGTERM/SIGINT to a clean stop.

A node is a thin loop around a pure core; this class gives it the bus plumbing:

    with open_session() as session:
        svc = Service(session, rig_id, "monitor")
        svc.install_signal_handlers()          # main thread only
        with svc:                              # token declared; Health publishing, state STARTING
            sub = svc.subscribe(keys.frames(rig_id), pb.FrameBlock, on_frame)
            pub = svc.publisher(keys.status(rig_id), pb.MonitorStatus)
            svc.ready()                        # everything declared: state RUNNING, one Health at once
            svc.stop_event.wait()              # until SIGTERM/SIGINT or svc.request_stop()
        # on exit: subscribers drained and closed, final health sent, publishers and token dropped

Readiness is the service's own word: its Health says STARTING until it calls `ready()`, once all it
subscribes and publishes is declared. The Health that says RUNNING travels on the same session after
those declarations, so whoever sees it (a launcher, a unit's watchdog) knows the router has the routes:
something a subscription of another service cannot fake, so services may start side by side.

Order of shutdown matters: inputs first (so nothing new arrives), then outputs (so what the
handlers wrote is sent), then the token (so "alive" lasts as long as the service can publish).

Late joiners ask instead of waiting: every service answers a query on its Health key
(`ambguard/<rig>/health/<service>/stats`) with its last Health, a publisher of a state topic
(`LATEST_TOPICS`: the monitor's status) answers on its own key with its last message, and
`Service.answer` serves a fixed payload (daq: the rig file and its calibration on
`config_key(rig, "rig" | "calibration")`). Replies carry their encoding (bus.session.encoding_of);
`ask()` collects them. Under systemd (`$NOTIFY_SOCKET`) the service sends READY=1 with the Health of
`ready()`, WATCHDOG=1 with every Health after it, and STOPPING=1 when it stops, so that a unit with
`Type=notify` and `WatchdogSec=` (ambguard units) is restarted when its health loop stops.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh
from google.protobuf.message import Message

from bus import ambguard_pb2 as pb
from bus import codec, keys, registry
from bus.session import Publisher
from bus.subscriber import RateLimitedLogger, Subscriber

log = logging.getLogger("bus.service")
U64_MAX = 2**64 - 1  # Health counters are uint64: a larger count saturates instead of failing the message
# Topics whose last message is the current state of a rig: their publishers answer queries with it.
LATEST_TOPICS = frozenset({"status"})
CONFIG_ITEMS = ("rig", "calibration")  # what daq serves on config_key(rig, item)
ASK_TIMEOUT_S = 2.0


def config_key(rig_id: str, item: str) -> str:
    """Key a rig's configuration is asked on: `ambguard/<rig>/config/rig` (the rig YAML, text) or
    `.../config/calibration` (daq's calibration, JSON)."""
    if item not in CONFIG_ITEMS:
        raise ValueError(f"unknown configuration item {item!r} (items: {', '.join(CONFIG_ITEMS)})")
    return f"{keys.prefix(rig_id)}/config/{item}"


def saturated(counters: dict[str, int]) -> dict[str, int]:
    """Counters clamped to [0, 2**64 - 1], so that no count can make a Health message unbuildable."""
    return {k: min(max(int(v), 0), U64_MAX) for k, v in counters.items()}


class Notifier:
    """systemd's notify protocol (sd_notify(3)) without libsystemd: one datagram of `KEY=VALUE` lines to
    the unix socket named by `$NOTIFY_SOCKET` (a leading '@' names the abstract namespace). Without it
    (not run by systemd, or not Type=notify) every call does nothing and returns False."""

    def __init__(self, address: str | None):
        self.address = address or None
        self.sent = 0
        self.errors = 0
        self._sock: socket.socket | None = None

    @classmethod
    def from_env(cls, environ=os.environ) -> Notifier:
        return cls(environ.get("NOTIFY_SOCKET"))

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, *lines: str) -> bool:
        """Send `lines` (e.g. "READY=1", "STATUS=...") as one datagram; False if not sent."""
        if self.address is None:
            return False
        addr = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            if self._sock is None:
                # Non-blocking: a listener that stopped reading (a full queue, 10 datagrams by default on Linux)
                # must never hold up the health loop or the stop; a lost ping is counted instead.
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
            self._sock.sendto("\n".join(lines).encode("utf-8", "replace"), addr)
        except OSError as e:  # systemd gone or the socket not ours: the service runs on, the watchdog will say
            self.errors += 1
            if self.errors == 1:
                log.warning("sd_notify to %s failed: %s", self.address, e)
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def watchdog_interval_s(environ=os.environ) -> float | None:
    """The watchdog interval systemd asks for ($WATCHDOG_USEC, for this process: $WATCHDOG_PID), or None."""
    usec = environ.get("WATCHDOG_USEC")
    pid = environ.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        return int(usec) / 1e6
    except ValueError:
        return None


def stop_on_signals(event: threading.Event, signals=(signal.SIGTERM, signal.SIGINT), *, name: str = "stop") -> None:
    """Handlers (main thread only) for `signals` that set `event`. A handler runs in the main thread
    between two bytecodes, possibly while that thread holds the event's own lock (inside Event.wait or
    set, a plain Lock): setting it in the handler would then deadlock. A thread sets it instead, as soon
    as the main thread lets go."""
    def handler(*_args) -> None:
        threading.Thread(target=event.set, name=name, daemon=True).start()

    for sig in signals:
        signal.signal(sig, handler)


class Service:
    def __init__(
        self,
        session: zenoh.Session,
        rig_id: str,
        name: str,
        *,
        health_period_s: float = 1.0 / registry.HEALTH_RATE_HZ,
        source_clock: Callable[[], float] = time.time,
        notifier: Notifier | None = None,
    ):
        self.session = session
        self.rig_id = keys.validate_name(rig_id)
        self.name = keys.validate_name(name, "service name")
        self.health_period_s = health_period_s
        self.source_clock = source_clock  # rig clock for Health.source_time_s (sim time in sim_rig)
        self.stop_event = threading.Event()
        self.counters: dict[str, int] = {}
        self.state = pb.SERVICE_STATE_STARTING
        self.health_message = ""
        self._subs: list[Subscriber] = []
        self._counter_sources: list[Callable[[], dict[str, int]]] = []
        self._subscriber_counters = True
        self._pubs: list[Publisher] = []
        self._token: zenoh.LivelinessToken | None = None
        self._health_pub: Publisher | None = None
        self._health_thread: threading.Thread | None = None
        self._health_seq = 0
        self.health_errors = 0
        self._rlog = RateLimitedLogger(log)
        self._lock = threading.Lock()
        self._health_lock = threading.Lock()  # ready() and the health loop both publish: one sequence
        self._queryables: list = []
        self.queries_answered = 0
        self.notifier = notifier if notifier is not None else Notifier.from_env()
        self._ready_sent = False
        self.is_ready = False

    # -- wiring ---------------------------------------------------------------------------------
    def publisher(self, key: str, msg_type: type[Message], *, latest: bool | None = None, **kw) -> Publisher:
        """A publisher closed when the service stops. With `latest` (default: the topic is one of
        LATEST_TOPICS) it also answers queries on its key with the last message it put."""
        if latest is None:
            latest = msg_type is not pb.Health and registry.topic_for(msg_type).name in LATEST_TOPICS
        pub = Publisher(self.session, key, msg_type, keep_last=latest, **kw)
        self._pubs.append(pub)
        if latest:
            self._answer_last(pub)
        return pub

    def answer(self, key: str, payload: bytes | Callable[[], bytes | None], encoding) -> None:
        """Answer queries on `key` with `payload` (or what the callable returns; None: not yet known)
        until the service stops. The callable runs in a Zenoh thread: keep it short."""
        get = payload if callable(payload) else (lambda: payload)
        self._declare_queryable(key, get, encoding)

    def _answer_last(self, pub: Publisher) -> None:
        self._declare_queryable(pub.key, lambda: pub.last, pub.encoding)

    def _declare_queryable(self, key: str, get: Callable[[], bytes | None], encoding) -> None:
        def on_query(query: zenoh.Query) -> None:
            try:
                data = get()
                if data is None:
                    query.reply_err(f"{key}: {self.name} has published nothing on it yet".encode())
                else:
                    query.reply(key, data, encoding=encoding)
                    self.queries_answered += 1
            except Exception as e:  # the asker's problem (gone, or refused by the ACL) must not reach Zenoh's thread
                self._rlog.warning(f"query:{key}", "query on %s not answered: %r", key, e)

        self._queryables.append(self.session.declare_queryable(key, on_query, complete=True))

    def subscribe(self, key: str, msg_type: type[Message], handler, **kw) -> Subscriber:
        kw.setdefault("rig_id", self.rig_id)
        sub = Subscriber(self.session, key, msg_type, handler, **kw)
        self._subs.append(sub)
        return sub

    def add_input(self, inp) -> None:
        """An input the service did not declare itself (it has `close()` and `counters()`, as a
        Subscriber): closed first on stop, and its counters reported, like the subscribers'."""
        self._subs.append(inp)

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def add_counter_source(self, source: Callable[[], dict[str, int]], *, replace_subscribers: bool = False) -> None:
        """Report a core's own counters in Health. With `replace_subscribers` the subscribers' generic
        counters are left out (the core already counts what it received, under its own names)."""
        self._counter_sources.append(source)
        self._subscriber_counters = self._subscriber_counters and not replace_subscribers

    def all_counters(self) -> dict[str, int]:
        with self._lock:
            out = dict(self.counters)
        for source in self._counter_sources:
            for k, v in source().items():
                out[k] = out.get(k, 0) + v
        if not self._subscriber_counters:
            return out
        for sub in self._subs:
            for k, v in sub.counters().items():
                out[k] = out.get(k, 0) + v
        return out

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        self._health_pub = Publisher(self.session, keys.health_stats(self.rig_id, self.name), pb.Health,
                                     keep_last=True)
        self._answer_last(self._health_pub)
        wd = watchdog_interval_s()
        if wd is not None and wd < 2 * self.health_period_s:
            log.warning("systemd watchdog %.1f s is less than two health periods (%.1f s): expect restarts", wd,
                        self.health_period_s)
        self._token = self.session.liveliness().declare_token(keys.health_token(self.rig_id, self.name))
        self._health_thread = threading.Thread(target=self._health_loop, name=f"health:{self.name}",
                                               daemon=True)
        self._health_thread.start()
        log.info("%s started on rig %s", self.name, self.rig_id)

    def ready(self) -> None:
        """Everything the service subscribes and publishes is declared: state RUNNING (unless something
        already made it DEGRADED), one Health at once and READY=1 to systemd. Idempotent."""
        with self._lock:
            if self.is_ready or self.stop_event.is_set():
                return
            self.is_ready = True
            if self.state == pb.SERVICE_STATE_STARTING:
                self.state = pb.SERVICE_STATE_RUNNING
        if self.publish_health():
            self._notify_alive()
        log.info("%s ready on rig %s", self.name, self.rig_id)

    def request_stop(self, *_args) -> None:
        """Only sets the stop event; the owner's loop does the shutdown. Not for a signal handler:
        install_signal_handlers."""
        self.stop_event.set()

    def install_signal_handlers(self) -> None:
        """SIGTERM and SIGINT set the stop event (main thread only)."""
        stop_on_signals(self.stop_event, name=f"stop:{self.name}")

    def stop(self) -> None:
        self.stop_event.set()
        self.state = pb.SERVICE_STATE_STOPPING
        self.notifier.notify("STOPPING=1", f"STATUS={self.name} stopping")
        for sub in self._subs:
            sub.close()
        if self._health_thread is not None:
            self._health_thread.join(5.0)
        self.publish_health()  # the final counters
        for q in self._queryables:
            try:
                q.undeclare()
            except zenoh.ZError:  # session already closed
                pass
        self._queryables.clear()
        for pub in self._pubs:
            pub.close()
        if self._health_pub is not None:
            self._health_pub.close()
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self.notifier.close()
        log.info("%s stopped", self.name)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    # -- health ---------------------------------------------------------------------------------
    def health_msg(self) -> pb.Health:
        self._health_seq += 1
        return pb.Health(
            header=codec.make_header(self.rig_id, self._health_seq, self.source_clock(), self.name),
            service=self.name, state=self.state, counters=saturated(self.all_counters()),
            message=self.health_message,
        )

    def publish_health(self) -> bool:
        """Put one Health message; True if it was sent."""
        if self._health_pub is None:
            return False
        try:
            with self._health_lock:
                self._health_pub.put(self.health_msg())
            return True
        except zenoh.ZError as e:  # session closing under us: nothing left to tell
            log.debug("health not sent: %s", e)
        except Exception as e:  # a counter source that fails: this report is skipped, the next
            # one tried again; the health thread must outlive any bug behind it
            self.health_errors += 1
            self._rlog.log(logging.ERROR, "health", "health of %s not built: %r (total %d)", self.name, e,
                           self.health_errors)
        return False

    def _health_loop(self) -> None:
        while not self.stop_event.wait(self.health_period_s):
            if self.publish_health():
                self._notify_alive()

    def _notify_alive(self) -> None:
        """READY=1 with the Health of `ready()` (the service's subscribers and publishers are declared),
        WATCHDOG=1 with each one after: a health loop that stops gets the unit restarted by its watchdog.
        Nothing before ready: a unit that never gets ready is stopped by its start timeout."""
        if not self.is_ready:
            return
        state = pb.ServiceState.Name(self.state).removeprefix("SERVICE_STATE_").lower()
        status = f"STATUS={self.name} {state}" + (f": {self.health_message}" if self.health_message else "")
        if not self._ready_sent:
            self._ready_sent = self.notifier.notify("READY=1", status)
        else:
            self.notifier.notify("WATCHDOG=1", status)


# -- asking -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Answer:
    """One reply to `ask`: the key it answers for, its encoding and payload, or the error a queryable sent."""

    key: str
    encoding: str
    payload: bytes | None
    error: str | None = None

    @property
    def message_type(self) -> type[Message] | None:
        """The bus message type the encoding names (`application/protobuf;ambguard.v1.Health`), else None."""
        return message_type_of(self.encoding)


def message_type_of(encoding: str) -> type[Message] | None:
    kind, _, schema = str(encoding).partition(";")
    package, _, name = schema.rpartition(".")
    if kind != "application/protobuf" or package != pb.DESCRIPTOR.package:
        return None
    desc = pb.DESCRIPTOR.message_types_by_name.get(name)
    return None if desc is None else getattr(pb, desc.name)


def ask(session: zenoh.Session, selector: str, timeout_s: float = ASK_TIMEOUT_S) -> list[Answer]:
    """Query `selector` (wildcards allowed) and collect every reply until all queryables answered or
    `timeout_s` passed: what a newcomer asks instead of waiting for the next message."""
    out = []
    for reply in session.get(selector, timeout=timeout_s):
        if reply.ok is not None:
            s = reply.ok
            out.append(Answer(str(s.key_expr), str(s.encoding), s.payload.to_bytes()))
        else:
            e = reply.err
            text = e.payload.to_bytes().decode("utf-8", "replace")
            key, sep, _ = text.partition(": ")  # our queryables name their key first (a ReplyError carries none)
            out.append(Answer(key if sep and key.startswith(f"{keys.ROOT}/") else "", str(e.encoding), None, text))
    return out
