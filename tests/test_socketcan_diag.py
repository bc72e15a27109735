"""SocketCAN tier of the diagnostics: the daemon loop with its diagnostic service on a real vcan0,
udsoncan's Client as the tester — over python-can, and over the kernel's ISO-TP socket
(``CAN_ISOTP``) when the guest kernel has it (skipped, saying so, when it does not)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import isotp
import pytest
from diag_rig import SECRET, Rig
from udsoncan.client import Client
from udsoncan.connections import IsoTPSocketConnection

from affosmc.daemon.diag.description import load
from affosmc.dbc import registry
from affosmc.firmware_model.params import GAIN_COLUMNS
from affosmc.tools.diag import tester

CHANNEL = "vcan0"
HAVE_VCAN = os.path.exists(f"/sys/class/net/{CHANNEL}")
pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(not HAVE_VCAN, reason=f"no {CHANNEL}: run via tools/vcan-vm.sh (make test-vcan)"),
]
BUS = {"interface": "socketcan", "channel": CHANNEL}
# Python in the guest runs 15-30x slower than on the host (software emulation). The daemon loop reads one
# frame a turn: at full speed, and still in 5x slow motion on a slow run, it fell behind the feeder's
# sensor frames (out of sequence, fail-safe), so a tester's ISO-TP frame waited behind them in the
# socket and reached the service after its 1 s ISO-TP timer (port errors 2, the request dropped, no
# answer within 30 s; the service's ISO-TP timers now judge a frame at its bus timestamp and stretch with
# the slow motion, docs/diagnostics.md). The rig runs in 20x slow motion there (every bound of the daemon
# with it), with the service's largest time budget per sample period (400 us is an ECU's), and the tester
# waits longer.
GUEST_TIME_SCALE = 20.0
GUEST_DIAG = {"budget_us": 2000.0, "security_delay_s": 0.25}  # the delay 5 s on the wall clock, as at 5x
GUEST_TIMEOUT_S = 30.0
DESC = load()


def kernel_isotp() -> bool:
    """True when the kernel offers CAN_ISOTP sockets (module can-isotp, Linux >= 5.10)."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_ISOTP)  # type: ignore[attr-defined]
    except (OSError, AttributeError):
        return False
    s.close()
    return True


def test_services_over_vcan0(tmp_path: Path) -> None:
    """``affosmc diag`` as a process of its own, as a tester is: in one process with the rig, under the
    guest's emulation, its ISO-TP thread sent a request's consecutive frame after the daemon's 1 s N_Cr."""
    gains = tmp_path / "gains.yaml"
    gains.write_text("mu: 150.0\n")
    with Rig(tmp_path, bus_config=BUS, diag=GUEST_DIAG, time_scale=GUEST_TIME_SCALE) as rig:
        rig.wait_valid(60)
        cli = [sys.executable, "-m", "affosmc", "diag", "--interface", "socketcan", "--channel", CHANNEL,
               "--timeout", str(GUEST_TIMEOUT_S), "--secret-file", str(tmp_path / "diag-secret"), "--json"]

        def diag(*args: str) -> Any:
            out = subprocess.run([*cli, *args], capture_output=True, text=True, timeout=600, check=False)
            assert out.returncode == 0, out.stderr
            return json.loads(out.stdout)

        assert diag("info")["vin"] == "WAUZZZ8V0JA000001"
        assert diag("write-gains", str(gains)) == {"active_version": 1}
        assert rig.thread.is_alive()  # the loop kept running
        assert rig.ctl.params[0, GAIN_COLUMNS["mu"]] == 150.0  # the new gain runs
        diag("dtc", "--clear")


@pytest.mark.skipif(not kernel_isotp(), reason="this kernel has no CAN_ISOTP sockets (module can-isotp)")
def test_kernel_isotp_socket_as_the_tester_transport(tmp_path: Path) -> None:
    ids = registry.diag_ids()
    with Rig(tmp_path, bus_config=BUS, diag=GUEST_DIAG, time_scale=GUEST_TIME_SCALE) as rig:
        rig.wait_valid(60)
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=ids.physical_request,
                                rxid=ids.physical_response)
        conn = IsoTPSocketConnection(CHANNEL, address)
        config = tester.client_config(DESC, SECRET, GUEST_TIMEOUT_S)
        with Client(conn, config=config) as c:
            did = DESC.did("vin").id
            assert c.read_data_by_identifier([did]).service_data.values[did]["vin"] == "WAUZZZ8V0JA000001"
            gains = DESC.did("calibration_gains").id
            assert len(c.read_data_by_identifier([gains]).service_data.values[gains]) == len(
                DESC.did("calibration_gains").fields)  # a multi-frame answer through the kernel's ISO-TP
