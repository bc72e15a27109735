"""The grid file of ``affosmc sweep`` and ``affosmc tune``: loading, validation, expansion.

A grid is the cross product roads x speeds x plant variants x seeds x laws, every run
``duration_s`` long. It is validated like every configuration of the project (schema of
``affosmc.base.config``): an unknown key, a wrong type or a value out of range raises a
``ConfigError`` naming the key path (``plants.loaded.load_kg``), and the commands exit 78.

    duration_s: 60            # simulated seconds per run
    settle_s: 2               # start of each run left out of the metrics
    roads: [C, D]             # ISO 8608 class A..E, bump, pothole
    speeds_kmh: [10, 20]
    plants:                   # name -> plant variant; a missing key keeps the vehicle file's value
      nominal: {}
      paper: {load_kg: 1800, damper_deviation: -0.10, friction_n: 75}
    seeds: [1, 2, 3]          # evaluation seeds (road phases and sensor noise)
    tuning_seeds: [101, 102]  # seeds ``affosmc tune`` scores on: disjoint from ``seeds``
    laws: [skyhook, osmc]     # the passive laws and active-skyhook always run as references
    gains:                    # optional overrides per law: a mapping, or a gains file
      osmc: {h_per_s: 12}
      affosmc: tuned/affosmc.yaml
    tune:                     # objective of ``affosmc tune`` (optional)
      metric: heave_rms_mps2
      worst_weight: 0.5

Paths in the file (gains files) are relative to the grid file's folder.
"""

from __future__ import annotations

import itertools
import math
import pathlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from affosmc.base.config import ConfigError, Field, Section, load_yaml, validate
from affosmc.base.gains import resolve_gains
from affosmc.base.laws import CONTROLLERS, PASSIVE, REFERENCE, make_params
from affosmc.base.vehicle import controller_nominal, load_vehicle
from affosmc.emulator import plant as P
from affosmc.emulator.road import KINDS
from affosmc.emulator.scenario import SEED_MAX, Scenario
from affosmc.emulator.settings import SCENARIO as EMULATOR_SCENARIO
from affosmc.tools.metrics import METRIC_KEYS

ROADS = tuple(k for k in KINDS if k != "flat")
LOAD_RANGE_KG = (1000.0, 3000.0)  # any car's; parse_grid checks the vehicle file's own curb..max range


def _sim_range(key: str) -> tuple[float, float]:
    """The range of ``affosmc sim``'s option (the emulator's scenario section): every grid run is one sim takes."""
    spec = EMULATOR_SCENARIO.fields[key]
    assert isinstance(spec, Field) and spec.minimum is not None and spec.maximum is not None
    return float(spec.minimum), float(spec.maximum)


SPEED_RANGE_KMH = _sim_range("speed_kmh")
DEVIATION_RANGE = _sim_range("damper_deviation")
FRICTION_RANGE_N = _sim_range("friction_n")
MIN_DURATION_S = 2 * Scenario.settle_s  # sim's --duration: more than twice its settle time
# Metrics the tuner can score: the comfort figures (lower is better) among the run metrics.
TUNE_METRICS = tuple(k for k in METRIC_KEYS if k.endswith(("_mps2", "_radps2")) and not k.startswith("tracking"))


def _list_of(kind: type, what: str, minimum: float | None = None, choices: Sequence[Any] | None = None,
             unique: bool = True, allow_empty: bool = False,
             maximum: float | None = None) -> Callable[[list[Any]], str | None]:
    """Field check of a list whose items are all ``kind`` (ints accepted for floats)."""

    def check(value: list[Any]) -> str | None:
        if not value and not allow_empty:
            return f"must list at least one {what}"
        for i, item in enumerate(value):
            ok = isinstance(item, kind) or (kind is float and isinstance(item, int))
            if isinstance(item, bool) or not ok:
                return f"item {i}: expected {what}, got {item!r}"
            if isinstance(item, float) and not math.isfinite(item):
                return f"item {i}: must be finite, got {item!r}"
            if minimum is not None and item < minimum:
                return f"item {i}: must be >= {minimum:g}, got {item!r}"
            if maximum is not None and item > maximum:
                return f"item {i}: must be <= {maximum:g}, got {item!r}"
            if choices is not None and item not in choices:
                return f"item {i}: {item!r} is not one of {', '.join(map(str, choices))}"
        if unique and len(set(value)) != len(value):
            return "lists an item twice"
        return None

    return check


