"""Frame supervision: every reject cause counted, corner fail-safe and recovery, fuzz."""

from __future__ import annotations

import can
import numpy as np
import pytest

from affosmc.daemon import supervision as S
from affosmc.daemon.settings import parse_settings
from affosmc.daemon.supervision import SupervisionConfig, Supervisor
from affosmc.dbc import e2e, registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.registry import COUNTER_MODULO

PERIOD_S = 0.002
ACC = FrameCodec(registry.SENSOR_ACCEL)
STR = FrameCodec(registry.SENSOR_STROKE)
STAT = FrameCodec(registry.DAMPER_STATUS)


def frame(codec: FrameCodec, values: np.ndarray | list[float], counter: int, **kw: object) -> can.Message:
    return can.Message(arbitration_id=codec.frame_id, data=codec.encode(values, counter), is_extended_id=False,
                       **kw)


def sample_set(sup: Supervisor, n: int, accel: float = 0.5, stroke: float = 0.01,
               t_s: float | None = None) -> bool:
    now = n * PERIOD_S if t_s is None else t_s
    sup.feed(now, frame(ACC, [accel] * 4, n % COUNTER_MODULO))
    return sup.feed(now, frame(STR, [stroke] * 4, n % COUNTER_MODULO))


def make(recover: int = 5, **kw: object) -> Supervisor:
    return Supervisor(SupervisionConfig(recover_good_samples=recover, **kw))  # type: ignore[arg-type]


def strict(recover: int = 5, **kw: object) -> Supervisor:
    """The rule before the state machine: any error invalidates, `recover` good ones in a row recover."""
    return make(recover, e2e_window=recover, e2e_max_errors_valid=0, e2e_max_errors_invalid=0, e2e_results="frame",
                **kw)


def bad_frame(codec: FrameCodec, counter: int, cause: str) -> can.Message:
    data = bytearray(codec.encode([0.0] * 4, counter))
    if cause == e2e.BAD_CRC:
        data[3] ^= 0x10
    elif cause == e2e.BAD_DLC:
        data = data[:7]
    elif cause == e2e.REPEATED:
        data = bytearray(codec.encode([0.0] * 4, (counter - 1) % COUNTER_MODULO))
    else:
        data = bytearray(codec.encode([0.0] * 4, (counter + 5) % COUNTER_MODULO))
    return can.Message(arbitration_id=codec.frame_id, data=bytes(data), is_extended_id=False)


def test_pairs_by_counter_and_recovers_after_good_run() -> None:
    sup = make(recover=5)
    for n in range(4):
        assert sample_set(sup, n)
        assert not sup.valid.any()  # still inside the recovery run
    assert sample_set(sup, 4)
    assert sup.valid.tolist() == [1.0] * 4
    assert sup.samples == 5 and sup.samples_missed == 0
    assert sup.accel_mps2.tolist() == pytest.approx([0.5] * 4, abs=0.015)  # half the 0.03 m/s^2 LSB
    assert sup.stroke_m.tolist() == pytest.approx([0.01] * 4, abs=3e-5)


def test_unpaired_frames_do_not_make_a_set() -> None:
    sup = make()
    assert not sup.feed(0.0, frame(ACC, [0.0] * 4, 3))
    assert not sup.feed(0.0, frame(STR, [0.0] * 4, 4))  # other counter
    assert sup.feed(0.002, frame(ACC, [0.0] * 4, 4))  # completes set 4
    assert sup.samples == 1


def test_a_set_pairs_when_the_stroke_frame_comes_one_cycle_late() -> None:
    """SensorStroke of set n after SensorAccel of set n + 1: each set still pairs, with its own values."""
    sup = make(recover=2)
    sup.feed(0.0, frame(ACC, [0.1] * 4, 0))
    for n in range(1, 30):
        t = n * PERIOD_S
        assert not sup.feed(t, frame(ACC, [0.1 + 0.03 * n] * 4, n % COUNTER_MODULO))  # set n's first frame
        assert sup.feed(t, frame(STR, [0.001 * (n - 1)] * 4, (n - 1) % COUNTER_MODULO))  # completes set n - 1
        assert sup.set_counter == (n - 1) % COUNTER_MODULO
        assert sup.accel_mps2[0] == pytest.approx(0.1 + 0.03 * (n - 1), abs=0.015)  # set n - 1's acceleration
        assert sup.stroke_m[0] == pytest.approx(0.001 * (n - 1), abs=3e-5)
    assert sup.samples == 29 and sup.samples_missed == 0 and sup.sets_paired_late == 29
    assert sup.valid.all() and not sup.sensors_lost() and sup.pairing_timeouts == 0


