"""A stall of the emulator itself: measured by the emulator, told apart from the daemon's fail-safe by the bench."""

from __future__ import annotations

import os
import time
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from affosmc.dbc import registry
from affosmc.emulator import process as E
from affosmc.tools import bench
from affosmc.tools.inspect import Series
from affosmc.tools.transport import REMOTE, SOCKETCAN

FAILSAFE = int(registry.ControllerMode.FAILSAFE)
RUNNING = int(registry.ControllerMode.SKYHOOK_ADAPTIVE)
PERIOD_S = registry.spec(registry.SENSOR_ACCEL).cycle_time_s


def _series(t_s: np.ndarray, n_signals: int = 1) -> Series:
    return Series(t_s, np.zeros(t_s.size, dtype=int), np.zeros((t_s.size, n_signals)))


def _analysis(t_s: np.ndarray, modes: np.ndarray, sensor_gap: tuple[float, float] | None = None) -> Any:
    """A log analysis with DamperCommands at ``t_s`` in ``modes`` and sensor frames every 2 ms from its
    start to its end, none inside ``sensor_gap`` (the fields rig_stall reads)."""
    signals = registry.spec(registry.DAMPER_COMMAND).signals
    cmd = _series(t_s, len(signals))
    cmd.values[:, signals.index(registry.mode_signal(registry.DAMPER_COMMAND))] = modes
    sensors = t_s[0] + np.arange(0.0, t_s[-1] - t_s[0], PERIOD_S)
    if sensor_gap is not None:
        sensors = sensors[(sensors <= sensor_gap[0]) | (sensors >= sensor_gap[1])]
    return SimpleNamespace(series={registry.DAMPER_COMMAND: cmd, registry.SENSOR_ACCEL: _series(sensors),
                                   registry.SENSOR_STROKE: _series(sensors)})


def _commands(failsafe_from_s: float, failsafe_to_s: float, t0_s: float = 1000.0, span_s: float = 2.0,
              sensor_gap: tuple[float, float] | None = None) -> Any:
    t = t0_s + np.arange(0.0, span_s, 0.004)
    modes = np.where((t >= failsafe_from_s) & (t <= failsafe_to_s), FAILSAFE, RUNNING)
    return _analysis(t, modes, sensor_gap)


def test_the_sensor_timeout_is_the_bench_daemons() -> None:
    assert bench.sensor_timeout_s(REMOTE) == pytest.approx(10.5 * PERIOD_S)  # REMOTE_SENSOR_TIMEOUT_PERIODS
    assert bench.sensor_timeout_s(SOCKETCAN) == pytest.approx(3.5 * PERIOD_S)  # the daemon's default


def test_a_stall_of_the_emulator_explains_the_failsafe_commands_that_follow_it() -> None:
    timeout = bench.sensor_timeout_s(REMOTE)
    # the emulator's tick ran 40 ms late at t = 1001.0 (wall); the daemon timed out and recovered after it
    log = _commands(1001.0 - 0.040 + timeout, 1001.0 + 0.05)
    stall = {"tick": 500, "wall_time_s": 1001.0, "late_ms": 40.0, "ran_ms": 0.5, "queued_ms": 39.0}
    found = bench.rig_stall(log, [stall], 1000.0, 1002.0, timeout)
    assert found is not None and found["late_ms"] == 40.0 and found["failsafe_commands"] > 0
    assert found["gap_ms"] == pytest.approx(40.0 + PERIOD_S * 1e3) and found["by"] == "emulator"


def test_a_gap_on_the_bus_with_the_emulator_on_time_is_the_hubs() -> None:
    timeout = bench.sensor_timeout_s(REMOTE)
    gap = (1000.95, 1001.02)  # 70 ms without sensor frames in the log; the emulator reported no stall
    log = _commands(gap[0] + timeout, gap[1] + 0.05, sensor_gap=gap)
    found = bench.rig_stall(log, [], 1000.0, 1002.0, timeout)
    assert found is not None and found["by"] == "bus" and found["gap_ms"] >= 70.0
    assert "hub" in bench._whose(found)
    short = (1000.99, 1001.005)  # 15 ms: inside the timeout, explains nothing
    assert bench.rig_stall(_commands(1001.0, 1001.05, sensor_gap=short), [], 1000.0, 1002.0, timeout) is None


