"""The emulator's configuration schema and its loader.

A documented example ships as ``config/emulator.example.yaml``; ``docs/emulator.md``
explains every key. The scenario keys have the meaning and the defaults of
``affosmc.emulator.scenario.Scenario``; ``load_settings``/``parse_settings`` raise
``ConfigError`` naming the key path (``scenario.speed_kmh``, ``faults[2].message``).
"""

from __future__ import annotations

import argparse
import math
import pathlib
from typing import Any, NamedTuple

import numpy as np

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
from affosmc.base.vehicle import PACKAGED, vehicle_setting
from affosmc.dbc import registry
from affosmc.emulator import plant, sensors, stepper
from affosmc.emulator.faults import ALL, EMULATOR_MESSAGES, GARBAGE_KINDS, KIND_KEYS, KINDS
from affosmc.emulator.scenario import Scenario
from affosmc.emulator.trace import trace_paths

ROADS = ("A", "B", "C", "D", "E", "bump", "pothole")
SPEED_MAX_KMH = 200.0  # km/h, kept from EmuTruth's old speed field (204.75 km/h); VehicleMotion's reaches 655.34
_DEF = Scenario()

SCENARIO = Section(
    {
        "road": Field(str, default=_DEF.road, choices=ROADS),
        "speed_kmh": Field(float, default=_DEF.speeds_kmh[0], minimum=1.0, maximum=SPEED_MAX_KMH),
        "duration_s": Field(float, default=_DEF.duration_s, minimum=0.01, maximum=86400.0),
        "seed": Field(int, default=_DEF.seed, minimum=0),
        "load_kg": Field(float, default=_DEF.load_kg, minimum=1000.0, maximum=3000.0),
        "damper_deviation": Field(float, default=_DEF.damper_deviation, minimum=-0.9, maximum=1.0),
        "friction_n": Field(float, default=_DEF.friction_n, minimum=0.0, maximum=1000.0),
    }
)

EMULATOR_SCHEMA = Section(
    {
        "bus": bus_section(),
        "vehicle": Field(str, default=None, nullable=True, check=existing_file, path=True),
        "scenario": SCENARIO,
        "stepper": Section(
            {
                "timeout_s": Field(float, default=None, nullable=True, minimum=0.001, maximum=10.0),
                "failsafe_step": Field(int, default=None, nullable=True, minimum=0, maximum=8),
                "counter_max_gap": Field(int, default=2, minimum=1, maximum=14),
            }
        ),
        "truth": Field(bool, default=True),
        "trace_file": Field(str, default=None, nullable=True, path=True),
        "start_delay_s": Field(float, default=0.0, minimum=0.0, maximum=3600.0),
        "wait_for_daemon": Field(bool, default=False),
        "wait_timeout_s": Field(float, default=30.0, minimum=0.01, maximum=3600.0),
        "late_tolerance_s": Field(float, default=0.0005, minimum=0.0, maximum=1.0),
        "catch_up_factor": Field(float, default=4.0, minimum=1.0, maximum=1000.0),
        # Wall seconds per plant second: > 1 plays the scenario in slow motion (a bench in a
        # slow emulated machine); the plant, its sensors and steppers keep their own time.
        "time_scale": Field(float, default=1.0, minimum=1.0, maximum=1000.0),
        "realtime": Section(
            {
                "sched_fifo_priority": Field(int, default=0, minimum=0, maximum=99),  # 0 = normal scheduling
            }
        ),
        "faults": Field(list, default=[]),
    }
)

_FAULT_COMMON = {
    "kind": Field(str, required=True, choices=KINDS),
    "start_s": Field(float, default=0.0, minimum=0.0),
    "duration_s": Field(float, default=None, nullable=True, minimum=0.0),
}
_FAULT_KEYS = {
    "message": Field(str, default=None, nullable=True, choices=(*EMULATOR_MESSAGES, ALL)),
    "jump": Field(int, default=5, minimum=1, maximum=registry.COUNTER_MODULO - 1),
    "signal": Field(str, default=ALL),
    "value": Field(float, default=None, nullable=True),
    "dlc": Field(int, default=None, nullable=True, minimum=0, maximum=8),
    "rate_hz": Field(float, default=100.0, minimum=0.0, maximum=20000.0),
    "kinds": Field(list, default=list(GARBAGE_KINDS)),
    "seed": Field(int, default=0, minimum=0),
    "probability": Field(float, default=1.0, minimum=0.0, maximum=1.0),
}


