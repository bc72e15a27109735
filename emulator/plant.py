"""The plant: 7-DOF full vehicle with Table 2 dampers, one fixed-step RK4 kernel.

Used without any bus by the offline simulator (1 kHz) and by the real-time emulator; both call
``plant_step``. Equations, parameters and assumptions: docs/plant.md.

Coordinates (ISO 8855 axes: x forward, y left, z up), all about the static equilibrium at the
plant's load, so the zero state is at rest on a flat road:
heave z (m, at the sprung CG, up), roll phi (rad, positive = left side up), pitch theta (rad,
positive = nose down), wheel heights z_w (m, up). Body height above corner i:
``z_b,i = z + y_i phi - x_i theta`` with (x_i, y_i) the corner position relative to the CG.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from affosmc.base.vehicle import GRAVITY_MPS2, arb_rates, axle, curb, number, per_corner
from affosmc.base.vehicle import load_vehicle as load_vehicle  # re-exported: the plant's users load the car here
from affosmc.base.vehicle import nominal_corner_params as nominal_corner_params
from affosmc.emulator.road import road_at_wheel
from affosmc.firmware_model.damper_map import STEP_MAX, phi
from affosmc.firmware_model.kernel import inline_kernel, kernel

# ---- state vector x (N_X float64) ----
X_Z = 0  # heave (m)
X_ROLL = 1  # roll (rad)
X_PITCH = 2  # pitch (rad)
X_ZW = 3  # 4 wheel heights (m), FL FR RL RR
X_VZ = 7  # heave velocity (m/s)
X_VROLL = 8  # roll rate (rad/s)
X_VPITCH = 9  # pitch rate (rad/s)
X_VZW = 10  # 4 wheel velocities (m/s)
X_VALVE = 14  # 4 effective valve positions (fractional step 0..8)
N_X = 18

# ---- input u (4, 2) ----
U_STEP = 0  # stepper's actual step 0..8
U_ACTIVE_N = 1  # ideal active force at the wheel (N), damper sign convention

# ---- outputs y (N_Y_BUF float64; y[Y_SCRATCH:] is kernel scratch) ----
Y_AZ = 0  # heave acceleration (m/s^2)
Y_AROLL = 1  # roll acceleration (rad/s^2)
Y_APITCH = 2  # pitch acceleration (rad/s^2)
Y_ACC = 3  # 4 body vertical accelerations above the dampers (m/s^2, gravity removed)
Y_VEL = 7  # 4 body vertical velocities above the dampers (m/s)
Y_STROKE = 11  # 4 damper strokes as the sensor sees them (m, extension +, 0 = curb ride height)
Y_PISTON_V = 15  # 4 piston speeds (m/s, rebound +)
Y_FTYRE_DYN = 19  # 4 dynamic tyre forces (N, contact force minus static)
Y_FTYRE_STATIC = 23  # 4 static tyre loads (N)
Y_FDAMPER = 27  # 4 damper forces at the piston (N, rebound +)
Y_ROAD = 31  # 4 road heights under the wheels (m)
N_Y = 35
Y_SCRATCH = N_Y
# Kernel scratch after the outputs: RK4 stages k1..k4 and the stage state (5 N_X), the road under
# the four wheels at one stage time (8), and the derivative at the state the last fill saw (reused as
# the next step's k1 when nothing it depends on has changed, see ``plant_step``).
_S_K = Y_SCRATCH  # k1, k2, k3, k4, xs
_S_ROAD = Y_SCRATCH + 5 * N_X  # 4 road heights (m), 4 road speeds (m/s)
_S_C = _S_ROAD + 8  # cache: valid flag, t (s), p and road addresses, 4 active forces (N), x, dx
_C_VALID = _S_C
_C_T = _S_C + 1
_C_P = _S_C + 2
_C_ROAD = _S_C + 3
_C_UA = _S_C + 4
_C_X = _S_C + 8
_C_DX = _C_X + N_X
N_Y_BUF = _C_DX + N_X  # length of the y array passed to plant_step
_T_SAME_S = 1e-9  # two times this close are the same instant (float rounding of t_s + dt_s vs n dt)
_SMALLEST_NORMAL = 2.2250738585072014e-308  # float64: below it numbers are subnormal (slow arithmetic)

# ---- parameter array p ----
P_MS = 0  # sprung mass (kg)
P_IXX = 1  # sprung roll inertia about the CG (kg m^2)
P_IYY = 2  # sprung pitch inertia about the CG (kg m^2)
P_VEPS = 3  # friction smoothing speed (m/s)
P_TVALVE = 4  # valve lag T (s)
P_MTOTAL = 5  # total vehicle mass (kg)
P_SEMI_IDEAL = 6  # corners whose damper is ideal (bit i: corner i FL FR RL RR; 0 none): u[i, U_ACTIVE_N] is the
#                    wheel force wanted of an ideal continuous semi-active damper there
SEMI_IDEAL_ALL = 15.0  # P_SEMI_IDEAL: the four corners (ideal-semi-active)
SEMI_IDEAL_FRONT = 3.0  # P_SEMI_IDEAL: the front axle only (FL, FR)
SEMI_IDEAL_REAR = 12.0  # P_SEMI_IDEAL: the rear axle only (RL, RR)
P_X = 8  # 4 corner x relative to the sprung CG (m, forward +)
P_Y = 12  # 4 corner y relative to the sprung CG (m, left +)
P_MW = 16  # 4 unsprung masses (kg)
P_KS = 20  # 4 spring wheel rates (N/m)
P_KARB = 24  # 4 anti-roll bar rates (N/m on the left-right deflection difference)
P_KT = 28  # 4 tyre radial stiffnesses (N/m)
P_CT = 32  # 4 tyre radial damping (N s/m)
P_R = 36  # 4 installation ratios (damper stroke / wheel travel)
P_GAIN = 40  # 4 damper force factors (1 + deviation)
P_FC = 44  # 4 dry friction forces at the piston (N)
P_FT_STATIC = 48  # 4 static tyre loads (N)
P_STROKE0 = 52  # 4 static stroke offsets vs curb ride height (m, <= 0 when loaded)
# Bump stops at the damper (elastomer beyond a clearance; docs/plant.md "Bump stops"):
P_BS_JOUNCE_CLEAR = 56  # damper stroke from curb ride height to jounce-bumper contact (m, > 0)
P_BS_JOUNCE_K1 = 57  # jounce bumper linear rate (N/m at the piston)
P_BS_JOUNCE_K3 = 58  # jounce bumper cubic rate (N/m^3 at the piston)
P_BS_REBOUND_CLEAR = 59  # damper extension from curb ride height to rebound-stop contact (m, > 0)
P_BS_REBOUND_K1 = 60  # rebound stop linear rate (N/m at the piston)
P_BS_REBOUND_K3 = 61  # rebound stop cubic rate (N/m^3 at the piston)
N_P = 62



# ---- fast Table 2 map (same values as firmware_model.damper_map.phi) ----
@inline_kernel
def _tanh(a: float) -> float:
    """tanh (exact to rounding), cheaper than libm's for the friction term."""
    if a > 20.0:
        return 1.0
    if a < -20.0:
        return -1.0
    e = math.exp(2.0 * a)
    return (e - 1.0) / (e + 1.0)


