"""The rear axle's preview (policy.rear_preview_at, rear_plan): the rear wheels run on the front wheels' tracks."""

import itertools

import numpy as np
import pytest
from step_drive import NOMINAL

from affosmc.base.laws import make_params
from affosmc.firmware_model import layout as L
from affosmc.firmware_model import phi, step
from affosmc.firmware_model.policy import rear_plan, rear_preview_at

WHEELBASE_M = 1.1 - -1.63
DT_S = 0.002
PLAN = {"bus_speed": 1.0, "rear_preview_lead_s": 0.01, "rear_preview_plan": 8.0, "rear_preview_switch_n": 60.0}


def _run(p: np.ndarray, n: int, speed_mps: float, seed: int = 3) -> tuple[np.ndarray, ...]:
    """``n`` calls of the step: front strokes a random road, the rear ones the same road a wheelbase later; the
    actuator follows one step a call. Returns the commands, the power (W) and the front corners' S_SDOT_MPS
    per call, and the state after the last call."""
    delay = max(round(WHEELBASE_M / speed_mps / DT_S), 1) if speed_mps > 0.0 else 100
    rng = np.random.default_rng(seed)
    road = np.cumsum(rng.normal(0.0, 2e-4, (n + delay, 2)), axis=0)
    road -= np.convolve(road[:, 0], np.ones(100) / 100, "same")[:, None]
    inp, _, st, out = L.empty_arrays()
    steps = np.empty((n, 4))
    power = np.empty((n, 4))
    front_sdot = np.empty((n, 2))
    actual = np.full(4, 0.0)
    for i in range(n):
        t = i * DT_S
        inp[:, L.IN_STROKE_M] = [road[i + delay, 0], road[i + delay, 1], road[i, 0], road[i, 1]]
        inp[:, L.IN_ACCEL_MPS2] = 3.0 * np.sin(2 * np.pi * 1.3 * t + np.arange(4)) + rng.normal(0.0, 0.3, 4)
        inp[:, L.IN_VALID] = 1.0
        inp[:, L.IN_ACTUAL_STEP] = actual
        inp[:, L.IN_SPEED_MPS] = speed_mps
        step(t, DT_S, inp, p, st, out)
        steps[i] = out[:, L.OUT_STEP]
        power[i] = out[:, L.OUT_FORCE_N] * out[:, L.OUT_SDOT_MPS]
        front_sdot[i] = st[0:2, L.S_SDOT_MPS]
        actual += np.clip(out[:, L.OUT_STEP] - actual, -1.0, 1.0)
    return steps, power, front_sdot, st


@pytest.mark.numerics
@pytest.mark.parametrize("speed_kmh", [10.0, 40.0, 80.0])
def test_the_preview_is_the_front_stroke_rate_a_wheelbase_earlier(speed_kmh: float) -> None:
    speed = speed_kmh / 3.6
    p = make_params("skyhook", NOMINAL, PLAN)
    n = round(1.3 / DT_S)
    _, _, front, st = _run(p, n, speed)
    for ahead_s in (0.0, 0.01, 0.037):
        back = (WHEELBASE_M / speed - ahead_s) / DT_S  # samples before the last call
        i = n - 1 - back
        lo = int(np.floor(i))
        w = i - lo
        for k in (2, 3):
            want = (1.0 - w) * front[lo, k - 2] + w * front[lo + 1, k - 2]
            assert rear_preview_at(k, p, st, DT_S, ahead_s) == pytest.approx(want, rel=1e-9, abs=1e-12)
    assert np.isnan(rear_preview_at(0, p, st, DT_S, 0.01)), "a front corner has no preview"
    assert np.isnan(rear_preview_at(2, p, st, DT_S, WHEELBASE_M / speed + 0.01)), "beyond the delay"


@pytest.mark.numerics
def test_no_preview_without_a_speed_or_before_the_buffer_holds_the_delay() -> None:
    p = make_params("skyhook", NOMINAL, PLAN)
    _, _, _, st = _run(p, 300, 0.0)
    assert np.isnan(rear_preview_at(2, p, st, DT_S, 0.01)), "speed unknown"
    speed = 10.0 / 3.6  # the delay (0.98 s) is longer than the 0.6 s of samples
    _, _, _, st = _run(p, 300, speed)
    assert np.isnan(rear_preview_at(2, p, st, DT_S, 0.01))
    slow = 5.0 / 3.6  # the delay (1.97 s) is longer than the buffer
    _, _, _, st = _run(p, round(2.5 / DT_S), slow)
    assert np.isnan(rear_preview_at(3, p, st, DT_S, 0.01))


