"""Firmware numerics: Table 2, the damper map and its inverse, the laws' signs."""

import ast
import pathlib

import numpy as np
import pytest

from affosmc.base.laws import make_params
from affosmc.base.vehicle import controller_nominal, load_vehicle
from affosmc.firmware_model import layout as L
from affosmc.firmware_model import phi, phi_inv, step
from affosmc.firmware_model.controller import clip_semi_active, fuzzy_gain, osmc_target
from affosmc.firmware_model.damper_map import (
    KGF_TO_N,
    MAP_FORCE_N,
    MAP_SPEED_MPS,
    TABLE2_KGF,
    TABLE2_SPEED_MPS,
    force_range,
    phi_all,
)

pytestmark = pytest.mark.numerics

NOMINAL = {
    "mass_kg": [380.0, 380.0, 255.0, 255.0],
    "wheel_rate_npm": [22000.0, 22000.0, 18000.0, 18000.0],
    "ratio": 0.65,
    "valve_lag_s": 0.01,
}
FIRMWARE_DIR = pathlib.Path(__file__).resolve().parents[1] / "firmware_model"


def test_firmware_imports_numpy_and_numba_only() -> None:
    allowed = {"numpy", "numba", "math", "collections", "__future__"}
    for path in FIRMWARE_DIR.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level > 0:
                    continue  # the package's own modules
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert name.split(".")[0] in allowed, f"{path.name} imports {name}"


def test_table2_as_printed() -> None:
    assert TABLE2_KGF.shape == (18, 5)
    assert TABLE2_SPEED_MPS[0] == 1.0 and TABLE2_SPEED_MPS[-1] == -1.0
    # A few cells read off the paper, and the non-monotonic low-speed column (R 0.01: B > C).
    assert TABLE2_KGF[0].tolist() == [188.5, 197.0, 229.7, 297.2, 316.7]
    assert TABLE2_KGF[8].tolist() == [4.2, 4.3, 4.1, 5.9, 15.0]
    assert TABLE2_KGF[-1].tolist() == [-152.0, -151.0, -157.9, -180.7, -187.9]
    assert TABLE2_KGF[5, 4] == 75.9 and TABLE2_KGF[12, 2] == -10.2
    assert KGF_TO_N == pytest.approx(9.80665)


def test_map_levels_and_odd_steps() -> None:
    for level in range(5):
        for row, v in enumerate(TABLE2_SPEED_MPS):
            assert phi(2.0 * level, v) == pytest.approx(TABLE2_KGF[row, level] * KGF_TO_N)
    v = 0.2
    assert phi(3.0, v) == pytest.approx(0.5 * (phi(2.0, v) + phi(4.0, v)))
    assert phi(0.0, 0.0) == 0.0
    assert MAP_SPEED_MPS.size == 19 and np.all(np.diff(MAP_SPEED_MPS) > 0)
    assert MAP_FORCE_N.shape == (9, 19)


def test_map_against_an_independent_interpolation() -> None:
    rng = np.random.default_rng(3)
    speeds = np.concatenate([rng.uniform(-0.99, 0.99, 2000), np.round(np.arange(-0.99, 1.0, 0.01), 2)])
    for step_k in range(9):
        ref = np.interp(speeds, MAP_SPEED_MPS, MAP_FORCE_N[step_k])
        got = np.array([phi(float(step_k), float(v)) for v in speeds])
        np.testing.assert_allclose(got, ref, atol=1e-9)


def test_map_interpolation_and_extrapolation() -> None:
    # halfway between 0.1 and 0.2 m/s, level A
    assert phi(0.0, 0.15) == pytest.approx(0.5 * (42.4 + 67.3) * KGF_TO_N)
    # through (0, 0): half of the 0.01 m/s force at 0.005 m/s
    assert phi(8.0, 0.005) == pytest.approx(0.5 * 15.0 * KGF_TO_N)
    # linear past 1 m/s along the 0.5..1 segment
    slope = (188.5 - 112.3) / 0.5 * KGF_TO_N
    assert phi(0.0, 1.5) == pytest.approx(188.5 * KGF_TO_N + 0.5 * slope)


