"""The emulator's tick: stepper firmware and plant advanced over one sensor period.

The real-time emulator and the offline simulator both call ``hil_tick`` once
per sensor sample set, so they run the same physics with the same timing:

1. at tick n (time t_n) the sensors are sampled from the plant outputs ``y``;
2. a stepper command that arrived since tick n-1 takes effect at t_n;
3. steppers and plant advance from t_n to t_(n+1) in ``n_sub`` fixed steps.

A command computed from sample set n therefore reaches the dampers at t_(n+1)
on the bench (bus latency well under one period) and in the simulator alike.
"""

import numpy as np

from affosmc.dbc import registry
from affosmc.emulator.plant import U_STEP, plant_step
from affosmc.emulator.stepper import stepper_step
from affosmc.firmware_model.kernel import kernel

SENSOR_PERIOD_S = registry.spec(registry.SENSOR_ACCEL).cycle_time_s  # one tick = one sample set, 2 ms
PLANT_SUBSTEPS = 2  # plant integrated at 1 kHz
# A DamperCommand frame after every second sample set (4 ms), as the DBC's cycle times say.
COMMAND_EVERY = round(registry.spec(registry.DAMPER_COMMAND).cycle_time_s / SENSOR_PERIOD_S)
START_STEP = 4  # steppers' position when a run starts


@kernel
def hil_tick(t_s: float, dt_plant_s: float, n_sub: int, inputs: tuple[np.ndarray, np.ndarray],
             params: tuple[np.ndarray, np.ndarray, np.ndarray], state: tuple[np.ndarray, np.ndarray, np.ndarray],
             out: tuple[np.ndarray, np.ndarray]) -> None:
    """Advance steppers and plant from ``t_s`` by ``n_sub`` steps of ``dt_plant_s``.

    The step signature of docs/CONVENTIONS.md with the arrays grouped by role:
    ``inputs`` = (``cmd_target`` (4,), ``cmd_valid`` (4,)), ``params`` = (plant ``p``, ``road``,
    ``stepper_params``), ``state`` = (plant ``x``, plant inputs ``u`` (4, 2) held between ticks,
    ``stepper_state``), ``out`` = (plant outputs ``y``, ``stepper_out`` (4,)).
    ``cmd_valid[i] == 1`` means a fresh valid command ``cmd_target[i]`` arrived for corner i;
    it is consumed (reset to 0) by the first sub-step.
    """
    cmd_valid = inputs[1]
    p, road, stepper_params = params
    x, u, stepper_state = state
    y, stepper_out = out
    plant = (p, road)
    for i in range(n_sub):
        t = t_s + i * dt_plant_s
        stepper_step(t, dt_plant_s, inputs, stepper_params, stepper_state, stepper_out)
        cmd_valid[:] = 0.0
        for k in range(4):
            u[k, U_STEP] = stepper_out[k]
        plant_step(t, dt_plant_s, u, plant, x, y)
