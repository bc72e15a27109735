"""The daemon loop through a link bounce on real vcan0: ``ip link set vcan0 down`` / ``up`` while it runs.

A link back within ``bus.reconnect_s`` is reopened without a restart and commands resume; a link
down for longer ends the loop with BusUnavailableError (exit 69). Socketcan tier (``make
test-vcan`` runs it in the guest, which is slow software emulation: the feeder sends one sample
set every 10 ms and the sensor timeout is long). Needs root for ``ip link`` (the guest is).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import threading
import time
from typing import Any

import pytest

can = pytest.importorskip("can")

from affosmc.daemon.loop import BusUnavailableError, RunOptions, Stats, Stop, core_from_settings, run  # noqa: E402
from affosmc.daemon.main import open_bus  # noqa: E402
from affosmc.daemon.settings import parse_settings  # noqa: E402
from affosmc.dbc import registry  # noqa: E402
from affosmc.dbc.codec import FrameCodec  # noqa: E402

CHANNEL = "vcan0"
pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(not os.path.exists(f"/sys/class/net/{CHANNEL}") or os.geteuid() != 0,
                       reason=f"no {CHANNEL} or not root: run via tools/vcan-vm.sh (make test-vcan)"),
]
RECONNECT_S = 3.0
ACC, STR, CMD = (FrameCodec(n) for n in (registry.SENSOR_ACCEL, registry.SENSOR_STROKE, registry.DAMPER_COMMAND))


def ip_link(state: str) -> None:
    subprocess.run(["ip", "link", "set", CHANNEL, state], check=True)


class Feeder(threading.Thread):
    """Sends a sample set every 10 ms and keeps the DamperCommands it sees (send errors while down ignored)."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.bus = can.Bus(interface="socketcan", channel=CHANNEL)
        self.stop = False
        self.commands: list[float] = []

    def run(self) -> None:
        n = 0
        while not self.stop:
            for codec, v in ((ACC, 0.2), (STR, 0.01)):
                with contextlib.suppress(Exception):  # the link is down: this process's sends fail too
                    self.bus.send(can.Message(arbitration_id=codec.frame_id, data=codec.encode([v] * 4, n),
                                              is_extended_id=False))
            n += 1
            deadline = time.monotonic() + 0.01
            while time.monotonic() < deadline:
                try:
                    msg = self.bus.recv(max(deadline - time.monotonic(), 0.0))
                except Exception:
                    time.sleep(0.001)
                    continue
                if msg is not None and msg.arbitration_id == CMD.frame_id:
                    self.commands.append(time.monotonic())

    def commands_after(self, t: float) -> int:
        return sum(1 for c in self.commands if c > t)


def wait_for(pred: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def test_link_bounce_is_reopened_and_a_long_loss_is_unavailable() -> None:
    bus_cfg = {"interface": "socketcan", "channel": CHANNEL, "reconnect_s": RECONNECT_S}
    settings = parse_settings({"bus": bus_cfg, "supervision": {"sensor_timeout_periods": 100,
                                                               "recover_good_samples": 3}})
    ctl = core_from_settings(settings)
    ctl.warm_up()
    ids = ctl.sup.frame_ids
    bus = open_bus(bus_cfg, ids)
    stop, stats, outcome = Stop(), Stats(), {}

    def daemon() -> None:
        try:
            run(bus, ctl, RunOptions(reopen=lambda: open_bus(bus_cfg, ids), reconnect_s=RECONNECT_S), stop, stats)
            outcome["exit"] = "stopped"
        except BusUnavailableError as exc:
            outcome["exit"] = f"unavailable: {exc}"

    thread = threading.Thread(target=daemon, daemon=True)
    feeder = Feeder()
    thread.start()
    feeder.start()
    try:
        assert wait_for(lambda: len(feeder.commands) > 20, 60.0), "no commands before the bounce"
        ip_link("down")
        time.sleep(0.5)
        ip_link("up")
        t_up = time.monotonic()
        assert wait_for(lambda: feeder.commands_after(t_up) > 20, 60.0), "commands did not resume after the bounce"
        assert thread.is_alive() and "exit" not in outcome
        assert stats.link.down_events >= 1 and stats.link.reopens >= 1
        assert sum(stats.link.send_errors.values()) + stats.link.receive_errors >= 1
        ip_link("down")  # now for longer than reconnect_s
        thread.join(RECONNECT_S * 10 + 30.0)
        assert outcome.get("exit", "").startswith("unavailable"), outcome
    finally:
        subprocess.run(["ip", "link", "set", CHANNEL, "up"], check=False)
        stop.requested = True
        feeder.stop = True
        feeder.join(5.0)
        thread.join(5.0)
        feeder.bus.shutdown()
        for b in (bus, stats.link.bus if stats.link is not None else bus):
            with contextlib.suppress(Exception):
                b.shutdown()
