"""Where the ideal semi-active damper's comfort goes: the actuator, the sensing, or the law.

``ideal-semi-active`` applies the clipped skyhook force at the true piston speed with an
instantaneous, continuous damper. A causal law through the real parts differs from it in three
ways: its damper is a stepper (7.5 ms a step, 60 ms soft to hard) behind a valve lag (10 ms); it
sees the piston speed through sensors (noise, quantum, bias) and a differentiator low-pass
(``fc_stroke_hz``, 25 Hz by default); and its command policy (hold, schedule, modal gains) trades
comfort for no harm. This script takes those apart, cell by cell: each case changes one of them
on the plant (a vehicle-file override) or in the law (a gain), with the same roads, plants and seeds,
and prints gap_closed_av (ISO 2631-1 a_v, as ``policy_grid.py``) against the best passive setting and
active-skyhook of the cell.

    python benchmarks/gap_budget.py                      # roads C-E, 10-60 km/h, nominal + mismatched, seeds 1-4
    python benchmarks/gap_budget.py --cases ideal,clipped,clipped-fast --plants heavy

Cases (a stepper "fast" is 0.5 ms a step with a 1 ms valve lag; "perfect" sensors have no noise,
no bias and a negligible quantum):
"""

from __future__ import annotations

import argparse
import copy
import sys
from collections.abc import Mapping, Sequence
from multiprocessing import Pool
from typing import Any

import numpy as np
from policy_grid import PASSIVE, PLANTS, REFERENCE, a_v, parse_seeds

from affosmc.base.laws import BY_NAME, DEFAULT_LAW, IDEAL_SEMI_ACTIVE, make_params
from affosmc.base.vehicle import controller_nominal
from affosmc.emulator import plant as P
from affosmc.emulator.closed_loop import closed_loop
from affosmc.emulator.plant import load_vehicle
from affosmc.emulator.trace import N_T
from affosmc.tools.sim import Scenario, finish_run, prepare_run, simulate

FAST_STEP_S = 0.0005  # s a step (15x the real stepper)
FAST_VALVE_LAG_S = 0.001  # s
CLIPPED = {"hold_n": 0.0}  # skyhook without a hold: the clipped law itself, through the stepper
C_IDEAL = float(BY_NAME["ideal-semi-active"].gains["c_sky_nspm"])

# name: (law, gains, fast stepper, perfect sensors, what it shows)
CASES: dict[str, tuple[str, dict[str, float], bool, bool, str]] = {
    "ideal": ("ideal-semi-active", {}, False, False, "the bound: clipped skyhook, instantaneous continuous damper"),
    "ideal-c-default": ("ideal-semi-active", {"c_sky_nspm": float(BY_NAME[DEFAULT_LAW].gains["c_sky_nspm"])},
                        False, False, "the bound at the default law's skyhook gain"),
    "clipped": ("skyhook", {**CLIPPED, "c_sky_nspm": C_IDEAL}, False, False,
                "the bound's law through the real stepper and sensors"),
    "clipped-perfect-100hz": ("skyhook", {**CLIPPED, "c_sky_nspm": C_IDEAL, "fc_stroke_hz": 100.0}, False, True,
                              "... with perfect sensors and a 100 Hz differentiator"),
    "clipped-fast": ("skyhook", {**CLIPPED, "c_sky_nspm": C_IDEAL}, True, False,
                     "... through a 15x faster stepper (real sensors)"),
    "clipped-fast-perfect": ("skyhook", {**CLIPPED, "c_sky_nspm": C_IDEAL}, True, True,
                             "... fast stepper, perfect sensors, 25 Hz differentiator"),
    "clipped-fast-perfect-100hz": ("skyhook", {**CLIPPED, "c_sky_nspm": C_IDEAL, "fc_stroke_hz": 100.0}, True, True,
                                   "... fast stepper, perfect sensors, 100 Hz differentiator"),
    "default": (DEFAULT_LAW, {}, False, False, "the default law as shipped"),
    "default-perfect-100hz": (DEFAULT_LAW, {"fc_stroke_hz": 100.0}, False, True,
                              "the default law with perfect sensors and a 100 Hz differentiator"),
    "default-fast": (DEFAULT_LAW, {}, True, False, "the default law through a 15x faster stepper"),
    "default-fast-perfect-100hz": (DEFAULT_LAW, {"fc_stroke_hz": 100.0}, True, True,
                                   "the default law, fast stepper, perfect sensors, 100 Hz differentiator"),
    "rear-ideal": (DEFAULT_LAW, {}, False, False,
                   "the default law at the front, the bound's ideal damper at the rear (a perfect rear preview)"),
    "front-ideal": (DEFAULT_LAW, {}, False, False,
                    "the bound's ideal damper at the front, the default law at the rear"),
}
# The axle cases: these corners' rows of the law's parameters become ideal-semi-active's, and the plant's
# dampers there ideal (P.P_SEMI_IDEAL); the other axle rides the default law through the real stepper.
AXLE_CASES = {"rear-ideal": (P.SEMI_IDEAL_REAR, (2, 3)), "front-ideal": (P.SEMI_IDEAL_FRONT, (0, 1))}
REFS: dict[str, tuple[str, dict[str, float], bool, bool, str]] = {
    name: (name, {}, False, False, "reference") for name in (*PASSIVE, REFERENCE)}
