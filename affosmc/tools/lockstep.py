"""Emulator and daemon core in one process, in lockstep on scenario time: bus faults measured exactly.

The bench runs the two processes on a real bus, where every bound is at the mercy of the
scheduler of a loaded machine. Here the same two cores — ``EmulatorCore`` (plant, sensors,
steppers, fault injector) and the daemon's ``DaemonCore`` (supervision, step, encoding) — meet
without a bus: tick n's frames (sample set n at t_n = n × 2 ms, faults applied, in a seeded
random order so that garbage lands between the real frames as from an independent node; so
VehicleMotion may follow the sample set of its tick, which then steps with the speed before it,
where the emulator process sends it first) go
through ``DaemonCore.process`` at t_n + 0.3 ms, ``DaemonCore.tick`` runs at t_n + 0.3 ms and
t_n + 1.3 ms (the loop's 1 ms receive timeout), and the commands reach the emulator at tick
n + 1 (as on the bench: bus latency well under one period).

Measured per run (:class:`LockstepResult`): DamperCommands, those in FAILSAFE mode, those with
any corner in fail-safe, commands outside 0..8 or with a bad CRC, steps computed from a
frame that failed a check (checked independently: both frames behind every step are
re-checked for DLC and CRC, and none may be one the supervisor rejected), heave RMS of the
plant, the daemon's reject counts, and the command times for reaction and recovery bounds.
"""

from __future__ import annotations

import logging
import random
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from affosmc.daemon.loop import DaemonCore, core_from_settings
from affosmc.daemon.settings import parse_settings as parse_daemon_settings
from affosmc.daemon.supervision import IMPLAUSIBLE
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.e2e import profile2_ok
from affosmc.emulator import trace as TR
from affosmc.emulator.hil import SENSOR_PERIOD_S
from affosmc.emulator.process import EmulatorCore
from affosmc.emulator.scenario import Scenario
from affosmc.emulator.settings import parse_settings as parse_emulator_settings
from affosmc.tools import bench

LOG = logging.getLogger(__name__)

PERIOD_S = SENSOR_PERIOD_S
LATENCY_S = 0.0003  # s, frame sent → processed by the daemon (the hub's one-way figure)
LOOP_TIMEOUT_S = 0.001  # s, the daemon loop's receive timeout: one more tick() per period
BUS = {"interface": "virtual", "channel": "lockstep"}  # never opened
# The strict rule before the E2E state machine: any error fails every corner, 25 good in a row recover.
STRICT = {"e2e_window": 25, "e2e_max_errors_valid": 0, "e2e_max_errors_invalid": 0, "e2e_results": "frame"}
# The E2E state machine with one window entry per received frame (before per-cycle results).
PER_FRAME = {"e2e_results": "frame"}
FAILSAFE = int(registry.ControllerMode.FAILSAFE)
INIT = int(registry.ControllerMode.INIT)  # fail-safe steps before the first valid sample


@dataclass
class LockstepResult:
    """What one lockstep run measured (see the module doc)."""

    commands: int = 0
    failsafe_mode: int = 0  # DamperCommands with CtrlMode FAILSAFE (or INIT: never valid yet)
    corner_failsafe: int = 0  # DamperCommands with at least one corner in fail-safe (FAILSAFE included)
    outside_range: int = 0  # DamperCommands with a step outside 0..8 or a bad CRC
    from_failed_frame: int = 0  # steps whose sample set came from a frame that failed a check
    steps: int = 0
    heave_rms_mps2: float = 0.0
    rejected: dict[str, int] = field(default_factory=dict)
    e2e_invalid_events: dict[str, int] = field(default_factory=dict)
    injected: int = 0  # frames the faults altered, dropped or added
    # One row per DamperCommand: time s, CtrlMode, corners valid (0..4).
    command_log: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def failsafe_share(self) -> float:
        return self.failsafe_mode / max(self.commands, 1)

    @property
    def corner_failsafe_share(self) -> float:
        return self.corner_failsafe / max(self.commands, 1)

    def first_command_after(self, t_s: float, failsafe: bool) -> float | None:
        """Time of the first command at or after ``t_s`` in FAILSAFE mode (``failsafe``) or with every corner valid."""
        log = self.command_log
        sel = log[:, 0] >= t_s - 1e-9
        sel &= (log[:, 1] == FAILSAFE) if failsafe else (log[:, 2] == 4)
        idx = np.nonzero(sel)[0]
        return float(log[idx[0], 0]) if idx.size else None


