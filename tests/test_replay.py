"""``affosmc replay``: committed logs through the daemon's core (DaemonCore) give the same commands.

Both fixtures are recordings of this daemon: the starved one (``tests/data/starved``) and the bench
one (``bench-affosmc-20kmh.log``, also ``affosmc inspect``'s). A log of an older daemon need not
replay: ``bench-affosmc-20kmh-before-vehicle-motion.log`` (inspect's old-layout case) does not.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from affosmc.cli import main
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.tools import replay
from affosmc.tools.canlog import read_log

DATA = Path(__file__).parent / "data"
LOG_FILE = DATA / "bench-affosmc-20kmh.log"


def test_a_tampered_command_is_a_mismatch(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    codec = FrameCodec(registry.DAMPER_COMMAND)
    lines = LOG_FILE.read_text().splitlines()
    idx = [i for i, ln in enumerate(lines) if " 110#" in ln]
    k = idx[len(idx) // 2]
    values, counter, _ = codec.decode(bytes.fromhex(lines[k].split("#")[1].split()[0]))
    values[codec.index("TargetStepFL")] = 8 - values[codec.index("TargetStepFL")]
    head, _, tail = lines[k].partition("#")
    lines[k] = f"{head}#{codec.encode(values, counter).hex().upper()} {tail.split()[-1]}"
    (tmp_path / "daemon.yaml").write_text((DATA / "daemon.yaml").read_text())
    path = tmp_path / "tampered.log"
    path.write_text("\n".join(lines) + "\n")
    assert main(["replay", str(path)]) == 1
    out = capsys.readouterr().out
    assert "mismatch at command" in out and "MISMATCH" in out


def test_wrong_law_mismatches() -> None:
    frames = read_log(LOG_FILE).frames
    result = replay.replay(frames, replay.settings_for(None, "passive-hard"))
    assert not result.ok and result.mismatches


def test_law_is_found_in_the_log() -> None:
    assert replay.law_of_log(read_log(LOG_FILE).frames) == "affosmc"


def test_bad_config_exits_78(tmp_path: Path) -> None:
    bad = tmp_path / "d.yaml"
    bad.write_text("bus: {interface: virtual, channel: x}\ncontroller: {law: warp-drive}\n")
    assert main(["replay", str(LOG_FILE), "--config", str(bad)]) == 78


def test_missing_log(tmp_path: Path) -> None:
    assert main(["replay", str(tmp_path / "none.log")]) == 2


def test_a_log_with_fail_safe_episodes_replays_command_for_command() -> None:
    from affosmc.tools.lockstep import daemon_settings, run_lockstep

    frames: list = []
    faults = [{"kind": "silence", "start_s": 0.3, "duration_s": 0.1},  # sensors lost: clock-driven fail-safe
              {"kind": "drop", "message": registry.SENSOR_STROKE, "start_s": 0.6, "duration_s": 0.05},
              {"kind": "bad_crc", "message": registry.SENSOR_ACCEL, "start_s": 0.8, "probability": 0.3, "seed": 2}]
    run_lockstep(faults, duration_s=1.2, record=frames)
    result = replay.replay(frames, daemon_settings())
    assert result.clock_driven > 20  # the fail-safe episodes were replayed from the log's timestamps
    assert result.mismatches == [] and result.matched == result.logged_commands > 250


def test_each_mismatch_is_reported_once_with_its_time_and_cause() -> None:
    from affosmc.tools.lockstep import daemon_settings, run_lockstep

    frames: list = []
    run_lockstep([{"kind": "silence", "start_s": 0.3, "duration_s": 0.1}], duration_s=0.8, record=frames)
    codec = FrameCodec(registry.DAMPER_COMMAND)
    cmds = [m for m in frames if m.arbitration_id == codec.frame_id]
    tampered = {id(cmds[50]), id(cmds[85])}  # a law command and one inside the fail-safe episode (0.3..0.4 s)
    for m in cmds:
        if id(m) in tampered:
            values, counter, _ = codec.decode(bytes(m.data))
            values[codec.index("TargetStepRR")] = 8 - values[codec.index("TargetStepRR")]
            m.data = bytearray(codec.encode(values, counter))
    result = replay.replay(frames, daemon_settings())
    assert [m.index for m in result.mismatches] == [50, 85]  # once each, nothing cascading after
    assert all("TargetStepRR" in m.cause and m.t_s > 0 for m in result.mismatches)


STARVED = DATA / "starved" / "run.log.gz"


def test_the_bench_log_replays_command_for_command(capsys: pytest.CaptureFixture[str]) -> None:
    # affosmc bench --controller affosmc --speed 20 --duration 4.5 (tests/data/daemon.yaml beside it)
    assert main(["replay", str(LOG_FILE), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and out["mismatches"] == 0 and out["matched"] == out["logged_commands"] > 1700
    assert out["withheld"] == 0
    assert out["mid_run"] is None  # it starts with the daemon: INIT, counter 0


def test_a_starved_two_process_log_replays_command_for_command(capsys: pytest.CaptureFixture[str]) -> None:
    # recorded by benchmarks/starved_log.py --seed 4: emulator and daemon as two processes on the
    # loopback hub, the daemon, the emulator or both stopped (SIGSTOP) for 5..80 ms again and again
    assert main(["replay", str(STARVED), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and out["mismatches"] == 0 and out["matched"] == out["logged_commands"] > 1500
    assert out["clock_driven"] > 200  # fail-safe episodes: the sensor stream's gaps on the bus
    assert out["withheld"] > 5  # sets the stalled daemon read too late to command from
    assert out["mid_run"] is None


def test_a_tampered_command_in_a_starved_log_is_reported_once_with_time_and_cause() -> None:
    frames = read_log(STARVED).frames
    codec = FrameCodec(registry.DAMPER_COMMAND)
    cmds = [m for m in frames if m.arbitration_id == codec.frame_id]
    k = len(cmds) // 2
    values, counter, _ = codec.decode(bytes(cmds[k].data))
    values[codec.index("TargetStepFR")] = 8 - values[codec.index("TargetStepFR")]
    cmds[k].data = bytearray(codec.encode(values, counter))
    result = replay.replay(frames, replay.settings_for(str(STARVED.with_name("daemon.yaml")), None))
    assert [m.index for m in result.mismatches] == [k]
    assert "TargetStepFR" in result.mismatches[0].cause and result.mismatches[0].t_s > 0


@pytest.mark.parametrize(("law", "status"), [(None, 0), ("passive-soft", 1)])
def test_a_closed_pipe_keeps_the_verdict(law: str | None, status: int) -> None:
    """`affosmc replay LOG | head` under pipefail: the reader gone before anything was written, the
    exit status is still the replay's (1 for a mismatch), and nothing is said about the pipe."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "affosmc", "replay", str(LOG_FILE), *(["--law", law] if law else [])]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader goes away at once
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == status and err == ""


