"""The controller daemon's loop: receive → supervise → firmware step → encode → send.

:class:`DaemonCore` is the core and never touches a socket: ``process(now_s, msg)`` takes one
received frame and returns the frames to send; ``tick(now_s)`` applies timeouts and returns
the timer-driven frames (fail-safe commands while the sensors are lost). Time is passed in,
so a recorded log fed through it gives the same commands (``affosmc replay``).

Timing (same as ``affosmc.tools.sim``): the firmware step runs once per complete sensor sample set
with ``dt = sample period × counter delta``; a DamperCommand follows every sample set whose
counter is even (every 4 ms); ControllerStatus, ControllerDiagRef and ControllerDiagErr go
out at their DBC cycle times counted in sample sets. While the sensors are lost the
commands (fail-safe steps, mode FAILSAFE) and status frames are driven by the clock instead.

:func:`run` owns the bus: it is the only place that calls ``recv``/``send``, and it keeps the
statistics (:class:`Stats`).
"""

from __future__ import annotations

import errno
import gc
import importlib.util
import json
import logging
import math
import os
import signal
import time
from array import array
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import numpy as np
from cantools.database.can import Database

from affosmc.base.config import ConfigError
from affosmc.base.laws import law_mode
from affosmc.daemon.settings import controller_params, supervision_config
from affosmc.daemon.supervision import FOREIGN, SupervisionConfig, Supervisor
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.registry import COUNTER_MODULO
from affosmc.firmware_model import layout as L
from affosmc.firmware_model import step as firmware_step
from affosmc.firmware_model.damper_map import STEP_MAX as MAX_STEP
from affosmc.firmware_model.layout import N_CORNERS

LOG = logging.getLogger(__name__)

RECV_TIMEOUT_S = 0.001  # s, longest blocking receive, so timers and signals are served
# A bus timestamp (time.time() base, as SocketCAN and the hub stamp frames) older than this or
# later than now is not trusted (a clock step, a hub on another host): the receive time is used.
MAX_FRAME_AGE_S = 10.0
LATE_TIMEOUT_EVENTS = 64  # the latest timeouts withdrawn as late, kept for the stats file
NO_SENSORS_GRACE_S = 1.0  # s after start without a valid sample set before the first warning
NO_SENSORS_MIN_INTERVAL_S = 1.0  # s, shortest repeat of that warning (logging.warn_interval_s may be 0)


class BusUnavailableError(Exception):
    """The bus could not be opened or failed while running (exit EX_UNAVAILABLE)."""


def frame_time(msg: Any, now_s: float, time_scale: float = 1.0, wall_s: float | None = None) -> float:
    """When ``msg`` was on the bus, on the controller's clock: ``now_s`` minus the frame's age.

    The age is ``wall_s`` (default ``time.time()``) minus the frame's bus timestamp, in controller
    time (divided by ``time_scale``); a frame without a timestamp, or with one in the future or more
    than ``MAX_FRAME_AGE_S`` old, is taken as received at ``now_s``. Supervision runs on these
    times, so a daemon that stalls and then reads its backlog sees the stream as it was on the bus.
    """
    stamp = float(getattr(msg, "timestamp", 0.0) or 0.0)
    if stamp <= 0.0:
        return now_s
    age = (time.time() if wall_s is None else wall_s) - stamp
    if not 0.0 <= age <= MAX_FRAME_AGE_S:
        return now_s
    return now_s - age / time_scale


_MAX_STEP_F = float(MAX_STEP)
_FLOAT_MAX = float(np.finfo(np.float64).max)


def _finite_into(dst: np.ndarray, src: np.ndarray) -> None:
    """``dst[:] = np.nan_to_num(src)`` for a few values, without its allocations: NaN 0, +-inf +-max float."""
    for k, x in enumerate(src.tolist()):
        if x != x:
            x = 0.0
        elif x == math.inf:
            x = _FLOAT_MAX
        elif x == -math.inf:
            x = -_FLOAT_MAX
        dst[k] = x


def _message(codec: FrameCodec, data: bytes) -> can.Message:
    return can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False, dlc=codec.dlc)


