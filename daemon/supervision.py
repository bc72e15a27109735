"""Frame supervision of the controller daemon: bus frames in, validated inputs out.

Pure and bus-free, in the manner of opendbc's CAN parser: the caller passes the time and
one received frame at a time (``feed(now_s, frame)``), and reads back

- the latest complete sensor sample set (SensorAccel + SensorStroke paired by their shared
  counter), with one validity flag per corner that the firmware step consumes as its
  ``IN_VALID`` input,
- the actuators' reported steps (DamperStatus), ``-1`` when unknown or timed out,
- counters of rejected frames by cause.

Rules (docs/daemon.md):

- A frame is rejected and counted when its DLC is wrong (``bad_dlc``), its CRC is wrong
  (``bad_crc``), its counter repeats (``repeated``) or jumps by more than
  ``counter_max_gap`` (``wrong_sequence``). A value outside ``accel_limit_mps2`` /
  ``stroke_limit_m`` rejects that corner of the sample set (``implausible``).
- Frames of other IDs, extended-ID, remote and error frames are ignored and counted as
  ``foreign``; anything that is not a frame at all is ``malformed``. Nothing raises.
- A sensor message times out when ``sensor_timeout_periods`` of its frames in a row are
  missing (no accepted frame for (periods + 0.5) cycle times: half a cycle of margin for
  bus jitter); every corner then goes invalid.
- A corner is valid only after ``recover_good_samples`` consecutive good sample sets; a
  reject or timeout sets the run back to zero (fail-safe at once, slow recovery).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from cantools.database.can import Database

from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.e2e import COUNTER_MODULO, E2EStatus
from affosmc.firmware_model.damper_map import STEP_MAX as MAX_STEP
from affosmc.firmware_model.layout import N_CORNERS

LOG = logging.getLogger(__name__)


# Reject causes, in the order the stats print them.
BAD_DLC = "bad_dlc"
BAD_CRC = "bad_crc"
REPEATED = "repeated"
WRONG_SEQUENCE = "wrong_sequence"
IMPLAUSIBLE = "implausible"
FOREIGN = "foreign"
MALFORMED = "malformed"
CAUSES = (BAD_DLC, BAD_CRC, REPEATED, WRONG_SEQUENCE, IMPLAUSIBLE, FOREIGN, MALFORMED)

_STATUS_CAUSE = {
    E2EStatus.BAD_DLC: BAD_DLC,
    E2EStatus.BAD_CRC: BAD_CRC,
    E2EStatus.REPEATED: REPEATED,
    E2EStatus.WRONG_SEQUENCE: WRONG_SEQUENCE,
}

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SupervisionConfig:
    """The ``supervision`` section of the daemon settings."""

    sensor_timeout_periods: int = 3
    recover_good_samples: int = 25
    counter_max_gap: int = 2
    accel_limit_mps2: float = 9.0
    stroke_limit_m: float = 0.1
    actuator_timeout_s: float = 0.1

    @classmethod
    def from_settings(cls, section: Mapping[str, Any]) -> SupervisionConfig:
        return cls(**{k: section[k] for k in cls.__dataclass_fields__ if k in section})


@dataclass
class _Stream:
    """Receive state of one supervised message."""

    codec: FrameCodec
    timeout_s: float
    max_gap: int
    values: FloatArray = field(init=False)
    counter: int = -1  # counter of the last accepted frame
    last_ok_s: float | None = None  # time of the last accepted frame
    timestamp: float = 0.0  # bus timestamp of the last accepted frame
    timed_out: bool = True

    def __post_init__(self) -> None:
        self.values = np.zeros(len(self.codec.signals))
        self.checker = self.codec.checker(self.max_gap)


class Supervisor:
    """Supervise SensorAccel, SensorStroke and DamperStatus frames (see the module doc)."""

    def __init__(self, config: SupervisionConfig | None = None, db: Database | None = None) -> None:
        """``db``: the DBC to read the frames from (default: the packaged one)."""
        self.config = config or SupervisionConfig()
        c = self.config
        self.accel = self._stream(FrameCodec(registry.SENSOR_ACCEL, db), c.sensor_timeout_periods)
        self.stroke = self._stream(FrameCodec(registry.SENSOR_STROKE, db), c.sensor_timeout_periods)
        self.status = _Stream(FrameCodec(registry.DAMPER_STATUS, db), c.actuator_timeout_s, c.counter_max_gap)
        self._by_id = {s.codec.frame_id: s for s in (self.accel, self.stroke, self.status)}
        self.sample_period_s = self.accel.codec.cycle_time_s  # s, nominal sample-set period
        # Outputs of the latest complete sample set.
        self.accel_mps2 = np.zeros(N_CORNERS)
        self.stroke_m = np.zeros(N_CORNERS)
        self.valid = np.zeros(N_CORNERS)  # 1.0 / 0.0 per corner, the step's IN_VALID
        self.good_run = np.zeros(N_CORNERS, dtype=np.int64)  # consecutive good sample sets
        self.set_counter = -1  # counter of the latest complete sample set
        self.set_delta = 1  # counter steps since the previous complete set (1 = none missed)
        self.set_timestamp = 0.0  # bus timestamp of the frame that completed the set
        self.samples = 0  # complete sample sets
        self.samples_missed = 0  # sample sets lost between complete sets (counter gaps)
        self.sensor_timeouts = 0  # message timeouts (SensorAccel and SensorStroke counted apart)
        self.actuator_timeouts = 0
        self.rejected = dict.fromkeys(CAUSES, 0)
        self._paired_counter = -1  # counter already delivered as a sample set
        # Corner order of the sensor payloads, by signal name (a custom DBC may order them otherwise).
        self._accel_idx = np.array([self.accel.codec.index(s) for s in registry.corner_signals(registry.BODY_ACCEL)])
        self._stroke_idx = np.array([self.stroke.codec.index(s) for s in registry.corner_signals(registry.STROKE)])
        # Actuators.
        a = self.status.codec
        self._act_step_idx = [a.index(s) for s in registry.corner_signals(registry.ACTUAL_STEP)]
        self._act_fault_idx = [a.index(s) for s in registry.corner_signals(registry.ACT_FAULT)]
        self.actual_step = np.full(N_CORNERS, -1.0)  # step, -1 when unknown
        self.actuator_fault = np.zeros(N_CORNERS)

    def _stream(self, codec: FrameCodec, periods: int) -> _Stream:
        # `periods` frames missed in a row: the gap is then (periods + 1) cycles; half a cycle
        # of margin keeps bus jitter from tripping it.
        return _Stream(codec, (periods + 0.5) * codec.cycle_time_s, self.config.counter_max_gap)

    @property
    def frame_ids(self) -> tuple[int, ...]:
        """IDs the supervisor reads (for the bus's receive filters)."""
        return tuple(self._by_id)

    @property
    def rejected_total(self) -> int:
        return sum(v for k, v in self.rejected.items() if k != FOREIGN)

    def sensors_lost(self) -> bool:
        """True while either sensor message is timed out (as of the last ``update``)."""
        return self.accel.timed_out or self.stroke.timed_out

    # --- time ---------------------------------------------------------------------------

    def update(self, now_s: float) -> None:
        """Apply timeouts as of ``now_s``."""
        for stream in (self.accel, self.stroke):
            if not stream.timed_out and (stream.last_ok_s is None or now_s - stream.last_ok_s > stream.timeout_s):
                stream.timed_out = True
                stream.checker.reset()  # the first frame after a timeout starts a new sequence
                self.sensor_timeouts += 1
                self.set_counter = -1
                self._paired_counter = -1  # the first set after the timeout pairs whatever its counter
                self._invalidate_all()
                LOG.debug("%s timed out at %.6f s", stream.codec.name, now_s)
        st = self.status
        if not st.timed_out and (st.last_ok_s is None or now_s - st.last_ok_s > st.timeout_s):
            st.timed_out = True
            st.checker.reset()
            self.actuator_timeouts += 1
            self.actual_step[:] = -1.0

    def valid_mask(self) -> int:
        """The corners' validity as bits (bit k = corner k valid)."""
        return sum(1 << k for k in range(N_CORNERS) if self.valid[k])

    def _invalidate_all(self) -> None:
        self.good_run[:] = 0
        self.valid[:] = 0.0

    # --- frames -------------------------------------------------------------------------

    def feed(self, now_s: float, frame: Any) -> bool:
        """Supervise one received frame; True when it completed a sensor sample set.

        Never raises, whatever ``frame`` holds.
        """
        try:
            return self._feed(now_s, frame)
        except Exception:  # a frame must never stop the daemon
            self.rejected[MALFORMED] += 1
            return False

    def _feed(self, now_s: float, frame: Any) -> bool:
        self.update(now_s)
        if (getattr(frame, "is_error_frame", False) or getattr(frame, "is_remote_frame", False)
                or getattr(frame, "is_extended_id", False)):
            self.rejected[FOREIGN] += 1
            return False
        stream = self._by_id.get(frame.arbitration_id)
        if stream is None:
            self.rejected[FOREIGN] += 1
            return False
        data = bytes(frame.data if frame.data is not None else b"")
        dlc = getattr(frame, "dlc", len(data))
        if dlc != len(data):
            self._reject(stream, BAD_DLC)
            return False
        status = stream.codec.decode_checked(data, stream.checker, stream.values)
        if not status.accepted:
            self._reject(stream, _STATUS_CAUSE.get(status, MALFORMED))
            return False
        stream.counter = stream.checker.last_counter if stream.checker.last_counter is not None else -1
        stream.last_ok_s = now_s
        stream.timestamp = float(getattr(frame, "timestamp", 0.0) or 0.0)
        stream.timed_out = False
        if stream is self.status:
            self._accept_status()
            return False
        return self._try_pair(stream)

    def _reject(self, stream: _Stream, cause: str) -> None:
        self.rejected[cause] += 1
        if stream is not self.status:
            self._invalidate_all()

    def _accept_status(self) -> None:
        v = self.status.values
        for k in range(N_CORNERS):
            step = v[self._act_step_idx[k]]
            self.actual_step[k] = step if 0.0 <= step <= MAX_STEP else -1.0
            self.actuator_fault[k] = v[self._act_fault_idx[k]]

    def _try_pair(self, stream: _Stream) -> bool:
        other = self.stroke if stream is self.accel else self.accel
        counter = stream.counter
        if other.counter != counter or counter == self._paired_counter or other.timed_out:
            return False
        self._paired_counter = counter
        delta = 1 if self.set_counter < 0 else (counter - self.set_counter) % COUNTER_MODULO
        self.set_delta = max(delta, 1)
        self.samples_missed += self.set_delta - 1 if self.set_counter >= 0 else 0
        self.set_counter = counter
        self.set_timestamp = max(stream.timestamp, other.timestamp)
        self.samples += 1
        self._judge_corners()
        return True

    def _judge_corners(self) -> None:
        c = self.config
        self.accel_mps2[:] = self.accel.values[self._accel_idx]
        self.stroke_m[:] = self.stroke.values[self._stroke_idx]
        for k in range(N_CORNERS):
            a = self.accel_mps2[k]
            s = self.stroke_m[k]
            if abs(a) > c.accel_limit_mps2 or abs(s) > c.stroke_limit_m or a != a or s != s:
                self.rejected[IMPLAUSIBLE] += 1
                self.good_run[k] = 0
            else:
                self.good_run[k] += 1
            self.valid[k] = 1.0 if self.good_run[k] >= c.recover_good_samples else 0.0