def test_a_closed_pipe_before_a_checks_verdict_is_a_failure(monkeypatch: pytest.MonkeyPatch) -> None:
    """A check whose printing broke before it had its verdict fails (1); a report is done (0)."""
    import affosmc.cli as cli

    def broken(name: str, rest: list[str]) -> int:
        raise BrokenPipeError

    monkeypatch.setattr(cli, "_run", broken)
    monkeypatch.setattr(cli.os, "dup2", lambda fd, fd2: None)  # keep pytest's stdout
    assert cli.main(["replay", str(LOG_FILE)]) == 1
    assert cli.main(["inspect", str(LOG_FILE)]) == 0


def _two_buses(tmp_path: Path) -> Path:
    """The committed log (remote0) beside a second bus, as ``candump -L any`` logs it: on can1 the same
    IDs, the logged DamperCommands with the soft and hard steps swapped (another controller's)."""
    codec = FrameCodec(registry.DAMPER_COMMAND)
    out = []
    for ln in LOG_FILE.read_text().splitlines():
        stamp, rest = ln.split(") ", 1)
        frame, flag = rest.split(" ", 1)[1].split()
        ident, data = frame.split("#")
        if int(ident, 16) == codec.frame_id:
            values, counter, _ = codec.decode(bytes.fromhex(data))
            for corner in registry.corner_signals(registry.TARGET_STEP):
                values[codec.index(corner)] = 8 - values[codec.index(corner)]
            data = codec.encode(values, counter).hex().upper()
        out += [ln, f"({float(stamp[1:]) + 1e-4:.6f}) can1 {ident}#{data} {flag}"]
    (tmp_path / "daemon.yaml").write_text((DATA / "daemon.yaml").read_text())
    path = tmp_path / "two-buses.log"
    path.write_text("\n".join(out) + "\n")
    return path


