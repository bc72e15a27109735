"""Clipped-optimal control: an LQR on the nominal full-vehicle ride model (offline design, numpy only).

The classic semi-active benchmark (Tseng & Hedrick, "Optimal semi-active suspensions for
automotive vehicles: the 1/4 car model", ASME WAM 1990; the full car: Hrovat, "Survey of advanced
suspension developments and related optimal control applications", Automatica 33, 1997): the
optimal active force of a linear ride model is asked of the damper, which gives what it can at the
present piston speed (``controller.clip_semi_active``: the softest force where the optimum would
push, else the optimum clamped to the Table 2 envelope).

Model (linear, nominal curb car, the plant's equations without friction, tyre damping, bump stops
or lift-off; docs/plant.md). State, 15 entries, all measurable or estimable from the eight sensors:

    x = [d_0..d_3, t_0..t_3, z_dot, phi_dot, theta_dot, w_0..w_3]

- ``d_i``: suspension deflection at the wheel (m, extension +; damper stroke / ratio),
- ``t_i``: tyre deflection ``z_w,i - z_r,i`` (m, + when the tyre is unloaded),
- ``z_dot``, ``phi_dot``, ``theta_dot``: body heave (m/s), roll (rad/s, left up +) and pitch rate
  (rad/s, nose down +),
- ``w_i``: wheel vertical velocities (m/s).

Inputs ``f_i``: the wheel-side damper forces in the controller's convention (+ in rebound, pulling
the body down). Disturbance: the road velocity under each wheel, white noise (the ISO 8608 road's
displacement PSD falls as n^-2), which makes the H2 optimum the LQR and the gain independent of the
road's roughness. Suspension force ``F_i = k_i d_i + k_arb,i (d_i - d_j) + f_i`` (j: the same
axle's other corner), body ``M_b [z_ddot, phi_ddot, theta_ddot] = -D_b^T F``, wheel
``m_w,i w_dot_i = F_i - k_t,i t_i``, ``d_dot = D_b v_b - w``, ``t_dot = w - z_r_dot``, with
``D_b`` rows ``(1, y_i, -x_i)`` (corner positions about the sprung CG).

Cost (every term an acceleration squared, the weights dimensionless):

    J = E[ a_z^2 + (0.63 a_roll)^2 + (0.40 a_pitch)^2                  (ISO 2631-1 seated factors, as a_v)
           + w_tyre sum_i (k_t,i t_i / m_i)^2 + w_travel sum_i (k_i d_i / m_i)^2
           + w_force sum_i ((f_i - c_ref d_dot_i) / m_i)^2 ]

with ``m_i`` the corner's sprung mass. ``c_ref`` (N s/m at the wheel, 0 by default) makes the force
term penalise the departure from a linear reference damper instead of the force itself. The
resulting feedback is ``f = -G x`` with G (4, 15).

The Riccati equation is solved from the Hamiltonian's stable invariant subspace (numpy ``eig``) in
scaled coordinates and refined by Newton-Kleinman steps (Lyapunov equations by Kronecker products,
225 unknowns): no scipy in the firmware model.
"""

from __future__ import annotations

import numpy as np

N_CORNERS = 4
N_X = 15  # d (4), t (4), body velocities (3), wheel velocities (4)
X_D = 0
X_T = 4
X_VB = 8
X_VW = 11
ROLL_FACTOR = 0.63  # ISO 2631-1 seated rotational factors (m/rad), as in a_v
PITCH_FACTOR = 0.40
# Typical magnitudes of the state and the force on a rough road: the scaling of the Riccati solve.
_X_SCALE = np.array([0.01] * 4 + [0.01, 0.005, 0.005] + [0.1, 0.05, 0.05] + [0.3] * 4)  # the reduced state
_U_SCALE = 1000.0


