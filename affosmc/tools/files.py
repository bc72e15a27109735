"""``affosmc unit`` and ``affosmc example-config NAME``: the files an installation needs, from the package.

A wheel carries the systemd unit, the car's daemon configuration and the example
configurations as package data, so an installation from a wheel needs no source tree:

    affosmc unit > /etc/systemd/system/affosmc.service
    affosmc example-config car > /etc/affosmc/affosmc.yaml

``unit`` writes the absolute path of the running ``affosmc`` into ``ExecStart=`` and
``ExecStartPre=`` (``--exec PATH`` for another one).
"""

from __future__ import annotations

import argparse
import importlib.resources
import shutil
import sys
from pathlib import Path

from affosmc.base.exits import EX_OK

UNIT_EXEC = "/opt/affosmc/.venv/bin/affosmc"  # the affosmc command in the unit as committed

# name -> (package, resource, what it is)
EXAMPLES: dict[str, tuple[str, str, str]] = {
    "car": ("affosmc.daemon", "systemd/affosmc.yaml", "the daemon on the car (can0): /etc/affosmc/affosmc.yaml"),
    "daemon": ("affosmc.examples", "daemon.example.yaml", "every daemon key with its default (bench, vcan0)"),
    "emulator": ("affosmc.examples", "emulator.example.yaml", "every emulator key with its default"),
    "vehicle": ("affosmc.base", "vehicle.yaml", "the vehicle file: plant and the controller's nominal model"),
}


def resource_text(package: str, name: str) -> str:
    """A package data file's text."""
    return importlib.resources.files(package).joinpath(name).read_text(encoding="utf-8")


def unit_text(executable: str) -> str:
    """The systemd unit with ``executable`` as the affosmc command."""
    return resource_text("affosmc.daemon", "systemd/affosmc.service").replace(UNIT_EXEC, executable)


def running_executable() -> str:
    """The absolute path of the ``affosmc`` console script that runs, else the one on PATH."""
    argv0 = Path(sys.argv[0])
    if argv0.name == "affosmc" and argv0.is_file():
        return str(argv0.absolute())
    found = shutil.which("affosmc")
    return str(Path(found).absolute()) if found else UNIT_EXEC


def _absolute(text: str) -> str:
    """systemd takes only an absolute ExecStart= path."""
    if not Path(text).is_absolute():
        raise argparse.ArgumentTypeError(f"must be an absolute path (systemd needs one), got {text!r}; "
                                         f"e.g. {Path(text).absolute()}")
    return text


def add_command_arguments(command: str, parser: argparse.ArgumentParser) -> None:
    if command == "unit":
        parser.add_argument("--exec", metavar="PATH", default=None, type=_absolute,
                            help="the affosmc executable for ExecStart=, an absolute path (default: this one)")
    else:
        parser.add_argument("name", choices=tuple(EXAMPLES),
                            help="; ".join(f"{k}: {v[2]}" for k, v in EXAMPLES.items()))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_command_arguments("example-config", parser)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "command", "") == "unit":
        sys.stdout.write(unit_text(args.exec or running_executable()))
    else:
        package, name, _what = EXAMPLES[args.name]
        sys.stdout.write(resource_text(package, name))
    return EX_OK
