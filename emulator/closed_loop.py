"""The closed loop offline: plant, sensors, steppers and the firmware step in lockstep.

``closed_loop`` runs a whole scenario in one compiled loop with the bench's timing: the
controller steps once per sensor sample set, a stepper command leaves every ``COMMAND_EVERY``
sample sets and takes effect at the next tick (``hil_tick``). The real-time emulator
(``process.EmulatorCore.tick``) does the plant side of the same loop, one tick per sample set.
"""

import numpy as np
from numba import njit

from affosmc.emulator import plant as P
from affosmc.emulator.hil import COMMAND_EVERY, PLANT_SUBSTEPS, SENSOR_PERIOD_S, hil_tick
from affosmc.emulator.road import R_SPEED
from affosmc.emulator.sensors import sample_sensors
from affosmc.emulator.trace import T_ACC, T_CMD, T_ERR, T_HEAVE, T_PITCH, T_REF, T_ROLL, T_STEP, T_TRAVEL, T_TYRE
from affosmc.firmware_model import layout as L
from affosmc.firmware_model import step
from affosmc.firmware_model.kernel import kernel


@njit(cache=True)
def closed_loop(n_samples: int, ctrl_params: np.ndarray, x: np.ndarray, p: np.ndarray, road: np.ndarray,
                stepper_params: np.ndarray, stepper_state: np.ndarray, sensor_params: np.ndarray,
                errors: np.ndarray, trace: np.ndarray) -> None:
    """One run of ``n_samples`` sample sets from the states ``x``, ``stepper_state`` (advanced in place);
    row n of ``trace`` (n_samples, N_T) is sample set n, every column written (``trace`` may come from
    ``np.empty``). The scratch arrays are made here, the loop is ``_run`` (a kernel: no allocation, no
    reference counting)."""
    inputs = np.zeros((L.N_CORNERS, L.N_IN))
    state = np.zeros((L.N_CORNERS, L.N_STATE))
    out = np.zeros((L.N_CORNERS, L.N_OUT))
    u = np.zeros((4, 2))
    y = np.zeros(P.N_Y_BUF)
    sens = np.zeros(8)
    st_out = np.empty(4)
    cmd = np.empty(4)
    cmd_valid = np.zeros(4)
    _run(n_samples, ctrl_params, x, p, road, stepper_params, stepper_state, sensor_params, errors, trace,
         (inputs, state, out, u, y, sens, st_out, cmd, cmd_valid))


@kernel
def _run(n_samples: int, ctrl_params: np.ndarray, x: np.ndarray, p: np.ndarray, road: np.ndarray,
         stepper_params: np.ndarray, stepper_state: np.ndarray, sensor_params: np.ndarray,
         errors: np.ndarray, trace: np.ndarray, scratch: tuple[np.ndarray, ...]) -> None:
    inputs, state, out, u, y, sens, st_out, cmd, cmd_valid = scratch
    ts = SENSOR_PERIOD_S
    dt = ts / PLANT_SUBSTEPS
    for k in range(4):
        st_out[k] = stepper_state[k, 0]
        u[k, P.U_STEP] = st_out[k]
    P.plant_outputs(0.0, u, (p, road), x, y)
    tick_params, tick_state, tick_out = (p, road, stepper_params), (x, u, stepper_state), (y, st_out)
    pending = False
    speed_mps = road[R_SPEED]  # the bus's vehicle speed: constant in a scenario, valid from the start
    for n in range(n_samples):
        t = n * ts
        sample_sensors(n, y, errors, sensor_params, sens)
        for k in range(4):
            inputs[k, L.IN_ACCEL_MPS2] = sens[k]
            inputs[k, L.IN_STROKE_M] = sens[4 + k]
            inputs[k, L.IN_VALID] = 1.0
            inputs[k, L.IN_ACTUAL_STEP] = st_out[k]
            inputs[k, L.IN_SPEED_MPS] = speed_mps
        step(t, ts, inputs, ctrl_params, state, out)
        row = trace[n]
        row[T_HEAVE] = y[P.Y_AZ]
        row[T_ROLL] = y[P.Y_AROLL]
        row[T_PITCH] = y[P.Y_APITCH]
        for k in range(4):
            row[T_ACC + k] = y[P.Y_ACC + k]
            row[T_REF + k] = out[k, L.OUT_REF_ACCEL_MPS2]
            row[T_ERR + k] = out[k, L.OUT_ERROR_MPS2]
            row[T_TRAVEL + k] = y[P.Y_STROKE + k] - p[P.P_STROKE0 + k]
            row[T_TYRE + k] = y[P.Y_FTYRE_DYN + k]
            row[T_STEP + k] = st_out[k]
            row[T_CMD + k] = out[k, L.OUT_STEP]
            u[k, P.U_ACTIVE_N] = out[k, L.OUT_ACTIVE_FORCE_N]
        if pending:
            cmd_valid[:] = 1.0
            pending = False
        hil_tick(t, dt, PLANT_SUBSTEPS, (cmd, cmd_valid), tick_params, tick_state, tick_out)
        if n % COMMAND_EVERY == 0:
            for k in range(4):
                cmd[k] = out[k, L.OUT_STEP]
            pending = True


@njit(cache=True)
def closed_loop_batch(n_samples: int, ctrl_params: np.ndarray, x: np.ndarray, p: np.ndarray, road: np.ndarray,
                      stepper_params: np.ndarray, stepper_state: np.ndarray, sensor_params: np.ndarray,
                      errors: np.ndarray, trace: np.ndarray) -> None:
    """Many runs of the same length in one compiled call: run b is ``closed_loop`` on row b of each array.

    ``ctrl_params`` (B, 4, N_PARAM), ``x`` (B, N_X), ``p`` (B, N_P), ``road`` (B, road length),
    ``stepper_state`` (B, 4, N_SS), ``errors`` (B, n_samples + 1, 8), ``trace`` (B, n_samples, N_T);
    the stepper and sensor parameters are shared. Each run is exactly the single-run kernel on its
    own arrays, so a batched run gives the same numbers, bit for bit, as ``affosmc sim``.
    """
    for b in range(x.shape[0]):
        closed_loop(n_samples, ctrl_params[b], x[b], p[b], road[b], stepper_params, stepper_state[b],
                    sensor_params, errors[b], trace[b])
