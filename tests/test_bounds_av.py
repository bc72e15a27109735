"""Offline bounds (active-skyhook, ideal-semi-active) and the ISO 2631-1 vibration total value."""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest

from affosmc import cli
from affosmc.base.config import ConfigError
from affosmc.base.laws import BOUNDS, CONTROLLERS
from affosmc.base.laws import ONLINE as DAEMON_LAWS
from affosmc.daemon.settings import parse_settings
from affosmc.emulator import plant as P
from affosmc.emulator.road import flat_road
from affosmc.emulator.scenario import Scenario
from affosmc.firmware_model.damper_map import phi
from affosmc.tools import metrics as m
from affosmc.tools.sim import run_study, simulate

# ------------------------------------------------------------------ the ideal continuous damper


@pytest.mark.numerics
def test_ideal_damper_gives_the_wanted_force_inside_the_envelope_and_never_pushes() -> None:
    for v in (-0.6, -0.1, -0.02, 0.01, 0.05, 0.3, 1.2):
        forces = np.array([phi(float(k), v) for k in range(9)])
        lo = forces[np.argmin(np.abs(forces))]
        hi = forces[np.argmax(np.abs(forces))]
        mid = 0.5 * (lo + hi)
        assert P.ideal_semi_active_force(mid, v) == mid  # continuous: any force inside the envelope
        assert P.ideal_semi_active_force(-mid, v) == lo  # opposing the piston speed: softest
        assert P.ideal_semi_active_force(10 * hi, v) == hi
        assert P.ideal_semi_active_force(0.1 * lo, v) == lo
        for f in np.linspace(-3 * abs(hi), 3 * abs(hi), 31):
            assert P.ideal_semi_active_force(float(f), v) * v >= 0.0  # passive: never against the speed


@pytest.mark.numerics
@pytest.mark.parametrize("mask", [P.SEMI_IDEAL_ALL, P.SEMI_IDEAL_FRONT, P.SEMI_IDEAL_REAR])
def test_plant_in_ideal_mode_applies_the_clipped_force_without_the_valve(mask: float) -> None:
    """The corners of the mask (all four: ideal-semi-active; one axle: the gap budget's axle cases) give the wanted
    force whatever their valve; the others their valve's."""
    p = P.build_plant_params(P.load_vehicle())
    p[P.P_SEMI_IDEAL] = mask
    p[P.P_FC:P.P_FC + 4] = 0.0
    x = P.make_state(8.0)  # valves at the hardest step: ignored by the ideal corners
    x[P.X_VZ] = 0.2  # body moving up: rebound at every corner
    u = P.make_input(8.0)
    y = P.make_output()
    r = p[P.P_R]
    v = r * 0.2
    want_piston = 0.5 * (phi(0.0, v) + phi(8.0, v))
    u[:, P.U_ACTIVE_N] = r * want_piston
    P.plant_outputs(0.0, u, (p, flat_road()), x, y)
    ideal = [bool(int(mask) >> i & 1) for i in range(4)]
    assert sum(ideal) == (4 if mask == P.SEMI_IDEAL_ALL else 2)
    for i in range(4):
        expected = want_piston if ideal[i] else phi(8.0, v)
        assert y[P.Y_FDAMPER + i] == pytest.approx(expected, rel=1e-12)


def test_bounds_are_flagged_in_every_json_row() -> None:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(["sim", "--controller", "skyhook,ideal-semi-active,active-skyhook,passive-soft",
                       "--speed", "20", "--duration", "5", "--json"])
    assert rc == 0
    rows = json.loads(buf.getvalue())["results"]
    flags = {r["controller"]: r["bound"] for r in rows}
    assert flags == {"skyhook": False, "ideal-semi-active": True, "active-skyhook": True, "passive-soft": False}
    for r in rows:
        assert r["gap_closed_av"] is not None and r["av_mps2"] > 0.0


