"""Bus faults on the live bench: emulator and daemon as two processes, a flood from a third.

The lockstep figures of ``benchmarks/bus_faults.py`` are exact; these are what the same faults do
to the real processes on the loaded machine. Every run is ``affosmc.tools.bench.bench_run``
(AFFOSMC, road D, 20 km/h; the emulator and the daemon as two processes on python-can-remote's
loopback hub at 127.0.0.1, recorded by a third client), once per supervision — the daemon's
default (E2E state machine, one window entry per cycle of the sender) beside the strict rule
before it (any error fails every corner, 25 good in a row recover) and, with ``--per-frame``,
the state machine with one entry per frame. Scenarios (faults from 1 s of the scenario on):

- clean;
- flood: ``benchmarks/bus_flood.py`` as a separate bus client, random payloads on the IDs the
  emulator sends (``EMULATOR_MESSAGES``) at 100, 500, 2000 frames/s, from the emulator's start to the end;
- sporadic CRC errors on 1 % and 5 % of the SensorAccel and SensorStroke frames (the emulator's
  ``bad_crc`` with ``probability``);
- SensorAccel lost for 100 ms at 3 s (``drop``); every SensorAccel frame corrupted for 100 ms at
  3 s (``bad_crc``).

Measured from the log over the scenario from 1 s to its last sample set: DamperCommands in
FAILSAFE (or INIT) mode, ControllerStatus frames with any CornerFailSafe flag, heave RMS of the
plant (the emulator's trace file, after the 2 s settle time; "clean again": the spread of two
unfaulted runs) against the clean run of the same
supervision, for the lost/corrupted message the time from its last good frame to the first
FAILSAFE command and from its first good frame after the fault to the first law command,
commands outside 0..8 or with a bad CRC, commands ``affosmc replay`` does not explain from the
frames that passed their checks; and from the daemon's stats what made its fail-safe commands:
sensor timeouts (gaps on the bus), timeouts of its clock withdrawn (frames late to reach it),
E2E INVALID transitions (fault reactions), commands withheld behind a backlog or too old
(starvation). The load average (1 min) before each run is printed with it: the machine is
shared, and starvation shows as timeouts and withheld commands in the clean run too.

    .venv/bin/python benchmarks/bus_faults_live.py --json /tmp/bus-faults-live.json     # 16 runs, ~4 min
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.emulator.scenario import Scenario
from affosmc.emulator.trace import T_HEAVE
from affosmc.tools import bench, replay
from affosmc.tools.canlog import read_log
from affosmc.tools.inspect import load_truth
from affosmc.tools.lockstep import PER_FRAME, STRICT
from affosmc.tools.transport import select_transport, stop_process

FAULT_START_S = 1.0  # s of scenario time
EVENT_S = 3.0
EVENT_LEN_S = 0.1
DURATION_S = 6.0
FLOOD = Path(__file__).with_name("bus_flood.py")
LAW_MODES = {int(m) for m in registry.ControllerMode} - {int(registry.ControllerMode.FAILSAFE),
                                                        int(registry.ControllerMode.INIT),
                                                        int(registry.ControllerMode.SHUTDOWN)}
FAILSAFE_MODES = (int(registry.ControllerMode.FAILSAFE), int(registry.ControllerMode.INIT))


def scenarios() -> dict[str, tuple[list[dict[str, Any]], float | None]]:
    """name -> (emulator faults, flood rate in frames/s or None)."""
    sporadic = [{"kind": "bad_crc", "message": m, "seed": i + 11, "start_s": FAULT_START_S}
                for i, m in enumerate((registry.SENSOR_ACCEL, registry.SENSOR_STROKE))]
    event = {"message": registry.SENSOR_ACCEL, "start_s": EVENT_S, "duration_s": EVENT_LEN_S}
    return {
        "clean": ([], None),
        "flood 100/s": ([], 100.0),
        "flood 500/s": ([], 500.0),
        "flood 2000/s": ([], 2000.0),
        "sporadic CRC 1 %": ([{**f, "probability": 0.01} for f in sporadic], None),
        "sporadic CRC 5 %": ([{**f, "probability": 0.05} for f in sporadic], None),
        "SensorAccel lost 100 ms": ([{"kind": "drop", **event}], None),
        "SensorAccel corrupted 100 ms": ([{"kind": "bad_crc", **event}], None),
        "clean again": ([], None),  # the spread of two runs without a fault on this machine
    }


_DAEMON_CONFIG = bench.daemon_config  # the bench's own, wrapped per supervision below


def _with_supervision(supervision: dict[str, Any] | None) -> Any:
    """``bench.daemon_config`` with ``supervision`` keys added (the bench has no option for them)."""
    original = _DAEMON_CONFIG

    def daemon_config(*args: Any, **kwargs: Any) -> dict[str, Any]:
        cfg = original(*args, **kwargs)
        if supervision:
            cfg["supervision"] = {**cfg.get("supervision", {}), **supervision}
        return cfg

    return daemon_config


def _decode(frames: list[Any], name: str) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    codec = FrameCodec(name)
    t, vals, ok = [], [], []
    for m in frames:
        if m.arbitration_id != codec.frame_id:
            continue
        good = len(m.data) == codec.dlc
        values = np.zeros(len(codec.signals))
        if good:
            values, _c, good = codec.decode(bytes(m.data))
        t.append(float(m.timestamp))
        vals.append(values)
        ok.append(good)
    return np.asarray(t), vals, np.asarray(ok, dtype=bool)


def _truth_heave(path: Path, settle_s: float = 2.0) -> float:
    """Heave RMS of the plant from the emulator's own trace (a forged EmuTruth frame that passes its
    CRC by chance would corrupt the log's), after the settle time."""
    truth = load_truth(path)
    heave = truth.trace[truth.t_s >= settle_s, T_HEAVE]
    return float(np.sqrt(np.mean(heave ** 2)))


