"""Command policies beyond the paper: how a law's wanted force becomes a stepper command.

All kernels work on one corner's rows of the controller's ``params`` and ``state`` arrays
(``layout``) and allocate nothing.

- **Excitation estimate**: the body-band (0.5-3 Hz) RMS of the corner's acceleration, a
  band-pass and a 1 s mean square. It schedules the wanted force (``P_EXC_KNEE_MPS2``: the force
  is scaled by e^2 / (e^2 + knee^2), so on a smooth road the law falls back to soft) and is
  reported in ``OUT_EXCITATION_MPS2``.
- **Relative hold**: the hold of ``controller._hold`` grows with the RMS of the wanted piston
  force (``P_HOLD_REL``), so it scales with the excitation instead of being an absolute force.
- **Modal rebuild**: the four corners' body velocities and accelerations are fitted by a rigid
  body (heave, roll, pitch; least squares over the four G-sensors) and rebuilt per corner with a
  gain per mode (``P_MODAL``, ``P_G_*``). The law stays per corner; only its inputs are modal.
  With ``P_G_HEAVE_LIGHT_DROP`` > 0 the heave gain is lowered on a light car at speed
  (``heave_light_drop``: that much x (1 - the guard's load factor) x a ramp of the guard's speed from
  ``P_G_HEAVE_LIGHT_SPEED_MPS`` over ``P_G_HEAVE_LIGHT_SPAN_MPS``; nothing while the speed is
  unknown): on the policy grid a lower heave gain rides the car near curb weight better (pitch at
  80 km/h on road D) and the loaded car worse.
- **Groundhook term** (``P_G_GROUND`` = g, tyre-aware): the law's body velocity gets
  ``g (s_dot / r - z_dot_b) = -g z_dot_w`` (the wheel velocity from the corner's body velocity
  and piston speed), so skyhook asks ``c_sky (z_dot_b - g z_dot_w)``: the hybrid
  skyhook-groundhook blend that damps the wheel's motion for road holding. Only the velocity
  input changes (the acceleration input stays the body's). With ``P_GROUND_SAG_M`` > 0 the gain
  is scheduled by the load: g x clip(sag / P_GROUND_SAG_M, 0, 1), sag = minus the mean over the
  four corners of the stroke's slow mean (stroke is measured from curb ride height, so a loaded
  car sits lower: about 30 mm at 1800 kg, 45 mm at 2000 kg), so a light car keeps the pure skyhook.
- **Dead zone** (``P_EXC_FLOOR_MPS2``): the schedule is gated off below this excitation (ramping
  back in up to 1.25 x it), so on a smooth road the law asks no force and the damper stays on soft
  (where nothing can be won, do no harm). With ``P_EXC_FLOOR_BAND_MPS2`` > 0 the floor is scheduled
  on the speed the guard uses (``dead_zone_floor``; the bus's or the preview estimate): that much
  higher in a band of speeds (in full from ``P_EXC_FLOOR_SPEED_MPS`` over ``P_EXC_FLOOR_BAND_MPS``,
  ramping in and out over ``P_EXC_FLOOR_SPEED_SPAN_MPS``): the same excitation at the corner is a
  rougher road slower or a smoother one faster (ISO 8608: the same G_d(n0) x speed), and only the
  speed tells which; while the speed is unknown (0) the floor is ``P_EXC_FLOOR_MPS2``. With
  ``P_EXC_CLASS_GATE`` > 0 a light car's wanted force is also gated on a slow road class
  (``slow_excitation``: the excitation's mean square over ``P_EXC_CLASS_GATE_S``, over the speed;
  ``class_gate``), which tells road C from road D at one speed better than the 1 s estimate. With
  ``P_EXC_CLASS_GATE_SOFT`` a closed gate commands step 0 (passive soft's), not the law asking no force
  (the step of least force at the piston speed, which the hold keeps); 2: closed too before the slow
  estimate starts.
- **Passive soft's step when the law asks nothing** (``P_IDLE_SOFT``, in ``controller._corner``): a law asking no
  force, or one the damper cannot give (``controller.cannot_help``), otherwise commands the step of least force at the
  piston speed, which wanders over steps 0-4 for a few newtons (step 2 in compression, step 0, 2 or 4 in rebound);
  with 1 the dead zone and a closed class gate command step 0 at once, with 2 also the law that cannot help (as the
  hold's target), with 3 both at once.
- **Travel guard** (``P_TRAVEL_GUARD_*``, ``travel_floor``): a step floor while the stroke moves out into its own
  tail (beyond k RMS deflections about its slow mean, a lead ahead), out of the dead zone and, with a window, only
  shortly after the law's own target was above 0: where a law rides nearly as soft, soft's largest excursions set
  the travel max.
- **Road-holding guard** (``P_GUARD_STEP``, ``guard_floor``): a floor under the commanded step,
  ``P_GUARD_STEP`` x the load factor clip((sag - ``P_GUARD_SAG0_M``) / ``P_GUARD_SAG_M``, 0, 1)
  (``S_GUARD_LOAD``, the same sag as the groundhook's schedule) x a ramp of the body-band
  excitation from ``P_GUARD_EXC_MPS2`` over ``P_GUARD_SPAN_MPS2``: a loaded car on a rough road,
  where a hard passive damper holds the road best, keeps at least that much damping. Every step is
  a real damper force: passive. A second floor (``P_GUARD_HEAVY_STEP``, ``heavy_floor``) acts from
  its own static sag on (``P_GUARD_HEAVY_SAG_M``: the heaviest load only) in bands of the guard's
  speed and of the road class e^2 / speed (a loaded car on road D at 60 km/h holds the road best
  on hard, on road C and at 40 km/h it does not); the step is at least the larger floor; none while
  the speed is unknown.
- **Preview speed estimate** (``P_PREVIEW``, ``preview_speed``): the rear wheels run on the front
  wheels' tracks a wheelbase later, so the rear stroke rate correlates with the front's at the lag
  wheelbase / speed; the lag of the largest running correlation (decimated by PV_DECIMATE) gives the
  speed. With ``P_GUARD_CLASS`` > 0 the guard's ramp uses it: the road class e^2 / speed, or the
  speed with the excitation (a loaded car wants hard on a rough road at any speed, and on a medium
  one only fast). With ``P_BUS_SPEED`` the guard takes the vehicle speed from the bus instead
  (the step's ``IN_SPEED_MPS``, from the first sample, -1 while unknown: no floor).
- **Clipped-optimal forces** (``LAW_CLIPPED_OPTIMAL``, ``lqr_forces``): the state of the
  full-vehicle ride model of ``firmware_model/lqr.py`` estimated from the eight sensors, and each
  corner's LQR force ``-G x`` (``P_LQR_GAIN``, designed offline by ``params.make_params``) for the
  law to clip. Suspension deflections: the strokes about their slow means over the ratio; body
  heave/roll/pitch rates: the rigid-body fit of the four corners' velocities; wheel velocities:
  the body's velocity above the corner minus the stroke rate over the ratio; tyre deflections
  (not measured): from the wheel's equation ``k_t t = F - m_w (z_ddot_b - s_ddot / r)`` with the
  suspension force F of the nominal springs, anti-roll bar and the damper's force at the estimated
  valve position (``P_LQR_TYRE_EST`` 1), or taken as 0 (0: the output-feedback approximation).
  With a corner's input invalid the state is not known: the valid corners ask the skyhook force
  ``c_sky z_dot`` of their own velocity.
- **Predictive step scheduling** (``P_POLICY = POLICY_PREDICTIVE``): per corner, each call,
  the nominal corner body equation ``m a = -k x - r F(valve, s_dot)`` is predicted over a horizon
  that covers the stepper's travel, for the nine stepper targets; each target's step sequence is
  the one the stepper runs (first step after ``P_MPC_DELAY_S``, then one per ``P_STEP_TIME_S``),
  the valve follows with the nominal lag from its estimated present position, and the piston
  speed is extrapolated from its present value and slope (the road is not measured, the wheel is
  not modelled: over 40 ms the piston speed is mostly the wheel's). The target with the lowest
  cost sum over the horizon of ``(a + h z_dot)^2 + w_acc a^2 + w_force ((f - f_want) / m)^2``
  (plus ``w_switch`` per step of change) is commanded. Every sequence is made of real
  damper forces, so passivity holds by construction.
"""

