"""Shared fixtures of the test suite (tiers: docs/testing.md).

- ``warm_step``: the compiled firmware step and the offline closed loop, compiled once per session;
- ``codecs``: a FrameCodec for every E2E-protected DBC message;
- ``free_port``: a loopback TCP port nobody listens on;
- ``hub``: python-can-remote's loopback hub, one per test module;
- autouse: a test that leaves a python-can bus or a child process open fails (as python-can's
  own suite does for its buses).
"""

from __future__ import annotations

import multiprocessing.resource_tracker
import os
import time
import weakref
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from live_helpers import HUB_FIFO_PRIORITY, set_fifo

from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.codec import codecs as all_codecs
from affosmc.emulator.scenario import Scenario
from affosmc.tools import transport
from affosmc.tools.sim import simulate

_BUSES: weakref.WeakSet[can.BusABC] = weakref.WeakSet()
_bus_init = can.BusABC.__init__


def _tracking_init(self: can.BusABC, *args: object, **kwargs: object) -> None:
    _BUSES.add(self)
    _bus_init(self, *args, **kwargs)  # type: ignore[arg-type]


can.BusABC.__init__ = _tracking_init  # type: ignore[method-assign]

# multiprocessing's resource tracker is a helper process that lives as long as the process that
# first needs it (Dask's LocalCluster, optuna's workers): started here, before any test, it is part
# of every test's baseline instead of a "leak" of whichever test happens to run first.
multiprocessing.resource_tracker.ensure_running()


def _open_buses() -> set[int]:
    return {id(bus) for bus in list(_BUSES) if not getattr(bus, "_is_shutdown", False)}


def _children() -> dict[int, str]:
    """Living (not zombie) child processes of this process: pid -> command line."""
    me = str(os.getpid())
    out: dict[int, str] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()
            if fields[1] == me and fields[0] != "Z":
                out[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError, IndexError):
            continue
    return out


@pytest.fixture(autouse=True)
def _nothing_left_open() -> Iterator[None]:
    """Fail a test that leaves a bus or a child process open (broader fixtures' ones excepted)."""
    buses, children = _open_buses(), _children()
    yield
    left = [bus for bus in list(_BUSES) if id(bus) in _open_buses() - buses]
    for bus in left:
        bus.shutdown()  # one leak must not fail the tests after it
    deadline = time.monotonic() + 2.0  # a child that was just signalled may take a moment
    while (procs := {p: c for p, c in _children().items() if p not in children}) and time.monotonic() < deadline:
        time.sleep(0.05)
    for pid in procs:
        os.kill(pid, 9)
    assert not left, f"test left {len(left)} python-can bus(es) open: {', '.join(map(repr, left))}"
    assert not procs, f"test left child processes running: {procs}"


@pytest.fixture(scope="session")
def warm_step() -> None:
    """Compile (or load from the numba cache) the controller step and the closed loop once."""
    simulate("affosmc", 20.0, Scenario(duration_s=0.1, settle_s=0.0))


@pytest.fixture(scope="session")
def codecs() -> dict[str, FrameCodec]:
    return all_codecs()


@pytest.fixture
def free_port() -> int:
    return transport.free_port()


@pytest.fixture(scope="module")
def hub() -> Iterator[transport.Transport]:
    """python-can-remote's loopback hub on a free port, SCHED_FIFO where allowed (it relays every frame)."""
    with transport.start_remote_server() as tr:
        assert tr.server is not None
        set_fifo(tr.server.pid, HUB_FIFO_PRIORITY)
        yield tr
