"""The front door: exit codes, one-line errors instead of tracebacks, help texts, the files a wheel ships."""

from __future__ import annotations

import argparse
import itertools
import subprocess
import sys
from pathlib import Path

import can
import pytest
import yaml

from affosmc.base.exits import EX_FAIL, EX_INTERRUPTED, EX_OK, EX_USAGE
from affosmc.base.laws import CONTROLLERS, REFERENCE
from affosmc.cli import main
from affosmc.daemon.settings import parse_settings
from affosmc.emulator import process
from affosmc.emulator.settings import parse_settings as parse_emulator_settings
from affosmc.tools import bench, sim, transport
from affosmc.tools.canlog import NotALogError, read_log
from affosmc.tools.inspect import analyse_file, failsafe_spans

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "suspension.dbc"
LOG = ROOT / "tests" / "data" / "bench-affosmc-20kmh.log"


def _usage_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == EX_USAGE
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_exit_codes_are_the_documented_ones() -> None:
    assert (EX_OK, EX_FAIL, EX_USAGE) == (0, 1, 2)


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == EX_OK
    assert capsys.readouterr().out.startswith("affosmc 0.")


@pytest.mark.parametrize("argv", [["busload", "--bitrate", "0"], ["busload", "--bitrate", "-1"],
                                  ["sim", "--seed", "-1"], ["sim", "--duration", "nan"],
                                  ["sim", "--duration", "inf"], ["sim", "--duration", "3"],
                                  ["sim", "--load-kg", "nan"], ["sim", "--plot", "/proc/affosmc-test/x"],
                                  ["sim", "--duration", "1e9"], ["sim", "--duration", "1e6"],
                                  ["sim", "--duration", "3600.5"], ["bench", "--duration", "86400"]])
