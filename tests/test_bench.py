"""``affosmc bench`` end to end: emulator and daemon as two real processes over the loopback hub."""

from __future__ import annotations

import json
from pathlib import Path

import live_helpers as H
import pytest

from affosmc.cli import main
from affosmc.dbc import registry
from affosmc.emulator.scenario import Scenario
from affosmc.tools import bench, sim
from affosmc.tools.transport import REMOTE, select_transport

SCENARIO = Scenario(duration_s=3.0, speeds_kmh=(20.0,), settle_s=1.0)


# The bound the bench must never see expire: the daemon's sensor timeout over the hub.
SENSOR_TIMEOUT_S = bench.REMOTE_SENSOR_TIMEOUT_PERIODS * registry.spec(registry.SENSOR_ACCEL).cycle_time_s


# The least slow motion on any machine. The bound is 21 ms of scenario time; what breaks it at low
# scales is the machine under the test, not its load: a SCHED_FIFO thread sleeping 1 ms waits up to
# 85.6 and 99.9 ms on this shared virtual machine, idle or busy (the host takes its CPUs: steal
# time; benchmarks/stall_probe.py, docs/testing.md "The bench's slow motion"), and a warm `make
# test` saw a 41.7 ms sensor gap at 1x and a 68 ms one at 3x (13 fail-safe commands each time).
# 5x is a 105 ms bound. Since the other tiers run beside the live tier, its length costs `make
# test` nothing up to theirs.
IDLE_MINIMUM = 5.0
# The least slow motion while other real-time processes run on the machine (another checkout's
# live tier or bench: SCHED_FIFO daemons and emulators at this bench's own priorities): beside
# them the emulator was once queued 26 ms behind other real-time work (a 40.5 ms sensor gap at 1x,
# 14 fail-safe commands) on top of the machine's own stalls: 6x, a 126 ms bound.
FOREIGN_REALTIME_MINIMUM = 6.0


@pytest.fixture(scope="module")
def time_scale() -> float:
    # Measured as the daemon runs (SCHED_FIFO 8, among the other real-time processes on the
    # machine); headroom 10 on the stall: a stall longer than the sensor timeout is a fail-safe
    # command. The CPU share with the live tests' headroom (5): real time from a share of 0.63 of a
    # core at that priority, which only other real-time work takes.
    return H.slow_motion(SENSOR_TIMEOUT_S, headroom=10.0, cpu_headroom=5.0, fifo_priority=bench.DAEMON_FIFO_PRIORITY,
                         minimum=IDLE_MINIMUM, foreign_minimum=FOREIGN_REALTIME_MINIMUM)


def _longest_sensor_gap_s(r: bench.RunResult) -> float:
    """The longest gap between sensor frames of one message on the bus inside the scenario (wall s)."""
    assert r.analysis is not None and r.window_s is not None
    return bench.longest_sensor_gap(r.analysis, *r.window_s)[0]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, time_scale: float) -> dict[str, bench.RunResult]:
    """Both laws on the bench, in slow motion when the machine is loaded (H.slow_motion)."""
    out = tmp_path_factory.mktemp("bench")
    with select_transport(REMOTE) as tr, H.fifo_while(H.RECORDER_FIFO_PRIORITY):
        assert tr.server is not None
        H.set_fifo(tr.server.pid, H.HUB_FIFO_PRIORITY)  # the hub relays every frame, as in the live tests
        # the bench's recorder (a thread of this process, one more client of the hub) inherits it
        results = {c: bench.bench_run(tr, c, 20.0, SCENARIO, out, time_scale=time_scale)
                   for c in ("passive-soft", "affosmc")}
    for r in results.values():  # the margin the pick had, listed at the end of the run
        H.note_run(_longest_sensor_gap_s(r) / time_scale, 1e-6 * r.daemon_stats["latency_max_us"] / time_scale)
    return results


@pytest.mark.slow
@pytest.mark.live
def test_frames_exchanged_none_rejected(runs: dict[str, bench.RunResult]) -> None:
    for name, r in runs.items():
        assert r.exit_codes == {"emulator": 0, "daemon": 0}, name
        st = r.analysis.stats  # type: ignore[union-attr]
        assert st[registry.SENSOR_ACCEL].count >= 1500 and st[registry.SENSOR_STROKE].count >= 1500, name
        assert st[registry.DAMPER_COMMAND].count >= 750, name
        assert all(s.crc_errors == 0 and s.dlc_errors == 0 for s in st.values()), name
        assert sum(r.daemon_stats["rejected"].get(k, 0) for k in r.daemon_stats["rejected"] if k != "foreign") == 0
        assert r.emulator_summary["commands"]["rejected_total"] == 0, name
        assert r.emulator_summary["commands"]["accepted"] > 700, name
        assert r.loop["samples_missed"] == 0, name


