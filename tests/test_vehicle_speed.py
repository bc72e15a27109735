"""The vehicle speed on the bus (VehicleMotion): the daemon core's supervision owns it and feeds the
firmware step's IN_SPEED_MPS; stale, not valid, out of range or persistently corrupted -> -1 (unknown),
never a corner fault; the diagnostics read the core's speed; the emulator sends it, its faults alter it."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from diag_rig import SECRET, Rig, write_secret

from affosmc.cli import main
from affosmc.daemon.diag import service
from affosmc.daemon.diag.description import load
from affosmc.daemon.diag.monitors import Monitors
from affosmc.daemon.loop import DaemonCore, core_from_settings
from affosmc.daemon.settings import parse_settings
from affosmc.dbc import e2e, registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.registry import COUNTER_MODULO
from affosmc.emulator.scenario import Scenario
from affosmc.firmware_model import layout as L
from affosmc.tools import replay
from affosmc.tools.diag import tester
from affosmc.tools.lockstep import _emulator_core, daemon_settings, run_lockstep

PERIOD_S = 0.002
ACC = FrameCodec(registry.SENSOR_ACCEL)
STR = FrameCodec(registry.SENSOR_STROKE)
MOTION = FrameCodec(registry.VEHICLE_MOTION)
SPEED = MOTION.index(registry.VEHICLE_SPEED)
VALID = MOTION.index(registry.VEHICLE_SPEED_VALID)
LSB_MPS = 0.01 / 3.6  # VehicleSpeed's LSB (0.01 km/h) in m/s
DESC = load()
# A law scheduled on the bus speed: the guard's floor is 6 steps whenever a speed above 0 is known,
# 0 while it is unknown (the road class e^2 / v is above 1e-6 m/s^3 on any moving road; the speed
# ramp from 0 m/s takes over when the body is still).
GUARD_LAW: dict[str, Any] = {"law": "skyhook", "gains": {"bus_speed": 1.0, "hold_n": 0.0, "guard_step": 6.0,
                                                         "guard_class": 1e-6, "guard_class_span": 0.0}}


def _frame(codec: FrameCodec, data: bytes) -> can.Message:
    return can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False)


def motion_frame(speed_kmh: float, counter: int, valid: bool = True) -> can.Message:
    values = np.zeros(len(MOTION.signals))
    values[SPEED] = speed_kmh / 3.6
    values[VALID] = 1.0 if valid else 0.0
    return _frame(MOTION, MOTION.encode(values, counter))


def core(controller: dict[str, Any] | None = None, **supervision: Any) -> DaemonCore:
    cfg: dict[str, Any] = {"bus": {"interface": "virtual", "channel": "unused"},
                           "supervision": {"recover_good_samples": 5, **supervision}}
    if controller is not None:
        cfg["controller"] = controller
    ctl = core_from_settings(parse_settings(cfg))
    ctl.warm_up()
    return ctl


class Drive:
    """Sample sets every 2 ms through a core; VehicleMotion every 10th set (20 ms) before its set, as the
    emulator sends it, while ``speed_kmh`` is not None; ``motion`` overrides the frame sent."""

    def __init__(self, ctl: DaemonCore) -> None:
        self.ctl = ctl
        self.n = 0
        self.motion_counter = 0
        self.speed_kmh: float | None = 20.0
        self.valid = True
        self.sent: list[can.Message] = []

    def run(self, sets: int, motion: can.Message | None = None) -> list[float]:
        """``sets`` sample sets; the step's IN_SPEED_MPS after each."""
        seen = []
        for _ in range(sets):
            t = self.n * PERIOD_S
            if self.n % 10 == 0 and (self.speed_kmh is not None or motion is not None):
                msg = motion if motion is not None else motion_frame(self.speed_kmh or 0.0, self.motion_counter,
                                                                     self.valid)
                self.sent += self.ctl.process(t, msg)
                self.motion_counter = (self.motion_counter + 1) % COUNTER_MODULO
                motion = None
            c = self.n % COUNTER_MODULO
            self.sent += self.ctl.process(t, _frame(ACC, ACC.encode([0.5 * np.sin(self.n / 40)] * 4, c)))
            self.sent += self.ctl.process(t, _frame(STR, STR.encode([0.01 * np.sin(self.n / 7)] * 4, c)))
            self.sent += self.ctl.tick(t + 0.0005)
            seen.append(float(self.ctl.inputs[0, L.IN_SPEED_MPS]))
            self.n += 1
        return seen