@pytest.mark.parametrize("v", [float(v) for v in TABLE2_SPEED_MPS] + [0.015, -0.3, 0.7, 1.3, -1.2])
def test_inverse_of_map_where_columns_separate(v: float) -> None:
    forces = np.array([phi(float(k), v) for k in range(9)])
    for k in range(9):
        others = np.delete(forces, k)
        if np.min(np.abs(others - forces[k])) < 1e-9:
            continue  # two steps give the same force here: not separable
        assert phi_inv(forces[k], v) == k


def test_inverse_ties_go_softer_and_nonmonotonic_handled() -> None:
    assert phi_inv(0.0, 0.0) == 0  # all forces zero: softest
    v = 0.01  # R 0.01: A 4.2, B 4.3, C 4.1 kgf: the softest force is C, not A
    forces = np.empty(9)
    phi_all(v, forces)
    lo, hi = force_range(forces)
    assert lo == pytest.approx(4.1 * KGF_TO_N) and hi == pytest.approx(15.0 * KGF_TO_N)
    assert phi_inv(4.1 * KGF_TO_N, v) == 4
    assert phi_inv(1e6, v) == 8
    assert phi_inv(-1e6, v) == 4  # nearest to "as little as possible" is C here, not A


def test_semi_active_clip_is_passive() -> None:
    rng = np.random.default_rng(1)
    forces = np.empty(9)
    for _ in range(2000):
        v = rng.normal(0, 0.2)
        want = rng.normal(0, 800)
        phi_all(v, forces)
        f, k = clip_semi_active(want, v, 0.65, forces)
        assert 0 <= k <= 8
        assert f * v >= 0.0, "the damper force never opposes the piston speed"
        assert f == pytest.approx(0.65 * forces[k]) or want * v > 0
        if want * v <= 0:
            assert k == int(np.argmin(np.abs(forces)))


def test_osmc_sign_and_saturation() -> None:
    sigma, f = osmc_target(0.1, 0.5, 380.0, 0.01, 5.0, 200.0, 0.5)
    assert sigma == pytest.approx(1.0) and f > 0  # body moving up: pull it down (rebound)
    sigma, f = osmc_target(-0.1, -0.5, 380.0, 0.01, 5.0, 200.0, 0.5)
    assert f < 0
    _, f_big = osmc_target(0.0, 1e6, 380.0, 0.01, 5.0, 200.0, 0.5)
    assert f_big == pytest.approx(200.0 * 380.0 * 0.01, rel=1e-4)  # |f̃| <= mu M T


def test_fuzzy_gain_grows_with_error() -> None:
    es = np.linspace(0.0, 2.0, 41)
    k_pos = np.array([fuzzy_gain(e, 1.0, 10.0, 100.0) for e in es])
    k_neg = np.array([fuzzy_gain(-e, 1.0, 10.0, 100.0) for e in es])
    assert k_pos[0] == pytest.approx(10.0)
    assert np.all(np.diff(k_pos[es <= 1.0]) > 0), "K grows with |e| up to e_scale"
    assert np.all(k_pos[es >= 1.0] == pytest.approx(100.0))
    np.testing.assert_allclose(k_pos, k_neg)


