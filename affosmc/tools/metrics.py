"""Ride metrics: ISO 2631-1 frequency weightings, run metrics, spectra and the results table.

Only numpy (and numba, a core dependency, for the sample-by-sample filter recurrence) is used here;
scipy is a test-only reference.  See ``docs/metrics.md`` for the definition of every metric.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numba
import numpy as np
from numba import njit
from numpy.typing import NDArray

from affosmc.base.laws import BOUNDS, PASSIVE, REFERENCE
from affosmc.emulator.trace import N_T, T_ERR, T_HEAVE, T_PITCH, T_ROLL, T_STEP, T_TRAVEL, T_TYRE, RunTrace

FloatArray = NDArray[np.float64]
ArrayLikeF = Any  # anything np.asarray(dtype=float) accepts

__all__ = [
    "METRIC_KEYS",
    "WEIGHTINGS",
    "WeightingParams",
    "fill_gap_closed",
    "format_table",
    "gap_closed",
    "ride_metrics",
    "rms",
    "trace_metrics",
    "weight_signal",
    "weighting_magnitude",
    "weighting_response",
    "weighting_sos",
    "welch_psd",
]

# --------------------------------------------------------------------------------------------------
# ISO 2631-1:1997 Annex A frequency weightings (analogue definitions)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WeightingParams:
    """Parameters of one ISO 2631-1 Annex A (Table A.2) weighting; frequencies in Hz.

    ``H = Hh * Hl * Ht * Hs`` with
      Hh(p) = 1 / (1 + sqrt(2) w1/p + (w1/p)^2)            band-limiting high-pass (Q1 = 1/sqrt 2)
      Hl(p) = 1 / (1 + sqrt(2) p/w2 + (p/w2)^2)            band-limiting low-pass  (Q2 = 1/sqrt 2)
      Ht(p) = (1 + p/w3) / (1 + p/(Q4 w4) + (p/w4)^2)      acceleration-velocity transition
      Hs(p) = (1 + p/(Q5 w5) + (p/w5)^2) / (1 + p/(Q6 w6) + (p/w6)^2) * (w5/w6)^2   upward step
    ``f5 = f6 = None`` means no upward step (Hs = 1).
    """

    name: str
    f1: float
    f2: float
    f3: float
    f4: float
    q4: float
    f5: float | None = None
    q5: float = 1.0
    f6: float | None = None
    q6: float = 1.0
    gain: float = 1.0


#: Wk: vertical (z) seat, Wd: horizontal (x, y), We: rotational (roll, pitch, yaw).
WEIGHTINGS: dict[str, WeightingParams] = {
    "Wk": WeightingParams("Wk", 0.4, 100.0, 12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91),
    "Wd": WeightingParams("Wd", 0.4, 100.0, 2.0, 2.0, 0.63),
    "We": WeightingParams("We", 0.4, 100.0, 1.0, 1.0, 0.63),
}

_SQRT2 = math.sqrt(2.0)


def _params(weighting: str | WeightingParams) -> WeightingParams:
    if isinstance(weighting, WeightingParams):
        return weighting
    try:
        return WEIGHTINGS[weighting]
    except KeyError:
        raise ValueError(f"unknown weighting {weighting!r}; known: {sorted(WEIGHTINGS)}") from None


def _analogue_sections(p: WeightingParams) -> list[tuple[tuple[float, float, float], tuple[float, float, float],
                                                           float]]:
    """Second-order analogue sections ``(b2, b1, b0), (a2, a1, a0)`` in ``s``, with a warp frequency (Hz).

    ``H(s) = (b2 s^2 + b1 s + b0) / (a2 s^2 + a1 s + a0)`` for each section.
    """
    w1 = 2.0 * math.pi * p.f1
    w2 = 2.0 * math.pi * p.f2
    w3 = 2.0 * math.pi * p.f3
    w4 = 2.0 * math.pi * p.f4
    secs = [
        # high-pass: s^2 / (s^2 + sqrt2 w1 s + w1^2)
        ((1.0, 0.0, 0.0), (1.0, _SQRT2 * w1, w1 * w1), p.f1),
        # low-pass: w2^2 / (s^2 + sqrt2 w2 s + w2^2)
        ((0.0, 0.0, w2 * w2), (1.0, _SQRT2 * w2, w2 * w2), p.f2),
        # a-v transition: (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2), multiplied through by w4^2
        ((0.0, w4 * w4 / w3, w4 * w4), (1.0, w4 / p.q4, w4 * w4), p.f4),
    ]
    if p.f5 is not None and p.f6 is not None:
        w5 = 2.0 * math.pi * p.f5
        w6 = 2.0 * math.pi * p.f6
        # (s^2 + w5/Q5 s + w5^2) / (s^2 + w6/Q6 s + w6^2): DC gain (w5/w6)^2, high-frequency gain 1
        secs.append(((1.0, w5 / p.q5, w5 * w5), (1.0, w6 / p.q6, w6 * w6), math.sqrt(p.f5 * p.f6)))
    return secs


def weighting_response(weighting: str | WeightingParams, f_hz: float | Iterable[float] | FloatArray
                       ) -> NDArray[np.complex128]:
    """Complex analogue frequency response ``H(j 2 pi f)`` of an ISO 2631-1 weighting."""
    p = _params(weighting)
    f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
    s = 2j * math.pi * f
    h = np.full(f.shape, p.gain, dtype=np.complex128)
    for (b2, b1, b0), (a2, a1, a0), _ in _analogue_sections(p):
        h *= (b2 * s * s + b1 * s + b0) / (a2 * s * s + a1 * s + a0)
    return h


def weighting_magnitude(weighting: str | WeightingParams, f_hz: float | Iterable[float] | FloatArray
                        ) -> FloatArray:
    """Magnitude ``|H(j 2 pi f)|`` of the analogue weighting (the factor of ISO 2631-1 Tables 3 and 4)."""
    return np.abs(weighting_response(weighting, f_hz))


def weighting_sos(weighting: str | WeightingParams, fs_hz: float) -> FloatArray:
    """Digital second-order sections (n, 6) ``[b0, b1, b2, 1, a1, a2]`` for sample rate ``fs_hz``.

    Each analogue section is mapped by the bilinear transform, pre-warped at its own characteristic
    frequency (f1, f2, f4, sqrt(f5 f6)) so that frequency is reproduced exactly.  A warp frequency
    above 0.4 fs (the 100 Hz band limit at fs < 250 Hz) is clamped to 0.4 fs: the digital filter then
    stays within a few per cent of the analogue weighting up to about fs/4.
    """
    if fs_hz <= 0.0:
        raise ValueError("fs_hz must be > 0")
    p = _params(weighting)
    rows = []
    for i, ((b2, b1, b0), (a2, a1, a0), f_w) in enumerate(_analogue_sections(p)):
        f_warp = min(f_w, 0.4 * fs_hz)
        w_warp = 2.0 * math.pi * f_warp
        c = w_warp / math.tan(w_warp / (2.0 * fs_hz))  # s = c (z - 1) / (z + 1)
        c2 = c * c
        B0 = b2 * c2 + b1 * c + b0
        B1 = 2.0 * (b0 - b2 * c2)
        B2 = b2 * c2 - b1 * c + b0
        A0 = a2 * c2 + a1 * c + a0
        A1 = 2.0 * (a0 - a2 * c2)
        A2 = a2 * c2 - a1 * c + a0
        g = p.gain if i == 0 else 1.0
        rows.append([g * B0 / A0, g * B1 / A0, g * B2 / A0, 1.0, A1 / A0, A2 / A0])
    return np.asarray(rows, dtype=np.float64)


@njit(cache=True)
def _sosfilt_kernel(sos: FloatArray, x: FloatArray, zi: FloatArray, y: FloatArray) -> None:  # pragma: no cover
    """Cascade of biquads, transposed direct form II; ``zi`` (n_sections, 2) is updated in place."""
    n_sec = sos.shape[0]
    for k in range(x.shape[0]):
        v = x[k]
        for i in range(n_sec):
            b0 = sos[i, 0]
            b1 = sos[i, 1]
            b2 = sos[i, 2]
            a1 = sos[i, 4]
            a2 = sos[i, 5]
            out = b0 * v + zi[i, 0]
            zi[i, 0] = b1 * v - a1 * out + zi[i, 1]
            zi[i, 1] = b2 * v - a2 * out
            v = out
        y[k] = v


def _steady_state(sos: FloatArray, x0: float) -> FloatArray:
    """Filter state for a constant input ``x0`` held since t = -inf (no start-up transient)."""
    zi = np.zeros((sos.shape[0], 2))
    v = x0
    for i in range(sos.shape[0]):
        b0, b1, b2, _, a1, a2 = sos[i]
        g = (b0 + b1 + b2) / (1.0 + a1 + a2)
        out = g * v
        zi[i, 1] = b2 * v - a2 * out
        zi[i, 0] = b1 * v - a1 * out + zi[i, 1]
        v = out
    return zi


def weight_signal(x: ArrayLikeF, fs_hz: float, weighting: str | WeightingParams = "Wk",
                  steady_start: bool = True) -> FloatArray:
    """Frequency-weight a sampled signal (time domain, causal) with an ISO 2631-1 weighting.

    ``steady_start`` starts the filters in the steady state of the first sample, so a constant offset
    (sensor bias) causes no start-up transient; with False the state starts at zero.
    """
    xa = np.ascontiguousarray(np.asarray(x, dtype=np.float64))
    if xa.ndim != 1:
        raise ValueError("x must be one-dimensional")
    sos = weighting_sos(weighting, fs_hz)
    y = np.empty_like(xa)
    if xa.size == 0:
        return y
    zi = _steady_state(sos, float(xa[0])) if steady_start else np.zeros((sos.shape[0], 2))
    _sosfilt_kernel(sos, xa, zi, y)
    return y


# --------------------------------------------------------------------------------------------------
# Run traces and metrics
# --------------------------------------------------------------------------------------------------

METRIC_KEYS: tuple[str, ...] = (
    "heave_rms_mps2",
    "roll_rms_radps2",
    "pitch_rms_radps2",
    "heave_wk_rms_mps2",
    "roll_we_rms_radps2",
    "pitch_we_rms_radps2",
    "av_mps2",
    "travel_rms_mm",
    "travel_max_mm",
    "tyre_load_rms_ratio",
    "steps_per_s",
    "tracking_rms_mps2",
    "bump_stop_contacts",
    "comfort_event",
)


def rms(x: ArrayLikeF) -> float:
    """Root mean square over all elements (no mean removal)."""
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        raise ValueError("rms of an empty array")
    return float(np.sqrt(np.mean(a * a)))


def _corners(name: str, a: ArrayLikeF, n: int) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] != n:
        raise ValueError(f"{name} must have shape (n, corners) with n = {n}, got {arr.shape}")
    return arr


class _RideRecord(NamedTuple):
    """One run's ride signals, checked: body (n,), per corner (n, corners), and the settled part."""

    heave: FloatArray
    roll: FloatArray
    pitch: FloatArray
    travel: FloatArray
    tyre: FloatArray
    steps: FloatArray
    static: FloatArray  # (corners,) N
    i0: int  # first sample after the settle time
    n: int


