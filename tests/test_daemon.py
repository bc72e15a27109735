"""The daemon core and its loop: rates, counters, CRC, fail-safe, determinism, virtual bus."""

from __future__ import annotations

import math
import threading
import time
import uuid

import can
import numpy as np
import pytest

from affosmc.base.laws import DEFAULT_LAW, law_mode
from affosmc.daemon.loop import (
    LATE_TIMEOUT_EVENTS,
    MAX_FRAME_AGE_S,
    DaemonCore,
    RateLimitedLog,
    RunOptions,
    Stats,
    Stop,
    Window,
    core_from_settings,
    frame_time,
    run,
)
from affosmc.daemon.settings import parse_settings
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.e2e import CounterChecker, E2EStatus
from affosmc.dbc.registry import COUNTER_MODULO

PERIOD_S = 0.002
ACC = FrameCodec(registry.SENSOR_ACCEL)
STR = FrameCodec(registry.SENSOR_STROKE)
STAT = FrameCodec(registry.DAMPER_STATUS)
CMD = FrameCodec(registry.DAMPER_COMMAND)
CST = FrameCodec(registry.CONTROLLER_STATUS)
REF = FrameCodec(registry.CONTROLLER_DIAG_REF)
ERR = FrameCodec(registry.CONTROLLER_DIAG_ERR)
FAILSAFE_STEP = 5
RECOVER = 10
Mode = registry.ControllerMode


def settings(channel: str = "unused", law: str = DEFAULT_LAW, **supervision: object) -> dict:
    return parse_settings({
        "bus": {"interface": "virtual", "channel": channel},
        "controller": {"law": law},
        "failsafe_step": FAILSAFE_STEP,
        "supervision": {"recover_good_samples": RECOVER, **supervision},
    })


def sensor_frames(n: int) -> list[can.Message]:
    """Sample set n: a bumpy ride, the same counter on both frames."""
    t = n * PERIOD_S
    accel = 1.5 * np.sin(2 * np.pi * np.array([1.2, 1.3, 1.1, 1.4]) * t) + 0.5 * np.sin(2 * np.pi * 11 * t)
    stroke = 0.02 * np.sin(2 * np.pi * np.array([1.0, 1.1, 9.0, 10.0]) * t)
    return [can.Message(arbitration_id=ACC.frame_id, data=ACC.encode(accel, n % COUNTER_MODULO), is_extended_id=False),
            can.Message(arbitration_id=STR.frame_id, data=STR.encode(stroke, n % COUNTER_MODULO), is_extended_id=False)]


def drive(ctl: DaemonCore, n_sets: int, start: int = 0) -> list[can.Message]:
    out: list[can.Message] = []
    for n in range(start, start + n_sets):
        now = n * PERIOD_S
        for msg in sensor_frames(n):
            out += ctl.process(now, msg)
        out += ctl.tick(now + 0.0005)
    return out


def commands(frames: list[can.Message]) -> list[np.ndarray]:
    checker = CounterChecker.for_message(registry.DAMPER_COMMAND)
    values = []
    for m in frames:
        if m.arbitration_id != CMD.frame_id:
            continue
        assert m.dlc == CMD.dlc and not m.is_extended_id
        assert checker.check(m.data) in (E2EStatus.OK, E2EStatus.INITIAL)  # good CRC, +1 counter
        v, _counter, _ok = CMD.decode(m.data)
        steps = v[1:]
        assert np.all((steps >= 0) & (steps <= 8)) and np.all(steps == np.round(steps))
        values.append(v)
    return values


@pytest.fixture(scope="module")
def warm() -> None:
    core_from_settings(settings()).warm_up()


