"""The HIL emulator: the tick against the simulator, command supervision, actuators, fail-safe,
the trace file; live on python-can's virtual bus, as a subprocess (SIGTERM, no bus) and as two
real processes over python-can-remote's loopback hub."""

from __future__ import annotations

import json
import pathlib
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
import live_helpers as H
import numpy as np
import pytest

from affosmc.base.exits import EX_UNAVAILABLE
from affosmc.base.laws import make_params
from affosmc.base.vehicle import controller_nominal, load_vehicle
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.e2e import profile2_crc, profile2_ok
from affosmc.dbc.registry import COUNTER_MODULO
from affosmc.emulator import hil
from affosmc.emulator import plant as P
from affosmc.emulator import process as E
from affosmc.emulator import trace as TR
from affosmc.emulator.closed_loop import closed_loop
from affosmc.emulator.faults import frame
from affosmc.emulator.hil import hil_tick
from affosmc.emulator.road import make_road
from affosmc.emulator.sensors import build_sensor_params, make_sensor_errors, sample_sensors
from affosmc.emulator.settings import parse_settings
from affosmc.emulator.stepper import build_stepper_params, make_stepper_state
from affosmc.tools import transport as T
from affosmc.tools.metrics import trace_metrics

CMD = FrameCodec(registry.DAMPER_COMMAND)
STEPPER_TIMEOUT_S = float(load_vehicle()["stepper"]["timeout_s"])  # s of plant time
ACC = FrameCodec(registry.SENSOR_ACCEL)
STROKE = FrameCodec(registry.SENSOR_STROKE)
STATUS = FrameCodec(registry.DAMPER_STATUS)
TRUTH = FrameCodec(registry.EMU_TRUTH)
MOTION = FrameCodec(registry.VEHICLE_MOTION)
CHANNEL_SEQ = iter(range(10_000))


def _settings(**over: Any) -> dict[str, Any]:
    data: dict[str, Any] = {"bus": {"interface": "virtual", "channel": f"emu-test-{next(CHANNEL_SEQ)}"},
                            "scenario": {"road": "C", "speed_kmh": 20.0, "duration_s": 0.4, "seed": 3}}
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return parse_settings(data)


def _command(targets: tuple[float, ...] | float, counter: int) -> can.Message:
    steps = (targets,) * 4 if isinstance(targets, (int, float)) else targets
    values = [float(registry.ControllerMode.AFFOSMC), *steps]
    return frame(CMD.frame_id, CMD.encode(values, counter))


def _status(frames: list[can.Message]) -> list[np.ndarray]:
    return [STATUS.decode(f.data)[0] for f in frames if f.arbitration_id == STATUS.frame_id]


# -- the tick, bus-free ---------------------------------------------------------------------------


def _offline(settings: dict[str, Any]) -> tuple[list[bytes], np.ndarray]:
    """Sensor payloads by sample_sensors + codec, and the simulator's truth, for the same scenario
    with the steppers held at the start step (passive-medium = what a command-less emulator does)."""
    sc = settings["scenario"]
    vehicle = P.load_vehicle()
    n = round(sc["duration_s"] / hil.SENSOR_PERIOD_S)
    wheelbase = float(vehicle["geometry"]["wheelbase_m"])

    def build() -> tuple[Any, ...]:
        p = P.build_plant_params(vehicle, load_kg=sc["load_kg"], damper_deviation=sc["damper_deviation"],
                                 friction_n=sc["friction_n"])
        road = make_road(sc["road"], sc["speed_kmh"] / 3.6, sc["duration_s"] + 1.0, sc["seed"], wheelbase)
        sp = build_sensor_params(vehicle)
        return p, road, sp, make_sensor_errors(sc["seed"], n, sp), build_stepper_params(vehicle)

    p, road, sp, errors, stp = build()
    x, st = P.make_state(hil.START_STEP), make_stepper_state(0.0, hil.START_STEP)
    u, y, sens, st_out = np.zeros((4, 2)), np.zeros(P.N_Y_BUF), np.zeros(8), np.full(4, float(hil.START_STEP))
    u[:, P.U_STEP] = st_out
    P.plant_outputs(0.0, u, (p, road), x, y)
    payloads: list[bytes] = []
    for k in range(n):
        sample_sensors(k, y, errors, sp, sens)
        payloads += [ACC.encode(sens[:4], k), STROKE.encode(sens[4:], k)]
        hil_tick(k * hil.SENSOR_PERIOD_S, hil.SENSOR_PERIOD_S / 2, 2, (np.zeros(4), np.zeros(4)), (p, road, stp),
                 (x, u, st), (y, st_out))
    p, road, sp, errors, stp = build()
    ctrl = make_params("passive-medium", controller_nominal(vehicle), {})
    trace = np.zeros((n, TR.N_T))
    closed_loop(n, ctrl, P.make_state(hil.START_STEP), p, road, stp, make_stepper_state(0.0, hil.START_STEP),
                     sp, errors, trace)
    return payloads, trace


