"""What the daemon's statistics cost the loop thread: ``Stats.add_command`` per command and
``Stats.line`` per stats line (every ``log.stats_interval_s``), with full windows (65 536 values
each, as after about 4 min at 250 Hz), against the same figures computed with ``np.percentile``
over the raw values (how the windows were read before they kept bin counts).

Printed side by side, one run: the median and the longest of ``--repeat`` calls, and the ratio.

    .venv/bin/python benchmarks/bench_stats.py --repeat 20
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from affosmc.daemon.loop import Stats, Window, core_from_settings
from affosmc.daemon.settings import parse_settings

PERCENTILES = (("latency", 50), ("latency", 99), ("processing", 50), ("processing", 99), ("jitter", 99))


def timed(fn: object, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=20, help="calls timed per figure")
    args = ap.parse_args()

    ctl = core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "unused"}}))
    stats = Stats()
    rng = np.random.default_rng(1)
    size = len(stats.latency_s._ring)
    raw = {name: rng.lognormal(np.log(300e-6), 0.6, size) for name in ("latency", "processing", "jitter")}
    now_s = np.cumsum(4e-3 + raw["jitter"])  # command times whose intervals are off the period by the jitter
    raw["jitter"] = raw["jitter"][1:]  # the first command has no interval
    t0 = time.perf_counter()
    for i in range(size):
        stats.add_command(float(now_s[i]), float(raw["latency"][i]), 4e-3, float(raw["processing"][i]))
    add_us = (time.perf_counter() - t0) / size * 1e6
    rings = {name: np.zeros(size) for name in raw}  # the raw values' rings np.percentile reads
    maxima = dict.fromkeys(raw, 0.0)
    t0 = time.perf_counter()
    for i in range(size - 1):
        for name, ring in rings.items():
            v = float(raw[name][i])
            ring[i % size] = v
            maxima[name] = max(maxima[name], v)
    ring_add_us = (time.perf_counter() - t0) / (size - 1) * 1e6

    line = timed(lambda: stats.line(ctl), args.repeat)
    raw_pct = timed(lambda: [np.percentile(raw[name], q) for name, q in PERCENTILES], args.repeat)
    check = max(abs(getattr(stats, f"{name}_s").percentile(q) / np.percentile(raw[name], q) - 1)
                for name, q in PERCENTILES)

    print(f"windows of {size} values; {args.repeat} calls each; median / longest")
    print(f"  Stats.add_command (3 windows)   {add_us:8.2f} us a command")
    print(f"  3 raw rings of float64, for it  {ring_add_us:8.2f} us a command")
    print(f"  Stats.line (bin counts)         {statistics.median(line) * 1e6:8.1f} / {max(line) * 1e6:8.1f} us")
    print(f"  np.percentile, the same {len(PERCENTILES)}      "
          f"{statistics.median(raw_pct) * 1e6:8.1f} / {max(raw_pct) * 1e6:8.1f} us")
    print(f"  ratio np.percentile / line      {statistics.median(raw_pct) / statistics.median(line):8.1f}x")
    print(f"  largest relative difference of a percentile: {check:.4f} (bins {Window.RESOLUTION:.0%} wide)")


if __name__ == "__main__":
    main()
