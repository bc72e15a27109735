"""How far a law packs the car down on a rough road: its mean suspension travel against passive soft's.

A damper that resists extension more than compression pulls the body down on a rough road: the
wheel drops quickly and returns slowly, so the mean stroke settles below its static value. Every step
of Table 2 resists extension more than compression, by more newtons the harder the step (at 0.3 m/s:
807 against 463 N at step 0, 1290 against 597 N at step 8), so a law that runs harder steps than
passive soft sits lower, nearer the jounce bumpers, and its largest compression grows by that much.
This prints, per cell of the policy grid (``policy_grid.PLANTS``), the mean over the window and the
seeds of each corner's travel from static ride height for passive soft, and the shift of each law
from it (mm; negative is compression; corners front left, front right, rear left, rear right).

    python benchmarks/packing.py --roads C,D,E --speeds 40,80 --plants nominal,heavy --seeds 1-4
    python benchmarks/packing.py --laws passive-hard,skyhook-adaptive \\
        --gains '{"idle_soft": 2, "travel_guard_k": 2.5, "travel_guard_step": 8}'
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import policy_grid as G

from affosmc.emulator.plant import load_vehicle
from affosmc.tools.sim import Scenario, simulate


def mean_travel_mm(law: str, road: str, speed_kmh: float, plant: str, seed: int, duration_s: float,
                   gains: dict[str, float]) -> np.ndarray:
    """Each corner's mean travel from static ride height over the grid's window (mm)."""
    sc = Scenario(road=road, speeds_kmh=(speed_kmh,), duration_s=duration_s, seed=seed,
                  gains=dict(gains) if law not in G.PASSIVE else {}, **G.PLANTS[plant])
    _, run = simulate(law, speed_kmh, sc, load_vehicle())
    i0 = round(sc.settle_s * run.fs_hz)
    return np.asarray(1e3 * run.travel_m[i0:].mean(axis=0))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--roads", default="C,D,E")
    ap.add_argument("--speeds", default="40,80", help="km/h")
    ap.add_argument("--plants", default="nominal,heavy", help=f"of {', '.join(G.PLANTS)}")
    ap.add_argument("--seeds", default="1-4")
    ap.add_argument("--duration", type=float, default=20.0, help="s")
    ap.add_argument("--laws", default="passive-hard,skyhook-adaptive")
    ap.add_argument("--gains", default="{}", help="JSON gains for the laws that are not passive")
    args = ap.parse_args(argv)
    seeds = G.parse_seeds(args.seeds)
    laws = args.laws.split(",")
    gains = json.loads(args.gains)
    print("cell | passive soft's mean travel (mm) | " + " | ".join(f"{law} - soft" for law in laws))
    for plant in args.plants.split(","):
        for road in args.roads.split(","):
            for speed in (float(v) for v in args.speeds.split(",")):
                soft = np.mean([mean_travel_mm("passive-soft", road, speed, plant, s, args.duration, {})
                                for s in seeds], axis=0)
                shifts = [np.mean([mean_travel_mm(law, road, speed, plant, s, args.duration, gains) for s in seeds],
                                  axis=0) - soft for law in laws]
                cols = " | ".join(" ".join(f"{v:+6.2f}" for v in d) for d in shifts)
                print(f"{plant} {road} {speed:g} | {' '.join(f'{v:+6.2f}' for v in soft)} | {cols}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
