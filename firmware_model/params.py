"""Build the controller's parameter array from a law code, gains and the nominal car.

The controller always runs on nominal parameters (curb load, new dampers, no
friction): the model error the paper's AFFOSMC is meant to absorb lives in the
plant, never here.
"""

import math
from collections.abc import Mapping, Sequence

import numpy as np

from . import lqr
from .layout import (
    LAW_CLIPPED_OPTIMAL,
    LAW_CODES,
    N_CORNERS,
    N_PARAM,
    N_RP_STAGES,
    P_ALPHA_RADPS,
    P_ARB_RATE_NPM,
    P_BUS_SPEED,
    P_C_SKY_NSPM,
    P_DELTA_MPS2,
    P_E_SCALE_MPS2,
    P_EXC_CLASS_GATE,
    P_EXC_CLASS_GATE_S,
    P_EXC_CLASS_GATE_SOFT,
    P_EXC_CLASS_GATE_SPAN,
    P_EXC_FLOOR_BAND_MPS,
    P_EXC_FLOOR_BAND_MPS2,
    P_EXC_FLOOR_MPS2,
    P_EXC_FLOOR_SPEED_MPS,
    P_EXC_FLOOR_SPEED_SPAN_MPS,
    P_EXC_KNEE_MPS2,
    P_FAILSAFE_STEP,
    P_FC_ACCEL_HZ,
    P_FC_BIAS_HZ,
    P_FC_LEAK_HZ,
    P_FC_SDOT_BODY_HZ,
    P_FC_STROKE_HZ,
    P_FIT_HEAVE,
    P_FIT_PITCH,
    P_FIT_ROLL,
    P_G_GROUND,
    P_G_HEAVE,
    P_G_HEAVE_LIGHT_DROP,
    P_G_HEAVE_LIGHT_SPAN_MPS,
    P_G_HEAVE_LIGHT_SPEED_MPS,
    P_G_PITCH,
    P_G_ROLL,
    P_GROUND_SAG_M,
    P_GUARD_CLASS,
    P_GUARD_CLASS_SPAN,
    P_GUARD_EXC_MPS2,
    P_GUARD_HEAVY_BAND_MPS,
    P_GUARD_HEAVY_CLASS,
    P_GUARD_HEAVY_CLASS_BAND,
    P_GUARD_HEAVY_SAG_M,
    P_GUARD_HEAVY_SPEED_MPS,
    P_GUARD_HEAVY_STEP,
    P_GUARD_SAG0_M,
    P_GUARD_SAG_M,
    P_GUARD_SPAN_MPS2,
    P_GUARD_SPEED_MPS,
    P_GUARD_SPEED_SPAN_MPS,
    P_GUARD_STEP,
    P_H_PER_S,
    P_HOLD_N,
    P_HOLD_REL,
    P_IDLE_SOFT,
    P_K_MAX_KG,
    P_K_MIN_KG,
    P_LAW,
    P_LQR_C_REF_NSPM,
    P_LQR_GAIN,
    P_LQR_GAIN_W,
    P_LQR_TYRE_EST,
    P_LQR_W_FORCE,
    P_LQR_W_TRAVEL,
    P_LQR_W_TYRE,
    P_LQR_WEIGHTING,
    P_MASS_KG,
    P_MODAL,
    P_MPC_DELAY_S,
    P_MPC_DT_S,
    P_MPC_H_PER_S,
    P_MPC_N,
    P_MPC_W_ACC,
    P_MPC_W_FORCE,
    P_MPC_W_SWITCH,
    P_MPC_WHEEL,
    P_MU,
    P_PASSIVE_STEP,
    P_POLICY,
    P_PREVIEW,
    P_RATIO,
    P_REAR_PREVIEW_CMD,
    P_REAR_PREVIEW_EXC_MPS2,
    P_REAR_PREVIEW_LEAD_S,
    P_REAR_PREVIEW_LOAD_MAX,
    P_REAR_PREVIEW_PLAN,
    P_REAR_PREVIEW_SWITCH_N,
    P_STEP_TIME_S,
    P_TRAVEL_GUARD_EXC_MPS2,
    P_TRAVEL_GUARD_K,
    P_TRAVEL_GUARD_LEAD_S,
    P_TRAVEL_GUARD_MIN_M,
    P_TRAVEL_GUARD_STEP,
    P_TRAVEL_GUARD_WINDOW_S,
    P_TYRE_RATE_NPM,
    P_UNSPRUNG_KG,
    P_VALVE_LAG_S,
    P_WHEEL_RATE_NPM,
    P_X_FWD_M,
    P_Y_LEFT_M,
)
from .policy import MPC_N_MAX, rigid_body_fit

