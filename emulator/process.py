"""``affosmc emulator``: the hardware-in-the-loop emulator process.

Plays the vehicle (G-sensors, stroke sensors, the brake controller's vehicle speed), the four
stepper actuators and the emulator's ground truth on a python-can bus, paced in real time on absolute
deadlines ``t0 + n * 2 ms``. Tick n does exactly what ``affosmc.emulator.closed_loop``
does from the plant side:

1. drain the receive queue: every DamperCommand is E2E-checked (DLC, CRC, counter);
   a valid one sets the targets applied at this tick (``hil_tick``), a bad one is
   counted and ignored, anything else is ignored;
2. sample the sensors from the plant outputs ``y`` (same seeded errors as the simulator)
   and send SensorAccel + SensorStroke with ``Counter = n mod 16``; VehicleMotion (the
   scenario's speed, before the sample set of its tick, so the set's step has it as the
   simulator's has), DamperStatus and EmuTruth at their DBC cycle times (from the tick count),
   all through the fault injector; the pre-roll (the body at rest) sends VehicleMotion at the
   scenario's speed, so the speed has no step at tick 0 (the daemon would take one for implausible);
3. ``hil_tick``: stepper firmware (with its own command timeout) and plant to t_(n+1).

``EmulatorCore`` holds steps 1-3 without any bus or clock (``tick(n, rx) -> frames``);
``run_emulator`` adds the bus, the pacing and the trace file. Exit status: 0 after a run
(also on SIGTERM/SIGINT), 2 for a bad option, 78 for a bad config, 69 when the bus cannot be
opened, 1 when the trace file could not be written after the run. The trace file's folder is
made and written in at the start, before the bus is opened: one that cannot be written is a bad
``--trace-file`` (2) or ``trace_file`` (78) before the scenario runs, not an error after it.
"""

from __future__ import annotations

import argparse
import gc
import heapq
import itertools
import logging
import math
import os
import pathlib
import signal
import socket
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import can
import numpy as np

from affosmc.base import realtime
from affosmc.base.config import ConfigError, bus_config_error
from affosmc.base.exits import EX_CONFIG, EX_FAIL, EX_UNAVAILABLE, EX_USAGE
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.e2e import IMPLAUSIBLE, REJECT_CAUSE, REJECT_CAUSES, CounterChecker
from affosmc.emulator import plant as P
from affosmc.emulator import stepper as S
from affosmc.emulator import trace as T
from affosmc.emulator.faults import EMULATOR_MESSAGES, Fault, FaultInjector, fault_from_mapping, frame
from affosmc.emulator.hil import PLANT_SUBSTEPS, SENSOR_PERIOD_S, START_STEP, hil_tick
from affosmc.emulator.road import scenario_road
from affosmc.emulator.sensors import make_sensor_errors, sample_sensors
from affosmc.emulator.settings import (
    build_models,
    duration_arg,
    fault_arg,
    load_settings,
    scenario_of,
    trace_file_problem,
)

LOG = logging.getLogger(__name__)

PERIOD_S = SENSOR_PERIOD_S  # one tick = one sensor sample set (2 ms)
BUSY_WAIT_S = 0.0002  # the last 200 us before a deadline are busy-waited
# Upper edges of the tick lateness histogram in the summary (ms); the last bin is open.
LATENESS_BINS_MS = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
WORST_STALLS = 16  # the latest stalls kept in the summary, with what the scheduler says of them


@dataclass
class Counts:
    """What the emulator saw and did (the trace summary)."""

    frames_sent: dict[str, int] = field(default_factory=dict)
    commands_received: int = 0
    commands_accepted: int = 0
    commands_rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECT_CAUSES, 0))
    other_frames: int = 0  # frames of other IDs, remote/error/extended frames: ignored
    failsafe_events: list[dict[str, Any]] = field(default_factory=list)

    @property
    def rejected_total(self) -> int:
        return sum(self.commands_rejected.values())


