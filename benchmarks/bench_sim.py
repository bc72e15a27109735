"""Speed of the offline simulator and of the controller step, figures side by side.

    .venv/bin/python benchmarks/bench_sim.py [--duration 60]

Prints, in one run:
- simulated seconds per wall second of one ``affosmc sim`` scenario (plant +
  the daemon's default law + steppers + sensors) after JIT warm-up, the whole run
  (road, sensor errors, the closed loop, the metrics) and the compiled closed loop alone;
  and per run of the study ``affosmc sim`` runs (every law at both speeds: the laws of a speed
  share its road and sensor errors);
- where a run's time goes: microseconds per 2 ms sample set of each kernel in a compiled
  loop (sensors, the four-corner controller step, the HIL tick = steppers + two RK4 plant
  steps, the two plant steps alone) and of the work outside the loop (preparing the
  run's arrays, the metrics), with the share of each in the whole run;
- cold-start time of a fresh process with an empty numba cache, and of a second
  process that finds the cache (``cache=True``);
- the same plant with passive dampers integrated by SciPy ``solve_ivp`` (RK45,
  the derivative as plain Python: what a user would write instead), and the ratio;
- the per-tick time of the four-corner step of the default law compiled, from Python and
  inside a compiled loop, against ``NUMBA_DISABLE_JIT=1``, and the ratio.

Timings are CPU time of this process (``time.process_time``, the best of several repeats), so
other processes on a shared machine slow them less than wall time; the rate of the whole run is
also given on the wall clock.

Targets: >= 1500x real time per closed-loop run (issue #9; README: >= 500x), >= 50x faster than the SciPy reference,
controller step <= 5 us for four corners (<= 20 us with a command policy, issue #10; the
predictive policy's step is timed too). The machine is shared: run it twice
and read the ratios rather than single figures.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from typing import Any

import numpy as np

from affosmc.base.laws import DEFAULT_LAW

STEP_TIMING = textwrap.dedent(
    """
    import time, numpy as np
    from numba import njit
    from affosmc.base.laws import make_params
    from affosmc.firmware_model import layout as L, step
    from affosmc.base.vehicle import controller_nominal
    from affosmc.base.vehicle import load_vehicle
    p = make_params(LAW, controller_nominal(load_vehicle()), GAINS)
    inp, _, st, out = L.empty_arrays()
    inp[:, L.IN_VALID] = 1.0
    inp[:, L.IN_SPEED_MPS] = 20.0 / 3.6  # the bus's vehicle speed: a law with bus_speed runs its guard
    rng = np.random.default_rng(0)
    acc = rng.normal(0, 1, (N, 4)); stroke = rng.normal(0, 0.005, (N, 4))
    def py_loop():
        for i in range(N):
            inp[:, 0] = acc[i]; inp[:, 1] = stroke[i]
            step(i * 0.002, 0.002, inp, p, st, out)
    py_loop()
    t0 = time.perf_counter(); py_loop(); per_call = (time.perf_counter() - t0) / N
    @njit
    def jit_loop(acc, stroke, inp, p, st, out):
        for i in range(acc.shape[0]):
            for k in range(4):
                inp[k, 0] = acc[i, k]; inp[k, 1] = stroke[i, k]
            step(i * 0.002, 0.002, inp, p, st, out)
    try:
        jit_loop(acc[:10], stroke[:10], inp, p, st, out)
        t0 = time.perf_counter(); jit_loop(acc, stroke, inp, p, st, out); in_jit = (time.perf_counter() - t0) / N
    except Exception:
        in_jit = float("nan")
    print(per_call * 1e6, in_jit * 1e6)
    """
)

COLD_START = ("from affosmc.emulator.scenario import Scenario; from affosmc.tools.sim import simulate; "
              f"simulate({DEFAULT_LAW!r}, 20.0, Scenario(duration_s=1.0, settle_s=0.2))")


def study_speed(duration_s: float, repeats: int = 3) -> tuple[float, int]:
    """``affosmc sim``'s own study (every law at 10 and 20 km/h, the default scenario): simulated
    seconds per CPU second per run, best of ``repeats``, and the number of runs. The laws of a speed
    share its road and sensor errors (built once), as the command does."""
    from affosmc.base.laws import CONTROLLERS
    from affosmc.emulator.scenario import Scenario
    from affosmc.tools.sim import run_study

    scenario = Scenario(duration_s=duration_s)
    run_study(list(CONTROLLERS), Scenario(duration_s=5.0))  # JIT warm-up (or cache load)
    best = math.inf
    for _ in range(repeats):
        c0 = time.process_time()
        rows, _ = run_study(list(CONTROLLERS), scenario)
        best = min(best, time.process_time() - c0)
    return len(rows) * duration_s / best, len(rows)


def sim_speed(duration_s: float, repeats: int = 5) -> tuple[float, float]:
    """Simulated seconds per second of one whole run after a warm-up run: (median wall, best CPU)."""
    from affosmc.emulator.scenario import Scenario
    from affosmc.tools.sim import simulate

    simulate(DEFAULT_LAW, 20.0, Scenario(duration_s=5.0))  # JIT warm-up (or cache load)
    speeds, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        simulate(DEFAULT_LAW, 20.0, Scenario(duration_s=duration_s))
        speeds.append(duration_s / (time.perf_counter() - t0))
        cpu.append(duration_s / (time.process_time() - c0))
    return float(np.median(speeds)), max(cpu)


BREAKDOWN_ROWS = (
    ("sensors", "sample_sensors: 8 channels, noise, quantum"),
    ("controller", "controller step, 4 corners"),
    ("tick", "HIL tick: steppers + 2 RK4 plant steps (1 kHz)"),
    ("plant", "  of which 2 plant_step (RK4, steppers held)"),
    ("rest", "rest of the loop (inputs, trace row, commands)"),
    ("loop", "closed loop, all of it"),
    ("prepare", "outside: prepare_run (params, road, sensor errors)"),
    ("road", "  of which the road (ISO 8608 synthesis)"),
    ("noise", "  of which the sensor errors (biases and noise)"),
    ("metrics", "outside: finish_run (metrics of the trace)"),
    ("run", "whole run (simulate)"),
)


def breakdown(duration_s: float, repeats: int = 7) -> dict[str, float]:
    """CPU microseconds per sample set of each part of one ``simulate`` run (best of ``repeats``)."""
    from affosmc.emulator import plant as P
    from affosmc.emulator.closed_loop import closed_loop
    from affosmc.emulator.hil import PLANT_SUBSTEPS, SENSOR_PERIOD_S, hil_tick
    from affosmc.emulator.road import scenario_road
    from affosmc.emulator.scenario import Scenario
    from affosmc.emulator.sensors import make_sensor_errors, sample_sensors
    from affosmc.emulator.trace import N_T, T_ACC, T_STEP
    from affosmc.firmware_model import layout as L
    from affosmc.firmware_model import step
    from affosmc.firmware_model.kernel import kernel
    from affosmc.tools.sim import finish_run, prepare_run, simulate

    # The timing loops are kernels too, as the closed loop is: no reference counting of their own.

    @kernel
    def sensors_loop(n: int, y: np.ndarray, errors: np.ndarray, sp: np.ndarray, out: np.ndarray) -> None:
        for i in range(n):
            sample_sensors(i, y, errors, sp, out)

    @kernel
    def controller_loop(trace: np.ndarray, inp: np.ndarray, p: np.ndarray, st: np.ndarray, out: np.ndarray) -> None:
        for i in range(trace.shape[0]):  # the run's own accelerations and steps, a stroke from them
            for k in range(4):
                inp[k, L.IN_ACCEL_MPS2] = trace[i, T_ACC + k]
                inp[k, L.IN_STROKE_M] = 1e-3 * trace[i, T_ACC + k]
                inp[k, L.IN_ACTUAL_STEP] = trace[i, T_STEP + k]
                inp[k, L.IN_SPEED_MPS] = 20.0 / 3.6  # the scenario's speed, as the closed loop feeds it
            step(i * SENSOR_PERIOD_S, SENSOR_PERIOD_S, inp, p, st, out)

    @kernel
    def tick_loop(trace: np.ndarray, p: np.ndarray, road: np.ndarray, sp: np.ndarray, x: np.ndarray,
                  u: np.ndarray, ss: np.ndarray, y: np.ndarray, so: np.ndarray, cmd: np.ndarray,
                  valid: np.ndarray) -> None:
        dt = SENSOR_PERIOD_S / PLANT_SUBSTEPS
        for i in range(trace.shape[0]):  # the run's own step commands, every second sample set
            if i % 2 == 1:
                for k in range(4):
                    cmd[k] = trace[i - 1, T_STEP + k]
                valid[:] = 1.0
            hil_tick(i * SENSOR_PERIOD_S, dt, PLANT_SUBSTEPS, (cmd, valid), (p, road, sp), (x, u, ss), (y, so))

    @kernel
    def plant_loop(n: int, p: np.ndarray, road: np.ndarray, x: np.ndarray, u: np.ndarray, y: np.ndarray) -> None:
        dt = SENSOR_PERIOD_S / PLANT_SUBSTEPS
        for i in range(n * PLANT_SUBSTEPS):
            P.plant_step(i * dt, dt, u, (p, road), x, y)

    scenario = Scenario(duration_s=duration_s)
    vehicle = P.load_vehicle()
    run = prepare_run(DEFAULT_LAW, 20.0, scenario, vehicle)
    n = run.n_samples
    trace = np.zeros((n, N_T))
    closed_loop(n, run.ctrl, run.x.copy(), run.p, run.road, run.stepper_params, run.stepper_state.copy(),
                run.sensor_params, run.errors, trace)
    y = P.make_output()
    sens, so, cmd, valid = np.zeros(8), np.zeros(4), np.zeros(4), np.zeros(4)
    inp, _, st, out = L.empty_arrays()
    inp[:, L.IN_VALID] = 1.0

    def timed(fn: Any) -> float:
        fn()  # compile / warm
        best = math.inf
        for _ in range(repeats):
            c0 = time.process_time()
            fn()
            best = min(best, time.process_time() - c0)
        return best * 1e6 / n

    def loop() -> None:
        closed_loop(n, run.ctrl, run.x.copy(), run.p, run.road, run.stepper_params, run.stepper_state.copy(),
                    run.sensor_params, run.errors, np.zeros((n, N_T)))

    def controller() -> None:
        st[:] = 0.0
        controller_loop(trace, inp, run.ctrl, st, out)

    def tick() -> None:
        valid[:] = 0.0
        tick_loop(trace, run.p, run.road, run.stepper_params, run.x.copy(), P.make_input(4.0),
                  run.stepper_state.copy(), y, so, cmd, valid)

    fig = {
        "sensors": timed(lambda: sensors_loop(n, y, run.errors, run.sensor_params, sens)),
        "controller": timed(controller),
        "tick": timed(tick),
        "plant": timed(lambda: plant_loop(n, run.p, run.road, run.x.copy(), P.make_input(4.0), P.make_output())),
        "loop": timed(loop),
        "prepare": timed(lambda: prepare_run(DEFAULT_LAW, 20.0, scenario, vehicle)),
        "road": timed(lambda: scenario_road(scenario.road, 20.0 / 3.6, scenario.duration_s, scenario.seed,
                                            float(vehicle["geometry"]["wheelbase_m"]), scenario.settle_s)),
        "noise": timed(lambda: make_sensor_errors(scenario.seed, n, run.sensor_params)),
        "metrics": timed(lambda: finish_run(run, trace, DEFAULT_LAW, 20.0, scenario)),
        "run": timed(lambda: simulate(DEFAULT_LAW, 20.0, scenario, vehicle)),
    }
    fig["rest"] = fig["loop"] - fig["sensors"] - fig["controller"] - fig["tick"]
    return fig


def scipy_speed(duration_s: float) -> tuple[float, float]:
    """Passive-soft plant by solve_ivp with the plain-Python derivative: sim s per wall s, time points."""
    from scipy.integrate import solve_ivp

    from affosmc.emulator import plant as P
    from affosmc.emulator.road import make_road

    vehicle = P.load_vehicle()
    p = P.build_plant_params(vehicle, load_kg=1800.0, damper_deviation=-0.1, friction_n=75.0)
    road = make_road("D", 20.0 / 3.6, duration_s + 1.0, 1, float(vehicle["geometry"]["wheelbase_m"]))
    u = np.zeros((4, 2))
    dx = np.zeros(P.N_X)
    deriv = getattr(P.plant_deriv, "py_func", P.plant_deriv)  # the same physics, not compiled

    def fun(t: float, x: np.ndarray) -> np.ndarray:
        deriv(t, u, (p, road), x, dx)
        return dx.copy()

    t0 = time.perf_counter()
    sol = solve_ivp(fun, (0.0, duration_s), P.make_state(0.0), method="RK45", rtol=1e-6, atol=1e-9,
                    max_step=0.002)
    wall = time.perf_counter() - t0
    return duration_s / wall, float(sol.t.size)


def step_timing(n: int, disable_jit: bool, law: str = DEFAULT_LAW,
                gains: dict[str, float] | None = None) -> tuple[float, float]:
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1" if disable_jit else "0"}
    code = f"N = {n}\nLAW = {law!r}\nGAINS = {gains or {}!r}\n" + STEP_TIMING
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    per_call, in_jit = (float(v) for v in out.stdout.split())
    return per_call, in_jit


def cold_start() -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", COLD_START], env=env, check=True)
            times.append(time.perf_counter() - t0)
    return times[0], times[1]


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f} (1, 5, 15 min; {os.cpu_count()} cores)"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    parser.add_argument("--scipy-duration", type=float, default=5.0, help="seconds for the SciPy reference")
    args = parser.parse_args(argv)

    print(f"load average at the start: {_load()}", flush=True)
    speed, speed_cpu = sim_speed(args.duration)
    study_rate, study_runs = study_speed(args.duration)
    parts = breakdown(args.duration)
    cold, warm = cold_start()
    scipy_rt, _ = scipy_speed(args.scipy_duration)
    jit_call, jit_inner = step_timing(20000, disable_jit=False)
    py_call, _ = step_timing(2000, disable_jit=True)
    mpc_call, mpc_inner = step_timing(20000, disable_jit=False, law="osmc", gains={"policy": 1.0})

    period_us = 2000.0  # one sample set
    print(f"load average at the end: {_load()}")
    print(f"{'figure':58s} {'measured':>12s} {'target':>10s}")
    label = f"affosmc sim, {DEFAULT_LAW}, {args.duration:g} s run, wall, median of 5 (x real time)"
    print(f"{label:58s} {speed:12.0f} {'>= 1500':>10s}")
    print(f"{'  the same, CPU time, best of 5 (x real time)':58s} {speed_cpu:12.0f} {'>= 1500':>10s}")
    label = f"  affosmc sim's study, {study_runs} runs (all laws, 2 speeds), per run, CPU"
    print(f"{label:58s} {study_rate:12.0f} {'>= 1500':>10s}")
    label = "  the compiled closed loop alone, CPU (x real time)"
    print(f"{label:58s} {period_us / parts['loop']:12.0f} {'>= 1500':>10s}")
    print(f"{'where a run goes (CPU us per 2 ms sample set, share of the run)':58s}")
    for key, text in BREAKDOWN_ROWS:
        share = "" if key in ("plant", "road", "noise") else f"{100.0 * parts[key] / parts['run']:5.0f} %"
        print(f"  {text:56s} {parts[key]:12.3f} {share:>10s}")
    print(f"{'cold start, empty numba cache (s)':58s} {cold:12.2f}")
    print(f"{'second process, cache=True (s)':58s} {warm:12.2f} {'':>10s}  ratio {cold / warm:.1f}x")
    print(f"{'SciPy solve_ivp RK45, same plant, passive (x real time)':58s} {scipy_rt:12.2f}")
    print(f"{'  ratio affosmc sim / SciPy':58s} {speed / scipy_rt:12.0f} {'>= 50':>10s}")
    label = f"controller step ({DEFAULT_LAW}), 4 corners, compiled, from Python (us)"
    print(f"{label:58s} {jit_call:12.2f} {'<= 20':>10s}")
    print(f"{'controller step, 4 corners, compiled, in a jit loop (us)':58s} {jit_inner:12.3f} {'<= 5':>10s}")
    print(f"{'controller step, 4 corners, NUMBA_DISABLE_JIT=1 (us)':58s} {py_call:12.1f}")
    print(f"{'  ratio interpreted / compiled (from Python)':58s} {py_call / jit_call:12.0f}")
    print(f"{'step with the predictive policy (osmc, policy 1), from Python (us)':58s} {mpc_call:12.2f} {'<= 20':>10s}")
    print(f"{'  the same in a jit loop (us)':58s} {mpc_inner:12.3f} {'<= 20':>10s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
