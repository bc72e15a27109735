"""``affosmc check-config FILE``: validate a daemon or emulator configuration file.

An emulator configuration has a top-level ``scenario`` key (or another key only the
emulator has, such as ``stepper`` or ``faults``); anything else is checked as a daemon
configuration (``affosmc.daemon.settings``). Prints ``ok`` and exits 0, or prints
one line ``affosmc: config error: <key.path>: <problem>`` and exits 78 (EX_CONFIG). No
numba kernel is compiled and no bus is opened.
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
from affosmc.daemon.settings import parse_settings
from affosmc.emulator import settings as emulator_settings

LOG = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="daemon or emulator YAML configuration")


# Top-level keys only an emulator configuration has (``scenario`` is the documented marker).
EMULATOR_KEYS = ("scenario", "stepper", "faults", "truth", "trace_file", "start_delay_s", "wait_for_daemon",
                 "wait_timeout_s", "late_tolerance_s")


def kind_of(data: Any) -> str:
    """``"emulator"`` for a mapping with a top-level ``scenario`` (or other emulator-only) key, else ``"daemon"``."""
    if isinstance(data, Mapping) and any(key in data for key in EMULATOR_KEYS):
        return "emulator"
    return "daemon"


def check(path: str) -> str:
    """The kind of configuration ``path`` holds; raises ConfigError when it is invalid."""
    data = load_yaml(path)
    kind = kind_of(data)
    if kind == "emulator":
        emulator_settings.load_settings(path)
    else:
        core_from_settings(parse_settings(data))  # builds every codec: no bus, no JIT
    return kind


def run(args: argparse.Namespace) -> int:
    try:
        kind = check(args.file)
    except ConfigError as exc:
        print(f"affosmc: config error: {exc.path}: {exc.problem}", file=sys.stderr)
        return EX_CONFIG
    print("ok")
    LOG.debug("%s: %s configuration", args.file, kind)
    return 0