import math

import numpy as np

from .damper_map import N_STEPS, phi, phi_all
from .kernel import inline_kernel, kernel
from .layout import (
    EXC_SLOW_FILL_S,
    G_BIAS,
    LAW_CLIPPED_OPTIMAL,
    N_CORNERS,
    N_LQR_W,
    N_LQR_X,
    N_PV_BUF,
    N_PV_LAG,
    N_RP_BUF,
    N_RP_STAGES,
    P_ARB_RATE_NPM,
    P_C_SKY_NSPM,
    P_EXC_CLASS_GATE_S,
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
    P_GUARD_SAG0_M,
    P_GUARD_SAG_M,
    P_LAW,
    P_LQR_GAIN,
    P_LQR_GAIN_W,
    P_LQR_TYRE_EST,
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
    P_PREVIEW,
    P_RATIO,
    P_REAR_PREVIEW_CMD,
    P_REAR_PREVIEW_LEAD_S,
    P_REAR_PREVIEW_PLAN,
    P_REAR_PREVIEW_SWITCH_N,
    P_STEP_TIME_S,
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
    PV_DECIMATE,
    PV_LAG_MIN,
    PV_MEAN_S,
    S_ACCEL_MPS2,
    S_CAND,
    S_DEFL_MS,
    S_DEFL_T_S,
    S_EXC_HP,
    S_EXC_HP_IN,
    S_EXC_LP,
    S_EXC_MS,
    S_EXC_SLOW_MS,
    S_EXC_SLOW_T_S,
    S_GAIN,
    S_GUARD_LOAD,
    S_LAW_ACTIVE_S,
    S_LQR_F_N,
    S_LQR_W,
    S_LQR_W_IN,
    S_LQR_X,
    S_PV_BUF,
    S_PV_CORR,
    S_PV_COUNT,
    S_PV_HEAD,
    S_RP_BACK,
    S_RP_BUF,
    S_RP_COST,
    S_RP_HEAD,
    S_SAG_M,
    S_SDDOT_MPS2,
    S_SDOT_MPS,
    S_SPEED_MPS,
    S_STEP,
    S_STROKE_MEAN_M,
    S_STROKE_PREV_M,
    S_VALVE,
    S_ZDD_FIT,
    S_ZDOT_FIT,
    S_ZDOT_MPS,
)
from .lqr import weighting_sections

TWO_PI = 2.0 * math.pi
EXC_HP_HZ = 0.5  # body band of the excitation estimate, lower corner
EXC_LP_HZ = 3.0  # ... upper corner
EXC_MEAN_S = 1.0  # time constant of the mean square
SDOT_SLOPE_TAU_S = 0.01  # the piston speed's present slope is extrapolated with this decay
MPC_N_MAX = 24  # longest horizon the parameters may ask for (prediction steps)
MPC_SCRATCH = MPC_N_MAX * (N_STEPS + 1)  # state columns from S_CAND: spring force + 9 forces a step
WEIGHTING = weighting_sections()  # the clipped-optimal law's comfort weighting (lqr.weighting_filter's sections)


