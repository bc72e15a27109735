"""The README's seed-1 evaluation table is what ``affosmc sim`` gives today (it drifted once unnoticed)."""

from __future__ import annotations

import pathlib
import re

import pytest

from affosmc.emulator.scenario import Scenario
from affosmc.tools.sim import run_study

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
COLUMNS = ("heave_rms_mps2", "roll_rms_radps2", "pitch_rms_radps2")


def _table() -> dict[str, list[float]]:
    text = README.read_text()
    start = text.index("| controller | 10 km/h heave | roll | pitch | 20 km/h heave | roll | pitch |")
    rows: dict[str, list[float]] = {}
    for line in text[start:].splitlines()[2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = [float(c) for c in cells[1:]]
    return rows


def test_the_seed_1_table_is_the_simulators() -> None:
    table = _table()
    assert len(table) == 8 and all(re.fullmatch(r"[a-z-]+", name) for name in table)
    rows, _ = run_study(list(table), Scenario(duration_s=60.0, seed=1))
    got = {(r["controller"], r["speed_kmh"]): r for r in rows}
    for name, figures in table.items():
        want = [got[(name, speed)][k] for speed in (10.0, 20.0) for k in COLUMNS]
        assert figures == pytest.approx(want, abs=5e-5), name  # the table's four decimals