__doc__ = (__doc__ or "") + "\n".join(f"    {name:28s} {case[4]}" for name, case in CASES.items()) + "\n"


def vehicle_for(base: Mapping[str, Any], fast: bool, perfect: bool) -> dict[str, Any]:
    """The vehicle file with the stepper and valve made fast and/or the sensors made perfect."""
    v = copy.deepcopy(dict(base))
    if fast:
        v["stepper"]["step_time_s"] = FAST_STEP_S
        v["damper"]["valve_lag_s"] = FAST_VALVE_LAG_S
    if perfect:
        acc, stroke = v["sensors"]["accel"], v["sensors"]["stroke"]
        acc["noise_sigma_mps2"] = acc["bias_sigma_mps2"] = 0.0
        stroke["noise_sigma_m"] = stroke["bias_sigma_m"] = 0.0
        acc["quantum_mps2"] = 1e-6  # m/s2
        stroke["quantum_m"] = 1e-8  # m
    return v


_BASE: dict[str, Any] | None = None


def run(job: tuple[str, str, float, str, int, float]) -> float:
    """a_v (m/s2) of one case in one cell and seed."""
    case, road, speed, plant, seed, duration = job
    global _BASE
    if _BASE is None:
        _BASE = load_vehicle()
    law, gains, fast, perfect, _ = {**CASES, **REFS}[case]
    sc = Scenario(road=road, speeds_kmh=(speed,), duration_s=duration, seed=seed, gains=dict(gains), **PLANTS[plant])
    vehicle = vehicle_for(_BASE, fast, perfect)
    if case not in AXLE_CASES:
        _, trace = simulate(law, speed, sc, vehicle)
        return a_v(trace, sc.settle_s)[0]
    mask, rows = AXLE_CASES[case]
    run_ = prepare_run(law, speed, sc, vehicle)
    ideal = make_params(IDEAL_SEMI_ACTIVE, controller_nominal(vehicle))
    for k in rows:
        run_.ctrl[k, :] = ideal[k, :]
    run_.p[P.P_SEMI_IDEAL] = mask
    recorded = np.empty((run_.n_samples, N_T))
    closed_loop(run_.n_samples, run_.ctrl, run_.x, run_.p, run_.road, run_.stepper_params, run_.stepper_state,
                run_.sensor_params, run_.errors, recorded)
    _, rec = finish_run(run_, recorded, law, speed, sc)
    return a_v(rec, sc.settle_s)[0]


def table(cases: Sequence[str], grid: Sequence[tuple[str, float, str]], seeds: Sequence[int],
          res: Mapping[tuple[str, str, float, str, int], float]) -> str:
    """Mean gap_closed_av per cell and case, and the mean over cells."""
    head = f"| plant | road | km/h | {' | '.join(cases)} |"
    lines = [head, "|" + "---|" * (3 + len(cases))]
    per_case: dict[str, list[float]] = {c: [] for c in cases}
    for road, speed, plant in grid:
        gaps: dict[str, list[float]] = {c: [] for c in cases}
        for seed in seeds:
            best = min(res[(p, road, speed, plant, seed)] for p in PASSIVE)
            active = res[(REFERENCE, road, speed, plant, seed)]
            for c in cases:
                gaps[c].append((best - res[(c, road, speed, plant, seed)]) / (best - active))
        means = [float(np.mean(gaps[c])) for c in cases]
        for c, m in zip(cases, means, strict=True):
            per_case[c].append(m)
        lines.append(f"| {plant} | {road} | {speed:.0f} | " + " | ".join(f"{m:.3f}" for m in means) + " |")
    lines.append("| **mean** | | | " + " | ".join(f"**{np.mean(per_case[c]):.3f}**" for c in cases) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated, of the list above")
    ap.add_argument("--roads", default="C,D,E")
    ap.add_argument("--speeds", default="10,20,40,60")
    ap.add_argument("--plants", default="nominal,mismatched")
    ap.add_argument("--seeds", default="1-4")
    ap.add_argument("--duration", type=float, default=20.0, help="s per run")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    cases = args.cases.split(",")
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"--cases: unknown {', '.join(unknown)}; one of {', '.join(CASES)}")
    grid = [(r, float(s), p) for p in args.plants.split(",") for r in args.roads.split(",")
            for s in args.speeds.split(",")]
    seeds = parse_seeds(args.seeds)
    jobs = [(c, r, s, p, seed, args.duration) for (r, s, p) in grid for seed in seeds for c in (*REFS, *cases)]
    with Pool(args.workers) as pool:
        values = pool.map(run, jobs, chunksize=8)
    res = {job[:5]: v for job, v in zip(jobs, values, strict=True)}
    print(f"gap_closed_av (a_v: best passive 0, active-skyhook 1), seeds {args.seeds}, {args.duration:g} s runs\n")
    print(table(cases, grid, seeds, res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