def ride_metrics(heave_mps2: ArrayLikeF, roll_radps2: ArrayLikeF, pitch_radps2: ArrayLikeF,
                 travel_m: ArrayLikeF, tyre_force_n: ArrayLikeF, static_load_n: ArrayLikeF,
                 step: ArrayLikeF, error_mps2: ArrayLikeF | None, fs_hz: float,
                 settle_s: float = 0.0, bump_room_m: ArrayLikeF | None = None) -> dict[str, Any]:
    """Ride metrics of one run (see docs/metrics.md); returns exactly the keys of :data:`METRIC_KEYS`.

    The first ``settle_s`` seconds are skipped; the Wk weighting runs over the whole record first so
    its start-up transient falls into the skipped part.  Per-corner arrays are (n, 4) (any number of
    corners is accepted); ``tyre_force_n`` is the dynamic tyre force, ``static_load_n`` (corners,).
    ``bump_room_m`` (2, corners): travel to the jounce bumper and to the rebound stop (both > 0);
    with it ``bump_stop_contacts`` counts the contacts (samples where a corner goes from free to
    touching a stop, summed over the corners) and ``comfort_event`` is True when there is one;
    without it both are None.
    """
    r = _ride_record(heave_mps2, roll_radps2, pitch_radps2, travel_m, tyre_force_n, static_load_n, step,
                     fs_hz, settle_s)
    heave_wk = weight_signal(r.heave, fs_hz, "Wk")
    roll_we = weight_signal(r.roll, fs_hz, "We")
    pitch_we = weight_signal(r.pitch, fs_hz, "We")
    sl = slice(r.i0, r.n)
    tyre_ratio = np.sqrt(np.mean(r.tyre[sl] ** 2, axis=0)) / r.static
    moved = np.sum(np.abs(np.diff(r.steps[sl], axis=0)), axis=0)  # total steps moved per corner
    duration_s = (r.n - r.i0 - 1) / fs_hz
    tracking: float | None = None
    if error_mps2 is not None:
        tracking = rms(_corners("error_mps2", error_mps2, r.n)[sl])
    contacts = None if bump_room_m is None else bump_stop_contacts(r.travel[sl], bump_room_m)
    return {
        "heave_rms_mps2": rms(r.heave[sl]),
        "roll_rms_radps2": rms(r.roll[sl]),
        "pitch_rms_radps2": rms(r.pitch[sl]),
        "heave_wk_rms_mps2": rms(heave_wk[sl]),
        "roll_we_rms_radps2": rms(roll_we[sl]),
        "pitch_we_rms_radps2": rms(pitch_we[sl]),
        "av_mps2": vibration_total_value(rms(heave_wk[sl]), rms(roll_we[sl]), rms(pitch_we[sl])),
        "travel_rms_mm": 1e3 * rms(r.travel[sl]),
        "travel_max_mm": 1e3 * float(np.max(np.abs(r.travel[sl]))),
        "tyre_load_rms_ratio": float(np.mean(tyre_ratio)),
        "steps_per_s": float(np.mean(moved)) / duration_s,
        "tracking_rms_mps2": tracking,
        "bump_stop_contacts": contacts,
        "comfort_event": None if contacts is None else contacts > 0,
    }


