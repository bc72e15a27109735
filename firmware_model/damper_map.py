"""Table 2 of the paper and the 9-step damper map built from it.

The paper's Table 2 gives damper force against piston speed for the five valve
levels A (softest) .. E (hardest), in kgf, rebound (R, speed > 0) and compression
(C, speed < 0). The stepper has nine positions: steps 0, 2, 4, 6, 8 are the levels
A, B, C, D, E; odd steps lie halfway between their neighbours.

Between table speeds the force is interpolated linearly, through (0, 0) at zero
speed; past +-1 m/s it is extrapolated along the last segment.

Sign convention: force > 0 in rebound (extension, piston speed > 0). Units: SI
(m/s, N) everywhere except ``TABLE2_KGF``, which is the paper's table as printed.
"""

import numpy as np
from numba import njit

from .kernel import inline_kernel, kernel

KGF_TO_N = 9.80665  # N per kgf

# Piston speed (m/s) and force (kgf) for levels A..E, exactly as printed in Table 2.
TABLE2_SPEED_MPS = np.array(
    [1.0, 0.5, 0.2, 0.1, 0.08, 0.05, 0.03, 0.02, 0.01,
     -0.01, -0.02, -0.03, -0.05, -0.08, -0.1, -0.2, -0.5, -1.0]
)
TABLE2_KGF = np.array(
    [
        [188.5, 197.0, 229.7, 297.2, 316.7],
        [112.3, 115.9, 131.3, 164.6, 174.7],
        [67.3, 69.6, 81.0, 102.9, 110.0],
        [42.4, 43.1, 48.7, 82.2, 89.2],
        [37.4, 37.7, 41.1, 76.9, 84.7],
        [28.2, 28.3, 29.4, 54.1, 75.9],
        [18.7, 18.6, 18.8, 28.8, 58.3],
        [10.5, 10.7, 10.7, 16.1, 34.7],
        [4.2, 4.3, 4.1, 5.9, 15.0],
        [-3.1, -2.7, -2.9, -5.4, -12.4],
        [-4.1, -3.8, -4.3, -11.4, -16.6],
        [-5.3, -5.0, -5.8, -15.6, -19.0],
        [-8.6, -8.2, -10.2, -20.2, -22.7],
        [-15.1, -14.8, -17.7, -25.3, -27.5],
        [-19.5, -19.2, -21.5, -28.8, -31.0],
        [-35.1, -34.6, -36.3, -44.3, -46.4],
        [-71.5, -71.7, -74.9, -85.7, -89.9],
        [-152.0, -151.0, -157.9, -180.7, -187.9],
    ]
)
LEVELS = "ABCDE"
N_STEPS = 9  # stepper positions 0 (softest, A) .. 8 (hardest, E)
STEP_MIN = 0
STEP_MAX = N_STEPS - 1


def _build_map() -> tuple[np.ndarray, np.ndarray]:
    """Speeds ascending with (0, 0) inserted, and a (9, n) force table in N."""
    order = np.argsort(TABLE2_SPEED_MPS)
    speed = np.concatenate((TABLE2_SPEED_MPS[order][:9], [0.0], TABLE2_SPEED_MPS[order][9:]))
    levels_n = TABLE2_KGF[order] * KGF_TO_N  # (18, 5)
    levels_n = np.concatenate((levels_n[:9], np.zeros((1, 5)), levels_n[9:]))
    force = np.empty((N_STEPS, speed.size))
    for step in range(N_STEPS):
        lo, hi = step // 2, (step + 1) // 2
        force[step] = 0.5 * (levels_n[:, lo] + levels_n[:, hi])
    return speed, force


MAP_SPEED_MPS, MAP_FORCE_N = _build_map()

# Every breakpoint of the map is a multiple of 0.01 m/s, so the map is also piecewise linear on a
# uniform 0.01 m/s grid: the cell of a speed is one multiplication, and each cell keeps its forces and
# slopes (the plant evaluates the map four times per derivative, the controller nine steps a corner).
UNIFORM_DV_MPS = 0.01
UNIFORM_V0_MPS = float(MAP_SPEED_MPS[0])