class EmulatorCore:
    """Plant, sensors, steppers and the bus edge of one scenario, without bus or clock."""

    def __init__(self, settings: dict[str, Any], vehicle: dict[str, Any] | None = None) -> None:
        self.scenario = scenario_of(settings)
        sc = self.scenario
        self.speed_mps = sc.speeds_kmh[0] / 3.6
        self.n_samples = max(1, round(sc.duration_s / PERIOD_S))
        self.truth = bool(settings["truth"])
        self._build_plant(settings, vehicle)
        self._build_bus_edge(settings)
        self.counts = Counts()
        self.trace = np.full((self.n_samples, T.N_T), np.nan)
        self.last_target = np.full(4, float(START_STEP))
        self.ticks_done = 0

    def _build_plant(self, settings: dict[str, Any], vehicle: dict[str, Any] | None) -> None:
        """Plant, road, sensors and steppers of the scenario, at rest at the start step."""
        sc = self.scenario
        models = build_models(settings, vehicle)  # ConfigError as parse_settings says it
        wheelbase = float(models.vehicle["geometry"]["wheelbase_m"])
        self.p = models.plant
        self.road = scenario_road(sc.road, self.speed_mps, sc.duration_s, sc.seed, wheelbase, sc.settle_s)
        self.sensor_params = models.sensors
        self.errors = make_sensor_errors(sc.seed, self.n_samples, self.sensor_params)
        self.stepper_params = models.steppers
        self.stepper_state = S.make_stepper_state(0.0, START_STEP)
        self.x = P.make_state(START_STEP)
        self.u = np.zeros((4, 2))
        self.y = np.zeros(P.N_Y_BUF)
        self.sens = np.zeros(8)
        self.st_out = self.stepper_state[:, S.SS_POS].copy()
        self.u[:, P.U_STEP] = self.st_out
        P.plant_outputs(0.0, self.u, (self.p, self.road), self.x, self.y)
        self.cmd = np.full(4, float(START_STEP))
        self.cmd_valid = np.zeros(4)

    def _build_bus_edge(self, settings: dict[str, Any]) -> None:
        """Codecs and signal positions of the six messages, the command checker, the fault injector."""
        self.codecs = {name: FrameCodec(name) for name in (registry.SENSOR_ACCEL, registry.SENSOR_STROKE,
                                                            registry.DAMPER_COMMAND, registry.DAMPER_STATUS,
                                                            registry.VEHICLE_MOTION, registry.EMU_TRUTH)}
        self.command_codec = self.codecs[registry.DAMPER_COMMAND]
        self.checker = CounterChecker(self.command_codec.data_id, self.command_codec.dlc,
                                      settings["stepper"]["counter_max_gap"])
        self._cmd_values = np.zeros(len(self.command_codec.signals))
        self._target_idx = self.command_codec.indices(registry.corner_signals(registry.TARGET_STEP))
        self.status_every = max(1, round(registry.spec(registry.DAMPER_STATUS).cycle_time_s / PERIOD_S))
        self.truth_every = max(1, round(registry.spec(registry.EMU_TRUTH).cycle_time_s / PERIOD_S))
        self.motion_every = max(1, round(registry.spec(registry.VEHICLE_MOTION).cycle_time_s / PERIOD_S))
        self._tx_counter = {registry.DAMPER_STATUS: 0, registry.VEHICLE_MOTION: 0, registry.EMU_TRUTH: 0}
        motion = self.codecs[registry.VEHICLE_MOTION]
        self._motion = np.zeros(len(motion.signals))
        self._motion[motion.index(registry.VEHICLE_SPEED_VALID)] = 1.0  # the emulated ESC's speed is always valid
        self._motion_speed_idx = motion.index(registry.VEHICLE_SPEED)
        status = self.codecs[registry.DAMPER_STATUS]
        self._status = np.zeros(len(status.signals))
        self._status_idx = {prefix: status.indices(registry.corner_signals(prefix))
                            for prefix in (registry.ACTUAL_STEP, registry.ACT_FAULT, registry.ACT_FAIL_SAFE)}
        self._status_idx[registry.CMD_REJECT_COUNT] = status.indices([registry.CMD_REJECT_COUNT])
        truth = self.codecs[registry.EMU_TRUTH]
        self._truth = np.zeros(len(truth.signals))
        self._truth_idx = truth.indices([registry.HEAVE_ACCEL, registry.ROLL_ACCEL, registry.PITCH_ACCEL])
        self.faults = FaultInjector([fault_from_mapping(f) for f in settings["faults"]],
                                    {n: self.codecs[n] for n in EMULATOR_MESSAGES})

    # -- receive -------------------------------------------------------------------------------

    def receive(self, frames: Iterable[can.Message]) -> bool:
        """Supervise received frames; True when a valid command arrived (targets set)."""
        got = False
        cid = self.command_codec.frame_id
        for msg in frames:
            if msg.arbitration_id != cid or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
                self.counts.other_frames += 1
                continue
            self.counts.commands_received += 1
            status = self.command_codec.decode_checked(payload(msg), self.checker, self._cmd_values)
            cause = REJECT_CAUSE.get(status)
            targets = self._cmd_values[self._target_idx]
            if cause is None and not np.all((targets >= 0.0) & (targets <= 8.0)):
                cause = IMPLAUSIBLE
            if cause is not None:
                self.counts.commands_rejected[cause] += 1
                continue
            self.counts.commands_accepted += 1
            self.cmd[:] = targets
            got = True
        if got:
            self.cmd_valid[:] = 1.0
            self.last_target[:] = self.cmd
        return got

    def check_only(self, frames: Iterable[can.Message]) -> bool:
        """Pre-roll: supervise commands (counted like any other) without applying them."""
        saved = self.cmd.copy(), self.cmd_valid.copy(), self.last_target.copy()
        got = self.receive(frames)
        self.cmd[:], self.cmd_valid[:], self.last_target[:] = saved
        return got

    # -- one tick ------------------------------------------------------------------------------

    def sensor_frames(self, n: int) -> list[can.Message]:
        """Sample set n from the current plant outputs, encoded (Counter = n mod 16)."""
        sample_sensors(n, self.y, self.errors, self.sensor_params, self.sens)
        return self._sample_set(n)

    def _sample_set(self, counter: int) -> list[can.Message]:
        """SensorAccel and SensorStroke of the sensor values last sampled."""
        acc = self.codecs[registry.SENSOR_ACCEL]
        stroke = self.codecs[registry.SENSOR_STROKE]
        return [frame(acc.frame_id, acc.encode(self.sens[:4], counter)),
                frame(stroke.frame_id, stroke.encode(self.sens[4:], counter))]

    def motion_frames(self, n: int) -> list[can.Message]:
        """VehicleMotion with the scenario's speed when tick n is on its cycle."""
        if n % self.motion_every:
            return []
        self._motion[self._motion_speed_idx] = self.speed_mps
        return [self._frame(registry.VEHICLE_MOTION, self._motion)]

    def periodic_frames(self, n: int) -> list[can.Message]:
        """DamperStatus and EmuTruth when tick n is on their cycle."""
        frames: list[can.Message] = []
        if n % self.status_every == 0:
            frames.append(self._frame(registry.DAMPER_STATUS, self._status_values()))
        if self.truth and n % self.truth_every == 0:
            y = self.y
            self._truth[self._truth_idx] = (y[P.Y_AZ], y[P.Y_AROLL], y[P.Y_APITCH])
            frames.append(self._frame(registry.EMU_TRUTH, self._truth))
        return frames

    def _frame(self, name: str, values: Sequence[float] | np.ndarray) -> can.Message:
        codec = self.codecs[name]
        counter = self._tx_counter[name]
        self._tx_counter[name] = (counter + 1) % registry.COUNTER_MODULO
        return frame(codec.frame_id, codec.encode(values, counter))

    def _status_values(self) -> np.ndarray:
        v, i = self._status, self._status_idx
        v[i[registry.ACTUAL_STEP]] = self.st_out
        v[i[registry.ACT_FAULT]] = 0.0  # no actuator hardware faults are modelled
        v[i[registry.ACT_FAIL_SAFE]] = self.stepper_state[:, S.SS_FAILSAFE]
        v[i[registry.CMD_REJECT_COUNT]] = self.counts.rejected_total % 256
        return v

    def tick(self, n: int, received: Iterable[can.Message]) -> list[can.Message]:
        """Tick n (time n * 2 ms): receive, sample and send, advance the plant; frames to send."""
        t = n * PERIOD_S
        self.receive(received)
        frames = self.motion_frames(n) + self.sensor_frames(n) + self.periodic_frames(n)
        if n < self.n_samples:
            self._record(n)
        before = self.stepper_state[:, S.SS_FAILSAFE].copy()
        hil_tick(t, PERIOD_S / PLANT_SUBSTEPS, PLANT_SUBSTEPS, (self.cmd, self.cmd_valid),
                 (self.p, self.road, self.stepper_params), (self.x, self.u, self.stepper_state), (self.y, self.st_out))
        self._failsafe_events(t + PERIOD_S, before)
        self.ticks_done = n + 1
        return self.faults.apply(t, frames, PERIOD_S)

    def _record(self, n: int) -> None:
        row = self.trace[n]
        y = self.y
        row[T.T_HEAVE] = y[P.Y_AZ]
        row[T.T_ROLL] = y[P.Y_AROLL]
        row[T.T_PITCH] = y[P.Y_APITCH]
        row[T.T_ACC:T.T_ACC + 4] = y[P.Y_ACC:P.Y_ACC + 4]
        row[T.T_TRAVEL:T.T_TRAVEL + 4] = y[P.Y_STROKE:P.Y_STROKE + 4] - self.p[P.P_STROKE0:P.P_STROKE0 + 4]
        row[T.T_TYRE:T.T_TYRE + 4] = y[P.Y_FTYRE_DYN:P.Y_FTYRE_DYN + 4]
        row[T.T_STEP:T.T_STEP + 4] = self.st_out
        # Reference and tracking error live in the daemon (ControllerDiag frames): NaN here.
        row[T.T_CMD:T.T_CMD + 4] = self.last_target

    def _failsafe_events(self, t_s: float, before: np.ndarray) -> None:
        after = self.stepper_state[:, S.SS_FAILSAFE]
        for k in np.nonzero(after != before)[0]:
            self.counts.failsafe_events.append({"t_s": round(t_s, 6), "corner": registry.CORNERS[int(k)],
                                                "event": "enter" if after[k] else "leave"})

    def idle_frames(self, k: int) -> list[can.Message]:
        """Pre-roll tick k (scenario clock not started): the plant at rest, no physics advanced."""
        sample_sensors(0, self.y, self.errors, self.sensor_params, self.sens)
        # the body at rest, the car rolling at the scenario's speed on a smooth road until the road starts
        frames = self.motion_frames(k) + self._sample_set(k)
        if k % self.status_every == 0:
            frames.append(self._frame(registry.DAMPER_STATUS, self._status_values()))
        return frames

    def warm_up(self) -> None:
        """Compile every kernel on scratch copies before the clock starts."""
        x, y, st = self.x.copy(), self.y.copy(), self.stepper_state.copy()
        sample_sensors(0, y, self.errors, self.sensor_params, self.sens.copy())
        hil_tick(0.0, PERIOD_S / 2, 2, (self.cmd.copy(), np.zeros(4)), (self.p, self.road, self.stepper_params),
                 (x, self.u.copy(), st), (y, self.st_out.copy()))
        for codec in self.codecs.values():
            codec.decode(codec.encode(np.zeros(len(codec.signals)), 0))

    def summary(self) -> dict[str, Any]:
        c = self.counts
        return {"ticks": self.ticks_done, "frames_sent": dict(c.frames_sent),
                "commands": {"received": c.commands_received, "accepted": c.commands_accepted,
                             "rejected": dict(c.commands_rejected), "rejected_total": c.rejected_total},
                "other_frames_ignored": c.other_frames, "failsafe_events": list(c.failsafe_events),
                "faults": [f.summary() for f in self.faults.faults]}