def _ride_record(heave_mps2: ArrayLikeF, roll_radps2: ArrayLikeF, pitch_radps2: ArrayLikeF,
                 travel_m: ArrayLikeF, tyre_force_n: ArrayLikeF, static_load_n: ArrayLikeF,
                 step: ArrayLikeF, fs_hz: float, settle_s: float) -> _RideRecord:
    """The arrays of :func:`ride_metrics` as float64 with their shapes checked (ValueError naming one)."""
    if fs_hz <= 0.0:
        raise ValueError("fs_hz must be > 0")
    heave = np.asarray(heave_mps2, dtype=np.float64)
    n = heave.shape[0]
    roll = np.asarray(roll_radps2, dtype=np.float64)
    pitch = np.asarray(pitch_radps2, dtype=np.float64)
    if heave.ndim != 1 or roll.shape != (n,) or pitch.shape != (n,):
        raise ValueError("heave, roll and pitch must be 1-D arrays of equal length")
    travel = _corners("travel_m", travel_m, n)
    tyre = _corners("tyre_force_n", tyre_force_n, n)
    steps = _corners("step", step, n)
    static, i0 = _static_and_start(static_load_n, tyre.shape[1], settle_s, fs_hz, n)
    return _RideRecord(heave, roll, pitch, travel, tyre, steps, static, i0, n)