def test_bad_options_are_usage_errors(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    err = _usage_error(argv, capsys)
    assert f"argument {argv[1]}" in err


EMULATOR_CFG = str(ROOT / "config" / "emulator.example.yaml")


@pytest.mark.parametrize(("argv", "option", "says"), [
    (["emulator", "--config", EMULATOR_CFG, "--duration", "-1"], "--duration", "must be 0.01..86400 s, got -1"),
    (["emulator", "--config", EMULATOR_CFG, "--duration", "nan"], "--duration", "must be 0.01..86400 s, got nan"),
    (["emulator", "--config", EMULATOR_CFG, "--fault", "nope"], "--fault", "nope: kind: must be one of drop,"),
    (["emulator", "--config", EMULATOR_CFG, "--fault", "drop:message"], "--fault",
     "drop:message: expected key=value, got 'message'"),
    (["emulator", "--config", EMULATOR_CFG, "--fault", "drop:message=X"], "--fault", "drop:message=X: message: must"),
    (["bench", "--fault", "drop"], "--fault", "drop: message: missing: one of SensorAccel"),
    (["bench", "--time-scale", "nan"], "--time-scale", "must be 1..1000, got nan"),
    (["bench", "--time-scale", "0.5"], "--time-scale", "must be 1..1000, got 0.5"),
    (["replay", str(LOG), "--law", "nope"], "--law", "invalid choice: 'nope'"),
    (["replay", str(LOG), "--law", "active-skyhook"], "--law", "invalid choice: 'active-skyhook'"),
])
def test_bad_values_of_options_are_usage_errors_naming_the_option(argv: list[str], option: str, says: str,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """Exit 2 with argparse's usage and one line naming the option, not 78 naming a config key."""
    err = _usage_error(argv, capsys)
    assert err.startswith(f"usage: affosmc {argv[0]}") and "config error" not in err
    assert err.splitlines()[-1].startswith(f"affosmc {argv[0]}: error: argument {option}: {says}")


def test_fault_options_are_added_to_the_configs_faults(tmp_path: Path) -> None:
    cfg = tmp_path / "emu.yaml"
    cfg.write_text("bus: {interface: virtual, channel: x}\nfaults: [{kind: silence, start_s: 1}]\n")
    parser = argparse.ArgumentParser()
    process.add_arguments(parser)
    args = parser.parse_args(["--config", str(cfg), "--fault", "drop:message=SensorAccel,duration_s=0.05",
                              "--duration", "2"])
    settings = process.settings_from_args(args)
    assert [f["kind"] for f in settings["faults"]] == ["silence", "drop"]
    assert settings["faults"][1]["message"] == "SensorAccel" and settings["faults"][1]["duration_s"] == 0.05
    assert settings["scenario"]["duration_s"] == 2.0


@pytest.mark.parametrize(("command", "gb"), [("sim", "2.2"), ("bench", "3.8")])
def test_the_longest_run_is_bounded_by_memory_and_says_so(command: str, gb: str,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """Above 3600 s refused before anything is allocated (a 1e9 s run was a numpy MemoryError, 1e6 s the OOM killer)."""
    parser = argparse.ArgumentParser()
    (sim.add_arguments if command == "sim" else bench.add_arguments)(parser)
    assert parser.parse_args(["--duration", "3600"]).duration == 3600.0
    err = _usage_error([command, "--duration", "3601"], capsys)
    assert err.splitlines()[-1] == (f"affosmc {command}: error: argument --duration: must be at most 3600 s (memory "
                                    f"grows with the run, about {gb} GB at 3600 s), got 3601")
    with pytest.raises(SystemExit):
        main([command, "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert f"at most 3600 (memory grows with the run, about {gb} GB at 3600 s" in out


def test_plot_keeps_the_drawn_runs_only_and_refuses_too_many(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    """The default --plot draws 4 laws of every run: 8 traces of 3600 s are 3.6 GB, refused before any run."""
    assert main(["sim", "--duration", "3600", "--plot", str(tmp_path / "fig")]) == EX_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("affosmc sim: error: argument --plot: 8 drawn runs (4 laws x 2 "
                                                   "speeds) of 3600 s keep 3.6 GB of traces")
    assert sim.plot_traces_problem(["osmc"], sim.Scenario(duration_s=3600.0)) is None  # 2 runs: 0.9 GB
    drawn = sim.drawn_controllers(["passive-soft", "osmc", "skyhook"], ["osmc", "affosmc"])
    assert drawn == ["osmc"] and sim.drawn_controllers(["skyhook"], ["osmc"]) == ["skyhook"]
    rows, traces = sim.run_study(["passive-soft", "osmc", "skyhook"], sim.Scenario(duration_s=5.0, speeds_kmh=(20.0,)),
                                 keep_traces=drawn)
    assert [r["controller"] for r in rows] == ["passive-soft", "osmc", "skyhook"]
    assert [t.controller for t in traces] == ["osmc"]


@pytest.mark.parametrize("load", ["2500", "1000"])
def test_a_load_the_vehicle_file_refuses_is_a_one_line_usage_error(load: str,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """Within any car's range (the option's type) but outside the vehicle file's curb..max total mass."""
    assert main(["sim", "--controller", "osmc", "--load-kg", load, "--duration", "6", "--speed", "20"]) == EX_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("affosmc sim: error: argument --load-kg: must be 1410..2000 kg") and f"got {load}" in err


def test_busload_with_a_missing_dbc_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["busload", "--dbc", "/nonexistent.dbc"]) == EX_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "affosmc busload: cannot read /nonexistent.dbc" in err


@pytest.mark.parametrize(("text", "road"), [("d", "D"), ("D", "D"), ("Bump", "bump"), ("POTHOLE", "pothole")])
def test_road_in_any_case(text: str, road: str) -> None:
    parser = argparse.ArgumentParser()
    sim.add_arguments(parser)
    assert parser.parse_args(["--road", text]).road == road


@pytest.mark.parametrize("command", ["sim", "bench"])
def test_help_lists_the_controllers_and_the_minimum_duration(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main([command, "--help"])
    out = " ".join(capsys.readouterr().out.split()).replace("- ", "-")  # argparse wraps at hyphens
    assert all(name in out for name in CONTROLLERS)
    assert "more than 4" in out


def test_bench_refuses_the_offline_only_bound(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["bench", "--controller", REFERENCE, "--out", str(tmp_path / "b")]) == EX_USAGE
    err = capsys.readouterr().err
    assert "offline" in err and "affosmc sim" in err


def test_missing_python_can_remote_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    real = transport.importlib.util.find_spec
    monkeypatch.setattr(transport.importlib.util, "find_spec",
                        lambda name, *a: None if name == "can_remote" else real(name, *a))
    with pytest.raises(transport.TransportError, match=r"python-can-remote.*affosmc\[bench\]"):
        transport.start_remote_server()


# -- log formats ------------------------------------------------------------------------------


def test_a_dbc_is_not_a_log(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(DBC)]) == EX_USAGE
    assert "not a CAN log but a CAN database (DBC)" in capsys.readouterr().err
    assert main(["replay", str(DBC)]) == EX_USAGE


def test_binary_garbage_is_not_a_log(tmp_path: Path) -> None:
    path = tmp_path / "x.log"
    path.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(NotALogError, match="none of its"):
        read_log(path)


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".csv", ".trc", ".log.gz"])
def test_python_can_formats_read_by_extension(suffix: str, tmp_path: Path) -> None:
    frames = read_log(LOG).frames[:200]
    path = tmp_path / f"run{suffix}"
    with can.Logger(str(path)) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    back = read_log(path).frames
    assert len(back) == len(frames)
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [(m.arbitration_id, bytes(m.data)) for m in frames]


def test_inspect_reads_a_blf(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames = read_log(LOG).frames
    path = tmp_path / "run.blf"
    with can.Logger(str(path)) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    assert main(["inspect", str(path), "--json"]) == EX_OK
    assert f'"frames": {len(frames)}' in capsys.readouterr().out


# -- installing -----------------------------------------------------------------------------


def test_unit_names_the_given_executable(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["unit", "--exec", "/usr/local/bin/affosmc"]) == EX_OK
    text = capsys.readouterr().out
    assert "ExecStart=/usr/local/bin/affosmc daemon --config /etc/affosmc/affosmc.yaml" in text
    assert "ExecStartPre=/usr/local/bin/affosmc check-config" in text and "/opt/affosmc/.venv" not in text


def test_unit_refuses_a_relative_executable(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["unit", "--exec", "bin/affosmc"])
    err = capsys.readouterr()
    assert exc.value.code == 2 and "must be an absolute path" in err.err and "ExecStart" not in err.out


@pytest.mark.parametrize(("name", "parse"), [("car", parse_settings), ("daemon", parse_settings),
                                             ("emulator", parse_emulator_settings)])
def test_example_configs_ship_and_validate(name: str, parse: object, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["example-config", name]) == EX_OK
    parse(yaml.safe_load(capsys.readouterr().out))  # type: ignore[operator]


def test_a_closed_pipe_is_not_a_traceback() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "affosmc", "example-config", "daemon"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader is gone before the first write, as `| head -0` would be
    err = proc.stderr.read().decode()
    assert proc.wait(60) == EX_OK, err
    assert "Traceback" not in err and "BrokenPipe" not in err


def test_a_ctrl_c_where_the_command_has_no_handler_is_one_line_and_exit_130(monkeypatch: pytest.MonkeyPatch,
                                                                          capsys: pytest.CaptureFixture[str]) -> None:
    def interrupted(args: argparse.Namespace) -> int:
        raise KeyboardInterrupt  # as a Ctrl-C while the command loads

    monkeypatch.setattr(sim, "run", interrupted)
    assert main(["sim", "--controller", "passive-soft"]) == EX_INTERRUPTED == 130
    assert capsys.readouterr().err == "affosmc sim: interrupted\n"


def test_failsafe_spans_of_the_committed_log() -> None:
    spans = failsafe_spans(analyse_file(LOG))
    assert spans and all(a < b for a, b in spans)
    assert all(b1 < a2 for (_a1, b1), (a2, _b2) in itertools.pairwise(spans))


def test_plot_controllers_not_run_are_named_not_silently_dropped(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib")
    code = main(["sim", "--controller", "passive-soft", "--speed", "10", "--duration", "5", "--plot", str(tmp_path),
                 "--plot-controllers", "passive-soft,affosmc"])
    err = capsys.readouterr().err
    assert code == EX_OK
    assert "--plot-controllers affosmc: not among the --controller runs, not drawn" in err
