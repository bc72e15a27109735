"""Fuzz benchmark: ≥ 1 000 000 frames through the daemon's supervision and firmware step.

Frames from ``affosmc.tools.fuzz.FrameFuzzer`` (random and structure-aware: valid CRC with wild and
extreme values, right ID with wrong DLC, counter walks, actuator steps out of range, remote,
error and extended frames, objects that are no frame), interleaved with a real stream of
good sample sets so that the corners become valid and the step runs on what gets through.
Every frame goes through ``DaemonCore.process`` and ``tick`` with the time advancing 0..3 ms.

Prints frames/s, the rejects by cause, sample sets and commands, and checks: no exception,
every DamperCommand with a good CRC and steps 0..8, every frame either accepted or counted
under exactly one cause, the step's vehicle speed unknown (-1) or within 0..speed_max_mps.
Exit status 1 when a check fails.

    .venv/bin/python benchmarks/fuzz_supervision.py                  # 1 000 000 frames
    .venv/bin/python benchmarks/fuzz_supervision.py --frames 200000 --seed 3
"""

from __future__ import annotations

import argparse
import random
import sys
import time

import can
import numpy as np

from affosmc.daemon.loop import core_from_settings
from affosmc.daemon.settings import parse_settings
from affosmc.daemon.supervision import IMPLAUSIBLE, UNKNOWN_SPEED
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.tools.fuzz import FrameFuzzer

ACC = FrameCodec(registry.SENSOR_ACCEL)
STR = FrameCodec(registry.SENSOR_STROKE)
CMD = FrameCodec(registry.DAMPER_COMMAND)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    ctl = core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "fuzz"}}))
    ctl.warm_up()
    fuzz = FrameFuzzer(args.seed)
    rng = random.Random(args.seed + 1)
    sup = ctl.sup
    streams = [s for s in (sup.accel, sup.stroke, sup.status, sup.speed) if s is not None]  # the supervised messages
    bad_commands = 0
    commands = 0
    speed_known = 0  # frames after which the step had a vehicle speed
    bad_speeds = 0
    uncounted = 0
    n_good = 0
    now = 0.0
    t0 = time.perf_counter()
    for i in range(args.frames):
        if i % 3 == 0:  # a good sample set now and then: valid corners, steps on what passes
            n_good += 1
            values = np.array([0.3, -0.2, 0.1, 0.0])
            msg: object = can.Message(arbitration_id=(ACC if n_good % 2 else STR).frame_id, is_extended_id=False,
                                      data=(ACC.encode(values, n_good // 2) if n_good % 2 else
                                            STR.encode(values * 0.01, n_good // 2)))
        else:
            msg = fuzz.frame()
        now += rng.choice((0.0, 0.0005, 0.001, 0.002, 0.003))
        before = sup.rejected_total + sup.rejected["foreign"] - sup.rejected[IMPLAUSIBLE]
        accepted_before = [s.frame for s in streams]
        out = ctl.process(now, msg) + ctl.tick(now)
        after = sup.rejected_total + sup.rejected["foreign"] - sup.rejected[IMPLAUSIBLE]
        accepted = any(s.frame is msg and s.frame is not b for s, b in
                       zip(streams, accepted_before, strict=True))
        if (after - before) + int(accepted) != 1:
            uncounted += 1
        if sup.speed_mps != UNKNOWN_SPEED:  # the step's IN_SPEED_MPS: unknown, or a plausible speed
            speed_known += 1
            if not 0.0 <= sup.speed_mps <= sup.config.speed_max_mps:
                bad_speeds += 1
        for m in out:
            if m.arbitration_id != CMD.frame_id:
                continue
            commands += 1
            values, _c, crc_ok = CMD.decode(bytes(m.data))
            steps = values[1:]
            if not crc_ok or np.any((steps < 0) | (steps > 8)) or np.any(steps != np.round(steps)):
                bad_commands += 1
    elapsed = time.perf_counter() - t0
    print(f"fuzz: {args.frames} frames (seed {args.seed}) in {elapsed:.1f} s: {args.frames / elapsed:,.0f} frames/s")
    print(f"sample sets {sup.samples}, commands {commands}, corners valid at the end {sup.valid.tolist()}")
    print(f"rejected: {dict(sup.rejected)}")
    print(f"error frames by kind: {dict(sup.error_frames)}")
    print(f"E2E transitions into INVALID: {sup.invalid_events()}")
    print(f"vehicle speed: known after {speed_known} frames, not valid {sup.speed_not_valid}, "
          f"timeouts {sup.speed_timeouts}")
    print(f"checks: commands outside 0..8 or bad CRC {bad_commands}; frames neither accepted nor counted "
          f"under exactly one cause {uncounted}; speeds outside 0..speed_max_mps {bad_speeds}; exceptions 0")
    ok = bad_commands == 0 and uncounted == 0 and bad_speeds == 0 and commands > 0
    print(f"verdict: {'ok' if ok else 'FAILED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