def parse_fault(entry: Any, path: str) -> dict[str, Any]:
    """One validated ``faults`` entry (the keys its kind takes, defaults filled in)."""
    if not isinstance(entry, dict):
        raise ConfigError(path, f"expected a mapping with a 'kind', got {type(entry).__name__}")
    kind = entry.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"{path}.kind", f"must be one of {', '.join(KINDS)}; got {kind!r}")
    schema = Section({**_FAULT_COMMON, **{k: _FAULT_KEYS[k] for k in KIND_KEYS[kind]}})
    fault = validate(entry, schema, path)
    if "message" in KIND_KEYS[kind] and fault["message"] is None and kind != "silence":
        raise ConfigError(f"{path}.message", f"missing: one of {', '.join(EMULATOR_MESSAGES)} or all")
    if kind == "implausible" and fault["signal"] != ALL:
        _check_signal(fault, path)
    if kind == "garbage":
        for i, name in enumerate(fault["kinds"]):
            if name not in GARBAGE_KINDS:
                raise ConfigError(f"{path}.kinds[{i}]", f"must be one of {', '.join(GARBAGE_KINDS)}; got {name!r}")
        if not fault["kinds"]:
            raise ConfigError(f"{path}.kinds", "must not be empty")
    return fault


def _check_signal(fault: dict[str, Any], path: str) -> None:
    names = [fault["message"]] if fault["message"] != ALL else list(EMULATOR_MESSAGES)
    signals = {s for name in names for s in registry.spec(name).signals}
    if fault["signal"] not in signals:
        raise ConfigError(f"{path}.signal", f"no signal {fault['signal']!r} in {', '.join(names)}")


def parse_settings(data: Any, base: pathlib.Path | None = None) -> dict[str, Any]:
    """Validated emulator settings with defaults filled in (raises ConfigError).

    ``base``: the config file's folder, which a relative path in it (``vehicle``, ``trace_file``) is taken
    from; None: as given.
    """
    settings = validate(_road_in_any_case(data), EMULATOR_SCHEMA, base=base)
    settings["faults"] = [parse_fault(entry, f"faults[{i}]") for i, entry in enumerate(settings["faults"])]
    build_models(settings)  # the plant of the scenario builds: before any bus is opened
    return settings


def _road_in_any_case(data: Any) -> Any:
    """``scenario.road`` in any case, as ``affosmc sim --road`` takes it (``d`` is ``D``, ``Bump`` ``bump``)."""
    scenario = data.get("scenario") if isinstance(data, dict) else None
    if not isinstance(scenario, dict) or not isinstance(scenario.get("road"), str):
        return data
    road = scenario["road"]
    for kind in ROADS:
        if road.strip().lower() == kind.lower():
            return {**data, "scenario": {**scenario, "road": kind}}
    return data


class Models(NamedTuple):
    """What the emulator builds from its settings and the vehicle file."""

    vehicle: dict[str, Any]  # the vehicle file, its stepper section with the config's ``stepper`` overrides
    plant: np.ndarray  # with the scenario's load, damper deviation and friction
    sensors: np.ndarray
    steppers: np.ndarray


_BUILD_ERRORS = (ValueError, KeyError, TypeError, IndexError, AttributeError)


def build_models(settings: dict[str, Any], vehicle: dict[str, Any] | None = None) -> Models:
    """The plant, sensors and steppers of validated ``settings`` (``vehicle``: instead of the settings' file).

    Raises ConfigError naming ``scenario.load_kg`` when the load is outside the vehicle file's curb mass ..
    ``load.max_total_mass_kg``, or ``vehicle`` when the file cannot build them with the scenario.
    """
    name = settings["vehicle"] or PACKAGED
    car = dict(vehicle) if vehicle is not None else vehicle_setting(settings["vehicle"])
    sc = settings["scenario"]
    overrides = {k: v for k, v in settings["stepper"].items() if k in ("timeout_s", "failsafe_step") and v is not None}
    try:
        car["stepper"] = {**(car.get("stepper") or {}), **overrides}
        lo, hi = plant.total_mass_range_kg(car)
        if lo > hi:
            raise ValueError(f"vehicle: key 'geometry.curb_mass_kg' {lo:g} is above load.max_total_mass_kg {hi:g}")
        plant.build_plant_params(car)  # the file's own values too (its damper section): a sweep's plants use them
        sensor_params, stepper_params = sensors.build_sensor_params(car), stepper.build_stepper_params(car)
    except _BUILD_ERRORS as exc:
        raise _unusable(name, exc) from exc
    if not lo <= sc["load_kg"] <= hi:
        raise ConfigError("scenario.load_kg", f"must be {lo:g}..{hi:g} kg with the vehicle file {name} (its curb "
                                              f"mass .. load.max_total_mass_kg), got {sc['load_kg']:g}")
    try:
        p = plant.build_plant_params(car, load_kg=sc["load_kg"], damper_deviation=sc["damper_deviation"],
                                     friction_n=sc["friction_n"])
    except _BUILD_ERRORS as exc:
        raise _unusable(name, exc, f" with scenario.load_kg {sc['load_kg']:g}") from exc
    return Models(car, p, sensor_params, stepper_params)


