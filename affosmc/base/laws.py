"""The law table: every control law's name and what the rest of the project needs to know of it.

One row per law. The CLI's ``--controller`` choices, the daemon's ``controller.law`` choices,
the ``CtrlMode`` value the daemon sends (checked against the DBC's value table by
``tests/test_laws.py``), the law a log's ``CtrlMode`` names, the passive and reference groups of
the reports and ``gap_closed``, and the firmware's parameter array (``make_params``) all derive
from ``LAWS``. The firmware itself knows only law codes (``firmware_model.layout.LAW_*``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from affosmc.dbc.registry import ControllerMode
from affosmc.firmware_model import layout as L
from affosmc.firmware_model import params as firmware_params


@dataclass(frozen=True)
class Law:
    """One control law."""

    name: str  # the one spelling: CLI, configs, reports
    code: int  # the firmware's law code (params[:, P_LAW])
    mode: ControllerMode | None  # CtrlMode on the bus; None: never runs on the bus
    passive_step: int | None = None  # the fixed step of a passive law
    online: bool = True  # a car can run it (False: ideal actuator, offline simulator only)
    bound: bool = False  # an offline bound (active-skyhook, ideal-semi-active): "bound": true in every row
    has_reference: bool = False  # runs the reference model: reference acceleration and tracking error e
    gains: Mapping[str, float] = field(default_factory=dict)  # tuned gains over DEFAULT_GAINS

    @property
    def passive(self) -> bool:
        return self.passive_step is not None


# The equal-budget search (docs/tuning/grid.md): each family searched by Optuna with the same budget (OSMC and AFFOSMC
# 60 trials each, tuning seeds 101-104, 60 cells, benchmarks/tune_grid.py --optuna); each its own best.
OSMC_ADAPTIVE = {"h_per_s": 3.896, "mu": 924.7, "delta_mps2": 0.5128, "hold_n": 3.041, "hold_rel": 0.2768,
                 "exc_knee_mps2": 1.498, "g_ground": 0.3608}
AFFOSMC_ADAPTIVE = {"h_per_s": 27.27, "mu": 781.4, "delta_mps2": 0.1179, "hold_n": 6.857, "hold_rel": 0.1701,
                    "exc_knee_mps2": 0.5882, "g_ground": 0.4031, "k_max_kg": 1.415, "e_scale_mps2": 0.4524,
                    "k_min_kg": 0.4445}
# The default law: modal skyhook with the excitation schedule, the relative hold and the load-scheduled
# groundhook term (family skyhook-modal-loadground, 30 trials, the lowest objective of every family),
# and the dead zone below 0.6 m/s^2 of body-band excitation (docs/tuning/road-holding-guard.md: the best of a
# scan on the tuning seeds; on seeds 1-8 one a_v miss fewer, nothing new), and the road-holding guard on the
# vehicle speed from the bus (a step floor for a loaded car on a rough road by class and speed; the best of
# the skyhook-bus-speed-sag0 study, tuning seeds 101-108; held out on seeds 201-208, which no choice looked at:
# 5 misses against 7, nothing new, mean a_v +0.0002; on seeds 1-8, which earlier choices in the search did see,
# 3 against 8). With no speed on the bus (unknown) the guard gives no floor. The modal heave gain is lowered to
# 1.0 on a light car (the guard's load factor 0) from 20 to 40 km/h on (docs/tuning/heave-light.md: the adoption
# rule's pick of 16 fixed draws on the tuning seeds; seeds 1-8 2 misses against 3, seeds 201-208 4 against 5,
# nothing new, mean a_v not worse); with the speed unknown the heave gain stays 1.425. A second floor of 5 steps
# for the heaviest load only (from 38.5 mm of static sag: the 2000 kg car, not the 1800 kg one) in a band of
# speeds (full 55-70 km/h, ramps of 7.5 km/h) and of road class (e^2 / v 0.07-0.17 m/s^3: road D, not C or
# E) (docs/tuning/guard-heavy.md: the adoption rule's pick of 26 fixed draws on the tuning seeds; seeds 1-8 1 miss
# against 2, seeds 201-208 2 against 4, nothing new, mean a_v within its paired standard error).
SKYHOOK_ADAPTIVE = {"modal": 1.0, "c_sky_nspm": 4036.0, "hold_n": 7.65, "hold_rel": 0.3044, "exc_knee_mps2": 1.729,
                    "g_heave": 1.425, "g_roll": 0.9402, "g_pitch": 0.9482, "g_ground": 0.4607, "ground_sag_m": 0.02751,
                    "exc_floor_mps2": 0.6, "bus_speed": 1.0, "guard_step": 7.66, "guard_class": 0.3816,
                    "guard_class_span": 0.4736, "guard_speed_mps": 16.84, "guard_speed_span_mps": 8.845,
                    "guard_exc_mps2": 0.5451, "guard_span_mps2": 2.196, "guard_sag_m": 0.01976,
                    "guard_sag0_m": 0.004678, "g_heave_light_drop": 0.425, "g_heave_light_speed_mps": 5.556,
                    "g_heave_light_span_mps": 5.556, "guard_heavy_step": 5.0, "guard_heavy_sag_m": 0.0385,
                    "guard_heavy_speed_mps": 15.28, "guard_heavy_band_mps": 4.17, "guard_heavy_class": 0.07,
                    "guard_heavy_class_band": 0.1}

# The clipped-optimal law: the best of its Optuna searches (tuning seeds 101-104, 60 cells; 141 trials,
# docs/tuning/clipped-optimal.md); c_sky is its fallback while a corner's input is invalid.
CLIPPED_OPTIMAL = {"lqr_w_tyre": 0.008199, "lqr_w_travel": 0.01373, "lqr_w_force": 0.01157, "lqr_c_ref_nspm": 1649.0,
                   "hold_n": 48.09, "hold_rel": 0.3017, "exc_knee_mps2": 1.997, "c_sky_nspm": 4036.0}

# Tuned gains that differ from DEFAULT_GAINS: benchmarks/tune.py, tuning seed 11 (docs/tuning/).
LAWS: tuple[Law, ...] = (
    Law("passive-soft", L.LAW_PASSIVE, ControllerMode.PASSIVE_SOFT, passive_step=0),
    Law("passive-medium", L.LAW_PASSIVE, ControllerMode.PASSIVE_MEDIUM, passive_step=4),
    Law("passive-hard", L.LAW_PASSIVE, ControllerMode.PASSIVE_HARD, passive_step=8),
    Law("skyhook", L.LAW_SKYHOOK, ControllerMode.SKYHOOK, gains={"hold_n": 191.0}),
    Law("sh-add", L.LAW_SH_ADD, ControllerMode.SH_ADD, gains={"hold_n": 201.0}),
    Law("osmc", L.LAW_OSMC, ControllerMode.OSMC, has_reference=True),
    Law("affosmc", L.LAW_AFFOSMC, ControllerMode.AFFOSMC, has_reference=True),
    Law("active-skyhook", L.LAW_ACTIVE_SKYHOOK, None, online=False, bound=True, gains={"c_sky_nspm": 6430.0}),
    # the active reference's force, clipped to passivity, from an ideal continuous damper (the plant
    # clips it at the true piston speed: emulator.plant.ideal_semi_active_force)
    Law("ideal-semi-active", L.LAW_IDEAL_SEMI_ACTIVE, None, online=False, bound=True, gains={"c_sky_nspm": 6430.0}),
    # Beyond the paper (issue #10): the same laws with the command policies of firmware_model/policy.py
    # (excitation schedule, relative hold, modal rebuild, groundhook term), tuned on the grid
    # (benchmarks/tune_grid.py --optuna, tuning seeds 101-104; docs/tuning/grid.md). AFFOSMC gets the
    # same policy space and the same search budget as OSMC.
    Law("skyhook-adaptive", L.LAW_SKYHOOK, ControllerMode.SKYHOOK_ADAPTIVE, gains=SKYHOOK_ADAPTIVE),
    Law("osmc-adaptive", L.LAW_OSMC, ControllerMode.OSMC_ADAPTIVE, has_reference=True, gains=OSMC_ADAPTIVE),
    Law("affosmc-adaptive", L.LAW_AFFOSMC, ControllerMode.AFFOSMC_ADAPTIVE, has_reference=True,
        gains=AFFOSMC_ADAPTIVE),
    # The classic semi-active benchmark (Tseng & Hedrick): the LQR force of the nominal full-vehicle
    # ride model on the state estimated from the eight sensors, clipped to the damper at the present
    # piston speed, through the same command policy (firmware_model/lqr.py, policy.lqr_forces).
    Law("clipped-optimal", L.LAW_CLIPPED_OPTIMAL, ControllerMode.CLIPPED_OPTIMAL, gains=CLIPPED_OPTIMAL),
)
BY_NAME: dict[str, Law] = {law.name: law for law in LAWS}
BY_MODE: dict[int, Law] = {int(law.mode): law for law in LAWS if law.mode is not None}

CONTROLLERS = tuple(law.name for law in LAWS)  # every law: the simulator's choices
ONLINE = tuple(law.name for law in LAWS if law.online)  # the daemon's and the bench's choices
PASSIVE = tuple(law.name for law in LAWS if law.passive)
REFERENCE = "active-skyhook"  # the bound of gap_closed: the ideal actuator
IDEAL_SEMI_ACTIVE = "ideal-semi-active"  # the bound of what passivity alone allows (no steps, no stepper)
BOUNDS = tuple(law.name for law in LAWS if law.bound)  # offline only: never on the bench or in the daemon
HAS_REFERENCE = tuple(law.name for law in LAWS if law.has_reference)
DEFAULT_LAW = "skyhook-adaptive"  # the daemon's default: the grid's winner (issue #10, docs/tuning/grid.md)


def law(name: str) -> Law:
    """The law called ``name``; ValueError naming the choices."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueError(f"controller: unknown law {name!r}; one of {', '.join(CONTROLLERS)}") from None


def law_mode(name: str) -> ControllerMode:
    """The ``CtrlMode`` a car running law ``name`` sends; ValueError for an unknown or offline law."""
    mode = law(name).mode
    if mode is None:
        raise ValueError(f"controller: law {name!r} runs offline only; one of {', '.join(ONLINE)}")
    return mode


def make_params(name: str, nominal: Mapping[str, Sequence[float] | float],
                gains: Mapping[str, float] | None = None) -> np.ndarray:
    """The firmware's parameter array for law ``name``: its tuned gains, then ``gains`` on top."""
    row = law(name)
    return firmware_params.make_params(row.code, nominal, {**row.gains, **(gains or {})},
                                       passive_step=row.passive_step or 0)
