"""SIGHUP (``systemctl reload affosmc``): re-read the configuration, apply what can change live.

Live (from the next sample set on): the law and its gains (``controller``), ``failsafe_step``,
the nominal car (``vehicle``) and ``logging.level``. Fixed at start, reported as needing a
restart and left as they run: everything else (``bus``, ``dbc``, ``supervision``, ``realtime``,
``run``, the logging intervals). A file that does not validate changes nothing: one log line
names the key and the running configuration stays.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

from affosmc.base.config import ConfigError
from affosmc.daemon.loop import DaemonCore
from affosmc.daemon.settings import controller_params, load_settings

LOG = logging.getLogger("affosmc.daemon")

LIVE_KEYS = ("controller", "failsafe_step", "vehicle", "logging.level")


def flatten(settings: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"bus.channel": "can0", ...}``: every leaf of validated settings by its key path."""
    out: dict[str, Any] = {}
    for key, value in settings.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, path + "."))
        else:
            out[path] = value
    return out


def changed_keys(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """Key paths whose value differs between two validated settings, in order."""
    a, b = flatten(old), flatten(new)
    return [k for k in dict.fromkeys([*a, *b]) if a.get(k, _MISSING) != b.get(k, _MISSING)]


_MISSING = object()


def is_live(key: str) -> bool:
    return any(key == live or key.startswith(live + ".") for live in LIVE_KEYS)


class Reloader:
    """Holds the running settings; ``reload(ctl)`` re-reads ``path`` and applies the live part."""

    def __init__(self, path: str, settings: dict[str, Any]) -> None:
        self.path = path
        self.settings = settings

    def reload(self, ctl: DaemonCore) -> bool:
        """True when the file was valid (whatever it changed); never raises."""
        try:
            new = load_settings(self.path)
            params = controller_params(new)
        except ConfigError as exc:
            LOG.error("reload: config error: %s: %s; keeping the running configuration", exc.path, exc.problem)
            return False
        except Exception:  # a file no check foresaw must not take the running loop down
            LOG.exception("reload: %s could not be read as a configuration; keeping the running configuration",
                          self.path)
            return False
        changed = changed_keys(self.settings, new)
        live = [k for k in changed if is_live(k)]
        fixed = [k for k in changed if not is_live(k)]
        if live:
            ctl.reconfigure(params, new["controller"]["law"], new["failsafe_step"])
            logging.getLogger().setLevel(new["logging"]["level"].upper())
            for key in ("controller", "failsafe_step", "vehicle"):
                self.settings[key] = new[key]
            self.settings["logging"]["level"] = new["logging"]["level"]
        if fixed:
            LOG.warning("reload: %s changed: needs a restart (systemctl restart affosmc); still running the old "
                        "value%s", ", ".join(fixed), "s" if len(fixed) > 1 else "")
        LOG.info("reload: %s", f"applied {', '.join(live)} from the next sample set" if live else
                 "no live setting changed")
        return True