def test_same_seed_gives_the_simulators_samples_bit_for_bit() -> None:
    settings = _settings()
    core = E.EmulatorCore(settings)
    sent = [core.tick(n, []) for n in range(core.n_samples)]
    payloads = [f.data for frames in sent for f in frames if f.arbitration_id in (ACC.frame_id, STROKE.frame_id)]
    expected, trace = _offline(settings)
    assert payloads == expected
    for col in (TR.T_HEAVE, TR.T_ROLL, TR.T_PITCH, *range(TR.T_ACC, TR.T_ACC + 4),
                *range(TR.T_TRAVEL, TR.T_STEP + 4)):
        assert np.array_equal(core.trace[:, col], trace[:, col]), col
    other = E.EmulatorCore(_settings(scenario={"seed": 4}))
    assert [f.data for f in other.tick(0, [])[:2]] != expected[:2]


def test_frames_of_a_tick_and_their_cycles() -> None:
    core = E.EmulatorCore(_settings())
    ticks = [core.tick(n, []) for n in range(40)]
    ids = [[f.arbitration_id for f in frames] for frames in ticks]
    # VehicleMotion (20 ms) leads its tick, so that tick's sample set is computed with it; then the set
    sensors = [i[1:3] if i[0] == MOTION.frame_id else i[:2] for i in ids]
    assert all(s == [ACC.frame_id, STROKE.frame_id] for s in sensors)
    assert [n for n, i in enumerate(ids) if i[0] == MOTION.frame_id] == [0, 10, 20, 30]  # 20 ms
    assert [n for n, i in enumerate(ids) if STATUS.frame_id in i] == list(range(0, 40, 5))  # 10 ms
    assert [n for n, i in enumerate(ids) if TRUTH.frame_id in i] == [0, 20]  # 40 ms
    truth = [TRUTH.decode(f.data) for frames in ticks for f in frames if f.arbitration_id == TRUTH.frame_id]
    assert [c for _, c, ok in truth] == [0, 1] and all(ok for *_, ok in truth)
    motion = [MOTION.decode(f.data) for frames in ticks for f in frames if f.arbitration_id == MOTION.frame_id]
    assert [c for _, c, ok in motion] == [0, 1, 2, 3] and all(ok for *_, ok in motion)
    speed, valid = MOTION.index(registry.VEHICLE_SPEED), MOTION.index(registry.VEHICLE_SPEED_VALID)
    assert all(v[speed] == pytest.approx(20.0 / 3.6, abs=0.01 / 3.6) and v[valid] == 1.0 for v, _, _ in motion)
    quiet = E.EmulatorCore(_settings(truth=False))
    sent = [f.arbitration_id for n in range(20) for f in quiet.tick(n, [])]
    assert TRUTH.frame_id not in sent and MOTION.frame_id in sent  # the car's speed is not the bench's truth


def test_the_pre_roll_sends_the_scenarios_speed() -> None:
    core = E.EmulatorCore(_settings())
    frames = [f for k in range(20) for f in core.idle_frames(k)]
    motion = [MOTION.decode(f.data)[0] for f in frames if f.arbitration_id == MOTION.frame_id]
    assert len(motion) == 2  # 20 ms; no step in the speed when the scenario starts
    assert all(v[MOTION.index(registry.VEHICLE_SPEED)] == pytest.approx(20 / 3.6, abs=0.01 / 3.6) for v in motion)
    assert all(f.arbitration_id != TRUTH.frame_id for f in frames)