def measure(name: str, result: bench.RunResult, supervision: dict[str, Any] | None) -> dict[str, Any]:
    frames = read_log(result.log).frames
    assert result.analysis is not None
    start = float(result.analysis.series[registry.EMU_TRUTH].t_s[0])  # scenario start, log time
    t_acc, _v, ok_acc = _decode(frames, registry.SENSOR_ACCEL)
    end = float(t_acc[ok_acc][-1]) if ok_acc.any() else start
    cmd = FrameCodec(registry.DAMPER_COMMAND)
    mode_col = cmd.index(registry.mode_signal(cmd.name))
    step_cols = [cmd.index(s) for s in registry.corner_signals(registry.TARGET_STEP)]
    t_cmd, v_cmd, ok_cmd = _decode(frames, registry.DAMPER_COMMAND)
    modes = np.array([int(v[mode_col]) for v in v_cmd])
    steps = np.array([[v[c] for c in step_cols] for v in v_cmd]) if v_cmd else np.zeros((0, 4))
    win = (t_cmd >= start + FAULT_START_S) & (t_cmd <= end)
    st = FrameCodec(registry.CONTROLLER_STATUS)
    fs_cols = [st.index(s) for s in registry.corner_signals(registry.CORNER_FAIL_SAFE)]
    t_st, v_st, ok_st = _decode(frames, registry.CONTROLLER_STATUS)
    st_win = (t_st >= start + FAULT_START_S) & (t_st <= end) & ok_st
    corner_fs = sum(1 for v, w in zip(v_st, st_win, strict=True) if w and any(v[c] for c in fs_cols))
    stats = result.daemon_stats
    row: dict[str, Any] = {
        "load_1min": None,
        "commands": int(win.sum()),
        "failsafe_pct": 100.0 * float(np.isin(modes[win], FAILSAFE_MODES).mean()) if win.any() else None,
        "status_corner_failsafe_pct": 100.0 * corner_fs / max(int(st_win.sum()), 1),
        "heave_rms_mps2": _truth_heave(result.directory / "emulator-trace.npz"),
        "outside_0_8_or_bad_crc": int((~ok_cmd[win]).sum() + ((steps[win] < 0) | (steps[win] > 8)).any(axis=1).sum()),
        "sensor_timeouts": stats.get("sensor_timeouts"), "late_timeouts": stats.get("late_timeouts"),
        "invalid_events": sum(v for k, v in (stats.get("e2e_invalid_events") or {}).items()),
        "commands_skipped": stats.get("commands_skipped"), "stale_commands": stats.get("stale_commands"),
        "timer_failsafe_commands": stats.get("failsafe_commands"),
        "rejected": {k: v for k, v in (stats.get("rejected") or {}).items() if v},
        "emulator_ticks_late": result.emulator_summary.get("ticks_late"),
    }
    settings = replay.settings_for(str(result.directory / "daemon.yaml"), None)
    rp = replay.replay(frames, settings)
    row["replay_unexplained"] = len(rp.mismatches)
    row["replay_commands"] = rp.logged_commands
    if name.startswith("SensorAccel"):
        t0, t1 = start + EVENT_S - 0.05, start + EVENT_S + EVENT_LEN_S + 0.05
        good = t_acc[ok_acc]
        # the fault: the longest stretch without a good SensorAccel frame around EVENT_S
        near = good[(good > t0 - 0.2) & (good < t1 + 0.2)]
        gaps = np.diff(near)
        k = int(np.argmax(gaps)) if gaps.size else 0
        last_good, first_good = (float(near[k]), float(near[k + 1])) if gaps.size else (t0, t1)
        fs = t_cmd[(t_cmd > last_good) & np.isin(modes, FAILSAFE_MODES)]
        law = t_cmd[(t_cmd > first_good) & np.isin(modes, list(LAW_MODES))]
        row["to_failsafe_ms"] = 1e3 * (float(fs[0]) - last_good) if fs.size else None
        row["recovery_ms"] = 1e3 * (float(law[0]) - first_good) if law.size else None
    return row


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text.replace("%", "pct")).strip("_")


