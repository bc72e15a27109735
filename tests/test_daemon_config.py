"""Bad daemon configurations: each names its key path and exits 78 (EX_CONFIG)."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import pytest

from affosmc.base import vehicle
from affosmc.base.config import ConfigError, load_yaml
from affosmc.base.exits import EX_CONFIG
from affosmc.daemon import loop
from affosmc.daemon.settings import load_settings, parse_settings
from affosmc.emulator.settings import parse_settings as parse_emulator
from affosmc.tools import check_config

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "tests" / "configs"
AFFOSMC = [sys.executable, "-m", "affosmc"]

# file -> key path the error must name
BAD = {
    "daemon_bad_unknown_key.yaml": "supervison",
    "daemon_bad_wrong_type.yaml": "supervision.recover_good_samples",
    "daemon_bad_out_of_range.yaml": "failsafe_step",
    "daemon_bad_missing_bus.yaml": "bus",
    "daemon_bad_missing_channel.yaml": "bus.channel",
    "daemon_bad_missing_dbc.yaml": "dbc",
    "daemon_bad_dbc_content.yaml": "dbc",
    "daemon_bad_law.yaml": "controller.law",
    "daemon_bad_offline_law.yaml": "controller.law",
    "daemon_bad_gain.yaml": "controller.gains.mu",
    "daemon_bad_gain_zero.yaml": "controller.gains.delta_mps2",
    "daemon_bad_gain_unknown.yaml": "controller.gains.gamma",
    "daemon_bad_cpu_affinity.yaml": "realtime.cpu_affinity[1]",
    "daemon_bad_yaml.yaml": "daemon_bad_yaml.yaml:2",
    "daemon_bad_empty.yaml": "bus",
    "daemon_bad_not_mapping.yaml": "(top level)",
    "daemon_bad_interface.yaml": "bus.interface",
    "daemon_bad_stats_interval.yaml": "logging.stats_interval_s",
    "daemon_bad_vehicle.yaml": "vehicle",
    "daemon_bad_vehicle_content.yaml": "vehicle",
    "daemon_bad_e2e_window.yaml": "supervision.e2e_max_errors_invalid",
    "daemon_bad_e2e_min_ok.yaml": "supervision.recover_good_samples",
    "daemon_bad_not_utf8.yaml": "daemon_bad_not_utf8.yaml:2",
    "daemon_bad_huge_int.yaml": "failsafe_step",
    "daemon_bad_nested.yaml": "daemon_bad_nested.yaml",
    "daemon_bad_cpu_affinity_huge.yaml": "realtime.cpu_affinity[1]",
    "daemon_bad_dbc_no_diag.yaml": "dbc",
    "daemon_bad_vehicle_unknown_key.yaml": "vehicle",
    "daemon_bad_vin.yaml": "diag.vin",
}


def test_every_bad_config_file_is_listed() -> None:
    assert {p.name for p in CONFIGS.glob("daemon_bad_*.yaml")} == set(BAD)


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_config_names_key_path(name: str, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir("/")  # the paths in the files are taken from their folder, wherever this runs
    with pytest.raises(ConfigError) as err:
        check_config.check(str(CONFIGS / name))
    assert err.value.path.endswith(BAD[name])
    args = check_config.argparse.Namespace(file=str(CONFIGS / name))
    assert check_config.run(args) == EX_CONFIG
    line = capsys.readouterr().err.strip()
    assert line.startswith("affosmc: config error: ") and BAD[name] in line and "\n" not in line


def test_shipped_examples_are_valid(capsys: pytest.CaptureFixture[str]) -> None:
    for path in (ROOT / "config" / "daemon.example.yaml", ROOT / "daemon" / "systemd" / "affosmc.yaml"):
        load_settings(path)
        assert check_config.run(check_config.argparse.Namespace(file=str(path))) == 0
        assert capsys.readouterr().out.strip() == "ok"


def test_vehicle_and_grid_files_are_checked_as_such(monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(ROOT)
    assert check_config.check("affosmc/base/vehicle.yaml") == "vehicle"
    assert check_config.check("config/grid.example.yaml") == "grid"
    for bad in ("tests/configs/vehicle_bad_no_wheelbase.yaml", "tests/configs/vehicle_bad_misspelled_section.yaml"):
        with pytest.raises(ConfigError) as err:
            check_config.check(bad)
        assert err.value.path == "vehicle"
    assert check_config.run(check_config.argparse.Namespace(file="config/grid.example.yaml")) == 0
    assert capsys.readouterr().out.strip() == "ok (grid file)"


def test_kind_detection() -> None:
    assert check_config.kind_of({"scenario": {}}) == "emulator"
    assert check_config.kind_of({"bus": {}}) == "daemon"
    assert check_config.kind_of(None) == "daemon"


@pytest.mark.parametrize("command", ["check-config", "daemon"])
@pytest.mark.parametrize("name", ["daemon_bad_gain.yaml", "daemon_bad_unknown_key.yaml"])
def test_subprocess_exit_78(command: str, name: str) -> None:
    path = str(CONFIGS / name)
    argv = [*AFFOSMC, command, path] if command == "check-config" else [*AFFOSMC, command, "--config", path]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == EX_CONFIG
    lines = proc.stderr.strip().splitlines()
    assert lines == [f"affosmc: config error: {BAD[name]}: " + lines[0].split(f"{BAD[name]}: ", 1)[1]]


def test_emulator_configs_are_told_apart() -> None:
    pytest.importorskip("affosmc.emulator.settings")
    assert check_config.kind_of({"bus": {}, "stepper": {}}) == "emulator"
    example = ROOT / "config" / "emulator.example.yaml"
    if example.exists():
        assert check_config.check(str(example)) == "emulator"
    with pytest.raises(ConfigError) as err:
        check_config.check(str(CONFIGS / "emulator_bad_road.yaml"))
    assert err.value.path == "scenario.road"


def test_a_dbc_without_diagnostic_messages_runs_where_no_uds_server_can_start(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without can-isotp (the ECU install without [diag]) the daemon runs no UDS server: its DBC needs no Diag IDs."""
    data = load_yaml(CONFIGS / "daemon_bad_dbc_no_diag.yaml")
    real = loop.importlib.util.find_spec
    monkeypatch.setattr(loop.importlib.util, "find_spec", lambda name, *a: None if name == "isotp" else real(name, *a))
    assert loop.core_from_settings(parse_settings(data, CONFIGS)).sup is not None


def test_a_large_seed_is_a_seed_and_a_number_beyond_any_float_is_refused() -> None:
    bus = {"interface": "virtual", "channel": "x"}
    assert parse_emulator({"bus": bus, "scenario": {"seed": 2**64 - 1}})["scenario"]["seed"] == 2**64 - 1
    with pytest.raises(ConfigError) as err:
        parse_emulator({"bus": bus, "scenario": {"seed": 10**400}})
    assert err.value.path == "scenario.seed" and "out of range" in err.value.problem


def test_an_empty_vehicle_section_takes_the_defaults(tmp_path: pathlib.Path) -> None:
    text = (ROOT / "affosmc" / "base" / "vehicle.yaml").read_text()
    car = tmp_path / "car.yaml"
    car.write_text(text.split("\nlimits:")[0] + "\nlimits:\n")  # the section left empty
    loaded = vehicle.load_vehicle(car)
    assert loaded["limits"] is None and vehicle.rate_limits(loaded)["body_jerk_max_mps3"] == 2500.0