# Gains and filter settings, with the column each fills. The values are the
# defaults chosen by `benchmarks/tune.py` (see README, "Tuning").
GAIN_COLUMNS: dict[str, int] = {
    "h_per_s": P_H_PER_S,
    "mu": P_MU,
    "delta_mps2": P_DELTA_MPS2,
    "k_max_kg": P_K_MAX_KG,
    "k_min_kg": P_K_MIN_KG,
    "e_scale_mps2": P_E_SCALE_MPS2,
    "c_sky_nspm": P_C_SKY_NSPM,
    "alpha_radps": P_ALPHA_RADPS,
    "failsafe_step": P_FAILSAFE_STEP,
    "fc_stroke_hz": P_FC_STROKE_HZ,
    "fc_accel_hz": P_FC_ACCEL_HZ,
    "fc_leak_hz": P_FC_LEAK_HZ,
    "fc_bias_hz": P_FC_BIAS_HZ,
    "hold_n": P_HOLD_N,
    "policy": P_POLICY,
    "hold_rel": P_HOLD_REL,
    "exc_knee_mps2": P_EXC_KNEE_MPS2,
    "modal": P_MODAL,
    "g_heave": P_G_HEAVE,
    "g_roll": P_G_ROLL,
    "g_pitch": P_G_PITCH,
    "mpc_n": P_MPC_N,
    "mpc_dt_s": P_MPC_DT_S,
    "mpc_delay_s": P_MPC_DELAY_S,
    "mpc_w_acc": P_MPC_W_ACC,
    "mpc_h_per_s": P_MPC_H_PER_S,
    "mpc_w_force": P_MPC_W_FORCE,
    "mpc_w_switch": P_MPC_W_SWITCH,
    "step_time_s": P_STEP_TIME_S,
    "fc_sdot_body_hz": P_FC_SDOT_BODY_HZ,
    "mpc_wheel": P_MPC_WHEEL,
    "g_ground": P_G_GROUND,
    "ground_sag_m": P_GROUND_SAG_M,
    "lqr_w_tyre": P_LQR_W_TYRE,
    "lqr_w_travel": P_LQR_W_TRAVEL,
    "lqr_w_force": P_LQR_W_FORCE,
    "lqr_c_ref_nspm": P_LQR_C_REF_NSPM,
    "lqr_tyre_est": P_LQR_TYRE_EST,
    "lqr_weighting": P_LQR_WEIGHTING,
    "exc_floor_mps2": P_EXC_FLOOR_MPS2,
    "guard_step": P_GUARD_STEP,
    "guard_exc_mps2": P_GUARD_EXC_MPS2,
    "guard_span_mps2": P_GUARD_SPAN_MPS2,
    "guard_sag_m": P_GUARD_SAG_M,
    "preview": P_PREVIEW,
    "guard_class": P_GUARD_CLASS,
    "guard_class_span": P_GUARD_CLASS_SPAN,
    "guard_speed_mps": P_GUARD_SPEED_MPS,
    "guard_speed_span_mps": P_GUARD_SPEED_SPAN_MPS,
    # Appended, not inserted: the calibration DID 0x0200 lists the gains in this order.
    "bus_speed": P_BUS_SPEED,
    "guard_sag0_m": P_GUARD_SAG0_M,
    "exc_floor_band_mps2": P_EXC_FLOOR_BAND_MPS2,
    "exc_floor_speed_mps": P_EXC_FLOOR_SPEED_MPS,
    "exc_floor_band_mps": P_EXC_FLOOR_BAND_MPS,
    "exc_floor_speed_span_mps": P_EXC_FLOOR_SPEED_SPAN_MPS,
    "g_heave_light_drop": P_G_HEAVE_LIGHT_DROP,
    "g_heave_light_speed_mps": P_G_HEAVE_LIGHT_SPEED_MPS,
    "g_heave_light_span_mps": P_G_HEAVE_LIGHT_SPAN_MPS,
    "guard_heavy_step": P_GUARD_HEAVY_STEP,
    "guard_heavy_sag_m": P_GUARD_HEAVY_SAG_M,
    "guard_heavy_speed_mps": P_GUARD_HEAVY_SPEED_MPS,
    "guard_heavy_band_mps": P_GUARD_HEAVY_BAND_MPS,
    "guard_heavy_class": P_GUARD_HEAVY_CLASS,
    "guard_heavy_class_band": P_GUARD_HEAVY_CLASS_BAND,
    "exc_class_gate": P_EXC_CLASS_GATE,
    "exc_class_gate_span": P_EXC_CLASS_GATE_SPAN,
    "exc_class_gate_s": P_EXC_CLASS_GATE_S,
    "exc_class_gate_soft": P_EXC_CLASS_GATE_SOFT,
    "idle_soft": P_IDLE_SOFT,
    "travel_guard_k": P_TRAVEL_GUARD_K,
    "travel_guard_step": P_TRAVEL_GUARD_STEP,
    "travel_guard_lead_s": P_TRAVEL_GUARD_LEAD_S,
    "travel_guard_min_m": P_TRAVEL_GUARD_MIN_M,
    "travel_guard_exc_mps2": P_TRAVEL_GUARD_EXC_MPS2,
    "travel_guard_window_s": P_TRAVEL_GUARD_WINDOW_S,
    "rear_preview_lead_s": P_REAR_PREVIEW_LEAD_S,
    "rear_preview_plan": P_REAR_PREVIEW_PLAN,
    "rear_preview_switch_n": P_REAR_PREVIEW_SWITCH_N,
    "rear_preview_cmd": P_REAR_PREVIEW_CMD,
    "rear_preview_load_max": P_REAR_PREVIEW_LOAD_MAX,
    "rear_preview_exc_mps2": P_REAR_PREVIEW_EXC_MPS2,
}

