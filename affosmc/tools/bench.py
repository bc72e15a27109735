"""``affosmc bench``: emulator and daemon as two real processes on one bus, measured from the log.

For every controller and speed: write a daemon and an emulator configuration into the run's
directory, start a recorder (candump -L file ``run.log``), start the daemon
(``python -m affosmc daemon``), wait until it talks on the bus, start the emulator
(``python -m affosmc emulator``), wait for the scenario to end, stop the daemon with SIGTERM
and check both exit statuses. The comfort table is computed from the log (travel, steps,
tracking) and the emulator's truth trace (body motion at 500 Hz, tyre load); the loop figures
come from the daemon's stats file; frames lost (counter gaps) and the bus load from the log.
Next to every row the same scenario is run through ``affosmc sim`` and the heave RMS ratio
printed: the bench must reproduce the simulator (1 % passive, 5 % controlled).

Runs are sequential (two processes per run already share the machine's cores).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import resource
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from affosmc.base import realtime
from affosmc.base.config import ConfigError
from affosmc.base.exits import EX_CONFIG, EX_FAIL, EX_OK, EX_UNAVAILABLE, EX_USAGE
from affosmc.base.gains import load_gains_file
from affosmc.base.laws import BOUNDS, CONTROLLERS, HAS_REFERENCE, ONLINE, PASSIVE, REFERENCE
from affosmc.daemon.settings import controller_params
from affosmc.daemon.settings import parse_settings as parse_daemon_settings
from affosmc.daemon.supervision import SupervisionConfig
from affosmc.dbc import registry
from affosmc.emulator.scenario import Scenario
from affosmc.emulator.settings import fault_arg
from affosmc.tools import sim
from affosmc.tools.canlog import NotALogError, Recorder, time_scale_arg
from affosmc.tools.figures import write_plots
from affosmc.tools.inspect import LogAnalysis, analyse_file, load_truth, log_metrics, log_trace
from affosmc.tools.metrics import fill_gap_closed, format_table
from affosmc.tools.transport import REMOTE, SOCKETCAN, Transport, TransportError, select_transport, stop_process

DEFAULT_DURATION_S = 20.0  # s per run: modest, the machine has two cores
BENCH_MEMORY_GB = (0.23, 1.0e-3)  # GB, and GB per second of a run: the bench's peak (tools.sim.MAX_DURATION_S)
DAEMON_READY_TIMEOUT_S = 120.0  # s until the daemon's first frame (numba compiles on a cold cache)
EMULATOR_GRACE_S = 120.0  # s beyond the scenario for the emulator to start and finish
STOP_TIMEOUT_S = 10.0  # s after SIGTERM
TAIL_S = 0.3  # s recorded after the daemon stopped (its final fail-safe command)
COLD_COMPILE_S = 7.0  # s, both processes compiling their kernels on an empty cache (measured)
RUN_OVERHEAD_S = 4.0  # s of wall time per run besides the scenario: start-up, stop, log analysis
PRE_ROLL_S = 1.0  # s of the car at rest on the bus before the scenario: the link and both loops settle
TOLERANCE_PASSIVE = 0.01  # heave RMS bench / sim - 1
TOLERANCE_CONTROLLED = 0.05


class BenchError(RuntimeError):
    """A run could not be completed (a process failed, the daemon never came up)."""


@dataclass
class RunResult:
    """One bench run: where its files are and what was measured."""

    controller: str
    speed_kmh: float
    directory: Path
    transport: str
    row: dict[str, Any] = field(default_factory=dict)
    loop: dict[str, Any] = field(default_factory=dict)
    daemon_stats: dict[str, Any] = field(default_factory=dict)
    emulator_summary: dict[str, Any] = field(default_factory=dict)
    analysis: LogAnalysis | None = None
    exit_codes: dict[str, int] = field(default_factory=dict)
    sim_heave_rms_mps2: float | None = None
    trace: Any = None
    cpu_s: dict[str, float] = field(default_factory=dict)  # CPU s of each process over its life; "wall" s
    time_scale: float = 1.0  # wall s per scenario s of this run
    rig_stall: dict[str, Any] | None = None  # the emulator's own stall that explains every fail-safe command
    window_s: tuple[float, float] | None = None  # the scenario's start and end in log time (wall s)
    repeated: RunResult | None = None  # the run this one repeats, disturbed by a stall of the emulator

    @property
    def log(self) -> Path:
        return self.directory / "run.log"

    @property
    def heave_ratio(self) -> float | None:
        bench = self.row.get("heave_rms_mps2")
        if bench is None or not self.sim_heave_rms_mps2:
            return None
        return float(bench) / self.sim_heave_rms_mps2

    def json(self) -> dict[str, Any]:
        return {
            "controller": self.controller, "speed_kmh": self.speed_kmh, "transport": self.transport,
            "log": str(self.log), "busload_percent": self.analysis.busload_percent if self.analysis else None,
            "loop": self.loop, "metrics": self.row, "sim_heave_rms_mps2": self.sim_heave_rms_mps2,
            "heave_ratio": self.heave_ratio, "exit_codes": self.exit_codes,
            "rejected": self.daemon_stats.get("rejected"),
            "commands": self.emulator_summary.get("commands"),
            "time_scale": self.time_scale, "rig_stall": self.rig_stall,
            "emulator_lateness_histogram_ms": self.emulator_summary.get("lateness_histogram_ms"),
            "repeats": self.repeated.json() if self.repeated is not None else None,
        }


def run_name(controller: str, speed_kmh: float) -> str:
    return f"{controller}-{speed_kmh:g}kmh".replace(".", "p")


# Over the loopback hub (TCP, websockets) a frame sometimes reaches the daemon ~7 ms late on a busy
# machine although the hub relayed it on time; a CAN bus has no such jitter. The bench's daemon
# therefore waits 10 sensor periods (21 ms, still well inside the actuators' 50 ms command
# timeout) before a sensor timeout on that transport; on socketcan it keeps the default.
REMOTE_SENSOR_TIMEOUT_PERIODS = 10
# SCHED_FIFO asked for the daemon, below the emulator's (one warning where refused), as on a car.
DAEMON_FIFO_PRIORITY = 8


def daemon_config(bus: dict[str, Any], controller: str, stats_file: Path, time_scale: float = 1.0,
                  sensor_timeout_periods: int | None = None, gains: Mapping[str, float] | None = None
                  ) -> dict[str, Any]:
    """The daemon's configuration for one run (``gains``: over the law's own, as ``controller.gains``)."""
    law: dict[str, Any] = {"law": controller, **({"gains": dict(gains)} if gains else {})}
    cfg: dict[str, Any] = {"bus": dict(bus), "controller": law,
                           "realtime": {"sched_fifo_priority": DAEMON_FIFO_PRIORITY},
                           "logging": {"level": "info", "stats_interval_s": 5.0},
                           "run": {"stats_file": str(stats_file), "time_scale": time_scale}}
    if sensor_timeout_periods is not None:
        cfg["supervision"] = {"sensor_timeout_periods": sensor_timeout_periods}
    return cfg


EMULATOR_FIFO_PRIORITY = 10  # SCHED_FIFO priority asked for the emulator process
# The loopback hub relays every frame and the recorder is one more of its clients: both real-time too,
# below the two processes they serve, or on a 2-core machine the daemon and the emulator (FIFO) starve
# the relay and a late frame becomes a sensor timeout, a fail-safe command.
HUB_FIFO_PRIORITY = 5
RECORDER_FIFO_PRIORITY = 4


def emulator_config(bus: dict[str, Any], scenario: Scenario, speed_kmh: float, trace_file: Path,
                    faults: Sequence[dict[str, Any]] = (), time_scale: float = 1.0) -> dict[str, Any]:
    """The emulator's configuration for one run: ``PRE_ROLL_S`` at rest, then the scenario (and ``faults``)."""
    # SCHED_FIFO keeps the plant's 2 ms ticks on time on a busy machine (one warning where refused).
    return {"bus": dict(bus), "truth": True, "trace_file": str(trace_file), "start_delay_s": PRE_ROLL_S,
            "realtime": {"sched_fifo_priority": EMULATOR_FIFO_PRIORITY}, "time_scale": time_scale,
            "scenario": {"road": scenario.road, "speed_kmh": float(speed_kmh), "duration_s": scenario.duration_s,
                         "seed": scenario.seed, "load_kg": scenario.load_kg,
                         "damper_deviation": scenario.damper_deviation, "friction_n": scenario.friction_n},
            "faults": [dict(f) for f in faults]}


