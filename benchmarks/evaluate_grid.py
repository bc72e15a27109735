"""Evaluate every causal law on the ride grid of issue 10 (multiprocessing, until ``affosmc sweep``).

The grid: roads B, C, D, E and the bump/pothole events; 10, 20, 40, 60, 80 km/h; four plants (the
nominal car and the paper's mismatches, as ``config/grid.full.yaml`` of the sweep); eight
evaluation seeds a cell (1-8; the tuning seeds are 101-108). Each task is one scenario (road,
speed, plant, seed) run for every law: the causal laws (every law the daemon can run but the
passive settings), the three passive settings and the two offline bounds.

    .venv/bin/python benchmarks/evaluate_grid.py --out grid-runs/full          # the whole grid
    .venv/bin/python benchmarks/evaluate_grid.py --out grid-runs/x --roads D --speeds 20 --seeds 1,2
    .venv/bin/python benchmarks/evaluate_grid.py --summarise grid-runs/full     # summary + docs only

Writes ``runs.jsonl`` (one row per run, every metric of ``affosmc sim --json`` plus road, speed,
plant, seed), ``summary.json`` (per cell and law: means, paired ratios to the cell's best passive
setting with their seed spread, gap_closed on heave, Wk heave and a_v), a markdown report and a
heat map per law (road x speed, colour = gap_closed_av, mean over the plants).
``benchmarks/check_grid.py`` reads ``summary.json`` and says per cell which targets hold.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

ROADS = ("B", "C", "D", "E", "bump", "pothole")
SPEEDS_KMH = (10.0, 20.0, 40.0, 60.0, 80.0)
PLANTS: dict[str, dict[str, Any]] = {  # as config/grid.full.yaml of the sweep issue
    "nominal": {"load_kg": 1410.0, "damper_deviation": 0.0, "friction_n": 75.0},
    "paper": {"load_kg": 1800.0, "damper_deviation": -0.10, "friction_n": 75.0},
    "loaded-weak": {"load_kg": 2000.0, "damper_deviation": -0.10, "friction_n": 100.0},
    "light-strong": {"load_kg": 1410.0, "damper_deviation": 0.10, "friction_n": 50.0},
}
EVAL_SEEDS = (1, 2, 3, 4, 5, 6, 7, 8)  # tuning seeds are 101-108: disjoint
PASSIVE = ("passive-soft", "passive-medium", "passive-hard")
BOUNDS = ("active-skyhook", "ideal-semi-active")
EVENTS = ("bump", "pothole")
RATIO_KEYS = ("av_mps2", "heave_rms_mps2", "roll_rms_radps2", "pitch_rms_radps2", "heave_wk_rms_mps2",
              "tyre_load_rms_ratio", "travel_max_mm")
GAP_KEYS = {"gap_closed": "heave_rms_mps2", "gap_closed_wk": "heave_wk_rms_mps2", "gap_closed_av": "av_mps2"}


def causal_laws() -> list[str]:
    """Every law the daemon can run, but the fixed passive settings."""
    from affosmc.base.laws import ONLINE

    return [law for law in ONLINE if law not in PASSIVE]


# ------------------------------------------------------------------ running


def _run_task(task: tuple[str, float, str, int, float, float, tuple[str, ...]]) -> list[dict[str, Any]]:
    from affosmc.emulator.scenario import Scenario
    from affosmc.tools.sim import simulate

    road, speed, plant, seed, duration_s, settle_s, laws = task
    sc = Scenario(road=road, speeds_kmh=(speed,), duration_s=duration_s, seed=seed, settle_s=settle_s,
                  **PLANTS[plant])
    rows = []
    for law in laws:
        row, _ = simulate(law, speed, sc)
        row.update(plant=plant, seed=seed, duration_s=duration_s)
        rows.append(row)
    return rows


def run_grid(out: Path, roads: list[str], speeds: list[float], plants: list[str], seeds: list[int],
             laws: list[str], duration_s: float, event_duration_s: float, settle_s: float, jobs: int) -> Path:
    everything = tuple(dict.fromkeys([*laws, *PASSIVE, *BOUNDS]))
    tasks = [(r, s, p, seed, event_duration_s if r in EVENTS else duration_s, settle_s, everything)
             for r in roads for s in speeds for p in plants for seed in seeds]
    out.mkdir(parents=True, exist_ok=True)
    path = out / "runs.jsonl"
    t0 = time.monotonic()
    sim_s = sum(t[4] for t in tasks) * len(everything)
    print(f"{len(tasks)} scenarios x {len(everything)} laws = {len(tasks) * len(everything)} runs, "
          f"{sim_s:,.0f} simulated s, {jobs} processes", file=sys.stderr)
    done = 0
    with path.open("w") as fh, mp.get_context("fork").Pool(jobs) as pool:
        for rows in pool.imap_unordered(_run_task, tasks, chunksize=4):
            for row in rows:
                fh.write(json.dumps(row) + "\n")
            done += 1
            if done % max(1, len(tasks) // 10) == 0 or done == len(tasks):
                el = time.monotonic() - t0
                print(f"  {done}/{len(tasks)} scenarios, {el:.0f} s, ETA {el / done * (len(tasks) - done):.0f} s",
                      file=sys.stderr)
    wall = time.monotonic() - t0
    (out / "meta.json").write_text(json.dumps({
        "roads": roads, "speeds_kmh": speeds, "plants": {p: PLANTS[p] for p in plants}, "seeds": seeds,
        "laws": laws, "duration_s": duration_s, "event_duration_s": event_duration_s, "settle_s": settle_s,
        "jobs": jobs, "runs": len(tasks) * len(everything), "simulated_s": sim_s, "wall_s": wall,
        "rate_x_real_time": sim_s / wall}, indent=2))
    print(f"wrote {path} in {wall:.0f} s ({sim_s / wall:.0f}x real time over {jobs} processes)", file=sys.stderr)
    return path


def sweep_rows(folders: list[Path]) -> list[dict[str, Any]]:
    """The rows of ``affosmc sweep`` output folders (its table.parquet or table.csv)."""
    from affosmc.tools.sweep.results import read_table

    rows: list[dict[str, Any]] = []
    for folder in folders:
        path = folder / "table.parquet"
        frame = read_table(path if path.exists() else folder / "table.csv")
        rows += frame.to_dict("records")
    return rows


# ------------------------------------------------------------------ summarising


def _mean_sd(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def _gap(best: float, value: float, active: float) -> float | None:
    den = best - active
    return None if abs(den) < 1e-12 * max(abs(best), 1e-300) else (best - value) / den


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per cell (road, speed, plant) and law: means, paired ratios to the best passive setting, gaps."""
    cells: dict[tuple[str, float, str], dict[str, dict[int, dict[str, Any]]]] = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        cells[(r["road"], float(r["speed_kmh"]), r["plant"])][r["controller"]][int(r["seed"])] = r
    out = []
    for (road, speed, plant), by_law in sorted(cells.items(), key=lambda kv: (ROADS.index(kv[0][0]) if kv[0][0]
                                                                                in ROADS else 99, kv[0][1], kv[0][2])):
        seeds = sorted(set.intersection(*(set(v) for v in by_law.values())))
        mean = {law: {k: float(np.mean([by_law[law][s][k] for s in seeds])) for k in RATIO_KEYS}
                for law in by_law}
        best = {k: min(PASSIVE, key=lambda p: mean[p][k]) for k in RATIO_KEYS}  # best passive setting per metric
        laws: dict[str, Any] = {}
        for law, per_seed in by_law.items():
            entry: dict[str, Any] = {"mean": mean[law], "ratio": {}, "ratio_sd": {}}
            for k in RATIO_KEYS:
                ref = best[k] if k != "travel_max_mm" else "passive-soft"
                if min(by_law[ref][s][k] for s in seeds) <= 1e-9:  # nothing to compare (roll on the bump)
                    entry["ratio"][k], entry["ratio_sd"][k] = None, None
                    continue
                m, sd = _mean_sd([per_seed[s][k] / by_law[ref][s][k] for s in seeds])
                entry["ratio"][k], entry["ratio_sd"][k] = m, sd
            for gk, k in GAP_KEYS.items():
                entry[gk] = _gap(mean[best[k]][k], mean[law][k], mean["active-skyhook"][k])
            entry["travel_max_soft_mm"] = mean["passive-soft"]["travel_max_mm"]
            entry["comfort_event_runs"] = int(sum(bool(per_seed[s]["comfort_event"]) for s in seeds))
            entry["bump_stop_contacts"] = int(sum(per_seed[s]["bump_stop_contacts"] for s in seeds))
            entry["steps_per_s"] = float(np.mean([per_seed[s]["steps_per_s"] for s in seeds]))
            entry["bound"] = law in BOUNDS
            laws[law] = entry
        out.append({"road": road, "speed_kmh": speed, "plant": plant, "seeds": seeds,
                    "best_passive": best, "laws": laws})
    return {"cells": out}


