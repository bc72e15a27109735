"""Worst-case bus load from the DBC cycle times."""

from __future__ import annotations

import io

import cantools
import pytest

from affosmc.dbc import busload as bl
from affosmc.dbc import registry


@pytest.mark.parametrize(("dlc", "bits"), [(0, 55), (1, 65), (4, 95), (6, 115), (8, 135)])
def test_frame_bits_worst_case(dlc: int, bits: int) -> None:
    # 47 + 8*dlc + floor((34 + 8*dlc - 1) / 4); 8 bytes: 47 + 64 + 24 = 135
    assert bl.frame_bits_worst(dlc) == bits


def test_total_load_within_contract() -> None:
    load = bl.busload()
    assert load.bitrate_bps == 500_000
    assert {m.name for m in load.messages} == set(registry.message_names())
    assert 0.0 < load.total <= bl.LOAD_LIMIT


def test_load_is_sum_of_messages_and_scales_with_bitrate() -> None:
    load = bl.busload()
    assert load.total == pytest.approx(sum(m.load for m in load.messages))
    sensor = next(m for m in load.messages if m.name == registry.SENSOR_ACCEL)
    assert sensor.bits_per_s == pytest.approx(135 / 0.002)
    assert bl.busload(bitrate_bps=250_000).total == pytest.approx(2 * load.total)


def test_overloaded_bus_is_reported() -> None:
    # the same DBC at 250 kbit/s exceeds 40 %
    assert bl.busload(bitrate_bps=250_000).total > bl.LOAD_LIMIT


def test_message_without_cycle_time_is_an_error() -> None:
    db = cantools.database.load_string(
        'VERSION ""\nBU_: A\nBO_ 1 M: 8 A\n SG_ S : 0|8@1+ (1,0) [0|255] "" A\n', database_format="dbc"
    )
    with pytest.raises(ValueError, match="GenMsgCycleTime"):
        bl.busload(db)


def test_print_table_and_main(capsys: pytest.CaptureFixture[str]) -> None:
    buf = io.StringIO()
    bl.print_table(bl.busload(), buf)
    text = buf.getvalue()
    assert "SensorAccel" in text and "0x100" in text and "total" in text and "ok" in text
    assert bl.main([]) == 0
    assert "total" in capsys.readouterr().out
    assert bl.main(["--bitrate", "250000"]) == 1
