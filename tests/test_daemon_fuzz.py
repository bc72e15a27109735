"""Fuzz: 100 000 seeded random frames through supervision and the firmware step.

Nothing raises, and every DamperCommand carries steps 0..8 with a good CRC.
"""

from __future__ import annotations

import can
import numpy as np

from affosmc.daemon.loop import core_from_settings
from affosmc.daemon.settings import parse_settings
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.registry import COUNTER_MODULO

N_FRAMES = 100_000
ACC = FrameCodec(registry.SENSOR_ACCEL)
STR = FrameCodec(registry.SENSOR_STROKE)
CMD = FrameCodec(registry.DAMPER_COMMAND)
IDS = np.array([ACC.frame_id, STR.frame_id, registry.spec(registry.DAMPER_STATUS).frame_id, CMD.frame_id,
                0x000, 0x7FF, 0x1FFFFFFF])


def _random_frame(rng: np.random.Generator, n: int) -> can.Message:
    kind = rng.integers(0, 4)
    if kind == 0:  # well-formed sensor frames, wild values, mostly good counters: sets complete, steps run
        codec = ACC if n % 2 == 0 else STR
        values = rng.choice([0.0, 1e-3, -1e-3, 0.05, 3.0, -9.5, 50.0, 1e9]) * rng.standard_normal(4)
        counter = (n // 2) % COUNTER_MODULO if rng.random() < 0.9 else int(rng.integers(0, 16))
        return can.Message(arbitration_id=codec.frame_id, data=codec.encode(values, counter), is_extended_id=False)
    length = int(rng.integers(0, 9))
    data = rng.integers(0, 256, length, dtype=np.uint8).tobytes()
    arb = int(rng.choice(IDS)) if kind < 3 else int(rng.integers(0, 0x800))
    msg = can.Message(arbitration_id=arb & 0x1FFFFFFF, data=data, is_extended_id=arb > 0x7FF or rng.random() < 0.02,
                      check=False)
    msg.is_remote_frame = bool(rng.random() < 0.02)
    msg.is_error_frame = bool(rng.random() < 0.02)
    if rng.random() < 0.05:
        msg.dlc = int(rng.integers(0, 16))  # DLC field disagreeing with the data
    return msg


def test_fuzz_never_raises_never_commands_outside_0_8() -> None:
    rng = np.random.default_rng(20261212)
    ctl = core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "fuzz"},
                                                   "supervision": {"recover_good_samples": 2}}))
    commands = []
    now = 0.0
    for n in range(N_FRAMES):
        now += float(rng.choice([0.0, 0.001, 0.003, 0.05]))
        commands.extend(m for m in ctl.process(now, _random_frame(rng, n)) if m.arbitration_id == CMD.frame_id)
        if n % 7 == 0:
            commands.extend(m for m in ctl.tick(now) if m.arbitration_id == CMD.frame_id)
    assert ctl.sup.samples > 1000  # the step really ran, on wild values too
    assert len(commands) > 500
    for m in commands:
        values, _counter, crc_ok = CMD.decode(m.data)
        assert crc_ok
        steps = values[1:]
        assert np.all((steps >= 0) & (steps <= 8)) and np.all(steps == np.round(steps))
    rejected = ctl.sup.rejected
    assert min(rejected["bad_crc"], rejected["bad_dlc"], rejected["foreign"], rejected["implausible"]) > 0
