"""The law table: the one list every other place derives from, and its agreement with the DBC."""

from __future__ import annotations

import argparse

import pytest

from affosmc.base import laws
from affosmc.daemon import settings as daemon_settings
from affosmc.dbc import registry
from affosmc.firmware_model import layout as L
from affosmc.tools import inspect, replay, sim

NOMINAL = {"mass_kg": 380.0, "wheel_rate_npm": 22000.0, "ratio": 0.65, "valve_lag_s": 0.01,
           "x_fwd_m": [1.1, 1.1, -1.63, -1.63], "y_left_m": [0.74, -0.74, 0.75, -0.75],  # the modal laws need them
           "arb_rate_npm": [8000.0, 8000.0, 1800.0, 1800.0], "roll_inertia_kgm2": 520.0,
           "pitch_inertia_kgm2": 1850.0}  # the clipped-optimal law's ride model needs these too


def test_mode_values_are_the_dbc_value_table() -> None:
    for message in (registry.DAMPER_COMMAND, registry.CONTROLLER_STATUS):
        msg = registry.message(message)
        choices = {int(v): str(n) for v, n in msg.get_signal_by_name(registry.mode_signal(message)).choices.items()}
        for law in laws.LAWS:
            if law.mode is not None:
                assert choices[int(law.mode)] == law.name.upper().replace("-", "_"), (message, law.name)
        assert {int(v) for v in choices} >= set(laws.BY_MODE)


def test_every_firmware_law_code_has_a_law_and_every_online_law_a_mode() -> None:
    assert {law.code for law in laws.LAWS} == set(L.LAW_CODES)
    assert all((law.mode is not None) == law.online for law in laws.LAWS)
    assert [law.name for law in laws.LAWS if law.bound] == [laws.REFERENCE, laws.IDEAL_SEMI_ACTIVE] == list(laws.BOUNDS)
    assert not any(law.online for law in laws.LAWS if law.bound)  # the bounds run offline only


def test_the_params_carry_the_code_the_passive_step_and_the_tuned_gains() -> None:
    for law in laws.LAWS:
        p = laws.make_params(law.name, NOMINAL)
        assert set(p[:, L.P_LAW]) == {law.code}
        assert set(p[:, L.P_PASSIVE_STEP]) == {law.passive_step or 0}
    assert laws.make_params("skyhook", NOMINAL)[0, L.P_HOLD_N] == laws.law("skyhook").gains["hold_n"]
    assert laws.make_params("skyhook", NOMINAL, {"hold_n": 5.0})[0, L.P_HOLD_N] == 5.0
    with pytest.raises(ValueError, match="unknown law 'magic'"):
        laws.make_params("magic", NOMINAL)
    with pytest.raises(ValueError, match="offline only"):
        laws.law_mode(laws.REFERENCE)


def test_choices_derive_from_the_table() -> None:
    parser = argparse.ArgumentParser()
    sim.add_arguments(parser)
    assert parser.parse_args(["--controller", "all"]).controller == list(laws.CONTROLLERS)
    law_field = daemon_settings.DAEMON_SCHEMA.fields["controller"].fields["law"]
    assert tuple(law_field.choices) == laws.ONLINE and law_field.default == laws.DEFAULT_LAW
    assert laws.REFERENCE not in laws.ONLINE


def test_a_logged_mode_names_its_law() -> None:
    for law in laws.LAWS:
        if law.mode is not None:
            assert laws.BY_MODE[int(law.mode)].name == law.name
    assert inspect.BY_MODE is laws.BY_MODE and replay.BY_MODE is laws.BY_MODE
