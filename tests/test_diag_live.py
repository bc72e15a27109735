"""Diagnostics between real processes over the loopback hub: the daemon process answers the
tester (udsoncan's Client in this process); a fault injected by the emulator (``--fault``)
shows up as a confirmed DTC with its snapshot; a calibration written by the tester is applied
and kept across a daemon restart."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import can
import live_helpers as H
import pytest
import yaml
from diag_rig import SECRET, write_secret

from affosmc.daemon.diag.description import load
from affosmc.daemon.diag.dtc import CDTC
from affosmc.dbc import registry
from affosmc.tools.diag import tester
from affosmc.tools.transport import Transport, start_remote_server

pytestmark = [pytest.mark.slow, pytest.mark.live]
DESC = load()


@pytest.fixture(scope="module")
def hub() -> Iterator[Transport]:
    with start_remote_server() as tr:
        yield tr


def _daemon(hub: Transport, tmp_path: Path) -> subprocess.Popen[bytes]:
    config = H.daemon_config(hub.bus_config, tmp_path, supervision={"sensor_timeout_periods": 10})
    config["diag"] = {"store": str(tmp_path / "diag.sqlite"), "secret_file": write_secret(tmp_path / "secret"),
                      "vin": "WAUZZZ8V0JA000042"}
    return H.spawn("daemon", config, tmp_path, "daemon")


def _emulator(hub: Transport, tmp_path: Path, fault: str) -> subprocess.Popen[bytes]:
    path = tmp_path / "emu.yaml"
    path.write_text(yaml.safe_dump(H.emulator_config(hub.bus_config, tmp_path, "emu", 3.0)))
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
    with open(tmp_path / "emu.log", "wb") as err:
        return subprocess.Popen([sys.executable, "-m", "affosmc", "emulator", "--config", str(path), "--fault", fault],
                                cwd=H.ROOT, env=env, stdout=err, stderr=subprocess.STDOUT)


def test_emulator_fault_becomes_a_confirmed_dtc_and_the_tester_calibrates(hub: Transport, tmp_path: Path) -> None:
    cap = H.Capture(hub.bus_config)
    daemon = _daemon(hub, tmp_path)
    try:
        cap.wait(H.seen(registry.DAMPER_COMMAND), H.START_TIMEOUT_S, "the daemon's first command", [daemon])
        emu = _emulator(hub, tmp_path, "drop:message=SensorAccel,start_s=2.0,duration_s=0.4")
        bus = can_bus(hub)
        try:
            with tester.open_client(bus, SECRET) as c:
                # the emulator runs: forget what the start (no sensors yet) left, before the drop
                truth = registry.spec(registry.EMU_TRUTH).frame_id
                cap.wait(lambda m: any(f.arbitration_id == truth for f in m), H.START_TIMEOUT_S,
                         "the emulator's first frame", [daemon])
                c.clear_dtc(0xFFFFFF)
                assert emu.wait(H.START_TIMEOUT_S) == 0, H.read_log(tmp_path, "emu")
                info = tester.info(c)
                assert info["vin"] == "WAUZZZ8V0JA000042"
                rows = {r["name"]: r for r in tester.dtcs(c, CDTC)}
                assert "sensor_accel_lost" in rows, rows
                snap = rows["sensor_accel_lost"]["snapshot"]
                assert snap["DD02"]["speed_kmh"] == pytest.approx(20.0, abs=0.5)  # the emulator's speed
                assert snap["DD01"]["law"] == int(registry.ControllerMode.AFFOSMC)
                version = tester.write_gains(c, {"mu": 140.0})
                assert version == 1
            # the CLI over the same hub, as a separate process
            cli = [sys.executable, "-m", "affosmc", "diag", "--interface", "remote", "--channel",
                   hub.bus_config["channel"], "--json"]
            out = subprocess.run([*cli, "info"], capture_output=True, text=True, timeout=60, cwd=H.ROOT)
            assert out.returncode == 0, out.stderr
            assert '"vin": "WAUZZZ8V0JA000042"' in out.stdout
            out = subprocess.run([*cli, "write-gains", "/dev/null"], capture_output=True, text=True, timeout=60,
                                 cwd=H.ROOT)
            assert out.returncode == 2  # not a mapping: a usage error, nothing written
            with tester.open_client(bus, SECRET) as c:
                gains_did = DESC.did("calibration_gains").id
                assert c.read_data_by_identifier([gains_did]).service_data.values[gains_did]["mu"] == 140.0
        finally:
            bus.shutdown()
    finally:
        code = H.terminate(daemon)
        cap.close(tmp_path / "run.log")
    log = H.read_log(tmp_path, "daemon")
    assert code == 0 and "Traceback" not in log, log
    # a new daemon process on the same store: the DTC and the calibration are still there
    daemon = _daemon(hub, tmp_path)
    bus = can_bus(hub)
    try:
        cap = H.Capture(hub.bus_config)
        cap.wait(H.seen(registry.DAMPER_COMMAND), H.START_TIMEOUT_S, "the restarted daemon's command", [daemon])
        cap.close(tmp_path / "run2.log")
        with tester.open_client(bus, SECRET) as c:
            version_did = DESC.did("calibration_version").id
            assert c.read_data_by_identifier([version_did]).service_data.values[version_did]["active_version"] == 1
            assert "sensor_accel_lost" in {r["name"] for r in tester.dtcs(c, CDTC)}
    finally:
        bus.shutdown()
        assert H.terminate(daemon) == 0, H.read_log(tmp_path, "daemon")


def can_bus(hub: Transport) -> can.BusABC:
    return can.Bus(**hub.bus_config)