DEFAULT_GAINS: dict[str, float] = {
    "h_per_s": 15.0,  # 1/s, sliding surface slope (6)
    "mu": 177.0,  # 1/s^2 scale of (14): |f̃| <= mu M_b T
    "delta_mps2": 0.089,  # m/s^2, chattering constant (14)
    "k_max_kg": 5.7,  # kg, fuzzy gain at |e| >= e_scale
    "k_min_kg": 0.47,  # kg, fuzzy gain at e = 0
    "e_scale_mps2": 1.86,  # m/s^2, |e| of the outer fuzzy sets
    "c_sky_nspm": 5040.0,  # N s/m, skyhook coefficient at the wheel
    "alpha_radps": 5.43,  # rad/s, SH-ADD crossover
    "failsafe_step": 6.0,  # medium-hard
    "fc_stroke_hz": 25.0,  # Hz, low-pass after the stroke differentiator
    "fc_accel_hz": 30.0,  # Hz, acceleration low-pass
    "fc_leak_hz": 0.2,  # Hz, leak of the velocity integrator
    "fc_bias_hz": 0.05,  # Hz, slow mean removed from acceleration and stroke
    "hold_n": 388.0,  # N, command hysteresis at the piston (0: plain φ⁻¹ every sample)
    # Command policy beyond the paper (firmware_model/policy.py); off by default.
    "policy": 0.0,  # 0: φ⁻¹ + hold, 1: model-predictive step scheduling
    "hold_rel": 0.0,  # hold grows by this fraction of the RMS wanted piston force
    "exc_knee_mps2": 0.0,  # m/s^2, gain schedule knee on the body-band RMS acceleration (0: off)
    "modal": 0.0,  # 1: the law sees heave/roll/pitch rebuilt with the gains below
    "g_heave": 1.0,
    "g_roll": 1.0,
    "g_pitch": 1.0,
    "mpc_n": 16.0,  # prediction steps (16 x 2.5 ms = 40 ms, the stepper's travel over 5 steps)
    "mpc_dt_s": 0.0025,  # s, prediction step
    "mpc_delay_s": 0.0105,  # s, command -> first step: mean wait for the 4 ms frame + one tick + 7.5 ms
    "mpc_w_acc": 1.0,  # weight on a^2
    "mpc_h_per_s": 15.0,  # 1/s, h of the cost's sliding variable a + h z_dot
    "mpc_w_force": 0.0,  # weight on ((f - the law's f) / m)^2
    "mpc_w_switch": 0.0,  # cost per step of target change
    "step_time_s": 0.0075,  # s, stepper's time per step (paper §2)
    "fc_sdot_body_hz": 0.0,  # Hz, > 0: the law sees the piston speed low-passed again (body band)
    "mpc_wheel": 0.0,  # 1: predict a quarter car with wheel and tyre (road held) instead of a given s_dot
    "g_ground": 0.0,  # groundhook term: the law's velocity input + g (s_dot / r - z_dot): c_sky (z_dot - g z_dot_w)
    "ground_sag_m": 0.0,  # m, > 0: g_ground x clip(mean static sag / this, 0, 1) (load schedule; 0: off)
    # Clipped-optimal law (firmware_model/lqr.py): the LQR's cost weights, all on accelerations squared.
    "lqr_w_tyre": 0.001,  # on (k_t t / m)^2, the dynamic tyre force over the corner's sprung mass
    "lqr_w_travel": 0.0001,  # on (k d / m)^2, the deflection's spring force over the corner's sprung mass
    "lqr_w_force": 0.01,  # on ((f - c_ref d_dot) / m)^2; must be > 0 for the clipped-optimal law
    "lqr_c_ref_nspm": 0.0,  # N s/m at the wheel: the force weight is on the departure from this damper
    "lqr_tyre_est": 1.0,  # 1: tyre deflection from the wheel's equation, 0: taken as 0
    "lqr_weighting": 1.0,  # 1: the comfort cost on a_v's weighted accelerations (Wk heave, We roll/pitch), 0: plain
    # Dead zone and road-holding guard (firmware_model/policy.py); off by default.
    "exc_floor_mps2": 0.0,  # m/s^2, dead zone: below this e the law asks nothing (soft), back in full at 1.25 x it
    "guard_step": 0.0,  # steps, the most the road-holding guard raises the step floor (0: off)
    "guard_exc_mps2": 0.0,  # m/s^2, body-band excitation where the guard's floor starts ...
    "guard_span_mps2": 0.0,  # m/s^2, ... and the span over which it ramps to guard_step (0: a step)
    "guard_sag_m": 0.0,  # m, > 0: the floor x clip((mean static sag - guard_sag0_m) / this, 0, 1) (the load;
    #                      0: no load factor)
    "guard_sag0_m": 0.0,  # m, the static sag up to which the guard's load factor is 0 (a car near curb weight)
    "preview": 0.0,  # 1: estimate the speed from the front-to-rear delay of the stroke rate (needs x_fwd_m)
    "bus_speed": 0.0,  # 1: the guard's speed is the vehicle speed from the bus (inputs IN_SPEED_MPS; not with preview)
    "guard_class": 0.0,  # m/s^3, > 0: the guard ramps on the road class e^2 / speed from this (needs a speed) ...
    "guard_class_span": 0.0,  # m/s^3, ... over this span; or on the speed (with the excitation ramp):
    "guard_speed_mps": 0.0,  # m/s, the speed ramp's start ...
    "guard_speed_span_mps": 0.0,  # m/s, ... and span
    # The dead zone's floor on the speed (bus or preview): exc_floor_mps2 + exc_floor_band_mps2 in a band of
    # speeds (a trapezoid: full from exc_floor_speed_mps to that + exc_floor_band_mps, ramping in and out over
    # exc_floor_speed_span_mps); while the speed is unknown, exc_floor_mps2 alone.
    "exc_floor_band_mps2": 0.0,  # m/s^2, the dead-zone floor added in the speed band (0: off)
    "exc_floor_speed_mps": 0.0,  # m/s, the band in full from this speed ...
    "exc_floor_band_mps": 0.0,  # m/s, ... over this width ...
    "exc_floor_speed_span_mps": 0.0,  # m/s, ... ramping in below and out above over this span (0: steps)
    # The modal heave gain on a light car at speed (bus or preview): g_heave - g_heave_light_drop x (1 - the guard's
    # load factor) x a ramp of the speed from g_heave_light_speed_mps over g_heave_light_span_mps; while the speed
    # is unknown, g_heave.
    "g_heave_light_drop": 0.0,  # how much lower the heave gain is on a light car at speed (0: off; <= g_heave)
    "g_heave_light_speed_mps": 0.0,  # m/s, the drop ramps in from this speed ...
    "g_heave_light_span_mps": 0.0,  # m/s, ... over this span (0: a step)
    # A second step floor for the heaviest load only (bus or preview speed): guard_heavy_step from a mean static sag of
    # guard_heavy_sag_m on, in a band of the speed (full from guard_heavy_speed_mps over guard_heavy_band_mps, ramps
    # of half that width each side) and of the road class e^2 / speed (from guard_heavy_class over
    # guard_heavy_class_band); the step is at least the larger of the two floors; while the speed is unknown, no
    # second floor.
    "guard_heavy_step": 0.0,  # steps, the most it raises the floor (0: off; 0..8)
    "guard_heavy_sag_m": 0.0,  # m, ... from this mean static sag on (> 0) ...
    "guard_heavy_speed_mps": 0.0,  # m/s, ... in full from this speed ...
    "guard_heavy_band_mps": 0.0,  # m/s, ... over this width (> 0; ramps of half of it below and above) ...
    "guard_heavy_class": 0.0,  # m/s^3, ... on road classes from this ...
    "guard_heavy_class_band": 0.0,  # m/s^3, ... over this width (> 0)
    # A gate on a slow road-class estimate for the light car (bus or preview speed): the wanted force x 1 - (1 -
    # ramp(slow class, exc_class_gate, exc_class_gate_span)) x (1 - the guard's load factor); the slow class the
    # body-band excitation's mean square over exc_class_gate_s over the speed; open while the speed is unknown.
    "exc_class_gate": 0.0,  # m/s^3, below this slow road class the light car's law asks nothing (0: off) ...
    "exc_class_gate_span": 0.0,  # m/s^3, ... the full law from this much more (0: a step)
    "exc_class_gate_s": 0.0,  # s, time constant of the slow mean square (> 0 with the gate)
    # 1: a closed gate commands step 0 (passive soft's) at once; 2: also closed on a light car before the slow
    # estimate starts; 0: a closed gate commands as a law asking no force (the hold, the least-force step)
    "exc_class_gate_soft": 0.0,
    # what a law asking no force commands: 0 the step of least force at the piston speed (through the hold);
    # 1 step 0 at once in the dead zone and where the class gate is closed; 2 also step 0 as the hold's target where
    # the law cannot help (force against the piston speed or below the least force); 3 step 0 at once in both cases
    "idle_soft": 0.0,
    "travel_guard_k": 0.0,  # the travel guard's tail, RMS deflections of the stroke about its slow mean (0: off) ...
    "travel_guard_step": 0.0,  # ... the step floor while the stroke moves out beyond it ...
    "travel_guard_lead_s": 0.0,  # s, ... the deflection taken this far ahead at the stroke rate ...
    "travel_guard_min_m": 0.0,  # m, ... and beyond at least this much damper stroke ...
    "travel_guard_exc_mps2": 0.0,  # m/s^2, ... from this excitation on (0: wherever the law is out of its dead zone)
    "travel_guard_window_s": 0.0,  # s, ... and only this long after the law's own target was above 0 (0: any time)
    # s, the rear corners' piston speed this far ahead, from the front stroke rate a wheelbase earlier (0: off)
    "rear_preview_lead_s": 0.0,
    "rear_preview_plan": 0.0,  # stages of the rear preview's step planner, one stepper step each (0: off)
    "rear_preview_switch_n": 0.0,  # N, what a move costs the planner (as a force error)
    "rear_preview_cmd": 1.0,  # the planner's stage whose step is commanded
    "rear_preview_load_max": 1.0,  # the planner up to this load factor of the guard (0: a light car only; 1: any)
    "rear_preview_exc_mps2": 0.0,  # m/s^2, the planner only above this excitation (0: wherever the law asks a force)
}

