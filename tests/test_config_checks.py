"""The one config loader: duplicated YAML keys and python-can bus keys are errors naming the key."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import pytest

from affosmc.base.config import ConfigError, load_yaml
from affosmc.base.exits import EX_CONFIG, EX_UNAVAILABLE
from affosmc.daemon.loop import core_from_settings
from affosmc.daemon.settings import parse_settings
from affosmc.emulator.settings import parse_settings as parse_emulator_settings

ROOT = Path(__file__).resolve().parents[1]


def test_duplicated_top_level_key_names_the_key_and_both_lines(tmp_path: Path) -> None:
    path = tmp_path / "d.yaml"
    path.write_text("bus: {interface: virtual, channel: x}\ncontroller:\n  law: osmc\nfailsafe_step: 6\n"
                    "controller:\n  law: affosmc\n")
    with pytest.raises(ConfigError, match=r"duplicate key 'controller' on lines 2 and 5"):
        load_yaml(path)


def test_duplicated_nested_and_flow_keys_are_errors(tmp_path: Path) -> None:
    nested = tmp_path / "n.yaml"
    nested.write_text("controller:\n  gains:\n    mu: 1\n    mu: 2\n")
    with pytest.raises(ConfigError, match=r"duplicate key 'mu' on lines 3 and 4"):
        load_yaml(nested)
    flow = tmp_path / "f.yaml"
    flow.write_text("bus: {channel: a, channel: b}\n")
    with pytest.raises(ConfigError, match=r"duplicate key 'channel' on lines 1 and 1"):
        load_yaml(flow)


def test_same_key_in_different_mappings_is_fine(tmp_path: Path) -> None:
    path = tmp_path / "ok.yaml"
    path.write_text("a: {x: 1}\nb: {x: 2}\n")
    assert load_yaml(path) == {"a": {"x": 1}, "b": {"x": 2}}


def test_check_config_exits_78_on_a_duplicate(tmp_path: Path) -> None:
    path = tmp_path / "d.yaml"
    path.write_text("bus: {interface: virtual, channel: x}\nfailsafe_step: 6\nfailsafe_step: 7\n")
    res = subprocess.run([sys.executable, "-m", "affosmc", "check-config", str(path)], capture_output=True,
                         text=True, timeout=60, cwd=ROOT)
    assert res.returncode == EX_CONFIG
    assert "duplicate key 'failsafe_step' on lines 2 and 3" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize("parse", [parse_settings, parse_emulator_settings])
def test_misspelt_bus_key_is_named(parse: object) -> None:
    with pytest.raises(ConfigError, match=r"^bus\.recieve_own_messages: not a parameter of python-can's socketcan"):
        parse({"bus": {"interface": "socketcan", "channel": "can0", "recieve_own_messages": True}})  # type: ignore[operator]


def test_interface_and_common_bus_keys_pass() -> None:
    s = parse_settings({"bus": {"interface": "socketcan", "channel": "can0", "local_loopback": False,
                                "bitrate": 500000, "fd": False, "ignore_rx_error_frames": True}})
    assert s["bus"]["local_loopback"] is False
    s = parse_settings({"bus": {"interface": "virtual", "channel": "x", "rx_queue_size": 100}})
    assert s["bus"]["rx_queue_size"] == 100
    with pytest.raises(ConfigError, match=r"^bus\.local_loopback: not a parameter of python-can's virtual"):
        parse_settings({"bus": {"interface": "virtual", "channel": "x", "local_loopback": False}})


def _vehicle_text() -> str:
    return (ROOT / "affosmc" / "base" / "vehicle.yaml").read_text()


@pytest.mark.parametrize(("text", "problem"), [
    ("geometry: [\n", r"vehicle\.yaml:2: invalid YAML"),
    (_vehicle_text().replace("  wheelbase_m: 2.730", "  wheelbase_m: 2.730\n  wheelbase_m: 0.5", 1),
     r"vehicle\.yaml: duplicate key 'wheelbase_m' on lines \d+ and \d+"),
], ids=["invalid-yaml", "duplicate-key"])
def test_a_vehicle_file_is_read_as_every_config_file(text: str, problem: str, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Invalid YAML or a key given twice in the vehicle file: the same config error naming ``vehicle`` from
    the emulator, the daemon and check-config of either, never a traceback or the last value silently."""
    from affosmc.emulator import process
    from affosmc.tools import check_config

    car = tmp_path / "vehicle.yaml"
    car.write_text(text)
    lines = []
    for kind, parse in (("emulator", parse_emulator_settings),
                        ("daemon", lambda d: core_from_settings(parse_settings(d)))):  # as the daemon starts
        with pytest.raises(ConfigError) as err:
            check_config.check(str(_config(tmp_path, kind, car)))
        assert err.value.path == "vehicle" and re.search(problem, err.value.problem), err.value
        lines.append(str(err.value))
        data = {"bus": {"interface": "virtual", "channel": "x"}, "vehicle": str(car)}
        with pytest.raises(ConfigError) as err:
            parse(data)
        lines.append(str(err.value))
    assert len(set(lines)) == 1, lines
    assert process.main(["--config", str(_config(tmp_path, "emulator", car))]) == EX_CONFIG
    assert capsys.readouterr().err.strip() == f"affosmc emulator: config error: {lines[0]}"


