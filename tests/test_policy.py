"""Command policies (issue #10): predictive step scheduling, excitation estimate, modal rebuild."""

import importlib
import itertools
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit
from step_drive import NOMINAL, drive, sag_inputs

from affosmc.base.laws import DEFAULT_LAW, LAWS, law_mode, make_params
from affosmc.base.vehicle import controller_nominal
from affosmc.daemon.settings import controller_params, parse_settings
from affosmc.dbc import registry
from affosmc.emulator.plant import load_vehicle
from affosmc.emulator.stepper import stepper_step
from affosmc.firmware_model import layout as L
from affosmc.firmware_model import phi, step
from affosmc.firmware_model.controller import cannot_help
from affosmc.firmware_model.damper_map import phi_all
from affosmc.firmware_model.params import GAIN_COLUMNS
from affosmc.firmware_model.policy import (
    class_gate,
    dead_zone_floor,
    guard_floor,
    heave_light_drop,
    heavy_floor,
    rigid_body_fit,
    schedule_factor,
    slow_excitation,
    travel_floor,
)
from affosmc.tools.sim import Scenario, simulate

POLICIES = {
    "hold": {},
    "predictive": {"policy": 1.0},
    "predictive-tracking": {"policy": 1.0, "mpc_w_force": 1.0, "mpc_w_acc": 0.0, "mpc_h_per_s": 0.0},
    "scheduled": {"exc_knee_mps2": 0.3, "hold_rel": 0.3, "hold_n": 0.0},
    "modal": {"modal": 1.0, "g_roll": 0.5, "g_pitch": 1.5},
    "body-band": {"fc_sdot_body_hz": 4.0},
    "groundhook": {"g_ground": 0.6, "hold_n": 50.0},
    "modal-groundhook": {"modal": 1.0, "g_heave": 0.5, "g_ground": 0.5},
    "dead-zone": {"exc_knee_mps2": 0.3, "exc_floor_mps2": 0.2},
    "guard": {"guard_step": 5.0, "guard_exc_mps2": 0.1, "guard_span_mps2": 0.5},
    "preview-guard": {"preview": 1.0, "guard_step": 6.0, "guard_class": 0.01, "guard_class_span": 0.05,
                      "guard_speed_mps": 5.0, "guard_exc_mps2": 0.1},
    "idle-soft": {"exc_knee_mps2": 0.3, "exc_floor_mps2": 0.2, "idle_soft": 3.0},
    "travel-guard": {"idle_soft": 2.0, "travel_guard_k": 2.0, "travel_guard_step": 6.0, "travel_guard_lead_s": 0.02,
                     "travel_guard_min_m": 0.0005, "travel_guard_window_s": 1.0},
}


def _drive(law: str, gains: dict[str, float], n: int = 1500, seed: int = 7) -> tuple[np.ndarray, ...]:
    """The step's commands and power for ``law`` with ``gains`` (step_drive.drive)."""
    steps, power, _ = drive(make_params(law, NOMINAL, gains), n, seed)
    return steps, power


@pytest.mark.numerics
@pytest.mark.parametrize("policy", list(POLICIES))
@pytest.mark.parametrize("law", ["skyhook", "osmc", "affosmc"])
def test_policy_commands_in_range_and_passive(law: str, policy: str) -> None:
    steps, power = _drive(law, POLICIES[policy])
    assert np.all((steps >= 0) & (steps <= 8)) and np.all(steps == np.round(steps))
    assert np.all(power >= 0.0), "the commanded force never opposes the piston speed"
    assert len(np.unique(steps)) > 1


@pytest.mark.numerics
def test_policy_runs_reproduce_exactly() -> None:
    a = _drive("affosmc", POLICIES["predictive"], n=600)
    b = _drive("affosmc", POLICIES["predictive"], n=600)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.numerics
def test_schedule_and_rigid_body_fit() -> None:
    assert schedule_factor(1.0, 0.0, 0.0) == 1.0
    assert schedule_factor(0.0, 0.3, 0.0) == 0.0
    assert schedule_factor(0.3, 0.3, 0.0) == pytest.approx(0.5)
    x = np.array(NOMINAL["x_fwd_m"])
    y = np.array(NOMINAL["y_left_m"])
    fit = rigid_body_fit(x, y)
    heave, roll, pitch = 0.1, -0.02, 0.03
    corners = heave + y * roll - x * pitch
    np.testing.assert_allclose(fit @ corners, [heave, roll, pitch], atol=1e-12)


@pytest.mark.numerics
def test_modal_rebuild_with_unit_gains_keeps_rigid_motion() -> None:
    """Unit gains keep a rigid-body motion as it is; a zero gain removes its mode."""
    x = np.array(NOMINAL["x_fwd_m"])
    y = np.array(NOMINAL["y_left_m"])
    seen = {}
    for g_roll in (1.0, 0.0):
        p = make_params("skyhook", NOMINAL, {"modal": 1.0, "g_roll": g_roll})
        q = make_params("skyhook", NOMINAL)
        inp, _, st, out = L.empty_arrays()
        st_q = st.copy()
        out_q = out.copy()
        for i in range(200):  # heave + pitch + roll of a rigid body
            t = i * 0.002
            w = math.sin(2 * math.pi * 1.5 * t)
            inp[:, L.IN_ACCEL_MPS2] = (1.0 + 3.0 * y - 0.5 * x) * w
            inp[:, L.IN_STROKE_M] = 0.0
            inp[:, L.IN_VALID] = 1.0
            inp[:, L.IN_ACTUAL_STEP] = -1.0
            step(t, 0.002, inp, p, st, out)
            step(t, 0.002, inp, q, st_q, out_q)
        seen[g_roll] = (out[:, L.OUT_ZDOT_MPS].copy(), out_q[:, L.OUT_ZDOT_MPS].copy())
    np.testing.assert_allclose(seen[1.0][0], seen[1.0][1], rtol=1e-9, atol=1e-12)
    roll_part = seen[1.0][1] - seen[0.0][0]  # what the zero roll gain took away
    np.testing.assert_allclose(roll_part / y, roll_part[0] / y[0], rtol=1e-9)
    p = make_params("skyhook", NOMINAL, {"modal": 1.0, "g_roll": 0.0, "g_pitch": 0.0})
    inp, _, st, out = L.empty_arrays()
    for i in range(200):  # pure roll: with the roll gain 0 the law sees no body velocity
        t = i * 0.002
        inp[:, L.IN_ACCEL_MPS2] = y * 3.0 * math.sin(2 * math.pi * 1.5 * t)
        inp[:, L.IN_STROKE_M] = 0.0
        inp[:, L.IN_VALID] = 1.0
        inp[:, L.IN_ACTUAL_STEP] = -1.0
        step(t, 0.002, inp, p, st, out)
        np.testing.assert_allclose(out[:, L.OUT_ZDOT_MPS], 0.0, atol=1e-12)


@pytest.mark.numerics
@pytest.mark.parametrize("g", [0.0, 0.5, 1.0])
def test_groundhook_term_blends_the_body_velocity_with_minus_the_wheel_velocity(g: float) -> None:
    """The law sees z_dot_b + g (s_dot / r - z_dot_b) = z_dot_b - g z_dot_w, per corner."""
    plain = make_params("skyhook", NOMINAL)
    ground = make_params("skyhook", NOMINAL, {"g_ground": g})
    inp, _, st, out = L.empty_arrays()
    st_p = st.copy()
    out_p = out.copy()
    rng = np.random.default_rng(3)
    for i in range(300):
        t = i * 0.002
        inp[:, L.IN_ACCEL_MPS2] = 2.0 * np.sin(2 * np.pi * 1.3 * t + np.arange(4)) + rng.normal(0, 0.3, 4)
        inp[:, L.IN_STROKE_M] = 0.01 * np.sin(2 * np.pi * 9.0 * t + np.arange(4))
        inp[:, L.IN_VALID] = 1.0
        inp[:, L.IN_ACTUAL_STEP] = -1.0
        step(t, 0.002, inp, ground, st, out)
        step(t, 0.002, inp, plain, st_p, out_p)
        zb = out_p[:, L.OUT_ZDOT_MPS]
        want = zb + g * (out[:, L.OUT_SDOT_MPS] / 0.65 - zb)
        np.testing.assert_allclose(out[:, L.OUT_ZDOT_MPS], want, rtol=1e-9, atol=1e-12)
    assert g == 0.0 or np.any(np.abs(out[:, L.OUT_ZDOT_MPS] - out_p[:, L.OUT_ZDOT_MPS]) > 1e-3)