# -- bus edge ----------------------------------------------------------------------------------


def payload(msg: can.Message) -> bytes:
    """The data bytes a received frame carries: its first DLC bytes."""
    return bytes(msg.data[:msg.dlc]) if msg.data is not None else b""


def drain(bus: Any) -> list[can.Message]:
    """Everything queued on ``bus`` right now (never blocks)."""
    frames: list[can.Message] = []
    while True:
        msg = bus.recv(timeout=0.0)
        if msg is None:
            return frames
        frames.append(msg)


@dataclass
class Pacing:
    """Waits for absolute deadlines and measures each tick's lateness against its own.

    A late tick runs at once, but after a stall the backlog is worked off at most
    ``catch_up_factor`` times real time (ticks at least ``period / factor`` apart), so the
    controller on the other end still sees each sample set and can answer it before its
    commands time out. The deadlines never move: the emulator does not drift.
    """

    tolerance_s: float
    catch_up_factor: float = 4.0
    time_scale: float = 1.0  # wall seconds per unit of ``clock`` (slow motion when > 1)
    late_ticks: int = 0
    max_lateness_s: float = 0.0
    _last_start: float = -math.inf

    def wait_until(self, deadline: float, clock: Callable[[], float] = time.monotonic) -> float:
        """Sleep, then busy-wait the last ``BUSY_WAIT_S``, until ``deadline``; lateness (s)."""
        target = max(deadline, self._last_start + PERIOD_S / self.catch_up_factor)
        remaining_wall_s = (target - clock()) * self.time_scale
        if remaining_wall_s > BUSY_WAIT_S:
            time.sleep(remaining_wall_s - BUSY_WAIT_S)
        now = clock()
        while now < target:
            now = clock()
        self._last_start = now
        late = now - deadline
        if late > self.tolerance_s:
            self.late_ticks += 1
        self.max_lateness_s = max(self.max_lateness_s, late)
        return late


