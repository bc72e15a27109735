"""Availability and safety under bus faults: the E2E state machine against the strict rule before it.

Every scenario runs through ``affosmc.tools.lockstep`` (emulator core and daemon core in one process
on scenario time: exact, not at the mercy of the machine's scheduler), with the daemon's
default supervision (E2E state machine, one window entry per cycle of the sender), with the
state machine taking one entry per received frame (``e2e_results: frame``) and with the strict
rule before it (any error fails every corner, 25 good in a row recover: ``e2e_window 25``, both
error maxima 0, per frame). All with the bench's daemon settings over the hub (sensor timeout
10 periods, 21 ms).

Scenarios (AFFOSMC, road D, 20 km/h, faults from 1 s to the end unless said):
- clean;
- garbage flood of random payloads on the emulator's own IDs at 100, 500, 2000 frames/s;
- sporadic CRC errors on 1 % and 5 % of the SensorAccel and of the SensorStroke frames;
- SensorAccel lost for 100 ms at 5 s; every SensorAccel frame corrupted (bad CRC) for 100 ms at 5 s:
  time from the last good frame to the first FAILSAFE command, and from the end of the fault to
  the first command with all corners valid.

Printed per scenario: DamperCommands with any corner in fail-safe, in FAILSAFE mode, heave RMS
against the clean run of the same supervision, commands from a frame that failed a check,
commands outside 0..8, rejects by cause.

    .venv/bin/python benchmarks/bus_faults.py                 # 10 s scenarios, about a minute
    .venv/bin/python benchmarks/bus_faults.py --duration 20 --json bus-faults.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from affosmc.dbc import registry
from affosmc.tools.lockstep import PER_FRAME, STRICT, LockstepResult, run_lockstep

FAULT_START_S = 1.0
EVENT_S = 5.0  # start of the lost/corrupted message
EVENT_LEN_S = 0.1
PERIOD_S = 0.002


def scenarios() -> dict[str, list[dict[str, Any]]]:
    own = {"kind": "garbage", "kinds": ["own_id"], "seed": 1, "start_s": FAULT_START_S}
    sporadic = [{"kind": "bad_crc", "message": m, "seed": i + 11, "start_s": FAULT_START_S}
                for i, m in enumerate((registry.SENSOR_ACCEL, registry.SENSOR_STROKE))]
    event = {"message": registry.SENSOR_ACCEL, "start_s": EVENT_S, "duration_s": EVENT_LEN_S}
    return {
        "clean": [],
        "flood 100/s": [{**own, "rate_hz": 100.0}],
        "flood 500/s": [{**own, "rate_hz": 500.0}],
        "flood 2000/s": [{**own, "rate_hz": 2000.0}],
        "sporadic CRC 1 %": [{**f, "probability": 0.01} for f in sporadic],
        "sporadic CRC 5 %": [{**f, "probability": 0.05} for f in sporadic],
        "SensorAccel lost 100 ms": [{"kind": "drop", **event}],
        "SensorAccel corrupted 100 ms": [{"kind": "bad_crc", **event}],
    }


def figures(name: str, r: LockstepResult, clean: LockstepResult | None) -> dict[str, Any]:
    row: dict[str, Any] = {
        "commands": r.commands, "corner_failsafe": r.corner_failsafe, "failsafe_mode": r.failsafe_mode,
        "corner_failsafe_pct": 100.0 * r.corner_failsafe_share, "failsafe_mode_pct": 100.0 * r.failsafe_share,
        "heave_rms_mps2": r.heave_rms_mps2,
        "heave_vs_clean_pct": None if clean is None else 100.0 * (r.heave_rms_mps2 / clean.heave_rms_mps2 - 1.0),
        "from_failed_frame": r.from_failed_frame, "outside_0_8": r.outside_range,
        "rejected": {k: v for k, v in r.rejected.items() if v}, "injected": r.injected,
        "invalid_events": {k: v for k, v in r.e2e_invalid_events.items() if v},
    }
    if name.startswith("SensorAccel"):
        last_good = EVENT_S - PERIOD_S  # the last SensorAccel frame before the fault (tick n - 1)
        fs = r.first_command_after(EVENT_S, failsafe=True)
        ok = r.first_command_after(EVENT_S + EVENT_LEN_S, failsafe=False)
        row["to_failsafe_ms"] = None if fs is None else 1e3 * (fs - last_good)
        row["recovery_ms"] = None if ok is None else 1e3 * (ok - (EVENT_S + EVENT_LEN_S))
    return row


def run_all(duration_s: float) -> dict[str, dict[str, dict[str, Any]]]:
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for label, sup in (("before (strict)", STRICT), ("E2E SM per frame", PER_FRAME), ("E2E SM (default)", None)):
        clean: LockstepResult | None = None
        out[label] = {}
        for name, faults in scenarios().items():
            t0 = time.perf_counter()
            r = run_lockstep(faults, supervision=sup, duration_s=duration_s)
            if name == "clean":
                clean = r
            out[label][name] = figures(name, r, clean)
            print(f"  {label:<17} {name:<29} {time.perf_counter() - t0:5.1f} s", file=sys.stderr, flush=True)
    return out


def _f(v: Any, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def table(res: dict[str, dict[str, dict[str, Any]]]) -> str:
    labels = list(res)
    lines = ["| scenario | " + " | ".join(
        f"{lab}: corner fail-safe % / FAILSAFE % / heave vs clean % / reaction, recovery ms" for lab in labels) + " |",
        "|---|" + "---|" * len(labels)]
    for name in res[labels[0]]:
        cells = []
        for lab in labels:
            r = res[lab][name]
            react = (f"; {_f(r.get('to_failsafe_ms'), '.1f')} / {_f(r.get('recovery_ms'), '.1f')}"
                     if "to_failsafe_ms" in r else "")
            cells.append(f"{r['corner_failsafe_pct']:.2f} / {r['failsafe_mode_pct']:.2f} / "
                         f"{_f(r['heave_vs_clean_pct'], '+.2f')}{react}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("| scenario | supervision | commands | from a failed frame | outside 0..8 | rejected "
                 "| INVALID events |")
    lines.append("|---|---|---|---|---|---|---|")
    for name in res[labels[0]]:
        for lab in labels:
            r = res[lab][name]
            rej = ", ".join(f"{k} {v}" for k, v in r["rejected"].items() if k != "foreign") or "none"
            inv = ", ".join(f"{k} {v}" for k, v in r["invalid_events"].items()) or "none"
            lines.append(f"| {name} | {lab} | {r['commands']} | {r['from_failed_frame']} | {r['outside_0_8']} | "
                         f"{rej} | {inv} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=10.0, help="scenario length in s (default 10)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = p.parse_args(argv)
    res = run_all(args.duration)
    print(table(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    sm = res["E2E SM (default)"]
    ok = (sm["flood 500/s"]["corner_failsafe_pct"] <= 1.0 and sm["sporadic CRC 1 %"]["corner_failsafe"] == 0
          and all(r["from_failed_frame"] == 0 and r["outside_0_8"] == 0 for r in sm.values()))
    print(f"\ntargets (flood 500/s <= 1 %, sporadic 1 % = 0, none from a failed frame, none outside 0..8): "
          f"{'met' if ok else 'MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
