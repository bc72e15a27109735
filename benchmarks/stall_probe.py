"""How long a real-time thread waits beyond a 1 ms sleep, with the cores idle and with them busy.

    .venv/bin/python benchmarks/stall_probe.py [--pairs 4] [--seconds 40] [--priority 8] [--busy 2]

The live tests' processes run SCHED_FIFO, so no ordinary task delays them; what still does is
the machine under them: a virtual machine whose host takes its virtual CPUs away (the steal time
of /proc/stat), interrupts, the kernel's own work. The probe is one SCHED_FIFO thread at
``--priority`` (the bench daemon's by default) sleeping 1 ms in a loop; it counts the overshoots by
size and keeps the longest. Each pair runs it once with nothing else of its own and once beside
``--busy`` busy loops at the lowest priority (SCHED_IDLE, as `make test` runs the tiers beside the
live tier), alternating, with the host's steal time and the load average beside each run: a
shared machine changes by the minute, and only runs taken side by side compare.

Without the right to SCHED_FIFO the probe runs at normal priority and says so.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

BINS_MS = (5.0, 10.0, 20.0, 40.0, 60.0, 100.0)
SLEEP_S = 1e-3
BUSY = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end:\n    sum(range(10000))\n"


def steal_ticks() -> int:
    """The host's steal time so far, in USER_HZ ticks (all CPUs)."""
    with open("/proc/stat") as f:
        return int(f.readline().split()[8])


def probe(seconds: float) -> tuple[int, float, list[int]]:
    """(sleeps, longest overshoot ms, overshoots above each of BINS_MS) over ``seconds``."""
    counts, worst, n = [0] * len(BINS_MS), 0.0, 0
    end = time.monotonic() + seconds
    while (t0 := time.monotonic()) < end:
        time.sleep(SLEEP_S)
        over_ms = (time.monotonic() - t0 - SLEEP_S) * 1e3
        n, worst = n + 1, max(worst, over_ms)
        for i, b in enumerate(BINS_MS):
            counts[i] += over_ms > b
    return n, worst, counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=40.0, help="s of each run")
    ap.add_argument("--priority", type=int, default=8, help="SCHED_FIFO priority of the probe")
    ap.add_argument("--busy", type=int, default=os.cpu_count() or 2, help="busy loops beside the probe")
    args = ap.parse_args()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
        policy = f"SCHED_FIFO {args.priority}"
    except OSError as exc:
        policy = f"normal priority (no SCHED_FIFO: {exc.strerror})"
    print(f"probe: 1 ms sleeps at {policy}, {args.seconds:g} s a run, busy side: {args.busy} loops at SCHED_IDLE")
    print(f"{'run':<10} {'load':>5} {'steal s':>7} {'sleeps':>7} {'longest ms':>10}  "
          + " ".join(f"{'>' + format(b, 'g') + ' ms':>7}" for b in BINS_MS))
    longest = {"idle": 0.0, "busy": 0.0}
    above = {"idle": [0] * len(BINS_MS), "busy": [0] * len(BINS_MS)}
    hz = os.sysconf("SC_CLK_TCK")
    for pair in range(1, args.pairs + 1):
        for side in ("idle", "busy"):
            load, s0 = os.getloadavg()[0], steal_ticks()
            loops = [subprocess.Popen(["chrt", "--idle", "0", sys.executable, "-c", BUSY.format(s=args.seconds + 1)])
                     for _ in range(args.busy if side == "busy" else 0)]
            n, worst, counts = probe(args.seconds)
            for p in loops:
                p.wait()
            steal = (steal_ticks() - s0) / hz
            longest[side] = max(longest[side], worst)
            above[side] = [a + b for a, b in zip(above[side], counts, strict=True)]
            print(f"{side + ' ' + str(pair):<10} {load:5.2f} {steal:7.2f} {n:7d} {worst:10.1f}  "
                  + " ".join(f"{c:7d}" for c in counts), flush=True)
    for side in ("idle", "busy"):
        print(f"{side + ' all':<10} {'':>5} {'':>7} {'':>7} {longest[side]:10.1f}  "
              + " ".join(f"{c:7d}" for c in above[side]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
