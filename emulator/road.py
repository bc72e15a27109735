"""Road profiles for the plant: ISO 8608 random roads, a bump and a pothole.

A road is ONE float64 array that ``plant_step`` reads in nopython mode::

    road[R_DX]          sample spacing dx (m)
    road[R_SPEED]       vehicle speed (m/s), constant
    road[R_N]           samples per track n
    road[R_S0]          distance of the front axle along the profile at t = 0 (m)
    road[R_OFF + i]     distance of wheel i behind the front axle (m): 0, 0, L, L
    road[R_HDR + k]           left track height (m) at s = k dx, k = 0..n-1 (FL, RL)
    road[R_HDR + n + k]       right track height (m) at s = k dx (FR, RR)

Wheel i is at ``s_i(t) = S0 + speed * t - OFF_i``; its height is linearly interpolated and its
time derivative is ``speed * slope``. Outside the profile the end value is held (slope 0).
The rear wheels run on the same track as the front ones, delayed by ``wheelbase / speed``.

ISO 8608: displacement PSD ``G_d(n) = G_d(n0) (n / n0)^-w``, n0 = 0.1 cycles/m, w = 2, class
geometric means A..E = 16, 64, 256, 1024, 4096 e-6 m^3; class limits are a factor 2 either side.
The profile is synthesised as a sum of sinusoids (inverse FFT) with the exact ISO amplitude at
every spatial frequency bin in ``[n_min, n_max]`` and a random phase (seeded).

Left/right coherence: the right track is ``gamma(n) * left + sqrt(1 - gamma^2) * independent``
per frequency bin, both with the ISO amplitude, so each track has the ISO PSD in expectation and
the amplitude coherence is ``gamma(n) = exp(-coherence_decay * n * track_m)`` (long waves are
common to both tracks, short ones independent; a simple model in the spirit of Bogsjo 2007,
not calibrated against measurements). Defaults give gamma ~ 0.9 at 0.05 cycles/m and
~ 0.1 at 1 cycle/m.

Start: the profile is zero up to the front axle's start position plus 1 m and rises with a
raised-cosine taper over ``taper_m`` so the car starts at rest in static equilibrium.
"""

from __future__ import annotations

import math

import numpy as np

from affosmc.firmware_model.kernel import kernel

R_DX = 0
R_SPEED = 1
R_N = 2
R_S0 = 3
R_OFF = 4  # 4 values, FL FR RL RR
R_HDR = 8  # first sample

ISO_N0 = 0.1  # cycles/m
ISO_WAVINESS = 2.0
ISO_CLASS_GD = {  # G_d(n0), m^3, geometric mean of each class
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
}
KINDS = ("flat", "A", "B", "C", "D", "E", "bump", "pothole")


def iso8608_psd(n_cpm: np.ndarray, road_class: str) -> np.ndarray:
    """ISO 8608 displacement PSD G_d(n) (m^3) of a class's geometric mean."""
    gd0 = ISO_CLASS_GD[road_class.upper()]
    return gd0 * (np.asarray(n_cpm, dtype=np.float64) / ISO_N0) ** (-ISO_WAVINESS)


def _assemble(dx_m: float, speed_mps: float, wheelbase_m: float, s0_m: float,
              left: np.ndarray | None, right: np.ndarray | None, n: int = 0) -> np.ndarray:
    """The road array of the two tracks; with ``left`` and ``right`` None, of ``n`` samples a track
    with the tracks left for the caller to write."""
    if left is not None and right is not None:
        n = left.size
    road = np.empty(R_HDR + 2 * n)
    road[R_DX] = dx_m
    road[R_SPEED] = speed_mps
    road[R_N] = n
    road[R_S0] = s0_m
    road[R_OFF:R_OFF + 4] = (0.0, 0.0, wheelbase_m, wheelbase_m)
    if left is not None and right is not None:
        road[R_HDR:R_HDR + n] = left
        road[R_HDR + n:] = right
    return road


def flat_road(speed_mps: float = 0.0, wheelbase_m: float = 2.73) -> np.ndarray:
    """A road of zero height everywhere."""
    z = np.zeros(2)
    return _assemble(1.0, speed_mps, wheelbase_m, wheelbase_m, z, z)


