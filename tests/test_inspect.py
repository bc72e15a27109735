"""``affosmc inspect``: the committed bench log, and logs with corrupted lines and bad CRCs."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from affosmc.cli import main
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.registry import COUNTER_MODULO
from affosmc.emulator.trace import N_T, T_HEAVE
from affosmc.tools import inspect as report
from affosmc.tools.canlog import parse_line, read_log

DATA = Path(__file__).parent / "data"
LOG_FILE = DATA / "bench-affosmc-20kmh.log"
# The same bench recorded before VehicleMotion existed: the speed in EmuTruth, EmuTruth every 20 ms.
OLD_LOG_FILE = DATA / "bench-affosmc-20kmh-before-vehicle-motion.log"
SENSORS = (registry.SENSOR_ACCEL, registry.SENSOR_STROKE)


@pytest.fixture(scope="module")
def analysis() -> report.LogAnalysis:
    return report.analyse_file(LOG_FILE)


def test_committed_log_counts_and_rates(analysis: report.LogAnalysis) -> None:
    assert analysis.bad_lines == []
    assert analysis.unknown_ids == {}
    for name, st in analysis.stats.items():
        assert st.count > 0, name
        assert st.crc_errors == 0 and st.dlc_errors == 0, name
    for name in (*SENSORS, registry.DAMPER_STATUS, registry.VEHICLE_MOTION, registry.EMU_TRUTH):
        st = analysis.stats[name]
        assert st.rate_hz == pytest.approx(st.dbc_rate_hz, rel=0.03), name  # emulator-paced
        assert st.frames_lost == 0, name
    # a sample set is SensorAccel + SensorStroke: one of each
    assert analysis.stats[registry.SENSOR_ACCEL].count == analysis.stats[registry.SENSOR_STROKE].count
    # commands follow every second sample set
    cmd = analysis.stats[registry.DAMPER_COMMAND]
    assert cmd.count >= analysis.stats[registry.SENSOR_ACCEL].count // 2
    assert 30.0 < analysis.busload_percent < 45.0  # type: ignore[operator]


def test_committed_log_metrics(analysis: report.LogAnalysis) -> None:
    trace, sources = report.log_trace(analysis)
    assert trace.controller == "affosmc"
    assert sources["body"].startswith("EmuTruth")
    assert trace.speed_kmh == pytest.approx(20.0, abs=0.01)
    assert sources["speed"].startswith(registry.VEHICLE_MOTION)
    row = report.log_metrics(trace, sources, settle_s=0.5)
    assert 0.05 < row["heave_rms_mps2"] < 3.0
    assert row["steps_per_s"] > 1.0  # affosmc moves the dampers
    assert row["tracking_rms_mps2"] is not None
    assert row["tyre_load_rms_ratio"] is None  # not on the bus: only from --truth
    # geometry fit of the four G-sensors gives a heave close to the emulator's truth frames
    x, y = report._corner_geometry()
    body = report.body_from_corners(trace.corner_accel_mps2, x, y)
    i0 = 250
    assert np.sqrt(np.mean(body[i0:, 0] ** 2)) == pytest.approx(row["heave_rms_mps2"], rel=0.15)


def test_a_log_recorded_before_vehicle_motion() -> None:
    """The speed of a log without VehicleMotion comes from EmuTruth's old field (20 ms then)."""
    old = report.analyse_file(OLD_LOG_FILE)
    assert old.stats[registry.VEHICLE_MOTION].count == 0
    truth = old.stats[registry.EMU_TRUTH]
    assert truth.rate_hz == pytest.approx(2 * truth.dbc_rate_hz, rel=0.03)  # 50 Hz then, 25 Hz now
    trace, sources = report.log_trace(old)
    assert trace.speed_kmh == pytest.approx(20.0, abs=0.1)
    assert sources["speed"] == "EmuTruth (log recorded before VehicleMotion)"


def test_cli_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(LOG_FILE), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["messages"]["SensorAccel"]["count"] >= 1250  # pre-roll + 2.5 s scenario
    assert out["bad_lines"] == [] and out["metrics"]["controller"] == "affosmc"


