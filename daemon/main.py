"""``affosmc daemon --config FILE``: the controller daemon process.

Start-up order: load and validate the configuration (exit 78 on a bad one), build the
controller, compile and run the firmware step once on dummy data (JIT warm-up), apply the
real-time measures the system permits, open the bus (exit 69 when it is not there),
notify READY=1, then run the loop until SIGTERM/SIGINT or ``run.duration_s``; SIGHUP re-reads the
configuration (``affosmc.daemon.reload``: gains live, bus and DBC need a restart). At the end a
final fail-safe command goes out, STOPPING=1 is notified, the bus is closed and the run
statistics are written to ``run.stats_file``, whose folder was made and written in at the start
(a folder that cannot be written is a configuration error there, before the bus is opened).
Exit codes: 0 after a normal stop, 69 when the bus is unavailable or lost, 78 on a configuration
error, 1 after a stop whose ``run.stats_file`` could not be written (docs/daemon.md).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any

import can

from affosmc.base import realtime
from affosmc.base.config import ConfigError, bus_config_error
from affosmc.base.exits import EX_CONFIG, EX_FAIL, EX_UNAVAILABLE
from affosmc.base.logs import setup_logging
from affosmc.daemon.diag import store
from affosmc.daemon.diag.store import StoreBusyError
from affosmc.daemon.loop import (
    BusUnavailableError,
    DaemonCore,
    RunOptions,
    Stats,
    Stop,
    core_from_settings,
    write_stats,
)
from affosmc.daemon.loop import run as run_loop
from affosmc.daemon.notify import Notifier
from affosmc.daemon.reload import Reloader
from affosmc.daemon.settings import check_stats_file, load_settings
from affosmc.dbc import registry

_DIAG_MISSING = ""
try:  # the [diag] extra (can-isotp); without it the daemon runs without diagnostics
    from affosmc.daemon.diag import service as _diag_module
except ImportError as _exc:  # pragma: no cover - the test environment has the extra
    _DIAG_MISSING = str(_exc)
diag_service: Any = None if _DIAG_MISSING else _diag_module

LOG = logging.getLogger("affosmc.daemon")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE", help="daemon YAML configuration")


def open_bus(section: Mapping[str, Any], frame_ids: tuple[int, ...]) -> can.BusABC:
    """The configured python-can bus with receive filters for ``frame_ids``.

    Filters go to every interface: socketcan installs them in the kernel, others filter in
    python-can. Raises ConfigError naming ``bus`` when python-can refuses a value of the section (exit 78:
    a restart cannot help), BusUnavailableError when the bus is not there (exit 69).
    """
    kwargs = dict(section)
    kwargs.pop("reconnect_s", None)  # ours, not python-can's
    interface = kwargs.pop("interface")
    channel = kwargs.pop("channel")
    filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in frame_ids]
    try:
        return can.Bus(interface=interface, channel=channel, can_filters=filters, **kwargs)
    except Exception as exc:  # every driver raises its own kind
        refused = bus_config_error(exc, section)
        if refused is not None:
            raise refused from exc
        raise BusUnavailableError(f"cannot open {interface} bus {channel!r}: {exc}") from exc


def frame_ids(ctl: DaemonCore, diag: Any) -> tuple[int, ...]:
    """The IDs the bus lets through: the supervised messages and, with diagnostics on, its requests."""
    return ctl.sup.frame_ids + (diag.frame_ids if diag is not None else ())


def start_diagnostics(settings: Mapping[str, Any], ctl: DaemonCore, stats: Stats,
                      config_path: str | None) -> Any:
    """The diagnostic service (``diag`` section), or None when off or can-isotp is missing or not one it runs on."""
    if not settings["diag"]["enabled"]:
        return None
    if diag_service is None:
        LOG.warning("diag.enabled but can-isotp is not installed (pip install 'affosmc[diag]'): %s", _DIAG_MISSING)
        return None
    db = registry.load_file(settings["dbc"]) if settings.get("dbc") else None
    try:
        return diag_service.from_settings(settings, ctl, time.monotonic(), stats, config_path, db)
    except diag_service.transport.IsoTpIncompatibleError as exc:  # an upgrade moved what the port relies on
        LOG.error("diag.enabled but %s: running without diagnostics", exc)
        return None


def check_settings(settings: Mapping[str, Any]) -> DaemonCore:
    """The controller of validated ``settings``, after every check the daemon makes of them before it opens
    the bus; raises ConfigError. Nothing is compiled, opened or written: ``affosmc check-config`` runs it."""
    ctl = core_from_settings(settings)  # the car, the law and its gains, the DBC
    if settings["diag"]["enabled"] and diag_service is not None:  # start_diagnostics opens the store
        store.check_path(store.store_path(settings["diag"]["store"], os.environ))
    return ctl


def _prepare(settings: Mapping[str, Any]) -> DaemonCore:
    ctl = check_settings(settings)
    ctl.warm_up()
    return ctl


def _reload_hook(reloader: Reloader, notifier: Notifier, diag: Any = None) -> Callable[[DaemonCore], None]:
    """SIGHUP: RELOADING=1, re-read and apply the configuration, READY=1 (systemctl reload waits for it).

    The diagnostic service follows the law and car the reload applied (its calibration writes build on them).
    """
    def hook(ctl: DaemonCore) -> None:
        notifier.reloading()
        if reloader.reload(ctl) and diag is not None:
            diag.follow(reloader.settings)
        notifier.ready()
    return hook


def run(args: argparse.Namespace) -> int:
    try:
        settings = load_settings(args.config)
        check_stats_file(settings, create=True)  # now, not found at the exit with the run's statistics lost
        setup_logging(settings["logging"]["level"])
        ctl = _prepare(settings)
    except ConfigError as exc:
        print(f"affosmc: config error: {exc.path}: {exc.problem}", file=sys.stderr)
        return EX_CONFIG
    stop = Stop()
    stop.install()
    applied = _apply_realtime(settings["realtime"])
    notifier = Notifier()
    stats = Stats()
    try:
        diag = start_diagnostics(settings, ctl, stats, args.config)
    except ConfigError as exc:  # the diagnostic store's file cannot be used
        print(f"affosmc: config error: {exc.path}: {exc.problem}", file=sys.stderr)
        return EX_CONFIG
    except StoreBusyError as exc:  # held by another process: it may let go; systemd restarts on 69
        print(f"affosmc: diagnostic store unavailable: {exc}", file=sys.stderr)
        return EX_UNAVAILABLE
    try:
        bus = open_bus(settings["bus"], frame_ids(ctl, diag))
    except (BusUnavailableError, ConfigError) as exc:
        if isinstance(exc, ConfigError):
            print(f"affosmc: config error: {exc.path}: {exc.problem}", file=sys.stderr)
        else:
            print(f"affosmc: bus unavailable: {exc}", file=sys.stderr)
        if diag is not None:
            diag.close()
        return EX_CONFIG if isinstance(exc, ConfigError) else EX_UNAVAILABLE
    LOG.info("running law %s on %s (%s), real-time: %s", settings["controller"]["law"],
             settings["bus"]["channel"], settings["bus"]["interface"], ", ".join(applied) or "none")
    options = _run_options(settings, args.config, ctl, notifier, diag)
    notifier.ready()
    code = _serve(bus, ctl, options, stop, stats, notifier, diag)
    LOG.info("%s", stats.line(ctl))
    if options.stats_file:
        try:
            write_stats(options.stats_file, stats, ctl)
        except OSError as exc:  # written in at the start: a full disk, a folder gone since
            LOG.error("cannot write run.stats_file %s: %s", options.stats_file, exc.strerror or exc)
            # Not a silent 0 with the statistics asked for lost; not 78 either: the configuration
            # was good at the start (systemd restarts on 1, and a folder still unwritable is 78 then).
            code = code or EX_FAIL
    return code


def _apply_realtime(rt: Mapping[str, Any]) -> list[str]:
    """The ``realtime`` section's measures, as far as the system permits; the ones applied."""
    applied = realtime.apply(rt["sched_fifo_priority"], rt["cpu_affinity"], rt["lock_memory"])
    if rt["gc_freeze"]:
        realtime.freeze_heap()
    return applied