def _per_corner(lo: float, hi: float) -> Callable[[Any], str | None]:
    """Field check: one number, or four (FL FR RL RR), each in [lo, hi]."""

    def check(value: float | list[Any]) -> str | None:
        items = value if isinstance(value, list) else [value]
        if isinstance(value, list) and len(value) != 4:
            return f"expected one number or 4 (FL FR RL RR), got {len(value)}"
        for item in items:
            if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item):
                return f"expected a finite number, got {item!r}"
            if not lo <= item <= hi:
                return f"must be in [{lo}, {hi}], got {item!r}"
        return None

    return check


PLANT_SCHEMA = Section({
    "load_kg": Field(float, default=None, nullable=True, minimum=LOAD_RANGE_KG[0], maximum=LOAD_RANGE_KG[1]),
    "damper_deviation": Field((float, list), default=None, nullable=True, check=_per_corner(*DEVIATION_RANGE)),
    "friction_n": Field((float, list), default=None, nullable=True, check=_per_corner(*FRICTION_RANGE_N)),
})

GRID_SCHEMA = Section({
    "duration_s": Field(float, default=60.0, minimum=1.0, maximum=3600.0),
    "settle_s": Field(float, default=2.0, minimum=0.0, maximum=60.0),
    "roads": Field(list, required=True, check=_list_of(str, "a road", choices=ROADS)),
    "speeds_kmh": Field(list, required=True, check=_list_of(float, "a speed in km/h", minimum=SPEED_RANGE_KMH[0],
                                                            maximum=SPEED_RANGE_KMH[1])),
    "plants": Section(open_keys=True, required=True),
    "seeds": Field(list, required=True, check=_list_of(int, "an integer seed", minimum=0, maximum=SEED_MAX)),
    "tuning_seeds": Field(list, default=[], check=_list_of(int, "an integer seed", minimum=0, maximum=SEED_MAX,
                                                           allow_empty=True)),
    "laws": Field(list, required=True, check=_list_of(str, "a law", choices=CONTROLLERS)),
    "gains": Section(open_keys=True),
    "tune": Section({
        "metric": Field(str, default="heave_rms_mps2", choices=TUNE_METRICS),
        "worst_weight": Field(float, default=0.5, minimum=0.0, maximum=100.0),
        "travel_penalty": Field(float, default=10.0, minimum=0.0),
    }),
})


@dataclass(frozen=True)
class Plant:
    """One plant variant; None keeps the vehicle file's value (curb mass, its deviation, its friction)."""

    name: str
    load_kg: float | None = None
    damper_deviation: float | tuple[float, ...] | None = None
    friction_n: float | tuple[float, ...] | None = None


@dataclass(frozen=True)
class Cell:
    """A grid cell: one road at one speed on one plant (every law and seed run in it)."""

    road: str
    speed_kmh: float
    plant: Plant


@dataclass
class Grid:
    """A validated grid file."""

    duration_s: float
    settle_s: float
    roads: tuple[str, ...]
    speeds_kmh: tuple[float, ...]
    plants: tuple[Plant, ...]
    seeds: tuple[int, ...]
    laws: tuple[str, ...]
    tuning_seeds: tuple[int, ...] = ()
    gains: dict[str, dict[str, float]] = field(default_factory=dict)
    tune: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def cells(self) -> list[Cell]:
        """Every cell, roads outermost, then speeds, then plants."""
        return [Cell(r, s, p) for r, s, p in itertools.product(self.roads, self.speeds_kmh, self.plants)]

    def all_laws(self) -> tuple[str, ...]:
        """The asked-for laws followed by the references every ratio and gap_closed needs."""
        return tuple(dict.fromkeys([*self.laws, *PASSIVE, REFERENCE]))


def _number_or_corners(value: Any) -> float | tuple[float, ...] | None:
    if value is None:
        return None
    if isinstance(value, list):
        return tuple(float(v) for v in value)
    return float(value)