@kernel
def excitation_gains(dt_s: float) -> tuple[float, float, float]:
    """The excitation estimate's filter gains at sample period ``dt_s``: high-pass factor, low-pass
    gain, mean-square gain (the controller computes them once and keeps them in its state)."""
    return (math.exp(-TWO_PI * EXC_HP_HZ * dt_s), 1.0 - math.exp(-TWO_PI * EXC_LP_HZ * dt_s),
            1.0 - math.exp(-dt_s / EXC_MEAN_S))


@kernel
def excitation_update(k: int, s: np.ndarray, c_hp: float, k_lp: float, k_ms: float) -> float:
    """Advance corner k's excitation estimate by one sample (gains of ``excitation_gains``); returns
    the body-band RMS (m/s^2)."""
    x = s[k, S_ACCEL_MPS2]
    s[k, S_EXC_HP] = c_hp * (s[k, S_EXC_HP] + x - s[k, S_EXC_HP_IN])
    s[k, S_EXC_HP_IN] = x
    s[k, S_EXC_LP] += k_lp * (s[k, S_EXC_HP] - s[k, S_EXC_LP])
    b = s[k, S_EXC_LP]
    s[k, S_EXC_MS] += k_ms * (b * b - s[k, S_EXC_MS])
    return math.sqrt(s[k, S_EXC_MS])


@kernel
def schedule_factor(excitation: float, knee: float, floor: float) -> float:
    """Gain schedule e^2 / (e^2 + knee^2) of the excitation e, times a gate that is 0 below ``floor``
    and ramps to 1 at 1.25 x ``floor`` (a dead zone: below it the law asks nothing, so the damper
    stays on soft; above it the schedule is unchanged); 1 when the knee is 0 (schedule off)."""
    if knee <= 0.0:
        return 1.0
    e2 = excitation * excitation
    factor = e2 / (e2 + knee * knee)
    if floor > 0.0:
        factor *= min(max((excitation - floor) / (0.25 * floor), 0.0), 1.0)
    return factor


@kernel
def ramp(x: float, x0: float, span: float) -> float:
    """0 below ``x0``, 1 from ``x0 + span`` on, linear between (a step at ``x0`` when the span is 0)."""
    if span > 0.0:
        return min(max((x - x0) / span, 0.0), 1.0)
    return 1.0 if x >= x0 else 0.0


@kernel
def dead_zone_floor(floor: float, band: float, speed_mps: float, v0_mps: float, width_mps: float,
                    v_span_mps: float) -> float:
    """The dead zone's floor (m/s^2) at speed ``speed_mps``: ``floor`` + ``band`` x a trapezoid of the
    speed, 1 from ``v0_mps`` to ``v0_mps + width_mps``, ramping in over the ``v_span_mps`` below and
    out over the ``v_span_mps`` above (steps when 0); ``floor`` alone while the speed is unknown
    (<= 0, or not a number) or ``band`` is 0 (the schedule off)."""
    if band <= 0.0 or not speed_mps > 0.0:
        return floor
    inside = ramp(speed_mps, v0_mps - v_span_mps, v_span_mps) * (1.0 - ramp(speed_mps, v0_mps + width_mps,
                                                                              v_span_mps))
    return floor + band * inside


@kernel
def guard_floor(excitation: float, load: float, max_step: float, exc0: float, span: float, speed_mps: float,
                class0: float, class_span: float, v0_mps: float, v_span_mps: float) -> int:
    """The road-holding guard's step floor: max_step x load x a ramp, rounded to a step.

    The ramp is that of the excitation (0 below ``exc0``, 1 from ``exc0 + span`` on): a loaded car on
    a rough road gets a minimum of damping (wheel control) the law cannot go below. With ``class0`` > 0
    it is max(ramp of the road class e^2 / speed from ``class0``, ramp of the speed from ``v0_mps`` x
    the excitation's ramp), on S_SPEED_MPS: the bus's vehicle speed (``P_BUS_SPEED``) or the preview
    estimate (``P_PREVIEW``); 0 while it is unknown: no floor.
    """
    if max_step <= 0.0:
        return 0
    r = ramp(excitation, exc0, span)
    if class0 > 0.0:
        if speed_mps <= 0.0:
            return 0
        road_class = excitation * excitation / speed_mps
        r = max(ramp(road_class, class0, class_span), ramp(speed_mps, v0_mps, v_span_mps) * r)
    return min(int(max_step * load * r + 0.5), N_STEPS - 1)


@kernel
def band(x: float, x0: float, width: float, span: float) -> float:
    """A trapezoid of ``x``: 1 from ``x0`` to ``x0 + width``, ramping in over the ``span`` below and out over the
    ``span`` above (steps when the span is 0)."""
    return ramp(x, x0 - span, span) * (1.0 - ramp(x, x0 + width, span))


@kernel
def heavy_floor(excitation: float, sag_m: float, speed_mps: float, max_step: float, sag0_m: float, v0_mps: float,
                width_mps: float, class0: float, class_width: float) -> int:
    """The second step floor, for the heaviest load: ``max_step`` once the mean static sag ``sag_m`` reaches
    ``sag0_m``, x ``band`` of the speed (in full from ``v0_mps`` over ``width_mps``, ramps of half the width each
    side) x the road class e^2 / speed in [``class0``, ``class0 + class_width``), rounded to a step; 0 while the
    speed is unknown (<= 0, or not a number), below the sag or when ``max_step`` is 0 (off)."""
    if max_step <= 0.0 or not speed_mps > 0.0 or sag_m < sag0_m:
        return 0
    r = band(speed_mps, v0_mps, width_mps, 0.5 * width_mps)
    r *= band(excitation * excitation / speed_mps, class0, class_width, 0.0)
    return min(int(max_step * r + 0.5), N_STEPS - 1)