class DaemonCore:
    """The daemon's core: frames in, frames out; no I/O, time passed in."""

    def __init__(self, params: np.ndarray, law: str, supervision: SupervisionConfig | None = None,
                 failsafe_step: int = 6, db: Database | None = None) -> None:
        self.params = np.ascontiguousarray(params, dtype=np.float64)
        self.mode = law_mode(law)
        self.failsafe_step = min(max(int(failsafe_step), 0), MAX_STEP)
        self.sup = Supervisor(supervision, db)
        self.inputs, _p, self.state, self.out = L.empty_arrays()
        self.inputs[:, L.IN_ACTUAL_STEP] = -1.0
        self.inputs[:, L.IN_SPEED_MPS] = self.sup.speed_mps  # m/s, -1 unknown (VehicleMotion, supervision)
        self._speed_in = self.sup.speed_mps  # what inputs holds (written again only when it changes)
        self.period_s = self.sup.sample_period_s  # s, sensor sample period (2 ms)
        self._build_bus_edge(db)
        self.cmd_counter = 0
        self.status_counter = 0
        self.diag_counter = 0
        self.sample_index = 0  # sample sets since start, counting missed ones (sample time = index × period)
        self.commands_sent = 0
        self.failsafe_commands = 0  # timer-driven commands while the sensors were lost
        self.overruns = 0  # set by the I/O loop
        self.loop_time_max_s = 0.0  # longest step in the present status period (set by the I/O loop)
        self.ever_valid = False
        self.last_command_s: float | None = None  # now_s of the last DamperCommand
        self.last_status_s: float | None = None
        self.steps = np.full(N_CORNERS, float(self.failsafe_step))  # last commanded steps
        self.step_override = np.full(N_CORNERS, -1.0)  # step per corner forced by a diagnostic routine, -1 = none
        self.max_data_age_s = self.sup.config.max_data_age_s  # s, no command from older data
        self.backlog_age_s = self.sup.accel.timeout_s  # s, a set this far behind with newer ones queued: a stall
        self.samples_skipped = 0  # complete sets fed but not computed (several fed before one compute)
        self.commands_skipped = 0  # commands not sent: their set behind a backlog with newer frames queued
        self.stale_commands = 0  # commands not sent: their data older than max_data_age_s
        self.stale_failsafe_commands = 0  # fail-safe commands sent instead, no fresh set's for a sensor timeout
        self._last_fresh_s: float | None = None  # now_s of the last command from a set fresh enough
        self._pending_sets = 0  # sets fed since the last compute
        self._pending_delta = 0  # counter steps they advanced

    def _build_bus_edge(self, db: Database | None) -> None:
        """Codecs, value buffers and signal positions of the four messages the core sends, and their cycles."""
        self.cmd = FrameCodec(registry.DAMPER_COMMAND, db)
        self.status = FrameCodec(registry.CONTROLLER_STATUS, db)
        self.diag_ref = FrameCodec(registry.CONTROLLER_DIAG_REF, db)
        self.diag_err = FrameCodec(registry.CONTROLLER_DIAG_ERR, db)
        # A DamperCommand after every command_every-th sample set (the DBC's cycle times: every
        # second one, 4 ms), chosen by the sample counter so the emulator and the simulator agree.
        self.command_every = max(1, round(self.cmd.cycle_time_s / self.period_s))
        self.command_period_s = self.command_every * self.period_s  # s, command period while sensors flow
        self.status_every = max(1, round(self.status.cycle_time_s / self.period_s))  # sample sets
        self._cmd_values = np.zeros(len(self.cmd.signals))
        self._status_values = np.zeros(len(self.status.signals))
        self._ref_values = np.zeros(len(self.diag_ref.signals))
        self._err_values = np.zeros(len(self.diag_err.signals))
        self._step_idx = [self.cmd.index(s) for s in registry.corner_signals(registry.TARGET_STEP)]
        self._mode_idx = self.cmd.index(registry.mode_signal(self.cmd.name))
        st = self.status
        self._st_mode = st.index(registry.mode_signal(st.name))
        self._st_fault = [st.index(s) for s in registry.corner_signals(registry.CORNER_FAULT)]
        self._st_fs = [st.index(s) for s in registry.corner_signals(registry.CORNER_FAIL_SAFE)]
        self._st_overrun = st.index(registry.LOOP_OVERRUN_COUNT)
        self._st_reject = st.index(registry.FRAME_REJECT_COUNT)
        self._st_looptime = st.index(registry.LOOP_TIME_MAX)

    def reconfigure(self, params: np.ndarray, law: str, failsafe_step: int) -> None:
        """A new law, gains and fail-safe step, used from the next sample set on (SIGHUP reload).

        The filter states carry over; ``params`` must have the running array's shape.
        """
        new = np.ascontiguousarray(params, dtype=np.float64)
        if new.shape != self.params.shape:
            raise ValueError(f"parameter array of shape {new.shape}, running {self.params.shape}")
        self.params[:] = new
        self.mode = law_mode(law)
        self.failsafe_step = min(max(int(failsafe_step), 0), MAX_STEP)

    # --- the step -----------------------------------------------------------------------

    def warm_up(self) -> None:
        """Compile and run the firmware step and the encoders once on dummy data."""
        inputs, _p, state, out = L.empty_arrays()
        firmware_step(0.0, self.period_s, inputs, self.params, state, out)
        inputs[:, L.IN_VALID] = 1.0
        firmware_step(self.period_s, self.period_s, inputs, self.params, state, out)
        self.cmd.encode(self._cmd_values, 0)
        self.status.encode(self._status_values, 0)

    def _run_step(self, dt_s: float) -> None:
        sup = self.sup
        self.inputs[:, L.IN_ACCEL_MPS2] = sup.accel_mps2
        self.inputs[:, L.IN_STROKE_M] = sup.stroke_m
        self.inputs[:, L.IN_VALID] = sup.valid
        self.inputs[:, L.IN_ACTUAL_STEP] = sup.actual_step
        speed = sup.speed_mps  # the vehicle speed as of this set, -1 unknown
        if speed != self._speed_in:  # it changes with a VehicleMotion frame (20 ms) or its loss: no write on most sets
            self.inputs[:, L.IN_SPEED_MPS] = speed
            self._speed_in = speed
        firmware_step(self.sample_index * self.period_s, dt_s, self.inputs, self.params, self.state, self.out)
        override = self.step_override.tolist()
        steps = self.steps
        for k, s in enumerate(self.out[:, L.OUT_STEP].tolist()):
            steps[k] = min(max(round(s), 0), MAX_STEP) if s == s else self.failsafe_step
            if override[k] >= 0.0:
                steps[k] = min(override[k], MAX_STEP)
        if sup.any_valid:
            self.ever_valid = True

    def current_mode(self) -> registry.ControllerMode:
        if self.sup.any_valid:
            return self.mode
        return registry.ControllerMode.FAILSAFE if self.ever_valid else registry.ControllerMode.INIT

    # --- frames out ---------------------------------------------------------------------

    def command_frame(self, now_s: float, steps: np.ndarray | None = None,
                      mode: registry.ControllerMode | None = None) -> can.Message:
        """The next DamperCommand with ``steps`` (default: the last computed ones)."""
        v = self._cmd_values
        v[self._mode_idx] = int(self.current_mode() if mode is None else mode)
        src = (self.steps if steps is None else np.asarray(steps, dtype=np.float64)).tolist()
        for i, step in zip(self._step_idx, src, strict=True):
            v[i] = min(max(step, 0.0), _MAX_STEP_F)
        msg = _message(self.cmd, self.cmd.encode(v, self.cmd_counter))
        self.cmd_counter = (self.cmd_counter + 1) % COUNTER_MODULO
        self.commands_sent += 1
        self.last_command_s = now_s
        return msg

    def failsafe_frame(self, now_s: float, mode: registry.ControllerMode = registry.ControllerMode.FAILSAFE
                       ) -> can.Message:
        """A DamperCommand with every corner at the fail-safe step."""
        return self.command_frame(now_s, np.full(N_CORNERS, float(self.failsafe_step)), mode)

    def status_frames(self, now_s: float) -> list[can.Message]:
        """ControllerStatus, ControllerDiagRef and ControllerDiagErr (Ref and Err share a counter)."""
        v = self._status_values
        v[self._st_mode] = int(self.current_mode())
        fault = self.sup.actuator_fault.tolist()
        for k, ok in enumerate(self.sup.valid.tolist()):
            invalid = ok == 0.0
            v[self._st_fault[k]] = 1.0 if (invalid and self.ever_valid) or fault[k] else 0.0
            v[self._st_fs[k]] = 1.0 if invalid else 0.0
        v[self._st_overrun] = self.overruns % 65536
        v[self._st_reject] = self.sup.rejected_total % 65536
        v[self._st_looptime] = min(self.loop_time_max_s, self.status.max_si[self._st_looptime])
        self.loop_time_max_s = 0.0
        if self.sup.sensors_lost():  # no step has run since: nothing current to report
            self._ref_values[:] = 0.0
            self._err_values[:] = 0.0
        else:
            _finite_into(self._ref_values, self.out[:, L.OUT_REF_ACCEL_MPS2])
            _finite_into(self._err_values, self.out[:, L.OUT_ERROR_MPS2])
        frames = [
            _message(self.status, self.status.encode(v, self.status_counter)),
            _message(self.diag_ref, self.diag_ref.encode(self._ref_values, self.diag_counter)),
            _message(self.diag_err, self.diag_err.encode(self._err_values, self.diag_counter)),
        ]
        self.status_counter = (self.status_counter + 1) % COUNTER_MODULO
        self.diag_counter = (self.diag_counter + 1) % COUNTER_MODULO
        self.last_status_s = now_s
        return frames

    # --- entry points -------------------------------------------------------------------

    def process(self, now_s: float, msg: Any) -> list[can.Message]:
        """Supervise one received frame; the frames to send in answer (often none)."""
        if not self.feed(now_s, msg):
            return []
        return self.compute(now_s)

    def feed(self, now_s: float, msg: Any, received_s: float | None = None) -> bool:
        """Supervise one frame (on the bus at ``now_s``, read at ``received_s``) without computing.

        True when it completed a sample set (a step is due).
        """
        if not self.sup.feed(now_s, msg, received_s):
            return False
        self._pending_sets += 1
        self._pending_delta += self.sup.set_delta
        return True

    def compute(self, now_s: float, age_s: float = 0.0, behind: bool = False) -> list[can.Message]:
        """The step on the newest complete sample set and its frames; sets fed since and not computed are skipped.

        ``age_s``: how old that set's data is (bus timestamp to now); above ``max_data_age_s``
        the step still runs (filters stay current) but no command is sent from it. ``behind``:
        newer frames are already queued behind this set (the loop read a backlog): the step runs,
        its command is not sent (``commands_skipped``), the newest set's will be.
        """
        if not self._pending_sets:
            return []
        sup = self.sup
        delta = self._pending_delta
        self.samples_skipped += self._pending_sets - 1
        self._pending_sets = 0
        self._pending_delta = 0
        prev_index = self.sample_index
        self.sample_index += delta
        self._run_step(delta * self.period_s)
        out: list[can.Message] = []
        every = self.command_every
        if sup.set_counter % every == 0 or delta >= every:  # a command set, or one was lost or skipped
            if behind:
                self.commands_skipped += 1
            elif age_s > self.max_data_age_s:
                self.stale_commands += 1
                if self._last_fresh_s is None or now_s - self._last_fresh_s > self.backlog_age_s:
                    # every set too old to control on for a sensor timeout (the daemon stalls on and on,
                    # or the bus's timestamps run behind its clock): as good as no sensors
                    self.stale_failsafe_commands += 1
                    self.steps[:] = self.failsafe_step
                    out.append(self.failsafe_frame(now_s))
            else:
                self._last_fresh_s = now_s
                out.append(self.command_frame(now_s))
        if self.sample_index // self.status_every != prev_index // self.status_every:
            out.extend(self.status_frames(now_s))
        return out

    def timer_command(self, now_s: float) -> can.Message | None:
        """The clock-driven fail-safe command while the sensors are lost (as of the last update), else None."""
        if not self.sup.sensors_lost():
            return None
        self.steps[:] = self.failsafe_step
        self.failsafe_commands += 1
        return self.failsafe_frame(now_s, self.current_mode())

    def tick(self, now_s: float, backlog: bool = False) -> list[can.Message]:
        """Timeouts and timer-driven frames as of ``now_s`` (call at least every command period).

        ``backlog``: frames are queued still; the timeouts are then judged by their bus times when
        they are fed, not by ``now_s`` (a stalled daemon's clock says nothing about the bus). Else a
        stream times out when nothing of it was read for its timeout (``Supervisor.update(local=True)``).
        """
        sup = self.sup
        if not backlog:
            sup.update(now_s, local=True)
        if not sup.sensors_lost():
            return []
        out: list[can.Message] = []
        if self.last_command_s is None or now_s - self.last_command_s >= self.command_period_s:
            cmd = self.timer_command(now_s)
            if cmd is not None:
                out.append(cmd)
        if self.last_status_s is None or now_s - self.last_status_s >= self.status.cycle_time_s:
            out.extend(self.status_frames(now_s))
        return out


