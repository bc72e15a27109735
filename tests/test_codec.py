"""FrameCodec and E2E: bit-exact with cantools, CRC equal to cantools.autosar, counter checker."""

from __future__ import annotations

import random

import cantools
import cantools.autosar
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from affosmc.dbc import e2e, registry
from affosmc.dbc.codec import FrameCodec, codecs
from affosmc.dbc.e2e import CounterChecker, E2EStatus
from affosmc.dbc.registry import COUNTER_MODULO

ALL = registry.message_names()
CODECS = codecs()


def _cantools_encode(name: str, phys: dict[str, float], counter: int) -> bytes:
    msg = registry.message(name)
    signals = {**phys, registry.crc_signal(name): 0, registry.counter_signal(name): counter}
    payload = cantools.autosar.apply_profile2_crc(msg.encode(signals, strict=False), msg)
    assert payload is not None
    return bytes(payload)


def _edge_raws(codec: FrameCodec) -> list[list[int]]:
    """Per field: min, max, 0 (if in range), ±1."""
    rows = []
    for pick in (lambda f: f.raw_min, lambda f: f.raw_max, lambda f: 0, lambda f: 1, lambda f: -1):
        rows.append([min(max(pick(f), f.raw_min), f.raw_max) for f in codec.fields])
    return rows


@pytest.mark.parametrize("name", ALL)
def test_encode_bit_exact_with_cantools_on_edges_and_random(name: str) -> None:
    codec = CODECS[name]
    rng = random.Random(hash(name) & 0xFFFF)
    raws = _edge_raws(codec)
    raws += [[rng.randint(f.raw_min, f.raw_max) for f in codec.fields] for _ in range(300)]
    for counter, raw in enumerate(raws):
        # off-grid physical values (never at a rounding tie), negative ones included
        frac = [rng.uniform(-0.45, 0.45) if r not in (f.raw_min, f.raw_max) else 0.0
                for r, f in zip(raw, codec.fields, strict=True)]
        phys = {f.name: (r + d) * f.scale + f.offset for r, d, f in zip(raw, frac, codec.fields, strict=True)}
        si = np.array([phys[f.name] * f.to_si for f in codec.fields])
        assert codec.encode(si, counter) == _cantools_encode(name, phys, counter % COUNTER_MODULO), (raw, frac)


@pytest.mark.parametrize("name", ALL)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_decode_bit_exact_with_cantools_on_any_payload(name: str, data: st.DataObject) -> None:
    codec = CODECS[name]
    msg = registry.message(name)
    payload = data.draw(st.binary(min_size=codec.dlc, max_size=codec.dlc))
    if data.draw(st.booleans()):  # half of them with a valid CRC
        payload = bytes(cantools.autosar.apply_profile2_crc(payload, msg))  # type: ignore[arg-type]
    values, counter, crc_ok = codec.decode(payload)
    ref = msg.decode(payload, decode_choices=False)
    assert values.dtype == np.float64 and values.shape == (len(codec.signals),)
    np.testing.assert_array_equal(values, codec.dbc_to_si(ref))
    assert counter == ref[registry.counter_signal(name)]
    assert crc_ok is cantools.autosar.check_profile2_crc(payload, msg)
    out = np.full(len(codec.signals), np.nan)
    assert codec.decode_into(payload, out) == (counter, crc_ok)
    np.testing.assert_array_equal(out, values)


@pytest.mark.parametrize("name", ALL)
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_encode_decode_round_trip_within_half_lsb(name: str, data: st.DataObject) -> None:
    codec = CODECS[name]
    values = np.array([
        data.draw(st.floats((f.raw_min * f.scale + f.offset) * f.to_si, (f.raw_max * f.scale + f.offset) * f.to_si))
        for f in codec.fields
    ])
    counter = data.draw(st.integers(0, 15))
    back, ctr, ok = codec.decode(codec.encode(values, counter))
    lsb = np.array([f.scale * f.to_si for f in codec.fields])
    assert ok and ctr == counter
    assert np.all(np.abs(back - values) <= lsb / 2 * (1 + 1e-9))


