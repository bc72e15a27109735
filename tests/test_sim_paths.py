"""The simulator's work outside the closed loop: the road, the sensor errors and the metrics of a run
are computed the fast way (band-only phases, compiled draws, one compiled pass over the trace before
numpy's sums); each is compared here, bit for bit, with the plain numpy computation it replaces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from affosmc.base.laws import HAS_REFERENCE
from affosmc.emulator import plant as P
from affosmc.emulator import road as R
from affosmc.emulator.closed_loop import closed_loop
from affosmc.emulator.scenario import Scenario
from affosmc.emulator.sensors import build_sensor_params, make_sensor_errors
from affosmc.emulator.trace import N_T, T_TRAVEL, make_trace
from affosmc.tools import metrics as m
from affosmc.tools.sim import prepare_run

WB = 2.73


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


def _reference_road(kind: str, speed_mps: float, duration_s: float, seed: int) -> np.ndarray:
    """make_road's ISO profile as numpy computes it over the whole spectrum and the whole taper."""
    dx, n_min, n_max, track, decay, taper_m = 0.01, 0.01, 10.0, 1.49, 1.5, 10.0
    s0 = WB
    n = math.ceil((s0 + speed_mps * duration_s + 2.0) / dx) + 2
    s = np.arange(n) * dx
    rng = np.random.default_rng(seed)
    n_fft = 1 << max(math.ceil(math.log2(max(n, 2.0 / (n_min * dx)))), 4)
    k = np.arange(n_fft // 2 + 1)
    n_cpm = k / (n_fft * dx)
    band = (n_cpm >= n_min) & (n_cpm <= n_max)
    amp = np.zeros_like(n_cpm)
    amp[band] = np.sqrt(2.0 * R.iso8608_psd(n_cpm[band], kind) * (1.0 / (n_fft * dx)))
    ph1 = np.exp(2j * np.pi * rng.random(k.size))
    ph2 = np.exp(2j * np.pi * rng.random(k.size))
    gamma = np.exp(-decay * n_cpm * track)
    left = np.fft.irfft(amp * ph1 * (n_fft / 2.0), n=n_fft)[:n]
    right = np.fft.irfft(amp * (gamma * ph1 + np.sqrt(1.0 - gamma**2) * ph2) * (n_fft / 2.0), n=n_fft)[:n]
    taper = 0.5 * (1.0 - np.cos(np.pi * np.clip((s - (s0 + 1.0)) / taper_m, 0.0, 1.0)))
    return np.concatenate([[dx, speed_mps, n, s0, 0.0, 0.0, WB, WB], left * taper, right * taper])


@pytest.mark.parametrize(("kind", "kmh", "duration_s", "seed"),
                         [("A", 10.0, 5.0, 0), ("C", 20.0, 30.0, 1), ("D", 37.3, 12.5, 7),
                          ("E", 130.0, 61.7, 2**32 - 1), ("B", 3.0, 2.5, 11)])
def test_iso_road_equals_the_whole_spectrum_computation(kind: str, kmh: float, duration_s: float, seed: int) -> None:
    road = R.make_road(kind, kmh / 3.6, duration_s, seed, WB)
    assert _bits(road) == _bits(_reference_road(kind, kmh / 3.6, duration_s, seed))


@pytest.mark.parametrize("bit_generator", [np.random.PCG64, np.random.MT19937])
@pytest.mark.parametrize(("n_bins", "band"), [(16385, slice(4, 3277)), (9, slice(0, 0)), (9, slice(0, 9)),
                                              (100, slice(99, 100)), (33, slice(0, 1))])
def test_band_phases_are_the_band_of_every_draw(bit_generator: type, n_bins: int, band: slice) -> None:
    """The road's band-only phases: the same numbers as drawing a phase for every bin of both tracks,
    and the generator left where those draws leave it."""
    every = np.random.Generator(bit_generator(3))
    phases = every.random(2 * n_bins)
    rng = np.random.Generator(bit_generator(3))
    u1, u2 = R._band_phases(rng, n_bins, band)
    assert _bits(u1) == _bits(phases[:n_bins][band]) and _bits(u2) == _bits(phases[n_bins:][band])
    assert _bits(rng.random(7)) == _bits(every.random(7))


@pytest.mark.parametrize(("seed", "n"), [(0, 1), (1, 7), (5, 15000), (2**32 - 1, 30001)])
def test_sensor_errors_equal_numpys_draws(seed: int, n: int) -> None:
    sp = build_sensor_params(P.load_vehicle())
    rng = np.random.default_rng(seed)
    bias = rng.standard_normal(8) * np.repeat([sp[1], sp[4]], 4)
    noise = rng.standard_normal((n, 8)) * np.repeat([sp[0], sp[3]], 4)
    assert _bits(make_sensor_errors(seed, n, sp)) == _bits(np.vstack([bias, noise]))


def _run(law: str, scenario: Scenario, kmh: float) -> np.ndarray:
    run = prepare_run(law, kmh, scenario, P.load_vehicle())
    trace = np.zeros((run.n_samples, N_T))
    closed_loop(run.n_samples, run.ctrl, run.x, run.p, run.road, run.stepper_params, run.stepper_state,
                run.sensor_params, run.errors, trace)
    return trace, run.p


def _both(trace: np.ndarray, p: np.ndarray, law: str, settle_s: float) -> tuple[dict, dict]:
    rec = make_trace(trace, p, law, 20.0, "D")
    return m.trace_metrics(rec, settle_s, recorded=trace), m.trace_metrics(rec, settle_s)


def _same(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for key in a:
        x, y = a[key], b[key]
        assert type(x) is type(y), key
        assert x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)), (key, x, y)