@kernel
def class_gate(slow_ms: float, speed_mps: float, load: float, gate: float, span: float) -> float:
    """The light car's gate on the slow road class ``slow_ms`` / ``speed_mps`` (m/s^3): 1 - (1 - ramp(class,
    ``gate``, ``span``)) x (1 - ``load``); 1 (open) while the speed is unknown (<= 0, or not a number), while the
    slow estimate is not started (``slow_ms`` < 0) or ``gate`` is 0 (off). ``load`` is the guard's load factor."""
    if gate <= 0.0 or not speed_mps > 0.0 or slow_ms < 0.0:
        return 1.0
    return 1.0 - (1.0 - ramp(slow_ms / speed_mps, gate, span)) * (1.0 - load)


@kernel
def slow_excitation(k: int, p: np.ndarray, s: np.ndarray, dt_s: float) -> float:
    """Update corner k's slow mean square of the excitation (S_EXC_SLOW_MS; a running mean from EXC_SLOW_FILL_S of
    valid samples on, then a mean over P_EXC_CLASS_GATE_S) and return it; -1 before it starts."""
    t = s[k, S_EXC_SLOW_T_S] + dt_s
    s[k, S_EXC_SLOW_T_S] = t
    if t < EXC_SLOW_FILL_S:
        return -1.0
    gain = max(dt_s / p[k, P_EXC_CLASS_GATE_S], dt_s / (t - EXC_SLOW_FILL_S + dt_s))
    s[k, S_EXC_SLOW_MS] += min(gain, 1.0) * (s[k, S_EXC_MS] - s[k, S_EXC_SLOW_MS])
    return s[k, S_EXC_SLOW_MS]


@kernel
def travel_floor(k: int, p: np.ndarray, s: np.ndarray, dt_s: float, law_step: int) -> int:
    """The travel guard's step floor of corner k (``P_TRAVEL_GUARD_STEP``; 0 outside the tail). The controller calls
    it only with ``P_TRAVEL_GUARD_K`` > 0.

    Updates the mean square of the stroke about its slow mean (S_DEFL_MS: a running mean for the first
    1 / (2 pi P_FC_BIAS_HZ) of valid samples, then the slow mean's own filter), and returns the floor while the
    stroke moves out (deflection and stroke rate of one sign) with the deflection ``P_TRAVEL_GUARD_LEAD_S`` ahead
    beyond ``P_TRAVEL_GUARD_K`` RMS deflections and beyond ``P_TRAVEL_GUARD_MIN_M``. Its own tail, not an
    absolute travel: where the law rides nearly as passive soft, soft's largest excursions are the moments that
    set the travel max, and a step more there keeps the law's below soft's. With ``P_TRAVEL_GUARD_WINDOW_S`` > 0
    only that long after the law's own target (``law_step``: before the hold and the floors) was last above 0
    (S_LAW_ACTIVE_S, the time left, 0 at the start): a law that stays on soft stays soft to the bit. The controller
    applies it out of the dead zone only (``P_EXC_FLOOR_MPS2``, and from ``P_TRAVEL_GUARD_EXC_MPS2``), and not where
    a closed gate or ``P_IDLE_SOFT`` has set step 0."""
    window = p[k, P_TRAVEL_GUARD_WINDOW_S]
    s[k, S_LAW_ACTIVE_S] = window if law_step > 0 else max(s[k, S_LAW_ACTIVE_S] - dt_s, 0.0)
    d = s[k, S_STROKE_PREV_M] - s[k, S_STROKE_MEAN_M]
    t = s[k, S_DEFL_T_S] + dt_s
    s[k, S_DEFL_T_S] = t
    gain = max(s[k, S_GAIN + G_BIAS], dt_s / t)
    s[k, S_DEFL_MS] += min(gain, 1.0) * (d * d - s[k, S_DEFL_MS])
    sdot = s[k, S_SDOT_MPS]
    if d * sdot <= 0.0 or (window > 0.0 and s[k, S_LAW_ACTIVE_S] <= 0.0):
        return 0
    ahead = abs(d + p[k, P_TRAVEL_GUARD_LEAD_S] * sdot)
    if ahead <= p[k, P_TRAVEL_GUARD_MIN_M] or ahead * ahead <= p[k, P_TRAVEL_GUARD_K] ** 2 * s[k, S_DEFL_MS]:
        return 0
    return min(int(p[k, P_TRAVEL_GUARD_STEP] + 0.5), N_STEPS - 1)


@inline_kernel
def _push_front_rates(s: np.ndarray, head_col: int, buf_col: int, n_buf: int) -> int:
    """The two front stroke rates into a ring buffer of ``n_buf`` columns from ``buf_col`` (rows 0 and 1), its
    newest index in ``s[0, head_col]``; returns that index."""
    head = int(s[0, head_col]) + 1
    if head >= n_buf:
        head = 0
    s[0, head_col] = head
    s[0, buf_col + head] = s[0, S_SDOT_MPS]
    s[1, buf_col + head] = s[1, S_SDOT_MPS]
    return head