def test_counters_that_never_meet_are_lost_sensors_until_a_set_pairs() -> None:
    """Both messages arrive, every frame passes its checks, yet no set completes: fail-safe after a sensor timeout."""
    sup = make(recover=3)
    n = _warm(sup)
    timeout_s = sup.accel.timeout_s
    last = (n - 1) * PERIOD_S
    i = n
    while i * PERIOD_S - last <= timeout_s:  # stroke two cycles behind: no pairing, no timeout of either
        sup.feed(i * PERIOD_S, frame(ACC, [0.0] * 4, i % COUNTER_MODULO))
        assert not sup.feed(i * PERIOD_S, frame(STR, [0.0] * 4, (i - 2) % COUNTER_MODULO))
        assert not sup.sensors_lost() and sup.valid.all()
        i += 1
    sup.feed(i * PERIOD_S, frame(ACC, [0.0] * 4, i % COUNTER_MODULO))
    assert sup.sensors_lost() and sup.unpaired and not sup.valid.any() and sup.pairing_timeouts == 1
    assert not sup.accel.timed_out and not sup.stroke.timed_out  # both arrive: not a message timeout
    sup.update(i * PERIOD_S + 0.5 * PERIOD_S, local=True)  # nor does the receiver's clock clear it
    assert sup.sensors_lost()
    for _ in range(10):  # still apart, far longer than a good run: lost, and no corner valid
        i += 1
        sup.feed(i * PERIOD_S, frame(ACC, [0.0] * 4, i % COUNTER_MODULO))
        assert not sup.feed(i * PERIOD_S, frame(STR, [0.0] * 4, (i - 2) % COUNTER_MODULO))
        assert sup.sensors_lost() and not sup.valid.any() and not sup.any_valid
    valid = []
    for k in range(5):  # the stroke one cycle behind now (it skips one): sets pair; valid after a good run
        if k:
            sup.feed((i + k) * PERIOD_S, frame(ACC, [0.0] * 4, (i + k) % COUNTER_MODULO))
        assert sup.feed((i + k) * PERIOD_S, frame(STR, [0.0] * 4, (i + k - 1) % COUNTER_MODULO))
        assert not sup.unpaired and not sup.sensors_lost()
        valid.append(bool(sup.valid.all()))
    assert valid == [False, False, False, True, True]  # 3 good frames of each once sets pair again (recover=3)
    assert sup.pairing_timeouts == 1


def _warm(sup: Supervisor, n: int = 10) -> int:
    for i in range(n):
        sample_set(sup, i)
    assert sup.valid.all()
    return n


@pytest.mark.parametrize("cause", [e2e.BAD_CRC, e2e.BAD_DLC, e2e.REPEATED, e2e.WRONG_SEQUENCE])
def test_strict_window_any_reject_fails_safe_all_corners(cause: str) -> None:
    sup = strict(recover=5)
    n = _warm(sup)
    sup.feed(n * PERIOD_S, bad_frame(ACC, n % COUNTER_MODULO, cause))
    assert sup.rejected[cause] == 1
    assert sum(sup.rejected.values()) == 1
    assert not sup.valid.any()
    assert sup.accel.sm.state == S.E2EState.INVALID


@pytest.mark.parametrize("cause", [e2e.BAD_CRC, e2e.BAD_DLC, e2e.REPEATED, e2e.WRONG_SEQUENCE])
def test_sporadic_rejects_keep_the_corners_valid_and_are_never_used(cause: str) -> None:
    sup = make(recover=5)  # default window: 14 errors tolerated
    n = _warm(sup, 20)
    for i in range(n, n + 200):
        if i % 10 == 0:  # one frame in ten rejected, in place of the real one
            sup.feed(i * PERIOD_S, bad_frame(ACC, i % COUNTER_MODULO, cause))
            if cause in (e2e.REPEATED, e2e.WRONG_SEQUENCE):  # the stream re-synchronises: feed the real one
                sup.feed(i * PERIOD_S, frame(ACC, [0.5] * 4, i % COUNTER_MODULO))
            sup.feed(i * PERIOD_S, frame(STR, [0.01] * 4, i % COUNTER_MODULO))
        else:
            sample_set(sup, i)
        assert sup.valid.all(), i
        assert sup.accel_mps2.tolist() == pytest.approx([0.5] * 4, abs=0.015)  # never the bad frame's 0.0
    assert sup.rejected[cause] >= 20
    assert sup.accel.sm.entered_invalid == 0