def _plants(data: Mapping[str, Any], vehicle: dict[str, Any]) -> tuple[Plant, ...]:
    if not data:
        raise ConfigError("plants", "must name at least one plant variant (e.g. nominal: {})")
    lo, hi = P.total_mass_range_kg(vehicle)
    plants = []
    for name, raw in data.items():
        where = f"plants.{name}"
        spec = validate(raw, PLANT_SCHEMA, where)
        load = spec["load_kg"]
        if load is not None and not lo <= load <= hi:
            raise ConfigError(f"{where}.load_kg", f"must be {lo:g}..{hi:g} kg (the vehicle file's curb mass .. "
                                                  f"load.max_total_mass_kg), got {load:g}")
        plant = Plant(str(name), load, _number_or_corners(spec["damper_deviation"]),
                      _number_or_corners(spec["friction_n"]))
        try:  # what else the plant refuses (a load that lifts a wheel)
            P.build_plant_params(vehicle, load_kg=plant.load_kg, damper_deviation=plant.damper_deviation,
                                 friction_n=plant.friction_n)
        except ValueError as exc:
            raise ConfigError(where, f"the plant refuses it: {exc}") from exc
        plants.append(plant)
    return tuple(plants)


def check_gains(law: str, gains: Mapping[str, float], vehicle: Mapping[str, Any], where: str) -> None:
    """ConfigError naming ``where.<gain>`` when ``law`` refuses ``gains`` on the vehicle file's nominal car
    (``make_params``: each run would fail with it)."""
    try:
        make_params(law, controller_nominal(dict(vehicle)), gains)
    except ValueError as exc:
        key, _, problem = str(exc).partition(": ")
        if key.startswith("gains."):
            raise ConfigError(f"{where}.{key.removeprefix('gains.')}", problem) from exc
        raise ConfigError(where, str(exc)) from exc


def _gains(data: Mapping[str, Any], base: pathlib.Path, vehicle: dict[str, Any]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for law, value in data.items():
        if law not in CONTROLLERS:
            raise ConfigError(f"gains.{law}", f"unknown law; one of {', '.join(CONTROLLERS)}")
        out[law] = resolve_gains(value, f"gains.{law}", base)
        check_gains(law, out[law], vehicle, f"gains.{law}")
    return out


def parse_grid(data: Any, base: pathlib.Path | None = None, source: str = "",
               vehicle: dict[str, Any] | None = None) -> Grid:
    """A Grid from parsed YAML; raises ConfigError naming the key path. Plants and gains are checked
    against ``vehicle`` (default: the packaged vehicle file, the one the runs use)."""
    car = load_vehicle() if vehicle is None else vehicle
    spec = validate(data, GRID_SCHEMA)
    if spec["duration_s"] <= MIN_DURATION_S:
        raise ConfigError("duration_s", f"must be > {MIN_DURATION_S:g} s (as affosmc sim --duration: twice its "
                                        f"{Scenario.settle_s:g} s settle time), got {spec['duration_s']:g}")
    if spec["settle_s"] * 2.0 >= spec["duration_s"]:
        raise ConfigError("settle_s", f"must be < duration_s / 2 = {spec['duration_s'] / 2:g} s")
    overlap = sorted(set(spec["seeds"]) & set(spec["tuning_seeds"]))
    if overlap:
        raise ConfigError("tuning_seeds", f"must be disjoint from seeds (evaluation); both list {overlap}")
    return Grid(
        duration_s=spec["duration_s"], settle_s=spec["settle_s"], roads=tuple(spec["roads"]),
        speeds_kmh=tuple(float(s) for s in spec["speeds_kmh"]), plants=_plants(spec["plants"], car),
        seeds=tuple(spec["seeds"]), laws=tuple(spec["laws"]), tuning_seeds=tuple(spec["tuning_seeds"]),
        gains=_gains(spec["gains"], base or pathlib.Path.cwd(), car), tune=dict(spec["tune"]), source=source,
    )


def load_grid(path: str | pathlib.Path) -> Grid:
    """Load and validate a grid file (raises ConfigError)."""
    p = pathlib.Path(path)
    return parse_grid(load_yaml(p), p.parent, str(p))
