"""Stepper actuator firmware model (one per damper), numba.

Each corner's stepper moves one step per ``step_time_s`` (7.5 ms, paper §2) towards its target
(0..8), and reports its actual integer position. A fresh valid command (``cmd_valid[i] = 1``)
sets the target (rounded, clamped to 0..8) and clears the fail-safe flag. If no valid command
arrives for ``timeout_s`` the stepper sets the fail-safe flag and drives to its own fail-safe
step. Frames with a bad CRC/counter are rejected by the emulator process at the bus edge; this
model only sees ``cmd_valid = 0``.

Timing: a move starts at the call where the stepper leaves rest; step k of the move completes
at ``t_start + k * step_time_s`` (the position changes at the first call at or after that
time), so a run of steps keeps the exact 7.5 ms rate whatever the call period.

Arrays (float64)::

    params  (N_SP,)    SP_STEP_TIME_S, SP_TIMEOUT_S, SP_FAILSAFE_STEP
    state   (4, N_SS)  SS_POS, SS_TARGET, SS_T_MOVE (time of the last step, or of the start of
                       the move), SS_T_VALID (time of the last valid command), SS_FAILSAFE
                       (1.0 when in fail-safe), SS_MOVING (1.0 while moving)
    out     (4,)       actual position (step) per corner
"""

from __future__ import annotations

from typing import Any

import numpy as np

from affosmc.base.vehicle import number
from affosmc.firmware_model.damper_map import STEP_MAX, STEP_MIN
from affosmc.firmware_model.kernel import kernel

SP_STEP_TIME_S = 0
SP_TIMEOUT_S = 1
SP_FAILSAFE_STEP = 2
N_SP = 3

SS_POS = 0
SS_TARGET = 1
SS_T_MOVE = 2
SS_T_VALID = 3
SS_FAILSAFE = 4
SS_MOVING = 5
N_SS = 6

_T_EPS_S = 1e-9  # tolerance on step completion times (float rounding of t_s)


def build_stepper_params(vehicle: dict[str, Any]) -> np.ndarray:
    """Stepper parameter array from the ``stepper`` section of the vehicle mapping."""
    p = np.zeros(N_SP)
    p[SP_STEP_TIME_S] = number(vehicle, "stepper.step_time_s")
    p[SP_TIMEOUT_S] = number(vehicle, "stepper.timeout_s")
    p[SP_FAILSAFE_STEP] = number(vehicle, "stepper.failsafe_step", lo=STEP_MIN, lo_open=False, hi=STEP_MAX)
    if p[SP_FAILSAFE_STEP] != round(p[SP_FAILSAFE_STEP]):
        raise ValueError(f"vehicle: key 'stepper.failsafe_step' must be an integer 0..8, "
                         f"got {p[SP_FAILSAFE_STEP]}")
    return p


def make_stepper_state(t_s: float = 0.0, step: float = 4.0) -> np.ndarray:
    """State (4, N_SS) at rest at ``step``, last valid command at ``t_s``."""
    st = np.zeros((4, N_SS))
    st[:, SS_POS] = step
    st[:, SS_TARGET] = step
    st[:, SS_T_MOVE] = t_s
    st[:, SS_T_VALID] = t_s
    return st


@kernel
def stepper_step(t_s: float, dt_s: float, inputs: tuple[np.ndarray, np.ndarray],
                 params: np.ndarray, state: np.ndarray, out: np.ndarray) -> None:
    """Advance the four steppers to time ``t_s`` (``dt_s`` is the call period, unused by the
    firmware logic, kept for the common step signature); actual positions into ``out``.

    ``inputs`` = (``cmd_target`` (4,), ``cmd_valid`` (4,)): ``cmd_valid[i] == 1`` means a fresh
    valid command ``cmd_target[i]`` for corner i.
    """
    cmd_target, cmd_valid = inputs
    step_t = params[SP_STEP_TIME_S]
    for i in range(4):
        if cmd_valid[i] == 1.0:
            tgt = float(round(cmd_target[i]))
            state[i, SS_TARGET] = min(max(tgt, float(STEP_MIN)), float(STEP_MAX))
            state[i, SS_T_VALID] = t_s
            state[i, SS_FAILSAFE] = 0.0
        elif t_s - state[i, SS_T_VALID] >= params[SP_TIMEOUT_S] - _T_EPS_S:
            state[i, SS_FAILSAFE] = 1.0
            state[i, SS_TARGET] = params[SP_FAILSAFE_STEP]
        pos = state[i, SS_POS]
        tgt = state[i, SS_TARGET]
        if pos == tgt:
            state[i, SS_MOVING] = 0.0
        else:
            if state[i, SS_MOVING] == 0.0:
                state[i, SS_MOVING] = 1.0
                state[i, SS_T_MOVE] = t_s
            while pos != tgt and t_s >= state[i, SS_T_MOVE] + step_t - _T_EPS_S:
                pos += 1.0 if tgt > pos else -1.0
                state[i, SS_T_MOVE] += step_t
            state[i, SS_POS] = pos
            if pos == tgt:
                state[i, SS_MOVING] = 0.0
        out[i] = pos
