"""Array layouts of the controller step: inputs, parameters, state and outputs.

Every array is float64 with one row per corner (0 FL, 1 FR, 2 RL, 3 RR). The
column constants below are the only place the layouts are spelled.
"""

import numpy as np

N_CORNERS = 4

# Control laws (``params[:, P_LAW]``).
LAW_PASSIVE = 0  # fixed step P_PASSIVE_STEP
LAW_SKYHOOK = 1  # continuous skyhook, clipped to what the damper can give
LAW_SH_ADD = 2  # Savaresi's mixed skyhook / acceleration-driven damper (on/off)
LAW_OSMC = 3  # output feedback sliding mode target force, eq. (6), (14), (18)
LAW_AFFOSMC = 4  # OSMC + fuzzy following term, eq. (16), (17)
LAW_ACTIVE_SKYHOOK = 5  # offline reference only: ideal actuator f = c_sky * zdot_b, softest damper
LAW_IDEAL_SEMI_ACTIVE = 6  # offline bound only: f = c_sky * zdot_b for an ideal continuous damper (plant clips)
LAW_CLIPPED_OPTIMAL = 7  # LQR force of the full-vehicle ride model (firmware_model/lqr.py), clipped to the damper

# Inputs, one row per corner.
IN_ACCEL_MPS2 = 0  # G-sensor: body vertical acceleration above the damper, gravity removed
IN_STROKE_M = 1  # damper stroke from static ride height, + extension
IN_VALID = 2  # 1.0 when the corner's sensor data is valid (bus supervision), else 0.0
IN_ACTUAL_STEP = 3  # actuator's reported step (0..8), -1 when unknown
IN_SPEED_MPS = 4  # vehicle speed from the bus (the same in every row), -1 when unknown or invalid
N_IN = 5