def test_a_timeout_the_daemon_withdrew_as_late_is_the_hubs() -> None:
    """The sensor frames on the bus in time, one of them read 30 ms after the hub took it (the daemon's
    ``late_timeout_events``): the fail-safe commands between its timeout and the late frame are the
    hub's hold, not the daemon's; a late timeout shorter than the timeout, or elsewhere, explains none."""
    timeout = bench.sensor_timeout_s(REMOTE)
    log = _commands(1001.0 + timeout, 1001.026)  # no gap in the log's sensor frames
    late = {"message": "SensorAccel", "last_frame_s": 1001.0, "frame_s": 1001.002, "read_s": 1001.032,
            "held_ms": 30.0}
    found = bench.rig_stall(log, [], 1000.0, 1002.0, timeout, late=[late])
    assert found is not None and found["by"] == "late" and found["held_ms"] == 30.0
    assert found["gap_ms"] == pytest.approx(32.0) and found["failsafe_commands"] > 0
    assert "reaching the daemon" in bench._gap_words(found) and "30.0 ms after the hub" in bench._whose(found)
    assert bench.rig_stall(log, [], 1000.0, 1002.0, timeout) is None  # without the daemon's record: the daemon's
    short = dict(late, read_s=1001.0 + timeout / 2)
    assert bench.rig_stall(log, [], 1000.0, 1002.0, timeout, late=[short]) is None
    elsewhere = dict(late, last_frame_s=1000.3, frame_s=1000.302, read_s=1000.332)
    assert bench.rig_stall(log, [], 1000.0, 1002.0, timeout, late=[elsewhere]) is None


def test_failsafe_commands_without_a_long_enough_stall_are_the_daemons() -> None:
    timeout = bench.sensor_timeout_s(REMOTE)
    log = _commands(1001.0, 1001.06)
    short = {"tick": 500, "wall_time_s": 1001.05, "late_ms": 1e3 * timeout / 2, "ran_ms": 0.1, "queued_ms": 0.0}
    assert bench.rig_stall(log, [short], 1000.0, 1002.0, timeout) is None  # the gap stayed inside the timeout
    elsewhere = {"tick": 100, "wall_time_s": 1000.3, "late_ms": 40.0, "ran_ms": 0.1, "queued_ms": 0.0}
    assert bench.rig_stall(log, [elsewhere], 1000.0, 1002.0, timeout) is None  # a stall, but not before these
    assert bench.rig_stall(log, [], 1000.0, 1002.0, timeout) is None


def test_one_unexplained_failsafe_command_makes_the_run_the_daemons() -> None:
    timeout = bench.sensor_timeout_s(REMOTE)
    t = 1000.0 + np.arange(0.0, 2.0, 0.004)
    modes = np.where(((t >= 1000.99) & (t <= 1001.05)) | ((t >= 1001.5) & (t < 1001.504)), FAILSAFE, RUNNING)
    stall = {"tick": 500, "wall_time_s": 1001.0, "late_ms": 40.0, "ran_ms": 0.5, "queued_ms": 0.0}
    assert bench.rig_stall(_analysis(t, modes), [stall], 1000.0, 1002.0, timeout) is None


def test_slow_motion_scales_the_window_and_the_repeat_keeps_twice_the_margin() -> None:
    timeout = bench.sensor_timeout_s(REMOTE)
    # x3 slow motion: a 40 ms scenario-time stall is a 120 ms wall gap before the late tick
    log = _commands(1001.0 - 0.120 + 3 * timeout, 1001.0 + 0.15)
    stall = {"tick": 500, "wall_time_s": 1001.0, "late_ms": 40.0, "ran_ms": 0.5, "queued_ms": 0.0}
    found = bench.rig_stall(log, [stall], 1000.0, 1002.0, timeout, time_scale=3.0)
    assert found is not None
    assert bench.rig_stall(log, [stall], 1000.0, 1002.0, timeout, time_scale=1.0) is None
    # 52 ms gap against 21 ms: x5 (twice the margin); never less than x3, never more than MAX_STALL_TIME_SCALE
    assert bench.stall_time_scale({"gap_ms": 52.0, "timeout_ms": 21.0}, 1.0) == 5.0
    assert bench.stall_time_scale({"gap_ms": 22.0, "timeout_ms": 21.0}, 1.0) == bench.MIN_STALL_TIME_SCALE
    assert bench.stall_time_scale({"gap_ms": 500.0, "timeout_ms": 21.0}, 1.0) == bench.MAX_STALL_TIME_SCALE


def test_the_verdict_names_a_stall_of_the_emulator_and_is_not_ok() -> None:
    r = bench.RunResult("skyhook-adaptive", 10.0, bench.Path("."), REMOTE)
    r.row = {"heave_rms_mps2": 1.0}
    r.sim_heave_rms_mps2 = 1.0
    r.loop = {"failsafe_commands_in_scenario": 14}
    assert bench.verdict(r, False).startswith("FAIL-SAFE")
    r.rig_stall = {"late_ms": 30.0, "timeout_ms": 21.0, "gap_ms": 32.0, "tick": 9, "wall_time_s": time.time(),
                   "ran_ms": 1.0, "queued_ms": 20.0, "failsafe_commands": 14, "by": "emulator"}
    assert bench.verdict(r, False).startswith("RIG STALL")
    r.loop["foreign_realtime"] = ["pid 42 -m affosmc emulator (FIFO 10)"]
    again = bench.RunResult("skyhook-adaptive", 10.0, bench.Path("."), REMOTE, time_scale=4.0, repeated=r)
    note = bench.stall_note(again)
    assert note is not None and "x4" in note and "30.0 ms late" in note and "pid 42" in note
    assert bench.stall_note(r) is None


