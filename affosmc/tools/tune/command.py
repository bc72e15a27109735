"""``affosmc tune GRID.yaml --law LAW``: Optuna over a law's gains, scored on a grid, on Dask.

The study lives on disk (Optuna's journal file, or SQLite for a ``.db`` path): killed and
started again it goes on from its trials, and several ``affosmc tune`` processes pointed at the
same study (on one cluster via ``--scheduler``, or each on its own) run trials of it at once.
``--trials N`` is the number of complete trials the study should have, so a resumed study
continues its count. Each trial is a grid of runs of the law on the grid's tuning seeds, its
runs spread over the Dask workers; ``--parallel K`` trials are in flight at once (TPE's
constant liar keeps them apart).

Writes the best feasible trial's gains as a gains file (``controller.gains`` of the daemon,
``affosmc sim --gains``, a grid's ``gains.LAW`` take it as it is) and the study's history and
parameter importance figures (one of those names that this run does not make, an earlier run's, is
removed). The passive references are computed once and stored with the
study (``runs/``).

The study stores what its trials were scored on (``study_identity``); resumed with another grid,
objective, ``--fix`` or vehicle file it is refused, naming what differs.

Exit status: 0 ok, 1 no feasible trial, a reference run failed or trials kept failing, 2 usage, 78 a bad
grid or gains file, or a study made with another grid, 130 interrupted (Ctrl-C: the trials in flight are
marked failed, the study is kept).
"""

from __future__ import annotations

import argparse
import fcntl
import json
import logging
import os
import pathlib
import socket
import sys
import threading
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import optuna
from optuna.storages import BaseStorage, JournalStorage, RDBStorage
from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock
from optuna.trial import TrialState

from affosmc.base.config import ConfigError
from affosmc.base.exits import EX_CONFIG, EX_FAIL, EX_INTERRUPTED, EX_OK, EX_UNAVAILABLE, EX_USAGE
from affosmc.base.gains import load_gains_file, write_gains_file
from affosmc.base.laws import PASSIVE
from affosmc.base.vehicle import load_vehicle
from affosmc.emulator.scenario import SEED_MAX
from affosmc.tools.figures import new_output_dir, output_dir, output_file
from affosmc.tools.sim import seed_arg
from affosmc.tools.sweep.command import Sweeper, add_cluster_arguments, collect, failure_lines, positive_arg
from affosmc.tools.sweep.engine import (
    Batches,
    ClusterInfo,
    SchedulerUnavailableError,
    batch_size,
    dask_client,
    interrupts_held,
    make_batches,
)
from affosmc.tools.sweep.grid import Grid, check_gains, load_grid
from affosmc.tools.sweep.progress import Progress
from affosmc.tools.sweep.runs import RunSpec, cell_specs, compute_batch, resolve_plant, vehicle_hash
from affosmc.tools.sweep.store import RunStore

from .objective import References, Score, score
from .space import SPACES, space_of, suggest, to_gains

LOG = logging.getLogger(__name__)
OWNER = "owner"  # trial user attribute: host:pid of the process running it
GRID_ATTR = "affosmc_grid"  # study user attribute: what its trials are scored on (study_identity)
MAX_FAILED_IN_A_ROW = 3  # trials that fail one after the other before the search gives up


