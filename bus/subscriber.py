"""Subscribers that do real work: a Zenoh ring channel drained by a worker thread that decodes
strictly, counts and rate-limits errors, tracks sequence gaps and hands messages to a handler.

Why a channel and a worker: a slow callback inside Zenoh's network thread throttles every
publisher in BLOCK mode (measured, DESIGN.md). The ring channel never blocks the network thread;
when the worker falls behind the oldest samples are dropped, which the sequence tracker reports.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import zenoh
from google.protobuf.message import Message

from bus import codec

M = TypeVar("M", bound=Message)

log = logging.getLogger("bus.subscriber")


ESCAPE_LIMIT = 200  # characters of one logged value; the rest is counted, not written


def escape(value: object, limit: int = ESCAPE_LIMIT) -> str:
    """`value` as one printable line: newlines, control and other non-printable characters as
    backslash escapes (Python's repr rules), cut to `limit` characters with the rest counted. A
    peer's string (a command id, an issuer, an error that quotes one) can then never forge or
    split a log line, nor flood the log."""
    text = value if isinstance(value, str) else str(value)
    cut = len(text) - limit
    body = repr(text[:limit])[1:-1]
    return body + (f"...(+{cut} chars)" if cut > 0 else "")


class _Escaped:
    """An exception argument that logs escaped whether the format says %s or %r."""

    def __init__(self, value: BaseException):
        self.value = value

    def __str__(self) -> str:
        return escape(str(self.value))

    def __repr__(self) -> str:
        return escape(repr(self.value))


def _escaped_args(args: tuple) -> tuple:
    return tuple(escape(a) if isinstance(a, str) else _Escaped(a) if isinstance(a, BaseException) else a
                 for a in args)


class RateLimitedLogger:
    """At most one log line per `interval_s` per key; lines that were held back are counted and
    the count is reported with the next line. Every string or exception argument is escaped
    (`escape`), so what a peer sent cannot forge a log line. The clock is passed in for tests."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic):
        self.logger = logger
        self.interval_s = interval_s
        self.clock = clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def log(self, level: int, key: str, msg: str, *args) -> bool:
        """Log unless `key` logged within the interval; True if a line was written."""
        now = self.clock()
        with self._lock:
            last = self._last.get(key)
            if last is not None and now - last < self.interval_s:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return False
            self._last[key] = now
            suppressed = self._suppressed.pop(key, 0)
        args = _escaped_args(args)
        if suppressed:
            msg = msg + " (%d similar suppressed in the last %.0f s)"
            args = (*args, suppressed, self.interval_s)
        self.logger.log(level, msg, *args)
        return True

    def warning(self, key: str, msg: str, *args) -> bool:
        return self.log(logging.WARNING, key, msg, *args)

    def suppressed(self, key: str) -> int:
        with self._lock:
            return self._suppressed.get(key, 0)


@dataclass
class SequenceTracker:
    """Per-stream (e.g. producer on a key) expected next sequence number and missing counts.
    Pure. A sequence lower than expected (producer restart) resets the stream without a gap."""

    expected: dict[str, int] = field(default_factory=dict)  # in order of last use
    gaps: dict[str, int] = field(default_factory=dict)   # missing sequence numbers per stream
    resets: dict[str, int] = field(default_factory=dict)
    # A peer that invents a producer name per message must not grow memory: past this many streams the
    # least recently seen one is forgotten (its next message then counts as its first).
    max_streams: int = 4096

    def update(self, stream: str, sequence: int) -> int:
        """Record `sequence` on `stream`; return how many numbers are missing just before it."""
        exp = self.expected.pop(stream, None)
        self.expected[stream] = sequence + 1
        if exp is None:
            if len(self.expected) > self.max_streams:
                del self.expected[next(iter(self.expected))]
            return 0
        if sequence >= exp:
            missing = sequence - exp
            if missing:
                self.gaps[stream] = self.gaps.get(stream, 0) + missing
            return missing
        self.resets[stream] = self.resets.get(stream, 0) + 1
        return 0

    @property
    def total_gaps(self) -> int:
        return sum(self.gaps.values())


class Subscriber(Generic[M]):
    """Subscribe to `key`, decode `msg_type` strictly in a worker thread, call `handler(msg)`.

    Counters (read any time): received, decoded, decode_errors, handler_errors, gaps. Bad payloads
    are counted and logged rate-limited, and never stop the worker. `rig_id` (optional) makes
    messages of another rig decode errors.

    With `worker=False` no thread is started: the owner calls `poll()` from its own loop, which
    handles everything queued in the ring at once. A service that acts on a timer anyway (the
    monitor's status) then wakes once per period for all its input instead of once per message and
    hands nothing over between threads. On this shared machine a message handled alone after a
    10 ms sleep costs several times its CPU when handled back to back with others (cold caches: the
    monitor's decode + FrameInput + core step took 483 us of CPU after a 10 ms sleep, 236 us four at
    a time every 40 ms, 66-89 us in a tight loop).

    With `blocks=True` (sample block types only) the payload is read by `codec.decode_block`, the same
    checks and errors as `decode`, without building the protobuf message: `handler(block, samples)` gets
    the `codec.Block` and its (channels, samples) float32 array, read-only: a view of the payload, where
    `decode` parses the payload once more into upb and the handler copies the samples out of its container.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        msg_type: type[M],
        handler: Callable[[M], None],
        *,
        rig_id: str | None = None,
        capacity: int = 1024,
        rate_limited: RateLimitedLogger | None = None,
        name: str | None = None,
        worker: bool = True,
        blocks: bool = False,
    ):
        if blocks and msg_type not in codec.BLOCK_TYPES:
            raise TypeError(f"{key}: blocks=True is for sample block types, not {msg_type.__name__}")
        self.key = key
        self.blocks = blocks
        self.msg_type = msg_type
        self.handler = handler
        self.rig_id = rig_id
        self.rlog = rate_limited or RateLimitedLogger(log)
        self.sequences = SequenceTracker()
        self.received = 0
        self.decoded = 0
        self.decode_errors = 0
        self.handler_errors = 0
        self.last_error: str | None = None
        self.capacity = capacity
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self._try_recv = self._sub.handler.try_recv  # the ring itself: still readable once undeclared
        self._thread: threading.Thread | None = None
        if worker:
            self._thread = threading.Thread(target=self._run, name=name or f"sub:{key}", daemon=True)
            self._thread.start()

    @property
    def gaps(self) -> int:
        return self.sequences.total_gaps

    def counters(self) -> dict[str, int]:
        return {"received": self.received, "decoded": self.decoded,
                "decode_errors": self.decode_errors, "handler_errors": self.handler_errors,
                "gaps": self.gaps}

    def _run(self) -> None:
        recv = self._sub.handler.recv
        while True:
            try:
                sample = recv()
            except zenoh.ZError:
                return  # channel closed by close(): everything queued has been handled
            self._take(sample)

    def poll(self, limit: int | None = None) -> int:
        """Handle what is queued now (at most `limit`, default the ring's capacity), in the caller's
        thread; returns how many samples were taken. For a subscriber made with `worker=False`."""
        if self._thread is not None:
            raise RuntimeError(f"{self.key}: poll() is for a subscriber without a worker thread")
        try_recv = self._try_recv
        n = 0
        for _ in range(self.capacity if limit is None else limit):
            try:
                sample = try_recv()
            except zenoh.ZError:
                break  # closed and empty
            if sample is None:
                break
            self._take(sample)
            n += 1
        return n

    def _take(self, sample) -> None:
        self.received += 1
        samples = None
        try:
            if self.blocks:
                msg, samples = codec.decode_block(self.msg_type, sample.payload.to_bytes(), rig_id=self.rig_id)
            else:
                msg = codec.decode(self.msg_type, sample.payload.to_bytes(), rig_id=self.rig_id)
        except codec.DecodeError as e:
            self.decode_errors += 1
            self.last_error = str(e)
            self.rlog.warning(f"decode:{self.key}", "decode error on %s: %s (total %d)",
                              self.key, e, self.decode_errors)
            return
        except Exception as e:  # a decoder bug on a hostile payload: counted alike, never this worker's end
            self.decode_errors += 1
            self.last_error = f"decoder failed: {e!r}"
            self.rlog.log(logging.ERROR, f"decoder:{self.key}", "decoder failed on %s: %r (total %d)",
                          self.key, e, self.decode_errors)
            return
        self.decoded += 1
        h = msg.header
        self.sequences.update(f"{h.producer}@{h.rig_id}", h.sequence)
        try:
            if samples is None:
                self.handler(msg)
            else:
                self.handler(msg, samples)
        except Exception as e:  # a handler bug must not kill the worker; it is counted
            self.handler_errors += 1
            self.rlog.log(logging.ERROR, f"handler:{self.key}", "handler failed on %s: %r (total %d)",
                          self.key, e, self.handler_errors)

    def close(self, timeout_s: float = 5.0) -> None:
        """Undeclare; what is queued is still handled (by the worker, or here without one: before the
        undeclaration, as the ring forgets its queue then)."""
        if self._thread is None:
            self.poll()
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass  # already undeclared (session closed first)
        if self._thread is not None:
            self._thread.join(timeout_s)
        else:
            self.poll()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

