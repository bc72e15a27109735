"""The controller step: signal chain and control laws for the four corners.

``step(t_s, dt_s, inputs, params, state, out)`` is the one entry point the
daemon, the emulator's tests and the offline simulator call. It runs once per
sensor sample set, processes the four corners in one compiled call, writes the
commanded steps and diagnostics into ``out`` and allocates nothing.

Per corner (quarter car, force f > 0 in rebound pulls the body down):

- signal chain at the sensor rate: the slow mean of the acceleration (sensor
  bias) is removed and the rest low-passed -> z̈_b; a leaky integral of z̈_b
  -> ż_b; the differentiated stroke, low-passed -> piston speed ṡ (paper §5:
  DER + LPF);
- OSMC: σ = h ż_b + z̈_b (6); target force f̃ = μ M_b T σ / (|σ| + δ) (14),
  which is (14) with S C B2 = -1/(M_b T);
- semi-active clip (18): where f̃ ṡ <= 0 the damper cannot push that way ->
  softest step; otherwise f̃ is clamped between the softest and hardest force
  Table 2 gives at ṡ;
- clipped-optimal: the LQR force of the full-vehicle ride model (``lqr``) on the
  state estimated from all four corners (``policy.lqr_forces``), clipped by (18);
- AFFOSMC: the reference model is the nominal quarter-car body equation under
  the clipped OSMC force u_O, z̈_bp = (-K_b x - u_O) / M_b with x the wheel-side
  spring deflection from the stroke; e = z̈_b - z̈_bp; the following term
  u_f = +K(e) e (16) (the paper's -K e with this project's force sign), K from
  seven triangular fuzzy sets; u = u_O + u_f (17), clipped again and mapped
  to a step by φ⁻¹.

Forces inside are wheel-side; the damper map is piston-side: a wheel force f
needs a piston force f / r at piston speed ṡ.
"""

import math

import numpy as np

from .damper_map import N_STEPS, force_range, nearest_step, phi_all
from .kernel import inline_kernel, kernel
from .layout import (
    G_ACCEL,
    G_BIAS,
    G_EXC_HP,
    G_EXC_LP,
    G_EXC_MS,
    G_LEAK,
    G_SDOT_BODY,
    G_STROKE,
    G_VALVE,
    G_WANT,
    IN_ACCEL_MPS2,
    IN_ACTUAL_STEP,
    IN_SPEED_MPS,
    IN_STROKE_M,
    IN_VALID,
    LAW_ACTIVE_SKYHOOK,
    LAW_AFFOSMC,
    LAW_CLIPPED_OPTIMAL,
    LAW_IDEAL_SEMI_ACTIVE,
    LAW_PASSIVE,
    LAW_SH_ADD,
    LAW_SKYHOOK,
    N_CORNERS,
    OUT_ACTIVE_FORCE_N,
    OUT_ERROR_MPS2,
    OUT_EXCITATION_MPS2,
    OUT_FAULT,
    OUT_FORCE_N,
    OUT_REF_ACCEL_MPS2,
    OUT_SDOT_MPS,
    OUT_SIGMA_MPS2,
    OUT_STEP,
    OUT_ZDOT_MPS,
    P_ALPHA_RADPS,
    P_BUS_SPEED,
    P_C_SKY_NSPM,
    P_DELTA_MPS2,
    P_E_SCALE_MPS2,
    P_EXC_CLASS_GATE,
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
    P_GUARD_CLASS,
    P_GUARD_CLASS_SPAN,
    P_GUARD_EXC_MPS2,
    P_GUARD_HEAVY_BAND_MPS,
    P_GUARD_HEAVY_CLASS,
    P_GUARD_HEAVY_CLASS_BAND,
    P_GUARD_HEAVY_SAG_M,
    P_GUARD_HEAVY_SPEED_MPS,
    P_GUARD_HEAVY_STEP,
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
    P_MASS_KG,
    P_MU,
    P_PASSIVE_STEP,
    P_POLICY,
    P_RATIO,
    P_REAR_PREVIEW_EXC_MPS2,
    P_REAR_PREVIEW_LOAD_MAX,
    P_REAR_PREVIEW_PLAN,
    P_TRAVEL_GUARD_EXC_MPS2,
    P_TRAVEL_GUARD_K,
    P_VALVE_LAG_S,
    P_WHEEL_RATE_NPM,
    POLICY_PREDICTIVE,
    S_ACCEL_BIAS_MPS2,
    S_ACCEL_MPS2,
    S_EXC_MS,
    S_FORCES_N,
    S_GAIN,
    S_GAIN_KEY,
    S_GUARD_LOAD,
    S_INIT,
    S_LAST_T_S,
    S_LQR_F_N,
    S_SAG_M,
    S_SDDOT_MPS2,
    S_SDOT_BODY_MPS,
    S_SDOT_MPS,
    S_SPEED_MPS,
    S_STEP,
    S_STROKE_MEAN_M,
    S_STROKE_PREV_M,
    S_VALVE,
    S_WANT_MS,
    S_ZDD_FIT,
    S_ZDOT_FIT,
    S_ZDOT_MPS,
)
from .policy import (
    class_gate,
    dead_zone_floor,
    excitation_gains,
    excitation_update,
    guard_floor,
    heavy_floor,
    modal_rebuild,
    predictive_step,
    rear_plan,
    rear_preview,
    rear_preview_push,
    schedule_factor,
    slow_excitation,
    travel_floor,
)

