"""Cost of the rear preview planner in the four-corner step (docs/tuning/rear-preview.md), figures side by side.

    .venv/bin/python benchmarks/bench_rear_preview.py

A compiled loop of the firmware step at 40 km/h on strokes whose rear pair repeats the front pair a wheelbase later
and a body-band acceleration out of the dead zone, so that the planner acts on most calls: the default law, and the
default with the planner (8 stages) on every car; CPU time per step, best of 5, the ratio, and the share of calls on
which the planner changed a rear command. Target (issue #10): <= 20 us a step with a command policy.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from numba import njit

from affosmc.base.laws import DEFAULT_LAW, make_params
from affosmc.base.vehicle import controller_nominal, load_vehicle
from affosmc.firmware_model import layout as L
from affosmc.firmware_model import step

N_CALLS = 20000
DT_S = 0.002
SPEED_MPS = 40.0 / 3.6
PLANNER = {"rear_preview_plan": 8.0, "rear_preview_switch_n": 100.0, "rear_preview_lead_s": 0.01}


@njit
def _loop(acc: np.ndarray, stroke: np.ndarray, p: np.ndarray, steps: np.ndarray) -> None:
    inp = np.zeros((4, L.N_IN))
    st = np.zeros((4, L.N_STATE))
    out = np.zeros((4, L.N_OUT))
    for i in range(acc.shape[0]):
        for k in range(4):
            inp[k, L.IN_ACCEL_MPS2] = acc[i, k]
            inp[k, L.IN_STROKE_M] = stroke[i, k]
            inp[k, L.IN_VALID] = 1.0
            inp[k, L.IN_ACTUAL_STEP] = -1.0
            inp[k, L.IN_SPEED_MPS] = SPEED_MPS
        step(i * DT_S, DT_S, inp, p, st, out)
        for k in range(4):
            steps[i, k] = out[k, L.OUT_STEP]


def main() -> int:
    vehicle = load_vehicle()
    nominal = controller_nominal(vehicle)
    wheelbase = float(vehicle["geometry"]["wheelbase_m"])
    delay = round(wheelbase / SPEED_MPS / DT_S)
    rng = np.random.default_rng(0)
    road = np.cumsum(rng.normal(0.0, 3e-4, (N_CALLS + delay, 2)), axis=0)
    road -= np.convolve(road[:, 0], np.ones(100) / 100, "same")[:, None]  # the slow part off
    t = np.arange(N_CALLS) * DT_S
    acc = 3.0 * np.sin(2 * np.pi * 1.3 * t[:, None] + np.arange(4)) + rng.normal(0.0, 0.3, (N_CALLS, 4))
    stroke = np.stack([road[delay:, 0], road[delay:, 1], road[:N_CALLS, 0], road[:N_CALLS, 1]], axis=1)
    cost = {}
    commands = {}
    for name, gains in (("default", {}), ("planner", PLANNER)):
        p = make_params(DEFAULT_LAW, nominal, gains)
        steps = np.zeros((N_CALLS, 4))
        _loop(acc[:10], stroke[:10], p, steps[:10])  # compile
        best = np.inf
        for _ in range(5):
            t0 = time.process_time()
            _loop(acc, stroke, p, steps)
            best = min(best, time.process_time() - t0)
        cost[name] = best / N_CALLS * 1e6
        commands[name] = steps.copy()
        print(f"{name:8s} {cost[name]:8.3f} us a four-corner step in a compiled loop (target <= 20)")
    changed = np.any(commands["default"][:, 2:] != commands["planner"][:, 2:], axis=1)
    print(f"ratio planner / default {cost['planner'] / cost['default']:.1f}; the planner changed a rear command on "
          f"{100.0 * float(np.mean(changed)):.0f} % of the calls")
    return 0


if __name__ == "__main__":
    sys.exit(main())
