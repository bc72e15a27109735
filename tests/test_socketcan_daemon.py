"""The daemon's own bus on real vcan0: its kernel filters keep unwanted frames out of Python.

Runs in the socketcan tier (``make test-vcan`` boots a guest with vcan0); skipped elsewhere.
"""

from __future__ import annotations

import os
import select

import pytest

can = pytest.importorskip("can")

from affosmc.daemon.main import open_bus  # noqa: E402
from affosmc.daemon.supervision import Supervisor  # noqa: E402
from affosmc.dbc import registry  # noqa: E402

CHANNEL = "vcan0"
pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(not os.path.exists(f"/sys/class/net/{CHANNEL}"),
                       reason=f"no {CHANNEL} (/sys/class/net/{CHANNEL} absent): this kernel has no vcan; "
                              'run via tools/vcan-vm.sh run "$PWD" .venv/bin/python -m pytest -m socketcan'),
]
SILENCE_S = 0.3  # how long to wait to conclude that nothing is queued (vcan delivers in microseconds)


def test_daemon_bus_filters_in_the_kernel() -> None:
    wanted = Supervisor().frame_ids
    daemon_bus = open_bus({"interface": "socketcan", "channel": CHANNEL}, wanted)
    other = can.Bus(interface="socketcan", channel=CHANNEL)
    try:
        assert daemon_bus._is_filtered  # python-can: the filters are installed in the kernel
        accel_id = registry.spec(registry.SENSOR_ACCEL).frame_id
        unwanted = [0x555, 0x7E0, registry.spec(registry.DAMPER_COMMAND).frame_id]
        for arb_id in unwanted:
            other.send(can.Message(arbitration_id=arb_id, data=b"\x00" * 8, is_extended_id=False))
        other.send(can.Message(arbitration_id=accel_id, data=b"\x01" * 8, is_extended_id=True))  # 29-bit twin
        # nothing reached the daemon's socket: the kernel dropped every one of them
        readable, _, _ = select.select([daemon_bus.socket], [], [], SILENCE_S)
        assert not readable
        other.send(can.Message(arbitration_id=accel_id, data=b"\x02" * 8, is_extended_id=False))
        msg = daemon_bus.recv(5.0)
        assert msg is not None and msg.arbitration_id == accel_id and bytes(msg.data) == b"\x02" * 8
        assert daemon_bus.recv(SILENCE_S) is None
    finally:
        daemon_bus.shutdown()
        other.shutdown()