def _run_options(settings: dict[str, Any], config_path: str, ctl: DaemonCore, notifier: Notifier,
                 diag: Any) -> RunOptions:
    """What the loop needs from the settings, the notifier (watchdog, status, reload) and diagnostics."""
    run_opts = settings["run"]
    log_opts = settings["logging"]
    return RunOptions(
        duration_s=run_opts["duration_s"], stats_interval_s=log_opts["stats_interval_s"],
        warn_interval_s=log_opts["warn_interval_s"], stats_file=run_opts["stats_file"],
        disable_gc=settings["realtime"]["gc_freeze"],
        watchdog=notifier.watchdog if notifier.watchdog_interval_s > 0 else None,
        watchdog_interval_s=notifier.watchdog_interval_s, status=notifier.status,
        time_scale=run_opts["time_scale"], attachment=diag,
        reload=_reload_hook(Reloader(config_path, settings), notifier, diag),
        reopen=lambda: open_bus(settings["bus"], frame_ids(ctl, diag)),
        reconnect_s=settings["bus"]["reconnect_s"],
    )


def _serve(bus: can.BusABC, ctl: DaemonCore, options: RunOptions, stop: Stop, stats: Stats, notifier: Notifier,
           diag: Any) -> int:
    """The loop until stop; then STOPPING=1, the bus and diagnostics closed; the exit code."""
    code = 0
    try:
        run_loop(bus, ctl, options, stop, stats)
    except BusUnavailableError as exc:
        print(f"affosmc: bus unavailable: {exc}", file=sys.stderr)
        code = EX_UNAVAILABLE
    finally:
        notifier.stopping()
        try:
            bus.shutdown()
        except Exception as exc:  # closing a dead bus must not hide the exit code
            LOG.debug("bus shutdown: %s", exc)
            bus._is_shutdown = True  # python-can's flag: do not retry from __del__ at exit
        notifier.close()
        if diag is not None:
            diag.close()
    return code


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="affosmc daemon")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
