"""Frame supervision of the controller daemon: bus frames in, validated inputs out.

Pure and bus-free, in the manner of opendbc's CAN parser: the caller passes the time and
one received frame at a time (``feed(now_s, frame)``), and reads back

- the latest complete sensor sample set (SensorAccel + SensorStroke paired by their shared
  counter), with one validity flag per corner that the firmware step consumes as its
  ``IN_VALID`` input,
- the actuators' reported steps (DamperStatus), ``-1`` when unknown or timed out,
- the vehicle speed (VehicleMotion, from the car's brake controller) in m/s, ``-1`` when unknown,
- counters of rejected frames by cause.

Rules (docs/daemon.md):

- Every received frame on a supervised ID is checked: DLC (``bad_dlc``), CRC (``bad_crc``),
  counter repeat (``repeated``) or jump by more than ``counter_max_gap`` (``wrong_sequence``).
  A frame that fails is counted and never used.
- Each supervised message has an E2E state machine (:mod:`affosmc.daemon.e2e_sm`) over the
  window of its last check results, one per cycle of the sender by default (a good frame is an
  OK after an error per missed counter; a failed CRC or DLC by itself is no entry): sporadic
  errors keep it VALID, persistent ones make it INVALID, a flood of forged frames between the
  sender's intact ones does neither; only a VALID sensor message makes the corners it carries valid.
- A value outside ``accel_limit_mps2`` / ``stroke_min_m``..``stroke_max_m``, or changing faster than the
  vehicle's physical limits (``accel_rate_limit_mps3``, ``stroke_rate_limit_mps``) since the
  corner's last good value, rejects that corner of the sample set (``implausible``): its last
  good value is held in its place, and the result goes into that corner's own state machine.
- Frames of other IDs, extended-ID, remote and error frames are ignored and counted as
  ``foreign`` (error frames also by kind, :mod:`affosmc.daemon.errorframes`); anything that is
  not a frame at all is ``malformed``. Nothing raises.
- A sensor message times out when ``sensor_timeout_periods`` of its frames in a row are
  missing (no accepted frame for (periods + 0.5) cycle times: half a cycle of margin for
  bus jitter); its state machine goes back to NODATA and every corner it carries goes invalid.
- The vehicle speed (VehicleMotion) is supervised like DamperStatus: its value is used unless its
  state machine is INVALID; it times out when ``speed_timeout_periods`` of its frames in a row are
  missing ((periods + 0.5) of its 20 ms cycles, on the bus's time only); ``VehicleSpeedValid`` 0, a
  speed outside the DBC range (0xFFFF, not available) or above ``speed_max_mps``, or a change since
  the last speed used faster than ``speed_rate_limit_mps2``, makes it unknown. An unknown speed is
  ``-1``, never a fault: the law only loses its speed schedule. A DBC without VehicleMotion has no
  speed (always ``-1``). ``affosmc inspect`` judges a logged speed by feeding the frames to a Supervisor.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from cantools.database.can import Database

from affosmc.daemon import errorframes
from affosmc.daemon.e2e_sm import E2EState, E2EStateMachine, WindowConfig
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.e2e import BAD_DLC, COUNTER_MODULO, IMPLAUSIBLE, REJECT_CAUSE, REJECT_CAUSES, REPEATED, WRONG_SEQUENCE
from affosmc.firmware_model.damper_map import STEP_MAX as MAX_STEP
from affosmc.firmware_model.layout import N_CORNERS

LOG = logging.getLogger(__name__)

_VALID = E2EState.VALID


# Reject causes, in the order the stats print them: the E2E ones (``dbc.e2e``) and the daemon's own.
FOREIGN = "foreign"
MALFORMED = "malformed"
CAUSES = (*REJECT_CAUSES, FOREIGN, MALFORMED)

FloatArray = npt.NDArray[np.float64]

CYCLE_RESULTS = "cycle"  # SupervisionConfig.e2e_results: one window entry per cycle of the sender
FRAME_RESULTS = "frame"  # one window entry per received frame
_SEQUENCE_CAUSES = (REPEATED, WRONG_SEQUENCE)  # good CRC, bad counter: a second source or a sequence break


@dataclass(frozen=True)
class SupervisionConfig:
    """The ``supervision`` section of the daemon settings."""

    sensor_timeout_periods: int = 3
    recover_good_samples: int = 25
    counter_max_gap: int = 2
    # |body acceleration| (m/s^2): inside the DBC range +-61.44 m/s^2, so a saturated value is
    # rejected; bump-stop strikes on road E at 80 km/h reach ~58 m/s^2 at a corner (docs/bus.md).
    accel_limit_mps2: float = 60.0
    # Damper stroke from curb ride height (m): beyond the mechanical range the bump stops allow
    # at every load (bumper contact -85 mm, deepest -148 mm; rebound stop +60 mm, deepest +91 mm
    # in the grid's roughest cell), inside the DBC range -161.072..+101.04 mm (docs/bus.md).
    stroke_min_m: float = -0.155
    stroke_max_m: float = 0.098
    actuator_timeout_s: float = 0.1
    # E2E state machine (docs/daemon.md): recover_good_samples is its minimum OK count.
    e2e_window: int | None = None  # None: recover_good_samples + e2e_max_errors_invalid (at least valid + 1)
    e2e_max_errors_valid: int = 14
    e2e_max_errors_invalid: int = 7
    # What one window entry is (docs/daemon.md): CYCLE_RESULTS, one per cycle of the sender (a
    # counter step of d enters d - 1 errors and one OK; a frame failing its DLC or CRC enters nothing
    # by itself: if it was the sender's, the gap shows at the next good frame; a repeated or
    # out-of-sequence counter with a good CRC is an error), or FRAME_RESULTS, one per received frame.
    e2e_results: str = "cycle"
    # Physical rate limits (the vehicle file's ``limits``); inf turns the check off.
    accel_rate_limit_mps3: float = 2500.0  # m/s^3, body jerk above a damper
    stroke_rate_limit_mps: float = 5.0  # m/s, damper piston speed
    max_data_age_s: float = 0.02  # s, no command from a sample set older than this (the loop's)
    # Vehicle speed plausibility (VehicleMotion): above the fastest car this controller is for, or
    # changing faster than any car brakes or accelerates (~3 g; a speed from the wheel speeds jumps
    # more only when it is wrong), the speed is unknown.
    speed_max_mps: float = 100.0  # m/s (360 km/h), below the DBC range's 655.34 km/h
    speed_rate_limit_mps2: float = 30.0  # m/s^2 since the last speed used
    # VehicleMotion frames missed in a row before the speed is unknown: (10 + 0.5) x 20 ms = 210 ms
    # (docs/daemon.md: a schedule input, not a safety one; within it a car braking at 1 g changes
    # its speed by 2 m/s).
    speed_timeout_periods: int = 10

    @classmethod
    def from_settings(cls, section: Mapping[str, Any], **extra: Any) -> SupervisionConfig:
        return cls(**{k: section[k] for k in cls.__dataclass_fields__ if k in section}, **extra)

    @property
    def window(self) -> WindowConfig:
        """The state machines' window and thresholds."""
        n = self.e2e_window
        if n is None:
            n = max(self.recover_good_samples + self.e2e_max_errors_invalid, self.e2e_max_errors_valid + 1)
        return WindowConfig(window=n, min_ok=self.recover_good_samples,
                            max_errors_valid=self.e2e_max_errors_valid, max_errors_invalid=self.e2e_max_errors_invalid)


