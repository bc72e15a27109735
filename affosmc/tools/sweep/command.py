"""``affosmc sweep GRID.yaml``: every law on every cell of a grid, on Dask, nothing lost.

Runs every run of the grid (cells x laws x seeds, with the passive laws and active-skyhook as
references) on a Dask cluster, stores each finished run under ``OUT/runs/`` at once, and
writes ``OUT/table.parquet`` (``table.csv`` without pyarrow: one row per cell x law x seed with
every metric of ``affosmc sim --json``; the table of the other format, an earlier sweep's, is removed),
``OUT/summary.json`` (per cell and law, mean and spread over seeds of every ratio to the best passive
law) and ``OUT/figures/`` (a figure of an earlier sweep that this one does not make is removed).
Started again on the same folder it computes only the runs that are missing.

Exit status: 0 ok, 1 a run failed (listed on stderr with what happened to it), 2 usage, 78 a bad grid file,
130 interrupted (Ctrl-C: the finished runs are stored).
"""

from __future__ import annotations

import argparse
import datetime
import logging
import pathlib
import sys
import time
from collections.abc import Sequence
from typing import Any

from affosmc.base.config import ConfigError
from affosmc.base.exits import EX_CONFIG, EX_FAIL, EX_INTERRUPTED, EX_OK, EX_UNAVAILABLE, EX_USAGE
from affosmc.base.vehicle import load_vehicle
from affosmc.tools.figures import new_output_dir, output_dir

from . import results
from .engine import ClusterInfo, SchedulerUnavailableError, batch_size, dask_client, make_batches, run_batches
from .grid import Grid, load_grid
from .progress import Progress
from .runs import RunSpec, grid_specs, params_hash, run_key, vehicle_hash
from .store import RunStore

LOG = logging.getLogger(__name__)


def add_cluster_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``sweep`` and ``tune``."""
    parser.add_argument("--scheduler", metavar="tcp://HOST:8786",
                        help="use this Dask scheduler (default: $DASK_SCHEDULER_ADDRESS, else an embedded "
                             "LocalCluster on this machine)")
    parser.add_argument("--workers", type=positive_arg, metavar="N",
                        help="worker processes of the embedded LocalCluster (default: one per core)")
    parser.add_argument("--batch", type=positive_arg, metavar="N",
                        help="runs per Dask task (default: about 240 simulated seconds a task)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("grid", metavar="GRID.yaml", help="grid file (config/grid.example.yaml)")
    parser.add_argument("--out", metavar="DIR", type=new_output_dir,
                        help="output folder (default: sweep-runs/<grid name>)")
    add_cluster_arguments(parser)
    parser.add_argument("--format", choices=("auto", "parquet", "csv"), default="auto",
                        help="table format (default: parquet when pyarrow is installed, else csv)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def positive_arg(text: str) -> int:
    """An argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from exc
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


class Sweeper:
    """Computes the missing runs of a list of specs into a store; collects failures."""

    def __init__(self, store: RunStore, vehicle: dict[str, Any]) -> None:
        self.store = store
        self.vehicle = vehicle
        self.vehicle_digest = vehicle_hash(vehicle)
        self.failures: list[tuple[RunSpec, str, str]] = []  # a failed run, how it failed (how_failed), the error
        self.computed = 0
        self._params: dict[Any, str] = {}  # parameter-array hashes of laws and plants, built once

    def keys(self, specs: Sequence[RunSpec]) -> list[str]:
        return [run_key(s, self.vehicle_digest, params_hash(s, self.vehicle, self._params)) for s in specs]

    def missing(self, specs: Sequence[RunSpec], keys: Sequence[str]) -> list[tuple[RunSpec, str]]:
        stored = self.store.keys()
        todo = dict.fromkeys((s, k) for s, k in zip(specs, keys, strict=True) if k not in stored)
        return list(todo)

    def compute(self, client: Any, info: ClusterInfo, todo: Sequence[tuple[RunSpec, str]], batch: int | None,
                progress: Progress | None) -> None:
        if not todo:
            return
        specs = [s for s, _ in todo]
        key_of = dict(todo)
        size = batch or batch_size(specs[0].duration_s, len(specs), max(1, info.workers))
        batches = make_batches(specs, size)

        def on_rows(batch_specs: Sequence[RunSpec], batch_keys: Sequence[str], rows: list[dict[str, Any]]) -> None:
            for key, row in zip(batch_keys, rows, strict=True):
                self.store.put(key, {**row, "key": key})
            self.computed += len(rows)
            if progress is not None:
                progress.update(len(rows))

        def on_failure(batch_specs: Sequence[RunSpec], exc: BaseException, how: str) -> None:
            for s in batch_specs:
                self.failures.append((s, how, f"{type(exc).__name__}: {exc}"))
            if progress is not None:
                progress.update(len(batch_specs))

        run_batches(client, batches, [[key_of[s] for s in b] for b in batches], on_rows, on_failure)


