"""A valve settling on step 0 (the plant's effective valve and the controller's estimate of it) decays
towards 0 for ever; below the smallest normal double it is 0, never a subnormal number (arithmetic on
those is ~100x slower). Each history is checked to reach the last normal numbers first, so the guard
itself is what keeps the subnormals out."""

from __future__ import annotations

import numpy as np

from affosmc.base.laws import make_params
from affosmc.base.vehicle import controller_nominal
from affosmc.emulator import plant as P
from affosmc.emulator.road import flat_road
from affosmc.firmware_model import layout as L
from affosmc.firmware_model import step
from affosmc.firmware_model.damper_map import phi

TINY = np.finfo(np.float64).tiny  # the smallest normal double


def _assert_settles_without_subnormals(history: np.ndarray) -> None:
    nonzero = np.abs(history[history != 0.0])
    assert nonzero.size and nonzero.min() < 1e3 * TINY, "the decay reached the last normal numbers"
    assert not np.any(nonzero < TINY), f"subnormal: {nonzero[nonzero < TINY][:3]}"
    assert np.all(history[-100:] == 0.0)


def test_controller_valve_estimate_settles_to_zero_without_subnormals() -> None:
    p = make_params("skyhook-adaptive", controller_nominal(P.load_vehicle()))
    inp, _, st, out = L.empty_arrays()
    inp[:, L.IN_VALID] = 1.0
    n = 5000  # the estimate's lag is 10 ms: 4 -> 1e-308 in ~3,500 samples of 2 ms
    history = np.empty((n, 4))
    for i in range(n):
        inp[:, L.IN_ACCEL_MPS2] = 0.1 * np.sin(0.01 * i + np.arange(4))
        inp[:, L.IN_STROKE_M] = 1e-3 * np.sin(0.013 * i + np.arange(4))
        inp[:, L.IN_ACTUAL_STEP] = 4.0 if i < 10 else 0.0
        step(i * 0.002, 0.002, inp, p, st, out)
        history[i] = st[:, L.S_VALVE]
    _assert_settles_without_subnormals(history)
    # The Table 2 force of the last normal estimates is step 0's force to the bit.
    for valve in (TINY, 4.0 * TINY, 1e3 * TINY):
        for v_mps in (-1.3, -0.2, -1e-3, -1e-12, 0.0, 1e-9, 0.004, 0.05, 0.7, 2.0):
            assert phi(valve, v_mps) == phi(0.0, v_mps)


def test_plant_valve_settles_to_zero_without_subnormals() -> None:
    p = P.build_plant_params(P.load_vehicle())
    road = flat_road()
    x = P.make_state(4.0)
    u = P.make_input(0.0)
    y = P.make_output()
    P.plant_outputs(0.0, u, (p, road), x, y)
    n = 8000  # valve lag 10 ms, 1 ms steps: 4 -> 1e-308 in ~7,100 steps
    history = np.empty((n, 4))
    for i in range(n):
        P.plant_step(i * 0.001, 0.001, u, (p, road), x, y)
        history[i] = x[P.X_VALVE:P.X_VALVE + 4]
    _assert_settles_without_subnormals(history)
