"""DTC monitors: the supervision's and the loop's state turned into test results per DTC.

Pure, time passed in: :meth:`Monitors.evaluate` reads the controller (its supervisor, steps
and overrun count) and returns ``(code, failed)`` for every DTC whose test ran since the last
call; a test that could not run (no frames yet, actuator position unknown) reports nothing.

- message_lost: the message is timed out; before a first frame only after ``grace_s``.
- message_corrupt: a frame of the message was rejected (DLC, CRC, counter) since the last call.
- Both of a message the DBC does not have (VehicleMotion is optional) are never tested.
- speed_not_valid: a VehicleMotion frame since the last call carried a speed the supervision did
  not use (the sender's qualifier 0, out of range, implausible); passed by frames whose speed is in use.
- corner_implausible: a sample set of the corner was implausible since the last call.
- actuator_not_responding: DamperStatus reports the actuator's fault or fail-safe flag.
- actuator_not_following: the reported step differs from the commanded one and has not moved
  for ``follow_s`` (a stepper chasing a changing target keeps moving, so it is not flagged).
- loop_overrun: the loop overran a sample period since the last call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from affosmc.daemon.diag.description import DtcSpec
from affosmc.daemon.loop import DaemonCore
from affosmc.dbc import registry
from affosmc.firmware_model.layout import N_CORNERS

FOLLOW_S = 0.25  # s, longest a stepper may lag its command (8 steps × 7.5 ms, latency, margin)
GRACE_S = 5.0  # s after start before a message that never came counts as lost (bench: the emulator starts later)


@dataclass
class _Seen:
    rejects: int = 0
    accepted: int = 0


class Monitors:
    """Evaluate the DTC tests of ``dtcs`` on ``ctl`` (see the module doc)."""

    def __init__(self, ctl: DaemonCore, dtcs: tuple[DtcSpec, ...], start_s: float,
                 follow_s: float = FOLLOW_S, grace_s: float = GRACE_S) -> None:
        self.ctl = ctl
        self.dtcs = dtcs
        self.start_s = start_s
        self.follow_s = follow_s
        self.grace_s = grace_s
        sup = ctl.sup
        self._streams = {registry.SENSOR_ACCEL: sup.accel, registry.SENSOR_STROKE: sup.stroke,
                         registry.DAMPER_STATUS: sup.status}
        if sup.speed is not None:
            self._streams[registry.VEHICLE_MOTION] = sup.speed
        self._speed_not_valid = sup.speed_not_valid
        self._seen = {name: _Seen(s.rejects, s.accepted) for name, s in self._streams.items()}
        self._implausible = sup.implausible.copy()
        self._samples = sup.samples
        self._overruns = ctl.overruns
        self._differs_since = np.full(N_CORNERS, np.nan)  # s, since when actual differs and stands still
        self._last_actual = np.full(N_CORNERS, -1.0)

    def evaluate(self, now_s: float) -> list[tuple[int, bool]]:
        ctl, sup = self.ctl, self.ctl.sup
        new_samples = sup.samples != self._samples
        following = self._following(now_s)
        out: list[tuple[int, bool]] = []
        for dtc in self.dtcs:
            result = self._result(dtc, now_s, new_samples, following)
            if result is not None:
                out.append((dtc.code, result))
        for name, stream in self._streams.items():
            self._seen[name] = _Seen(stream.rejects, stream.accepted)
        self._implausible[:] = sup.implausible
        self._samples = sup.samples
        self._overruns = ctl.overruns
        self._speed_not_valid = sup.speed_not_valid
        return out

    def _result(self, dtc: DtcSpec, now_s: float, new_samples: bool,
                following: list[bool | None]) -> bool | None:
        sup = self.ctl.sup
        kind = dtc.monitor
        if kind in ("message_lost", "message_corrupt"):
            stream = self._streams.get(str(dtc.message))
            if stream is None:
                return None
            seen = self._seen[str(dtc.message)]
            if kind == "message_lost":
                if stream.timed_out:
                    return True if stream.accepted or now_s - self.start_s >= self.grace_s else None
                return False
            if stream.rejects != seen.rejects:
                return True
            return False if stream.accepted != seen.accepted else None
        if kind == "speed_not_valid":
            if sup.speed is None:
                return None
            if sup.speed_not_valid != self._speed_not_valid:
                return True
            used = self._seen[registry.VEHICLE_MOTION].accepted != sup.speed.accepted and sup.speed_mps >= 0.0
            return False if used else None
        k = int(dtc.corner or 0)
        if kind == "corner_implausible":
            if sup.implausible[k] != self._implausible[k]:
                return True
            return False if new_samples else None
        if kind == "actuator_not_responding":
            if sup.status.timed_out:
                return None
            return bool(sup.actuator_fault[k] or sup.actuator_failsafe[k])
        if kind == "actuator_not_following":
            return following[k]
        if kind == "loop_overrun":
            if self.ctl.overruns != self._overruns:
                return True
            return False if new_samples else None
        return None

    def _following(self, now_s: float) -> list[bool | None]:
        """Per corner: True = not following for follow_s, False = following, None = unknown."""
        ctl, sup = self.ctl, self.ctl.sup
        out: list[bool | None] = []
        for k in range(N_CORNERS):
            actual = sup.actual_step[k]
            if sup.status.timed_out or actual < 0 or ctl.last_command_s is None:
                self._differs_since[k] = np.nan
                out.append(None)
            elif actual == ctl.steps[k] or actual != self._last_actual[k]:  # there, or on its way
                self._differs_since[k] = np.nan
                out.append(False)
            else:
                if np.isnan(self._differs_since[k]):
                    self._differs_since[k] = now_s
                lagging = now_s - self._differs_since[k] >= self.follow_s
                out.append(True if lagging else None)
        self._last_actual[:] = sup.actual_step
        return out