class SchedProbe:
    """Where a late tick's time went, from the kernel's per-thread ``schedstat``.

    ``/proc/thread-self/schedstat`` holds the thread's time on a CPU and its time runnable but
    waiting for one (ns). ``sample()`` reads it once a tick (one ``pread``, under a microsecond,
    unparsed); ``explain()`` gives, for the interval since the previous sample, how long the
    thread ran and how long it waited to run. A stall with no wait is outside this guest's
    scheduler (a timer that fired late, a virtual CPU not running); one spent waiting is
    contention for a CPU (another real-time task, real-time throttling). No ``/proc``: zeros.
    """

    def __init__(self, path: str = "/proc/thread-self/schedstat") -> None:
        try:
            self._fd: int | None = os.open(path, os.O_RDONLY)
        except OSError:
            self._fd = None
        self._prev = self._now = b""

    def sample(self) -> None:
        if self._fd is not None:
            self._prev, self._now = self._now, os.pread(self._fd, 128, 0)

    def explain(self) -> tuple[float, float]:
        """(ran_s, queued_s) between the last two samples."""
        try:
            a, b = self._prev.split(), self._now.split()
            return (int(b[0]) - int(a[0])) * 1e-9, (int(b[1]) - int(a[1])) * 1e-9
        except (IndexError, ValueError):
            return 0.0, 0.0

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


