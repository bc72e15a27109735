"""The daemon's configuration schema and its loader.

A documented example ships as ``config/daemon.example.yaml`` (and
``daemon/systemd/affosmc.yaml`` for a car). Every key is listed here with its
default; ``affosmc check-config`` and the daemon use the same ``load_settings``.
"""

from __future__ import annotations

import pathlib
from collections.abc import Mapping
from typing import Any

import numpy as np

from affosmc.base import vehicle
from affosmc.base.config import (
    ConfigError,
    Field,
    Section,
    bus_section,
    config_folder,
    existing_file,
    load_yaml,
    output_file_problem,
    validate,
)
from affosmc.base.gains import GAINS, resolve_gains
from affosmc.base.laws import DEFAULT_LAW, ONLINE, make_params
from affosmc.daemon.supervision import SupervisionConfig

# Gains a config may set (``controller.gains``: the mapping, or the path of a gains file as
# ``affosmc tune`` writes it); the fail-safe step is a top-level key of its own.

DAEMON_SCHEMA = Section(
    {
        "bus": bus_section(
            {
                # s a lost link (interface down, hub gone) may take to come back, reopened meanwhile;
                # then exit 69 (EX_UNAVAILABLE) for systemd to restart the daemon.
                "reconnect_s": Field(float, default=2.0, minimum=0.0, maximum=3600.0),
            },
            refused={"can_filters": "not taken: the daemon sets its own receive filters (the IDs of the messages "
                                    "it supervises and of its diagnostic requests)"},
        ),
        "dbc": Field(str, default=None, nullable=True, check=existing_file, path=True),
        "vehicle": Field(str, default=None, nullable=True, check=existing_file, path=True),
        "controller": Section(
            {
                "law": Field(str, default=DEFAULT_LAW, choices=ONLINE),  # laws a car can run
                "gains": GAINS,
            }
        ),
        "supervision": Section(
            {
                "sensor_timeout_periods": Field(int, default=3, minimum=1, maximum=100),
                "recover_good_samples": Field(int, default=25, minimum=1, maximum=10000),
                "counter_max_gap": Field(int, default=2, minimum=1, maximum=14),
                "accel_limit_mps2": Field(float, default=60.0, minimum=0.1),
                "stroke_min_m": Field(float, default=-0.155, minimum=-1.0, maximum=-0.001),
                "stroke_max_m": Field(float, default=0.098, minimum=0.001, maximum=1.0),
                "actuator_timeout_s": Field(float, default=0.1, minimum=0.001, maximum=10.0),
                # E2E state machine per message and corner (docs/daemon.md); recover_good_samples
                # is its minimum OK count. Window default: recover_good_samples + e2e_max_errors_invalid.
                "e2e_window": Field(int, default=None, nullable=True, minimum=1, maximum=10000),
                "e2e_max_errors_valid": Field(int, default=14, minimum=0, maximum=9999),
                "e2e_max_errors_invalid": Field(int, default=7, minimum=0, maximum=9999),
                # What enters the window: one result per cycle of the sender ("cycle": a missed counter
                # is an error, a frame failing CRC/DLC is not one by itself) or per received frame ("frame").
                "e2e_results": Field(str, default="cycle", choices=("cycle", "frame")),
                # Newest sample set older than this (bus timestamp → send) after a stall: no command from it.
                "max_data_age_s": Field(float, default=0.02, minimum=0.001, maximum=10.0),
                # VehicleMotion frames missed in a row before the vehicle speed is unknown: (periods + 0.5)
                # x its 20 ms cycle (210 ms by default; docs/daemon.md).
                "speed_timeout_periods": Field(int, default=10, minimum=1, maximum=100),
            }
        ),
        "failsafe_step": Field(int, default=6, minimum=0, maximum=8),
        "realtime": Section(
            {
                "sched_fifo_priority": Field(int, default=0, minimum=0, maximum=99),
                "cpu_affinity": Field(list, default=None, nullable=True),
                "gc_freeze": Field(bool, default=True),
                "lock_memory": Field(bool, default=False),
            }
        ),
        "logging": Section(
            {
                "level": Field(str, default="info", choices=("debug", "info", "warning", "error")),
                "stats_interval_s": Field(float, default=5.0, minimum=0.1),
                "warn_interval_s": Field(float, default=10.0, minimum=0.0),
            }
        ),
        "diag": Section(
            {
                # UDS diagnostics on ISO-TP (docs/diagnostics.md); needs the [diag] extra (can-isotp).
                "enabled": Field(bool, default=True),
                # SQLite DTC memory and calibration history; null: $STATE_DIRECTORY/diag.sqlite under
                # systemd (StateDirectory=), else kept in memory only (lost at exit).
                "store": Field(str, default=None, nullable=True, path=True),
                # SecurityAccess secret (mode 0600/0400); null: $CREDENTIALS_DIRECTORY/diag-secret
                # (LoadCredential= in the unit), else security access is refused.
                "secret_file": Field(str, default=None, nullable=True, path=True),
                "vin": Field(str, default="", check=lambda v: _ascii_id(v, 17, exact=True)),  # DID F190
                "serial_number": Field(str, default="", check=lambda v: _ascii_id(v, 16)),  # DID F18C
                "security_attempts": Field(int, default=3, minimum=1, maximum=10),
                "security_delay_s": Field(float, default=10.0, minimum=0.0, maximum=86400.0),
                "confirm_threshold": Field(int, default=5, minimum=1, maximum=255),  # failed reports (20 ms)
                "budget_us": Field(float, default=400.0, minimum=50.0, maximum=2000.0),  # per sample period
            }
        ),
        "run": Section(
            {
                "duration_s": Field(float, default=None, nullable=True, minimum=0.0),
                "stats_file": Field(str, default=None, nullable=True, path=True),
                # Wall seconds per controller second: > 1 runs the daemon's clock (timeouts,
                # timer-driven commands) in slow motion, for a bench in a slow emulated machine.
                "time_scale": Field(float, default=1.0, minimum=1.0, maximum=1000.0),
            }
        ),
    }
)