class RideModel:
    """The linear ride model ``x_dot = A x + B f + E z_r_dot`` and its comfort outputs."""

    def __init__(self, a: np.ndarray, b: np.ndarray, e: np.ndarray, c_acc: np.ndarray, d_acc: np.ndarray,
                 k_susp: np.ndarray, mass_kg: np.ndarray, tyre_npm: np.ndarray, deflection_rate: np.ndarray,
                 reduce: np.ndarray, expand: np.ndarray) -> None:
        self.a = a  # (15, 15)
        self.b = b  # (15, 4)
        self.e = e  # (15, 4) road velocity input
        self.c_acc = c_acc  # (3, 15) body accelerations (heave m/s^2, roll and pitch rad/s^2) from x ...
        self.d_acc = d_acc  # (3, 4) ... and from f
        self.k_susp = k_susp  # (4, 4) suspension stiffness at the wheels (springs and anti-roll bars)
        self.mass_kg = mass_kg  # (4,) corner sprung masses
        self.tyre_npm = tyre_npm  # (4,)
        self.deflection_rate = deflection_rate  # (4, 15): d_dot from x
        self.reduce = reduce  # (14, 15): the reduced state (warp of the body's height above the road dropped)
        self.expand = expand  # (15, 14): x from the reduced state


class Design:
    """An LQR design: the gain, the Riccati solution and the cost matrices it solves for."""

    def __init__(self, gain: np.ndarray, gain_w: np.ndarray, gain_reduced: np.ndarray, p: np.ndarray,
                 a: np.ndarray, b: np.ndarray, q: np.ndarray, n: np.ndarray, r: np.ndarray, residual: float) -> None:
        self.gain = gain  # (4, 15): f = -gain @ x - gain_w @ xi (total wheel-side force, c_ref part included)
        self.gain_w = gain_w  # (4, 8): on the comfort weighting's filter states xi (zeros without weighting)
        self.gain_reduced = gain_reduced  # (4, nz): the same on the design state z (reduced x, then xi)
        # below all on the design state z (14, or 22 with the weighting), with the c_ref damper:
        self.p = p  # (nz, nz) Riccati solution
        self.a = a
        self.b = b  # (nz, 4)
        self.q = q
        self.n = n  # (nz, 4) cross weight
        self.r = r  # (4, 4)
        self.residual = residual  # relative Riccati residual (scaled coordinates)


def ride_model(mass_kg: np.ndarray, x_fwd_m: np.ndarray, y_left_m: np.ndarray, wheel_rate_npm: np.ndarray,
               arb_rate_npm: np.ndarray, unsprung_kg: np.ndarray, tyre_rate_npm: np.ndarray,
               roll_inertia_kgm2: float, pitch_inertia_kgm2: float) -> RideModel:
    """The linear 7-DOF ride model of the nominal car in the state of this module (per-corner arrays FL FR RL RR).

    ``arb_rate_npm``: anti-roll bar rate at the wheel on the deflection difference of the axle's two
    corners (the plant's ``P_KARB``).
    """
    m = np.asarray(mass_kg, dtype=float)
    kt = np.asarray(tyre_rate_npm, dtype=float)
    mw = np.asarray(unsprung_kg, dtype=float)
    ks = np.asarray(wheel_rate_npm, dtype=float)
    karb = np.asarray(arb_rate_npm, dtype=float)
    db = np.column_stack((np.ones(N_CORNERS), np.asarray(y_left_m, dtype=float), -np.asarray(x_fwd_m, dtype=float)))
    k_susp = np.diag(ks + karb)
    for i, j in ((0, 1), (1, 0), (2, 3), (3, 2)):
        k_susp[i, j] -= karb[i]
    inv_mb = np.diag(1.0 / np.array([m.sum(), roll_inertia_kgm2, pitch_inertia_kgm2]))
    a = np.zeros((N_X, N_X))
    b = np.zeros((N_X, N_CORNERS))
    e = np.zeros((N_X, N_CORNERS))
    vb = slice(X_VB, X_VB + 3)
    vw = slice(X_VW, X_VW + 4)
    d = slice(X_D, X_D + 4)
    t = slice(X_T, X_T + 4)
    a[d, vb] = db
    a[d, vw] = -np.eye(N_CORNERS)
    a[t, vw] = np.eye(N_CORNERS)
    e[t] = -np.eye(N_CORNERS)
    a[vb, d] = -inv_mb @ db.T @ k_susp
    b[vb] = -inv_mb @ db.T
    a[vw, d] = k_susp / mw[:, None]
    a[vw, t] = -np.diag(kt / mw)
    b[vw] = np.diag(1.0 / mw)
    rate = np.zeros((N_CORNERS, N_X))
    rate[:, vb] = db
    rate[:, vw] = -np.eye(N_CORNERS)
    # The body's height above the road at the corners, d + t = D_b q_b - z_r, has a warp component
    # (what no rigid body motion makes) that only the road's warp moves: an uncontrollable integrator
    # (eigenvalue 0), so the Riccati equation is solved on the 14 states (d, h, v_b, w), h = pinv(D_b)(d + t)
    # the body's heave/roll/pitch above the road plane fitted under the wheels, t = D_b h - d.
    expand = np.zeros((N_X, N_X - 1))
    expand[d, :4] = np.eye(N_CORNERS)
    expand[t, :4] = -np.eye(N_CORNERS)
    expand[t, 4:7] = db
    expand[X_VB:, 7:] = np.eye(N_X - X_VB)
    reduce = np.zeros((N_X - 1, N_X))
    fit = np.linalg.pinv(db)
    reduce[:4, d] = np.eye(N_CORNERS)
    reduce[4:7, d] = fit
    reduce[4:7, t] = fit
    reduce[7:, X_VB:] = np.eye(N_X - X_VB)
    return RideModel(a, b, e, a[vb].copy(), b[vb].copy(), k_susp, m, kt, rate, reduce, expand)