@pytest.mark.numerics
@pytest.mark.parametrize(("stroke_m", "share"), [(0.0, 0.0), (-0.015, 0.5), (-0.045, 1.0)])
def test_groundhook_load_schedule_follows_the_static_sag(stroke_m: float, share: float) -> None:
    """With ground_sag_m the groundhook gain is g x clip(sag / ground_sag_m, 0, 1)."""
    full = make_params("skyhook", NOMINAL, {"g_ground": 0.8 * share})
    sched = make_params("skyhook", NOMINAL, {"g_ground": 0.8, "ground_sag_m": 0.03})
    inp, _, st, out = L.empty_arrays()
    st_f = st.copy()
    out_f = out.copy()
    for i in range(300):
        t = i * 0.002
        sag_inputs(inp, t, stroke_m)
        step(t, 0.002, inp, sched, st, out)
        step(t, 0.002, inp, full, st_f, out_f)
    # the slow mean settles near the static stroke; the share is the schedule's at that sag
    np.testing.assert_allclose(out[:, L.OUT_ZDOT_MPS], out_f[:, L.OUT_ZDOT_MPS], rtol=0.02, atol=1e-4)


@pytest.mark.numerics
def test_dead_zone_and_guard_floor() -> None:
    """The dead zone gates the schedule off below its floor; the guard's floor ramps with e and load."""
    assert schedule_factor(0.2, 0.3, 0.25) == 0.0
    assert schedule_factor(0.3, 0.3, 0.2) == pytest.approx(0.5)  # above 1.25 x the floor: unchanged
    assert schedule_factor(0.275, 0.0 + 0.3, 0.25) == pytest.approx(0.4 * 0.275**2 / (0.275**2 + 0.09))
    assert schedule_factor(0.1, 0.0, 0.25) == 1.0  # knee 0: the schedule is off, so is its dead zone
    assert guard_floor(5.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0) == 0  # off
    assert guard_floor(0.9, 1.0, 6.0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0) == 0  # below its start
    assert guard_floor(2.0, 1.0, 6.0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0) == 3  # half way up the ramp
    assert guard_floor(2.0, 0.5, 6.0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0) == 2  # 1.5 rounds to 2: half the load
    assert guard_floor(9.0, 1.0, 6.0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0) == 6  # the whole floor
    assert guard_floor(1.0, 1.0, 6.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0) == 6  # span 0: a step at the start
    assert guard_floor(9.0, 1.0, 8.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0) == 8
    # on the preview speed: the road class e^2 / v, or the speed with the excitation's ramp
    assert guard_floor(2.0, 1.0, 8.0, 1.0, 1.0, 0.0, 0.3, 0.1, 15.0, 2.0) == 0  # speed not known yet
    assert guard_floor(1.2, 1.0, 8.0, 1.0, 1.0, 2.78, 0.3, 0.1, 15.0, 2.0) == 8  # class 0.52: rough, slow
    assert guard_floor(1.3, 1.0, 8.0, 1.0, 1.0, 11.1, 0.3, 0.1, 15.0, 2.0) == 0  # class 0.15 at 40 km/h
    assert guard_floor(1.5, 1.0, 8.0, 1.0, 1.0, 18.0, 0.3, 0.1, 15.0, 2.0) == 4  # fast: the e ramp (half)
    assert guard_floor(1.5, 1.0, 8.0, 1.0, 1.0, 16.0, 0.3, 0.1, 15.0, 2.0) == 2  # speed ramp half way


@pytest.mark.numerics
@pytest.mark.parametrize(("stroke_m", "sag0_m", "floor"),
                         [(0.0, 0.0, 0), (-0.0225, 0.0, 3), (-0.06, 0.0, 6), (-0.01, 0.01, 0), (-0.0325, 0.01, 3)])
def test_guard_floor_follows_the_static_sag(stroke_m: float, sag0_m: float, floor: int) -> None:
    """With guard_sag_m the floor is guard_step x clip((sag - guard_sag0_m) / guard_sag_m, 0, 1) (excitation
    ramp full): no command goes below it once the stroke's slow mean has settled at the static sag; passive."""
    p = make_params("skyhook", NOMINAL, {"guard_step": 6.0, "guard_exc_mps2": 0.0, "guard_span_mps2": 0.0,
                                         "guard_sag_m": 0.045, "guard_sag0_m": sag0_m, "hold_n": 0.0})
    inp, _, st, out = L.empty_arrays()
    steps = []
    for i in range(400):
        t = i * 0.002
        sag_inputs(inp, t, stroke_m)
        step(t, 0.002, inp, p, st, out)
        assert np.all(out[:, L.OUT_FORCE_N] * out[:, L.OUT_SDOT_MPS] >= 0.0)
        steps.append(out[:, L.OUT_STEP].copy())
    np.testing.assert_allclose(st[:, L.S_GUARD_LOAD], min((-stroke_m - sag0_m) / 0.045, 1.0), rtol=0.02, atol=1e-3)
    late = np.array(steps[200:])
    assert late.min() == floor
    assert late.max() > floor  # the law still commands above the floor


NO_GEOMETRY = {k: v for k, v in NOMINAL.items() if k not in ("x_fwd_m", "y_left_m")}
# The light car's gate: no force below a slow road class of 0.05 m/s^3, the full law from 0.07; a 1 s slow mean.
CLASS_GATE = {"hold_n": 0.0, "bus_speed": 1.0, "guard_sag_m": 0.02, "exc_class_gate": 0.05,
              "exc_class_gate_span": 0.02, "exc_class_gate_s": 1.0}
# The heaviest load's floor: 6 steps from 35 mm of sag, full at 14-18 m/s (ramps from 12 and to 20), every road class.
HEAVY_FLOOR = {"bus_speed": 1.0, "guard_heavy_step": 6.0, "guard_heavy_sag_m": 0.035, "guard_heavy_speed_mps": 14.0,
               "guard_heavy_band_mps": 4.0, "guard_heavy_class": 0.0, "guard_heavy_class_band": 100.0}


