"""The ``affosmc`` command: one console script, one subcommand per tool.

Each subcommand lives in its own module with ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs,
so ``affosmc check-config`` starts without compiling any numba kernel.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import os
import sys
from collections.abc import Sequence

from affosmc.base.exits import EX_FAIL, EX_INTERRUPTED, EX_OK, EX_USAGE, PipeClosedAfterVerdictError

# subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("affosmc.tools.sim", "offline ride simulation: plant + firmware in lockstep, as fast as possible"),
    "bench": ("affosmc.tools.bench", "emulator + daemon as two processes on one bus, comfort table at the end"),
    "daemon": ("affosmc.daemon.main", "the controller daemon (systemd Type=notify)"),
    "emulator": ("affosmc.emulator.process", "the hardware-in-the-loop emulator process"),
    "inspect": ("affosmc.tools.inspect", "decode a candump -L log: counts, rates, errors, comfort metrics"),
    "replay": ("affosmc.tools.replay", "feed a log's sensor frames through the daemon's step code"),
    "check-config": ("affosmc.tools.check_config", "validate a daemon or emulator configuration file"),
    "busload": ("affosmc.dbc.busload", "worst-case bus load of the DBC at 500 kbit/s"),
    "diag": ("affosmc.tools.diag.cli", "UDS tester: identification, DTCs, DIDs, calibration, actuator test"),
    "sweep": ("affosmc.tools.sweep.command", "every law on a grid of scenarios, on Dask; resumes where it stopped"),
    "tune": ("affosmc.tools.tune.command", "Optuna search of a law's gains over a grid file; the study resumes"),
    "unit": ("affosmc.tools.files", "print the systemd unit, ExecStart= pointing at this affosmc"),
    "example-config": ("affosmc.tools.files", "print an example configuration: car, daemon, emulator or vehicle"),
}
# The commands that check something (exit 1 when it fails): a closed pipe before their verdict is a failure.
CHECKS = frozenset({"bench", "replay", "busload", "sweep", "tune", "diag"})


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="affosmc", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"affosmc {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_module, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def version() -> str:
    """The installed distribution's version."""
    try:
        return importlib.metadata.version("affosmc")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


def _run(name: str, rest: list[str]) -> int:
    module = importlib.import_module(COMMANDS[name][0])
    if hasattr(module, "add_arguments"):
        sub = argparse.ArgumentParser(prog=f"affosmc {name}", description=COMMANDS[name][1])
        if hasattr(module, "add_command_arguments"):  # one module serving several commands
            module.add_command_arguments(name, sub)
        else:
            module.add_arguments(sub)
        args = sub.parse_args(rest)
        args.command = name
        return int(module.run(args) or 0)
    return int(module.main(rest) or 0)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if argv[:1] == ["--version"]:
        print(f"affosmc {version()}")
        return EX_OK
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        parser.parse_args(argv)  # prints help or the usage error and exits
        return EX_USAGE
    code: int | None = None
    try:
        code = _run(argv[0], argv[1:])
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's final flush
        return code
    except KeyboardInterrupt:  # Ctrl-C where the command has no handler of its own (e.g. while it loads)
        print(f"affosmc {argv[0]}: interrupted", file=sys.stderr)
        return EX_INTERRUPTED
    except BrokenPipeError as exc:
        # The reader went away (`affosmc inspect run.log | head`): said nothing about. Point stdout at
        # /dev/null so that the interpreter's last flush does not fail again. The status is the
        # command's own when it had one (it returned, or it was printing its verdict); else a check
        # cut off before its verdict failed (1), and a report is done (0).
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        if code is not None:
            return code
        if isinstance(exc, PipeClosedAfterVerdictError):
            return exc.status
        return EX_FAIL if argv[0] in CHECKS else EX_OK

if __name__ == "__main__":
    sys.exit(main())
