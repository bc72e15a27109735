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
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_codec

from affosmc.base.laws import DEFAULT_LAW, ONLINE
from affosmc.emulator.scenario import Scenario
from affosmc.tools import bench
from affosmc.tools.transport import select_transport

TARGET_P99_US = 300.0  # daemon processing latency p99
TARGET_MISSED = 0  # sample sets missed
TARGET_CODEC_SPEEDUP = 5.0  # codec vs cantools + E2E


def _line(name: str, value: str, target: str, ok: bool | None) -> str:
    verdict = "" if ok is None else ("met" if ok else "NOT met")
    return f"{name:<42}{value:>16}  {target:<14}{verdict}"


def core_processing_us(n_sets: int = 10_000) -> tuple[float, float, float]:
    """Bus-free: DaemonCore.process (the daemon's core) on the frame that completes a sample set, p50/p99/max (us).

    What the daemon's own code costs per sample set (supervision, firmware step, encoding),
    without the transport's send, on the same machine as the bench.
    """
    import time

    import can
    import numpy as np

    from affosmc.daemon.loop import core_from_settings
    from affosmc.daemon.settings import parse_settings
    from affosmc.dbc import registry
    from affosmc.dbc.codec import FrameCodec

    ctl = core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "bench"}}))
    acc, stroke = FrameCodec(registry.SENSOR_ACCEL), FrameCodec(registry.SENSOR_STROKE)
    rng = np.random.default_rng(0)
    times = np.empty(n_sets)
    for n in range(n_sets + 500):
        t = n * acc.cycle_time_s
        a = can.Message(arbitration_id=acc.frame_id, data=acc.encode(rng.normal(0, 1, 4), n), timestamp=t,
                        is_extended_id=False)
        s = can.Message(arbitration_id=stroke.frame_id, data=stroke.encode(rng.normal(0, 0.005, 4), n),
                        timestamp=t, is_extended_id=False)
        ctl.process(t, a)
        t0 = time.perf_counter()
        ctl.process(t, s)
        if n >= 500:  # after warm-up
            times[n - 500] = time.perf_counter() - t0
    us = times * 1e6
    return float(np.percentile(us, 50)), float(np.percentile(us, 99)), float(us.max())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="scenario seconds (default 60)")
    parser.add_argument("--controller", default=DEFAULT_LAW, choices=ONLINE)
    parser.add_argument("--out", help="keep the run's files here (default: a temporary directory)")
    parser.add_argument("--ticks", type=int, default=20_000, help="codec timing calls (default 20000)")
    args = parser.parse_args(argv)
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
    c50, c99, cmax = core_processing_us()
    print(_line("daemon core per sample set, bus-free p50 [us]", f"{c50:.1f}", "", None))
    print(_line("daemon core per sample set, bus-free p99 [us]", f"{c99:.1f}", f"<= {TARGET_P99_US:.0f}",
                c99 <= TARGET_P99_US))
    print(_line("daemon core per sample set, bus-free max [us]", f"{cmax:.1f}", "", None))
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