@dataclass(order=True)
class Stall:
    """A stall: the first late tick after one on time (the ticks after it catch up), and what the
    scheduler says of the interval before it. The sensor stream had a gap of ``late_s`` + one period,
    ending at ``wall_time_s``."""

    late_s: float
    tick: int = 0
    wall_time_s: float = 0.0  # time.time() when the late tick ran (to line up with the bus log)
    ran_s: float = 0.0  # s on a CPU since the previous tick started
    queued_s: float = 0.0  # s runnable, waiting for a CPU, since the previous tick started

    def json(self) -> dict[str, Any]:
        return {"tick": self.tick, "wall_time_s": round(self.wall_time_s, 4), "late_ms": round(self.late_s * 1e3, 3),
                "ran_ms": round(self.ran_s * 1e3, 3), "queued_ms": round(self.queued_s * 1e3, 3)}


def lateness_histogram(lateness_s: np.ndarray) -> dict[str, int]:
    """Ticks per lateness bin (``LATENESS_BINS_MS``), keyed ``"<0.5"``, ``"0.5-1"`` ... ``">=50"`` (ms)."""
    ms = np.asarray(lateness_s) * 1e3
    edges = LATENESS_BINS_MS
    counts = np.histogram(ms, bins=(-np.inf, *edges, np.inf))[0]
    keys = [f"<{edges[0]:g}", *(f"{lo:g}-{hi:g}" for lo, hi in itertools.pairwise(edges)), f">={edges[-1]:g}"]
    return {k: int(c) for k, c in zip(keys, counts, strict=True)}


