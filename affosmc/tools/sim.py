"""``affosmc sim``: the offline ride simulator.

Plant and firmware run in lockstep, as fast as the machine allows, with the
timing of the bench: the controller steps once per sensor sample set, a
stepper command leaves every ``COMMAND_EVERY`` sample sets and takes effect
at the next tick (``emulator.hil``); the loop itself is ``emulator.closed_loop``. The controller
always keeps its nominal parameters; the scenario options change only the plant.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Collection, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from affosmc.base.config import ConfigError, Section
from affosmc.base.exits import EX_CONFIG, EX_USAGE
from affosmc.base.gains import load_gains_file
from affosmc.base.laws import CONTROLLERS, IDEAL_SEMI_ACTIVE, PASSIVE, REFERENCE, make_params
from affosmc.base.vehicle import controller_nominal
from affosmc.emulator import plant as P
from affosmc.emulator.closed_loop import closed_loop
from affosmc.emulator.hil import SENSOR_PERIOD_S, START_STEP
from affosmc.emulator.road import KINDS, scenario_road
from affosmc.emulator.scenario import SEED_MAX, Scenario
from affosmc.emulator.sensors import build_sensor_params, make_sensor_errors
from affosmc.emulator.settings import SCENARIO as EMULATOR_SCENARIO
from affosmc.emulator.stepper import build_stepper_params, make_stepper_state
from affosmc.emulator.trace import N_T, RunTrace, make_trace
from affosmc.tools.figures import FIG_CONTROLLERS, FORMATS, output_dir, write_plots
from affosmc.tools.metrics import fill_gap_closed, format_table, trace_metrics


@dataclass
class PreparedRun:
    """The arrays of one closed-loop run, ready for ``closed_loop`` (or ``closed_loop_batch``)."""

    n_samples: int
    ctrl: np.ndarray
    x: np.ndarray
    p: np.ndarray
    road: np.ndarray
    stepper_params: np.ndarray
    stepper_state: np.ndarray
    sensor_params: np.ndarray
    errors: np.ndarray


def prepare_run(controller: str, speed_kmh: float, scenario: Scenario, vehicle: Mapping[str, Any],
                memo: dict[Any, np.ndarray] | None = None) -> PreparedRun:
    """Parameters, road, sensor errors and initial states of one run (the sweep prepares runs here too).

    ``memo``: a dict the caller keeps over runs of one vehicle; the parameter arrays of a law and of
    a plant, and the road and the sensor errors of a seed, are built once there (the same numbers as
    building them anew). The road and the errors are shared read-only; every run gets its own copy of
    the parameter arrays.
    """
    vehicle = dict(vehicle)
    memo = {} if memo is None else memo
    ctrl_key = ("ctrl", controller, tuple(sorted(scenario.gains.items())))
    if ctrl_key not in memo:
        memo[ctrl_key] = make_params(controller, controller_nominal(vehicle), scenario.gains)
    ideal = controller == IDEAL_SEMI_ACTIVE
    plant_key = ("plant", repr((scenario.load_kg, scenario.damper_deviation, scenario.friction_n)), ideal)
    if plant_key not in memo:
        p = P.build_plant_params(vehicle, load_kg=scenario.load_kg, damper_deviation=scenario.damper_deviation,
                                 friction_n=scenario.friction_n)
        if ideal:
            p[P.P_SEMI_IDEAL] = P.SEMI_IDEAL_ALL  # the plant's dampers become ideal continuous ones
        memo[plant_key] = p
    if ("sensors",) not in memo:
        memo[("sensors",)] = build_sensor_params(vehicle)
        memo[("steppers",)] = build_stepper_params(vehicle)
    ctrl, p = memo[ctrl_key].copy(), memo[plant_key].copy()
    sensor_params, stepper_params = memo[("sensors",)].copy(), memo[("steppers",)].copy()
    speed_mps = speed_kmh / 3.6
    wheelbase = float(vehicle["geometry"]["wheelbase_m"])
    n = round(scenario.duration_s / SENSOR_PERIOD_S)
    road_key = ("road", scenario.road, speed_mps, scenario.duration_s, scenario.seed, wheelbase, scenario.settle_s)
    if road_key not in memo:
        memo[road_key] = scenario_road(scenario.road, speed_mps, scenario.duration_s, scenario.seed, wheelbase,
                                       scenario.settle_s)
    errors_key = ("errors", scenario.seed, n, sensor_params.tobytes())
    if errors_key not in memo:
        memo[errors_key] = make_sensor_errors(scenario.seed, n, sensor_params)
    road, errors = memo[road_key], memo[errors_key]
    stepper_state = make_stepper_state(0.0, START_STEP)
    x = P.make_state(START_STEP)
    return PreparedRun(n, ctrl, x, p, road, stepper_params, stepper_state, sensor_params, errors)


def finish_run(run: PreparedRun, trace: np.ndarray, controller: str, speed_kmh: float,
               scenario: Scenario) -> tuple[dict[str, Any], RunTrace]:
    """The metrics row and the RunTrace of a run's recorded trace."""
    rec = make_trace(trace, run.p, controller, speed_kmh, scenario.road)
    return trace_metrics(rec, settle_s=scenario.settle_s, recorded=trace), rec