def _unusable(name: str, exc: Exception, at: str = "") -> ConfigError:
    what = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
    return ConfigError("vehicle", f"{name}: cannot use vehicle file{at}: {what}")


def check_vehicle(path: str | None) -> None:
    """The vehicle file builds the plant at every load it allows (its curb mass and load.max_total_mass_kg),
    the sensors and the steppers (raises ConfigError naming ``vehicle``)."""
    if path is None:
        return
    car = vehicle_setting(path)
    try:
        plant.build_plant_params(car)
        sensors.build_sensor_params(car)
        stepper.build_stepper_params(car)
        full = plant.total_mass_range_kg(car)[1]
    except _BUILD_ERRORS as exc:
        raise _unusable(path, exc) from exc
    try:
        plant.build_plant_params(car, load_kg=full)
    except _BUILD_ERRORS as exc:
        raise _unusable(path, exc, f" at its load.max_total_mass_kg {full:g}") from exc


def trace_file_problem(path: str, create: bool = False) -> str | None:
    """Why the trace file ``path`` (its .npz and .json) could not be written at the end of a run, or None.

    ``create``: at the emulator's start, the folder made and a file written in it
    (``affosmc.base.config.output_file_problem``); without it (``check-config``) nothing is made.
    """
    npz, summary = trace_paths(path)
    problem = output_file_problem(npz, create) or output_file_problem(summary)
    return f"{path}: {problem}" if problem else None


def check_trace_file(settings: dict[str, Any], create: bool = False) -> None:
    """ConfigError naming ``trace_file`` when the run could not write it (see ``trace_file_problem``)."""
    problem = trace_file_problem(settings["trace_file"], create) if settings["trace_file"] else None
    if problem:
        raise ConfigError("trace_file", problem)


def load_settings(path: str | pathlib.Path) -> dict[str, Any]:
    """Load and validate an emulator YAML file (raises ConfigError)."""
    return parse_settings(load_yaml(path), config_folder(path))


def scenario_of(settings: dict[str, Any]) -> Scenario:
    """The Scenario for the emulator's ``scenario`` section (one speed)."""
    sc = settings["scenario"]
    return Scenario(road=sc["road"], speeds_kmh=(sc["speed_kmh"],), duration_s=sc["duration_s"], seed=sc["seed"],
                    load_kg=sc["load_kg"], damper_deviation=sc["damper_deviation"], friction_n=sc["friction_n"])


def parse_fault_option(text: str) -> dict[str, Any]:
    """``--fault KIND[:key=value,...]`` as a raw fault entry (validated by ``parse_fault``)."""
    kind, _, rest = text.partition(":")
    entry: dict[str, Any] = {"kind": kind.strip()}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError("fault", f"expected key=value, got {item!r}")
        entry[key.strip()] = _scalar(value.strip(), key.strip())
    return entry


def fault_arg(text: str) -> dict[str, Any]:
    """An argparse type: ``--fault KIND[:key=value,...]`` as a validated fault entry (``parse_fault``),
    so that a bad one is a usage error naming the option, not a configuration error."""
    try:
        return parse_fault(parse_fault_option(text), "fault")
    except ConfigError as exc:
        where = exc.path.removeprefix("fault").lstrip(".")
        raise argparse.ArgumentTypeError(f"{text}: {f'{where}: ' if where else ''}{exc.problem}") from None


def duration_arg(text: str) -> float:
    """An argparse type: ``--duration`` in the range of ``scenario.duration_s``."""
    spec = SCENARIO.fields["duration_s"]
    assert isinstance(spec, Field) and spec.minimum is not None and spec.maximum is not None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and spec.minimum <= value <= spec.maximum):
        raise argparse.ArgumentTypeError(f"must be {spec.minimum:g}..{spec.maximum:g} s, got {text}")
    return value


def _scalar(value: str, key: str) -> Any:
    if key == "kinds":
        return [v for v in value.split("+") if v]
    if key in ("message", "signal"):
        return value
    for conv in (int, float):
        try:
            return conv(value)
        except ValueError:
            pass
    return None if value in ("null", "none", "") else value
