"""Quick grid evaluation of command policies on the offline simulator (issue #10, policy side).

A small multiprocessing harness over ``simulate``: roads x speeds x plants x seeds, each law
against the three passive settings and active-skyhook of the same cell and seed. Per cell it
reports the ISO 2631-1 vibration total value a_v at the body CG,

    a_v = sqrt(a_wz^2 + (0.63 a_w,roll)^2 + (0.40 a_w,pitch)^2)

(Wk on heave, We on roll and pitch; ISO 2631-1:1997 Table 1, seated, supporting seat surface:
k = 1 for z, 0.63 for r_x, 0.40 for r_y), as a ratio to the cell's best passive setting (by a_v)
and the parts (heave, roll, pitch, Wk heave) as ratios to that same setting, gap_closed_av,
travel max against passive soft's and tyre load against the best passive, and the robust score

    J = mean over cells of a_v / best passive a_v + 2 * max(0, worst cell - 1) + penalty

(penalty: 5 x the sum over cells of the travel max's excess over passive soft's, as a fraction,
and of the tyre-load RMS's excess over 1.05 x that of the best passive setting). References are
cached in a JSON file.

    python benchmarks/policy_grid.py --law osmc --seeds 101,102
    python benchmarks/policy_grid.py --law osmc --gains '{"hold_n": 100}' --seeds 1-8
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

from affosmc.emulator.plant import load_vehicle
from affosmc.tools.metrics import weight_signal
from affosmc.tools.sim import Scenario, simulate

ROADS = ("B", "C", "D", "E")
SPEEDS = (10.0, 20.0, 40.0, 60.0, 80.0)
PLANTS: dict[str, dict[str, float]] = {
    "nominal": {"load_kg": 1410.0, "damper_deviation": 0.0, "friction_n": 75.0},
    "mismatched": {"load_kg": 1800.0, "damper_deviation": -0.10, "friction_n": 75.0},
    "heavy": {"load_kg": 2000.0, "damper_deviation": -0.10, "friction_n": 100.0},
}
TUNING_PLANTS = ("nominal", "mismatched")  # the tuner's grid; evaluations add "heavy"
PASSIVE = ("passive-soft", "passive-medium", "passive-hard")
REFERENCE = "active-skyhook"
BOUND = "ideal-semi-active"  # the passivity bound: what an ideal continuous semi-active damper closes
CACHE = Path(os.environ.get("POLICY_GRID_CACHE", "/tmp/policy_grid_refs.json"))
_VEHICLE: dict[str, Any] | None = None


def a_v(run: Any, settle_s: float) -> tuple[float, float, float]:
    """ISO 2631-1 vibration total value at the CG, and the We-weighted roll and pitch RMS."""
    fs = run.fs_hz
    i0 = round(settle_s * fs)
    wk = weight_signal(run.heave_mps2, fs, "Wk")[i0:]
    wr = weight_signal(run.roll_radps2, fs, "We")[i0:]
    wp = weight_signal(run.pitch_radps2, fs, "We")[i0:]
    az, ar, ap = (float(np.sqrt(np.mean(x * x))) for x in (wk, wr, wp))
    return math.sqrt(az * az + (0.63 * ar) ** 2 + (0.40 * ap) ** 2), ar, ap


def run_one(job: tuple[str, dict[str, float], str, float, str, int, float]) -> dict[str, Any]:
    law, gains, road, speed, plant, seed, duration = job
    global _VEHICLE
    if _VEHICLE is None:
        _VEHICLE = load_vehicle()
    sc = Scenario(road=road, speeds_kmh=(speed,), duration_s=duration, seed=seed, gains=dict(gains),
                  **PLANTS[plant])
    row, run = simulate(law, speed, sc, _VEHICLE)
    av, _, _ = a_v(run, sc.settle_s)
    return {"av": av, "heave": row["heave_rms_mps2"], "roll": row["roll_rms_radps2"],
            "pitch": row["pitch_rms_radps2"], "wk": row["heave_wk_rms_mps2"],
            "travel_max": row["travel_max_mm"], "tyre": row["tyre_load_rms_ratio"],
            "steps": row["steps_per_s"]}


def cells(roads: Sequence[str], speeds: Sequence[float], plants: Sequence[str]) -> list[tuple[str, float, str]]:
    return [(r, s, p) for p in plants for r in roads for s in speeds]


def _key(law: str, road: str, speed: float, plant: str, seed: int, duration: float) -> str:
    return f"{law}|{road}|{speed:g}|{plant}|{seed}|{duration:g}"


def references(grid: list[tuple[str, float, str]], seeds: Sequence[int], duration: float,
               pool: Any) -> dict[str, dict[str, Any]]:
    cache: dict[str, dict[str, Any]] = json.loads(CACHE.read_text()) if CACHE.exists() else {}
    jobs: list[tuple[str, dict[str, float], str, float, str, int, float]] = [
        (law, {}, r, s, p, seed, duration) for (r, s, p) in grid for seed in seeds
            for law in (*PASSIVE, REFERENCE, BOUND) if _key(law, r, s, p, seed, duration) not in cache]
    for job, res in zip(jobs, pool.map(run_one, jobs, chunksize=4), strict=True):
        cache[_key(job[0], *job[2:])] = res
    if jobs:
        CACHE.write_text(json.dumps(cache))
    return cache


def evaluate(law: str, gains: dict[str, float], grid: list[tuple[str, float, str]], seeds: Sequence[int],
             duration: float, pool: Any) -> dict[str, Any]:
    """Per-cell summary of ``law`` against the references, and the robust score J."""
    refs = references(grid, seeds, duration, pool)
    jobs = [(law, gains, r, s, p, seed, duration) for (r, s, p) in grid for seed in seeds]
    results = pool.map(run_one, jobs, chunksize=4)
    per_cell: list[dict[str, Any]] = []
    i = 0
    for (r, s, p) in grid:
        rows = []
        for seed in seeds:
            res = results[i]
            i += 1
            ref = {name: refs[_key(name, r, s, p, seed, duration)] for name in (*PASSIVE, REFERENCE, BOUND)}
            best = min(PASSIVE, key=lambda n: ref[n]["av"])
            bp = ref[best]
            act = ref[REFERENCE]["av"]
            rows.append({
                "av": res["av"] / bp["av"],
                "heave": res["heave"] / bp["heave"], "roll": res["roll"] / bp["roll"],
                "pitch": res["pitch"] / bp["pitch"], "wk": res["wk"] / bp["wk"],
                "gap_av": (bp["av"] - res["av"]) / (bp["av"] - act) if bp["av"] > act else float("nan"),
                "gap_bound": (bp["av"] - ref[BOUND]["av"]) / (bp["av"] - act) if bp["av"] > act else float("nan"),
                "travel": res["travel_max"] / ref["passive-soft"]["travel_max"],
                "tyre": res["tyre"] / bp["tyre"],
                "steps": res["steps"], "best": best,
            })
        cell: dict[str, Any] = {"road": r, "speed": s, "plant": p,
                                "best": max({row["best"] for row in rows}, key=[row["best"] for row in rows].count)}
        for k in ("av", "heave", "roll", "pitch", "wk", "gap_av", "gap_bound", "travel", "tyre", "steps"):
            vals = np.array([row[k] for row in rows])
            cell[k] = float(np.mean(vals))
            cell[k + "_sd"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        per_cell.append(cell)
    av = np.array([c["av"] for c in per_cell])
    pen = 5.0 * sum(max(0.0, c["travel"] - 1.0) + max(0.0, c["tyre"] - 1.05) for c in per_cell)
    j = float(np.mean(av) + 2.0 * max(0.0, float(np.max(av)) - 1.0) + pen)
    return {"law": law, "gains": gains, "J": j, "J_targets": targets_j(per_cell), "mean_av": float(np.mean(av)),
            "worst_av": float(np.max(av)), "penalties": pen, "cells": per_cell}


def targets_j(per_cell: Sequence[dict[str, Any]], margin: float = 0.0) -> float:
    """The robust objective with the issue's per-cell constraints as penalties (lower is better).

        J_t = mean_c a_v + 2 max(0, worst_c a_v - 1) + 2 sum_c max(0, a_v - 1)
              + 5 sum_c [max(0, worst part - 1.02) + max(0, tyre - 1.05) + max(0, travel - 1)]

    (every ratio to the cell's best passive setting; travel to passive soft's). A cell 1 % beyond
    a constraint costs as much as 5 % of the mean a_v ratio: the constraints dominate. ``margin``
    tightens the part and tyre limits by that much (1.02 - margin, 1.05 - margin), so a draw that
    just meets them on the tuning seeds is not taken for one that meets them on other seeds.
    """
    av = np.array([c["av"] for c in per_cell])
    excess = sum(max(0.0, max(c[k] for k in ("heave", "roll", "pitch", "wk")) - (1.02 - margin))
                 + max(0.0, c["tyre"] - (1.05 - margin)) + max(0.0, c["travel"] - 1.0) for c in per_cell)
    return float(np.mean(av) + 2.0 * max(0.0, float(np.max(av)) - 1.0) + 2.0 * float(np.sum(np.maximum(av - 1.0, 0.0)))
                 + 5.0 * excess)


def format_cells(summary: dict[str, Any]) -> str:
    lines = [f"{'plant':10s} {'road':4s} {'kmh':>4s} {'a_v':>6s} {'sd':>5s} {'heave':>6s} {'roll':>6s} "
             f"{'pitch':>6s} {'wk':>6s} {'gap_av':>6s} {'trav':>5s} {'tyre':>5s} {'st/s':>5s} best"]
    for c in summary["cells"]:
        lines.append(f"{c['plant']:10s} {c['road']:4s} {c['speed']:4.0f} {c['av']:6.3f} {c['av_sd']:5.3f} "
                     f"{c['heave']:6.3f} {c['roll']:6.3f} {c['pitch']:6.3f} {c['wk']:6.3f} {c['gap_av']:6.3f} "
                     f"{c['travel']:5.2f} {c['tyre']:5.3f} {c['steps']:5.1f} {c['best']}")
    lines.append(f"J = {summary['J']:.4f}  mean a_v ratio {summary['mean_av']:.4f}  worst {summary['worst_av']:.4f}"
                 f"  penalties {summary['penalties']:g}")
    return "\n".join(lines)


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--law", required=True)
    ap.add_argument("--gains", default="{}", help="JSON object of gains")
    ap.add_argument("--roads", default=",".join(ROADS))
    ap.add_argument("--speeds", default="10,20,40,60,80")
    ap.add_argument("--plants", default="nominal,mismatched")
    ap.add_argument("--seeds", default="101,102")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    args = ap.parse_args(argv)
    grid = cells(args.roads.split(","), [float(s) for s in args.speeds.split(",")], args.plants.split(","))
    with Pool(args.workers) as pool:
        summary = evaluate(args.law, json.loads(args.gains), grid, parse_seeds(args.seeds), args.duration, pool)
    print(format_cells(summary))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
