"""Can the controller tell the speed from its own strokes? The front-to-rear delay of the stroke rate.

The rear wheels run on the front wheels' tracks ``wheelbase / speed`` later, so the rear stroke
rate correlates with the front's at that lag. For each scenario this runs the simulator and
prints the lag of the largest normalised cross-correlation of the rear and front stroke rates
(left and right summed) over 0.08-1.2 s, the speed it gives, the true delay, the peak and the
largest correlation at any lag more than 20 ms from the peak. Offline: a measurement of whether a
preview speed estimate would work, not a controller feature.

    python benchmarks/preview_delay.py
    python benchmarks/preview_delay.py --law passive-soft --seed 5 --cells heavy:E:10,heavy:D:40
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import policy_grid as G

from affosmc.emulator.plant import load_vehicle
from affosmc.tools.sim import Scenario, simulate

CELLS = "heavy:E:10,heavy:D:40,heavy:D:80,nominal:C:20,nominal:B:60,mismatched:E:20"


def peak_lag(travel_m: np.ndarray, fs_hz: float, lag_min_s: float = 0.08,
             lag_max_s: float = 1.2) -> tuple[float, float, float]:
    """Lag (s) of the largest rear/front stroke-rate correlation, that correlation, and the largest
    one more than 20 ms away from it. ``travel_m``: (n, 4) FL, FR, RL, RR."""
    rate = np.diff(travel_m, axis=0) * fs_hz
    rate -= rate.mean(axis=0)
    lags = np.arange(round(lag_min_s * fs_hz), round(lag_max_s * fs_hz))
    n = len(rate) - int(lags[-1])
    cc = np.zeros(len(lags))
    for front, rear in ((0, 2), (1, 3)):
        f, r = rate[:, front], rate[:, rear]
        scale = float(np.std(f) * np.std(r) * n) * 2.0
        cc += np.array([np.dot(r[lag:lag + n], f[:n]) for lag in lags]) / scale
    i = int(np.argmax(cc))
    far = np.abs(lags - lags[i]) / fs_hz > 0.02
    return float(lags[i] / fs_hz), float(cc[i]), float(np.max(cc[far]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--law", default="skyhook-adaptive")
    ap.add_argument("--cells", default=CELLS, help="plant:road:kmh, comma-separated")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args(argv)
    vehicle = load_vehicle()
    wheelbase = float(vehicle["geometry"]["wheelbase_m"])
    print(f"{'plant':10s} {'road':4s} {'km/h':>5s} {'lag s':>6s} {'true s':>6s} {'km/h est':>8s} {'peak':>5s} "
          f"{'next':>5s}")
    for spec in args.cells.split(","):
        plant, road, kmh = spec.split(":")
        speed = float(kmh)
        sc = Scenario(road=road, speeds_kmh=(speed,), duration_s=args.duration, seed=args.seed, gains={},
                      **G.PLANTS[plant])
        _, run = simulate(args.law, speed, sc, vehicle)
        i0 = round(sc.settle_s * run.fs_hz)
        lag, peak, nxt = peak_lag(run.travel_m[i0:], run.fs_hz)
        print(f"{plant:10s} {road:4s} {speed:5.0f} {lag:6.3f} {wheelbase / (speed / 3.6):6.3f} "
              f"{wheelbase / lag * 3.6:8.1f} {peak:5.2f} {nxt:5.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