class Emulator:
    """The process: bus, pacing and the core; ``run()`` plays the scenario once."""

    def __init__(self, settings: dict[str, Any], bus: Any, core: EmulatorCore | None = None) -> None:
        self.settings = settings
        self.bus = bus
        self.core = core if core is not None else EmulatorCore(settings)
        self._names_by_id = {c.frame_id: n for n, c in self.core.codecs.items()}  # for the sent counts
        self.time_scale = float(settings["time_scale"])
        self._wall0 = time.monotonic()
        self.pacing = self._new_pacing()
        self.stop_requested = False
        self.send_errors = 0
        self.waited_s = 0.0
        self.started = False
        self.lateness_s = np.zeros(self.core.n_samples)  # per scenario tick, s after its deadline
        self.stalls: list[Stall] = []  # the WORST_STALLS latest stalls of the scenario (a min-heap)

    def clock(self) -> float:
        """Plant time's clock: monotonic, slowed down by ``time_scale``."""
        return self._wall0 + (time.monotonic() - self._wall0) / self.time_scale

    def _new_pacing(self) -> Pacing:
        return Pacing(self.settings["late_tolerance_s"], self.settings["catch_up_factor"], self.time_scale)

    def request_stop(self, *_: object) -> None:
        self.stop_requested = True

    def send(self, frames: Iterable[can.Message]) -> None:
        sent = self.core.counts.frames_sent
        ids = self._names_by_id
        for msg in frames:
            try:
                self.bus.send(msg, timeout=0.0)
            except Exception as exc:  # a full queue or a bus error must not stop the plant
                self.send_errors += 1
                LOG.debug("send failed: %s", exc)
                continue
            key = "error" if msg.is_error_frame else ids.get(msg.arbitration_id, "other")
            sent[key] = sent.get(key, 0) + 1

    def pre_roll(self, t0: float | None = None) -> float:
        """Start delay, then (optionally) wait for the first valid command, in whole counter cycles.

        Ticks on the deadlines ``t0 + k * 2 ms``; returns the next one, where the scenario's tick 0
        goes, so the sensor stream runs on without a gap.
        """
        t0 = self.clock() if t0 is None else t0
        delay = self.settings["start_delay_s"]
        wait = self.settings["wait_for_daemon"]
        limit = delay + (self.settings["wait_timeout_s"] if wait else 0.0)
        k = 0
        got = False
        while not self.stop_requested:
            elapsed = k * PERIOD_S
            done_waiting = elapsed >= delay and (not wait or got or elapsed >= limit)
            if done_waiting and k % registry.COUNTER_MODULO == 0:
                break
            self.pacing.wait_until(t0 + elapsed, self.clock)
            if elapsed >= delay and wait and self.core.check_only(drain(self.bus)):
                got = True
            elif not wait or elapsed < delay:
                drain(self.bus)
            self.send(self.core.idle_frames(k))
            k += 1
        if wait and not got and not self.stop_requested:
            LOG.warning("no valid DamperCommand within %.1f s; starting the scenario anyway",
                        self.settings["wait_timeout_s"])
        self.waited_s = k * PERIOD_S
        # lateness counts the scenario only
        self.pacing = self._new_pacing()
        return t0 + k * PERIOD_S

    def run(self) -> None:
        core = self.core
        core.warm_up()
        # Real-time from here on, not before: building the scenario and loading (or, on a cold
        # cache, compiling) the kernels is seconds of CPU, and at a real-time priority that would
        # hold a core from every ordinary task and the other real-time ones of equal priority.
        realtime.set_fifo(self.settings.get("realtime", {}).get("sched_fifo_priority", 0))
        # Before the first frame: a full collection takes tens of milliseconds, and between the
        # pre-roll and tick 0 it was a sensor gap that tripped the controller's timeout. A tick
        # allocates no cycles: no collector pauses while the clock runs.
        with realtime.no_gc():
            t0 = self.clock()
            if self.settings["start_delay_s"] > 0 or self.settings["wait_for_daemon"]:
                t0 = self.pre_roll(t0)
            LOG.info("running: road %s at %g km/h for %g s (%d ticks of %g ms)", core.scenario.road,
                     core.scenario.speeds_kmh[0], core.scenario.duration_s, core.n_samples, PERIOD_S * 1e3)
            self.started = True
            probe = SchedProbe()
            tolerance = self.pacing.tolerance_s
            on_time = True
            try:
                for n in range(core.n_samples):
                    if self.stop_requested:
                        break
                    late = self.lateness_s[n] = self.pacing.wait_until(t0 + n * PERIOD_S, self.clock)
                    probe.sample()
                    if late > tolerance and on_time:
                        self._stall(n, late, probe)
                    on_time = late <= tolerance
                    self.send(core.tick(n, drain(self.bus)))
            finally:
                probe.close()

    def _stall(self, n: int, late_s: float, probe: SchedProbe) -> None:
        if len(self.stalls) == WORST_STALLS and late_s <= self.stalls[0].late_s:
            return
        ran, queued = probe.explain()
        entry = Stall(late_s, n, time.time(), ran, queued)
        if len(self.stalls) < WORST_STALLS:
            heapq.heappush(self.stalls, entry)
        else:
            heapq.heapreplace(self.stalls, entry)

    def _lateness_percentiles(self) -> dict[str, Any]:
        done = self.lateness_s[:self.core.ticks_done]
        if done.size == 0:
            return {}
        return {"lateness_p50_s": float(np.percentile(done, 50)), "lateness_p99_s": float(np.percentile(done, 99)),
                "lateness_histogram_ms": lateness_histogram(done),
                "stalls": [t.json() for t in sorted(self.stalls, reverse=True)]}

    def summary(self) -> dict[str, Any]:
        out = self.core.summary()
        out.update({"ticks_late": self.pacing.late_ticks, "late_tolerance_s": self.pacing.tolerance_s,
                    "max_lateness_s": self.pacing.max_lateness_s, **self._lateness_percentiles(),
                    "send_errors": self.send_errors,
                    "pre_roll_s": self.waited_s, "stopped_early": self.core.ticks_done < self.core.n_samples})
        return out


