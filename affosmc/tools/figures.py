"""Paper-style figures (Figs. 9-12) from :class:`affosmc.emulator.trace.RunTrace` records.

matplotlib (the ``bench`` extra) is imported lazily inside the functions with the Agg backend, so
the rest of the package never needs it.
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affosmc.emulator.trace import RunTrace
from affosmc.tools.metrics import welch_psd

CORNER_NAMES = ("front left", "front right", "rear left", "rear right")
# The paper's Fig. 9/11 compare these four; more lines make the time histories unreadable.
FIG_CONTROLLERS = ("passive-soft", "passive-hard", "osmc", "affosmc")
FORMATS = ("png", "svg", "pdf")
RIDE_BAND_HZ = 30.0  # spectra up to here: body and wheel-hop modes, the stepper's reach
SPECTRUM_SEGMENT_S = 2.0  # s per Welch segment: 0.5 Hz resolution
MIN_AVERAGES = 8  # at least this many half-overlapping segments, so the spectra are smooth
SETTLE_S = 2.0  # s at the start that the metrics leave out (Scenario.settle_s)
_AXES = (
    ("heave_mps2", "(a) heave", "heave acc. [m/s²]", "heave PSD [(m/s²)²/Hz]"),
    ("roll_radps2", "(b) roll", "roll acc. [rad/s²]", "roll PSD [(rad/s²)²/Hz]"),
    ("pitch_radps2", "(c) pitch", "pitch acc. [rad/s²]", "pitch PSD [(rad/s²)²/Hz]"),
)


def _write_test(folder: Path, text: str) -> None:
    """ArgumentTypeError unless a file can be made in the existing ``folder`` (``text``: what to name)."""
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".affosmc-write-test-"):
            pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot write into {text}: {exc.strerror or exc}") from None


def new_output_dir(text: str) -> Path:
    """An output folder that is there or can be made, and takes a file; checked, not made (the command
    makes it once the rest of its input is valid)."""
    path = Path(text)
    existing = next(p for p in (path, *path.parents) if p.exists() or p.is_symlink())  # "." exists
    if not existing.is_dir():
        where = "" if existing == path else f" ({existing} is)"
        raise argparse.ArgumentTypeError(f"cannot write into {text}: a file, not a folder{where}")
    _write_test(existing, text)
    return path


def output_dir(text: str) -> Path:
    """An output folder that exists (made here) and takes a file: checked before any run starts."""
    path = new_output_dir(text)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot write into {text}: {exc.strerror or exc}") from None
    _write_test(path, text)
    return path


def output_file(text: str) -> Path:
    """A file that can be written: not a folder, in a folder that is there or can be made (checked, not made)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {text}: a folder, not a file")
    new_output_dir(str(path.parent))
    if path.exists() and not os.access(path, os.W_OK):
        raise argparse.ArgumentTypeError(f"cannot write {text}: permission denied")
    return path



def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["svg.fonttype"] = "none"  # SVG text stays text (searchable, editable)
    return plt


