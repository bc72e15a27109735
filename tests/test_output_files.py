"""The files a run writes at its end (the emulator's trace, the daemon's statistics): a folder that
cannot be written is found at the start, before the bus is opened, and by ``check-config``; one
lost at the end is one line and a non-zero exit, never a traceback or a silent 0."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys

import live_helpers as H
import pytest

from affosmc.base.config import output_file_problem
from affosmc.base.exits import EX_CONFIG, EX_FAIL, EX_USAGE
from affosmc.cli import main
from affosmc.emulator import trace as TR
from affosmc.tools import check_config
from affosmc.tools.transport import free_port

ROOT = pathlib.Path(__file__).resolve().parents[1]
AFFOSMC = [sys.executable, "-m", "affosmc"]


def _closed_bus() -> str:
    """A bus that cannot be opened: a config error found before it exits 78, not 69."""
    return f"{{interface: remote, channel: 'ws://127.0.0.1:{free_port()}/'}}"


@pytest.fixture
def a_file(tmp_path: pathlib.Path) -> pathlib.Path:
    path = tmp_path / "a-file"
    path.write_text("not a folder\n")
    return path


def test_a_file_where_a_folder_should_be(a_file: pathlib.Path) -> None:
    for create in (False, True):
        assert output_file_problem(a_file / "x.npz", create) == f"{a_file} is a file, not a folder"
        assert output_file_problem(a_file / "sub" / "s.json", create) == f"{a_file} is a file, not a folder"
    assert output_file_problem(a_file.parent, True) == f"{a_file.parent} is a folder, not a file"
    assert output_file_problem(a_file) is None  # an existing file is overwritten


def test_a_missing_folder_is_made_at_the_start_only(tmp_path: pathlib.Path) -> None:
    target = tmp_path / "new" / "deeper" / "s.json"
    assert output_file_problem(target) is None and not (tmp_path / "new").exists()  # check-config makes nothing
    assert output_file_problem(target, create=True) is None
    assert target.parent.is_dir() and list(target.parent.iterdir()) == []  # the probe file is gone


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes in a folder without write permission")
def test_a_folder_without_write_permission_is_refused_at_the_start(tmp_path: pathlib.Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir(mode=0o500)
    try:
        assert output_file_problem(folder / "s.json") is None  # another user (the service's) may write there
        problem = output_file_problem(folder / "s.json", create=True)
        assert problem is not None and problem.startswith(f"cannot write in folder {folder}")
    finally:
        folder.chmod(0o700)


@pytest.mark.parametrize("kind", ["daemon", "emulator"])
def test_check_config_names_the_key(kind: str, a_file: pathlib.Path, tmp_path: pathlib.Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / f"{kind}.yaml"
    if kind == "daemon":
        key, text = "run.stats_file", f"bus: {_closed_bus()}\nrun: {{stats_file: {a_file}/sub/s.json}}\n"
    else:
        key, text = "trace_file", f"bus: {_closed_bus()}\nscenario: {{duration_s: 1}}\ntrace_file: {a_file}/t.npz\n"
    cfg.write_text(text)
    assert main(["check-config", str(cfg)]) == EX_CONFIG
    err = capsys.readouterr().err
    assert err == f"affosmc: config error: {key}: {a_file}/{'sub/s.json' if kind == 'daemon' else 't.npz'}: " \
                  f"{a_file} is a file, not a folder\n"
    cfg.write_text(text.replace(f"{a_file}/", f"{tmp_path}/out/"))
    assert check_config.check(str(cfg)) == kind and not (tmp_path / "out").exists()


def test_emulator_trace_file_option_is_a_usage_error(a_file: pathlib.Path, tmp_path: pathlib.Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "emu.yaml"
    cfg.write_text(f"bus: {_closed_bus()}\nscenario: {{duration_s: 1}}\n")
    with pytest.raises(SystemExit) as exc:
        main(["emulator", "--config", str(cfg), "--trace-file", str(a_file / "x.npz")])
    assert exc.value.code == EX_USAGE
    err = capsys.readouterr().err
    assert err.startswith("usage: affosmc emulator")
    assert err.splitlines()[-1] == (f"affosmc emulator: error: argument --trace-file: {a_file}/x.npz: "
                                    f"{a_file} is a file, not a folder")


@pytest.mark.parametrize("command", ["emulator", "daemon"])
def test_an_unwritable_output_is_a_config_error_before_the_bus(command: str, a_file: pathlib.Path,
                                                                tmp_path: pathlib.Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """78 naming the key, not 69: found before the bus (one that cannot be opened) and the run."""
    cfg = tmp_path / "c.yaml"
    if command == "emulator":
        cfg.write_text(f"bus: {_closed_bus()}\nscenario: {{duration_s: 1}}\ntrace_file: {a_file}/t.npz\n")
        key = "affosmc emulator: config error: trace_file"
    else:
        cfg.write_text(f"bus: {_closed_bus()}\nrun: {{stats_file: {a_file}/s.json}}\n")
        key = "affosmc: config error: run.stats_file"
    assert main([command, "--config", str(cfg)]) == EX_CONFIG
    err = capsys.readouterr().err
    assert err.startswith(key) and err.count("\n") == 1 and f"{a_file} is a file, not a folder" in err


@pytest.mark.parametrize("command", ["emulator", "daemon"])
def test_an_output_lost_at_the_end_is_one_line_and_a_failure(command: str, tmp_path: pathlib.Path) -> None:
    """The folder is written in at the start; made a file during the run, the write at the end fails."""
    folder = tmp_path / "out"
    cfg = tmp_path / "c.yaml"
    if command == "emulator":
        cfg.write_text("bus: {interface: virtual, channel: lost-trace}\nscenario: {duration_s: 3}\n"
                       f"trace_file: {folder}/t.npz\n")
        started, lost = "running: road", f"affosmc emulator: cannot write trace_file {folder}/t.npz: "
    else:
        cfg.write_text("bus: {interface: virtual, channel: lost-stats}\ndiag: {enabled: false}\n"
                       f"run: {{duration_s: 3, stats_file: {folder}/s.json}}\n")
        started, lost = "running law", f"cannot write run.stats_file {folder}/s.json: "
    proc = subprocess.Popen([*AFFOSMC, command, "--config", str(cfg)], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        seen = H.stderr_until(proc, started, 120.0)
        assert folder.is_dir()  # made at the start
        shutil.rmtree(folder)
        folder.write_text("now a file\n")
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = "".join(seen) + err
    assert proc.returncode == EX_FAIL, err
    assert "Traceback" not in err and sum(lost in line for line in err.splitlines()) == 1, err
    assert not TR.trace_paths(folder / "t.npz")[0].exists()