def failure_lines(failures: Sequence[tuple[RunSpec, str, str]]) -> list[str]:
    """A line per failed run: ``FAILED twice: <run>: <error>``, ``FAILED once (result lost after 132 s): …``."""
    return [f"FAILED {how}: {spec.describe()}: {problem}" for spec, how, problem in failures]


def collect(store: RunStore, keys: Sequence[str]) -> list[dict[str, Any]]:
    rows = []
    for key in dict.fromkeys(keys):
        row = store.get(key)
        if row is not None:
            rows.append(row)
    return rows


def write_outputs(grid: Grid, rows: list[dict[str, Any]], out: pathlib.Path, fmt: str, figures: bool,
                  extra: dict[str, Any]) -> tuple[list[pathlib.Path], list[pathlib.Path], list[pathlib.Path]]:
    """The table, the summary and the figures; the paths written, the stale table of the other format
    removed, and the stale figures removed."""
    full = results.complete_rows(rows)
    frame = results.to_frame(full)
    table = results.write_table(frame, out, fmt)
    stale_tables = results.remove_stale_tables(out, table)
    paths = [table]
    summary = {"grid": grid.source, "duration_s": grid.duration_s, "seeds": list(grid.seeds),
               "laws": list(grid.all_laws()), **extra, "cells": results.summarise(full)}
    paths.append(results.write_summary(summary, out))
    made = results.write_figures(frame, grid.all_laws(), out / "figures") if figures and len(frame) else []
    return paths + made, stale_tables, results.remove_stale_figures(out / "figures", made)


def _compute(args: argparse.Namespace, sweeper: Sweeper, todo: list[tuple[RunSpec, str]]) -> str:
    """The missing runs on the cluster; what the cluster was (raises SchedulerUnavailableError)."""
    with dask_client(args.scheduler, args.workers) as (client, info):
        where = info.describe()
        print(f"computing on {where}", file=sys.stderr)
        progress = Progress(len(todo), "runs")
        try:
            sweeper.compute(client, info, todo, args.batch, progress)
        finally:
            progress.close()
    return where


def run(args: argparse.Namespace) -> int:
    try:
        grid = load_grid(args.grid)
    except ConfigError as exc:
        print(f"affosmc: config error: {exc.path}: {exc.problem}", file=sys.stderr)
        return EX_CONFIG
    try:  # made now that the grid is valid (an --out given was checked before)
        out = output_dir(str(args.out or pathlib.Path("sweep-runs") / pathlib.Path(args.grid).stem))
    except argparse.ArgumentTypeError as exc:
        print(f"affosmc sweep: {exc}", file=sys.stderr)
        return EX_USAGE
    vehicle = load_vehicle()
    sweeper = Sweeper(RunStore(out / "runs"), vehicle)
    specs = grid_specs(grid, vehicle)
    keys = sweeper.keys(specs)
    todo = sweeper.missing(specs, keys)
    n_cells = len(grid.cells())
    print(f"sweep {args.grid}: {n_cells} cells x {len(grid.all_laws())} laws x {len(grid.seeds)} seeds = "
          f"{len(specs)} runs of {grid.duration_s:g} s; {len(specs) - len(todo)} stored in {out}, "
          f"{len(todo)} to compute", file=sys.stderr)
    t0 = time.monotonic()
    where = "nothing to compute"
    if todo:
        try:
            where = _compute(args, sweeper, todo)
        except SchedulerUnavailableError as exc:
            print(f"affosmc sweep: scheduler unavailable: {exc}", file=sys.stderr)
            return EX_UNAVAILABLE
        except KeyboardInterrupt:  # the cluster is closed (engine.dask_client); every finished run is stored
            stored = len(specs) - len(todo) + sweeper.computed
            print(f"affosmc sweep: interrupted, {stored} of {len(specs)} runs stored in {out}; run again to "
                  f"continue", file=sys.stderr)
            return EX_INTERRUPTED
    wall = time.monotonic() - t0
    rows = collect(sweeper.store, keys)
    extra = {"runs": len(specs), "reused": len(specs) - len(todo), "computed": sweeper.computed,
             "failed": len(sweeper.failures), "wall_s": round(wall, 2), "cluster": where,
             "finished": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    for line in failure_lines(sweeper.failures):  # first: whatever happens to the outputs, the failures are shown
        print(f"affosmc sweep: {line}", file=sys.stderr)
    paths, stale_tables, removed = write_outputs(grid, rows, out, args.format, not args.no_figures, extra)
    for path in paths:
        print(f"wrote {path}", file=sys.stderr)
    for path in stale_tables:
        print(f"removed {path} (an earlier sweep's table; this one wrote {paths[0].name})", file=sys.stderr)
    for path in removed:
        print(f"removed {path} (an earlier sweep's; this one makes none of that name)", file=sys.stderr)
    print(f"{sweeper.computed} runs computed in {wall:.1f} s, {len(specs) - len(todo)} reused, "
          f"{len(sweeper.failures)} failed", file=sys.stderr)
    return EX_FAIL if sweeper.failures else EX_OK
