"""What of the DBC an ARXML export by canmatrix keeps, read back by cantools (docs/bus.md "ARXML export").

The AUTOSAR 4 export does not load; the AUTOSAR 3.2.3 one keeps the frame layout (unique signal
names), the nodes, senders, receivers, units and comments, and loses the decoding: scale, offset,
signedness, ranges, value tables, cycle times, the bitrate and the E2E attributes.
"""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import cantools
import pytest

from affosmc.dbc import registry

pytest.importorskip("canmatrix.formats")
pytest.importorskip("lxml")

DBC_PATH = Path(registry.__file__).with_name(registry.DBC_FILE)


def _canconvert(out: Path, *options: str) -> Path:
    """``canconvert [options] suspension.dbc out`` (canmatrix's command line), as docs/bus.md gives it."""
    subprocess.run([sys.executable, "-m", "canmatrix.cli.convert", *options, str(DBC_PATH), str(out)],
                   check=True, capture_output=True, timeout=120)
    return out


@pytest.fixture(scope="module")
def arxml(tmp_path_factory: pytest.TempPathFactory) -> cantools.database.can.Database:
    out = _canconvert(tmp_path_factory.mktemp("arxml") / "s.arxml", "--arxmlExportVersion", "3.2.3")
    return cantools.database.load_file(str(out), strict=True)


def test_signal_names_are_unique_across_messages() -> None:
    names = Counter(s.name for m in registry.database().messages for s in m.signals)
    assert [n for n, k in names.items() if k > 1] == []


@pytest.mark.parametrize("strict", [True, False])
def test_the_autosar_4_export_does_not_load_in_cantools(tmp_path: Path, strict: bool) -> None:
    out = _canconvert(tmp_path / "s.arxml")
    with pytest.raises(cantools.database.UnsupportedDatabaseFormatError, match="BASE-TYPE-ENCODING"):
        cantools.database.load_file(str(out), strict=strict)


def test_the_autosar_3_export_keeps_the_layout_nodes_units_and_comments(
        arxml: cantools.database.can.Database) -> None:
    dbc = registry.database()
    assert [n.name for n in arxml.nodes] == [n.name for n in dbc.nodes]
    assert sorted(m.frame_id for m in arxml.messages) == sorted(m.frame_id for m in dbc.messages)
    for msg in dbc.messages:
        back = arxml.get_message_by_frame_id(msg.frame_id)
        assert back.name == f"FRAME_{msg.name}"
        assert (back.length, back.is_extended_frame, back.senders, back.receivers, back.comment) == (
            msg.length, msg.is_extended_frame, msg.senders, msg.receivers, msg.comment)
        keep = ("name", "start", "length", "byte_order", "unit", "receivers", "comment")
        assert sorted(tuple(getattr(s, a) for a in keep) for s in back.signals) == sorted(
            tuple(getattr(s, a) for a in keep) for s in msg.signals), msg.name


def test_the_autosar_3_export_loses_the_decoding(arxml: cantools.database.can.Database) -> None:
    dbc = registry.database()
    signals = [s for m in dbc.messages for s in m.signals]
    # what the DBC has, so that losing it means something
    assert any(s.scale != 1 for s in signals) and any(s.offset != 0 for s in signals)
    assert any(s.is_signed for s in signals) and any(s.choices for s in signals)
    assert all(s.minimum is not None for s in signals if not s.name.endswith("_Data"))
    assert any(m.cycle_time for m in dbc.messages) and dbc.buses[0].baudrate == registry.BITRATE_BPS
    assert all(m.autosar is not None and m.autosar.e2e is not None for m in dbc.messages if m.cycle_time)
    for back in arxml.messages:
        assert back.cycle_time is None and back.send_type is None, back.name
        assert back.autosar is None or back.autosar.e2e is None, back.name
        for s in back.signals:
            assert (s.scale, s.offset, s.is_signed, s.minimum, s.maximum, s.choices) == (
                1, 0, False, None, None, None), s.name
    assert [b.baudrate for b in arxml.buses] == [None]
