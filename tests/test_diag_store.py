"""The diagnostic store: crash safety under SIGKILL, a corrupt file moved aside, DTC status bits."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from affosmc.base.config import ConfigError
from affosmc.daemon.diag import dtc as D
from affosmc.daemon.diag import store as S

ROOT = Path(__file__).resolve().parents[1]


def test_sigkill_during_writes_loses_nothing_committed(tmp_path: Path) -> None:
    """A short run of benchmarks/diag_kill_loop.py (the benchmark does 200 and more)."""
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "diag_kill_loop.py"), "--n", "12",
                          "--store", str(tmp_path / "diag.sqlite")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "store intact" in out.stdout


def test_a_corrupt_store_is_moved_aside_and_replaced(tmp_path: Path) -> None:
    path = tmp_path / "diag.sqlite"
    S.Store(str(path))
    w = S.Writer(str(path))
    w.put_dtc(S.DtcRecord(0xD10187, D.CDTC, 1, 5, b"\x01\x00"))
    w.close()
    assert 0xD10187 in S.Store(str(path)).load().dtcs
    data = bytearray(path.read_bytes())
    data[100:4096] = b"\xa5" * (4096 - 100)  # the header's tail and the schema page
    path.write_bytes(bytes(data))
    store = S.Store(str(path))
    assert store.replaced is not None and Path(store.replaced).exists()
    assert store.load().dtcs == {}


def test_not_a_database_is_replaced(tmp_path: Path) -> None:
    path = tmp_path / "diag.sqlite"
    path.write_bytes(b"this is not sqlite" * 100)
    store = S.Store(str(path))
    assert store.replaced is not None and store.load().active_version == 0


def test_a_store_locked_by_another_process_is_refused_not_moved(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """Locked, or a folder: the file is not damaged, so its DTCs and calibration stay where they are."""
    path = tmp_path / "diag.sqlite"
    w = S.Writer(str(path))
    w.put_dtc(S.DtcRecord(0xD10187, D.CDTC, 1, 5, b"\x01\x00"))
    w.close()
    monkeypatch.setattr(S, "OPEN_TIMEOUT_S", 0.05)
    holder = sqlite3.connect(str(path), isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")  # another daemon on the same file, mid-transaction
    try:
        with pytest.raises(S.StoreBusyError) as busy:
            S.Store(str(path))
        assert "write lock" in str(busy.value)
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    assert sorted(p.name for p in tmp_path.iterdir() if "corrupt" in p.name) == []
    assert 0xD10187 in S.Store(str(path)).load().dtcs
    folder = tmp_path / "a-folder"
    folder.mkdir()
    with pytest.raises(ConfigError) as err:
        S.Store(str(folder))
    assert err.value.path == "diag.store" and folder.is_dir()


def test_status_bits_through_failure_confirmation_and_a_new_cycle() -> None:
    mem = D.DtcMemory([1], confirm_threshold=3)
    assert mem.records[1].status == D.TNCSLC | D.TNCTOC
    calls = []
    r = mem.report(1, True, lambda: calls.append(1) or b"snap")
    assert r is not None and r.status == D.TF | D.TFTOC | D.PDTC | D.TFSLC and r.occurrence == 1
    mem.report(1, True, lambda: b"x")
    r = mem.report(1, True, lambda: b"x")
    assert r is not None and r.status & D.CDTC and r.snapshot == b"snap" and calls == [1]
    assert mem.report(1, True, lambda: b"x") is None  # nothing changed: nothing to write
    r = mem.report(1, False, lambda: b"x")
    assert r is not None and not r.status & D.TF and r.status & D.CDTC
    mem.report(1, True, lambda: b"x")
    assert mem.records[1].occurrence == 2
    # next operation cycle: TF and TFTOC cleared, TNCTOC set, confirmed and pending kept (it failed)
    nxt = D.DtcMemory([1], 3, {1: mem.records[1]})
    assert nxt.records[1].status == D.PDTC | D.CDTC | D.TFSLC | D.TNCTOC
    nxt.report(1, False, lambda: b"x")
    # a cycle that passed clears pending, keeps confirmed
    third = D.DtcMemory([1], 3, {1: nxt.records[1]})
    assert third.records[1].status == D.CDTC | D.TFSLC | D.TNCTOC
    assert mem.matching(D.CDTC) and not D.DtcMemory([1]).matching(D.CDTC)