def _static_and_start(static_load_n: ArrayLikeF, n_corners: int, settle_s: float, fs_hz: float,
                      n: int) -> tuple[FloatArray, int]:
    """The static tyre loads (N, one per corner, > 0) and the first sample after ``settle_s``
    (at least two samples left of ``n``); ValueError naming the argument."""
    static = np.asarray(static_load_n, dtype=np.float64).reshape(-1)
    if static.shape[0] != n_corners:
        raise ValueError("static_load_n must have one entry per corner of tyre_force_n")
    if np.any(static <= 0.0):
        raise ValueError("static_load_n must be > 0")
    i0 = round(settle_s * fs_hz) if settle_s > 0.0 else 0
    if i0 >= n - 1:
        raise ValueError(f"settle_s = {settle_s} s leaves fewer than two samples of {n}")
    return static, i0


def bump_stop_contacts(travel_m: ArrayLikeF, bump_room_m: ArrayLikeF) -> int:
    """Number of bump-stop contacts: onsets of ``travel < -room[0]`` or ``travel > room[1]``.

    ``travel_m`` (n, corners) about the static position; a corner already touching at the first
    sample counts as one contact. Summed over the corners.
    """
    travel = np.asarray(travel_m, dtype=np.float64)
    room = np.asarray(bump_room_m, dtype=np.float64)
    if travel.ndim != 2 or room.shape != (2, travel.shape[1]):
        raise ValueError(f"bump_room_m must have shape (2, {travel.shape[1] if travel.ndim == 2 else '?'}), "
                         f"got {room.shape}")
    touching = (travel < -room[0]) | (travel > room[1])
    onsets = touching[1:] & ~touching[:-1]
    return int(np.sum(onsets) + np.sum(touching[0]))


#: ISO 2631-1:1997, 8.2.2 (comfort, seated person, seat surface): multiplying factors of the We-weighted
#: rotational accelerations in the vibration total value, m/s^2 per rad/s^2 (m/rad): roll r_x, pitch r_y.
AV_ROLL_FACTOR_M = 0.63
AV_PITCH_FACTOR_M = 0.40


def vibration_total_value(a_wz_mps2: float, a_wroll_radps2: float, a_wpitch_radps2: float) -> float:
    """ISO 2631-1 vibration total value at the body CG (m/s^2), heave and the two body rotations:

    ``a_v = sqrt(a_wz^2 + (0.63 m/rad * a_w,roll)^2 + (0.40 m/rad * a_w,pitch)^2)``, with ``a_wz`` the
    Wk-weighted heave RMS and the rotations' RMS We-weighted (docs/metrics.md).
    """
    return math.sqrt(a_wz_mps2 ** 2 + (AV_ROLL_FACTOR_M * a_wroll_radps2) ** 2
                     + (AV_PITCH_FACTOR_M * a_wpitch_radps2) ** 2)