@pytest.mark.parametrize(("law", "road", "kmh", "settle_s"),
                         [("skyhook-adaptive", "D", 20.0, 2.0), ("osmc", "bump", 30.0, 0.0),
                          ("passive-soft", "E", 60.0, 2.0), ("affosmc", "C", 40.0, 1.234)])
def test_recorded_metrics_equal_numpys(law: str, road: str, kmh: float, settle_s: float) -> None:
    scenario = Scenario(road=road, duration_s=6.0, load_kg=1500.0 if road == "E" else 1800.0)
    trace, p = _run(law, scenario, kmh)
    fast, plain = _both(trace, p, law, settle_s)
    _same(fast, plain)
    assert (fast["tracking_rms_mps2"] is None) == (law not in HAS_REFERENCE)
    if road == "E":
        assert fast["bump_stop_contacts"] > 0  # the contact count is exercised, not only zero


def test_recorded_metrics_fall_back_to_ride_metrics_for_other_cascades(monkeypatch: pytest.MonkeyPatch) -> None:
    """A weighting with another number of biquads than the compiled pass is written for goes to numpy."""
    run = prepare_run("osmc", 20.0, Scenario(road="E", duration_s=6.0), P.load_vehicle())
    trace = np.empty((run.n_samples, N_T))
    closed_loop(run.n_samples, run.ctrl, run.x, run.p, run.road, run.stepper_params, run.stepper_state,
                run.sensor_params, run.errors, trace)
    args = (trace, 500.0, run.p[P.P_FT_STATIC:P.P_FT_STATIC + 4], True, 2.0, P.bump_room(run.p))
    compiled = m.recorded_metrics(*args)
    monkeypatch.setattr(m, "_WK_SECTIONS", 5)
    assert m.recorded_metrics(*args) == compiled


def test_recorded_metrics_with_nan_and_stops_touching_at_the_start() -> None:
    trace, p = _run("osmc", Scenario(road="D", duration_s=5.0), 20.0)
    trace[:, T_TRAVEL + 2] = 1.0  # a corner on the rebound stop from the first sample
    trace[1500, T_TRAVEL + 1] = np.nan
    fast, plain = _both(trace, p, "osmc", 2.0)
    _same(fast, plain)
    assert math.isnan(fast["travel_max_mm"]) and fast["bump_stop_contacts"] >= 1


def test_recorded_metrics_refuse_what_ride_metrics_refuses() -> None:
    trace = np.zeros((100, N_T))
    with pytest.raises(ValueError, match="settle_s"):
        m.recorded_metrics(trace, 500.0, np.full(4, 3000.0), False, settle_s=1.0)
    with pytest.raises(ValueError, match="static_load_n"):
        m.recorded_metrics(trace, 500.0, np.zeros(4), False)
    with pytest.raises(ValueError, match="shape"):
        m.recorded_metrics(trace[:, :10], 500.0, np.full(4, 3000.0), False)


def test_closed_loop_writes_every_trace_column() -> None:
    """simulate hands closed_loop an np.empty trace: every number of it must be written."""
    run = prepare_run("affosmc", 20.0, Scenario(duration_s=1.0), P.load_vehicle())
    trace = np.full((run.n_samples, N_T), np.nan)
    closed_loop(run.n_samples, run.ctrl, run.x, run.p, run.road, run.stepper_params, run.stepper_state,
                run.sensor_params, run.errors, trace)
    assert not np.isnan(trace).any()