@kernel
def preview_speed(p: np.ndarray, s: np.ndarray, dt_s: float) -> None:
    """The speed from the wheelbase delay: every PV_DECIMATE-th call, the front stroke rates go into a
    ring buffer and the rear ones are correlated with them at N_PV_LAG lags (running means, PV_MEAN_S);
    the lag of the largest correlation gives the speed (wheelbase / lag) in S_SPEED_MPS (every row;
    0 until PV_MEAN_S of samples are in)."""
    s[0, S_PV_COUNT] += 1.0
    if s[0, S_PV_COUNT] < PV_DECIMATE:
        return
    s[0, S_PV_COUNT] = 0.0
    head = _push_front_rates(s, S_PV_HEAD, S_PV_BUF, N_PV_BUF)
    rl = s[2, S_SDOT_MPS]
    rr = s[3, S_SDOT_MPS]
    dt_dec = PV_DECIMATE * dt_s
    k = 1.0 - math.exp(-dt_dec / PV_MEAN_S)
    best = 0
    best_c = -1.0e300
    for j in range(N_PV_LAG):
        i = head - PV_LAG_MIN - j
        if i < 0:
            i += N_PV_BUF
        c = s[0, S_PV_CORR + j]
        c += k * (rl * s[0, S_PV_BUF + i] + rr * s[1, S_PV_BUF + i] - c)
        s[0, S_PV_CORR + j] = c
        if c > best_c:
            best_c = c
            best = j
    s[1, S_PV_COUNT] += 1.0
    speed = 0.0
    if s[1, S_PV_COUNT] * dt_dec >= PV_MEAN_S:
        speed = (p[0, P_X_FWD_M] - p[2, P_X_FWD_M]) / ((PV_LAG_MIN + best) * dt_dec)
    for kk in range(N_CORNERS):
        s[kk, S_SPEED_MPS] = speed


@kernel
def modal_rebuild(inputs_valid: np.ndarray, p: np.ndarray, s: np.ndarray, dt_s: float) -> None:
    """Fill S_ZDOT_FIT / S_ZDD_FIT: the modal rebuild where asked and all corners valid, else a copy.

    Then the groundhook term (P_G_GROUND) on the velocity, per corner; for the clipped-optimal law
    the LQR forces (``lqr_forces``).
    """
    valid_all = True
    for k in range(N_CORNERS):
        if inputs_valid[k] == 0.0:
            valid_all = False
    sag = 0.0
    for k in range(N_CORNERS):
        sag -= 0.25 * s[k, S_STROKE_MEAN_M]
    load = 1.0
    if p[0, P_GROUND_SAG_M] > 0.0:
        load = min(max(sag / p[0, P_GROUND_SAG_M], 0.0), 1.0)
    guard_load = 1.0
    if p[0, P_GUARD_SAG_M] > 0.0:
        guard_load = min(max((sag - p[0, P_GUARD_SAG0_M]) / p[0, P_GUARD_SAG_M], 0.0), 1.0)
    for k in range(N_CORNERS):
        s[k, S_GUARD_LOAD] = guard_load
        s[k, S_SAG_M] = sag
    if p[0, P_PREVIEW] == 1.0 and valid_all:
        preview_speed(p, s, dt_s)
    modal = p[0, P_MODAL] == 1.0 and valid_all
    if modal:
        _modal_fit(p, s, heave_light_drop(p[0, P_G_HEAVE_LIGHT_DROP], guard_load, s[0, S_SPEED_MPS],
                                          p[0, P_G_HEAVE_LIGHT_SPEED_MPS], p[0, P_G_HEAVE_LIGHT_SPAN_MPS]))
    else:
        for k in range(N_CORNERS):
            s[k, S_ZDOT_FIT] = s[k, S_ZDOT_MPS]
            s[k, S_ZDD_FIT] = s[k, S_ACCEL_MPS2]
    for k in range(N_CORNERS):
        g = p[k, P_G_GROUND] * load
        if g != 0.0:
            s[k, S_ZDOT_FIT] += g * (s[k, S_SDOT_MPS] / p[k, P_RATIO] - s[k, S_ZDOT_MPS])
    if p[0, P_LAW] == LAW_CLIPPED_OPTIMAL:
        lqr_forces(inputs_valid, p, s, dt_s)


@inline_kernel
def _rigid_fit(p: np.ndarray, s: np.ndarray, col: int) -> tuple[float, float, float]:
    """The body's heave, roll and pitch (rigid-body least-squares fit) of the four corners' state
    column ``col`` (an acceleration or a velocity)."""
    heave = 0.0
    roll = 0.0
    pitch = 0.0
    for k in range(N_CORNERS):
        v = s[k, col]
        heave += p[k, P_FIT_HEAVE] * v
        roll += p[k, P_FIT_ROLL] * v
        pitch += p[k, P_FIT_PITCH] * v
    return heave, roll, pitch


@kernel
def _weighting_update(p: np.ndarray, s: np.ndarray, dt_s: float) -> None:
    """Advance the comfort weighting's filter states (S_LQR_W) to this call: the sections of
    ``lqr.weighting_filter`` by the trapezoidal rule (bilinear), fed by the rigid-body fit of the
    four corners' accelerations (heave, roll, pitch)."""
    ha, ra, pa = _rigid_fit(p, s, S_ACCEL_MPS2)
    h = 0.5 * dt_s
    y_prev = 0.0  # the first heave section's output: the second one's input
    for i in range(WEIGHTING.shape[0]):
        b2 = WEIGHTING[i, 0]
        b1 = WEIGHTING[i, 1]
        b0 = WEIGHTING[i, 2]
        a1 = WEIGHTING[i, 3]
        a0 = WEIGHTING[i, 4]
        ch = int(WEIGHTING[i, 5])
        u = ha if ch == 0 else ra if ch == 1 else pa
        if i == 1:
            u = y_prev
        o = S_LQR_W + 2 * i
        x1 = s[0, o]
        x2 = s[0, o + 1]
        u_old = s[0, S_LQR_W_IN + i]
        r1 = x1 + h * x2
        r2 = -a0 * h * x1 + (1.0 - a1 * h) * x2 + h * (u_old + u)
        det = 1.0 + a1 * h + a0 * h * h
        x1 = ((1.0 + a1 * h) * r1 + h * r2) / det
        x2 = (-a0 * h * r1 + r2) / det
        s[0, o] = x1
        s[0, o + 1] = x2
        s[0, S_LQR_W_IN + i] = u
        y_prev = (b0 - b2 * a0) * x1 + (b1 - b2 * a1) * x2 + b2 * u