def trace_metrics(trace: RunTrace, settle_s: float = 0.0, recorded: FloatArray | None = None) -> dict[str, Any]:
    """:func:`ride_metrics` of a :class:`RunTrace`, plus its ``controller``, ``speed_kmh`` and ``road``.

    ``recorded``: the (n, N_T) trace array the RunTrace's columns were taken from (``make_trace``),
    when the caller has it: the metrics are then computed from it in one compiled pass
    (:func:`recorded_metrics`), the same numbers to the bit (with the JIT disabled numpy's vector
    operations are the faster way, and are taken).
    """
    out: dict[str, Any] = {"controller": trace.controller, "speed_kmh": trace.speed_kmh, "road": trace.road,
                           "bound": trace.controller in BOUNDS}
    if recorded is not None and not getattr(numba.config, "DISABLE_JIT", False):
        out.update(recorded_metrics(recorded, trace.fs_hz, trace.static_load_n, trace.error_mps2 is not None,
                                    settle_s, trace.bump_room_m))
        return out
    out.update(ride_metrics(trace.heave_mps2, trace.roll_radps2, trace.pitch_radps2, trace.travel_m,
                            trace.tyre_force_n, trace.static_load_n, trace.step, trace.error_mps2,
                            trace.fs_hz, settle_s=settle_s, bump_room_m=trace.bump_room_m))
    return out


# --------------------------------------------------------------------------------------------------
# The metrics of a recorded trace array: one compiled pass, numpy's sums
# --------------------------------------------------------------------------------------------------
#
# The same numbers as ride_metrics to the bit. The compiled pass gathers the squares of the body
# signals, of their weighted versions, of the travel and of the tracking errors, each into a
# contiguous array laid out as numpy lays out ``a * a`` of the same slice; their means are numpy's
# own (``np.mean``: its pairwise summation, by construction). The per-corner sums along axis 0
# (tyre-force squares, step changes) are taken in the pass, in numpy's order for an axis-0 sum of a
# row-major (m, 4) array: from 0, row after row. The max |travel| and the bump-stop contacts keep no
# order. tests/test_sim_paths.py compares the two on closed-loop runs.

_G_WEIGHTED = 3  # rows of the body squares: heave, roll, pitch, then Wk heave, We roll, We pitch
_F_TOP = 0  # slots of ``found``: max |travel| (nan if any is)
_F_CONTACTS = 1  # bump-stop contacts (-1 without the room)
_F_TYRE = 2  # 4: sum over the samples of the tyre force squared, per corner
_F_MOVED = 6  # 4: sum of |step change|, per corner
_N_F = 10


_WK_SECTIONS = 4  # biquads of weighting_sos("Wk", fs) and of weighting_sos("We", fs), any fs
_WE_SECTIONS = 3


@njit(cache=True, error_model="numpy", inline="always")
def _section(c: tuple[float, float, float, float, float], w: float, z0: float,
             z1: float) -> tuple[float, float, float]:  # pragma: no cover
    """One biquad step of ``_sosfilt_kernel`` (``c`` = b0, b1, b2, a1, a2) on its state ``z0``, ``z1``
    held in registers: the output and the new state, the same operations in the same order."""
    o = c[0] * w + z0
    return o, c[1] * w - c[3] * o + z1, c[2] * w - c[4] * o


@njit(cache=True, error_model="numpy", inline="always")
def _coefficients(sos: FloatArray, i: int) -> tuple[float, float, float, float, float]:  # pragma: no cover
    return sos[i, 0], sos[i, 1], sos[i, 2], sos[i, 4], sos[i, 5]


