"""Helpers of the live tests: the daemon and the emulator as real processes on one bus.

A :class:`Capture` is one more bus client that keeps every frame it sees (with the bus
timestamp the hub stamped on it) and decodes them with the project's codec, so a test
asserts on what the frames say, never on wall-clock sleeps. :func:`spawn` starts
``python -m affosmc daemon|emulator`` with a configuration written into the test's
directory; :func:`daemon_config` and :func:`emulator_config` give the configurations.
:func:`slow_motion` picks a test's time scale from the machine's margins now (every pick is kept
in :data:`SLOW_MOTION` and listed at the end of the run). :func:`compile_kernels` fills the numba
cache with every kernel those processes load, before a run (`make test`: before the live tier
starts beside the other tiers; an xdist controller: before its workers start):

    PYTHONPATH=tests python -c "import live_helpers; live_helpers.compile_kernels()"
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np
import yaml

from affosmc.base import realtime
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.tools import bench
from affosmc.tools.canlog import write_log

ROOT = Path(__file__).resolve().parents[1]
PERIOD_S = 0.002  # s, sensor sample period (one emulator tick)
EPS_S = 1e-6  # s, below the spacing of frames, above the float64 resolution of epoch timestamps
START_TIMEOUT_S = 120.0  # s, a process's first frame (numba compiles on a cold cache)
STOP_TIMEOUT_S = 20.0  # s, after SIGTERM
HUB_FIFO_PRIORITY = bench.HUB_FIFO_PRIORITY  # SCHED_FIFO asked for the loopback hub (it relays every frame)
DAEMON_FIFO_PRIORITY = 8
EMULATOR_FIFO_PRIORITY = 10

CODECS = {name: FrameCodec(name) for name in (registry.SENSOR_ACCEL, registry.SENSOR_STROKE,
                                              registry.DAMPER_COMMAND, registry.DAMPER_STATUS,
                                              registry.CONTROLLER_STATUS)}
ID = {name: c.frame_id for name, c in CODECS.items()}
MODE = registry.ControllerMode


@dataclass
class Decoded:
    """Frames of one message in bus order: timestamps (s), payload values (codec order), counters, CRC."""

    t_s: np.ndarray
    values: np.ndarray
    counter: np.ndarray
    crc_ok: np.ndarray
    codec: FrameCodec

    def col(self, signal: str) -> np.ndarray:
        return self.values[:, self.codec.index(signal)]

    def mode(self) -> np.ndarray:
        """The controller mode column (DamperCommand or ControllerStatus)."""
        return self.col(registry.mode_signal(self.codec.name))

    def corners(self, prefix: str) -> np.ndarray:
        """(n, 4) of the per-corner signal ``prefix`` (e.g. ``CornerFailSafe``)."""
        idx = [self.codec.index(s) for s in registry.corner_signals(prefix)]
        return self.values[:, idx]


class Capture(can.Listener):
    """Every frame on the bus, kept in memory in arrival order (thread-safe)."""

    def __init__(self, bus_config: dict[str, Any]) -> None:
        self.bus = can.Bus(**bus_config)
        self.lock = threading.Lock()
        self.msgs: list[can.Message] = []
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg: can.Message) -> None:
        with self.lock:
            self.msgs.append(msg)

    def snapshot(self) -> list[can.Message]:
        with self.lock:
            return list(self.msgs)

    def __len__(self) -> int:
        with self.lock:
            return len(self.msgs)

    def close(self, log_path: Path | None = None) -> None:
        self.notifier.stop()
        self.bus.shutdown()
        if log_path is not None:  # kept next to the test's configs for a look after a failure
            write_log(log_path, self.snapshot(), channel="remote0")

    def wait(self, predicate: Callable[[list[can.Message]], bool], timeout_s: float, what: str,
             procs: Sequence[subprocess.Popen[bytes]] = ()) -> None:
        """Poll until ``predicate(frames)``; AssertionError naming ``what`` on timeout or a process exit."""
        deadline = time.monotonic() + timeout_s
        while not predicate(self.snapshot()):
            for p in procs:
                if p.poll() is not None:
                    raise AssertionError(f"{what}: process {p.args!r} exited with {p.returncode}")
            if time.monotonic() > deadline:
                raise AssertionError(f"{what}: not seen within {timeout_s:g} s")
            time.sleep(0.02)


def decode(msgs: Sequence[can.Message], name: str) -> Decoded:
    """All standard data frames with the ID of ``name`` and its DLC, decoded."""
    codec = CODECS[name]
    rows = [m for m in msgs if m.arbitration_id == codec.frame_id and not m.is_extended_id
            and not m.is_remote_frame and not m.is_error_frame and len(m.data) == codec.dlc]
    t = np.array([m.timestamp for m in rows], dtype=float)
    values = np.zeros((len(rows), len(codec.signals)))
    counter = np.zeros(len(rows), dtype=int)
    ok = np.zeros(len(rows), dtype=bool)
    for i, m in enumerate(rows):
        v, c, good = codec.decode(bytes(m.data))
        values[i], counter[i], ok[i] = v, c, good
    return Decoded(t, values, counter, ok, codec)


def timestamps(msgs: Sequence[can.Message], name: str) -> np.ndarray:
    fid = ID[name]
    return np.array([m.timestamp for m in msgs if m.arbitration_id == fid and not m.is_remote_frame
                     and not m.is_error_frame and not m.is_extended_id], dtype=float)


def has_mode(mode: registry.ControllerMode, at_least: int = 1) -> Callable[[list[can.Message]], bool]:
    """Predicate: at least ``at_least`` DamperCommands in ``mode`` seen."""
    def check(msgs: list[can.Message]) -> bool:
        cmd = decode(msgs, registry.DAMPER_COMMAND)
        return int(np.sum(cmd.mode() == int(mode))) >= at_least
    return check


def seen(name: str, at_least: int = 1) -> Callable[[list[can.Message]], bool]:
    def check(msgs: list[can.Message]) -> bool:
        return timestamps(msgs, name).size >= at_least
    return check


# -- processes ----------------------------------------------------------------------------------


def scheduling_stall_s(duration_s: float = 0.3, period_s: float = 0.001, fifo_priority: int = 0) -> float:
    """The longest a 1 ms sleep overshot during ``duration_s``: this machine's scheduling margin now.

    ``fifo_priority`` > 0 measures it as a SCHED_FIFO thread of that priority (what a process of
    the test asking for it sees, against the other real-time processes on the machine), where allowed.
    """
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    if fifo_priority > 0:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
    worst = 0.0
    try:
        end = time.monotonic() + duration_s
        while (start := time.monotonic()) < end:
            time.sleep(period_s)
            worst = max(worst, time.monotonic() - start - period_s)
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, *before)
    return worst


def cpu_share(duration_s: float = 0.2, fifo_priority: int = 0) -> float:
    """The fraction of one core a busy thread gets now (1.0 on an idle machine).

    ``fifo_priority`` > 0: as a SCHED_FIFO thread of that priority, where allowed (what a process
    of the test that runs at it gets: only other real-time work takes its share).
    """
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    if fifo_priority > 0:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
    try:
        wall0, cpu0 = time.monotonic(), time.thread_time()
        while time.monotonic() - wall0 < duration_s:
            pass
        return max(1e-3, (time.thread_time() - cpu0) / (time.monotonic() - wall0))
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, *before)


@dataclass
class SlowMotion:
    """One pick of :func:`slow_motion`: where, the bound, the margins measured and the time scale.

    ``gap_s`` and ``wait_s`` (scenario s), when the test measured them after its run
    (:func:`note_run`): the longest gap of the bound's stream on the bus and the longest its
    receiver kept data waiting, the margin the pick actually had against ``bound_s``.
    """

    test: str
    bound_s: float
    stall_s: float
    cpu_share: float
    time_scale: float
    foreign: int = 0  # other real-time processes found on the machine at the pick
    gap_s: float | None = None
    wait_s: float | None = None


SLOW_MOTION: list[SlowMotion] = []  # every pick of this process, in order (conftest lists them at the end)


# Real-time CPU need of each of the processes of a two-process test (emulator, daemon, hub),
# measured by benchmarks/bench_loop.py: about 0.2 of a core each.
PROCESS_CORE_SHARE = 0.25


def _own_tree() -> set[int]:
    """This process and its descendants (their real-time processes are the test's own)."""
    parent: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
                parent[int(entry.name)] = int(stat[stat.rindex(")") + 2:].split()[1])
            except (OSError, ValueError, IndexError):
                continue
    own = {os.getpid()}
    grown = True
    while grown:
        grown = False
        for pid, ppid in parent.items():
            if ppid in own and pid not in own:
                own.add(pid)
                grown = True
    return own


def foreign_realtime() -> dict[int, str]:
    """Real-time (SCHED_FIFO/RR) user processes on the machine that are not this test's: pid -> name."""
    return realtime.realtime_processes(_own_tree())


def slow_motion(bound_s: float, headroom: float = 5.0, maximum: float = 20.0, fifo_priority: int = 0,
                minimum: float = 1.0, foreign_minimum: float | None = None, cpu_headroom: float | None = None
                ) -> float:
    """Slow motion (wall s per scenario s, >= 1) for a two-process test on this machine now.

    Two measured margins decide it, both at ``fifo_priority`` (the test's processes' own): the
    scheduling stall (``bound_s``, a scenario-time timeout the test must never see expire, stays
    ``headroom`` times above it) and the CPU share a busy thread gets (each process's real-time
    need, ``PROCESS_CORE_SHARE``, fits in it ``cpu_headroom / 2`` times, default ``headroom``). A
    loaded machine runs the test slower instead of excusing its result; an idle one at ``minimum``
    (real time by default). ``foreign_minimum``: the least slow motion while other real-time
    processes run on the machine (looked for before and after the probes): their bursts preempt
    the test's own real-time processes whatever the probes saw.
    """
    foreign = foreign_realtime()
    stall_s, share = scheduling_stall_s(fifo_priority=fifo_priority), cpu_share(fifo_priority=fifo_priority)
    foreign.update(foreign_realtime())
    latency = headroom * stall_s / bound_s
    throughput = (headroom if cpu_headroom is None else cpu_headroom) / 2 * PROCESS_CORE_SHARE / share
    floor = minimum if foreign_minimum is None or not foreign else max(minimum, foreign_minimum)
    scale = float(min(maximum, max(floor, math.ceil(max(latency, throughput)))))
    test = os.environ.get("PYTEST_CURRENT_TEST", "?").rsplit(" (", 1)[0]
    SLOW_MOTION.append(SlowMotion(test, bound_s, stall_s, share, scale, len(foreign)))
    return scale


def note_run(gap_s: float, wait_s: float) -> None:
    """Record on the last pick what its run measured (scenario s; the longest of several runs)."""
    pick = SLOW_MOTION[-1]
    pick.gap_s = gap_s if pick.gap_s is None else max(pick.gap_s, gap_s)
    pick.wait_s = wait_s if pick.wait_s is None else max(pick.wait_s, wait_s)


def compile_kernels() -> None:
    """Fill the numba cache with the kernels of the simulator, the daemon and the emulator, once.

    Nothing to do when numba is disabled or the cache holds these kernels of this checkout
    already (numba keeps one folder per source directory, so another checkout's entries do not
    count). Else they are compiled here, so that the processes started afterwards (a test's
    daemons and emulators, xdist workers) load them instead of each compiling them.
    """
    from numba import config as numba_config

    if numba_config.DISABLE_JIT:
        return
    from affosmc.daemon.loop import core_from_settings
    from affosmc.daemon.settings import parse_settings as daemon_settings
    from affosmc.emulator.closed_loop import closed_loop
    from affosmc.emulator.hil import hil_tick
    from affosmc.emulator.process import EmulatorCore
    from affosmc.emulator.scenario import Scenario
    from affosmc.emulator.settings import parse_settings as emulator_settings
    from affosmc.firmware_model import step
    from affosmc.tools import metrics
    from affosmc.tools.sim import simulate

    def cached(kernel: object) -> bool:
        try:
            return Path(kernel._cache._cache_file._index_path).is_file()  # type: ignore[attr-defined]
        except AttributeError:  # numba's private layout moved: compile (or load) them anyway
            return False

    if all(cached(k) for k in (closed_loop, hil_tick, step, metrics._sosfilt_kernel)):
        return
    bus = {"interface": "virtual", "channel": "warm-up"}
    simulate("affosmc", 20.0, Scenario(duration_s=0.1, settle_s=0.0))  # the closed loop, metrics, road
    core_from_settings(daemon_settings({"bus": bus})).warm_up()  # the daemon's firmware step
    EmulatorCore(emulator_settings({"bus": bus})).warm_up()  # the emulator's tick, stepper, sensors
    metrics.weight_signal(np.zeros(64), 500.0)  # the comfort filter of the bench's evaluation of a trace


RECORDER_FIFO_PRIORITY = bench.RECORDER_FIFO_PRIORITY  # a test's own recording threads: below the hub
fifo_while = realtime.fifo_while  # SCHED_FIFO for the calling thread and the threads it starts, inside
set_fifo = realtime.set_process_fifo  # SCHED_FIFO for every thread of a process (its later threads inherit it)


def daemon_config(bus: dict[str, Any], directory: Path, law: str = "affosmc", failsafe_step: int = 6,
                  supervision: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"bus": dict(bus), "controller": {"law": law}, "failsafe_step": failsafe_step,
            "supervision": dict(supervision or {}),
            "realtime": {"sched_fifo_priority": DAEMON_FIFO_PRIORITY},
            "logging": {"level": "info", "stats_interval_s": 5.0, "warn_interval_s": 1.0},
            "run": {"stats_file": str(directory / "daemon-stats.json")}}


def emulator_config(bus: dict[str, Any], directory: Path, name: str, duration_s: float,
                    faults: Sequence[dict[str, Any]] = (), start_delay_s: float = 0.5,
                    stepper: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"bus": dict(bus), "scenario": {"road": "D", "speed_kmh": 20.0, "duration_s": duration_s, "seed": 1},
            "stepper": dict(stepper or {}), "start_delay_s": start_delay_s, "truth": True,
            "trace_file": str(directory / f"{name}-trace.npz"), "faults": [dict(f) for f in faults],
            "realtime": {"sched_fifo_priority": EMULATOR_FIFO_PRIORITY}}


def spawn(subcommand: str, config: dict[str, Any], directory: Path, name: str) -> subprocess.Popen[bytes]:
    """``python -m affosmc SUBCOMMAND --config DIR/NAME.yaml``, stderr to ``DIR/NAME.log``."""
    path = directory / f"{name}.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
    with open(directory / f"{name}.log", "wb") as err:
        return subprocess.Popen([sys.executable, "-m", "affosmc", subcommand, "--config", str(path)], cwd=ROOT,
                                env=env, stdin=subprocess.DEVNULL, stdout=err, stderr=subprocess.STDOUT)


def terminate(proc: subprocess.Popen[bytes], timeout_s: float = STOP_TIMEOUT_S) -> int:
    """SIGTERM and wait; SIGKILL when it does not stop (the test then fails on the exit code)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)


def kill(proc: subprocess.Popen[bytes]) -> None:
    """SIGKILL: no handler runs, no final frame is sent."""
    proc.send_signal(signal.SIGKILL)
    proc.wait(STOP_TIMEOUT_S)


def stderr_until(proc: subprocess.Popen[str], needle: str, timeout_s: float) -> list[str]:
    """The lines ``proc`` (text mode, stderr a pipe) writes to stderr up to the first one with ``needle`` (the
    last line); AssertionError with what it wrote when it exits or ``timeout_s`` passes first."""
    assert proc.stderr is not None
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stderr], [], [], 0.5)
        if ready:
            line = proc.stderr.readline()
            seen.append(line)
            if needle in line:
                return seen
            if not line and proc.poll() is not None:
                break
    raise AssertionError(f"no {needle!r} on stderr; got {''.join(seen)!r}")


def read_log(directory: Path, name: str) -> str:
    try:
        return (directory / f"{name}.log").read_text(errors="replace")
    except OSError:
        return ""


def read_json(path: Path) -> dict[str, Any]:
    return dict(json.loads(path.read_text()))


# -- what the frames say ---------------------------------------------------------------------------


def first_after(t_s: np.ndarray, after_s: float, mask: np.ndarray | None = None) -> float | None:
    """The first time in ``t_s`` (where ``mask``) later than ``after_s``; None when there is none."""
    sel = t_s > after_s
    if mask is not None:
        sel &= mask
    idx = np.nonzero(sel)[0]
    return float(t_s[idx[0]]) if idx.size else None


def count_between(t_s: np.ndarray, start_s: float, end_s: float) -> int:
    """Frames with ``start_s < t <= end_s``."""
    return int(np.sum((t_s > start_s) & (t_s <= end_s)))


def dropped_gap(dropped_t: np.ndarray, kept_t: np.ndarray) -> int:
    """Index i of the gap dropped_t[i] .. dropped_t[i + 1] with the most ``kept_t`` frames inside.

    A dropped message leaves a gap in its own stream while the other stream goes on; a stall of the
    machine leaves a gap in both, so the longest gap alone may be the stall, not the drop.
    """
    inside = np.searchsorted(kept_t, dropped_t[1:], side="left") - np.searchsorted(kept_t, dropped_t[:-1], side="right")
    return int(np.argmax(inside))


def sets_since_reset(accel_t: np.ndarray, stroke_t: np.ndarray, end_s: float, start_s: float,
                     timeout_s: float) -> int:
    """Sample sets (SensorAccel frames) from the last sensor gap longer than ``timeout_s`` up to ``end_s``.

    A gap of either sensor message longer than the daemon's timeout starts the good-sample run
    anew, so this is the run the daemon counted before it recovered (as far as the bus shows).
    """
    reset = start_s
    for t in (accel_t, stroke_t):
        sel = t[(t > start_s) & (t <= end_s)]
        if sel.size > 1:
            gaps = np.nonzero(np.diff(sel) > timeout_s)[0]
            if gaps.size:
                reset = max(reset, float(sel[gaps[-1] + 1]) - EPS_S)
    return count_between(accel_t, reset, end_s)