def test_si_units_at_the_edge() -> None:
    stroke = CODECS[registry.SENSOR_STROKE]
    payload = stroke.encode([0.0123, -0.05, 0.0, 0.1], 0)  # m
    decoded = registry.message(registry.SENSOR_STROKE).decode(payload)
    lsb_mm = registry.message(registry.SENSOR_STROKE).get_signal_by_name("StrokeFL").scale
    assert decoded["StrokeFL"] == pytest.approx(12.3, abs=lsb_mm / 2)  # mm
    assert decoded["StrokeRR"] == pytest.approx(100.0, abs=lsb_mm / 2)
    motion = CODECS[registry.VEHICLE_MOTION]
    speed = motion.index(registry.VEHICLE_SPEED)
    vals = np.zeros(len(motion.signals))
    vals[speed] = 20 / 3.6  # m/s
    decoded = registry.message(registry.VEHICLE_MOTION).decode(motion.encode(vals, 0))
    assert decoded["VehicleSpeed"] == pytest.approx(20.0)  # km/h
    assert motion.decode(motion.encode(vals, 0))[0][speed] == pytest.approx(20 / 3.6, abs=0.01 / 3.6 / 2)


def test_an_old_logs_truth_speed_is_read_only_from_its_old_layout() -> None:
    # EmuTruth before VehicleMotion: VehicleSpeed 12 bits from bit 48 at 0.05 km/h (20 km/h = raw 400)
    old = bytearray(8)
    old[6:8] = (400).to_bytes(2, "little")
    assert registry.legacy_truth_speed_mps(bytes(old)) == pytest.approx(20 / 3.6)
    truth = CODECS[registry.EMU_TRUTH]
    new = truth.encode(truth.max_si, 3)  # every signal of today's layout at its maximum: bytes 6..7 stay 0
    assert new[6:8] == b"\x00\x00" and registry.legacy_truth_speed_mps(new) is None
    assert registry.VEHICLE_SPEED not in truth.signals
    assert registry.signal_owner(registry.VEHICLE_SPEED) == registry.VEHICLE_MOTION  # one owner per signal


def test_encode_saturates_instead_of_wrapping() -> None:
    accel = CODECS[registry.SENSOR_ACCEL]
    values, _, _ = accel.decode(accel.encode([100.0, -100.0, 61.5, -61.5], 0))
    np.testing.assert_array_equal(values, [61.41, -61.44, 61.41, -61.44])
    cmd = CODECS[registry.DAMPER_COMMAND]
    values, _, _ = cmd.decode(cmd.encode([7, 12, -3, 8.4, 4.6], 0))
    np.testing.assert_array_equal(values, [7, 8, 0, 8, 5])


def test_si_limits_come_from_the_dbc_range() -> None:
    stroke = CODECS[registry.SENSOR_STROKE]
    np.testing.assert_allclose(stroke.min_si, -0.161072)  # 13 bits of 0.032 mm, offset -30 mm
    np.testing.assert_allclose(stroke.max_si, 0.10104)
    status = CODECS[registry.DAMPER_STATUS]
    i = status.index("ActualStepFL")
    assert (status.min_si[i], status.max_si[i]) == (0, 15)
    cmd = CODECS[registry.DAMPER_COMMAND]
    assert cmd.max_si[cmd.index("TargetStepRR")] == 8


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_encode_rejects_non_finite(bad: float) -> None:
    with pytest.raises(ValueError, match="SensorAccel"):
        CODECS[registry.SENSOR_ACCEL].encode([0.0, bad, 0.0, 0.0], 0)


def test_encode_rejects_wrong_count_and_decode_wrong_length() -> None:
    accel = CODECS[registry.SENSOR_ACCEL]
    with pytest.raises(ValueError, match="expected 4"):
        accel.encode([0.0, 0.0, 0.0], 0)
    with pytest.raises(ValueError, match="DLC is 8"):
        accel.decode(bytes(7))


def test_encode_accepts_arrays_lists_and_numpy_scalars() -> None:
    cmd = CODECS[registry.DAMPER_COMMAND]
    ref = cmd.encode(np.array([7.0, 1.0, 2.0, 3.0, 8.0]), 4)
    assert cmd.encode([7, 1, 2, 3, 8], 4) == ref
    assert cmd.encode(np.array([7, 1, 2, 3, 8], dtype=np.int64), 4) == ref
    assert cmd.encode([np.int64(7), np.float64(1), np.int32(2), 3.0, np.uint8(8)], 4) == ref
    assert cmd.encode((7, 1, 2, 3, 8), np.int64(4)) == ref


def test_counter_wraps_mod_16() -> None:
    accel = CODECS[registry.SENSOR_ACCEL]
    assert accel.decode(accel.encode([0, 0, 0, 0], 17))[1] == 1


