"""Run one command in the foreground and others, one after the other, at the lowest CPU priority beside it.

    python tools/run_beside.py --low NAME CMD [--low NAME CMD ...] NAME CMD

`make test` runs the live tier (real processes against real-time bounds) as the foreground
command, and the parallel tier and then the numerics without JIT (tests that hold however long
they wait for a core) as the ``--low`` commands: they take only the CPU time the live tier
leaves, SCHED_IDLE where the kernel allows it (``chrt --idle 0``) and nice 19, in a session of
their own whose autogroup gets nice 19 (:func:`own_autogroup_at_lowest`: their CPU time is not
charged to the foreground's scheduling group).

- Each command runs under ``/bin/sh -c`` in a process group of its own (a ``--low`` one in a
  session of its own). The foreground command
  writes to this terminal; the ``--low`` commands write to one log file (in ``$TMPDIR``), printed
  when both sides have finished. The ``--low`` commands run in order and stop at the first failure,
  as lines of a Makefile recipe do.
- SIGINT, SIGTERM or SIGHUP to this process (Ctrl-C in a terminal reaches it, not the commands'
  groups) is passed on as one SIGINT to each group, the way pytest stops cleanly; a group that
  is still there ``GRACE_S`` later is killed. A process still in a group ``LINGER_S`` after its
  command ended is killed and named (a leak of the command's).
- At the end one line per command: passed or failed (exit code), wall and CPU time (the command
  and the processes it waited for, ``os.wait4``); exit 0 when every command passed, else 1 (130
  after a signal), naming the commands that failed.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

GRACE_S = 30.0  # s from the passed-on SIGINT to SIGKILL of a group that is still running
LINGER_S = 10.0  # s a group's last processes (a resource tracker, a worker) may take to exit after the command
POLL_S = 0.1  # s between looks at the children (the commands run for tens of seconds)


def own_autogroup_at_lowest(pid: int) -> bool:
    """Give the session of ``pid`` (an autogroup of its own) nice 19; False without autogroups.

    With autogroup scheduling the kernel shares the CPUs between sessions first, and nice and
    SCHED_IDLE order the tasks inside one session only. The CPU time of a SCHED_IDLE task is
    charged to its session's group: in the foreground command's session it would use up that
    group's share, and the foreground's own tasks would wait behind other sessions' work when they
    wake. In a session of their own at nice 19, the low commands take only what every other
    session leaves.
    """
    try:
        Path(f"/proc/{pid}/autogroup").write_text("19")
    except OSError:
        return False
    return True


def autogroups_enabled() -> bool:
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return False


def low_priority_prefix() -> list[str]:
    """argv prefix for the lowest CPU priority: SCHED_IDLE (where chrt may set it) and nice 19."""
    nice = ["nice", "-n", "19"]
    chrt = shutil.which("chrt")
    if chrt is not None and subprocess.run([chrt, "--idle", "0", "true"], capture_output=True).returncode == 0:
        return [chrt, "--idle", "0", *nice]
    return nice


@dataclass
class Command:
    name: str
    line: str
    proc: subprocess.Popen[bytes] | None = None
    rc: int | None = None
    started_s: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    signalled_s: float | None = field(default=None)

    def start(self, prefix: list[str], out: int | None, own_session: bool = False) -> None:
        """Start the command in a process group of its own (``own_session``: a session of its own)."""
        self.started_s = time.monotonic()
        self.proc = subprocess.Popen([*prefix, "/bin/sh", "-c", self.line], stdout=out,
                                     stderr=subprocess.STDOUT if out is not None else None,
                                     stdin=subprocess.DEVNULL if out is not None else None,
                                     start_new_session=own_session, process_group=None if own_session else 0)

    def running(self) -> bool:
        return self.proc is not None and self.rc is None

    def reap(self, block: bool = False) -> bool:
        """True once the command has exited (its exit code, wall and CPU time then set)."""
        if not self.running():
            return self.proc is not None
        assert self.proc is not None
        pid, status, usage = os.wait4(self.proc.pid, 0 if block else os.WNOHANG)
        if pid == 0:
            return False
        self.rc = self.proc.returncode = os.waitstatus_to_exitcode(status)
        self.wall_s = time.monotonic() - self.started_s
        self.cpu_s = usage.ru_utime + usage.ru_stime
        return True

    def members(self) -> list[str]:
        """The living processes of the command's group (pid and command line), zombies left out."""
        if self.proc is None:
            return []
        found = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                stat = (entry / "stat").read_text()
                state, _ppid, pgrp = stat[stat.rindex(")") + 2:].split()[:3]
                if int(pgrp) == self.proc.pid and state != "Z":
                    cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
                    found.append(f"{entry.name} {cmd[:100]}")
            except (OSError, ValueError):
                continue
        return found

    def signal_group(self, sig: int) -> bool:
        """Send ``sig`` to the command's process group; False when the group is empty."""
        if self.proc is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, sig)
                return True
        return False

    def summary(self) -> str:
        if self.proc is None:
            return f"{self.name}: not run"
        if self.rc is not None and self.rc < 0:
            verdict = f"FAILED (exit {self.rc}: {signal.Signals(-self.rc).name})"
        else:
            verdict = "passed" if self.rc == 0 else f"FAILED (exit {self.rc})"
        return f"{self.name}: {verdict}, wall {self.wall_s:.1f} s, CPU {self.cpu_s:.1f} s"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--low", nargs=2, action="append", default=[], metavar=("NAME", "CMD"),
                    help="a command run at the lowest priority beside the foreground one (in order)")
    ap.add_argument("name", help="name of the foreground command")
    ap.add_argument("line", help="the foreground command (a /bin/sh command line)")
    args = ap.parse_args(argv)
    front = Command(args.name, args.line)
    lows = [Command(name, line) for name, line in args.low]
    prefix = low_priority_prefix()
    received: list[int] = []

    def on_signal(sig: int, _frame: FrameType | None) -> None:
        received.append(sig)

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, on_signal)  # also when started with SIGINT ignored (a background job)

    log_fd, log_name = tempfile.mkstemp(prefix="affosmc-low-", suffix=".log")
    log = Path(log_name)
    names = ", ".join(c.name for c in lows)
    shown = " ".join([Path(prefix[0]).name, *prefix[1:]])
    shown += ", in a session of their own" + (" at autogroup nice 19" if autogroups_enabled() else "")
    print(f"{names} at the lowest priority ({shown}) beside {front.name}; "
          f"their output goes to {log}, printed after {front.name}'s", flush=True)
    left: list[str] = []
    waiting_said = False
    stopping_at: float | None = None
    try:
        front.start([], None)
        pending = list(lows)
        current: Command | None = None
        while True:
            if current is None or current.reap():
                if current is not None and current.rc != 0:
                    pending.clear()  # stop at the first failure, like make
                current = pending.pop(0) if pending and not received else None
                if current is not None:
                    os.write(log_fd, f"== {current.name}: {current.line}\n".encode())
                    current.start(prefix, log_fd, own_session=True)
                    assert current.proc is not None
                    own_autogroup_at_lowest(current.proc.pid)
            front.reap()
            if received and stopping_at is None:
                stopping_at = time.monotonic()
                pending.clear()
                for c in (front, current):
                    if c is not None and c.running():
                        c.signal_group(signal.SIGINT)
            if stopping_at is not None and time.monotonic() - stopping_at > GRACE_S:
                for c in (front, current):
                    if c is not None and c.running():
                        c.signal_group(signal.SIGKILL)
            if not front.running() and current is None:
                break
            if not front.running() and not waiting_said:
                print(f"{front.name} done; waiting for {current.name if current else names} ...", flush=True)
                waiting_said = True
            time.sleep(POLL_S)
    finally:
        for c in (front, *lows):  # nothing of a command's group outlives this script
            if c.running():
                c.signal_group(signal.SIGKILL)
                c.reap(block=True)
        deadline = time.monotonic() + LINGER_S
        for c in (front, *lows):
            while (procs := c.members()) and time.monotonic() < deadline:
                time.sleep(POLL_S)
            if procs:
                c.signal_group(signal.SIGKILL)
                left.append(f"{c.name}: {'; '.join(procs)}")
        os.close(log_fd)
    sys.stdout.flush()
    print(f"======== output of {names} (run beside {front.name}) ========", flush=True)
    with log.open("rb") as f:
        shutil.copyfileobj(f, sys.stdout.buffer)
    sys.stdout.buffer.flush()
    log.unlink()
    print("======== " + "; ".join(c.summary() for c in (front, *lows)), flush=True)
    if left:
        print(f"processes still running {LINGER_S:g} s after their command ended, killed: {' | '.join(left)}",
              flush=True)
    failed = [c for c in (front, *lows) if c.proc is not None and c.rc != 0]
    not_run = [c for c in lows if c.proc is None]
    if received:
        print(f"stopped by signal {signal.Signals(received[0]).name}", flush=True)
        return 130
    if failed:
        print("FAILED: " + ", ".join(c.name for c in failed)
              + (f" (not run after it: {', '.join(c.name for c in not_run)})" if not_run else ""), flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
