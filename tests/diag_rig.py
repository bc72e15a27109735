"""An in-process rig for the diagnostics: the daemon loop with its diagnostic service on a
python-can bus, a feeder playing sensors and actuators, and udsoncan's Client as the tester."""

from __future__ import annotations

import os
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import numpy as np

from affosmc.daemon.diag import service
from affosmc.daemon.loop import RunOptions, Stats, Stop, core_from_settings, run
from affosmc.daemon.settings import parse_settings
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.registry import COUNTER_MODULO

SECRET = b"workshop-secret-for-tests"
SAMPLE_PERIOD_S = FrameCodec(registry.SENSOR_ACCEL).cycle_time_s  # s, one sample set
# Lenient timeouts: the feeder is a Python thread on a loaded 2-core machine.
SENSOR_TIMEOUT_PERIODS = 50
SENSOR_TIMEOUT_S = SENSOR_TIMEOUT_PERIODS * SAMPLE_PERIOD_S  # s of controller time


def write_secret(path: Path, secret: bytes = SECRET) -> str:
    path.write_bytes(secret)
    os.chmod(path, 0o600)
    return str(path)


class Feeder(threading.Thread):
    """Sensor sample sets every 2 ms (zero motion unless ``motion``), an actuator that reports
    the commanded steps (unless ``stuck``), and the brake controller's VehicleMotion every 20 ms while
    ``speed_kmh`` is not None; ``drop`` names a message not to send. ``time_scale``: wall seconds
    per scenario second (the daemon's clock in the same slow motion sees the periods above)."""

    def __init__(self, bus_config: dict[str, Any], time_scale: float = 1.0) -> None:
        super().__init__(daemon=True)
        self.bus = can.Bus(**bus_config)
        self.time_scale = time_scale
        self.accel = FrameCodec(registry.SENSOR_ACCEL)
        self.stroke = FrameCodec(registry.SENSOR_STROKE)
        self.status = FrameCodec(registry.DAMPER_STATUS)
        self.cmd = FrameCodec(registry.DAMPER_COMMAND)
        self.motion_codec = FrameCodec(registry.VEHICLE_MOTION)
        self.speed_kmh: float | None = None  # km/h on the bus (VehicleMotion), None: not sent
        self.command_steps: list[np.ndarray] = []  # the DamperCommands' target steps, in arrival order
        self._cmd_values = np.zeros(len(self.cmd.signals))
        self._st_idx = [self.status.index(s) for s in registry.corner_signals(registry.ACTUAL_STEP)]
        self._cmd_idx = [self.cmd.index(s) for s in registry.corner_signals(registry.TARGET_STEP)]
        self.steps = np.full(4, 6.0)
        self.drop: str | None = None
        self.motion = 0.0  # m/s^2 amplitude of a 2 Hz body motion
        self.stuck = False
        self.stop = False
        self.commands: list[float] = []  # arrival times of DamperCommands (monotonic)

    def run(self) -> None:
        period = self.accel.cycle_time_s  # s of scenario time; n * period is the scenario's clock
        wall_period = period * self.time_scale
        t_next = time.monotonic()
        n = 0
        a_vals = np.zeros(len(self.accel.signals))
        s_vals = np.zeros(len(self.stroke.signals))
        st_vals = np.zeros(len(self.status.signals))
        m_vals = np.zeros(len(self.motion_codec.signals))
        m_vals[self.motion_codec.index(registry.VEHICLE_SPEED_VALID)] = 1.0
        m_speed = self.motion_codec.index(registry.VEHICLE_SPEED)
        m_counter = 0
        while not self.stop:
            speed = self.speed_kmh
            if n % 10 == 0 and speed is not None and self.drop != registry.VEHICLE_MOTION:
                m_vals[m_speed] = speed / 3.6
                self._send(self.motion_codec, self.motion_codec.encode(m_vals, m_counter))
                m_counter = (m_counter + 1) % COUNTER_MODULO
            a_vals[:] = self.motion * np.sin(2 * np.pi * 2.0 * n * period)
            if self.drop != registry.SENSOR_ACCEL:
                self._send(self.accel, self.accel.encode(a_vals, n % COUNTER_MODULO))
            if self.drop != registry.SENSOR_STROKE:
                self._send(self.stroke, self.stroke.encode(s_vals, n % COUNTER_MODULO))
            if n % 5 == 0 and self.drop != registry.DAMPER_STATUS:
                for k in range(4):
                    st_vals[self._st_idx[k]] = self.steps[k] if not self.stuck else 6.0
                self._send(self.status, self.status.encode(st_vals, (n // 5) % COUNTER_MODULO))
            n += 1
            t_next += wall_period
            while True:
                msg = self.bus.recv(max(0.0, t_next - time.monotonic()))
                if msg is None:
                    break
                if msg.arbitration_id == self.cmd.frame_id:
                    self.commands.append(time.monotonic())
                    self.cmd.decode_into(bytes(msg.data), self._cmd_values)
                    self.steps[:] = [self._cmd_values[i] for i in self._cmd_idx]
                    self.command_steps.append(self.steps.copy())
            if time.monotonic() - t_next > 0.1 * self.time_scale:  # far behind (machine busy): do not burst
                t_next = time.monotonic()
        self.bus.shutdown()

    def _send(self, codec: FrameCodec, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False))


class Rig:
    """Daemon loop + diagnostic service + feeder on one bus; ``client()`` opens a tester.

    ``time_scale`` (wall seconds per controller second, > 1: slow motion) runs the daemon's clock
    (``RunOptions.time_scale``) and the feeder's periods slower: every bound of the daemon (the
    sensor and actuator timeouts, the actuator test's phases, standstill, DTC monitors, S3, its
    ISO-TP N_Cr and N_Bs) takes that much longer on the wall clock; the tester's own timeouts (P2,
    ISO-TP) do not.
    """

    def __init__(self, tmp_path: Path, bus_config: dict[str, Any] | None = None,
                 diag: dict[str, Any] | None = None, secret: bool = True,
                 controller: dict[str, Any] | None = None, time_scale: float = 1.0) -> None:
        self.time_scale = time_scale
        self.bus_config = bus_config or {"interface": "virtual", "channel": f"diag-{uuid.uuid4().hex}"}
        section: dict[str, Any] = {"store": str(tmp_path / "diag.sqlite"), "vin": "WAUZZZ8V0JA000001",
                                   "serial_number": "SN-0042", "security_delay_s": 1.0}
        if secret:
            section["secret_file"] = write_secret(tmp_path / "diag-secret")
        section.update(diag or {})
        bus_section = {k: v for k, v in self.bus_config.items()}
        supervision = {"sensor_timeout_periods": SENSOR_TIMEOUT_PERIODS, "recover_good_samples": 5,
                       "actuator_timeout_s": 0.5}
        self.settings = parse_settings({"bus": bus_section, "diag": section, "realtime": {"gc_freeze": False},
                                        "supervision": supervision,
                                        **({"controller": controller} if controller else {})})
        self.tmp_path = tmp_path

    def __enter__(self) -> Rig:
        self.ctl = core_from_settings(self.settings)
        self.ctl.warm_up()
        self.stats = Stats()
        self.diag = service.from_settings(self.settings, self.ctl, time.monotonic(), self.stats)
        self.bus = can.Bus(**self.bus_config)
        self.stopper = Stop()
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.feeder = Feeder(self.bus_config, self.time_scale)
        self.feeder.start()
        self._buses: list[can.BusABC] = []
        return self

    def _run(self) -> None:
        try:
            opt = RunOptions(attachment=self.diag, stats_interval_s=3600, time_scale=self.time_scale)
            run(self.bus, self.ctl, opt, self.stopper, self.stats)
        except BaseException as exc:  # reported by __exit__
            self.errors.append(exc)

    def tester_bus(self) -> can.BusABC:
        bus = can.Bus(**self.bus_config)
        self._buses.append(bus)
        return bus

    def wait_valid(self, timeout_s: float = 10.0) -> None:
        """Until every corner is valid; ``timeout_s`` of controller time at most."""
        deadline = time.monotonic() + timeout_s * self.time_scale
        while not self.ctl.sup.valid.all():
            assert time.monotonic() < deadline, "corners never became valid"
            time.sleep(0.02)

    def __exit__(self, *exc: object) -> None:
        self.feeder.stop = True
        self.feeder.join(5)
        self.stopper.requested = True
        self.thread.join(5)
        self.diag.close()
        self.bus.shutdown()
        for bus in self._buses:
            bus.shutdown()
        assert not self.errors, self.errors
