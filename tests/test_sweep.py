"""``affosmc sweep``: grid validation, equality with ``affosmc sim``, resume after a kill, an external cluster,
a worker killed mid-task.

The grids are tiny (5 s runs): each test costs a few seconds, most of it starting Dask workers.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from typing import Any

import numpy as np
import pytest
import yaml

pytest.importorskip("distributed")
pytest.importorskip("pandas")

from distributed import WorkerPlugin

from affosmc import cli
from affosmc.base.config import ConfigError
from affosmc.base.exits import EX_CONFIG, EX_UNAVAILABLE, EX_USAGE
from affosmc.base.laws import CONTROLLERS
from affosmc.emulator.scenario import Scenario
from affosmc.tools.metrics import METRIC_KEYS
from affosmc.tools.sim import run_study
from affosmc.tools.sweep import command, engine
from affosmc.tools.sweep.grid import load_grid, parse_grid
from affosmc.tools.sweep.results import read_table

REPO = pathlib.Path(__file__).resolve().parents[1]
PLANT = {"load_kg": 1800.0, "damper_deviation": -0.1, "friction_n": 75.0}
SMALL = {
    "duration_s": 5.0, "settle_s": 1.0, "roads": ["D"], "speeds_kmh": [20], "plants": {"paper": PLANT},
    "seeds": [1, 2], "tuning_seeds": [11], "laws": ["osmc"],
}


def write_grid(path: pathlib.Path, grid: dict[str, Any]) -> pathlib.Path:
    path.write_text(yaml.safe_dump(grid))
    return path


def table_of(out: pathlib.Path) -> Any:
    path = out / "table.parquet"
    return read_table(path if path.exists() else out / "table.csv")


# ------------------------------------------------------------------------------------ the grid file


def test_shipped_grids_are_valid_and_the_full_grid_is_the_ride_quality_grid() -> None:
    example = load_grid(REPO / "config" / "grid.example.yaml")
    assert example.cells() and set(example.seeds).isdisjoint(example.tuning_seeds)
    full = load_grid(REPO / "config" / "grid.full.yaml")
    assert full.roads == ("B", "C", "D", "E", "bump", "pothole")
    assert full.speeds_kmh == (10.0, 20.0, 40.0, 60.0, 80.0)
    assert len(full.seeds) >= 8 and len(full.tuning_seeds) >= 8
    assert set(full.seeds).isdisjoint(full.tuning_seeds)
    loads = {p.load_kg for p in full.plants}
    assert {None, 1410.0, 2000.0} <= loads
    assert {p.damper_deviation for p in full.plants} >= {None, -0.1, 0.1}
    assert {p.friction_n for p in full.plants} >= {50.0, 100.0}


@pytest.mark.parametrize(("change", "key"), [
    ({"speed_kmh": [10]}, "speed_kmh"),
    ({"roads": ["D", "F"]}, "roads"),
    ({"plants": {"heavy": {"load_kg": 5000.0}}}, "plants.heavy.load_kg"),
    ({"plants": {"heavy": {"load_kg": 2500.0}}}, "plants.heavy.load_kg"),  # beyond the vehicle's max total mass
    ({"plants": {"light": {"load_kg": 1000}}}, "plants.light.load_kg"),  # below its curb mass
    ({"gains": {"osmc": {"modal": 2}}}, "gains.osmc.modal"),  # make_params refuses it
    ({"plants": {"heavy": {"mass_kg": 1500.0}}}, "plants.heavy.mass_kg"),
    ({"plants": {"odd": {"damper_deviation": [0.1, 0.1]}}}, "plants.odd.damper_deviation"),
    ({"tuning_seeds": [2, 12]}, "tuning_seeds"),
    ({"laws": ["osmc", "lqr"]}, "laws"),
    ({"gains": {"osmc": {"h_per_sec": 3.0}}}, "gains.osmc.h_per_sec"),
    ({"gains": {"osmc": "no/such/file.yaml"}}, "gains.osmc"),
    ({"duration_s": "long"}, "duration_s"),
    # what affosmc sim refuses: the grid's runs are sim's runs
    ({"speeds_kmh": [20, 100000]}, "speeds_kmh"),
    ({"duration_s": 1.0, "settle_s": 0.0}, "duration_s"),
    ({"duration_s": 4.0}, "duration_s"),
    ({"seeds": [1, 2**40]}, "seeds"),
    ({"tuning_seeds": [2**32]}, "tuning_seeds"),
    ({"plants": {"odd": {"damper_deviation": 1.5}}}, "plants.odd.damper_deviation"),
    ({"plants": {"odd": {"friction_n": [75, 75, 75, 1500]}}}, "plants.odd.friction_n"),
])
def test_a_bad_grid_names_its_key_and_exits_78(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str],
                                               change: dict[str, Any], key: str) -> None:
    path = write_grid(tmp_path / "bad.yaml", {**SMALL, **change})
    with pytest.raises(ConfigError) as info:
        load_grid(path)
    assert info.value.path == key
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == EX_CONFIG
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"affosmc: config error: {key}: ")
    assert not (tmp_path / "out").exists()
    assert cli.main(["check-config", str(path)]) == EX_CONFIG
    assert capsys.readouterr().err.strip() == err[-1]


@pytest.mark.parametrize("scheduler", ["no-port-here", "tcp://", "foo://host:8786"])
def test_a_scheduler_that_is_no_address_exits_69_in_one_line(tmp_path: pathlib.Path, scheduler: str,
                                                               capsys: pytest.CaptureFixture[str],
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """Refused before a Dask Client is made: a Client whose constructor fails is left half-built."""
    def no_client(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"a Client was made for {args!r}")

    monkeypatch.setattr(engine, "Client", no_client)
    path = write_grid(tmp_path / "g.yaml", SMALL)
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out"), "--scheduler", scheduler]) == EX_UNAVAILABLE
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"affosmc sweep: scheduler unavailable: {scheduler}: ") and "Traceback" not in err[-1]


@pytest.mark.parametrize(("out", "says"), [
    ("a-file", "cannot write into {tmp}/a-file: a file, not a folder"),
    ("a-file/sub", "cannot write into {tmp}/a-file/sub: a file, not a folder ({tmp}/a-file is)"),
    ("/proc/affosmc-sweep-out", "cannot write into /proc/affosmc-sweep-out: "),  # no place for a folder, root or not
])
def test_an_out_that_cannot_be_a_folder_is_a_usage_error_before_anything_is_made(
        tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str], out: str, says: str) -> None:
    (tmp_path / "a-file").write_text("not a folder")
    grid = write_grid(tmp_path / "g.yaml", SMALL)
    target = out if out.startswith("/") else str(tmp_path / out)
    before = sorted(tmp_path.rglob("*"))
    with pytest.raises(SystemExit) as exc:
        cli.main(["sweep", str(grid), "--out", target])
    assert exc.value.code == EX_USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"affosmc sweep: error: argument --out: {says.format(tmp=tmp_path)}"), err
    assert sorted(tmp_path.rglob("*")) == before and (tmp_path / "a-file").read_text() == "not a folder"


def test_a_default_out_where_nothing_can_be_written_is_a_usage_error(
        tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    grid = write_grid(tmp_path / "g.yaml", SMALL)
    monkeypatch.chdir("/proc")  # sweep-runs/g cannot be made here
    assert cli.main(["sweep", str(grid)]) == EX_USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("affosmc sweep: cannot write into sweep-runs/g: "), err


def test_the_grid_takes_the_limits_of_affosmc_sim() -> None:
    """The extremes sim takes are grid values too (and one step beyond is refused above)."""
    grid = parse_grid({**SMALL, "speeds_kmh": [1, 200], "duration_s": 4.001, "seeds": [0, 2**32 - 1],
                       "plants": {"x": {"damper_deviation": 1.0, "friction_n": 1000}}})
    assert grid.speeds_kmh == (1.0, 200.0) and grid.seeds == (0, 2**32 - 1)


def test_gains_of_a_grid_come_inline_or_from_a_gains_file(tmp_path: pathlib.Path) -> None:
    (tmp_path / "osmc.yaml").write_text("# tuned\nh_per_s: 12.5\nhold_n: 100\n")
    grid = parse_grid({**SMALL, "gains": {"osmc": "osmc.yaml", "skyhook": {"c_sky_nspm": 4000}}}, tmp_path)
    assert grid.gains == {"osmc": {"h_per_s": 12.5, "hold_n": 100.0}, "skyhook": {"c_sky_nspm": 4000.0}}


# ------------------------------------------------------------------------------- sweeps on Dask


def sim_rows(seed: int, gains: dict[str, float] | None = None) -> list[dict[str, Any]]:
    sc = Scenario(road="D", speeds_kmh=(20.0,), duration_s=5.0, seed=seed, settle_s=1.0, gains=gains or {}, **PLANT)
    rows, _ = run_study(list(CONTROLLERS), sc)
    return rows


def test_the_summary_gives_each_gap_closed_over_the_seeds_as_sim_computes_it_per_seed() -> None:
    """gap_closed_av (the a_v gap of the comfort tables) stands beside gap_closed and gap_closed_wk."""
    from affosmc.tools.sweep import results

    rows = [{**r, "road": "D", "plant": "paper", "seed": seed} for seed in (1, 2) for r in sim_rows(seed)]
    summary = results.summarise(results.complete_rows(rows))
    for entry in summary:
        ours = [r for r in rows if r["controller"] == entry["controller"]]
        for key in ("gap_closed", "gap_closed_wk", "gap_closed_av"):
            values = [r[key] for r in ours if r[key] is not None]
            assert entry[key]["n"] == len(values), (entry["controller"], key)
            if values:
                assert entry[key]["mean"] == pytest.approx(float(np.mean(values)), rel=1e-12, abs=0)
    osmc = next(e for e in summary if e["controller"] == "osmc")
    assert osmc["gap_closed_av"]["n"] == 2 and osmc["gap_closed_av"]["std"] is not None


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    tmp = tmp_path_factory.mktemp("sweep")
    grid = write_grid(tmp / "grid.yaml", SMALL)
    out = tmp / "out"
    assert cli.main(["sweep", str(grid), "--out", str(out), "--workers", "2", "--batch", "2"]) == 0
    return out


@pytest.mark.slow  # Dask workers start
def test_a_two_worker_sweep_equals_affosmc_sim_bit_for_bit(local_sweep: pathlib.Path) -> None:
    table = table_of(local_sweep)
    laws = {"osmc", "passive-soft", "passive-medium", "passive-hard", "active-skyhook"}
    assert len(table) == 2 * len(laws) and set(table["controller"]) == laws
    keys = [*METRIC_KEYS, "gap_closed", "gap_closed_wk", "gap_closed_av"]
    for seed in (1, 2):
        for ref in sim_rows(seed):
            if ref["controller"] not in laws:
                continue
            row = table[(table["seed"] == seed) & (table["controller"] == ref["controller"])].iloc[0]
            for key in keys:
                if ref.get(key) is None:
                    assert row[key] is None or np.isnan(row[key]), key
                else:
                    assert row[key] == ref[key], (seed, ref["controller"], key)  # bit for bit
    summary = json.loads((local_sweep / "summary.json").read_text())
    assert summary["computed"] == 10 and summary["failed"] == 0
    osmc = next(c for c in summary["cells"] if c["controller"] == "osmc")
    assert osmc["ratio_heave_rms_mps2"]["n"] == 2
    assert osmc["gap_closed_av"]["mean"] == pytest.approx(
        float(table[table["controller"] == "osmc"]["gap_closed_av"].mean()), rel=1e-12, abs=0)
    assert sorted(p.name for p in (local_sweep / "figures").iterdir()) == [
        "gap-closed-active-skyhook.png", "gap-closed-osmc.png", "heave-ratio-box.png"]


@pytest.fixture
def dask_cluster(tmp_path: pathlib.Path) -> Iterator[str]:
    """A real scheduler and two single-thread workers on 127.0.0.1, no dashboards."""
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
                               "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        deadline = time.monotonic() + 30.0
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", "--scheduler-file", str(sched_file),
                                           "--nthreads", "1", "--nworkers", "1", "--host", "127.0.0.1",
                                           "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                          start_new_session=True))
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address
    finally:
        # SIGKILL to each process group (a worker's nanny and its worker process): nothing of the
        # cluster is asserted after the test, and a graceful close of nannies and scheduler took ~8 s
        for p in reversed(procs):
            with suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
        for p in procs:
            p.wait(timeout=20)


@pytest.mark.slow  # Dask workers start
def test_an_external_scheduler_gives_the_same_table(tmp_path: pathlib.Path, dask_cluster: str,
                                                    local_sweep: pathlib.Path) -> None:
    grid = write_grid(tmp_path / "grid.yaml", SMALL)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(grid), "--out", str(out), "--scheduler", dask_cluster, "--no-figures"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["computed"] == 10 and summary["cluster"].startswith(f"scheduler {dask_cluster}, 2 workers")
    a, b = table_of(local_sweep), table_of(out)
    assert list(a.columns) == list(b.columns)
    assert a.equals(b)


@pytest.mark.slow  # Dask workers start
def test_a_killed_sweep_resumes_and_recomputes_none_of_its_runs(tmp_path: pathlib.Path) -> None:
    grid = write_grid(tmp_path / "grid.yaml", {**SMALL, "speeds_kmh": [10, 20, 30], "seeds": [1, 2, 3, 4]})
    total = 3 * 4 * 5
    out = tmp_path / "out"
    runs = out / "runs"
    cmd = [sys.executable, "-m", "affosmc", "sweep", str(grid), "--out", str(out), "--workers", "1", "--batch", "1",
           "--no-figures"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60.0
        while len(list(runs.glob("*/*.json"))) < 3 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.005)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep, its scheduler and its worker, at once
        proc.wait()
    stored = {p: p.stat().st_mtime_ns for p in runs.glob("*/*.json")}
    assert 3 <= len(stored) < total, "the sweep was not killed half-way"
    assert cli.main(["sweep", str(grid), "--out", str(out), "--workers", "1", "--no-figures"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reused"] == len(stored) and summary["computed"] == total - len(stored)
    assert {p: p.stat().st_mtime_ns for p in stored} == stored  # not one stored run was written again
    assert len(table_of(out)) == total


# --------------------------------------------------------------------------- a worker dying mid-task


class VictimPlugin(WorkerPlugin):
    """Worker plugin base: ``act`` on its own worker process when the victim batch starts executing, its pid
    and key a line in the ``log`` file first. The victim is the first sweep task any worker starts (claimed
    atomically in ``victim``; a retry under the key with ``-retry`` is the same batch); it is acted on the first
    time it runs (``always=False``) or every time (``always=True``). Pickled by value: the workers cannot
    import this test module."""

    def __init__(self, folder: pathlib.Path, always: bool, log: str) -> None:
        self.victim = str(folder / "victim")
        self.log = str(folder / log)
        self.always = always

    def act(self) -> None:
        raise NotImplementedError

    def transition(self, key: Any, start: str, finish: str, **kwargs: Any) -> None:
        if finish != "executing" or not str(key).startswith("affosmc-runs-"):
            return
        batch = str(key).removesuffix("-retry")
        claim = f"{self.victim}.{os.getpid()}"
        pathlib.Path(claim).write_text(batch)
        with suppress(FileExistsError):
            os.link(claim, self.victim)  # atomic: exactly one batch becomes the victim
        os.unlink(claim)
        if pathlib.Path(self.victim).read_text() != batch or (not self.always and os.path.exists(self.log)):
            return
        fd = os.open(self.log, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
        os.write(fd, f"{os.getpid()} {key}\n".encode())
        os.close(fd)
        self.act()


class KillWorker(VictimPlugin):
    """``VictimPlugin`` that SIGKILLs its worker process; every death a line in ``deaths``."""

    name = "test-kill-worker"

    def __init__(self, folder: pathlib.Path, always: bool) -> None:
        super().__init__(folder, always, "deaths")

    def act(self) -> None:
        os.kill(os.getpid(), signal.SIGKILL)  # the worker process dies with the task executing


@pytest.fixture
def killing_sweep(monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[[pathlib.Path, bool], None]]:
    """``killing_sweep(folder, always)``: the sweep command's embedded cluster gets ``KillWorker`` on its workers."""
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    real_client = command.dask_client

    def arm(folder: pathlib.Path, always: bool) -> None:
        @contextmanager
        def client_with_killer(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
            with real_client(scheduler, workers) as (client, info):
                client.register_plugin(KillWorker(folder, always), name=KillWorker.name)
                yield client, info

        monkeypatch.setattr(command, "dask_client", client_with_killer)

    yield arm
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


@pytest.mark.slow  # Dask workers start
def test_a_worker_killed_mid_task_is_replaced_and_its_task_rerun(tmp_path: pathlib.Path, killing_sweep: Any,
                                                                 local_sweep: pathlib.Path) -> None:
    grid = write_grid(tmp_path / "grid.yaml", SMALL)
    out = tmp_path / "out"
    killing_sweep(tmp_path, False)
    assert cli.main(["sweep", str(grid), "--out", str(out), "--workers", "2", "--batch", "2", "--no-figures"]) == 0
    deaths = (tmp_path / "deaths").read_text().splitlines()
    assert len(deaths) == 1, deaths  # one worker process died, with the victim task executing
    summary = json.loads((out / "summary.json").read_text())
    assert summary["computed"] == 10 and summary["failed"] == 0
    assert table_of(out).equals(table_of(local_sweep))  # the rerun task gave the same rows, bit for bit


@pytest.mark.slow  # Dask workers start
def test_a_task_that_always_kills_its_worker_fails_and_the_sweep_exits_1(
        tmp_path: pathlib.Path, killing_sweep: Any, capsys: pytest.CaptureFixture[str]) -> None:
    grid = write_grid(tmp_path / "grid.yaml", SMALL)
    out = tmp_path / "out"
    killing_sweep(tmp_path, True)
    assert cli.main(["sweep", str(grid), "--out", str(out), "--workers", "2", "--batch", "2", "--no-figures"]) == 1
    deaths = (tmp_path / "deaths").read_text().splitlines()
    assert len(deaths) == 2 and len({d.split()[0] for d in deaths}) == 2, deaths  # two worker processes, then given up
    victim = (tmp_path / "victim").read_text()
    assert all(d.split()[1] == victim for d in deaths)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == 2 and summary["computed"] == 8  # the victim's batch of two runs, reported
    assert len(table_of(out)) == 8
    failed = [line for line in capsys.readouterr().err.splitlines() if "FAILED twice" in line]
    assert len(failed) == 2 and all("KilledWorker" in line for line in failed), failed


@pytest.mark.slow  # a Dask worker starts
def test_a_finished_batch_whose_result_never_arrives_is_a_failed_batch_not_a_hang() -> None:
    """The worker holding a finished batch's result is frozen (SIGSTOP) before the result is fetched:
    the fetch gives up after its bound and the batch goes to ``on_failure``, the other one to ``on_rows``."""
    import threading

    from affosmc.base.vehicle import load_vehicle
    from affosmc.tools.sweep.runs import grid_specs

    specs = grid_specs(parse_grid(SMALL), load_vehicle())[:2]
    batches = [[specs[0]], [specs[1]]]
    keys = [["a" * 32], ["b" * 32]]
    rows: list[Any] = []
    failures: list[tuple[BaseException, str]] = []
    frozen: list[bool] = []
    with engine.dask_client(workers=1) as (client, _):
        (pid,) = client.run(os.getpid).values()
        task_keys = {engine._task_key(b, k) for b, k in zip(batches, keys, strict=True)}

        def both_finished() -> bool:  # who_has: the workers holding each key's result, none until it is finished
            held = client.who_has()
            return all(held.get(key) for key in task_keys)

        def on_rows(batch: Any, batch_keys: Any, got: list[dict[str, Any]]) -> None:
            if not rows:  # the first result is in: freeze the worker once it holds the second, finished
                deadline = time.monotonic() + 20.0
                while not both_finished() and time.monotonic() < deadline:
                    time.sleep(0.01)
                if both_finished():
                    os.kill(pid, signal.SIGSTOP)
                    frozen.append(True)
            rows.append((batch_keys, got))

        def on_failure(batch: Any, exc: BaseException, how: str) -> None:
            failures.append((exc, how))

        sweep = threading.Thread(target=engine.run_batches, daemon=True,
                                 args=(client, batches, keys, on_rows, on_failure, lambda batch: 2.0))
        try:
            sweep.start()
            sweep.join(45.0)  # ~2 s with the bound; without one, until the worker runs again
            finished = not sweep.is_alive()
        finally:
            with suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)
            sweep.join(60.0)
    assert frozen, "the second batch did not finish"
    assert finished, "run_batches kept waiting for the result of a frozen worker"
    assert len(rows) == 1 and len(rows[0][1]) == 1
    assert len(failures) == 1 and isinstance(failures[0][0], engine.ResultLostError)
    assert "did not arrive within 2 s" in str(failures[0][0])
    assert failures[0][1] == "once (result lost after 2 s)"  # computed once: not "FAILED twice"