class TrialsFailingError(Exception):
    """Trials keep failing (each with a batch that failed for good): the search stops."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("grid", metavar="GRID.yaml", help="grid file; the runs use its tuning_seeds")
    parser.add_argument("--law", choices=sorted(SPACES), required=True, help="the law whose gains are searched")
    parser.add_argument("--trials", type=positive_arg, default=50, metavar="N",
                        help="complete trials the study should have (default 50; a resumed study counts its own)")
    parser.add_argument("--study", metavar="DIR", type=new_output_dir,
                        help="study folder (default: tune-runs/<grid>-<law>)")
    parser.add_argument("--storage", metavar="FILE", type=storage_arg,
                        help="study storage: a journal file, or SQLite for *.db (default: DIR/study.journal)")
    parser.add_argument("--sampler", choices=("tpe", "cmaes"), default="tpe", help="Optuna sampler (default tpe)")
    parser.add_argument("--seed", type=seed_arg, default=0, metavar="N",
                        help=f"seed of the sampler, 0..{SEED_MAX} (default 0)")
    parser.add_argument("--parallel", type=positive_arg, default=None, metavar="K",
                        help="trials in flight at once (default: the number of workers)")
    parser.add_argument("--fix", metavar="GAINS.yaml",
                        help="gains file whose gains stay fixed (e.g. the best OSMC under AFFOSMC's fuzzy search)")
    parser.add_argument("--out", metavar="GAINS.yaml", help="best gains file (default: DIR/best-gains.yaml)")
    add_cluster_arguments(parser)
    parser.add_argument("--no-figures", action="store_true", help="skip the history and importance figures")


class JournalFlock(JournalFileOpenLock):
    """The journal's write lock as an exclusive ``flock(2)`` on ``JOURNAL.flock``.

    The kernel drops the lock when its process dies, SIGKILL included, so a study killed while it
    wrote leaves no stale lock. Optuna's default (a symlink beside the journal) stays behind then:
    the next process to write waits 30 s, warning every 10 s, before it breaks the lock, and it
    would break a live one as well after that time. Every affosmc process on a study (the tuner,
    ``benchmarks/tune_grid.py``) takes this lock; processes on one host, or on an NFS mount with
    locking. (A subclass of Optuna's public open-file lock for its interface; it replaces both of
    its methods.)
    """

    def __init__(self, journal_path: str) -> None:
        super().__init__(journal_path)
        self._path = journal_path + ".flock"
        self._in_process = threading.Lock()  # one holder per process; flock orders the processes
        self._fd: int | None = None

    def acquire(self) -> bool:
        self._in_process.acquire()
        try:
            fd = os.open(self._path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
            except BaseException:
                os.close(fd)
                raise
        except BaseException:
            self._in_process.release()
            raise
        self._fd = fd
        return True

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            raise RuntimeError("the journal lock is not held")
        os.close(fd)  # closing the descriptor drops the flock
        self._in_process.release()


SQLITE_SUFFIXES = (".db", ".sqlite", ".sqlite3")


def storage_arg(text: str) -> pathlib.Path:
    """``--storage``: a file that can be written and, if it has content, a study: an Optuna journal (a first
    line of JSON with an ``op_code``), or an SQLite database for a ``.db``/``.sqlite`` path."""
    path = output_file(text)
    if not path.is_file() or not path.stat().st_size:
        return path
    try:
        with path.open("rb") as f:
            head = f.readline(65536)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read {text}: {exc.strerror or exc}") from None
    if path.suffix in SQLITE_SUFFIXES:
        if not head.startswith(b"SQLite format 3\x00"):
            raise argparse.ArgumentTypeError(f"{text} is not an SQLite database")
        return path
    try:
        first = json.loads(head)
    except ValueError:
        first = None
    if not isinstance(first, dict) or "op_code" not in first:
        raise argparse.ArgumentTypeError(f"{text} is not an Optuna journal (its first line is no journal entry)")
    return path


def open_storage(path: pathlib.Path) -> BaseStorage:
    """Journal file storage (written under :class:`JournalFlock`), or SQLite for a ``.db``/``.sqlite`` path."""
    if path.suffix in SQLITE_SUFFIXES:
        return RDBStorage(f"sqlite:///{path.resolve()}")
    return JournalStorage(JournalFileBackend(str(path), lock_obj=JournalFlock(str(path))))


def make_sampler(kind: str, seed: int, n_done: int) -> optuna.samplers.BaseSampler:
    # Seeded by the trial count too, so that a resumed study does not replay its first draws; within
    # numpy's seed range, which both samplers seed a RandomState with.
    draw_seed = (seed + n_done) % (SEED_MAX + 1)
    if kind == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=draw_seed, n_startup_trials=1, warn_independent_sampling=False)
    return optuna.samplers.TPESampler(seed=draw_seed, constant_liar=True, multivariate=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


UNOWNED_GRACE_S = 2.0  # a live process names itself a trial's owner within ms of asking for it


def fail_stale_trials(study: optuna.Study, storage: BaseStorage, grace_s: float = UNOWNED_GRACE_S) -> int:
    """Mark as failed the running trials of processes of this host that are gone (killed).

    A process killed between asking for a trial and naming itself its owner (two writes to the
    storage) leaves a running trial without an owner; one still without an owner ``grace_s``
    later is failed too.
    """
    host = socket.gethostname()
    n = 0
    unowned = []
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        owner = str(trial.user_attrs.get(OWNER, ""))
        owner_host, _, pid = owner.rpartition(":")
        if not owner:
            unowned.append(trial._trial_id)
        elif owner_host == host and pid.isdigit() and not _alive(int(pid)):
            storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
            n += 1
    if unowned:
        time.sleep(grace_s)
        for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            if trial._trial_id in unowned and not trial.user_attrs.get(OWNER):
                storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
                n += 1
    return n


def study_identity(grid: Grid, law: str, fixed: dict[str, float], vehicle: dict[str, Any]) -> dict[str, Any]:
    """What a trial's score depends on besides its gains, keyed as the grid file (and the command line) name it:
    the runs (cells, plants with the vehicle file's values filled in, tuning seeds, durations), the objective,
    the law, the fixed gains and the vehicle file. Stored with the study; a resume must find the same."""
    identity = {
        "law": law, "--fix": dict(sorted(fixed.items())), "roads": list(grid.roads),
        "speeds_kmh": list(grid.speeds_kmh),
        "plants": {plant.name: list(resolve_plant(plant, vehicle)) for plant in grid.plants},
        "tuning_seeds": list(grid.tuning_seeds), "duration_s": grid.duration_s, "settle_s": grid.settle_s,
        **{f"tune.{k}": v for k, v in sorted(grid.tune.items())}, "vehicle file": vehicle_hash(vehicle),
    }
    normal: dict[str, Any] = json.loads(json.dumps(identity))  # as the storage gives it back (tuples as lists)
    return normal


def check_study(study: optuna.Study, identity: dict[str, Any], where: str) -> None:
    """Store ``identity`` with a new study; ConfigError naming what differs when the study has another one.

    A study made before identities were stored is taken as this grid's (said on stderr)."""
    stored = study.user_attrs.get(GRID_ATTR)
    if stored is None:
        if study.get_trials(deepcopy=False):
            print(f"affosmc tune: {where} does not say which grid its trials were scored on (made by an older "
                  "affosmc); taken as this one", file=sys.stderr)
        study.set_user_attr(GRID_ATTR, identity)
        return
    differ = [k for k in dict.fromkeys([*identity, *stored]) if stored.get(k) != identity.get(k)]
    if differ:
        first = differ[0]
        also = f"; {', '.join(differ[1:])} differ too" if differ[1:] else ""
        raise ConfigError(first, f"the study {where} was scored with {stored.get(first)!r}, this run has "
                                 f"{identity.get(first)!r}{also} (its trials would mix with these: another "
                                 "--study, or the study's grid)")


def complete_count(study: optuna.Study) -> int:
    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))