def test_valid_commands_move_the_actuators_one_step_per_7_5_ms() -> None:
    core = E.EmulatorCore(_settings())
    frames: list[can.Message] = []
    for n in range(40):
        rx = [_command(8.0, n // 2)] if n % 2 == 0 else []
        frames += core.tick(n, rx)
    steps = core.trace[:40, TR.T_STEP:TR.T_STEP + 4]
    assert np.all(steps == steps[:, :1])  # all corners alike
    pos = steps[:, 0]
    assert pos[0] == 4 and np.all(np.diff(pos) >= 0) and set(np.diff(pos)) <= {0.0, 1.0}
    # Row n holds the position after the sub-step at t = 2n - 1 ms; step k completes at k * 7.5 ms.
    for k in range(1, 5):
        first = int(np.argmax(pos >= 4 + k))
        assert (2 * first - 1) * 1e-3 >= k * 7.5e-3 - 1e-9 > (2 * first - 3) * 1e-3, (k, first)
    status = _status(frames)
    assert status[-1][0:4].tolist() == [8.0] * 4 and status[-1][8:12].tolist() == [0.0] * 4
    assert core.counts.commands_accepted == 20 and core.counts.rejected_total == 0
    assert np.all(core.trace[1:40, TR.T_CMD:TR.T_CMD + 4] == 8.0)


def test_command_timeout_drives_to_the_failsafe_step_and_reports_it() -> None:
    core = E.EmulatorCore(_settings(stepper={"timeout_s": 0.02, "failsafe_step": 7}))
    frames = core.tick(0, [_command(2.0, 0)])
    for n in range(1, 60):
        frames += core.tick(n, [])
    pos = core.trace[:60, TR.T_STEP + 2]
    assert pos.min() == 2 and pos[-1] == 7
    assert [e["event"] for e in core.counts.failsafe_events] == ["enter"] * 4
    assert all(0.02 <= e["t_s"] <= 0.024 for e in core.counts.failsafe_events)
    status = _status(frames)
    assert status[0][8:12].tolist() == [0.0] * 4 and status[-1][8:12].tolist() == [1.0] * 4
    frames = core.tick(60, [_command(3.0, 1)])
    assert [e["event"] for e in core.counts.failsafe_events[4:]] == ["leave"] * 4
    assert core.stepper_state[:, 4].tolist() == [0.0] * 4  # SS_FAILSAFE cleared


def _raw_command(step_nibble: int, counter: int) -> can.Message:
    data = bytearray(CMD.encode([7.0, 4.0, 4.0, 4.0, 4.0], counter))
    data[2] = (step_nibble & 0x0F) | (data[2] & 0xF0)  # TargetStepFL, bits 16..19
    data[0] = profile2_crc(data, CMD.data_id)
    return frame(CMD.frame_id, bytes(data))


def test_bad_commands_are_ignored_and_counted_by_cause() -> None:
    core = E.EmulatorCore(_settings())
    core.tick(0, [_command(6.0, 0)])
    bad_crc = _command(1.0, 1)
    bad_crc.data = bytes([bad_crc.data[0] ^ 0x55]) + bad_crc.data[1:]
    rx = [bad_crc, _command(1.0, 0),  # repeated counter
          _command(1.0, 9),  # jump of 9 > counter_max_gap 2 (re-synchronises on 9)
          frame(CMD.frame_id, _command(1.0, 10).data[:3]),  # wrong DLC
          _raw_command(12, 10),  # TargetStepFL 12: outside 0..8
          frame(CMD.frame_id, b"", remote=True, dlc=4), frame(CMD.frame_id, _command(1.0, 10).data, extended=True),
          frame(0x7FF, b"\x00" * 8), frame(0, b"", error=True)]
    frames = core.tick(1, rx)
    for n in range(2, 6):
        frames += core.tick(n, [])
    rej = core.counts.commands_rejected
    assert rej == {"bad_crc": 1, "bad_dlc": 1, "repeated": 1, "wrong_sequence": 1, "implausible": 1}
    assert core.counts.commands_accepted == 1 and core.counts.other_frames == 4
    assert core.stepper_state[:, 1].tolist() == [6.0] * 4  # SS_TARGET: only the valid command counted
    assert _status(frames)[-1][12] == 5  # CmdRejectCount
    core.tick(6, [_command(1.0, 11)])  # the stream goes on after the re-synchronisation
    assert core.counts.commands_accepted == 2 and core.stepper_state[0, 1] == 1.0


def test_trace_file_loads_as_a_run_trace(tmp_path: pathlib.Path) -> None:
    core = E.EmulatorCore(_settings(scenario={"duration_s": 1.0}))
    for n in range(core.n_samples):
        core.tick(n, [_command(5.0, n // 2)] if n % 2 == 0 else [])
    path = E.write_trace(tmp_path / "emu", core, core.summary())
    assert path.name == "emu.npz" and path.with_suffix(".json").is_file()
    with np.load(path) as data:
        assert data["trace"].shape == (500, TR.N_T) and data["t_s"].shape == (500,)
        assert np.all(np.isnan(data["trace"][:, TR.T_REF:TR.T_ERR + 4]))
    run, summary = TR.load_trace(path)
    assert run.corner_accel_mps2.shape == (500, 4) and run.step[-1].tolist() == [5.0] * 4
    assert run.t_s[1] == pytest.approx(0.002) and run.speed_kmh == 20.0 and run.road == "C"
    assert summary["commands"]["accepted"] == 250 and summary["ticks"] == 500
    assert json.loads(path.with_suffix(".json").read_text())["frames_sent"] == {}
    metrics = trace_metrics(run, settle_s=0.2)
    assert metrics["heave_rms_mps2"] > 0


def test_pacing_counts_late_ticks_without_drift() -> None:
    fake = iter([0.0, 0.0011, 0.0011, 0.0011])
    pacing = E.Pacing(tolerance_s=0.0005)
    assert pacing.wait_until(0.001, clock=lambda: next(fake)) == pytest.approx(0.0001)
    assert pacing.late_ticks == 0
    late = E.Pacing(tolerance_s=0.0005)
    assert late.wait_until(0.0, clock=lambda: 0.002) == pytest.approx(0.002)
    assert late.late_ticks == 1 and late.max_lateness_s == pytest.approx(0.002)


def test_pacing_catches_up_at_a_bounded_rate() -> None:
    now = [0.100]  # a 100 ms stall: ticks 0..49 are all due

    def clock() -> float:
        now[0] += 1e-6  # every clock read costs a microsecond
        return now[0]

    pacing = E.Pacing(tolerance_s=0.0005, catch_up_factor=4.0)
    starts = []
    for n in range(200):
        pacing.wait_until(n * 0.002, clock=clock)
        starts.append(now[0])
    gaps = np.diff(starts)
    assert gaps.min() >= 0.0005 - 1e-9  # never faster than 4x real time
    assert starts[-1] == pytest.approx(199 * 0.002, abs=1e-5)  # caught up: back on the absolute deadline
    assert pacing.late_ticks > 0 and pacing.max_lateness_s == pytest.approx(0.1, abs=1e-4)


# -- live on the virtual bus ----------------------------------------------------------------------


class MiniDaemon(threading.Thread):
    """Answers every sample set with an even counter by a DamperCommand (the daemon's timing)."""

    def __init__(self, bus: Any, target: float) -> None:
        super().__init__(daemon=True)
        self.bus, self.target, self.stop, self.sent = bus, target, threading.Event(), 0

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is None or msg.arbitration_id != STROKE.frame_id or msg.dlc != STROKE.dlc:
                continue
            if (msg.data[1] & 0x0F) % 2 == 0:
                data = CMD.encode([float(registry.ControllerMode.AFFOSMC), *[self.target] * 4], self.sent)
                self.bus.send(can.Message(arbitration_id=CMD.frame_id, data=data, is_extended_id=False))
                self.sent += 1


def _received(bus: Any) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        out.append(msg)
    return out


@pytest.fixture
def virtual_buses() -> Iterator[tuple[dict[str, Any], Any, Any, Any]]:
    settings = _settings(scenario={"duration_s": 1.0},
                         faults=[{"kind": "drop", "message": "SensorAccel", "start_s": 0.5, "duration_s": 0.05}])
    cfg = settings["bus"]
    buses = [can.Bus(**cfg) for _ in range(3)]
    yield settings, *buses
    for bus in buses:
        bus.shutdown()


@pytest.mark.live  # the emulator in real time, answered by a thread within the stepper timeout
def test_live_on_virtual_bus(virtual_buses: tuple[dict[str, Any], Any, Any, Any]) -> None:
    settings, emu_bus, daemon_bus, log_bus = virtual_buses
    daemon = MiniDaemon(daemon_bus, 8.0)
    daemon.start()
    emu = E.Emulator(settings, emu_bus)
    try:
        emu.run()
    finally:
        daemon.stop.set()
        daemon.join(5.0)
    log = _received(log_bus)
    acc = [m for m in log if m.arbitration_id == ACC.frame_id]
    stroke = [m for m in log if m.arbitration_id == STROKE.frame_id]
    assert len(stroke) == 500 and len(acc) == 475  # 50 ms of SensorAccel dropped by the fault
    assert [m.data[1] & 0x0F for m in stroke] == [n % COUNTER_MODULO for n in range(500)]
    assert [m.data[1] & 0x0F for m in acc] == [n % COUNTER_MODULO for n in range(500) if not 250 <= n < 275]
    assert all(profile2_ok(m.data, STROKE.data_id) for m in stroke)
    assert all(profile2_ok(m.data, ACC.data_id) for m in acc)
    assert all(m.dlc == 8 and not m.is_extended_id for m in acc + stroke)
    status = [STATUS.decode(bytes(m.data))[0] for m in log if m.arbitration_id == STATUS.frame_id]
    assert len(status) == 100 and status[-1][0:4].tolist() == [8.0] * 4
    summary = emu.summary()
    assert summary["frames_sent"]["SensorAccel"] == 475 and summary["faults"][0]["injected"] == 25
    assert summary["commands"]["accepted"] > 0 and summary["commands"]["rejected_total"] == 0
    assert summary["ticks"] == 500 and not summary["stopped_early"]


def test_no_bus_exits_69(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "emu.yaml"
    cfg.write_text(f"bus: {{interface: remote, channel: 'ws://127.0.0.1:{T.free_port()}/'}}\n")
    assert E.main(["--config", str(cfg)]) == EX_UNAVAILABLE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot open bus" in err[0]


# -- real processes -------------------------------------------------------------------------------


def test_sigterm_stops_cleanly_and_writes_the_trace(tmp_path: pathlib.Path) -> None:
    cfg = tmp_path / "emu.yaml"
    trace = tmp_path / "run.npz"
    cfg.write_text(f"bus: {{interface: virtual, channel: sigterm}}\nscenario: {{duration_s: 60}}\n"
                   f"trace_file: {trace}\n")
    proc = subprocess.Popen([sys.executable, "-m", "affosmc", "emulator", "--config", str(cfg)],
                            stderr=subprocess.PIPE, text=True)
    try:
        H.stderr_until(proc, "running", 90.0)
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    run, summary = TR.load_trace(trace)
    assert summary["stopped_early"] and 0 < summary["ticks"] < 30000
    assert run.t_s.shape == (summary["ticks"],) and not np.isnan(run.heave_mps2).any()


def test_two_processes_over_the_loopback_hub(tmp_path: pathlib.Path, hub: T.Transport) -> None:
    """Emulator process and a responder thread over the hub: no stepper command timeout, ever.

    The stepper's timeout (50 ms of plant time) is the bound; on a loaded machine the run goes in
    slow motion (``H.slow_motion``) so the responder's scheduling never reaches it. The emulator,
    the hub and the responder run SCHED_FIFO, as in the bench (the responder below the hub, as its
    recorder), so ordinary load on the machine does not stall them.
    """
    trace = tmp_path / "remote.npz"
    time_scale = H.slow_motion(STEPPER_TIMEOUT_S, fifo_priority=H.RECORDER_FIFO_PRIORITY)
    cfg = tmp_path / "emu.yaml"
    cfg.write_text(f"bus: {{interface: remote, channel: '{hub.bus_config['channel']}'}}\n"
                   f"scenario: {{duration_s: 1.0, road: B}}\nwait_for_daemon: true\nwait_timeout_s: 60\n"
                   f"time_scale: {time_scale}\ntrace_file: {trace}\n"
                   f"realtime: {{sched_fifo_priority: {H.EMULATOR_FIFO_PRIORITY}}}\n")
    bus = hub.open_bus()
    daemon = MiniDaemon(bus, 0.0)
    with H.fifo_while(H.RECORDER_FIFO_PRIORITY):  # the responder thread inherits it
        daemon.start()
    proc = subprocess.Popen([sys.executable, "-m", "affosmc", "emulator", "--config", str(cfg)],
                            stderr=subprocess.PIPE, text=True)
    try:
        H.stderr_until(proc, "running", 90.0)
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        daemon.stop.set()
        daemon.join(5.0)
        bus.shutdown()
    run, summary = TR.load_trace(trace)
    assert summary["ticks"] == 500 and summary["pre_roll_s"] > 0
    assert summary["commands"]["accepted"] > 0 and summary["commands"]["rejected_total"] == 0
    assert run.step[-1].tolist() == [0.0] * 4  # the commanded softest step reached
    assert summary["failsafe_events"] == []