@njit(cache=True, error_model="numpy")
def _gather(trace: FloatArray, i0: int, sos_wk: FloatArray, sos_we: FloatArray, room: FloatArray,
            with_error: bool, body_sq: FloatArray, travel_sq: FloatArray, error_sq: FloatArray,
            found: FloatArray) -> None:  # pragma: no cover
    """From a trace array (n, N_T), after sample i0 (m = n - i0 samples): the squares ``body_sq``
    (6, m), ``travel_sq`` and ``error_sq`` (4m, row order), and ``found`` (``_F_*``; the contacts are
    onsets, and a corner touching at the first sample; ``room`` is (2, 4) m or (0, 4)).

    The weighting filters run over the whole record from the steady state of its first sample
    (``weight_signal``): ``_sosfilt_kernel``'s cascades (Wk: ``_WK_SECTIONS`` biquads, We:
    ``_WE_SECTIONS``), the three side by side in one loop with their coefficients and states in
    local variables (three independent chains of the same operations in the same order, which the
    processor overlaps; states in arrays would go through memory every sample).
    """
    n = trace.shape[0]
    z = np.zeros((3, max(sos_wk.shape[0], sos_we.shape[0]), 2))  # filter states: Wk heave, We roll, We pitch
    for j in range(3):  # _steady_state of the first sample
        sos = sos_wk if j == 0 else sos_we
        v = trace[0, T_HEAVE + j]
        for i in range(sos.shape[0]):
            b0, b1, b2, a1, a2 = sos[i, 0], sos[i, 1], sos[i, 2], sos[i, 4], sos[i, 5]
            g = (b0 + b1 + b2) / (1.0 + a1 + a2)
            o = g * v
            z[j, i, 1] = b2 * v - a2 * o
            z[j, i, 0] = b1 * v - a1 * o + z[j, i, 1]
            v = o
    k0, k1, k2, k3 = (_coefficients(sos_wk, 0), _coefficients(sos_wk, 1), _coefficients(sos_wk, 2),
                      _coefficients(sos_wk, 3))
    e0, e1, e2 = _coefficients(sos_we, 0), _coefficients(sos_we, 1), _coefficients(sos_we, 2)
    h00, h01, h10, h11, h20, h21, h30, h31 = (z[0, 0, 0], z[0, 0, 1], z[0, 1, 0], z[0, 1, 1], z[0, 2, 0],
                                              z[0, 2, 1], z[0, 3, 0], z[0, 3, 1])
    r00, r01, r10, r11, r20, r21 = z[1, 0, 0], z[1, 0, 1], z[1, 1, 0], z[1, 1, 1], z[1, 2, 0], z[1, 2, 1]
    p00, p01, p10, p11, p20, p21 = z[2, 0, 0], z[2, 0, 1], z[2, 1, 0], z[2, 1, 1], z[2, 2, 0], z[2, 2, 1]
    has_room = room.shape[0] == 2
    touching = np.zeros(4)  # 1.0: the corner touched a stop at the previous sample
    tyre = np.zeros(4)
    moved = np.zeros(4)
    top = abs(trace[i0, T_TRAVEL])
    contacts = 0
    for k in range(n):
        v0 = trace[k, T_HEAVE]
        v1 = trace[k, T_ROLL]
        v2 = trace[k, T_PITCH]
        w0, h00, h01 = _section(k0, v0, h00, h01)
        w0, h10, h11 = _section(k1, w0, h10, h11)
        w0, h20, h21 = _section(k2, w0, h20, h21)
        w0, h30, h31 = _section(k3, w0, h30, h31)
        w1, r00, r01 = _section(e0, v1, r00, r01)
        w2, p00, p01 = _section(e0, v2, p00, p01)
        w1, r10, r11 = _section(e1, w1, r10, r11)
        w2, p10, p11 = _section(e1, w2, p10, p11)
        w1, r20, r21 = _section(e2, w1, r20, r21)
        w2, p20, p21 = _section(e2, w2, p20, p21)
        if k < i0:
            continue
        r = k - i0
        body_sq[0, r] = v0 * v0
        body_sq[1, r] = v1 * v1
        body_sq[2, r] = v2 * v2
        body_sq[_G_WEIGHTED, r] = w0 * w0
        body_sq[_G_WEIGHTED + 1, r] = w1 * w1
        body_sq[_G_WEIGHTED + 2, r] = w2 * w2
        for c in range(4):
            v = trace[k, T_TRAVEL + c]
            travel_sq[4 * r + c] = v * v
            a = abs(v)
            if a > top or a != a:
                top = a
            if has_room:
                now = v < -room[0, c] or v > room[1, c]
                if now and (r == 0 or touching[c] == 0.0):
                    contacts += 1
                touching[c] = 1.0 if now else 0.0
            f = trace[k, T_TYRE + c]
            tyre[c] += f * f
            if r > 0:
                moved[c] += abs(trace[k, T_STEP + c] - trace[k - 1, T_STEP + c])
            if with_error:
                e = trace[k, T_ERR + c]
                error_sq[4 * r + c] = e * e
    found[_F_TOP] = top
    found[_F_CONTACTS] = contacts if has_room else -1
    for c in range(4):
        found[_F_TYRE + c] = tyre[c]
        found[_F_MOVED + c] = moved[c]