def _corrupt(tmp_path: Path) -> Path:
    lines = LOG_FILE.read_text().splitlines()[:600]
    codec = FrameCodec(registry.SENSOR_ACCEL)
    good = codec.encode(np.zeros(4), 3)
    bad_crc = bytes([good[0] ^ 0xFF]) + good[1:]
    t = float(lines[-1].split(")")[0][1:]) + 0.001
    lines += [
        "this is not a frame",
        "(12.5) remote0 10G#0011",  # bad hex id
        f"({t:.6f}) remote0 100#{bad_crc.hex().upper()}",  # SensorAccel with a bad CRC
        f"({t:.6f}) remote0 7FF#00",  # unknown ID
        f"({t:.6f}) remote0 101#0011",  # SensorStroke with a wrong DLC
        "",
    ]
    path = tmp_path / "corrupt.log"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_counts_bad_lines_crc_dlc_and_unknown_ids(tmp_path: Path) -> None:
    a = report.analyse_file(_corrupt(tmp_path))
    assert [b.line_no for b in a.bad_lines] == [601, 602]
    assert a.stats[registry.SENSOR_ACCEL].crc_errors == 1
    assert a.stats[registry.SENSOR_STROKE].dlc_errors == 1
    assert a.unknown_ids == {0x7FF: 1}


def test_diagnostic_frames_and_error_frames_are_not_unknown_ids(tmp_path: Path) -> None:
    path = tmp_path / "diag.log"
    path.write_text("(1.000000) vcan0 7E0#023E00CCCCCCCCCC\n(1.001000) vcan0 7E8#027E00CCCCCCCCCC\n"
                    "(1.002000) vcan0 7DF#023E80CCCCCCCCCC\n(1.003000) vcan0 20000004#0004000000000000\n"
                    "(1.004000) vcan0 123#00\n")
    a = report.analyse(read_log(path), str(path))  # analyse_file refuses it: no application frame in it
    assert a.unknown_ids == {0x123: 1} and a.error_frames == 1
    assert a.diag_frames == {"DiagFunctionalRequest": 1, "DiagRequest": 1, "DiagResponse": 1}
    msg = parse_line("(1.0) vcan0 20000004#0004000000000000")
    assert msg is not None and msg.is_error_frame and msg.arbitration_id == 0x4 and not msg.is_extended_id
    data = parse_line("(1.0) vcan0 10000004#00")  # an extended data frame, not an error frame
    assert data is not None and not data.is_error_frame and data.is_extended_id


def test_cli_reports_corruption_without_crashing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(_corrupt(tmp_path))]) == 0
    out = capsys.readouterr().out
    assert "bad lines: 2" in out and "0x7FF (1)" in out


def test_counter_gap_counts_lost_frames(tmp_path: Path) -> None:
    lines = [ln for ln in LOG_FILE.read_text().splitlines()[:2000]]
    dropped = [i for i, ln in enumerate(lines) if " 100#" in ln][100:103]  # three SensorAccel frames
    path = tmp_path / "gap.log"
    path.write_text("\n".join(ln for i, ln in enumerate(lines) if i not in dropped) + "\n")
    st = report.analyse_file(path).stats[registry.SENSOR_ACCEL]
    assert st.frames_lost == 3 and st.counter_gaps == 1


def test_missing_file_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(tmp_path / "nope.log")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_parse_line_forms() -> None:
    msg = parse_line("(1.500000) vcan0 101#29C71E603000007D R")
    assert msg is not None and msg.arbitration_id == 0x101 and len(msg.data) == 8
    with_decode = parse_line("(1.5) vcan0 101#29C71E603000007D :: SensorStroke(...)")
    assert with_decode is not None and with_decode.arbitration_id == 0x101
    assert parse_line("   \n") is None
    with pytest.raises(ValueError):
        parse_line("(1.5) vcan0 101#29C71E603000007D00")  # 9 bytes


def test_a_gzip_log_cut_short_gives_its_frames_up_to_the_cut(tmp_path: Path) -> None:
    whole = tmp_path / "run.log.gz"
    whole.write_bytes(gzip.compress(LOG_FILE.read_bytes()))
    full = read_log(whole)
    assert len(full.frames) == len(read_log(LOG_FILE).frames) and not full.bad_lines
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    part = read_log(cut)
    assert 0 < len(part.frames) < len(full.frames)
    assert [(f.arbitration_id, bytes(f.data)) for f in part.frames] == [
        (f.arbitration_id, bytes(f.data)) for f in full.frames[: len(part.frames)]]
    assert len(part.bad_lines) == 1 and "ends early" in part.bad_lines[0].reason


def test_read_log_counts_lines() -> None:
    contents = read_log(LOG_FILE)
    assert contents.lines == len(contents.frames) + len(contents.bad_lines)