def _lyapunov(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    """X with a' X + X a + q = 0, a stable: in the eigenvector basis of a (a = V L V^-1) the equation is
    diagonal, X~_ij = -Q~_ij / (l_i + l_j) with Q~ = V' q V; the Kronecker form (n^2 unknowns) when a
    is too far from normal for that."""
    lam, v = np.linalg.eig(a)
    if np.linalg.cond(v) < 1e8:
        qt = v.T @ q @ v
        xt = -qt / (lam[:, None] + lam[None, :])
        v_inv = np.linalg.inv(v)
        x = np.real(v_inv.T @ xt @ v_inv)
    else:
        n = a.shape[0]
        eye = np.eye(n)
        big = np.kron(eye, a.T) + np.kron(a.T, eye)
        x = np.linalg.solve(big, -q.reshape(-1)).reshape(n, n)
    return 0.5 * (x + x.T)


def riccati_residual(a: np.ndarray, b: np.ndarray, q: np.ndarray, n: np.ndarray, r: np.ndarray,
                     p: np.ndarray) -> np.ndarray:
    """A'P + PA + Q - (PB + N) R^-1 (B'P + N')."""
    pbn = p @ b + n
    return a.T @ p + p @ a + q - pbn @ np.linalg.solve(r, pbn.T)


def solve_care(a: np.ndarray, b: np.ndarray, q: np.ndarray, n: np.ndarray, r: np.ndarray,
               newton_steps: int = 3) -> np.ndarray:
    """The stabilising solution P of the continuous algebraic Riccati equation with cross term N.

    Raises ValueError when the Hamiltonian has eigenvalues on the imaginary axis (no stabilising
    solution) or the result does not stabilise A - B R^-1 (B'P + N').
    """
    size = a.shape[0]
    r_inv_nt = np.linalg.solve(r, n.T)
    a_bar = a - b @ r_inv_nt
    q_bar = q - n @ r_inv_nt
    s = b @ np.linalg.solve(r, b.T)
    ham = np.block([[a_bar, -s], [-q_bar, -a_bar.T]])
    w, v = np.linalg.eig(ham)
    scale = max(float(np.max(np.abs(w))), 1.0)
    if np.min(np.abs(w.real)) < 1e-10 * scale:
        raise ValueError("lqr: the Hamiltonian has eigenvalues on the imaginary axis (no stabilising solution)")
    stable = v[:, w.real < 0.0]
    if stable.shape[1] != size:
        raise ValueError("lqr: the Hamiltonian's stable subspace has the wrong dimension")
    p = np.real(np.linalg.solve(stable[:size].T, stable[size:].T).T)
    p = 0.5 * (p + p.T)
    for _ in range(newton_steps):  # Newton-Kleinman: each step a Lyapunov equation of the closed loop
        g = np.linalg.solve(r, b.T @ p + n.T)
        ac = a - b @ g
        p = _lyapunov(ac, q - n @ g - g.T @ n.T + g.T @ r @ g)
    g = np.linalg.solve(r, b.T @ p + n.T)
    if np.max(np.linalg.eigvals(a - b @ g).real) >= 0.0:
        raise ValueError("lqr: the Riccati solution does not stabilise the closed loop")
    return p


def weighting_sections() -> np.ndarray:
    """The comfort weighting's second-order sections, one row each: b2, b1, b0, a1, a0 of
    ``(b2 s^2 + b1 s + b0) / (s^2 + a1 s + a0)``, then the channel (0 heave, 1 roll, 2 pitch).

    ISO 2631-1 (as ``affosmc.tools.metrics``' analogue sections): Wk on heave (a-v transition at
    12.5 Hz, Q 0.63, then the upward step 2.37 / 3.35 Hz, Q 0.91), We on roll and pitch (a-v
    transition at 1 Hz, Q 0.63). The band limits (0.4 Hz high-pass, 100 Hz low-pass) are left out:
    they change nothing in the body and wheel bands the law acts in. A section's input is the
    channel's acceleration, or the output of the section before it on the same channel.
    """
    rows = []
    for f_hz, ch in ((12.5, 0.0), (1.0, 1.0), (1.0, 2.0)):
        w = 2.0 * np.pi * f_hz
        rows.append([0.0, w, w * w, w / 0.63, w * w, ch])  # (1 + s/w) / (1 + s/(0.63 w) + s^2/w^2), times w^2
        if ch == 0.0:
            w5 = 2.0 * np.pi * 2.37
            w6 = 2.0 * np.pi * 3.35
            rows.append([1.0, w5 / 0.91, w5 * w5, w6 / 0.91, w6 * w6, 0.0])
    return np.array(rows)


N_W = 8  # weighting filter states: two a section, four sections


def weighting_filter() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State space (A_w (8, 8), B_w (8, 3), C_w (3, 8), D_w (3, 3)) of the three weighted channels.

    Each section in controllable canonical form, states (xi_1, xi_2) with xi_1' = xi_2,
    xi_2' = -a0 xi_1 - a1 xi_2 + u, y = (b0 - b2 a0) xi_1 + (b1 - b2 a1) xi_2 + b2 u; the heave's
    two sections in cascade. ``policy.lqr_forces`` runs the same realisation online.
    """
    secs = weighting_sections()
    a_w = np.zeros((N_W, N_W))
    b_w = np.zeros((N_W, 3))
    c_w = np.zeros((3, N_W))
    d_w = np.zeros((3, 3))
    # the input of each section as a row over (states, channel inputs): [c_in (8), d_in (3)]
    for i, (b2, b1, b0, a1, a0, ch_f) in enumerate(secs):
        ch = int(ch_f)
        o = 2 * i
        if ch == 0 and i == 1:  # second heave section: fed by the first one's output
            c_in, d_in = c_w[0].copy(), d_w[0].copy()
        else:
            c_in, d_in = np.zeros(N_W), np.eye(3)[ch]
        a_w[o, o + 1] = 1.0
        a_w[o + 1, o] = -a0
        a_w[o + 1, o + 1] = -a1
        a_w[o + 1] += c_in
        b_w[o + 1] += d_in
        out_c = np.zeros(N_W)
        out_c[o] = b0 - b2 * a0
        out_c[o + 1] = b1 - b2 * a1
        c_w[ch] = out_c + b2 * c_in
        d_w[ch] = b2 * d_in
    return a_w, b_w, c_w, d_w


def design(model: RideModel, w_tyre: float, w_travel: float, w_force: float, c_ref_nspm: float = 0.0,
           weighting: bool = False) -> Design:
    """The LQR gain of ``model`` for the weights of the module's cost (solved in scaled coordinates).

    ``weighting``: the comfort terms are the ISO 2631-1 weighted accelerations of a_v (Wk heave, We
    roll and pitch; ``weighting_filter``), the design state grows by the filter's eight states and
    the gain has columns for them (``Design.gain_w``); else the plain accelerations.
    """
    if not (w_force > 0.0 and w_tyre >= 0.0 and w_travel >= 0.0 and c_ref_nspm >= 0.0):
        raise ValueError("lqr: weights must be >= 0 and the force weight > 0")
    ex, rd = model.expand, model.reduce
    a_r, b_r, c_acc = rd @ model.a @ ex, rd @ model.b, model.c_acc @ ex
    nr = N_X - 1
    if weighting:
        a_w, b_w, c_w, d_w = weighting_filter()
        nz = nr + N_W
        a = np.zeros((nz, nz))
        a[:nr, :nr] = a_r
        a[nr:, :nr] = b_w @ c_acc
        a[nr:, nr:] = a_w
        b = np.vstack((b_r, b_w @ model.d_acc))
        c_c = np.hstack((d_w @ c_acc, c_w))
        d_c = d_w @ model.d_acc
        w_scale = np.array([1.0 / 6169.0, 1.0 / 78.5, 1.0 / 443.0, 1.0 / 21.0,
                            0.5 / 39.5, 0.5 / 6.3, 0.5 / 39.5, 0.5 / 6.3])  # ~ acceleration / a0, / sqrt(a0)
        scale = np.concatenate((_X_SCALE, w_scale))
    else:
        nz = nr
        a, b, c_c, d_c = a_r, b_r, c_acc, model.d_acc
        scale = _X_SCALE
    # f = c_ref d_dot + u: the model and the comfort outputs see the whole force, the force weight u
    c = np.zeros((N_CORNERS, nz))
    c[:, :nr] = c_ref_nspm * model.deflection_rate @ ex
    a = a + b @ c
    c_c = c_c + d_c @ c
    wa = np.diag([1.0, ROLL_FACTOR**2, PITCH_FACTOR**2])
    q = c_c.T @ wa @ c_c
    n = c_c.T @ wa @ d_c
    r = d_c.T @ wa @ d_c + w_force * np.diag(1.0 / model.mass_kg**2)
    c_t = np.zeros((N_CORNERS, nz))
    c_t[:, :nr] = np.diag(model.tyre_npm / model.mass_kg) @ np.eye(N_CORNERS, N_X, X_T) @ ex
    c_d = np.zeros((N_CORNERS, nz))
    c_d[:, :nr] = np.diag(model.k_susp.diagonal() / model.mass_kg) @ np.eye(N_CORNERS, N_X, X_D) @ ex
    q = q + w_tyre * c_t.T @ c_t + w_travel * c_d.T @ c_d
    t = np.diag(scale)
    t_inv = np.diag(1.0 / scale)
    su = _U_SCALE
    a_s = t_inv @ a @ t
    b_s = t_inv @ b * su
    q_s = t @ q @ t
    n_s = t @ n * su
    r_s = r * su * su
    p_s = solve_care(a_s, b_s, q_s, n_s, r_s)
    p = t_inv @ p_s @ t_inv
    res = riccati_residual(a_s, b_s, q_s, n_s, r_s, p_s)
    residual = float(np.max(np.abs(res)) / max(float(np.max(np.abs(q_s))), 1e-300))
    g_u = np.linalg.solve(r, b.T @ p + n.T)  # u = -g_u z
    gain = g_u - c  # f = c z + u = -(g_u - c) z
    gain_w = gain[:, nr:] if weighting else np.zeros((N_CORNERS, N_W))
    return Design(gain[:, :nr] @ rd, gain_w, gain, p, a, b, q, n, r, residual)


def closed_loop_cost(a: np.ndarray, b: np.ndarray, e: np.ndarray, q: np.ndarray, n: np.ndarray, r: np.ndarray,
                     gain: np.ndarray) -> float:
    """E[cost] per unit road-velocity intensity of the linear loop u = -gain x (inf if unstable)."""
    ac = a - b @ gain
    if np.max(np.linalg.eigvals(ac).real) >= 0.0:
        return float("inf")
    x = _lyapunov(ac.T, e @ e.T)  # steady covariance: Ac X + X Ac' + E E' = 0
    w = q - n @ gain - gain.T @ n.T + gain.T @ r @ gain
    return float(np.trace(w @ x))
