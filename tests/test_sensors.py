"""Sensors: deterministic errors from a seed, quantisation below the bus scales."""

from __future__ import annotations

import numpy as np
import pytest

from affosmc.emulator import plant as P
from affosmc.emulator import sensors as S

VEH = P.load_vehicle()
SP = S.build_sensor_params(VEH)


def _samples(seed, n=200):
    errors = S.make_sensor_errors(seed, n, SP)
    y = P.make_output()
    y[P.Y_ACC:P.Y_ACC + 4] = (0.31, -0.12, 1.5, 0.0)
    y[P.Y_STROKE:P.Y_STROKE + 4] = (0.004, -0.02, 0.0, 0.011)
    out = np.zeros(S.N_SENS_OUT)
    rows = []
    for k in range(n):
        S.sample_sensors(k, y, errors, SP, out)
        rows.append(out.copy())
    return np.array(rows), y


@pytest.mark.numerics
def test_same_seed_same_samples_other_seed_differs():
    a, _ = _samples(5)
    b, _ = _samples(5)
    c, _ = _samples(6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a[:, :4], c[:, :4]) and not np.array_equal(a[:, 4:], c[:, 4:])


@pytest.mark.numerics
def test_quantised_and_noise_statistics():
    rows, y = _samples(9, n=4000)
    qa, qs = SP[S.SENS_ACC_Q], SP[S.SENS_STROKE_Q]
    assert qa <= 0.01 and qs <= 0.05e-3
    assert np.allclose(rows[:, :4] / qa, np.round(rows[:, :4] / qa), atol=1e-6)
    assert np.allclose(rows[:, 4:] / qs, np.round(rows[:, 4:] / qs), atol=1e-6)
    assert np.std(rows[:, 0]) == pytest.approx(SP[S.SENS_ACC_NOISE], rel=0.1)
    assert np.std(rows[:, 4]) == pytest.approx(SP[S.SENS_STROKE_NOISE], rel=0.1)
    err = S.make_sensor_errors(9, 4000, SP)
    assert np.mean(rows[:, :4], axis=0) == pytest.approx(y[P.Y_ACC:P.Y_ACC + 4] + err[0, :4], abs=2e-3)


@pytest.mark.numerics
def test_noise_free_sensor_is_exact_to_quantum():
    sp = SP.copy()
    sp[[S.SENS_ACC_NOISE, S.SENS_ACC_BIAS, S.SENS_STROKE_NOISE, S.SENS_STROKE_BIAS]] = 0.0
    errors = S.make_sensor_errors(1, 10, sp)
    y = P.make_output()
    y[P.Y_ACC:P.Y_ACC + 4] = (0.1234, -2.0, 0.0, 9.99)
    y[P.Y_STROKE:P.Y_STROKE + 4] = (0.0123456, 0.0, -0.05, 0.07)
    out = np.zeros(8)
    S.sample_sensors(3, y, errors, sp, out)
    assert np.max(np.abs(out[:4] - y[P.Y_ACC:P.Y_ACC + 4])) <= sp[S.SENS_ACC_Q] / 2 + 1e-12
    assert np.max(np.abs(out[4:] - y[P.Y_STROKE:P.Y_STROKE + 4])) <= sp[S.SENS_STROKE_Q] / 2 + 1e-12


def test_quantum_above_bus_scale_rejected():
    veh = P.load_vehicle()
    veh["sensors"]["accel"]["quantum_mps2"] = 0.02
    with pytest.raises(ValueError, match=r"sensors\.accel\.quantum_mps2"):
        S.build_sensor_params(veh)
