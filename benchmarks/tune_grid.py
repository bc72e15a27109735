"""Search of a law's gains and command policy on the grid (issue #10, section 4).

Scores each draw with ``policy_grid.evaluate`` on *tuning* seeds, which are disjoint from the
evaluation seeds (1-8). Appends one JSON line per draw to ``--record``. Two searches:

- random (``--n``): log-uniform draws, or log-normal around a point (``--around``), scored by the
  robust J (mean a_v ratio, worst cell, travel / tyre-load violations);
- Optuna (``--optuna STUDY.journal --trials N``): TPE (multivariate, seeded) scored by
  ``policy_grid.targets_j`` (the issue's constraints as penalties: a_v beyond 1, parts > 2 %,
  tyre load > 1.05 x best passive, travel > passive soft's). The study is a journal file: killed
  and started again it continues to N complete trials (trials a killed run left running are
  marked failed); ``--start`` is enqueued as the first trial of a new study.

    python benchmarks/tune_grid.py --family skyhook-scheduled --n 30 --record docs/tuning/grid-skyhook.jsonl
    nice -n 10 python benchmarks/tune_grid.py --family skyhook-modal-ground --optuna /tmp/sg.journal \
        --trials 30 --seeds 101-104 --plants nominal,mismatched,heavy \
        --record docs/tuning/optuna-skyhook-modal-ground.jsonl
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np
import policy_grid as G
from grid_verdict import verdicts

from affosmc.firmware_model.params import DEFAULT_GAINS

# The default's guard terms off (its gains before the guard on the bus speed became the default), and the light
# car's heave drop on the guard's speed and load with them: the guard families below search on the law as it was
# when they were recorded.
GUARD_OFF = {k: v for k, v in DEFAULT_GAINS.items()
             if k.startswith(("guard_", "exc_floor_s", "g_heave_light_")) or k == "bus_speed"}  # exc_floor_s...: its
#                                                                                                speed schedule
# The guard's search space on a speed (the preview estimate or the bus's), shared by its families.
GUARD_SPACE = {
    "guard_step": (0.0, 8.0, False), "guard_class": (0.05, 1.5, True), "guard_class_span": (0.0, 0.5, False),
    "guard_speed_mps": (8.0, 25.0, False), "guard_speed_span_mps": (0.0, 10.0, False),
    "guard_exc_mps2": (0.3, 3.0, True), "guard_span_mps2": (0.0, 3.0, False), "guard_sag_m": (0.03, 0.08, False)}
# family -> (law, fixed gains, searched gains: name -> (low, high, log-scale))
FAMILIES: dict[str, tuple[str, dict[str, float], dict[str, tuple[float, float, bool]]]] = {
    "skyhook-scheduled": ("skyhook", {}, {
        "c_sky_nspm": (1000.0, 12000.0, True), "hold_n": (1.0, 600.0, True),
        "hold_rel": (0.0, 1.0, False), "exc_knee_mps2": (0.05, 2.0, True)}),
    "osmc-scheduled": ("osmc", {}, {
        "h_per_s": (2.0, 40.0, True), "mu": (50.0, 1000.0, True), "delta_mps2": (0.02, 2.0, True),
        "hold_n": (1.0, 600.0, True), "hold_rel": (0.0, 1.0, False), "exc_knee_mps2": (0.05, 2.0, True)}),
    "osmc-predictive": ("osmc", {"policy": 1.0}, {
        "mpc_h_per_s": (3.0, 100.0, True), "mpc_w_acc": (0.03, 3.0, True), "mpc_w_force": (0.001, 1.0, True),
        "mpc_w_switch": (0.001, 3.0, True), "exc_knee_mps2": (0.05, 2.0, True)}),
    "skyhook-predictive": ("skyhook", {"policy": 1.0}, {
        "mpc_h_per_s": (3.0, 100.0, True), "mpc_w_acc": (0.03, 3.0, True), "mpc_w_force": (0.001, 1.0, True),
        "mpc_w_switch": (0.001, 3.0, True), "c_sky_nspm": (1000.0, 12000.0, True),
        "exc_knee_mps2": (0.05, 2.0, True)}),
    "skyhook-modal": ("skyhook", {"modal": 1.0}, {
        "c_sky_nspm": (1000.0, 12000.0, True), "hold_n": (1.0, 600.0, True),
        "exc_knee_mps2": (0.05, 2.0, True), "g_heave": (0.3, 2.0, True), "g_roll": (0.1, 2.0, True),
        "g_pitch": (0.3, 3.0, True)}),
    # The groundhook term (tyre-aware) and an equal-budget Optuna search of every family.
    "skyhook-ground": ("skyhook", {}, {
        "c_sky_nspm": (2000.0, 15000.0, True), "hold_n": (1.0, 300.0, True), "hold_rel": (0.0, 1.0, False),
        "exc_knee_mps2": (0.2, 3.0, True), "g_ground": (0.0, 1.0, False)}),
    "skyhook-modal-ground": ("skyhook", {"modal": 1.0}, {
        "c_sky_nspm": (2000.0, 15000.0, True), "hold_n": (1.0, 300.0, True), "hold_rel": (0.0, 1.0, False),
        "exc_knee_mps2": (0.2, 3.0, True), "g_heave": (0.3, 2.0, True), "g_roll": (0.1, 2.0, True),
        "g_pitch": (0.3, 3.0, True), "g_ground": (0.0, 1.0, False)}),
    "skyhook-loadground": ("skyhook", {}, {
        "c_sky_nspm": (2000.0, 15000.0, True), "hold_n": (1.0, 300.0, True), "hold_rel": (0.0, 1.0, False),
        "exc_knee_mps2": (0.2, 3.0, True), "g_ground": (0.0, 1.0, False), "ground_sag_m": (0.005, 0.1, True)}),
    "skyhook-modal-loadground": ("skyhook", {"modal": 1.0}, {
        "c_sky_nspm": (2000.0, 15000.0, True), "hold_n": (1.0, 300.0, True), "hold_rel": (0.0, 1.0, False),
        "exc_knee_mps2": (0.2, 3.0, True), "g_heave": (0.3, 2.0, True), "g_roll": (0.1, 2.0, True),
        "g_pitch": (0.3, 3.0, True), "g_ground": (0.0, 1.0, False), "ground_sag_m": (0.005, 0.1, True)}),
    "osmc-ground": ("osmc", {}, {
        "h_per_s": (2.0, 40.0, True), "mu": (50.0, 1000.0, True), "delta_mps2": (0.02, 2.0, True),
        "hold_n": (1.0, 300.0, True), "hold_rel": (0.0, 1.0, False), "exc_knee_mps2": (0.05, 3.0, True),
        "g_ground": (0.0, 1.0, False)}),
    "affosmc-ground": ("affosmc", {}, {
        "h_per_s": (2.0, 40.0, True), "mu": (50.0, 1000.0, True), "delta_mps2": (0.02, 2.0, True),
        "hold_n": (1.0, 300.0, True), "hold_rel": (0.0, 1.0, False), "exc_knee_mps2": (0.05, 3.0, True),
        "g_ground": (0.0, 1.0, False), "k_max_kg": (1.0, 300.0, True), "k_min_frac": (0.0, 0.5, False),
        "e_scale_mps2": (0.05, 3.0, True)}),
    # The clipped-optimal law (LQR of the full-vehicle ride model on a_v's weighted accelerations,
    # clipped), tyre deflection estimated from the wheel's equation.
    "clipped-optimal": ("clipped-optimal", {"lqr_tyre_est": 1.0, "lqr_weighting": 1.0}, {
        "lqr_w_tyre": (1e-5, 0.03, True), "lqr_w_travel": (1e-6, 0.01, True), "lqr_w_force": (3e-4, 0.3, True),
        "lqr_c_ref_nspm": (0.0, 2500.0, False), "hold_n": (1.0, 300.0, True), "hold_rel": (0.0, 1.0, False),
        "exc_knee_mps2": (0.2, 3.0, True)}),
    # The default law with the dead zone (exc_floor) and the load/excitation-scheduled
    # road-holding guard (a step floor), the modal and groundhook gains searched near the default's.
    "skyhook-guard": ("skyhook-adaptive", GUARD_OFF, {
        "exc_floor_mps2": (0.0, 1.2, False), "guard_step": (0.0, 8.0, False), "guard_exc_mps2": (0.1, 4.0, True),
        "guard_span_mps2": (0.0, 3.0, False), "guard_sag_m": (0.02, 0.08, False), "g_roll": (0.7, 1.5, False),
        "g_pitch": (0.7, 1.3, False), "g_ground": (0.3, 1.0, False)}),
    # The guard on the preview speed estimate: road class e^2 / v, or speed x excitation.
    "skyhook-preview": ("skyhook-adaptive", {**GUARD_OFF, "preview": 1.0}, GUARD_SPACE),
    # The same guard on the vehicle speed from the bus (IN_SPEED_MPS; the offline loop feeds the scenario's).
    "skyhook-bus-speed": ("skyhook-adaptive", {**GUARD_OFF, "bus_speed": 1.0}, GUARD_SPACE),
    # ... with the guard's load offset (guard_sag0_m: no floor up to that static sag, a car near curb weight)
    "skyhook-bus-speed-sag0": ("skyhook-adaptive", {**GUARD_OFF, "bus_speed": 1.0}, {
        **GUARD_SPACE, "guard_sag_m": (0.01, 0.08, False), "guard_sag0_m": (0.0, 0.02, False)}),
    # The default (the guard on the bus speed) with its dead-zone floor scheduled on the same speed: the floor
    # (exc_floor_mps2) + exc_floor_band_mps2 in a band of speeds (full from exc_floor_speed_mps over
    # exc_floor_band_mps, ramping in and out over exc_floor_speed_span_mps).
    # ... its first form, the band from standstill (exc_floor_speed_mps 0: the floor higher below a speed)
    "skyhook-dead-zone-slow": ("skyhook-adaptive", {"exc_floor_speed_mps": 0.0}, {
        "exc_floor_mps2": (0.3, 1.0, False), "exc_floor_band_mps2": (0.0, 0.8, False),
        "exc_floor_band_mps": (8.0, 20.0, False), "exc_floor_speed_span_mps": (0.0, 8.0, False)}),
    "skyhook-dead-zone-band": ("skyhook-adaptive", {}, {
        "exc_floor_mps2": (0.4, 0.8, False), "exc_floor_band_mps2": (0.0, 0.8, False),
        "exc_floor_speed_mps": (0.0, 14.0, False), "exc_floor_band_mps": (0.0, 12.0, False),
        "exc_floor_speed_span_mps": (0.0, 6.0, False)}),
    # The default's modal gains (heave, roll, pitch of the rebuild) searched again on top of it, guard included.
    "skyhook-default-modal": ("skyhook-adaptive", {}, {
        "g_heave": (1.0, 2.0, False), "g_roll": (0.7, 1.5, False), "g_pitch": (0.6, 1.4, False)}),
    # The default with its modal heave gain lowered on a light car (the guard's load factor near 0) at speed.
    "skyhook-heave-light": ("skyhook-adaptive", {}, {
        "g_heave_light_drop": (0.0, 0.8, False), "g_heave_light_speed_mps": (0.0, 14.0, False),
        "g_heave_light_span_mps": (0.0, 8.0, False)}),
    # The default's guard with its speed ramp searched again (a floor for the loaded car on road D at 60 km/h).
    "skyhook-guard-speed": ("skyhook-adaptive", {}, {
        "guard_speed_mps": (8.0, 25.0, False), "guard_speed_span_mps": (0.0, 10.0, False)}),
    # ... with its excitation ramp (a floor at 60 km/h on road D but not on road C)
    "skyhook-guard-speed-exc": ("skyhook-adaptive", {}, {
        "guard_speed_mps": (11.0, 18.0, False), "guard_speed_span_mps": (0.0, 10.0, False),
        "guard_exc_mps2": (0.3, 2.0, True), "guard_span_mps2": (0.0, 3.0, False)}),
    # The default with a second floor for the heaviest load only (its own sag threshold above the 1800 kg car's),
    # on a band of the speed and a band of the road class e^2 / v (a floor on road D at 60 km/h, not on C or E).
    "skyhook-guard-heavy": ("skyhook-adaptive", {}, {
        "guard_heavy_step": (0.0, 8.0, False), "guard_heavy_sag_m": (0.031, 0.042, False),
        "guard_heavy_speed_mps": (11.0, 20.0, False), "guard_heavy_band_mps": (0.5, 8.0, False),
        "guard_heavy_class": (0.02, 0.2, False), "guard_heavy_class_band": (0.02, 0.4, False)}),
    # The default with the light car's gate on a slow road-class estimate (the law asks nothing on road C, where
    # the light car rides as well on soft).
    "skyhook-class-gate": ("skyhook-adaptive", {}, {
        "exc_class_gate": (0.02, 0.1, False), "exc_class_gate_span": (0.0, 0.05, False),
        "exc_class_gate_s": (2.0, 20.0, True)}),
    # the same with a closed gate commanding passive soft's step (exc_class_gate_soft 1; 2: also closed before the
    # slow estimate starts; docs/tuning/class-gate.md)
    "skyhook-class-gate-soft": ("skyhook-adaptive", {"exc_class_gate_soft": 1.0}, {
        "exc_class_gate": (0.02, 0.1, False), "exc_class_gate_span": (0.0, 0.05, False),
        "exc_class_gate_s": (2.0, 20.0, True)}),
    # the first study's best sat at the travel weight's upper limit: the same with wider weight ranges
    "clipped-optimal-wide": ("clipped-optimal", {"lqr_tyre_est": 1.0, "lqr_weighting": 1.0}, {
        "lqr_w_tyre": (1e-4, 0.3, True), "lqr_w_travel": (1e-4, 0.3, True), "lqr_w_force": (1e-3, 0.3, True),
        "lqr_c_ref_nspm": (0.0, 4000.0, False), "hold_n": (1.0, 300.0, True), "hold_rel": (0.0, 1.0, False),
        "exc_knee_mps2": (0.5, 4.0, True)}),
    # the default with a law asking no force commanding step 0, passive soft's, instead of the step of least force
    # at the piston speed (idle_soft 1: in the dead zone; 2: also as the hold's target where the law cannot help;
    # 3: at once in both cases; the draws are the four values)
    "skyhook-idle-soft": ("skyhook-adaptive", {}, {}),  # nothing to draw: the values 0-3 as --start draws
    # the default with the rear axle's preview (docs/tuning/rear-preview.md), searched by --start draws: the planner's
    # whole-number terms (rear_preview_plan, rear_preview_cmd) come with them, so the empty draw is the default
    "skyhook-rear-preview": ("skyhook-adaptive", {}, {
        "rear_preview_lead_s": (0.0, 0.04, False), "rear_preview_switch_n": (10.0, 300.0, True),
        "rear_preview_exc_mps2": (0.0, 2.5, False)}),
    # that (idle_soft 2) with the travel guard: a step floor while the stroke moves out into its own tail (idle_soft 0
    # and the class gate were searched as --start draws)
    "skyhook-travel-guard": ("skyhook-adaptive", {"idle_soft": 2.0}, {
        "travel_guard_k": (1.5, 4.0, False), "travel_guard_step": (1.0, 8.0, False),
        "travel_guard_lead_s": (0.0, 0.04, False), "travel_guard_min_m": (0.0, 0.01, False),
        "travel_guard_exc_mps2": (0.0, 2.0, False)}),
}
FRACTIONS = {"k_min_frac": ("k_min_kg", "k_max_kg")}  # searched name -> (gain, the gain it is a fraction of)


def to_gains(fixed: dict[str, float], searched: dict[str, float]) -> dict[str, float]:
    gains = {**fixed, **{k: v for k, v in searched.items() if k not in FRACTIONS}}
    for name, (gain, of) in FRACTIONS.items():
        if name in searched:
            gains[gain] = float(f"{searched[name] * gains[of]:.4g}")
    return gains


def record_row(family: str, law: str, gains: dict[str, float], s: dict[str, Any], seeds: list[int],
               duration: float) -> dict[str, Any]:
    return {"family": family, "law": law, "gains": gains, "J": s["J"], "J_targets": s["J_targets"],
            "mean_av": s["mean_av"], "worst_av": s["worst_av"], "penalties": s["penalties"],
            "seeds": seeds, "duration_s": duration,
            "cells": [{k: c[k] for k in ("road", "speed", "plant", "av", "av_sd", "heave", "roll", "pitch", "wk",
                                         "gap_av", "gap_bound", "travel", "tyre")} for c in s["cells"]]}


def run_optuna(args: argparse.Namespace, law: str, fixed: dict[str, float],
               space: dict[str, tuple[float, float, bool]], grid: list[tuple[str, float, str]], seeds: list[int],
               pool: Any, rec: Any) -> tuple[float, dict[str, float]]:
    import optuna  # a tool dependency ([sweep] extra); the random search runs without it
    from optuna.trial import TrialState

    from affosmc.tools.tune.command import open_storage  # the journal under the tuner's lock

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(Path(args.optuna))
    sampler = optuna.samplers.TPESampler(seed=args.seed, multivariate=True, n_startup_trials=args.startup)
    study = optuna.create_study(study_name=args.family, storage=storage, load_if_exists=True, sampler=sampler)
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        storage.set_trial_state_values(t._trial_id, TrialState.FAIL)  # left running by a killed run
    if args.warm and not study.trials:  # earlier draws of this family, scored by this study's objective
        dists: dict[str, optuna.distributions.BaseDistribution] = {
            name: optuna.distributions.FloatDistribution(lo, hi, log=log) for name, (lo, hi, log) in space.items()}
        for line in Path(args.warm).read_text().splitlines():
            row = json.loads(line)
            params = {k: v for k, v in row["gains"].items() if k in space}
            if row["family"] != args.family or len(params) != len(space) or row["seeds"] != seeds:
                continue
            study.add_trial(optuna.trial.create_trial(params=params, distributions=dists,
                                                      value=objective(args, row["cells"], row["J_targets"])))
    if args.start and not study.trials:
        starts = json.loads(args.start)
        for point in starts if isinstance(starts, list) else [starts]:
            study.enqueue_trial({k: v for k, v in point.items() if k in space})
    while len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))) < args.trials:
        trial = study.ask()
        searched = {name: float(f"{trial.suggest_float(name, lo, hi, log=log):.4g}")
                    for name, (lo, hi, log) in space.items()}
        gains = to_gains(fixed, searched)
        t0 = time.perf_counter()
        s = G.evaluate(law, gains, grid, seeds, args.duration, pool)
        jt = objective(args, s["cells"], s["J_targets"])
        study.tell(trial, jt)
        row = record_row(args.family, law, gains, s, seeds, args.duration)
        row["trial"] = trial.number
        if args.margin or args.miss_weight:
            row["J_margin"] = jt
        rec.write(json.dumps(row) + "\n")
        rec.flush()
        print(f"{trial.number:3d} Jt={jt:.4f} mean={s['mean_av']:.4f} worst={s['worst_av']:.4f} "
              f"({time.perf_counter() - t0:.0f} s) {json.dumps(gains)}", flush=True)
    best = study.best_trial
    return float(best.value if best.value is not None else math.inf), to_gains(fixed, dict(best.params))


def objective(args: argparse.Namespace, per_cell: list[dict[str, Any]], j_targets: float) -> float:
    """The Optuna study's score: targets_j (with --margin), + --miss-weight x the cells missing a target."""
    jt = G.targets_j(per_cell, args.margin) if args.margin else j_targets
    return jt + args.miss_weight * cells_missing(per_cell) if args.miss_weight else jt


