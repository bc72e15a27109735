"""The scenario of a run: what the plant does (road, speed, load, model errors, seed).

The offline simulator, the bench and the emulator's ``scenario`` section share it; the
controller always keeps its nominal parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field

SEED_MAX = 2**32 - 1  # seeds of the road phases and the sensor noise: 0..SEED_MAX (numpy's seed range)


@dataclass
class Scenario:
    """What the plant does; the paper's experiment by default (loaded car, model errors)."""

    road: str = "D"
    speeds_kmh: tuple[float, ...] = (10.0, 20.0)
    duration_s: float = 60.0
    seed: int = 1
    load_kg: float = 1800.0  # plant's total mass (curb 1410)
    damper_deviation: float | tuple[float, ...] = -0.10  # plant dampers 10 % weak (or per corner, FL FR RL RR)
    friction_n: float | tuple[float, ...] = 75.0  # N, plant's dry friction per damper (or per corner)
    settle_s: float = 2.0  # start of the run left out of the metrics
    gains: dict[str, float] = field(default_factory=dict)
