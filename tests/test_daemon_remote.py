"""Two real processes over python-can-remote's loopback hub: the daemon and this test.

Also the bus errors: no hub at start and the hub going away later both end the daemon with
one clear line and exit 69 (EX_UNAVAILABLE), never 78.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest

can = pytest.importorskip("can")
pytest.importorskip("can_remote")

from affosmc.base.exits import EX_UNAVAILABLE  # noqa: E402
from affosmc.base.laws import DEFAULT_LAW, law_mode  # noqa: E402
from affosmc.dbc import registry  # noqa: E402
from affosmc.dbc.codec import FrameCodec  # noqa: E402
from affosmc.dbc.registry import COUNTER_MODULO  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
ACC = FrameCodec(registry.SENSOR_ACCEL)
STR = FrameCodec(registry.SENSOR_STROKE)
CMD = FrameCodec(registry.DAMPER_COMMAND)
FAILSAFE_STEP = 7


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def hub() -> Iterator[tuple[subprocess.Popen[bytes], str]]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "can_remote", "--interface=virtual", "--channel=0",
                             "-H", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.05)
        else:
            pytest.fail("python-can-remote hub did not start")
        yield proc, f"ws://127.0.0.1:{port}/"
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)


def start_daemon(tmp_path: pathlib.Path, url: str, reconnect_s: float | None = None) -> subprocess.Popen[str]:
    cfg = tmp_path / "daemon.yaml"
    reconnect = "" if reconnect_s is None else f", reconnect_s: {reconnect_s}"
    cfg.write_text(f"bus: {{interface: remote, channel: '{url}'{reconnect}}}\nfailsafe_step: {FAILSAFE_STEP}\n"
                   "supervision: {sensor_timeout_periods: 50, recover_good_samples: 5}\n")
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
    return subprocess.Popen([sys.executable, "-m", "affosmc", "daemon", "--config", str(cfg)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_command(bus: can.BusABC, proc: subprocess.Popen[str], timeout_s: float = 120.0) -> can.Message:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        msg = bus.recv(0.2)
        if msg is not None and msg.arbitration_id == CMD.frame_id:
            return msg
    pytest.fail(f"no DamperCommand from the daemon (exit {proc.poll()})")


@pytest.mark.live  # the daemon process and the hub in real time
def test_two_processes_commands_and_sigterm_fail_safe(tmp_path: pathlib.Path) -> None:
    with hub() as (_server, url):
        proc = start_daemon(tmp_path, url)
        bus = can.Bus(interface="remote", channel=url)
        try:
            wait_for_command(bus, proc)
            got: list[can.Message] = []
            for n in range(100):
                bus.send(can.Message(arbitration_id=ACC.frame_id, data=ACC.encode([0.3] * 4, n % COUNTER_MODULO),
                                     is_extended_id=False))
                bus.send(can.Message(arbitration_id=STR.frame_id, data=STR.encode([0.002] * 4, n % COUNTER_MODULO),
                                     is_extended_id=False))
                time.sleep(0.002)
                while (m := bus.recv(0)) is not None:
                    got.append(m)
            time.sleep(0.3)
            proc.send_signal(signal.SIGTERM)
            _out, err = proc.communicate(timeout=30)
            while (m := bus.recv(0.3)) is not None:
                got.append(m)
        finally:
            if proc.poll() is None:
                proc.kill()
            bus.shutdown()
    assert proc.returncode == 0, err
    cmds = [CMD.decode(m.data) for m in got if m.arbitration_id == CMD.frame_id]
    assert all(ok for _v, _c, ok in cmds)
    modes = [int(v[0]) for v, _c, _ok in cmds]
    assert modes.count(law_mode(DEFAULT_LAW)) >= 30  # sensor-driven commands of the default law while fed
    final, _counter, _ok = cmds[-1]
    assert int(final[0]) == registry.ControllerMode.SHUTDOWN and np.all(final[1:] == FAILSAFE_STEP)


def test_bus_missing_at_start_exits_69(tmp_path: pathlib.Path) -> None:
    proc = start_daemon(tmp_path, f"ws://127.0.0.1:{free_port()}/")  # nothing listens there
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == EX_UNAVAILABLE != 78
    lines = err.strip().splitlines()
    assert lines[-1].startswith("affosmc: bus unavailable: cannot open remote bus")
    assert "Traceback" not in err


@pytest.mark.live  # the daemon process and the hub in real time
def test_bus_lost_while_running_exits_69(tmp_path: pathlib.Path) -> None:
    with hub() as (server, url):
        # reopened every 0.1 s for 0.5 s (the default 2 s only makes the test longer): exit 69 after
        proc = start_daemon(tmp_path, url, reconnect_s=0.5)
        bus = can.Bus(interface="remote", channel=url)
        try:
            wait_for_command(bus, proc)
            bus.shutdown()
            server.send_signal(signal.SIGINT)
            server.wait(10)
            _out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == EX_UNAVAILABLE, err
    assert "affosmc: bus unavailable:" in err and "Traceback" not in err
