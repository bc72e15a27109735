"""The emulator's configuration: defaults from the simulator's Scenario, errors naming the key path."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import pytest

from affosmc.base.config import ConfigError
from affosmc.base.exits import EX_CONFIG
from affosmc.emulator import process
from affosmc.emulator.faults import KINDS
from affosmc.emulator.scenario import Scenario
from affosmc.emulator.settings import load_settings, parse_fault, parse_fault_option, parse_settings, scenario_of

ROOT = pathlib.Path(__file__).resolve().parents[1]
BAD = sorted((ROOT / "tests" / "configs").glob("emulator_bad_*.yaml"))
BUS = {"interface": "virtual", "channel": "test"}


def _expected_key(path: pathlib.Path) -> str:
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expect: ")
    return first.removeprefix("# expect: ")


def test_defaults_are_the_simulators() -> None:
    s = parse_settings({"bus": BUS})
    sc, ref = scenario_of(s), Scenario()
    assert (sc.road, sc.duration_s, sc.seed, sc.load_kg, sc.damper_deviation, sc.friction_n) == (
        ref.road, ref.duration_s, ref.seed, ref.load_kg, ref.damper_deviation, ref.friction_n)
    assert sc.speeds_kmh == (ref.speeds_kmh[0],)
    assert s["truth"] is True and s["trace_file"] is None and s["faults"] == []
    assert s["stepper"] == {"timeout_s": None, "failsafe_step": None, "counter_max_gap": 2}
    assert s["realtime"] == {"sched_fifo_priority": 0}


def test_example_config_is_valid() -> None:
    s = load_settings(ROOT / "config" / "emulator.example.yaml")
    assert s["bus"]["interface"] == "socketcan"


def test_bus_kwargs_pass_through() -> None:
    s = parse_settings({"bus": {**BUS, "bitrate": 500000, "can_filters": [{"can_id": 0x110, "can_mask": 0x7FF}]}})
    assert s["bus"]["bitrate"] == 500000 and s["bus"]["can_filters"][0]["can_id"] == 0x110


def test_at_least_five_bad_configs() -> None:
    assert len(BAD) >= 5


@pytest.mark.parametrize("path", BAD, ids=lambda p: p.stem)
def test_bad_config_names_the_key(path: pathlib.Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir("/")  # the paths in the files are taken from their folder, wherever this runs
    with pytest.raises(ConfigError) as err:
        load_settings(path)
    key = _expected_key(path)
    if ".yaml:" in key:  # a syntax error names the file and line
        assert key in str(err.value) and "invalid YAML" in str(err.value)
    else:
        assert err.value.path == key, str(err.value)


@pytest.mark.parametrize("path", BAD, ids=lambda p: p.stem)
def test_bad_config_exits_78_with_one_line(path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert process.main(["--config", str(path)]) == EX_CONFIG
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and _expected_key(path) in err[0]


def test_console_script_exits_78() -> None:
    path = ROOT / "tests" / "configs" / "emulator_bad_road.yaml"
    res = subprocess.run([sys.executable, "-m", "affosmc", "emulator", "--config", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == EX_CONFIG
    assert "scenario.road" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_missing_file_is_a_config_error(tmp_path: pathlib.Path) -> None:
    assert process.main(["--config", str(tmp_path / "nope.yaml")]) == EX_CONFIG


@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_parses_with_defaults(kind: str) -> None:
    entry = {"kind": kind} if kind in ("silence", "garbage") else {"kind": kind, "message": "SensorAccel"}
    fault = parse_fault(entry, "faults[0]")
    assert fault["kind"] == kind and fault["start_s"] == 0.0 and fault["duration_s"] is None


def test_fault_option_shorthand() -> None:
    entry = parse_fault_option("drop:message=SensorAccel,start_s=1,duration_s=0.05")
    assert entry == {"kind": "drop", "message": "SensorAccel", "start_s": 1, "duration_s": 0.05}
    garbage = parse_fault(parse_fault_option("garbage:rate_hz=50,kinds=error+remote"), "--fault[0]")
    assert garbage["kinds"] == ["error", "remote"] and garbage["rate_hz"] == 50.0
    with pytest.raises(ConfigError, match="key=value"):
        parse_fault_option("drop:message")


def test_implausible_signal_must_exist() -> None:
    with pytest.raises(ConfigError, match=r"faults\[0\]\.signal"):
        parse_settings({"bus": BUS, "faults": [{"kind": "implausible", "message": "SensorAccel", "signal": "Nope"}]})
    ok = parse_settings({"bus": BUS, "faults": [{"kind": "implausible", "message": "SensorStroke",
                                                 "signal": "StrokeRR", "value": 0.2}]})
    assert ok["faults"][0]["value"] == 0.2


def test_fault_entry_must_be_a_mapping() -> None:
    with pytest.raises(ConfigError, match=r"faults\[0\]"):
        parse_settings({"bus": BUS, "faults": ["drop"]})
    with pytest.raises(ConfigError, match=r"faults\[0\]\.kind"):
        parse_settings({"bus": BUS, "faults": [{"kind": "meteor"}]})


def test_the_road_is_taken_in_any_case_as_sim_takes_it() -> None:
    assert parse_settings({"bus": BUS, "scenario": {"road": "d"}})["scenario"]["road"] == "D"
    assert parse_settings({"bus": BUS, "scenario": {"road": "Bump"}})["scenario"]["road"] == "bump"


def test_a_vehicle_files_own_damper_values_are_checked_though_the_scenario_sets_its_own(tmp_path: pathlib.Path) -> None:
    """The scenario's damper_deviation and friction_n replace the file's in the emulator's plant; the file's
    are checked all the same (a sweep's plant without them takes the file's), as before the plant was built
    with the scenario's load."""
    text = (ROOT / "affosmc" / "base" / "vehicle.yaml").read_text()
    car = tmp_path / "car.yaml"
    car.write_text(text.replace("  friction_n: ", "  friction_n: -1.0 #", 1))
    with pytest.raises(ConfigError) as err:
        parse_settings({"bus": BUS, "vehicle": str(car)})
    assert err.value.path == "vehicle" and "'damper.friction_n' must be >= 0.0" in err.value.problem, err.value


