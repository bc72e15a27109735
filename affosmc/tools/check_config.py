"""``affosmc check-config FILE``: validate a daemon, emulator, vehicle or grid file.

A vehicle file (``affosmc example-config vehicle``) has a ``geometry`` or ``suspension`` section and no
``bus``; a sweep/tune grid ``roads``, ``laws`` or ``plants`` and no ``bus``. Anything else is checked as
the configuration of the process whose schema knows more of its top-level keys: an emulator's has keys
only the emulator has (``scenario``, ``stepper``, ``faults``, ...), a daemon's keys only the daemon has
(``controller``, ``run``, ``diag``, ...); so a stray key of the other process's is named as the process
reading the file names it. On a tie the daemon's (the unit's ExecStartPre checks the daemon's file).
Each is checked as the process that reads it checks it before it opens the bus
(``affosmc.daemon.main.check_settings``, ``affosmc.emulator.settings``); a vehicle file as both
processes check the vehicle file of their config. Prints ``ok`` and exits 0, or prints one line
``affosmc: config error: <key.path>: <problem>`` and exits 78 (EX_CONFIG). No numba kernel is
compiled, no bus is opened and no file or folder is made: of ``run.stats_file`` and
``trace_file`` what fails for any user is told (a file where the path needs a folder, a folder
named as the file, a read-only file system); the process itself makes the folder and writes in it
at its start.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Mapping
from typing import Any

from affosmc.base.config import ConfigError, load_yaml
from affosmc.base.exits import EX_CONFIG
from affosmc.daemon.main import check_settings
from affosmc.daemon.settings import DAEMON_SCHEMA, check_stats_file, load_settings, parse_settings
from affosmc.emulator import settings as emulator_settings
from affosmc.tools.sweep.grid import load_grid

LOG = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="daemon, emulator, vehicle or grid YAML file")


# Top-level keys of a vehicle file and of a grid file that no daemon or emulator configuration has.
VEHICLE_KEYS = ("geometry", "suspension", "tyre", "bump_stop")
GRID_KEYS = ("roads", "laws", "plants", "speeds_kmh", "tuning_seeds")


def kind_of(data: Any) -> str:
    """``"vehicle"``, ``"grid"``, ``"emulator"`` or ``"daemon"`` by the top-level keys (the module doc)."""
    if not isinstance(data, Mapping):
        return "daemon"
    if "bus" not in data and any(key in data for key in VEHICLE_KEYS):  # before the emulator: it has a stepper too
        return "vehicle"
    if "bus" not in data and any(key in data for key in GRID_KEYS):
        return "grid"
    # each schema's unknown keys among the file's: a key only the other process has counts against it
    as_daemon = sum(key not in DAEMON_SCHEMA.fields for key in data)
    as_emulator = sum(key not in emulator_settings.EMULATOR_SCHEMA.fields for key in data)
    if as_emulator < as_daemon:
        return "emulator"
    return "daemon"


# The daemon's configuration a vehicle file is checked in (its bus is never opened).
VEHICLE_CHECK_DAEMON = {"bus": {"interface": "virtual", "channel": "check-config"}, "diag": {"enabled": False}}


def check(path: str) -> str:
    """The kind of configuration ``path`` holds; raises ConfigError when it is invalid."""
    data = load_yaml(path)
    kind = kind_of(data)
    if kind == "emulator":
        settings = emulator_settings.load_settings(path)  # the plant, sensors and steppers of its scenario build
        emulator_settings.check_trace_file(settings)
    elif kind == "vehicle":
        emulator_settings.check_vehicle(path)  # every key known, and the plant, sensors and steppers build
        check_settings(parse_settings({**VEHICLE_CHECK_DAEMON, "vehicle": path}))  # the daemon's nominal car
    elif kind == "grid":
        load_grid(path)
    else:
        settings = load_settings(path)
        check_settings(settings)  # builds every codec: no bus, no JIT
        check_stats_file(settings)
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
