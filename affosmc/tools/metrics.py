"""Ride metrics: ISO 2631-1 frequency weightings, run metrics, spectra and the results table.

Only numpy (and numba, a core dependency, for the sample-by-sample filter recurrence) is used here;
scipy is a test-only reference.  See ``docs/metrics.md`` for the definition of every metric.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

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
    static = np.asarray(static_load_n, dtype=np.float64).reshape(-1)
    if static.shape[0] != tyre.shape[1]:
        raise ValueError("static_load_n must have one entry per corner of tyre_force_n")
    if np.any(static <= 0.0):
        raise ValueError("static_load_n must be > 0")
    i0 = round(settle_s * fs_hz) if settle_s > 0.0 else 0
    if i0 >= n - 1:
        raise ValueError(f"settle_s = {settle_s} s leaves fewer than two samples of {n}")
    return _RideRecord(heave, roll, pitch, travel, tyre, steps, static, i0, n)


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
    (:func:`recorded_metrics`), the same numbers to the bit.
    """
    out: dict[str, Any] = {"controller": trace.controller, "speed_kmh": trace.speed_kmh, "road": trace.road,
                           "bound": trace.controller in BOUNDS}
    if recorded is not None:
        out.update(recorded_metrics(recorded, trace.fs_hz, trace.static_load_n, trace.error_mps2 is not None,
                                    settle_s, trace.bump_room_m))
        return out
    out.update(ride_metrics(trace.heave_mps2, trace.roll_radps2, trace.pitch_radps2, trace.travel_m,
                            trace.tyre_force_n, trace.static_load_n, trace.step, trace.error_mps2,
                            trace.fs_hz, settle_s=settle_s, bump_room_m=trace.bump_room_m))
    return out


# --------------------------------------------------------------------------------------------------
# The metrics of a recorded trace array in one compiled pass
# --------------------------------------------------------------------------------------------------
#
# The same numbers as ride_metrics to the bit: every sum is taken in the order numpy takes it
# (pairwise summation over contiguous data, ``_pairwise_sum``; sequentially down each column for a
# sum along axis 0 of an (n, 4) array), every other operation is the same IEEE operation in the
# same order. tests/test_metrics.py compares the two on closed-loop runs.

# Slots of the kernel's output array.
_M_RMS = 0  # 3: heave, roll, pitch RMS
_M_WRMS = 3  # 3: Wk heave, We roll, We pitch RMS
_M_TRAVEL_RMS = 6  # m
_M_TRAVEL_MAX = 7  # m
_M_TYRE = 8  # mean over the corners of the tyre-load RMS ratio
_M_MOVED = 9  # mean over the corners of the steps moved
_M_TRACKING = 10  # m/s^2 (nan without the error columns)
_M_CONTACTS = 11  # bump-stop contacts (-1 without the room)
_N_M = 12


@njit(cache=True)
def _block_sum(a: FloatArray, lo: int, n: int) -> float:  # pragma: no cover
    """numpy's pairwise_sum of ``a[lo:lo + n]`` for n <= 128: sequential below 8, else 8 accumulators."""
    if n < 8:
        res = -0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = lo + 8
    end8 = lo + n - n % 8
    while i < end8:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < lo + n:
        res += a[i]
        i += 1
    return res


@njit(cache=True)
def _pairwise_sum(a: FloatArray, lo: int, n: int) -> float:  # pragma: no cover
    """``a[lo:lo + n]`` summed as numpy's ``add.reduce`` sums contiguous float64 (its pairwise_sum:
    blocks of up to 128, split in halves at a multiple of 8 above that, the halves' sums added).

    The recursion is unrolled onto a stack (numba's cache does not load recursive functions safely).
    """
    if n <= 128:
        return _block_sum(a, lo, n)
    # Depth-first: a range above 128 is split (stage 0: its left half next, stage 1: its right half),
    # then (stage 2) its two sums on the value stack are added.
    los = np.empty(64, dtype=np.int64)
    ns = np.empty(64, dtype=np.int64)
    stage = np.zeros(64, dtype=np.int64)
    vals = np.empty(64)
    los[0], ns[0], stage[0] = lo, n, 0
    sp = 1
    nv = 0
    while sp > 0:
        top = sp - 1
        size = ns[top]
        if size <= 128:
            vals[nv] = _block_sum(a, los[top], size)
            nv += 1
            sp -= 1
            continue
        half = size // 2
        half -= half % 8
        if stage[top] == 0:
            stage[top] = 1
            los[sp], ns[sp], stage[sp] = los[top], half, 0
            sp += 1
        elif stage[top] == 1:
            stage[top] = 2
            los[sp], ns[sp], stage[sp] = los[top] + half, size - half, 0
            sp += 1
        else:
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
            sp -= 1
    return vals[0]