@kernel
def lqr_forces(inputs_valid: np.ndarray, p: np.ndarray, s: np.ndarray, dt_s: float) -> None:
    """S_LQR_F_N of every corner: the LQR force of the state estimated from the eight sensors (S_LQR_X)
    and, with P_LQR_WEIGHTING, of the comfort weighting's filter states (S_LQR_W).

    State order of ``firmware_model/lqr.py``: deflections d (4), tyre deflections t (4), heave,
    roll, pitch rates (3), wheel velocities (4).
    """
    for k in range(N_CORNERS):
        if inputs_valid[k] == 0.0:
            for k2 in range(N_CORNERS):
                s[k2, S_LQR_F_N] = p[k2, P_C_SKY_NSPM] * s[k2, S_ZDOT_MPS]
            return
    x = s[0, S_LQR_X:S_LQR_X + N_LQR_X]
    hv, rv, pv = _rigid_fit(p, s, S_ZDOT_MPS)
    x[8] = hv
    x[9] = rv
    x[10] = pv
    for k in range(N_CORNERS):
        r = p[k, P_RATIO]
        x[k] = (s[k, S_STROKE_PREV_M] - s[k, S_STROKE_MEAN_M]) / r
        x[11 + k] = hv + p[k, P_Y_LEFT_M] * rv - p[k, P_X_FWD_M] * pv - s[k, S_SDOT_MPS] / r
    for k in range(N_CORNERS):
        t = 0.0
        if p[k, P_LQR_TYRE_EST] == 1.0:
            r = p[k, P_RATIO]
            j = k ^ 1  # the same axle's other corner
            f_susp = (p[k, P_WHEEL_RATE_NPM] * x[k] + p[k, P_ARB_RATE_NPM] * (x[k] - x[j])
                      + r * phi(s[k, S_VALVE], s[k, S_SDOT_MPS]))
            a_wheel = s[k, S_ACCEL_MPS2] - s[k, S_SDDOT_MPS2] / r
            t = (f_susp - p[k, P_UNSPRUNG_KG] * a_wheel) / p[k, P_TYRE_RATE_NPM]
        x[4 + k] = t
    weighted = p[0, P_LQR_WEIGHTING] == 1.0
    if weighted:
        _weighting_update(p, s, dt_s)
    for k in range(N_CORNERS):
        f = 0.0
        for j in range(N_LQR_X):
            f -= p[k, P_LQR_GAIN + j] * x[j]
        if weighted:
            for j in range(N_LQR_W):
                f -= p[k, P_LQR_GAIN_W + j] * s[0, S_LQR_W + j]
        s[k, S_LQR_F_N] = f
    for k in range(1, N_CORNERS):
        for j in range(N_LQR_X):
            s[k, S_LQR_X + j] = x[j]


@kernel
def heave_light_drop(drop: float, load: float, speed_mps: float, v0_mps: float, v_span_mps: float) -> float:
    """How much the modal heave gain is lowered: ``drop`` x (1 - ``load``) x the ramp of the speed from
    ``v0_mps`` over ``v_span_mps`` (a step when 0); 0 while the speed is unknown (<= 0, or not a number)
    or ``drop`` is 0 (off). ``load`` is the guard's load factor (0 on a car near curb weight, 1 loaded)."""
    if drop <= 0.0 or not speed_mps > 0.0:
        return 0.0
    return drop * (1.0 - load) * ramp(speed_mps, v0_mps, v_span_mps)


@kernel
def _modal_fit(p: np.ndarray, s: np.ndarray, heave_drop: float) -> None:
    """S_ZDOT_FIT / S_ZDD_FIT rebuilt from the rigid-body fit of the four corners, a gain per mode (the heave
    gain lowered by ``heave_drop``, ``heave_light_drop``)."""
    hv, rv, pv = _rigid_fit(p, s, S_ZDOT_MPS)
    ha, ra, pa = _rigid_fit(p, s, S_ACCEL_MPS2)
    for k in range(N_CORNERS):
        y = p[k, P_Y_LEFT_M]
        x = p[k, P_X_FWD_M]
        gh = p[k, P_G_HEAVE] - heave_drop
        gr = p[k, P_G_ROLL]
        gp = p[k, P_G_PITCH]
        s[k, S_ZDOT_FIT] = gh * hv + gr * y * rv - gp * x * pv
        s[k, S_ZDD_FIT] = gh * ha + gr * y * ra - gp * x * pa