def test_ideal_semi_active_sits_between_the_stepper_law_and_the_active_bound() -> None:
    rows, _ = run_study(["skyhook", "ideal-semi-active", "active-skyhook"],
                        Scenario(duration_s=12.0, speeds_kmh=(10.0,)))
    by = {r["controller"]: r for r in rows}
    assert by["ideal-semi-active"]["steps_per_s"] == 0.0  # no stepper: the valve never moves
    assert by["skyhook"]["heave_rms_mps2"] > by["ideal-semi-active"]["heave_rms_mps2"]
    assert by["ideal-semi-active"]["heave_rms_mps2"] > by["active-skyhook"]["heave_rms_mps2"]


def test_seeded_bound_runs_reproduce_exactly() -> None:
    sc = Scenario(duration_s=3.0, seed=4, settle_s=0.5, road="E", load_kg=2000.0)
    a, ta = simulate("ideal-semi-active", 40.0, sc)
    b, tb = simulate("ideal-semi-active", 40.0, sc)
    np.testing.assert_array_equal(ta.heave_mps2, tb.heave_mps2)
    assert a == b


def test_daemon_and_bench_refuse_the_bounds(capsys: pytest.CaptureFixture[str]) -> None:
    assert set(BOUNDS) <= set(CONTROLLERS)
    assert not set(BOUNDS) & set(DAEMON_LAWS)
    for law in BOUNDS:
        with pytest.raises(ConfigError) as exc:
            parse_settings({"bus": {"interface": "virtual", "channel": "x"}, "controller": {"law": law}})
        assert "controller.law" in str(exc.value.path)
        assert cli.main(["bench", "--controller", law, "--duration", "5"]) == 2
        assert "offline bound" in capsys.readouterr().err


# ------------------------------------------------------------------ a_v


@pytest.mark.numerics
def test_vibration_total_value_matches_a_hand_computation() -> None:
    fs = 500.0
    t = np.arange(int(60 * fs)) / fs
    heave = 1.0 * np.sin(2 * np.pi * 5.0 * t)
    roll = 0.5 * np.sin(2 * np.pi * 2.0 * t)
    pitch = 0.3 * np.sin(2 * np.pi * 1.0 * t)
    n = t.size
    out = m.ride_metrics(heave, roll, pitch, np.zeros((n, 4)), np.zeros((n, 4)), np.full(4, 3000.0),
                         np.zeros((n, 4)), None, fs, settle_s=5.0)
    wk5 = float(m.weighting_magnitude("Wk", 5.0)[0])
    we2 = float(m.weighting_magnitude("We", 2.0)[0])
    we1 = float(m.weighting_magnitude("We", 1.0)[0])
    # by hand: the RMS of a sine is its amplitude / sqrt 2, times the weighting's gain there
    a_wz, a_wr, a_wp = wk5 / math.sqrt(2), 0.5 * we2 / math.sqrt(2), 0.3 * we1 / math.sqrt(2)
    assert out["heave_wk_rms_mps2"] == pytest.approx(a_wz, rel=0.01)
    assert out["roll_we_rms_radps2"] == pytest.approx(a_wr, rel=0.01)
    assert out["pitch_we_rms_radps2"] == pytest.approx(a_wp, rel=0.01)
    hand = math.sqrt(a_wz ** 2 + (0.63 * a_wr) ** 2 + (0.40 * a_wp) ** 2)
    assert out["av_mps2"] == pytest.approx(hand, rel=0.01)


def test_gap_closed_av_from_the_best_passive_and_the_active_bound() -> None:
    rows = [{"controller": "passive-soft", "speed_kmh": 10, "road": "D", "av_mps2": 1.0},
            {"controller": "passive-hard", "speed_kmh": 10, "road": "D", "av_mps2": 1.2},
            {"controller": "active-skyhook", "speed_kmh": 10, "road": "D", "av_mps2": 0.6},
            {"controller": "osmc", "speed_kmh": 10, "road": "D", "av_mps2": 0.9}]
    m.fill_gap_closed(rows)
    assert rows[3]["gap_closed_av"] == pytest.approx(0.25)
    assert rows[0]["gap_closed_av"] == 0.0 and rows[2]["gap_closed_av"] == pytest.approx(1.0)