class _Watch:
    """Independent check of what every step was computed from."""

    def __init__(self, ctl: DaemonCore) -> None:
        sup = ctl.sup
        self.sup = sup
        self.codecs = {s.codec.frame_id: s.codec for s in (sup.accel, sup.stroke)}
        self.failed: deque[int] = deque(maxlen=4096)  # id() of frames the supervisor rejected
        self.keep: deque[Any] = deque(maxlen=4096)  # keeps those frames alive so their id() stays theirs
        self.violations = 0

    def rejected_frames(self) -> int:
        """Frame-level rejects so far (an implausible corner value is not its frame failing)."""
        return self.sup.rejected_total - self.sup.rejected[IMPLAUSIBLE]

    def fed(self, msg: Any, rejected_before: int) -> None:
        if self.rejected_frames() != rejected_before:
            self.failed.append(id(msg))
            self.keep.append(msg)

    def step_ran(self) -> None:
        for stream in (self.sup.accel, self.sup.stroke):
            msg = stream.frame
            codec: FrameCodec = stream.codec
            data = bytes(msg.data) if msg is not None else b""
            if (msg is None or id(msg) in self.failed or len(data) != codec.dlc
                    or not profile2_ok(data, codec.data_id)):
                self.violations += 1
                return


def _stamp(frames: list[can.Message], now_s: float, record: list[can.Message] | None) -> None:
    for msg in frames:
        msg.timestamp = now_s
    if record is not None:
        record.extend(frames)


def daemon_settings(law: str = "affosmc", supervision: Mapping[str, Any] | None = None,
                    timeout_periods: int | None = bench.REMOTE_SENSOR_TIMEOUT_PERIODS,
                    gains: Mapping[str, float] | None = None) -> dict[str, Any]:
    """The bench's daemon settings (sensor timeout of the hub transport by default) plus ``supervision``
    and ``gains`` (over the law's own)."""
    cfg = bench.daemon_config(BUS, law, stats_file=None, sensor_timeout_periods=timeout_periods,  # type: ignore[arg-type]
                              gains=gains)
    cfg["run"]["stats_file"] = None
    cfg["supervision"] = {**cfg.get("supervision", {}), **dict(supervision or {})}
    return parse_daemon_settings(cfg)


class _CommandTally:
    """The DamperCommands the daemon sent: logged from the start, counted from ``count_from_s``."""

    def __init__(self, ctl: DaemonCore, count_from_s: float) -> None:
        self.ctl = ctl
        self.codec = ctl.cmd
        self.step_idx = [self.codec.index(s) for s in registry.corner_signals(registry.TARGET_STEP)]
        self.mode_idx = self.codec.index(registry.mode_signal(registry.DAMPER_COMMAND))
        self.count_from_s = count_from_s
        self.log: list[tuple[float, int, int]] = []  # time s, CtrlMode, corners valid

    def add(self, res: LockstepResult, sent: Sequence[can.Message], n: int) -> None:
        """The commands among ``sent`` in the daemon's period after tick n."""
        for msg in sent:
            if msg.arbitration_id != self.codec.frame_id:
                continue
            values, _counter, crc_ok = self.codec.decode(bytes(msg.data))
            steps = values[self.step_idx]
            mode = int(values[self.mode_idx])
            valid = int(self.ctl.sup.valid.sum())
            self.log.append((n * PERIOD_S + LATENCY_S, mode, valid))
            if n * PERIOD_S < self.count_from_s:
                continue
            res.commands += 1
            res.failsafe_mode += mode in (FAILSAFE, INIT)
            res.corner_failsafe += valid < 4
            res.outside_range += (not crc_ok) or bool(np.any((steps < 0) | (steps > 8)))


