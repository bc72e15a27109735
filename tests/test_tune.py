"""``affosmc tune``: a study that resumes after a kill, and gains files every consumer takes as they are."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml

pytest.importorskip("optuna")
pytest.importorskip("distributed")

import optuna
from optuna.trial import TrialState

from affosmc import cli
from affosmc.base.config import ConfigError
from affosmc.base.exits import EX_CONFIG, EX_USAGE
from affosmc.base.gains import load_gains_file, write_gains_file
from affosmc.base.laws import make_params
from affosmc.base.vehicle import controller_nominal, load_vehicle
from affosmc.daemon.settings import controller_params, parse_settings
from affosmc.tools.tune.command import OWNER, JournalFlock, fail_stale_trials, make_sampler, open_storage
from affosmc.tools.tune.objective import References, score

GRID = {
    "duration_s": 5.0, "settle_s": 1.0, "roads": ["D"], "speeds_kmh": [20], "plants": {"nominal": {}},
    "seeds": [1], "tuning_seeds": [11], "laws": ["osmc"],
}


def trials_of(study_dir: pathlib.Path) -> list[optuna.trial.FrozenTrial]:
    storage = open_storage(study_dir / "study.journal")
    return optuna.load_study(study_name="skyhook", storage=storage).get_trials(deepcopy=False)


@pytest.mark.slow  # two studies on Dask, one of them in a process killed after three trials
def test_a_study_resumed_after_a_kill_continues_its_trial_count(tmp_path: pathlib.Path) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump(GRID))
    study = tmp_path / "study"
    base = [sys.executable, "-m", "affosmc", "tune", str(grid), "--law", "skyhook", "--study", str(study),
            "--workers", "1", "--parallel", "1", "--no-figures"]
    proc = subprocess.Popen([*base, "--trials", "1000"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 90.0
        done = 0
        while done < 3 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            if (study / "study.journal").exists():
                done = sum(t.state == TrialState.COMPLETE for t in trials_of(study))
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = [t for t in trials_of(study) if t.state == TrialState.COMPLETE]
    assert 3 <= len(before) < 1000
    target = len(before) + 2
    assert cli.main(["tune", str(grid), "--law", "skyhook", "--study", str(study), "--workers", "1",
                     "--trials", str(target)]) == 0
    after = trials_of(study)
    complete = [t for t in after if t.state == TrialState.COMPLETE]
    assert len(complete) == target
    assert [(t.number, t.params, t.value) for t in complete[:len(before)]] == \
        [(t.number, t.params, t.value) for t in before]  # the first trials are kept, not rerun
    assert not [t for t in after if t.state == TrialState.RUNNING]  # the killed trial was marked failed
    gains = load_gains_file(study / "best-gains.yaml")
    best = min((t for t in complete if t.user_attrs["feasible"]), key=lambda t: t.value)
    assert gains == pytest.approx(best.user_attrs["gains"], rel=0, abs=0)
    assert (study / "history.png").is_file() and (study / "importance.png").is_file()


def test_running_trials_of_dead_or_no_owner_are_failed_and_live_ones_kept(tmp_path: pathlib.Path) -> None:
    """A process killed between asking for a trial and naming itself its owner leaves an unowned one."""
    storage = open_storage(tmp_path / "study.journal")
    study = optuna.create_study(study_name="s", storage=storage, direction="minimize")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = __import__("socket").gethostname()
    live, gone, unowned = study.ask(), study.ask(), study.ask()
    live.set_user_attr(OWNER, f"{host}:{os.getpid()}")
    gone.set_user_attr(OWNER, f"{host}:{dead.pid}")
    assert fail_stale_trials(study, storage, grace_s=0.05) == 2
    states = {t.number: t.state for t in study.get_trials(deepcopy=False)}
    assert states == {live.number: TrialState.RUNNING, gone.number: TrialState.FAIL,
                      unowned.number: TrialState.FAIL}


def test_the_gains_file_round_trips_into_the_daemon_config_and_sim(tmp_path: pathlib.Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    gains = {"h_per_s": 9.870123456789, "mu": 321.5, "delta_mps2": 0.1234567, "hold_n": 250.0}
    path = tmp_path / "osmc.yaml"
    write_gains_file(path, gains, "affosmc tune: osmc\nsecond line")
    assert path.read_text().startswith("# affosmc tune: osmc\n# second line\n")
    assert load_gains_file(path) == gains  # exact floats
    expected = make_params("osmc", controller_nominal(load_vehicle()), gains)
    bus = {"interface": "virtual", "channel": "x"}
    by_path = parse_settings({"bus": bus, "controller": {"law": "osmc", "gains": str(path)}})
    inline = parse_settings({"bus": bus, "controller": {"law": "osmc", "gains": yaml.safe_load(path.read_text())}})
    for settings in (by_path, inline):
        np.testing.assert_array_equal(controller_params(settings), expected)
    # sim takes the same file: the asked-for law gets the gains, the references keep theirs
    args = ["sim", "--controller", "osmc", "--speed", "20", "--duration", "5", "--json"]
    assert cli.main([*args, "--gains", str(path)]) == 0
    tuned = json.loads(capsys.readouterr().out)
    assert cli.main(args) == 0
    default = json.loads(capsys.readouterr().out)
    assert tuned["scenario"]["gains"] == gains
    assert tuned["results"][0]["heave_rms_mps2"] != default["results"][0]["heave_rms_mps2"]
    assert tuned["results"][0]["gap_closed"] != default["results"][0]["gap_closed"]


def test_a_bad_gains_file_names_its_key(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("h_per_s: 3\nmuu: 4\n")
    with pytest.raises(ConfigError) as info:
        parse_settings({"bus": {"interface": "virtual", "channel": "x"}, "controller": {"gains": str(path)}})
    assert info.value.path == "controller.gains.muu"


def test_the_objective_punishes_the_worst_cell_and_travel_beyond_passive_soft() -> None:
    def row(law: str, road: str, value: float, travel: float) -> dict[str, object]:
        return {"controller": law, "road": road, "speed_kmh": 20.0, "plant": "p", "seed": 1,
                "heave_rms_mps2": value, "travel_max_mm": travel}

    refs = References.from_rows([row("passive-soft", "C", 1.0, 10.0), row("passive-hard", "C", 0.8, 5.0),
                                 row("passive-soft", "D", 2.0, 20.0)], "heave_rms_mps2")
    good = score([row("osmc", "C", 0.72, 9.0), row("osmc", "D", 1.8, 20.0)], refs, "heave_rms_mps2", 0.5, 10.0)
    assert good.mean == pytest.approx(0.9) and good.value == pytest.approx(0.9) and good.feasible
    harm = score([row("osmc", "C", 0.96, 9.0), row("osmc", "D", 1.6, 20.0)], refs, "heave_rms_mps2", 0.5, 10.0)
    assert harm.mean == pytest.approx(1.0) and harm.value == pytest.approx(1.0 + 0.5 * 0.2)
    assert harm.worst_cell == "C 20 km/h p"
    wide = score([row("osmc", "C", 0.72, 11.0), row("osmc", "D", 1.8, 20.0)], refs, "heave_rms_mps2", 0.5, 10.0)
    assert not wide.feasible and wide.value == pytest.approx(0.9 + 10.0 * 0.05)


def test_a_process_killed_holding_the_journal_lock_leaves_none(tmp_path: pathlib.Path) -> None:
    """The journal's lock dies with its process: the next writer gets it at once (Optuna's default
    symlink lock would stay behind and make it wait 30 s)."""
    journal = str(tmp_path / "study.journal")
    holder = subprocess.Popen([sys.executable, "-c",
                               "import sys, time; from affosmc.tools.tune.command import JournalFlock; "
                               f"JournalFlock({journal!r}).acquire(); print('held', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        probe = os.open(journal + ".flock", os.O_RDWR)
        try:  # the lock is real while its holder lives
            with pytest.raises(BlockingIOError):
                fcntl.flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)
        finally:
            os.close(probe)
    finally:
        holder.kill()
        holder.wait()
        if holder.stdout is not None:
            holder.stdout.close()
    lock = JournalFlock(journal)
    got: list[bool] = []
    taker = threading.Thread(target=lambda: got.append(lock.acquire()), daemon=True)
    taker.start()
    taker.join(10.0)  # milliseconds when the lock is free; a stale lock would hold it for good
    assert got == [True]
    lock.release()
    with pytest.raises(RuntimeError):
        lock.release()


# ------------------------------------------------------------------------------------ failing trials


def test_fixed_gains_the_law_refuses_exit_78_naming_the_key_before_any_trial(
        tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump(GRID))
    fix = tmp_path / "fix.yaml"
    fix.write_text("modal: 2\nc_sky_nspm: 1000\n")
    study = tmp_path / "study"
    assert cli.main(["tune", str(grid), "--law", "skyhook", "--study", str(study), "--fix", str(fix),
                     "--trials", "2"]) == EX_CONFIG
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["affosmc: config error: --fix.modal: must be 0 or 1, got 2.0"]
    assert not (study / "study.journal").exists()


@pytest.mark.parametrize(("option", "says"), [
    (["--seed", "-1"], "argument --seed: must be 0..4294967295, got -1"),
    (["--seed", str(2**32)], f"argument --seed: must be 0..4294967295, got {2**32}"),
    (["--seed", "1.5"], "argument --seed: expected a whole number, got '1.5'"),
    (["--storage", "{tmp}/a-folder"], "argument --storage: cannot write {tmp}/a-folder: a folder, not a file"),
    (["--storage", "{tmp}/a-file/study.journal"],
     "argument --storage: cannot write into {tmp}/a-file: a file, not a folder"),
    (["--storage", "/proc/affosmc-tune/study.journal"], "argument --storage: cannot write into /proc/affosmc-tune: "),
    (["--storage", "{tmp}/a-file"], "argument --storage: {tmp}/a-file is not an Optuna journal"),
    (["--storage", "{tmp}/a-file.db"], "argument --storage: {tmp}/a-file.db is not an SQLite database"),
    (["--study", "{tmp}/a-file"], "argument --study: cannot write into {tmp}/a-file: a file, not a folder"),
    (["--parallel", "0"], "argument --parallel: must be >= 1, got 0"),
    (["--trials", "0"], "argument --trials: must be >= 1, got 0"),
])
def test_a_bad_option_is_a_one_line_usage_error_before_any_file_is_made(
        tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str], option: list[str], says: str) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump(GRID))
    (tmp_path / "a-folder").mkdir()
    (tmp_path / "a-file").write_text("trials: 3\n")
    (tmp_path / "a-file.db").write_text("trials: 3\n")
    before = sorted(tmp_path.rglob("*"))
    args = [a.format(tmp=tmp_path) for a in option]
    with pytest.raises(SystemExit) as exc:
        cli.main(["tune", str(grid), "--law", "skyhook", "--study", str(tmp_path / "study"), *args])
    assert exc.value.code == EX_USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"affosmc tune: error: {says.format(tmp=tmp_path)}"), err
    assert "Traceback" not in "".join(err)
    assert sorted(tmp_path.rglob("*")) == before  # no study folder, no journal


def test_the_sampler_seed_stays_in_numpys_range_on_a_resumed_study() -> None:
    """--seed takes numpy's whole range; a resumed study seeds with seed + trials done, wrapped into it."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    for kind in ("tpe", "cmaes"):
        study = optuna.create_study(sampler=make_sampler(kind, 2**32 - 1, 5))
        study.ask().suggest_float("x", 0.0, 1.0)  # the sampler seeds its RandomState here