def test_the_core_feeds_the_bus_speed_to_every_row_of_the_step() -> None:
    ctl = core()
    assert np.all(ctl.inputs[:, L.IN_SPEED_MPS] == -1.0)  # nothing on the bus yet
    drive = Drive(ctl)
    seen = drive.run(30)
    assert seen[0] == pytest.approx(20 / 3.6, abs=LSB_MPS)  # the frame before the first set: known at once
    np.testing.assert_allclose(ctl.inputs[:, L.IN_SPEED_MPS], 20 / 3.6, atol=LSB_MPS)
    drive.speed_kmh = 21.23  # +0.34 m/s in 20 ms: 17 m/s^2, a car can
    seen = drive.run(20)
    assert seen[-1] == pytest.approx(21.23 / 3.6, abs=LSB_MPS) and ctl.sup.speed_mps == seen[-1]
    assert ctl.sup.rejected_total == 0 and ctl.sup.valid.all()
    assert registry.spec(registry.VEHICLE_MOTION).frame_id in ctl.sup.frame_ids  # the bus's receive filter


@pytest.mark.parametrize(("supervision", "periods"), [({}, 10), ({"speed_timeout_periods": 3}, 3),
                                                    ({"sensor_timeout_periods": 50}, 10)])
def test_a_stale_speed_is_unknown_after_the_timeout_from_the_dbc_cycle(supervision: dict[str, int],
                                                                       periods: int) -> None:
    """(speed_timeout_periods + 0.5) of VehicleMotion's DBC cycle: 210 ms by default, its own setting
    (the sensors' timeout is not the speed's)."""
    ctl = core(**supervision)
    timeout_s = ctl.sup.speed.timeout_s  # type: ignore[union-attr]
    assert timeout_s == pytest.approx((periods + 0.5) * registry.spec(registry.VEHICLE_MOTION).cycle_time_s)
    drive = Drive(ctl)
    drive.run(20)
    drive.speed_kmh = None  # the brake controller falls silent after its frame at set 10
    seen = drive.run(round(timeout_s / PERIOD_S) + 20)
    assert seen[-1] == -1.0
    last_frame_s = 10 * PERIOD_S
    for i, v in enumerate(seen):
        t = (20 + i) * PERIOD_S
        assert v == (-1.0 if t - last_frame_s > timeout_s else pytest.approx(20 / 3.6, abs=LSB_MPS)), t
    assert ctl.sup.speed_timeouts == 1
    assert ctl.sup.valid.all() and ctl.current_mode() == ctl.mode  # a missing speed faults no corner
    drive.speed_kmh = 30.0  # back: known again from its first frame
    assert drive.run(10)[-1] == pytest.approx(30 / 3.6, abs=LSB_MPS)