@dataclass
class Trial:
    trial: optuna.Trial
    gains: dict[str, float]
    pending: int
    rows: list[dict[str, Any]] = field(default_factory=list)
    failed: str | None = None  # the first failed batch's error, in one line
    how: str = ""  # how that batch failed (engine.how_failed)

    def fail(self, exc: BaseException, how: str) -> None:
        if self.failed is None:
            self.failed, self.how = _one_line(exc), how


class Tuner:
    """The ask/evaluate/tell loop of one process."""

    def __init__(self, grid: Grid, law: str, fixed: dict[str, float], store: RunStore,
                 vehicle: dict[str, Any]) -> None:
        self.grid = grid
        self.law = law
        self.fixed = fixed
        self.space = space_of(law, fixed)
        self.vehicle = vehicle
        self.sweeper = Sweeper(store, vehicle)
        self.metric = str(grid.tune["metric"])
        self.worst_weight = float(grid.tune["worst_weight"])
        self.travel_penalty = float(grid.tune["travel_penalty"])
        self.refs: References | None = None
        self._inflight: dict[int, Trial] = {}  # trial number -> the trial being evaluated

    def specs(self, laws: Sequence[str], gains: dict[str, dict[str, float]]) -> list[RunSpec]:
        return [s for cell in self.grid.cells()
                for s in cell_specs(self.grid, cell, self.grid.tuning_seeds, laws, gains, self.vehicle)]

    def references(self, client: Any, info: ClusterInfo) -> bool:
        """Passive runs on the tuning seeds (stored, reused by every trial and every resume)."""
        specs = self.specs(PASSIVE, {})
        keys = self.sweeper.keys(specs)
        todo = self.sweeper.missing(specs, keys)
        if todo:
            print(f"references: {len(todo)} passive runs to compute", file=sys.stderr)
            self.sweeper.compute(client, info, todo, None, None)
        if self.sweeper.failures:
            for line in failure_lines(self.sweeper.failures):
                print(f"affosmc tune: {line}", file=sys.stderr)
            return False
        self.refs = References.from_rows(collect(self.sweeper.store, keys), self.metric)
        return True

    def score(self, rows: Sequence[dict[str, Any]]) -> Score:
        assert self.refs is not None
        return score(rows, self.refs, self.metric, self.worst_weight, self.travel_penalty)

    def run(self, client: Any, info: ClusterInfo, study: optuna.Study, target: int, parallel: int,
            progress: Progress) -> int:
        """Ask, evaluate and tell until the study has ``target`` complete trials; returns trials told."""
        host = f"{socket.gethostname()}:{os.getpid()}"
        self._inflight = {}
        n_specs = len(self.specs([self.law], {}))
        size = batch_size(self.grid.duration_s, n_specs * parallel, max(1, info.workers))
        try:
            return self._loop(client, study, target, parallel, progress, host, size)
        except KeyboardInterrupt:
            with interrupts_held():  # a second Ctrl-C waits for these writes
                for trial in list(self._inflight.values()):  # not left running: a resumed study waits on them
                    study.tell(trial.trial, state=TrialState.FAIL)
            raise

    def _loop(self, client: Any, study: optuna.Study, target: int, parallel: int, progress: Progress, host: str,
              size: int) -> int:
        inflight: dict[int, Trial] = self._inflight
        runner = Batches(client, compute_batch)  # each batch tagged with its trial's number
        told = 0

        def launch() -> None:
            while len(inflight) < parallel and complete_count(study) + len(inflight) < target:
                with interrupts_held():  # a trial asked is a trial in flight (told failed on Ctrl-C)
                    trial = study.ask()
                    trial.set_user_attr(OWNER, host)
                    gains = to_gains(suggest(trial, self.space), self.fixed)
                    specs = self.specs([self.law], {self.law: gains})
                    batches = make_batches(specs, size)
                    inflight[trial.number] = Trial(trial, gains, len(batches))
                for batch in batches:
                    runner.submit(batch, trial.number)

        launch()
        failed_in_a_row = 0
        for ended in runner:
            number = ended.tag
            t = inflight[number]
            if ended.error is None:
                t.rows.extend(ended.rows or [])
            else:
                t.fail(ended.error, ended.how)
            t.pending -= 1
            if t.pending == 0:
                with interrupts_held():  # told, or still in flight
                    del inflight[number]
                    if t.failed:
                        study.tell(t.trial, state=TrialState.FAIL)
                        print(f"affosmc tune: trial {number}: a batch failed {t.how}: {t.failed}", file=sys.stderr)
                        failed_in_a_row += 1
                        if failed_in_a_row >= MAX_FAILED_IN_A_ROW:
                            runner.cancel()
                            for left in inflight.values():
                                study.tell(left.trial, state=TrialState.FAIL)
                            raise TrialsFailingError(f"{failed_in_a_row} trials in a row failed; the last: "
                                                     f"{t.failed}")
                    else:
                        failed_in_a_row = 0
                        s = self.score(t.rows)
                        for k, v in s.attrs().items():
                            t.trial.set_user_attr(k, v)
                        t.trial.set_user_attr("gains", t.gains)
                        study.tell(t.trial, s.value)
                        told += 1
                        progress.update(1)
                        LOG.info("trial %d: J=%.4f", number, s.value)
                launch()
        return told