class FreezeWorker(VictimPlugin):
    """``VictimPlugin`` that SIGSTOPs its worker process; its pid a line in ``frozen`` first. Its retry (the key
    with ``-retry``) freezes its worker too when ``always``."""

    name = "test-freeze-worker"

    def __init__(self, folder: pathlib.Path, always: bool) -> None:
        super().__init__(folder, always, "frozen")

    def act(self) -> None:
        os.kill(os.getpid(), signal.SIGSTOP)  # the worker process freezes with the task executing


@pytest.mark.slow  # Dask workers start
@pytest.mark.parametrize("always", [False, True], ids=["frozen once", "frozen again"])
def test_a_batch_whose_worker_freezes_mid_task_is_cancelled_and_run_once_more_elsewhere(
        tmp_path: pathlib.Path, always: bool) -> None:
    """A worker frozen (SIGSTOP) while it runs a batch: past the running bound (3 s here) the batch is cancelled
    and run once more, on the other worker; frozen there too, it fails, counted as two attempts. Without the
    bound the sweep waited for Dask to give up on the worker (its worker-ttl, 5 min)."""
    import threading

    import cloudpickle

    from affosmc.base.vehicle import load_vehicle
    from affosmc.tools.sweep.runs import grid_specs

    specs = grid_specs(parse_grid(SMALL), load_vehicle())[:2]
    batches = [[specs[0]], [specs[1]]]
    keys = [["a" * 32], ["b" * 32]]
    rows: list[Any] = []
    failures: list[tuple[BaseException, str]] = []
    errors: list[BaseException] = []
    frozen = tmp_path / "frozen"

    def frozen_pids() -> list[int]:
        return [int(line.split()[0]) for line in frozen.read_text().splitlines()] if frozen.exists() else []

    def sweep(client: Any) -> None:
        try:
            engine.run_batches(client, batches, keys, lambda batch, batch_keys, got: rows.append((batch_keys, got)),
                               lambda batch, exc, how: failures.append((exc, how)), run_timeout_s=lambda batch: 3.0)
        except BaseException as exc:  # asserted below
            errors.append(exc)

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        with engine.dask_client(workers=2) as (client, _):
            workers = list(client.run(os.getpid).values())
            client.register_plugin(FreezeWorker(tmp_path, always), name=FreezeWorker.name)
            thread = threading.Thread(target=sweep, args=(client,), daemon=True)
            t0 = time.monotonic()
            try:
                thread.start()
                thread.join(60.0)  # ~4 s a hang with the bound and a look a second
                finished, took = not thread.is_alive(), time.monotonic() - t0
            finally:
                for pid in frozen_pids():  # thawed before the cluster closes
                    with suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGCONT)
                thread.join(60.0)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    deadline = time.monotonic() + 30.0  # the cluster is closed: none of its worker processes is left
    while any(pathlib.Path(f"/proc/{pid}").exists() for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [pid for pid in workers if pathlib.Path(f"/proc/{pid}").exists()]
    assert not errors, errors
    assert finished, "run_batches kept waiting for a batch on a frozen worker"
    pids = frozen_pids()
    assert len(pids) == (2 if always else 1) and len(set(pids)) == len(pids)  # run once more on the other worker
    assert took >= 3.0
    if always:
        assert len(rows) == 1 and len(failures) == 1
        error, how = failures[0]
        assert isinstance(error, engine.BatchHungError) and "still running 3 s after" in str(error)
        assert how == "twice (still running after 3 s each time, cancelled)"
    else:
        assert not failures and sorted(k for k, _ in rows) == keys and all(len(got) == 1 for _, got in rows)


class NeverArrives:
    """A finished batch's future whose result does not come within the wait (or whose fetch fails)."""

    status = "finished"

    def __init__(self, error: Exception) -> None:
        self.error = error

    def result(self, timeout: float) -> Any:
        raise self.error


def test_a_failed_batch_says_what_happened_to_it_with_its_attempts_counted() -> None:
    from distributed import KilledWorker

    def lost(error: Exception) -> engine.ResultLostError:
        with pytest.raises(engine.ResultLostError) as caught:
            engine.batch_rows(NeverArrives(error), 2.0)
        return caught.value

    assert engine.how_failed(lost(TimeoutError())) == "once (result lost after 2 s)"
    assert engine.how_failed(lost(OSError("connection closed"))) == "once (result could not be fetched)"
    assert engine.how_failed(ValueError("boom")) == "twice"  # raised, and raised again when retried
    assert engine.how_failed(KilledWorker("k", None, 1)) == "twice (its worker died each time)"
    assert engine.how_failed(KilledWorker("k", None, 3)) == "4 times (its worker died each time)"  # Dask's default


def test_a_batch_whose_result_was_lost_is_listed_as_computed_once(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """The sweep's failure list and counts for a batch that was computed once and whose result never came."""
    from affosmc.tools.sweep.runs import compute_batch

    def run_batches(client: Any, batches: Any, keys: Any, on_rows: Any, on_failure: Any) -> None:
        for batch, batch_keys in zip(batches, keys, strict=True):
            if batch[0].law == "osmc":  # its worker froze holding the result
                try:
                    engine.batch_rows(NeverArrives(TimeoutError()), 2.0)
                except engine.ResultLostError as exc:
                    on_failure(batch, exc, engine.how_failed(exc))
            else:
                on_rows(batch, batch_keys, compute_batch(list(batch)))

    @contextmanager
    def no_cluster(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
        yield None, engine.ClusterInfo("in-process stand-in", 1, True)

    monkeypatch.setattr(command, "run_batches", run_batches)
    monkeypatch.setattr(command, "dask_client", no_cluster)
    grid = write_grid(tmp_path / "grid.yaml", {**SMALL, "seeds": [1]})
    out = tmp_path / "out"
    assert cli.main(["sweep", str(grid), "--out", str(out), "--batch", "1", "--no-figures"]) == 1
    lines = capsys.readouterr().err.splitlines()
    failed = [line for line in lines if "FAILED" in line]
    assert len(failed) == 1, failed
    assert failed[0].startswith("affosmc sweep: FAILED once (result lost after 2 s): ") and "osmc" in failed[0]
    assert failed[0].endswith("ResultLostError: the task finished but its result did not arrive within 2 s "
                              "(the worker holding it died or hangs)")
    assert lines[-1].startswith("4 runs computed in ") and lines[-1].endswith(" s, 0 reused, 1 failed")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == 1 and summary["computed"] == 4


def test_the_result_bound_grows_with_the_simulated_time_of_the_batch() -> None:
    from affosmc.base.vehicle import load_vehicle
    from affosmc.tools.sweep.runs import grid_specs

    specs = grid_specs(parse_grid({**SMALL, "duration_s": 600.0}), load_vehicle())
    assert engine.result_timeout_s(specs[:1]) == engine.RESULT_WAIT_FLOOR_S + 600.0 / engine.RESULT_WAIT_SIM_SPEED
    assert engine.result_timeout_s(specs[:4]) > engine.result_timeout_s(specs[:1]) >= 120.0


# ------------------------------------------------------------------------------------- run keys


def test_a_change_of_a_laws_tuned_gains_gives_its_runs_new_keys(tmp_path: pathlib.Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """The key covers the law's merged parameter array, not only the grid's overrides."""
    import dataclasses

    from affosmc.base import laws
    from affosmc.base.vehicle import load_vehicle
    from affosmc.tools.sweep.runs import grid_specs
    from affosmc.tools.sweep.store import RunStore

    grid = parse_grid({**SMALL, "laws": ["skyhook", "osmc"]})
    vehicle = load_vehicle()
    specs = grid_specs(grid, vehicle)
    before = command.Sweeper(RunStore(tmp_path / "runs"), vehicle).keys(specs)
    skyhook = laws.BY_NAME["skyhook"]
    monkeypatch.setitem(laws.BY_NAME, "skyhook",
                        dataclasses.replace(skyhook, gains={**skyhook.gains, "hold_n": skyhook.gains["hold_n"] + 1}))
    after = command.Sweeper(RunStore(tmp_path / "runs"), vehicle).keys(specs)
    changed = {s.law for s, a, b in zip(specs, before, after, strict=True) if a != b}
    assert changed == {"skyhook"}


def test_the_documented_external_cluster_listens_on_loopback_only() -> None:
    """docs/sweep.md's scheduler and worker lines bind every port (comm, HTTP routes) to 127.0.0.1."""
    text = (REPO / "docs" / "sweep.md").read_text().replace("\\\n", " ")
    lines = [" ".join(line.split()) for line in text.splitlines() if line.strip().startswith("dask ")]
    assert {line.split()[1] for line in lines} == {"scheduler", "worker"}
    for line in lines:
        assert "--host 127.0.0.1" in line and "--no-dashboard" in line, line
        assert "--dashboard-address 127.0.0.1:0" in line, line


# ------------------------------------------------------------------------------ failed runs in the output


def failing_compute(failing: Callable[[Any], bool]) -> Callable[..., str]:
    """A stand-in for ``command._compute``: the runs ``failing`` picks fail, the others are computed in-process."""
    from affosmc.tools.sweep.runs import compute_batch

    def compute(args: Any, sweeper: command.Sweeper, todo: list[Any]) -> str:
        ok = [(s, k) for s, k in todo if not failing(s)]
        sweeper.failures += [(s, "twice", "RuntimeError: boom") for s, _ in todo if failing(s)]
        for (_, key), row in zip(ok, compute_batch([s for s, _ in ok]) if ok else [], strict=True):
            sweeper.store.put(key, {**row, "key": key})
            sweeper.computed += 1
        return "in-process stand-in"

    return compute


@pytest.mark.parametrize("failing", ["osmc", "every law"])
def test_failed_runs_are_listed_and_the_outputs_written_without_their_rows(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        failing: str) -> None:
    grid = write_grid(tmp_path / "grid.yaml", SMALL)
    out = tmp_path / "out"
    monkeypatch.setattr(command, "_compute", failing_compute(lambda s: failing != "osmc" or s.law == "osmc"))
    assert cli.main(["sweep", str(grid), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.splitlines()
    failed = [i for i, line in enumerate(lines) if line.startswith("affosmc sweep: FAILED twice: ")]
    n_failed = 2 if failing == "osmc" else 10
    assert len(failed) == n_failed and all("RuntimeError: boom" in lines[i] for i in failed)
    assert max(failed) < min(i for i, line in enumerate(lines) if line.startswith("wrote "))  # listed first
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == n_failed and summary["computed"] == 10 - n_failed
    table = table_of(out)
    assert len(table) == 10 - n_failed and "osmc" not in set(table["controller"])
    figures = sorted(p.name for p in (out / "figures").iterdir()) if (out / "figures").exists() else []
    if failing == "osmc":
        assert figures == ["gap-closed-active-skyhook.png", "heave-ratio-box.png"]  # no heat map of a law without rows
    else:
        assert figures == [] and summary["cells"] == []


# ------------------------------------------------------------------------------------------- Ctrl-C


def interrupt(cmd: list[str], ready: Callable[[int], bool], err_path: pathlib.Path) -> tuple[int, str]:
    """Run ``cmd`` in its own process group, send SIGINT to the whole group (as a terminal's Ctrl-C does)
    once ``ready(group id)``; the exit status and stderr. Nothing of the group may outlive the command."""
    with err_path.open("w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        deadline = time.monotonic() + 120.0
        while not ready(proc.pid) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.01)
        assert proc.poll() is None, "the command ended before it could be interrupted"
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=60)
        deadline = time.monotonic() + 5.0  # the resource tracker ends when it sees the command gone
        while (left := group_members(proc.pid)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not left, f"outlived the command: {left}"
    finally:
        with suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    return rc, err_path.read_text()


def group_members(pgid: int) -> dict[int, str]:
    """The living processes of process group ``pgid``: pid -> command line."""
    out = {}
    for entry in pathlib.Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            state, _ppid, pgrp = stat[stat.rindex(")") + 2:].split()[:3]
            if int(pgrp) == pgid and state != "Z":
                out[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError):
            continue
    return out


@pytest.mark.slow  # Dask workers start
def test_ctrl_c_stops_a_sweep_in_one_line_and_keeps_its_runs(tmp_path: pathlib.Path) -> None:
    grid = write_grid(tmp_path / "grid.yaml", {**SMALL, "speeds_kmh": [10, 20, 30], "seeds": [1, 2, 3, 4]})
    out = tmp_path / "out"
    runs = out / "runs"
    cmd = [sys.executable, "-m", "affosmc", "sweep", str(grid), "--out", str(out), "--workers", "2", "--batch", "1",
           "--no-figures"]
    rc, err = interrupt(cmd, lambda _: len(list(runs.glob("*/*.json"))) >= 3, tmp_path / "err")
    assert rc == 130, err
    assert "Traceback" not in err and " ERROR " not in err, err
    last = err.strip().splitlines()[-1]
    stored = len(list(runs.glob("*/*.json")))
    assert last == f"affosmc sweep: interrupted, {stored} of 60 runs stored in {out}; run again to continue"
    assert 3 <= stored < 60


@pytest.mark.slow  # Dask workers start
def test_ctrl_c_while_the_cluster_starts_stops_the_sweep_in_one_line(tmp_path: pathlib.Path) -> None:
    """The SIGINT reaches the first worker process as it starts: it ignores it from its first instruction."""
    grid = write_grid(tmp_path / "grid.yaml", SMALL)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "affosmc", "sweep", str(grid), "--out", str(out), "--workers", "2", "--no-figures"]

    def a_worker_forked(pgid: int) -> bool:  # the fork server and a process it forked (same command line)
        return sum("multiprocessing.forkserver" in c for c in group_members(pgid).values()) >= 2

    rc, err = interrupt(cmd, a_worker_forked, tmp_path / "err")
    assert rc == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err and " ERROR " not in err, err
    assert err.strip().splitlines()[-1] == (f"affosmc sweep: interrupted, 0 of 10 runs stored in {out}; run again "
                                            f"to continue")


def fork_server() -> Any:
    """This process's fork server (multiprocessing keeps one; ``_forkserver_pid`` is None while none runs)."""
    from multiprocessing import forkserver

    return forkserver._forkserver


def forked_process_exit(signum: int) -> int | None:
    """The exit status of a process forked by this process's fork server that raises ``signum`` at once."""
    import multiprocessing

    proc = multiprocessing.get_context("forkserver").Process(target=signal.raise_signal, args=(signum,))
    proc.start()
    proc.join(30)
    return proc.exitcode


@pytest.mark.slow  # Dask workers start
def test_the_embedded_clusters_fork_server_is_gone_when_it_closes() -> None:
    """A command run in-process (a notebook, the tests) leaves no fork server behind; its workers were forked
    ignoring SIGINT."""
    with engine.dask_client(workers=1) as (client, _):
        server = fork_server()._forkserver_pid
        assert server is not None and set(client.run(os.getppid).values()) == {server}
        assert forked_process_exit(signal.SIGINT) == 0  # ignored: no KeyboardInterrupt
    assert fork_server()._forkserver_pid is None
    with pytest.raises(ChildProcessError):
        os.waitpid(server, os.WNOHANG)  # reaped, not a zombie nor running


@pytest.mark.slow  # Dask workers start
def test_a_fork_server_running_before_the_embedded_cluster_is_kept_and_not_used() -> None:
    """A fork server of the caller's (it hands its children a KeyboardInterrupt on SIGINT) is set aside while
    the cluster runs on one deaf to SIGINT, and in use again afterwards."""
    fork_server().ensure_running()
    theirs = fork_server()._forkserver_pid
    try:
        assert forked_process_exit(signal.SIGINT) == 1  # KeyboardInterrupt, with its traceback
        with engine.dask_client(workers=1) as (client, _):
            ours = fork_server()._forkserver_pid
            assert ours not in (None, theirs) and set(client.run(os.getppid).values()) == {ours}
            assert forked_process_exit(signal.SIGINT) == 0
        assert fork_server()._forkserver_pid == theirs
        assert os.waitpid(theirs, os.WNOHANG) == (0, 0)  # still running
        assert forked_process_exit(signal.SIGTERM) == -signal.SIGTERM  # and forking
        with pytest.raises(ChildProcessError):
            os.waitpid(ours, os.WNOHANG)
    finally:
        fork_server()._stop()


def test_a_rerun_with_fewer_laws_removes_the_figures_it_no_longer_makes_and_nothing_else(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    figures = out / "figures"
    monkeypatch.setattr(command, "_compute", failing_compute(lambda s: False))
    two = write_grid(tmp_path / "two.yaml", {**SMALL, "seeds": [1], "laws": ["osmc", "skyhook"]})
    assert cli.main(["sweep", str(two), "--out", str(out)]) == 0
    ours = ["gap-closed-active-skyhook.png", "gap-closed-osmc.png", "gap-closed-skyhook.png", "heave-ratio-box.png"]
    assert sorted(p.name for p in figures.iterdir()) == ours
    for name in ("notes.png", "gap-closed-by-hand.png"):  # not names the sweep gives: left alone
        (figures / name).write_text("mine")
    capsys.readouterr()
    one = write_grid(tmp_path / "one.yaml", {**SMALL, "seeds": [1], "laws": ["osmc"]})
    assert cli.main(["sweep", str(one), "--out", str(out)]) == 0
    assert sorted(p.name for p in figures.iterdir()) == [
        "gap-closed-active-skyhook.png", "gap-closed-by-hand.png", "gap-closed-osmc.png", "heave-ratio-box.png",
        "notes.png"]
    assert f"removed {figures / 'gap-closed-skyhook.png'} (an earlier sweep's" in capsys.readouterr().err
    assert cli.main(["sweep", str(one), "--out", str(out), "--no-figures"]) == 0  # none made: none of ours left
    assert sorted(p.name for p in figures.iterdir()) == ["gap-closed-by-hand.png", "notes.png"]


def test_a_rerun_in_the_other_format_removes_the_earlier_table_and_nothing_else(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """Only the table of this run's format is left: a reader taking table.parquet first never reads a stale one."""
    pytest.importorskip("pyarrow")
    out = tmp_path / "out"
    monkeypatch.setattr(command, "_compute", failing_compute(lambda s: False))
    one = write_grid(tmp_path / "one.yaml", {**SMALL, "seeds": [1], "laws": ["osmc"]})
    assert cli.main(["sweep", str(one), "--out", str(out), "--format", "parquet", "--no-figures"]) == 0
    (out / "table.old.csv").write_text("mine")  # not a name the sweep gives: left alone
    capsys.readouterr()
    two = write_grid(tmp_path / "two.yaml", {**SMALL, "seeds": [1], "laws": ["osmc", "skyhook"]})
    assert cli.main(["sweep", str(two), "--out", str(out), "--format", "csv", "--no-figures"]) == 0
    assert sorted(p.name for p in out.glob("table*")) == ["table.csv", "table.old.csv"]
    assert "skyhook" in set(table_of(out)["controller"])  # the reader gets this run's table
    err = capsys.readouterr().err
    assert f"removed {out / 'table.parquet'} (an earlier sweep's table; this one wrote table.csv)" in err
    assert cli.main(["sweep", str(one), "--out", str(out), "--format", "parquet", "--no-figures"]) == 0
    assert sorted(p.name for p in out.glob("table*")) == ["table.old.csv", "table.parquet"]
    assert f"removed {out / 'table.csv'} (an earlier sweep's table" in capsys.readouterr().err
    assert cli.main(["sweep", str(one), "--out", str(out), "--format", "parquet", "--no-figures"]) == 0
    assert "removed" not in capsys.readouterr().err  # nothing stale: nothing said