def _no_bus(_cfg: object) -> None:
    raise AssertionError("the bus was opened")


@pytest.mark.parametrize("load_kg", [1000.0, 1200.0, 1409.0, 2000.5, 2500.0])
def test_a_load_outside_the_vehicle_files_range_is_a_config_error_before_the_bus(
        load_kg: float, tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Inside the schema's 1000..3000 kg but outside the packaged sedan's curb 1410 .. 2000 kg: refused by
    parse_settings and check-config, and the emulator exits 78 in one line without opening the bus."""
    from affosmc.tools import check_config

    with pytest.raises(ConfigError) as err:
        parse_settings({"bus": BUS, "scenario": {"load_kg": load_kg}})
    assert err.value.path == "scenario.load_kg" and "must be 1410..2000 kg" in err.value.problem
    cfg = tmp_path / "emu.yaml"
    cfg.write_text(f"bus: {{interface: virtual, channel: test}}\nscenario: {{load_kg: {load_kg}}}\n")
    with pytest.raises(ConfigError) as cc:
        check_config.check(str(cfg))
    assert str(cc.value) == str(err.value)
    monkeypatch.setattr(process, "open_bus", _no_bus)
    assert process.main(["--config", str(cfg)]) == EX_CONFIG
    assert capsys.readouterr().err.strip() == f"affosmc emulator: config error: {err.value}"


@pytest.mark.parametrize("load_kg", [1410.0, 2000.0])
def test_the_ends_of_the_load_range_build(load_kg: float) -> None:
    s = parse_settings({"bus": BUS, "scenario": {"load_kg": load_kg}})
    assert process.EmulatorCore(s).p is not None


def test_a_vehicle_file_that_cannot_carry_the_load_is_named_before_the_bus(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """A 0.5 m wheelbase puts the load behind the rear axle: the front wheels lift at rest."""
    from affosmc.tools import check_config

    text = (ROOT / "affosmc" / "base" / "vehicle.yaml").read_text()
    car = tmp_path / "short.yaml"
    car.write_text(text.replace("  wheelbase_m: 2.730 ", "  wheelbase_m: 0.5 ", 1))
    for path in (str(car), str(tmp_path / "emu.yaml")):  # the vehicle file itself, and a config using it
        (tmp_path / "emu.yaml").write_text("bus: {interface: virtual, channel: test}\nvehicle: short.yaml\n"
                                           "scenario: {load_kg: 1800}\n")
        with pytest.raises(ConfigError) as err:
            check_config.check(path)
        assert err.value.path == "vehicle" and "lifts a wheel at rest" in err.value.problem, err.value
    with pytest.raises(ConfigError) as err:
        parse_settings({"bus": BUS, "vehicle": str(car), "scenario": {"load_kg": 1800.0}})
    assert err.value.path == "vehicle" and "with scenario.load_kg 1800" in err.value.problem
    parse_settings({"bus": BUS, "vehicle": str(car), "scenario": {"load_kg": 1410.0}})  # at curb it stands
    monkeypatch.setattr(process, "open_bus", _no_bus)
    assert process.main(["--config", str(tmp_path / "emu.yaml")]) == EX_CONFIG
    assert capsys.readouterr().err.strip() == f"affosmc emulator: config error: {err.value}"


def test_a_vehicle_file_heavier_than_its_full_load_is_named_not_the_load(tmp_path: pathlib.Path) -> None:
    text = (ROOT / "affosmc" / "base" / "vehicle.yaml").read_text()
    car = tmp_path / "heavy.yaml"
    car.write_text(text.replace("  curb_mass_kg: 1410.0", "  curb_mass_kg: 2100.0", 1))
    with pytest.raises(ConfigError) as err:
        parse_settings({"bus": BUS, "vehicle": str(car)})
    assert err.value.path == "vehicle" and "'geometry.curb_mass_kg' 2100 is above load.max_total_mass_kg 2000" in str(
        err.value)


@pytest.mark.parametrize("value", [9, -1, 2.5, 0, True])
def test_a_start_step_in_the_vehicle_file_is_named_not_ignored(value: float, tmp_path: pathlib.Path) -> None:
    """The steppers start at START_STEP in the simulator and the emulator alike: a vehicle file's
    stepper.initial_step (read by nothing) other than that step is a config error naming it."""
    from affosmc.emulator.hil import START_STEP
    from affosmc.tools import check_config

    text = (ROOT / "affosmc" / "base" / "vehicle.yaml").read_text()
    assert "initial_step" not in text
    car = tmp_path / "car.yaml"
    car.write_text(text.replace("\nstepper:\n", f"\nstepper:\n  initial_step: {str(value).lower()}\n", 1))
    for check in (lambda: check_config.check(str(car)), lambda: parse_settings({"bus": BUS, "vehicle": str(car)})):
        with pytest.raises(ConfigError) as err:
            check()
        assert err.value.path == "vehicle" and "'stepper.initial_step' is not read" in err.value.problem
    core = process.EmulatorCore(parse_settings({"bus": BUS}))
    assert list(core.st_out) == [START_STEP] * 4 and list(core.cmd) == [START_STEP] * 4


def test_an_older_vehicle_file_with_the_start_step_there_is_still_taken(tmp_path: pathlib.Path) -> None:
    """``affosmc example-config vehicle`` wrote ``stepper.initial_step: 4``: such a file keeps working."""
    from affosmc.base.vehicle import RETIRED_KEYS
    from affosmc.emulator.hil import START_STEP
    from affosmc.tools import check_config

    assert RETIRED_KEYS["stepper.initial_step"][0] == START_STEP
    text = (ROOT / "affosmc" / "base" / "vehicle.yaml").read_text()
    car = tmp_path / "car.yaml"
    car.write_text(text.replace("\nstepper:\n", "\nstepper:\n  initial_step: 4\n", 1))
    assert check_config.check(str(car)) == "vehicle"
    assert parse_settings({"bus": BUS, "vehicle": str(car)})["vehicle"] == str(car)