@inline_kernel
def bump_stop_force(s_m: float, p: np.ndarray) -> float:
    """Bump-stop force at the piston (N, damper sign: rebound +) at damper stroke ``s_m``.

    ``s_m`` is measured from curb ride height (extension +), as the stroke sensor sees it. Zero
    inside the clearances; beyond them a progressive elastomer ``k1 e + k3 e^3`` of the
    penetration ``e``: the jounce bumper pushes the body up (negative), the rebound stop pulls it
    down (positive).
    """
    e = -p[P_BS_JOUNCE_CLEAR] - s_m
    if e > 0.0:
        return -(p[P_BS_JOUNCE_K1] + p[P_BS_JOUNCE_K3] * e * e) * e
    e = s_m - p[P_BS_REBOUND_CLEAR]
    if e > 0.0:
        return (p[P_BS_REBOUND_K1] + p[P_BS_REBOUND_K3] * e * e) * e
    return 0.0


@inline_kernel
def ideal_semi_active_force(f_want_n: float, v_mps: float) -> float:
    """The piston force an instantaneous, continuous damper gives for a wanted force (N).

    Inside the Table 2 envelope at piston speed ``v_mps`` (the smallest and the largest force
    magnitude over the nine steps, as ``firmware_model.damper_map.force_range``): the wanted force
    when the envelope holds it, its nearest edge when not, the softest force when the wanted force
    opposes the piston speed (a damper cannot push). No steps, no stepper, no valve lag.
    """
    lo = phi(0.0, v_mps)
    hi = lo
    for k in range(1, STEP_MAX + 1):
        f = phi(float(k), v_mps)
        if abs(f) < abs(lo):
            lo = f
        if abs(f) > abs(hi):
            hi = f
    if f_want_n * v_mps <= 0.0 or abs(f_want_n) < abs(lo):
        return lo
    if abs(f_want_n) > abs(hi):
        return hi
    return f_want_n