def _uniform_table() -> tuple[np.ndarray, np.ndarray]:
    """Forces (n_cells + 1, 9) at the uniform grid speeds and slopes (n_cells, 9) per cell, N."""
    n_cells = round((MAP_SPEED_MPS[-1] - MAP_SPEED_MPS[0]) / UNIFORM_DV_MPS)
    grid = UNIFORM_V0_MPS + UNIFORM_DV_MPS * np.arange(n_cells + 1)
    force = np.empty((n_cells + 1, N_STEPS))
    for step in range(N_STEPS):
        force[:, step] = np.interp(grid, MAP_SPEED_MPS, MAP_FORCE_N[step])
    return force, np.diff(force, axis=0)


UNIFORM_FORCE_N, UNIFORM_SLOPE_N = _uniform_table()
_N_CELLS = UNIFORM_SLOPE_N.shape[0]
_INV_DV = 1.0 / UNIFORM_DV_MPS


@inline_kernel
def _cell(v_mps: float) -> tuple[int, float]:
    """Cell c and weight w so that force = F[c] + w S[c] (w leaves 0..1 past +-1 m/s: extrapolation)."""
    q = (v_mps - UNIFORM_V0_MPS) * _INV_DV
    if q <= 0.0:
        c = 0
    elif q >= _N_CELLS - 1:
        c = _N_CELLS - 1
    else:
        c = int(q)
    return c, q - c


@kernel
def phi(step: float, v_mps: float) -> float:
    """Damper force (N) at piston speed ``v_mps`` for a (possibly fractional) step 0..8."""
    s = min(max(step, 0.0), float(STEP_MAX))
    k = min(int(s), STEP_MAX - 1)
    a = s - k
    c, w = _cell(v_mps)
    f = UNIFORM_FORCE_N
    d = UNIFORM_SLOPE_N
    lo = f[c, k] + w * d[c, k]
    hi = f[c, k + 1] + w * d[c, k + 1]
    return lo + a * (hi - lo)


@kernel
def phi_all(v_mps: float, out_n: np.ndarray) -> None:
    """Forces (N) of all nine steps at piston speed ``v_mps`` into ``out_n`` (9,)."""
    c, w = _cell(v_mps)
    f = UNIFORM_FORCE_N
    d = UNIFORM_SLOPE_N
    for k in range(N_STEPS):
        out_n[k] = f[c, k] + w * d[c, k]


@kernel
def nearest_step(forces_n: np.ndarray, target_n: float) -> int:
    """Step whose force in ``forces_n`` is nearest ``target_n``; ties go to the softer step."""
    best = 0
    best_err = abs(forces_n[0] - target_n)
    for k in range(1, N_STEPS):
        err = abs(forces_n[k] - target_n)
        if err < best_err:
            best = k
            best_err = err
    return best


@njit(cache=True)
def phi_inv(target_n: float, v_mps: float) -> int:
    """Step 0..8 whose Table 2 force at ``v_mps`` is nearest ``target_n`` (ties: softer)."""
    forces = np.empty(N_STEPS)
    phi_all(v_mps, forces)
    return nearest_step(forces, target_n)


@kernel
def force_range(forces_n: np.ndarray) -> tuple[float, float]:
    """Smallest and largest force magnitude, signed, among the nine steps (softest, hardest).

    Columns are not monotonic at low speed (R 0.01 m/s: B > C), so the bounds are
    searched over all steps rather than read off steps 0 and 8.
    """
    lo = forces_n[0]
    hi = forces_n[0]
    for k in range(1, N_STEPS):
        if abs(forces_n[k]) < abs(lo):
            lo = forces_n[k]
        if abs(forces_n[k]) > abs(hi):
            hi = forces_n[k]
    return lo, hi