def stored_study(folder: pathlib.Path, grid: dict[str, object] | None) -> None:
    """A skyhook study with one complete feasible trial, made with ``grid`` (None: by an affosmc storing no grid)."""
    from optuna.distributions import FloatDistribution
    from optuna.trial import create_trial

    from affosmc.tools.sweep.grid import parse_grid
    from affosmc.tools.tune.command import check_study, study_identity

    folder.mkdir()
    study = optuna.create_study(study_name="skyhook", storage=open_storage(folder / "study.journal"),
                                direction="minimize")
    if grid is not None:
        check_study(study, study_identity(parse_grid(grid), "skyhook", {}, load_vehicle()), "s")
    gains = {"c_sky_nspm": 2000.0, "hold_n": 50.0}
    study.add_trial(create_trial(params=gains, value=0.9, user_attrs={"feasible": True, "gains": gains},
                                 distributions={k: FloatDistribution(1.0, 30000.0) for k in gains}))


@pytest.mark.parametrize(("change", "key"), [
    ({"tuning_seeds": [12]}, "tuning_seeds"),
    ({"roads": ["C"]}, "roads"),
    ({"speeds_kmh": [20, 40]}, "speeds_kmh"),
    ({"plants": {"nominal": {"load_kg": 1800}}}, "plants"),
    ({"duration_s": 6.0}, "duration_s"),
    ({"tune": {"metric": "roll_rms_radps2"}}, "tune.metric"),
    ({"fix": "c_sky_nspm: 3000\n"}, "--fix"),
])
def test_a_study_resumed_with_another_grid_is_refused_naming_what_differs(
        tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str], change: dict[str, object], key: str) -> None:
    study = tmp_path / "study"
    stored_study(study, GRID)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    left = optuna.load_study(study_name="skyhook", storage=open_storage(study / "study.journal")).ask()
    left.set_user_attr(OWNER, f"{__import__('socket').gethostname()}:{dead.pid}")  # a resume would fail it
    before = [(t.number, t.state, t.value) for t in trials_of(study)]
    fix = change.pop("fix", None)
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump({**GRID, **change}))
    args = ["tune", str(grid), "--law", "skyhook", "--study", str(study), "--trials", "1", "--no-figures"]
    if fix is not None:
        (tmp_path / "fix.yaml").write_text(str(fix))
        args += ["--fix", str(tmp_path / "fix.yaml")]
    assert cli.main(args) == EX_CONFIG
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"affosmc: config error: {key}: the study "), err
    assert "Traceback" not in err[0]
    assert [(t.number, t.state, t.value) for t in trials_of(study)] == before  # none added, none marked failed
    assert not (study / "best-gains.yaml").exists()