def test_a_log_of_two_buses_is_refused_without_a_channel(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _two_buses(tmp_path)
    n = len(read_log(LOG_FILE).frames)
    assert main(["replay", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.startswith(f"affosmc replay: {path}: frames of 2 channels (remote0 {n} frames, can1 {n} frames)")
    assert main(["replay", str(path), "--channel", "vcan0"]) == 2
    assert "no frame on channel 'vcan0'" in capsys.readouterr().err


def test_channel_replays_one_bus_of_a_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _two_buses(tmp_path)
    n = len(read_log(LOG_FILE).frames)
    assert main(["replay", str(path), "--channel", "remote0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and out["matched"] == out["logged_commands"] > 1700  # the other bus's commands not met
    assert out["channel"] == "remote0" and out["other_channels"] == {"can1": n}
    assert main(["replay", str(path), "--channel", "can1"]) == 1  # that bus's commands are not this daemon's
    assert f"frames fed from channel can1 (left out: remote0 {n} frames)" in capsys.readouterr().out


def _started_late(tmp_path: Path, command: int) -> Path:
    """The committed log as a logger started after the daemon records it: from its DamperCommand number
    ``command`` on (daemon.yaml beside it)."""
    lines = LOG_FILE.read_text().splitlines()
    at = [i for i, ln in enumerate(lines) if " 110#" in ln][command]
    (tmp_path / "daemon.yaml").write_text((DATA / "daemon.yaml").read_text())
    path = tmp_path / "late.log"
    path.write_text("\n".join(lines[at:]) + "\n")
    return path


def test_a_log_that_starts_mid_run_says_so_and_leaves_the_replays_start_up_out(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Mid-drive (command 1000 of 1730, counter 8, AFFOSMC): one stderr line and --json say the log starts
    mid-run; the fresh core's start-up (INIT) is not compared, the rest is, and the law's state (not the
    logged daemon's) makes it mismatch: exit 1, never refused."""
    path = _started_late(tmp_path, 1000)
    assert main(["replay", str(path), "--json"]) == 1
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and err.startswith(
        f"affosmc replay: {path} starts mid-run (its first DamperCommand is AFFOSMC with counter 8, where a "
        "daemon starts with INIT and counter 0)")
    assert "start-up commands (INIT, before its first valid sample set) are not compared" in err
    assert "affosmc's state (filters, running means) starts from zero" in err
    data = json.loads(out)
    mid = data["mid_run"]
    assert mid["evidence"].startswith("its first DamperCommand is AFFOSMC with counter 8")
    assert 10 <= mid["startup_not_compared"] <= 15 and err.strip().endswith(mid["note"].removeprefix("the log"))
    assert data["replayed_commands"] + mid["startup_not_compared"] == data["logged_commands"] == 730
    result = replay.replay(read_log(path).frames, replay.settings_for(str(path.with_name("daemon.yaml")), None))
    assert result.mismatches and all("INIT" not in m.replayed for m in result.mismatches)
    assert main(["replay", str(path)]) == 1
    assert "of the replay's start-up not compared (mid-run log)" in capsys.readouterr().out


def test_a_passive_laws_log_that_starts_mid_run_replays_command_for_command_after_the_start_up() -> None:
    from affosmc.tools.lockstep import daemon_settings, run_lockstep

    frames: list = []
    run_lockstep(duration_s=1.0, record=frames, law="passive-hard")
    late = [m for m in frames if m.timestamp >= 0.5]  # a logger started 0.5 s after the daemon
    result = replay.replay(late, daemon_settings("passive-hard"))
    assert result.mid_run is not None and result.mid_run.mode == int(registry.ControllerMode.PASSIVE_HARD)
    assert result.startup_not_compared == 12  # the fresh core's INIT commands before its first valid set
    assert result.ok and result.mismatches == [] and result.matched == result.logged_commands - 12 > 100
    assert "passive-hard has no state, so the commands after them are compared as from a start" in (
        result.mid_run_note())
    whole = replay.replay(frames, daemon_settings("passive-hard"))  # from the daemon's start: nothing left out
    assert whole.mid_run is None and whole.startup_not_compared == 0 and whole.ok


def test_a_log_started_while_the_daemon_waited_for_its_sensors_is_compared_from_its_first_command(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Counter 2, INIT: the daemon ran before the log but had no valid sample set, so its state was fresh."""
    path = _started_late(tmp_path, 2)
    assert main(["replay", str(path), "--json"]) == 0
    out, err = capsys.readouterr()
    assert err.startswith(f"affosmc replay: {path} starts mid-run (its first DamperCommand is INIT with counter 2")
    assert "every command is compared as from a start" in err and err.count("\n") == 1
    data = json.loads(out)
    assert data["ok"] and data["mid_run"]["startup_not_compared"] == 0
    assert data["matched"] == data["logged_commands"] == 1728
