"""Record a bench log with both processes starved, and replay it: the fixture of ``tests/test_replay.py``.

One AFFOSMC bench run (``affosmc.tools.bench.bench_run``: the emulator and the daemon as two
processes on python-can-remote's loopback hub, 127.0.0.1, recorded by a third client) while a
starver thread stops the daemon, the emulator or both with SIGSTOP for 5..80 ms at random
(seeded), every 50..400 ms, and lets them go on with SIGCONT. The daemon then reads a backlog
(its commands of sets already overtaken are withheld), the emulator catches up in a burst, and
where the sensor stream had a gap on the bus longer than the sensor timeout the daemon goes
fail-safe (clock-driven commands). Prints the daemon's stats (timeouts, late timeouts, commands
withheld) and the replay's verdict; ``--fixture`` copies the log gzipped with its daemon.yaml.

    .venv/bin/python benchmarks/starved_log.py --out /tmp/starved --seed 3
    .venv/bin/python benchmarks/starved_log.py --out /tmp/starved --seed 3 \
        --fixture tests/data/starved-affosmc-20kmh.log.gz
"""

from __future__ import annotations

import argparse
import contextlib
import gzip
import os
import random
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

from affosmc.emulator.scenario import Scenario
from affosmc.tools import replay
from affosmc.tools.bench import bench_run
from affosmc.tools.canlog import read_log
from affosmc.tools.transport import select_transport


class Starver:
    """Stops the daemon, the emulator or both (SIGSTOP) for a random while, again and again."""

    def __init__(self, seed: int, stop_ms: tuple[float, float] = (5.0, 80.0),
                 pause_ms: tuple[float, float] = (50.0, 400.0),
                 whom: tuple[str, ...] = ("daemon", "daemon", "emulator", "both")) -> None:
        self.rng = random.Random(seed)
        self.whom = whom
        self.stop_ms = stop_ms
        self.pause_ms = pause_ms
        self.pids: dict[str, int] = {}
        self.started = threading.Event()
        self.done = threading.Event()
        self.stops: dict[str, int] = {"daemon": 0, "emulator": 0, "both": 0}
        self.thread = threading.Thread(target=self._run, daemon=True)

    def monitor(self, pids: dict[str, int]) -> None:
        """``bench_run``'s monitor: the processes' PIDs, then the starving starts."""
        self.pids.update(pids)
        self.started.set()

    @staticmethod
    def _signal(pid: int, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):  # the run is over
            os.kill(pid, sig)

    def _run(self) -> None:
        self.started.wait()
        time.sleep(0.5)  # the emulator's pre-roll first
        while not self.done.is_set():
            who = self.rng.choice(self.whom)
            targets = [self.pids["daemon"], self.pids["emulator"]] if who == "both" else [self.pids[who]]
            stop_s = self.rng.uniform(*self.stop_ms) / 1e3
            for pid in targets:
                self._signal(pid, signal.SIGSTOP)
            try:
                time.sleep(stop_s)
            finally:
                for pid in targets:
                    self._signal(pid, signal.SIGCONT)
            self.stops[who] += 1
            time.sleep(self.rng.uniform(*self.pause_ms) / 1e3)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="bench output folder")
    p.add_argument("--seed", type=int, default=1, help="starver seed")
    p.add_argument("--duration", type=float, default=4.5, help="scenario length in s (after the 1 s pre-roll)")
    p.add_argument("--who", choices=("mixed", "daemon", "emulator", "both"), default="mixed",
                   help="what is stopped: at random the daemon (half the time), the emulator or both (mixed)")
    p.add_argument("--fixture", type=Path, help="copy the log here (gzipped when it ends .gz) with daemon.yaml beside")
    args = p.parse_args(argv)
    starver = Starver(args.seed, whom=("daemon", "daemon", "emulator", "both") if args.who == "mixed" else (args.who,))
    starver.thread.start()
    with select_transport("remote") as transport:
        try:
            result = bench_run(transport, "affosmc", 20.0, Scenario(duration_s=args.duration), args.out,
                               monitor=starver.monitor)
        finally:
            starver.done.set()
            starver.thread.join()
    stats = result.daemon_stats
    print(f"log {result.log}; stops {starver.stops}; load average {os.getloadavg()[0]:.1f}")
    print("daemon: " + ", ".join(f"{k} {stats.get(k)}" for k in (
        "samples", "commands_sent", "failsafe_commands", "sensor_timeouts", "late_timeouts", "commands_skipped",
        "stale_commands")))
    settings = replay.settings_for(str(result.directory / "daemon.yaml"), None)
    res = replay.replay(read_log(result.log).frames, settings)
    print(f"replay: {res.matched}/{res.logged_commands} match, {len(res.mismatches)} mismatch, "
          f"{res.clock_driven} clock-driven, {res.withheld} withheld, {res.late_timeouts} timeouts the bus "
          f"did not show")
    for m in res.mismatches[:replay.SHOW_MISMATCHES]:
        print(f"  mismatch at command {m.index} (t {m.t_s:.6f} s): {m.cause}")
    if args.fixture is not None:
        args.fixture.parent.mkdir(parents=True, exist_ok=True)
        if args.fixture.suffix == ".gz":
            with open(result.log, "rb") as src, gzip.open(args.fixture, "wb", compresslevel=9) as dst:
                shutil.copyfileobj(src, dst)
        else:
            shutil.copyfile(result.log, args.fixture)
        print(f"fixture {args.fixture} ({args.fixture.stat().st_size} bytes)")
    return 0 if res.ok else 1


if __name__ == "__main__":
    sys.exit(main())