def spectrum(x: np.ndarray, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD over the ride band: 2 s segments, fewer when needed for MIN_AVERAGES of them."""
    n = len(x)
    nperseg = min(int(SPECTRUM_SEGMENT_S * fs_hz), max(2, 2 * n // (MIN_AVERAGES + 1)))
    f, psd = welch_psd(x, fs_hz, nperseg)
    keep = (f > 0) & (f <= RIDE_BAND_HZ) & (psd > 0)
    return f[keep], psd[keep]


def _shade(ax: Any, settle_s: float, spans: Sequence[tuple[float, float]], first: bool) -> None:
    if settle_s > 0:
        ax.axvspan(0.0, settle_s, color="0.85", zorder=0, label="settle (not in the metrics)" if first else None)
    for k, (a, b) in enumerate(spans):
        ax.axvspan(a, b, color="tab:red", alpha=0.2, zorder=0, label="fail-safe" if first and k == 0 else None)


def pick_runs(runs: Sequence[RunTrace], controllers: Sequence[str] | None) -> list[RunTrace]:
    """The runs of ``controllers`` (None: all); every run when none of them is there."""
    if controllers is None:
        return list(runs)
    chosen = [r for r in runs if r.controller in controllers]
    return chosen or list(runs)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower() or "run"


def _speed_tag(speed_kmh: float) -> str:
    return f"{speed_kmh:g}kmh".replace(".", "p")


def plot_response(runs: Sequence[RunTrace], out_dir: str | Path, speed_kmh: float, fmt: str = "png",
                  settle_s: float = SETTLE_S, failsafe_spans: Sequence[tuple[float, float]] = ()) -> list[Path]:
    """Fig. 9/11: heave, roll and pitch of each given run at ``speed_kmh``.

    Writes, per road, a time-history figure (the settle time and ``failsafe_spans`` shaded, in s
    of run time) and a spectra figure (Welch PSD over 0-30 Hz after the settle time, at least
    MIN_AVERAGES segments), each with three panels (heave, roll, pitch) and one line per run.
    Runs at other speeds are ignored. Returns the written paths; raises ValueError when no run
    matches the speed.
    """
    plt = _pyplot()
    selected = [r for r in runs if abs(float(r.speed_kmh) - float(speed_kmh)) < 1e-6]
    if not selected:
        raise ValueError(f"no run at {speed_kmh} km/h")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    roads: dict[str, list[RunTrace]] = {}
    for r in selected:
        roads.setdefault(r.road, []).append(r)
    paths: list[Path] = []
    for road, group in roads.items():
        road_txt = f", road {road}" if road else ", road not recorded"
        stem = f"response_{_slug(road) + '_' if road else ''}{_speed_tag(speed_kmh)}"
        title = f"Response of full vehicle at {speed_kmh:g} km/h{road_txt}"
        paths.append(_time_histories(plt, group, out / f"{stem}_time.{fmt}", title, settle_s, failsafe_spans))
        paths.append(_spectra(plt, group, out / f"{stem}_spectra.{fmt}", title, settle_s))
    return paths


def _time_histories(plt: Any, group: Sequence[RunTrace], path: Path, title: str, settle_s: float,
                    failsafe_spans: Sequence[tuple[float, float]]) -> Path:
    """Heave, roll and pitch over time, one line per run, settle time and fail-safe spans shaded."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8.5), sharex=True, constrained_layout=True)
    for i, (ax, (field, name, ylabel, _)) in enumerate(zip(axes, _AXES, strict=True)):
        _shade(ax, settle_s, failsafe_spans, first=i == 0)
        for r in group:
            ax.plot(r.t_s, getattr(r, field), lw=0.8, label=r.controller or "run")
        ax.set_title(f"{name} response")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    return _save(plt, fig, axes, len(group), "time [s]", f"{title}: time histories", path)


def _spectra(plt: Any, group: Sequence[RunTrace], path: Path, title: str, settle_s: float) -> Path:
    """Welch spectra of heave, roll and pitch after the settle time over the ride band, one line per run."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8.5), sharex=True, constrained_layout=True)
    for ax, (field, name, _, ylabel) in zip(axes, _AXES, strict=True):
        for r in group:
            x = np.asarray(getattr(r, field))[np.asarray(r.t_s) >= settle_s]
            f, psd = spectrum(x, r.fs_hz)
            ax.semilogy(f, psd, lw=0.9, label=r.controller or "run")
        ax.set_title(f"{name} spectrum")
        ax.set_ylabel(ylabel)
        ax.set_xlim(0.0, RIDE_BAND_HZ)
        ax.grid(True, which="both", alpha=0.3)
    suptitle = f"{title}: spectra (Welch, Hann, {SPECTRUM_SEGMENT_S:g} s segments, after the settle time)"
    return _save(plt, fig, axes, len(group), "frequency [Hz]", suptitle, path)


def _save(plt: Any, fig: Any, axes: Any, n_runs: int, xlabel: str, suptitle: str, path: Path) -> Path:
    """A three-panel figure's x label, legend (top panel) and title; written to ``path`` and closed."""
    axes[-1].set_xlabel(xlabel)
    axes[0].legend(loc="upper right", fontsize="small", ncol=min(4, n_runs))
    fig.suptitle(suptitle)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_reference(run: RunTrace, out_dir: str | Path, speed_kmh: float, fmt: str = "png",
                   settle_s: float = SETTLE_S, failsafe_spans: Sequence[tuple[float, float]] = ()) -> list[Path]:
    """Fig. 10/12: body acceleration vs reference-model acceleration at each corner (FL, FR, RL, RR).

    Raises ValueError when the run has no reference-model acceleration.  Returns the written path.
    """
    if run.ref_accel_mps2 is None:
        raise ValueError(f"run {run.controller!r} has no reference-model acceleration")
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    body = np.asarray(run.corner_accel_mps2, dtype=np.float64)
    ref = np.asarray(run.ref_accel_mps2, dtype=np.float64)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True, sharey=True, constrained_layout=True)
    for i, ax in enumerate(axes.flat):
        _shade(ax, settle_s, failsafe_spans, first=i == 0)
        ax.plot(run.t_s, body[:, i], lw=0.8, label="vehicle body")
        ax.plot(run.t_s, ref[:, i], lw=0.8, ls="--", label="reference model")
        ax.set_title(f"({'abcd'[i]}) {CORNER_NAMES[i]}")
        ax.grid(True, alpha=0.3)
        if i % 2 == 0:
            ax.set_ylabel("acceleration [m/s²]")
        if i >= 2:
            ax.set_xlabel("time [s]")
    axes.flat[0].legend(loc="upper right", fontsize="small")
    name = run.controller or "run"
    road_txt = f", road {run.road}" if run.road else ", road not recorded"
    fig.suptitle(f"{name} at {speed_kmh:g} km/h{road_txt}: body vs reference-model acceleration")
    road_part = f"{_slug(run.road)}_" if run.road else ""
    p = out / f"reference_{_slug(name)}_{road_part}{_speed_tag(speed_kmh)}.{fmt}"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return [p]


def write_plots(traces: Sequence[RunTrace], out_dir: str | Path, controllers: Sequence[str] | None = FIG_CONTROLLERS,
                fmt: str = "png", settle_s: float = SETTLE_S,
                failsafe_spans: Sequence[tuple[float, float]] = ()) -> list[str]:
    """Fig. 9/11 per speed for ``controllers`` (None: every run; default the paper's four, every
    run when none of them ran) and Fig. 10/12 for those with a reference model."""
    if fmt not in FORMATS:
        raise ValueError(f"figure format {fmt!r}; one of {', '.join(FORMATS)}")
    paths: list[str] = []
    for speed in sorted({t.speed_kmh for t in traces}):
        at_speed = pick_runs([t for t in traces if t.speed_kmh == speed], controllers)
        paths += [str(p) for p in plot_response(at_speed, out_dir, speed, fmt, settle_s, failsafe_spans)]
        for t in at_speed:
            if t.ref_accel_mps2 is not None:
                paths += [str(p) for p in plot_reference(t, out_dir, speed, fmt, settle_s, failsafe_spans)]
    return paths