def core_from_settings(settings: Mapping[str, Any]) -> DaemonCore:
    """A :class:`DaemonCore` for validated daemon settings (``settings.load_settings``)."""
    law = settings["controller"]["law"]
    params = controller_params(settings)
    supervision = supervision_config(settings)
    if not settings.get("dbc"):
        return DaemonCore(params, law, supervision, settings["failsafe_step"], None)
    try:  # a user's DBC: anything wrong with it is a configuration error, not a crash
        db = registry.load_file(settings["dbc"])
        core = DaemonCore(params, law, supervision, settings["failsafe_step"], db)
    except Exception as exc:  # cantools parse errors, missing messages/signals/attributes
        what = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
        raise ConfigError("dbc", f"{settings['dbc']}: unusable: {what}") from exc
    if settings["diag"]["enabled"] and importlib.util.find_spec("isotp") is not None:  # the server can start
        try:
            registry.diag_ids(db)
        except KeyError as exc:
            raise ConfigError("dbc", f"{settings['dbc']}: no diagnostic message with role {exc} (diag.enabled needs "
                                     "PhysicalRequest, PhysicalResponse and FunctionalRequest)") from exc
    return core


# --- statistics ---------------------------------------------------------------------------


class Window:
    """The last ``size`` values of a duration series (s) as counts in log-spaced bins, with the all-time max.

    A percentile is read from about 2 100 bin counts, so a stats line or a diagnostic request costs
    microseconds whatever the window's size, and never partitions the window on the loop thread. It is
    the nearest-rank value's bin's upper edge, capped at the maximum: never below the true value and at
    most ``RESOLUTION`` above it. Values up to ``LOW_S`` (0 and anything not positive) count as 0;
    values from ``HIGH_S`` up are one bin, reported as the maximum.
    """

    LOW_S = 1e-7
    HIGH_S = 100.0
    RESOLUTION = 0.01  # relative width of a bin
    _PER_LOG = 1.0 / math.log1p(RESOLUTION)
    N_BINS = 2 + math.ceil(math.log(HIGH_S / LOW_S) * _PER_LOG)  # 0, the log-spaced bins, from HIGH_S up
    # Upper edge of each bin: 0, LOW_S * (1 + RESOLUTION) ** k, and inf for the top one (the maximum).
    EDGES_S = np.concatenate(([0.0], LOW_S * (1.0 + RESOLUTION) ** np.arange(1, N_BINS - 1), [np.inf]))

    def __init__(self, size: int = 65536) -> None:
        # Plain arrays, not numpy's: ``add`` runs per command on the loop thread, and an item of an
        # ``array`` is set without numpy's scalar conversions. The counts are read through numpy.
        self._size = size
        self._ring = array("H", bytes(2 * size))  # the bin of each of the last ``size`` values (u16)
        self._counts = array("q", bytes(8 * self.N_BINS))
        self._n = 0
        self.maximum = 0.0

    def add(self, value: float) -> None:
        if value > _WINDOW_LOW_S:  # False for 0, negatives and NaN
            k = _WINDOW_TOP if value >= _WINDOW_HIGH_S else 1 + int(math.log(value * _WINDOW_PER_LOW) * _WINDOW_PER_LOG)
        else:
            k = 0
        n = self._n
        i = n % self._size
        ring, counts = self._ring, self._counts
        if n >= self._size:
            counts[ring[i]] -= 1
        ring[i] = k
        counts[k] += 1
        self._n = n + 1
        if value > self.maximum:
            self.maximum = value

    def __len__(self) -> int:
        return min(self._n, self._size)

    def percentile(self, q: float) -> float:
        """The ``q`` th percentile (0..100) of the window (nearest rank, to ``RESOLUTION``); 0 when empty."""
        n = len(self)
        if not n:
            return 0.0
        rank = min(n, max(1, math.ceil(q / 100.0 * n)))
        k = int(np.searchsorted(np.cumsum(np.frombuffer(self._counts, dtype=np.int64)), rank))
        return float(min(self.EDGES_S[k], self.maximum))