def test_sample_index_survives_gaps_longer_than_the_counter() -> None:
    from affosmc.tools.inspect import sample_index

    counter = np.arange(100) % COUNTER_MODULO
    keep = np.r_[0:30, 55:100]  # 25 frames dropped: more than one counter cycle
    idx = sample_index(counter[keep], keep * 0.002, 0.002)
    np.testing.assert_array_equal(idx, keep)
    np.testing.assert_array_equal(sample_index(np.array([3, 4, 4, 5])), [0, 1, 1, 2])  # a repeat keeps its number


def test_an_unusable_truth_file_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "truth.npz"
    bad.write_text("not a trace")
    assert main(["inspect", str(LOG_FILE), "--truth", str(bad)]) == 2
    assert f"cannot use --truth {bad}" in capsys.readouterr().err


def test_figures_without_a_vehicle_speed_are_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    motion = f" {FrameCodec(registry.VEHICLE_MOTION).frame_id:03X}#"
    path = tmp_path / "no-speed.log"
    path.write_text("".join(ln for ln in LOG_FILE.read_text().splitlines(keepends=True) if motion not in ln))
    assert main(["inspect", str(path), "--plot", str(tmp_path / "fig")]) == 2
    assert "--speed KMH gives it" in capsys.readouterr().err
    assert not (tmp_path / "fig").exists() or not any((tmp_path / "fig").iterdir())


def _frame_lines(name: str) -> list[int]:
    """Line numbers (0-based) of message ``name``'s frames in the committed log."""
    tag = f" {FrameCodec(name).frame_id:03X}#"
    return [i for i, ln in enumerate(LOG_FILE.read_text().splitlines()) if tag in ln]


def test_a_stray_frame_with_a_good_crc_is_refused_by_its_counter(tmp_path: Path) -> None:
    """A SensorStroke frame of another sender, CRC good, counter out of sequence: the daemon's check
    refuses it (and the sender's next frame, checked against it); its values never reach the trace,
    and the sample-set grid keeps its length."""
    lines = LOG_FILE.read_text().splitlines()
    codec = FrameCodec(registry.SENSOR_STROKE)
    at = _frame_lines(registry.SENSOR_STROKE)[2000]  # inside the scenario
    t_s = float(lines[at].split(")")[0][1:])
    _values, counter, ok = codec.decode(bytes.fromhex(lines[at].split("#")[1].split()[0]))
    assert ok
    stray = codec.encode(np.full(4, 0.09), (counter + 8) % COUNTER_MODULO)  # 90 mm on every corner
    path = tmp_path / "stray.log"
    stray_line = f"({t_s + 1e-5:.6f}) remote0 {codec.frame_id:03X}#{stray.hex().upper()}"  # on the log's bus
    path.write_text("\n".join([*lines[:at + 1], stray_line, *lines[at + 1:]]) + "\n")
    clean = report.analyse_file(LOG_FILE)
    dirty = report.analyse_file(path)
    trace_clean, _ = report.log_trace(clean)
    trace_dirty, _ = report.log_trace(dirty)
    assert trace_dirty.t_s.size == trace_clean.t_s.size
    assert np.max(np.abs(trace_dirty.travel_m)) < 0.05  # the stray's 90 mm not used
    assert np.max(np.abs(trace_dirty.travel_m - trace_clean.travel_m)) < 0.002  # the refused set held
    st = dirty.stats[registry.SENSOR_STROKE]
    assert st.frames_lost == 0 and st.counter_gaps == 0
    assert st.wrong_sequence == 2  # the stray, and the sender's next frame checked against it


def test_two_frames_swapped_are_one_reordered_frame_not_lost_ones(tmp_path: Path) -> None:
    lines = LOG_FILE.read_text().splitlines()
    a, b = _frame_lines(registry.DAMPER_COMMAND)[300:302]
    (stamp_a, frame_a), (stamp_b, frame_b) = (lines[i].split(") ", 1) for i in (a, b))
    lines[a], lines[b] = f"{stamp_a}) {frame_b}", f"{stamp_b}) {frame_a}"  # the later command first
    path = tmp_path / "swap.log"
    path.write_text("\n".join(lines) + "\n")
    st = report.analyse_file(path).stats[registry.DAMPER_COMMAND]
    assert (st.frames_lost, st.counter_gaps) == (0, 0)
    assert (st.reordered, st.wrong_sequence) == (1, 1)