def _one_line(exc: BaseException) -> str:
    """What a failed batch raised, in one line."""
    return f"{type(exc).__name__}: {exc}".splitlines()[0]


def best_feasible(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    trials = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
              if t.user_attrs.get("feasible") and t.value is not None]
    return min(trials, key=lambda t: float(t.value or 0.0)) if trials else None


def _save(plt: Any, ax: Any, path: pathlib.Path) -> None:
    fig = ax.figure
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


FIGURE_NAMES = ("history.png", "importance.png")  # every figure write_figures can make


def remove_stale_figures(folder: pathlib.Path, keep: Sequence[pathlib.Path]) -> list[pathlib.Path]:
    """Remove the figures of ``FIGURE_NAMES`` an earlier run left in ``folder`` that are not in ``keep``: the
    importance figure when it is not made now (fewer than two complete trials, too few distinct ones for the
    evaluator), both with ``--no-figures`` or without a feasible trial. Nothing else is touched. Returns the
    removed paths."""
    kept = {p.name for p in keep}
    stale = [folder / name for name in FIGURE_NAMES if name not in kept and (folder / name).is_file()]
    for path in stale:
        path.unlink()
    return stale


def _figures(study: optuna.Study | None, folder: pathlib.Path) -> None:
    """The study's figures written (none when ``study`` is None), and the stale ones of their names removed,
    each said on stderr."""
    made = write_figures(study, folder) if study is not None else []
    for path in made:
        print(f"wrote {path}", file=sys.stderr)
    for path in remove_stale_figures(folder, made):
        print(f"removed {path} (an earlier run's; this one makes none of that name)", file=sys.stderr)