def test_codec_is_derived_from_the_database_not_hard_coded() -> None:
    """A foreign DBC with Motorola, signed, offset and unit-converted signals."""
    db = cantools.database.load_string(
        'VERSION ""\nBU_: A B\n'
        'BO_ 100 T: 7 A\n'
        ' SG_ T_CRC : 0|8@1+ (1,0) [0|255] "" B\n'
        ' SG_ T_Counter : 8|4@1+ (1,0) [0|15] "" B\n'
        ' SG_ Flag : 12|1@1+ (1,0) [0|1] "" B\n'
        ' SG_ BeS : 23|12@0- (0.01,-5) [-25.48|15.47] "m" B\n'
        ' SG_ BeU : 27|10@0+ (0.5,10) [10|521.5] "mm" B\n'
        ' SG_ LeS : 40|16@1- (0.1,0) [-3276.8|3276.7] "km/h" B\n'
        'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;\nBA_DEF_ BO_ "E2EDataID" INT 0 255;\n'
        'BA_DEF_DEF_ "GenMsgCycleTime" 0;\nBA_DEF_DEF_ "E2EDataID" 0;\n'
        'BA_ "GenMsgCycleTime" BO_ 100 10;\nBA_ "E2EDataID" BO_ 100 171;\n',
        database_format="dbc",
    )
    codec = FrameCodec("T", db)
    msg = db.get_message_by_name("T")
    rng = random.Random(5)
    for counter in range(200):
        payload = bytes(rng.getrandbits(8) for _ in range(7))
        values, ctr, _ = codec.decode(payload)
        ref = msg.decode(payload, decode_choices=False)
        np.testing.assert_array_equal(values, codec.dbc_to_si(ref))
        assert ctr == ref["T_Counter"]
        phys = {f.name: rng.randint(f.raw_min, f.raw_max) * f.scale + f.offset for f in codec.fields}
        e2e_fields = {registry.crc_signal(msg.name): 0, registry.counter_signal(msg.name): counter % COUNTER_MODULO}
        expected = msg.encode({**phys, **e2e_fields}, strict=False)
        expected = bytes([e2e.profile2_crc(expected, 171)]) + expected[1:]
        assert codec.encode(codec.dbc_to_si(phys), counter) == expected


def test_unknown_unit_is_an_error_at_start_up() -> None:
    db = cantools.database.load_string(
        'VERSION ""\nBU_: A\nBO_ 1 M: 2 A\n SG_ M_CRC : 0|8@1+ (1,0) [0|255] "" A\n'
        ' SG_ M_Counter : 8|4@1+ (1,0) [0|15] "" A\n SG_ X : 12|4@1+ (1,0) [0|15] "furlong" A\n'
        'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;\nBA_DEF_ BO_ "E2EDataID" INT 0 255;\n'
        'BA_ "GenMsgCycleTime" BO_ 1 10;\nBA_ "E2EDataID" BO_ 1 1;\n',
        database_format="dbc",
    )
    with pytest.raises(ValueError, match="furlong"):
        FrameCodec("M", db)


# --- E2E -------------------------------------------------------------------------------

def test_crc8h2f_check_value() -> None:
    assert e2e.crc8h2f(b"123456789") == 0xDF  # AUTOSAR CRC8H2F check value
    assert e2e.crc8h2f(b"\x00\x00\x00\x00") == 0x12  # AUTOSAR SWS_Crc example


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=2, max_size=8), data_id=st.integers(0, 255))
def test_profile2_crc_equals_cantools_autosar(payload: bytes, data_id: int) -> None:
    assert e2e.profile2_crc(payload, data_id) == cantools.autosar.compute_profile2_crc(payload, data_id)
    fixed = bytes([e2e.profile2_crc(payload, data_id)]) + payload[1:]
    assert e2e.profile2_ok(fixed, data_id) and cantools.autosar.check_profile2_crc(fixed, data_id)


@pytest.mark.parametrize("name", ALL)
def test_codec_crc_equals_cantools_autosar_with_message_data_id(name: str) -> None:
    codec = CODECS[name]
    msg = registry.message(name)
    for counter in range(16):
        payload = codec.encode(np.zeros(len(codec.signals)), counter)
        assert payload[0] == cantools.autosar.compute_profile2_crc(payload, msg)
        assert cantools.autosar.check_profile2_crc(payload, msg)
        # a different data ID (another message's frame) fails
        assert not e2e.profile2_ok(payload, (codec.data_id + 1) & 0xFF)


