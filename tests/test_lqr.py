"""Clipped-optimal law (issue #10): the LQR design of the full-vehicle ride model and its step."""

import numpy as np
import pytest
from step_drive import drive

from affosmc.base.laws import make_params
from affosmc.base.vehicle import controller_nominal
from affosmc.emulator.plant import load_vehicle
from affosmc.firmware_model import layout as L
from affosmc.firmware_model import lqr, step
from affosmc.tools.metrics import WeightingParams, weighting_response
from affosmc.tools.sim import Scenario, simulate

WEIGHTS = [(0.1, 0.01, 0.1, 0.0), (1.0, 0.1, 0.01, 0.0), (0.01, 0.001, 1.0, 1500.0), (0.0, 0.0, 0.05, 0.0),
           (0.001, 0.0001, 0.01, 0.0)]
C_SOFT_NSPM = 0.65**2 * 42.4 * 9.80665 / 0.1  # passive soft (Table 2, level A at 0.1 m/s) at the wheel
C_HARD_NSPM = 0.65**2 * 89.2 * 9.80665 / 0.1  # passive hard (level E)


def _nominal() -> dict:
    return controller_nominal(load_vehicle())


def _model() -> lqr.RideModel:
    n = _nominal()
    return lqr.ride_model(n["mass_kg"], n["x_fwd_m"], n["y_left_m"], n["wheel_rate_npm"], n["arb_rate_npm"],
                          n["unsprung_mass_kg"], n["tyre_rate_npm"], n["roll_inertia_kgm2"], n["pitch_inertia_kgm2"])


@pytest.mark.numerics
@pytest.mark.parametrize("weighting", [False, True])
@pytest.mark.parametrize("weights", WEIGHTS)
def test_riccati_solution_satisfies_the_equation_and_stabilises(weights: tuple[float, ...], weighting: bool) -> None:
    model = _model()
    d = lqr.design(model, *weights, weighting=weighting)
    res = lqr.riccati_residual(d.a, d.b, d.q, d.n, d.r, d.p)
    assert np.max(np.abs(res)) <= 1e-8 * np.max(np.abs(d.q)), np.max(np.abs(res))
    assert d.residual < 1e-9
    np.testing.assert_allclose(d.p, d.p.T, rtol=0, atol=1e-12 * np.max(np.abs(d.p)))
    assert np.min(np.linalg.eigvalsh(d.p)) > -1e-9 * np.max(np.abs(d.p)), "P is positive semi-definite"
    assert np.max(np.linalg.eigvals(d.a - d.b @ d.gain_reduced).real) < -0.1, "the closed loop is stable"
    np.testing.assert_allclose(d.gain, d.gain_reduced[:, :lqr.N_X - 1] @ model.reduce)
    assert np.any(d.gain_w != 0.0) == weighting


@pytest.mark.numerics
def test_weighting_filter_is_iso_2631_wk_and_we() -> None:
    """The design's comfort filter is a_v's: Wk on heave, We on roll and pitch (no band limits)."""
    a, b, c, d = lqr.weighting_filter()
    wk = WeightingParams("Wk", 1e-9, 1e9, 12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91)
    we = WeightingParams("We", 1e-9, 1e9, 1.0, 1.0, 0.63)
    for f in (0.5, 1.0, 2.0, 5.0, 8.0, 12.0, 30.0):
        h = c @ np.linalg.solve(2j * np.pi * f * np.eye(lqr.N_W) - a, b) + d
        np.testing.assert_allclose(np.diag(h), [weighting_response(wk, f)[0], *[weighting_response(we, f)[0]] * 2],
                                   rtol=1e-6)  # the reference's band limits at 1e-9 / 1e9 Hz: not quite 1
        assert np.max(np.abs(h - np.diag(np.diag(h)))) == 0.0  # the channels do not mix