def simulate(controller: str, speed_kmh: float, scenario: Scenario,
             vehicle: Mapping[str, Any] | None = None,
             memo: dict[Any, np.ndarray] | None = None) -> tuple[dict[str, Any], RunTrace]:
    """One run: the metrics row and the recorded trace (``memo`` as for ``prepare_run``)."""
    run = prepare_run(controller, speed_kmh, scenario, vehicle if vehicle is not None else P.load_vehicle(), memo)
    trace = np.empty((run.n_samples, N_T))  # closed_loop writes every column of every row
    closed_loop(run.n_samples, run.ctrl, run.x, run.p, run.road, run.stepper_params, run.stepper_state,
                run.sensor_params, run.errors, trace)
    return finish_run(run, trace, controller, speed_kmh, scenario)


def run_study(controllers: Sequence[str], scenario: Scenario, vehicle: Mapping[str, Any] | None = None,
              keep_traces: bool | Collection[str] = False) -> tuple[list[dict[str, Any]], list[RunTrace]]:
    """Rows for ``controllers`` at every speed, with gap_closed against passive and active-skyhook.

    The passive and active-skyhook references are simulated too when not asked for, so
    that gap_closed is always defined; only the asked-for rows are returned. ``keep_traces``: the
    traces of every asked-for law (True) or of these laws only (the figures' runs: a trace is
    0.124 MB per simulated second).
    """
    vehicle = dict(vehicle) if vehicle is not None else P.load_vehicle()
    wanted = list(dict.fromkeys(controllers))
    everything = list(dict.fromkeys([*wanted, *PASSIVE, REFERENCE]))
    rows: list[dict[str, Any]] = []
    traces: list[RunTrace] = []
    plain = replace(scenario, gains={})
    memo: dict[Any, np.ndarray] = {}  # the road and the sensor errors of a speed, built once for all laws
    for speed in scenario.speeds_kmh:
        for name in everything:
            # The asked-for laws get the scenario's gains; a reference run only for gap_closed keeps its own.
            row, run = simulate(name, speed, scenario if name in wanted else plain, vehicle, memo)
            rows.append(row)
            if name in wanted and (keep_traces is True or (keep_traces and name in keep_traces)):
                traces.append(run)
    fill_gap_closed(rows)
    return [r for r in rows if r["controller"] in wanted], traces


ROADS = tuple(k for k in KINDS if k != "flat")
MIN_DURATION_S = 2 * Scenario.settle_s  # s: the metrics leave out the settle time at the start
# s: the longest run, bounded by memory (the emulator's own limit, 86400 s, would take ~50 GB here).
# Measured peak resident memory of `affosmc sim` at two speeds (10 and 200 km/h, road E, every law):
# 0.25 GB + 0.54 MB per simulated second (a run's trace, 31 columns at 500 Hz = 0.124 MB/s, the
# sensor errors, the roads of the speeds, the metrics' temporaries): 2.2 GB at 3600 s, the sweep
# grid's longest run too (tools.sweep.grid). `affosmc bench` (one law, 20 km/h, 10 and 60 s runs):
# 0.23 GB + 1.0 MB per second of a run (the log's frames read back), 3.8 GB at 3600 s.
MAX_DURATION_S = 3600.0
SIM_MEMORY_GB = (0.25, 0.54e-3)  # GB, and GB per simulated second: the peak of a sim run, as measured above
TRACE_BYTES_PER_S = N_T * 8 / SENSOR_PERIOD_S  # a recorded trace: 124 kB per simulated second
PLOT_TRACES_MAX_BYTES = 2e9  # the traces --plot keeps for its figures, at most (beside the peak above)


def _limits(key: str) -> tuple[float, float]:
    """The emulator's range for scenario ``key``: what the bench's emulator would accept."""
    spec = EMULATOR_SCENARIO.fields[key]
    assert not isinstance(spec, Section) and spec.minimum is not None and spec.maximum is not None
    return float(spec.minimum), float(spec.maximum)


def _speeds(text: str) -> tuple[float, ...]:
    parts = [s.strip() for s in text.split(",")]
    try:
        speeds = tuple(float(s) for s in parts)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"speeds must be numbers in km/h, comma-separated, got {text!r}") from exc
    lo, hi = _limits("speed_kmh")
    if not all(math.isfinite(s) and lo <= s <= hi for s in speeds):
        raise argparse.ArgumentTypeError(f"speeds must be {lo:g}..{hi:g} km/h, got {text!r}")
    return speeds