# Parameters, one row per corner.
P_LAW = 0
P_MASS_KG = 1  # nominal sprung mass carried by this corner
P_WHEEL_RATE_NPM = 2  # nominal spring rate at the wheel (anti-roll bar excluded)
P_RATIO = 3  # installation ratio r: damper stroke / wheel travel
P_VALVE_LAG_S = 4  # T of eq. (2a)
P_H_PER_S = 5  # sliding surface slope h, eq. (6)
P_MU = 6  # OSMC gain mu, eq. (14) (1/s^2 scale: target force = mu M T sigma/(|sigma|+delta))
P_DELTA_MPS2 = 7  # chattering constant delta, eq. (14)
P_K_MAX_KG = 8  # fuzzy gain K at |e| >= e_scale (PB/NB), eq. (16)
P_K_MIN_KG = 9  # fuzzy gain K at e = 0 (ZE)
P_E_SCALE_MPS2 = 10  # |e| mapped to the outer sets PB/NB
P_C_SKY_NSPM = 11  # skyhook coefficient (skyhook, active-skyhook)
P_ALPHA_RADPS = 12  # SH-ADD crossover frequency
P_PASSIVE_STEP = 13  # step of LAW_PASSIVE
P_FAILSAFE_STEP = 14  # step commanded while the corner's input is invalid
P_FC_STROKE_HZ = 15  # low-pass cut-off of the differentiated stroke
P_FC_ACCEL_HZ = 16  # low-pass cut-off of the acceleration
P_FC_LEAK_HZ = 17  # leak (high-pass) corner of the integrated velocity
P_FC_BIAS_HZ = 18  # corner of the slow mean removed from acceleration and stroke
P_HOLD_N = 19  # command policy: keep the present step unless the new one is this much better (N)
# Command policy beyond the paper (issue #10; firmware_model/policy.py).
P_POLICY = 20  # POLICY_HOLD (phi^-1 + hold) or POLICY_PREDICTIVE (model-predictive step scheduling)
P_HOLD_REL = 21  # hold scaled with the excitation: + this fraction of the RMS wanted piston force
P_EXC_KNEE_MPS2 = 22  # gain schedule: wanted force x e^2/(e^2 + knee^2), e = body-band RMS accel; 0 off
P_MODAL = 23  # 1.0: z_dot and z_ddot rebuilt from the rigid-body fit with per-mode gains below
P_G_HEAVE = 24  # modal gain on heave
P_G_ROLL = 25  # modal gain on roll
P_G_PITCH = 26  # modal gain on pitch
P_FIT_HEAVE = 27  # rigid-body fit: weight of this corner's value in the heave estimate (1)
P_FIT_ROLL = 28  # ... in the roll estimate (1/m)
P_FIT_PITCH = 29  # ... in the pitch estimate (1/m, nose down +)
P_X_FWD_M = 30  # corner position ahead of the nominal sprung CG
P_Y_LEFT_M = 31  # corner position left of the nominal sprung CG
P_MPC_N = 32  # predictive policy: horizon in prediction steps
P_MPC_DT_S = 33  # predictive policy: prediction step
P_MPC_DELAY_S = 34  # predictive policy: command -> first step of the stepper
P_MPC_W_ACC = 35  # predictive cost weight on the body acceleration squared
P_MPC_H_PER_S = 36  # predictive cost: (a + h z_dot)^2, h of this sliding variable
P_MPC_W_FORCE = 37  # predictive cost weight on (force - the law's wanted force)^2 / m^2
P_MPC_W_SWITCH = 38  # predictive cost per step of target change (m^2/s^4 scale of the cost sum)
P_STEP_TIME_S = 39  # stepper's time per step (nominal)
P_FC_SDOT_BODY_HZ = 40  # > 0: the law sees the piston speed low-passed again at this corner (body band)
P_MPC_WHEEL = 41  # 1.0: the prediction is a quarter car (wheel and tyre, road held) instead of a given s_dot
P_UNSPRUNG_KG = 42  # nominal unsprung mass of the corner (predictive policy's quarter car)
P_TYRE_RATE_NPM = 43  # nominal tyre rate (predictive policy's quarter car)
P_G_GROUND = 44  # groundhook term: the law's body velocity gets + this x (-wheel velocity - body velocity)
P_GROUND_SAG_M = 45  # > 0: the groundhook gain ramps in with the mean static sag of the four strokes (load)
# Clipped-optimal law (LAW_CLIPPED_OPTIMAL; firmware_model/lqr.py designs, policy.lqr_forces runs):
P_LQR_W_TYRE = 46  # cost weight on the dynamic tyre force (as k_t t / m)^2
P_LQR_W_TRAVEL = 47  # cost weight on the spring force of the deflection (as k d / m)^2
P_LQR_W_FORCE = 48  # cost weight on the damper force beyond the reference damper (as (f - c_ref d_dot) / m)^2
P_LQR_C_REF_NSPM = 49  # reference damper of the force weight (N s/m at the wheel; 0: the force itself)
P_LQR_TYRE_EST = 50  # 1.0: tyre deflection estimated from the wheel's equation; 0.0: taken as 0 (dropped)
P_ARB_RATE_NPM = 51  # nominal anti-roll bar rate at the wheel, on the axle's deflection difference
P_LQR_WEIGHTING = 52  # 1.0: the comfort cost is a_v's weighted accelerations (Wk, We filters in the state)
P_LQR_GAIN = 53  # this corner's row of the gain: f = -sum_j G[j] x_j over the 15 states of lqr.py ...
N_LQR_X = 15
P_LQR_GAIN_W = P_LQR_GAIN + N_LQR_X  # ... - sum_j G_w[j] xi_j over the weighting filter's 8 states
N_LQR_W = 8
# Road-holding guard and dead zone (firmware_model/policy.py, issue #10):
P_EXC_FLOOR_MPS2 = P_LQR_GAIN_W + N_LQR_W  # dead zone: the schedule is 0 below this e, full at 1.25 x it (0: off)
P_GUARD_STEP = P_EXC_FLOOR_MPS2 + 1  # road-holding guard: the most it raises the step floor (0: off)
P_GUARD_EXC_MPS2 = P_EXC_FLOOR_MPS2 + 2  # ... from this body-band excitation e on ...
P_GUARD_SPAN_MPS2 = P_EXC_FLOOR_MPS2 + 3  # ... to the full floor at e + this
P_GUARD_SAG_M = P_EXC_FLOOR_MPS2 + 4  # ... times clip((mean static sag - P_GUARD_SAG0_M) / this, 0, 1) (the load;
#                                       0: no load factor)
# The guard's speed (the preview estimate from the front-to-rear delay of the stroke rate,
# policy.preview_speed, or the bus's vehicle speed with P_BUS_SPEED below) and its schedule on it:
P_PREVIEW = P_EXC_FLOOR_MPS2 + 5  # 1.0: estimate the speed from the wheelbase delay (S_SPEED_MPS)
P_GUARD_CLASS = P_EXC_FLOOR_MPS2 + 6  # > 0: the guard's excitation ramp is replaced by max(class ramp, speed ramp x
#                                        excitation ramp); road class e^2 / speed (m/s^3) from this ...
P_GUARD_CLASS_SPAN = P_EXC_FLOOR_MPS2 + 7  # ... over this span to full
P_GUARD_SPEED_MPS = P_EXC_FLOOR_MPS2 + 8  # speed ramp from this ...
P_GUARD_SPEED_SPAN_MPS = P_EXC_FLOOR_MPS2 + 9  # ... over this span to full
P_BUS_SPEED = P_EXC_FLOOR_MPS2 + 10  # 1.0: the guard's speed is the bus's vehicle speed (IN_SPEED_MPS), not the preview
P_GUARD_SAG0_M = P_EXC_FLOOR_MPS2 + 11  # the guard's load factor is 0 up to this static sag (m)
# The dead zone's floor scheduled on the same speed (S_SPEED_MPS; policy.dead_zone_floor): P_EXC_FLOOR_MPS2 +
# this much in a band of speeds; while the speed is unknown (0) nothing is added.
P_EXC_FLOOR_BAND_MPS2 = P_EXC_FLOOR_MPS2 + 12  # the floor added in the speed band (m/s^2; 0: off) ...
P_EXC_FLOOR_SPEED_MPS = P_EXC_FLOOR_MPS2 + 13  # ... in full from this speed ...
P_EXC_FLOOR_BAND_MPS = P_EXC_FLOOR_MPS2 + 14  # ... to this speed + this width ...
P_EXC_FLOOR_SPEED_SPAN_MPS = P_EXC_FLOOR_MPS2 + 15  # ... ramping in and out over this span each side (0: steps)
# The modal rebuild's heave gain lowered on a light car (the guard's load factor S_GUARD_LOAD near 0) at speed
# (S_SPEED_MPS; policy.heave_light_drop): P_G_HEAVE - this x (1 - load) x a ramp of the speed; while the speed
# is unknown (0) nothing is taken off.
P_G_HEAVE_LIGHT_DROP = P_EXC_FLOOR_MPS2 + 16  # how much lower the heave gain is on a light car at speed (0: off) ...
P_G_HEAVE_LIGHT_SPEED_MPS = P_EXC_FLOOR_MPS2 + 17  # ... ramping in from this speed ...
P_G_HEAVE_LIGHT_SPAN_MPS = P_EXC_FLOOR_MPS2 + 18  # ... over this span (0: a step)
# A second step floor for the heaviest load only (policy.heavy_floor; the commanded step is at least the larger of
# the two floors): P_GUARD_HEAVY_STEP from a mean static sag of P_GUARD_HEAVY_SAG_M on, in a band of the speed
# (S_SPEED_MPS: in full from P_GUARD_HEAVY_SPEED_MPS over P_GUARD_HEAVY_BAND_MPS, ramping in and out over half that
# width each side) and of the road class e^2 / speed (from P_GUARD_HEAVY_CLASS over P_GUARD_HEAVY_CLASS_BAND);
# while the speed is unknown (0) no floor.
P_GUARD_HEAVY_STEP = P_EXC_FLOOR_MPS2 + 19  # the most it raises the step floor (0: off) ...
P_GUARD_HEAVY_SAG_M = P_EXC_FLOOR_MPS2 + 20  # ... from this mean static sag on (m) ...
P_GUARD_HEAVY_SPEED_MPS = P_EXC_FLOOR_MPS2 + 21  # ... in full from this speed ...
P_GUARD_HEAVY_BAND_MPS = P_EXC_FLOOR_MPS2 + 22  # ... over this width (ramps of half of it each side) ...
P_GUARD_HEAVY_CLASS = P_EXC_FLOOR_MPS2 + 23  # ... on road classes (e^2 / speed, m/s^3) from this ...
P_GUARD_HEAVY_CLASS_BAND = P_EXC_FLOOR_MPS2 + 24  # ... over this width
# A gate on a slow road-class estimate for the light car (policy.class_gate): the law's wanted force times
# 1 - (1 - ramp(slow class, P_EXC_CLASS_GATE, P_EXC_CLASS_GATE_SPAN)) x (1 - the guard's load factor), the slow
# class the mean square of the body-band excitation over P_EXC_CLASS_GATE_S over the speed; open while the speed
# is unknown or for the first EXC_SLOW_FILL_S of valid samples.
P_EXC_CLASS_GATE = P_EXC_FLOOR_MPS2 + 25  # road class e^2 / speed (m/s^3) below which the light car asks nothing ...
P_EXC_CLASS_GATE_SPAN = P_EXC_FLOOR_MPS2 + 26  # ... ramping to the full law at this much more (0: a step)
P_EXC_CLASS_GATE_S = P_EXC_FLOOR_MPS2 + 27  # time constant of the slow mean square (s)
# 1: where the gate is closed (its factor 0) the command is step 0, passive soft's, at once; 2: that, and before
# the slow estimate starts the class is taken as 0 (closed on a light car, not open); 0: the command of a law
# asking no force, the step of least force at the piston speed (not step 0 at low speed: the map is not monotonic
# there) or, through the hold, a step the law set while the gate was open.
P_EXC_CLASS_GATE_SOFT = P_EXC_FLOOR_MPS2 + 28
# What a law asking no force commands (controller._corner, controller.cannot_help). 0: the step of least force at
# the piston speed through the hold (Table 2 is not monotonic in the step: in compression step 2, 2-10 N below step
# 0, at almost every speed; in slow rebound step 2 or 4, about 1 N below); 1: in the dead zone (the schedule's factor
# 0) or where the class gate is closed, step 0, passive soft's, at once; 2: that, and where the law cannot help (its
# force opposes the piston speed, or is below the least force) step 0 as the target, through the hold; 3: step 0
# at once in both cases.
P_IDLE_SOFT = P_EXC_FLOOR_MPS2 + 29
# The travel guard (policy.travel_floor): a step floor while the stroke moves out into its own tail, the deflection
# about the stroke's slow mean, ahead by a lead, beyond a multiple of its RMS (a running mean square on the slow
# mean's filter) and beyond a least deflection: a law that rides nearly as soft keeps its travel max below soft's.
P_TRAVEL_GUARD_K = P_EXC_FLOOR_MPS2 + 30  # the tail: this many RMS deflections (0: off) ...
P_TRAVEL_GUARD_STEP = P_EXC_FLOOR_MPS2 + 31  # ... the floor there (a step) ...
P_TRAVEL_GUARD_LEAD_S = P_EXC_FLOOR_MPS2 + 32  # ... the deflection taken this far ahead at the stroke rate (s) ...
P_TRAVEL_GUARD_MIN_M = P_EXC_FLOOR_MPS2 + 33  # ... and at least this much (damper stroke, m) ...
P_TRAVEL_GUARD_EXC_MPS2 = P_EXC_FLOOR_MPS2 + 34  # ... from this excitation on (m/s^2; 0: out of the dead zone) ...
P_TRAVEL_GUARD_WINDOW_S = P_EXC_FLOOR_MPS2 + 35  # ... and only this long after the law's own target was above 0
# The rear axle's preview (policy.rear_preview): the rear wheels run on the front wheels' tracks a wheelbase later,
# so a rear corner takes its piston speed this far ahead (s) from its own side's front stroke rate of
# wheelbase / bus speed - lead ago (0: off; needs the bus's speed).
P_REAR_PREVIEW_LEAD_S = P_EXC_FLOOR_MPS2 + 36
# The rear preview's step planner (policy.rear_plan): over this many stages of one stepper step each (0: off, the
# law's clip at the previewed piston speed), the step sequence whose wheel force is nearest the wanted one, a move
# costing P_REAR_PREVIEW_SWITCH_N squared; the step of stage P_REAR_PREVIEW_CMD is commanded.
P_REAR_PREVIEW_PLAN = P_EXC_FLOOR_MPS2 + 37
P_REAR_PREVIEW_SWITCH_N = P_EXC_FLOOR_MPS2 + 38
P_REAR_PREVIEW_CMD = P_EXC_FLOOR_MPS2 + 39
P_REAR_PREVIEW_LOAD_MAX = P_EXC_FLOOR_MPS2 + 40  # the planner up to this guard load factor (0: light car only)
P_REAR_PREVIEW_EXC_MPS2 = P_EXC_FLOOR_MPS2 + 41  # the planner only above this excitation (m/s^2; 0: any)
N_PARAM = P_EXC_FLOOR_MPS2 + 42
N_RP_STAGES = 16  # most stages of the planner
N_RP_BUF = 640  # the rear preview's ring buffer of the front stroke rates: 1.28 s at 2 ms (7.7 km/h on 2.73 m)
EXC_SLOW_FILL_S = 2.0  # the slow estimate starts once the 1 s mean square has had this long
PV_DECIMATE = 4  # the preview estimate works on every 4th sample set
PV_LAG_MIN = 10  # shortest lag, decimated samples (80 ms at 2 ms: 123 km/h on a 2.73 m wheelbase)
N_PV_LAG = 150  # lags PV_LAG_MIN .. PV_LAG_MIN + N_PV_LAG - 1 (to 1.27 s at 2 ms: 7.7 km/h)
N_PV_BUF = PV_LAG_MIN + N_PV_LAG  # ring buffer of the front stroke rates (decimated)
PV_MEAN_S = 4.0  # time constant of the correlations' running means

