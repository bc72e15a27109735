"""Paths in a configuration file: check-config takes them as the process that reads the file does."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import pytest

from affosmc.base.config import ConfigError
from affosmc.daemon.settings import load_settings, parse_settings
from affosmc.emulator import process
from affosmc.emulator.settings import load_settings as load_emulator_settings
from affosmc.tools import check_config

ROOT = pathlib.Path(__file__).resolve().parents[1]
AFFOSMC = [sys.executable, "-m", "affosmc"]
BUS = "bus: {interface: virtual, channel: paths}\n"


def _daemon_with_gains_file(folder: pathlib.Path, mu: float) -> pathlib.Path:
    (folder / "gains.yaml").write_text(f"mu: {mu}\n")
    cfg = folder / "daemon.yaml"
    cfg.write_text(BUS + "controller: {law: osmc, gains: gains.yaml}\n")
    return cfg


def test_check_config_takes_a_relative_gains_file_from_the_config_folder(tmp_path: pathlib.Path,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = _daemon_with_gains_file(tmp_path, 1.5)
    monkeypatch.chdir("/")  # the unit's ExecStartPre: no WorkingDirectory
    assert load_settings(cfg)["controller"]["gains"]["mu"] == 1.5
    assert check_config.check(str(cfg)) == "daemon"
    (tmp_path / "gains.yaml").write_text("mu: -1.0\n")  # and it reads that file, not another
    with pytest.raises(ConfigError) as err:
        check_config.check(str(cfg))
    assert err.value.path == "controller.gains.mu"


def test_check_config_from_the_root_as_the_unit_runs_it(tmp_path: pathlib.Path) -> None:
    cfg = _daemon_with_gains_file(tmp_path, 1.5)
    proc = subprocess.run([*AFFOSMC, "check-config", str(cfg)], capture_output=True, text=True, timeout=120,
                          cwd="/")
    assert (proc.returncode, proc.stdout.strip(), proc.stderr) == (0, "ok", "")


def _car(folder: pathlib.Path) -> pathlib.Path:
    folder.mkdir(parents=True, exist_ok=True)
    car = folder / "car.yaml"
    car.write_text((ROOT / "affosmc" / "base" / "vehicle.yaml").read_text())
    return car


def test_every_daemon_path_is_taken_from_the_config_folder(tmp_path: pathlib.Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "etc"
    _car(folder)
    (folder / "my.dbc").write_text((ROOT / "dbc" / "suspension.dbc").read_text())
    cfg = folder / "daemon.yaml"
    cfg.write_text(BUS + "vehicle: car.yaml\ndbc: my.dbc\n"
                   "diag: {store: state/diag.sqlite, secret_file: diag-secret}\nrun: {stats_file: stats.json}\n")
    monkeypatch.chdir(tmp_path)  # none of these names is there
    s = load_settings(cfg)
    assert (s["vehicle"], s["dbc"], s["diag"]["store"], s["diag"]["secret_file"], s["run"]["stats_file"]) == tuple(
        str(folder / name) for name in ("car.yaml", "my.dbc", "state/diag.sqlite", "diag-secret", "stats.json"))
    assert check_config.check("etc/daemon.yaml") == "daemon"  # a relative config path: its own folder all the same
    assert load_settings("etc/daemon.yaml")["vehicle"] == str(folder / "car.yaml")
    absolute = str(_car(tmp_path / "elsewhere"))
    cfg.write_text(BUS + f"vehicle: {absolute}\n")
    assert load_settings(cfg)["vehicle"] == absolute
    cfg.write_text(BUS + "vehicle: elsewhere/car.yaml\n")  # in the current directory, not beside the file
    with pytest.raises(ConfigError) as err:
        check_config.check(str(cfg))
    assert (err.value.path, err.value.problem) == ("vehicle", f"no such file {str(folder / 'elsewhere/car.yaml')!r}")
    # settings built in memory keep their paths as given
    assert parse_settings({"bus": {"interface": "virtual", "channel": "x"}, "vehicle": "elsewhere/car.yaml"}
                          )["vehicle"] == "elsewhere/car.yaml"


def test_every_emulator_path_is_taken_from_the_config_folder(tmp_path: pathlib.Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "bench"
    _car(folder)
    cfg = folder / "emulator.yaml"
    cfg.write_text(BUS + "vehicle: car.yaml\ntrace_file: run/emu.npz\nscenario: {duration_s: 0.1}\n")
    monkeypatch.chdir("/")
    s = load_emulator_settings(cfg)
    assert (s["vehicle"], s["trace_file"]) == (str(folder / "car.yaml"), str(folder / "run" / "emu.npz"))
    assert check_config.check(str(cfg)) == "emulator"
    assert process.main(["--config", str(cfg)]) == 0
    assert (folder / "run" / "emu.npz").is_file() and (folder / "run" / "emu.json").is_file()


def test_the_daemon_writes_its_stats_file_beside_its_config(tmp_path: pathlib.Path) -> None:
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text(BUS + "diag: {enabled: false}\nrun: {duration_s: 0.2, stats_file: out/stats.json}\n")
    (tmp_path / "out").mkdir()
    proc = subprocess.run([*AFFOSMC, "daemon", "--config", str(cfg)], capture_output=True, text=True, timeout=180,
                          cwd="/")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "out" / "stats.json").read_text())["commands_sent"] > 0


def test_a_bench_run_into_a_relative_out_folder_writes_configs_its_processes_read_alike(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``affosmc bench --out bench-runs``: the stats and trace files its daemon and emulator write are the ones
    the bench reads (paths in the run's config files are taken from the run's folder)."""
    from affosmc.emulator.scenario import Scenario
    from affosmc.tools import bench
    from affosmc.tools.transport import SOCKETCAN, Transport

    monkeypatch.chdir(tmp_path)
    run = pathlib.Path("bench-runs") / "affosmc-10"
    run.mkdir(parents=True)
    d_cfg, e_cfg = bench._write_configs(Transport(SOCKETCAN, {"interface": "virtual", "channel": "x"}), "affosmc",
                                        10.0, Scenario(duration_s=5.0), run, run / "daemon-stats.json",
                                        run / "emulator-trace.npz", (), 1.0)
    monkeypatch.chdir("/")
    assert load_settings(tmp_path / d_cfg)["run"]["stats_file"] == str(tmp_path / run / "daemon-stats.json")
    assert load_emulator_settings(tmp_path / e_cfg)["trace_file"] == str(tmp_path / run / "emulator-trace.npz")


def test_replay_takes_the_paths_of_a_daemon_config_from_its_folder(tmp_path: pathlib.Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from affosmc.tools import replay

    cfg = _daemon_with_gains_file(tmp_path, 1.5)
    monkeypatch.chdir("/")
    assert replay.settings_for(str(cfg), None)["controller"]["gains"]["mu"] == 1.5
