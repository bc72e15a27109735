"""Throughput of ``affosmc sweep``'s engine: runs per second on 1 and 2 local Dask workers.

    .venv/bin/python benchmarks/bench_sweep.py [--duration 10] [--seeds 4]

Prints, in one run, for one grid (road D, 10 and 20 km/h, the paper's plant, every law):
- runs ("cells" of the table: cell x law x seed) per second computed serially in this process
  (``compute_batch``, the same batches, no Dask);
- runs per second on an embedded LocalCluster of 1 and of 2 workers (after the workers have
  started and warmed their numba cache), and the scaling ratio 2 workers / 1 worker;
- Dask's overhead per run at the default batching and with one run per task
  ((wall on 1 worker - serial wall) / runs).

The machine has 2 cores and is shared: the scaling ratio is bounded by what else runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from typing import Any

from affosmc.base.vehicle import load_vehicle
from affosmc.tools.sweep.engine import batch_size, dask_client, make_batches, run_batches
from affosmc.tools.sweep.grid import parse_grid
from affosmc.tools.sweep.runs import RunSpec, compute_batch, grid_specs, warm_up


def specs_of(duration_s: float, seeds: int) -> list[RunSpec]:
    grid = parse_grid({"duration_s": duration_s, "settle_s": 1.0, "roads": ["D"], "speeds_kmh": [10, 20],
                       "plants": {"paper": {"load_kg": 1800.0, "damper_deviation": -0.1, "friction_n": 75.0}},
                       "seeds": list(range(1, seeds + 1)), "laws": ["skyhook", "sh-add", "osmc", "affosmc"]})
    return grid_specs(grid, load_vehicle())


def serial(batches: Sequence[Sequence[RunSpec]]) -> float:
    t0 = time.perf_counter()
    for b in batches:
        compute_batch(b)
    return time.perf_counter() - t0


def on_dask(workers: int, batch_lists: Sequence[Sequence[Sequence[RunSpec]]]) -> list[float]:
    """Wall seconds of each list of batches on a fresh cluster of ``workers`` (warm workers)."""
    walls = []
    failures: list[Any] = []
    with dask_client(None, workers) as (client, _info):
        client.wait_for_workers(workers)
        for batches in batch_lists:
            keys = [[f"{id(s)}-{i}-{j}" for j, s in enumerate(b)] for i, b in enumerate(batches)]
            t0 = time.perf_counter()
            run_batches(client, batches, keys, lambda *_: None, lambda s, e, how: failures.append(e))
            walls.append(time.perf_counter() - t0)
    if failures:
        raise RuntimeError(f"{len(failures)} batches failed: {failures[0]}")
    return walls


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    parser.add_argument("--seeds", type=int, default=4, help="seeds per cell (default 4)")
    args = parser.parse_args(argv)
    specs = specs_of(args.duration, args.seeds)
    n = len(specs)
    warm_up()
    default = make_batches(specs, batch_size(args.duration, n, 2))
    single = make_batches(specs, 1)
    t_serial = serial(default)
    w1_default, w1_single = on_dask(1, [default, single])
    (w2_default,) = on_dask(2, [default])
    r_serial, r1, r2 = n / t_serial, n / w1_default, n / w2_default
    sim_s = n * args.duration
    print(f"grid: {n} runs of {args.duration:g} s (road D, 10/20 km/h, paper plant, 8 laws, {args.seeds} seeds), "
          f"default batch {len(default[0])} runs/task ({len(default)} tasks)")
    print(f"{'figure':56s} {'measured':>12s}")
    print(f"{'serial in-process, runs/s':56s} {r_serial:12.1f}   ({sim_s / t_serial:.0f}x real time)")
    print(f"{'1 worker, runs/s':56s} {r1:12.1f}   ({sim_s / w1_default:.0f}x real time)")
    print(f"{'2 workers, runs/s':56s} {r2:12.1f}   ({sim_s / w2_default:.0f}x real time)")
    print(f"{'  scaling 2 workers / 1 worker':56s} {r2 / r1:12.2f}")
    print(f"{'Dask overhead per run, default batching (ms)':56s} {(w1_default - t_serial) / n * 1e3:12.2f}")
    print(f"{'Dask overhead per run, one run per task (ms)':56s} {(w1_single - t_serial) / n * 1e3:12.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
