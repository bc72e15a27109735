"""A fully loaded car on a rough road: the stroke range of the DBC, the daemon's plausibility
window and the controller's use of the stroke hold at every load (issue 10, 1b)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from affosmc.base.laws import make_params
from affosmc.base.vehicle import controller_nominal
from affosmc.daemon.loop import core_from_settings
from affosmc.daemon.settings import parse_settings as daemon_settings
from affosmc.daemon.supervision import SupervisionConfig
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.emulator import plant as P
from affosmc.emulator import process as E
from affosmc.emulator.settings import parse_settings as emulator_settings
from affosmc.firmware_model import layout as L
from affosmc.firmware_model import step

STROKE = FrameCodec(registry.SENSOR_STROKE)
PERIOD_S = 0.002


def _lockstep(load_kg: float, road: str, speed_kmh: float, duration_s: float) -> dict[str, Any]:
    """The emulator core and the daemon core in lockstep, no bus: what each saw."""
    emu = E.EmulatorCore(emulator_settings({
        "bus": {"interface": "virtual", "channel": "unused"},
        "scenario": {"road": road, "speed_kmh": speed_kmh, "duration_s": duration_s, "seed": 5,
                     "load_kg": load_kg}}))
    ctl = core_from_settings(daemon_settings({"bus": {"interface": "virtual", "channel": "unused"}}))
    ctl.warm_up()
    strokes = []
    invalid_after_start = 0
    to_emu: list[Any] = []
    for n in range(emu.n_samples):
        now = n * PERIOD_S
        frames = emu.tick(n, to_emu)
        to_emu = []
        for frame in frames:
            if frame.arbitration_id == STROKE.frame_id:
                strokes.append(STROKE.decode(bytes(frame.data))[0])
            to_emu += ctl.process(now, frame)
        to_emu += ctl.tick(now + 0.0005)
        if n > 100 and not ctl.sup.valid.all():
            invalid_after_start += 1
    return {"strokes": np.array(strokes), "rejected": ctl.sup.rejected_total, "invalid": invalid_after_start,
            "failsafe_commands": ctl.failsafe_commands, "emu_rejected": emu.counts.rejected_total,
            "steps": emu.trace[:, 23:27]}


@pytest.mark.parametrize("speed_kmh", [20.0, 60.0])
def test_full_load_on_road_e_no_rejected_sample_and_no_fail_safe(speed_kmh: float) -> None:
    out = _lockstep(2000.0, "E", speed_kmh, 6.0)
    s = out["strokes"]
    # the loaded rear sits at -62 mm and reaches past the old +-100 mm limit into the bumpers
    assert s[:, 2:].min() < -0.100
    assert STROKE.min_si[0] < s.min() and s.max() < STROKE.max_si[0]  # never saturated on the bus
    assert out["rejected"] == 0 and out["invalid"] == 0 and out["emu_rejected"] == 0
    assert out["failsafe_commands"] <= 1  # at most the timer's one before the first sample set
    steps = out["steps"][200:]
    assert np.all(steps >= 0) and np.all(steps <= 8) and len(np.unique(steps)) > 1  # the law runs


def test_plausibility_window_is_beyond_the_bump_stops_and_inside_the_dbc_range() -> None:
    c = SupervisionConfig()
    vehicle = P.load_vehicle()
    for load in (1410.0, 1700.0, 2000.0):
        p = P.build_plant_params(vehicle, load_kg=load)
        # 40 mm into the jounce bumper or 25 mm into the rebound stop is a real stroke
        assert c.stroke_min_m < -p[P.P_BS_JOUNCE_CLEAR] - 0.040
        assert c.stroke_max_m > p[P.P_BS_REBOUND_CLEAR] + 0.025
    assert STROKE.min_si[0] < c.stroke_min_m and c.stroke_max_m < STROKE.max_si[0]


@pytest.mark.numerics
def test_controller_uses_deflection_about_the_measured_mean_at_full_load() -> None:
    """A loaded car at rest (stroke -62 mm, no motion): no spring force in the reference model,
    no stroke speed, the same command as at curb load."""
    nominal = controller_nominal(P.load_vehicle())
    outs = []
    for s0 in (0.0, -0.0618):
        params = make_params("affosmc", nominal, {})
        state = np.zeros((L.N_CORNERS, L.N_STATE))
        out = np.zeros((L.N_CORNERS, L.N_OUT))
        inputs = np.zeros((L.N_CORNERS, L.N_IN))
        inputs[:, L.IN_STROKE_M] = s0
        inputs[:, L.IN_VALID] = 1.0
        inputs[:, L.IN_ACTUAL_STEP] = 4.0
        for n in range(500):
            step(n * PERIOD_S, PERIOD_S, inputs, params, state, out)
        assert np.all(out[:, L.OUT_REF_ACCEL_MPS2] == 0.0) and np.all(out[:, L.OUT_SDOT_MPS] == 0.0)
        outs.append(out.copy())
    np.testing.assert_array_equal(outs[0], outs[1])
