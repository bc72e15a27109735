"""systemd notification: the real daemon process talks to a NOTIFY_SOCKET the test owns."""

from __future__ import annotations

import itertools
import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time
import uuid

import pytest

from affosmc.daemon.notify import Notifier

ROOT = pathlib.Path(__file__).resolve().parents[1]
WATCHDOG_USEC = 1_500_000  # µs; the daemon must ping at under half of it


def _listen(path: str) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(0.2)
    return sock


def _collect(sock: socket.socket, until: float, stop_on: str | None = None) -> list[tuple[float, str]]:
    got: list[tuple[float, str]] = []
    while time.monotonic() < until:
        try:
            data = sock.recv(4096)
        except TimeoutError:
            continue
        for line in data.decode().splitlines():
            got.append((time.monotonic(), line))
            if line == stop_on:
                return got
    return got


def test_notifier_abstract_socket_and_no_socket() -> None:
    name = f"affosmc-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    n = Notifier({"NOTIFY_SOCKET": "@" + name, "WATCHDOG_USEC": "3000000"})
    assert n.watchdog_interval_s == pytest.approx(1.0)
    n.ready()
    n.status("mode AFFOSMC,\nall ok")
    assert sock.recv(100) == b"READY=1"
    assert sock.recv(100) == b"STATUS=mode AFFOSMC, all ok"
    n.close()
    sock.close()
    off = Notifier({})
    assert not off.enabled and not off.notify("READY=1") and off.watchdog_interval_s == 0.0
    other = Notifier({"NOTIFY_SOCKET": "@x", "WATCHDOG_USEC": "100", "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_interval_s == 0.0


def _config(tmp_path: pathlib.Path, duration_s: float | None) -> pathlib.Path:
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text(
        "bus: {interface: virtual, channel: notify-test}\n"
        f"run: {{duration_s: {'null' if duration_s is None else duration_s}, stats_file: {tmp_path / 'stats.json'}}}\n"
        "logging: {stats_interval_s: 0.5}\n"
    )
    return cfg


def _start(tmp_path: pathlib.Path, cfg: pathlib.Path, sock_path: str) -> subprocess.Popen[str]:
    env = {**os.environ, "NOTIFY_SOCKET": sock_path, "WATCHDOG_USEC": str(WATCHDOG_USEC),
           "JOURNAL_STREAM": "8:1234"}
    return subprocess.Popen([sys.executable, "-m", "affosmc", "daemon", "--config", str(cfg)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.live  # watchdog pings timed against WATCHDOG_USEC
def test_daemon_ready_watchdog_status_stopping_and_sigterm(tmp_path: pathlib.Path) -> None:
    sock_path = str(tmp_path / "notify.sock")
    sock = _listen(sock_path)
    proc = _start(tmp_path, _config(tmp_path, None), sock_path)
    try:
        got = _collect(sock, time.monotonic() + 120.0, stop_on="READY=1")
        assert got and got[-1][1] == "READY=1", got
        got += _collect(sock, time.monotonic() + 2.5)
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=30)
        got += _collect(sock, time.monotonic() + 0.5, stop_on="STOPPING=1")
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    assert proc.returncode == 0, err
    lines = [line for _t, line in got]
    assert lines[-1] == "STOPPING=1"
    assert any(line.startswith("STATUS=mode INIT") for line in lines)  # no sensors on this bus
    pings = [t for t, line in got if line == "WATCHDOG=1"]
    assert len(pings) >= 3
    assert max(b - a for a, b in itertools.pairwise(pings)) < WATCHDOG_USEC / 2e6
    assert "final fail-safe command sent" in err and "SIGTERM: stopping" in err
    first = err.splitlines()[0]
    assert first.startswith(("<6>INFO ", "<4>WARNING ")) and not first[3:7].isdigit()  # journal: priority, no time
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["samples"] == 0 and stats["failsafe_commands"] > 0 and stats["commands_sent"] > 0


# Not live: no bound on the daemon's timing is asserted (its run ends by its own duration_s), so it
# runs in parallel with the other deterministic tests.
def test_duration_stops_with_exit_0(tmp_path: pathlib.Path) -> None:
    sock_path = str(tmp_path / "notify.sock")
    sock = _listen(sock_path)
    proc = _start(tmp_path, _config(tmp_path, 1.0), sock_path)
    try:
        _out, err = proc.communicate(timeout=120)
        lines = [line for _t, line in _collect(sock, time.monotonic() + 0.5, stop_on="STOPPING=1")]
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    assert proc.returncode == 0, err
    assert lines[0] == "READY=1" and lines[-1] == "STOPPING=1"
    assert "stats: mode" in err


def test_notify_retries_after_a_failure(tmp_path: pathlib.Path) -> None:
    from affosmc.daemon.notify import Notifier

    path = tmp_path / "notify.sock"
    n = Notifier({"NOTIFY_SOCKET": str(path)})
    assert not n.notify("WATCHDOG=1")  # nobody listening yet: a failure, not the end
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(path))
    try:
        assert n.notify("WATCHDOG=1")
        assert server.recv(64) == b"WATCHDOG=1"
    finally:
        server.close()
        n.close()