@njit(cache=True)
def _mean(a: FloatArray, n: int) -> float:  # pragma: no cover
    """``np.mean(a[:n])`` of contiguous float64: the sum from the identity 0, then divided by n."""
    return (0.0 + _pairwise_sum(a, 0, n)) / n


@njit(cache=True)
def _column_rms(x: FloatArray, i0: int, sq: FloatArray) -> float:  # pragma: no cover
    """``rms(x[i0:])``: ``sqrt(mean(a * a))``."""
    m = x.shape[0] - i0
    for i in range(m):
        v = x[i0 + i]
        sq[i] = v * v
    return math.sqrt(_mean(sq, m))


@njit(cache=True)
def _steady_state_into(sos: FloatArray, x0: float, zi: FloatArray) -> None:  # pragma: no cover
    """``_steady_state(sos, x0)`` into ``zi`` (the same operations)."""
    v = x0
    for i in range(sos.shape[0]):
        b0, b1, b2, a1, a2 = sos[i, 0], sos[i, 1], sos[i, 2], sos[i, 4], sos[i, 5]
        g = (b0 + b1 + b2) / (1.0 + a1 + a2)
        out = g * v
        zi[i, 1] = b2 * v - a2 * out
        zi[i, 0] = b1 * v - a1 * out + zi[i, 1]
        v = out


@njit(cache=True)
def _weight_body(body: FloatArray, sos_wk: FloatArray, sos_we: FloatArray, w: FloatArray) -> None:  # pragma: no cover
    """``weight_signal`` of heave (Wk), roll and pitch (We), rows of ``body`` (3, n), into ``w`` (3, n).

    The three filter cascades of ``_sosfilt_kernel`` side by side in one loop: three independent
    chains of operations (each the same operations in the same order as alone), which the processor
    overlaps.
    """
    z = np.zeros((3, max(sos_wk.shape[0], sos_we.shape[0]), 2))
    _steady_state_into(sos_wk, body[0, 0], z[0])
    _steady_state_into(sos_we, body[1, 0], z[1])
    _steady_state_into(sos_we, body[2, 0], z[2])
    n_wk = sos_wk.shape[0]
    n_we = sos_we.shape[0]
    for k in range(body.shape[1]):
        v0 = body[0, k]
        v1 = body[1, k]
        v2 = body[2, k]
        for i in range(n_wk):
            o = sos_wk[i, 0] * v0 + z[0, i, 0]
            z[0, i, 0] = sos_wk[i, 1] * v0 - sos_wk[i, 4] * o + z[0, i, 1]
            z[0, i, 1] = sos_wk[i, 2] * v0 - sos_wk[i, 5] * o
            v0 = o
        for i in range(n_we):
            b0, b1, b2, a1, a2 = sos_we[i, 0], sos_we[i, 1], sos_we[i, 2], sos_we[i, 4], sos_we[i, 5]
            o1 = b0 * v1 + z[1, i, 0]
            o2 = b0 * v2 + z[2, i, 0]
            z[1, i, 0] = b1 * v1 - a1 * o1 + z[1, i, 1]
            z[2, i, 0] = b1 * v2 - a1 * o2 + z[2, i, 1]
            z[1, i, 1] = b2 * v1 - a2 * o1
            z[2, i, 1] = b2 * v2 - a2 * o2
            v1 = o1
            v2 = o2
        w[0, k] = v0
        w[1, k] = v1
        w[2, k] = v2


