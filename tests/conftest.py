"""Shared fixtures and hooks of the test suite (tiers: docs/testing.md).

- the ``live`` tier: every test using the ``hub`` fixture is marked ``live`` (besides the files
  and tests marked by hand), so `make test` runs it in a run of its own at normal priority, with
  the parallel run and then the numerics without JIT beside it at the lowest priority;
- under pytest-xdist (``-n``): the ``slow`` tests are handed out first, the tests of a module that
  share a module- or class-scoped fixture go to one worker (``--dist loadgroup``), and the numba
  kernels are compiled once, before the workers start, when the cache holds none for these sources;
- SIGINT is delivered normally to the tests' child processes, however pytest was started;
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
import signal
import time
import weakref
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from live_helpers import HUB_FIFO_PRIORITY, SLOW_MOTION, compile_kernels, set_fifo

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


# A process started in the background by a non-interactive shell (CI scripts, `cmd &`) inherits
# SIGINT ignored, and so would every child a test starts: python-can-remote's hub would then
# never stop on the SIGINT of test_daemon_remote's "hub goes away". A handled signal is reset to
# its default in a child at exec, so the tests' processes see SIGINT as from a terminal.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_configure(config: pytest.Config) -> None:
    if getattr(config.option, "numprocesses", None) and not hasattr(config, "workerinput"):
        compile_kernels()  # before the workers start: they load the kernels from the cache


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """The slow motion each live test picked, with the margins it measured (docs/testing.md)."""
    for pick in SLOW_MOTION:
        worst = "" if pick.gap_s is None or pick.wait_s is None else (
            f"; in the run: longest gap {1e3 * pick.gap_s:.1f} ms, longest wait {1e3 * pick.wait_s:.1f} ms")
        terminalreporter.write_line(
            f"slow motion {pick.time_scale:g}x: {pick.test} (stall {1e3 * pick.stall_s:.2f} ms against a bound of "
            f"{1e3 * pick.bound_s:g} ms, CPU share {pick.cpu_share:.2f}, other real-time processes {pick.foreign}"
            f"{worst})")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    xdist = config.pluginmanager.hasplugin("xdist")
    if hasattr(config, "workerinput"):  # an xdist worker: its collection is the order of the work
        # the slow tests first, the short ones then fill the workers' ends: no worker starts a
        # long test while the other has run out of work (a stable sort: the same on every worker;
        # make test keeps it with --no-loadscope-reorder)
        items.sort(key=lambda item: item.get_closest_marker("slow") is None)
    for item in items:
        if "hub" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.live)  # two processes over the loopback hub: real time
        if not xdist:
            continue
        defs = getattr(item, "_fixtureinfo", None)
        shared = defs is not None and any(
            fd.scope in ("module", "class") and fd.baseid.endswith(".py")
            for fds in defs.name2fixturedefs.values() for fd in fds)
        if shared:  # one worker computes the module's shared fixture once
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))


def _open_buses() -> set[int]:
    return {id(bus) for bus in list(_BUSES) if not getattr(bus, "_is_shutdown", False)}


def _child_pids() -> list[str]:
    """PIDs whose parent is this process: the kernel's list per thread (``/proc/self/task/*/children``),
    read in microseconds, or where the kernel has none of those files a scan of every ``/proc/PID``
    (~2 ms on a busy machine, twice per test)."""
    tasks = list(Path("/proc/self/task").iterdir())
    try:
        return [pid for task in tasks for pid in (task / "children").read_text().split()]
    except FileNotFoundError:
        pass
    me = str(os.getpid())
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if stat[stat.rindex(")") + 2:].split()[1:2] == [me]:
                pids.append(entry.name)
    return pids


def _children() -> dict[int, str]:
    """Living (not zombie) child processes of this process: pid -> command line."""
    out: dict[int, str] = {}
    for pid in _child_pids():
        entry = Path("/proc") / pid
        try:
            stat = (entry / "stat").read_text()
            if stat[stat.rindex(")") + 2:].split()[0] != "Z":
                out[int(pid)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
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
