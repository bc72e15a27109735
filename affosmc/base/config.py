"""Configuration files of the daemon and the emulator: loading and validation.

Both processes read YAML. Validation is declarative: a schema is a nested
dict of ``Field``s; ``validate`` walks it and raises ``ConfigError`` naming the
full key path (``controller.gains.mu``) and the problem. Unknown keys are
errors too, so a typo never silently falls back to a default. Callers exit
with ``affosmc.base.exits.EX_CONFIG`` (78) on a ``ConfigError``, so systemd does not restart a
daemon whose configuration can never work.

A key given twice in one mapping is an error naming the key and both lines (PyYAML would
keep the last silently). The ``bus`` section of both processes (:func:`bus_section`) passes
its keys to ``can.Bus()``, whose interfaces swallow unknown keyword arguments, so its keys are
checked against the chosen interface's constructor and python-can's common bus keys.
"""

from __future__ import annotations

import http.client
import importlib
import inspect
import json
import math
import os
import pathlib
import sys
import tempfile
import urllib.parse
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can
import yaml


class ConfigError(Exception):
    """A configuration value is missing, unknown, of the wrong type or out of range."""

    def __init__(self, path: str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem


@dataclass(frozen=True)
class Field:
    """One configuration value: its type, default and allowed range or choices."""

    kind: type | tuple[type, ...]
    default: Any = None
    required: bool = False
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[Any, ...] | None = None
    check: Callable[[Any], str | None] | None = None  # returns a problem or None
    nullable: bool = False
    path: bool = False  # a file's path: a relative one is taken from the config file's folder (``resolve_path``)


@dataclass(frozen=True)
class Section:
    """A nested mapping; ``open_keys`` lets any key through (python-can bus kwargs).

    ``check(values, path)`` runs on the validated section and raises ConfigError.
    """

    fields: Mapping[str, Field | Section] = field(default_factory=dict)
    open_keys: bool = False
    required: bool = False
    check: Callable[[Mapping[str, Any], str], None] | None = None


def _type_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    names = {bool: "true/false", int: "integer", float: "number", str: "string", list: "list", dict: "mapping"}
    return " or ".join(names.get(k, k.__name__) for k in kinds)


# An integer beyond a float's range cannot be compared with a limit as a number (OverflowError).
_LARGEST_NUMBER = sys.float_info.max


def resolve_path(value: str, base: pathlib.Path | None) -> str:
    """A path given in a configuration file: a relative one is taken from ``base``, the file's folder (not
    from the current directory, which a service manager or a shell may set anywhere); an absolute one, an
    empty one, SQLite's ``:memory:`` or any with ``base`` None (settings built in memory) is kept as given."""
    if base is None or not value or value == ":memory:" or pathlib.Path(value).is_absolute():
        return value
    return str(base / value)


def config_folder(path: str | pathlib.Path) -> pathlib.Path:
    """The folder relative paths in the configuration file ``path`` are taken from (absolute)."""
    return pathlib.Path(path).absolute().parent


def _check_value(path: str, spec: Field, value: Any, base: pathlib.Path | None = None) -> Any:
    if value is None:
        if spec.nullable:
            return None
        raise ConfigError(path, "must not be empty")
    kinds = spec.kind if isinstance(spec.kind, tuple) else (spec.kind,)
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > _LARGEST_NUMBER:
        raise ConfigError(path, f"out of range, got an integer of {len(str(abs(value)))} digits")
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if isinstance(value, bool) and bool not in kinds:
        raise ConfigError(path, f"expected {_type_name(spec.kind)}, got {value!r}")
    if not isinstance(value, kinds):
        raise ConfigError(path, f"expected {_type_name(spec.kind)}, got {type(value).__name__} {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(path, f"must be finite, got {value}")
    if spec.path and isinstance(value, str):
        value = resolve_path(value, base)
    if spec.choices is not None and value not in spec.choices:
        raise ConfigError(path, f"must be one of {', '.join(map(str, spec.choices))}; got {value!r}")
    number = float(value) if isinstance(value, (int, float)) else None
    if number is not None and spec.minimum is not None and number < spec.minimum:
        raise ConfigError(path, f"must be >= {spec.minimum}, got {value}")
    if number is not None and spec.maximum is not None and number > spec.maximum:
        raise ConfigError(path, f"must be <= {spec.maximum}, got {value}")
    if spec.check is not None:
        problem = spec.check(value)
        if problem:
            raise ConfigError(path, problem)
    return value


def validate(data: Any, schema: Section, path: str = "", base: pathlib.Path | None = None) -> dict[str, Any]:
    """A copy of ``data`` with defaults filled in; raises ConfigError on the first problem.

    ``base``: the folder of the file ``data`` was read from, for the relative paths of ``Field(path=True)``.
    """
    where = path or "(top level)"
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(where, f"expected a mapping, got {type(data).__name__}")
    out: dict[str, Any] = {}
    for key in data:
        if not isinstance(key, str):
            raise ConfigError(where, f"keys must be strings, got {key!r}")
        if key not in schema.fields and not schema.open_keys:
            known = ", ".join(schema.fields) or "none"
            raise ConfigError(f"{path}.{key}" if path else key, f"unknown key (known here: {known})")
    for key, spec in schema.fields.items():
        sub = f"{path}.{key}" if path else key
        if isinstance(spec, Section):
            if key not in data and spec.required:
                raise ConfigError(sub, "missing")
            out[key] = validate(data.get(key), spec, sub, base)
        elif key in data:
            out[key] = _check_value(sub, spec, data[key], base)
        elif spec.required:
            raise ConfigError(sub, "missing")
        else:
            out[key] = spec.default
    for key in data:
        if key not in schema.fields:
            out[key] = data[key]
    if schema.check is not None:
        schema.check(out, path)
    return out


# python-can's bus keys every interface accepts or that can.Bus() itself handles
# (can.util's bus configuration: interface, channel, bitrate, fd, data_bitrate, timing, state;
# BusABC: can_filters); receive_own_messages is declared by the bus sections below.
COMMON_BUS_KEYS = ("interface", "channel", "bitrate", "data_bitrate", "fd", "timing", "state", "can_filters",
                   "receive_own_messages")


def interface_parameters(interface: str) -> frozenset[str] | None:
    """Named constructor parameters of python-can's ``interface`` class; None when it cannot be loaded."""
    try:
        module_name, class_name = can.interfaces.BACKENDS[interface]
        cls = getattr(importlib.import_module(module_name), class_name)
        params = inspect.signature(cls.__init__).parameters.values()
    except Exception:  # a missing driver library: the bus will not open anyway (exit 69)
        return None
    named = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return frozenset(p.name for p in params if p.kind in named and p.name != "self")


def check_bus_keys(section: Mapping[str, Any], path: str, own_keys: frozenset[str] = frozenset(),
                   refused: Mapping[str, str] | None = None) -> None:
    """ConfigError naming the first key the chosen interface does not take (a typo would be ignored), a key
    of ``refused`` (key: why), or a value of ``state`` or ``can_filters`` python-can would refuse.

    ``own_keys`` are the section's keys that are this project's, not python-can's (``reconnect_s``).
    """
    for key, why in (refused or {}).items():
        if key in section:
            raise ConfigError(f"{path}.{key}", why)
    _check_state(section, path)
    if section.get("interface") == "remote":
        _check_hub_url(section.get("channel"), f"{path}.channel")
    if "can_filters" in section:
        _check_can_filters(section["can_filters"], f"{path}.can_filters")
    params = interface_parameters(str(section.get("interface")))
    if params is None:
        return
    allowed = params | set(COMMON_BUS_KEYS) | own_keys
    for key in section:
        if key not in allowed:
            raise ConfigError(f"{path}.{key}", f"not a parameter of python-can's {section['interface']} interface "
                              f"(it takes: {', '.join(sorted(allowed))})")


BUS_STATES = tuple(state.name for state in can.BusState)  # the names can.Bus() takes for ``state``


def _check_state(section: Mapping[str, Any], path: str) -> None:
    """``state``: python-can's BusState name; only ACTIVE, as both processes send on the bus."""
    if "state" not in section:
        return
    state = section["state"]
    if state not in BUS_STATES:
        raise ConfigError(f"{path}.state", f"must be one of python-can's bus states {', '.join(BUS_STATES)}, "
                                           f"got {state!r}")
    if state != "ACTIVE":
        raise ConfigError(f"{path}.state", f"must be ACTIVE (the default): the daemon and the emulator send on the "
                                           f"bus, which a {state} bus does not (PASSIVE is listen-only)")


def _check_hub_url(channel: Any, path: str) -> None:
    """The remote interface's channel: the hub's URL (``ws://HOST:PORT/``, or ``HOST:PORT``), as
    python-can-remote takes it."""
    if not isinstance(channel, str):
        raise ConfigError(path, f"the remote interface takes the hub's URL ws://HOST:PORT/, got "
                                f"{type(channel).__name__} {channel!r}")
    url = channel if "://" in channel else "ws://" + channel
    try:
        parts = urllib.parse.urlsplit(url)
        problem = None if parts.hostname else "no host"
        parts.port  # noqa: B018 - raises ValueError for a port that is not a number 0..65535
    except ValueError as exc:
        problem = str(exc)
    if problem is None and any(ord(c) <= 0x20 or ord(c) == 0x7F for c in url):
        problem = "a space or control character in it"
    if problem is not None:
        raise ConfigError(path, f"not a hub URL ws://HOST:PORT/ ({problem}): {channel!r}")


CAN_FILTER = Section(  # one entry of python-can's can_filters
    {
        "can_id": Field(int, required=True, minimum=0, maximum=0x1FFFFFFF),
        "can_mask": Field(int, required=True, minimum=0, maximum=0x1FFFFFFF),
        "extended": Field(bool, default=None, nullable=True),
    }
)


def _check_can_filters(filters: Any, path: str) -> None:
    """``can_filters``: null, or a list of ``{can_id, can_mask[, extended]}`` (python-can's receive filters)."""
    if filters is None:
        return
    if not isinstance(filters, list):
        raise ConfigError(path, f"expected a list of {{can_id, can_mask}} mappings, got {type(filters).__name__} "
                                f"{filters!r}")
    for i, entry in enumerate(filters):
        validate(entry, CAN_FILTER, f"{path}[{i}]")


# What can.Bus() raises for a value of the bus section that python-can or the interface refuses: a wrong type,
# a name or number outside its set, a malformed hub URL. An interface, driver, library, device or hub that is
# not there raises something else (OSError, can.CanError, ImportError, NameError): the bus is unavailable.
_BUS_VALUE_ERRORS = (TypeError, ValueError, http.client.InvalidURL)
_RECEIVED = (UnicodeError, json.JSONDecodeError)  # ValueErrors about what a device or hub sent, not a value


def bus_config_error(exc: BaseException, section: Mapping[str, Any], path: str = "bus") -> ConfigError | None:
    """The ConfigError naming ``path`` when ``exc`` from ``can.Bus(**section)`` is about a value of the section;
    None when the bus is not there (exit 69: it may come)."""
    if not isinstance(exc, _BUS_VALUE_ERRORS) or isinstance(exc, _RECEIVED):
        return None
    interface = section.get("interface")
    if interface == "pcan" and section.get("device_id") is not None and isinstance(exc, ValueError):
        return None  # python-can's pcan: no device of that ID is plugged in
    return ConfigError(path, f"python-can's {interface} interface refuses it: {type(exc).__name__}: {exc}")


def known_interface(name: str) -> str | None:
    """Field check: a python-can interface name."""
    valid = sorted(can.interfaces.VALID_INTERFACES)
    return None if name in valid else f"unknown python-can interface {name!r}; one of {', '.join(valid)}"


def bus_section(own: Mapping[str, Field] | None = None, refused: Mapping[str, str] | None = None) -> Section:
    """The ``bus`` section of a process's configuration: python-can's ``can.Bus()`` arguments.

    ``own`` adds keys of this project's (taken out before ``can.Bus()`` is called); ``refused`` names
    python-can keys the process sets itself, with why.
    """
    own = dict(own or {})
    own_keys = frozenset(own)
    refused = dict(refused or {})
    return Section(
        {
            "interface": Field(str, required=True, check=known_interface),
            "channel": Field((str, int), required=True),
            "receive_own_messages": Field(bool, default=False),
            **own,
        },
        open_keys=True,  # further python-can kwargs (bitrate, fd, ...), checked by check_bus_keys
        required=True,
        check=lambda section, path: check_bus_keys(section, path, own_keys, refused),
    )


class DuplicateKeyError(yaml.YAMLError):
    """A mapping names one key twice."""

    def __init__(self, key: Any, first_line: int, second_line: int) -> None:
        super().__init__(f"duplicate key {key!r} on lines {first_line} and {second_line}")
        self.key = key
        self.first_line = first_line
        self.second_line = second_line


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a key given twice in one mapping (YAML itself forbids it)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, int] = {}
        for key_node, _value in node.value:
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            try:
                if key in seen:
                    raise DuplicateKeyError(key, seen[key], line)
                seen[key] = line
            except TypeError:  # an unhashable key: SafeLoader reports it
                continue
        return super().construct_mapping(node, deep=deep)


def load_yaml(path: str | pathlib.Path) -> Any:
    """The parsed YAML of ``path``; a missing file or a syntax error is a ConfigError."""
    return parse_yaml(read_text(path), str(path))


def read_text(path: str | pathlib.Path) -> str:
    """The UTF-8 text of a configuration file; one that cannot be read, or is not UTF-8, is a ConfigError."""
    p = pathlib.Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        line = exc.object[:exc.start].count(b"\n") + 1
        raise ConfigError(f"{p}:{line}", f"not UTF-8 text (byte 0x{exc.object[exc.start]:02x})") from exc


def parse_yaml(text: str, source: str) -> Any:
    """The parsed YAML ``text`` of the file ``source``; a syntax error or a key given twice is a ConfigError
    naming ``source`` (and the line)."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except RecursionError as exc:
        raise ConfigError(source, "invalid YAML: nested too deeply") from exc
    except DuplicateKeyError as exc:
        raise ConfigError(source, str(exc)) from exc
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        raise ConfigError(where, f"invalid YAML: {getattr(exc, 'problem', exc)}") from exc


def existing_file(value: str) -> str | None:
    """Field check: the path names a readable file."""
    return None if pathlib.Path(value).is_file() else f"no such file {value!r}"


def _nearest_existing(folder: pathlib.Path) -> pathlib.Path:
    """``folder`` or the nearest of its parents that exists (a file, maybe)."""
    while True:
        try:
            if folder.exists() or folder == folder.parent:
                return folder
        except OSError:  # a parent this user may not search: the parent is what exists
            pass
        folder = folder.parent


def output_file_problem(path: str | pathlib.Path, create: bool = False) -> str | None:
    """Why a run could not write its output file ``path`` (a trace, the statistics), or None.

    Without ``create`` nothing is made and only what fails for any user is told (``check-config``
    may run as another user than the process, e.g. a systemd ``DynamicUser=``): a file where a
    folder of the path should be, ``path`` itself a folder, a read-only file system. With
    ``create`` (a process at its start, before the bus is opened) the folder is made, with its
    parents, as the write at the end would make it, and a probe file is written in it and removed.
    """
    target = pathlib.Path(path)
    folder = target.parent
    if target.is_dir():
        return f"{target} is a folder, not a file"
    existing = _nearest_existing(folder)
    if not existing.is_dir():
        return f"{existing} is a file, not a folder"
    try:
        read_only = bool(os.statvfs(existing).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    if read_only:
        return f"{existing} is on a read-only file system"
    if not create:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".probe", dir=folder)
    except OSError as exc:
        what = f"create folder {folder}" if not folder.is_dir() else f"write in folder {folder}"
        return f"cannot {what}: {exc.strerror or exc}"
    os.close(fd)
    os.unlink(probe)
    return None