TWO_PI = 2.0 * math.pi
_SMALLEST_NORMAL = 2.2250738585072014e-308  # float64: below it numbers are subnormal (slow arithmetic)
WANT_MEAN_S = 1.0  # time constant of the wanted force's mean square (relative hold)

# Fuzzy sets NB, NM, NS, ZE, PS, PM, PB on e / e_scale (Fig. 7): triangles centred
# at -1, -2/3, ... , 1 with half-width 1/3; the outer two are shoulders.
FUZZY_CENTRES = np.array([-1.0, -2.0 / 3.0, -1.0 / 3.0, 0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
# Rule "if e is X then K is |X|": output singletons as a fraction of K_max - K_min.
FUZZY_K_LEVELS = np.array([1.0, 2.0 / 3.0, 1.0 / 3.0, 0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])


@kernel
def lowpass_gain(fc_hz: float, dt_s: float) -> float:
    """Gain a of the one-pole low-pass y += a (x - y) with corner fc_hz at period dt_s."""
    return 1.0 - math.exp(-TWO_PI * fc_hz * dt_s)


@kernel
def fuzzy_gain(e: float, e_scale: float, k_min: float, k_max: float) -> float:
    """K(e): seven triangular sets on e/e_scale, weighted-average defuzzification."""
    x = e / e_scale if e_scale > 0.0 else 0.0
    x = min(max(x, -1.0), 1.0)
    width = 1.0 / 3.0
    num = 0.0
    den = 0.0
    for i in range(FUZZY_CENTRES.size):
        mu = 1.0 - abs(x - FUZZY_CENTRES[i]) / width
        if mu > 0.0:
            num += mu * FUZZY_K_LEVELS[i]
            den += mu
    return k_min + (k_max - k_min) * num / den


@kernel
def osmc_target(zdot_mps: float, zddot_mps2: float, mass_kg: float, lag_s: float,
                h: float, mu: float, delta: float) -> tuple[float, float]:
    """Sliding variable σ (6) and the OSMC target wheel force f̃ (14), N."""
    sigma = h * zdot_mps + zddot_mps2
    return sigma, mu * mass_kg * lag_s * sigma / (abs(sigma) + delta)


@inline_kernel
def clip_semi_active(f_wheel_n: float, v_mps: float, ratio: float,
                     forces_n: np.ndarray) -> tuple[float, int]:
    """Eq. (18): the wheel force the damper can give nearest ``f_wheel_n`` and its step.

    ``forces_n`` holds the nine piston forces at piston speed ``v_mps``. Where the
    wanted force opposes the piston speed the damper cannot help: softest step.
    """
    if f_wheel_n * v_mps <= 0.0:
        k = nearest_step(forces_n, 0.0)
        return ratio * forces_n[k], k
    lo, hi = force_range(forces_n)
    f_piston = f_wheel_n / ratio
    if abs(f_piston) < abs(lo):
        f_piston = lo
    elif abs(f_piston) > abs(hi):
        f_piston = hi
    return ratio * f_piston, nearest_step(forces_n, f_piston)


@inline_kernel
def cannot_help(f_wheel_n: float, v_mps: float, ratio: float, forces_n: np.ndarray) -> bool:
    """True where eq. (18) can give no part of ``f_wheel_n``: it opposes the piston speed ``v_mps``, or
    it is below the least force of the nine steps (``clip_semi_active`` then takes the least-force step)."""
    if f_wheel_n * v_mps <= 0.0:
        return True
    lo, _ = force_range(forces_n)
    return abs(f_wheel_n / ratio) <= abs(lo)


@inline_kernel
def _gains(k: int, dt_s: float, p: np.ndarray, s: np.ndarray) -> None:
    """Corner k's filter gains into S_GAIN, recomputed only when dt_s or a parameter they depend on
    changed since the last call (a reloaded parameter takes effect at once). The same expressions as
    computed every sample, so the same numbers to the bit."""
    key = S_GAIN_KEY
    if (s[k, key] == dt_s and s[k, key + 1] == p[k, P_FC_BIAS_HZ] and s[k, key + 2] == p[k, P_FC_ACCEL_HZ]
            and s[k, key + 3] == p[k, P_FC_STROKE_HZ] and s[k, key + 4] == p[k, P_FC_SDOT_BODY_HZ]
            and s[k, key + 5] == p[k, P_FC_LEAK_HZ] and s[k, key + 6] == p[k, P_VALVE_LAG_S]):
        return
    g = S_GAIN
    s[k, g + G_BIAS] = lowpass_gain(p[k, P_FC_BIAS_HZ], dt_s)
    s[k, g + G_ACCEL] = lowpass_gain(p[k, P_FC_ACCEL_HZ], dt_s)
    s[k, g + G_STROKE] = lowpass_gain(p[k, P_FC_STROKE_HZ], dt_s)
    s[k, g + G_SDOT_BODY] = lowpass_gain(p[k, P_FC_SDOT_BODY_HZ], dt_s)
    s[k, g + G_LEAK] = math.exp(-TWO_PI * p[k, P_FC_LEAK_HZ] * dt_s)
    s[k, g + G_VALVE] = 1.0 - math.exp(-dt_s / p[k, P_VALVE_LAG_S])
    s[k, g + G_WANT] = 1.0 - math.exp(-dt_s / WANT_MEAN_S)
    s[k, g + G_EXC_HP], s[k, g + G_EXC_LP], s[k, g + G_EXC_MS] = excitation_gains(dt_s)
    s[k, key] = dt_s
    s[k, key + 1] = p[k, P_FC_BIAS_HZ]
    s[k, key + 2] = p[k, P_FC_ACCEL_HZ]
    s[k, key + 3] = p[k, P_FC_STROKE_HZ]
    s[k, key + 4] = p[k, P_FC_SDOT_BODY_HZ]
    s[k, key + 5] = p[k, P_FC_LEAK_HZ]
    s[k, key + 6] = p[k, P_VALVE_LAG_S]


@inline_kernel
def _filters(k: int, dt_s: float, accel: float, stroke: float, actual: float, p: np.ndarray,
             s: np.ndarray) -> None:
    """Advance corner k's signal chain (and the policy's estimates) by one sample."""
    if s[k, S_INIT] == 0.0:  # first sample ever: seed the slow means too
        s[k, S_ACCEL_BIAS_MPS2] = accel
        s[k, S_STROKE_MEAN_M] = stroke
    if s[k, S_INIT] != 1.0:  # first sample, or first after invalid input
        s[k, S_STROKE_PREV_M] = stroke
        s[k, S_SDOT_MPS] = 0.0
        s[k, S_ACCEL_MPS2] = accel - s[k, S_ACCEL_BIAS_MPS2]
        s[k, S_ZDOT_MPS] = 0.0
        s[k, S_SDDOT_MPS2] = 0.0
        s[k, S_SDOT_BODY_MPS] = 0.0
        s[k, S_VALVE] = actual if actual >= 0.0 else s[k, S_STEP]
        s[k, S_INIT] = 1.0
    _gains(k, dt_s, p, s)
    g = S_GAIN
    kb = s[k, g + G_BIAS]
    s[k, S_ACCEL_BIAS_MPS2] += kb * (accel - s[k, S_ACCEL_BIAS_MPS2])
    s[k, S_STROKE_MEAN_M] += kb * (stroke - s[k, S_STROKE_MEAN_M])
    s[k, S_ACCEL_MPS2] += s[k, g + G_ACCEL] * (accel - s[k, S_ACCEL_BIAS_MPS2] - s[k, S_ACCEL_MPS2])
    kv = s[k, g + G_STROKE]
    v_raw = (stroke - s[k, S_STROKE_PREV_M]) / dt_s
    s[k, S_STROKE_PREV_M] = stroke
    v_old = s[k, S_SDOT_MPS]
    s[k, S_SDOT_MPS] += kv * (v_raw - s[k, S_SDOT_MPS])
    s[k, S_SDDOT_MPS2] += kv * ((s[k, S_SDOT_MPS] - v_old) / dt_s - s[k, S_SDDOT_MPS2])
    if p[k, P_FC_SDOT_BODY_HZ] > 0.0:
        s[k, S_SDOT_BODY_MPS] += s[k, g + G_SDOT_BODY] * (s[k, S_SDOT_MPS] - s[k, S_SDOT_BODY_MPS])
    s[k, S_ZDOT_MPS] = s[k, g + G_LEAK] * s[k, S_ZDOT_MPS] + dt_s * s[k, S_ACCEL_MPS2]
    step_now = actual if actual >= 0.0 else s[k, S_STEP]
    s[k, S_VALVE] += s[k, g + G_VALVE] * (step_now - s[k, S_VALVE])
    if abs(s[k, S_VALVE]) < _SMALLEST_NORMAL:
        # An estimate settling on step 0 decays for ever and reaches subnormal numbers after a few
        # seconds, where each multiplication on it takes ~100x longer (the default law sits on step 0
        # a third of the time: ~20 % of the step's time went there). Below the smallest normal double
        # it is 0; the Table 2 force of such a valve is the same to the bit (its fraction times a force
        # difference vanishes beside the step's own force).
        s[k, S_VALVE] = 0.0
    excitation_update(k, s, s[k, g + G_EXC_HP], s[k, g + G_EXC_LP], s[k, g + G_EXC_MS])


@inline_kernel
def _hold(forces_n: np.ndarray, k_new: int, k_cur: int, f_piston: float, hold_n: float) -> int:
    """Keep the present step unless the new one is at least hold_n nearer the wanted force."""
    if hold_n <= 0.0 or k_cur < 0 or k_cur >= N_STEPS:
        return k_new
    gain = abs(forces_n[k_cur] - f_piston) - abs(forces_n[k_new] - f_piston)
    return k_new if gain > hold_n else k_cur


@inline_kernel
def _corner(k: int, p: np.ndarray, s: np.ndarray, out: np.ndarray, forces: np.ndarray,
            actual: float, dt_s: float) -> None:
    """Evaluate the control law of corner k from its filtered signals."""
    law = int(p[k, P_LAW])
    r = p[k, P_RATIO]
    m = p[k, P_MASS_KG]
    zdot = s[k, S_ZDOT_FIT]
    zdd = s[k, S_ZDD_FIT]
    v = s[k, S_SDOT_BODY_MPS] if p[k, P_FC_SDOT_BODY_HZ] > 0.0 else s[k, S_SDOT_MPS]
    if p[k, P_REAR_PREVIEW_PLAN] <= 0.0:  # the clip at the previewed piston speed (the planner previews its own)
        v = rear_preview(k, p, s, dt_s, v)
    excitation = math.sqrt(s[k, S_EXC_MS])
    out[k, OUT_EXCITATION_MPS2] = excitation
    phi_all(v, forces)
    out[k, OUT_SDOT_MPS] = v
    out[k, OUT_ZDOT_MPS] = zdot
    out[k, OUT_REF_ACCEL_MPS2] = 0.0
    out[k, OUT_ERROR_MPS2] = 0.0
    out[k, OUT_ACTIVE_FORCE_N] = 0.0
    out[k, OUT_SIGMA_MPS2] = 0.0
    want = 0.0
    if law == LAW_PASSIVE:
        step = min(max(int(p[k, P_PASSIVE_STEP]), 0), N_STEPS - 1)
        out[k, OUT_STEP] = step
        out[k, OUT_FORCE_N] = r * forces[step]
        return
    if law == LAW_ACTIVE_SKYHOOK:
        step = nearest_step(forces, 0.0)
        out[k, OUT_STEP] = step
        out[k, OUT_FORCE_N] = r * forces[step]
        out[k, OUT_ACTIVE_FORCE_N] = p[k, P_C_SKY_NSPM] * zdot
        return
    if law == LAW_IDEAL_SEMI_ACTIVE:  # offline bound: the plant's ideal damper clips at the true speed
        want = p[k, P_C_SKY_NSPM] * zdot
        f_w, _ = clip_semi_active(want, v, r, forces)
        out[k, OUT_STEP] = 0  # the ideal damper does not use the valve: it stays at step 0
        out[k, OUT_FORCE_N] = f_w
        out[k, OUT_ACTIVE_FORCE_N] = want
        return
    if law == LAW_SKYHOOK:
        want = p[k, P_C_SKY_NSPM] * zdot
    elif law == LAW_CLIPPED_OPTIMAL:  # the LQR force of the four corners' state (policy.lqr_forces)
        want = s[k, S_LQR_F_N]
    elif law == LAW_SH_ADD:
        alpha = p[k, P_ALPHA_RADPS]
        _, hi = force_range(forces)
        if zdd * zdd - alpha * alpha * zdot * zdot <= 0.0:
            on = zdot * v > 0.0  # skyhook region (low frequency)
        else:
            on = zdd * v > 0.0  # acceleration-driven region (high frequency)
        want = r * hi if on else 0.0
    else:  # OSMC and AFFOSMC
        sigma, f_t = osmc_target(zdot, zdd, m, p[k, P_VALVE_LAG_S], p[k, P_H_PER_S],
                                 p[k, P_MU], p[k, P_DELTA_MPS2])
        out[k, OUT_SIGMA_MPS2] = sigma
        # Reference model: the nominal body equation under the clipped OSMC force. OSMC
        # reports its tracking error too (as a diagnostic); AFFOSMC feeds it back.
        u_o, _ = clip_semi_active(f_t, v, r, forces)
        x_w = (s[k, S_STROKE_PREV_M] - s[k, S_STROKE_MEAN_M]) / r
        ref = (-p[k, P_WHEEL_RATE_NPM] * x_w - u_o) / m
        e = zdd - ref
        out[k, OUT_REF_ACCEL_MPS2] = ref
        out[k, OUT_ERROR_MPS2] = e
        want = f_t
        if law == LAW_AFFOSMC:
            gain = fuzzy_gain(e, p[k, P_E_SCALE_MPS2], p[k, P_K_MIN_KG], p[k, P_K_MAX_KG])
            want = u_o + gain * e
    floor_e = dead_zone_floor(p[k, P_EXC_FLOOR_MPS2], p[k, P_EXC_FLOOR_BAND_MPS2], s[k, S_SPEED_MPS],
                              p[k, P_EXC_FLOOR_SPEED_MPS], p[k, P_EXC_FLOOR_BAND_MPS], p[k, P_EXC_FLOOR_SPEED_SPAN_MPS])
    factor = schedule_factor(excitation, p[k, P_EXC_KNEE_MPS2], floor_e)
    want *= factor
    closed = False  # the gate closed and set to ride soft: step 0 whatever the hold or the map
    gate = 1.0
    if p[k, P_EXC_CLASS_GATE] > 0.0:  # the light car's gate on the slow road class (policy.class_gate)
        slow_ms = slow_excitation(k, p, s, dt_s)
        if slow_ms < 0.0 and p[k, P_EXC_CLASS_GATE_SOFT] == 2.0:  # not started: taken as the smoothest road
            slow_ms = 0.0
        gate = class_gate(slow_ms, s[k, S_SPEED_MPS], s[k, S_GUARD_LOAD], p[k, P_EXC_CLASS_GATE],
                          p[k, P_EXC_CLASS_GATE_SPAN])
        want *= gate
        closed = gate <= 0.0 and p[k, P_EXC_CLASS_GATE_SOFT] > 0.0
    idle = p[k, P_IDLE_SOFT]
    if idle > 0.0 and (factor == 0.0 or gate <= 0.0):  # the dead zone or a closed gate: ride as passive soft
        closed = True
    f_w, step = clip_semi_active(want, v, r, forces)
    if idle >= 2.0 and not closed and cannot_help(want, v, r, forces):  # the softest valve, not the least force now
        step = 0
        f_w = r * forces[0]
        closed = idle == 3.0
    own = step  # the law's own target, before the hold and the floors (the travel guard's window)
    f_p = f_w / r
    s[k, S_WANT_MS] += s[k, S_GAIN + G_WANT] * (f_p * f_p - s[k, S_WANT_MS])
    if p[k, P_POLICY] == POLICY_PREDICTIVE:
        now = int(actual) if actual >= 0.0 else int(s[k, S_STEP])
        x_w = (s[k, S_STROKE_PREV_M] - s[k, S_STROKE_MEAN_M]) / r
        step = predictive_step(k, p, s, x_w, s[k, S_SDOT_MPS], s[k, S_SDDOT_MPS2], zdot, zdd, f_w,
                               min(max(now, 0), N_STEPS - 1), forces)
        phi_all(v, forces)
        f_w = r * forces[step]
        own = step
    else:
        planned = -1
        if k >= 2 and p[k, P_REAR_PREVIEW_PLAN] > 0.0 and not closed and want != 0.0:  # policy.rear_plan
            now = int(actual) if actual >= 0.0 else int(s[k, S_STEP])
            lo = guard_floor(excitation, s[k, S_GUARD_LOAD], p[k, P_GUARD_STEP], p[k, P_GUARD_EXC_MPS2],
                             p[k, P_GUARD_SPAN_MPS2], s[k, S_SPEED_MPS], p[k, P_GUARD_CLASS],
                             p[k, P_GUARD_CLASS_SPAN], p[k, P_GUARD_SPEED_MPS], p[k, P_GUARD_SPEED_SPAN_MPS])
            if p[k, P_GUARD_HEAVY_STEP] > 0.0:
                lo = max(lo, heavy_floor(excitation, s[k, S_SAG_M], s[k, S_SPEED_MPS], p[k, P_GUARD_HEAVY_STEP],
                                         p[k, P_GUARD_HEAVY_SAG_M], p[k, P_GUARD_HEAVY_SPEED_MPS],
                                         p[k, P_GUARD_HEAVY_BAND_MPS], p[k, P_GUARD_HEAVY_CLASS],
                                         p[k, P_GUARD_HEAVY_CLASS_BAND]))
            if lo == 0 and s[k, S_GUARD_LOAD] <= p[k, P_REAR_PREVIEW_LOAD_MAX] \
                    and excitation > p[k, P_REAR_PREVIEW_EXC_MPS2]:  # not under a guard's floor, nor on smooth roads
                planned = rear_plan(k, p, s, dt_s, want, min(max(now, 0), N_STEPS - 1), lo)
        if planned >= 0:
            step = planned
            f_w = r * forces[step]
            own = step
        else:
            hold = p[k, P_HOLD_N] + p[k, P_HOLD_REL] * math.sqrt(s[k, S_WANT_MS])
            step = _hold(forces, step, int(s[k, S_STEP]), f_p, hold)
    if closed:  # passive soft's step, not the step of least force at this piston speed (the map is not monotonic)
        step = 0
        own = 0
        f_w = r * forces[0]
    floor = guard_floor(excitation, s[k, S_GUARD_LOAD], p[k, P_GUARD_STEP], p[k, P_GUARD_EXC_MPS2],
                        p[k, P_GUARD_SPAN_MPS2], s[k, S_SPEED_MPS], p[k, P_GUARD_CLASS],
                        p[k, P_GUARD_CLASS_SPAN], p[k, P_GUARD_SPEED_MPS], p[k, P_GUARD_SPEED_SPAN_MPS])
    if p[k, P_GUARD_HEAVY_STEP] > 0.0:  # the heaviest load's floor (policy.heavy_floor)
        floor = max(floor, heavy_floor(excitation, s[k, S_SAG_M], s[k, S_SPEED_MPS], p[k, P_GUARD_HEAVY_STEP],
                                       p[k, P_GUARD_HEAVY_SAG_M], p[k, P_GUARD_HEAVY_SPEED_MPS],
                                       p[k, P_GUARD_HEAVY_BAND_MPS], p[k, P_GUARD_HEAVY_CLASS],
                                       p[k, P_GUARD_HEAVY_CLASS_BAND]))
    if p[k, P_TRAVEL_GUARD_K] > 0.0:  # the travel guard (policy.travel_floor): the stroke moving out into its tail
        tail = travel_floor(k, p, s, dt_s, own)
        if not closed and excitation > max(floor_e, p[k, P_TRAVEL_GUARD_EXC_MPS2]):  # not where the law rides soft
            floor = max(floor, tail)
    if step < floor:  # the road-holding guard (policy.guard_floor): a real damper force, still passive
        step = floor
        f_w = r * forces[step]
    out[k, OUT_STEP] = step
    out[k, OUT_FORCE_N] = f_w


@kernel
def step(t_s: float, dt_s: float, inputs: np.ndarray, params: np.ndarray,
         state: np.ndarray, out: np.ndarray) -> None:
    """One controller step for the four corners at time ``t_s`` (sample period ``dt_s``).

    ``inputs`` (4, N_IN), ``params`` (4, N_PARAM), ``state`` (4, N_STATE) and
    ``out`` (4, N_OUT) are float64 arrays laid out as in ``layout``. A corner
    whose ``IN_VALID`` is 0 commands its fail-safe step and flags a fault; its
    fast filter states restart when its input is valid again.
    """
    for k in range(N_CORNERS):
        if inputs[k, IN_VALID] != 0.0:
            _filters(k, dt_s, inputs[k, IN_ACCEL_MPS2], inputs[k, IN_STROKE_M], inputs[k, IN_ACTUAL_STEP],
                     params, state)
    if params[0, P_BUS_SPEED] == 1.0:  # the guard's speed from the bus; unknown (< 0) or not a number: 0
        v_bus = inputs[0, IN_SPEED_MPS]
        for k in range(N_CORNERS):
            state[k, S_SPEED_MPS] = v_bus if v_bus > 0.0 else 0.0
    rear_preview_push(inputs[0, IN_VALID] != 0.0 and inputs[1, IN_VALID] != 0.0, params, state, dt_s)
    modal_rebuild(inputs[:, IN_VALID], params, state, dt_s)
    for k in range(N_CORNERS):
        if inputs[k, IN_VALID] == 0.0:
            step_fs = min(max(int(params[k, P_FAILSAFE_STEP]), 0), N_STEPS - 1)
            out[k, OUT_STEP] = step_fs
            out[k, OUT_FAULT] = 1.0
            out[k, OUT_FORCE_N] = 0.0
            out[k, OUT_REF_ACCEL_MPS2] = 0.0
            out[k, OUT_ERROR_MPS2] = 0.0
            out[k, OUT_ACTIVE_FORCE_N] = 0.0
            out[k, OUT_SIGMA_MPS2] = 0.0
            out[k, OUT_SDOT_MPS] = 0.0
            out[k, OUT_ZDOT_MPS] = 0.0
            out[k, OUT_EXCITATION_MPS2] = 0.0
            if state[k, S_INIT] == 1.0:
                state[k, S_INIT] = 2.0
            state[k, S_STEP] = step_fs
        else:
            forces = state[k, S_FORCES_N : S_FORCES_N + N_STEPS]
            _corner(k, params, state, out, forces, inputs[k, IN_ACTUAL_STEP], dt_s)
            out[k, OUT_FAULT] = 0.0
            state[k, S_STEP] = out[k, OUT_STEP]
        state[k, S_LAST_T_S] = t_s