def _ascii_id(value: str, length: int, exact: bool = False) -> str | None:
    """Field check of an identifier a DID carries as ``length`` ASCII characters (empty: not set)."""
    if not value:
        return None
    if not value.isascii() or not value.isprintable():
        return f"must be printable ASCII, got {value!r}"
    if len(value) > length or (exact and len(value) != length):
        return f"must be {'' if exact else 'at most '}{length} characters, got {len(value)}"
    return None


MAX_CPUS = 4096  # the kernel's largest CPU set (CONFIG_NR_CPUS); a CPU absent on the machine is a warning at start


def _check_affinity(cpus: list[Any] | None) -> None:
    if cpus is None:
        return
    for i, cpu in enumerate(cpus):
        if not isinstance(cpu, int) or isinstance(cpu, bool) or not 0 <= cpu < MAX_CPUS:
            got = repr(cpu) if len(repr(cpu)) <= 24 else f"{repr(cpu)[:20]}..."
            raise ConfigError(f"realtime.cpu_affinity[{i}]", f"expected a CPU number 0..{MAX_CPUS - 1}, got {got}")


def _check_window(section: dict[str, Any]) -> None:
    problem = SupervisionConfig.from_settings(section).window.problem()
    if problem is not None:
        raise ConfigError(f"supervision.{problem[0]}", problem[1])


def _inline_gains_file(data: Any, base: pathlib.Path | None) -> Any:
    """``data`` with a ``controller.gains`` path replaced by the gains file's mapping."""
    controller = data.get("controller") if isinstance(data, dict) else None
    if not isinstance(controller, dict) or not isinstance(controller.get("gains"), str):
        return data
    gains = resolve_gains(controller["gains"], "controller.gains", base)
    return {**data, "controller": {**controller, "gains": gains}}


def parse_settings(data: Any, base: pathlib.Path | None = None) -> dict[str, Any]:
    """Validated daemon settings with defaults filled in (raises ConfigError).

    ``base``: the config file's folder, which a relative path in it (``controller.gains``, ``vehicle``, ``dbc``,
    ``diag.store``, ``diag.secret_file``, ``run.stats_file``) is taken from; None: as given.
    """
    settings = validate(_inline_gains_file(data, base), DAEMON_SCHEMA, base=base)
    _check_affinity(settings["realtime"]["cpu_affinity"])
    _check_window(settings["supervision"])
    gains = {k: v for k, v in settings["controller"]["gains"].items() if v is not None}
    gains["failsafe_step"] = float(settings["failsafe_step"])
    settings["controller"]["gains"] = gains  # make_params fills the law's tuned defaults
    return settings


def check_stats_file(settings: Mapping[str, Any], create: bool = False) -> None:
    """ConfigError naming ``run.stats_file`` when the daemon could not write it at its exit.

    ``create``: at the daemon's start, before the bus is opened, its folder is made and written in
    (``affosmc.base.config.output_file_problem``); without it (``check-config``) nothing is made.
    """
    path = settings["run"]["stats_file"]
    problem = output_file_problem(path, create) if path else None
    if problem:
        raise ConfigError("run.stats_file", f"{path}: {problem}")


def load_settings(path: str | pathlib.Path) -> dict[str, Any]:
    """Load and validate a daemon YAML file (raises ConfigError)."""
    return parse_settings(load_yaml(path), config_folder(path))


def _vehicle(settings: Mapping[str, Any]) -> dict[str, Any]:
    return vehicle.vehicle_setting(settings["vehicle"])


def supervision_config(settings: Mapping[str, Any]) -> SupervisionConfig:
    """The supervision settings with the rate limits of the vehicle file (``limits``)."""
    try:
        limits = vehicle.rate_limits(_vehicle(settings))
    except ValueError as exc:
        raise ConfigError("vehicle", f"{settings['vehicle']}: cannot use vehicle file: {exc}") from exc
    return SupervisionConfig.from_settings(settings["supervision"],
                                           accel_rate_limit_mps3=limits["body_jerk_max_mps3"],
                                           stroke_rate_limit_mps=limits["stroke_rate_max_mps"])


def controller_nominal(settings: Mapping[str, Any]) -> dict[str, Any]:
    """The controller's nominal car of validated settings (raises ConfigError naming ``vehicle``)."""
    path = settings["vehicle"]
    car = _vehicle(settings)
    try:
        return dict(vehicle.controller_nominal(car))
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise ConfigError("vehicle", f"{path}: cannot use vehicle file: {exc}") from exc


def controller_params(settings: Mapping[str, Any]) -> np.ndarray:
    """The firmware parameter array of validated settings (nominal car from ``vehicle``).

    Raises ConfigError naming ``vehicle`` or ``controller.gains`` when they cannot work.
    """
    nominal = controller_nominal(settings)
    try:
        return make_params(settings["controller"]["law"], nominal, settings["controller"]["gains"])
    except ValueError as exc:
        where, _, problem = str(exc).partition(": ")
        key = f"controller.{where}" if where.startswith("gains.") else "controller"
        raise ConfigError(key, problem or where) from exc
