"""100 000 random and structure-aware diagnostic requests against the daemon's diagnostics.

Two layers, both without a bus: (1) UDS requests straight into the server (random bytes,
known services with random sub-functions, DID lists, writes with random records, security and
routine requests, session changes), (2) random and structured ISO-TP frames (single, first,
consecutive, flow control, garbage) through the ISO-TP port and the whole ``poll`` path.
Checks after every request: no internal error (NRC 0x10), a response is positive for the
request's service or negative, security stays locked, and the controller's parameter array
and calibration version never change. Prints counts and the time per request.

    .venv/bin/python benchmarks/diag_fuzz.py --n 100000
"""

from __future__ import annotations

import argparse
import gc
import os
import random
import sys
import tempfile
import time

import can
import numpy as np

from affosmc.daemon.diag import service
from affosmc.daemon.diag.description import load
from affosmc.daemon.loop import core_from_settings
from affosmc.daemon.settings import parse_settings
from affosmc.dbc import registry

SIDS = [0x10, 0x11, 0x14, 0x19, 0x22, 0x27, 0x2E, 0x31, 0x3E, 0x85, 0x28, 0x34]


def request(rng: random.Random, dids: list[int]) -> bytes:
    kind = rng.random()
    if kind < 0.25:
        return rng.randbytes(rng.randrange(0, 24))
    if kind < 0.45:
        return bytes((rng.choice(SIDS), rng.randrange(256))) + rng.randbytes(rng.randrange(0, 12))
    if kind < 0.6:
        return b"\x22" + b"".join(rng.choice(dids).to_bytes(2, "big") for _ in range(rng.randrange(0, 20)))
    if kind < 0.75:
        return b"\x2e" + rng.choice(dids).to_bytes(2, "big") + rng.randbytes(rng.choice([0, 1, 8, 103, 104, 105]))
    if kind < 0.85:
        return bytes((0x27, rng.choice([1, 2, 3, 0x81]))) + rng.randbytes(rng.choice([0, 16, 32]))
    if kind < 0.95:
        return bytes((0x31, rng.randrange(5))) + rng.choice([0x0201, 0x0202, 0]).to_bytes(2, "big") + \
            rng.randbytes(rng.randrange(0, 4))
    return rng.choice([b"\x10\x03", b"\x10\x01", b"\x27\x01", b"\x3e\x00", b"\x11\x03", b"\x14\xff\xff\xff"])


def frame(rng: random.Random, ids: registry.DiagIds) -> can.Message:
    arb = rng.choice([ids.physical_request] * 4 + [ids.functional_request])
    kind = rng.random()
    if kind < 0.3:
        data = rng.randbytes(rng.randrange(0, 9))
    elif kind < 0.6:
        payload = request(rng, list(load().dids))[:7]
        data = bytes((len(payload),)) + payload
    elif kind < 0.75:
        size = rng.randrange(8, 4096)
        data = bytes((0x10 | size >> 8, size & 0xFF)) + rng.randbytes(6)
    elif kind < 0.9:
        data = bytes((0x20 | rng.randrange(16),)) + rng.randbytes(7)
    else:
        data = bytes((0x30 | rng.randrange(4), rng.randrange(256), rng.randrange(256)))
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="requests (as many again as frames)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    gc.collect()
    gc.freeze()
    gc.disable()  # as the daemon runs (realtime.gc_freeze): no collector pauses inside a poll
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        secret = os.path.join(tmp, "secret")
        with open(secret, "wb") as fh:
            fh.write(os.urandom(32))
        os.chmod(secret, 0o600)
        settings = parse_settings({"bus": {"interface": "virtual", "channel": "fuzz"},
                                   "diag": {"store": os.path.join(tmp, "diag.sqlite"), "secret_file": secret,
                                            "security_attempts": 10, "security_delay_s": 0.0}})
        ctl = core_from_settings(settings)
        svc = service.from_settings(settings, ctl, 0.0)
        params = ctl.params.copy()
        dids = [*load().dids, 0x0000, 0xF180, 0xFFFF]
        counts = {"requests": 0, "positive": 0, "negative": 0, "silent": 0, "frames": 0, "frames_out": 0}
        t = 0.0
        t0 = time.perf_counter()
        for _ in range(args.n):
            t += 0.001
            req = request(rng, dids)
            resp = svc.server.handle(t, req, rng.random() < 0.1)
            counts["requests"] += 1
            while svc.server.pending is not None:  # let the writer commit (clear DTC, attempts)
                time.sleep(0.0002)
                svc.server.poll(t)
            if resp is None:
                counts["silent"] += 1
            elif resp[0] == 0x7F:
                counts["negative"] += 1
                if resp[2] == 0x10:
                    print(f"internal error on {req.hex()}")
                    return 1
            elif resp[0] == req[0] + 0x40:
                counts["positive"] += 1
            else:
                print(f"response {resp.hex()} to {req.hex()}")
                return 1
            if svc.server.unlocked or not np.array_equal(ctl.params, params) or svc.versions.active != 0:
                print(f"calibration or security changed by {req.hex()}")
                return 1
        t_req = time.perf_counter() - t0
        ids = registry.diag_ids()
        t1 = time.perf_counter()
        wall = np.zeros(args.n)
        cpu = np.zeros(args.n)
        for i in range(args.n):
            t += 0.001
            svc.on_frame(t, frame(rng, ids))
            p0, c0 = time.perf_counter(), time.thread_time()
            counts["frames_out"] += len(svc.poll(t))
            wall[i], cpu[i] = time.perf_counter() - p0, time.thread_time() - c0
            counts["frames"] += 1
            while svc.server.pending is not None:
                time.sleep(0.0002)
                svc.poll(t)
            if svc.server.unlocked or not np.array_equal(ctl.params, params):
                print("calibration or security changed by a frame")
                return 1
        t_frames = time.perf_counter() - t1
        svc.close()
    print(f"{counts['requests']} requests: {counts['positive']} positive, {counts['negative']} negative, "
          f"{counts['silent']} silent; {t_req / args.n * 1e6:.1f} us per request")
    print(f"{counts['frames']} ISO-TP frames through poll(): {counts['frames_out']} frames out, "
          f"{t_frames / args.n * 1e6:.1f} us per frame; no crash, calibration unchanged, never unlocked")
    for name, x in (("wall", wall), ("thread CPU", cpu)):
        print(f"poll() {name} time per frame: p50 {np.percentile(x, 50) * 1e6:.0f} us, "
              f"p99 {np.percentile(x, 99) * 1e6:.0f} us, p99.9 {np.percentile(x, 99.9) * 1e6:.0f} us, "
              f"max {x.max() * 1e6:.0f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
