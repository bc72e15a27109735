"""Property test (Hypothesis, bounded time): any sequence of frames through supervision and the step.

No exception, every DamperCommand with a good CRC and steps 0..8, and every frame either
accepted or counted under exactly one reject cause, and the step's vehicle speed unknown (-1) or
plausible (0..speed_max_mps).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from affosmc.daemon.loop import DaemonCore, core_from_settings
from affosmc.daemon.settings import parse_settings
from affosmc.daemon.supervision import FOREIGN, IMPLAUSIBLE, UNKNOWN_SPEED
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.tools.fuzz import KINDS, FrameFuzzer

CMD = FrameCodec(registry.DAMPER_COMMAND)
_CTL: list[DaemonCore] = []


def _controller() -> DaemonCore:
    if not _CTL:  # one compiled controller, its state reset per example
        _CTL.append(core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "x"},
                                                             "supervision": {"recover_good_samples": 3}})))
    return _CTL[0]


def _frame_counted(ctl: DaemonCore) -> int:
    sup = ctl.sup
    return sup.rejected_total - sup.rejected[IMPLAUSIBLE] + sup.rejected[FOREIGN]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), kinds=st.lists(st.sampled_from(KINDS), min_size=1, max_size=300),
       gaps=st.lists(st.sampled_from([0.0, 0.0005, 0.002, 0.01, 0.05]), min_size=1, max_size=20))
def test_any_frames_never_raise_never_command_outside_0_8(seed: int, kinds: list[str], gaps: list[float]) -> None:
    base = _controller()
    ctl = DaemonCore(base.params, "affosmc", base.sup.config, base.failsafe_step)
    fuzz = FrameFuzzer(seed)
    now = 0.0
    for i, kind in enumerate(kinds):
        msg: Any = fuzz.frame(kind)
        now += gaps[i % len(gaps)]
        sup = ctl.sup
        before = _frame_counted(ctl)
        streams = [s for s in (sup.accel, sup.stroke, sup.status, sup.speed) if s is not None]
        old = [s.frame for s in streams]
        out = ctl.process(now, msg) + ctl.tick(now)
        accepted = any(s.frame is msg and s.frame is not o for s, o in zip(streams, old, strict=True))
        assert (_frame_counted(ctl) - before) + int(accepted) == 1, kind
        assert sup.speed_mps == UNKNOWN_SPEED or 0.0 <= sup.speed_mps <= sup.config.speed_max_mps, kind
        for m in out:
            if m.arbitration_id == CMD.frame_id:
                values, _counter, crc_ok = CMD.decode(bytes(m.data))
                steps = values[1:]
                assert crc_ok and np.all((steps >= 0) & (steps <= 8)), kind