def test_command_after_every_even_counter_set_and_status_at_cycle(warm: None) -> None:
    ctl = core_from_settings(settings(law="affosmc"))  # a law with the reference model
    frames = drive(ctl, 500)
    cmds = commands(frames)
    assert len(cmds) == 250  # every 4 ms
    ids = [m.arbitration_id for m in frames]
    per_status = round(CST.cycle_time_s / PERIOD_S)
    assert ids.count(CST.frame_id) == ids.count(REF.frame_id) == ids.count(ERR.frame_id) == 500 // per_status
    modes = [int(c[0]) for c in cmds]
    assert set(modes[: RECOVER // 2 - 1]) == {Mode.INIT} and set(modes[RECOVER // 2 + 1:]) == {Mode.AFFOSMC}
    steps = np.array([c[1:] for c in cmds])
    assert np.all(steps[: RECOVER // 2 - 1] == FAILSAFE_STEP)  # fail-safe until the good run completes
    assert len(np.unique(steps[RECOVER:])) > 1  # the law really commands
    ref = [m for m in frames if m.arbitration_id == REF.frame_id]
    err = [m for m in frames if m.arbitration_id == ERR.frame_id]
    assert [REF.decode(a.data)[1] for a in ref] == [ERR.decode(b.data)[1] for b in err]  # shared counter
    assert np.any(REF.decode(ref[-1].data)[0] != 0.0)


def test_replay_gives_the_same_commands(warm: None) -> None:
    a = drive(core_from_settings(settings()), 300)
    b = drive(core_from_settings(settings()), 300)
    assert [(m.arbitration_id, bytes(m.data)) for m in a] == [(m.arbitration_id, bytes(m.data)) for m in b]


def test_sensors_lost_timer_commands_fail_safe_then_recovery(warm: None) -> None:
    ctl = core_from_settings(settings(sensor_timeout_periods=3))
    drive(ctl, 100)
    assert ctl.sup.valid.all()
    t0 = 99 * PERIOD_S
    lost: list[can.Message] = []
    for i in range(1, 101):  # 100 ms without sensor frames, ticked every 1 ms
        lost += ctl.tick(t0 + i * 0.001)
    cmds = commands(lost)
    # Fail-safe from 3.5 periods (7 ms) after the last set, then one command every 4 ms.
    assert 22 <= len(cmds) <= 24
    assert all(int(c[0]) == Mode.FAILSAFE and np.all(c[1:] == FAILSAFE_STEP) for c in cmds)
    assert ctl.failsafe_commands == len(cmds)
    status = [CST.decode(m.data)[0] for m in lost if m.arbitration_id == CST.frame_id]
    assert len(status) >= 4 and all(s[CST.index("CornerFailSafeFL")] == 1 for s in status)
    back = drive(ctl, 40, start=200)
    cmds = commands(back)
    assert int(cmds[RECOVER // 2 - 2][0]) == Mode.FAILSAFE and int(cmds[-1][0]) == law_mode(DEFAULT_LAW)


def test_actuator_status_feeds_actual_step(warm: None) -> None:
    ctl = core_from_settings(settings())
    vals = np.zeros(len(STAT.signals))
    vals[:4] = [1, 2, 3, 4]
    ctl.process(0.0, can.Message(arbitration_id=STAT.frame_id, data=STAT.encode(vals, 0), is_extended_id=False))
    drive(ctl, 2)
    assert ctl.inputs[:, 3].tolist() == [1.0, 2.0, 3.0, 4.0]


# The loop's clock in slow motion (run.time_scale) in the virtual-bus test: every bound of the daemon
# on wall time is this many times longer, so a thread that waits for a CPU on a loaded machine changes
# nothing the test asserts. Under two busy processes beside it (1 s on / 1 s off, the test at nice 10)
# the daemon thread fell up to 1.16 s behind the feeder (sensor frame -> command, 120 runs); at 1000x the
# daemon withholds a command only from data 20 s old (max_data_age_s) and times the sensors out after
# 200 s (0.2 s x 1000), beyond the test's own 10 s waits.
SLOW_MOTION = 1000.0


def _wait_for_samples(ctl: DaemonCore, n: int, timeout_s: float = 10.0) -> None:
    """Until the daemon in its thread has read ``n`` sample sets, or ``timeout_s`` (the asserts say which)."""
    deadline = time.monotonic() + timeout_s
    while ctl.sup.samples < n and time.monotonic() < deadline:
        time.sleep(0.01)


def test_run_on_virtual_bus(warm: None) -> None:
    """The loop owns a python-can virtual bus in a thread, a feeder sends 200 sample sets 1 ms apart:
    every set read, a command after each even counter and none withheld, the final SHUTDOWN command,
    the stats. Real-time bounds are the live tier's (test_bench, test_faults_live): here the daemon's
    clock runs in slow motion, so what it sends depends on the frames, not on the scheduler."""
    channel = f"affosmc-test-{uuid.uuid4().hex}"
    daemon_bus = can.Bus(interface="virtual", channel=channel)
    feeder = can.Bus(interface="virtual", channel=channel)
    ctl = core_from_settings(settings(channel, sensor_timeout_periods=100))
    stop = Stop()
    result: dict[str, object] = {}

    def daemon() -> None:
        result["stats"] = run(daemon_bus, ctl, RunOptions(stats_interval_s=60.0, time_scale=SLOW_MOTION), stop)

    thread = threading.Thread(target=daemon)
    thread.start()
    received: list[can.Message] = []
    try:
        first = feeder.recv(10.0)  # the daemon is up: timer-driven fail-safe commands while no sensors
        assert first is not None and first.arbitration_id in (CMD.frame_id, CST.frame_id, REF.frame_id)
        n_sets = 200
        for n in range(n_sets):
            for msg in sensor_frames(n):
                feeder.send(msg)
            time.sleep(0.001)
            while (m := feeder.recv(0)) is not None:
                received.append(m)
        _wait_for_samples(ctl, n_sets)
    finally:
        stop.requested = True
        thread.join(10.0)
    while (m := feeder.recv(0.05)) is not None:
        received.append(m)
    daemon_bus.shutdown()
    feeder.shutdown()
    assert not thread.is_alive()
    assert ctl.sup.samples == 200 and ctl.sup.samples_missed == 0 and ctl.sup.sensor_timeouts == 0
    # sensor-driven: one command after every even counter, every set stepped, nothing withheld (read behind
    # a backlog, data older than max_data_age_s); the rest are the clock's fail-safe commands before the
    # first set and the final one
    sensor_driven = ctl.commands_sent - ctl.failsafe_commands - 1
    assert sensor_driven == 100 and ctl.failsafe_commands >= 1
    assert ctl.samples_skipped == ctl.commands_skipped == ctl.stale_commands == 0
    received = [first, *received]
    cmds = commands(received)
    assert len(cmds) == ctl.commands_sent
    final = cmds[-1]
    assert int(final[0]) == Mode.SHUTDOWN and np.all(final[1:] == FAILSAFE_STEP)
    stats = result["stats"].as_dict(ctl)  # type: ignore[attr-defined]
    for key in ("latency_p50_us", "latency_p99_us", "latency_max_us", "period_jitter_p99_us", "samples_missed",
                "samples", "commands_sent", "rejected", "loop_rate_hz", "cpu_s"):
        assert key in stats
    assert stats["samples"] == 200 and stats["latency_p50_us"] > 0


class _DescheduledOnce:
    """A python-can virtual bus whose reader, once armed, is not run for ``away_s`` between a receive
    that found nothing and its clock, while the sensors go on sending into its queue."""

    def __init__(self, bus: can.BusABC, away_s: float) -> None:
        self.bus, self.away_s = bus, away_s
        self.armed = threading.Event()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout)
        if msg is None and timeout and self.armed.is_set():
            self.armed.clear()
            time.sleep(self.away_s)
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)


def test_a_daemon_not_run_after_its_receive_reads_its_frames_before_a_timeout(warm: None) -> None:
    """The daemon's clock moves past the sensor timeout while the sensor frames, on time on the bus,
    wait unread in its queue (it was not run between a receive that found nothing and its clock):
    one more look at the bus finds them, so no timeout and no fail-safe command, only the backlog.
    Slow motion x10: the timeout (20.5 periods, 41 ms) is 410 ms of wall time, the absence 600 ms,
    the sets 20 ms of wall time apart."""
    channel = f"affosmc-test-{uuid.uuid4().hex}"
    feeder = can.Bus(interface="virtual", channel=channel)
    bus = _DescheduledOnce(can.Bus(interface="virtual", channel=channel), away_s=0.6)
    ctl = core_from_settings(settings(channel, sensor_timeout_periods=20))
    stop = Stop()
    stats = Stats()
    thread = threading.Thread(target=run, args=(bus, ctl, RunOptions(stats_interval_s=60.0, time_scale=10.0),
                                                stop, stats))
    thread.start()
    n_sets = 90
    before = -1
    try:
        for n in range(n_sets):
            if n == 40:
                assert ctl.sup.valid.all() and ctl.sup.sensor_timeouts == 0
                before = ctl.failsafe_commands
                bus.armed.set()
            for msg in sensor_frames(n):
                feeder.send(msg)
            time.sleep(0.02)
        _wait_for_samples(ctl, n_sets)
    finally:
        stop.requested = True
        thread.join(10.0)
        feeder.shutdown()
        bus.bus.shutdown()
    assert not thread.is_alive() and not bus.armed.is_set()  # it was away once
    assert ctl.sup.samples == n_sets and ctl.sup.samples_missed == 0
    assert stats.frames_found_before_timeout == 1
    assert ctl.sup.sensor_timeouts == 0 and ctl.sup.late_timeouts == 0
    assert ctl.failsafe_commands == before  # no fail-safe command from the absence
    assert ctl.samples_skipped + ctl.commands_skipped > 0  # it read a backlog


def test_a_late_timeout_is_recorded_with_where_its_frames_were_held() -> None:
    stats = Stats()
    stats.add_late_timeout(None, 5.0, 1.0)  # nothing withdrawn: nothing recorded
    stats.add_late_timeout(("SensorAccel", 100.000, 100.002), 100.032, 2.0)  # read 30 ms of wall time late
    (event,) = stats.late_timeout_events
    assert event == {"message": "SensorAccel", "last_frame_s": 100.0, "frame_s": 100.002, "read_s": 100.032,
                     "held_ms": 15.0}  # in controller time: x2 slow motion
    for i in range(LATE_TIMEOUT_EVENTS + 5):
        stats.add_late_timeout(("SensorStroke", float(i), i + 0.002), i + 0.03, 1.0)
    assert len(stats.late_timeout_events) == LATE_TIMEOUT_EVENTS  # the latest only
    assert stats.late_timeout_events[-1]["last_frame_s"] == float(LATE_TIMEOUT_EVENTS + 4)


def test_repeated_warnings_are_rate_limited(caplog: pytest.LogCaptureFixture) -> None:
    log = RateLimitedLog(interval_s=10.0)
    with caplog.at_level("WARNING"):
        for i in range(1000):
            log.warning(i * 0.001, "lost", "sensor frames lost")
        log.warning(10.5, "lost", "sensor frames lost")
    assert [r.getMessage() for r in caplog.records] == [
        "sensor frames lost", "sensor frames lost (999 more since last report)"]


def test_bad_frame_on_the_bus_does_not_stop_commands(warm: None) -> None:
    ctl = core_from_settings(settings())
    out = drive(ctl, 50)
    junk = can.Message(arbitration_id=ACC.frame_id, data=b"\xff" * 8, is_extended_id=False)
    out += ctl.process(0.1, junk)
    out += drive(ctl, 50, start=50)
    assert ctl.sup.rejected["bad_crc"] == 1
    assert len(commands(out)) == 50


def test_lost_even_sample_set_still_gets_its_command(warm: None) -> None:
    ctl = core_from_settings(settings())
    drive(ctl, 20)
    sent = ctl.commands_sent
    out: list[can.Message] = []
    for msg in sensor_frames(21):  # set 20 (even) lost, within counter_max_gap
        out += ctl.process(21 * PERIOD_S, msg)
    assert len(commands(out)) == 1 and ctl.commands_sent == sent + 1
    assert ctl.sup.samples_missed == 1


def test_sets_too_old_for_a_sensor_timeout_send_fail_safe_commands(warm: None) -> None:
    """Every set stale (the bus's timestamps behind the daemon's clock, a daemon stalling on and on): no command
    from the data, and once no fresh set's command went out for a sensor timeout, fail-safe commands instead."""
    ctl = core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "x"},
                                             "supervision": {"recover_good_samples": 2}}))
    fresh = commands(drive(ctl, 20))
    assert fresh and all(v[0] != int(registry.ControllerMode.FAILSAFE) for v in fresh[-3:])
    sent: list[tuple[float, np.ndarray]] = []
    for n in range(20, 60):
        now = n * PERIOD_S
        for msg in sensor_frames(n):
            if ctl.feed(now, msg):
                sent += [(now, v) for v in commands(ctl.compute(now, age_s=0.5))]
    first = 18 * PERIOD_S  # the last fresh command's set (a command every second set: the even counters)
    assert ctl.stale_commands == 20 and ctl.stale_failsafe_commands == len(sent) > 0
    assert all(t - first > ctl.sup.accel.timeout_s for t, _ in sent)  # none before a sensor timeout
    assert all(v[0] == int(registry.ControllerMode.FAILSAFE) and np.all(v[1:] == ctl.failsafe_step) for _, v in sent)
    assert len(sent) >= 20 - math.ceil(ctl.sup.accel.timeout_s / ctl.command_period_s) - 1  # every command set on
    assert commands(drive(ctl, 2, start=60))  # fresh sets again: commands from the data
    assert ctl.stale_failsafe_commands == len(sent)


