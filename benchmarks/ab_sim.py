"""A/B of the simulator's speed: another revision against this checkout, side by side in one run.

    .venv/bin/python benchmarks/ab_sim.py REV [--head REV2] [--rounds 4] [--duration 30] [--law NAME] [--repeats 3]

``REV`` (a commit, a branch, ``main``) is exported with ``git archive`` into a temporary folder;
each round runs one fresh process on REV's sources and one on this checkout's, alternately (so a
change of the machine's load hits both), and each process times, after a warm-up run, the best
of ``--repeats`` ``simulate`` runs (the whole run: road, sensor errors, closed loop, metrics) and of
as many compiled closed loops alone, on CPU time (``time.process_time``) and on the wall clock
(``time.perf_counter``). Prints every round, the best of each side, the ratio this / REV and the
load average at the start and the end. The first round on a revision compiles its kernels (its own
numba cache folder, salted by its sources), which the warm-up run absorbs. ``--head REV2``
compares two revisions (both exported), so the checkout may change while it runs.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile

from other_tree import ROOT, export, git, run_child

# Runs in the child on the tree TREE (other_tree.IMPORT_TREE first): the best of REPEATS runs.
CHILD = r'''
import numpy as np
from affosmc.emulator.closed_loop import closed_loop
from affosmc.emulator.scenario import Scenario
from affosmc.emulator.trace import N_T
from affosmc.emulator import plant as P
from affosmc.tools.sim import prepare_run, simulate

vehicle = P.load_vehicle()
scenario = Scenario(duration_s=DURATION)
simulate(LAW, 20.0, Scenario(duration_s=5.0), vehicle)
best = {"run": float("inf"), "run_wall": float("inf"), "loop": float("inf"), "loop_wall": float("inf")}

def timed(key, fn):
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    best[key] = min(best[key], time.process_time() - c0)
    best[key + "_wall"] = min(best[key + "_wall"], time.perf_counter() - w0)

for _ in range(REPEATS):
    timed("run", lambda: simulate(LAW, 20.0, scenario, vehicle))
run = prepare_run(LAW, 20.0, scenario, vehicle)
trace = np.zeros((run.n_samples, N_T))
for _ in range(REPEATS):
    x, ss = run.x.copy(), run.stepper_state.copy()
    timed("loop", lambda: closed_loop(run.n_samples, run.ctrl, x, run.p, run.road, run.stepper_params, ss,
                                      run.sensor_params, run.errors, trace))
print(json.dumps({k + "_x": DURATION / v for k, v in best.items()}))
'''


def measure(tree: pathlib.Path, duration_s: float, law: str, repeats: int) -> dict[str, float]:
    result: dict[str, float] = run_child(tree, CHILD, DURATION=duration_s, LAW=law, REPEATS=repeats)
    return result


def short(rev: str) -> str:
    return git("rev-parse", "--short", rev)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rev", help="the revision to compare against (commit, branch)")
    parser.add_argument("--head", help="compare against this revision instead of the checkout")
    parser.add_argument("--rounds", type=int, default=4, help="alternating rounds (default 4)")
    parser.add_argument("--duration", type=float, default=30.0, help="simulated seconds per run (default 30)")
    parser.add_argument("--law", default="skyhook-adaptive", help="the law (default skyhook-adaptive)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs a process, the best kept (default 3)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="ab-sim-") as tmp:
        other = export(args.rev, pathlib.Path(tmp) / "a")
        if args.head:
            head, head_name = export(args.head, pathlib.Path(tmp) / "b"), f"{args.head} ({short(args.head)})"
        else:
            head = ROOT
            head_name = f"this ({git('describe', '--always', '--dirty')})"
        sides = {f"{args.rev} ({short(args.rev)})": other, head_name: head}
        rows: dict[str, list[dict[str, float]]] = {name: [] for name in sides}
        print(f"{args.law}, 20 km/h, road D, {args.duration:g} s runs; x real time, best of {args.repeats} a "
              f"process on CPU time (process_time) and on the wall clock (perf_counter)")
        print(f"load average at the start: {_load()}")
        print(f"{'round':>5s}  {'side':32s} " + " ".join(f"{h:>10s}" for _, h in COLUMNS))
        for i in range(args.rounds):
            for name, tree in sides.items():
                r = measure(tree, args.duration, args.law, args.repeats)
                rows[name].append(r)
                print(f"{i + 1:5d}  {name:32s} " + " ".join(f"{r[k]:10.0f}" for k, _ in COLUMNS), flush=True)
    best = {name: {k: max(r[k] for r in rs) for k, _ in COLUMNS} for name, rs in rows.items()}
    (a_name, a), (b_name, b) = best.items()
    print(f"{'best':>5s}  {a_name:32s} " + " ".join(f"{a[k]:10.0f}" for k, _ in COLUMNS))
    print(f"{'best':>5s}  {b_name:32s} " + " ".join(f"{b[k]:10.0f}" for k, _ in COLUMNS))
    label = f"{args.head or 'this'} / {args.rev}"
    print(f"{'ratio':>5s}  {label:32s} " + " ".join(f"{b[k] / a[k]:10.2f}" for k, _ in COLUMNS))
    print(f"load average at the end: {_load()}")
    return 0


# (result key, header): x real time of the whole run and of the closed loop alone, CPU and wall.
COLUMNS = (("run_x", "run CPU"), ("run_wall_x", "run wall"), ("loop_x", "loop CPU"), ("loop_wall_x", "loop wall"))


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f} (1, 5, 15 min; {os.cpu_count()} cores)"


if __name__ == "__main__":
    sys.exit(main())