def _config(folder: Path, kind: str, car: Path) -> Path:
    path = folder / f"{kind}.yaml"
    marker = "scenario: {duration_s: 0.1}\n" if kind == "emulator" else "failsafe_step: 6\n"
    path.write_text(f"bus: {{interface: virtual, channel: x}}\nvehicle: {car}\n{marker}")
    return path


VIRTUAL = {"interface": "virtual", "channel": "x"}


@pytest.mark.parametrize("parse", [parse_settings, parse_emulator_settings])
@pytest.mark.parametrize(("state", "problem"), [
    ("passive", r"must be one of python-can's bus states ACTIVE, PASSIVE, ERROR, got 'passive'"),
    (1, r"must be one of python-can's bus states"),
    ("PASSIVE", r"must be ACTIVE .*listen-only"),
    ("ERROR", r"must be ACTIVE"),
])
def test_a_bus_state_python_can_or_a_sending_process_refuses_is_named(parse: Any, state: Any, problem: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse({"bus": {**VIRTUAL, "state": state}})
    assert err.value.path == "bus.state" and re.search(problem, err.value.problem), err.value
    assert parse({"bus": {**VIRTUAL, "state": "ACTIVE"}})["bus"]["state"] == "ACTIVE"


@pytest.mark.parametrize("filters", [5, ["0x110"], [{"can_id": 0x110, "can_mask": 0x7FF}]])
def test_the_daemon_refuses_can_filters_it_sets_its_own(filters: Any) -> None:
    with pytest.raises(ConfigError) as err:
        parse_settings({"bus": {**VIRTUAL, "can_filters": filters}})
    assert err.value.path == "bus.can_filters" and "sets its own receive filters" in err.value.problem


@pytest.mark.parametrize(("filters", "key"), [
    (5, "bus.can_filters"), ("all", "bus.can_filters"), (["0x110"], "bus.can_filters[0]"),
    ([{"can_id": 0x110}], "bus.can_filters[0].can_mask"),
    ([{"can_id": "x", "can_mask": 1}], "bus.can_filters[0].can_id"),
    ([{"can_id": 0x110, "can_mask": 0x7FF}, {"can_id": 1, "can_mask": 1, "mask": 1}], "bus.can_filters[1].mask"),
    ([{"can_id": 2**29, "can_mask": 1}], "bus.can_filters[0].can_id"),
])
def test_the_emulators_can_filters_are_checked(filters: Any, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_emulator_settings({"bus": {**VIRTUAL, "can_filters": filters}})
    assert err.value.path == key, err.value
    ok = [{"can_id": 0x110, "can_mask": 0x7FF}, {"can_id": 0x18DA00F1, "can_mask": 0x1FFFFFFF, "extended": True}]
    assert parse_emulator_settings({"bus": {**VIRTUAL, "can_filters": ok}})["bus"]["can_filters"] == ok
    assert parse_emulator_settings({"bus": {**VIRTUAL, "can_filters": None}})["bus"]["can_filters"] is None


@pytest.mark.parametrize("parse", [parse_settings, parse_emulator_settings])
@pytest.mark.parametrize("channel", [5, "not a url", "ws://127.0.0.1:port/", "ws://127.0.0.1:70000/", "ws://:5/"])
def test_a_hub_address_the_remote_interface_cannot_use_is_named(parse: Any, channel: Any) -> None:
    with pytest.raises(ConfigError) as err:
        parse({"bus": {"interface": "remote", "channel": channel}})
    assert err.value.path == "bus.channel", err.value
    for good in ("ws://127.0.0.1:54701/", "127.0.0.1:54701"):
        assert parse({"bus": {"interface": "remote", "channel": good}})["bus"]["channel"] == good


def test_a_value_can_bus_refuses_is_a_config_error_a_missing_bus_is_unavailable() -> None:
    """What python-can raises: TypeError/ValueError for a value (78, never restarted); OSError, CanError,
    ImportError, NameError for an interface, driver, device or hub that is not there (69, restarted)."""
    from affosmc.base.config import bus_config_error
    from affosmc.daemon.loop import BusUnavailableError
    from affosmc.daemon.main import open_bus

    for section in ({**VIRTUAL, "state": "passive"},  # ValueError: State config not valid!
                    {"interface": "remote", "channel": 5},  # TypeError from python-can-remote
                    {"interface": "remote", "channel": "not a url"}):  # http.client.InvalidURL
        with pytest.raises(ConfigError) as err:
            open_bus(section, (0x100,))
        assert err.value.path == "bus" and "interface refuses it" in err.value.problem
    for section in ({"interface": "remote", "channel": f"ws://127.0.0.1:{_closed_port()}/"},  # no hub there
                    {"interface": "socketcan", "channel": "nosuchcan0"},  # no kernel CAN, or no such interface
                    {"interface": "kvaser", "channel": "0"},  # no canlib
                    {"interface": "pcan", "channel": "PCAN_USBBUS1"}):  # no PCAN-Basic
        with pytest.raises(BusUnavailableError):
            open_bus(section, (0x100,))
    # python-can's pcan says ValueError when no device of the given ID is plugged in: unavailable
    assert bus_config_error(ValueError("Cannot find a channel with ID 0000002a"),
                            {"interface": "pcan", "channel": "PCAN_USBBUS1", "device_id": 42}) is None
    assert bus_config_error(ValueError("bad"), {"interface": "pcan", "channel": "PCAN_USBBUS1"}) is not None
    assert bus_config_error(UnicodeDecodeError("utf-8", b"\xff", 0, 1, "bad"), VIRTUAL) is None
    assert bus_config_error(OSError(19, "No such device"), VIRTUAL) is None


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(("raised", "code", "line"), [
    (TypeError("bitrate must be an integer"), EX_CONFIG,
     "config error: bus: python-can's virtual interface refuses it: TypeError: bitrate must be an integer"),
    (OSError(19, "No such device"), EX_UNAVAILABLE,
     "bus unavailable: cannot open virtual bus 'x': [Errno 19] No such device"),
])
def test_the_processes_exit_78_for_a_refused_bus_value_and_69_for_a_missing_bus(
        raised: Exception, code: int, line: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from affosmc.daemon import main as daemon_main
    from affosmc.emulator import process

    def bus(**_kwargs: Any) -> None:
        raise raised

    monkeypatch.setattr(can, "Bus", bus)
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text("bus: {interface: virtual, channel: x}\ndiag: {enabled: false}\n")
    assert daemon_main.main(["--config", str(cfg)]) == code
    assert capsys.readouterr().err.strip().splitlines()[-1] == f"affosmc: {line}"
    cfg = tmp_path / "emulator.yaml"
    cfg.write_text("bus: {interface: virtual, channel: x}\nscenario: {duration_s: 0.1}\n")
    assert process.main(["--config", str(cfg)]) == code
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("affosmc emulator: config error: bus: " if code == EX_CONFIG else "affosmc emulator: cannot")