def test_a_study_resumed_with_its_own_grid_goes_on_and_an_older_study_takes_the_first_grid(
        tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump(GRID))
    args = ["tune", str(grid), "--law", "skyhook", "--trials", "1", "--no-figures"]
    stored_study(tmp_path / "same", GRID)
    assert cli.main([*args, "--study", str(tmp_path / "same")]) == 0  # one complete trial: nothing to run
    assert load_gains_file(tmp_path / "same" / "best-gains.yaml") == {"c_sky_nspm": 2000.0, "hold_n": 50.0}
    stored_study(tmp_path / "older", None)
    capsys.readouterr()
    assert cli.main([*args, "--study", str(tmp_path / "older")]) == 0
    assert "does not say which grid its trials were scored on" in capsys.readouterr().err
    grid.write_text(yaml.safe_dump({**GRID, "tuning_seeds": [12]}))
    assert cli.main([*args, "--study", str(tmp_path / "older")]) == EX_CONFIG  # it now has this grid's identity


TRIALS_FAILING = """
import json, sys
import optuna
from distributed import Client
from affosmc.base.vehicle import load_vehicle
from affosmc.tools.sweep.engine import ClusterInfo
from affosmc.tools.sweep.grid import parse_grid
from affosmc.tools.sweep.progress import Progress
from affosmc.tools.sweep.store import RunStore
from affosmc.tools.tune import command

def broken(batch):
    raise ValueError("gains.hold_n: no good")

command.compute_batch = broken
grid, runs = json.loads(sys.argv[1]), sys.argv[2]
tuner = command.Tuner(parse_grid(grid), "skyhook", {}, RunStore(runs), load_vehicle())
study = optuna.create_study(direction="minimize")
error = ""
with Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None) as client:
    try:
        tuner.run(client, ClusterInfo("inproc", 1, True), study, 100, 2, Progress(100, "trials"))
    except command.TrialsFailingError as exc:
        error = str(exc)
print(json.dumps({"error": error, "states": [t.state.name for t in study.get_trials(deepcopy=False)],
                  "max_in_a_row": command.MAX_FAILED_IN_A_ROW}))
"""


