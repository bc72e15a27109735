"""Road profiles: ISO 8608 PSD class, coherence, rear delay, events, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from affosmc.emulator import road as R

# scipy.signal is imported where it is used: importing it costs ~1 s of CPU, paid by every pytest
# process that collects this file (each xdist worker, the live tier's run) while few run it.

WB = 2.73


def _octave_ratios(h: np.ndarray, dx: float, road_class: str) -> list[float]:
    from scipy import signal

    n, g = signal.welch(h, fs=1.0 / dx, nperseg=2**14)
    # one-sided density in m^2/(cycles/m) = m^3, like G_d
    ratios = []
    for lo in (0.05, 0.1, 0.2, 0.4, 0.8, 1.6):  # middle octaves of the 0.01..10 band
        band = (n >= lo) & (n < 2 * lo)
        ratios.append(float(np.mean(g[band] / R.iso8608_psd(n[band], road_class))))
    return ratios


@pytest.mark.numerics
@pytest.mark.parametrize("road_class", ["A", "C", "E"])
def test_psd_inside_iso_class(road_class):
    road = R.make_road(road_class, 20.0, 60.0, seed=7, wheelbase_m=WB)
    s, left, right = R.road_tracks(road)
    keep = s > WB + 12.0  # past the start taper
    for track in (left, right):
        ratios = _octave_ratios(track[keep], road[R.R_DX], road_class)
        assert all(0.5 <= r <= 2.0 for r in ratios), ratios  # class limits: x2 either side


@pytest.mark.numerics
def test_classes_differ_by_factor_four():
    h = {c: R.road_tracks(R.make_road(c, 20.0, 30.0, 1, WB))[1] for c in ("B", "C")}
    assert np.var(h["C"]) / np.var(h["B"]) == pytest.approx(4.0, rel=1e-9)


@pytest.mark.numerics
def test_left_right_coherence_falls_with_frequency():
    from scipy import signal

    road = R.make_road("C", 20.0, 60.0, seed=2, wheelbase_m=WB)
    s, left, right = R.road_tracks(road)
    keep = s > WB + 12.0
    n, coh = signal.coherence(left[keep], right[keep], fs=1.0 / road[R.R_DX], nperseg=2**13)
    assert np.mean(coh[(n > 0.02) & (n < 0.06)]) > 0.6
    assert np.mean(coh[(n > 1.5) & (n < 3.0)]) < 0.2
    assert not np.allclose(left, right)


@pytest.mark.numerics
def test_rear_wheels_delayed_by_wheelbase_over_speed():
    speed = 15.0
    road = R.make_road("D", speed, 10.0, seed=4, wheelbase_m=WB)
    for t in np.linspace(1.0, 8.0, 40):
        for front, rear in ((0, 2), (1, 3)):
            hf, vf = R.road_at_wheel(road, front, t)
            hr, vr = R.road_at_wheel(road, rear, t + WB / speed)
            assert hr == pytest.approx(hf, abs=1e-12)
            assert vr == pytest.approx(vf, abs=1e-9)


@pytest.mark.numerics
def test_starts_flat_and_time_derivative_matches():
    road = R.make_road("C", 20.0, 5.0, seed=5, wheelbase_m=WB)
    for i in range(4):
        assert R.road_at_wheel(road, i, 0.0) == (0.0, 0.0)
    t, dt = 2.0, 1e-5
    h0, v0 = R.road_at_wheel(road, 0, t)
    h1, _ = R.road_at_wheel(road, 0, t + dt)
    assert (h1 - h0) / dt == pytest.approx(v0, rel=1e-6)


@pytest.mark.numerics
def test_bump_and_pothole_shapes():
    bump = R.make_road("bump", 10.0, 3.0, 0, WB)
    _, left, right = R.road_tracks(bump)
    assert left.max() == pytest.approx(0.05, abs=1e-4) and np.array_equal(left, right)
    assert np.count_nonzero(left) * bump[R.R_DX] == pytest.approx(0.5, abs=0.02)
    hole = R.make_road("pothole", 10.0, 3.0, 0, WB)
    _, left, right = R.road_tracks(hole)
    assert left.min() == pytest.approx(-0.04, abs=1e-4) and not right.any()
    # the front axle reaches the event at event_time_s = 1 s
    h = [R.road_at_wheel(bump, 0, t)[0] for t in np.arange(0.9, 1.2, 0.001)]
    assert 0.9 + np.argmax(h) * 0.001 == pytest.approx(1.0 + 0.25 / 10.0, abs=2e-3)


@pytest.mark.numerics
def test_seed_reproduces_and_differs():
    a = R.make_road("B", 20.0, 10.0, seed=11, wheelbase_m=WB)
    b = R.make_road("B", 20.0, 10.0, seed=11, wheelbase_m=WB)
    c = R.make_road("B", 20.0, 10.0, seed=12, wheelbase_m=WB)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_heights_helper_and_bad_kind():
    road = R.make_road("C", 20.0, 5.0, seed=1, wheelbase_m=WB)
    s, left, _ = R.road_tracks(road)
    assert np.allclose(R.road_heights(road, 0, s[100:200]), left[100:200])
    with pytest.raises(ValueError, match="kind"):
        R.make_road("F", 20.0, 5.0, 1, WB)
    assert not R.make_road("flat", 20.0, 5.0, 1, WB)[R.R_HDR:].any()