@dataclass
class _Stream:
    """Receive state of one supervised message."""

    codec: FrameCodec
    timeout_s: float
    max_gap: int
    values: FloatArray = field(init=False)
    counter: int = -1  # counter of the last accepted frame
    last_ok_s: float | None = None  # time of the last accepted frame (on the bus)
    received_s: float | None = None  # when the receiver read it (its own clock)
    timestamp: float = 0.0  # bus timestamp of the last accepted frame
    timed_out: bool = True
    window: WindowConfig | None = None
    accepted: int = 0  # frames accepted since start
    rejects: int = 0  # frames rejected since start (DLC, CRC, counter), for the DTC monitors
    frame: Any = None  # the last accepted frame itself (what the latest sample set was built from)
    saved: Any = None  # sensor messages: (state machine snapshot, last counter) at a timeout that may be withdrawn
    # The accepted frame before the last one: a sample set pairs with it when the other message's frame of
    # the same counter comes one cycle late (after this one's next frame).
    prev_values: FloatArray = field(init=False)
    prev_counter: int = -1
    prev_timestamp: float = 0.0

    def __post_init__(self) -> None:
        self.values = np.zeros(len(self.codec.signals))
        self.prev_values = np.zeros(len(self.codec.signals))
        self._spare = np.zeros(len(self.codec.signals))  # the next frame is decoded into it
        self.checker = self.codec.checker(self.max_gap)
        self.sm = E2EStateMachine(self.window)