NOMINAL_KEYS = ("mass_kg", "wheel_rate_npm", "ratio", "valve_lag_s")
# Corner positions about the nominal sprung CG (rigid-body fit of the modal rebuild); optional:
# without them the modal rebuild is unavailable.
GEOMETRY_KEYS = ("x_fwd_m", "y_left_m")
# Unsprung mass and tyre rate for the predictive policy's quarter car; optional (defaults below).
WHEEL_KEYS = {"unsprung_mass_kg": (P_UNSPRUNG_KG, 40.0), "tyre_rate_npm": (P_TYRE_RATE_NPM, 200000.0)}
# What the clipped-optimal law's ride model needs beyond the above (and the corner positions).
RIDE_MODEL_KEYS = ("arb_rate_npm", "roll_inertia_kgm2", "pitch_inertia_kgm2")


def make_params(law_code: int, nominal: Mapping[str, Sequence[float] | float],
                gains: Mapping[str, float] | None = None, passive_step: int = 0) -> np.ndarray:
    """Parameter array (4, N_PARAM) for the law ``law_code`` (``LAW_*``) on the nominal car ``nominal``.

    ``nominal`` maps ``mass_kg``, ``wheel_rate_npm``, ``ratio`` and ``valve_lag_s``
    to one value or four (per corner). ``gains`` overrides DEFAULT_GAINS by name;
    ``passive_step`` is the fixed step of ``LAW_PASSIVE``. Raises ValueError naming the
    offending key. Laws by name: ``affosmc.base.laws.make_params``.
    """
    if law_code not in LAW_CODES:
        raise ValueError(f"controller: unknown law code {law_code!r}; one of {', '.join(map(str, LAW_CODES))}")
    if not 0 <= passive_step <= 8:
        raise ValueError(f"controller: passive step must be 0..8, got {passive_step}")
    merged = {**DEFAULT_GAINS, **(gains or {})}
    # The columns are checked and collected as Python floats, then written in two assignments: the
    # scalar row (law, passive step, gains) to all corners, the per-corner columns over it (the two
    # sets of columns are disjoint, see _CORNER_COLUMNS). The same numbers as column by column.
    corner_cols, corner_vals = _corner_columns(nominal)
    row = [0.0] * N_PARAM
    row[P_LAW] = law_code
    row[P_PASSIVE_STEP] = passive_step
    _check_gains(_gain_row(merged, row), nominal)
    p = np.empty((N_CORNERS, N_PARAM))
    p[:] = row
    p[:, corner_cols] = np.array(corner_vals).T
    if law_code == LAW_CLIPPED_OPTIMAL:
        _clipped_optimal(p, nominal, merged)
    return p


