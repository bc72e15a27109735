"""Random-ish sensor inputs through the firmware step, for the law and policy tests."""

import numpy as np

from affosmc.firmware_model import layout as L
from affosmc.firmware_model import step

# The controller's nominal car of the law and policy tests (corner positions for the modal fit and the preview).
NOMINAL = {
    "mass_kg": [380.0, 380.0, 255.0, 255.0],
    "wheel_rate_npm": [22000.0, 22000.0, 18000.0, 18000.0],
    "ratio": 0.65,
    "valve_lag_s": 0.01,
    "x_fwd_m": [1.1, 1.1, -1.63, -1.63],
    "y_left_m": [0.74, -0.74, 0.75, -0.75],
}


def drive(p: np.ndarray, n: int = 1500, seed: int = 7, lost_tail: int = 0,
          state_col: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` calls of the step with parameters ``p``; the actuator follows the command one step a call.

    ``lost_tail``: the last calls have corner 1's samples invalid. Returns the commanded steps, the
    commanded force times the piston speed (W, passivity: never < 0) and the history of the state
    column ``state_col`` (empty without one), each per call and corner.
    """
    inp, _, st, out = L.empty_arrays()
    rng = np.random.default_rng(seed)
    steps = np.empty((n, 4))
    power = np.empty((n, 4))
    states = np.empty((n if state_col is not None else 0, 4))
    actual = np.full(4, 4.0)
    for i in range(n):
        t = i * 0.002
        inp[:, L.IN_ACCEL_MPS2] = 2.0 * np.sin(2 * np.pi * 1.3 * t + np.arange(4)) + rng.normal(0, 0.5, 4)
        inp[:, L.IN_STROKE_M] = (0.02 * np.sin(2 * np.pi * 1.3 * t + 1.0 + np.arange(4))
                                 + 0.005 * np.sin(2 * np.pi * 11.0 * t) + rng.normal(0, 2e-4, 4))
        inp[:, L.IN_VALID] = 1.0 if i < n - lost_tail else np.array([1.0, 0.0, 1.0, 1.0])
        inp[:, L.IN_ACTUAL_STEP] = actual
        step(t, 0.002, inp, p, st, out)
        steps[i] = out[:, L.OUT_STEP]
        power[i] = out[:, L.OUT_FORCE_N] * out[:, L.OUT_SDOT_MPS]
        if state_col is not None:
            states[i] = st[:, state_col]
        actual += np.clip(out[:, L.OUT_STEP] - actual, -1.0, 1.0)
    return steps, power, states


def sag_inputs(inp: np.ndarray, t: float, stroke_m: float) -> None:
    """Noise-free inputs at time ``t`` for a car sitting ``stroke_m`` from curb ride height: a body-band
    acceleration per corner, a 9 Hz stroke about the static stroke, valid, no actual step reported."""
    inp[:, L.IN_ACCEL_MPS2] = 2.0 * np.sin(2 * np.pi * 1.3 * t + np.arange(4))
    inp[:, L.IN_STROKE_M] = stroke_m + 0.01 * np.sin(2 * np.pi * 9.0 * t) * (1.0 + 0.1 * np.arange(4))
    inp[:, L.IN_VALID] = 1.0
    inp[:, L.IN_ACTUAL_STEP] = -1.0
