"""Where a daemon's and an emulator's start goes: each phase in a fresh process, wall and CPU.

    .venv/bin/python benchmarks/bench_startup.py [--runs 5]

Each run starts ``python -c`` once per process kind and times, inside it, the steps of the
start in their order: the interpreter and ``affosmc.cli`` (what ``python -m affosmc`` imports
first), the subcommand's module with everything it imports, the configuration, the core
(``core_from_settings`` / ``EmulatorCore``: for the emulator numba's first kernel load falls here)
and the warm-up (``DaemonCore.warm_up``: numba's first kernel load for the daemon). numba's first
load of a cached kernel sets up its CPU target once per process (its registries, and its BLAS
check, which imports ``scipy.linalg``): ``--numba-init`` times the two apart in a third process
that loads no kernel. The bus is python-can's ``virtual`` one: no peer, no real time.
Printed: the median over ``--runs`` of each phase (wall ms, CPU ms), their sum, the whole process
from its start to its exit as its parent sees it (the interpreter's own start and exit included),
and the 1-minute load average before and after. Run it under ``nice -n 10`` on the shared machine.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

CHILD = r"""
import json, sys, time
t0w = time.monotonic(); t0c = time.process_time()
marks = []
def mark(what):
    marks.append((what, time.monotonic(), time.process_time()))
mark("start")
import affosmc.cli
mark("import affosmc.cli")
bus = {"interface": "virtual", "channel": "bench-startup"}
if sys.argv[1] == "daemon":
    import affosmc.daemon.main
    mark("import affosmc.daemon.main")
    from affosmc.daemon.loop import core_from_settings
    from affosmc.daemon.settings import parse_settings
    settings = parse_settings({"bus": bus})
    mark("settings")
    core = core_from_settings(settings)
    mark("core_from_settings")
    core.warm_up()
    mark("warm_up (numba's first kernel load)")
elif sys.argv[1] == "emulator":
    import affosmc.emulator.process as E
    mark("import affosmc.emulator.process")
    from affosmc.emulator.settings import parse_settings
    settings = parse_settings({"bus": bus})
    mark("settings")
    emu = E.EmulatorCore(settings)
    mark("EmulatorCore (numba's first kernel load)")
    emu.warm_up()
    mark("warm_up")
else:
    import numba
    from numba.core.registry import cpu_target
    mark("import numba")
    import scipy.linalg  # what numba's BLAS check imports in its set-up; here on its own first
    mark("import scipy.linalg (numba's BLAS check)")
    cpu_target.target_context.refresh()
    mark("numba CPU target set-up, the rest")
print(json.dumps([(w, t - t0w, c - t0c) for w, t, c in marks]))
"""


def one(kind: str) -> list[tuple[str, float, float]]:
    """The phases of one fresh process, then the whole process as its parent sees it (start to exit)."""
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-c", CHILD, kind], capture_output=True, text=True, check=True)
    wall = time.monotonic() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = cpu1.ru_utime + cpu1.ru_stime - cpu0.ru_utime - cpu0.ru_stime
    marks = json.loads(out.stdout.strip().splitlines()[-1])
    phases = [(w, t - tp, c - cp) for (w, t, c), (_, tp, cp) in zip(marks[1:], marks[:-1], strict=True)]
    return [*phases, ("whole process, start to exit (its parent's view)", wall, cpu)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--numba-init", action="store_true", help="also time numba's CPU target set-up on its own")
    args = ap.parse_args(argv)
    kinds = ["daemon", "emulator"] + (["numba"] if args.numba_init else [])
    load0 = os.getloadavg()[0]
    results: dict[str, list[list[tuple[str, float, float]]]] = {k: [] for k in kinds}
    for _ in range(args.runs):
        for kind in kinds:  # alternating, so that a burst of load hits both alike
            results[kind].append(one(kind))
    print(f"median of {args.runs} fresh processes each; load average {load0:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after")
    for kind in kinds:
        print(f"\n{kind}:\n  {'phase':<50} {'wall ms':>8} {'CPU ms':>8}")
        rows = results[kind][0]
        total_w = total_c = 0.0
        for i, (name, _w, _c) in enumerate(rows):
            w = statistics.median(r[i][1] for r in results[kind]) * 1e3
            c = statistics.median(r[i][2] for r in results[kind]) * 1e3
            if i == len(rows) - 1:
                print(f"  {'sum of the phases':<50} {total_w:8.0f} {total_c:8.0f}")
            else:
                total_w += w
                total_c += c
            print(f"  {name:<50} {w:8.0f} {c:8.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
