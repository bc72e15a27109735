"""The vehicle file: loading, checked number access and the controller's nominal model.

``affosmc/base/vehicle.yaml`` describes the car (Table 1 of the paper plus cited typical values).
The plant builds its full parameters from it (``emulator/plant.py``); the daemon and the
offline simulator take from it only the nominal per-corner model the controller uses. Keeping
this reader outside ``emulator/`` lets the daemon read the car without importing the plant.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from affosmc.base.config import ConfigError, parse_yaml, read_text

GRAVITY_MPS2 = 9.80665
PACKAGED = "affosmc/base/vehicle.yaml"  # how errors name the packaged file


@functools.lru_cache(maxsize=8)
def _parse(text: str, source: str) -> Any:
    return parse_yaml(text, source)


def _packaged_text() -> str:
    return resources.files("affosmc.base").joinpath("vehicle.yaml").read_text("utf-8")


def load_vehicle(path: str | Path | None = None) -> dict[str, Any]:
    """Vehicle parameters from a YAML file (default: the packaged ``vehicle.yaml``).

    The file is read every time; its parse is cached by content (a simulator run would
    otherwise spend more time in the YAML parser than in a second of simulation), and the
    caller gets its own copy. It is read as every configuration file is
    (``affosmc.base.config.load_yaml``): a file that cannot be read, is not YAML or gives a key
    twice raises ConfigError naming the file (and the line); a top level that is not a mapping
    or a key the packaged file does not have raises ValueError.
    """
    if path is None:
        data = copy.deepcopy(_parse(_packaged_text(), PACKAGED))
    else:
        data = copy.deepcopy(_parse(read_text(path), str(path)))
    if not isinstance(data, dict):
        raise ValueError("vehicle: top level must be a mapping")
    if path is not None:
        check_keys(data)
    return data


def vehicle_setting(path: str | Path | None) -> dict[str, Any]:
    """The vehicle file a configuration's ``vehicle`` key names (None: the packaged one), as the daemon and
    the emulator read it: anything wrong with the file is a ConfigError naming ``vehicle``."""
    try:
        return load_vehicle(path)
    except ConfigError as exc:
        raise ConfigError("vehicle", f"{exc.path}: {exc.problem}") from exc
    except ValueError as exc:
        raise ConfigError("vehicle", f"{path}: cannot use vehicle file: {exc}") from exc


def check_keys(data: dict[str, Any]) -> None:
    """Every section and key of ``data`` is one the packaged ``vehicle.yaml`` has (ValueError naming the first
    that is not): a misspelled key would otherwise leave its value at a default, or unused, without a word."""
    reference = _parse(_packaged_text(), PACKAGED)
    _check_keys(data, reference, "")


# Keys older vehicle files have that nothing reads any more: the one value still taken (what happens
# anyway, so an older file keeps working) and why any other is an error.
RETIRED_KEYS = {
    "stepper.initial_step": (4, "not read: a run starts with the steppers at step 4 in the simulator and the "
                                "emulator alike (emulator.hil.START_STEP); remove it"),
}


def _check_keys(node: Any, reference: Any, where: str) -> None:
    if not isinstance(reference, dict) or node is None:  # an empty section: the plant's own checks decide
        return
    if not isinstance(node, dict):
        raise ValueError(f"vehicle: '{where}' must be a mapping, got {type(node).__name__}")
    for key in node:
        path = f"{where}.{key}" if where else str(key)
        if path in RETIRED_KEYS:
            value, why = RETIRED_KEYS[path]
            if node[key] == value and not isinstance(node[key], bool):
                continue
            raise ValueError(f"vehicle: key '{path}' is {why}, got {node[key]!r}")
        if key not in reference:
            known = ", ".join(map(str, reference))
            raise ValueError(f"vehicle: unknown key '{path}' (known here: {known})")
        _check_keys(node[key], reference[key], path)


def number(vehicle: dict[str, Any], key: str, lo: float | None = 0.0, lo_open: bool = True,
         hi: float | None = None) -> float:
    """Number at dotted ``key``; ValueError naming the key when missing or out of range."""
    node: Any = vehicle
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ValueError(f"vehicle: missing key '{key}'")
        node = node[part]
    if isinstance(node, bool) or not isinstance(node, (int, float)) or not math.isfinite(node):
        raise ValueError(f"vehicle: key '{key}' must be a finite number, got {node!r}")
    val = float(node)
    if lo is not None and (val <= lo if lo_open else val < lo):
        raise ValueError(f"vehicle: key '{key}' must be {'>' if lo_open else '>='} {lo}, got {val}")
    if hi is not None and val > hi:
        raise ValueError(f"vehicle: key '{key}' must be <= {hi}, got {val}")
    return val


def per_corner(value: float | np.ndarray | Sequence[float], name: str, lo: float, lo_open: bool
                ) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(4, float(arr))
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite scalar or 4 values (FL FR RL RR), got {value!r}")
    if np.any(arr <= lo) if lo_open else np.any(arr < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {arr.tolist()}")
    return arr


def axle(vehicle: dict[str, Any], key: str) -> np.ndarray:
    """Per-corner array from a front/rear pair of keys 'suspension.{front,rear}.<key>'."""
    f = number(vehicle, f"suspension.front.{key}")
    r = number(vehicle, f"suspension.rear.{key}")
    return np.array([f, f, r, r])


def curb(vehicle: dict[str, Any]) -> dict[str, Any]:
    """Curb-load quantities shared by the builders."""
    m = number(vehicle, "geometry.curb_mass_kg")
    wb = number(vehicle, "geometry.wheelbase_m")
    tf = number(vehicle, "geometry.track_front_m")
    tr = number(vehicle, "geometry.track_rear_m")
    ff = number(vehicle, "geometry.front_weight_fraction", hi=0.9)
    mwf = number(vehicle, "mass.unsprung_front_kg")
    mwr = number(vehicle, "mass.unsprung_rear_kg")
    # Per axle in Python floats (the same operations as on the per-corner arrays, without numpy's
    # overhead for four elements): static tyre load and sprung mass of one corner.
    weight = m * GRAVITY_MPS2
    ft_front = weight * ff / 2.0
    ft_rear = weight * (1.0 - ff) / 2.0
    ms_front = ft_front / GRAVITY_MPS2 - mwf
    ms_rear = ft_rear / GRAVITY_MPS2 - mwr
    if ms_front <= 0.0 or ms_rear <= 0.0:
        raise ValueError("vehicle: key 'mass.unsprung_front_kg'/'mass.unsprung_rear_kg' exceeds the corner load")
    mw = np.array([mwf, mwf, mwr, mwr])
    ft_static = np.array([ft_front, ft_front, ft_rear, ft_rear])
    ms_corner = np.array([ms_front, ms_front, ms_rear, ms_rear])
    ms = float(ms_corner.sum())  # numpy's summation order
    a_s = (ms_rear + ms_rear) * wb / ms  # sprung CG behind the front axle
    x_behind = np.array([0.0, 0.0, wb, wb])
    y_left = np.array([tf / 2, -tf / 2, tr / 2, -tr / 2])
    return {"m": m, "wb": wb, "mw": mw, "ft_static": ft_static, "ms_corner": ms_corner, "ms": ms,
            "a_s": a_s, "x_behind": x_behind, "y_left": y_left,
            "t": np.array([tf, tf, tr, tr])}


def nominal_corner_params(vehicle: dict[str, Any]) -> dict[str, Any]:
    """Per-corner quantities of the controller's nominal model (curb load, no deviation).

    Keys: ``sprung_mass_kg`` (4), ``wheel_rate_npm`` (4, spring at the wheel),
    ``installation_ratio`` (4), ``valve_lag_s`` (float), ``unsprung_mass_kg`` (4),
    ``tyre_rate_npm`` (4), ``x_fwd_m`` and ``y_left_m`` (4, corner positions about the sprung CG),
    ``arb_rate_npm`` (4, anti-roll bar at the wheel on the axle's deflection difference, as the plant's),
    ``roll_inertia_kgm2`` and ``pitch_inertia_kgm2`` (the curb sprung body's).
    """
    c = curb(vehicle)
    kt = number(vehicle, "tyre.radial_stiffness_npm")
    arb = np.array(arb_rates(vehicle))
    return {
        "sprung_mass_kg": c["ms_corner"].copy(),
        "wheel_rate_npm": axle(vehicle, "wheel_rate_npm"),
        "installation_ratio": axle(vehicle, "installation_ratio"),
        "valve_lag_s": number(vehicle, "damper.valve_lag_s"),
        "unsprung_mass_kg": c["mw"].copy(),
        "tyre_rate_npm": np.full(4, kt),
        "x_fwd_m": c["a_s"] - c["x_behind"],
        "y_left_m": c["y_left"].copy(),
        "arb_rate_npm": arb,
        "roll_inertia_kgm2": number(vehicle, "mass.roll_inertia_kgm2"),
        "pitch_inertia_kgm2": number(vehicle, "mass.pitch_inertia_kgm2"),
    }


def arb_rates(vehicle: dict[str, Any]) -> list[float]:
    """The anti-roll bars as rates at the wheel (N/m on the axle's deflection difference), per corner:
    roll stiffness (N m/rad) / track^2."""
    rates = []
    for end in ("front", "rear"):
        roll = number(vehicle, f"suspension.{end}.arb_roll_stiffness_nmprad", lo=0.0, lo_open=False)
        track = number(vehicle, f"geometry.track_{end}_m")
        rates += [roll / (track * track)] * 2
    return rates


def controller_nominal(vehicle: dict[str, Any]) -> dict[str, Any]:
    """The nominal model in the form ``firmware_model.make_params`` takes (curb load, new dampers)."""
    nom = nominal_corner_params(vehicle)
    return {
        "mass_kg": nom["sprung_mass_kg"],
        "wheel_rate_npm": nom["wheel_rate_npm"],
        "ratio": nom["installation_ratio"],
        "valve_lag_s": nom["valve_lag_s"],
        "x_fwd_m": nom["x_fwd_m"],
        "y_left_m": nom["y_left_m"],
        "unsprung_mass_kg": nom["unsprung_mass_kg"],
        "tyre_rate_npm": nom["tyre_rate_npm"],
        "arb_rate_npm": nom["arb_rate_npm"],
        "roll_inertia_kgm2": nom["roll_inertia_kgm2"],
        "pitch_inertia_kgm2": nom["pitch_inertia_kgm2"],
    }


def rate_limits(vehicle: dict[str, Any]) -> dict[str, float]:
    """The ``limits`` section: ``body_jerk_max_mps3`` and ``stroke_rate_max_mps`` (defaults when absent)."""
    node = vehicle.get("limits")
    if node is None:
        return {"body_jerk_max_mps3": 2500.0, "stroke_rate_max_mps": 5.0}
    return {"body_jerk_max_mps3": number(vehicle, "limits.body_jerk_max_mps3"),
            "stroke_rate_max_mps": number(vehicle, "limits.stroke_rate_max_mps")}
