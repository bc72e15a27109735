"""Fault injection at the emulator's bus edge, bus-free: every kind does what it says."""

from __future__ import annotations

import can
import numpy as np
import pytest

from affosmc.daemon.supervision import SupervisionConfig
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.e2e import CounterChecker, E2EStatus, profile2_ok
from affosmc.emulator.faults import EMULATOR_MESSAGES, GARBAGE_KINDS, Fault, FaultInjector, fault_from_mapping, frame

ACC = FrameCodec(registry.SENSOR_ACCEL)
STROKE = FrameCodec(registry.SENSOR_STROKE)
DT = 0.002


def _tick(n: int) -> list[can.Message]:
    acc = np.array([0.09, -0.21, 0.3, -0.39]) + 0.001 * n  # multiples of the 0.03 m/s^2 LSB
    stroke = np.array([0.001, -0.002, 0.003, -0.004])
    return [frame(ACC.frame_id, ACC.encode(acc, n)), frame(STROKE.frame_id, STROKE.encode(stroke, n))]


def _same(a: list[can.Message], b: list[can.Message]) -> bool:
    """Frame by frame equal in every field a bus carries (python-can compares objects by identity)."""
    return len(a) == len(b) and all(x.equals(y, timestamp_delta=None) for x, y in zip(a, b, strict=True))


def _run(fault: Fault, ticks: int = 50) -> list[list[can.Message]]:
    inj = FaultInjector([fault])
    return [inj.apply(n * DT, _tick(n), DT) for n in range(ticks)]


def test_drop_removes_only_that_message_inside_the_window() -> None:
    fault = Fault("drop", start_s=0.02, duration_s=0.01, message=registry.SENSOR_ACCEL)
    out = _run(fault)
    for n, frames in enumerate(out):
        ids = [f.arbitration_id for f in frames]
        assert STROKE.frame_id in ids
        assert (ACC.frame_id in ids) == (not 10 <= n < 15), n
    assert fault.injected == 5


def test_silence_sends_nothing_then_recovers() -> None:
    out = _run(fault_from_mapping({"kind": "silence", "start_s": 0.01, "duration_s": 0.004}))
    assert [len(f) for f in out[4:8]] == [2, 0, 0, 2]


def test_bad_crc_fails_the_e2e_check_and_keeps_the_rest() -> None:
    out = _run(Fault("bad_crc", start_s=0.0, duration_s=0.004, message=registry.SENSOR_STROKE))
    for n, frames in enumerate(out[:4]):
        acc, stroke = frames
        assert profile2_ok(acc.data, ACC.data_id)
        assert profile2_ok(stroke.data, STROKE.data_id) == (n >= 2)
        assert stroke.data[1:] == _tick(n)[1].data[1:]


def test_sporadic_bad_crc_hits_the_configured_share_seeded() -> None:
    def bad_ticks(seed: int) -> list[int]:
        fault = fault_from_mapping({"kind": "bad_crc", "message": registry.SENSOR_ACCEL, "probability": 0.05,
                                    "seed": seed})
        out = _run(fault, ticks=4000)
        assert all(profile2_ok(f[1].data, STROKE.data_id) for f in out)  # the other message untouched
        bad = [n for n, f in enumerate(out) if not profile2_ok(f[0].data, ACC.data_id)]
        assert fault.injected == len(bad)
        return bad

    bad = bad_ticks(7)
    assert 150 <= len(bad) <= 250  # 5 % of 4000 = 200
    assert bad == bad_ticks(7) and bad != bad_ticks(8)


def test_counter_freeze_repeats_with_a_valid_crc() -> None:
    out = _run(Fault("counter_freeze", start_s=0.01, duration_s=0.01, message=registry.SENSOR_ACCEL))
    checker = CounterChecker.for_message(registry.SENSOR_ACCEL)
    statuses = [checker.check(frames[0].data) for frames in out[:20]]
    assert statuses[0] == E2EStatus.INITIAL
    assert all(s == E2EStatus.OK for s in statuses[1:6])
    assert all(s == E2EStatus.REPEATED for s in statuses[6:10])
    assert statuses[10] == E2EStatus.WRONG_SEQUENCE  # the counter resumes at n mod 16
    assert all(profile2_ok(frames[0].data, ACC.data_id) for frames in out)


def test_counter_jump_is_a_wrong_sequence_with_valid_crc() -> None:
    out = _run(Fault("counter_jump", start_s=0.02, duration_s=0.002, message=registry.SENSOR_STROKE, jump=5))
    counters = [frames[1].data[1] & 0x0F for frames in out[:13]]
    assert counters[9:13] == [9, 15, 11, 12]
    checker = CounterChecker.for_message(registry.SENSOR_STROKE)
    statuses = [checker.check(frames[1].data) for frames in out[:13]]
    assert statuses[10] == E2EStatus.WRONG_SEQUENCE and statuses[11] == E2EStatus.WRONG_SEQUENCE
    assert statuses[12] == E2EStatus.OK