def test_persistent_errors_invalidate_within_the_window_per_frame() -> None:
    sup = make(recover=5, e2e_window=20, e2e_max_errors_valid=6, e2e_max_errors_invalid=3,
               sensor_timeout_periods=10, e2e_results="frame")  # the timeout (21 ms) would catch it later
    n = _warm(sup, 30)
    for j in range(7):  # every accel frame bad while stroke keeps coming: the 7th error invalidates
        i = n + j
        assert sup.valid.all()
        sup.feed(i * PERIOD_S, bad_frame(ACC, i % COUNTER_MODULO, e2e.BAD_CRC))
        sup.feed(i * PERIOD_S, frame(STR, [0.01] * 4, i % COUNTER_MODULO))
    assert not sup.valid.any() and sup.accel.sm.state == S.E2EState.INVALID
    assert not sup.sensors_lost()  # invalid by the window, before any timeout


def test_persistent_errors_invalidate_within_the_window_per_cycle() -> None:
    sup = make(recover=5, e2e_window=20, e2e_max_errors_valid=6, e2e_max_errors_invalid=3,
               sensor_timeout_periods=10)  # the timeout (21 ms) would catch it later
    n = _warm(sup, 30)
    for j in range(14):  # every other accel frame corrupted: each good one after a bad one shows a missed cycle
        i = n + j
        assert sup.valid.all() or j == 13, j
        if j % 2 == 0:
            sup.feed(i * PERIOD_S, bad_frame(ACC, i % COUNTER_MODULO, e2e.BAD_CRC))
            sup.feed(i * PERIOD_S, frame(STR, [0.01] * 4, i % COUNTER_MODULO))
        else:
            sample_set(sup, i)
    assert sup.accel.sm.errors == 7 and sup.rejected[e2e.BAD_CRC] == 7
    assert not sup.valid.any() and sup.accel.sm.state == S.E2EState.INVALID
    assert not sup.sensors_lost()  # invalid by the window, before any timeout


@pytest.mark.parametrize("per_frame", [8, 1])
def test_a_flood_of_failed_frames_between_the_real_ones_enters_no_error_per_cycle(per_frame: int) -> None:
    # a babbling node: forged frames with bad CRC or DLC on our IDs between the sender's good ones
    sup = make(recover=5)
    n = _warm(sup, 40)
    for i in range(n, n + 300):
        for j in range(per_frame):
            sup.feed(i * PERIOD_S, bad_frame(ACC if j % 2 else STR, i % COUNTER_MODULO,
                                             e2e.BAD_CRC if j % 3 else e2e.BAD_DLC))
        sample_set(sup, i)
        assert sup.valid.all(), i
    assert sup.rejected[e2e.BAD_CRC] + sup.rejected[e2e.BAD_DLC] == 300 * per_frame
    assert sup.accel.sm.errors == 0 and sup.accel.sm.entered_invalid == 0
    frames_sup = make(recover=25, e2e_results="frame")  # one entry per frame: the same flood invalidates
    n = _warm(frames_sup, 40)
    for i in range(n, n + 10):
        for j in range(8):
            frames_sup.feed(i * PERIOD_S, bad_frame(ACC if j % 2 else STR, i % COUNTER_MODULO, e2e.BAD_CRC))
        sample_set(frames_sup, i)
    assert not frames_sup.valid.any()


def test_a_second_source_with_good_crc_invalidates_per_cycle() -> None:
    # frames with a good CRC but a repeated counter (a second sender on the ID): errors in the window
    sup = make(recover=25)  # window 32, 14 errors tolerated
    n = _warm(sup, 40)
    for i in range(n, n + 30):
        sample_set(sup, i)
        sup.feed(i * PERIOD_S, frame(ACC, [0.4] * 4, i % COUNTER_MODULO))  # the same counter again
    assert sup.rejected[e2e.REPEATED] == 30
    assert not sup.valid.any() and sup.accel.sm.state == S.E2EState.INVALID