def test_a_bad_speed_timeout_names_its_key_and_exits_78(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for bad in ("0", "101", "0.5", "ten"):
        path = tmp_path / "daemon.yaml"
        path.write_text(f"bus: {{interface: virtual, channel: x}}\nsupervision: {{speed_timeout_periods: {bad}}}\n")
        for argv in (["check-config", str(path)], ["daemon", "--config", str(path)]):
            assert main(argv) == 78, (bad, argv)
            line = capsys.readouterr().err.strip()
            assert line.startswith("affosmc: config error: supervision.speed_timeout_periods: ") and "\n" not in line


def test_bad_crc_and_counter_frames_are_counted_and_ignored() -> None:
    ctl = core()
    drive = Drive(ctl)
    drive.run(10)
    forged = bytearray(motion_frame(120.0, drive.motion_counter).data)
    forged[0] ^= 0xFF  # a corrupted frame carrying another speed
    drive.run(10, motion=_frame(MOTION, bytes(forged)))
    assert ctl.sup.rejected[e2e.BAD_CRC] == 1
    repeated = motion_frame(120.0, ctl.sup.speed.counter)  # type: ignore[union-attr]  # good CRC, counter repeated
    seen = drive.run(10, motion=repeated)
    assert ctl.sup.rejected[e2e.REPEATED] == 1
    assert seen[-1] == pytest.approx(20 / 3.6, abs=LSB_MPS)  # neither was used: the last good speed holds
    dlc = _frame(MOTION, motion_frame(120.0, drive.motion_counter).data[:3])
    drive.run(10, motion=dlc)
    assert ctl.sup.rejected[e2e.BAD_DLC] == 1 and ctl.sup.rejected_total == 3  # in FrameRejectCount
    assert ctl.sup.valid.all()


def test_persistent_corruption_makes_the_speed_unknown_until_it_recovers() -> None:
    ctl = core(speed_timeout_periods=50)  # a timeout longer than the errors take
    drive = Drive(ctl)
    drive.run(20)
    for _ in range(20):  # every frame repeats its counter: rejected, never used
        seen = drive.run(10, motion=motion_frame(20.0, 0))
    assert ctl.sup.states()[registry.VEHICLE_MOTION] == "INVALID"
    assert seen[-1] == -1.0 and ctl.sup.valid.all()
    drive.motion_counter = 1
    seen = drive.run(200)  # 20 good frames: VALID again
    assert ctl.sup.states()[registry.VEHICLE_MOTION] == "VALID" and seen[-1] == pytest.approx(20 / 3.6, abs=LSB_MPS)
    assert seen[0] == -1.0  # an INVALID stream's speed counts only once it is VALID again


@pytest.mark.parametrize("how", ["not valid", "not available"])
def test_a_speed_the_sender_does_not_vouch_for_is_unknown(how: str) -> None:
    ctl = core()
    drive = Drive(ctl)
    drive.run(20)
    if how == "not valid":
        drive.valid = False
        seen = drive.run(10)
    else:  # 0xFFFF: outside the DBC range 0..655.34 km/h
        data = bytearray(motion_frame(0.0, drive.motion_counter).data)
        data[2:4] = b"\xff\xff"
        data[0] = e2e.profile2_crc(data, MOTION.data_id)
        seen = drive.run(10, motion=_frame(MOTION, bytes(data)))
    assert seen[-1] == -1.0 and ctl.sup.speed_not_valid == 1
    assert ctl.sup.rejected_total == 0  # a good frame saying "unknown" is no reject
    drive.valid = True
    assert drive.run(10)[-1] == pytest.approx(20 / 3.6, abs=LSB_MPS)


def test_a_speed_no_car_can_have_or_reach_is_unknown() -> None:
    ctl = core(speed_timeout_periods=3)
    drive = Drive(ctl)
    drive.run(20)
    seen = drive.run(10, motion=motion_frame(20.0 + 100.0, drive.motion_counter))  # +100 km/h in 20 ms
    assert seen[-1] == -1.0 and ctl.sup.speed_not_valid == 1
    assert drive.run(10)[-1] == pytest.approx(20 / 3.6, abs=LSB_MPS)  # the spike is gone: known again
    for _ in range(25):  # 0.5 s of hard braking, 9 m/s^2 (20 -> 3.8 km/h): every frame used
        drive.speed_kmh = (drive.speed_kmh or 0.0) - 9.0 * 0.02 * 3.6
        seen = drive.run(10)
        assert seen[-1] == pytest.approx(drive.speed_kmh / 3.6, abs=LSB_MPS)
    assert ctl.sup.speed_not_valid == 1
    drive.speed_kmh = None
    drive.run(100)  # stale: nothing to compare with, so the next speed counts whatever it is
    drive.speed_kmh = 400.0  # 111 m/s: above speed_max_mps (100 m/s), inside the DBC range
    assert drive.run(10)[-1] == -1.0 and ctl.sup.speed_not_valid == 2
    drive.speed_kmh = 300.0
    assert drive.run(10)[-1] == pytest.approx(300 / 3.6, abs=LSB_MPS)


def _core_without_vehicle_motion(tmp_path: Path) -> DaemonCore:
    """A core on the packaged DBC with VehicleMotion taken out (a car whose bus has no speed)."""
    text = registry.database().as_dbc_string()
    db_file = tmp_path / "nospeed.dbc"
    lines = [ln for ln in text.splitlines() if "VehicleMotion" not in ln and " 304 " not in ln
             and "VehicleSpeed" not in ln]
    db_file.write_text("\n".join(lines) + "\n")
    settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"}, "dbc": str(db_file),
                               "supervision": {"recover_good_samples": 5}, "controller": GUARD_LAW})
    return core_from_settings(settings)