# -- trace file --------------------------------------------------------------------------------


def write_trace(path: str | pathlib.Path, core: EmulatorCore, summary: dict[str, Any]) -> pathlib.Path:
    """Write the ground-truth trace (.npz) and its JSON summary next to it; the .npz path."""
    n = min(core.ticks_done, core.n_samples)
    sc = core.scenario
    meta = {"scenario": {"road": sc.road, "speed_kmh": sc.speeds_kmh[0], "duration_s": sc.duration_s,
                         "seed": sc.seed, "load_kg": sc.load_kg, "damper_deviation": sc.damper_deviation,
                         "friction_n": sc.friction_n}, "period_s": PERIOD_S, **summary}
    return T.save_trace(path, core.trace[:n], core.p, meta)


class TraceWriteError(Exception):
    """The trace file could not be written after the run; ``summary`` is the run's."""

    def __init__(self, message: str, summary: dict[str, Any]) -> None:
        super().__init__(message)
        self.summary = summary


# -- command line ------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE", help="emulator YAML (config/emulator.example.yaml)")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND[:key=value,...]", type=fault_arg,
                        help="add a fault, e.g. drop:message=SensorAccel,start_s=1,duration_s=0.05 "
                             "(repeatable; garbage kinds joined with +)")
    parser.add_argument("--duration", type=duration_arg, metavar="S",
                        help="override scenario.duration_s (0.01..86400)")
    parser.add_argument("--trace-file", metavar="PATH", type=_trace_file_arg,
                        help="override trace_file (its folder is made, and must be writable)")
    parser.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))


