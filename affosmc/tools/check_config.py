"""``affosmc check-config FILE``: validate a daemon, emulator, vehicle or grid file.

An emulator configuration has a top-level ``scenario`` key (or another key only the
emulator has, such as ``stepper`` or ``faults``); a vehicle file (``affosmc example-config
vehicle``) a ``geometry`` or ``suspension`` section; a sweep/tune grid ``roads``, ``laws`` or
``plants``; anything else is checked as a daemon configuration (``affosmc.daemon.settings``).
Prints ``ok`` and exits 0, or prints one line ``affosmc: config error: <key.path>: <problem>``
and exits 78 (EX_CONFIG). No numba kernel is compiled and no bus is opened.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Mapping
from typing import Any

from affosmc.base.config import ConfigError, load_yaml
from affosmc.base.exits import EX_CONFIG
from affosmc.daemon.loop import core_from_settings
from affosmc.daemon.settings import load_settings
from affosmc.emulator import settings as emulator_settings
from affosmc.tools.sweep.grid import load_grid

LOG = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="daemon, emulator, vehicle or grid YAML file")


# Top-level keys only an emulator configuration has (``scenario`` is the documented marker).
EMULATOR_KEYS = ("scenario", "stepper", "faults", "truth", "trace_file", "start_delay_s", "wait_for_daemon",
                 "wait_timeout_s", "late_tolerance_s")


# Top-level keys of a vehicle file and of a grid file that no daemon or emulator configuration has.
VEHICLE_KEYS = ("geometry", "suspension", "tyre", "bump_stop")
GRID_KEYS = ("roads", "laws", "plants", "speeds_kmh", "tuning_seeds")


def kind_of(data: Any) -> str:
    """``"emulator"``, ``"vehicle"`` or ``"grid"`` by the top-level keys only they have, else ``"daemon"``."""
    if not isinstance(data, Mapping):
        return "daemon"
    if "bus" not in data and any(key in data for key in VEHICLE_KEYS):  # before the emulator: it has a stepper too
        return "vehicle"
    if any(key in data for key in EMULATOR_KEYS):
        return "emulator"
    if "bus" not in data and any(key in data for key in GRID_KEYS):
        return "grid"
    return "daemon"


def check(path: str) -> str:
    """The kind of configuration ``path`` holds; raises ConfigError when it is invalid."""
    data = load_yaml(path)
    kind = kind_of(data)
    if kind == "emulator":
        emulator_settings.load_settings(path)
    elif kind == "vehicle":
        emulator_settings.check_vehicle(path)  # every key known, and the plant, sensors and steppers build
    elif kind == "grid":
        load_grid(path)
    else:
        core_from_settings(load_settings(path))  # builds every codec: no bus, no JIT
    return kind


def run(args: argparse.Namespace) -> int:
    try:
        kind = check(args.file)
    except ConfigError as exc:
        print(f"affosmc: config error: {exc.path}: {exc.problem}", file=sys.stderr)
        return EX_CONFIG
    print("ok" if kind in ("daemon", "emulator") else f"ok ({kind} file)")
    LOG.debug("%s: %s configuration", args.file, kind)
    return 0