@pytest.mark.parametrize(("law", "nominal", "gains", "message"), [
    ("osmc", NOMINAL, {"policy": 2.0}, "gains.policy"),
    ("skyhook", NOMINAL, {"guard_step": 9.0}, "gains.guard_step"),
    ("skyhook", NOMINAL, {"guard_class": 0.3}, "gains.guard_class"),
    ("skyhook", NOMINAL, {"preview": 1.0, "bus_speed": 1.0, "guard_class": 0.3}, "gains.bus_speed"),
    ("skyhook", NOMINAL, {"bus_speed": 0.5}, "gains.bus_speed"),
    ("skyhook", NOMINAL, {"bus_speed": 1.0}, "gains.bus_speed: needs gains.guard_class"),
    ("skyhook", NOMINAL, {"guard_sag0_m": 0.01}, "gains.guard_sag0_m: needs gains.guard_sag_m"),
    ("skyhook", NOMINAL, {"exc_floor_band_mps2": 0.4, "exc_knee_mps2": 0.3},
     "gains.exc_floor_band_mps2: needs a speed"),
    ("skyhook", NOMINAL, {"exc_floor_band_mps2": 0.4, "bus_speed": 1.0},
     "gains.exc_floor_band_mps2: needs gains.exc_knee_mps2"),
    ("skyhook", NOMINAL, {"exc_floor_speed_mps": -1.0}, "gains.exc_floor_speed_mps: must be a finite number"),
    ("skyhook", NO_GEOMETRY, {"preview": 1.0}, "gains.preview"),
    ("skyhook", NOMINAL, {"g_heave_light_drop": 0.3, "bus_speed": 1.0, "guard_sag_m": 0.02},
     "gains.g_heave_light_drop: needs gains.modal"),
    ("skyhook", NOMINAL, {"g_heave_light_drop": 1.3, "modal": 1.0, "bus_speed": 1.0, "guard_sag_m": 0.02},
     "gains.g_heave_light_drop: must be <= gains.g_heave"),
    ("skyhook", NOMINAL, {"g_heave_light_drop": 0.3, "modal": 1.0, "guard_sag_m": 0.02},
     "gains.g_heave_light_drop: needs a speed"),
    ("skyhook", NOMINAL, {"g_heave_light_drop": 0.3, "modal": 1.0, "bus_speed": 1.0},
     "gains.g_heave_light_drop: needs gains.guard_sag_m"),
    ("skyhook", NOMINAL, {**HEAVY_FLOOR, "guard_heavy_step": 9.0}, "gains.guard_heavy_step: must be 0..8"),
    ("skyhook", NOMINAL, {**HEAVY_FLOOR, "bus_speed": 0.0}, "gains.guard_heavy_step: needs a speed"),
    ("skyhook", NOMINAL, {**HEAVY_FLOOR, "guard_heavy_sag_m": 0.0}, "gains.guard_heavy_sag_m: must be > 0"),
    ("skyhook", NOMINAL, {**HEAVY_FLOOR, "guard_heavy_band_mps": 0.0},
     "gains.guard_heavy_band_mps: must be > 0 .* speed band"),
    ("skyhook", NOMINAL, {**HEAVY_FLOOR, "guard_heavy_class_band": 0.0},
     "gains.guard_heavy_class_band: must be > 0 .* road-class band"),
    ("skyhook", NOMINAL, {**CLASS_GATE, "bus_speed": 0.0}, "gains.exc_class_gate: needs a speed"),
    ("skyhook", NOMINAL, {**CLASS_GATE, "exc_class_gate_s": 0.0}, "gains.exc_class_gate_s: must be > 0"),
    ("skyhook", NOMINAL, {**CLASS_GATE, "guard_sag_m": 0.0}, "gains.exc_class_gate: needs gains.guard_sag_m"),
    ("skyhook", NOMINAL, {**CLASS_GATE, "exc_class_gate_soft": 0.5}, "gains.exc_class_gate_soft: must be 0, 1 or 2"),
    ("skyhook", NOMINAL, {"exc_class_gate_soft": 1.0}, "gains.exc_class_gate_soft: needs gains.exc_class_gate > 0"),
    ("skyhook", NOMINAL, {"idle_soft": 1.5}, "gains.idle_soft: must be 0, 1, 2 or 3"),
    ("skyhook", NOMINAL, {"travel_guard_k": 2.0}, "gains.travel_guard_step: must be 1..8"),
    ("skyhook", NOMINAL, {"travel_guard_k": 2.0, "travel_guard_step": 9.0}, "gains.travel_guard_step: must be 1..8"),
    ("skyhook", NOMINAL, {"travel_guard_k": 2.0, "travel_guard_step": 0.4}, "gains.travel_guard_step: must be 1..8"),
    ("skyhook", NOMINAL, {"travel_guard_window_s": 1.0}, "gains.travel_guard_window_s: needs gains.travel_guard_k"),
    ("skyhook", NOMINAL, {"travel_guard_k": -1.0}, "gains.travel_guard_k: must be a finite number >= 0"),
    ("skyhook", NOMINAL, {"travel_guard_k": 2.0, "travel_guard_step": 4.0, "travel_guard_window_s": -0.5},
     "gains.travel_guard_window_s: must be a finite number >= 0"),
    ("osmc", NOMINAL, {"mpc_n": 100.0}, "gains.mpc_n"),
    ("osmc", NO_GEOMETRY, {"modal": 1.0}, "gains.modal"),
])
def test_make_params_checks_policy_gains(law: str, nominal: dict, gains: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_params(law, nominal, gains)

# ---- a quarter car identical to the predictive policy's body model, no noise ----

@njit
def _quarter_car(n: int, p: np.ndarray, road: np.ndarray, mw: float, kt: float, stepper_p: np.ndarray,
                 acc_out: np.ndarray) -> None:
    """Four identical quarter cars (nominal mass, spring, ratio, valve lag, Table 2, stepper)."""
    dt = 0.001
    m = p[0, L.P_MASS_KG]
    k = p[0, L.P_WHEEL_RATE_NPM]
    r = p[0, L.P_RATIO]
    lag = p[0, L.P_VALVE_LAG_S]
    zb = np.zeros(4)
    vb = np.zeros(4)
    zw = np.zeros(4)
    vw = np.zeros(4)
    valve = np.full(4, 4.0)
    st = make_st()
    inp = np.zeros((4, L.N_IN))
    state = np.zeros((4, L.N_STATE))
    out = np.zeros((4, L.N_OUT))
    cmd = np.full(4, 4.0)
    cmd_valid = np.zeros(4)
    pos = np.full(4, 4.0)
    pending = False
    for i in range(n):
        if i % 2 == 0:  # a sensor sample set every 2 ms, a command every 4 ms
            for c in range(4):
                a = (-k * (zb[c] - zw[c]) - r * phi(valve[c], r * (vb[c] - vw[c]))) / m
                inp[c, L.IN_ACCEL_MPS2] = a
                inp[c, L.IN_STROKE_M] = r * (zb[c] - zw[c])
                inp[c, L.IN_VALID] = 1.0
                inp[c, L.IN_ACTUAL_STEP] = pos[c]
                acc_out[i // 2, c] = a
            step(i * dt, 2 * dt, inp, p, state, out)
            if pending:
                cmd_valid[:] = 1.0
                pending = False
            else:
                cmd_valid[:] = 0.0
            if (i // 2) % 2 == 0:
                for c in range(4):
                    cmd[c] = out[c, L.OUT_STEP]
                pending = True
        stepper_step(i * dt, dt, (cmd, cmd_valid), stepper_p, st, pos)
        cmd_valid[:] = 0.0
        for c in range(4):
            f = r * phi(valve[c], r * (vb[c] - vw[c]))
            fs = k * (zb[c] - zw[c]) + f
            ab = -fs / m
            aw = (fs - kt * (zw[c] - road[i, c])) / mw
            vb[c] += ab * dt
            zb[c] += vb[c] * dt
            vw[c] += aw * dt
            zw[c] += vw[c] * dt
            valve[c] += (pos[c] - valve[c]) * (1.0 - math.exp(-dt / lag))


@njit
def make_st() -> np.ndarray:
    st = np.zeros((4, 6))
    st[:, 0] = 4.0
    st[:, 1] = 4.0
    return st


def _quarter_car_rms(gains: dict[str, float]) -> float:
    """RMS body acceleration of four quarter cars on an ISO 8608 class D road at 40 km/h."""
    p = make_params("osmc", NOMINAL, {**gains, "mpc_wheel": 1.0} if gains.get("policy") else gains)
    p[:, L.P_MASS_KG] = 380.0
    p[:, L.P_WHEEL_RATE_NPM] = 22000.0
    p[:, L.P_UNSPRUNG_KG] = 40.0
    p[:, L.P_TYRE_RATE_NPM] = 200000.0
    n = 16000  # 16 s at 1 kHz
    v_mps = 40.0 / 3.6
    g_d = 1024e-6 * 0.1**2  # m^3: G_d(n) n^2 of class D; w = 2 -> white road velocity
    sigma_mps = math.sqrt(2 * math.pi**2 * g_d * v_mps / 0.001)
    rng = np.random.default_rng(5)
    road = np.cumsum(rng.normal(0.0, sigma_mps * 0.001, (n, 4)), axis=0)
    road -= np.linspace(0.0, 1.0, n)[:, None] * road[-1]  # no drift
    stepper_p = np.array([0.0075, 1.0, 4.0])
    acc = np.zeros((n // 2, 4))
    _quarter_car(n, p, road, 40.0, 200000.0, stepper_p, acc)
    return float(np.sqrt(np.mean(acc[1000:] ** 2)))


def test_predictive_policy_on_its_own_model_does_at_least_as_well_as_the_hold() -> None:
    """Quarter-car prediction (mpc_wheel) on quarter cars with its nominal values, no noise."""
    hold = _quarter_car_rms({})
    predictive = _quarter_car_rms({"policy": 1.0, "mpc_w_switch": 0.3})
    assert predictive <= hold, (predictive, hold)


def test_excitation_estimate_orders_the_roads() -> None:
    """The body-band excitation estimate orders ISO roads B < C < D < E (passive soft, 20 km/h)."""
    vehicle = load_vehicle()
    p = make_params("osmc", controller_nominal(vehicle))
    estimates = []
    for road in "BCDE":
        _, run = simulate("passive-soft", 20.0, Scenario(road=road, duration_s=12.0, seed=3), vehicle)
        inp, _, st, out = L.empty_arrays()
        seen = []
        for i in range(run.t_s.size):
            inp[:, L.IN_ACCEL_MPS2] = run.corner_accel_mps2[i]
            inp[:, L.IN_STROKE_M] = run.travel_m[i]
            inp[:, L.IN_VALID] = 1.0
            inp[:, L.IN_ACTUAL_STEP] = 0.0
            step(run.t_s[i], 0.002, inp, p, st, out)
            if run.t_s[i] > 4.0:
                seen.append(out[:, L.OUT_EXCITATION_MPS2].mean())
        estimates.append(float(np.mean(seen)))
    assert all(a < b for a, b in itertools.pairwise(estimates)), estimates


def test_daemon_runs_every_law_of_the_table_and_the_default() -> None:
    """Each law the daemon may run validates, builds its parameters and has a DBC mode value."""
    online = [row for row in LAWS if row.online]
    for name in (registry.DAMPER_COMMAND, "ControllerStatus"):
        sig = registry.message(name).get_signal_by_name(registry.mode_signal(name))
        dbc_modes = {int(v): str(n) for v, n in sig.choices.items()}
        for row in online:
            assert row.mode is not None and dbc_modes[int(row.mode)] == row.mode.name, (name, row.name)
    assert law_mode(DEFAULT_LAW) is not None
    settings = parse_settings({"bus": {"interface": "virtual", "channel": "x"}})
    assert settings["controller"]["law"] == DEFAULT_LAW
    for row in online:
        s = parse_settings({"bus": {"interface": "virtual", "channel": "x"}, "controller": {"law": row.name}})
        p = controller_params(s)
        assert p.shape == (L.N_CORNERS, L.N_PARAM)
        assert int(p[0, L.P_LAW]) == row.code, row.name


@pytest.mark.numerics
@pytest.mark.parametrize("speed_kmh", [10.0, 40.0, 80.0])
def test_preview_speed_from_the_wheelbase_delay(speed_kmh: float) -> None:
    """Rear strokes that repeat the front ones a wheelbase later give the speed (within one decimated lag),
    and 0 until the running correlations have PV_MEAN_S of samples; the guard on the road class acts only
    once the speed is known; passive all along."""
    p = make_params("skyhook", NOMINAL, {"preview": 1.0, "hold_n": 0.0, "guard_step": 6.0, "guard_class": 1e-6,
                                         "guard_class_span": 0.0})
    dt = 0.002
    wheelbase = NOMINAL["x_fwd_m"][0] - NOMINAL["x_fwd_m"][2]
    delay = round(wheelbase / (speed_kmh / 3.6) / dt)
    n = delay + round((L.PV_MEAN_S + 2.0) / dt)
    rng = np.random.default_rng(5)
    road = np.cumsum(rng.normal(0.0, 1e-4, (n + delay, 2)), axis=0)  # two tracks, random walk
    road -= np.convolve(road[:, 0], np.ones(50) / 50, "same")[:, None]  # the slow part off
    inp, _, st, out = L.empty_arrays()
    speeds = []
    steps = []
    for i in range(n):
        front = road[i + delay]
        rear = road[i]
        inp[:, L.IN_STROKE_M] = [front[0], front[1], rear[0], rear[1]]
        inp[:, L.IN_ACCEL_MPS2] = rng.normal(0.0, 0.5, 4)
        inp[:, L.IN_VALID] = 1.0
        inp[:, L.IN_ACTUAL_STEP] = -1.0
        step(i * dt, dt, inp, p, st, out)
        assert np.all(out[:, L.OUT_FORCE_N] * out[:, L.OUT_SDOT_MPS] >= 0.0)
        speeds.append(st[0, L.S_SPEED_MPS])
        steps.append(out[:, L.OUT_STEP].copy())
    speeds = np.array(speeds)
    known = speeds > 0.0
    assert np.array(steps)[~known].min() < 6 and np.array(steps)[known].min() == 6
    assert speeds[round(L.PV_MEAN_S / dt) - 10] == 0.0  # not known yet
    tol = wheelbase / ((delay / L.PV_DECIMATE - 1) * L.PV_DECIMATE * dt) - speed_kmh / 3.6
    assert speeds[-1] == pytest.approx(speed_kmh / 3.6, abs=tol + 1e-9)
    np.testing.assert_array_equal(st[:, L.S_SPEED_MPS], speeds[-1])


@pytest.mark.numerics
def test_guard_on_the_bus_speed() -> None:
    """With bus_speed the guard is scheduled on the inputs' vehicle speed from the first call; an unknown
    speed (-1, or not a number) takes the speed-scheduled floor away; the law's commands stay passive."""
    p = make_params("skyhook", NOMINAL, {"bus_speed": 1.0, "hold_n": 0.0, "guard_step": 6.0, "guard_class": 1e-6,
                                         "guard_class_span": 0.0})
    inp, _, st, out = L.empty_arrays()
    floors = []
    speeds = []
    phases = [2.78, -1.0, 11.1, float("nan"), 2.78]
    for i in range(5 * 300):
        t = i * 0.002
        sag_inputs(inp, t, 0.0)
        inp[:, L.IN_SPEED_MPS] = phases[i // 300]
        step(t, 0.002, inp, p, st, out)
        assert np.all(out[:, L.OUT_FORCE_N] * out[:, L.OUT_SDOT_MPS] >= 0.0)
        floors.append(out[:, L.OUT_STEP].min())
        speeds.append(st[0, L.S_SPEED_MPS])
    floors_by_phase = np.array(floors).reshape(5, 300)[:, 50:]  # after the filters' first samples
    speeds_by_phase = np.array(speeds).reshape(5, 300)
    assert floors_by_phase[0].min() == 6 and floors_by_phase[2].min() == 6 and floors_by_phase[4].min() == 6
    assert floors_by_phase[1].min() < 6 and floors_by_phase[3].min() < 6
    np.testing.assert_array_equal(speeds_by_phase[:, -1], [2.78, 0.0, 11.1, 0.0, 2.78])
    np.testing.assert_array_equal(st[:, L.S_SPEED_MPS], 2.78)


def test_tune_grid_families_make_valid_params() -> None:
    """Every search family of benchmarks/tune_grid.py, with each searched gain at both ends of its range,
    builds its law's parameters (a family whose guard needs a speed source it does not set fails here)."""
    bench = str(Path(__file__).resolve().parents[1] / "benchmarks")
    sys.path.insert(0, bench)
    try:
        tune_grid = importlib.import_module("tune_grid")
    finally:
        sys.path.remove(bench)
    assert "skyhook-bus-speed" in tune_grid.FAMILIES
    nominal = controller_nominal(load_vehicle())
    for family, (name, fixed, space) in tune_grid.FAMILIES.items():
        for end in (0, 1):
            searched = {gain: bounds[end] for gain, bounds in space.items()}
            gains = tune_grid.to_gains(fixed, searched)
            p = make_params(name, nominal, gains)
            for gain, value in gains.items():
                assert p[0, GAIN_COLUMNS[gain]] == pytest.approx(value), (family, gain)
    law, fixed, _ = tune_grid.FAMILIES["skyhook-bus-speed"]
    assert fixed["bus_speed"] == 1.0 and law == DEFAULT_LAW


@pytest.mark.numerics
def test_dead_zone_floor_on_the_speed() -> None:
    """floor + band x a trapezoid of the speed; the floor alone while the speed is unknown or band is 0."""
    band = (10.0, 4.0, 2.0)  # full from 10 to 14 m/s, ramping in from 8 and out to 16
    assert dead_zone_floor(0.25, 1.0, 0.0, *band) == 0.25  # unknown (the step writes 0 for -1)
    assert dead_zone_floor(0.25, 1.0, -1.0, *band) == 0.25
    assert dead_zone_floor(0.25, 1.0, math.nan, *band) == 0.25
    assert [dead_zone_floor(0.25, 1.0, v, *band) for v in (3.0, 9.0, 12.0, 15.0, 20.0)] == [0.25, 0.75, 1.25, 0.75,
                                                                                           0.25]
    assert dead_zone_floor(0.25, 0.0, 12.0, *band) == 0.25  # off
    assert [dead_zone_floor(0.25, 1.0, v, 0.0, 10.0, 4.0) for v in (0.5, 12.0)] == [1.25, 0.75]  # from standstill
    assert [dead_zone_floor(0.25, 1.0, v, 10.0, 4.0, 0.0) for v in (9.99, 10.0, 13.99, 14.0)] == [0.25, 1.25, 1.25,
                                                                                                 0.25]  # steps


def _floor_run(p: np.ndarray, speed_mps: float, n: int = 1500, stroke_m: float = 0.0) -> np.ndarray:
    """Outputs of ``n`` calls on a body-band excitation of ~0.6 m/s^2 at a constant bus speed (-1: unknown),
    the strokes about ``stroke_m`` from curb ride height (a loaded car sits lower), the actuator following the
    command; checks every call's commands (0..8, whole steps) and passivity."""
    inp, _, st, out = L.empty_arrays()
    rng = np.random.default_rng(3)
    outs = np.empty((n, 4, L.N_OUT))
    actual = np.full(4, 4.0)
    for i in range(n):
        t = i * 0.002
        inp[:, L.IN_ACCEL_MPS2] = np.sin(2 * np.pi * 1.3 * t + np.arange(4)) + rng.normal(0, 0.2, 4)
        inp[:, L.IN_STROKE_M] = (0.01 * np.sin(2 * np.pi * 1.3 * t + 1.0 + np.arange(4))
                                 + 0.003 * np.sin(2 * np.pi * 9.0 * t) + rng.normal(0, 2e-4, 4) + stroke_m)
        inp[:, L.IN_VALID] = 1.0
        inp[:, L.IN_ACTUAL_STEP] = actual
        inp[:, L.IN_SPEED_MPS] = speed_mps
        step(t, 0.002, inp, p, st, out)
        steps = out[:, L.OUT_STEP]
        assert np.all((steps >= 0) & (steps <= 8)) and np.all(steps == np.round(steps))
        assert np.all(out[:, L.OUT_FORCE_N] * out[:, L.OUT_SDOT_MPS] >= 0.0), "passivity"
        outs[i] = out
        actual += np.clip(steps - actual, -1.0, 1.0)
    return outs


@pytest.mark.numerics
@pytest.mark.parametrize(("speed_mps", "fixed_floor"),
                         [(-1.0, 0.25), (3.0, 0.25), (9.0, 0.75), (12.0, 1.25), (15.0, 0.75), (20.0, 0.25)])
def test_dead_zone_on_the_bus_speed_rides_as_the_fixed_floor_of_that_speed(speed_mps: float,
                                                                           fixed_floor: float) -> None:
    """At a constant bus speed the scheduled dead zone gives exactly the outputs of the law with the fixed
    floor of that speed; with the speed unknown (-1) those of the law without the schedule."""
    gains = {"hold_n": 0.0, "exc_knee_mps2": 0.3, "exc_floor_mps2": 0.25}
    scheduled = make_params("skyhook", NOMINAL, {**gains, "bus_speed": 1.0, "exc_floor_band_mps2": 1.0,
                                                 "exc_floor_speed_mps": 10.0, "exc_floor_band_mps": 4.0,
                                                 "exc_floor_speed_span_mps": 2.0})
    fixed = make_params("skyhook", NOMINAL, {**gains, "exc_floor_mps2": fixed_floor})
    got = _floor_run(scheduled, speed_mps)
    np.testing.assert_array_equal(got, _floor_run(fixed, speed_mps))
    if fixed_floor != 0.25:  # the excitation (~0.6) lies between the floors: the schedule changes the ride
        base = make_params("skyhook", NOMINAL, gains)
        assert not np.array_equal(got[:, :, L.OUT_STEP], _floor_run(base, speed_mps)[:, :, L.OUT_STEP])


@pytest.mark.numerics
def test_the_default_with_the_scheduled_floor_and_no_speed_is_the_default() -> None:
    """Unknown speed: the default law with the dead zone on the speed commands as the default does."""
    sched = {"exc_floor_band_mps2": 0.5, "exc_floor_speed_mps": 9.0, "exc_floor_band_mps": 5.0,
             "exc_floor_speed_span_mps": 3.0}
    np.testing.assert_array_equal(_floor_run(make_params(DEFAULT_LAW, NOMINAL, sched), -1.0),
                                  _floor_run(make_params(DEFAULT_LAW, NOMINAL), -1.0))


@pytest.mark.numerics
def test_heave_light_drop() -> None:
    """drop x (1 - load) x the speed's ramp; nothing while the speed is unknown, on a loaded car, or off."""
    assert heave_light_drop(0.4, 0.0, 20.0, 10.0, 4.0) == pytest.approx(0.4)  # light car, above the ramp
    assert heave_light_drop(0.4, 0.0, 12.0, 10.0, 4.0) == pytest.approx(0.2)  # half way up the ramp
    assert heave_light_drop(0.4, 0.25, 20.0, 10.0, 4.0) == pytest.approx(0.3)  # partly loaded
    assert heave_light_drop(0.4, 1.0, 20.0, 10.0, 4.0) == 0.0  # loaded
    assert heave_light_drop(0.4, 0.0, 9.0, 10.0, 4.0) == 0.0  # below the ramp
    for unknown in (0.0, -1.0, math.nan):
        assert heave_light_drop(0.4, 0.0, unknown, 0.0, 0.0) == 0.0
    assert heave_light_drop(0.0, 0.0, 20.0, 0.0, 0.0) == 0.0  # off
    assert heave_light_drop(0.4, 0.0, 0.5, 0.0, 0.0) == pytest.approx(0.4)  # from standstill: any known speed


HEAVE_LIGHT = {"hold_n": 0.0, "modal": 1.0, "g_heave": 1.5, "g_roll": 0.9, "g_pitch": 1.1, "guard_sag_m": 0.02,
               "guard_sag0_m": 0.004}


@pytest.mark.numerics
@pytest.mark.parametrize(("speed_mps", "stroke_m", "g_heave"),
                         [(-1.0, 0.0, 1.5), (3.0, 0.0, 1.5), (12.0, 0.0, 1.25), (20.0, 0.0, 1.0),
                          (20.0, -0.045, 1.5), (12.0, -0.045, 1.5)])
def test_heave_gain_on_the_bus_speed_rides_as_the_fixed_gain_of_that_speed_and_load(
        speed_mps: float, stroke_m: float, g_heave: float) -> None:
    """At a constant bus speed the light car's lowered heave gain gives exactly the outputs of the modal law
    with the fixed heave gain of that speed; with the speed unknown (-1), or on a loaded car (45 mm of sag:
    the guard's load factor 1), those of the law without the drop."""
    scheduled = make_params("skyhook", NOMINAL, {**HEAVE_LIGHT, "bus_speed": 1.0, "g_heave_light_drop": 0.5,
                                                 "g_heave_light_speed_mps": 10.0, "g_heave_light_span_mps": 4.0})
    fixed = make_params("skyhook", NOMINAL, {**HEAVE_LIGHT, "g_heave": g_heave})
    got = _floor_run(scheduled, speed_mps, stroke_m=stroke_m)
    np.testing.assert_array_equal(got, _floor_run(fixed, speed_mps, stroke_m=stroke_m))
    if g_heave != 1.5:  # the heave gain changes the ride
        base = make_params("skyhook", NOMINAL, HEAVE_LIGHT)
        assert not np.array_equal(got[:, :, L.OUT_ZDOT_MPS], _floor_run(base, speed_mps)[:, :, L.OUT_ZDOT_MPS])


@pytest.mark.numerics
def test_the_default_with_the_heave_drop_and_no_speed_is_the_default() -> None:
    """Unknown speed: the default law with the light car's heave drop commands as the default does."""
    sched = {"g_heave_light_drop": 0.4, "g_heave_light_speed_mps": 8.0, "g_heave_light_span_mps": 4.0}
    np.testing.assert_array_equal(_floor_run(make_params(DEFAULT_LAW, NOMINAL, sched), -1.0),
                                  _floor_run(make_params(DEFAULT_LAW, NOMINAL), -1.0))


@pytest.mark.numerics
def test_heavy_floor() -> None:
    """max_step from the sag on, x a band of the speed (ramps of half its width) x the road class e^2 / v in its
    band, rounded; 0 while the speed is unknown or the term is off."""
    bands = (0.035, 14.0, 4.0, 0.05, 0.2)  # from 35 mm; full 14-18 m/s, ramps from 12 and to 20; class 0.05-0.25
    e60 = math.sqrt(0.1 * 16.0)  # road class 0.1 at 16 m/s
    assert heavy_floor(e60, 0.045, 16.0, 5.0, *bands) == 5  # heavy, in both bands
    assert heavy_floor(e60, 0.035, 16.0, 5.0, *bands) == 5  # from the sag on
    assert heavy_floor(e60, 0.030, 16.0, 5.0, *bands) == 0  # below it (the 1800 kg car's 30 mm)
    for unknown in (0.0, -1.0, math.nan):
        assert heavy_floor(e60, 0.045, unknown, 5.0, *bands) == 0
    assert heavy_floor(e60, 0.045, 16.0, 0.0, *bands) == 0  # off
    assert [heavy_floor(math.sqrt(0.1 * v), 0.045, v, 6.0, *bands)
            for v in (11.0, 13.0, 14.0, 18.0, 19.0, 21.0)] == [0, 3, 6, 6, 3, 0]  # the speed band
    assert heavy_floor(math.sqrt(0.1 * 13.0), 0.045, 13.0, 5.0, *bands) == 3  # 2.5 rounds to 3
    assert [heavy_floor(math.sqrt(c * 16.0), 0.045, 16.0, 6.0, *bands)
            for c in (0.0, 0.04, 0.06, 0.2, 0.24, 0.26, 0.31)] == [0, 0, 6, 6, 6, 0, 0]  # the class band: steps
    assert heavy_floor(e60, 0.045, 16.0, 8.0, *bands) == 8


@pytest.mark.numerics
@pytest.mark.parametrize(("speed_mps", "stroke_m", "floor"),
                         [(16.0, -0.045, 6), (13.0, -0.045, 3), (19.0, -0.045, 3), (16.0, -0.03, 0),
                          (-1.0, -0.045, 0), (10.0, -0.045, 0), (25.0, -0.045, 0)])
def test_heavy_floor_on_the_bus_speed_rides_as_the_guard_of_that_floor(speed_mps: float, stroke_m: float,
                                                                       floor: int) -> None:
    """At a constant bus speed, on a car sitting ``stroke_m`` from curb ride height, the heaviest load's floor
    gives exactly the outputs of the law with the guard's floor of that many steps (its ramps always full);
    below its sag, out of its speed band or with the speed unknown, those of the law without it."""
    scheduled = make_params("skyhook", NOMINAL, {"hold_n": 0.0, **HEAVY_FLOOR})
    if floor:
        fixed = make_params("skyhook", NOMINAL, {"hold_n": 0.0, "bus_speed": 1.0, "guard_step": float(floor),
                                                 "guard_class": 1e-9, "guard_class_span": 0.0})
    else:
        fixed = make_params("skyhook", NOMINAL, {"hold_n": 0.0})
    got = _floor_run(scheduled, speed_mps, stroke_m=stroke_m)
    np.testing.assert_array_equal(got, _floor_run(fixed, speed_mps, stroke_m=stroke_m))
    steps = got[50:, :, L.OUT_STEP]
    if floor:
        assert steps.min() == floor and steps.max() > floor  # the law still commands above the floor
        base = _floor_run(make_params("skyhook", NOMINAL, {"hold_n": 0.0}), speed_mps, stroke_m=stroke_m)
        assert base[50:, :, L.OUT_STEP].min() < floor


@pytest.mark.numerics
def test_heavy_floor_takes_the_larger_floor() -> None:
    """With both floors the command is at least the larger: the guard's 6 steps stay under a heavy floor of 3."""
    guard = {"hold_n": 0.0, "bus_speed": 1.0, "guard_step": 6.0, "guard_class": 1e-9, "guard_class_span": 0.0}
    both = make_params("skyhook", NOMINAL, {**guard, **HEAVY_FLOOR, "guard_heavy_step": 3.0})
    np.testing.assert_array_equal(_floor_run(both, 16.0, stroke_m=-0.045),
                                  _floor_run(make_params("skyhook", NOMINAL, guard), 16.0, stroke_m=-0.045))


@pytest.mark.numerics
@pytest.mark.parametrize("heavy", [{k: v for k, v in HEAVY_FLOOR.items() if k != "bus_speed"}, {}])
def test_the_default_with_the_heavy_floor_and_no_speed_is_the_default_without_it(heavy: dict[str, float]) -> None:
    """Unknown speed, on a car sitting 45 mm low: the default law with the heaviest load's floor (its own, or
    another) commands as the default with the floor off does; the default has the floor on."""
    off = make_params(DEFAULT_LAW, NOMINAL, {"guard_heavy_step": 0.0})
    np.testing.assert_array_equal(_floor_run(make_params(DEFAULT_LAW, NOMINAL, heavy), -1.0, stroke_m=-0.045),
                                  _floor_run(off, -1.0, stroke_m=-0.045))
    assert make_params(DEFAULT_LAW, NOMINAL)[0, GAIN_COLUMNS["guard_heavy_step"]] > 0.0


@pytest.mark.numerics
def test_class_gate() -> None:
    """1 - (1 - the ramp of the slow class) x (1 - load); open while the speed is unknown, before the slow estimate
    starts (-1) or off."""
    assert class_gate(0.5, 20.0, 0.0, 0.05, 0.02) == 0.0  # class 0.025: a light car asks nothing
    assert class_gate(1.2, 20.0, 0.0, 0.05, 0.02) == pytest.approx(0.5)  # class 0.06: half way up the ramp
    assert class_gate(2.0, 20.0, 0.0, 0.05, 0.02) == 1.0  # class 0.1: the full law
    assert class_gate(0.5, 20.0, 1.0, 0.05, 0.02) == 1.0  # loaded: never gated
    assert class_gate(0.5, 20.0, 0.25, 0.05, 0.02) == pytest.approx(0.25)
    for unknown in (0.0, -1.0, math.nan):
        assert class_gate(0.5, unknown, 0.0, 0.05, 0.02) == 1.0
    assert class_gate(-1.0, 20.0, 0.0, 0.05, 0.02) == 1.0  # not started
    assert class_gate(0.5, 20.0, 0.0, 0.0, 0.02) == 1.0  # off
    assert class_gate(0.99, 20.0, 0.0, 0.05, 0.0) == 0.0 and class_gate(1.0, 20.0, 0.0, 0.05, 0.0) == 1.0  # a step


@pytest.mark.numerics
@pytest.mark.parametrize(("speed_mps", "stroke_m", "gated"),
                         [(20.0, 0.0, True), (-1.0, 0.0, False), (20.0, -0.045, False), (1.0, 0.0, False)])
def test_class_gate_on_the_bus_speed(speed_mps: float, stroke_m: float, gated: bool) -> None:
    """Excitation ~0.6 m/s^2 (mean square ~0.36): at 20 m/s (class ~0.018) the light car's law asks nothing once the
    slow estimate has started (EXC_SLOW_FILL_S): its commands are those of the law asking no force (c_sky 0); with
    the speed unknown, on a
    car sitting 45 mm low (the guard's load factor 1) or at 1 m/s (class ~0.36) the outputs are those of the law
    without the gate, call by call."""
    gated_p = make_params("skyhook", NOMINAL, CLASS_GATE)
    plain = make_params("skyhook", NOMINAL, {k: v for k, v in CLASS_GATE.items() if not k.startswith("exc_class")
                                             and k != "bus_speed"})
    n = 2500
    got = _floor_run(gated_p, speed_mps, n=n, stroke_m=stroke_m)
    ref = _floor_run(plain, speed_mps, n=n, stroke_m=stroke_m)
    start = round(L.EXC_SLOW_FILL_S / 0.002)
    np.testing.assert_array_equal(got[:start], ref[:start])  # open until the slow estimate starts
    if gated:
        zero = _floor_run(make_params("skyhook", NOMINAL, {"hold_n": 0.0, "c_sky_nspm": 0.0}), speed_mps, n=n)
        cols = [L.OUT_STEP, L.OUT_FORCE_N]
        np.testing.assert_array_equal(got[start + 5:, :, cols], zero[start + 5:, :, cols])
        assert not np.array_equal(got[start + 5:, :, cols], ref[start + 5:, :, cols])  # the gate changes the ride
    else:
        np.testing.assert_array_equal(got, ref)


def _held_run(p: np.ndarray, speed_mps: float, stroke_m: float = 0.0, n: int = 2500) -> np.ndarray:
    """Commands (n, 4) at a constant bus speed: a body-band excitation of ~0.9 m/s^2 RMS (above the default's dead
    zone; class ~0.04 m/s^3 at 20 m/s), the piston speed small (the stroke +-2 mm at 1.3 Hz), the actuator following
    the command."""
    inp, _, st, out = L.empty_arrays()
    rng = np.random.default_rng(5)
    cmds = np.empty((n, 4))
    actual = np.full(4, 4.0)
    for i in range(n):
        t = i * 0.002
        inp[:, L.IN_ACCEL_MPS2] = 1.3 * np.sin(2 * np.pi * 1.3 * t + np.arange(4)) + rng.normal(0, 0.02, 4)
        inp[:, L.IN_STROKE_M] = 0.002 * np.sin(2 * np.pi * 1.3 * t + 1.0 + np.arange(4)) + stroke_m
        inp[:, L.IN_VALID] = 1.0
        inp[:, L.IN_ACTUAL_STEP] = actual
        inp[:, L.IN_SPEED_MPS] = speed_mps
        step(t, 0.002, inp, p, st, out)
        cmds[i] = out[:, L.OUT_STEP]
        assert np.all(out[:, L.OUT_FORCE_N] * out[:, L.OUT_SDOT_MPS] >= 0.0), "passivity"
        actual += np.clip(cmds[i] - actual, -1.0, 1.0)
    return cmds


@pytest.mark.numerics
def test_a_closed_class_gate_commands_passive_softs_step() -> None:
    """The default law with the gate (0.05 m/s^3, 1 s slow mean) on a light car at 20 m/s, class well under the gate
    once the slow estimate has started: with exc_class_gate_soft 0 the law asking no force keeps commanding steps
    above 0 (the hold keeps the step it had; the step of least force at a low piston speed is not step 0); with 1
    every command from then on is step 0, passive soft's; with 2 also before the slow estimate starts. On a car
    sitting 45 mm low (the guard's load factor 1) the gain changes nothing."""
    gate = {"exc_class_gate": 0.05, "exc_class_gate_span": 0.02, "exc_class_gate_s": 1.0}
    runs = {soft: _held_run(make_params(DEFAULT_LAW, NOMINAL, {**gate, "exc_class_gate_soft": soft}), 20.0)
            for soft in (0.0, 1.0, 2.0)}
    start = round(L.EXC_SLOW_FILL_S / 0.002)
    assert runs[0.0][:start].max() > 0  # the law acts while the gate is open, before the slow estimate starts
    assert runs[0.0][start + 5:].max() > 0  # closed, but not passive soft's step
    np.testing.assert_array_equal(runs[1.0][:start - 2], runs[0.0][:start - 2])  # the same until the gate closes
    assert np.all(runs[1.0][start + 5:] == 0)
    assert np.all(runs[2.0] == 0)  # the class taken as 0 before the start: closed from the first call
    loaded = {soft: _held_run(make_params(DEFAULT_LAW, NOMINAL, {**gate, "exc_class_gate_soft": soft}), 20.0,
                              stroke_m=-0.045) for soft in (0.0, 2.0)}
    np.testing.assert_array_equal(loaded[2.0], loaded[0.0])
    assert loaded[0.0].max() > 0


@pytest.mark.numerics
def test_slow_excitation_is_a_running_mean_then_a_slow_mean() -> None:
    """-1 for the first EXC_SLOW_FILL_S; then the running mean of the 1 s mean square, which becomes an
    exponential mean over exc_class_gate_s once that is the shorter memory."""
    _, p, s, _ = L.empty_arrays()
    p[:, L.P_EXC_CLASS_GATE_S] = 1.0
    dt = 0.002
    s[0, L.S_EXC_MS] = 0.5
    first = [slow_excitation(0, p, s, dt) for _ in range(round(L.EXC_SLOW_FILL_S / dt) + 1)]
    started = sum(1 for x in first if x != -1.0)  # 1 or 2: the sum of the sample periods meets 2 s at the end
    assert 1 <= started <= 2 and first[:-2] == [-1.0] * (len(first) - 2) and first[-1] == pytest.approx(0.5)
    s[0, L.S_EXC_MS] = 1.0
    got = [slow_excitation(0, p, s, dt) for _ in range(250)]  # 0.5 s more: a running mean of 0.5 and 1.0
    assert got[-1] == pytest.approx((0.5 * started + 1.0 * 250) / (started + 250), rel=1e-6)
    for _ in range(round(5.0 / dt)):  # 5 s later: the 1 s exponential mean has settled on 1.0
        last = slow_excitation(0, p, s, dt)
    assert last == pytest.approx(1.0, abs=0.01)


def _idle_run(p: np.ndarray, accel_mps2: float, n: int = 2000, quiet_from: int | None = None,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Commands, the law's body velocity and the piston speed (n, 4) at 10 m/s on the bus: a body-band acceleration
    of ``accel_mps2`` amplitude (0.1 m/s^2 from call ``quiet_from`` on), the stroke +-2 mm at 1.3 Hz out of phase
    with it, the actuator following."""
    inp, _, st, out = L.empty_arrays()
    rng = np.random.default_rng(3)
    cmds, zdot, sdot = np.empty((n, 4)), np.empty((n, 4)), np.empty((n, 4))
    actual = np.zeros(4)
    for i in range(n):
        t = i * 0.002
        amplitude = accel_mps2 if quiet_from is None or i < quiet_from else 0.1
        inp[:, L.IN_ACCEL_MPS2] = amplitude * np.sin(2 * np.pi * 1.3 * t + np.arange(4)) + rng.normal(0, 0.02, 4)
        inp[:, L.IN_STROKE_M] = 0.002 * np.sin(2 * np.pi * 1.3 * t + 2.5 + np.arange(4))
        inp[:, L.IN_VALID] = 1.0
        inp[:, L.IN_ACTUAL_STEP] = actual
        inp[:, L.IN_SPEED_MPS] = 10.0
        step(t, 0.002, inp, p, st, out)
        cmds[i], zdot[i], sdot[i] = out[:, L.OUT_STEP], out[:, L.OUT_ZDOT_MPS], out[:, L.OUT_SDOT_MPS]
        assert np.all(out[:, L.OUT_FORCE_N] * out[:, L.OUT_SDOT_MPS] >= 0.0), "passivity"
        actual += np.clip(cmds[i] - actual, -1.0, 1.0)
    return cmds, zdot, sdot


@pytest.mark.numerics
def test_idle_soft_rides_passive_softs_step_where_the_law_asks_no_force() -> None:
    """The law acts for 3 s, then the road goes quiet, below the default's dead zone, where the law asks no force: with
    idle_soft 0 it still commands steps above 0 there (the hold keeps a step the law had, or the step of least force
    at the piston speed, not step 0 at a slow piston: Table 2 is not monotonic in the step there); with 1 every
    command is step 0 once the excitation estimate is under the dead zone. Out of the dead zone, with 3, every call
    where the law's force (the sign of its body velocity) opposes the piston speed commands step 0; with 0 some such
    calls do not; with 2 step 0 is the hold's target there."""
    quiet = {idle: _idle_run(make_params(DEFAULT_LAW, NOMINAL, {"idle_soft": idle}), 1.5, n=4000, quiet_from=1500)[0]
             for idle in (0.0, 1.0)}
    assert quiet[0.0][:1500].max() > 0 and quiet[1.0][:1500].max() > 0  # the law acts first
    assert quiet[0.0][3000:].max() > 0
    assert np.all(quiet[1.0][3000:] == 0)
    for idle in (0.0, 2.0, 3.0):
        cmds, zdot, sdot = _idle_run(make_params(DEFAULT_LAW, NOMINAL, {"idle_soft": idle}), 1.5)
        against = (zdot * sdot < 0.0)[500:]
        now, before = cmds[500:], cmds[499:-1]
        assert against.sum() > 100 and (now[~against] > 0).any()  # the law acts where it can help
        if idle == 3.0:
            assert np.all(now[against] == 0)
        elif idle == 2.0:  # step 0 is the target: the hold keeps the step it had, or moves to 0
            assert np.all((now[against] == 0) | (now[against] == before[against]))
            assert (now[against] == 0).any() and (now[against] > 0).any()
        else:  # the step of least force: some moves to a step above 0 where the law cannot help
            assert ((now[against] != before[against]) & (now[against] > 0)).any()


@pytest.mark.numerics
def test_travel_floor_acts_on_the_stroke_moving_out_into_its_tail() -> None:
    """The deflection's mean square is a running mean, then the slow mean's filter; the floor is the guard's step while
    the deflection ahead (lead x stroke rate) is beyond k RMS deflections and the least deflection with the stroke
    moving out; 0 moving in, inside the tail or under the least deflection; with a window, only that long after the
    law's own step was above 0."""
    _, p, s, _ = L.empty_arrays()
    dt = 0.002
    p[:, L.P_TRAVEL_GUARD_K] = 2.0
    p[:, L.P_TRAVEL_GUARD_STEP] = 6.0
    p[:, L.P_TRAVEL_GUARD_LEAD_S] = 0.02
    p[:, L.P_TRAVEL_GUARD_MIN_M] = 0.001
    g = 1.0 - math.exp(-2.0 * math.pi * 0.05 * dt)
    s[:, L.S_GAIN + L.G_BIAS] = g
    s[0, L.S_STROKE_MEAN_M] = -0.03  # a loaded car: the deflection is about the slow mean, not curb height
    s[0, L.S_SDOT_MPS] = 0.0
    for _ in range(500):  # +-2 mm about the mean, alternately, for 2 s: a running mean square of 4e-6 m^2
        for d in (0.002, -0.002):
            s[0, L.S_STROKE_PREV_M] = -0.03 + d
            assert travel_floor(0, p, s, dt, 0) == 0  # not moving
    assert s[0, L.S_DEFL_MS] == pytest.approx(4e-6, rel=1e-9)
    s[0, L.S_STROKE_PREV_M] = -0.03 + 0.004
    for _ in range(1000):  # past 1 / (2 pi 0.05 Hz) = 3.2 s: the slow mean's filter from 4e-6 toward 16e-6
        travel_floor(0, p, s, dt, 0)
    before = s[0, L.S_DEFL_MS]
    for _ in range(500):  # 500 calls more at the filter's gain
        travel_floor(0, p, s, dt, 0)
    assert s[0, L.S_DEFL_MS] == pytest.approx(16e-6 + (before - 16e-6) * (1.0 - g) ** 500, rel=1e-9)

    def floor(d_m: float, sdot_mps: float, law_step: int = 0) -> int:
        s[0, L.S_STROKE_PREV_M] = -0.03 + d_m
        s[0, L.S_SDOT_MPS] = sdot_mps
        s[0, L.S_DEFL_MS] = 4e-6  # RMS 2 mm: the tail from 4 mm
        return travel_floor(0, p, s, dt, law_step)

    assert floor(0.005, 0.1) == 6 and floor(-0.005, -0.1) == 6  # out in rebound and in compression
    assert floor(0.005, -0.01) == 0  # 4.8 mm ahead, beyond the tail, but moving back in
    assert floor(0.003, 0.1) == 6  # 3 mm + 20 ms x 0.1 m/s ahead: 5 mm
    assert floor(0.003, 0.01) == 0  # 3.2 mm ahead: inside the tail of 4 mm, beyond the least deflection of 1 mm
    p[0, L.P_TRAVEL_GUARD_MIN_M] = 0.006
    assert floor(0.005, 0.01) == 0  # 5.2 mm ahead: beyond the tail, under the least deflection
    p[0, L.P_TRAVEL_GUARD_MIN_M] = 0.001
    p[0, L.P_TRAVEL_GUARD_WINDOW_S] = 0.009
    assert floor(0.005, 0.1) == 0  # the law has not left step 0: no floor
    assert floor(0.005, 0.1, law_step=2) == 6
    for _ in range(4):  # 2-8 ms later: in the window
        assert floor(0.005, 0.1) == 6
    assert floor(0.005, 0.1) == 0  # 10 ms after the law's step 2: out of it


@pytest.mark.numerics
def test_cannot_help_is_a_force_against_the_piston_speed_or_below_the_least_force() -> None:
    forces = np.empty(9)
    phi_all(0.1, forces)  # rebound: every step's force > 0
    least = min(forces)
    r = 0.65
    assert cannot_help(-100.0, 0.1, r, forces)  # against the piston speed
    assert cannot_help(0.0, 0.1, r, forces)
    assert cannot_help(0.9 * least * r, 0.1, r, forces)  # below the least force of the nine steps
    assert not cannot_help(1.1 * least * r, 0.1, r, forces)


@pytest.mark.numerics
def test_the_travel_guard_raises_the_step_only_out_of_the_dead_zone() -> None:
    """The default law with a guard that the drive's strokes reach: below the dead zone the commands are those without
    it (passive soft's with idle_soft 1), out of it the guard raises some commands to its step."""
    guard = {"idle_soft": 1.0, "travel_guard_k": 1.0, "travel_guard_step": 7.0, "travel_guard_lead_s": 0.02,
             "travel_guard_min_m": 0.0005}
    quiet = _idle_run(make_params(DEFAULT_LAW, NOMINAL, guard), 0.2)[0]
    assert np.all(quiet == 0)
    off = _idle_run(make_params(DEFAULT_LAW, NOMINAL, {"idle_soft": 1.0}), 1.5)[0]
    on = _idle_run(make_params(DEFAULT_LAW, NOMINAL, guard), 1.5)[0]
    assert (on[500:] >= 7).sum() > (off[500:] >= 7).sum()