# ------------------------------------------------------------------ report


def _fmt(v: float | None, f: str = ".2f") -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, f)


def matrix(summary: dict[str, Any], law: str, value: Any) -> tuple[list[str], list[float], np.ndarray]:
    """(roads, speeds, road x speed array) of value(cell_entry) averaged over the plants."""
    roads = [r for r in ROADS if any(c["road"] == r for c in summary["cells"])]
    speeds = sorted({c["speed_kmh"] for c in summary["cells"]})
    acc: dict[tuple[str, float], list[float]] = defaultdict(list)
    for c in summary["cells"]:
        if law in c["laws"]:
            v = value(c["laws"][law])
            if v is not None:
                acc[(c["road"], c["speed_kmh"])].append(v)
    arr = np.full((len(roads), len(speeds)), np.nan)
    for i, r in enumerate(roads):
        for j, s in enumerate(speeds):
            if acc[(r, s)]:
                arr[i, j] = float(np.mean(acc[(r, s)]))
    return roads, speeds, arr


def heat_maps(summary: dict[str, Any], laws: list[str], folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for law in laws:
        roads, speeds, arr = matrix(summary, law, lambda e: e["gap_closed_av"])
        fig, ax = plt.subplots(figsize=(5.2, 3.6))
        im = ax.imshow(arr, cmap="RdYlGn", vmin=-0.5, vmax=1.0, aspect="auto")
        ax.set_xticks(range(len(speeds)), [f"{s:g}" for s in speeds])
        ax.set_yticks(range(len(roads)), roads)
        ax.set_xlabel("speed (km/h)")
        ax.set_ylabel("road")
        for i in range(len(roads)):
            for j in range(len(speeds)):
                if math.isfinite(arr[i, j]):
                    ax.text(j, i, f"{arr[i, j]:.2f}", ha="center", va="center", fontsize=8)
        ax.set_title(f"{law}: gap_closed_av (mean over 4 plants)", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.05)
        fig.tight_layout()
        path = folder / f"heatmap-{law}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def cell_table(summary: dict[str, Any], law: str) -> str:
    head = ("| road | km/h | plant | a_v ratio | heave | roll | pitch | Wk heave | gap heave | gap Wk | gap a_v "
            "| ideal gap a_v | travel max mm (soft) | tyre ratio | bump-stop runs |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for c in summary["cells"]:
        e = c["laws"].get(law)
        if e is None:
            continue
        ideal = c["laws"].get("ideal-semi-active", {}).get("gap_closed_av")
        rt, sd = e["ratio"], e["ratio_sd"]
        lines.append(
            f"| {c['road']} | {c['speed_kmh']:g} | {c['plant']} | {_fmt(rt['av_mps2'], '.3f')} ± "
            f"{_fmt(sd['av_mps2'], '.3f')} | {_fmt(rt['heave_rms_mps2'], '.3f')} "
            f"| {_fmt(rt['roll_rms_radps2'], '.3f')} "
            f"| {_fmt(rt['pitch_rms_radps2'], '.3f')} | {_fmt(rt['heave_wk_rms_mps2'], '.3f')} "
            f"| {_fmt(e['gap_closed'])} | {_fmt(e['gap_closed_wk'])} "
            f"| {_fmt(e['gap_closed_av'])} | {_fmt(ideal)} | {e['mean']['travel_max_mm']:.1f} "
            f"({e['travel_max_soft_mm']:.1f}) | {_fmt(rt['tyre_load_rms_ratio'], '.3f')} | {e['comfort_event_runs']} |")
    return head + "\n".join(lines) + "\n"


def overview(summary: dict[str, Any], laws: list[str]) -> str:
    out = []
    for title, fn, f in (("gap_closed_av (mean over the 4 plants)", lambda e: e["gap_closed_av"], ".2f"),
                         ("a_v ratio to the best passive setting, mean over the 4 plants",
                          lambda e: e["ratio"]["av_mps2"], ".3f")):  # None where not comparable
        out.append(f"### {title}\n")
        for law in laws:
            roads, speeds, arr = matrix(summary, law, fn)
            out.append(f"**{law}**\n\n| road | " + " | ".join(f"{s:g} km/h" for s in speeds) + " |\n|---|"
                       + "---|" * len(speeds))
            for i, r in enumerate(roads):
                out.append(f"| {r} | " + " | ".join(_fmt(float(v), f) for v in arr[i]) + " |")
            out.append("")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="grid-runs/full", help="output folder (runs.jsonl, summary.json, report)")
    ap.add_argument("--roads", default=",".join(ROADS))
    ap.add_argument("--speeds", default=",".join(f"{s:g}" for s in SPEEDS_KMH))
    ap.add_argument("--plants", default=",".join(PLANTS))
    ap.add_argument("--seeds", default=",".join(map(str, EVAL_SEEDS)))
    ap.add_argument("--laws", default=None, help="causal laws (default: every law the daemon can run)")
    ap.add_argument("--duration", type=float, default=20.0, help="s per run on the random roads (default 20)")
    ap.add_argument("--event-duration", type=float, default=8.0, help="s per run on bump/pothole (default 8)")
    ap.add_argument("--settle", type=float, default=2.0, help="s left out of the metrics (default 2)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--summarise", metavar="DIR", help="only summarise DIR/runs.jsonl")
    ap.add_argument("--from-sweep", nargs="+", metavar="SWEEP_DIR",
                    help="summarise the tables of affosmc sweep runs (table.parquet or table.csv) into --out")
    args = ap.parse_args(argv)
    laws = args.laws.split(",") if args.laws else causal_laws()
    if args.from_sweep:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        rows = sweep_rows([Path(d) for d in args.from_sweep])
        laws = [law for law in laws if any(r["controller"] == law for r in rows)]
    else:
        if args.summarise:
            out = Path(args.summarise)
        else:
            out = Path(args.out)
            run_grid(out, args.roads.split(","), [float(s) for s in args.speeds.split(",")], args.plants.split(","),
                     [int(s) for s in args.seeds.split(",")], laws, args.duration, args.event_duration, args.settle,
                     args.jobs)
        rows = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines() if line.strip()]
    summary = summarise(rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    shown = [*laws, "ideal-semi-active"]
    heat_maps(summary, shown, out / "figures")
    (out / "overview.md").write_text(overview(summary, shown))
    for law in shown:
        (out / f"cells-{law}.md").write_text(cell_table(summary, law))
    print(f"wrote {out / 'summary.json'}, {out / 'overview.md'}, cells-*.md and figures/heatmap-*.png",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
