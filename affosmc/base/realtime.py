"""Real-time settings of a process: SCHED_FIFO, CPU affinity, locked memory, no garbage collector.

The one place both processes set them (``realtime`` section of the daemon's and the emulator's
configuration). A refused measure is one warning line and the process goes on without it: a
bench on a laptop still runs, slower to react.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import logging
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

LOG = logging.getLogger(__name__)

MCL_CURRENT, MCL_FUTURE = 1, 2  # mlockall flags (Linux)


def set_fifo(priority: int) -> bool:
    """SCHED_FIFO at ``priority`` for the calling thread (0: leave it); False, with a warning, when refused."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        LOG.warning("realtime.sched_fifo_priority %d refused (%s): running SCHED_OTHER", priority, exc)
        return False
    return True


def set_process_fifo(pid: int, priority: int) -> bool:
    """SCHED_FIFO at ``priority`` for every thread of process ``pid`` (threads it starts later inherit
    it); False, with a warning, when refused. Every thread: a relay's connection threads do its work."""
    try:
        tids = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
    except OSError:
        tids = [pid]
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:
            continue  # a thread that ended meanwhile
        except (OSError, AttributeError) as exc:
            LOG.warning("SCHED_FIFO %d for process %d refused (%s): it runs SCHED_OTHER", priority, pid, exc)
            return False
    return True


@contextlib.contextmanager
def fifo_while(priority: int) -> Iterator[bool]:
    """SCHED_FIFO at ``priority`` for the calling thread, and the threads it starts, inside; as it was
    afterwards. Yields whether it was applied (refused: one warning, the block runs SCHED_OTHER)."""
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    applied = set_fifo(priority)
    try:
        yield applied
    finally:
        if applied:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, *before)


@contextlib.contextmanager
def ordinary_while() -> Iterator[None]:
    """Normal scheduling (SCHED_OTHER) for the calling thread inside, as it was afterwards.

    For starting a process from a real-time thread: a child inherits its parent thread's policy,
    and a real-time start-up (imports, kernels loaded or compiled) holds a core from everything else.
    """
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    changed = before[0] != os.SCHED_OTHER
    if changed:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    try:
        yield
    finally:
        if changed:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, *before)


def realtime_processes(exclude: Iterable[int] = (), proc: Path = Path("/proc")) -> dict[int, str]:
    """User processes whose main thread is SCHED_FIFO or SCHED_RR, but ``exclude``: pid -> "name (FIFO n)".

    What else competes for the real-time share of the CPUs (another bench, another test's daemon);
    kernel threads (no command line) are left out. Empty where ``/proc`` is not there.
    """
    skip = set(exclude)
    found: dict[int, str] = {}
    try:
        entries = [e for e in proc.iterdir() if e.name.isdigit() and int(e.name) not in skip]
    except OSError:
        return found
    for entry in entries:
        try:
            stat = (entry / "stat").read_text()
            fields = stat.rsplit(")", 1)[1].split()
            policy, priority = int(fields[38]), int(fields[37])  # stat fields 41 and 40
            if policy not in (os.SCHED_FIFO, os.SCHED_RR):
                continue
            args = (entry / "cmdline").read_bytes().split(b"\0")
        except (OSError, IndexError, ValueError):
            continue
        if not args or not args[0]:
            continue  # a kernel thread
        words = [a.decode(errors="replace") for a in args if a]
        name = " ".join(words[1:4] if len(words) > 1 and "python" in words[0] else words[:3])
        found[int(entry.name)] = f"{name} ({'FIFO' if policy == os.SCHED_FIFO else 'RR'} {priority})"
    return found


def set_affinity(cpus: Iterable[int] | None) -> bool:
    """Run on ``cpus`` only (None or empty: leave it); False, with a warning, when refused."""
    wanted = sorted(set(cpus or ()))
    if not wanted:
        return False
    try:
        os.sched_setaffinity(0, wanted)
    except (OSError, ValueError, AttributeError) as exc:
        LOG.warning("realtime.cpu_affinity %s refused (%s): running on all CPUs", wanted, exc)
        return False
    return True


def lock_memory() -> bool:
    """mlockall(current and future pages); False, with a warning, when refused."""
    libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        LOG.warning("realtime.lock_memory refused (%s): memory may be paged", os.strerror(ctypes.get_errno()))
        return False
    return True


def apply(sched_fifo_priority: int = 0, cpu_affinity: Iterable[int] | None = None,
          lock: bool = False) -> list[str]:
    """The configured measures; what was applied, one entry each (for the start-up log line)."""
    applied: list[str] = []
    if set_fifo(int(sched_fifo_priority or 0)):
        applied.append(f"SCHED_FIFO {int(sched_fifo_priority)}")
    if set_affinity(cpu_affinity):
        applied.append(f"CPUs {sorted(set(cpu_affinity or ()))}")
    if lock and lock_memory():
        applied.append("memory locked")
    return applied


def freeze_heap() -> None:
    """Collect once, then move every object to the permanent generation (no later scans of them)."""
    gc.collect()
    gc.freeze()


@contextlib.contextmanager
def no_gc(enabled: bool = True) -> Iterator[None]:
    """No collector pauses inside (the heap frozen first); as it was afterwards. ``enabled=False``: no-op."""
    if not enabled:
        yield
        return
    was_enabled = gc.isenabled()
    freeze_heap()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
        gc.unfreeze()
