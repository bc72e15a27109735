"""Wall and CPU time of `make test`, step by step, with the load average beside every figure.

    .venv/bin/python benchmarks/bench_suite.py [--tree DIR] [--runs 2] [--durations 25] [--log-dir DIR]

Runs the recipe of the Makefile's `test` target of ``--tree`` (default: this checkout; it must
have its .venv set up, i.e. `make test` ran there once) as `make -n test` prints it, each line on
its own and timed: wall time, the CPU time (user + system) of the line and every process it
started (``os.wait4``), and the 1-minute load average before and after. A line that runs
commands side by side (tools/run_beside.py: the live tier beside the CPU tiers) is followed by
one row per command (its wall and CPU time, from that script's summary) and by the slow motion
each live test picked. ``--runs`` repeats the
whole recipe; a line that fails is reported (its exit code) and the run goes on, so a slow
failing step is still measured. ``--durations N`` passes ``--durations=N`` to every pytest line
(through ``PYTEST_ADDOPTS``) and the slowest tests land in the log of each step.

To compare two commits, run the script from one checkout against both trees, one after the
other, alternating (``--tree A``, ``--tree B``, ``--tree A`` ...): the machine is shared, and
only figures taken side by side in the same conditions compare. The load average printed is
the other engineers' jobs plus this run; the CPU time is this run's alone.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def recipe(tree: Path) -> list[str]:
    """The shell lines `make test` would run in ``tree`` (the venv stamp already up to date).

    A recipe line continued with a backslash is one line (one shell, one step), as make runs it.
    """
    out = subprocess.run(["make", "-n", "-s", "test"], cwd=tree, check=True, capture_output=True, text=True).stdout
    lines: list[str] = []
    continued = False
    for line in out.splitlines():
        if continued:
            lines[-1] += "\n" + line
        elif line.strip():
            lines.append(line)
        continued = line.endswith("\\")
    if any("pip install" in line for line in lines):
        raise SystemExit(f"{tree}: .venv is not set up (make -n test would install it): run `make test` there once")
    return lines


def load1() -> float:
    return os.getloadavg()[0]


def run_line(line: str, tree: Path, env: dict[str, str], log: Path) -> tuple[int, float, float, float, float]:
    """Run one recipe line: (exit code, wall s, CPU s of it and its children, load before, load after)."""
    before = load1()
    t0 = time.monotonic()
    with log.open("wb") as out:
        proc = subprocess.Popen(["/bin/sh", "-c", line], cwd=tree, env=env, stdout=out, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.monotonic() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, wall, usage.ru_utime + usage.ru_stime, before, load1()


# tools/run_beside.py's last lines: "======== NAME: passed, wall W s, CPU C s; NAME: ..."
PART = re.compile(r"([^;]+?): (passed|FAILED \(exit (-?\d+)[^)]*\)|not run)(?:, wall ([\d.]+) s, CPU ([\d.]+) s)?")


def parts(log: Path) -> list[tuple[str, str, float, float]]:
    """The commands of a step run by tools/run_beside.py, from its log: (name, "passed", "not run" or
    the exit code, wall s, CPU s)."""
    for line in reversed(log.read_text(errors="replace").splitlines()):
        if line.startswith("======== ") and not line.startswith("======== output of"):
            return [(m[1].strip(), m[2] if m[3] is None else m[3], float(m[4] or 0.0), float(m[5] or 0.0))
                    for m in PART.finditer(line[len("======== "):])]
    return []


def slow_motions(log: Path) -> list[str]:
    """The live tests' slow-motion picks (conftest's summary) in a step's log."""
    return [line.strip() for line in log.read_text(errors="replace").splitlines() if line.startswith("slow motion ")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", type=Path, default=ROOT, help="checkout whose `make test` is timed (default: this one)")
    ap.add_argument("--runs", type=int, default=1, help="times the whole recipe runs (default 1)")
    ap.add_argument("--durations", type=int, default=0, help="pytest --durations=N in every pytest line (default off)")
    ap.add_argument("--log-dir", type=Path, default=None, help="where each step's output goes (default: a temp dir)")
    args = ap.parse_args(argv)
    tree = args.tree.resolve()
    lines = recipe(tree)
    log_dir = args.log_dir or Path(os.environ.get("TMPDIR", "/tmp")) / f"bench_suite-{os.getpid()}"
    log_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    if args.durations:
        env["PYTEST_ADDOPTS"] = (env.get("PYTEST_ADDOPTS", "") + f" --durations={args.durations}").strip()
    head = subprocess.run(["git", "-C", str(tree), "log", "-1", "--format=%h %s"], capture_output=True, text=True)
    print(f"tree {tree} at {head.stdout.strip()[:72]}")
    print(f"logs in {log_dir}")
    print(f"{'run':>3} {'step':<52} {'rc':>3} {'wall s':>8} {'CPU s':>8} {'CPU/wall':>8} {'load1 before-after':>19}")
    totals = []
    for run in range(1, args.runs + 1):
        wall_sum = cpu_sum = 0.0
        load_start = load1()
        failed = 0
        for i, line in enumerate(lines):
            log = log_dir / f"run{run}-step{i}.log"
            rc, wall, cpu, l0, l1 = run_line(line, tree, env, log)
            wall_sum += wall
            cpu_sum += cpu
            failed += rc != 0
            shown = " ".join(shlex.split(line.replace("\\\n", " "))).replace(str(tree) + "/", "")
            shown = shown if len(shown) <= 52 else shown[:49] + "..."
            print(f"{run:>3} {shown:<52} {rc:>3} {wall:8.1f} {cpu:8.1f} {cpu / wall:8.2f} {l0:9.2f}-{l1:<9.2f}",
                  flush=True)
            for name, verdict, p_wall, p_cpu in parts(log):  # the commands of a concurrent step
                rc_part = {"passed": "0", "not run": "-"}.get(verdict, verdict)
                print(f"{'':>3}   beside: {name:<42} {rc_part:>3} {p_wall:8.1f} {p_cpu:8.1f} "
                      f"{p_cpu / p_wall if p_wall else 0.0:8.2f}", flush=True)
            for pick in slow_motions(log):
                print(f"{'':>3}   {pick}", flush=True)
        print(f"{run:>3} {'make test (sum of the steps)':<52} {failed:>3} {wall_sum:8.1f} {cpu_sum:8.1f} "
              f"{cpu_sum / wall_sum:8.2f} {load_start:9.2f}-{load1():<9.2f}", flush=True)
        totals.append((wall_sum, cpu_sum, failed))
    if len(totals) > 1:
        walls = sorted(t[0] for t in totals)
        print(f"wall over {len(totals)} runs: min {walls[0]:.1f} s, max {walls[-1]:.1f} s; "
              f"CPU min {min(t[1] for t in totals):.1f} s; failing steps {sum(t[2] for t in totals)}")
    return 0 if all(t[2] == 0 for t in totals) else 1


if __name__ == "__main__":
    sys.exit(main())