def recorded_metrics(trace: FloatArray, fs_hz: float, static_load_n: ArrayLikeF, with_error: bool,
                     settle_s: float = 0.0, bump_room_m: ArrayLikeF | None = None) -> dict[str, Any]:
    """:func:`ride_metrics` of a recorded trace array (n, N_T) in ``emulator.trace``'s column layout,
    computed from one compiled pass over it: the same dict, every number the same to the bit.

    ``with_error``: use the tracking-error columns (a law with a reference model) or give None.
    """
    arr = np.ascontiguousarray(trace, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != N_T:
        raise ValueError(f"trace must have shape (n, {N_T}), got {arr.shape}")
    n = arr.shape[0]
    if fs_hz <= 0.0:
        raise ValueError("fs_hz must be > 0")
    static, i0 = _static_and_start(static_load_n, 4, settle_s, fs_hz, n)
    room = np.zeros((0, 4)) if bump_room_m is None else np.ascontiguousarray(bump_room_m, dtype=np.float64)
    if room.shape not in ((0, 4), (2, 4)):
        raise ValueError(f"bump_room_m must have shape (2, 4), got {room.shape}")
    m = n - i0
    body_sq = np.empty((6, m))
    travel_sq = np.empty(4 * m)
    error_sq = np.empty(4 * m if with_error else 0)
    found = np.empty(_N_F)
    sos_wk, sos_we = weighting_sos("Wk", fs_hz), weighting_sos("We", fs_hz)
    if sos_wk.shape[0] != _WK_SECTIONS or sos_we.shape[0] != _WE_SECTIONS:  # not the cascades of _gather
        return ride_metrics(arr[:, T_HEAVE], arr[:, T_ROLL], arr[:, T_PITCH], arr[:, T_TRAVEL:T_TRAVEL + 4],
                            arr[:, T_TYRE:T_TYRE + 4], static_load_n, arr[:, T_STEP:T_STEP + 4],
                            arr[:, T_ERR:T_ERR + 4] if with_error else None, fs_hz, settle_s=settle_s,
                            bump_room_m=bump_room_m)
    _gather(arr, i0, sos_wk, sos_we, room, with_error, body_sq, travel_sq, error_sq, found)
    rms_of = [float(np.sqrt(np.mean(row))) for row in body_sq]  # rms(): sqrt(mean(a * a))
    heave_wk, roll_we, pitch_we = rms_of[_G_WEIGHTED:_G_WEIGHTED + 3]
    tyre_ratio = np.sqrt(found[_F_TYRE:_F_TYRE + 4] / m) / static  # np.mean(axis=0): the sum over m
    contacts = None if bump_room_m is None else int(found[_F_CONTACTS])
    return {
        "heave_rms_mps2": rms_of[0],
        "roll_rms_radps2": rms_of[1],
        "pitch_rms_radps2": rms_of[2],
        "heave_wk_rms_mps2": heave_wk,
        "roll_we_rms_radps2": roll_we,
        "pitch_we_rms_radps2": pitch_we,
        "av_mps2": vibration_total_value(heave_wk, roll_we, pitch_we),
        "travel_rms_mm": 1e3 * float(np.sqrt(np.mean(travel_sq))),
        "travel_max_mm": 1e3 * float(found[_F_TOP]),
        "tyre_load_rms_ratio": float(np.mean(tyre_ratio)),
        "steps_per_s": float(np.mean(found[_F_MOVED:_F_MOVED + 4])) / ((n - i0 - 1) / fs_hz),
        "tracking_rms_mps2": float(np.sqrt(np.mean(error_sq))) if with_error else None,
        "bump_stop_contacts": contacts,
        "comfort_event": None if contacts is None else contacts > 0,
    }


# --------------------------------------------------------------------------------------------------
# Gap closed between the best passive setting and the active skyhook
# --------------------------------------------------------------------------------------------------

def gap_closed(value: float | None, best_passive: float | None, active: float | None) -> float | None:
    """``(best_passive - value) / (best_passive - active)``: 0 = best passive, 1 = active skyhook.

    None when an input is None or not finite, or when best passive and active are equal.
    """
    if value is None or best_passive is None or active is None:
        return None
    if not all(math.isfinite(v) for v in (value, best_passive, active)):
        return None
    den = best_passive - active
    if abs(den) <= 1e-12 * max(abs(best_passive), abs(active), 1e-300):
        return None
    return (best_passive - value) / den


def fill_gap_closed(results: Sequence[MutableMapping[str, Any]], key: str = "heave_rms_mps2",
                    key_wk: str = "heave_wk_rms_mps2", key_av: str = "av_mps2"
                    ) -> Sequence[MutableMapping[str, Any]]:
    """Set ``gap_closed`` (from ``key``), ``gap_closed_wk`` (from ``key_wk``) and ``gap_closed_av`` (from
    ``key_av``, the ISO 2631-1 vibration total value) on every result dict.

    Rows are grouped by ``(speed_kmh, road)``; within a group the reference is the minimum over the
    passive laws (``laws.PASSIVE``) and the row of the bound (``laws.REFERENCE``, active skyhook).  None where a
    reference is missing.  Modifies the dicts in place and returns ``results``.
    """
    groups: dict[tuple[Any, Any], list[MutableMapping[str, Any]]] = {}
    for r in results:
        groups.setdefault((r.get("speed_kmh"), r.get("road")), []).append(r)
    for rows in groups.values():
        for k, out_key in ((key, "gap_closed"), (key_wk, "gap_closed_wk"), (key_av, "gap_closed_av")):
            passive = [float(r[k]) for r in rows
                       if r.get("controller") in PASSIVE and r.get(k) is not None]
            active_vals = [float(r[k]) for r in rows
                           if r.get("controller") == REFERENCE and r.get(k) is not None]
            best = min(passive) if passive else None
            active = active_vals[0] if active_vals else None
            for r in rows:
                r[out_key] = gap_closed(r.get(k), best, active)
    return results


# --------------------------------------------------------------------------------------------------
# Spectra
# --------------------------------------------------------------------------------------------------


def welch_psd(x: ArrayLikeF, fs_hz: float, nperseg: int | None = None) -> tuple[FloatArray, FloatArray]:
    """One-sided power spectral density by Welch's method: Hann window, 50 % overlap, mean removed.

    ``nperseg`` defaults to the largest power of two <= min(n, 8 s of data).  Returns ``(f_hz, psd)``
    in (unit)^2/Hz; the integral of psd over f equals the variance of x.
    """
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1 or a.size < 2:
        raise ValueError("x must be a 1-D array of at least two samples")
    n = a.size
    if nperseg is None:
        target = min(n, max(2, int(8.0 * fs_hz)))
        nperseg = 1 << (target.bit_length() - 1)
    nperseg = min(int(nperseg), n)
    if nperseg < 2:
        raise ValueError("nperseg must be >= 2")
    step = nperseg - nperseg // 2
    win = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(nperseg) / nperseg)  # periodic Hann
    scale = 1.0 / (fs_hz * np.sum(win * win))
    n_seg = 1 + (n - nperseg) // step
    acc = np.zeros(nperseg // 2 + 1)
    for k in range(n_seg):
        seg = a[k * step:k * step + nperseg]
        seg = (seg - seg.mean()) * win
        acc += np.abs(np.fft.rfft(seg)) ** 2
    psd = acc * scale / n_seg
    if nperseg % 2 == 0:
        psd[1:-1] *= 2.0
    else:
        psd[1:] *= 2.0
    f = np.fft.rfftfreq(nperseg, 1.0 / fs_hz).astype(np.float64)
    return f, psd


# --------------------------------------------------------------------------------------------------
# Results table
# --------------------------------------------------------------------------------------------------

TABLE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    # (result key, header, format)
    ("controller", "controller", "s"),
    ("speed_kmh", "speed_kmh", ".0f"),
    ("road", "road", "s"),
    ("heave_rms_mps2", "heave[m/s2]", ".4f"),
    ("roll_rms_radps2", "roll[rad/s2]", ".4f"),
    ("pitch_rms_radps2", "pitch[rad/s2]", ".4f"),
    ("heave_wk_rms_mps2", "heave_wk[m/s2]", ".4f"),
    ("av_mps2", "a_v[m/s2]", ".4f"),
    ("travel_rms_mm", "travel_rms[mm]", ".2f"),
    ("travel_max_mm", "travel_max[mm]", ".2f"),
    ("tyre_load_rms_ratio", "tyre_load", ".4f"),
    ("steps_per_s", "steps/s", ".2f"),
    ("tracking_rms_mps2", "tracking[m/s2]", ".4f"),
    ("bump_stop_contacts", "bump_stops", "d"),
    ("gap_closed", "gap_closed", ".3f"),
    ("gap_closed_wk", "gap_closed_wk", ".3f"),
    ("gap_closed_av", "gap_closed_av", ".3f"),
)