def run_config(label: str, supervision: dict[str, Any] | None, out: Path, only: list[str] | None
               ) -> dict[str, dict[str, Any]]:
    rows: dict[str, dict[str, Any]] = {}
    bench.daemon_config = _with_supervision(supervision)
    with select_transport("remote") as transport:
        for name, (faults, flood_hz) in scenarios().items():
            if only and name not in only:
                continue
            load = os.getloadavg()[0]
            flood: list[subprocess.Popen[bytes]] = []

            def monitor(_pids: dict[str, int], flood_hz: float | None = flood_hz,
                        flood: list[subprocess.Popen[bytes]] = flood) -> None:
                if flood_hz is not None and not flood:
                    flood.append(subprocess.Popen(
                        [sys.executable, str(FLOOD), "--interface", "remote", "--channel",
                         str(transport.bus_config["channel"]), "--rate", str(flood_hz), "--seed", "1"],
                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

            t0 = time.monotonic()
            try:
                result = bench.bench_run(transport, "affosmc", 20.0, Scenario(duration_s=DURATION_S),
                                         out / _slug(label) / _slug(name),
                                         faults=faults, monitor=monitor)
            finally:
                for proc in flood:
                    stop_process(proc, 5.0)
            rows[name] = measure(name, result, supervision)
            rows[name]["load_1min"] = load
            print(f"  {label:<16} {name:<29} load {load:4.1f}  {time.monotonic() - t0:5.1f} s", file=sys.stderr,
                  flush=True)
    bench.daemon_config = _DAEMON_CONFIG
    clean = rows.get("clean", {}).get("heave_rms_mps2")
    for r in rows.values():
        h = r["heave_rms_mps2"]
        r["heave_vs_clean_pct"] = None if clean is None or h is None else 100.0 * (h / clean - 1.0)
    return rows


def _f(v: Any, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def table(res: dict[str, dict[str, dict[str, Any]]]) -> str:
    labels = list(res)
    names = list(next(iter(res.values())))
    lines = ["| scenario | " + " | ".join(f"{lab}: FAILSAFE % / status corner fail-safe % / heave vs clean % "
                                        f"/ reaction, recovery ms" for lab in labels) + " |",
             "|---|" + "---|" * len(labels)]
    for name in names:
        cells = []
        for lab in labels:
            r = res[lab][name]
            react = (f"; {_f(r.get('to_failsafe_ms'), '.1f')} / {_f(r.get('recovery_ms'), '.1f')}"
                     if "to_failsafe_ms" in r else "")
            cells.append(f"{_f(r['failsafe_pct'], '.2f')} / {r['status_corner_failsafe_pct']:.2f} / "
                         f"{_f(r['heave_vs_clean_pct'], '+.2f')}{react}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "| scenario | supervision | load | commands | outside 0..8 / bad CRC | replay unexplained | "
              "timeouts (bus) / clock withdrawn | INVALID events | withheld / too old | timer fail-safe | "
              "emulator late ticks | rejected |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in names:
        for lab in labels:
            r = res[lab][name]
            rej = ", ".join(f"{k} {v}" for k, v in r["rejected"].items() if k != "foreign") or "none"
            timeouts = (r["sensor_timeouts"] or 0) - (r["late_timeouts"] or 0)
            lines.append(f"| {name} | {lab} | {r['load_1min']:.1f} | {r['commands']} | {r['outside_0_8_or_bad_crc']} | "
                         f"{r['replay_unexplained']} of {r['replay_commands']} | {timeouts} / {r['late_timeouts']} | "
                         f"{r['invalid_events']} | {r['commands_skipped']} / {r['stale_commands']} | "
                         f"{r['timer_failsafe_commands']} | {r['emulator_ticks_late']} | {rej} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--out", type=Path, default=None, help="bench folders (default: a temporary one)")
    p.add_argument("--per-frame", action="store_true", help="also the state machine with one entry per frame")
    p.add_argument("--only", action="append", help="run only this scenario (repeatable)")
    args = p.parse_args(argv)
    configs: list[tuple[str, dict[str, Any] | None]] = [("before (strict)", STRICT)]
    if args.per_frame:
        configs.append(("E2E SM per frame", PER_FRAME))
    configs.append(("E2E SM (default)", None))
    with tempfile.TemporaryDirectory(prefix="bus-faults-live-") as tmp:
        out = args.out or Path(tmp)
        res = {label: run_config(label, sup, out, args.only) for label, sup in configs}
    print(table(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    sm = res["E2E SM (default)"]
    flood = sm.get("flood 500/s", {}).get("failsafe_pct")
    crc = sm.get("sporadic CRC 1 %", {}).get("failsafe_pct")
    print(f"\ntargets (default): flood 500/s FAILSAFE {_f(flood, '.2f')} % (<= 1 %), sporadic CRC 1 % "
          f"{_f(crc, '.2f')} % (0), outside 0..8 {sum(r['outside_0_8_or_bad_crc'] for r in sm.values())} (0)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