def test_trials_that_keep_failing_stop_the_search_with_their_reason(tmp_path: pathlib.Path) -> None:
    """Every batch raises: each failed trial is printed with the exception, and the search stops after a few.
    In a process of its own: an in-process Dask cluster leaves state behind in the process that runs it."""
    proc = subprocess.run([sys.executable, "-c", TRIALS_FAILING, json.dumps(GRID), str(tmp_path / "runs")],
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["error"].startswith("3 trials in a row failed; the last: ValueError: gains.hold_n: no good")
    states = result["states"]
    assert states and all(s == "FAIL" for s in states) and len(states) <= 2 + result["max_in_a_row"]
    assert proc.stderr.count("a batch failed twice: ValueError: gains.hold_n: no good") == result["max_in_a_row"]


def test_a_rerun_removes_the_figures_it_no_longer_makes_and_nothing_else(
        tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The figures are the study's as it is now: a study started over in the folder with one trial has no
    importance figure, the earlier one is removed; --no-figures or no feasible trial leaves none of them."""
    from argparse import Namespace

    from optuna.distributions import FloatDistribution

    from affosmc.tools.sweep.grid import parse_grid
    from affosmc.tools.tune import command

    grid = parse_grid(GRID)
    dists = {"c_sky_nspm": FloatDistribution(300.0, 20000.0, log=True), "hold_n": FloatDistribution(1.0, 1000.0)}

    def study_of(n: int, feasible: bool = True) -> optuna.Study:
        study = optuna.create_study(direction="minimize")
        rng = np.random.default_rng(0)
        for _ in range(n):
            gains = {"c_sky_nspm": float(rng.uniform(300.0, 20000.0)), "hold_n": float(rng.uniform(1.0, 1000.0))}
            study.add_trial(optuna.trial.create_trial(
                params=gains, distributions=dists, value=gains["c_sky_nspm"] / 1e4 + gains["hold_n"] / 1e5,
                user_attrs={"feasible": feasible, "gains": gains}))
        return study

    def write_best(study: optuna.Study, no_figures: bool = False) -> int:
        args = Namespace(out=None, law="skyhook", no_figures=no_figures)
        return command._write_best(args, grid, study, tmp_path, tmp_path / "study.journal")

    def figures() -> list[str]:
        return sorted(p.name for p in tmp_path.glob("*.png"))

    (tmp_path / "notes.png").write_text("mine")  # not a name tune gives: left alone
    assert write_best(study_of(12)) == 0
    assert figures() == ["history.png", "importance.png", "notes.png"]
    capsys.readouterr()
    assert write_best(study_of(1)) == 0  # one trial: no importance to compute
    assert figures() == ["history.png", "notes.png"]
    err = capsys.readouterr().err
    assert f"removed {tmp_path / 'importance.png'} (an earlier run's; this one makes none of that name)" in err
    assert write_best(study_of(1), no_figures=True) == 0
    assert figures() == ["notes.png"]
    assert f"removed {tmp_path / 'history.png'}" in capsys.readouterr().err
    assert write_best(study_of(12)) == 0
    assert figures() == ["history.png", "importance.png", "notes.png"]
    assert write_best(study_of(12, feasible=False)) == 1  # no gains file to write, and no figures
    assert figures() == ["notes.png"]


@pytest.mark.slow  # a study on Dask, interrupted
def test_ctrl_c_stops_a_study_in_one_line_and_leaves_no_trial_running(tmp_path: pathlib.Path) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump(GRID))
    study = tmp_path / "study"
    cmd = [sys.executable, "-m", "affosmc", "tune", str(grid), "--law", "skyhook", "--study", str(study),
           "--workers", "2", "--trials", "1000", "--no-figures"]

    def two_trials_done() -> bool:
        if not (study / "study.journal").exists():
            return False
        return sum(t.state == TrialState.COMPLETE for t in trials_of(study)) >= 2

    with (tmp_path / "err").open("w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        deadline = time.monotonic() + 120.0
        while not two_trials_done() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None
        os.killpg(proc.pid, signal.SIGINT)  # the whole group, as a terminal's Ctrl-C
        rc = proc.wait(timeout=60)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    text = (tmp_path / "err").read_text()
    assert rc == 130 and "Traceback" not in text, text
    trials = trials_of(study)
    complete = sum(t.state == TrialState.COMPLETE for t in trials)
    assert text.strip().splitlines()[-1] == (f"affosmc tune: interrupted, {complete} complete trials in "
                                             f"{study / 'study.journal'}; run again to continue")
    assert not [t for t in trials if t.state == TrialState.RUNNING]
