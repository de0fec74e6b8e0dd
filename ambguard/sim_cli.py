"""`ambguard sim …`: the paper's run-up/coast-down sweep and shock experiments on the simulated rig,
optionally with the monitor (and re-levitation) in process."""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from bus import keys
from rigconfig import add_rig_arg, load_rig


def configure(parser) -> None:
    sub = parser.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    sub.required = True

    def common(p):
        add_rig_arg(p)
        p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
        p.add_argument("--out", metavar="NPZ", help="write the run (channels and summary) to this .npz file")
        p.add_argument("--plot", metavar="PNG", help="write a plot to this PNG file")
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")

    p = sub.add_parser("sweep", help="run-up 0→40 Hz then coast-down; contact bands at TDB1 (paper §2.2, §3.3)")
    common(p)
    p.add_argument("--ramp", type=float, default=None, metavar="HZ_PER_S",
                   help="speed ramp (default 0.1 Hz/s, sim_rig.scenarios.DEFAULT_SWEEP_RAMP_HZ_PER_S: quasi-steady; the "
                        "run-up rub outlives its analytic end by about 0.5·ramp^(2/3) Hz, sim_rig/CALIBRATION.md)")
    p.add_argument("--start-hz", type=float, default=0.0, help="lowest speed (default 0 Hz, as in the paper)")
    p.add_argument("--top-hz", type=float, default=40.0, help="highest speed (default 40 Hz, as in the paper)")
    p.set_defaults(_sim=_sweep)

    p = sub.add_parser("shock", help="shock of §2.3 from contact-free whirl at constant speed")
    common(p)
    p.add_argument("--speed", type=float, required=True, metavar="HZ", help="rotor speed (Hz)")
    p.add_argument("--shock-phase-deg", type=float, default=0.0, metavar="D",
                   help="rotor angle after the keyphasor at which the shock starts (default 0)")
    p.add_argument("--duration-s", type=float, default=None, metavar="S",
                   help="seconds simulated after the shock (default 2; the last second is judged; with "
                        "--relevitate at most this long, default 6)")
    p.add_argument("--settle-s", type=float, default=1.6, help="contact-free run before the shock (default 1.6 s)")
    g = p.add_argument_group("recording", "the run as an MCAP recording in the recorder's layout (raw, truth, "
                             "daq's frames, events; rig and calibration embedded): it replays through "
                             "`ambguard daq --source replay`, `ambguard monitor --replay` and the viewer")
    g.add_argument("--mcap", metavar="FILE", help="write the run to this .mcap file (replaced if it exists)")
    g.add_argument("--mcap-from-s", type=float, default=None, metavar="S",
                   help="start the recording at this source time, as a recorder started late (default: the start)")
    g.add_argument("--mcap-to-s", type=float, default=None, metavar="S",
                   help="end the recording at this source time (default: the end of the run)")
    g.add_argument("--mcap-topics", type=_topic_list, default=MCAP_TOPICS, metavar="LIST",
                   help=f"comma-separated topics to write, of {','.join(MCAP_TOPICS)} (default: all)")
    g.add_argument("--mcap-truth", type=_name_list, default=None, metavar="NAMES",
                   help="comma-separated truth channels to keep (default: all), e.g. TDB1_x,TDB1_y,TDB1_fn")
    p.add_argument("--monitor", action="store_true",
                   help="run the monitor core in process on the run's frames (as daq publishes them) and add its "
                        "events, persistent-contact alarms, detection latency against truth and false alarms to the "
                        "output (with --mcap its events and status are recorded too)")
    p.add_argument("--relevitate", metavar="METHOD", choices=RELEVITATE_CHOICES, default=None,
                   help="run the closed loop in process (ambguard.closed_loop: daq calibration, monitor core, "
                        "supervisor, the rig's command book) with this re-levitation method, of "
                        f"{', '.join(RELEVITATE_CHOICES)} (none: the same loop with the supervisor off), and add "
                        "its figures judged from truth: recovered, recovery_time_s, whirl_cycles_to_free, "
                        "contact_time_s, friction_work_j, peak_compensation_a, ...; the run lasts until 1 s "
                        "after the compensation ended, at most --duration-s after the shock (default then 6 s)")
    p.set_defaults(_sim=_shock)


MCAP_TOPICS = ("raw", "truth", "frames", "events", "status")  # status: only with --monitor
RELEVITATE_CHOICES = ("occ", "smc_hold", "pssc", "smc", "pssc_step", "none")  # relevitate.settings.METHODS + none