def run_lockstep(faults: Sequence[Mapping[str, Any]] = (), supervision: Mapping[str, Any] | None = None,
                 speed_kmh: float = 20.0, duration_s: float = 20.0, seed: int = 1, law: str = "affosmc",
                 order_seed: int = 0, count_from_s: float = 0.5,
                 record: list[can.Message] | None = None, gains: Mapping[str, float] | None = None) -> LockstepResult:
    """One scenario with ``faults`` (emulator fault entries) through both cores; see the module doc.

    Commands are counted from ``count_from_s`` on (the first 50 ms are INIT by design).
    ``record``: every frame the daemon received and sent is appended, stamped with the time the
    daemon processed or sent it (a log that ``affosmc replay`` reads). ``gains``: over the law's own.
    """
    scenario = Scenario(duration_s=duration_s, speeds_kmh=(speed_kmh,), seed=seed)
    core = _emulator_core(scenario, speed_kmh, faults)
    ctl = core_from_settings(daemon_settings(law, supervision, gains=gains))
    ctl.warm_up()
    watch = _Watch(ctl)
    commands = _CommandTally(ctl, count_from_s)
    rng = random.Random(order_seed)
    res = LockstepResult()
    received: list[can.Message] = []
    for n in range(core.n_samples):
        frames = core.tick(n, received)
        rng.shuffle(frames)
        received = _daemon_period(ctl, watch, res, frames, n, record)
        commands.add(res, received, n)
    _finish(res, scenario, core, ctl, watch)
    res.command_log = np.array(commands.log) if commands.log else np.zeros((0, 3))
    return res


def _emulator_core(scenario: Scenario, speed_kmh: float, faults: Sequence[Mapping[str, Any]]) -> EmulatorCore:
    """The bench's emulator settings for ``scenario`` with ``faults``: no trace file, no start delay."""
    e_cfg = bench.emulator_config(BUS, scenario, speed_kmh, trace_file=None, faults=faults)  # type: ignore[arg-type]
    e_cfg["trace_file"] = None
    e_cfg["start_delay_s"] = 0.0
    return EmulatorCore(parse_emulator_settings(e_cfg))


def _daemon_period(ctl: DaemonCore, watch: _Watch, res: LockstepResult, frames: Sequence[can.Message], n: int,
                   record: list[can.Message] | None) -> list[can.Message]:
    """Tick n's frames through the daemon 1 us apart from t_n + LATENCY_S, its timers after each and
    once more a receive timeout later; every frame it sent (to the emulator's tick n + 1)."""
    t = n * PERIOD_S + LATENCY_S
    out: list[can.Message] = []
    for i, msg in enumerate(frames):
        now = t + i * 1e-6
        msg.timestamp = now
        if record is not None:
            record.append(msg)
        before_rej, before_samples = watch.rejected_frames(), ctl.sup.samples
        sent = ctl.process(now, msg)
        watch.fed(msg, before_rej)
        if ctl.sup.samples != before_samples:
            res.steps += 1
            watch.step_ran()
        sent += ctl.tick(now)
        _stamp(sent, now, record)
        out.extend(sent)
    late = t + LOOP_TIMEOUT_S
    sent = ctl.tick(late)
    _stamp(sent, late, record)
    out.extend(sent)
    return out


def _finish(res: LockstepResult, scenario: Scenario, core: EmulatorCore, ctl: DaemonCore, watch: _Watch) -> None:
    """The run's plant heave RMS after the settle time, the daemon's rejects, the faults' count."""
    settle = min(round(scenario.settle_s / PERIOD_S), core.n_samples // 2)
    heave = core.trace[settle:, TR.T_HEAVE]
    res.heave_rms_mps2 = float(np.sqrt(np.mean(heave ** 2)))
    res.from_failed_frame = watch.violations
    res.rejected = dict(ctl.sup.rejected)
    res.e2e_invalid_events = ctl.sup.invalid_events()
    res.injected = sum(f.injected for f in core.faults.faults)