@njit(cache=True, error_model="numpy")
def _recorded_kernel(trace: FloatArray, i0: int, sos_wk: FloatArray, sos_we: FloatArray, static: FloatArray,
                     room: FloatArray, with_error: bool, out: FloatArray) -> None:  # pragma: no cover
    """The sums of :func:`ride_metrics` from a trace array (n, N_T) into ``out`` (``_M_*`` slots).

    ``static`` (4,) N; ``room`` (2, 4) m, or (0, 4) without bump-stop room. One pass over the rows
    (the trace is row-major: a pass per column would read all of it each time) gathers the body
    signals and the squares into contiguous arrays and keeps the per-corner sums; the pairwise sums
    and the weighting filters then run on those.
    """
    n = trace.shape[0]
    m = n - i0
    body = np.empty((3, n))  # heave, roll, pitch
    sq_travel = np.empty(4 * m)
    sq_error = np.empty(4 * m if with_error else 0)
    tyre_sq = np.zeros(4)  # axis-0 sums: sequential down each column, as numpy sums along axis 0
    moved = np.zeros(4)
    touching = np.zeros(4, dtype=np.bool_)
    has_room = room.shape[0] == 2
    top = abs(trace[i0, T_TRAVEL])  # max |travel|, nan if any is
    contacts = 0  # onsets of a stop contact, and a corner touching at the first sample
    for i in range(n):
        body[0, i] = trace[i, T_HEAVE]
        body[1, i] = trace[i, T_ROLL]
        body[2, i] = trace[i, T_PITCH]
        if i < i0:
            continue
        k = 4 * (i - i0)
        for c in range(4):
            v = trace[i, T_TRAVEL + c]
            sq_travel[k + c] = v * v
            a = abs(v)
            if a > top or a != a:
                top = a
            if has_room:
                now = v < -room[0, c] or v > room[1, c]
                if now and (i == i0 or not touching[c]):
                    contacts += 1
                touching[c] = now
            f = trace[i, T_TYRE + c]
            tyre_sq[c] += f * f
            if i > i0:
                moved[c] += abs(trace[i, T_STEP + c] - trace[i - 1, T_STEP + c])
            if with_error:
                e = trace[i, T_ERR + c]
                sq_error[k + c] = e * e
    out[_M_TRAVEL_RMS] = math.sqrt(_mean(sq_travel, 4 * m))
    out[_M_TRAVEL_MAX] = top
    out[_M_CONTACTS] = contacts if has_room else -1
    out[_M_TRACKING] = math.sqrt(_mean(sq_error, 4 * m)) if with_error else np.nan
    ratio = np.empty(4)
    for c in range(4):
        ratio[c] = math.sqrt(tyre_sq[c] / m) / static[c]
    out[_M_TYRE] = _mean(ratio, 4)
    out[_M_MOVED] = _mean(moved, 4)
    w = np.empty((3, n))
    _weight_body(body, sos_wk, sos_we, w)
    for j in range(3):
        out[_M_RMS + j] = _column_rms(body[j], i0, sq_travel)
        out[_M_WRMS + j] = _column_rms(w[j], i0, sq_travel)


def recorded_metrics(trace: FloatArray, fs_hz: float, static_load_n: ArrayLikeF, with_error: bool,
                     settle_s: float = 0.0, bump_room_m: ArrayLikeF | None = None) -> dict[str, Any]:
    """:func:`ride_metrics` of a recorded trace array (n, N_T) in ``emulator.trace``'s column layout,
    computed in one compiled pass: the same dict, every number the same to the bit.

    ``with_error``: use the tracking-error columns (a law with a reference model) or give None.
    """
    arr = np.ascontiguousarray(trace, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != N_T:
        raise ValueError(f"trace must have shape (n, {N_T}), got {arr.shape}")
    n = arr.shape[0]
    if fs_hz <= 0.0:
        raise ValueError("fs_hz must be > 0")
    static = np.asarray(static_load_n, dtype=np.float64).reshape(-1)
    if static.shape[0] != 4:
        raise ValueError("static_load_n must have one entry per corner of tyre_force_n")
    if np.any(static <= 0.0):
        raise ValueError("static_load_n must be > 0")
    i0 = round(settle_s * fs_hz) if settle_s > 0.0 else 0
    if i0 >= n - 1:
        raise ValueError(f"settle_s = {settle_s} s leaves fewer than two samples of {n}")
    room = np.zeros((0, 4)) if bump_room_m is None else np.asarray(bump_room_m, dtype=np.float64)
    if room.shape not in ((0, 4), (2, 4)):
        raise ValueError(f"bump_room_m must have shape (2, 4), got {room.shape}")
    v = np.empty(_N_M)
    _recorded_kernel(arr, i0, weighting_sos("Wk", fs_hz), weighting_sos("We", fs_hz), static,
                     np.ascontiguousarray(room), with_error, v)
    heave_wk, roll_we, pitch_we = (float(v[_M_WRMS + j]) for j in range(3))
    contacts = None if bump_room_m is None else int(v[_M_CONTACTS])
    return {
        "heave_rms_mps2": float(v[_M_RMS]),
        "roll_rms_radps2": float(v[_M_RMS + 1]),
        "pitch_rms_radps2": float(v[_M_RMS + 2]),
        "heave_wk_rms_mps2": heave_wk,
        "roll_we_rms_radps2": roll_we,
        "pitch_we_rms_radps2": pitch_we,
        "av_mps2": vibration_total_value(heave_wk, roll_we, pitch_we),
        "travel_rms_mm": 1e3 * float(v[_M_TRAVEL_RMS]),
        "travel_max_mm": 1e3 * float(v[_M_TRAVEL_MAX]),
        "tyre_load_rms_ratio": float(v[_M_TYRE]),
        "steps_per_s": float(v[_M_MOVED]) / ((n - i0 - 1) / fs_hz),
        "tracking_rms_mps2": float(v[_M_TRACKING]) if with_error else None,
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