def _corner_columns(nominal: Mapping[str, Sequence[float] | float]) -> tuple[list[int], list[list[float]]]:
    """The per-corner columns of the nominal car and their four values each (ValueError naming the key)."""
    corner_cols: list[int] = []
    corner_vals: list[list[float]] = []
    for key, col in zip(NOMINAL_KEYS, (P_MASS_KG, P_WHEEL_RATE_NPM, P_RATIO, P_VALVE_LAG_S), strict=True):
        if key not in nominal:
            raise ValueError(f"nominal.{key}: missing")
        corner_cols.append(col)
        corner_vals.append(_positive(key, nominal[key]))
    for key, (col, default) in WHEEL_KEYS.items():
        corner_cols.append(col)
        corner_vals.append(_positive(key, nominal.get(key, default)))
    if all(key in nominal for key in GEOMETRY_KEYS):
        x_fwd = _per_corner(nominal["x_fwd_m"])
        y_left = _per_corner(nominal["y_left_m"])
        if not all(math.isfinite(v) for v in (*x_fwd, *y_left)):
            raise ValueError("nominal.x_fwd_m/y_left_m: must be finite")
        fit = rigid_body_fit(np.array(x_fwd), np.array(y_left))
        corner_cols += (P_X_FWD_M, P_Y_LEFT_M, P_FIT_HEAVE, P_FIT_ROLL, P_FIT_PITCH)
        corner_vals += (x_fwd, y_left, fit[0].tolist(), fit[1].tolist(), fit[2].tolist())
    return corner_cols, corner_vals