# Window's constants as module globals: ``Window.add`` runs per command, and a global is looked up
# faster than a class attribute through the instance.
_WINDOW_LOW_S, _WINDOW_HIGH_S = Window.LOW_S, Window.HIGH_S
_WINDOW_PER_LOW, _WINDOW_PER_LOG, _WINDOW_TOP = 1.0 / Window.LOW_S, Window._PER_LOG, Window.N_BINS - 1


@dataclass
class Stats:
    """Run statistics of :func:`run`; ``as_dict`` is what ``run.stats_file`` receives.

    Percentiles are over the last 65 536 commands (about 4 min at 250 Hz), to 1 % (:class:`Window`);
    maxima over the run.
    """

    started_s: float = field(default_factory=time.monotonic)
    cpu_start_s: float = field(default_factory=time.process_time)
    loops: int = 0
    latency_s: Window = field(default_factory=Window)  # last sensor frame timestamp -> command sent
    processing_s: Window = field(default_factory=Window)  # frame out of recv() -> command sent (in-process)
    jitter_s: Window = field(default_factory=Window)  # |interval between sensor-driven commands - period|
    last_command_s: float | None = None  # monotonic time of the last sensor-driven command
    link: Any = None  # the run's Link (send errors, reopens), set by run()
    # Frames a last look at the bus found before a sensor timeout on the daemon's clock: the clock had
    # moved on while nothing was read (the daemon was not run between its receive and its clock).
    frames_found_before_timeout: int = 0
    # The latest timeouts withdrawn as late (the frames were on the bus in time and reached the daemon
    # after its timeout): where the sensor frames were held, for a bench to line up with its log.
    late_timeout_events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=LATE_TIMEOUT_EVENTS))
    # The p99 figures as of the latest ``as_dict`` (each stats line, ``log.stats_interval_s``), for the
    # diagnostics (DID 0x0110): a read reports what the latest stats line logged, and does no work.
    processing_p99_s: float = 0.0
    jitter_p99_s: float = 0.0

    def add_late_timeout(self, withdrawn: tuple[str, float, float] | None, read_s: float, time_scale: float) -> None:
        """A timeout withdrawn as late: ``withdrawn`` as ``Supervisor.last_withdrawn``, read at ``read_s``
        (``time.time()``, the bus timestamps' clock); the hold in controller time (``time_scale``)."""
        if withdrawn is None:
            return
        name, last_s, frame_s = withdrawn
        self.late_timeout_events.append({
            "message": name, "last_frame_s": round(last_s, 6), "frame_s": round(frame_s, 6),
            "read_s": round(read_s, 6), "held_ms": round((read_s - frame_s) / time_scale * 1e3, 3)})

    def add_command(self, now_s: float, latency_s: float, period_s: float, processing_s: float = 0.0) -> None:
        self.latency_s.add(latency_s)
        self.processing_s.add(processing_s)
        if self.last_command_s is not None:
            self.jitter_s.add(abs(now_s - self.last_command_s - period_s))
        self.last_command_s = now_s

    def as_dict(self, ctl: DaemonCore) -> dict[str, Any]:
        elapsed = max(time.monotonic() - self.started_s, 1e-9)
        sup = ctl.sup
        self.processing_p99_s = self.processing_s.percentile(99)
        self.jitter_p99_s = self.jitter_s.percentile(99)
        return {
            "elapsed_s": elapsed,
            "cpu_s": time.process_time() - self.cpu_start_s,
            "loop_rate_hz": self.loops / elapsed,
            "samples": sup.samples,
            "samples_missed": sup.samples_missed,
            "commands_sent": ctl.commands_sent,
            "failsafe_commands": ctl.failsafe_commands,
            "samples_skipped": ctl.samples_skipped,
            "commands_skipped": ctl.commands_skipped,
            "late_timeouts": sup.late_timeouts,
            "late_timeout_events": list(self.late_timeout_events),
            "frames_found_before_timeout": self.frames_found_before_timeout,
            "stale_commands": ctl.stale_commands,
            "overruns": ctl.overruns,
            "latency_p50_us": self.latency_s.percentile(50) * 1e6,
            "latency_p99_us": self.latency_s.percentile(99) * 1e6,
            "latency_max_us": self.latency_s.maximum * 1e6,
            "processing_p50_us": self.processing_s.percentile(50) * 1e6,
            "processing_p99_us": self.processing_p99_s * 1e6,
            "processing_max_us": self.processing_s.maximum * 1e6,
            "period_jitter_p99_us": self.jitter_p99_s * 1e6,
            "period_jitter_max_us": self.jitter_s.maximum * 1e6,
            "sensor_timeouts": sup.sensor_timeouts,
            "pairing_timeouts": sup.pairing_timeouts,
            "sets_paired_late": sup.sets_paired_late,
            "stale_failsafe_commands": ctl.stale_failsafe_commands,
            "actuator_timeouts": sup.actuator_timeouts,
            "speed_mps": sup.speed_mps,  # vehicle speed (VehicleMotion), -1 unknown
            "speed_timeouts": sup.speed_timeouts,
            "speed_not_valid": sup.speed_not_valid,
            "rejected": dict(sup.rejected),
            "error_frames": dict(sup.error_frames),
            "send_errors": dict(self.link.send_errors) if self.link is not None else {},
            "receive_errors": self.link.receive_errors if self.link is not None else 0,
            "link_down_events": self.link.down_events if self.link is not None else 0,
            "link_reopens": self.link.reopens if self.link is not None else 0,
            "e2e_states": sup.states(),
            "e2e_invalid_events": sup.invalid_events(),
            "corners_valid": [int(v) for v in sup.valid],
            "mode": ctl.current_mode().name,
        }

    def line(self, ctl: DaemonCore) -> str:
        d = self.as_dict(ctl)
        rejected = ",".join(f"{k}={v}" for k, v in d["rejected"].items() if v) or "none"
        return (f"stats: mode {d['mode']} loop {d['loop_rate_hz']:.0f} Hz samples {d['samples']} "
                f"missed {d['samples_missed']} commands {d['commands_sent']} "
                f"latency p50/p99/max {d['latency_p50_us']:.0f}/{d['latency_p99_us']:.0f}/"
                f"{d['latency_max_us']:.0f} us jitter p99 {d['period_jitter_p99_us']:.0f} us "
                f"overruns {d['overruns']} rejected {rejected} send errors {sum(d['send_errors'].values())} "
                f"cpu {d['cpu_s']:.2f} s")


