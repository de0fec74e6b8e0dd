"""Reorder window by sequence number for unordered transports (UDP): releases items in order,
drops and counts duplicates and frames that arrive too late. Pure; the caller passes the time."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass
class ReorderWindow(Generic[T]):
    """Holds up to `depth` out-of-order items waiting for a missing sequence number.

    - An item with the next expected sequence is released at once, with any that follow it.
    - A later item waits; when more than `depth` are waiting, or the oldest has waited
      `max_wait_s`, the missing numbers are given up (the caller's gap tracking sees them) and
      the waiting items are released in order.
    - An item below the next expected sequence (too late) or already waiting (duplicate) is
      dropped and counted. A sequence more than `restart_distance` below the expected one is a
      producer restart: the window starts over from it instead of dropping everything after.
    """

    depth: int = 8
    max_wait_s: float = 0.05
    restart_distance: int = 10_000
    late: int = 0
    duplicates: int = 0
    restarts: int = 0
    skipped: int = 0  # sequence numbers given up waiting for
    _next: int | None = None
    _held: dict[int, tuple[float, T]] = field(default_factory=dict)

    def push(self, sequence: int, item: T, now_s: float) -> list[tuple[int, T]]:
        if self._next is not None and sequence < self._next:
            if self._next - sequence > self.restart_distance:
                self.restarts += 1
                out = self.flush()
                self._next = sequence
                return out + self.push(sequence, item, now_s)
            self.late += 1
            return []
        if sequence in self._held:
            self.duplicates += 1
            return []
        if self._next is None:
            self._next = sequence
        self._held[sequence] = (now_s, item)
        out = self._release_ready()
        while self._held and (len(self._held) > self.depth
                              or now_s - min(t for t, _ in self._held.values()) >= self.max_wait_s):
            out += self._skip_to(min(self._held))
        return out

    def poll(self, now_s: float) -> list[tuple[int, T]]:
        """Release what has waited `max_wait_s` (call when no data arrives)."""
        out: list[tuple[int, T]] = []
        while self._held and now_s - min(t for t, _ in self._held.values()) >= self.max_wait_s:
            out += self._skip_to(min(self._held))
        return out

    def flush(self) -> list[tuple[int, T]]:
        out: list[tuple[int, T]] = []
        while self._held:
            out += self._skip_to(min(self._held))
        return out

    @property
    def waiting(self) -> int:
        return len(self._held)

    def _skip_to(self, sequence: int) -> list[tuple[int, T]]:
        assert self._next is not None
        self.skipped += sequence - self._next
        self._next = sequence
        return self._release_ready()

    def _release_ready(self) -> list[tuple[int, T]]:
        out = []
        while self._next in self._held:
            out.append((self._next, self._held.pop(self._next)[1]))
            self._next += 1
        return out