def test_implausible_saturates_to_the_largest_raw_value() -> None:
    out = _run(Fault("implausible", start_s=0.0, duration_s=0.002, message=registry.SENSOR_ACCEL,
                     signal="BodyAccelFR", value=100.0), ticks=2)
    values, counter, ok = ACC.decode(out[0][0].data)
    assert ok and counter == 0
    assert values[1] == ACC.max_si[1] == pytest.approx(61.41)
    assert values[0] == pytest.approx(0.09) and values[2] == pytest.approx(0.3)
    assert ACC.decode(out[1][0].data)[0][1] == pytest.approx(-0.21, abs=0.003)


def test_implausible_stroke_default_is_beyond_the_daemon_limit() -> None:
    out = _run(Fault("implausible", message=registry.SENSOR_STROKE), ticks=1)
    values, _, ok = STROKE.decode(out[0][1].data)
    assert ok and np.all(values > SupervisionConfig().stroke_max_m)  # the daemon's default limit


def test_wrong_dlc_cuts_or_pads() -> None:
    short = _run(Fault("wrong_dlc", message=registry.SENSOR_ACCEL), ticks=1)[0][0]
    long = _run(Fault("wrong_dlc", message=registry.SENSOR_ACCEL, dlc=8), ticks=1)[0][0]
    assert short.dlc == len(short.data) == 7
    assert CounterChecker.for_message(registry.SENSOR_ACCEL).check(bytes(short.data)) == E2EStatus.BAD_DLC
    assert long.dlc == len(long.data) == 8
    zero = _run(Fault("wrong_dlc", message=registry.SENSOR_STROKE, dlc=0), ticks=1)[0][1]
    assert zero.dlc == len(zero.data) == 0


def test_garbage_rate_kinds_and_seed() -> None:
    fault = Fault("garbage", rate_hz=1000.0, seed=7)
    out = _run(fault, ticks=100)  # 0.2 s at 1 kHz: 200 extra frames
    extra = [f for frames in out for f in frames[2:]]
    assert len(extra) == 200 == fault.injected
    assert all(_same(frames[:2], _tick(n)) for n, frames in enumerate(out))
    assert any(f.is_error_frame for f in extra) and any(f.is_remote_frame for f in extra)
    assert any(f.is_extended_id for f in extra)
    own = {c.frame_id for c in FaultInjector([])._codecs.values()}
    assert any(f.arbitration_id in own and not f.is_remote_frame and not f.is_error_frame for f in extra)
    assert all(f.is_extended_id or f.arbitration_id <= 0x7FF for f in extra)
    assert all(0 <= f.dlc <= 8 for f in extra)
    again = [f for frames in _run(Fault("garbage", rate_hz=1000.0, seed=7), ticks=100) for f in frames[2:]]
    assert _same(again, extra)


@pytest.mark.parametrize("kind", GARBAGE_KINDS)
def test_each_garbage_kind_alone(kind: str) -> None:
    fault = Fault("garbage", rate_hz=500.0, kinds=(kind,), seed=1)
    extra = [f for frames in _run(fault, ticks=10) for f in frames[2:]]
    assert len(extra) == 10
    checks = {"error": lambda f: f.is_error_frame,
              "remote": lambda f: f.is_remote_frame and f.dlc > 0 and not f.data,
              "extended": lambda f: f.is_extended_id,
              "random_id": lambda f: not f.is_extended_id and not f.is_remote_frame,
              "own_id": lambda f: f.arbitration_id in {registry.spec(n).frame_id for n in EMULATOR_MESSAGES}}
    assert all(checks[kind](f) for f in extra)


def test_window_edges_and_open_end() -> None:
    f = Fault("drop", start_s=1.0, duration_s=0.5, message=registry.SENSOR_ACCEL)
    assert not f.active(0.998) and f.active(1.0) and f.active(1.498) and not f.active(1.5)
    assert Fault("drop", start_s=1.0).active(1e6)


def test_faults_compose_in_order() -> None:
    inj = FaultInjector([Fault("bad_crc", message=registry.SENSOR_ACCEL),
                         Fault("drop", message=registry.SENSOR_STROKE)])
    frames = inj.apply(0.0, _tick(0), DT)
    assert [f.arbitration_id for f in frames] == [ACC.frame_id]
    assert not profile2_ok(frames[0].data, ACC.data_id)