@pytest.mark.numerics
@pytest.mark.parametrize(("channel", "f_hz"), [(0, 5.0), (0, 1.0), (1, 1.0), (2, 3.0)])
def test_the_step_runs_the_weighting_filter(channel: int, f_hz: float) -> None:
    """A rigid heave / roll / pitch sine through the step: the filter's output has the weighting's gain."""
    nominal = _nominal()
    p = make_params("clipped-optimal", nominal)
    x = np.asarray(nominal["x_fwd_m"])
    y = np.asarray(nominal["y_left_m"])
    shape = (np.ones(4), y, -x)[channel]
    _, _, c_w, _ = lqr.weighting_filter()
    inp, _, st, out = L.empty_arrays()
    seen = []
    dt = 0.002
    for i in range(int(6.0 / dt)):
        t = i * dt
        inp[:, L.IN_ACCEL_MPS2] = shape * np.sin(2 * np.pi * f_hz * t)
        inp[:, L.IN_STROKE_M] = 0.0
        inp[:, L.IN_VALID] = 1.0
        inp[:, L.IN_ACTUAL_STEP] = 0.0
        step(t, dt, inp, p, st, out)
        if t > 4.0:
            seen.append(c_w[channel] @ st[0, L.S_LQR_W:L.S_LQR_W + lqr.N_W])
    gain = (np.max(seen) - np.min(seen)) / 2.0
    ref = abs(weighting_response("Wk" if channel == 0 else "We", f_hz)[0])
    lowpass = 1.0 / abs(1.0 + 1j * f_hz / 30.0)  # the acceleration's 30 Hz low-pass before the filter
    assert gain == pytest.approx(ref * lowpass, rel=0.03), (gain, ref)


@pytest.mark.numerics
def test_the_reduced_state_loses_only_the_uncontrollable_warp() -> None:
    """The 14-state model is the 15-state one on the subspace the forces reach: A_r = R A E, R E = I."""
    m = _model()
    np.testing.assert_allclose(m.reduce @ m.expand, np.eye(lqr.N_X - 1), atol=1e-12)
    x = m.expand @ np.random.default_rng(1).normal(size=lqr.N_X - 1)
    np.testing.assert_allclose(m.expand @ (m.reduce @ (m.a @ x)), m.a @ x, atol=1e-9 * np.max(np.abs(m.a @ x)))
    assert np.min(np.abs(np.linalg.eigvals(m.a))) < 1e-9, "the full state has the warp integrator"


@pytest.mark.numerics
@pytest.mark.parametrize("weighting", [False, True])
@pytest.mark.parametrize("weights", [WEIGHTS[0], WEIGHTS[1], WEIGHTS[4]])
def test_unclipped_lqr_beats_passive_dampers_in_its_cost(weights: tuple[float, ...], weighting: bool) -> None:
    """On the linear model (road velocity white), the LQR's cost is below passive soft's and hard's,
    and equals trace(P E E'), the optimal cost the Riccati solution predicts."""
    model = _model()
    w_tyre, w_travel, w_force, _ = weights
    d = lqr.design(model, w_tyre, w_travel, w_force, weighting=weighting)
    e = np.zeros((d.a.shape[0], 4))
    e[:lqr.N_X - 1] = model.reduce @ model.e
    j_lqr = lqr.closed_loop_cost(d.a, d.b, e, d.q, d.n, d.r, d.gain_reduced)
    assert j_lqr == pytest.approx(float(np.trace(d.p @ e @ e.T)), rel=1e-6)
    for c in (C_SOFT_NSPM, C_HARD_NSPM):
        passive = np.zeros_like(d.gain_reduced)
        passive[:, :lqr.N_X - 1] = -c * model.deflection_rate @ model.expand  # f = c d_dot
        j_passive = lqr.closed_loop_cost(d.a, d.b, e, d.q, d.n, d.r, passive)
        assert j_lqr < 0.9 * j_passive, (j_lqr, j_passive)


@pytest.mark.numerics
def test_lqr_with_no_force_weight_is_rejected() -> None:
    with pytest.raises(ValueError, match="force weight"):
        lqr.design(_model(), 0.1, 0.01, 0.0)


