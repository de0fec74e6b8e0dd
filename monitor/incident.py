"""Incident capture: on a contact event, the seconds before and after it as their own small MCAP
file in the recorder's layout (rosbag2's snapshot mode). `TimeRing` and `IncidentCapture` are pure
(source time only, no I/O); `write_incident` writes one through daq's recording writer.

An incident opens on a trigger (CONTACT_START, PERSISTENT_CONTACT_ALARM) with the ring's last
`pre_s` seconds, collects everything until `post_s` after the trigger, then closes. A trigger while
an incident is open joins it (CONTACT_START and the alarm that follows it make one file), so a
rotor bouncing in and out of contact gives one file per `post_s`, not one per impact.
"""

from __future__ import annotations

import datetime as _dt
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from google.protobuf.message import Message

from bus.codec import Block
from daq.recording import Embedded
from rigconfig.schema import Monitor

# The rig file's monitor.incident_pre_s / incident_post_s defaults (`ambguard monitor` takes the rig's values)
DEFAULT_PRE_S = Monitor.model_fields["incident_pre_s"].default
DEFAULT_POST_S = Monitor.model_fields["incident_post_s"].default
TIME_EPS_S = 1e-9  # source times are float sums of sample periods: window edges are inclusive to this


@dataclass(frozen=True)
class Item:
    """One bus message with its source time (the frame's first sample, the event's time); a sample block
    may be kept as bus.codec.decode_block gives it (its message is built only when an incident is written)."""

    time_s: float
    key: str
    msg: Message | Block
    log_time_ns: int


class TimeRing:
    """The items of the last `span_s` seconds of source time (and at most `max_items`), oldest first.
    Pure. Items arrive in source-time order per stream; an item older than the newest by more than
    the span is dropped on the next push."""

    def __init__(self, span_s: float, max_items: int = 100_000):
        if not span_s >= 0:
            raise ValueError(f"ring span must be >= 0 s, got {span_s}")
        if max_items < 1:
            raise ValueError(f"ring needs room for at least one item, got {max_items}")
        self.span_s = span_s
        self._items: deque[Item] = deque(maxlen=max_items)
        self.newest_s = float("-inf")

    def push(self, item: Item) -> None:
        self._items.append(item)
        self.newest_s = max(self.newest_s, item.time_s)
        cutoff = self.newest_s - self.span_s - TIME_EPS_S
        while self._items and self._items[0].time_s < cutoff:
            self._items.popleft()

    def items(self, since_s: float = float("-inf")) -> list[Item]:
        return [i for i in self._items if i.time_s >= since_s - TIME_EPS_S]

    def __len__(self) -> int:
        return len(self._items)


@dataclass
class Incident:
    trigger_s: float                          # source time of the first trigger
    end_s: float                              # trigger_s + post_s: closes with the first item past it
    triggers: list[tuple[float, str, str]] = field(default_factory=list)  # (time_s, kind, plane)
    items: list[Item] = field(default_factory=list)
    complete: bool = False                    # the post-trigger window was filled (not cut by a stop)

    @property
    def span_s(self) -> tuple[float, float]:
        return (self.items[0].time_s, self.items[-1].time_s) if self.items else (self.trigger_s, self.trigger_s)


class IncidentCapture:
    """Pre/post-trigger capture over a stream of items. Pure: call `push` for every item (frames,
    and the monitor's own status and events), `trigger` on a contact event; `push` returns the
    incidents it closed. `flush` closes an open one at the end of the stream."""

    def __init__(self, pre_s: float = DEFAULT_PRE_S, post_s: float = DEFAULT_POST_S, max_items: int = 100_000):
        if not pre_s >= 0 or not post_s >= 0:
            raise ValueError(f"incident pre/post times must be >= 0 s, got {pre_s} and {post_s}")
        self.pre_s = pre_s
        self.post_s = post_s
        self.max_items = max_items
        self.ring = TimeRing(pre_s, max_items)
        self.open: Incident | None = None
        self.closed = 0

    def trigger(self, time_s: float, kind: str, plane: str = "") -> None:
        if self.open is None:
            self.open = Incident(time_s, time_s + self.post_s)
            self.open.items = self.ring.items(time_s - self.pre_s)
        self.open.triggers.append((time_s, kind, plane))

    def push(self, item: Item) -> list[Incident]:
        self.ring.push(item)
        inc = self.open
        if inc is None:
            return []
        if item.time_s > inc.end_s + TIME_EPS_S:
            inc.complete = True
            self.open = None
            self.closed += 1
            return [inc]
        if len(inc.items) < self.max_items:
            inc.items.append(item)
        return []

    def flush(self) -> list[Incident]:
        inc, self.open = self.open, None
        if inc is None:
            return []
        self.closed += 1
        return [inc]


def incident_name(rig_id: str, inc: Incident, wall_s: float) -> str:
    """`<rig>-incident-<utc>-t<source time>-<first trigger kind>.mcap`: sortable, says what and when."""
    stamp = _dt.datetime.fromtimestamp(wall_s, _dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    kind = inc.triggers[0][1].lower() if inc.triggers else "trigger"
    return f"{rig_id}-incident-{stamp}-t{inc.trigger_s:.3f}s-{kind}.mcap"


def write_incident(directory: str | Path, embedded: Embedded, inc: Incident, wall_s: float) -> Path:
    """One finished MCAP file for the incident in `directory` (created if needed), in the recorder's
    layout (daq.simrecord.write_recording: .active then rename, rig and calibration embedded)."""
    from daq.simrecord import write_recording

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    path = d / incident_name(embedded.rig_id, inc, wall_s)
    items: Iterable[Item] = sorted(inc.items, key=lambda i: i.log_time_ns)
    return write_recording(path, embedded, ((i.key, i.msg.message() if type(i.msg) is Block else i.msg,
                                             i.log_time_ns) for i in items),
                           end_reason="incident" if inc.complete else "incident cut by stop")