UNKNOWN_SPEED = -1.0  # m/s, the step's IN_SPEED_MPS when the vehicle speed is unknown


class Supervisor:
    """Supervise SensorAccel, SensorStroke, DamperStatus and VehicleMotion frames (see the module doc)."""

    def __init__(self, config: SupervisionConfig | None = None, db: Database | None = None) -> None:
        """``db``: the DBC to read the frames from (default: the packaged one)."""
        self.config = config or SupervisionConfig()
        c = self.config
        problem = c.window.problem()
        if problem is not None:
            raise ValueError(f"supervision.{problem[0]}: {problem[1]}")
        if c.e2e_results not in (CYCLE_RESULTS, FRAME_RESULTS):
            raise ValueError(f"supervision.e2e_results: {c.e2e_results!r}, not {CYCLE_RESULTS} or {FRAME_RESULTS}")
        self._per_cycle = c.e2e_results == CYCLE_RESULTS
        self.accel = self._stream(FrameCodec(registry.SENSOR_ACCEL, db), c.sensor_timeout_periods)
        self.stroke = self._stream(FrameCodec(registry.SENSOR_STROKE, db), c.sensor_timeout_periods)
        self.status = _Stream(FrameCodec(registry.DAMPER_STATUS, db), c.actuator_timeout_s, c.counter_max_gap,
                              window=c.window)
        # The vehicle speed: optional (a DBC without VehicleMotion has no speed on the bus).
        has_speed = any(m.name == registry.VEHICLE_MOTION for m in (registry.database() if db is None else db).messages)
        self.speed = self._stream(FrameCodec(registry.VEHICLE_MOTION, db), c.speed_timeout_periods) \
            if has_speed else None
        self._streams = tuple(s for s in (self.accel, self.stroke, self.status, self.speed) if s is not None)
        self._by_id = {s.codec.frame_id: s for s in self._streams}
        self.rejected = dict.fromkeys(CAUSES, 0)
        self.error_frames = dict.fromkeys(errorframes.KINDS, 0)  # error frames by kind
        self._init_sample_sets()
        self._init_actuators()
        self._init_speed()

    def _init_sample_sets(self) -> None:
        """The sensor side: the latest complete sample set, its pairing and each corner's plausibility."""
        self.sample_period_s = self.accel.codec.cycle_time_s  # s, nominal sample-set period
        # Outputs of the latest complete sample set.
        self.accel_mps2 = np.zeros(N_CORNERS)
        self.stroke_m = np.zeros(N_CORNERS)
        self.valid = np.zeros(N_CORNERS)  # 1.0 / 0.0 per corner, the step's IN_VALID
        self.any_valid = False  # valid.any(), kept with it
        self.set_counter = -1  # counter of the latest complete sample set
        self.set_delta = 1  # counter steps since the previous complete set (1 = none missed)
        self.set_timestamp = 0.0  # bus timestamp of the frame that completed the set
        self.samples = 0  # complete sample sets
        self.samples_missed = 0  # sample sets lost between complete sets (counter gaps)
        self.sensor_timeouts = 0  # message timeouts (SensorAccel and SensorStroke counted apart)
        self.unpaired = False  # both sensor messages arrive but no sample set completed for a sensor timeout
        self.pairing_timeouts = 0  # times that happened
        self.sets_paired_late = 0  # sets completed with the other message's frame before its last (one cycle late)
        self._pairing_since_s: float | None = None  # bus time of the last complete set, or of a message's return
        # Of those, timeouts the bus did not have: the next frame's bus time was within the timeout of
        # the last one, it reached the daemon late (a stalled receiver, a late hub), not the sender.
        self.late_timeouts = 0
        # The last of them: (message name, bus timestamp of its last frame before the timeout, bus
        # timestamp of the frame that withdrew it), both on the bus's clock (the frames' timestamps).
        self.last_withdrawn: tuple[str, float, float] | None = None
        self._saved_pairing: tuple[int, int, list[bool]] | None = None  # pairing state before a timeout
        self._paired_counter = -1  # counter already delivered as a sample set
        # Corner order of the sensor payloads, by signal name (a custom DBC may order them otherwise).
        self._accel_idx = np.array([self.accel.codec.index(s) for s in registry.corner_signals(registry.BODY_ACCEL)])
        self._stroke_idx = np.array([self.stroke.codec.index(s) for s in registry.corner_signals(registry.STROKE)])
        # Per corner: its own state machine over the plausibility of its values, the last good
        # values (held in place of an implausible one) and the sample periods since them.
        self.corner_sm = [E2EStateMachine(self.config.window) for _ in range(N_CORNERS)]
        # (Python lists, not arrays: read and written one corner at a time on every sample set.)
        self._good_accel = [0.0] * N_CORNERS
        self._good_stroke = [0.0] * N_CORNERS
        self._since_good = [0] * N_CORNERS  # sample periods since the last good value
        self._has_good = [False] * N_CORNERS  # False: nothing to compare with
        self.implausible = np.zeros(N_CORNERS, dtype=np.int64)  # implausible sample sets per corner

    def _init_actuators(self) -> None:
        """The actuators' side (DamperStatus): reported steps and flags per corner."""
        a = self.status.codec
        self._act_step_idx = [a.index(s) for s in registry.corner_signals(registry.ACTUAL_STEP)]
        self._act_fault_idx = [a.index(s) for s in registry.corner_signals(registry.ACT_FAULT)]
        self._act_fs_idx = [a.index(s) for s in registry.corner_signals(registry.ACT_FAIL_SAFE)]
        self.actual_step = np.full(N_CORNERS, -1.0)  # step, -1 when unknown
        self.actuator_fault = np.zeros(N_CORNERS)
        self.actuator_failsafe = np.zeros(N_CORNERS)  # 1.0 while the actuator drives its own fail-safe step
        self.actuator_timeouts = 0

    def _init_speed(self) -> None:
        """The vehicle speed (VehicleMotion): the step's IN_SPEED_MPS, UNKNOWN_SPEED (-1) when unknown."""
        self.speed_mps = UNKNOWN_SPEED
        self.speed_timeouts = 0  # VehicleMotion timeouts
        # Accepted VehicleMotion frames whose speed was not used: not valid, out of the DBC range (0xFFFF),
        # above speed_max_mps, or a jump beyond speed_rate_limit_mps2.
        self.speed_not_valid = 0
        self._speed_good: tuple[float, float] | None = None  # (bus time s, m/s) of the last speed used
        if self.speed is not None:
            v = self.speed.codec
            self._speed_idx = v.index(registry.VEHICLE_SPEED)
            self._speed_valid_idx = v.index(registry.VEHICLE_SPEED_VALID)
            self._speed_max_mps = min(float(v.max_si[self._speed_idx]), self.config.speed_max_mps)

    def _stream(self, codec: FrameCodec, periods: int) -> _Stream:
        # `periods` frames missed in a row: the gap is then (periods + 1) cycles; half a cycle
        # of margin keeps bus jitter from tripping it.
        return _Stream(codec, (periods + 0.5) * codec.cycle_time_s, self.config.counter_max_gap,
                       window=self.config.window)

    @property
    def frame_ids(self) -> tuple[int, ...]:
        """IDs the supervisor reads (for the bus's receive filters)."""
        return tuple(self._by_id)

    @property
    def rejected_total(self) -> int:
        return sum(v for k, v in self.rejected.items() if k != FOREIGN)

    def sensors_lost(self) -> bool:
        """True while either sensor message is timed out, or both arrive but no complete sample set came
        for a sensor timeout (``unpaired``), as of the last ``update``."""
        return self.accel.timed_out or self.stroke.timed_out or self.unpaired

    def states(self) -> dict[str, str]:
        """E2E state of every supervised message and corner, by name (stats, STATUS)."""
        out = {s.codec.name: s.sm.state.name for s in self._streams}
        out.update({f"corner_{c}": sm.state.name for c, sm in zip(registry.CORNERS, self.corner_sm, strict=True)})
        return out

    def invalid_events(self) -> dict[str, int]:
        """Transitions into INVALID so far, per message and corner."""
        out = {s.codec.name: s.sm.entered_invalid for s in self._streams}
        out.update({f"corner_{c}": sm.entered_invalid
                    for c, sm in zip(registry.CORNERS, self.corner_sm, strict=True)})
        return out

    # --- time ---------------------------------------------------------------------------

    def update(self, now_s: float, local: bool = False) -> None:
        """Apply timeouts as of ``now_s``: a bus time (a frame's) or, ``local``, the receiver's clock.

        On the bus time a stream times out when its last accepted frame is older than its timeout;
        on the receiver's clock when nothing of it was read for that long (a receiver that reads a
        lagging backlog is not timed out by its clock, only by the gaps between the frames' bus times).
        """
        for stream in (self.accel, self.stroke):
            if self._due(stream, now_s, local):
                self._time_out(stream, now_s)
        if not local:
            self._check_pairing(now_s)
        if self._expire(self.status, now_s, local):
            self.actuator_timeouts += 1
            self.actual_step[:] = -1.0
        # The speed times out on the bus's time only: a receiver that stalls and then reads its backlog
        # finds VehicleMotion fresh in it, and a bus that falls silent takes the corners to fail-safe anyway.
        if self.speed is not None and not local and self._expire(self.speed, now_s, False):
            self.speed_timeouts += 1
            self.speed_mps = UNKNOWN_SPEED
            self._speed_good = None  # nothing recent to check the rate of change against

    def _check_pairing(self, now_s: float) -> None:
        """Both sensor messages arrive, yet no sample set completed for a sensor timeout (bus time): their
        counters never meet. As good as no sensors: lost until a set completes, and the messages' state
        machines start again as after a timeout (a run of good frames before a corner is valid)."""
        a, s = self.accel, self.stroke
        since = self._pairing_since_s
        if self.unpaired or a.timed_out or s.timed_out or since is None or now_s - since <= a.timeout_s:
            return
        self.unpaired = True
        self.pairing_timeouts += 1
        a.sm.reset()
        s.sm.reset()
        self.set_counter = -1
        self._paired_counter = -1
        self._has_good[:] = [False] * N_CORNERS
        self._judge_validity()
        LOG.debug("no complete sample set since %.6f s (counters %d / %d): sensors lost", since, a.counter, s.counter)

    def local_timeout_due(self, now_s: float) -> bool:
        """A sensor message would time out on the receiver's clock as of ``now_s`` (``update(local=True)``).

        The receiver asks before it applies the timeout: if its clock moved on while nothing was read
        (it was not run between its receive and its clock), its frames may be waiting to be read.
        """
        return self._due(self.accel, now_s, True) or self._due(self.stroke, now_s, True)

    @staticmethod
    def _due(stream: _Stream, now_s: float, local: bool) -> bool:
        """``stream`` is not timed out yet and should be as of ``now_s`` (see ``update``)."""
        if stream.timed_out:
            return False
        last = stream.received_s if local and stream.received_s is not None else stream.last_ok_s
        return last is None or now_s - last > stream.timeout_s

    def _expire(self, stream: _Stream, now_s: float, local: bool) -> bool:
        """Time out a message that carries no corner (DamperStatus, VehicleMotion) when due: its counter
        check starts a new sequence and its state machine is back to NODATA. True when it timed out now."""
        if not self._due(stream, now_s, local):
            return False
        stream.timed_out = True
        stream.checker.reset()
        stream.sm.reset()
        LOG.debug("%s timed out at %.6f s", stream.codec.name, now_s)
        return True

    def _time_out(self, stream: _Stream, now_s: float) -> None:
        stream.timed_out = True
        stream.saved = (stream.sm.snapshot(), stream.checker.last_counter)
        if self._saved_pairing is None:
            self._saved_pairing = (self.set_counter, self._paired_counter, list(self._has_good))
        stream.checker.reset()  # the first frame after a timeout starts a new sequence
        stream.sm.reset()
        self.sensor_timeouts += 1
        self.set_counter = -1
        self._paired_counter = -1  # the first set after the timeout pairs whatever its counter
        self._has_good[:] = [False] * N_CORNERS  # nothing recent to check the rate of change against
        self._judge_validity()
        LOG.debug("%s timed out at %.6f s", stream.codec.name, now_s)

    def time_out_sensors(self, now_s: float) -> None:
        """Time both sensor messages out at ``now_s`` as the receiver's clock would (a replay told by its
        log that the daemon's timeout fired though the frames' bus times show no gap)."""
        for stream in (self.accel, self.stroke):
            if not stream.timed_out:
                self._time_out(stream, now_s)

    def valid_mask(self) -> int:
        """The corners' validity as bits (bit k = corner k valid)."""
        return sum(1 << k for k in range(N_CORNERS) if self.valid[k])

    def _judge_validity(self) -> None:
        # Both sensor messages carry all four corners: a corner is valid when both are VALID
        # (and not timed out) and its own plausibility state machine is VALID.
        a, s = self.accel, self.stroke
        valid = self.valid
        any_valid = False
        if (a.sm.state == _VALID and s.sm.state == _VALID and not a.timed_out and not s.timed_out
                and not self.unpaired):
            for k, sm in enumerate(self.corner_sm):
                ok = sm.state == _VALID
                valid[k] = 1.0 if ok else 0.0
                any_valid = any_valid or ok
        else:
            for k in range(N_CORNERS):
                valid[k] = 0.0
        self.any_valid = any_valid

    # --- frames -------------------------------------------------------------------------

    def feed(self, now_s: float, frame: Any, received_s: float | None = None) -> bool:
        """Supervise one received frame (on the bus at ``now_s``, read at ``received_s``, default the same).

        True when it completed a sensor sample set. Never raises, whatever ``frame`` holds.
        """
        try:
            return self._feed(now_s, frame, now_s if received_s is None else received_s)
        except Exception:  # a frame must never stop the daemon
            self.rejected[MALFORMED] += 1
            return False

    def _feed(self, now_s: float, frame: Any, received_s: float) -> bool:
        self.update(now_s)
        stream = self._stream_of(frame)
        if stream is None or not self._check(stream, now_s, frame):
            return False
        self._accept(stream, now_s, frame, received_s)
        if stream is self.status:
            self._accept_status()
            return False
        if stream is self.speed:
            self._accept_speed(stream, now_s)
            return False
        self._judge_validity()
        return self._try_pair(stream)

    def _stream_of(self, frame: Any) -> _Stream | None:
        """The supervised message ``frame`` is a data frame of; None (counted ``foreign``) for anything else."""
        if getattr(frame, "is_error_frame", False):
            self.rejected[FOREIGN] += 1
            for kind in errorframes.decode(getattr(frame, "arbitration_id", 0), bytes(frame.data or b"")):
                self.error_frames[kind] += 1
            return None
        if getattr(frame, "is_remote_frame", False) or getattr(frame, "is_extended_id", False):
            self.rejected[FOREIGN] += 1
            return None
        stream = self._by_id.get(frame.arbitration_id)
        if stream is None:
            self.rejected[FOREIGN] += 1
        return stream

    def _check(self, stream: _Stream, now_s: float, frame: Any) -> bool:
        """The frame's DLC, CRC and counter, decoded into ``stream.values`` (a new array each time: the last
        one's becomes ``prev_values``); a failure counted (False)."""
        data = bytes(frame.data if frame.data is not None else b"")
        dlc = getattr(frame, "dlc", len(data))
        if dlc != len(data):
            self._reject(stream, BAD_DLC)
            return False
        # A frame within the timeout of the stream's last one on the bus, after the stream timed out:
        # the timeout was the receiver's (the frames reached it late), not the bus's. Its counter is
        # checked against the one before the timeout and, if it passes, the timeout is withdrawn.
        late = (stream.timed_out and stream.saved is not None and stream.last_ok_s is not None
                and now_s - stream.last_ok_s <= stream.timeout_s)
        if late:
            stream.checker.last_counter = stream.saved[1]
        previous = stream.checker.last_counter
        spare = stream._spare
        status = stream.codec.decode_checked(data, stream.checker, spare)  # written only when accepted
        if status.accepted:  # the last frame's values become the one before (no copy: the buffers turn)
            stream._spare, stream.prev_values, stream.values = stream.prev_values, stream.values, spare
            # none after a timeout: the last frame before it is no partner for a set of the new sequence
            stream.prev_counter = -1 if stream.timed_out else stream.counter
            stream.prev_timestamp = stream.timestamp
        if not status.accepted:
            if late:
                stream.checker.reset()
            self._reject(stream, REJECT_CAUSE.get(status, MALFORMED))
            return False
        if late:
            self._withdraw_timeout(stream, float(getattr(frame, "timestamp", 0.0) or 0.0))
        last = stream.checker.last_counter  # accepted: not None
        if self._per_cycle and previous is not None and last is not None:  # sender cycles missed since then
            for _ in range((last - previous) % COUNTER_MODULO - 1):
                stream.sm.add(False)
        return True

    def _accept(self, stream: _Stream, now_s: float, frame: Any, received_s: float) -> None:
        """A frame that passed its checks: the stream's receive state and its state machine's OK."""
        if stream.timed_out and stream in (self.accel, self.stroke):
            self._pairing_since_s = now_s  # a sensor message back: its sets have a timeout's time to pair
        stream.saved = None
        stream.counter = stream.checker.last_counter if stream.checker.last_counter is not None else -1
        stream.last_ok_s = now_s
        stream.received_s = received_s
        stream.timestamp = float(getattr(frame, "timestamp", 0.0) or 0.0)
        stream.timed_out = False
        stream.accepted += 1
        stream.frame = frame
        stream.sm.add(True)
        if not self.accel.timed_out and not self.stroke.timed_out:
            self._saved_pairing = None

    def _withdraw_timeout(self, stream: _Stream, timestamp: float) -> None:
        """The stream's last timeout was not on the bus: its state machine and the pairing as before it.

        ``timestamp``: the bus timestamp of the frame that shows it (``stream.timestamp`` is still the
        last one's before the timeout)."""
        stream.sm.restore(stream.saved[0])
        self.late_timeouts += 1
        self.last_withdrawn = (stream.codec.name, stream.timestamp, timestamp)
        if self._saved_pairing is not None:
            self.set_counter, self._paired_counter, has_good = self._saved_pairing
            self._has_good[:] = has_good

    def _reject(self, stream: _Stream, cause: str) -> None:
        self.rejected[cause] += 1
        stream.rejects += 1
        if self._per_cycle and cause not in _SEQUENCE_CAUSES:
            return  # never used; if it was the sender's frame, its cycle is missed at the next good one
        stream.sm.add(False)
        if stream is self.status:
            if stream.sm.state == E2EState.INVALID:
                self.actual_step[:] = -1.0
        elif stream is self.speed:
            if stream.sm.state == E2EState.INVALID:
                self.speed_mps = UNKNOWN_SPEED
        else:
            self._judge_validity()

    def _accept_status(self) -> None:
        if self.status.sm.state == E2EState.INVALID:
            self.actual_step[:] = -1.0
            return
        v = self.status.values
        for k in range(N_CORNERS):
            step = v[self._act_step_idx[k]]
            self.actual_step[k] = step if 0.0 <= step <= MAX_STEP else -1.0
            self.actuator_fault[k] = v[self._act_fault_idx[k]]
            self.actuator_failsafe[k] = v[self._act_fs_idx[k]]

    def _accept_speed(self, sp: _Stream, now_s: float) -> None:
        if sp.sm.state == E2EState.INVALID:
            self.speed_mps = UNKNOWN_SPEED
            return
        v = sp.values
        speed = float(v[self._speed_idx])
        ok = v[self._speed_valid_idx] == 1.0 and 0.0 <= speed <= self._speed_max_mps
        good = self._speed_good
        if ok and good is not None:  # no faster change since the last speed used than a car can make (at
            # least one cycle's worth: frames read from a backlog may carry the same time)
            dt_s = max(now_s - good[0], sp.codec.cycle_time_s)
            ok = abs(speed - good[1]) <= self.config.speed_rate_limit_mps2 * dt_s
        if ok:
            self.speed_mps = speed
            self._speed_good = (now_s, speed)
        else:  # the sender says not valid, 0xFFFF (not available), out of range, or an implausible jump
            self.speed_not_valid += 1
            self.speed_mps = UNKNOWN_SPEED

    def _try_pair(self, stream: _Stream) -> bool:
        """A complete sample set when the other sensor message has a frame of this frame's counter: its
        last one, or the one before when it ran a cycle ahead."""
        other = self.stroke if stream is self.accel else self.accel
        counter = stream.counter
        if counter == self._paired_counter or other.timed_out:
            return False
        if other.counter == counter:
            other_values, other_stamp = other.values, other.timestamp
        elif other.prev_counter == counter and other.prev_counter >= 0:
            other_values, other_stamp = other.prev_values, other.prev_timestamp
            self.sets_paired_late += 1
        else:
            return False
        self._paired_counter = counter
        if self.unpaired:  # sets again: the messages' good run starts now, as after a timeout
            self.unpaired = False
            self.accel.sm.reset()
            self.stroke.sm.reset()
        self._pairing_since_s = stream.last_ok_s
        delta = 1 if self.set_counter < 0 else (counter - self.set_counter) % COUNTER_MODULO
        self.set_delta = max(delta, 1)
        self.samples_missed += self.set_delta - 1 if self.set_counter >= 0 else 0
        self.set_counter = counter
        self.set_timestamp = max(stream.timestamp, other_stamp)
        self.samples += 1
        if stream is self.accel:
            self._judge_corners(stream.values, other_values)
        else:
            self._judge_corners(other_values, stream.values)
        self._judge_validity()
        return True

    def _judge_corners(self, accel_values: FloatArray, stroke_values: FloatArray) -> None:
        c = self.config
        accel = accel_values[self._accel_idx].tolist()
        stroke = stroke_values[self._stroke_idx].tolist()
        good_a, good_s, since_good, has_good = self._good_accel, self._good_stroke, self._since_good, self._has_good
        a_max, s_min, s_max = c.accel_limit_mps2, c.stroke_min_m, c.stroke_max_m
        delta, period = self.set_delta, self.sample_period_s
        for k, sm in enumerate(self.corner_sm):
            a = accel[k]
            s = stroke[k]
            since = since_good[k] + delta
            ok = abs(a) <= a_max and s_min <= s <= s_max  # False for NaN too
            if ok and has_good[k]:  # rate of change since the last good value, within physical limits
                dt = since * period
                ok = (abs(a - good_a[k]) <= c.accel_rate_limit_mps3 * dt
                      and abs(s - good_s[k]) <= c.stroke_rate_limit_mps * dt)
            sm.add(ok)
            if ok:
                good_a[k] = a
                good_s[k] = s
                since_good[k] = 0
                has_good[k] = True
                continue
            self.rejected[IMPLAUSIBLE] += 1
            self.implausible[k] += 1
            since_good[k] = since
            accel[k] = good_a[k]  # never use the value: hold the last good one
            stroke[k] = good_s[k]
        self.accel_mps2[:] = accel
        self.stroke_m[:] = stroke
