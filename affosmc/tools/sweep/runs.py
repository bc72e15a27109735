"""Runs of a sweep: what one closed-loop run is, its storage key, and a batch of them computed.

A run is one law on one cell (road, speed, plant variant) with one seed: exactly one
``affosmc sim`` run. ``compute_batch`` prepares each run the way ``affosmc sim`` does
(``tools.sim.prepare_run``), runs the whole batch in ONE compiled call
(``emulator.closed_loop.closed_loop_batch``, which calls the simulator's own kernel per run,
so the numbers are bit for bit those of ``affosmc sim``) and returns one metrics row per run.
A Dask task is one batch, so the per-task overhead is spread over many short runs.

The key of a run is a hash of its scenario, of the arrays it runs with (the law's parameter
array, its tuned gains of ``affosmc.base.laws`` and the grid's overrides merged, on the nominal
car of the vehicle file; the plant's parameter array), the vehicle file and the kernel sources
(the hash that names the numba cache folder, plus this module's and the simulator's source), so a
stored row is reused only while everything that made it is unchanged.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import cache
from typing import Any

import numpy as np

import affosmc
from affosmc.base.laws import make_params
from affosmc.base.vehicle import controller_nominal, load_vehicle
from affosmc.emulator import plant as P
from affosmc.emulator.closed_loop import closed_loop_batch
from affosmc.emulator.scenario import Scenario
from affosmc.emulator.trace import N_T
from affosmc.tools import sim
from affosmc.tools.sim import finish_run, prepare_run

from .grid import Cell, Grid, Plant

KEY_VERSION = 2  # bump when the row format changes


@dataclass(frozen=True)
class RunSpec:
    """One run, every plant value explicit (the vehicle file's values filled in)."""

    road: str
    speed_kmh: float
    plant: str
    load_kg: float
    damper_deviation: float | tuple[float, ...]
    friction_n: float | tuple[float, ...]
    seed: int
    law: str
    duration_s: float
    settle_s: float
    gains: tuple[tuple[str, float], ...] = ()

    def scenario(self) -> Scenario:
        """The ``affosmc sim`` scenario of this run (one speed)."""
        return Scenario(road=self.road, speeds_kmh=(self.speed_kmh,), duration_s=self.duration_s, seed=self.seed,
                        load_kg=self.load_kg, damper_deviation=self.damper_deviation,
                        friction_n=self.friction_n,
                        settle_s=self.settle_s, gains=dict(self.gains))

    def batch_group(self) -> tuple[Any, ...]:
        """Runs of one group have arrays of the same shapes and stack into one batch."""
        return (self.road, self.speed_kmh, self.duration_s)

    def describe(self) -> str:
        return (f"{self.law} road {self.road} {self.speed_kmh:g} km/h plant {self.plant} seed {self.seed}")


def _vehicle_value(vehicle: Mapping[str, Any], section: str, key: str) -> Any:
    return vehicle[section][key]


def resolve_plant(plant: Plant, vehicle: Mapping[str, Any]) -> tuple[float, Any, Any]:
    """Load, damper deviation and friction of a plant variant, the vehicle file's where unset."""
    load = plant.load_kg if plant.load_kg is not None else float(_vehicle_value(vehicle, "geometry", "curb_mass_kg"))
    dev: Any = plant.damper_deviation
    if dev is None:
        raw = _vehicle_value(vehicle, "damper", "deviation")
        dev = tuple(float(v) for v in raw) if isinstance(raw, list) else float(raw)
    fric: Any = plant.friction_n
    if fric is None:
        raw = _vehicle_value(vehicle, "damper", "friction_n")
        fric = tuple(float(v) for v in raw) if isinstance(raw, list) else float(raw)
    if isinstance(dev, tuple) and len(set(dev)) == 1:
        dev = dev[0]
    if isinstance(fric, tuple) and len(set(fric)) == 1:
        fric = fric[0]
    return float(load), dev, fric


def cell_specs(grid: Grid, cell: Cell, seeds: Sequence[int], laws: Sequence[str],
               gains: Mapping[str, Mapping[str, float]], vehicle: Mapping[str, Any]) -> list[RunSpec]:
    """Every run of one cell: laws x seeds."""
    load, dev, fric = resolve_plant(cell.plant, vehicle)
    return [RunSpec(cell.road, cell.speed_kmh, cell.plant.name, load, dev, fric, seed, law, grid.duration_s,
                    grid.settle_s, tuple(sorted(gains.get(law, {}).items())))
            for seed in seeds for law in laws]


def grid_specs(grid: Grid, vehicle: Mapping[str, Any], seeds: Sequence[int] | None = None) -> list[RunSpec]:
    """Every run of a grid (the asked-for laws and the references), on ``seeds`` (default: the grid's)."""
    chosen = grid.seeds if seeds is None else seeds
    return [s for cell in grid.cells() for s in cell_specs(grid, cell, chosen, grid.all_laws(), grid.gains, vehicle)]


@cache
def code_hash() -> str:
    """Hash of everything a stored row depends on in code: the kernel sources (the numba cache
    folder's hash), the simulator module that prepares a run and this module."""
    digest = hashlib.sha256(affosmc._sources_hash().encode())
    for path in (pathlib.Path(__file__), pathlib.Path(sim.__file__)):  # how a run is prepared and measured
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def vehicle_hash(vehicle: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(vehicle, sort_keys=True, default=str).encode()).hexdigest()[:16]


def params_hash(spec: RunSpec, vehicle: Mapping[str, Any], memo: dict[Any, str] | None = None) -> str:
    """Hash of the parameter arrays a run computes with: the law's (its tuned gains and the run's
    overrides merged, on the vehicle file's nominal car) and the plant's (raises ValueError as
    ``make_params`` and the plant do)."""
    memo = {} if memo is None else memo
    ctrl_key = ("ctrl", spec.law, spec.gains)
    if ctrl_key not in memo:
        ctrl = make_params(spec.law, controller_nominal(dict(vehicle)), dict(spec.gains))
        memo[ctrl_key] = hashlib.sha256(ctrl.tobytes()).hexdigest()
    plant_key = ("plant", repr((spec.load_kg, spec.damper_deviation, spec.friction_n)))
    if plant_key not in memo:
        p = P.build_plant_params(dict(vehicle), load_kg=spec.load_kg, damper_deviation=spec.damper_deviation,
                                 friction_n=spec.friction_n)
        memo[plant_key] = hashlib.sha256(p.tobytes()).hexdigest()
    return hashlib.sha256((memo[ctrl_key] + memo[plant_key]).encode()).hexdigest()[:16]


def run_key(spec: RunSpec, vehicle_digest: str, params_digest: str, code_digest: str | None = None) -> str:
    """Storage key of a run: its scenario, law, gains, the arrays it runs with, the vehicle and the code."""
    body = {"v": KEY_VERSION, "spec": asdict(spec), "params": params_digest, "vehicle": vehicle_digest,
            "code": code_digest or code_hash()}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:32]