def _gain_row(merged: Mapping[str, float], row: list[float]) -> dict[str, float]:
    """Each gain of ``merged`` into its column of ``row``: known names, finite, >= 0; the gains as floats."""
    gains: dict[str, float] = {}
    for key, raw in merged.items():
        if key not in GAIN_COLUMNS:
            raise ValueError(f"gains.{key}: unknown gain; one of {', '.join(GAIN_COLUMNS)}")
        gain = float(raw)
        if not math.isfinite(gain) or gain < 0.0:
            raise ValueError(f"gains.{key}: must be a finite number >= 0, got {gain}")
        row[GAIN_COLUMNS[key]] = gain
        gains[key] = gain
    return gains


def _check_gains(merged: Mapping[str, float], nominal: Mapping[str, object]) -> None:
    """The gains' ranges, switches and what each needs of the others and of the nominal car."""
    if not 0 <= merged["guard_step"] <= 8:
        raise ValueError(f"gains.guard_step: must be 0..8, got {merged['guard_step']}")
    if not 0 <= merged["guard_heavy_step"] <= 8:
        raise ValueError(f"gains.guard_heavy_step: must be 0..8, got {merged['guard_heavy_step']}")
    if not 0 <= merged["failsafe_step"] <= 8:
        raise ValueError(f"gains.failsafe_step: must be 0..8, got {merged['failsafe_step']}")
    for key in ("fc_stroke_hz", "fc_accel_hz", "e_scale_mps2", "delta_mps2", "mpc_dt_s", "step_time_s"):
        if merged[key] <= 0.0:
            raise ValueError(f"gains.{key}: must be > 0")
    for key in ("policy", "modal", "mpc_wheel", "preview", "bus_speed"):
        if merged[key] not in (0.0, 1.0):
            raise ValueError(f"gains.{key}: must be 0 or 1, got {merged[key]}")
    if merged["mpc_n"] != round(merged["mpc_n"]) or not 1 <= merged["mpc_n"] <= MPC_N_MAX:
        raise ValueError(f"gains.mpc_n: must be an integer 1..{MPC_N_MAX}, got {merged['mpc_n']}")
    if merged["modal"] == 1.0 and not all(key in nominal for key in GEOMETRY_KEYS):
        raise ValueError("gains.modal: needs nominal.x_fwd_m and nominal.y_left_m (corner positions)")
    if merged["preview"] == 1.0 and not all(key in nominal for key in GEOMETRY_KEYS):
        raise ValueError("gains.preview: needs nominal.x_fwd_m and nominal.y_left_m (corner positions)")
    if merged["preview"] == 1.0 and merged["bus_speed"] == 1.0:
        raise ValueError("gains.bus_speed: not with gains.preview 1 (one source for the guard's speed)")
    if merged["bus_speed"] == 1.0 and merged["guard_class"] <= 0.0 and merged["exc_floor_band_mps2"] <= 0.0 \
            and merged["g_heave_light_drop"] <= 0.0 and merged["guard_heavy_step"] <= 0.0 \
            and merged["exc_class_gate"] <= 0.0 and merged["rear_preview_lead_s"] <= 0.0 \
            and merged["rear_preview_plan"] <= 0.0:
        raise ValueError("gains.bus_speed: needs gains.guard_class > 0, gains.exc_floor_band_mps2 > 0, "
                         "gains.g_heave_light_drop > 0, gains.guard_heavy_step > 0, gains.exc_class_gate > 0, "
                         "gains.rear_preview_lead_s > 0 or gains.rear_preview_plan > 0 (a term it schedules)")
    if merged["exc_class_gate"] > 0.0:
        _needs_speed(merged, "exc_class_gate")
        if merged["exc_class_gate_s"] <= 0.0:
            raise ValueError("gains.exc_class_gate_s: must be > 0 with gains.exc_class_gate")
        if merged["guard_sag_m"] <= 0.0:
            raise ValueError("gains.exc_class_gate: needs gains.guard_sag_m > 0 (the load factor that tells a light "
                             "car)")
    if merged["travel_guard_k"] > 0.0 and not 1.0 <= merged["travel_guard_step"] <= 8.0:
        raise ValueError(f"gains.travel_guard_step: must be 1..8 with gains.travel_guard_k > 0, got "
                         f"{merged['travel_guard_step']}")
    if merged["travel_guard_k"] <= 0.0:
        for key in ("travel_guard_step", "travel_guard_lead_s", "travel_guard_min_m", "travel_guard_exc_mps2",
                    "travel_guard_window_s"):
            if merged[key] > 0.0:
                raise ValueError(f"gains.{key}: needs gains.travel_guard_k > 0")
    _check_rear_preview(merged, nominal)
    if merged["idle_soft"] not in (0.0, 1.0, 2.0, 3.0):
        raise ValueError(f"gains.idle_soft: must be 0, 1, 2 or 3, got {merged['idle_soft']}")
    if merged["exc_class_gate_soft"] not in (0.0, 1.0, 2.0):
        raise ValueError("gains.exc_class_gate_soft: must be 0, 1 or 2")
    if merged["exc_class_gate_soft"] > 0.0 and merged["exc_class_gate"] <= 0.0:
        raise ValueError("gains.exc_class_gate_soft: needs gains.exc_class_gate > 0")
    if merged["exc_floor_band_mps2"] > 0.0:
        _needs_speed(merged, "exc_floor_band_mps2")
        if merged["exc_knee_mps2"] <= 0.0:
            raise ValueError("gains.exc_floor_band_mps2: needs gains.exc_knee_mps2 > 0 (the schedule the dead "
                             "zone gates)")
    if merged["g_heave_light_drop"] > 0.0:
        if merged["modal"] != 1.0:
            raise ValueError("gains.g_heave_light_drop: needs gains.modal 1 (the heave gain it lowers)")
        if merged["g_heave_light_drop"] > merged["g_heave"]:
            raise ValueError(f"gains.g_heave_light_drop: must be <= gains.g_heave ({merged['g_heave']}), "
                             f"got {merged['g_heave_light_drop']}")
        _needs_speed(merged, "g_heave_light_drop")
        if merged["guard_sag_m"] <= 0.0:
            raise ValueError("gains.g_heave_light_drop: needs gains.guard_sag_m > 0 (the load factor that tells a "
                             "light car)")
    if merged["guard_heavy_step"] > 0.0:
        _needs_speed(merged, "guard_heavy_step")
        if merged["guard_heavy_sag_m"] <= 0.0:
            raise ValueError("gains.guard_heavy_sag_m: must be > 0 with gains.guard_heavy_step (the load it is for; "
                             "a floor for every load is gains.guard_step)")
        for key, what in (("guard_heavy_band_mps", "speed"), ("guard_heavy_class_band", "road-class")):
            if merged[key] <= 0.0:
                raise ValueError(f"gains.{key}: must be > 0 with gains.guard_heavy_step (the {what} band is empty)")
    if merged["guard_sag0_m"] > 0.0 and merged["guard_sag_m"] <= 0.0:
        raise ValueError("gains.guard_sag0_m: needs gains.guard_sag_m > 0 (the load factor it offsets)")
    if merged["guard_class"] > 0.0 and merged["preview"] != 1.0 and merged["bus_speed"] != 1.0:
        raise ValueError("gains.guard_class: needs a speed, gains.preview 1 (the estimate) or gains.bus_speed 1")
    for key in ("lqr_tyre_est", "lqr_weighting"):
        if merged[key] not in (0.0, 1.0):
            raise ValueError(f"gains.{key}: must be 0 or 1, got {merged[key]}")


