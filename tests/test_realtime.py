"""affosmc.base.realtime: the one place both processes set scheduling, affinity, memory and gc."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
from pathlib import Path

import pytest

from affosmc.base import realtime


def test_nothing_asked_nothing_applied() -> None:
    assert realtime.apply() == []
    assert realtime.set_fifo(0) is False and realtime.set_affinity(None) is False


def test_a_refused_measure_is_one_warning_and_the_process_goes_on(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    def refuse(*_: object) -> None:
        raise PermissionError("Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    with caplog.at_level("WARNING"):
        applied = realtime.apply(sched_fifo_priority=10, cpu_affinity=[100000])
    assert applied == []
    assert [r.getMessage().split(" (")[0] for r in caplog.records] == [
        "realtime.sched_fifo_priority 10 refused", "realtime.cpu_affinity [100000] refused"]


def test_no_gc_pauses_inside_and_restores_after() -> None:
    assert gc.isenabled()
    with realtime.no_gc():
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
    with realtime.no_gc(enabled=False):
        assert gc.isenabled()


def _fifo_allowed() -> bool:
    with realtime.fifo_while(1) as applied:
        return applied


def test_fifo_while_is_real_time_inside_and_as_before_after() -> None:
    if not _fifo_allowed():
        pytest.skip("SCHED_FIFO is refused here (no root or CAP_SYS_NICE)")
    before = os.sched_getscheduler(0)
    with realtime.fifo_while(3) as applied:
        assert applied and os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 3
    assert os.sched_getscheduler(0) == before


def test_every_thread_of_a_process_and_the_threads_it_starts_later_become_real_time() -> None:
    """The bench's loopback hub: its connection threads, started after it was made real-time, relay."""
    if not _fifo_allowed():
        pytest.skip("SCHED_FIFO is refused here (no root or CAP_SYS_NICE)")
    code = ("import sys, threading, time\n"
            "sys.stdin.readline()\n"
            "threading.Thread(target=time.sleep, args=(5,), daemon=True).start()\n"
            "print('started', flush=True); time.sleep(5)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert realtime.set_process_fifo(proc.pid, 2)
        assert proc.stdin is not None and proc.stdout is not None
        proc.stdin.write("go\n")
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == "started"
        tids = [int(t.name) for t in Path(f"/proc/{proc.pid}/task").iterdir()]
        assert len(tids) >= 2
        assert all(os.sched_getscheduler(tid) == os.SCHED_FIFO for tid in tids)
    finally:
        proc.kill()
        proc.wait()


def test_a_refused_process_is_one_warning(monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    def refuse(*_: object) -> None:
        raise PermissionError("Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    with caplog.at_level("WARNING"):
        assert realtime.set_process_fifo(os.getpid(), 5) is False
    assert len(caplog.records) == 1 and "refused" in caplog.records[0].getMessage()