def test_other_real_time_processes_are_found(tmp_path: Any) -> None:
    from affosmc.base import realtime

    def proc(pid: int, policy: int, prio: int, cmdline: bytes) -> None:
        d = tmp_path / str(pid)
        d.mkdir()
        fields = ["S"] + ["0"] * 36 + [str(prio), str(policy)] + ["0"] * 10  # stat fields 3.. (40: prio, 41: policy)
        (d / "stat").write_text(f"{pid} (python) " + " ".join(fields))
        (d / "cmdline").write_bytes(cmdline)

    proc(10, os.SCHED_FIFO, 10, b"/usr/bin/python\0-m\0affosmc\0emulator\0--config\0x.yaml\0")
    proc(11, os.SCHED_OTHER, 0, b"/usr/bin/python\0-m\0pytest\0")
    proc(12, os.SCHED_FIFO, 99, b"")  # a kernel thread
    proc(13, os.SCHED_FIFO, 8, b"/usr/bin/python\0-m\0affosmc\0daemon\0")
    found = realtime.realtime_processes(exclude={13}, proc=tmp_path)
    assert found == {10: "-m affosmc emulator (FIFO 10)"}


def test_lateness_histogram_bins() -> None:
    h = E.lateness_histogram(np.array([0.0001, 0.0007, 0.003, 0.03, 0.1, 0.0005]))
    assert h == {"<0.5": 1, "0.5-1": 2, "1-2": 0, "2-5": 1, "5-10": 0, "10-20": 0, "20-50": 1, ">=50": 1}
    assert sum(h.values()) == 6


@pytest.mark.skipif(not os.path.exists("/proc/thread-self/schedstat"), reason="no per-thread schedstat here")
def test_the_sched_probe_sees_time_on_a_cpu() -> None:
    probe = E.SchedProbe()
    try:
        probe.sample()
        end = time.perf_counter() + 0.02
        while time.perf_counter() < end:
            pass
        probe.sample()
        ran, queued = probe.explain()
    finally:
        probe.close()
    assert 0.015 <= ran + queued <= 1.0 and ran > 0.0 and queued >= 0.0


def test_the_sched_probe_without_proc_gives_zeros(tmp_path: Any) -> None:
    probe = E.SchedProbe(str(tmp_path / "missing"))
    probe.sample()
    probe.sample()
    assert probe.explain() == (0.0, 0.0)
    probe.close()


def test_an_unexplained_failsafe_verdict_gives_the_runs_evidence() -> None:
    # a 30 ms sensor gap at 1000.5 s (wall), fail-safe from 1000.52 to 1000.56, in x2 slow motion from 1000.0
    log = _commands(1000.52, 1000.56, sensor_gap=(1000.5, 1000.53))
    r = bench.RunResult("skyhook-adaptive", 10.0, bench.Path("run-7"), REMOTE, time_scale=2.0, analysis=log)
    r.row, r.sim_heave_rms_mps2, r.window_s = {"heave_rms_mps2": 1.0}, 1.0, (1000.0, 1002.0)
    r.loop = {"failsafe_commands_in_scenario": 11, "emulator_max_lateness_ms": 3.5}
    r.daemon_stats = {"late_timeout_events": [{}], "latency_max_us": 2500.0}
    gap_s, at_s, name = bench.longest_sensor_gap(log, 1000.0, 1002.0)
    assert gap_s == pytest.approx(0.030, abs=1e-6) and at_s == pytest.approx(1000.5, abs=PERIOD_S)
    assert name == registry.SENSOR_ACCEL
    v = bench.verdict(r, False)
    assert v.startswith("FAIL-SAFE: 11 fail-safe commands")
    for words in ("0.260-0.280 s into the scenario", "30.0 ms wall (15.0 ms scenario", "at 0.250 s",
                  "at most 3.5 ms late", "1 daemon timeouts withdrawn",
                  "largest command latency (sensor frame on the bus to its command) 2.5 ms",
                  "files in run-7"):
        assert words in v, words
    assert "no log analysed" in bench.failsafe_evidence(bench.RunResult("osmc", 10.0, bench.Path("x"), REMOTE))


def test_the_loop_table_fits_100_columns_and_wide_has_every_column() -> None:
    r = bench.RunResult("skyhook-adaptive", 10.0, bench.Path("."), REMOTE, time_scale=5.0)
    r.loop = {"latency_p50_us": 310.0, "latency_p99_us": 900.0, "latency_max_us": 25000.0,
              "period_jitter_p99_us": 400.0, "samples_missed": 0, "frames_lost": 3, "failsafe_commands_in_scenario": 0,
              "emulator_max_lateness_ms": 1.5, "foreign_realtime": ["pid 1"]}
    narrow, wide = bench.loop_lines([r]), bench.loop_lines([r], wide=True)
    assert max(len(line) for line in narrow) <= 100 < max(len(line) for line in wide)
    assert "jitter p99" not in narrow[0] and "other rt" in wide[0] and narrow[1].split()[-1] == "5"
    assert wide[1].split()[1:5] == ["310", "900", "25000", "400"]