# Columns make_params writes per corner; none of them is a gain's column.
_CORNER_COLUMNS = (P_MASS_KG, P_WHEEL_RATE_NPM, P_RATIO, P_VALVE_LAG_S, *(col for col, _ in WHEEL_KEYS.values()),
                   P_X_FWD_M, P_Y_LEFT_M, P_FIT_HEAVE, P_FIT_ROLL, P_FIT_PITCH)
if set(_CORNER_COLUMNS) & {*GAIN_COLUMNS.values(), P_LAW, P_PASSIVE_STEP}:
    raise ImportError("firmware_model.params: a gain column is also a per-corner column")



def _check_rear_preview(merged: Mapping[str, float], nominal: Mapping[str, object]) -> None:
    """The rear preview: a speed, the corner positions (the wheelbase), whole stages within N_RP_STAGES."""
    plan = merged["rear_preview_plan"]
    if merged["rear_preview_lead_s"] <= 0.0 and plan <= 0.0:
        return
    _needs_speed(merged, "rear_preview_lead_s" if plan <= 0.0 else "rear_preview_plan")
    if not all(key in nominal for key in GEOMETRY_KEYS):
        raise ValueError("gains.rear_preview_lead_s: needs nominal.x_fwd_m and nominal.y_left_m (the wheelbase)")
    if plan != int(plan) or plan > N_RP_STAGES:
        raise ValueError(f"gains.rear_preview_plan: must be a whole number of stages 0..{N_RP_STAGES}, got {plan}")
    cmd = merged["rear_preview_cmd"]
    if plan > 0.0 and (cmd != int(cmd) or cmd >= plan):
        raise ValueError(f"gains.rear_preview_cmd: must be a stage 0..{int(plan) - 1} of the plan, got {cmd}")
    if merged["rear_preview_load_max"] > 1.0:
        raise ValueError(f"gains.rear_preview_load_max: must be 0..1, got {merged['rear_preview_load_max']}")

