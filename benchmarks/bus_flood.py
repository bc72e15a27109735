"""A babbling node: random payloads on the emulator's own IDs, as a separate bus client.

Opens its own python-can bus (``--interface remote --channel ws://127.0.0.1:PORT/`` for the
loopback hub, or ``socketcan vcan0``) and sends, at ``--rate`` frames/s until SIGTERM/SIGINT or
``--duration``, frames of the right DLC on a random one of the IDs the emulator sends
(SensorAccel, SensorStroke, DamperStatus, EmuTruth) with seeded random payloads — the
``garbage kinds=[own_id]`` of the emulator's fault injector, but from a third process, so the
daemon sees the forged frames interleaved by the bus and not by the emulator's tick. Sends in
2 ms batches on a monotonic schedule (catching up after a late wake-up); prints the count sent.

    python benchmarks/bus_flood.py --interface remote --channel ws://127.0.0.1:PORT/ --rate 500 --seed 1
"""

from __future__ import annotations

import argparse
import random
import signal
import sys
import time

import can

from affosmc.dbc.codec import FrameCodec
from affosmc.emulator.faults import EMULATOR_MESSAGES

BATCH_S = 0.002  # s between batches


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--interface", default="remote")
    p.add_argument("--channel", required=True)
    p.add_argument("--rate", type=float, required=True, help="frames/s")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--duration", type=float, default=None, help="s (default: until SIGTERM)")
    args = p.parse_args(argv)
    stop = {"now": False}

    def on_signal(_signum: int, _frame: object) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    codecs = sorted((FrameCodec(n) for n in EMULATOR_MESSAGES), key=lambda c: c.frame_id)
    rng = random.Random(args.seed)
    bus = can.Bus(interface=args.interface, channel=args.channel)
    sent = errors = 0
    credit = 0.0
    t0 = time.monotonic()
    next_t = t0
    try:
        while not stop["now"] and (args.duration is None or time.monotonic() - t0 < args.duration):
            now = time.monotonic()
            if now < next_t:
                time.sleep(next_t - now)
                continue
            credit += args.rate * BATCH_S
            next_t += BATCH_S
            while credit >= 1.0:
                credit -= 1.0
                codec = rng.choice(codecs)
                msg = can.Message(arbitration_id=codec.frame_id, data=rng.randbytes(codec.dlc), is_extended_id=False)
                try:
                    bus.send(msg)
                    sent += 1
                except can.CanError:
                    errors += 1
    finally:
        bus.shutdown()
    print(f"flood: {sent} frames sent in {time.monotonic() - t0:.2f} s ({errors} send errors)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
