"""Loop benchmark: daemon and emulator as two processes over the loopback hub (or vcan0), figures vs targets.

One ``affosmc bench`` run of the daemon's default law (default 60 s, ``--duration`` for shorter), then:

- daemon processing latency p50/p99/max (last sensor frame of a sample set -> its DamperCommand
  sent, from the daemon's stats file), command period jitter p99, sample sets missed at 500 Hz,
  frames lost on the bus (counter gaps in the recorded log), fail-safe commands in the scenario;
- CPU of each process (``getrusage(RUSAGE_CHILDREN)`` deltas as each child is reaped: start-up
  and JIT included) and of the daemon's loop alone (its stats ``cpu_s``), in % of one core;
- the DBC-derived codec against plain cantools per control tick (``bench_codec.py``).

Run: ``.venv/bin/python benchmarks/bench_loop.py [--duration S] [--out DIR]``. Prints figures and
targets side by side; not a test (timing figures on a shared machine vary).

``--bus-free [--compare REV] [--rounds N] [--sets N]``: only the daemon core's bus-free cost per
sample set, as the daemon runs it (heap frozen, no collector, at the daemon's bench SCHED_FIFO
priority where permitted): p50/p99/p99.9/max of wall and of thread CPU time per set. With
``--compare REV`` (a commit, ``main``) each round runs one fresh process on REV's sources (``git
archive``) and one on this checkout's, alternately, with the same harness: both in one run, with
the load average before each.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_codec
import numpy as np
from other_tree import ROOT, export, git, run_child

from affosmc.base.laws import DEFAULT_LAW, ONLINE
from affosmc.emulator.scenario import Scenario
from affosmc.tools import bench
from affosmc.tools.transport import select_transport

TARGET_P99_US = 300.0  # daemon processing latency p99
TARGET_BUS_FREE_P99_US = 100.0  # the daemon's own code per sample set, bus-free (issue 10)

TARGET_MISSED = 0  # sample sets missed
TARGET_CODEC_SPEEDUP = 5.0  # codec vs cantools + E2E


def _line(name: str, value: str, target: str, ok: bool | None) -> str:
    verdict = "" if ok is None else ("met" if ok else "NOT met")
    return f"{name:<42}{value:>16}  {target:<14}{verdict}"


def core_per_set(n_sets: int = 20_000, as_daemon: bool = True, fifo_priority: int = 8) -> dict[str, float]:
    """Bus-free: ``DaemonCore.process`` (the daemon's core: supervision, firmware step, encoding) on the
    frame that completes a sample set, p50/p99/p99.9/max of wall and of thread CPU time (us).

    What the daemon's own code costs per sample set, without the transport, on the same machine as
    the bench. The frames are made beforehand (not timed); every frame goes through the core, the
    one that completes a set is timed. ``as_daemon``: as the daemon runs it, heap frozen and
    collector off (``realtime.gc_freeze``, its default) at SCHED_FIFO ``fifo_priority`` (the bench's
    daemon priority) where permitted; else plain (collector on, normal scheduling).
    """
    import time

    import can
    import numpy as np

    from affosmc.base import realtime
    from affosmc.daemon.loop import core_from_settings
    from affosmc.daemon.settings import parse_settings
    from affosmc.dbc import registry
    from affosmc.dbc.codec import FrameCodec

    ctl = core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "bench"}}))
    ctl.warm_up()
    acc, stroke = FrameCodec(registry.SENSOR_ACCEL), FrameCodec(registry.SENSOR_STROKE)
    rng = np.random.default_rng(0)
    warm = 500
    frames = []
    for n in range(n_sets + warm):
        t = n * acc.cycle_time_s
        frames.append((t, can.Message(arbitration_id=acc.frame_id, data=acc.encode(rng.normal(0, 1, 4), n),
                                      timestamp=t, is_extended_id=False),
                       can.Message(arbitration_id=stroke.frame_id, data=stroke.encode(rng.normal(0, 0.005, 4), n),
                                   timestamp=t, is_extended_id=False)))
    wall = np.empty(n_sets)
    cpu = np.empty(n_sets)
    clock, thread = time.perf_counter_ns, time.thread_time_ns
    with realtime.fifo_while(fifo_priority if as_daemon else 0) as fifo, realtime.no_gc(as_daemon):
        for i, (t, a, s) in enumerate(frames):
            ctl.process(t, a)
            c0, w0 = thread(), clock()
            ctl.process(t, s)
            w1, c1 = clock(), thread()
            if i >= warm:
                wall[i - warm] = w1 - w0
                cpu[i - warm] = c1 - c0
    out: dict[str, float] = {"fifo": float(fifo), "sets": float(n_sets)}
    for name, ns in (("wall", wall), ("cpu", cpu)):
        us = ns * 1e-3
        out.update({f"{name}_p50_us": float(np.percentile(us, 50)), f"{name}_p99_us": float(np.percentile(us, 99)),
                    f"{name}_p999_us": float(np.percentile(us, 99.9)), f"{name}_max_us": float(us.max())})
    return out


# Runs in the child on the tree TREE (other_tree.IMPORT_TREE first), with this harness.
_CHILD = r'''
sys.path.insert(0, HARNESS)
import bench_loop
print(json.dumps({"daemon": bench_loop.core_per_set(SETS), "plain": bench_loop.core_per_set(SETS, as_daemon=False)}))
'''


def _measure_tree(tree: Path, n_sets: int) -> dict[str, dict[str, float]]:
    result: dict[str, dict[str, float]] = run_child(tree, _CHILD, HARNESS=str(Path(__file__).resolve().parent),
                                                    SETS=n_sets)
    return result


def bus_free(compare: str | None, rounds: int, n_sets: int) -> int:
    """``--bus-free``: the core per sample set, this checkout (and ``compare``'s, alternately)."""
    cols = ("wall_p50_us", "wall_p99_us", "wall_p999_us", "wall_max_us", "cpu_p50_us", "cpu_p99_us", "cpu_p999_us")
    heads = ("p50", "p99", "p99.9", "max", "cpu p50", "cpu p99", "cpu p99.9")
    how = {"daemon": "as the daemon (FIFO 8, no collector)", "plain": "plain (collector on, SCHED_OTHER)"}
    with tempfile.TemporaryDirectory(prefix="bench-loop-") as tmp:
        sides: dict[str, Path] = {}
        if compare:
            sides[f"{compare} ({git('rev-parse', '--short', compare)})"] = export(compare, Path(tmp) / "a")
        sides[f"this ({git('describe', '--always', '--dirty')})"] = ROOT
        print(f"daemon core per sample set, bus-free, {n_sets} sets a process; us, wall and thread CPU time")
        print(f"{'round':>5}  {'side':28}{'mode':>7}{''.join(f'{h:>10}' for h in heads)}  load 1/5/15 min")
        rows: dict[tuple[str, str], list[dict[str, float]]] = {(n, m): [] for n in sides for m in how}
        for i in range(rounds):
            for name, tree in sides.items():
                load = "/".join(f"{x:.2f}" for x in os.getloadavg())
                both = _measure_tree(tree, n_sets)
                for mode, r in both.items():
                    rows[(name, mode)].append(r)
                    fifo = "" if mode == "plain" or r["fifo"] else " (FIFO refused)"
                    print(f"{i + 1:>5}  {name:28}{mode:>7}{''.join(f'{r[c]:>10.1f}' for c in cols)}  {load}{fifo}",
                          flush=True)
    print(f"median of {rounds} rounds; target: wall p99 <= {TARGET_BUS_FREE_P99_US:g} us; modes: "
          + "; ".join(f"{m} = {h}" for m, h in how.items()))
    med = {key: {c: float(np.median([r[c] for r in rs])) for c in cols} for key, rs in rows.items()}
    for (name, mode), m in med.items():
        ok = "met" if m["wall_p99_us"] <= TARGET_BUS_FREE_P99_US else "NOT met"
        print(f"{'med':>5}  {name:28}{mode:>7}{''.join(f'{m[c]:>10.1f}' for c in cols)}  {ok}")
    names = list(sides)
    if len(names) == 2:
        for mode in how:
            a, b = med[(names[0], mode)], med[(names[1], mode)]
            ratios = "".join(f"{b[c] / a[c]:>10.2f}" for c in cols)
            print(f"{'ratio':>5}  {'this / ' + str(compare):28}{mode:>7}{ratios}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="scenario seconds (default 60)")
    parser.add_argument("--controller", default=DEFAULT_LAW, choices=ONLINE)
    parser.add_argument("--out", help="keep the run's files here (default: a temporary directory)")
    parser.add_argument("--ticks", type=int, default=20_000, help="codec timing calls (default 20000)")
    parser.add_argument("--bus-free", action="store_true", help="only the core per sample set, bus-free (no bench)")
    parser.add_argument("--compare", metavar="REV", help="with --bus-free: also REV's sources, alternately")
    parser.add_argument("--rounds", type=int, default=3, help="with --bus-free: rounds (default 3)")
    parser.add_argument("--sets", type=int, default=20_000, help="with --bus-free: sets a process (default 20000)")
    args = parser.parse_args(argv)
    if args.bus_free:
        return bus_free(args.compare, args.rounds, args.sets)
    scenario = Scenario(duration_s=args.duration, speeds_kmh=(20.0,), settle_s=min(2.0, args.duration / 4))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        with select_transport(log_file=out / "hub.log") as tr:
            print(tr.describe())
            r = bench.bench_run(tr, args.controller, 20.0, scenario, out)
        lp, st = r.loop, r.daemon_stats
        run_s = scenario.duration_s + bench.PRE_ROLL_S
        print(f"{args.controller}, road {scenario.road}, 20 km/h, {scenario.duration_s:g} s scenario "
              f"(+{bench.PRE_ROLL_S:g} s pre-roll), log {r.log if args.out else '(temporary)'}")
        print(f"{'figure':<42}{'measured':>16}  {'target':<14}")
        p99 = float(lp["latency_p99_us"] or 0.0)
        print(_line("daemon latency p50 [us]", f"{lp['latency_p50_us']:.0f}", "", None))
        print(_line("daemon latency p99 [us]", f"{p99:.0f}", f"<= {TARGET_P99_US:.0f}", p99 <= TARGET_P99_US))
        print(_line("daemon latency max [us]", f"{lp['latency_max_us']:.0f}", "", None))
        print(_line("  of it in the daemon (recv -> sent) p50 [us]", f"{st.get('processing_p50_us', 0):.0f}", "", None))
        print(_line("  of it in the daemon (recv -> sent) p99 [us]", f"{st.get('processing_p99_us', 0):.0f}",
                    f"<= {TARGET_P99_US:.0f}", st.get("processing_p99_us", 0) <= TARGET_P99_US))
        print(_line("command period jitter p99 [us]", f"{lp['period_jitter_p99_us']:.0f}", "", None))
        missed = int(lp["samples_missed"] or 0)
        print(_line("sample sets missed at 500 Hz", f"{missed} of {lp['samples']}", f"{TARGET_MISSED}",
                    missed <= TARGET_MISSED))
        print(_line("frames lost on the bus (counter gaps)", f"{lp['frames_lost']}", "0", lp["frames_lost"] == 0))
        print(_line("fail-safe commands in the scenario", f"{lp['failsafe_commands_in_scenario']}", "0",
                    lp["failsafe_commands_in_scenario"] == 0))
        print(_line("daemon loop rate [Hz]", f"{st.get('loop_rate_hz', 0):.0f}", "", None))
        print(_line("daemon CPU, loop only [% of a core]", f"{100 * st.get('cpu_s', 0) / run_s:.1f}", "", None))
        print(_line("daemon CPU, whole process [% of a core]", f"{100 * r.cpu_s['daemon'] / r.cpu_s['wall']:.1f}",
                    "", None))
        print(_line("emulator CPU, whole process [% of a core]", f"{100 * r.cpu_s['emulator'] / run_s:.1f}",
                    "", None))
        print(_line("bus load measured [%]", f"{r.analysis.busload_percent:.2f}" if r.analysis else "-", "<= 40",
                    bool(r.analysis and (r.analysis.busload_percent or 0) <= 40.0)))
    codec_tick, cantools_tick, e2e_tick = bench_codec.make_ticks()
    for mode, core in (("as the daemon", core_per_set()), ("plain", core_per_set(as_daemon=False))):
        p99 = core["wall_p99_us"]
        print(_line(f"core per set, bus-free, {mode}: p50 [us]", f"{core['wall_p50_us']:.1f}", "", None))
        print(_line(f"core per set, bus-free, {mode}: p99 [us]", f"{p99:.1f}", f"<= {TARGET_BUS_FREE_P99_US:.0f}",
                    p99 <= TARGET_BUS_FREE_P99_US))
        print(_line(f"core per set, bus-free, {mode}: p99.9 [us]", f"{core['wall_p999_us']:.1f}", "", None))
        print(_line(f"core per set, bus-free, {mode}: max [us]", f"{core['wall_max_us']:.1f}", "", None))
    t_codec = bench_codec.per_tick_s(codec_tick, args.ticks)
    t_ct = bench_codec.per_tick_s(cantools_tick, args.ticks)
    t_e2e = bench_codec.per_tick_s(e2e_tick, args.ticks)
    print(_line("codec per control tick [us]", f"{t_codec * 1e6:.2f}", "", None))
    print(_line("cantools packing only per tick [us]", f"{t_ct * 1e6:.2f}", "", None))
    print(_line("cantools + autosar E2E per tick [us]", f"{t_e2e * 1e6:.2f}", "", None))
    print(_line("codec speed-up vs cantools + E2E", f"{t_e2e / t_codec:.1f}x", f">= {TARGET_CODEC_SPEEDUP:g}x",
                t_e2e / t_codec >= TARGET_CODEC_SPEEDUP))
    print(_line("codec speed-up vs cantools packing only", f"{t_ct / t_codec:.1f}x", "", None))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
