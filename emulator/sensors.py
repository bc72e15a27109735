"""Body G-sensors and damper stroke sensors, deterministic from a seed.

``make_sensor_errors`` pre-generates every random error for ``n_samples`` sample sets, so the
offline simulator and the real-time emulator produce identical samples for the same seed;
``sample_sensors`` (njit) turns the plant outputs into sample set ``k``.

Model per channel: ``quantise(true + bias + noise_k)`` with a per-sensor constant bias drawn
once (normal, ``bias_sigma``), white Gaussian noise (``noise_sigma``) and rounding to the
``quantum``. Accelerations: body vertical acceleration above each damper, gravity removed,
positive up (plant ``Y_ACC``). Strokes: damper stroke relative to the curb static ride height,
positive in extension (plant ``Y_STROKE``).

Arrays (float64)::

    sensor_params (N_SENS_P,)       SENS_* indices below
    errors        (n_samples+1, 8)  row 0: biases, rows 1..n: noise; columns 0..3 accel
                                    FL FR RL RR, 4..7 stroke FL FR RL RR
    out           (8,)              4 accelerations (m/s^2) then 4 strokes (m)

Sample set ``k`` uses noise row ``1 + k % n_samples`` (the noise repeats after n_samples).
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from numba import njit

from affosmc.base.vehicle import number
from affosmc.emulator.plant import Y_ACC, Y_STROKE
from affosmc.firmware_model.kernel import kernel

SENS_ACC_NOISE = 0  # m/s^2 RMS
SENS_ACC_BIAS = 1  # m/s^2, sigma of the per-sensor bias
SENS_ACC_Q = 2  # m/s^2 quantum
SENS_STROKE_NOISE = 3  # m RMS
SENS_STROKE_BIAS = 4  # m, sigma of the per-sensor bias
SENS_STROKE_Q = 5  # m quantum
N_SENS_P = 6

OUT_ACC = 0  # 4 accelerations
OUT_STROKE = 4  # 4 strokes
N_SENS_OUT = 8

# Coarsest sensor quanta a vehicle file may give: two LSBs of the bus scales (BodyAccel 0.005 m/s^2,
# Stroke 0.025 mm), so a quantum coarser than the bus stays a modelling choice, not a typo.
ACC_QUANTUM_MAX_MPS2 = 0.01  # m/s^2
STROKE_QUANTUM_MAX_M = 0.05e-3  # m


def build_sensor_params(vehicle: dict[str, Any]) -> np.ndarray:
    """Sensor parameter array from the ``sensors`` section of the vehicle mapping."""
    keys = ((SENS_ACC_NOISE, "accel.noise_sigma_mps2"), (SENS_ACC_BIAS, "accel.bias_sigma_mps2"),
            (SENS_ACC_Q, "accel.quantum_mps2"), (SENS_STROKE_NOISE, "stroke.noise_sigma_m"),
            (SENS_STROKE_BIAS, "stroke.bias_sigma_m"), (SENS_STROKE_Q, "stroke.quantum_m"))
    sp = np.zeros(N_SENS_P)
    for idx, key in keys:
        sp[idx] = number(vehicle, f"sensors.{key}", lo=0.0, lo_open=False)
    sp[SENS_ACC_Q] = number(vehicle, "sensors.accel.quantum_mps2", hi=ACC_QUANTUM_MAX_MPS2)
    sp[SENS_STROKE_Q] = number(vehicle, "sensors.stroke.quantum_m", hi=STROKE_QUANTUM_MAX_M)
    return sp


def make_sensor_errors(seed: int, n_samples: int, sensor_params: np.ndarray) -> np.ndarray:
    """Biases and noise for ``n_samples`` sample sets, shape (n_samples + 1, 8)."""
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    rng = np.random.default_rng(seed)
    bias = rng.standard_normal(8)
    sig_b = np.repeat([sensor_params[SENS_ACC_BIAS], sensor_params[SENS_STROKE_BIAS]], 4)
    sig_n = np.repeat([sensor_params[SENS_ACC_NOISE], sensor_params[SENS_STROKE_NOISE]], 4)
    errors = np.empty((n_samples + 1, 8))
    errors[0] = bias * sig_b
    if getattr(numba.config, "DISABLE_JIT", False):  # interpreted: numpy's loop is the fast one
        rng.standard_normal(out=errors[1:])  # the draws of standard_normal((n_samples, 8)), in place
        errors[1:] *= sig_n
    else:
        _scaled_normals(rng, sig_n, errors[1:])  # the same draws, the same products
    return errors


@njit(cache=True)
def _scaled_normals(rng: np.random.Generator, sigma: np.ndarray, out: np.ndarray) -> None:
    """``out[i, j] = sigma[j] * rng.standard_normal()`` in C order: the numbers of
    ``rng.standard_normal(out=out); out *= sigma``. numba's Generator runs numpy's ziggurat on the
    same bit generator, without numpy's two indirect calls a draw (about 3x faster here)."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = rng.standard_normal() * sigma[j]


@kernel
def sample_sensors(k: int, y: np.ndarray, errors: np.ndarray, sensor_params: np.ndarray,
                   out: np.ndarray) -> None:
    """Sample set ``k`` from plant outputs ``y``: 4 accelerations then 4 strokes into ``out``."""
    row = 1 + k % (errors.shape[0] - 1)
    qa = sensor_params[SENS_ACC_Q]
    qs = sensor_params[SENS_STROKE_Q]
    for i in range(4):
        a = y[Y_ACC + i] + errors[0, i] + errors[row, i]
        s = y[Y_STROKE + i] + errors[0, 4 + i] + errors[row, 4 + i]
        out[OUT_ACC + i] = np.round(a / qa) * qa
        out[OUT_STROKE + i] = np.round(s / qs) * qs
