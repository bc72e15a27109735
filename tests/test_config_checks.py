"""The one config loader: duplicated YAML keys and python-can bus keys are errors naming the key."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from affosmc.base.config import ConfigError, load_yaml
from affosmc.base.exits import EX_CONFIG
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