# --- the I/O loop ---------------------------------------------------------------------------


class RateLimitedLog:
    """At most one log line per key every ``interval_s`` (repeats are counted and reported)."""

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, now_s: float, key: str, text: str) -> None:
        last = self._last.get(key)
        if last is not None and now_s - last < self.interval_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        repeats = self._suppressed.pop(key, 0)
        self._last[key] = now_s
        LOG.warning("%s%s", text, f" ({repeats} more since last report)" if repeats else "")


class Attachment(Protocol):
    """A service the loop serves between sample sets (the diagnostics, ``affosmc.daemon.diag``).

    Times are on the controller's clock. ``on_frame`` gets the frame's time on the bus (``frame_time``);
    ``poll`` gets ``bus_s``, the newest bus time the loop has read (any frame's), while it reads a
    backlog (frames queued still), else None: then ``now_s`` is the bus's time too.
    """

    def wants(self, msg: Any) -> bool: ...  # the frame is the attachment's, not the supervisor's
    def on_frame(self, bus_s: float, msg: Any) -> None: ...  # never raises
    def poll(self, now_s: float, bus_s: float | None = None) -> list[can.Message]: ...  # bounded in time; to send


@dataclass
class RunOptions:
    """What :func:`run` needs beyond the controller."""

    duration_s: float | None = None
    stats_interval_s: float = 5.0
    warn_interval_s: float = 10.0
    stats_file: str | None = None
    disable_gc: bool = False
    watchdog: Callable[[], None] | None = None  # called at watchdog_interval_s
    watchdog_interval_s: float = 0.0
    status: Callable[[str], None] | None = None  # STATUS= text on change
    reload: Callable[[DaemonCore], object] | None = None  # on SIGHUP, between two frames
    time_scale: float = 1.0  # wall seconds per controller second (slow motion when > 1)
    attachment: Attachment | None = None  # served after each frame, once that frame's command is out
    reopen: Callable[[], can.BusABC] | None = None  # opens the bus again after the link was lost
    reconnect_s: float = 0.0  # s a lost link may take to come back (bus.reconnect_s) before exit 69