def _iso_tracks(n_samples: int, dx_m: float, road_class: str, rng: np.random.Generator,
                n_min: float, n_max: float, track_m: float, coherence_decay: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """The left and right profiles (``n_fft`` samples each; the first ``n_samples`` are the road)."""
    n_fft = 1 << max(math.ceil(math.log2(max(n_samples, 2.0 / (n_min * dx_m)))), 4)
    n_bins = n_fft // 2 + 1
    n_cpm = np.arange(n_bins) / (n_fft * dx_m)
    dn = 1.0 / (n_fft * dx_m)
    # The band [n_min, n_max] is one run of bins (n_cpm rises); only its bins carry an amplitude,
    # the spectrum is zero elsewhere (no phase computed there).
    inside = np.flatnonzero((n_cpm >= n_min) & (n_cpm <= n_max))
    band = slice(int(inside[0]), int(inside[-1]) + 1) if inside.size else slice(0, 0)
    u1, u2 = _band_phases(rng, n_bins, band)
    nb = n_cpm[band]
    amp = np.sqrt(2.0 * iso8608_psd(nb, road_class) * dn)  # sinusoid amplitude
    ph1 = np.exp(2j * np.pi * u1)
    ph2 = np.exp(2j * np.pi * u2)
    gamma = np.exp(-coherence_decay * nb * track_m)
    scale = n_fft / 2.0  # irfft(c)[m] = sum_k |c_k| cos(...) * 2 / n_fft
    spectra = np.zeros((2, n_bins), dtype=np.complex128)
    spectra[0, band] = (amp * ph1) * scale
    spectra[1, band] = (amp * (gamma * ph1 + np.sqrt(1.0 - gamma**2) * ph2)) * scale
    tracks = np.fft.irfft(spectra, n=n_fft, axis=-1)
    return tracks[0], tracks[1]


def _band_phases(rng: np.random.Generator, n_bins: int, band: slice) -> tuple[np.ndarray, np.ndarray]:
    """The uniform draws of the band's bins of each track, out of a draw for every bin of both tracks
    (``rng.random(2 * n_bins)``: track 1's bins, then track 2's). Only the band's are made: PCG64 (the
    generator of ``default_rng``) skips the others by advancing its state, one step a double, so the
    numbers are the same and the generator ends where drawing them all would leave it."""
    bits = rng.bit_generator
    if not isinstance(bits, np.random.PCG64):
        phases = rng.random(2 * n_bins)
        return phases[:n_bins][band], phases[n_bins:][band]
    lo, hi = band.start, band.stop
    bits.advance(lo)
    u1 = rng.random(hi - lo)
    bits.advance(n_bins - hi + lo)
    u2 = rng.random(hi - lo)
    bits.advance(n_bins - hi)
    return u1, u2


def _cosine(s: np.ndarray, start_m: float, length_m: float, height_m: float) -> np.ndarray:
    u = (s - start_m) / length_m
    inside = (u >= 0.0) & (u <= 1.0)
    return np.where(inside, 0.5 * height_m * (1.0 - np.cos(2.0 * np.pi * u)), 0.0)


#: A bump or pothole reaches the front axle this long after the settling time that the metrics
#: leave out, so the event is measured (s).
EVENT_AFTER_SETTLE_S = 1.0


def scenario_road(kind: str, speed_mps: float, duration_s: float, seed: int, wheelbase_m: float,
                  settle_s: float) -> np.ndarray:
    """The road of a run (simulator and emulator alike): ``duration_s`` + 1 s of profile, an event
    placed ``EVENT_AFTER_SETTLE_S`` after ``settle_s``."""
    return make_road(kind, speed_mps, duration_s + 1.0, seed, wheelbase_m,
                     event_time_s=settle_s + EVENT_AFTER_SETTLE_S)


def make_road(kind: str, speed_mps: float, duration_s: float, seed: int, wheelbase_m: float,
              dx_m: float = 0.01, n_min: float = 0.01, n_max: float = 10.0,
              track_m: float = 1.49, coherence_decay: float = 1.5, taper_m: float = 10.0,
              event_time_s: float = 1.0, bump_height_m: float = 0.05, bump_length_m: float = 0.5,
              pothole_depth_m: float = 0.04, pothole_length_m: float = 0.4,
              pothole_side: str = "left") -> np.ndarray:
    """Road array (layout in the module docstring) for ``duration_s`` at ``speed_mps``.

    ``kind``: "flat", an ISO 8608 class "A".."E" (also "iso_c" etc.), "bump" (cosine bump of
    ``bump_height_m`` over ``bump_length_m`` on both tracks) or "pothole" (cosine dip of
    ``pothole_depth_m`` over ``pothole_length_m`` on ``pothole_side`` only). Events are placed
    where the front axle is at ``event_time_s``. ``seed`` drives the random phases.
    """
    k = kind.strip()
    if k.lower().startswith("iso_"):
        k = k[4:]
    k_up = k.upper()
    if k.lower() not in ("flat", "bump", "pothole") and k_up not in ISO_CLASS_GD:
        raise ValueError(f"road kind {kind!r} unknown; expected one of {', '.join(KINDS)}")
    if speed_mps < 0.0 or duration_s < 0.0 or dx_m <= 0.0 or wheelbase_m <= 0.0:
        raise ValueError("road: speed_mps, duration_s >= 0 and dx_m, wheelbase_m > 0 required")
    if k.lower() == "flat":
        return flat_road(speed_mps, wheelbase_m)
    s0 = wheelbase_m
    n = math.ceil((s0 + speed_mps * duration_s + 2.0) / dx_m) + 2
    if k.lower() in ("bump", "pothole"):
        s = np.arange(n) * dx_m
        if speed_mps <= 0.0:
            raise ValueError("road: bump/pothole need speed_mps > 0")
        start = s0 + speed_mps * event_time_s
        if k.lower() == "bump":
            left = _cosine(s, start, bump_length_m, bump_height_m)
            right = left.copy()
        else:
            dip = _cosine(s, start, pothole_length_m, -pothole_depth_m)
            if pothole_side not in ("left", "right"):
                raise ValueError("road: pothole_side must be 'left' or 'right'")
            left, right = (dip, np.zeros(n)) if pothole_side == "left" else (np.zeros(n), dip)
        return _assemble(dx_m, speed_mps, wheelbase_m, s0, left, right)
    rng = np.random.default_rng(seed)
    left, right = _iso_tracks(n, dx_m, k_up, rng, n_min, n_max, track_m, coherence_decay)
    # The start taper is 1 (exactly: 0.5 (1 - cos pi)) from the first u = 1 on, where the profile is
    # copied; u (rising with s) is computed up to there only.
    ramp = min(n, math.ceil((s0 + 1.0 + taper_m) / dx_m) + 2)
    u = np.clip((np.arange(ramp) * dx_m - (s0 + 1.0)) / taper_m, 0.0, 1.0)
    if ramp < n and u[-1] < 1.0:  # rounding kept u below 1 up to here: the whole profile then
        u = np.clip((np.arange(n) * dx_m - (s0 + 1.0)) / taper_m, 0.0, 1.0)
    ramp = int(np.searchsorted(u, 1.0))
    taper = 0.5 * (1.0 - np.cos(np.pi * u[:ramp]))
    road = _assemble(dx_m, speed_mps, wheelbase_m, s0, None, None, n)
    for track, profile in enumerate((left, right)):
        first = R_HDR + track * n
        np.multiply(profile[:ramp], taper, out=road[first:first + ramp])
        road[first + ramp:first + n] = profile[ramp:n]
    return road


@kernel
def road_track_height(road: np.ndarray, track: int, s_m: float) -> tuple[float, float]:
    """Height (m) and slope dz/ds of ``track`` (0 left, 1 right) at distance ``s_m``."""
    dx = road[R_DX]
    n = int(road[R_N])
    base = R_HDR + track * n
    q = s_m / dx
    if q <= 0.0:
        return road[base], 0.0
    k = int(q)
    if k >= n - 1:
        return road[base + n - 1], 0.0
    h0 = road[base + k]
    h1 = road[base + k + 1]
    return h0 + (q - k) * (h1 - h0), (h1 - h0) / dx


@kernel
def road_at_wheel(road: np.ndarray, wheel: int, t_s: float) -> tuple[float, float]:
    """Road height (m) and its time derivative (m/s) under wheel 0..3 at time ``t_s``."""
    v = road[R_SPEED]
    s = road[R_S0] + v * t_s - road[R_OFF + wheel]
    h, slope = road_track_height(road, wheel & 1, s)
    return h, v * slope


def road_heights(road: np.ndarray, track: int, s_m: np.ndarray) -> np.ndarray:
    """Heights (m) of ``track`` (0 left, 1 right) at the distances ``s_m`` (for tests/plots)."""
    s = np.asarray(s_m, dtype=np.float64)
    out = np.empty(s.size)
    for j in range(s.size):
        out[j] = road_track_height(road, track, float(s.flat[j]))[0]
    return out.reshape(s.shape)


def road_tracks(road: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distances s (m) and the left and right raw profiles (views into ``road``)."""
    n = int(road[R_N])
    s = np.arange(n) * road[R_DX]
    return s, road[R_HDR:R_HDR + n], road[R_HDR + n:R_HDR + 2 * n]