def test_sensor_frames_whose_counters_never_meet_get_the_timers_fail_safe(warm: None) -> None:
    ctl = core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "x"},
                                             "supervision": {"recover_good_samples": 2}}))
    drive(ctl, 20)
    assert ctl.sup.valid.all() and ctl.current_mode() == ctl.mode
    out: list[can.Message] = []
    for n in range(20, 40):  # SensorStroke two cycles behind SensorAccel: nothing pairs, nothing times out
        now = n * PERIOD_S
        acc, _ = sensor_frames(n)
        _, stroke = sensor_frames(n - 2)
        out += ctl.process(now, acc) + ctl.process(now, stroke) + ctl.tick(now + 0.0005)
    fail_safe = commands(out)
    assert ctl.sup.pairing_timeouts == 1 and ctl.sup.sensor_timeouts == 0 and ctl.failsafe_commands > 0
    assert len(fail_safe) >= 5 and all(np.all(v[1:] == ctl.failsafe_step) for v in fail_safe[-5:])
    failsafe_mode = int(registry.ControllerMode.FAILSAFE)
    assert all(v[0] == failsafe_mode for v in fail_safe[-5:]) and ctl.current_mode() == failsafe_mode


def test_stats_windows_are_bounded() -> None:
    w = Window(size=100)
    for i in range(1000):
        w.add(float(i) * 1e-3)
    assert len(w) == 100 and w.maximum == 0.999
    assert 0.900 <= w.percentile(0) <= 0.900 * (1 + Window.RESOLUTION)  # the oldest 900 values are gone
    assert w.percentile(100) == 0.999