def test_recovery_after_a_window_full_of_errors_takes_min_ok_frames() -> None:
    sup = make(recover=25, e2e_results="frame")  # default window 32, max errors to recover 7
    n = 0
    for n in range(40):
        sample_set(sup, n)
    assert sup.valid.all()
    for _ in range(32):  # a window full of errors
        sup.feed((n + 1) * PERIOD_S, bad_frame(ACC, (n + 1) % COUNTER_MODULO, e2e.BAD_CRC))
    assert not sup.valid.any()
    for i in range(n + 1, n + 25):
        sample_set(sup, i)
        assert not sup.valid.any(), i
    sample_set(sup, n + 25)  # 25 OK, 7 errors left in the window
    assert sup.valid.all()


def test_dlc_field_disagreeing_with_data_is_bad_dlc() -> None:
    sup = make()
    msg = frame(ACC, [0.0] * 4, 0)
    msg.dlc = 6
    assert not sup.feed(0.0, msg)
    assert sup.rejected[e2e.BAD_DLC] == 1


def test_implausible_value_fails_only_that_corner() -> None:
    sup = strict(recover=3, accel_limit_mps2=5.0, stroke_min_m=-0.05, stroke_max_m=0.05)
    n = _warm(sup)
    sup.feed(n * PERIOD_S, frame(ACC, [0.0, 7.0, 0.0, 0.0], n % COUNTER_MODULO))
    assert sup.feed(n * PERIOD_S, frame(STR, [0.0, 0.0, 0.0, -0.08], n % COUNTER_MODULO))
    assert sup.valid.tolist() == [1.0, 0.0, 1.0, 0.0]
    assert sup.rejected[e2e.IMPLAUSIBLE] == 2
    for i in range(n + 1, n + 3):  # recover_good_samples - 1 good sets: still fail-safe
        sample_set(sup, i)
        assert sup.valid.tolist() == [1.0, 0.0, 1.0, 0.0]
    sample_set(sup, n + 3)
    assert sup.valid.all()


def test_sporadic_implausible_value_is_held_and_the_corner_stays_valid() -> None:
    sup = make(recover=3)
    n = _warm(sup)
    sup.feed(n * PERIOD_S, frame(ACC, [0.5, 9.5, 0.5, 0.5], n % COUNTER_MODULO))  # out of range
    assert sup.feed(n * PERIOD_S, frame(STR, [0.01] * 4, n % COUNTER_MODULO))
    assert sup.valid.all()
    assert sup.accel_mps2[1] == pytest.approx(0.5, abs=0.015)  # the last good value, not 9.5
    assert sup.rejected[e2e.IMPLAUSIBLE] == 1


def test_rate_of_change_rejects_a_step_but_not_a_physical_slope() -> None:
    sup = make(recover=3)  # 2500 m/s^3, 5 m/s: 5 m/s^2 and 10 mm per 2 ms
    n = _warm(sup)
    # +5.5 m/s^2 in 2 ms: in range, too fast
    sup.feed(n * PERIOD_S, frame(ACC, [0.5, 6.0, 0.5, 0.5], n % COUNTER_MODULO))
    sup.feed(n * PERIOD_S, frame(STR, [0.01, 0.01, 0.01, 0.025], n % COUNTER_MODULO))  # +15 mm in 2 ms
    assert sup.rejected[e2e.IMPLAUSIBLE] == 2
    assert sup.accel_mps2[1] == pytest.approx(0.5, abs=0.015) and sup.stroke_m[3] == pytest.approx(0.01, abs=3e-5)
    n += 1
    sup.feed(n * PERIOD_S, frame(ACC, [0.5, 4.0, 0.5, 0.5], n % COUNTER_MODULO))  # +3.5 in 4 ms since the last good one
    assert sup.feed(n * PERIOD_S, frame(STR, [0.01, 0.01, 0.01, 0.018], n % COUNTER_MODULO))
    assert sup.rejected[e2e.IMPLAUSIBLE] == 2
    assert sup.accel_mps2[1] == pytest.approx(4.0, abs=0.015)
    assert sup.valid.all()


def test_rate_check_starts_afresh_after_a_timeout() -> None:
    sup = make(recover=1)
    n = _warm(sup)
    sup.update(n * PERIOD_S + 1.0)
    assert sup.sensors_lost()
    t = n * PERIOD_S + 1.001
    sup.feed(t, frame(ACC, [6.0] * 4, 3))
    assert sup.feed(t, frame(STR, [0.05] * 4, 3))
    assert sup.rejected[e2e.IMPLAUSIBLE] == 0


