"""Paths in a configuration file: check-config takes them as the process that reads the file does."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import pytest

from affosmc.base.config import ConfigError
from affosmc.daemon.settings import load_settings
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
