"""Bus-free: what a diagnostic flood costs the daemon's loop per sample set, with and without it.

The same order of work as ``daemon.loop.run``: every received frame is processed (sensor frames
by the controller, diagnostic frames by the diagnostic service) and followed by one
``DiagService.poll``. Sensor sample sets arrive every 2 ms; in the flood run ``--rate``
diagnostic frames per second (valid requests with multi-frame answers acknowledged by flow
control, fuzzed single/first/consecutive frames, garbage) are spread between them. Thread CPU
time (``time.thread_time``, so a shared machine's preemption does not count) of:

- the command path: the frame completing a sample set → its DamperCommand (the diagnostics
  never run inside it; the figure shows it does not change);
- every ``poll``: the longest is the most a frame arriving during diagnostics can wait;
- the whole loop's work per 2 ms sample period (sensor + diagnostic frames + polls): while it
  stays below the period on a core of its own (SCHED_FIFO on the car), no command is late.

    .venv/bin/python benchmarks/diag_flood_core.py --sets 20000 --rate 4000
"""

from __future__ import annotations

import argparse
import gc
import os
import random
import tempfile
import time

import can
import numpy as np

from affosmc.daemon.diag import service
from affosmc.daemon.loop import core_from_settings
from affosmc.daemon.settings import parse_settings
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec

VALID = [bytes.fromhex(h) for h in ("03 22 01 10", "03 22 02 00", "02 3e 00", "03 19 02 ff",
                                     "07 22 f1 87 f1 89 f1 90", "03 22 01 01", "02 10 03", "02 27 01")]


def diag_frame(rng: random.Random, ids: registry.DiagIds) -> can.Message:
    r = rng.random()
    arb = ids.functional_request if r > 0.9 else ids.physical_request
    if r < 0.45:
        data = rng.choice(VALID)
    elif r < 0.6:
        data = bytes((rng.randrange(1, 8),)) + rng.randbytes(7)
    elif r < 0.7:
        size = rng.randrange(8, 600)
        data = bytes((0x10 | size >> 8, size & 0xFF)) + rng.randbytes(6)
    elif r < 0.8:
        data = bytes((0x20 | rng.randrange(16),)) + rng.randbytes(7)
    else:
        data = rng.randbytes(rng.randrange(0, 9))
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False)


def run(sets: int, rate_hz: float, seed: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        settings = parse_settings({"bus": {"interface": "virtual", "channel": "x"},
                                   "diag": {"store": os.path.join(tmp, "diag.sqlite")}})
        ctl = core_from_settings(settings)
        ctl.warm_up()
        svc = service.from_settings(settings, ctl, 0.0)
        acc, stro = FrameCodec(registry.SENSOR_ACCEL), FrameCodec(registry.SENSOR_STROKE)
        ids = registry.diag_ids()
        rng = random.Random(seed)
        period = acc.cycle_time_s
        per_set = rate_hz * period
        a_vals = np.zeros(len(acc.signals))
        s_vals = np.zeros(len(stro.signals))
        cmd_path, polls, per_period = [], [], []
        carry = 0.0
        gc.collect()
        gc.freeze()
        gc.disable()  # as the daemon (realtime.gc_freeze)
        for n in range(sets):
            t = n * period
            a_vals[:] = 0.5 * np.sin(2 * np.pi * 1.5 * t)
            s_vals[:] = 0.01 * np.sin(2 * np.pi * 1.5 * t)
            frames = [can.Message(arbitration_id=acc.frame_id, data=acc.encode(a_vals, n % 16), is_extended_id=False),
                      can.Message(arbitration_id=stro.frame_id, data=stro.encode(s_vals, n % 16), is_extended_id=False)]
            carry += per_set
            k = int(carry)
            carry -= k
            diag = [diag_frame(rng, ids) for _ in range(k)]
            period_cpu = 0.0
            for i, msg in enumerate(frames + diag):
                now = t + i * period / (2 + k)
                c0 = time.thread_time()
                if svc.wants(msg):
                    svc.on_frame(now, msg)
                else:
                    out = ctl.process(now, msg)
                    if out and out[0].arbitration_id == ctl.cmd.frame_id:
                        cmd_path.append(time.thread_time() - c0)
                c1 = time.thread_time()
                replies = svc.poll(now)
                c2 = time.thread_time()
                polls.append(c2 - c1)
                period_cpu += c2 - c0
                for r in replies:  # the tester acknowledges first frames at once
                    if r.data and r.data[0] >> 4 == 1:
                        svc.on_frame(now, can.Message(arbitration_id=ids.physical_request,
                                                      data=b"\x30\x00\x00", is_extended_id=False))
            per_period.append(period_cpu)
        svc.close()
        gc.enable()
    us = 1e6

    def p(x: list[float], q: float) -> float:
        return float(np.percentile(x, q) * us)

    return {"diag_frames_per_s": rate_hz, "requests_served": svc.requests,
            "cmd_path_p50_us": p(cmd_path, 50), "cmd_path_p99_us": p(cmd_path, 99),
            "cmd_path_max_us": max(cmd_path) * us,
            "poll_p99_us": p(polls, 99), "poll_p999_us": p(polls, 99.9), "poll_max_us": max(polls) * us,
            "loop_cpu_per_2ms_p50_us": p(per_period, 50), "loop_cpu_per_2ms_p99_us": p(per_period, 99),
            "loop_cpu_per_2ms_max_us": max(per_period) * us,
            "periods_over_2ms": int(sum(x > period for x in per_period))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=20_000, help="sample sets (2 ms each)")
    parser.add_argument("--rate", type=float, default=4000.0, help="diagnostic frames per second in the flood")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    for rate in (0.0, args.rate):
        row = run(args.sets, rate, args.seed)
        print("  ".join(f"{k} {v:.0f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