def test_make_params_designs_the_gain_and_rejects_bad_weights() -> None:
    nominal = _nominal()
    weights = {"lqr_w_tyre": 0.3, "lqr_w_force": 0.2, "lqr_w_travel": 0.01, "lqr_c_ref_nspm": 500.0}
    p = make_params("clipped-optimal", nominal, weights)
    d = lqr.design(_model(), 0.3, 0.01, 0.2, 500.0, weighting=True)
    np.testing.assert_allclose(p[:, L.P_LQR_GAIN:L.P_LQR_GAIN + lqr.N_X], d.gain, rtol=1e-9)
    np.testing.assert_allclose(p[:, L.P_LQR_GAIN_W:L.P_LQR_GAIN_W + lqr.N_W], d.gain_w, rtol=1e-9)
    again = make_params("clipped-optimal", nominal, weights)
    np.testing.assert_array_equal(again, p)  # the design memo gives the same gains
    other = make_params("clipped-optimal", nominal, {**weights, "lqr_w_force": 0.1})
    assert np.max(np.abs(other[:, L.P_LQR_GAIN:] - p[:, L.P_LQR_GAIN:])) > 1.0  # ... and a new one for new weights
    assert p[0, L.P_LQR_W_TYRE] == 0.3 and int(p[0, L.P_LAW]) == L.LAW_CLIPPED_OPTIMAL
    lqr_block = slice(L.P_LQR_GAIN, L.P_LQR_GAIN_W + lqr.N_W)
    assert np.all(make_params("skyhook", nominal)[:, lqr_block] == 0.0), "other laws carry no LQR gain"
    with pytest.raises(ValueError, match="gains.lqr_w_force"):
        make_params("clipped-optimal", nominal, {"lqr_w_force": 0.0})
    with pytest.raises(ValueError, match="gains.lqr_w_tyre"):
        make_params("clipped-optimal", nominal, {"lqr_w_tyre": -1.0})
    with pytest.raises(ValueError, match="gains.lqr_tyre_est"):
        make_params("clipped-optimal", nominal, {"lqr_tyre_est": 0.5})
    with pytest.raises(ValueError, match="gains.lqr_weighting"):
        make_params("clipped-optimal", nominal, {"lqr_weighting": 2.0})
    with pytest.raises(ValueError, match="nominal.roll_inertia_kgm2"):
        make_params("clipped-optimal", {k: v for k, v in nominal.items() if k != "roll_inertia_kgm2"})


def _drive(gains: dict[str, float], n: int = 1500, seed: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The step's commands, power and wanted LQR forces; corner 1's samples lost for the last 100 calls."""
    return drive(make_params("clipped-optimal", _nominal(), gains), n, seed, lost_tail=100, state_col=L.S_LQR_F_N)


@pytest.mark.numerics
@pytest.mark.parametrize("gains", [{}, {"lqr_tyre_est": 0.0}, {"lqr_weighting": 0.0},
                                   {"hold_n": 0.0, "hold_rel": 0.0, "exc_knee_mps2": 0.0},
                                   {"lqr_w_force": 0.01, "lqr_c_ref_nspm": 2000.0}])
def test_commands_in_range_and_passive(gains: dict[str, float]) -> None:
    steps, power, wanted = _drive(gains)
    assert np.all((steps >= 0) & (steps <= 8)) and np.all(steps == np.round(steps))
    assert np.all(power >= 0.0), "the commanded force never opposes the piston speed"
    assert len(np.unique(steps)) > 1
    assert np.all(np.isfinite(wanted)) and np.std(wanted[200:-100]) > 10.0, "the LQR asks for forces"


@pytest.mark.numerics
def test_runs_reproduce_exactly() -> None:
    a = _drive({}, n=600)
    b = _drive({}, n=600)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_state_estimate_follows_the_plant() -> None:
    """Fed a passive-soft run's sensor values, the estimate's deflections are the strokes over the ratio,
    and the tyre deflection from the wheel's equation follows the plant's (within the filters' lag)."""
    vehicle = load_vehicle()
    p = make_params("clipped-optimal", controller_nominal(vehicle))
    _, run = simulate("passive-soft", 40.0, Scenario(road="D", duration_s=10.0, seed=3), vehicle)
    inp, _, st, out = L.empty_arrays()
    est = np.empty((run.t_s.size, lqr.N_X))
    for i in range(run.t_s.size):
        inp[:, L.IN_ACCEL_MPS2] = run.corner_accel_mps2[i]
        inp[:, L.IN_STROKE_M] = run.travel_m[i]
        inp[:, L.IN_VALID] = 1.0
        inp[:, L.IN_ACTUAL_STEP] = 0.0
        step(run.t_s[i], 0.002, inp, p, st, out)
        est[i] = st[0, L.S_LQR_X:L.S_LQR_X + lqr.N_X]
    i0 = 1500
    d_true = run.travel_m / 0.65
    for k in range(4):
        assert np.corrcoef(est[i0:, k], d_true[i0:, k])[0, 1] > 0.995  # the slow mean (0.05 Hz) removed
    t_true = -run.tyre_force_n / 200000.0
    lag = 6  # samples (12 ms): the acceleration and stroke-rate low-passes
    for k in range(4):
        c = np.corrcoef(est[i0 + lag:, 4 + k], t_true[i0:-lag, k])[0, 1]
        assert c > 0.9, (k, c)
        assert 0.7 < np.std(est[i0:, 4 + k]) / np.std(t_true[i0:, k]) < 1.3
