"""Bad daemon configurations: each names its key path and exits 78 (EX_CONFIG)."""

from __future__ import annotations

import os
import pathlib
import re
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


def _same_error_from_check_config_and_daemon(cfg: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> ConfigError:
    """check-config's error of ``cfg`` is the daemon's (which exits 78 with it, before its JIT warm-up)."""
    from affosmc.daemon import main as daemon_main

    with pytest.raises(ConfigError) as err:
        check_config.check(str(cfg))
    assert daemon_main.main(["--config", str(cfg)]) == EX_CONFIG
    assert capsys.readouterr().err.strip() == f"affosmc: config error: {err.value}"
    return err.value


@pytest.mark.parametrize(("store", "problem"), [
    ("folder", "a folder, not a file"),
    ("afile/diag.sqlite", "afile is a file, not a folder"),
    ("afile/sub/diag.sqlite", "afile is a file, not a folder"),
])
def test_a_diag_store_the_daemon_cannot_open_is_refused_by_check_config_too(
        store: str, problem: str, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "folder").mkdir()
    (tmp_path / "afile").write_text("")
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text(f"bus: {{interface: virtual, channel: x}}\ndiag: {{store: {store}}}\n")
    err = _same_error_from_check_config_and_daemon(cfg, capsys)
    assert err.path == "diag.store" and err.problem.startswith(f"{tmp_path / store}: ") and problem in err.problem
    cfg.write_text(f"bus: {{interface: virtual, channel: x}}\ndiag: {{store: {store}, enabled: false}}\n")
    assert check_config.check(str(cfg)) == "daemon"  # without diagnostics the daemon opens no store


def test_check_config_checks_the_store_systemd_gives_and_creates_nothing(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text("bus: {interface: virtual, channel: x}\ndiag: {store: new/folder/diag.sqlite}\n")
    assert check_config.check(str(cfg)) == "daemon"
    assert not (tmp_path / "new").exists()
    cfg.write_text("bus: {interface: virtual, channel: x}\ndiag: {store: ''}\n")  # SQLite's temporary database
    assert check_config.check(str(cfg)) == "daemon"
    (tmp_path / "state").write_text("")  # StateDirectory= gone wrong: a file
    monkeypatch.setenv("STATE_DIRECTORY", str(tmp_path / "state"))
    cfg.write_text("bus: {interface: virtual, channel: x}\n")  # diag.store null: $STATE_DIRECTORY/diag.sqlite
    err = _same_error_from_check_config_and_daemon(cfg, capsys)
    assert err.path == "diag.store" and "is a file, not a folder" in err.problem


def test_a_store_without_permission_is_refused(tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    if os.geteuid() == 0:  # root may write anywhere: the kernel's answer for another user
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, mode: False if str(p) == str(locked) else real(p, mode))
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text("bus: {interface: virtual, channel: x}\ndiag: {store: locked/diag.sqlite}\n")
    assert "no permission to create files in" in _same_error_from_check_config_and_daemon(cfg, capsys).problem


def test_a_vehicle_file_is_checked_as_the_daemon_uses_it(tmp_path: pathlib.Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """limits are the daemon's only (the plant has no use for them): check-config of the file checks them."""
    text = (ROOT / "affosmc" / "base" / "vehicle.yaml").read_text()
    car = tmp_path / "car.yaml"
    car.write_text(re.sub(r"body_jerk_max_mps3: [0-9.]+", "body_jerk_max_mps3: 0", text, count=1))
    with pytest.raises(ConfigError) as err:
        check_config.check(str(car))
    assert err.value.path == "vehicle" and "'limits.body_jerk_max_mps3' must be > 0.0" in err.value.problem
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text("bus: {interface: virtual, channel: x}\nvehicle: car.yaml\n")
    assert _same_error_from_check_config_and_daemon(cfg, capsys).problem == err.value.problem


def test_a_daemon_config_with_an_emulator_key_is_checked_as_the_daemons(
        tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text("bus: {interface: virtual, channel: x}\ncontroller: {law: affosmc}\nscenario: {road: D}\n")
    err = _same_error_from_check_config_and_daemon(cfg, capsys)
    assert err.path == "scenario" and err.problem.startswith("unknown key")
    # and an emulator config with a stray daemon key as the emulator's, which names the daemon key
    emu = tmp_path / "emulator.yaml"
    emu.write_text("bus: {interface: virtual, channel: x}\nscenario: {road: D}\ntrace_file: t.npz\n"
                   "logging: {level: debug}\n")
    with pytest.raises(ConfigError) as err:
        check_config.check(str(emu))
    assert err.value.path == "logging" and err.value.problem.startswith("unknown key")
    # every key only the emulator has counts for an emulator config
    assert check_config.kind_of({"bus": {}, "catch_up_factor": 2.0}) == "emulator"
    assert check_config.kind_of({"bus": {}, "time_scale": 2.0}) == "emulator"
    assert check_config.kind_of({"bus": {}, "trace_file": "x", "run": {}}) == "daemon"
    assert check_config.kind_of({"bus": {}, "scenario": {}, "controller": {}}) == "daemon"  # a tie: the unit's