POLICY_HOLD = 0
POLICY_PREDICTIVE = 1

# State, one row per corner.
S_INIT = 0  # 1.0 once the filters hold a sample
S_STROKE_PREV_M = 1
S_SDOT_MPS = 2  # filtered piston speed
S_ACCEL_MPS2 = 3  # filtered acceleration, bias removed
S_ACCEL_BIAS_MPS2 = 4  # slow mean of the acceleration
S_ZDOT_MPS = 5  # leaky-integrated body velocity
S_STROKE_MEAN_M = 6  # slow mean of the stroke (static offset under load)
S_STEP = 7  # last commanded step
S_LAST_T_S = 8  # time of the last step call
S_FORCES_N = 9  # scratch: the nine piston forces at the present piston speed (9 columns)
S_VALVE = 18  # estimated effective valve position (nominal lag behind the actual step)
S_SDDOT_MPS2 = 19  # filtered derivative of the piston speed
S_SDOT_BODY_MPS = 20  # piston speed low-passed at P_FC_SDOT_BODY_HZ
S_EXC_HP_IN = 21  # excitation estimate: previous band-pass input
S_EXC_HP = 22  # excitation estimate: high-pass state
S_EXC_LP = 23  # excitation estimate: band-pass output
S_EXC_MS = 24  # excitation estimate: mean square of the body-band acceleration
S_WANT_MS = 25  # mean square of the wanted piston force (relative hold)
S_ZDOT_FIT = 26  # z_dot after the modal rebuild (this call)
S_ZDD_FIT = 27  # z_ddot after the modal rebuild (this call)
S_CAND = 28  # scratch of the predictive policy: per prediction step the spring force and 9 forces
# The signal chain's filter gains (exp of constants) computed once, not every sample: the sample
# period and the parameters they were computed from (the key, compared every call), then the gains.
S_GAIN_KEY = S_CAND + 24 * 10  # dt_s, then P_FC_BIAS_HZ, P_FC_ACCEL_HZ, P_FC_STROKE_HZ, P_FC_SDOT_BODY_HZ,
#                               P_FC_LEAK_HZ, P_VALVE_LAG_S as they were
N_GAIN_KEY = 7
S_GAIN = S_GAIN_KEY + N_GAIN_KEY  # the gains, G_* below
G_BIAS = 0  # low-pass gain of the slow means (acceleration bias, stroke mean)
G_ACCEL = 1  # low-pass gain of the acceleration
G_STROKE = 2  # low-pass gain of the differentiated stroke and its derivative
G_SDOT_BODY = 3  # low-pass gain of the body-band piston speed
G_LEAK = 4  # leak factor of the integrated velocity
G_VALVE = 5  # gain of the valve estimate (nominal lag)
G_WANT = 6  # gain of the wanted force's mean square
G_EXC_HP = 7  # excitation estimate: high-pass factor
G_EXC_LP = 8  # excitation estimate: low-pass gain
G_EXC_MS = 9  # excitation estimate: mean-square gain
N_GAIN = 10
S_LQR_F_N = S_GAIN + N_GAIN  # clipped-optimal: the LQR's wheel force of this corner (this call)
S_LQR_X = S_LQR_F_N + 1  # clipped-optimal: the state estimate of this call (lqr.py order; the same in every row)
S_LQR_W = S_LQR_X + N_LQR_X  # clipped-optimal: the weighting filter's 8 states (row 0 only)
S_LQR_W_IN = S_LQR_W + N_LQR_W  # ... the four sections' inputs at the last call (row 0 only)
S_GUARD_LOAD = S_LQR_W_IN + 4  # road-holding guard: its load factor 0..1 (this call)
S_SPEED_MPS = S_GUARD_LOAD + 1  # the speed the guard is scheduled on: the bus's or the preview estimate (every
#                                 row; 0 while unknown)
S_PV_COUNT = S_GUARD_LOAD + 2  # row 0: sample sets since the last decimated one; row 1: decimated samples so far
S_PV_HEAD = S_GUARD_LOAD + 3  # row 0: ring buffer index of the newest front sample
S_PV_BUF = S_GUARD_LOAD + 4  # N_PV_BUF columns: row 0 the front-left stroke rate, row 1 the front-right
S_PV_CORR = S_PV_BUF + N_PV_BUF  # N_PV_LAG columns, row 0: running mean of rear x front at each lag
S_EXC_SLOW_MS = S_PV_CORR + N_PV_LAG  # slow mean square of the body-band excitation (class gate)
S_EXC_SLOW_T_S = S_EXC_SLOW_MS + 1  # seconds of valid samples the slow estimate has seen
S_SAG_M = S_EXC_SLOW_T_S + 1  # m, the mean static sag of the four strokes' slow means (this call; from curb height)
S_DEFL_MS = S_SAG_M + 1  # m^2, mean square of the stroke about its slow mean (travel guard)
S_DEFL_T_S = S_DEFL_MS + 1  # seconds of valid samples in it (a running mean until 1 / (2 pi P_FC_BIAS_HZ))
S_LAW_ACTIVE_S = S_DEFL_T_S + 1  # s left of the travel guard's window since the law's own target was last above 0
S_RP_HEAD = S_LAW_ACTIVE_S + 1  # rear preview, row 0: ring index of the newest front stroke rate; 1: count; 2: period
S_RP_BUF = S_RP_HEAD + 1  # N_RP_BUF columns: row 0 the front-left stroke rate, row 1 the front-right
S_RP_COST = S_RP_BUF + N_RP_BUF  # 18 columns: the planner's costs, the last stage's and this one's (scratch)
S_RP_BACK = S_RP_COST + 18  # N_RP_STAGES x 9 columns: the planner's best previous step per stage and step (scratch)
N_STATE = S_RP_BACK + N_RP_STAGES * 9