def _ranged(key: str, unit: str) -> Any:
    """An argparse type: a finite number within the emulator's range for scenario ``key``."""
    lo, hi = _limits(key)

    def parse(text: str) -> float:
        value = _finite(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be {lo:g}..{hi:g}{unit}, got {text}")
        return value
    return parse


def speed_arg(text: str) -> float:
    """An argparse type: one vehicle speed in the emulator's range (km/h)."""
    speeds = _speeds(text)
    if len(speeds) != 1:
        raise argparse.ArgumentTypeError(f"expected one speed in km/h, got {text!r}")
    return speeds[0]


def road_arg(text: str) -> str:
    """An argparse type: a road name in any case: ``d`` -> ``D``, ``Bump`` -> ``bump``."""
    for kind in ROADS:
        if text.strip().lower() == kind.lower():
            return kind
    raise argparse.ArgumentTypeError(f"unknown road {text!r}; one of {', '.join(ROADS)}")


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def _memory_at_max(memory_gb: tuple[float, float]) -> str:
    peak_gb = memory_gb[0] + memory_gb[1] * MAX_DURATION_S
    return f"memory grows with the run, about {peak_gb:.1f} GB at {MAX_DURATION_S:g} s"


def duration_arg(memory_gb: tuple[float, float] = SIM_MEMORY_GB) -> Any:
    """An argparse type: a run's length (s), more than twice the settle time, at most ``MAX_DURATION_S``
    (``memory_gb``: the command's peak memory, GB and GB per second of a run, for the message)."""

    def parse(text: str) -> float:
        value = _finite(text)
        if value <= MIN_DURATION_S:
            raise argparse.ArgumentTypeError(f"must be > {MIN_DURATION_S:g} s (twice the {Scenario.settle_s:g} s "
                                             f"settle time), got {text}")
        if value > MAX_DURATION_S:
            raise argparse.ArgumentTypeError(f"must be at most {MAX_DURATION_S:g} s ({_memory_at_max(memory_gb)}), "
                                             f"got {text}")
        return value
    return parse


def seed_arg(text: str) -> int:
    """An argparse type: a seed of the road phases and the sensor noise, numpy's range 0..SEED_MAX."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"must be 0..{SEED_MAX}, got {value}")
    return value


def _controllers(text: str) -> list[str]:
    if text == "all":
        return list(CONTROLLERS)
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [n for n in names if n not in CONTROLLERS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown controller {', '.join(bad) or text!r}; one of "
                                         f"{', '.join(CONTROLLERS)} or all")
    return names


def add_scenario_arguments(parser: argparse.ArgumentParser, defaults: Scenario,
                           memory_gb: tuple[float, float] = SIM_MEMORY_GB) -> None:
    """Options shared by ``sim`` and ``bench`` (``memory_gb``: the command's, as for ``duration_arg``)."""
    parser.add_argument("--controller", type=_controllers, default=list(CONTROLLERS), metavar="NAME[,NAME...]|all",
                        help=f"one of {', '.join(CONTROLLERS)} ({REFERENCE}: offline-only ideal actuator, "
                             "the bound), comma-separated names, or all (default: all)")
    parser.add_argument("--speed", type=_speeds, default=defaults.speeds_kmh, metavar="KMH[,KMH...]",
                        help="vehicle speed(s), km/h (default: 10,20 as in the paper)")
    parser.add_argument("--road", type=road_arg, default=defaults.road, metavar="A..E|bump|pothole",
                        help=f"ISO 8608 class A..E, bump or pothole, any case (default: {defaults.road})")
    parser.add_argument("--duration", type=duration_arg(memory_gb), default=defaults.duration_s, metavar="S",
                        help=f"simulated seconds per run, more than {MIN_DURATION_S:g} and at most "
                             f"{MAX_DURATION_S:g} ({_memory_at_max(memory_gb)}; default: {defaults.duration_s:g})")
    parser.add_argument("--seed", type=seed_arg, default=defaults.seed, metavar="N",
                        help=f"road and sensor noise seed, 0..2^32-1 (default: {defaults.seed})")
    parser.add_argument("--load-kg", type=_ranged("load_kg", " kg"), default=defaults.load_kg, metavar="KG",
                        help=f"plant's total mass (default: {defaults.load_kg:g}, curb 1410)")
    parser.add_argument("--damper-deviation", type=_ranged("damper_deviation", ""), default=defaults.damper_deviation,
                        metavar="FRACTION",
                        help="plant dampers' force factor minus one, e.g. -0.1 = 10 %% weak "
                             f"(default: {defaults.damper_deviation:g})")
    parser.add_argument("--friction-n", type=_ranged("friction_n", " N"), default=defaults.friction_n, metavar="N",
                        help=f"plant's dry friction per damper (default: {defaults.friction_n:g})")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--wide", action="store_true", help="every column in the table (default: fits 100 columns)")
    parser.add_argument("--plot", metavar="DIR", type=output_dir,
                        help="write Fig. 9-12 style figures into DIR (checked before the runs); the drawn "
                             f"runs' traces are kept, {TRACE_BYTES_PER_S / 1e6:.3f} MB per simulated second "
                             f"each, at most {PLOT_TRACES_MAX_BYTES / 1e9:g} GB in all")
    parser.add_argument("--plot-controllers", type=_controllers, default=list(FIG_CONTROLLERS),
                        metavar="NAME[,NAME...]|all",
                        help=f"the runs drawn in Fig. 9/11 (default: the paper's {', '.join(FIG_CONTROLLERS)})")
    parser.add_argument("--plot-format", choices=FORMATS, default="png", help="figure file format (default: png)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser, Scenario())
    parser.add_argument("--gains", metavar="FILE",
                        help="gains file (as affosmc tune writes it) for the asked-for controllers; the "
                             "passive and active-skyhook references keep their own")


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario of parsed options (their types have checked every value)."""
    return Scenario(road=args.road, speeds_kmh=args.speed, duration_s=args.duration, seed=args.seed,
                    load_kg=args.load_kg, damper_deviation=args.damper_deviation, friction_n=args.friction_n)


def drawn_controllers(controllers: Sequence[str], plot_controllers: Sequence[str]) -> list[str]:
    """The runs ``--plot`` draws: ``--plot-controllers`` among the runs, every run when none of them is."""
    return [c for c in controllers if c in plot_controllers] or list(controllers)


def plot_traces_problem(drawn: Sequence[str], scenario: Scenario) -> str | None:
    """Why the traces ``--plot`` keeps for the runs of ``drawn`` at every speed are too much memory, or None."""
    runs = len(drawn) * len(scenario.speeds_kmh)
    kept = runs * TRACE_BYTES_PER_S * scenario.duration_s
    if kept <= PLOT_TRACES_MAX_BYTES:
        return None
    return (f"{runs} drawn runs ({len(drawn)} laws x {len(scenario.speeds_kmh)} speeds) of {scenario.duration_s:g} s "
            f"keep {kept / 1e9:.1f} GB of traces ({TRACE_BYTES_PER_S / 1e6:.3f} MB per simulated second each), "
            f"at most {PLOT_TRACES_MAX_BYTES / 1e9:g} GB: draw fewer (--plot-controllers, --speed) or shorten "
            "--duration")


def run(args: argparse.Namespace) -> int:
    scenario = scenario_from_args(args)
    drawn: list[str] = []
    if args.plot:
        unrun = [c for c in args.plot_controllers if c not in args.controller]
        if unrun:
            print(f"affosmc sim: --plot-controllers {','.join(unrun)}: not among the --controller runs, not drawn",
                  file=sys.stderr)
        drawn = drawn_controllers(args.controller, args.plot_controllers)
        problem = plot_traces_problem(drawn, scenario)
        if problem:
            print(f"affosmc sim: error: argument --plot: {problem}", file=sys.stderr)
            return EX_USAGE
    vehicle = P.load_vehicle()
    lo, hi = P.total_mass_range_kg(vehicle)
    if not lo <= scenario.load_kg <= hi:  # the option's type knows any car's range; this is the vehicle file's
        print(f"affosmc sim: error: argument --load-kg: must be {lo:g}..{hi:g} kg (the vehicle file's curb mass .. "
              f"load.max_total_mass_kg), got {scenario.load_kg:g}", file=sys.stderr)
        return EX_USAGE
    if getattr(args, "gains", None):
        try:
            scenario.gains = load_gains_file(args.gains, "--gains")
        except ConfigError as exc:
            print(f"affosmc sim: config error: {exc.path}: {exc.problem}", file=sys.stderr)
            return EX_CONFIG
    rows, traces = run_study(args.controller, scenario, vehicle, keep_traces=drawn)
    if args.json:
        print(json.dumps({"scenario": asdict(scenario), "results": rows}, indent=2))
    else:
        print(f"road {scenario.road}, load {scenario.load_kg:g} kg, dampers {scenario.damper_deviation:+.0%}, "
              f"friction {scenario.friction_n:g} N, {scenario.duration_s:g} s per run, seed {scenario.seed}")
        print(format_table(rows, wide=args.wide))
    if args.plot:
        for path in write_plots(traces, args.plot, args.plot_controllers, args.plot_format, scenario.settle_s):
            print(f"wrote {path}", file=sys.stderr)
    return 0