@cache
def _packaged_vehicle() -> dict[str, Any]:
    return load_vehicle()


def spec_columns(spec: RunSpec) -> dict[str, Any]:
    """The identity columns of a run's row."""
    dev, fric = spec.damper_deviation, spec.friction_n
    return {
        "road": spec.road, "speed_kmh": spec.speed_kmh, "plant": spec.plant, "load_kg": spec.load_kg,
        "damper_deviation": list(dev) if isinstance(dev, tuple) else dev,
        "friction_n": list(fric) if isinstance(fric, tuple) else fric,
        "seed": spec.seed, "controller": spec.law, "duration_s": spec.duration_s,
        "gains": dict(spec.gains),
    }


def compute_batch(specs: Sequence[RunSpec], vehicle: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """Metrics rows of ``specs`` (one batch group), computed in one compiled call."""
    if not specs:
        return []
    car = dict(vehicle) if vehicle is not None else _packaged_vehicle()
    groups = {s.batch_group() for s in specs}
    if len(groups) != 1:
        raise ValueError(f"a batch must share road, speed and duration, got {sorted(groups)}")
    memo: dict[Any, np.ndarray] = {}  # one road and one set of sensor errors per seed, shared by its laws
    runs = [prepare_run(s.law, s.speed_kmh, s.scenario(), car, memo) for s in specs]
    n = runs[0].n_samples
    ctrl = np.stack([r.ctrl for r in runs])
    x = np.stack([r.x for r in runs])
    p = np.stack([r.p for r in runs])
    road = np.stack([r.road for r in runs])
    stepper_state = np.stack([r.stepper_state for r in runs])
    errors = np.stack([r.errors for r in runs])
    trace = np.zeros((len(runs), n, N_T))
    closed_loop_batch(n, ctrl, x, p, road, runs[0].stepper_params, stepper_state, runs[0].sensor_params,
                      errors, trace)
    rows = []
    for b, (spec, prepared) in enumerate(zip(specs, runs, strict=True)):
        metrics, _ = finish_run(prepared, trace[b], spec.law, spec.speed_kmh, spec.scenario())
        rows.append({**spec_columns(spec), **metrics})
    return rows


def warm_up() -> None:
    """Compile, or load from the numba cache, every kernel a batch uses (once per process)."""
    spec = RunSpec("D", 20.0, "warm", 1410.0, 0.0, 75.0, 0, "affosmc", 1.0, 0.2)
    compute_batch([spec, RunSpec(**{**asdict(spec), "law": "passive-soft"})])