def cells_missing(per_cell: list[dict[str, Any]]) -> int:
    """(cell, target) pairs missing a_v (within the seed spread), parts, travel or tyre (grid_verdict)."""
    return sum(1 for c in per_cell for k, ok in verdicts(c).items() if k != "gap" and ok is False)


def draw(space: dict[str, tuple[float, float, bool]], rng: np.random.Generator) -> dict[str, float]:
    out: dict[str, float] = {}
    for name, (lo, hi, log) in space.items():
        val = math.exp(rng.uniform(math.log(lo), math.log(hi))) if log else rng.uniform(lo, hi)
        out[name] = float(f"{val:.4g}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--family", choices=FAMILIES, required=True)
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0, help="search seed")
    ap.add_argument("--seeds", default="101,102", help="tuning road/sensor seeds (never 1-8)")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--record", required=True)
    ap.add_argument("--start", default=None,
                    help="JSON gains evaluated first (e.g. the defaults), or a JSON list of them (in order)")
    ap.add_argument("--around", default=None,
                    help="JSON gains: draw log-normally around these (local refinement) instead of the ranges")
    ap.add_argument("--spread", type=float, default=0.3, help="sigma of ln(gain) for --around")
    ap.add_argument("--optuna", metavar="JOURNAL", help="Optuna TPE on this journal file instead of random draws")
    ap.add_argument("--trials", type=int, default=30, help="--optuna: complete trials the study should have")
    ap.add_argument("--startup", type=int, default=8, help="--optuna: random trials before TPE")
    ap.add_argument("--plants", default=",".join(G.TUNING_PLANTS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--margin", type=float, default=0.0,
                    help="--optuna: score by targets_j with the part/tyre limits tightened by this much")
    ap.add_argument("--warm", metavar="RECORD",
                    help="--optuna, new study: add this record's draws of the family (same seeds) as trials first")
    ap.add_argument("--miss-weight", type=float, default=0.0,
                    help="--optuna: + this x the number of (cell, target) misses by grid_verdict's rules")
    args = ap.parse_args(argv)
    seeds = G.parse_seeds(args.seeds)
    if set(seeds) & set(range(1, 9)):
        raise SystemExit("tuning seeds must be disjoint from the evaluation seeds 1-8")
    law, fixed, space = FAMILIES[args.family]
    rng = np.random.default_rng(args.seed)
    grid = G.cells(G.ROADS, G.SPEEDS, args.plants.split(","))
    best: tuple[float, dict[str, float]] = (math.inf, {})
    with Pool(args.workers) as pool, Path(args.record).open("a") as rec:
        if args.optuna:
            best = run_optuna(args, law, fixed, space, grid, seeds, pool, rec)
            print(f"best Jt={best[0]:.4f} {json.dumps(best[1])}")
            return 0
        starts = json.loads(args.start) if args.start else []
        draws = starts if isinstance(starts, list) else [starts]
        if args.around:
            centre = json.loads(args.around)
            draws += [{k: float(f"{v * math.exp(rng.normal(0.0, args.spread)):.4g}") if k in space else v
                       for k, v in centre.items()} for _ in range(args.n)]
        else:
            draws += [draw(space, rng) for _ in range(args.n)]
        for i, searched in enumerate(draws):
            gains = to_gains(fixed, searched)
            t0 = time.perf_counter()
            s = G.evaluate(law, gains, grid, seeds, args.duration, pool)
            row = record_row(args.family, law, gains, s, seeds, args.duration)
            rec.write(json.dumps(row) + "\n")
            rec.flush()
            if s["J"] < best[0]:
                best = (s["J"], gains)
            print(f"{i:3d} J={s['J']:.4f} mean={s['mean_av']:.4f} worst={s['worst_av']:.4f} "
                  f"pen={s['penalties']:.3f} ({time.perf_counter() - t0:.0f} s) {json.dumps(gains)}", flush=True)
    print(f"best J={best[0]:.4f} {json.dumps(best[1])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