def _frame(name: str, counter: int) -> bytes:
    return CODECS[name].encode(np.zeros(len(CODECS[name].signals)), counter)


def test_counter_checker_sequence_repeat_jump_wrap() -> None:
    chk = CounterChecker.for_message(registry.SENSOR_ACCEL)
    f = lambda c: _frame(registry.SENSOR_ACCEL, c)  # noqa: E731
    assert chk.check(f(14)) is E2EStatus.INITIAL
    assert chk.check(f(15)) is E2EStatus.OK
    assert chk.check(f(0)) is E2EStatus.OK  # wrap
    assert chk.check(f(0)) is E2EStatus.REPEATED
    assert chk.check(f(1)) is E2EStatus.OK
    assert chk.check(f(3)) is E2EStatus.WRONG_SEQUENCE  # one lost, max_delta = 1
    assert chk.check(f(4)) is E2EStatus.OK  # re-synchronised
    assert chk.check(f(2)) is E2EStatus.WRONG_SEQUENCE  # backwards = big forward jump
    chk.reset()
    assert chk.check(f(9)) is E2EStatus.INITIAL


def test_counter_checker_tolerates_gap_up_to_max_delta() -> None:
    chk = CounterChecker.for_message(registry.DAMPER_COMMAND, max_delta=3)
    f = lambda c: _frame(registry.DAMPER_COMMAND, c)  # noqa: E731
    assert chk.check(f(0)) is E2EStatus.INITIAL
    assert chk.check(f(3)) is E2EStatus.OK_SOME_LOST
    assert chk.check(f(7)) is E2EStatus.WRONG_SEQUENCE
    assert E2EStatus.OK_SOME_LOST.accepted and not E2EStatus.WRONG_SEQUENCE.accepted
    with pytest.raises(ValueError):
        CounterChecker(1, 8, max_delta=16)


def test_counter_checker_bad_crc_and_bad_dlc_leave_state_alone() -> None:
    chk = CounterChecker.for_message(registry.SENSOR_STROKE)
    good = _frame(registry.SENSOR_STROKE, 5)
    assert chk.check(good) is E2EStatus.INITIAL
    nxt = bytearray(_frame(registry.SENSOR_STROKE, 6))
    nxt[4] ^= 0x10  # one flipped data bit
    assert chk.check(bytes(nxt)) is E2EStatus.BAD_CRC
    assert chk.check(_frame(registry.SENSOR_STROKE, 6)[:7]) is E2EStatus.BAD_DLC
    assert chk.check(_frame(registry.SENSOR_STROKE, 6) + b"\x00") is E2EStatus.BAD_DLC
    assert chk.check(b"") is E2EStatus.BAD_DLC
    assert chk.check(_frame(registry.SENSOR_ACCEL, 6)) is E2EStatus.BAD_CRC  # wrong data ID
    assert chk.check(_frame(registry.SENSOR_STROKE, 6)) is E2EStatus.OK


def test_decode_checked_writes_only_accepted_frames() -> None:
    codec = CODECS[registry.SENSOR_ACCEL]
    chk = codec.checker()
    out = np.zeros(4)
    assert codec.decode_checked(codec.encode([1.5, 3.0, 4.5, 6.0], 0), chk, out) is E2EStatus.INITIAL
    np.testing.assert_allclose(out, [1.5, 3.0, 4.5, 6.0], atol=1e-12)
    assert codec.decode_checked(codec.encode([5.0, 5.0, 5.0, 5.0], 0), chk, out) is E2EStatus.REPEATED
    bad = bytearray(codec.encode([6.0, 6.0, 6.0, 6.0], 1))
    bad[0] ^= 1
    assert codec.decode_checked(bytes(bad), chk, out) is E2EStatus.BAD_CRC
    assert codec.decode_checked(b"\x00" * 3, chk, out) is E2EStatus.BAD_DLC
    np.testing.assert_allclose(out, [1.5, 3.0, 4.5, 6.0], atol=1e-12)
    assert codec.decode_checked(codec.encode([7.5, 7.5, 7.5, 7.5], 1), chk, out) is E2EStatus.OK
    np.testing.assert_allclose(out, [7.5, 7.5, 7.5, 7.5], atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(max_size=16))
def test_checker_and_decode_checked_never_raise(payload: bytes) -> None:
    for name in ALL:
        codec = CODECS[name]
        assert isinstance(codec.decode_checked(payload, codec.checker(), np.zeros(len(codec.signals))), E2EStatus)