def _trace_file_arg(text: str) -> str:
    """``--trace-file``: a path whose folder is (or can be made) a folder (see ``trace_file_problem``)."""
    problem = trace_file_problem(text) if text else None
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return text


def settings_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """Config file (raises ConfigError) plus the command-line overrides (their types validated them)."""
    settings = load_settings(args.config)
    settings["faults"].extend(args.fault)
    if args.duration is not None:
        settings["scenario"]["duration_s"] = args.duration
    if args.trace_file:
        settings["trace_file"] = args.trace_file
    return settings


def open_bus(bus_cfg: dict[str, Any]) -> Any:
    """The configured python-can bus; a TCP-carried bus (python-can-remote) gets TCP_NODELAY."""
    bus = can.Bus(**bus_cfg)
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket) and sock.type == socket.SOCK_STREAM:
        # Without it Nagle's algorithm holds small frames back until the previous one is acked.
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return bus


def run_emulator(settings: dict[str, Any], bus: Any) -> dict[str, Any]:
    """Play the scenario on ``bus`` (SIGTERM/SIGINT stop it early); the summary."""
    emu = Emulator(settings, bus)
    previous = {s: signal.signal(s, emu.request_stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        emu.run()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    summary = emu.summary()
    if settings["trace_file"]:
        try:
            path = write_trace(settings["trace_file"], emu.core, summary)
        except OSError as exc:  # the folder was written in at the start: a full disk, a folder gone since
            raise TraceWriteError(f"cannot write trace_file {settings['trace_file']}: {exc.strerror or exc}",
                                  summary) from exc
        LOG.info("trace written to %s", path)
    return summary


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), format="affosmc emulator: %(levelname)s %(message)s")
    try:
        settings = settings_from_args(args)
    except ConfigError as exc:
        print(f"affosmc emulator: config error: {exc}", file=sys.stderr)
        return EX_CONFIG
    # The trace's folder made and written in now, before the bus and the scenario: not found after the run.
    problem = trace_file_problem(settings["trace_file"], create=True) if settings["trace_file"] else None
    if problem and args.trace_file:
        print(f"affosmc emulator: error: argument --trace-file: {problem}", file=sys.stderr)
        return EX_USAGE
    if problem:
        print(f"affosmc emulator: config error: trace_file: {problem}", file=sys.stderr)
        return EX_CONFIG
    stop: list[int] = []

    def early(signum: int, _frame: FrameType | None) -> None:
        stop.append(signum)

    previous = {s: signal.signal(s, early) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        bus = open_bus(settings["bus"])
    except Exception as exc:  # python-can raises many types for a missing bus
        refused = bus_config_error(exc, settings["bus"])
        if refused is not None:  # a value of the bus section, not a missing bus
            print(f"affosmc emulator: config error: {refused}", file=sys.stderr)
            return EX_CONFIG
        print(f"affosmc emulator: cannot open bus {settings['bus']}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EX_UNAVAILABLE
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    code = 0
    try:
        if stop:
            return 0
        try:
            summary = run_emulator(settings, bus)
        except TraceWriteError as exc:
            print(f"affosmc emulator: {exc}", file=sys.stderr)
            summary, code = exc.summary, EX_FAIL
    finally:
        bus.shutdown()
    c = summary["commands"]
    LOG.info("%d ticks, %d late (max %.3f ms), commands %d accepted / %d rejected, %d fail-safe events",
             summary["ticks"], summary["ticks_late"], summary["max_lateness_s"] * 1e3, c["accepted"],
             c["rejected_total"], len(summary["failsafe_events"]))
    # Done (bus closed, trace written): what is left is the heap of a process about to exit.
    # Frozen, the interpreter's last collections at exit skip its ~120 000 objects (numba's
    # and llvmlite's mostly): ~0.12 s of CPU of the ~0.9 s an emulator process costs (measured).
    gc.freeze()
    return code


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="affosmc emulator", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["Counts", "Emulator", "EmulatorCore", "Fault", "Pacing", "SchedProbe", "Stall", "TraceWriteError",
           "add_arguments", "lateness_histogram", "run", "run_emulator", "write_trace"]
