"""E2E state machine of one supervised stream, in the manner of AUTOSAR's E2E SM.

AUTOSAR (E2E library, ``E2E_SMCheck``) separates what is sporadic from what persists: the
per-frame check (CRC, counter, DLC) gives one result per received frame, and a state
machine over a sliding window of the last ``window`` results decides whether the data of
the stream may be used:

    NODATA --first result--> INIT --ok >= min_ok and errors <= max_errors_invalid--> VALID
    INIT   --errors > max_errors_valid--> INVALID
    VALID  --errors > max_errors_valid--> INVALID
    INVALID --ok >= min_ok and errors <= max_errors_invalid--> VALID
    any    --reset() (timeout)--> NODATA (window cleared)

``errors`` and ``ok`` are counts over the window. ``max_errors_valid`` is the tolerance of a
VALID stream (sporadic errors keep it VALID); ``max_errors_invalid`` (≤ ``max_errors_valid``)
is what a stream may still hold to become VALID again, so that a stream hovering at the limit
does not flicker. With ``window = min_ok`` and both maxima 0 the machine is the strict rule
"any error invalidates, ``min_ok`` good results in a row recover".

Pure and allocation-free after construction: a ring of results and two counts.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass

LOG = logging.getLogger(__name__)


class E2EState(enum.IntEnum):
    """State of one stream; only VALID data is used."""

    NODATA = 0  # nothing received since start or the last reset (timeout)
    INIT = 1  # receiving, not yet enough good results
    VALID = 2
    INVALID = 3


@dataclass(frozen=True)
class WindowConfig:
    """Window size and thresholds (the ``supervision`` settings ``e2e_*``)."""

    window: int = 32  # results in the sliding window
    min_ok: int = 25  # OK results in the window to become VALID
    max_errors_valid: int = 14  # errors in the window a VALID stream tolerates
    max_errors_invalid: int = 7  # errors in the window at most to become VALID again

    def problem(self) -> tuple[str, str] | None:
        """(settings key, why) when the numbers cannot work together, else None."""
        if not 1 <= self.min_ok <= self.window:
            return "recover_good_samples", f"{self.min_ok} must be in 1..e2e_window ({self.window})"
        if self.max_errors_valid >= self.window:
            return "e2e_max_errors_valid", f"{self.max_errors_valid} must be below e2e_window ({self.window})"
        if self.max_errors_invalid > self.max_errors_valid:
            return ("e2e_max_errors_invalid",
                    f"{self.max_errors_invalid} must not exceed e2e_max_errors_valid ({self.max_errors_valid})")
        return None


STRICT = WindowConfig(window=25, min_ok=25, max_errors_valid=0, max_errors_invalid=0)  # the rule before the SM


_NODATA, _INIT, _VALID, _INVALID = E2EState.NODATA, E2EState.INIT, E2EState.VALID, E2EState.INVALID


class E2EStateMachine:
    """The state of one stream from its check results (see the module doc)."""

    __slots__ = ("_max_invalid", "_max_valid", "_min_ok", "_n", "_pos", "_ring", "_window", "config",
                 "entered_invalid", "errors", "ok", "state")

    def __init__(self, config: WindowConfig | None = None) -> None:
        self.config = config or WindowConfig()
        c = self.config  # frozen: its numbers kept as plain attributes for the per-frame path
        self._window, self._min_ok = c.window, c.min_ok
        self._max_valid, self._max_invalid = c.max_errors_valid, c.max_errors_invalid
        self._ring = bytearray(self.config.window)  # 1 = error, 0 = ok
        self.entered_invalid = 0  # transitions into INVALID (stats)
        self.reset()

    def reset(self) -> None:
        """Back to NODATA with an empty window (a timeout: nothing known any more)."""
        self.state = _NODATA
        self.ok = 0
        self.errors = 0
        self._pos = 0
        self._n = 0

    @property
    def valid(self) -> bool:
        return self.state == _VALID

    def snapshot(self) -> tuple[E2EState, int, int, int, int, bytes]:
        """The machine's state and window, for :meth:`restore` (a timeout that may be withdrawn)."""
        return (self.state, self.ok, self.errors, self._pos, self._n, bytes(self._ring))

    def restore(self, snap: tuple[E2EState, int, int, int, int, bytes]) -> None:
        """Back to a :meth:`snapshot` (its transitions into INVALID stay counted)."""
        self.state, self.ok, self.errors, self._pos, self._n, ring = snap
        self._ring[:] = ring

    def add(self, ok: bool) -> E2EState:
        """Enter one check result; the new state."""
        ring = self._ring
        pos = self._pos
        if self._n == self._window:  # the oldest result leaves the window
            if ring[pos]:
                self.errors -= 1
            else:
                self.ok -= 1
        else:
            self._n += 1
        if ok:
            ring[pos] = 0
            self.ok += 1
        else:
            ring[pos] = 1
            self.errors += 1
        pos += 1
        self._pos = 0 if pos == self._window else pos
        self._transition()
        return self.state

    def _transition(self) -> None:
        before = state = self.state
        if state == _NODATA:
            state = _INIT
        if state == _VALID:
            if self.errors > self._max_valid:
                state = _INVALID
        elif state == _INIT and self.errors > self._max_valid:
            state = _INVALID
        elif self.ok >= self._min_ok and self.errors <= self._max_invalid:  # recovered
            state = _VALID
        if state == _INVALID and before != _INVALID:
            self.entered_invalid += 1
        self.state = state
