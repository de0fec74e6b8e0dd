"""Helpers the test modules share: bounded waiting (on the bus too), a thread-safe inbox for subscriber handlers."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from bus import ambguard_pb2 as pb
from bus import codec
from rigconfig import load_rig

# DESIGN.md's set E, plain PID (sim_rig/CALIBRATION.md): the prototype sets C and E and the plain-PID checks
# are built from it. One copy, with the calibration search's inputs (the search starts from it).
SET_E_PATH = Path(__file__).resolve().parents[1] / "tools" / "data" / "set-e.yaml"


def set_e():
    return load_rig(SET_E_PATH)


def wait_for(cond, timeout_s: float = 10.0, poll_s: float = 0.02) -> bool:
    """Poll `cond` until it is true or `timeout_s` passes (every wait in the suite is bounded)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll_s)
    return cond()


def wait_subscribed(session, *keys: str, timeout_s: float = 10.0) -> bool:
    """Until `session` knows a subscriber on every key (Zenoh matching status of a probe publisher per key),
    so that what a publisher on `session` puts from then on is routed to it. Bounded like wait_for."""
    probes = [session.declare_publisher(k) for k in keys]
    try:
        return wait_for(lambda: all(p.matching_status.matching for p in probes), timeout_s)
    finally:
        for p in probes:
            p.undeclare()


def wait_matching(pub, timeout_s: float = 10.0) -> bool:
    """Until a bus.session.Publisher has a matching subscriber (the service at the other end subscribed)."""
    return wait_for(lambda: pub.matching, timeout_s)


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


def reference_pid_currents(y, c, integrator0: float, limit_a: float, scale: float = 1.0, kff: float = 0.0):
    """The AMB controller's currents recomputed sample by sample from measured axis displacements y (m),
    straight from rigmodel.pid's difference equations (the reference the compiled loop is held to):
    u = scale·(−(kp·y + I + D)) − kff·y, clipped to ±limit_a; I starts at `integrator0`."""
    import numpy as np

    integ, d, yp = integrator0, 0.0, 0.0
    u = np.empty_like(y)
    for k in range(len(y)):
        integ += c.ki_ts * y[k]
        d = c.d_pole * d + c.d_gain * (y[k] - yp)
        yp = y[k]
        u[k] = np.clip(scale * -(c.kp * y[k] + integ + d) - kff * y[k], -limit_a, limit_a)
    return u


class Truth:
    """Truth as it arrives: sample times, TDB1_fn, the largest |pssc_*| of each sample."""

    def __init__(self):
        self.lock = threading.Lock()
        self.t, self.fn, self.pssc = [], [], []

    def __call__(self, msg: pb.TruthBlock) -> None:
        names = list(msg.channel_names)
        a = codec.block_array(msg)
        t = msg.header.source_time_s + np.arange(msg.n_samples) / msg.sample_rate_hz
        p = np.max(np.abs(a[[i for i, n in enumerate(names) if n.startswith("pssc_")]]), axis=0)
        with self.lock:
            self.t.append(t)
            self.fn.append(a[names.index("TDB1_fn")].astype(float))
            self.pssc.append(p.astype(float))

    def arrays(self):
        with self.lock:
            if not self.t:
                return np.zeros(0), np.zeros(0), np.zeros(0)
            return np.concatenate(self.t), np.concatenate(self.fn), np.concatenate(self.pssc)

    def now_s(self) -> float:
        with self.lock:
            return float(self.t[-1][-1]) if self.t else 0.0


# The whole chain on the launcher's loopback router, as the fault and fuzz tests run it: the sinks side by
# side, then daq, then the rig for 600 s at 28 Hz in real time (inside the bi-stable band, paper §2.3).
_CHAIN_STANZAS = {
    "record": """  record:
    command: record
    args: [--rig, "${rig}", -o, "${out}/recordings", --flush-s, "0.2"]
    stop_timeout_s: 40""",
    "view": """  view:
    command: view
    args: [--rig, "${rig}", --save, "${out}/view.rrd", --decimate, "10"]""",
    "monitor": """  monitor:
    command: monitor
    args: [--rig, "${rig}", --no-incidents]""",
    "relevitate": """  relevitate:
    command: relevitate
    args: [--rig, "${rig}"]""",
}


def chain_topology(name: str, sinks: tuple[str, ...]) -> str:
    """Topology text: `sinks` (of record, view, monitor, relevitate), then daq after them, then the rig."""
    return "\n".join([f"schema_version: 1\nname: {name}\nservices:", *(_CHAIN_STANZAS[s] for s in sinks), f"""\
  daq:
    command: daq
    args: [--rig, "${{rig}}"]
    after: [{", ".join(sinks)}]
  rig:
    command: rig
    args: [--rig, "${{rig}}", --speed-hz, "28", --duration-s, "600", --pace, "1"]
    after: [daq]
    ready: {{token: sim_rig, publishes: raw, timeout_s: 180}}
"""])