def test_a_dbc_without_vehicle_motion_runs_without_a_speed(tmp_path: Path) -> None:
    ctl = _core_without_vehicle_motion(tmp_path)
    assert ctl.sup.speed is None
    drive = Drive(ctl)
    seen = drive.run(30)  # the VehicleMotion frames are foreign to it
    assert set(seen) == {-1.0} and ctl.sup.valid.all() and ctl.sup.rejected["foreign"] == 3


def test_the_guard_gets_its_floor_from_the_bus_speed() -> None:
    ctl = core(GUARD_LAW, speed_timeout_periods=3)
    drive = Drive(ctl)
    cmd_steps = [ctl.cmd.index(s) for s in registry.corner_signals(registry.TARGET_STEP)]

    def steps(frames: list[can.Message]) -> np.ndarray:
        rows = [ctl.cmd.decode(bytes(f.data))[0][cmd_steps] for f in frames if f.arbitration_id == ctl.cmd.frame_id]
        return np.array(rows)

    drive.run(100)
    drive.sent.clear()
    drive.run(200)
    assert steps(drive.sent).min() == 6  # speed known: the floor holds every command
    drive.speed_kmh = None
    drive.run(50)  # stale after 70 ms
    drive.sent.clear()
    drive.run(200)
    low = steps(drive.sent)
    assert low.min() < 6 and ctl.sup.speed_mps == -1.0  # unknown: the law only loses its speed schedule
    assert ctl.sup.valid.all() and ctl.current_mode() == registry.ControllerMode.SKYHOOK


def _diag(tmp_path: Path) -> tuple[DaemonCore, service.DiagService]:
    settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"},
                               "supervision": {"recover_good_samples": 5},
                               "diag": {"store": str(tmp_path / "diag.sqlite"),
                                        "secret_file": write_secret(tmp_path / "secret")}})
    ctl = core_from_settings(settings)
    return ctl, service.from_settings(settings, ctl, 0.0)


def test_the_diagnostics_read_the_cores_speed(tmp_path: Path) -> None:
    ctl, diag = _diag(tmp_path)
    try:
        motion = registry.spec(registry.VEHICLE_MOTION).frame_id
        assert motion not in diag.frame_ids and not diag.wants(motion_frame(0.0, 0))  # the core's, not the service's
        did = DESC.did("vehicle_motion")
        drive = Drive(ctl)
        drive.speed_kmh = 43.21
        drive.run(30)
        diag.poll(30 * PERIOD_S)
        assert did.decode(diag.read_did(did.id)) == {"speed_kmh": pytest.approx(43.21, abs=0.01), "standstill": 0}
        drive.speed_kmh = None  # stale: 65535 (unknown); standstill from the sensors again (they move)
        drive.run(100)
        diag.poll(130 * PERIOD_S)
        assert did.decode(diag.read_did(did.id)) == {"speed_kmh": pytest.approx(655.35), "standstill": 0}
        snap = diag.snapshot(None)  # a DTC's snapshot holds the same speed
        at = snap.index(DESC.did("snapshot_speed").id.to_bytes(2, "big")) + 2
        assert snap[at:at + 2] == b"\xff\xff"
        drive.speed_kmh = 0.2  # below STANDSTILL_MPS (0.5 km/h): standstill although the body moves
        drive.run(30)
        diag.poll(160 * PERIOD_S)
        assert did.decode(diag.read_did(did.id)) == {"speed_kmh": pytest.approx(0.2, abs=0.01), "standstill": 1}
    finally:
        diag.close()