def _write_yaml(path: Path, data: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _spawn(subcommand: str, config: Path, log_path: Path) -> subprocess.Popen[bytes]:
    """``python -m affosmc SUBCOMMAND``, started at normal scheduling (each process makes itself
    real-time once it has started up, never its imports and kernel loading)."""
    with open(log_path, "wb") as err, realtime.ordinary_while():
        return subprocess.Popen([sys.executable, "-m", "affosmc", subcommand, "--config", str(config)],
                                stdin=subprocess.DEVNULL, stdout=err, stderr=subprocess.STDOUT)


def _children_cpu_s() -> float:
    """User + system CPU seconds of all reaped children of this process."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(ru.ru_utime + ru.ru_stime)


def _tail(path: Path, lines: int = 5) -> str:
    try:
        return " | ".join(path.read_text(errors="replace").strip().splitlines()[-lines:])
    except OSError:
        return ""


def _wait_for_frame(recorder: Recorder, frame_id: int, proc: subprocess.Popen[bytes], timeout_s: float,
                    err_log: Path) -> None:
    """Block until the recorder has seen ``frame_id`` (the daemon is in its loop)."""
    deadline = time.monotonic() + timeout_s
    while not recorder.seen(frame_id):
        if proc.poll() is not None:
            raise BenchError(f"daemon exited with status {proc.returncode} before sending: {_tail(err_log)}")
        if time.monotonic() > deadline:
            raise BenchError(f"daemon sent nothing within {timeout_s:g} s: {_tail(err_log)}")
        time.sleep(0.02)


def failsafe_commands(analysis: LogAnalysis, start_s: float, end_s: float) -> int:
    """DamperCommands in FAILSAFE mode between ``start_s`` and ``end_s`` (log time): daemon-side timeouts."""
    cmd = analysis.series[registry.DAMPER_COMMAND]
    col = registry.spec(registry.DAMPER_COMMAND).signals.index(registry.mode_signal(registry.DAMPER_COMMAND))
    inside = (cmd.t_s >= start_s) & (cmd.t_s <= end_s)
    return int(np.sum(cmd.values[inside, col] == int(registry.ControllerMode.FAILSAFE)))


def _loop_figures(stats: dict[str, Any], analysis: LogAnalysis) -> dict[str, Any]:
    keys = ("latency_p50_us", "latency_p99_us", "latency_max_us", "period_jitter_p99_us", "samples_missed")
    loop: dict[str, Any] = {k: stats.get(k) for k in keys}
    loop["frames_lost"] = sum(s.frames_lost for s in analysis.stats.values())
    loop["frames_lost_by_message"] = {n: s.frames_lost for n, s in analysis.stats.items() if s.frames_lost}
    for k in ("samples", "commands_sent", "loop_rate_hz", "cpu_s"):
        loop[k] = stats.get(k)
    return loop


Monitor = Callable[[dict[str, int]], None]  # called with {"daemon": pid, "emulator": pid} while a run goes
MONITOR_INTERVAL_S = 0.5  # s between monitor calls


def _wait_emulator(emulator: subprocess.Popen[bytes], pids: dict[str, int], timeout_s: float,
                   monitor: Monitor | None) -> int:
    """The emulator's exit status; ``monitor(pids)`` every ``MONITOR_INTERVAL_S`` until then."""
    if monitor is None:
        return emulator.wait(timeout_s)
    deadline = time.monotonic() + timeout_s
    while True:
        monitor(pids)
        try:
            return emulator.wait(min(MONITOR_INTERVAL_S, max(deadline - time.monotonic(), 0.0)))
        except subprocess.TimeoutExpired:
            if time.monotonic() >= deadline:
                raise


def _write_configs(transport: Transport, controller: str, speed_kmh: float, scenario: Scenario, directory: Path,
                   stats_file: Path, trace_file: Path, faults: Sequence[dict[str, Any]], time_scale: float
                   ) -> tuple[Path, Path]:
    """The run's daemon.yaml and emulator.yaml in ``directory``; a previous run's stats and trace files removed."""
    for stale in (stats_file, trace_file):
        stale.unlink(missing_ok=True)
    timeout_periods = REMOTE_SENSOR_TIMEOUT_PERIODS if transport.kind == REMOTE else None
    # absolute: a relative path in a config file is taken from the file's folder, not from here
    d_cfg = _write_yaml(directory / "daemon.yaml",
                        daemon_config(transport.bus_config, controller, stats_file.absolute(), time_scale,
                                      timeout_periods, scenario.gains))
    e_cfg = _write_yaml(directory / "emulator.yaml",
                        emulator_config(transport.bus_config, scenario, speed_kmh, trace_file.absolute(), faults,
                                        time_scale))
    return d_cfg, e_cfg


def bench_run(transport: Transport, controller: str, speed_kmh: float, scenario: Scenario, out_dir: Path,
              faults: Sequence[dict[str, Any]] = (), monitor: Monitor | None = None,
              time_scale: float = 1.0) -> RunResult:
    """One bench run; raises BenchError when a process fails.

    ``faults``: emulator fault entries (validated like its config's ``faults``); ``monitor`` is
    called with the two processes' PIDs about every 0.5 s while the emulator runs.
    """
    directory = out_dir / run_name(controller, speed_kmh)
    directory.mkdir(parents=True, exist_ok=True)
    result = RunResult(controller, speed_kmh, directory, transport.kind, time_scale=time_scale)
    stats_file = directory / "daemon-stats.json"
    trace_file = directory / "emulator-trace.npz"
    d_cfg, e_cfg = _write_configs(transport, controller, speed_kmh, scenario, directory, stats_file, trace_file,
                                  faults, time_scale)
    label = "remote0" if transport.kind == REMOTE else str(transport.bus_config["channel"])
    daemon: subprocess.Popen[bytes] | None = None
    emulator: subprocess.Popen[bytes] | None = None
    others: dict[int, str] = {}  # other real-time processes seen on the machine while the emulator ran
    ours = {os.getpid(), transport.server.pid if transport.server is not None else 0}

    def watch(pids: dict[str, int]) -> None:
        others.update(realtime.realtime_processes({*ours, *pids.values()}))
        if monitor is not None:
            monitor(pids)

    with realtime.fifo_while(RECORDER_FIFO_PRIORITY):  # the recorder's thread inherits it, this one not after
        recorder = Recorder(transport.bus_config, result.log, channel=label)
    with recorder:
        try:
            t_start = time.monotonic()
            daemon = _spawn("daemon", d_cfg, directory / "daemon.log")
            _wait_for_frame(recorder, registry.spec(registry.DAMPER_COMMAND).frame_id, daemon,
                            DAEMON_READY_TIMEOUT_S, directory / "daemon.log")
            emulator = _spawn("emulator", e_cfg, directory / "emulator.log")
            cpu0 = _children_cpu_s()
            try:
                result.exit_codes["emulator"] = _wait_emulator(
                    emulator, {"daemon": daemon.pid, "emulator": emulator.pid},
                    (scenario.duration_s + PRE_ROLL_S) * time_scale + EMULATOR_GRACE_S, watch)
            except subprocess.TimeoutExpired:
                raise BenchError(f"emulator still running {EMULATOR_GRACE_S:g} s after the scenario") from None
            cpu1 = _children_cpu_s()
            result.exit_codes["daemon"] = stop_process(daemon, STOP_TIMEOUT_S)
            result.cpu_s = {"emulator": cpu1 - cpu0, "daemon": _children_cpu_s() - cpu1,
                            "wall": time.monotonic() - t_start}
            time.sleep(TAIL_S)
        finally:
            for proc in (emulator, daemon):
                if proc is not None and proc.poll() is None:
                    stop_process(proc, STOP_TIMEOUT_S)
    for name, code in result.exit_codes.items():
        if code != 0:
            raise BenchError(f"{name} exited with status {code}: {_tail(directory / f'{name}.log')}")
    _evaluate(result, stats_file, trace_file, scenario, time_scale)
    result.loop["foreign_realtime"] = [f"pid {pid} {what}" for pid, what in sorted(others.items())]
    return result


def _evaluate(result: RunResult, stats_file: Path, trace_file: Path, scenario: Scenario,
              time_scale: float = 1.0) -> None:
    try:
        result.daemon_stats = json.loads(stats_file.read_text())
    except (OSError, ValueError) as exc:
        raise BenchError(f"no daemon stats file {stats_file}: {exc}") from exc
    truth = load_truth(trace_file)
    result.emulator_summary = truth.summary
    try:
        result.analysis = analyse_file(result.log, time_scale)
    except NotALogError as exc:  # the recorder wrote no frame
        raise BenchError(str(exc)) from exc
    try:
        trace, sources = log_trace(result.analysis, truth, controller=result.controller,
                                   speed_kmh=result.speed_kmh, road=scenario.road, time_scale=time_scale)
        result.trace = trace
        result.row = log_metrics(trace, sources, scenario.settle_s)
    except ValueError as exc:  # too few sensor frames recorded, or a scenario cut short
        raise BenchError(f"{result.log}: no comfort metrics: {exc}") from exc
    if result.controller not in HAS_REFERENCE:
        result.row["tracking_rms_mps2"] = None
    result.loop = _loop_figures(result.daemon_stats, result.analysis)
    start = float(result.analysis.series[registry.EMU_TRUTH].t_s[0]) if trace.t_s.size else 0.0
    # The scenario ends with its last sample set: the fail-safe commands after it (sensors gone
    # when the emulator stops) are not starvation, even when the first truth frame came in late.
    sensors = result.analysis.series[registry.SENSOR_ACCEL].t_s
    end = min(start + scenario.duration_s * time_scale, float(sensors[-1]) if sensors.size else start)
    result.window_s = (start, end)
    result.loop["failsafe_commands_in_scenario"] = failsafe_commands(result.analysis, start, end)
    result.loop["emulator_max_lateness_ms"] = 1e3 * float(result.emulator_summary.get("max_lateness_s") or 0.0)
    timeout_s = sensor_timeout_s(result.transport)
    result.rig_stall = rig_stall(result.analysis, result.emulator_summary.get("stalls") or [], start, end,
                                 timeout_s, time_scale, result.daemon_stats.get("late_timeout_events") or [])


def sensor_timeout_s(transport_kind: str) -> float:
    """The bench's daemon's sensor timeout on ``transport_kind`` (scenario s): (periods + 0.5) sample periods."""
    periods = REMOTE_SENSOR_TIMEOUT_PERIODS if transport_kind == REMOTE else SupervisionConfig().sensor_timeout_periods
    return (periods + 0.5) * registry.spec(registry.SENSOR_ACCEL).cycle_time_s


# After a sensor gap the daemon sends fail-safe commands until the streams are valid again: its
# state machines need recover_good_samples sample sets (50 ms by default); scenario s, with margin.
RECOVERY_S = 2 * SupervisionConfig().recover_good_samples * registry.spec(registry.SENSOR_ACCEL).cycle_time_s


def longest_sensor_gap(analysis: LogAnalysis, start_s: float, end_s: float) -> tuple[float, float, str]:
    """The longest gap between two frames of one sensor message inside the scenario: (wall s, its start, message)."""
    best = (0.0, start_s, "")
    for name in (registry.SENSOR_ACCEL, registry.SENSOR_STROKE):
        t = analysis.series[name].t_s
        t = t[(t >= start_s) & (t <= end_s)]
        if t.size > 1:
            i = int(np.argmax(np.diff(t)))
            if t[i + 1] - t[i] > best[0]:
                best = (float(t[i + 1] - t[i]), float(t[i]), name)
    return best


def failsafe_evidence(r: RunResult) -> str:
    """What a run's records say about its fail-safe commands, when the rig does not explain them.

    When they came (scenario s), the longest sensor gap on the bus against the daemon's timeout, the
    emulator's worst lateness, the daemon's timeouts withdrawn as late and its largest command latency, and the
    run's directory, so a failed run on a shared machine says whether the sensors, the hub or the daemon
    was late after its files are gone.
    """
    if r.analysis is None or r.window_s is None:
        return f"no log analysed; files in {r.directory}"
    start, end = r.window_s
    cmd = r.analysis.series[registry.DAMPER_COMMAND]
    col = registry.spec(registry.DAMPER_COMMAND).signals.index(registry.mode_signal(registry.DAMPER_COMMAND))
    inside = (cmd.t_s >= start) & (cmd.t_s <= end) & (cmd.values[:, col] == int(registry.ControllerMode.FAILSAFE))
    t_fs = (cmd.t_s[inside] - start) / r.time_scale
    gap_s, gap_at, name = longest_sensor_gap(r.analysis, start, end)
    timeout_ms = 1e3 * sensor_timeout_s(r.transport)
    parts = []
    if t_fs.size:
        parts.append(f"fail-safe commands {t_fs[0]:.3f}-{t_fs[-1]:.3f} s into the scenario")
    parts.append(f"longest sensor gap on the bus {1e3 * gap_s:.1f} ms wall ({1e3 * gap_s / r.time_scale:.1f} ms "
                 f"scenario, the timeout {timeout_ms:.1f} ms) in {name or 'no sensor message'} at "
                 f"{(gap_at - start) / r.time_scale:.3f} s")
    parts.append(f"the emulator at most {float(r.loop.get('emulator_max_lateness_ms') or 0.0):.1f} ms late")
    parts.append(f"{len(r.daemon_stats.get('late_timeout_events') or [])} daemon timeouts withdrawn as late")
    if r.daemon_stats.get("latency_max_us") is not None:
        parts.append(f"the daemon's largest command latency (sensor frame on the bus to its command) "
                     f"{1e-3 * float(r.daemon_stats['latency_max_us']):.1f} ms")
    parts.append(f"files in {r.directory}")
    return "; ".join(parts)


def _bus_gaps(analysis: LogAnalysis, start_s: float, end_s: float, min_gap_s: float) -> list[tuple[float, float]]:
    """(start, end) log times of the sensor streams' gaps of at least ``min_gap_s`` inside the scenario."""
    gaps: list[tuple[float, float]] = []
    for name in (registry.SENSOR_ACCEL, registry.SENSOR_STROKE):
        t = analysis.series[name].t_s
        t = t[(t >= start_s - min_gap_s) & (t <= end_s)]
        wide = np.nonzero(np.diff(t) >= min_gap_s)[0]
        gaps.extend((float(t[i]), float(t[i + 1])) for i in wide)
    return gaps


def rig_stall(analysis: LogAnalysis, stalls: Sequence[dict[str, Any]], start_s: float, end_s: float,
              timeout_s: float, time_scale: float = 1.0,
              late: Sequence[dict[str, Any]] = ()) -> dict[str, Any] | None:
    """What explains every fail-safe command of the scenario, when the rig does, else None.

    The rig is the emulator and the bus (the loopback hub, which stamps each frame as it takes it).
    Three records of a sensor gap at least the daemon's sensor timeout long (``timeout_s`` scenario s):
    the emulator's own ``stalls`` (summary: its first late tick after one on time, lateness + one
    period of gap, ending at its wall time); the gaps between the sensor frames' bus timestamps in
    the log; and the daemon's timeouts withdrawn as ``late`` (its stats' ``late_timeout_events``:
    the frames were on the bus in time but not yet in the daemon's socket when its clock's timeout
    fired — the daemon looks once more before it applies one — so the hub held them on the way to
    the daemon). Each explains the fail-safe commands from the gap's start to ``RECOVERY_S`` after
    its end: the sensors did not reach the daemon, so the daemon did right. A fail-safe command
    outside every such window is the daemon's and is not explained. The result names the longest
    gap and, when the emulator was late for it, the emulator's stall (``late_ms``, ``ran_ms``,
    ``queued_ms``, ``tick``), or the hold of a late timeout (``held_ms``, ``by`` ``"late"``).
    """
    period = registry.spec(registry.SENSOR_ACCEL).cycle_time_s
    cmd = analysis.series[registry.DAMPER_COMMAND]
    col = registry.spec(registry.DAMPER_COMMAND).signals.index(registry.mode_signal(registry.DAMPER_COMMAND))
    inside = (cmd.t_s >= start_s) & (cmd.t_s <= end_s) & (cmd.values[:, col] == int(registry.ControllerMode.FAILSAFE))
    t_fs = cmd.t_s[inside]
    if t_fs.size == 0:
        return None
    # wall start, end, what it is ("emulator", "bus", "late") and its record
    windows: list[tuple[float, float, str, dict[str, Any] | None]] = []
    for st in stalls:
        gap_s = (float(st["late_ms"]) * 1e-3 + period) * time_scale
        if gap_s >= timeout_s * time_scale:
            windows.append((float(st["wall_time_s"]) - gap_s, float(st["wall_time_s"]), "emulator", dict(st)))
    windows += [(t0, t1, "bus", None) for t0, t1 in _bus_gaps(analysis, start_s, end_s, timeout_s * time_scale)]
    for ev in late:
        t0, t1 = float(ev["last_frame_s"]), float(ev["read_s"])
        if t1 - t0 >= timeout_s * time_scale:
            windows.append((t0, t1, "late", dict(ev)))
    explained = np.zeros(t_fs.size, dtype=bool)
    longest: tuple[float, float, str, dict[str, Any] | None] | None = None
    for w in windows:
        hit = (t_fs >= w[0]) & (t_fs <= w[1] + RECOVERY_S * time_scale)
        if hit.any():
            explained |= hit
            if longest is None or w[1] - w[0] > longest[1] - longest[0]:
                longest = w
    if longest is None or not explained.all():
        return None
    t0, t1, kind, record = longest
    out: dict[str, Any] = {"gap_ms": round((t1 - t0) / time_scale * 1e3, 3), "wall_time_s": round(t1, 4),
                           "timeout_ms": round(timeout_s * 1e3, 3), "failsafe_commands": int(t_fs.size),
                           "late_ms": 0.0, "ran_ms": 0.0, "queued_ms": 0.0, "tick": None, "by": "bus"}
    if kind == "late" and record is not None:
        out.update(by="late", held_ms=float(record["held_ms"]), message=record["message"])
        return out
    emu = record
    if kind == "bus":  # a gap on the bus: was the emulator late inside it? (the longest of its stalls that were)
        inside_gap = [st for st in stalls if t0 <= float(st["wall_time_s"]) <= t1 + period * time_scale]
        emu = dict(max(inside_gap, key=lambda st: float(st["late_ms"]))) if inside_gap else None
    if emu is not None:
        out.update({k: emu[k] for k in ("late_ms", "ran_ms", "queued_ms", "tick")}, by="emulator")
    return out


# --------------------------------------------------------------------------------------------------
# The study
# --------------------------------------------------------------------------------------------------


def sim_rows(controllers: list[str], scenario: Scenario) -> dict[tuple[str, float], dict[str, Any]]:
    """``affosmc sim`` rows of the same scenario, by (controller, speed)."""
    rows, _ = sim.run_study(list(dict.fromkeys([*controllers, *PASSIVE, REFERENCE])), scenario)
    return {(r["controller"], float(r["speed_kmh"])): r for r in rows}


def tolerance(controller: str) -> float:
    return TOLERANCE_PASSIVE if controller in PASSIVE else TOLERANCE_CONTROLLED


def bench_table(results: list[RunResult], sims: dict[tuple[str, float], dict[str, Any]],
                with_reference: bool) -> list[dict[str, Any]]:
    """Bench rows (plus the simulator-only active-skyhook row) with gap_closed filled in."""
    rows: list[dict[str, Any]] = []
    for speed in sorted({r.speed_kmh for r in results}):
        for r in (x for x in results if x.speed_kmh == speed):
            rows.append(r.row)
        ref = sims.get((REFERENCE, float(speed)))
        if with_reference and ref is not None:
            rows.append({**ref, "controller": f"{REFERENCE} (sim)"})
    # gap_closed needs the reference under its own name; compute on copies, then copy back
    work = [dict(r, controller=REFERENCE) if str(r["controller"]).startswith(REFERENCE) else dict(r)
            for r in rows]
    if not with_reference:
        work += [dict(sims[(REFERENCE, float(s))]) for s in sorted({r.speed_kmh for r in results})
                 if (REFERENCE, float(s)) in sims]
    fill_gap_closed(work)
    for row, w in zip(rows, work, strict=False):
        for key in ("gap_closed", "gap_closed_wk", "gap_closed_av"):
            row[key] = w.get(key)
    return rows


def _why(r: RunResult) -> str:
    n = r.loop.get("failsafe_commands_in_scenario") or 0
    return f" ({n} fail-safe commands in the scenario: the loop was starved, sensor timeouts)" if n else ""


def verdict(r: RunResult, faults_injected: bool) -> str:
    """``ok``, or why the run fails: off the simulator, or fail-safe without an injected fault."""
    ratio = r.heave_ratio
    if ratio is None or abs(ratio - 1.0) > tolerance(r.controller):
        return f"DEVIATES{_why(r)}"
    n = r.loop.get("failsafe_commands_in_scenario") or 0
    if n and not faults_injected and r.rig_stall is not None:
        return (f"RIG STALL: a {_gap_words(r.rig_stall)} (the daemon's timeout "
                f"{r.rig_stall['timeout_ms']:.0f} ms; {_whose(r.rig_stall)}); its {n} fail-safe commands follow it")
    if n and not faults_injected:
        return f"FAIL-SAFE: {n} fail-safe commands in the scenario without an injected fault ({failsafe_evidence(r)})"
    return "ok"


def _gap_words(st: dict[str, Any]) -> str:
    """Where the stall's sensor gap was: on the bus, or between the bus and the daemon."""
    where = "reaching the daemon" if st.get("by") == "late" else "on the bus"
    return f"{float(st.get('gap_ms', 0.0)):.1f} ms sensor gap {where}"


def _whose(st: dict[str, Any]) -> str:
    if st.get("by") == "late":
        return (f"the bus on time: {st.get('message', 'the sensor frames')} reached the daemon "
                f"{st['held_ms']:.1f} ms after the hub took them, and the daemon withdrew its timeout as late")
    if st.get("by") == "emulator":
        return (f"the emulator's tick {st['tick']} {st['late_ms']:.1f} ms late: on a CPU {st['ran_ms']:.1f} ms, "
                f"waiting for one {st['queued_ms']:.1f} ms")
    return "the emulator on time: the hub held the frames"


def stall_note(r: RunResult) -> str | None:
    """One line on a run repeated after a stall of the rig (None when it was not)."""
    first = r.repeated
    if first is None or first.rig_stall is None:
        return None
    st = first.rig_stall
    when = time.strftime("%H:%M:%S", time.localtime(float(st["wall_time_s"])))
    others = first.loop.get("foreign_realtime") or []
    busy = (f"; other real-time processes on the machine during it: {', '.join(others)}" if others
            else "; no other real-time process seen on the machine")
    return (f"{run_name(r.controller, r.speed_kmh)}: repeated in slow motion x{r.time_scale:g}: at {when} a "
            f"{_gap_words(st)} ({_whose(st)}) > the daemon's {st['timeout_ms']:.0f} ms "
            f"timeout, and the {st['failsafe_commands']} fail-safe commands were its answer{busy}")


def consistency_lines(results: list[RunResult], faults_injected: bool = False) -> list[str]:
    out = [f"{'run':<24}{'bench heave':>12}{'sim heave':>11}{'ratio':>8}{'limit':>7}  verdict"]
    for r in results:
        ratio = r.heave_ratio
        lim = tolerance(r.controller)
        out.append(f"{run_name(r.controller, r.speed_kmh):<24}{r.row.get('heave_rms_mps2', float('nan')):>12.4f}"
                   f"{r.sim_heave_rms_mps2 or float('nan'):>11.4f}{ratio or float('nan'):>8.4f}"
                   f"{lim:>7.0%}  {verdict(r, faults_injected)}")
    out.extend(note for r in results if (note := stall_note(r)) is not None)
    return out


# The loop table's columns: heading, width, and the run's figure (a loop key with its format, or a function).
_LOOP_COLUMNS: tuple[tuple[str, int, Any], ...] = (
    ("p50 us", 8, ("latency_p50_us", ".0f")), ("p99 us", 8, ("latency_p99_us", ".0f")),
    ("max us", 8, ("latency_max_us", ".0f")), ("jitter p99", 11, ("period_jitter_p99_us", ".0f")),
    ("missed", 7, ("samples_missed", "d")), ("lost", 6, ("frames_lost", "d")),
    ("rejected", 9, lambda r: f"{sum((r.daemon_stats.get('rejected') or {}).values())}"),
    ("bus %", 7, lambda r: f"{(r.analysis.busload_percent if r.analysis else None) or 0:.2f}"),
    ("failsafe", 9, ("failsafe_commands_in_scenario", "d")), ("emu late ms", 12, ("emulator_max_lateness_ms", ".1f")),
    ("x", 4, lambda r: f"{r.time_scale:g}"), ("other rt", 9, lambda r: f"{len(r.loop.get('foreign_realtime') or [])}"),
)
_WIDE_ONLY = ("jitter p99", "lost", "other rt")


def _loop_cell(r: RunResult, figure: Any) -> str:
    if callable(figure):
        return str(figure(r))
    key, spec = figure
    return format(r.loop.get(key) or 0, spec)


def loop_lines(results: list[RunResult], wide: bool = False) -> list[str]:
    """The loop figures per run; without ``wide`` the columns that fit 100 (no jitter, lost, other rt)."""
    cols = [c for c in _LOOP_COLUMNS if wide or c[0] not in _WIDE_ONLY]
    out = [f"{'run':<24}" + "".join(f"{name:>{w}}" for name, w, _ in cols)]
    for r in results:
        out.append(f"{run_name(r.controller, r.speed_kmh):<24}"
                   + "".join(f"{_loop_cell(r, figure):>{w}}" for _, w, figure in cols))
    return out


class Progress:
    """``run 3/8 affosmc-20kmh: 20 s, ETA 2 min 10 s`` lines; the ETA from the runs so far."""

    def __init__(self, total: int, estimate_s: float) -> None:
        self.total = total
        self.estimate_s = estimate_s  # s of wall time per run before one has been measured
        self.finished = 0
        self.spent_s = 0.0
        self._t0 = 0.0

    def per_run_s(self) -> float:
        return self.spent_s / self.finished if self.finished else self.estimate_s

    def start(self, name: str, duration_s: float) -> str:
        self._t0 = time.monotonic()
        left_s = self.per_run_s() * (self.total - self.finished)
        return f"run {self.finished + 1}/{self.total} {name}: {duration_s:g} s, ETA {_minutes(left_s)}"

    def done(self) -> None:
        self.finished += 1
        self.spent_s += time.monotonic() - self._t0


def _minutes(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    return f"{m} min {s:02d} s" if m else f"{s} s"


def kernels_cached() -> bool:
    """True when the numba cache folder of these sources holds compiled kernels."""
    folder = os.environ.get("NUMBA_CACHE_DIR")
    return folder is not None and any(Path(folder).rglob("*.nbi"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sim.add_scenario_arguments(parser, Scenario(duration_s=DEFAULT_DURATION_S), BENCH_MEMORY_GB)
    parser.add_argument("--out", metavar="DIR", default="bench-runs",
                        help="directory for configs, logs, traces and stats (default: bench-runs)")
    parser.add_argument("--transport", choices=(SOCKETCAN, REMOTE), default=None,
                        help="force a transport (default: socketcan on vcan0 when present, else remote)")
    parser.add_argument("--gains", metavar="FILE",
                        help="gains file (as affosmc tune writes it) for the asked-for controllers, in the daemon "
                             "and in the simulator it is compared with (e.g. bus_speed: 1, the guard on the "
                             "vehicle speed from the bus)")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND[:key=value,...]", type=fault_arg,
                        help="inject a fault in every run's emulator, as affosmc emulator --fault "
                             "(repeatable; e.g. garbage:rate_hz=200,kinds=random_id+own_id)")
    parser.add_argument("--time-scale", type=time_scale_arg, default=1.0, metavar="X",
                        help="wall seconds per scenario second for both processes, 1..1000 (default 1); > 1 runs "
                             "the loop in slow motion for a slow machine, e.g. 20 in the emulated vcan guest. "
                             "Timing figures are then not real-time figures")


class _RefusedError(Exception):
    """Why the bench cannot run (one line, printed as ``affosmc bench: why``) and its exit code."""

    def __init__(self, code: int, why: str) -> None:
        super().__init__(why)
        self.code = code


@dataclass
class _Plan:
    """What the command line asks for, checked."""

    scenario: Scenario
    faults: list[dict[str, Any]]
    controllers: list[str]
    time_scale: float
    out_dir: Path
    with_reference: bool = True  # the active-skyhook row from affosmc sim, for gap_closed


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="affosmc bench: %(message)s")
    try:
        plan = _plan(args)
        transport = _open_transport(args.transport, plan.out_dir)
        results = _bench_runs(transport, plan)
    except _RefusedError as exc:
        print(f"affosmc bench: {exc}", file=sys.stderr)
        return exc.code
    sims, rows = _beside_the_simulator(results, plan)
    if args.json:
        print(json.dumps({"scenario": asdict(plan.scenario), "transport": transport.kind,
                          "sim": [sims[k] for k in sorted(sims, key=lambda k: (k[1], k[0]))],
                          "results": rows, "runs": [r.json() for r in results]}, indent=2, default=str))
    else:
        _print_tables(transport, plan, rows, results, wide=args.wide)
    if args.plot:
        for path in write_plots([r.trace for r in results if r.trace is not None], args.plot,
                                args.plot_controllers, args.plot_format, plan.scenario.settle_s):
            print(f"wrote {path}", file=sys.stderr)
    failing = [r for r in results if verdict(r, bool(plan.faults)) != "ok"]
    return EX_OK if not failing else EX_FAIL


def _plan(args: argparse.Namespace) -> _Plan:
    """Scenario, time scale, faults and controllers of the command line (raises _RefusedError)."""
    scenario = sim.scenario_from_args(args)  # the options' types have checked every value (--fault too)
    if args.time_scale > 1.0:
        print(f"affosmc bench: slow motion, {args.time_scale:g} wall s per scenario s: bus rates, bus load, "
              "latency and steps/s below are in wall time, not real-time figures", file=sys.stderr)
    faults = list(args.fault)
    try:
        if getattr(args, "gains", None):
            scenario.gains = load_gains_file(args.gains, "--gains")
    except ConfigError as exc:  # the gains file's content: a configuration
        raise _RefusedError(EX_CONFIG, f"config error: {exc.path}: {exc.problem}") from exc
    wanted = list(args.controller)
    if wanted == list(CONTROLLERS):  # the default, or "all": every law a car can run
        wanted = list(ONLINE)
    bounds = [c for c in wanted if c in BOUNDS]
    if bounds:
        raise _RefusedError(EX_USAGE, f"{', '.join(bounds)}: offline bound (ideal actuator or damper), "
                       "affosmc sim only; the bench table shows active-skyhook's sim row")
    if scenario.gains:  # as the daemon will check them: a bad gain refused before any run starts
        try:
            for c in wanted:
                controller_params(parse_daemon_settings(daemon_config(CHECK_BUS, c, Path("unused"),
                                                                      gains=scenario.gains)))
        except ConfigError as exc:
            raise _RefusedError(EX_CONFIG, f"config error: --gains: {exc.path}: {exc.problem}") from exc
    return _Plan(scenario, faults, wanted, args.time_scale, Path(args.out))


CHECK_BUS = {"interface": "virtual", "channel": "bench-check"}  # never opened: a config only checked


def _open_transport(kind: str | None, out_dir: Path) -> Transport:
    """The output folder made, the bus transport chosen (the hub logs into the folder)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        transport = select_transport(kind, log_file=out_dir / "hub.log")
    except TransportError as exc:
        raise _RefusedError(EX_UNAVAILABLE, str(exc)) from exc
    print(transport.describe(), file=sys.stderr)
    return transport


def _bench_runs(transport: Transport, plan: _Plan) -> list[RunResult]:
    """Every speed × controller as one bench run on ``transport``, with progress and ETA."""
    if not kernels_cached():
        print("affosmc bench: numba kernels not cached yet: the first run's processes compile them first "
              f"(about {COLD_COMPILE_S:g} s)", file=sys.stderr)
    scenario = plan.scenario
    progress = Progress(len(scenario.speeds_kmh) * len(plan.controllers),
                        (scenario.duration_s + PRE_ROLL_S) * plan.time_scale + RUN_OVERHEAD_S)
    results: list[RunResult] = []
    try:
        with transport:
            if transport.server is not None:
                realtime.set_process_fifo(transport.server.pid, HUB_FIFO_PRIORITY)
            for speed in scenario.speeds_kmh:
                for controller in plan.controllers:
                    print(progress.start(run_name(controller, speed), scenario.duration_s), file=sys.stderr)
                    r = bench_run(transport, controller, speed, scenario, plan.out_dir, plan.faults,
                                  time_scale=plan.time_scale)
                    if r.rig_stall is not None and not plan.faults:
                        r = _repeat_after_stall(transport, r, scenario, plan)
                    results.append(r)
                    progress.done()
    except BenchError as exc:
        raise _RefusedError(EX_FAIL, str(exc)) from exc
    return results


MAX_STALL_TIME_SCALE = 10.0  # slow motion of a run repeated after a stall of the rig, at most
MIN_STALL_TIME_SCALE = 3.0  # and at least (a 63 ms bound over the hub)


def stall_time_scale(stall: dict[str, Any], time_scale: float) -> float:
    """Slow motion for a repeat: the stall's sensor gap, had it been wall time, twice inside the timeout."""
    wanted = math.ceil(2.0 * float(stall["gap_ms"]) * time_scale / float(stall["timeout_ms"]))
    return float(min(MAX_STALL_TIME_SCALE * time_scale, max(MIN_STALL_TIME_SCALE * time_scale, wanted)))


def _repeat_after_stall(transport: Transport, first: RunResult, scenario: Scenario, plan: _Plan) -> RunResult:
    """The run again, in slow motion, after a stall of the rig explained its fail-safe commands.

    The machine stalled the plant or the bus (their processes did not run): the margin it left is
    measured by that stall, and the repeat's time scale keeps twice that margin (at least x3). The
    first run stays in the results (``repeated``, the JSON) and its stall is
    printed beside the table.
    """
    st = first.rig_stall or {}
    scale = stall_time_scale(st, first.time_scale)
    name = run_name(first.controller, first.speed_kmh)
    print(f"affosmc bench: {name}: a {_gap_words(st)} ({_whose(st)}), above "
          f"the daemon's {st.get('timeout_ms', 0):.0f} ms timeout; {st.get('failsafe_commands', 0)} fail-safe "
          f"commands followed it: the machine stalled the rig, not the daemon; repeating in slow motion "
          f"x{scale:g}", file=sys.stderr)
    first_dir = first.directory.with_name(first.directory.name + "-stalled")
    if first_dir.exists():
        shutil.rmtree(first_dir)
    first.directory.rename(first_dir)
    first.directory = first_dir
    again = bench_run(transport, first.controller, first.speed_kmh, scenario, plan.out_dir, plan.faults,
                      time_scale=scale)
    again.repeated = first
    return again


def _beside_the_simulator(results: list[RunResult],
                          plan: _Plan) -> tuple[dict[tuple[str, float], dict[str, Any]], list[dict[str, Any]]]:
    """The simulator's rows for the same runs, their heave RMS on each result, and the bench table rows."""
    print(f"simulator runs for comparison: {len(plan.controllers) * len(plan.scenario.speeds_kmh)} ...",
          file=sys.stderr)
    sims = sim_rows(plan.controllers, plan.scenario)
    for r in results:
        r.sim_heave_rms_mps2 = float(sims[(r.controller, float(r.speed_kmh))]["heave_rms_mps2"])
    return sims, bench_table(results, sims, plan.with_reference)


def _print_tables(transport: Transport, plan: _Plan, rows: list[dict[str, Any]], results: list[RunResult],
                  wide: bool) -> None:
    """The comfort table, the bench/sim consistency and the loop figures, as text."""
    sc = plan.scenario
    print(f"{transport.describe()}; road {sc.road}, load {sc.load_kg:g} kg, dampers "
          f"{sc.damper_deviation:+.0%}, friction {sc.friction_n:g} N, {sc.duration_s:g} s "
          f"per run, seed {sc.seed}")
    print(format_table(rows, wide=wide))
    if plan.with_reference:
        print(f"{REFERENCE} is simulator-only (ideal actuator): its row and gap_closed come from affosmc sim")
    print("\n".join(consistency_lines(results, bool(plan.faults))))
    print()
    print("\n".join(loop_lines(results, wide)))