def _name_list(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {text!r}")
    return names


def _topic_list(text: str) -> tuple[str, ...]:
    names = _name_list(text)
    unknown = [n for n in names if n not in MCAP_TOPICS]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown topic(s) {', '.join(unknown)}; choose from {', '.join(MCAP_TOPICS)}")
    return names


def _progress(label):
    if not sys.stderr.isatty():
        return None
    t0 = time.perf_counter()

    def show(share):
        n = int(share * 30)
        sys.stderr.write(f"\r{label} [{'#' * n}{'.' * (30 - n)}] {share * 100:5.1f}%  {time.perf_counter() - t0:5.1f} s")
        if share >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def _sweep(args, rig) -> dict:
    from sim_rig.scenarios import DEFAULT_SWEEP_RAMP_HZ_PER_S, sweep_run

    if args.ramp is None:
        args.ramp = DEFAULT_SWEEP_RAMP_HZ_PER_S
    if not args.ramp > 0:
        raise SystemExit(f"ambguard sim sweep: --ramp must be > 0 Hz/s, got {args.ramp}")
    if not 0 <= args.start_hz < args.top_hz <= rig.speed.max_hz:
        raise SystemExit(f"ambguard sim sweep: need 0 <= --start-hz < --top-hz <= {rig.speed.max_hz} Hz "
                         f"(the rig's speed.max_hz), got {args.start_hz} and {args.top_hz}")
    r = sweep_run(rig, args.ramp, args.start_hz, args.top_hz, seed=args.seed, progress=_progress("sweep"))
    out = r.summary()
    if args.out:
        np.savez_compressed(args.out, speed_up_hz=r.speed_up, radius_tdb1_up_m=r.radius_up_m,
                            radius_s1s2_up_m=r.radius_s12_up_m, contact_up=r.contact_up,
                            speed_down_hz=r.speed_down, radius_tdb1_down_m=r.radius_down_m,
                            radius_s1s2_down_m=r.radius_s12_down_m, contact_down=r.contact_down,
                            summary=json.dumps(out))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axs = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        st = slice(None, None, 10)
        for ax, up, dn, lab in ((axs[0], r.radius_up_m, r.radius_down_m, "TDB1"),
                                (axs[1], r.radius_s12_up_m, r.radius_s12_down_m, "S1/S2")):
            ax.plot(r.speed_up[st], up[st] * 1e3, lw=0.4, label="run-up")
            ax.plot(r.speed_down[st], dn[st] * 1e3, lw=0.4, label="coast-down")
            ax.axhline(rig.tdb("TDB1").clearance_m * 1e3, color="k", ls=":")
            ax.set_ylabel(f"{lab} radius mm")
        axs[0].legend()
        axs[0].set_title(f"sweep {args.ramp} Hz/s: bi-stable band {out['bistable_band_hz']} Hz")
        axs[1].set_xlabel("speed Hz")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=100)
    return out


def _shock(args, rig) -> dict:
    from sim_rig.scenarios import shock_run

    if not 0 < args.speed <= rig.speed.max_hz:
        raise SystemExit(f"ambguard sim shock: --speed must be in (0, {rig.speed.max_hz}] Hz (the rig's "
                         f"speed.max_hz), got {args.speed}")
    if args.duration_s is None:
        args.duration_s = 6.0 if args.relevitate else 2.0
    if not args.duration_s >= 1.0:
        raise SystemExit(f"ambguard sim shock: --duration-s must be >= 1 s (the last second is judged), got {args.duration_s}")
    if not args.settle_s >= 0:
        raise SystemExit(f"ambguard sim shock: --settle-s must be >= 0, got {args.settle_s}")

    if args.mcap is not None and not args.mcap.endswith(".mcap"):
        raise SystemExit(f"ambguard sim shock: --mcap {args.mcap}: a recording's name ends in .mcap")
    if args.mcap_from_s is not None and not 0 <= args.mcap_from_s < args.settle_s + args.duration_s:
        raise SystemExit(f"ambguard sim shock: --mcap-from-s must be in [0, {args.settle_s + args.duration_s}) s "
                         f"(the run), got {args.mcap_from_s}")
    if args.mcap_to_s is not None and not (args.mcap_from_s or 0.0) < args.mcap_to_s:
        raise SystemExit(f"ambguard sim shock: --mcap-to-s must be after --mcap-from-s (or 0), got {args.mcap_to_s}")

    if args.relevitate:
        return _shock_relevitate(args, rig)
    r = shock_run(rig, args.speed, args.shock_phase_deg, args.duration_s, args.settle_s, seed=args.seed,
                  progress=_progress("shock"))
    out = r.summary()
    b = r.block
    if args.mcap or args.monitor:
        rec, mon = _record_and_monitor(args, rig, r)
        if rec is not None:
            out["mcap"] = rec
        if mon is not None:
            out["monitor"] = mon
    if args.out:
        np.savez_compressed(args.out, t_s=b.t_s, raw=b.raw, raw_names=np.array(b.raw_names),
                            truth=b.truth, truth_names=np.array(b.truth_names), summary=json.dumps(out))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axs = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        t = b.t_s
        axs[0].plot(t, np.hypot(b.channel("TDB1_x"), b.channel("TDB1_y")) * 1e3, lw=0.5, label="TDB1")
        axs[0].plot(t, np.hypot(b.channel("S1S2_x"), b.channel("S1S2_y")) * 1e3, lw=0.5, label="S1/S2")
        axs[0].axhline(rig.tdb("TDB1").clearance_m * 1e3, color="k", ls=":")
        axs[0].set_ylabel("radius mm")
        axs[0].legend()
        axs[1].plot(t, b.channel("TDB1_fn"), lw=0.5)
        axs[1].set_ylabel("fn TDB1 N")
        for name in ("AMB1_A", "AMB1_B", "AMB2_A", "AMB2_B"):
            axs[2].plot(t, b.channel(name), lw=0.4, label=name)
        axs[2].set_ylabel("control current A")
        axs[2].set_xlabel("t s")
        axs[0].set_title(f"{args.speed} Hz, shock at {r.shock_time_s:.3f} s, phase {args.shock_phase_deg}°: "
                         f"contact fraction {r.contact_fraction:.2f}")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=100)
    return out