def _cell(value: Any, fmt: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if fmt == "d" and isinstance(value, int | np.integer):
        return str(int(value))
    if fmt != "s" and isinstance(value, int | float | np.floating | np.integer):
        v = float(value)
        return format(v, fmt) if math.isfinite(v) else str(v)
    return str(value)


# The default table fits 100 columns: the paper's three RMS values, the weighted heave, the
# travel, the stepper's activity and the gap closed; ``--wide`` shows TABLE_COLUMNS.
COMPACT_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("controller", "controller", "s"),
    ("speed_kmh", "km/h", ".0f"),
    ("road", "road", "s"),
    ("heave_rms_mps2", "heave", ".4f"),
    ("roll_rms_radps2", "roll", ".4f"),
    ("pitch_rms_radps2", "pitch", ".4f"),
    ("heave_wk_rms_mps2", "heave_wk", ".4f"),
    ("travel_max_mm", "travel_max", ".1f"),
    ("steps_per_s", "steps/s", ".1f"),
    ("gap_closed", "gap", ".3f"),
)
COMPACT_LEGEND = "RMS heave, heave_wk (Wk) m/s2, roll, pitch rad/s2; travel_max mm; gap = gap_closed; --wide: all"


def format_table(results: Iterable[Mapping[str, Any]], wide: bool = False) -> str:
    """Plain-text table, one row per result dict (controller and speed), in the given order.

    Compact (under 100 columns, with a units legend) unless ``wide``. Missing keys and None
    are shown as ``-``; booleans as yes/no.
    """
    columns = TABLE_COLUMNS if wide else COMPACT_COLUMNS
    rows = [[_cell(r.get(k), fmt) for k, _, fmt in columns] for r in results]
    headers = [h for _, h, _ in columns]
    widths = [max([len(h)] + [len(row[i]) for row in rows]) for i, h in enumerate(headers)]
    left = {0, 2}

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.ljust(w) if i in left else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths,
                                                                                               strict=True)))

    out = [line(headers), "  ".join("-" * w for w in widths)]
    out += [line(row) for row in rows]
    if not wide:
        out.append(COMPACT_LEGEND)
    return "\n".join(out).rstrip() + "\n"