def test_error_frames_counted_by_kind() -> None:
    sup = make()
    from affosmc.daemon import errorframes as E

    frames = [(E.CAN_ERR_BUSOFF, b"\0" * 8), (E.CAN_ERR_CRTL, bytes([0, E.CAN_ERR_CRTL_TX_PASSIVE]) + b"\0" * 6),
              (E.CAN_ERR_CRTL, bytes([0, E.CAN_ERR_CRTL_RX_WARNING]) + b"\0" * 6), (E.CAN_ERR_RESTARTED, b"\0" * 8),
              (E.CAN_ERR_ACK, b"\0" * 8), (E.CAN_ERR_CRTL, b"")]
    for can_id, data in frames:
        sup.feed(0.0, can.Message(arbitration_id=can_id, data=data, is_error_frame=True, is_extended_id=False))
    assert sup.error_frames == {"bus_off": 1, "error_passive": 1, "error_warning": 1, "restarted": 1, "other": 2}
    assert sup.rejected[S.FOREIGN] == 6


def test_foreign_frames_ignored_and_counted() -> None:
    sup = make()
    n = _warm(sup)
    good = ACC.encode([0.0] * 4, n % COUNTER_MODULO)
    for msg in (
        can.Message(arbitration_id=0x7FF, data=b"\x00" * 8, is_extended_id=False),
        can.Message(arbitration_id=ACC.frame_id, data=good, is_extended_id=True),
        can.Message(arbitration_id=ACC.frame_id, is_remote_frame=True, dlc=8, is_extended_id=False),
        can.Message(arbitration_id=ACC.frame_id, is_error_frame=True, is_extended_id=False),
    ):
        assert not sup.feed(n * PERIOD_S, msg)
    assert sup.rejected[S.FOREIGN] == 4
    assert sup.valid.all()  # foreign traffic does not fail the corners
    assert sup.feed(n * PERIOD_S, "not a frame") is False
    assert sup.rejected[S.MALFORMED] == 1


def test_counter_gap_within_tolerance_counts_missed_samples() -> None:
    sup = make(counter_max_gap=2)
    n = _warm(sup)
    assert sample_set(sup, n + 1)  # set n missed
    assert sup.samples_missed == 1 and sup.set_delta == 2
    assert sup.valid.all()


@pytest.mark.parametrize("periods", [1, 3, 7])
def test_timeout_fails_safe_within_configured_periods(periods: int) -> None:
    sup = make(recover=4, sensor_timeout_periods=periods)
    n = _warm(sup)
    last = (n - 1) * PERIOD_S
    sup.update(last + (periods + 0.4) * PERIOD_S)  # `periods` frames missed, the next not yet due
    assert sup.valid.all() and not sup.sensors_lost()
    sup.update(last + (periods + 1) * PERIOD_S)  # the next one missed too
    assert not sup.valid.any() and sup.sensors_lost()
    assert sup.sensor_timeouts == 2  # SensorAccel and SensorStroke
    t = last + (periods + 2) * PERIOD_S
    for i in range(3):  # recover_good_samples - 1
        sample_set(sup, n + 20 + i, t_s=t + i * PERIOD_S)
        assert not sup.valid.any()
    sample_set(sup, n + 23, t_s=t + 3 * PERIOD_S)
    assert sup.valid.all()


def test_status_message_fault_touches_only_the_actual_steps() -> None:
    sup = make(recover=3, e2e_window=10, e2e_max_errors_valid=2, e2e_max_errors_invalid=1, e2e_results="frame")
    n = _warm(sup)
    vals = np.zeros(len(STAT.signals))
    vals[STAT.index("ActualStepFL")] = 3
    sup.feed(n * PERIOD_S, frame(STAT, vals, 0))
    assert sup.actual_step[0] == 3.0
    for _ in range(3):
        sup.feed(n * PERIOD_S, can.Message(arbitration_id=STAT.frame_id, data=b"\0" * 6, is_extended_id=False))
    assert sup.status.sm.state == S.E2EState.INVALID
    assert sup.actual_step.tolist() == [-1.0] * 4
    assert sup.valid.all()  # the sensor corners are not the status message's


def test_one_stream_lost_fails_all_corners() -> None:
    sup = make(recover=2)
    n = _warm(sup)
    for i in range(n, n + 10):  # only the accelerations keep coming
        sup.feed(i * PERIOD_S, frame(ACC, [0.0] * 4, i % COUNTER_MODULO))
    assert sup.stroke.timed_out and sup.sensors_lost()
    assert not sup.valid.any()