def nearest_rank(values: np.ndarray, q: float) -> float:
    ordered = np.sort(values)
    return float(ordered[min(len(ordered), max(1, math.ceil(q / 100 * len(ordered)))) - 1])


@pytest.mark.parametrize("q", [0, 1, 50, 90, 99, 99.9, 100])
def test_a_window_percentile_is_the_nearest_rank_value_to_1_percent_above_never_below(q: float) -> None:
    rng = np.random.default_rng(7)
    # latencies of a loop: a log-normal bulk around 300 us, a tail of ms stalls, exact zeros (no jitter)
    values = np.concatenate([rng.lognormal(np.log(300e-6), 0.5, 5000), rng.uniform(2e-3, 40e-3, 50), np.zeros(20)])
    rng.shuffle(values)
    w = Window(size=len(values))
    for v in values:
        w.add(float(v))
    want = nearest_rank(values, q)
    got = w.percentile(q)
    assert want * (1 - 1e-12) <= got <= max(want * (1 + Window.RESOLUTION), Window.LOW_S)


def test_a_window_takes_what_a_clock_can_give_without_raising() -> None:
    w = Window(size=8)
    for v in (0.0, -5e-6, float("nan"), 1e-9, 250.0, float("inf"), 1e-3):
        w.add(v)
    assert w.percentile(0) == 0.0 and w.percentile(100) == float("inf") == w.maximum
    assert 1e-3 <= w.percentile(70) <= 1e-3 * (1 + Window.RESOLUTION)  # rank 5 of 7
    assert Window(size=4).percentile(99) == 0.0