@pytest.mark.parametrize("name", ["empty.log", "empty.log.gz", "blank.log"])
@pytest.mark.parametrize("command", ["inspect", "replay"])
def test_a_log_without_any_frame_is_not_a_can_log(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   name: str, command: str) -> None:
    path = tmp_path / name
    path.write_bytes(gzip.compress(b"") if name.endswith(".gz") else b"\n\n" if name == "blank.log" else b"")
    assert main([command, str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"affosmc {command}: {path}: not a CAN log: no frame in it") and "\n" not in err


def _slow_motion(tmp_path: Path, scale: float) -> Path:
    """The committed log as a slow-motion run would log it: every interval ``scale`` times longer."""
    lines = LOG_FILE.read_text().splitlines()
    t0 = float(lines[0].split(")")[0][1:])
    out = []
    for ln in lines:
        stamp, rest = ln.split(")", 1)
        out.append(f"({t0 + (float(stamp[1:]) - t0) * scale:.6f}){rest}")
    path = tmp_path / "run.log"
    path.write_text("\n".join(out) + "\n")
    return path


def test_a_slow_motion_log_is_read_on_the_scenario_clock(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """With its time scale (--time-scale, or the emulator.yaml beside it) a slow-motion log gives the
    real-time log's rates, timeouts, steps/s and speed; replay takes it too."""
    path = _slow_motion(tmp_path, 3.0)
    ref = report.analyse_file(LOG_FILE)
    slow = report.analyse_file(path, time_scale=3.0)
    for name in (*SENSORS, registry.DAMPER_STATUS, registry.VEHICLE_MOTION):
        assert slow.stats[name].rate_hz == pytest.approx(ref.stats[name].rate_hz, rel=1e-3), name
        assert slow.stats[name].timeouts == ref.stats[name].timeouts, name
        assert slow.stats[name].max_gap_s == pytest.approx(ref.stats[name].max_gap_s, rel=1e-3), name
    ref_row = report.log_metrics(*report.log_trace(ref))
    assert main(["inspect", str(path), "--time-scale", "3", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["metrics"]
    assert row["steps_per_s"] == pytest.approx(ref_row["steps_per_s"], rel=1e-6)
    assert row["speed_kmh"] == pytest.approx(ref_row["speed_kmh"], abs=0.01)
    (tmp_path / "emulator.yaml").write_text("time_scale: 3.0\n")  # as bench writes it beside the log
    assert main(["inspect", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["time_scale"] == 3.0 and out["metrics"]["steps_per_s"] == pytest.approx(row["steps_per_s"])
    with pytest.raises(SystemExit) as refused:
        main(["inspect", str(path), "--time-scale", "0.5"])
    assert refused.value.code == 2
    assert "--time-scale: must be 1..1000" in capsys.readouterr().err


def test_replay_takes_the_time_scale_of_a_slow_motion_log(tmp_path: Path) -> None:
    path = _slow_motion(tmp_path, 3.0)
    config = (DATA / "daemon.yaml").read_text()
    (tmp_path / "daemon.yaml").write_text(config)  # the recorded run's, without its time scale
    assert main(["replay", str(path)]) == 1
    assert main(["replay", str(path), "--time-scale", "3"]) == 0
    (tmp_path / "daemon.yaml").write_text(config + "run:\n  time_scale: 3.0\n")  # as bench writes it
    assert main(["replay", str(path)]) == 0


def _cut(tmp_path: Path, fraction: float) -> Path:
    """The committed log's first ``fraction`` of lines (a capture stopped early)."""
    lines = LOG_FILE.read_text().splitlines()
    path = tmp_path / "cut.log"
    path.write_text("\n".join(lines[:int(fraction * len(lines))]) + "\n")
    return path


def test_a_log_too_short_for_the_settle_time_gives_statistics_without_comfort_rows(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A scenario not longer than twice the 2 s settle time: the bus statistics, no comfort row
    (as ``sim --duration 4`` is refused), one stderr line saying why; figures of it a usage error."""
    path = _cut(tmp_path, 0.6)
    trace, sources = report.log_trace(report.analyse_file(path))
    assert 1.0 < report.scenario_duration_s(trace) <= 4.0
    with pytest.raises(report.ShortLogError, match=r"more than 4 s \(twice the 2 s settle time"):
        report.log_metrics(trace, sources)
    assert main(["inspect", str(path)]) == 0
    out, err = capsys.readouterr()
    assert "SensorAccel" in out and "bus load measured" in out
    assert "controller" not in out and "heave" not in out  # no comfort table
    assert err.startswith("affosmc inspect: no comfort metrics: the log's scenario is ") and err.count("\n") == 1
    assert main(["inspect", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["metrics"] is None and "settle time" in data["metrics_problem"]
    assert data["messages"]["SensorAccel"]["count"] > 0
    assert main(["inspect", str(path), "--plot", str(tmp_path / "fig")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("affosmc inspect: no comfort metrics and no figures: ") and err.count("\n") == 1
    assert not any((tmp_path / "fig").iterdir())


def test_the_settle_time_is_left_out_only_of_a_log_longer_than_twice_it(analysis: report.LogAnalysis) -> None:
    trace, sources = report.log_trace(analysis)
    duration = report.scenario_duration_s(trace)
    assert duration == pytest.approx(trace.t_s.size * 0.002)
    assert report.log_metrics(trace, sources, settle_s=0.45 * duration)["heave_rms_mps2"] > 0.0
    with pytest.raises(report.ShortLogError):
        report.log_metrics(trace, sources, settle_s=0.55 * duration)


def _truth_file(tmp_path: Path, rows: int, period_s: float = 0.002) -> Path:
    trace = np.zeros((rows, N_T))
    trace[:, T_HEAVE] = 0.25  # a body motion the log's own EmuTruth frames do not have
    path = tmp_path / f"truth-{rows}-{period_s:g}.npz"
    np.savez(path, trace=trace, time=np.arange(rows) * period_s, static_load_n=np.full(4, 4000.0))
    return path


def test_a_truth_trace_of_another_length_or_duration_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], analysis: report.LogAnalysis) -> None:
    """--truth of another run is never zero-padded or cut into the comfort row: one line, exit 2."""
    n = report.log_trace(analysis)[0].t_s.size
    assert main(["inspect", str(LOG_FILE), "--truth", str(_truth_file(tmp_path, n)), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["sources"]["body"] == "truth trace"
    assert data["metrics"]["heave_rms_mps2"] == pytest.approx(0.25)
    for truth in (_truth_file(tmp_path, n + 500), _truth_file(tmp_path, n - 500), _truth_file(tmp_path, n, 0.004)):
        assert main(["inspect", str(LOG_FILE), "--truth", str(truth)]) == 2
        out, err = capsys.readouterr()
        assert out == ""
        assert err.startswith(f"affosmc inspect: cannot use --truth {truth}: it holds ") and err.count("\n") == 1
        assert f"the log's scenario {n} over {n * 0.002:.3f} s" in err


def test_the_comfort_row_names_the_road_as_the_bench_gives_it(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """--road d, or an emulator.yaml beside the log saying d (the emulator takes any case): road D."""
    log = tmp_path / "run.log"
    log.write_bytes(LOG_FILE.read_bytes())

    def road(*options: str) -> str:
        assert main(["inspect", str(log), "--json", *options]) == 0
        return str(json.loads(capsys.readouterr().out)["metrics"]["road"])

    assert road() == ""  # not recorded anywhere
    assert road("--road", "d") == "D"
    (tmp_path / "emulator.yaml").write_text("scenario:\n  road: d\n  speed_kmh: 20.0\n")
    assert report.road_beside(log) == "D"
    assert road() == "D"
    assert road("--road", "Bump") == "bump"  # --road wins over the emulator.yaml
    assert main(["inspect", str(log)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[next(i for i, ln in enumerate(table) if ln.startswith("controller")) + 2].split()[:3] == [
        "affosmc", "20", "D"]


def _two_buses(tmp_path: Path) -> Path:
    """The committed log (channel remote0) as ``candump -L any`` logs it beside a second bus: every frame
    also on can1, 0.1 ms later (another bus with the same IDs)."""
    out = []
    for ln in LOG_FILE.read_text().splitlines():
        stamp, rest = ln.split(") ", 1)
        out += [ln, f"({float(stamp[1:]) + 1e-4:.6f}) can1 {rest.split(' ', 1)[1]}"]
    path = tmp_path / "two-buses.log"
    path.write_text("\n".join(out) + "\n")
    return path


def test_a_log_of_two_buses_is_refused_without_a_channel(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Frames of two channels are never mixed into one bus's statistics: one line naming the channels, exit 2."""
    path = _two_buses(tmp_path)
    n = len(read_log(LOG_FILE).frames)
    assert main(["inspect", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.startswith(f"affosmc inspect: {path}: frames of 2 channels (remote0 {n} frames, can1 {n} frames)")
    assert "--channel NAME" in err
    assert main(["inspect", str(path), "--channel", "can0"]) == 2
    err = capsys.readouterr().err
    assert "no frame on channel 'can0'" in err and f"remote0 {n} frames" in err and err.count("\n") == 1


def test_channel_reads_one_bus_of_a_log_as_the_log_of_that_bus_alone(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _two_buses(tmp_path)
    n = len(read_log(LOG_FILE).frames)
    assert main(["inspect", str(LOG_FILE), "--json"]) == 0
    alone = json.loads(capsys.readouterr().out)
    assert alone["channel"] == "remote0" and alone["other_channels"] == {}  # one channel: as before
    for channel, other in (("remote0", "can1"), ("can1", "remote0")):
        assert main(["inspect", str(path), "--channel", channel, "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["channel"] == channel and out["other_channels"] == {other: n} and out["frames"] == n
        assert out["unknown_ids"] == {} and out["busload_percent"] == pytest.approx(alone["busload_percent"])
        for name, st in alone["messages"].items():  # can1's stamps are 0.1 ms later, rounded to 1 us
            got = out["messages"][name]
            assert {k: v for k, v in got.items() if not isinstance(v, float)} == {
                k: v for k, v in st.items() if not isinstance(v, float)}, name
            assert got["rate_hz"] == pytest.approx(st["rate_hz"], rel=1e-3), name
        assert {k: v for k, v in out["metrics"].items() if isinstance(v, str)} == {
            k: v for k, v in alone["metrics"].items() if isinstance(v, str)}
        for key in ("heave_rms_mps2", "steps_per_s", "speed_kmh"):
            assert out["metrics"][key] == pytest.approx(alone["metrics"][key], rel=1e-6), key
    assert main(["inspect", str(path), "--channel", "can1"]) == 0
    assert f"{n} frames on channel can1 (left out: remote0 {n} frames)" in capsys.readouterr().out


def _log_of(tmp_path: Path, lines: list[str], name: str = "other.log") -> Path:
    path = tmp_path / name
    path.write_text("".join(f"({1.0 + 0.002 * i:.6f}) can0 {line}\n" for i, line in enumerate(lines)))
    return path


FOREIGN = ["1A0#D8F16ADF91B7584A", "0C4#1E2FEB89414C343C", "7DF#7311D8A3C2CE6F44"] * 40 + \
    ["1A0#00", "18FEF100#0102", "20000004#0004000000000000"]


@pytest.mark.parametrize("command", ["inspect", "replay"])
@pytest.mark.parametrize("json_out", [False, True])
def test_a_log_of_another_bus_is_one_line_and_exit_2(command: str, json_out: bool, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """Not a report of zeros (inspect, exit 0) or "0 frames fed ... MISMATCH" (replay, exit 1): the IDs it holds."""
    path = _log_of(tmp_path, FOREIGN)
    assert main([command, str(path), *(["--json"] if json_out else [])]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"affosmc {command}: {path}: nothing to {command}: none of its 123 frames has the ID of "
                          "SensorAccel, SensorStroke, ")
    assert err.rstrip("\n").endswith("(a log of another bus?); IDs seen: 0x1A0 (41 frames), 0xC4 (40 frames), "
                                     "0x7DF DiagFunctionalRequest (40 frames), 0x18FEF100 (extended) (1 frame); "
                                     "1 error frame")


def test_one_frame_of_the_bus_is_enough_and_a_log_of_error_frames_is_still_inspected(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first_sensor = next(line for line in LOG_FILE.read_text().splitlines() if " 100#" in line).split()[2]
    a = report.analyse_file(_log_of(tmp_path, [*FOREIGN, first_sensor]))
    assert a.stats[registry.SENSOR_ACCEL].count == 1 and a.unknown_ids[0x1A0] == 41
    errors = report.analyse_file(_log_of(tmp_path, ["20000004#0004000000000000"] * 3, "errors.log"))
    assert errors.error_frames == 3  # the bus's own trouble: its report, not "another bus"
    assert main(["replay", str(tmp_path / "errors.log")]) == 2  # but nothing to replay
    assert capsys.readouterr().err.rstrip("\n").endswith("nothing to replay: none of its 3 frames has the ID of "
                                                         "SensorAccel, SensorStroke, DamperStatus, VehicleMotion, "
                                                         "DamperCommand; 3 error frames")
    with pytest.raises(report.ForeignLogError, match=r"nothing to inspect: .* DiagRequest \(1 frame\)"):
        report.analyse_file(_log_of(tmp_path, ["7E0#023E00CCCCCCCCCC", "7E8#027E00CCCCCCCCCC"], "diag.log"))