@kernel
def predictive_step(k: int, p: np.ndarray, s: np.ndarray, x_w_m: float, sdot_mps: float,
                    sddot_mps2: float, zdot_mps: float, zddot_mps2: float, f_want_n: float, actual: int,
                    forces: np.ndarray) -> int:
    """The stepper target (0..8) whose predicted step sequence has the lowest comfort cost.

    ``x_w_m``: wheel-side spring deflection about the mean; ``sdot_mps``/``sddot_mps2``: piston
    speed and its slope; ``zdot_mps``: body velocity; ``f_want_n``: the law's wanted wheel force;
    ``actual``: the stepper's present step; ``forces``: (9,) scratch.
    """
    n = min(max(int(p[k, P_MPC_N]), 1), MPC_N_MAX)
    dt = p[k, P_MPC_DT_S]
    delay = p[k, P_MPC_DELAY_S]
    t_step = p[k, P_STEP_TIME_S]
    r = p[k, P_RATIO]
    inv_m = 1.0 / p[k, P_MASS_KG]
    kw = p[k, P_WHEEL_RATE_NPM]
    w_acc = p[k, P_MPC_W_ACC]
    h = p[k, P_MPC_H_PER_S]
    w_f = p[k, P_MPC_W_FORCE]
    w_sw = p[k, P_MPC_W_SWITCH]
    kv = 1.0 - math.exp(-dt / p[k, P_VALVE_LAG_S])
    cur = min(max(int(s[k, S_STEP]), 0), N_STEPS - 1)
    if p[k, P_MPC_WHEEL] == 1.0:
        return _predict_quarter_car(k, p, s, x_w_m, sdot_mps, sddot_mps2, zdot_mps, zddot_mps2, f_want_n,
                                    actual, cur)
    # The exogenous part, the same for every candidate: per prediction step the spring force
    # and the nine wheel forces at the extrapolated piston speed.
    x = x_w_m
    for j in range(n):
        t = (j + 1) * dt
        v = sdot_mps + sddot_mps2 * SDOT_SLOPE_TAU_S * (1.0 - math.exp(-t / SDOT_SLOPE_TAU_S))
        x += v / r * dt
        phi_all(v, forces)
        o = S_CAND + j * (N_STEPS + 1)
        s[k, o] = -kw * x
        for c in range(N_STEPS):
            s[k, o + 1 + c] = r * forces[c]
    reach = 0 if n * dt < delay else int((n * dt - delay) / t_step) + 1
    lo = max(actual - reach, 0)
    hi = min(actual + reach, N_STEPS - 1)
    valve0 = s[k, S_VALVE]
    best = cur
    best_cost = math.inf
    # Nearest the present target first, so that ties keep the command still.
    for dist in range(N_STEPS):
        for side in range(2):
            if dist == 0 and side == 1:
                continue
            c = cur + dist if side == 0 else cur - dist
            if c < lo or c > hi:
                continue
            d = c - actual
            valve = valve0
            zd = zdot_mps
            cost = w_sw * abs(c - cur)
            for j in range(n):
                t = (j + 1) * dt
                moves = 0 if t < delay else int((t - delay) / t_step) + 1
                mv = min(moves, abs(d))
                pos = actual + mv if d > 0 else actual - mv
                valve += (pos - valve) * kv
                i0 = min(int(valve), N_STEPS - 2)
                fr = valve - i0
                o = S_CAND + j * (N_STEPS + 1)
                fw = (1.0 - fr) * s[k, o + 1 + i0] + fr * s[k, o + 2 + i0]
                a = (s[k, o] - fw) * inv_m
                zd += a * dt
                sig = a + h * zd
                df = (fw - f_want_n) * inv_m
                cost += sig * sig + w_acc * a * a + w_f * df * df
                if cost >= best_cost:
                    break
            if cost < best_cost:
                best_cost = cost
                best = c
    return best


@kernel
def _predict_quarter_car(k: int, p: np.ndarray, s: np.ndarray, x_w_m: float, sdot_mps: float,
                         sddot_mps2: float, zdot_mps: float, zddot_mps2: float, f_want_n: float,
                         actual: int, cur: int) -> int:
    """The predictive policy on a nominal quarter car: body, wheel and tyre, the road held still.

    The tyre deflection comes from the wheel's equation at the present sample,
    ``k_t d = k x + f - m_w (z_ddot_b - s_ddot / r)``; the wheel velocity from
    ``z_dot_b - s_dot / r``. The cost is that of ``predictive_step``.
    """
    n = min(max(int(p[k, P_MPC_N]), 1), MPC_N_MAX)
    dt = p[k, P_MPC_DT_S]
    delay = p[k, P_MPC_DELAY_S]
    t_step = p[k, P_STEP_TIME_S]
    r = p[k, P_RATIO]
    inv_m = 1.0 / p[k, P_MASS_KG]
    inv_mw = 1.0 / p[k, P_UNSPRUNG_KG]
    kw = p[k, P_WHEEL_RATE_NPM]
    kt = p[k, P_TYRE_RATE_NPM]
    w_acc = p[k, P_MPC_W_ACC]
    h = p[k, P_MPC_H_PER_S]
    w_f = p[k, P_MPC_W_FORCE]
    w_sw = p[k, P_MPC_W_SWITCH]
    kv = 1.0 - math.exp(-dt / p[k, P_VALVE_LAG_S])
    reach = 0 if n * dt < delay else int((n * dt - delay) / t_step) + 1
    lo = max(actual - reach, 0)
    hi = min(actual + reach, N_STEPS - 1)
    valve0 = s[k, S_VALVE]
    f_now = r * phi(valve0, sdot_mps)
    tyre0 = (kw * x_w_m + f_now - (zddot_mps2 - sddot_mps2 / r) / inv_mw) / kt
    zw0 = zdot_mps - sdot_mps / r
    best = cur
    best_cost = math.inf
    for dist in range(N_STEPS):
        for side in range(2):
            if dist == 0 and side == 1:
                continue
            c = cur + dist if side == 0 else cur - dist
            if c < lo or c > hi:
                continue
            d = c - actual
            valve = valve0
            zb = zdot_mps
            zw = zw0
            x = x_w_m
            tyre = tyre0
            cost = w_sw * abs(c - cur)
            for j in range(n):
                t = (j + 1) * dt
                moves = 0 if t < delay else int((t - delay) / t_step) + 1
                mv = min(moves, abs(d))
                pos = actual + mv if d > 0 else actual - mv
                valve += (pos - valve) * kv
                fw = r * phi(valve, r * (zb - zw))
                fs = kw * x + fw
                a = -fs * inv_m
                aw = (fs - kt * tyre) * inv_mw
                zb += a * dt  # semi-implicit Euler: velocities first
                zw += aw * dt
                x += (zb - zw) * dt
                tyre += zw * dt
                sig = a + h * zb
                df = (fw - f_want_n) * inv_m
                cost += sig * sig + w_acc * a * a + w_f * df * df
                if cost >= best_cost:
                    break
            if cost < best_cost:
                best_cost = cost
                best = c
    return best