def _brute(forces: np.ndarray, want: float, now: int, lam2: float, lo: int, cmd: int) -> tuple[float, int]:
    """Least cost over every sequence of moves -1/0/+1 from ``now`` and the step of stage ``cmd`` (ties: the
    first found in the order of the planner's backtrack does not matter for the cost)."""
    best = (np.inf, -1)
    for moves in itertools.product((-1, 0, 1), repeat=forces.shape[0]):
        seq = now + np.cumsum(moves)
        if seq.min() < 0 or seq.max() > 8:
            continue
        cost = sum((forces[j, seq[j]] - want) ** 2 + (1e12 if seq[j] < lo else 0.0) for j in range(len(seq)))
        cost += lam2 * np.abs(moves).sum()
        if cost < best[0]:
            best = (cost, int(seq[cmd]))
    return best


@pytest.mark.numerics
@pytest.mark.parametrize("case", range(12))
def test_the_planner_finds_the_least_cost_sequence(case: int) -> None:
    """Against every sequence of four stages: the planner's commanded step belongs to a least-cost sequence."""
    rng = np.random.default_rng(case)
    n_st = 4
    lam = float(rng.choice([0.0, 30.0, 120.0]))
    lo = int(rng.choice([0, 0, 3]))
    now = int(rng.integers(0, 9))
    cmd = int(rng.integers(0, n_st))
    p = make_params("skyhook", NOMINAL, {**PLAN, "rear_preview_plan": float(n_st), "rear_preview_switch_n": lam,
                                          "rear_preview_cmd": float(cmd), "rear_preview_lead_s": 0.0})
    _, _, _, st = _run(p, round(0.9 / DT_S), 40.0 / 3.6, seed=case)
    t_step = p[2, L.P_STEP_TIME_S]
    r = p[2, L.P_RATIO]
    v = np.array([rear_preview_at(2, p, st, DT_S, j * t_step) for j in range(n_st)])
    assert np.all(np.isfinite(v))
    forces = np.array([[r * phi(float(s), vj) for s in range(9)] for vj in v])
    want = float(rng.normal(0.0, 1.5)) * float(np.abs(forces).mean())
    planned = rear_plan(2, p, st, DT_S, want, now, lo)
    cost, _ = _brute(forces, want, now, lam * lam, lo, cmd)
    # the planned step is the stage-cmd step of some sequence of the least cost
    ok = False
    for moves in itertools.product((-1, 0, 1), repeat=n_st):
        seq = now + np.cumsum(moves)
        if seq.min() < 0 or seq.max() > 8 or seq[cmd] != planned:
            continue
        c = sum((forces[j, seq[j]] - want) ** 2 + (1e12 if seq[j] < lo else 0.0) for j in range(n_st))
        c += lam * lam * np.abs(moves).sum()
        if c <= cost * (1.0 + 1e-12) + 1e-9:
            ok = True
            break
    assert ok, (planned, cost)
    assert abs(planned - now) <= cmd + 1, "one move a stage"


@pytest.mark.numerics
@pytest.mark.parametrize("gains", [PLAN, {**PLAN, "rear_preview_plan": 0.0, "rear_preview_switch_n": 0.0}])
def test_with_the_preview_the_law_commands_in_range_passive_and_differently(gains: dict[str, float]) -> None:
    """The planner (and the clip at the previewed speed) change only the rear corners' commands, in 0..8 and
    passive; the front corners command as without them."""
    base = make_params("skyhook", NOMINAL, {})  # the speed schedules nothing else
    p = make_params("skyhook", NOMINAL, gains)
    n = round(2.0 / DT_S)
    steps0, _, _, _ = _run(base, n, 40.0 / 3.6)
    steps, power, _, _ = _run(p, n, 40.0 / 3.6)
    assert np.all((steps >= 0) & (steps <= 8)) and np.all(steps == np.round(steps))
    assert np.all(power >= 0.0), "the commanded force never opposes the piston speed"
    np.testing.assert_array_equal(steps[:, :2], steps0[:, :2])
    assert np.any(steps[:, 2:] != steps0[:, 2:])


