"""Live fault reactions: the daemon and the emulator as real processes over the loopback hub.

Each test runs both processes on python-can-remote's hub (``interface: remote``), injects a
fault (a process killed with SIGKILL, a dropped sensor message, a flood of garbage frames)
and asserts the reaction and its timing from the frames on the bus: their bus timestamps
(stamped by the hub) and, where a bound is in emulator ticks, the sensor frames between two
events (one SensorAccel per tick). Wall-clock sleeps only wait for things to happen; no
assertion depends on them. The bounds are the documented ones (docs/daemon.md,
docs/emulator.md) plus a margin for a loaded two-core machine; docs/faults.md lists them
with measured values.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import live_helpers as H
import numpy as np
import pytest

from affosmc.dbc import registry
from affosmc.dbc.registry import COUNTER_MODULO
from affosmc.emulator.faults import GARBAGE_KINDS, FaultInjector, fault_from_mapping
from affosmc.tools.transport import Transport

pytest.importorskip("can_remote")

pytestmark = [pytest.mark.slow, pytest.mark.live]

CMD, STATUS, DSTATUS = registry.DAMPER_COMMAND, registry.CONTROLLER_STATUS, registry.DAMPER_STATUS
ACC, STR = registry.SENSOR_ACCEL, registry.SENSOR_STROKE
MODE = registry.ControllerMode

# daemon supervision.sensor_timeout_periods: 10 (21 ms) rather than the default 3 (7 ms), whose
# margin a loaded machine's delivery hiccups over the TCP hub (up to ~7 ms) can eat
TIMEOUT_PERIODS = 10
RECOVER = 25  # daemon supervision.recover_good_samples (the default)
DAEMON_FAILSAFE_STEP = 6
SENSOR_TIMEOUT_S = (TIMEOUT_PERIODS + 0.5) * H.PERIOD_S  # 21 ms: no accepted frame for this long
COMMAND_PERIOD_S = 0.004  # s
RECV_TIMEOUT_S = 0.001  # s, the daemon's longest blocking receive
STATUS_PERIOD_S = 0.020  # s, ControllerStatus cycle
MARGIN_S = 0.020  # s added to every bus-time bound: scheduling on a loaded 2-core machine
# s, the hub's stamp against the daemon's receive: a gap this near the timeout may count or not
JITTER_S = 2 * H.PERIOD_S
# Documented bound of the first fail-safe command after the last good sensor frame (21 + 4 + 1 ms).
FAILSAFE_BOUND_S = SENSOR_TIMEOUT_S + COMMAND_PERIOD_S + RECV_TIMEOUT_S


@pytest.fixture()
def capture(hub: Transport, tmp_path: Path) -> Iterator[H.Capture]:
    cap = H.Capture(hub.bus_config)
    try:
        yield cap
    finally:
        cap.close(tmp_path / "run.log")


def _start_daemon(hub: Transport, capture: H.Capture, tmp_path: Path, **kw: Any) -> Any:
    sup = {"sensor_timeout_periods": TIMEOUT_PERIODS, "recover_good_samples": RECOVER}
    daemon = H.spawn("daemon", H.daemon_config(hub.bus_config, tmp_path, failsafe_step=DAEMON_FAILSAFE_STEP,
                                               supervision=sup, **kw), tmp_path, "daemon")
    capture.wait(H.seen(CMD), H.START_TIMEOUT_S, "the daemon's first DamperCommand", [daemon])
    return daemon


def _stop_daemon(daemon: Any, tmp_path: Path) -> dict[str, Any]:
    code = H.terminate(daemon)
    log = H.read_log(tmp_path, "daemon")
    assert code == 0, log
    assert "Traceback" not in log, log
    return H.read_json(tmp_path / "daemon-stats.json")


def _gaps(t_s: np.ndarray, longer_s: float) -> int:
    """Gaps longer than ``longer_s`` between consecutive frames of one stream (the hub's stamps)."""
    return int(np.sum(np.diff(t_s) > longer_s))


def _law_commands_after(cmd: H.Decoded, after_s: float) -> float | None:
    return H.first_after(cmd.t_s, after_s, cmd.mode() == int(MODE.AFFOSMC))


def _assert_failsafe_reaction(msgs: list[Any], t_last_good: float, t_back: float) -> float:
    """Fail-safe commands and status between the last good sensor frame and the sensors' return."""
    cmd = H.decode(msgs, CMD)
    mode = cmd.mode()
    t_fs = H.first_after(cmd.t_s, t_last_good, mode == int(MODE.FAILSAFE))
    assert t_fs is not None, "no FAILSAFE command after the sensors went away"
    assert t_fs - t_last_good <= FAILSAFE_BOUND_S + MARGIN_S, (
        f"first fail-safe command {1e3 * (t_fs - t_last_good):.1f} ms after the last sensor frame")
    gap = (cmd.t_s >= t_fs) & (cmd.t_s < t_back)
    assert np.all(mode[gap] == int(MODE.FAILSAFE))
    assert np.all(cmd.corners(registry.TARGET_STEP)[gap] == DAEMON_FAILSAFE_STEP)
    assert np.all(cmd.crc_ok)
    # clock-driven every 4 ms while the sensors are lost: at least half of them on the bus
    assert int(gap.sum()) >= 0.5 * (t_back - t_fs) / COMMAND_PERIOD_S
    st = H.decode(msgs, STATUS)
    during = (st.t_s > t_fs) & (st.t_s < t_back)
    assert during.any(), "no ControllerStatus while the sensors were lost"
    first = np.nonzero(during)[0][0]
    assert st.t_s[first] - t_last_good <= SENSOR_TIMEOUT_S + STATUS_PERIOD_S + MARGIN_S
    assert np.all(st.corners(registry.CORNER_FAIL_SAFE)[during] == 1)
    assert np.all(st.corners(registry.CORNER_FAULT)[during] == 1)
    assert np.all(st.mode()[during] == int(MODE.FAILSAFE))
    return t_fs


def _assert_recovery(msgs: list[Any], t_back: float) -> float:
    """Law commands again after ``RECOVER`` good sample sets; status all valid afterwards."""
    cmd = H.decode(msgs, CMD)
    t_rec = _law_commands_after(cmd, t_back - H.EPS_S)
    assert t_rec is not None, "the daemon did not leave FAILSAFE after the sensors came back"
    acc_t, str_t = H.timestamps(msgs, ACC), H.timestamps(msgs, STR)
    sets = H.sets_since_reset(acc_t, str_t, t_rec, t_back - H.EPS_S, SENSOR_TIMEOUT_S)
    # Never before the good run is complete (the safety property); then at the next even-counter
    # set (+1), +2 for pairing. The sets are counted on the hub's clock, so sets stamped while the
    # daemon was descheduled count too: the same scheduling margin as every bus-time bound.
    late_sets = round(MARGIN_S / H.PERIOD_S)
    assert RECOVER <= sets <= RECOVER + 3 + late_sets, f"recovered after {sets} good sample sets"
    between = (cmd.t_s > t_back) & (cmd.t_s < t_rec)
    assert np.all(cmd.mode()[between] == int(MODE.FAILSAFE))
    st = H.decode(msgs, STATUS)
    t_end = float(acc_t.max())  # the emulator's last sample set: the sensors are lost again after it
    later = np.nonzero((st.t_s > t_rec + H.EPS_S) & (st.t_s < t_end))[0][:3]  # the next 60 ms
    assert later.size >= 2
    assert np.all(st.corners(registry.CORNER_FAIL_SAFE)[later] == 0)
    assert np.all(st.corners(registry.CORNER_FAULT)[later] == 0)
    assert np.all(st.mode()[later] == int(MODE.AFFOSMC))
    return t_rec


def test_emulator_killed_and_restarted(hub: Transport, capture: H.Capture, tmp_path: Path) -> None:
    """SIGKILL of the emulator: every corner fail-safe within the sensor timeout; recovery on the new one."""
    daemon = _start_daemon(hub, capture, tmp_path)
    try:
        emu1 = H.spawn("emulator", H.emulator_config(hub.bus_config, tmp_path, "emu1", 60.0), tmp_path, "emu1")
        capture.wait(H.has_mode(MODE.AFFOSMC, 100), H.START_TIMEOUT_S, "law commands", [daemon, emu1])
        H.kill(emu1)
        capture.wait(lambda m: H.has_mode(MODE.FAILSAFE, 20)(m[-200:]), 10.0, "fail-safe commands", [daemon])
        n_before = len(capture)
        emu2 = H.spawn("emulator", H.emulator_config(hub.bus_config, tmp_path, "emu2", 1.0, start_delay_s=0.3),
                       tmp_path, "emu2")
        assert emu2.wait(H.START_TIMEOUT_S) == 0, H.read_log(tmp_path, "emu2")
        capture.wait(lambda m: len(m) > n_before, 5.0, "frames after the restart")
    finally:
        stats = _stop_daemon(daemon, tmp_path)
    msgs = capture.snapshot()
    first_life, second_life = msgs[:n_before], msgs[n_before:]
    t_last = float(max(H.timestamps(first_life, ACC).max(), H.timestamps(first_life, STR).max()))
    t_back = float(H.timestamps(second_life, ACC).min())
    _assert_failsafe_reaction(msgs, t_last, t_back)
    _assert_recovery(msgs, t_back)
    assert stats["sensor_timeouts"] >= 2  # SensorAccel and SensorStroke each timed out


def test_drop_sensor_accel(hub: Transport, capture: H.Capture, tmp_path: Path) -> None:
    """SensorAccel dropped for 100 ms: fault and fail-safe flags, fail-safe step, recovery after."""
    daemon = _start_daemon(hub, capture, tmp_path)
    drop = {"kind": "drop", "message": ACC, "start_s": 1.0, "duration_s": 0.1}
    try:
        emu = H.spawn("emulator", H.emulator_config(hub.bus_config, tmp_path, "emu", 2.0, [drop]), tmp_path, "emu")
        assert emu.wait(H.START_TIMEOUT_S) == 0, H.read_log(tmp_path, "emu")
    finally:
        stats = _stop_daemon(daemon, tmp_path)
    msgs = capture.snapshot()
    acc_t, str_t = H.timestamps(msgs, ACC), H.timestamps(msgs, STR)
    i = H.dropped_gap(acc_t, str_t)
    t_last, t_back = float(acc_t[i]), float(acc_t[i + 1])
    # SensorStroke kept coming: the one of the last SensorAccel's tick, then the 50 ticks (100 ms) of the drop
    assert H.count_between(str_t, t_last, t_back - H.EPS_S) == 51
    t_fs = _assert_failsafe_reaction(msgs, t_last, t_back)
    # in emulator ticks: the timeout (3 frames missed + half a period) + command period + receive
    assert H.count_between(str_t, t_last, t_fs) <= TIMEOUT_PERIODS + 1 + 2 + 3
    _assert_recovery(msgs, t_back)
    ds = H.decode(msgs, DSTATUS)
    assert np.all(ds.corners(registry.ACT_FAIL_SAFE) == 0)  # the actuators never went without commands
    # the drop (SensorAccel), then both messages at the emulator's end; nothing else but a stall of the
    # rig that the hub's own stamps show (a gap longer than the timeout in a stream: one timeout each)
    low, high = (2 + _gaps(acc_t, SENSOR_TIMEOUT_S + d) + _gaps(str_t, SENSOR_TIMEOUT_S + d)
                 for d in (JITTER_S, -JITTER_S))
    assert low >= 3  # the drop itself
    assert low <= stats["sensor_timeouts"] <= high, (stats["sensor_timeouts"], low, high)
    assert stats["rejected"]["bad_crc"] == 0


def test_daemon_killed_actuators_fail_safe(hub: Transport, capture: H.Capture, tmp_path: Path) -> None:
    """SIGKILL of the daemon: actuators flag fail-safe after their timeout and drive to their step."""
    timeout_s, act_failsafe = 0.05, 8
    daemon = H.spawn("daemon", H.daemon_config(hub.bus_config, tmp_path, law="passive-soft"), tmp_path, "daemon")
    capture.wait(H.seen(CMD), H.START_TIMEOUT_S, "the daemon's first DamperCommand", [daemon])
    emu = H.spawn("emulator", H.emulator_config(hub.bus_config, tmp_path, "emu", 30.0, start_delay_s=0.3,
                                                stepper={"timeout_s": timeout_s, "failsafe_step": act_failsafe}),
                  tmp_path, "emu")
    try:
        def soft(m: list[Any]) -> bool:
            # the daemon running its law (not INIT: it commands its fail-safe step until the first valid
            # sample set) and the actuators there (they start at step 4, START_STEP: 30 ms from soft)
            cmd, ds = H.decode(m[-100:], CMD), H.decode(m[-100:], DSTATUS)
            return (bool(cmd.t_s.size) and cmd.mode()[-1] == H.MODE.PASSIVE_SOFT and bool(ds.t_s.size)
                    and ds.t_s[-1] > cmd.t_s[-1] and bool(np.all(ds.corners(registry.ACTUAL_STEP)[-1] == 0)))
        capture.wait(soft, H.START_TIMEOUT_S, "the daemon's soft commands, the actuators at them", [daemon, emu])
        H.kill(daemon)
        def at_failsafe(m: list[Any]) -> bool:
            ds = H.decode(m[-100:], DSTATUS)
            return bool(ds.t_s.size) and bool(np.all(ds.corners(registry.ACTUAL_STEP)[-1] == act_failsafe))
        capture.wait(at_failsafe, 10.0, "actuators at their fail-safe step", [emu])
    finally:
        code = H.terminate(emu)
        if daemon.poll() is None:
            H.kill(daemon)
    assert code == 0, H.read_log(tmp_path, "emu")
    msgs = capture.snapshot()
    cmd = H.decode(msgs, CMD)
    t_cmd = float(cmd.t_s.max())
    ds = H.decode(msgs, DSTATUS)
    flags, steps = ds.corners(registry.ACT_FAIL_SAFE), ds.corners(registry.ACTUAL_STEP)
    t_flag = H.first_after(ds.t_s, t_cmd, np.all(flags == 1, axis=1))
    t_at = H.first_after(ds.t_s, t_cmd, np.all(steps == act_failsafe, axis=1))
    assert t_flag is not None and t_at is not None
    acc_t = H.timestamps(msgs, ACC)
    ticks_flag, ticks_at = H.count_between(acc_t, t_cmd, t_flag), H.count_between(acc_t, t_cmd, t_at)
    timeout_ticks = round(timeout_s / H.PERIOD_S)
    status_ticks = 5  # DamperStatus every 10 ms
    travel_s = act_failsafe * 0.0075  # 8 steps of 7.5 ms
    # in emulator ticks: not before the timeout, within timeout + one status cycle (+2)
    assert timeout_ticks - 1 <= ticks_flag <= timeout_ticks + status_ticks + 2, ticks_flag
    assert ticks_at <= timeout_ticks + round(travel_s / H.PERIOD_S) + status_ticks + 3, ticks_at
    # in bus time
    assert t_flag - t_cmd <= timeout_s + 0.010 + MARGIN_S
    assert t_at - t_cmd <= timeout_s + travel_s + 0.010 + MARGIN_S
    # Held the last command until the timeout: no flag, each corner on its way to the last command's step
    # and never past it. That is the soft step, unless a stall of the rig just before the kill sent the
    # daemon to its fail-safe step (6) with its last commands.
    before = (ds.t_s > t_cmd) & (ds.t_s < t_flag)
    last_target = cmd.corners(registry.TARGET_STEP)[int(np.argmax(cmd.t_s))]
    at_cmd = steps[ds.t_s <= t_cmd][-1]
    lo, hi = np.minimum(at_cmd, last_target), np.maximum(at_cmd, last_target)
    assert np.all(flags[before] == 0) and np.all((steps[before] >= lo) & (steps[before] <= hi)), (
        at_cmd, last_target, steps[before])
    summary = H.read_json(tmp_path / "emu-trace.json")
    # every corner ends in fail-safe (a stall of the rig before the kill may add an enter and exit of its own)
    last_event = {e["corner"]: e["event"] for e in summary["failsafe_events"]}
    assert last_event == dict.fromkeys(registry.CORNERS, "enter"), summary["failsafe_events"]


GARBAGE_RATE_HZ = 500.0
GARBAGE_SEED = 7
FUZZ_DURATION_S = 4.0


def _garbage_on(frame_id: int, ticks: int) -> int:
    """Garbage frames the emulator's fault puts on ``frame_id`` in ``ticks`` ticks (seeded, offline)."""
    f = fault_from_mapping({"kind": "garbage", "rate_hz": GARBAGE_RATE_HZ, "kinds": list(GARBAGE_KINDS),
                            "seed": GARBAGE_SEED})
    inj = FaultInjector([f])
    return sum(1 for n in range(ticks) for fr in inj.apply(n * H.PERIOD_S, [], H.PERIOD_S)
               if fr.arbitration_id == frame_id and not fr.is_extended_id and not fr.is_error_frame
               and not fr.is_remote_frame)


def test_live_fuzz_garbage(hub: Transport, capture: H.Capture, tmp_path: Path) -> None:
    """500 garbage frames/s of every kind: the daemon keeps running, commands stay valid, rejects counted."""
    ticks = round(FUZZ_DURATION_S / H.PERIOD_S)
    # precondition: the seeded garbage never forges the daemon's own DamperCommand ID
    assert _garbage_on(H.ID[CMD], ticks) == 0
    daemon = _start_daemon(hub, capture, tmp_path)
    garbage = {"kind": "garbage", "rate_hz": GARBAGE_RATE_HZ, "kinds": list(GARBAGE_KINDS), "seed": GARBAGE_SEED}
    try:
        emu = H.spawn("emulator", H.emulator_config(hub.bus_config, tmp_path, "emu", FUZZ_DURATION_S, [garbage]),
                      tmp_path, "emu")
        assert emu.wait(H.START_TIMEOUT_S) == 0, H.read_log(tmp_path, "emu")
        assert daemon.poll() is None, "the daemon stopped under garbage"
    finally:
        stats = _stop_daemon(daemon, tmp_path)
    msgs = capture.snapshot()
    summary = H.read_json(tmp_path / "emu-trace.json")
    injected = summary["faults"][0]["injected"]
    assert injected >= 0.9 * GARBAGE_RATE_HZ * FUZZ_DURATION_S
    kinds = {"extended": sum(m.is_extended_id for m in msgs), "remote": sum(m.is_remote_frame for m in msgs),
             "error": sum(m.is_error_frame for m in msgs)}
    assert all(v > 0 for v in kinds.values()), kinds  # every kind reached the bus
    cmd = H.decode(msgs, CMD)
    raw = [m for m in msgs if m.arbitration_id == H.ID[CMD] and not m.is_extended_id]
    assert len(raw) == cmd.t_s.size  # every frame on the command ID is a 4-byte data frame ...
    assert np.all(cmd.crc_ok)  # ... with a good CRC ...
    steps = cmd.corners(registry.TARGET_STEP)
    assert np.all((steps >= 0) & (steps <= 8))  # ... and steps 0..8
    assert np.all(np.diff(cmd.counter) % COUNTER_MODULO == 1)  # one sender, none lost in the log
    rejected = stats["rejected"]
    assert rejected["bad_crc"] > 0 and rejected["foreign"] > 0, rejected  # own-ID payloads; remote/error frames
    assert stats["samples"] >= 0.9 * ticks  # the control kept running: sample sets processed
    assert summary["commands"]["rejected_total"] == 0  # the actuators accepted every command
    assert summary["commands"]["accepted"] >= 0.5 * ticks / 2
    law = cmd.mode() == int(MODE.AFFOSMC)
    assert law.sum() > 0  # corners recovered between bursts of forged sensor frames
