"""Exit statuses of every ``affosmc`` command (sysexits.h where one fits)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

EX_OK = 0
EX_FAIL = 1  # ran, and the result is a failure (a replay mismatch, a bench off the simulator)
EX_USAGE = 2  # bad invocation (argparse's own status)
EX_UNAVAILABLE = 69  # sysexits.h: the bus is not there or went away
EX_CONFIG = 78  # sysexits.h: configuration error (systemd: RestartPreventExitStatus=78)
EX_INTERRUPTED = 130  # the shell's 128 + SIGINT: stopped by Ctrl-C (sweep, tune: what finished is kept)


class PipeClosedAfterVerdictError(BrokenPipeError):
    """The reader of stdout went away while a command printed a result whose exit status it had."""

    def __init__(self, status: int) -> None:
        super().__init__(f"stdout closed; exit status {status}")
        self.status = status


@contextmanager
def printing_verdict(status: int) -> Iterator[None]:
    """Around the printing of a result whose exit status is ``status``: a closed pipe keeps that status."""
    try:
        yield
    except PipeClosedAfterVerdictError:
        raise
    except BrokenPipeError as exc:
        raise PipeClosedAfterVerdictError(status) from exc