def _drive(law: str, n: int = 3000, valid: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    p = make_params(law, NOMINAL)
    inp, _, st, out = L.empty_arrays()
    rng = np.random.default_rng(7)
    steps = np.empty((n, 4))
    forces = np.empty((n, 4))
    for i in range(n):
        t = i * 0.002
        inp[:, L.IN_ACCEL_MPS2] = np.sin(2 * np.pi * 1.3 * t + np.arange(4)) + rng.normal(0, 0.05, 4)
        inp[:, L.IN_STROKE_M] = 0.01 * np.sin(2 * np.pi * 1.3 * t + 1.0 + np.arange(4))
        inp[:, L.IN_VALID] = valid
        step(t, 0.002, inp, p, st, out)
        steps[i] = out[:, L.OUT_STEP]
        forces[i] = out[:, L.OUT_FORCE_N] * out[:, L.OUT_SDOT_MPS]
    return steps, forces


@pytest.mark.parametrize("law", ["skyhook", "sh-add", "osmc", "affosmc", "passive-medium"])
def test_step_stays_in_range_and_passive(law: str) -> None:
    steps, power = _drive(law)
    assert np.all((steps >= 0) & (steps <= 8)) and np.all(steps == np.round(steps))
    assert np.all(power >= 0.0)
    if law != "passive-medium":
        assert len(np.unique(steps)) > 1, "a semi-active law moves the damper"


def test_invalid_input_commands_failsafe() -> None:
    steps, _ = _drive("affosmc", n=10, valid=0.0)
    assert np.all(steps == 6)


def test_make_params_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="gains.mu"):
        make_params("osmc", NOMINAL, {"mu": -1.0})
    with pytest.raises(ValueError, match="gains.bogus"):
        make_params("osmc", NOMINAL, {"bogus": 1.0})
    with pytest.raises(ValueError, match="nominal.ratio"):
        make_params("osmc", {**NOMINAL, "ratio": 0.0})
    with pytest.raises(ValueError, match="unknown law"):
        make_params("magic", NOMINAL)


def test_command_hold_trades_step_changes_for_force_error() -> None:
    """The stepper-aware hold keeps the present step unless a new one is clearly better."""
    changes = {}
    for hold in (0.0, 400.0):
        p = make_params("osmc", NOMINAL, {"hold_n": hold})
        inp, _, st, out = L.empty_arrays()
        rng = np.random.default_rng(3)
        prev = None
        n_changes = 0
        for i in range(3000):
            t = i * 0.002
            inp[:, L.IN_ACCEL_MPS2] = np.sin(2 * np.pi * 1.3 * t) + rng.normal(0, 0.3, 4)
            inp[:, L.IN_STROKE_M] = 0.01 * np.sin(2 * np.pi * 1.3 * t + 1.0) + rng.normal(0, 1e-4, 4)
            inp[:, L.IN_VALID] = 1.0
            step(t, 0.002, inp, p, st, out)
            if prev is not None:
                n_changes += int(np.sum(out[:, L.OUT_STEP] != prev))
            prev = out[:, L.OUT_STEP].copy()
        changes[hold] = n_changes
    assert changes[400.0] < 0.5 * changes[0.0], changes


def test_cached_filter_gains_follow_a_changed_parameter_or_period() -> None:
    """The filter gains are computed once and kept in the state; a changed parameter (a reload)
    or sample period recomputes them: the step equals one whose gain cache was wiped every call."""
    p = make_params("skyhook-adaptive", controller_nominal(load_vehicle()))
    inp, _, cached, out = L.empty_arrays()
    fresh, out_fresh = cached.copy(), out.copy()
    rng = np.random.default_rng(5)
    inp[:, L.IN_VALID] = 1.0
    for i in range(900):
        if i == 300:
            p[:, L.P_FC_ACCEL_HZ] *= 0.5  # a reloaded parameter
            p[:, L.P_VALVE_LAG_S] *= 2.0
        dt = 0.002 if i < 600 else 0.004  # a new sample period
        inp[:, L.IN_ACCEL_MPS2] = rng.normal(0.0, 1.0, 4)
        inp[:, L.IN_STROKE_M] = rng.normal(0.0, 0.005, 4)
        step(i * dt, dt, inp, p, cached, out)
        fresh[:, L.S_GAIN_KEY:L.S_GAIN_KEY + L.N_GAIN_KEY] = np.nan  # never equal: recompute
        step(i * dt, dt, inp, p, fresh, out_fresh)
        assert np.array_equal(out, out_fresh), i
    assert np.all(cached[:, L.S_GAIN_KEY] == 0.004)
    assert np.all(cached[:, L.S_GAIN_KEY + 2] == p[:, L.P_FC_ACCEL_HZ])
