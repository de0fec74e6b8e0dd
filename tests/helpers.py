"""Helpers the test modules share: bounded waiting, a thread-safe inbox for subscriber handlers."""

from __future__ import annotations

import threading
import time


def wait_for(cond, timeout_s: float = 10.0, poll_s: float = 0.02) -> bool:
    """Poll `cond` until it is true or `timeout_s` passes (every wait in the suite is bounded)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll_s)
    return cond()


class Inbox:
    """A subscriber handler that keeps what it is given (handlers run in the subscriber's worker thread)."""

    def __init__(self):
        self.items: list = []
        self.lock = threading.Lock()

    def __call__(self, msg) -> None:
        with self.lock:
            self.items.append(msg)

    def __len__(self) -> int:
        with self.lock:
            return len(self.items)

    def snapshot(self) -> list:
        with self.lock:
            return list(self.items)
