"""The recorded trace of one run: its columns, the ``RunTrace`` record, the trace file.

The offline simulator (``closed_loop``) and the real-time emulator (``process``) record one row
of ``N_T`` columns per sample set; ``make_trace`` wraps such an array as a ``RunTrace``, the
record the metrics and the figures read. The emulator's trace file (.npz with a JSON summary)
is written by ``save_trace`` and read back by ``load_trace``.
"""

from __future__ import annotations

import json
import pathlib
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affosmc.base.laws import HAS_REFERENCE
from affosmc.emulator import plant as P
from affosmc.emulator.hil import SENSOR_PERIOD_S

FloatArray = NDArray[np.float64]
ArrayLikeF = Any  # anything np.asarray(dtype=float) accepts

# Columns of the recorded trace, one row per sample set.
T_HEAVE, T_ROLL, T_PITCH = 0, 1, 2
T_ACC = 3  # 4 body accelerations above the dampers (truth)
T_REF = 7  # 4 reference-model accelerations
T_ERR = 11  # 4 tracking errors
T_TRAVEL = 15  # 4 damper strokes from the static ride height at this load
T_TYRE = 19  # 4 dynamic tyre forces
T_STEP = 23  # 4 actual stepper positions
T_CMD = 27  # 4 commanded steps
N_T = 31


@dataclass
class RunTrace:
    """Time series of one run, sampled uniformly; corner order FL, FR, RL, RR (CONVENTIONS.md).

    Produced by the simulator, the emulator's trace file and the log report; consumed by the
    metrics (``trace_metrics``) and the figures.
    """

    t_s: FloatArray                      # (n,) sample times, uniform
    heave_mps2: FloatArray               # (n,) body heave acceleration at the CoG
    roll_radps2: FloatArray              # (n,) body roll angular acceleration
    pitch_radps2: FloatArray             # (n,) body pitch angular acceleration
    corner_accel_mps2: FloatArray        # (n, 4) body vertical acceleration above each damper
    ref_accel_mps2: FloatArray | None    # (n, 4) reference-model acceleration per corner, or None
    travel_m: FloatArray                 # (n, 4) suspension travel from static ride height
    tyre_force_n: FloatArray             # (n, 4) dynamic tyre force (deviation from static load)
    static_load_n: FloatArray            # (4,) static tyre load per corner
    step: FloatArray                     # (n, 4) stepper position (steps) per corner
    error_mps2: FloatArray | None        # (n, 4) model-following tracking error e, or None
    controller: str = ""
    speed_kmh: float = 0.0
    road: str = ""
    # (2, 4) travel from the static position to the jounce bumper (row 0, compression) and the
    # rebound stop (row 1, extension), m; None when unknown (a log without the plant's truth).
    bump_room_m: FloatArray | None = None

    @property
    def fs_hz(self) -> float:
        """Sample rate from ``t_s`` (median sample interval)."""
        return sample_rate(self.t_s)


def sample_rate(t_s: ArrayLikeF) -> float:
    """Sample rate of a uniformly sampled time vector; raises ValueError if it is not uniform."""
    t = np.asarray(t_s, dtype=np.float64)
    if t.size < 2:
        raise ValueError("need at least two samples to infer the sample rate")
    dt = np.diff(t)
    med = float(np.median(dt))
    if med <= 0.0 or float(np.max(np.abs(dt - med))) > 1e-3 * med + 1e-12:
        raise ValueError("t_s is not uniformly sampled")
    return 1.0 / med


def make_trace(trace: np.ndarray, p: np.ndarray, controller: str, speed_kmh: float, road: str) -> RunTrace:
    """Wrap a recorded trace array (``n`` x ``N_T``) of plant parameters ``p`` as a RunTrace."""
    n = trace.shape[0]
    has_ref = controller in HAS_REFERENCE

    def columns(first: int, count: int = 1) -> FloatArray:
        # Views into the trace array: the simulator's metrics read the array itself in one compiled pass
        # (``trace_metrics(..., recorded=trace)``); numpy on these strided views gives the same numbers.
        return trace[:, first] if count == 1 else trace[:, first:first + count]

    return RunTrace(
        t_s=np.asarray(np.arange(n) * SENSOR_PERIOD_S, dtype=np.float64),
        heave_mps2=columns(T_HEAVE),
        roll_radps2=columns(T_ROLL),
        pitch_radps2=columns(T_PITCH),
        corner_accel_mps2=columns(T_ACC, 4),
        ref_accel_mps2=columns(T_REF, 4) if has_ref else None,
        travel_m=columns(T_TRAVEL, 4),
        tyre_force_n=columns(T_TYRE, 4),
        static_load_n=p[P.P_FT_STATIC:P.P_FT_STATIC + 4].copy(),
        step=columns(T_STEP, 4),
        error_mps2=columns(T_ERR, 4) if has_ref else None,
        controller=controller,
        speed_kmh=speed_kmh,
        road=road,
        bump_room_m=P.bump_room(p),
    )


def save_trace(path: str | pathlib.Path, trace: np.ndarray, p: np.ndarray, meta: dict[str, Any]) -> pathlib.Path:
    """Write a trace array (.npz, sample sets ``SENSOR_PERIOD_S`` apart) and its JSON ``meta`` beside it.

    ``meta`` must hold ``scenario`` with ``speed_kmh`` and ``road`` (``load_trace`` reads them);
    returns the .npz path (``.npz`` appended when ``path`` has another suffix).
    """
    out, summary = trace_paths(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(meta, indent=2)
    np.savez(out, t_s=np.arange(trace.shape[0]) * SENSOR_PERIOD_S, trace=trace,
             static_load_n=p[P.P_FT_STATIC:P.P_FT_STATIC + 4].copy(), bump_room_m=P.bump_room(p),
             summary_json=np.array(text))
    summary.write_text(text + "\n")
    return out


def trace_paths(path: str | pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    """The .npz and the .json summary ``save_trace`` writes for ``path``."""
    out = pathlib.Path(path)
    if out.suffix != ".npz":
        out = out.with_name(out.name + ".npz")
    return out, out.with_suffix(".json")


def load_trace(path: str | pathlib.Path, controller: str = "bench") -> tuple[RunTrace, dict[str, Any]]:
    """A trace file as a ``RunTrace`` (no reference/error columns) and its summary."""
    with np.load(path) as data:
        trace = data["trace"]
        t_s = data["t_s"]
        static = data["static_load_n"]
        bump_room = data["bump_room_m"] if "bump_room_m" in data.files else None
        summary = json.loads(str(data["summary_json"]))
    sc = summary["scenario"]
    run = RunTrace(t_s=t_s, heave_mps2=trace[:, T_HEAVE], roll_radps2=trace[:, T_ROLL],
                   pitch_radps2=trace[:, T_PITCH], corner_accel_mps2=trace[:, T_ACC:T_ACC + 4],
                   ref_accel_mps2=None, travel_m=trace[:, T_TRAVEL:T_TRAVEL + 4],
                   tyre_force_n=trace[:, T_TYRE:T_TYRE + 4], static_load_n=static,
                   step=trace[:, T_STEP:T_STEP + 4], error_mps2=None, controller=controller,
                   speed_kmh=float(sc["speed_kmh"]), road=str(sc["road"]), bump_room_m=bump_room)
    return run, summary