class Stop:
    """Set by SIGTERM/SIGINT (stop) and SIGHUP (reload); the loop checks both every receive timeout."""

    def __init__(self) -> None:
        self.requested = False
        self.signal_name = ""
        self.reload_requested = False

    def __call__(self, signum: int, _frame: object) -> None:
        if signum == signal.SIGHUP:
            self.reload_requested = True
            return
        self.requested = True
        self.signal_name = signal.Signals(signum).name

    def install(self) -> None:
        signal.signal(signal.SIGTERM, self)
        signal.signal(signal.SIGINT, self)
        signal.signal(signal.SIGHUP, self)  # default action would kill the daemon


def _fault_summary(ctl: DaemonCore) -> str:
    bad = [c for c, v in zip(registry.CORNERS, ctl.sup.valid, strict=True) if v == 0.0]
    faults = "all corners ok" if not bad else ("sensors lost" if ctl.sup.sensors_lost() else
                                                 "fail-safe " + ",".join(bad))
    return f"mode {ctl.current_mode().name}, {faults}"


# Send error kinds (``Stats.send_errors``) by errno: a full transmit queue, the interface gone.
TX_QUEUE_FULL = "tx_queue_full"
LINK_DOWN = "link_down"
OTHER_SEND_ERROR = "other"
SEND_ERROR_KINDS = (TX_QUEUE_FULL, LINK_DOWN, OTHER_SEND_ERROR)
_LINK_DOWN_ERRNOS = (errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EBADF)
_QUEUE_FULL_ERRNOS = (errno.ENOBUFS, errno.EAGAIN)
REOPEN_INTERVAL_S = 0.1  # s between attempts to reopen a lost bus


def _errno(exc: BaseException) -> int | None:
    for e in (exc, exc.__cause__, exc.__context__):
        code = getattr(e, "error_code", None) or getattr(e, "errno", None)
        if isinstance(code, int):
            return code
    return None


def send_error_kind(exc: BaseException) -> str:
    """The kind of a python-can send error (its errno: ENOBUFS full queue, ENETDOWN link down)."""
    code = _errno(exc)
    if code in _QUEUE_FULL_ERRNOS:
        return TX_QUEUE_FULL
    if code in _LINK_DOWN_ERRNOS:
        return LINK_DOWN
    return OTHER_SEND_ERROR