def test_actuator_status_and_timeout() -> None:
    sup = make(actuator_timeout_s=0.05)
    vals = np.zeros(len(STAT.signals))
    vals[STAT.index("ActualStepFL")] = 3
    vals[STAT.index("ActualStepRR")] = 12  # > 8: invalid
    vals[STAT.index("ActFaultFR")] = 1
    sup.feed(0.0, frame(STAT, vals, 0))
    assert sup.actual_step.tolist() == [3.0, 0.0, 0.0, -1.0]
    assert sup.actuator_fault.tolist() == [0.0, 1.0, 0.0, 0.0]
    sup.update(0.049)
    assert sup.actual_step[0] == 3.0
    sup.update(0.051)
    assert sup.actual_step.tolist() == [-1.0] * 4 and sup.actuator_timeouts == 1
    bad = bytearray(STAT.encode(vals, 1))
    bad[0] ^= 1
    sup.feed(0.06, can.Message(arbitration_id=STAT.frame_id, data=bytes(bad), is_extended_id=False))
    assert sup.rejected[e2e.BAD_CRC] == 1 and sup.actual_step[0] == -1.0


def test_the_timeouts_of_damper_status_and_vehicle_motion() -> None:
    """Both time out by one rule: on the bus's time from the last accepted frame; DamperStatus also on the
    receiver's clock from when it read it (a backlog read late is not stale), VehicleMotion never so. A
    timeout starts a new counter sequence and takes the state machine back to NODATA."""
    motion = FrameCodec(registry.VEHICLE_MOTION)
    speed = np.zeros(len(motion.signals))
    speed[motion.index(registry.VEHICLE_SPEED)] = 10.0
    speed[motion.index(registry.VEHICLE_SPEED_VALID)] = 1.0
    step = np.zeros(len(STAT.signals))
    step[STAT.index("ActualStepFL")] = 3
    sup = make(actuator_timeout_s=0.05, speed_timeout_periods=2)  # 50 ms; (2 + 0.5) x 20 ms
    sup.feed(0.0, frame(STAT, step, 0), 0.03)  # on the bus at 0, read 30 ms later
    sup.feed(0.0, frame(motion, speed, 0), 0.03)
    sup.update(0.07, local=True)  # 40 ms after they were read
    assert sup.actual_step[0] == 3.0 and sup.speed_mps == pytest.approx(10.0, abs=0.01)
    sup.update(0.081, local=True)  # 51 ms after DamperStatus was read; the receiver's clock says nothing of the speed
    assert sup.status.timed_out and sup.actuator_timeouts == 1 and sup.actual_step.tolist() == [-1.0] * 4
    assert sup.status.sm.state == S.E2EState.NODATA
    assert not sup.speed.timed_out and sup.speed_timeouts == 0  # type: ignore[union-attr]
    sup.update(0.05)  # on the bus's time: 50 ms is the speed's timeout, not beyond it
    assert not sup.speed.timed_out  # type: ignore[union-attr]
    sup.update(0.0501)
    assert sup.speed.timed_out and sup.speed_timeouts == 1 and sup.speed_mps == -1.0  # type: ignore[union-attr]
    assert sup.speed.sm.state == S.E2EState.NODATA  # type: ignore[union-attr]
    step[STAT.index("ActualStepFL")] = 5
    speed[motion.index(registry.VEHICLE_SPEED)] = 12.0
    sup.feed(0.1, frame(STAT, step, 9))  # counter 9 after 0: a new sequence, not a wrong one
    sup.feed(0.1, frame(motion, speed, 9))
    assert sup.rejected_total == 0 and sup.actual_step[0] == 5.0 and sup.speed_mps == pytest.approx(12.0, abs=0.01)
    assert not sup.status.timed_out and not sup.speed.timed_out  # type: ignore[union-attr]
    assert sup.status.sm.state == sup.speed.sm.state == S.E2EState.INIT  # type: ignore[union-attr]


def test_frame_ids_for_filters() -> None:
    assert set(make().frame_ids) == {ACC.frame_id, STR.frame_id, STAT.frame_id,
                                     registry.spec(registry.VEHICLE_MOTION).frame_id}


