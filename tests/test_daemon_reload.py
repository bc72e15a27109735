"""SIGHUP / systemctl reload: gains live from the next sample set, bad files keep the running config.

One real daemon process (virtual bus, no sensor traffic) covers the signal path, the
journal priority prefixes and the no-sensor warning at start; the core tests show the new
law is used from the next sample set on.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_daemon import drive, sensor_frames

from affosmc.daemon import reload as reload_module
from affosmc.daemon.loop import core_from_settings
from affosmc.daemon.reload import Reloader, changed_keys
from affosmc.daemon.settings import load_settings
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec

ROOT = Path(__file__).resolve().parents[1]
CMD = FrameCodec(registry.DAMPER_COMMAND)
START_TIMEOUT_S = 120.0  # s, numba may compile on a cold cache


def _write(path: Path, law: str = "affosmc", channel: str = "reload-test", **extra: object) -> None:
    cfg = {"bus": {"interface": "virtual", "channel": channel}, "controller": {"law": law},
           "logging": {"warn_interval_s": 1.0, "stats_interval_s": 600.0}, **extra}
    path.write_text(yaml.safe_dump(cfg))


def _wait_for(log: Path, text: str, proc: subprocess.Popen[bytes], timeout_s: float) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        out = log.read_text(errors="replace")
        if text in out:
            return out
        assert proc.poll() is None, out
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in the daemon's log:\n{log.read_text(errors='replace')}")


def test_core_runs_the_new_law_from_the_next_sample_set(tmp_path: Path) -> None:
    path = tmp_path / "d.yaml"
    _write(path, law="affosmc")
    settings = load_settings(path)
    ctl = core_from_settings(settings)
    drive(ctl, 60)
    _write(path, law="passive-hard")
    assert Reloader(str(path), settings).reload(ctl)
    out = [m for m in drive(ctl, 2, start=60) if m.arbitration_id == CMD.frame_id]
    values, _c, _ok = CMD.decode(bytes(out[0].data))
    assert int(values[CMD.index(registry.mode_signal(CMD.name))]) == int(registry.ControllerMode.PASSIVE_HARD)
    steps = [values[CMD.index(s)] for s in registry.corner_signals(registry.TARGET_STEP)]
    assert np.all(np.array(steps) == 8)


def test_bad_file_keeps_the_running_config(tmp_path: Path) -> None:
    path = tmp_path / "d.yaml"
    _write(path)
    settings = load_settings(path)
    ctl = core_from_settings(settings)
    before = ctl.params.copy()
    path.write_text(path.read_text() + "failsafe_step: 12\n")
    assert not Reloader(str(path), settings).reload(ctl)
    np.testing.assert_array_equal(ctl.params, before)
    assert ctl.process(0.0, sensor_frames(0)[0]) == []  # still runs


@pytest.mark.parametrize("tail", [b"# caf\xe9\n", b"failsafe_step: 1" + b"0" * 400 + b"\n",
                                  b"x: " + b"[" * 5000 + b"]" * 5000 + b"\n"])
def test_a_file_no_schema_check_foresees_keeps_the_running_config(tmp_path: Path, tail: bytes) -> None:
    """Not UTF-8, an integer beyond any range, nesting beyond the parser's depth: a reload refuses each."""
    path = tmp_path / "d.yaml"
    _write(path)
    settings = load_settings(path)
    ctl = core_from_settings(settings)
    before = ctl.params.copy()
    path.write_bytes(path.read_bytes() + tail)
    assert not Reloader(str(path), settings).reload(ctl)
    np.testing.assert_array_equal(ctl.params, before)
    assert ctl.process(0.0, sensor_frames(0)[0]) == []  # still runs


def test_an_unexpected_error_in_a_reload_keeps_the_running_config(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "d.yaml"
    _write(path)
    settings = load_settings(path)
    ctl = core_from_settings(settings)

    def broken(_: str) -> None:
        raise MemoryError("no room for the file")

    before, mode = ctl.params.copy(), ctl.mode
    monkeypatch.setattr(reload_module, "load_settings", broken)
    assert not Reloader(str(path), settings).reload(ctl)
    np.testing.assert_array_equal(ctl.params, before)
    assert ctl.mode == mode


def test_changed_keys_by_path() -> None:
    old = {"bus": {"channel": "a", "interface": "virtual"}, "controller": {"law": "osmc", "gains": {"mu": 1.0}}}
    new = {"bus": {"channel": "b", "interface": "virtual"}, "controller": {"law": "osmc", "gains": {"mu": 2.0}}}
    assert changed_keys(old, new) == ["bus.channel", "controller.gains.mu"]


def test_sighup_on_a_running_daemon(tmp_path: Path) -> None:
    path = tmp_path / "d.yaml"
    log = tmp_path / "daemon.log"
    _write(path)
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"} | {"JOURNAL_STREAM": "8:1"}
    with open(log, "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "affosmc", "daemon", "--config", str(path)], cwd=ROOT,
                                env=env, stdin=subprocess.DEVNULL, stdout=err, stderr=subprocess.STDOUT)
    try:
        _wait_for(log, "running law affosmc", proc, START_TIMEOUT_S)
        cfg = yaml.safe_load(path.read_text())
        cfg["controller"]["gains"] = {"mu": 50.0}
        path.write_text(yaml.safe_dump(cfg))
        proc.send_signal(signal.SIGHUP)
        _wait_for(log, "<6>INFO affosmc.daemon: reload: applied controller.gains.mu from the next sample set",
                  proc, 20)
        cfg["controller"]["gains"] = {"mu": -5.0}
        path.write_text(yaml.safe_dump(cfg))
        proc.send_signal(signal.SIGHUP)
        _wait_for(log, "<3>ERROR affosmc.daemon: reload: config error: controller.gains.mu: must be >= 0.0", proc, 20)
        cfg["controller"]["gains"] = {"mu": 50.0}
        cfg["bus"]["channel"] = "elsewhere"
        path.write_text(yaml.safe_dump(cfg))
        proc.send_signal(signal.SIGHUP)
        _wait_for(log, "<4>WARNING affosmc.daemon: reload: bus.channel changed: needs a restart", proc, 20)
        text = _wait_for(log, "<4>WARNING affosmc.daemon.loop: no valid sensor frames for", proc, 20)
        assert proc.poll() is None, text
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(20)
    text = log.read_text(errors="replace")
    assert code == 0, text
    assert "Traceback" not in text
    assert text.count("config error") == 1