# Outputs, one row per corner.
OUT_STEP = 0  # commanded step 0..8 (integer valued)
OUT_FORCE_N = 1  # wheel-side force the law asks of the damper (after the semi-active clip)
OUT_REF_ACCEL_MPS2 = 2  # reference-model acceleration z̈_bp (OSMC and AFFOSMC; else 0)
OUT_ERROR_MPS2 = 3  # tracking error e = z̈_b - z̈_bp (OSMC and AFFOSMC; else 0)
OUT_SDOT_MPS = 4  # estimated piston speed
OUT_ZDOT_MPS = 5  # estimated body velocity
OUT_FAULT = 6  # 1.0 while the corner is in fail-safe
OUT_ACTIVE_FORCE_N = 7  # ideal actuator force (active-skyhook), or the force wanted of the ideal damper
#                         (ideal-semi-active, the plant clips it); else 0
OUT_SIGMA_MPS2 = 8  # sliding variable sigma = h zdot_b + z̈_b
OUT_EXCITATION_MPS2 = 9  # excitation estimate: body-band (0.5-3 Hz) RMS of the acceleration
N_OUT = 10

LAW_CODES = (LAW_PASSIVE, LAW_SKYHOOK, LAW_SH_ADD, LAW_OSMC, LAW_AFFOSMC, LAW_ACTIVE_SKYHOOK, LAW_IDEAL_SEMI_ACTIVE,
             LAW_CLIPPED_OPTIMAL)


def empty_arrays() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Zeroed inputs, params, state and outputs of the right shapes."""
    return (
        np.zeros((N_CORNERS, N_IN)),
        np.zeros((N_CORNERS, N_PARAM)),
        np.zeros((N_CORNERS, N_STATE)),
        np.zeros((N_CORNERS, N_OUT)),
    )
