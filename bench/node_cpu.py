"""Paired CPU of nodes: two or more `ambguard monitor` (or `daq`, or `rig`) processes fed the same blocks at the
same time, each one's CPU from /proc over the same window. On a shared, loaded machine CPU figures drift by tens of
percent from one minute to the next; nodes measured side by side see the same load, so their difference holds.

    python -m bench.node_cpu                                   # this tree at 25 Hz against itself at 20 Hz
    python -m bench.node_cpu --variant HEAD~3 --variant tree   # a revision against this working tree
    python -m bench.node_cpu --variant tree:--status-hz=20 --variant tree --rounds 3 --window-s 30
    python -m bench.node_cpu --node daq --variant HEAD~1 --variant tree    # daq nodes fed the same raw blocks
    python -m bench.node_cpu --node rig --variant HEAD~1 --variant tree    # rig nodes paced at 1x, a sink for both

A variant is `tree` (this working tree) or a git revision (its files, `git archive`d into a temporary folder
and run from there), optionally followed by `:ARG,ARG...`, extra node arguments. A loopback router runs
here; for monitor nodes a feeder process simulates the paper rig at 28 Hz (sim_rig), calibrates it with daq
and puts the FrameBlocks at the bus rate (100 blocks/s); every node is a client of the router and subscribes
to the same rig's frames (they all publish status on its key: harmless here). For daq nodes the feeder puts
the simulated RawBlocks instead (the nodes all publish frames on the rig's key). Rig nodes (`--pace 1`) need
no feeder: a sink process subscribes to the rig's raw and truth keys, so that every node's blocks are routed.
Per round: the nodes start, warm up, the feeder runs, and the CPU (user + system) of each node is taken over
`--window-s` once blocks flow. One JSON line at the end: each variant's CPU % of a core per round and the
median.

Not part of `make test` or `make bench`: it runs for minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BLOCK_RATE_HZ = 100.0
READY_S = 600.0  # a node's start: imports, the kernel (compiled anew in a revision's folder), the session
FLOW_S = 3.0    # after the feeder's first block: every node has frames


def _client_args(port: int) -> list[str]:
    return ["--zenoh-cfg", 'mode:"client"', "--zenoh-cfg", f'connect/endpoints:["tcp/127.0.0.1:{port}"]',
            "--zenoh-cfg", "listen/endpoints:[]"]


def proc_cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def parse_variant(text: str) -> tuple[str, list[str]]:
    """'tree' or a revision, then optionally ':ARG,ARG' -> (source, extra monitor args)."""
    source, _, extra = text.partition(":")
    if not source:
        raise argparse.ArgumentTypeError(f"--variant: no source in {text!r} (tree or a git revision)")
    return source, [a for a in extra.split(",") if a]


NODES = ("monitor", "daq", "rig")
NODE_ARGS = {"monitor": ["--no-incidents"], "daq": [], "rig": ["--pace", "1", "--wait-subscribers-s", "0"]}


def feed(duration_s: float, zenoh_args: list[str], node: str = "monitor") -> None:
    """The feeder: simulated, calibrated frames (raw blocks for daq nodes) put at the bus rate; prints 'start'
    at its first block. For rig nodes a sink of the rig's raw and truth instead, 'start' once both flow."""
    import numpy as np

    from bus import ambguard_pb2 as pb
    from bus import codec, keys
    from bus.session import Publisher, add_zenoh_args, session_from_args
    from daq.calibration import Calibration, Frame
    from daq.node import frame_payload
    from monitor.frames import frames_from_raw
    from rigconfig import load_rig
    from sim_rig.simulator import Simulator

    p = argparse.ArgumentParser()
    add_zenoh_args(p)
    a = p.parse_args(zenoh_args)
    rig = load_rig()
    if node == "rig":
        _sink(duration_s, a, rig.rig_id)
        return
    cal = Calibration.from_rig(rig)
    chans = tuple(cal.frame_channels)
    sim = Simulator(rig, seed=3, speed_hz=28.0)
    fs = rig.controller.sample_rate_hz
    raw = sim.advance(int(duration_s * fs)).raw
    if node == "daq":
        n = codec.DEFAULT_BLOCK_SAMPLES
        blocks = np.ascontiguousarray(raw[:, : raw.shape[1] // n * n], dtype=np.float32)
        payloads = [codec.encode_block(pb.RawBlock, codec.make_header(rig.rig_id, i + 1, i * n / fs, "sim_rig"), fs,
                                       np.ascontiguousarray(blocks[:, i * n:(i + 1) * n]), codec.RAW_CHANNELS)
                    for i in range(blocks.shape[1] // n)]
        key, msg_type = keys.raw(rig.rig_id), pb.RawBlock
    else:
        frames = list(frames_from_raw(cal, raw, 0.0, fs, first_sequence=1))
        no_faults = np.zeros(8, dtype=np.uint32)
        payloads = (frame_payload(rig.rig_id, Frame(f.sequence, f.t0_s, f.sample_rate_hz, f.data, f.channel_faults,
                                                    no_faults, f.gap_before, 0), chans) for f in frames)
        key, msg_type = keys.frames(rig.rig_id), pb.FrameBlock
    with session_from_args(a) as s:
        pub = Publisher(s, key, msg_type)
        time.sleep(1.0)  # routes to the nodes
        print("start", flush=True)
        t0 = time.monotonic()
        for i, payload in enumerate(payloads):
            pub.put_encoded(payload)
            lag = t0 + (i + 1) / BLOCK_RATE_HZ - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        pub.close()


def _sink(duration_s: float, a: argparse.Namespace, rig_id: str) -> None:
    """Subscribers on the rig's raw and truth (counting only), 'start' once both have had a block."""
    import threading

    from bus import keys
    from bus.session import session_from_args

    got = {keys.raw(rig_id): threading.Event(), keys.truth(rig_id): threading.Event()}
    with session_from_args(a) as s:
        subs = [s.declare_subscriber(k, lambda sample, e=e: e.set()) for k, e in got.items()]
        deadline = time.monotonic() + READY_S
        while not all(e.is_set() for e in got.values()) and time.monotonic() < deadline:
            time.sleep(0.05)
        print("start", flush=True)
        time.sleep(duration_s)
        for sub in subs:
            sub.undeclare()


def _wait_ready(logs: list[Path], procs: list) -> None:
    """Until every node has printed its start line (after its kernel is ready and its service started)."""
    deadline = time.monotonic() + READY_S
    while time.monotonic() < deadline:
        for p, log in zip(procs, logs, strict=True):
            if p.poll() is not None:
                raise SystemExit(f"bench.node_cpu: a node exited ({p.returncode}), see {log}")
        if all(b" ready on rig " in log.read_bytes() for log in logs):
            time.sleep(1.0)
            return
        time.sleep(0.5)
    raise SystemExit(f"bench.node_cpu: the nodes were not ready in {READY_S:g} s")


def _tree(source: str, tmp: Path) -> Path:
    if source == "tree":
        return REPO
    d = tmp / source.replace("/", "_").replace("~", "-")
    if not d.exists():
        d.mkdir(parents=True)
        archive = subprocess.run(["git", "-C", str(REPO), "archive", source], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(d)], input=archive, check=True)
    return d


def measure(variants: list[tuple[str, list[str]]], window_s: float, rounds: int, out_dir: Path, report=print,
            node: str = "monitor") -> dict:
    import zenoh

    from bus.session import apply_session_defaults, free_port

    names = [f"{src}{':' + ','.join(extra) if extra else ''}" for src, extra in variants]
    if len(set(names)) != len(names):
        raise SystemExit("bench.node_cpu: each --variant once")
    res: dict[str, list[float]] = {n: [] for n in names}
    with tempfile.TemporaryDirectory(prefix="node-cpu-") as tmp:
        trees = [_tree(src, Path(tmp)) for src, _ in variants]
        for r in range(rounds):
            port = free_port()
            conf = apply_session_defaults(zenoh.Config())
            conf.insert_json5("mode", '"router"')
            conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
            conf.insert_json5("scouting/multicast/enabled", "false")
            router = zenoh.open(conf)
            nodes = []
            try:
                for i, ((_, extra), tree) in enumerate(zip(variants, trees, strict=True)):
                    log = open(out_dir / f"node-{i}.log", "wb")
                    argv = [sys.executable, "-m", "ambguard.cli", node, *NODE_ARGS[node], *extra, *_client_args(port)]
                    nodes.append((subprocess.Popen(argv, cwd=tree, stdout=log, stderr=subprocess.STDOUT), log))
                _wait_ready([out_dir / f"node-{i}.log" for i in range(len(nodes))], [p for p, _ in nodes])
                feeder = subprocess.Popen([sys.executable, "-m", "bench.node_cpu", "--feed", node, str(window_s + 20),
                                           *_client_args(port)], cwd=REPO, stdout=subprocess.PIPE)
                try:
                    line = feeder.stdout.readline()
                    if line.strip() != b"start":
                        raise SystemExit(f"bench.node_cpu: the feeder did not start ({line!r})")
                    time.sleep(FLOW_S)
                    c0, t0 = [proc_cpu_s(p.pid) for p, _ in nodes], time.monotonic()
                    time.sleep(window_s)
                    c1, t1 = [proc_cpu_s(p.pid) for p, _ in nodes], time.monotonic()
                finally:
                    feeder.kill()
                    feeder.wait()
            finally:
                for p, log in nodes:
                    p.terminate()
                    try:
                        p.wait(30)
                    except subprocess.TimeoutExpired:
                        p.kill()
                    log.close()
                router.close()
            for n, a, b in zip(names, c0, c1, strict=True):
                res[n].append(round(100.0 * (b - a) / (t1 - t0), 2))
            report(f"round {r + 1}/{rounds}, load {os.getloadavg()[0]:.1f}: "
                   + ", ".join(f"{n} {res[n][-1]:.2f} %" for n in names))
    return {"node": node, "window_s": window_s, "rounds": rounds, "cpu_percent": res,
            "median": {n: sorted(v)[len(v) // 2] for n, v in res.items()}, "load_avg": os.getloadavg()}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--feed"]:
        feed(float(argv[2]), argv[3:], argv[1])
        return 0
    p = argparse.ArgumentParser(prog="python -m bench.node_cpu", description=__doc__.splitlines()[0])
    p.add_argument("--node", choices=NODES, default="monitor", help="which node to run (default monitor)")
    p.add_argument("--variant", action="append", type=parse_variant, default=None,
                   help="tree, or a git revision, optionally :ARG,ARG (node arguments); repeat (default: "
                        "tree and tree:--status-hz=20, monitor nodes)")
    p.add_argument("--window-s", type=float, default=30.0, help="CPU window per round (default 30)")
    p.add_argument("--rounds", type=int, default=3, help="rounds (default 3)")
    p.add_argument("-o", "--out", default="runs/node-cpu", help="folder for the nodes' logs (default runs/node-cpu)")
    a = p.parse_args(argv)
    if not a.window_s > 0 or a.rounds < 1:
        p.error("--window-s must be > 0 and --rounds >= 1")
    if a.variant is None and a.node != "monitor":
        p.error("--variant twice or more for daq and rig nodes")
    variants = a.variant or [("tree", []), ("tree", ["--status-hz=20"])]
    if len(variants) < 2:
        p.error("at least two --variant to compare")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    print(json.dumps(measure(variants, a.window_s, a.rounds, out, report=lambda s: print(s, flush=True), node=a.node)),
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