def _needs_speed(merged: Mapping[str, float], key: str) -> None:
    """A term scheduled on the vehicle speed needs a source of it: the bus's or the preview estimate."""
    if merged["preview"] != 1.0 and merged["bus_speed"] != 1.0:
        raise ValueError(f"gains.{key}: needs a speed, gains.bus_speed 1 or gains.preview 1")


def _per_corner(value: Sequence[float] | float) -> list[float]:
    """The four corners' values of a nominal entry (one value or four): ``np.broadcast_to(value, 4)``."""
    if isinstance(value, (float, int)):
        return [float(value)] * N_CORNERS
    if isinstance(value, np.ndarray) and value.shape == (N_CORNERS,) and value.dtype == np.float64:
        return value.tolist()
    return np.broadcast_to(np.asarray(value, dtype=float), (N_CORNERS,)).tolist()


def _positive(key: str, value: Sequence[float] | float) -> list[float]:
    """``_per_corner`` of ``nominal.<key>``, each finite and > 0 (ValueError naming the key)."""
    values = _per_corner(value)
    if not all(math.isfinite(v) and v > 0.0 for v in values):
        raise ValueError(f"nominal.{key}: must be positive, got {values}")
    return values


# The LQR gains designed so far, by everything the design depends on (a simulation study builds the same
# parameters for every run; a design is ~10 ms, a 20 s run of the simulator ~20 ms).
_DESIGNS: dict[tuple[object, ...], np.ndarray] = {}


def _clipped_optimal(p: np.ndarray, nominal: Mapping[str, Sequence[float] | float], gains: Mapping[str, float]) -> None:
    """The LQR gain rows (P_LQR_GAIN) of the nominal car's ride model for the weights in ``gains``."""
    for key in (*GEOMETRY_KEYS, *RIDE_MODEL_KEYS):
        if key not in nominal:
            raise ValueError(f"nominal.{key}: missing (the clipped-optimal law's ride model needs it)")
    arb = np.broadcast_to(np.asarray(nominal["arb_rate_npm"], dtype=float), (N_CORNERS,))
    inertia = [float(np.asarray(nominal[key], dtype=float)) for key in ("roll_inertia_kgm2", "pitch_inertia_kgm2")]
    if not (np.all(np.isfinite(arb)) and np.all(arb >= 0.0)):
        raise ValueError(f"nominal.arb_rate_npm: must be >= 0, got {arb.tolist()}")
    for key, value in zip(("roll_inertia_kgm2", "pitch_inertia_kgm2"), inertia, strict=True):
        if not (np.isfinite(value) and value > 0.0):
            raise ValueError(f"nominal.{key}: must be positive, got {value}")
    if gains["lqr_w_force"] <= 0.0:
        raise ValueError("gains.lqr_w_force: must be > 0")
    columns = (P_MASS_KG, P_X_FWD_M, P_Y_LEFT_M, P_WHEEL_RATE_NPM, P_UNSPRUNG_KG, P_TYRE_RATE_NPM)
    weights = (gains["lqr_w_tyre"], gains["lqr_w_travel"], gains["lqr_w_force"], gains["lqr_c_ref_nspm"],
               gains["lqr_weighting"])
    design_key = (p[:, columns].tobytes(), arb.tobytes(), *inertia, *weights)
    if design_key not in _DESIGNS:
        model = lqr.ride_model(p[:, P_MASS_KG], p[:, P_X_FWD_M], p[:, P_Y_LEFT_M], p[:, P_WHEEL_RATE_NPM], arb,
                               p[:, P_UNSPRUNG_KG], p[:, P_TYRE_RATE_NPM], inertia[0], inertia[1])
        try:
            design = lqr.design(model, *weights[:4], weighting=weights[4] == 1.0)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ValueError(f"gains.lqr_w_force: no LQR design for these weights ({exc})") from None
        if len(_DESIGNS) >= 64:
            _DESIGNS.pop(next(iter(_DESIGNS)))
        _DESIGNS[design_key] = np.hstack((design.gain, design.gain_w))
    p[:, P_ARB_RATE_NPM] = arb
    p[:, P_LQR_GAIN:P_LQR_GAIN + lqr.N_X] = _DESIGNS[design_key][:, :lqr.N_X]
    p[:, P_LQR_GAIN_W:P_LQR_GAIN_W + lqr.N_W] = _DESIGNS[design_key][:, lqr.N_X:]