# ------------------------------------------------------------------ parameters


def _stiffness(x_fwd: np.ndarray, y_left: np.ndarray, ks: np.ndarray, karb: np.ndarray,
               kt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear 7x7 stiffness K over (z, phi, theta, z_w0..3) and the 4x7 deflection map D."""
    D = np.zeros((4, 7))
    for i in range(4):
        D[i, :3] = (1.0, y_left[i], -x_fwd[i])
        D[i, 3 + i] = -1.0
    K = D.T @ np.diag(ks) @ D
    for left, right in ((0, 1), (2, 3)):
        diff = D[left] - D[right]
        K += karb[left] * np.outer(diff, diff)
    K[3:, 3:] += np.diag(kt)
    return K, D


class _Load(NamedTuple):
    """The mass above curb and where it sits (vehicle.yaml ``load.*``; m, kg, curb-CG x from the front axle)."""

    m_kg: float
    x_behind_m: float
    y_left_m: float
    z_m: float
    kx_m: float  # radius of gyration about x
    ky_m: float  # radius of gyration about y


class _Springs(NamedTuple):
    """Per corner (FL FR RL RR): wheel rate, installation ratio, ARB at the wheel, tyre rate and damping."""

    ks: np.ndarray  # N/m
    r: np.ndarray
    karb: np.ndarray  # N/m
    kt: np.ndarray  # N/m
    ct: np.ndarray  # N s/m


class _Damper(NamedTuple):
    """The dampers' friction, valve and bump-stop parameters, and the force factor per corner."""

    veps_mps: float
    bump: list[float]  # BUMP_STOP_KEYS order
    tvalve_s: float
    gain: np.ndarray  # 1 + deviation
    fc_n: np.ndarray


class _Body(NamedTuple):
    """The loaded sprung mass: mass, CG (x from the front axle, y left, z up) and inertias."""

    ms_kg: float
    xcg_m: float
    ycg_m: float
    zcg_m: float
    ixx_kgm2: float
    iyy_kgm2: float


def build_plant_params(vehicle: dict[str, Any], load_kg: float | None = None,
                       damper_deviation: float | Sequence[float] | np.ndarray | None = None,
                       friction_n: float | Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    """Flat float64 parameter array (index constants ``P_*``) of the plant.

    ``load_kg``: the plant's TOTAL mass (default: curb mass); the part above curb is added to
    the sprung mass at ``load.*`` and changes the CG, the inertias, the corner loads and the
    static strokes. ``damper_deviation``: force factor minus one per damper (scalar or 4;
    default ``damper.deviation``). ``friction_n``: dry friction per damper at the piston
    (scalar or 4; default ``damper.friction_n``).
    """
    c = curb(vehicle)
    m_tot = _total_mass(vehicle, c["m"], load_kg)
    inertia0 = (number(vehicle, "mass.roll_inertia_kgm2"), number(vehicle, "mass.pitch_inertia_kgm2"),
                number(vehicle, "geometry.sprung_cg_height_m"))
    load = _load(vehicle, m_tot - c["m"])
    springs = _springs(vehicle)
    damper = _damper(vehicle, damper_deviation, friction_n)
    ft_static, stroke0 = _static_load(c, load, springs)
    body = _loaded_body(c, inertia0, load)
    return _pack(m_tot, c, body, springs, damper, ft_static, stroke0)


def total_mass_range_kg(vehicle: dict[str, Any]) -> tuple[float, float]:
    """The total masses the plant accepts: the vehicle file's curb mass .. ``load.max_total_mass_kg``."""
    return number(vehicle, "geometry.curb_mass_kg"), number(vehicle, "load.max_total_mass_kg")


def _total_mass(vehicle: dict[str, Any], m_curb: float, load_kg: float | None) -> float:
    """The plant's total mass: ``load_kg`` checked against curb and ``load.max_total_mass_kg``."""
    m_max = total_mass_range_kg(vehicle)[1]
    m_tot = m_curb if load_kg is None else float(load_kg)
    if not (math.isfinite(m_tot) and m_curb <= m_tot <= m_max):
        raise ValueError(f"load_kg must be between the curb mass {m_curb} and "
                         f"load.max_total_mass_kg {m_max}, got {load_kg!r}")
    return m_tot


def _load(vehicle: dict[str, Any], m_load: float) -> _Load:
    return _Load(m_load, number(vehicle, "load.x_behind_front_axle_m", lo=None),
                 number(vehicle, "load.y_left_m", lo=None), number(vehicle, "load.z_m", lo=0.0, lo_open=False),
                 number(vehicle, "load.radius_of_gyration_x_m", lo=0.0, lo_open=False),
                 number(vehicle, "load.radius_of_gyration_y_m", lo=0.0, lo_open=False))


def _springs(vehicle: dict[str, Any]) -> _Springs:
    ks = axle(vehicle, "wheel_rate_npm")
    r = axle(vehicle, "installation_ratio")
    if np.any(r > 1.5):
        raise ValueError("vehicle: key 'suspension.*.installation_ratio' must be <= 1.5")
    karb = np.array(arb_rates(vehicle))
    kt = np.full(4, number(vehicle, "tyre.radial_stiffness_npm"))
    ct = np.full(4, number(vehicle, "tyre.radial_damping_nspm", lo=0.0, lo_open=False))
    return _Springs(ks, r, karb, kt, ct)


def _damper(vehicle: dict[str, Any], damper_deviation: float | Sequence[float] | np.ndarray | None,
            friction_n: float | Sequence[float] | np.ndarray | None) -> _Damper:
    """Damper parameters; ``damper_deviation`` and ``friction_n`` override the vehicle file's."""
    veps = number(vehicle, "damper.friction_v_eps_mps")
    bump = [number(vehicle, f"bump_stop.{key}") for key in BUMP_STOP_KEYS]
    tvalve = number(vehicle, "damper.valve_lag_s")
    if damper_deviation is None:
        dev_node = vehicle.get("damper", {}).get("deviation")
        if dev_node is None:
            raise ValueError("vehicle: missing key 'damper.deviation'")
        dev = per_corner(dev_node, "vehicle: key 'damper.deviation'", -1.0, True)
    else:
        dev = per_corner(damper_deviation, "damper_deviation", -1.0, True)
    if friction_n is None:
        fc = np.full(4, number(vehicle, "damper.friction_n", lo=0.0, lo_open=False))
    else:
        fc = per_corner(friction_n, "friction_n", 0.0, False)
    return _Damper(veps, bump, tvalve, 1.0 + dev, fc)


def _static_load(c: dict[str, Any], load: _Load, springs: _Springs) -> tuple[np.ndarray, np.ndarray]:
    """Static tyre loads (N) and strokes (m) with the added load: a solve of the linear model
    in curb-CG coordinates. Raises when the load lifts a wheel."""
    x_fwd0 = c["a_s"] - c["x_behind"]
    K, D = _stiffness(x_fwd0, c["y_left"], springs.ks, springs.karb, springs.kt)
    w = load.m_kg * GRAVITY_MPS2
    F = np.zeros(7)
    F[:3] = (-w, -w * load.y_left_m, w * (c["a_s"] - load.x_behind_m))
    dq = np.linalg.solve(K, F)
    ft_static = c["ft_static"] - springs.kt * dq[3:]
    if np.any(ft_static <= 0.0):
        raise ValueError("load: key 'load.x_behind_front_axle_m'/'load.y_left_m' lifts a wheel at rest")
    return ft_static, springs.r * (D @ dq)


def _loaded_body(c: dict[str, Any], inertia0: tuple[float, float, float], load: _Load) -> _Body:
    """Sprung mass, CG and inertias with the load (parallel axes from the curb body's)."""
    ixx0, iyy0, h_s = inertia0
    m_load, xl, yl, zl = load.m_kg, load.x_behind_m, load.y_left_m, load.z_m
    ms0 = c["ms"]
    ms = ms0 + m_load
    xcg = (ms0 * c["a_s"] + m_load * xl) / ms
    ycg = (m_load * yl) / ms
    zcg = (ms0 * h_s + m_load * zl) / ms
    ixx = ixx0 + ms0 * (ycg**2 + (h_s - zcg) ** 2) + m_load * ((yl - ycg) ** 2 + (zl - zcg) ** 2 + load.kx_m**2)
    iyy = (iyy0 + ms0 * ((c["a_s"] - xcg) ** 2 + (h_s - zcg) ** 2)
           + m_load * ((xl - xcg) ** 2 + (zl - zcg) ** 2 + load.ky_m**2))
    return _Body(ms, xcg, ycg, zcg, ixx, iyy)


def _pack(m_tot: float, c: dict[str, Any], body: _Body, springs: _Springs, damper: _Damper,
          ft_static: np.ndarray, stroke0: np.ndarray) -> np.ndarray:
    """The flat parameter array the kernels index with ``P_*``."""
    p = np.zeros(N_P)
    p[P_MS] = body.ms_kg
    p[P_IXX] = body.ixx_kgm2
    p[P_IYY] = body.iyy_kgm2
    p[P_VEPS] = damper.veps_mps
    p[P_TVALVE] = damper.tvalve_s
    p[P_MTOTAL] = m_tot
    p[P_X:P_X + 4] = body.xcg_m - c["x_behind"]
    p[P_Y:P_Y + 4] = c["y_left"] - body.ycg_m
    p[P_MW:P_MW + 4] = c["mw"]
    p[P_KS:P_KS + 4] = springs.ks
    p[P_KARB:P_KARB + 4] = springs.karb
    p[P_KT:P_KT + 4] = springs.kt
    p[P_CT:P_CT + 4] = springs.ct
    p[P_R:P_R + 4] = springs.r
    p[P_GAIN:P_GAIN + 4] = damper.gain
    p[P_FC:P_FC + 4] = damper.fc_n
    p[P_FT_STATIC:P_FT_STATIC + 4] = ft_static
    p[P_STROKE0:P_STROKE0 + 4] = stroke0
    p[P_BS_JOUNCE_CLEAR:P_BS_REBOUND_K3 + 1] = damper.bump
    return p


#: vehicle.yaml keys of the bump stops, in the order of P_BS_JOUNCE_CLEAR .. P_BS_REBOUND_K3.
BUMP_STOP_KEYS = ("jounce_clearance_m", "jounce_k1_npm", "jounce_k3_npm3",
                  "rebound_clearance_m", "rebound_k1_npm", "rebound_k3_npm3")


def bump_room(p: np.ndarray) -> np.ndarray:
    """(2, 4) travel from the static position at this load to the stops (m, both > 0 when free).

    Row 0: compression to jounce-bumper contact; row 1: extension to rebound-stop contact. Travel
    is the damper stroke about the static ride height (``y[Y_STROKE] - p[P_STROKE0]``); a stop
    touches when travel < -room[0] or travel > room[1].
    """
    s0 = p[P_STROKE0:P_STROKE0 + 4]
    return np.stack([p[P_BS_JOUNCE_CLEAR] + s0, p[P_BS_REBOUND_CLEAR] - s0])


def make_state(step: float = 0.0) -> np.ndarray:
    """Zero state (static equilibrium at rest) with all valves at ``step``."""
    x = np.zeros(N_X)
    x[X_VALVE:X_VALVE + 4] = step
    return x


def make_output() -> np.ndarray:
    """Output array for ``plant_step`` (N_Y outputs followed by kernel scratch)."""
    return np.zeros(N_Y_BUF)


def make_input(step: float = 0.0) -> np.ndarray:
    """Input array u (4, 2): stepper steps ``step``, no active force."""
    u = np.zeros((4, 2))
    u[:, U_STEP] = step
    return u


# ------------------------------------------------------------------ kernels


@inline_kernel
def _road(road: np.ndarray, t_s: float, rd: np.ndarray) -> None:
    """Road height and its time derivative under the four wheels at ``t_s`` into rd[0:4], rd[4:8]."""
    for i in range(4):
        zr, vr = road_at_wheel(road, i, t_s)
        rd[i] = zr
        rd[4 + i] = vr


@inline_kernel
def _deriv(x: np.ndarray, u: np.ndarray, p: np.ndarray, rd: np.ndarray, dx: np.ndarray, y: np.ndarray,
           fill: bool) -> None:
    """State derivative dx of x under the road ``rd`` (``_road``); with ``fill`` also the outputs y[:N_Y]."""
    z = x[X_Z]
    ph = x[X_ROLL]
    th = x[X_PITCH]
    vz = x[X_VZ]
    vph = x[X_VROLL]
    vth = x[X_VPITCH]
    inv_veps = 1.0 / p[P_VEPS]
    inv_t = 1.0 / p[P_TVALVE]
    d0 = z + p[P_Y] * ph - p[P_X] * th - x[X_ZW]
    d1 = z + p[P_Y + 1] * ph - p[P_X + 1] * th - x[X_ZW + 1]
    d2 = z + p[P_Y + 2] * ph - p[P_X + 2] * th - x[X_ZW + 2]
    d3 = z + p[P_Y + 3] * ph - p[P_X + 3] * th - x[X_ZW + 3]
    fz = 0.0
    mx = 0.0
    my = 0.0
    for i in range(4):
        xi = p[P_X + i]
        yi = p[P_Y + i]
        zw = x[X_ZW + i]
        vw = x[X_VZW + i]
        if i == 0:
            d, dj = d0, d1
        elif i == 1:
            d, dj = d1, d0
        elif i == 2:
            d, dj = d2, d3
        else:
            d, dj = d3, d2
        vb = vz + yi * vph - xi * vth
        r = p[P_R + i]
        v = r * (vb - vw)
        g = p[P_GAIN + i]
        if (int(p[P_SEMI_IDEAL]) >> i) & 1:  # offline bound: the wanted force, inside this damper's envelope
            fd = g * ideal_semi_active_force(u[i, U_ACTIVE_N] / (r * g), v) + p[P_FC + i] * _tanh(v * inv_veps)
            f_act = 0.0
        else:
            fd = g * phi(x[X_VALVE + i], v) + p[P_FC + i] * _tanh(v * inv_veps)
            f_act = u[i, U_ACTIVE_N]
        stroke = r * d + p[P_STROKE0 + i]
        fs = p[P_KS + i] * d + p[P_KARB + i] * (d - dj) + r * (fd + bump_stop_force(stroke, p)) + f_act
        zr = rd[i]
        fst = p[P_FT_STATIC + i]
        ft = fst + p[P_KT + i] * (zr - zw) + p[P_CT + i] * (rd[4 + i] - vw)
        if ft < 0.0:
            ft = 0.0
        fz -= fs
        mx -= yi * fs
        my += xi * fs
        dx[X_ZW + i] = vw
        dx[X_VZW + i] = (fs + ft - fst) / p[P_MW + i]
        target = min(max(u[i, U_STEP], 0.0), float(STEP_MAX))
        dx[X_VALVE + i] = (target - x[X_VALVE + i]) * inv_t
        if fill:
            y[Y_VEL + i] = vb
            y[Y_STROKE + i] = stroke
            y[Y_PISTON_V + i] = v
            y[Y_FTYRE_DYN + i] = ft - fst
            y[Y_FTYRE_STATIC + i] = fst
            y[Y_FDAMPER + i] = fd
            y[Y_ROAD + i] = zr
    az = fz / p[P_MS]
    aph = mx / p[P_IXX]
    ath = my / p[P_IYY]
    dx[X_Z] = vz
    dx[X_ROLL] = vph
    dx[X_PITCH] = vth
    dx[X_VZ] = az
    dx[X_VROLL] = aph
    dx[X_VPITCH] = ath
    if fill:
        y[Y_AZ] = az
        y[Y_AROLL] = aph
        y[Y_APITCH] = ath
        for i in range(4):
            y[Y_ACC + i] = az + p[P_Y + i] * aph - p[P_X + i] * ath


@njit(cache=True, error_model="numpy")
def plant_deriv(t_s: float, u: np.ndarray, params: tuple[np.ndarray, np.ndarray], x: np.ndarray,
                dx: np.ndarray) -> None:
    """State derivative dx (N_X) at (t_s, x, u); for linearisation and tests. ``params`` = (p, road)."""
    p, road = params
    rd = np.empty(8)
    _road(road, t_s, rd)
    _deriv(x, u, p, rd, dx, dx, False)


@inline_kernel
def _fill(t_s: float, x: np.ndarray, u: np.ndarray, p: np.ndarray, road: np.ndarray, y: np.ndarray,
          have_road: bool) -> None:
    """Outputs y[:N_Y] at (t_s, x, u); the derivative goes to the cache for the next step's k1."""
    rd = y[_S_ROAD:_S_ROAD + 8]
    if not have_road:
        _road(road, t_s, rd)
    _deriv(x, u, p, rd, y[_C_DX:_C_DX + N_X], y, True)
    y[_C_VALID] = 1.0
    y[_C_T] = t_s
    y[_C_P] = float(p.ctypes.data)
    y[_C_ROAD] = float(road.ctypes.data)
    for i in range(4):
        y[_C_UA + i] = u[i, U_ACTIVE_N]
    for n in range(N_X):
        y[_C_X + n] = x[n]


@inline_kernel
def _cached_k1(t_s: float, x: np.ndarray, u: np.ndarray, p: np.ndarray, road: np.ndarray, y: np.ndarray,
               k1: np.ndarray) -> bool:
    """k1 from the last fill when it saw this x, p, road, active force and instant; else False.

    The valve rows depend on the stepper position u[:, U_STEP], which may have moved since,
    and are recomputed; nothing else in the derivative depends on it.
    """
    if y[_C_VALID] != 1.0 or abs(t_s - y[_C_T]) > _T_SAME_S:
        return False
    if y[_C_P] != float(p.ctypes.data) or y[_C_ROAD] != float(road.ctypes.data):
        return False
    for i in range(4):
        if u[i, U_ACTIVE_N] != y[_C_UA + i]:
            return False
    for n in range(N_X):
        if x[n] != y[_C_X + n]:
            return False
    for n in range(N_X):
        k1[n] = y[_C_DX + n]
    inv_t = 1.0 / p[P_TVALVE]
    for i in range(4):
        target = min(max(u[i, U_STEP], 0.0), float(STEP_MAX))
        k1[X_VALVE + i] = (target - x[X_VALVE + i]) * inv_t
    return True


@kernel
def plant_outputs(t_s: float, u: np.ndarray, params: tuple[np.ndarray, np.ndarray], x: np.ndarray,
                  y: np.ndarray) -> None:
    """Outputs y[:N_Y] at (t_s, x, u) without advancing (y must have N_Y_BUF entries).

    ``params`` = (``p`` the plant parameters, ``road`` the road profile).
    """
    p, road = params
    _fill(t_s, x, u, p, road, y, False)


@kernel
def plant_step(t_s: float, dt_s: float, u: np.ndarray, params: tuple[np.ndarray, np.ndarray], x: np.ndarray,
               y: np.ndarray) -> None:
    """Advance the state x in place from t_s to t_s + dt_s (classic RK4, inputs u held); fill y at the end.

    ``params`` = (``p`` the plant parameters, ``road`` the road profile). ``y`` must have
    N_Y_BUF entries; y[:N_Y] are the outputs at the new state, the rest is scratch. No allocation.
    The outputs need the derivative at the new state; it is kept in the scratch and is the next
    step's k1 when that step starts from the same state, instant, p, road and active force (the
    common case: four derivative evaluations a step, not five). A caller that changes p or road
    in place between steps must call ``plant_outputs`` again.
    """
    p, road = params
    s = _S_K
    k1 = y[s:s + N_X]
    k2 = y[s + N_X:s + 2 * N_X]
    k3 = y[s + 2 * N_X:s + 3 * N_X]
    k4 = y[s + 3 * N_X:s + 4 * N_X]
    xs = y[s + 4 * N_X:s + 5 * N_X]
    rd = y[_S_ROAD:_S_ROAD + 8]
    h2 = 0.5 * dt_s
    if not _cached_k1(t_s, x, u, p, road, y, k1):
        _road(road, t_s, rd)
        _deriv(x, u, p, rd, k1, y, False)
    y[_C_VALID] = 0.0
    for n in range(N_X):
        xs[n] = x[n] + h2 * k1[n]
    _road(road, t_s + h2, rd)
    _deriv(xs, u, p, rd, k2, y, False)
    for n in range(N_X):
        xs[n] = x[n] + h2 * k2[n]
    _deriv(xs, u, p, rd, k3, y, False)
    for n in range(N_X):
        xs[n] = x[n] + dt_s * k3[n]
    _road(road, t_s + dt_s, rd)
    _deriv(xs, u, p, rd, k4, y, False)
    c = dt_s / 6.0
    for n in range(N_X):
        x[n] += c * (k1[n] + 2.0 * k2[n] + 2.0 * k3[n] + k4[n])
    for i in range(4):
        # A valve settling on step 0 decays towards 0 for ever and reaches subnormal numbers after
        # a few seconds, where every operation on it is ~100x slower; below the smallest normal
        # double it is 0 (the forces are the same to the bit: they add it to numbers >= 1e-3 N).
        if abs(x[X_VALVE + i]) < _SMALLEST_NORMAL:
            x[X_VALVE + i] = 0.0
    _fill(t_s + dt_s, x, u, p, road, y, True)


@kernel
def plant_energy(x: np.ndarray, p: np.ndarray) -> float:
    """Mechanical energy (J) about the static equilibrium (exact while all tyres touch and no
    bump stop is touched)."""
    e = 0.5 * (p[P_MS] * x[X_VZ] ** 2 + p[P_IXX] * x[X_VROLL] ** 2 + p[P_IYY] * x[X_VPITCH] ** 2)
    d0 = 0.0
    for i in range(4):
        d = x[X_Z] + p[P_Y + i] * x[X_ROLL] - p[P_X + i] * x[X_PITCH] - x[X_ZW + i]
        e += 0.5 * (p[P_MW + i] * x[X_VZW + i] ** 2 + p[P_KS + i] * d * d
                    + p[P_KT + i] * x[X_ZW + i] ** 2)
        if i % 2 == 0:
            d0 = d
        else:
            e += 0.5 * p[P_KARB + i] * (d0 - d) ** 2
    return e
