"""What one ReadDataByIdentifier costs the loop thread: ``UdsServer.handle`` timed per request.

The diagnostic service runs on the loop thread within ``diag.budget_us`` (400 us) per sample period;
one request must cost far less. The statistics windows are full (65 536 values each), as after
about 4 min of running. Printed per request: the median and the longest of ``--repeat`` calls and
the answer's length.

    .venv/bin/python benchmarks/diag_read_cost.py --repeat 50
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from affosmc.daemon.diag import service
from affosmc.daemon.diag.server import MAX_DIDS_PER_READ
from affosmc.daemon.loop import Stats, core_from_settings
from affosmc.daemon.settings import parse_settings

REQUESTS = {
    "22 F190 (vin)": b"\x22\xf1\x90",
    "22 0110 (loop statistics)": b"\x22\x01\x10",
    f"22 0110 x{MAX_DIDS_PER_READ}": b"\x22" + b"\x01\x10" * MAX_DIDS_PER_READ,
    "22 0200 (calibration gains)": b"\x22\x02\x00",
    f"22 0200 x{MAX_DIDS_PER_READ}": b"\x22" + b"\x02\x00" * MAX_DIDS_PER_READ,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=50, help="calls per request (default 50)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"},
                                   "diag": {"store": str(Path(tmp) / "diag.sqlite")}})
        ctl = core_from_settings(settings)
        stats = Stats()
        rng = np.random.default_rng(0)
        for window in (stats.processing_s, stats.jitter_s, stats.latency_s):
            for value in rng.random(65536) * 1e-3:
                window.add(float(value))
        stats.as_dict(ctl)  # a stats line
        svc = service.from_settings(settings, ctl, 0.0, stats)
        try:
            print(f"diag.budget_us {svc.config.budget_s * 1e6:.0f}")
            for label, request in REQUESTS.items():
                times = []
                answer = b""
                for _ in range(args.repeat):
                    t0 = time.perf_counter()
                    answer = svc.server.handle(1.0, request) or b""
                    times.append(time.perf_counter() - t0)
                print(f"{label:30s} median {np.median(times) * 1e6:7.1f} us  max {max(times) * 1e6:7.1f} us  "
                      f"answer {len(answer)} bytes ({answer[:3].hex(' ')})")
        finally:
            svc.close()


if __name__ == "__main__":
    main()