class Link:
    """The bus with its faults: send errors counted and logged, never raised; a lost link reopened.

    A receive error or a link-down send error marks the link down; while it is down the bus is
    reopened every ``REOPEN_INTERVAL_S`` with ``reopen`` (when given). The first frame received
    or sent again marks it up. Down for longer than ``reconnect_s``: BusUnavailableError (exit 69).
    """

    def __init__(self, bus: can.BusABC, warn: RateLimitedLog, reopen: Callable[[], can.BusABC] | None = None,
                 reconnect_s: float = 0.0) -> None:
        self.bus = bus
        self.first_bus = bus
        self.warn = warn
        self.reopen = reopen
        self.reconnect_s = reconnect_s
        self.send_errors = dict.fromkeys(SEND_ERROR_KINDS, 0)
        self.receive_errors = 0
        self.reopens = 0
        self.down_events = 0
        self.down_since: float | None = None
        self._next_reopen = 0.0

    def send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg)
        except Exception as exc:  # every driver raises its own kind (CanError, OSError, websocket errors)
            kind = send_error_kind(exc)
            self.send_errors[kind] += 1
            wall = time.monotonic()
            self.warn.warning(wall, f"send-{kind}", f"send failed ({kind}, {self.send_errors[kind]} so far): {exc}")
            if kind != TX_QUEUE_FULL:
                self._down(wall, f"send failed: {exc}")
            return False
        self.down_since = None
        return True

    def recv(self, timeout_s: float) -> can.Message | None:
        try:
            msg = self.bus.recv(timeout_s)
        except Exception as exc:  # every driver raises its own kind (CanError, OSError, websocket errors)
            self.receive_errors += 1
            self._down(time.monotonic(), f"receive failed: {exc}")
            time.sleep(timeout_s)  # no busy loop on a dead socket
            return None
        if msg is not None:
            self.down_since = None
        return msg

    def _down(self, wall: float, why: str) -> None:
        if self.down_since is None:
            self.down_since = wall
            self.down_events += 1
            LOG.warning("bus link down (%s): reopening for up to %g s", why, self.reconnect_s)
        if wall - self.down_since > self.reconnect_s or (self.reopen is None and self.reconnect_s <= 0.0):
            raise BusUnavailableError(why)
        if self.reopen is None or wall < self._next_reopen:
            return
        self._next_reopen = wall + REOPEN_INTERVAL_S
        try:
            bus = self.reopen()
        except Exception as exc:  # still gone: try again until reconnect_s
            LOG.debug("reopen failed: %s", exc)
            return
        if self.bus is not self.first_bus:
            _shutdown(self.bus)
        self.bus = bus
        self.reopens += 1

    def close_reopened(self) -> None:
        """Shut a bus down that this link opened itself (the caller owns the first one)."""
        if self.bus is not self.first_bus:
            _shutdown(self.bus)


def _shutdown(bus: can.BusABC) -> None:
    try:
        bus.shutdown()
    except Exception as exc:  # a dead bus may fail to close; nothing more to do
        LOG.debug("bus shutdown: %s", exc)


def _compute(link: Link, ctl: DaemonCore, stats: Stats, now: float, age: float, t0: float, behind: bool) -> None:
    stale_failsafe = ctl.stale_failsafe_commands
    frames = ctl.compute(now, age, behind)
    ctl.loop_time_max_s = max(ctl.loop_time_max_s, time.perf_counter() - t0)
    for out in frames:
        link.send(out)
    # the control path's latency: a fail-safe command instead of a stale set's is not one of its commands
    if frames and frames[0].arbitration_id == ctl.cmd.frame_id and ctl.stale_failsafe_commands == stale_failsafe:
        latency = time.time() - ctl.sup.set_timestamp
        processing = time.perf_counter() - t0
        stats.add_command(now, latency, ctl.command_period_s, processing)
        if processing > ctl.period_s:  # the loop itself took longer than a sample period
            ctl.overruns += 1


class _Chores:
    """The loop's duties besides frames, once per loop turn, in this order: reject and loss
    warnings, the no-sensors warning, a requested reload, watchdog pings, status, stats lines.

    They are about the process, not the controller: they run on wall time even in slow motion
    (WATCHDOG_USEC is wall time).
    """

    def __init__(self, opt: RunOptions, warn: RateLimitedLog, wall0: float) -> None:
        self.opt = opt
        self.warn = warn
        self.wall0 = wall0
        self.next_stats = wall0 + opt.stats_interval_s
        self.next_watchdog = wall0
        self.next_no_sensors = wall0 + NO_SENSORS_GRACE_S
        self.no_sensors_repeat_s = max(opt.warn_interval_s, NO_SENSORS_MIN_INTERVAL_S)
        self.last_key: tuple[object, ...] = ()
        self.was_lost = False
        self.rejected_seen = 0

    def run(self, wall: float, ctl: DaemonCore, stats: Stats, stop: Stop) -> None:
        lost = self._warn(wall, ctl)
        if stop.reload_requested:
            stop.reload_requested = False
            if self.opt.reload is not None:
                self.opt.reload(ctl)  # between frames: the next sample set runs the new settings
        self._ping(wall)
        self._status(ctl, lost)
        if wall >= self.next_stats:
            LOG.info("%s", stats.line(ctl))
            self.next_stats = wall + self.opt.stats_interval_s

    def _warn(self, wall: float, ctl: DaemonCore) -> bool:
        """Rate-limited warnings of rejects, of a sensor loss and of no valid sample since start; lost?"""
        if ctl.sup.rejected_total != self.rejected_seen:
            self.rejected_seen = ctl.sup.rejected_total
            self.warn.warning(wall, "rejected", f"frames rejected: {_rejects(ctl)}")
        lost = ctl.sup.sensors_lost() and ctl.ever_valid
        if lost and not self.was_lost:  # one warning per loss event, rate-limited
            self.warn.warning(wall, "lost", "sensor frames lost: all corners fail-safe")
        self.was_lost = lost
        if not ctl.ever_valid and wall >= self.next_no_sensors:  # nothing valid since start
            LOG.warning("no valid sensor frames for %.0f s since start: sending fail-safe commands (step %d)",
                        wall - self.wall0, ctl.failsafe_step)
            self.next_no_sensors = wall + self.no_sensors_repeat_s
        return lost

    def _ping(self, wall: float) -> None:
        if self.opt.watchdog is not None and wall >= self.next_watchdog:
            self.opt.watchdog()
            self.next_watchdog = wall + self.opt.watchdog_interval_s

    def _status(self, ctl: DaemonCore, lost: bool) -> None:
        if self.opt.status is None:
            return
        key = (ctl.current_mode(), lost, ctl.sup.valid_mask())
        if key != self.last_key:
            self.opt.status(_fault_summary(ctl))
            self.last_key = key