def rigid_body_fit(x_fwd_m: np.ndarray, y_left_m: np.ndarray) -> np.ndarray:
    """(3, 4) least-squares weights: heave, roll, pitch (nose down +) from four corner values.

    Corner value = heave + y roll - x pitch (plant convention), fitted over the four corners.
    """
    a = np.column_stack((np.ones(N_CORNERS), y_left_m, -x_fwd_m))
    return np.linalg.pinv(a)


@kernel
def rear_preview_push(fronts_valid: bool, p: np.ndarray, s: np.ndarray, dt_s: float) -> None:
    """The rear preview's ring buffer: the two front stroke rates of this sample set (row 1 of S_RP_HEAD counts
    the samples in it, row 2 holds their period). A front corner's invalid input empties it, and so does a call
    ``dt_s`` after the last other than the buffer's period (a sample set skipped): its samples are evenly spaced."""
    if p[0, P_REAR_PREVIEW_LEAD_S] <= 0.0 and p[0, P_REAR_PREVIEW_PLAN] <= 0.0:
        return
    if not fronts_valid:
        s[1, S_RP_HEAD] = 0.0
        return
    if abs(dt_s - s[2, S_RP_HEAD]) > 1.0e-3 * dt_s:
        s[2, S_RP_HEAD] = dt_s
        s[1, S_RP_HEAD] = 0.0
    _push_front_rates(s, S_RP_HEAD, S_RP_BUF, N_RP_BUF)
    if s[1, S_RP_HEAD] < N_RP_BUF:
        s[1, S_RP_HEAD] += 1.0


@kernel
def rear_preview_at(k: int, p: np.ndarray, s: np.ndarray, dt_s: float, ahead_s: float) -> float:
    """Rear corner k's piston speed ``ahead_s`` from now: its side's front stroke rate of wheelbase / speed -
    ahead_s ago (linear between samples), scaled by the two installation ratios; NaN where that is not in the
    buffer (speed unknown or too low, ahead_s beyond the delay, too few samples)."""
    speed = s[k, S_SPEED_MPS]
    if k < 2 or speed <= 0.0:
        return math.nan
    front = k - 2
    back = ((p[front, P_X_FWD_M] - p[k, P_X_FWD_M]) / speed - ahead_s) / dt_s
    if back < 0.0 or back > s[1, S_RP_HEAD] - 2.0:
        return math.nan
    n = int(back)
    w = back - n
    head = int(s[0, S_RP_HEAD])
    i0 = head - n
    if i0 < 0:
        i0 += N_RP_BUF
    i1 = i0 - 1
    if i1 < 0:
        i1 += N_RP_BUF
    v = (1.0 - w) * s[front, S_RP_BUF + i0] + w * s[front, S_RP_BUF + i1]
    return v * p[k, P_RATIO] / p[front, P_RATIO]


@kernel
def rear_preview(k: int, p: np.ndarray, s: np.ndarray, dt_s: float, v_now: float) -> float:
    """Rear corner k's piston speed P_REAR_PREVIEW_LEAD_S ahead (``rear_preview_at``), ``v_now`` where the preview is
    off or has none."""
    lead = p[k, P_REAR_PREVIEW_LEAD_S]
    if lead <= 0.0 or k < 2:
        return v_now
    v = rear_preview_at(k, p, s, dt_s, lead)
    return v_now if v != v else v


@kernel
def rear_plan(k: int, p: np.ndarray, s: np.ndarray, dt_s: float, want_n: float, now: int, lo: int) -> int:
    """The rear preview's step planner: from step ``now``, one move (or none) per stepper step over
    P_REAR_PREVIEW_PLAN stages from P_REAR_PREVIEW_LEAD_S ahead, the sequence least in the sum of
    (wheel force at the previewed piston speed - ``want_n``)^2 + P_REAR_PREVIEW_SWITCH_N^2 a move (dynamic
    programming over the nine steps; a step below the floor ``lo`` costs 1e12 a stage); the step of stage
    P_REAR_PREVIEW_CMD. -1 where the preview has no speed for a stage."""
    n_st = min(int(p[k, P_REAR_PREVIEW_PLAN]), N_RP_STAGES)
    if k < 2 or n_st <= 0:
        return -1
    t_step = p[k, P_STEP_TIME_S]
    lead = p[k, P_REAR_PREVIEW_LEAD_S]
    lam = p[k, P_REAR_PREVIEW_SWITCH_N] ** 2
    r = p[k, P_RATIO]
    big = 1.0e300
    prev = S_RP_COST
    cur = S_RP_COST + N_STEPS
    for st in range(N_STEPS):
        s[k, prev + st] = 0.0 if st == now else big
    for j in range(n_st):
        v = rear_preview_at(k, p, s, dt_s, lead + j * t_step)
        if v != v:
            return -1
        for st in range(N_STEPS):
            best = s[k, prev + st]
            arg = st
            if st > 0 and s[k, prev + st - 1] + lam < best:
                best = s[k, prev + st - 1] + lam
                arg = st - 1
            if st < N_STEPS - 1 and s[k, prev + st + 1] + lam < best:
                best = s[k, prev + st + 1] + lam
                arg = st + 1
            e = r * phi(float(st), v) - want_n
            s[k, cur + st] = best + e * e + (1.0e12 if st < lo else 0.0)
            s[k, S_RP_BACK + j * N_STEPS + st] = arg
        prev, cur = cur, prev
    last = 0
    for st in range(1, N_STEPS):
        if s[k, prev + st] < s[k, prev + last]:
            last = st
    cmd = min(max(int(p[k, P_REAR_PREVIEW_CMD]), 0), n_st - 1)
    for j in range(n_st - 1, cmd, -1):
        last = int(s[k, S_RP_BACK + j * N_STEPS + last])
    return last
