"""Tests of affosmc.tools.figures: the paper-style PNGs are written and non-empty."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from affosmc.base.laws import HAS_REFERENCE
from affosmc.emulator.trace import RunTrace

pytest.importorskip("matplotlib")

from affosmc.tools import figures

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _trace(controller: str, speed: float, amp: float, with_ref: bool = True, road: str = "iso-c") -> RunTrace:
    fs = 200.0
    t = np.arange(int(20 * fs)) / fs
    rng = np.random.default_rng(len(controller))
    heave = amp * np.sin(2 * np.pi * 1.3 * t) + 0.1 * rng.standard_normal(t.size)
    corner = np.stack([heave * (1 + 0.1 * i) for i in range(4)], axis=1)
    return RunTrace(
        t_s=t, heave_mps2=heave, roll_radps2=0.5 * amp * np.sin(2 * np.pi * 1.7 * t),
        pitch_radps2=0.3 * amp * np.sin(2 * np.pi * 2.1 * t), corner_accel_mps2=corner,
        ref_accel_mps2=0.7 * corner if with_ref else None, travel_m=np.zeros((t.size, 4)),
        tyre_force_n=np.zeros((t.size, 4)), static_load_n=np.full(4, 3000.0), step=np.zeros((t.size, 4)),
        error_mps2=None, controller=controller, speed_kmh=speed, road=road,
    )


def _check_png(p: Path) -> None:
    assert p.is_file()
    data = p.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 10_000


def test_plot_response_writes_time_and_spectra(tmp_path: Path) -> None:
    runs = [_trace("passive-soft", 10, 1.0), _trace("passive-hard", 10, 0.8), _trace("affosmc", 10, 0.5),
            _trace("affosmc", 20, 0.7)]
    paths = figures.plot_response(runs, tmp_path / "out", 10)
    assert len(paths) == 2
    assert {p.name for p in paths} == {"response_iso-c_10kmh_time.png", "response_iso-c_10kmh_spectra.png"}
    for p in paths:
        _check_png(p)
    with pytest.raises(ValueError):
        figures.plot_response(runs, tmp_path, 30)


def test_plot_response_one_pair_per_road(tmp_path: Path) -> None:
    runs = [_trace("affosmc", 20, 0.5, road="a"), _trace("affosmc", 20, 0.5, road="b")]
    paths = figures.plot_response(runs, tmp_path, 20)
    assert len(paths) == 4 and len(set(paths)) == 4


def test_plot_reference_writes_png(tmp_path: Path) -> None:
    paths = figures.plot_reference(_trace("affosmc", 20, 0.5), tmp_path, 20)
    assert [p.name for p in paths] == ["reference_affosmc_iso-c_20kmh.png"]
    _check_png(paths[0])
    with pytest.raises(ValueError):
        figures.plot_reference(_trace("osmc", 20, 0.5, with_ref=False), tmp_path, 20)


def test_default_figures_draw_the_papers_four_controllers(tmp_path: Path) -> None:
    names = ("passive-soft", "passive-medium", "passive-hard", "skyhook", "sh-add", "osmc", "affosmc")
    # a reference model only where the law has one, as in a simulator run
    runs = [_trace(n, 10, 0.5 + 0.1 * i, with_ref=n in HAS_REFERENCE) for i, n in enumerate(names)]
    paths = figures.write_plots(runs, tmp_path, fmt="svg")
    time_svg = (tmp_path / "response_iso-c_10kmh_time.svg").read_text()
    for name in figures.FIG_CONTROLLERS:
        assert f">{name}<" in time_svg
    assert ">skyhook<" not in time_svg and ">passive-medium<" not in time_svg
    assert len(paths) == 4 and all(p.endswith(".svg") for p in paths)  # time, spectra, osmc and affosmc references
    every = figures.write_plots(runs, tmp_path / "all", controllers=None, fmt="svg")
    assert ">skyhook<" in Path(every[0]).read_text()


def test_settle_window_failsafe_spans_and_road_in_the_figures(tmp_path: Path) -> None:
    figures.write_plots([_trace("affosmc", 20, 0.5, road="D")], tmp_path, fmt="svg",
                        failsafe_spans=[(5.0, 6.0)])
    text = (tmp_path / "response_d_20kmh_time.svg").read_text()
    assert "settle (not in the metrics)" in text and "fail-safe" in text and "road D" in text
    nameless = figures.write_plots([_trace("affosmc", 20, 0.5, road="")], tmp_path / "n", fmt="svg")
    assert "road not recorded" in Path(nameless[0]).read_text()


def test_spectra_cover_the_ride_band_with_enough_averages() -> None:
    fs = 500.0
    x = np.random.default_rng(1).standard_normal(int(10 * fs))
    f, psd = figures.spectrum(x, fs)
    assert f.max() <= figures.RIDE_BAND_HZ and f.min() > 0 and f.max() > 29.0
    # at least MIN_AVERAGES half-overlapping segments: the white-noise PSD varies little
    assert np.std(psd) / np.mean(psd) < 0.5
    assert len(figures.FORMATS) == 3 and figures.write_plots([], ".", fmt="png") == []
    with pytest.raises(ValueError, match="format"):
        figures.write_plots([], ".", fmt="gif")


@pytest.mark.parametrize("fmt", ["pdf", "png"])
def test_plot_format(fmt: str, tmp_path: Path) -> None:
    paths = figures.write_plots([_trace("osmc", 10, 0.5)], tmp_path, fmt=fmt)
    assert paths and all(p.endswith("." + fmt) and Path(p).stat().st_size > 1000 for p in paths)