def _shock_relevitate(args, rig) -> dict:
    """The shock with re-levitation in the loop (ambguard.closed_loop); its RunResult summary, judged from truth.
    none: the same loop with the supervisor's mode off, its 'after activation' figures then counted from the shock."""
    from ambguard.closed_loop import run_shock_with_relevitation

    other = [o for o, v in (("--mcap", args.mcap), ("--monitor", args.monitor), ("--out", args.out),
                            ("--plot", args.plot)) if v]
    if other:
        raise SystemExit(f"ambguard sim shock: --relevitate does not combine with {', '.join(other)}")
    none = args.relevitate == "none"
    r = run_shock_with_relevitation(rig, args.speed, args.shock_phase_deg, "occ" if none else args.relevitate,
                                    seed=args.seed, settle_s=args.settle_s, max_after_shock_s=args.duration_s,
                                    settings={"mode": "off"} if none else None)
    out = r.summary()
    out["attempts"] = [list(a) for a in out["attempts"]]
    if none:
        out.update(method="none", contact_time_s=r.contact_time_total_s, friction_work_j=r.friction_work_total_j)
    out["relevitate"] = args.relevitate
    return out


def _record_and_monitor(args, rig, r) -> tuple[dict | None, dict | None]:
    """The shock run as daq would have published it (daq.simrecord): through the monitor core in
    process (--monitor), into a recording (--mcap), or both (then the monitor's events and status are
    recorded too). The monitor sees the whole run, the file only its window. For the JSON summary."""
    from bus import ambguard_pb2 as pb
    from bus import codec
    from daq import simrecord

    full = simrecord.SimRun.of(r.block)
    truth_idx = None
    if args.mcap_truth is not None:
        missing = [n for n in args.mcap_truth if n not in full.truth_names]
        if missing:
            raise SystemExit(f"ambguard sim shock: --mcap-truth: no truth channel {', '.join(missing)} "
                             f"(the simulator's are {', '.join(full.truth_names)})")
        truth_idx = [full.truth_names.index(n) for n in args.mcap_truth]
        truth_ch = [codec.Channel(n, full.truth_units[i]) for n, i in zip(args.mcap_truth, truth_idx, strict=True)]
    events = []
    if r.shock_time_s is not None:
        events.append((r.shock_time_s, simrecord.shock_event(rig.rig_id, 1, r.shock_time_s, rig.shock.amplitude_a,
                                                             rig.shock.duration_s, args.shock_phase_deg)))
    mon = None
    if args.monitor:
        from monitor.replay_cli import OfflineMonitor, make_core

        mon = OfflineMonitor(rig, make_core(rig), rig.rig_id)
    from_s = args.mcap_from_s or 0.0
    end_s = full.t0_s + full.raw.shape[1] / full.sample_rate_hz
    to_s = min(end_s, args.mcap_to_s) if args.mcap_to_s is not None else end_s + 1.0
    keep = {getattr(keys, t)(rig.rig_id) for t in args.mcap_topics}
    counts: dict[str, int] = {}

    def stream():
        for key, msg, log_ns in simrecord.sim_messages(rig, full, events=events):
            outs = mon.feed(key, msg, log_ns) if mon is not None else []
            for k, m, ns in ((key, msg, log_ns), *outs):
                t = m.header.source_time_s
                if k not in keep or t < from_s - 1e-9 or t >= to_s - 1e-9:
                    continue
                if truth_idx is not None and type(m) is pb.TruthBlock:
                    m = codec.truth_block(m.header, m.sample_rate_hz, codec.block_array(m)[truth_idx], truth_ch)
                counts[k] = counts.get(k, 0) + 1
                yield k, m, ns

    rec = None
    if args.mcap:
        path = simrecord.write_recording(args.mcap, simrecord.embedded_for(rig), stream())
        rec = {"file": str(path), "source_time_s": [max(from_s, full.t0_s), min(end_s, to_s)], "messages": counts}
    else:
        for _ in stream():
            pass
    return rec, (mon.result() if mon is not None else None)


def run(args) -> int:
    rig = load_rig(args.rig)
    out = args._sim(args, rig)
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    return 0