def _wait(cond: Any, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


@pytest.mark.live  # the daemon loop in real time on a python-can virtual bus, a feeder thread as the car
def test_on_the_bus_the_guard_gets_its_floor_from_the_vehicle_speed(tmp_path: Path) -> None:
    with Rig(tmp_path, controller=GUARD_LAW) as rig:
        rig.wait_valid()
        did = DESC.did("vehicle_motion").id
        with tester.open_client(rig.tester_bus(), SECRET) as c:
            rig.feeder.speed_kmh = 50.0
            _wait(lambda: rig.ctl.sup.speed_mps > 0.0)
            assert rig.ctl.inputs[0, L.IN_SPEED_MPS] == pytest.approx(50 / 3.6, abs=LSB_MPS)
            n0 = len(rig.feeder.command_steps)
            _wait(lambda: len(rig.feeder.command_steps) > n0 + 100)
            assert np.min(rig.feeder.command_steps[n0 + 5:]) == 6  # the floor from the bus speed
            motion = c.read_data_by_identifier([did]).service_data.values[did]
            assert motion == {"speed_kmh": pytest.approx(50.0, abs=0.01), "standstill": 0}
            rig.feeder.speed_kmh = None  # the brake controller falls silent: stale after its timeout
            _wait(lambda: rig.ctl.sup.speed_mps == -1.0)
            n1 = len(rig.feeder.command_steps)
            _wait(lambda: len(rig.feeder.command_steps) > n1 + 100)
            assert np.min(rig.feeder.command_steps[n1 + 5:]) < 6  # no speed: no speed-scheduled floor
            assert rig.ctl.sup.valid.all() and rig.ctl.current_mode() == registry.ControllerMode.SKYHOOK
            assert rig.ctl.sup.speed_timeouts == 1 and rig.ctl.sup.rejected_total == 0
            motion = c.read_data_by_identifier([did]).service_data.values[did]
            assert motion["speed_kmh"] == pytest.approx(655.35)  # unknown; standstill from the still sensors


def test_the_emulator_sends_the_speed_and_its_faults_alter_it() -> None:
    faults = [{"kind": "drop", "message": registry.VEHICLE_MOTION, "start_s": 0.1, "duration_s": 0.1},
              {"kind": "implausible", "message": registry.VEHICLE_MOTION, "signal": registry.VEHICLE_SPEED_VALID,
               "value": 0.0, "start_s": 0.3, "duration_s": 0.1},
              {"kind": "bad_crc", "message": registry.VEHICLE_MOTION, "start_s": 0.5, "duration_s": 0.1}]
    core = _emulator_core(Scenario(duration_s=0.8, speeds_kmh=(36.0,)), 36.0, faults)
    got = []
    for n in range(core.n_samples):
        for f in core.tick(n, []):
            if f.arbitration_id == MOTION.frame_id:
                values, _, crc_ok = MOTION.decode(bytes(f.data))
                got.append((round(n * PERIOD_S, 3), values[SPEED], values[VALID], crc_ok))
    times = [t for t, *_ in got]
    assert times == [round(0.02 * k, 3) for k in range(40) if not 0.1 <= 0.02 * k < 0.2 - 1e-9]  # 20 ms, dropped
    for t, speed, valid, crc_ok in got:
        assert speed == pytest.approx(10.0, abs=LSB_MPS)  # 36 km/h
        assert valid == (0.0 if 0.3 <= t < 0.4 - 1e-9 else 1.0), t
        assert crc_ok == (not 0.5 <= t < 0.6 - 1e-9), t


def test_lockstep_and_replay_feed_the_speed_frames_through_the_core() -> None:
    frames: list[can.Message] = []
    res = run_lockstep([{"kind": "drop", "message": registry.VEHICLE_MOTION, "start_s": 0.6, "duration_s": 0.4}],
                       law="skyhook", gains=GUARD_LAW["gains"], duration_s=1.5, record=frames)
    assert res.failsafe_mode == 0 and res.corner_failsafe == 0  # the speed lost for 400 ms: no corner fails
    settings = daemon_settings("skyhook", gains=GUARD_LAW["gains"])
    result = replay.replay(frames, settings)
    assert result.mismatches == [] and result.matched == result.logged_commands > 300
    # without the speed frames the guard's floor differs: the replay says so (the frames matter)
    no_speed = [f for f in frames if f.arbitration_id != MOTION.frame_id]
    assert replay.replay(no_speed, settings).mismatches


def test_bench_gains_reach_the_daemon_and_the_simulator(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    import yaml

    from affosmc.base.gains import dump_gains
    from affosmc.cli import main
    from affosmc.daemon.settings import controller_params
    from affosmc.tools import bench

    gains_file = tmp_path / "guard.yaml"
    gains_file.write_text(dump_gains(GUARD_LAW["gains"]))
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    plan = bench._plan(parser.parse_args(["--controller", "skyhook", "--gains", str(gains_file)]))
    assert plan.scenario.gains == GUARD_LAW["gains"]  # the simulator's runs of the asked-for laws get them
    cfg = bench.daemon_config({"interface": "virtual", "channel": "x"}, "skyhook", tmp_path / "s.json",
                              gains=plan.scenario.gains)
    params = controller_params(parse_settings(yaml.safe_load(yaml.safe_dump(cfg))))  # as the daemon reads it
    assert params[0, L.P_BUS_SPEED] == 1.0 and params[0, L.P_GUARD_STEP] == 6.0
    gains_file.write_text("bus_speed: 2\n")
    assert main(["bench", "--controller", "skyhook", "--gains", str(gains_file)]) == 78
    assert "bus_speed" in capsys.readouterr().err


def test_inspect_reads_the_speed_from_vehicle_motion_and_never_makes_one_up() -> None:
    from affosmc.tools import inspect as report
    from affosmc.tools.canlog import LogContents
    from affosmc.tools.lockstep import run_lockstep

    frames: list[can.Message] = []
    run_lockstep(duration_s=1.0, speed_kmh=47.5, record=frames)
    analysis = report.analyse(LogContents(frames, [], len(frames)))
    trace, sources = report.log_trace(analysis)
    assert trace.speed_kmh == pytest.approx(47.5, abs=0.01) and sources["speed"] == registry.VEHICLE_MOTION
    assert analysis.legacy_speed[1].size == 0  # today's EmuTruth carries no speed
    # without VehicleMotion (a bus that has none): unknown, not 0 and not from EmuTruth's reserved bytes
    no_speed = [f for f in frames if f.arbitration_id != MOTION.frame_id]
    analysis = report.analyse(LogContents(no_speed, [], len(no_speed)))
    trace, sources = report.log_trace(analysis)
    assert np.isnan(trace.speed_kmh) and sources["speed"].startswith("unknown")
    assert report.log_metrics(trace, sources, settle_s=0.2)["speed_kmh"] is None
    assert report.log_trace(analysis, speed_kmh=47.5)[0].speed_kmh == 47.5  # --speed gives it
    # VehicleMotion saying "not valid" throughout (in sequence, good CRCs): unknown too
    invalid = _with_speeds(frames, lambda _i: 47.5, valid=False)
    analysis = report.analyse(LogContents(invalid, [], len(invalid)))
    assert analysis.stats[registry.VEHICLE_MOTION].crc_errors == 0
    trace, sources = report.log_trace(analysis)
    assert np.isnan(trace.speed_kmh) and sources["speed"].startswith("unknown")


def _with_speeds(frames: list[can.Message], speed_kmh: Any, valid: bool = True) -> list[can.Message]:
    """``frames`` with each VehicleMotion frame i replaced by one of ``speed_kmh(i)`` (same time, counter i)."""
    out, i = [], 0
    for f in frames:
        if f.arbitration_id == MOTION.frame_id:
            new = motion_frame(speed_kmh(i), i % COUNTER_MODULO, valid=valid)
            new.timestamp = f.timestamp
            out.append(new)
            i += 1
        else:
            out.append(f)
    return out


def test_inspect_takes_a_logged_speed_by_the_supervisions_rule() -> None:
    """A speed the daemon would not use (above speed_max_mps, a jump beyond the rate limit, a repeated
    counter) is not in inspect's figure either; every frame is in range, valid and has a good CRC."""
    from affosmc.tools import inspect as report
    from affosmc.tools.canlog import LogContents
    from affosmc.tools.lockstep import run_lockstep

    frames: list[can.Message] = []
    run_lockstep(duration_s=1.0, speed_kmh=47.5, record=frames)
    too_fast = _with_speeds(frames, lambda _i: 400.0)  # 111 m/s: inside the DBC range, above 100 m/s
    analysis = report.analyse(LogContents(too_fast, [], len(too_fast)))
    trace, sources = report.log_trace(analysis)
    assert np.isnan(trace.speed_kmh) and sources["speed"] == "unknown (VehicleMotion not valid in the scenario)"
    # two frames in three jump to 90 km/h and back (+11.8 m/s in 20 ms): the median of every frame would be 90
    spikes = _with_speeds(frames, lambda i: 47.5 if i % 3 == 0 else 90.0)
    analysis = report.analyse(LogContents(spikes, [], len(spikes)))
    t, v = report.supervised_speed(analysis.speed_frames)
    assert t.size == analysis.stats[registry.VEHICLE_MOTION].count and np.sum(v >= 0) == (t.size + 2) // 3
    trace, sources = report.log_trace(analysis)
    assert trace.speed_kmh == pytest.approx(47.5, abs=0.01) and sources["speed"] == registry.VEHICLE_MOTION
    # a second sender repeating each counter with another speed: rejected (repeated), never used
    twice: list[can.Message] = []
    for f in frames:
        twice.append(f)
        if f.arbitration_id == MOTION.frame_id:
            _v, counter, _ok = MOTION.decode(bytes(f.data))
            echo = motion_frame(90.0, counter)
            echo.timestamp = f.timestamp
            twice.append(echo)
    analysis = report.analyse(LogContents(twice, [], len(twice)))
    assert report.log_trace(analysis)[0].speed_kmh == pytest.approx(47.5, abs=0.01)
    assert analysis.stats[registry.VEHICLE_MOTION].repeats == analysis.stats[registry.VEHICLE_MOTION].count // 2


def test_the_vehicle_motion_dtcs(tmp_path: Path) -> None:
    """VehicleMotion lost, corrupted, and a speed not valid each set their DTC; frames whose speed is
    used pass them; a DBC without VehicleMotion tests none of them."""
    ctl = core(speed_timeout_periods=3)
    codes = {d.name: d.code for d in DESC.dtcs}
    mon = Monitors(ctl, DESC.dtcs, start_s=0.0)
    drive = Drive(ctl)

    def results() -> dict[str, bool]:
        out = dict(mon.evaluate(drive.n * PERIOD_S))
        return {name: out[code] for name, code in codes.items() if name.startswith("vehicle_") and code in out}

    drive.run(30)
    assert results() == {"vehicle_motion_lost": False, "vehicle_motion_corrupt": False,
                         "vehicle_speed_not_valid": False}
    drive.valid = False  # the brake controller's own qualifier
    drive.run(20)
    assert results()["vehicle_speed_not_valid"] is True
    drive.valid = True
    drive.run(20)
    assert results()["vehicle_speed_not_valid"] is False
    bad = bytearray(motion_frame(20.0, drive.motion_counter).data)
    bad[0] ^= 0xFF  # CRC
    drive.run(10, motion=_frame(MOTION, bytes(bad)))
    assert results()["vehicle_motion_corrupt"] is True
    drive.speed_kmh = None
    drive.run(60)
    assert results()["vehicle_motion_lost"] is True

    ctl2 = _core_without_vehicle_motion(tmp_path)
    assert ctl2.sup.speed is None
    found = {code for code, _ in Monitors(ctl2, DESC.dtcs, start_s=0.0).evaluate(10.0)}
    assert not found & {codes["vehicle_motion_lost"], codes["vehicle_motion_corrupt"], codes["vehicle_speed_not_valid"]}


def test_a_stalled_receiver_keeps_the_speed_it_finds_fresh_in_its_backlog() -> None:
    """The daemon's own clock (tick) never times the speed out: after a 200 ms stall the backlog's
    VehicleMotion frames are as fresh on the bus as ever, so the step keeps its speed throughout."""
    ctl = core(sensor_timeout_periods=3, speed_timeout_periods=3)
    drive = Drive(ctl)
    drive.run(20)
    ctl.tick(drive.n * PERIOD_S + 0.2)  # the receiver wakes 200 ms late; nothing read meanwhile
    assert ctl.sup.speed_mps == pytest.approx(20 / 3.6, abs=LSB_MPS) and ctl.sup.speed_timeouts == 0
    seen = drive.run(30)  # the backlog, at its bus times
    assert min(seen) == pytest.approx(20 / 3.6, abs=LSB_MPS) and ctl.sup.speed_timeouts == 0


def test_two_speed_frames_at_the_same_bus_time_are_judged_over_one_cycle() -> None:
    ctl = core()
    ctl.process(0.0, motion_frame(50.0, 0))
    ctl.process(0.0, motion_frame(50.5, 1))  # +0.14 m/s: within 30 m/s^2 over one 20 ms cycle
    assert ctl.sup.speed_mps == pytest.approx(50.5 / 3.6, abs=LSB_MPS) and ctl.sup.speed_not_valid == 0
    ctl.process(0.0, motion_frame(60.0, 2))  # +2.6 m/s at once: implausible
    assert ctl.sup.speed_mps == -1.0 and ctl.sup.speed_not_valid == 1