class _Loop:
    """One run of the loop: receive → supervise → step → send, the timers, then the chores."""

    def __init__(self, bus: can.BusABC, ctl: DaemonCore, opt: RunOptions, stop: Stop, stats: Stats) -> None:
        self.ctl, self.opt, self.stop, self.stats = ctl, opt, stop, stats
        warn = RateLimitedLog(opt.warn_interval_s)
        self.link = Link(bus, warn, opt.reopen, opt.reconnect_s)
        stats.link = self.link
        self.wall0 = time.monotonic()
        self.chores = _Chores(opt, warn, self.wall0)
        self.bus_s: float | None = None  # the newest bus time read (frame_time of any frame), for the attachment

    def clock(self) -> float:
        """The controller's clock: monotonic, slowed down by ``time_scale``."""
        return self.wall0 + (time.monotonic() - self.wall0) / self.opt.time_scale

    def serve(self) -> None:
        """Turn until stop is requested or ``duration_s`` of controller time is over."""
        opt, link = self.opt, self.link
        start = self.clock()
        carry: can.Message | None = None
        while not self.stop.requested:
            now = self.clock()
            if opt.duration_s is not None and now - start >= opt.duration_s:
                return
            msg = carry if carry is not None else link.recv(RECV_TIMEOUT_S)
            carry = None
            self.stats.loops += 1
            now = self.clock()
            if msg is None and self.ctl.sup.local_timeout_due(now):
                # nothing read and the clock says a sensor timeout: one more look at the bus first,
                # since a daemon not run between its receive and its clock finds its frames queued
                msg = link.recv(0.0)
                if msg is not None:
                    self.stats.frames_found_before_timeout += 1
            if msg is not None:
                carry = link.recv(0.0)  # more queued already? then this frame is not the newest
                self.frame(now, msg, newer_queued=carry is not None)
            self.send_due(now, backlog=carry is not None)
            self.chores.run(time.monotonic(), self.ctl, self.stats, self.stop)

    def frame(self, now: float, msg: can.Message, newer_queued: bool) -> None:
        """One received frame: to the attachment when it wants it, else supervised (and a step on a full set)."""
        ctl, attachment = self.ctl, self.opt.attachment
        t_frame = frame_time(msg, now, self.opt.time_scale)  # on the bus, on the controller's clock
        if self.bus_s is None or t_frame > self.bus_s:
            self.bus_s = t_frame
        if attachment is not None and attachment.wants(msg):
            ctl.sup.update(t_frame)  # the bus time moves on with every frame
            attachment.on_frame(t_frame, msg)
            return
        t0 = time.perf_counter()
        late = ctl.sup.late_timeouts
        complete = ctl.feed(t_frame, msg, now)
        if ctl.sup.late_timeouts != late:
            self.stats.add_late_timeout(ctl.sup.last_withdrawn, time.time(), self.opt.time_scale)
        if not complete:
            return
        stamp = ctl.sup.set_timestamp  # bus timestamp (time.time() base); 0 when the bus gives none
        age = (time.time() - stamp) / self.opt.time_scale if stamp > 0.0 else 0.0
        # every set is stepped; one behind by more than the sensor timeout (a stall) with newer
        # frames queued sends no command: the newest set's goes out
        _compute(self.link, ctl, self.stats, now, age, t0, newer_queued and age > ctl.backlog_age_s)

    def send_due(self, now: float, backlog: bool = False) -> None:
        """Frames due by the clock: fail-safe commands on timeouts, status cycles, the attachment's.

        ``backlog``: frames are queued still (timeouts are then judged on their bus times, the
        attachment's on the newest bus time read).
        """
        for out in self.ctl.tick(now, backlog=backlog):
            self.link.send(out)
        if self.opt.attachment is not None:
            for out in self.opt.attachment.poll(now, self.bus_s if backlog else None):
                self.link.send(out)

    def finish(self) -> None:
        """The final fail-safe command (mode SHUTDOWN)."""
        if self.stop.requested:
            LOG.info("%s: stopping", self.stop.signal_name)
        final = self.ctl.failsafe_frame(self.clock(), registry.ControllerMode.SHUTDOWN)
        if self.link.send(final):
            LOG.info("final fail-safe command sent: steps %d, mode SHUTDOWN", self.ctl.failsafe_step)


def run(bus: can.BusABC, ctl: DaemonCore, options: RunOptions | None = None, stop: Stop | None = None,
        stats: Stats | None = None) -> Stats:
    """Own ``bus`` until ``stop`` or ``options.duration_s``; the final fail-safe command is sent.

    Send errors are counted (``stats.link``) and never raise; a link lost for longer than
    ``options.reconnect_s`` (reopened with ``options.reopen`` meanwhile) raises
    :class:`BusUnavailableError` (the caller exits 69); pass ``stats`` to keep the figures up to that point.
    """
    opt = options or RunOptions()
    stats = stats if stats is not None else Stats()
    loop = _Loop(bus, ctl, opt, stop or Stop(), stats)
    gc_was_enabled = gc.isenabled()
    if opt.disable_gc:
        gc.disable()
    try:
        loop.serve()
        loop.finish()
    finally:
        if opt.disable_gc and gc_was_enabled:
            gc.enable()
        loop.link.close_reopened()
    return stats


def _rejects(ctl: DaemonCore) -> str:
    return ", ".join(f"{k} {v}" for k, v in ctl.sup.rejected.items() if v and k != FOREIGN)


def write_stats(path: str, stats: Stats, ctl: DaemonCore) -> None:
    """Write the run statistics as JSON to ``path`` (atomic replace)."""
    tmp = f"{path}.tmp{os.getpid()}"
    data = stats.as_dict(ctl)
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump({k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in data.items()},
                  fh, indent=2)
        fh.write("\n")
    os.replace(tmp, path)