def test_backlog_computes_once_on_the_newest_set_and_counts_the_skipped() -> None:
    acc, stroke = FrameCodec(registry.SENSOR_ACCEL), FrameCodec(registry.SENSOR_STROKE)
    ctl = core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "x"},
                                                   "supervision": {"recover_good_samples": 1}}))
    def set_frames(n: int, a: float) -> list[can.Message]:
        return [can.Message(arbitration_id=acc.frame_id, data=acc.encode([a] * 4, n), is_extended_id=False),
                can.Message(arbitration_id=stroke.frame_id, data=stroke.encode([0.01] * 4, n), is_extended_id=False)]

    for m in set_frames(0, 0.1):
        ctl.process(0.0, m)
    pending = [ctl.feed(0.004, m) for n in range(1, 9) for m in set_frames(n, 0.1 + 0.01 * n)]  # a backlog of 8
    assert sum(pending) == 8 and ctl.sample_index == 1  # fed, nothing computed yet
    out = ctl.compute(0.004)
    assert ctl.samples_skipped == 7 and ctl.sample_index == 9  # one step over the 8 periods
    assert ctl.inputs[0, 0] == pytest.approx(0.18, abs=0.005)  # on the newest set's data
    assert [m.arbitration_id for m in out][:1] == [ctl.cmd.frame_id]
    for m in set_frames(10, 0.2):
        ctl.feed(0.006, m)
    assert all(m.arbitration_id != ctl.cmd.frame_id for m in ctl.compute(0.006, age_s=1.0))
    assert ctl.stale_commands == 1  # data 1 s old: no command from it