def test_after_a_timeout_a_set_with_the_last_counter_pairs_again() -> None:
    sup = make(recover=1)
    assert sample_set(sup, 5)
    sup.update(1.0)  # both streams time out
    assert sup.sensors_lost()
    # the sensors come back with the same counter value as the last set before the loss
    assert sample_set(sup, 5, t_s=1.001)
    assert sup.valid.tolist() == [1.0] * 4


def test_corners_read_by_signal_name() -> None:
    sup = make(recover=1)
    now = 0.0
    sup.feed(now, frame(ACC, [0.1, 0.2, 0.3, 0.4], 0))
    assert sup.feed(now, frame(STR, [0.001, 0.002, 0.003, 0.004], 0))
    assert sup.accel_mps2.tolist() == pytest.approx([0.1, 0.2, 0.3, 0.4], abs=0.015)  # half an LSB
    assert sup.stroke_m.tolist() == pytest.approx([0.001, 0.002, 0.003, 0.004], abs=3e-5)
    assert sup.valid_mask() == 0b1111


def test_a_timeout_the_bus_did_not_have_is_withdrawn() -> None:
    # the receiver's clock times the streams out (frames reached it late); the next frames' bus
    # times show no gap: the state machines are back as before, the counter checked across
    sup = make(recover=25, sensor_timeout_periods=3)  # timeout 7 ms
    n = _warm(sup, 40)
    assert sup.accel.sm.state == S.E2EState.VALID
    assert not sup.local_timeout_due(n * PERIOD_S + 0.004)  # 6 ms after the last frame read: not yet
    assert sup.local_timeout_due(n * PERIOD_S + 0.02)
    sup.update(n * PERIOD_S + 0.02, local=True)  # 20 ms without a frame read
    assert sup.sensors_lost() and not sup.valid.any() and sup.sensor_timeouts == 2
    assert not sup.local_timeout_due(n * PERIOD_S + 0.03)  # timed out already
    assert sup.last_withdrawn is None
    assert sample_set(sup, n)  # stamped 2 ms after the last one: read late, not lost on the bus
    assert sup.late_timeouts == 2 and sup.valid.all() and sup.set_delta == 1
    assert sup.last_withdrawn is not None and sup.last_withdrawn[0] == "SensorStroke"  # the second one
    assert sup.accel.sm.state == S.E2EState.VALID and sup.samples_missed == 0


def test_a_gap_on_the_bus_is_not_withdrawn() -> None:
    sup = make(recover=25, sensor_timeout_periods=3)
    n = _warm(sup, 40)
    sup.update(n * PERIOD_S + 0.02, local=True)
    assert sample_set(sup, n + 10)  # 20 ms later on the bus too: the sender's gap
    assert sup.late_timeouts == 0 and not sup.valid.any()
    assert sup.accel.sm.state == S.E2EState.INIT  # 25 good ones again before it is used


def test_the_receivers_clock_times_out_on_what_it_read_not_on_old_bus_times() -> None:
    sup = make(recover=5, sensor_timeout_periods=3)  # 7 ms
    n = _warm(sup, 10)
    for i in range(n, n + 20):  # a backlog read 30 ms late, one set per 2 ms of the receiver's clock
        read = i * PERIOD_S + 0.03
        sup.feed(i * PERIOD_S, frame(ACC, [0.5] * 4, i % COUNTER_MODULO), read)
        sup.feed(i * PERIOD_S, frame(STR, [0.01] * 4, i % COUNTER_MODULO), read)
        sup.update(read + 0.001, local=True)
        assert not sup.sensors_lost(), i
    sup.update((n + 20) * PERIOD_S + 0.03 + 0.008, local=True)  # then nothing read for 8 ms
    assert sup.sensors_lost()


def test_the_settings_defaults_are_the_supervisions() -> None:
    """The daemon's ``supervision`` section and SupervisionConfig hold each default twice: they must agree.

    Besides the settings, SupervisionConfig has only the rate limits the vehicle file gives and the
    speed's plausibility (docs/daemon.md: fields, not settings)."""
    from_settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"}})["supervision"]
    defaults = SupervisionConfig()
    fields = set(SupervisionConfig.__dataclass_fields__)
    assert {k: from_settings[k] for k in from_settings} == {k: getattr(defaults, k) for k in from_settings}
    assert fields - set(from_settings) == {"accel_rate_limit_mps3", "stroke_rate_limit_mps", "speed_max_mps",
                                           "speed_rate_limit_mps2"}