@pytest.mark.numerics
def test_the_planner_stays_off_a_loaded_car_when_asked() -> None:
    """rear_preview_load_max 0: on a car the guard reads as loaded the rear commands as without the planner."""
    gains = {**PLAN, "guard_sag_m": 0.02, "rear_preview_load_max": 0.0}
    base = make_params("skyhook", NOMINAL, {"guard_sag_m": 0.02})
    p = make_params("skyhook", NOMINAL, gains)
    n = round(2.0 / DT_S)

    def loaded(params: np.ndarray) -> np.ndarray:
        inp, _, st, out = L.empty_arrays()
        rng = np.random.default_rng(1)
        steps = np.empty((n, 4))
        for i in range(n):
            t = i * DT_S
            inp[:, L.IN_STROKE_M] = -0.04 + 0.004 * np.sin(2 * np.pi * 9.0 * t + np.arange(4))
            inp[:, L.IN_ACCEL_MPS2] = 3.0 * np.sin(2 * np.pi * 1.3 * t + np.arange(4)) + rng.normal(0.0, 0.3, 4)
            inp[:, L.IN_VALID] = 1.0
            inp[:, L.IN_ACTUAL_STEP] = -1.0
            inp[:, L.IN_SPEED_MPS] = 11.1
            step(t, DT_S, inp, params, st, out)
            steps[i] = out[:, L.OUT_STEP]
        assert st[2, L.S_GUARD_LOAD] == 1.0
        return steps

    np.testing.assert_array_equal(loaded(p), loaded(base))


@pytest.mark.parametrize(("gains", "message"), [
    ({"rear_preview_lead_s": 0.01}, "gains.rear_preview_lead_s: needs a speed"),
    ({"bus_speed": 1.0, "rear_preview_plan": 8.5}, "gains.rear_preview_plan: must be a whole number"),
    ({"bus_speed": 1.0, "rear_preview_plan": 17.0}, "gains.rear_preview_plan: must be a whole number"),
    ({"bus_speed": 1.0, "rear_preview_plan": 4.0, "rear_preview_cmd": 4.0}, "gains.rear_preview_cmd: must be a stage"),
    ({"bus_speed": 1.0, "rear_preview_plan": 4.0, "rear_preview_load_max": 2.0}, "gains.rear_preview_load_max"),
])
def test_make_params_checks_the_rear_preview(gains: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        make_params("skyhook", NOMINAL, gains)
    nominal = {k: v for k, v in NOMINAL.items() if k not in ("x_fwd_m", "y_left_m")}
    with pytest.raises(ValueError, match="the wheelbase"):
        make_params("skyhook", nominal, {"bus_speed": 1.0, "rear_preview_lead_s": 0.01})


@pytest.mark.numerics
def test_a_skipped_sample_set_or_an_invalid_front_empties_the_buffer() -> None:
    """The buffer's samples are evenly spaced: a call two periods after the last (a set skipped) or a front
    corner's invalid input starts it again, and the preview is off until it holds the delay again."""
    p = make_params("skyhook", NOMINAL, PLAN)
    speed = 40.0 / 3.6
    _, _, _, st = _run(p, 400, speed)
    assert np.isfinite(rear_preview_at(2, p, st, DT_S, 0.01))
    inp, _, _, out = L.empty_arrays()
    inp[:, L.IN_VALID] = 1.0
    inp[:, L.IN_ACTUAL_STEP] = -1.0
    inp[:, L.IN_SPEED_MPS] = speed
    for dt, valid in ((2.0 * DT_S, [1.0, 1.0, 1.0, 1.0]), (DT_S, [1.0, 0.0, 1.0, 1.0])):
        again = st.copy()
        inp[:, L.IN_VALID] = valid
        step(1.0, dt, inp, p, again, out)
        assert again[1, L.S_RP_HEAD] <= 1.0
        assert np.isnan(rear_preview_at(2, p, again, DT_S, 0.01))


@pytest.mark.numerics
def test_the_planner_stays_off_below_its_excitation() -> None:
    """rear_preview_exc_mps2 above every excitation of the run: the rear commands as without the planner."""
    n = round(2.0 / DT_S)
    base, _, _, _ = _run(make_params("skyhook", NOMINAL, {}), n, 40.0 / 3.6)
    off, _, _, _ = _run(make_params("skyhook", NOMINAL, {**PLAN, "rear_preview_exc_mps2": 100.0}), n, 40.0 / 3.6)
    on, _, _, _ = _run(make_params("skyhook", NOMINAL, {**PLAN, "rear_preview_exc_mps2": 0.5}), n, 40.0 / 3.6)
    np.testing.assert_array_equal(off, base)
    assert np.any(on[:, 2:] != base[:, 2:])