def test_frame_time_is_the_bus_time_on_the_controllers_clock() -> None:
    msg = can.Message(arbitration_id=0x100, data=b"\0" * 8, timestamp=1000.0)
    assert frame_time(msg, 50.0, wall_s=1000.03) == pytest.approx(49.97)  # read 30 ms after it was on the bus
    assert frame_time(msg, 50.0, time_scale=3.0, wall_s=1000.03) == pytest.approx(49.99)  # slow motion
    assert frame_time(msg, 50.0, wall_s=999.0) == 50.0  # stamped in the future: a clock step, the receive time
    assert frame_time(msg, 50.0, wall_s=1000.0 + MAX_FRAME_AGE_S + 1) == 50.0
    assert frame_time(can.Message(arbitration_id=0x100, timestamp=0.0), 50.0) == 50.0  # no timestamp


def test_a_backlog_is_stepped_set_by_set_and_only_the_sets_not_behind_send() -> None:
    acc, stroke = FrameCodec(registry.SENSOR_ACCEL), FrameCodec(registry.SENSOR_STROKE)
    ctl = core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "x"},
                                                   "supervision": {"recover_good_samples": 1}}))

    def set_frames(n: int) -> list[can.Message]:
        c = n % COUNTER_MODULO
        return [can.Message(arbitration_id=acc.frame_id, data=acc.encode([0.1] * 4, c), is_extended_id=False),
                can.Message(arbitration_id=stroke.frame_id, data=stroke.encode([0.01] * 4, c),
                            is_extended_id=False)]

    sent = 0
    for n in range(20):  # a stalled daemon reads 20 sets at once, 40 ms after the first was on the bus
        now = 0.04
        for m in set_frames(n):
            if ctl.feed(n * 0.002, m, now):
                age = now - n * 0.002
                out = ctl.compute(now, age, behind=n < 19 and age > ctl.backlog_age_s)
                sent += sum(f.arbitration_id == ctl.cmd.frame_id for f in out)
    assert ctl.sample_index == 20 and ctl.samples_skipped == 0  # every set stepped, with its own dt
    assert ctl.sup.sensor_timeouts == 0  # the bus times show no gap: the stall is the daemon's, not the bus's
    assert ctl.commands_skipped > 0 and sent == 10 - ctl.commands_skipped - ctl.stale_commands