@pytest.mark.slow
@pytest.mark.live
def test_commands_are_applied(runs: dict[str, bench.RunResult]) -> None:
    assert runs["affosmc"].row["steps_per_s"] > 5.0  # actual steps (DamperStatus) move
    assert set(runs["passive-soft"].trace.step[-100:].ravel()) == {0.0}  # soft = step 0 at the end


@pytest.mark.slow
@pytest.mark.live
def test_json_keys(runs: dict[str, bench.RunResult], time_scale: float) -> None:
    d = runs["affosmc"].json()
    assert d["transport"] == "remote"
    assert 30.0 < d["busload_percent"] * time_scale < 45.0  # the log's bus load is per wall second
    assert set(d["loop"]) >= {"latency_p50_us", "latency_p99_us", "latency_max_us", "period_jitter_p99_us",
                              "samples_missed", "frames_lost"}
    assert Path(d["log"]).is_file()
    json.dumps(d)


@pytest.mark.slow
@pytest.mark.live
def test_passive_heave_matches_the_simulator(runs: dict[str, bench.RunResult]) -> None:
    """A correctness check of the bench: same physics, same seed, same timing as ``affosmc sim``."""
    r = runs["passive-soft"]
    row, _ = sim.simulate("passive-soft", 20.0, SCENARIO)
    # no daemon sensor timeout in the scenario; if there is one, what the run's records say about it
    assert r.loop["failsafe_commands_in_scenario"] == 0, bench.failsafe_evidence(r)
    assert r.row["heave_rms_mps2"] == pytest.approx(row["heave_rms_mps2"], rel=0.01)


def test_bad_duration_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--controller", "passive-soft", "--duration", "1"])
    assert exc.value.code == 2 and "--duration: must be > 4 s" in capsys.readouterr().err


def test_run_configs_are_valid(tmp_path: Path) -> None:
    from affosmc.daemon.settings import parse_settings
    from affosmc.emulator.settings import parse_settings as parse_emulator

    bus = {"interface": "remote", "channel": "ws://127.0.0.1:1/"}
    d = parse_settings(bench.daemon_config(bus, "affosmc", tmp_path / "s.json"))
    assert d["controller"]["law"] == "affosmc" and d["run"]["stats_file"].endswith("s.json")
    e = parse_emulator(bench.emulator_config(bus, SCENARIO, 20.0, tmp_path / "t.npz"))
    assert e["scenario"]["speed_kmh"] == 20.0 and e["trace_file"].endswith("t.npz") and e["truth"]


def test_verdict_fails_a_clean_run_that_sent_fail_safe_commands(tmp_path: Path) -> None:
    r = bench.RunResult("affosmc", 20.0, tmp_path, REMOTE, row={"heave_rms_mps2": 0.5}, sim_heave_rms_mps2=0.5,
                        loop={"failsafe_commands_in_scenario": 140})
    assert bench.verdict(r, faults_injected=True) == "ok"  # fail-safe is what an injected fault asks for
    v = bench.verdict(r, faults_injected=False)
    assert v.startswith("FAIL-SAFE") and "140" in v
    r.loop["failsafe_commands_in_scenario"] = 0
    assert bench.verdict(r, faults_injected=False) == "ok"
    r.row["heave_rms_mps2"] = 0.6
    assert bench.verdict(r, faults_injected=False).startswith("DEVIATES")
    assert "FAIL-SAFE" in bench.consistency_lines([bench.RunResult(
        "osmc", 10.0, tmp_path, REMOTE, row={"heave_rms_mps2": 0.5}, sim_heave_rms_mps2=0.5,
        loop={"failsafe_commands_in_scenario": 3})])[1]


def test_a_run_whose_log_was_cut_short_is_a_bench_error_not_a_comfort_row(tmp_path: Path) -> None:
    """A run's log shorter than twice the settle time (the recorder stopped early): a BenchError
    naming it (one line, exit 1), never a comfort row without the settle time left out."""
    import numpy as np

    from affosmc.emulator.trace import N_T

    lines = (Path(__file__).parent / "data" / "bench-affosmc-20kmh.log").read_text().splitlines()
    r = bench.RunResult("affosmc", 20.0, tmp_path, REMOTE)
    r.log.write_text("\n".join(lines[:len(lines) // 2]) + "\n")
    (tmp_path / "daemon-stats.json").write_text("{}")
    np.savez(tmp_path / "emulator-trace.npz", trace=np.zeros((2250, N_T)), time=np.arange(2250) * 0.002)
    with pytest.raises(bench.BenchError, match=r"run\.log: no comfort metrics: the log's scenario is .* more than "
                                               r"2 s \(twice the 1 s settle time"):
        bench._evaluate(r, tmp_path / "daemon-stats.json", tmp_path / "emulator-trace.npz", SCENARIO)
