"""The diagnostic service of the daemon: ISO-TP port + UDS server + DTC memory + calibration.

:class:`DiagService` is what the loop sees (``frame_ids``, ``wants``, ``on_frame``, ``poll``):
the loop hands it the diagnostic frames it receives, each with its time on the bus, and sends the
frames ``poll`` returns, after the sample set's DamperCommand has gone out; the ISO-TP receive
timers run on those bus times (``transport.BusClock``). ``poll`` works within a time budget per
sample period (``diag.budget_us``): once it is used up, further work waits for the next sample set, so a flood
of requests cannot hold back the next sample set.

It is also the ECU side of the :class:`~affosmc.daemon.diag.server.UdsServer`: live values
for the DIDs, the DTC memory fed by the monitors every ``MONITOR_PERIOD_S``, calibration writes
and roll-backs (validated by the config schema and ``make_params``, committed by the store's
writer thread, applied to the controller's parameter array in the loop at the next sample set),
the security secret, and the actuator test.
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import importlib.metadata
import json
import logging
import os
import sqlite3
import stat
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from affosmc.base.config import ConfigError, validate
from affosmc.base.laws import law_mode, make_params
from affosmc.daemon.diag import store as S
from affosmc.daemon.diag import transport
from affosmc.daemon.diag.description import Description, RoutineSpec, gain_names, load
from affosmc.daemon.diag.dtc import DtcMemory
from affosmc.daemon.diag.monitors import Monitors
from affosmc.daemon.diag.server import (
    BUSY_REPEAT,
    CONDITIONS_NOT_CORRECT,
    INCORRECT_LENGTH,
    REQUEST_OUT_OF_RANGE,
    REQUEST_SEQUENCE_ERROR,
    RESPONSE_PENDING,
    Job,
    NrcError,
    UdsServer,
    negative,
)
from affosmc.daemon.diag.transport import IsoTpPort
from affosmc.daemon.loop import DaemonCore, Stats
from affosmc.daemon.settings import GAINS, controller_nominal, load_settings
from affosmc.dbc import registry
from affosmc.firmware_model.layout import OUT_SDOT_MPS
from affosmc.firmware_model.params import GAIN_COLUMNS

LOG = logging.getLogger(__name__)

MONITOR_PERIOD_S = 0.02  # s, DTC monitors (the ControllerStatus period)
MAX_REQUESTS_PER_POLL = 4
# An answer whose pacing (transport.paced_s) takes longer than this share of P2 is preceded by a 0x78:
# the rest of P2 is for the loop's passes, the pacing window and the tester's flow control.
LONG_ANSWER_P2 = 0.5
MAX_QUEUED_ANSWERS = 4  # answers waiting for the transport's pacing before no more requests are served
STANDSTILL_MPS = 0.5 / 3.6  # m/s (0.5 km/h), below this the vehicle speed (DaemonCore.sup.speed_mps) is standstill
STILL_ACCEL_MPS2 = 0.3  # m/s^2, |body acceleration| below this on every corner ...
STILL_SDOT_MPS = 0.01  # m/s, ... and |stroke speed| below this ...
STILL_FOR_S = 1.0  # s, ... for this long: standstill when the bus has no speed
ACTUATOR_PHASES = (0, 8, 0)  # steps: A -> E -> A
ACTUATOR_PHASE_S = 0.4  # s per phase (8 steps × 7.5 ms plus latency and margin)
NO_SPEED = 0xFFFF


@dataclass
class DiagConfig:
    """The ``diag`` section of the daemon settings, resolved."""

    store: str = ":memory:"
    secret: bytes | None = None
    vin: str = ""
    serial_number: str = ""
    security_attempts: int = 3
    security_delay_s: float = 10.0
    confirm_threshold: int = 5
    budget_s: float = 400e-6  # s of diagnostic work per sample period
    config_path: str | None = None  # the daemon's YAML, re-read by ECUReset


def read_secret(path: str) -> bytes | None:
    """The security secret from ``path``; None (logged) when missing or readable by group/others."""
    try:
        st = os.stat(path)
        if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            LOG.error("diag.secret_file %s is readable by group or others: security access disabled", path)
            return None
        with open(path, "rb") as fh:
            secret = fh.read().strip()
    except OSError as exc:
        LOG.error("diag.secret_file %s: %s: security access disabled", path, exc.strerror or exc)
        return None
    return secret or None


def compute_key(secret: bytes, seed: bytes) -> bytes:
    """The SecurityAccess key: HMAC-SHA256(secret, seed)."""
    return hmac.new(secret, seed, hashlib.sha256).digest()


@dataclass
class ActuatorTest:
    """State of the actuator test routine."""

    state: int = 0  # 0 idle, 1 running, 2 passed, 3 failed, 4 aborted
    corner: int = 0
    phase: int = 0
    phase_start_s: float = 0.0
    passed: int = 0  # phases whose target the actuator reported
    reached: bool = False


@dataclass
class _Versions:
    gains: dict[int, dict[str, float]] = field(default_factory=dict)  # version -> gains
    active: int = 0


class DiagService:
    """See the module doc."""

    def __init__(self, ctl: DaemonCore, desc: Description, config: DiagConfig, law: str,
                 nominal: Mapping[str, Any], now_s: float, stats: Stats | None = None,
                 clock: Callable[[], float] = time.time, db: Any = None) -> None:
        self.ctl = ctl
        self.desc = desc
        self.config = config
        self.law = law
        self.nominal = nominal
        self.stats = stats
        self.clock = clock  # wall clock (snapshot times, calibration history)
        self.port = IsoTpPort(registry.diag_ids(db))
        self._moving_s = now_s  # last time a corner moved (or sensors were invalid)
        self._now_s = now_s  # time of the latest poll
        self.store = S.Store(config.store) if config.store != ":memory:" else None
        loaded = self.store.load() if self.store is not None else S.Loaded()
        self.writer = S.Writer(config.store if self.store is not None else ":memory:")
        self.dtcs = DtcMemory([d.code for d in desc.dtcs], config.confirm_threshold, loaded.dtcs)
        for record in self.dtcs.records.values():  # the new operation cycle's status bits
            self.writer.put_dtc(record)
        self.factory = self.current_gains()
        self.versions = _Versions({0: dict(self.factory)}, loaded.active_version)
        for c in loaded.calibrations:
            self.versions.gains[c.version] = {**self.factory, **c.new}
        self.latest_version = max(self.versions.gains)
        if loaded.active_version and loaded.active_version in self.versions.gains:
            self._apply(self.versions.gains[loaded.active_version])
        level = desc.security_level
        self.server = UdsServer(desc, self, now_s, config.security_attempts, config.security_delay_s,
                                loaded.failed_attempts.get(level, 0))
        self.monitors = Monitors(ctl, desc.dtcs, now_s)
        self._next_monitor_s = now_s + MONITOR_PERIOD_S
        self.actuator = ActuatorTest()
        self._jobs: list[Job] = []  # writes answered already (soft reset) whose result is still to apply
        self.software_version = _version()  # read once: importlib.metadata scans the installed packages
        self.requests = 0
        self.budget_exceeded = 0  # polls that left work for later
        self._samples_seen = -1
        self._budget_since_s = now_s
        self._spent_s = 0.0  # s spent in poll() in the present sample period
        if self.store is not None and self.store.replaced:
            LOG.error("diagnostic store was corrupt: moved to %s", self.store.replaced)

    # --- the loop's side ---------------------------------------------------------------------

    @property
    def frame_ids(self) -> tuple[int, ...]:
        return self.port.frame_ids  # the vehicle speed is the controller's (supervision), not read here

    def wants(self, msg: Any) -> bool:
        return (getattr(msg, "arbitration_id", None) in self.frame_ids
                and not getattr(msg, "is_extended_id", False) and not getattr(msg, "is_error_frame", False)
                and not getattr(msg, "is_remote_frame", False))

    def on_frame(self, bus_s: float, msg: can.Message) -> None:
        """A received frame that :meth:`wants` said is ours, on the bus at ``bus_s`` (the loop's ``frame_time``:
        its bus timestamp on the controller's clock, else the receive time). Never raises."""
        try:
            self.port.put(msg, bus_s)
        except Exception:  # a frame must never stop the daemon
            LOG.debug("diagnostic frame ignored", exc_info=True)

    def poll(self, now_s: float, bus_s: float | None = None) -> list[can.Message]:
        """Serve diagnostics within the budget; the frames to send.

        ``bus_s``: while the loop reads a backlog (frames queued still), the newest bus time it has read
        (any frame's); the ISO-TP receive timers run on it between frames. None: the loop is caught up,
        and they run on ``now_s``.

        The budget is per sample period: the time spent in ``poll`` since the latest sample set
        (or since one sample period of time when the sensors are silent). Once it is used, only
        the DTC monitors run until the next sample set; frames wait in the bounded inbox.
        """
        t0 = time.perf_counter()
        self._now_s = now_s
        samples = self.ctl.sup.samples
        if samples != self._samples_seen or now_s - self._budget_since_s >= self.ctl.period_s:
            self._samples_seen = samples
            self._budget_since_s = now_s
            self._spent_s = 0.0
        try:
            if self._spent_s < self.config.budget_s:
                self._serve(now_s, t0, bus_s)
            else:
                self.budget_exceeded += 1
            if now_s >= self._next_monitor_s:
                self._next_monitor_s = now_s + MONITOR_PERIOD_S
                self._monitor(now_s)
        except Exception:  # diagnostics must never stop the loop
            LOG.exception("diagnostic service failed")
        self._spent_s += time.perf_counter() - t0
        return self.port.take_frames()

    def _left(self, t0: float) -> bool:
        return self._spent_s + time.perf_counter() - t0 < self.config.budget_s

    def _serve(self, now_s: float, t0: float, bus_s: float | None) -> None:
        port, server = self.port, self.server
        if port.busy:
            port.process(now_s, bus_s)
        for _ in range(MAX_REQUESTS_PER_POLL):
            if not self._left(t0):
                self.budget_exceeded += 1
                break
            if port.queued_answers() >= MAX_QUEUED_ANSWERS:  # a tester that does not wait for its answers:
                break  # its requests wait (at most PENDING_REQUESTS, then the oldest are dropped and counted)
            request = port.request()
            functional = False
            if request is None and port.functional:
                request, functional = port.functional.popleft(), True
            if request is None:
                break
            self.requests += 1
            response = server.handle(now_s, request, functional)
            if response is not None:
                if response[0] != 0x7F and transport.paced_s(len(response)) > self.desc.p2_s * LONG_ANSWER_P2:
                    # A tester times P2 to the answer's end: this one's pacing alone would take most of it,
                    # so it waits P2* instead (ISO 14229-1 allows 0x78 before any final answer).
                    port.send(negative(request[0], RESPONSE_PENDING))
                port.send(response)
        for response in server.poll(now_s):
            port.send(response)
        self._finish_jobs()
        if self.actuator.state == 1:
            self._actuator_step(now_s)
        if port.busy and self._left(t0):
            port.process(now_s, bus_s)

    def close(self) -> None:
        """Commit what is queued and stop the writer (SIGTERM path)."""
        self.writer.close()

    # --- monitors and snapshots -----------------------------------------------------------------

    def _monitor(self, now_s: float) -> None:
        self._track_motion(now_s)
        for code, failed in self.monitors.evaluate(now_s):
            spec = self.desc.dtc(code)
            corner = spec.corner if spec else None
            changed = self.dtcs.report(code, failed, functools.partial(self.snapshot, corner))
            if changed is not None:
                self.writer.put_dtc(changed)

    def snapshot(self, corner: int | None) -> bytes:
        """Snapshot record 0x01 as stored: record number, count, then DID + data each."""
        d = self.desc
        parts = [self._did_bytes(d.did("snapshot_time").id, {"unix_time_s": self.clock()}),
                 self._did_bytes(d.did("snapshot_law").id, self._law_values()),
                 self._did_bytes(d.did("snapshot_speed").id, {"speed_kmh": self._speed_field()})]
        corners = range(len(registry.CORNERS)) if corner is None else (corner,)
        for k in corners:
            parts.append(self._did_bytes(d.did("snapshot_corner", k).id, self._corner_values(k)))
        return bytes((d.snapshot_record, len(parts))) + b"".join(parts)

    def _did_bytes(self, did: int, values: Mapping[str, Any]) -> bytes:
        spec = self.desc.snapshot_dids.get(did) or self.desc.dids[did]
        return did.to_bytes(2, "big") + spec.encode(values)

    # --- live values ------------------------------------------------------------------------------

    def _law_values(self) -> dict[str, Any]:
        return {"law": int(law_mode(self.law)), "mode": int(self.ctl.current_mode())}

    def _corner_values(self, k: int) -> dict[str, Any]:
        ctl, sup = self.ctl, self.ctl.sup
        actual = sup.actual_step[k]
        return {"accel_mps2": sup.accel_mps2[k], "stroke_speed_mps": ctl.out[k, OUT_SDOT_MPS],
                "target_step": ctl.steps[k], "actual_step": actual if actual >= 0 else 255,
                "fail_safe": 0 if sup.valid[k] else 1}

    @property
    def speed_kmh(self) -> float | None:
        """The controller's vehicle speed (VehicleMotion, supervised by the core) in km/h; None when unknown
        (not on the bus, timed out, not valid)."""
        speed_mps = self.ctl.sup.speed_mps
        return speed_mps * 3.6 if speed_mps >= 0.0 else None

    def _speed_field(self) -> float:
        speed = self.speed_kmh
        return speed if speed is not None else NO_SPEED * 0.01

    def _track_motion(self, now_s: float) -> None:
        sup, ctl = self.ctl.sup, self.ctl
        if not sup.valid.all():
            self._moving_s = now_s
            return
        if (np.abs(sup.accel_mps2) > STILL_ACCEL_MPS2).any() or (np.abs(ctl.out[:, OUT_SDOT_MPS])
                                                                 > STILL_SDOT_MPS).any():
            self._moving_s = now_s

    def standstill(self, now_s: float) -> bool:
        """The controller's vehicle speed when it is known, else no sensor motion for STILL_FOR_S."""
        speed_mps = self.ctl.sup.speed_mps
        if speed_mps >= 0.0:
            return speed_mps < STANDSTILL_MPS
        return now_s - self._moving_s >= STILL_FOR_S

    def current_gains(self) -> dict[str, float]:
        """The calibration gains the controller runs now (from its parameter array)."""
        return {name: float(self.ctl.params[0, GAIN_COLUMNS[name]]) for name in gain_names()}

    def read_did(self, did: int) -> bytes:
        spec = self.desc.dids[did]
        return spec.encode(self._did_values(spec.name, spec.corner))

    def _did_values(self, name: str, corner: int | None) -> Mapping[str, Any]:
        ctl, sup = self.ctl, self.ctl.sup
        if name == "part_number":
            return {name: self.desc.part_number}
        if name == "software_version":
            return {name: self.software_version}
        if name == "serial_number":
            return {name: self.config.serial_number}
        if name == "vin":
            return {name: self.config.vin}
        if name == "active_law":
            return self._law_values()
        if name == "corner_live":
            return self._corner_values(int(corner or 0))
        if name == "loop_statistics":
            st = self.stats
            return {"samples": sup.samples, "samples_missed": sup.samples_missed,
                    "commands_sent": ctl.commands_sent, "overruns": ctl.overruns,
                    "frames_rejected": sup.rejected_total,
                    # as of the latest stats line: no percentile of a window on a request's path
                    "processing_p99_us": st.processing_p99_s * 1e6 if st else 0,
                    "jitter_p99_us": st.jitter_p99_s * 1e6 if st else 0,
                    "diag_frames_dropped": self.port.dropped + self.port.busy_dropped}
        if name == "vehicle_motion":
            return {"speed_kmh": self._speed_field(), "standstill": int(self.standstill(self._now_s))}
        if name == "calibration_gains":
            return self.current_gains()
        if name == "calibration_version":
            return {"active_version": self.versions.active, "latest_version": self.latest_version}
        raise NrcError(REQUEST_OUT_OF_RANGE)

    # --- calibration ------------------------------------------------------------------------------

    def follow(self, settings: Mapping[str, Any]) -> None:
        """The law and nominal car of settings a reload applied: calibration writes and resets build on them."""
        try:
            nominal = controller_nominal(dict(settings))
        except ConfigError as exc:  # validated by the reload already; keep the last good one if not
            LOG.error("diag: the reloaded vehicle is unusable (%s: %s); calibration keeps the previous car",
                      exc.path, exc.problem)
            return
        self.law = settings["controller"]["law"]
        self.nominal = nominal

    def check_gains(self, gains: Mapping[str, float]) -> np.ndarray:
        """The parameter array for ``gains``, checked by the config schema and ``make_params``.

        Raises NrcError(0x31) naming nothing on the bus; the reason goes to the log.
        """
        try:
            values = validate(dict(gains), GAINS, "controller.gains")
            merged = {k: v for k, v in values.items() if v is not None}
            merged["failsafe_step"] = float(self.ctl.failsafe_step)
            return make_params(self.law, self.nominal, merged)
        except (ConfigError, ValueError) as exc:
            LOG.warning("calibration write refused: %s", exc)
            raise NrcError(REQUEST_OUT_OF_RANGE) from exc

    def _apply(self, gains: Mapping[str, float]) -> None:
        """Gains into the controller's parameter array: used from the next sample set on."""
        params = self.check_gains(gains)
        self.ctl.params[:] = params

    def write_gains(self, data: bytes, level: int) -> Job | None:
        spec = self.desc.did("calibration_gains")
        try:
            gains = spec.decode(data)
        except ValueError as exc:
            raise NrcError(INCORRECT_LENGTH) from exc
        self.check_gains(gains)
        old = self.current_gains()
        now = self.clock()
        ticket = self.writer.submit(lambda conn: S.add_calibration(conn, level, "write", old, gains, now))
        return None if ticket is None else Job(ticket, lambda version: self._activate(int(version), gains, spec.id))

    def _activate(self, version: int, gains: Mapping[str, float], did: int) -> bytes:
        self.versions.gains[version] = {**self.factory, **gains}
        self.versions.active = version
        self.latest_version = max(self.latest_version, version)
        self._apply(self.versions.gains[version])
        LOG.info("calibration version %d active", version)
        return did.to_bytes(2, "big")

    def _rollback(self, record: bytes) -> Job:
        version = int.from_bytes(record[:2], "big")
        gains = self.versions.gains.get(version)
        if gains is None:
            raise NrcError(REQUEST_OUT_OF_RANGE)
        old = self.current_gains()
        now = self.clock()
        level = self.desc.security_level
        ticket = self.writer.submit(lambda conn: S.add_calibration(conn, level, f"rollback:{version}", old,
                                                                   gains, now))
        if ticket is None:
            raise NrcError(BUSY_REPEAT)

        def done(new_version: Any) -> bytes:
            self._activate(int(new_version), gains, 0)
            return int(new_version).to_bytes(2, "big")

        return Job(ticket, done)

    def soft_reset(self) -> None:
        """ECUReset soft: re-read the calibration (YAML factory default and the store's active version)."""
        self.actuator_abort("ECU reset")
        path = self.config.config_path

        def reread(conn: sqlite3.Connection) -> tuple[dict[str, float] | None, int, dict[str, float]]:
            factory = None
            if path is not None:
                from_yaml = _yaml_gains(path)
                factory = {k: v for k, v in from_yaml.items() if k in GAINS.fields}
            (active,) = conn.execute("SELECT value FROM meta WHERE key='active_version'").fetchone()
            row = conn.execute("SELECT new FROM calibration WHERE version=?", (int(active),)).fetchone()
            return factory, int(active), json.loads(row[0]) if row else {}

        ticket = self.writer.submit(reread)
        if ticket is not None:
            self._jobs.append(Job(ticket, self._reset_done))

    def _reset_done(self, result: tuple[dict[str, float] | None, int, dict[str, float]]) -> bytes:
        factory_yaml, active, gains = result
        if factory_yaml is not None:
            merged = {**factory_yaml, "failsafe_step": float(self.ctl.failsafe_step)}
            params = make_params(self.law, self.nominal, merged)
            self.factory = {name: float(params[0, GAIN_COLUMNS[name]]) for name in gain_names()}
            self.versions.gains[0] = dict(self.factory)
        self.versions.active = active
        self._apply({**self.factory, **gains} if active else self.factory)
        LOG.info("ECU soft reset: calibration re-read, version %d active", active)
        return b""

    def _finish_jobs(self) -> None:
        for job in [j for j in self._jobs if j.ticket.done]:
            self._jobs.remove(job)
            if job.ticket.ok:
                try:
                    job.apply(job.ticket.result)
                except (NrcError, ValueError, ConfigError) as exc:
                    LOG.error("ECU soft reset: calibration not applied: %s", exc)
            else:
                LOG.error("ECU soft reset: calibration not re-read: %s", job.ticket.error)

    # --- DTCs, security -----------------------------------------------------------------------------

    def clear_dtcs(self, codes: list[int] | None) -> Job | None:
        records = self.dtcs.clear(codes)
        ticket = self.writer.submit(lambda conn: S.put_dtcs(conn, records))
        return None if ticket is None else Job(ticket, lambda _r: b"")

    def save_attempts(self, count: int) -> S.Ticket | None:
        level = self.desc.security_level
        return self.writer.submit(lambda conn: S.set_failed_attempts(conn, level, count))

    def key_ok(self, seed: bytes, key: bytes) -> bool | None:
        secret = self.config.secret
        if secret is None:
            return None
        return bool(seed) and hmac.compare_digest(compute_key(secret, seed), key)

    def session_ended(self) -> None:
        self.actuator_abort("session ended")

    # --- routines ------------------------------------------------------------------------------------

    def start_routine(self, routine: RoutineSpec, record: bytes, now_s: float) -> Job | bytes:
        if routine.name == "calibration_rollback":
            return self._rollback(record)
        corner = record[0]
        if corner >= len(registry.CORNERS):
            raise NrcError(REQUEST_OUT_OF_RANGE)
        if self.actuator.state == 1:
            raise NrcError(CONDITIONS_NOT_CORRECT)
        if routine.standstill and not self.standstill(now_s):
            raise NrcError(CONDITIONS_NOT_CORRECT)
        self.actuator = ActuatorTest(state=1, corner=corner, phase=0, phase_start_s=now_s)
        self.ctl.step_override[corner] = ACTUATOR_PHASES[0]
        LOG.info("actuator test %s started", registry.CORNERS[corner])
        return b""

    def stop_routine(self, routine: RoutineSpec, now_s: float) -> bytes:
        if routine.name != "actuator_test" or self.actuator.state != 1:
            raise NrcError(REQUEST_SEQUENCE_ERROR)
        self.actuator_abort("stopRoutine")
        return b""

    def routine_results(self, routine: RoutineSpec) -> bytes:
        if routine.name == "calibration_rollback":
            return self.versions.active.to_bytes(2, "big")
        a = self.actuator
        return bytes((a.state, a.corner, a.passed))

    def actuator_abort(self, why: str = "stopped") -> None:
        """End a running actuator test as aborted (state 4), logging ``why``; release every corner."""
        a = self.actuator
        if a.state == 1:
            a.state = 4
            LOG.info("actuator test %s aborted in phase %d of %d: %s", registry.CORNERS[a.corner], a.phase + 1,
                     len(ACTUATOR_PHASES), why)
        self.ctl.step_override[:] = -1.0

    def _actuator_step(self, now_s: float) -> None:
        a, sup = self.actuator, self.ctl.sup
        if sup.sensors_lost():
            self.actuator_abort("a sensor message timed out")
            return
        if not self.standstill(now_s):
            self.actuator_abort("not at standstill (the vehicle or the body moves, or a corner is not valid)")
            return
        if sup.actual_step[a.corner] == ACTUATOR_PHASES[a.phase]:
            a.reached = True
        if now_s - a.phase_start_s < ACTUATOR_PHASE_S:
            return
        a.passed += int(a.reached)
        a.reached = False
        a.phase += 1
        a.phase_start_s = now_s
        if a.phase < len(ACTUATOR_PHASES):
            self.ctl.step_override[a.corner] = ACTUATOR_PHASES[a.phase]
            return
        a.state = 2 if a.passed == len(ACTUATOR_PHASES) else 3
        self.ctl.step_override[:] = -1.0
        LOG.info("actuator test %s %s (%d of %d phases)", registry.CORNERS[a.corner],
                 "passed" if a.state == 2 else "failed", a.passed, len(ACTUATOR_PHASES))


def _version() -> str:
    try:
        return importlib.metadata.version("affosmc")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _yaml_gains(path: str) -> dict[str, float]:
    """The gains of the daemon YAML at ``path`` (validated like at start)."""
    return dict(load_settings(path)["controller"]["gains"])


def config_from_settings(settings: Mapping[str, Any], config_path: str | None = None,
                         environ: Mapping[str, str] | None = None) -> DiagConfig:
    """The resolved :class:`DiagConfig` of validated daemon settings (paths from systemd's env)."""
    env = os.environ if environ is None else environ
    d = settings["diag"]
    store = S.store_path(d["store"], env)
    secret_file = d["secret_file"]
    if secret_file is None and env.get("CREDENTIALS_DIRECTORY"):
        secret_file = os.path.join(env["CREDENTIALS_DIRECTORY"], "diag-secret")
    secret = read_secret(secret_file) if secret_file else None
    return DiagConfig(store=store, secret=secret, vin=d["vin"], serial_number=d["serial_number"],
                      security_attempts=d["security_attempts"], security_delay_s=d["security_delay_s"],
                      confirm_threshold=d["confirm_threshold"], budget_s=d["budget_us"] * 1e-6,
                      config_path=config_path)


def from_settings(settings: Mapping[str, Any], ctl: DaemonCore, now_s: float, stats: Stats | None = None,
                  config_path: str | None = None, db: Any = None) -> DiagService:
    """The diagnostic service of a daemon with validated ``settings`` and its controller."""
    from_settings_nominal = controller_nominal(dict(settings))
    config = config_from_settings(settings, config_path)
    if config.store == ":memory:":
        LOG.warning("diag.store not set and no StateDirectory: DTCs and calibration are kept in memory only")
    return DiagService(ctl, load(), config, settings["controller"]["law"], from_settings_nominal, now_s,
                       stats, db=db)