def write_figures(study: optuna.Study, folder: pathlib.Path) -> list[pathlib.Path]:
    """Optimisation history and parameter importances (fANOVA, or PED-ANOVA without scikit-learn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as vis

    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    paths = []
    ax = vis.plot_optimization_history(study)
    path = folder / "history.png"
    _save(plt, ax, path)
    paths.append(path)
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(complete) >= 2 and len(complete[0].params) >= 2:
        try:
            import sklearn  # noqa: F401

            evaluator: Any = optuna.importance.FanovaImportanceEvaluator(seed=0)
        except ImportError:
            evaluator = optuna.importance.PedAnovaImportanceEvaluator()
        try:
            ax = vis.plot_param_importances(study, evaluator=evaluator)
        except (ValueError, RuntimeError) as exc:  # too few distinct trials for the evaluator
            LOG.warning("no importance figure: %s", exc)
        else:
            path = folder / "importance.png"
            _save(plt, ax, path)
            paths.append(path)
    return paths


def _header(grid: Grid, law: str, best: optuna.trial.FrozenTrial, study_path: pathlib.Path) -> str:
    attrs = best.user_attrs
    return "\n".join([
        f"affosmc tune: {law} gains, trial {best.number} of study {study_path}",
        f"grid {grid.source}, tuning seeds {list(grid.tuning_seeds)}, metric {grid.tune['metric']}",
        f"J = {best.value:.6f} (mean ratio {attrs.get('mean_ratio', float('nan')):.4f}, worst "
        f"{attrs.get('worst_ratio', float('nan')):.4f} at {attrs.get('worst_cell', '?')})",
        f"use: affosmc sim --controller {law} --gains FILE; daemon controller.gains: FILE",
    ])


def run(args: argparse.Namespace) -> int:
    try:
        grid = load_grid(args.grid)
        if not grid.tuning_seeds:
            raise ConfigError("tuning_seeds", "must list the seeds to tune on (disjoint from seeds)")
        fixed = load_gains_file(args.fix, "--fix") if args.fix else {}
        check_gains(args.law, fixed, load_vehicle(), "--fix")  # every trial would fail with them
    except ConfigError as exc:
        print(f"affosmc: config error: {exc.path}: {exc.problem}", file=sys.stderr)
        return EX_CONFIG
    try:  # made now that the grid is valid (a --study or --storage given was checked before)
        folder = output_dir(str(args.study or f"tune-runs/{pathlib.Path(args.grid).stem}-{args.law}"))
        storage_path = pathlib.Path(args.storage) if args.storage else folder / "study.journal"
        output_dir(str(storage_path.parent))
    except argparse.ArgumentTypeError as exc:
        print(f"affosmc tune: {exc}", file=sys.stderr)
        return EX_USAGE
    try:
        study = _search(args, grid, fixed, folder, storage_path)
    except ConfigError as exc:  # the study was made with another grid
        print(f"affosmc: config error: {exc.path}: {exc.problem}", file=sys.stderr)
        return EX_CONFIG
    except SchedulerUnavailableError as exc:
        print(f"affosmc tune: scheduler unavailable: {exc}", file=sys.stderr)
        return EX_UNAVAILABLE
    except TrialsFailingError as exc:
        print(f"affosmc tune: stopped: {exc}", file=sys.stderr)
        return EX_FAIL
    except KeyboardInterrupt:  # the cluster is closed (engine.dask_client), the trials in flight told failed
        print(f"affosmc tune: interrupted, {_complete_in(storage_path, args.law)} complete trials in "
              f"{storage_path}; run again to continue", file=sys.stderr)
        return EX_INTERRUPTED
    if study is None:
        return EX_FAIL
    return _write_best(args, grid, study, folder, storage_path)


def _complete_in(storage_path: pathlib.Path, law: str) -> int | str:
    """The complete trials of the study (after an interrupt: read again, "?" if it cannot be)."""
    try:
        return complete_count(optuna.load_study(study_name=law, storage=open_storage(storage_path)))
    except Exception:  # only a count for the message
        return "?"


def _search(args: argparse.Namespace, grid: Grid, fixed: dict[str, float], folder: pathlib.Path,
            storage_path: pathlib.Path) -> optuna.Study | None:
    """The study opened (or resumed) and run until it has ``args.trials`` complete trials; None when a
    passive reference run failed."""
    storage = open_storage(storage_path)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    probe = optuna.create_study(study_name=args.law, storage=storage, direction="minimize", load_if_exists=True)
    check_study(probe, study_identity(grid, args.law, fixed, load_vehicle()), f"{storage_path} ({args.law})")
    stale = fail_stale_trials(probe, storage)
    done = complete_count(probe)
    study = optuna.create_study(study_name=args.law, storage=storage, direction="minimize", load_if_exists=True,
                                sampler=make_sampler(args.sampler, args.seed, len(probe.trials)))
    tuner = Tuner(grid, args.law, fixed, RunStore(folder / "runs"), load_vehicle())
    n_runs = len(tuner.specs([args.law], {}))
    print(f"tune {args.law} on {args.grid}: {len(grid.cells())} cells x {len(grid.tuning_seeds)} tuning seeds = "
          f"{n_runs} runs a trial; study {storage_path} has {done} complete trials"
          f"{f' ({stale} left running by a killed process marked failed)' if stale else ''}, target {args.trials}",
          file=sys.stderr)
    t0 = time.monotonic()
    if done < args.trials:
        with dask_client(args.scheduler, args.workers) as (client, info):
            print(f"computing on {info.describe()}", file=sys.stderr)
            if not tuner.references(client, info):
                return None
            progress = Progress(args.trials - done, "trials")
            try:
                tuner.run(client, info, study, args.trials, max(1, args.parallel or info.workers), progress)
            finally:
                progress.close()
    print(f"{complete_count(study)} complete trials, {time.monotonic() - t0:.1f} s", file=sys.stderr)
    return study


def _write_best(args: argparse.Namespace, grid: Grid, study: optuna.Study, folder: pathlib.Path,
                storage_path: pathlib.Path) -> int:
    """The best feasible trial's gains file and the study's figures."""
    best = best_feasible(study)
    if best is None:
        print("affosmc tune: no feasible trial (every one exceeds passive soft's travel)", file=sys.stderr)
        _figures(None, folder)
        return EX_FAIL
    gains = {k: float(v) for k, v in best.user_attrs["gains"].items()}
    out = pathlib.Path(args.out) if args.out else folder / "best-gains.yaml"
    write_gains_file(out, gains, _header(grid, args.law, best, storage_path))
    print(f"best: trial {best.number}, J = {best.value:.4f}, "
          + " ".join(f"{k}={v:.4g}" for k, v in gains.items()), file=sys.stderr)
    print(f"wrote {out}", file=sys.stderr)
    _figures(None if args.no_figures else study, folder)
    return EX_OK
