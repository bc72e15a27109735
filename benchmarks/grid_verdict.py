"""Per-cell target verdicts of laws on the grid, on the evaluation seeds (issue #10 targets).

For each law (name, or name=JSON gains) and each cell (road x speed x plant) over the seeds:
a_v ratio to the cell's best passive setting (mean +- spread of the per-seed ratio), the parts
(heave, roll, pitch, Wk heave), gap_closed_av, travel max / passive soft's, tyre-load RMS / best
passive's, and the verdicts of the targets:

- ``av``: a_v ratio - 1 within the seed spread (ratio <= 1 + sd);
- ``parts``: no part more than 2 % above the best passive setting;
- ``gap``: gap_closed_av >= 0.25, or, where ideal-semi-active itself closes less than 0.4
  (``bound`` column), at least 60 % of what it closes (roads C-E at 10-60 km/h only; elsewhere
  reported). Both gap_closed figures are means over the seeds of the per-seed gap;
- ``travel``: travel max <= passive soft's; ``tyre``: tyre-load RMS <= 1.05 x best passive's.

    python benchmarks/grid_verdict.py --seeds 1-8 skyhook skyhook-adaptive --out docs/tuning/grid-eval.md
    python benchmarks/grid_verdict.py --from-json eval.json --classes   # the gap clause by cell class
"""

from __future__ import annotations

import argparse
import json
import sys
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import policy_grid as G


def gap_limit(c: dict[str, Any]) -> float:
    """The gap_closed_av a cell asks for: 0.25, or 60 % of the bound's where the bound is below 0.4."""
    bound = c.get("gap_bound", float("nan"))
    return 0.6 * bound if bound == bound and bound < 0.4 else 0.25


def verdicts(c: dict[str, Any]) -> dict[str, bool | None]:
    gap_cell = c["road"] in "CDE" and c["speed"] <= 60
    return {
        "av": c["av"] <= 1.0 + c["av_sd"],
        "parts": max(c[k] for k in ("heave", "roll", "pitch", "wk")) <= 1.02,
        "gap": (c["gap_av"] >= gap_limit(c)) if gap_cell else None,
        "travel": c["travel"] <= 1.0,
        "tyre": c["tyre"] <= 1.05,
    }


def table(name: str, s: dict[str, Any]) -> str:
    lines = [f"### {name}", "", f"gains: `{json.dumps(s['gains'])}`", "",
             f"J = {s['J']:.4f}, mean a_v ratio {s['mean_av']:.4f}, worst {s['worst_av']:.4f}", "",
             "| plant | road | km/h | a_v | ± | heave | roll | pitch | Wk | gap_av | bound | gap asked | travel | tyre "
             "| misses |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    counts = {"av": 0, "parts": 0, "gap": 0, "travel": 0, "tyre": 0}
    for c in s["cells"]:
        v = verdicts(c)
        miss = [k for k, ok in v.items() if ok is False]
        for k in miss:
            counts[k] += 1
        lines.append(f"| {c['plant']} | {c['road']} | {c['speed']:.0f} | {c['av']:.3f} | {c['av_sd']:.3f} | "
                     f"{c['heave']:.3f} | {c['roll']:.3f} | {c['pitch']:.3f} | {c['wk']:.3f} | {c['gap_av']:.3f} | "
                     f"{c.get('gap_bound', float('nan')):.3f} | {gap_limit(c):.3f} | {c['travel']:.3f} | "
                     f"{c['tyre']:.3f} | {' '.join(miss) or '-'} |")
    n = len(s["cells"])
    n_gap = sum(1 for c in s["cells"] if verdicts(c)["gap"] is not None)
    lines += ["", f"cells missing: a_v {counts['av']}/{n}, parts {counts['parts']}/{n}, "
              f"gap_closed_av {counts['gap']}/{n_gap}, travel {counts['travel']}/{n}, tyre {counts['tyre']}/{n}", ""]
    return "\n".join(lines)


def gap_table(name: str, s: dict[str, Any]) -> str:
    """The gap_closed_av clause per cell of roads C-E at 10-60 km/h: what is asked, what is closed."""
    lines = [f"#### gap_closed_av clause, {name}", "",
             "| plant | road | km/h | gap_closed_av | ± | ideal-semi-active | asked | verdict | short by |",
             "|---|---|---|---|---|---|---|---|---|"]
    met = 0
    cells = [c for c in s["cells"] if verdicts(c)["gap"] is not None]
    for c in cells:
        limit = gap_limit(c)
        ok = c["gap_av"] >= limit
        met += ok
        how = ("met (bound <= 0: nothing to win)" if ok and c["gap_bound"] <= 0.0 else
               "met (>= 0.25)" if ok and limit == 0.25 else "met (>= 60 % of the bound)" if ok else "MISS")
        lines.append(f"| {c['plant']} | {c['road']} | {c['speed']:.0f} | {c['gap_av']:.3f} | {c['gap_av_sd']:.3f} | "
                     f"{c['gap_bound']:.3f} | {limit:.3f} | {how} | "
                     f"{'-' if ok else format(limit - c['gap_av'], '.3f')} |")
    short = [gap_limit(c) - c["gap_av"] for c in cells if c["gap_av"] < gap_limit(c)]
    frac = [c["gap_av"] / c["gap_bound"] for c in cells if c["gap_bound"] > 0.0]
    lines += ["", f"met {met}/{len(cells)}; short by {min(short, default=0):.3f} … {max(short, default=0):.3f} "
              f"(mean {sum(short) / max(len(short), 1):.3f}) where missed; closed {min(frac):.0%} … {max(frac):.0%} "
              f"of the bound's gap (mean {sum(frac) / len(frac):.0%}) where the bound is > 0", ""]
    return "\n".join(lines)


def gap_classes(summaries: dict[str, dict[str, Any]]) -> str:
    """The gap clause by cell class (road x plant, and speed) for several laws side by side: mean
    gap_closed_av of each law, of ideal-semi-active (the bound) and what the clause asks, and the
    cells met per law (roads C-E at 10-60 km/h only)."""
    names = list(summaries)
    first = summaries[names[0]]["cells"]
    gap_cells = [i for i, c in enumerate(first) if verdicts(c)["gap"] is not None]
    out = []
    for title, key in (("road x plant", lambda c: f"{c['road']} {c['plant']}"),
                       ("speed", lambda c: f"{c['speed']:.0f} km/h")):
        classes: dict[str, list[int]] = {}
        for i in gap_cells:
            classes.setdefault(key(first[i]), []).append(i)
        head = " | ".join(f"{n} gap_av | met" for n in names)
        out += [f"#### gap_closed_av clause by {title}", "",
                f"| class | cells | ideal-semi-active | asked | {head} |",
                "|---|---|---|---|" + "---|---|" * len(names)]
        for label, idx in classes.items():
            bound = sum(first[i]["gap_bound"] for i in idx) / len(idx)
            asked = sum(gap_limit(first[i]) for i in idx) / len(idx)
            row = []
            for n in names:
                cells = summaries[n]["cells"]
                gap = sum(cells[i]["gap_av"] for i in idx) / len(idx)
                met = sum(cells[i]["gap_av"] >= gap_limit(cells[i]) for i in idx)
                row.append(f"{gap:.3f} | {met}/{len(idx)}")
            out.append(f"| {label} | {len(idx)} | {bound:.3f} | {asked:.3f} | {' | '.join(row)} |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("laws", nargs="*", help="law or law=JSON-gains")
    ap.add_argument("--from-json", metavar="FILE", help="tables of the summaries of an earlier --json, no runs")
    ap.add_argument("--classes", action="store_true",
                    help="with --from-json: the gap clause by cell class, every law of the file side by side")
    ap.add_argument("--seeds", default="1-8")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", help="append the markdown tables here")
    ap.add_argument("--json", help="write the summaries as JSON here")
    args = ap.parse_args(argv)
    if args.from_json:
        loaded = json.loads(Path(args.from_json).read_text())
        if args.classes:
            print(gap_classes(loaded))
            return 0
        for spec, s in loaded.items():
            print(table(spec, s) + "\n" + gap_table(spec, s), flush=True)
        return 0
    seeds = G.parse_seeds(args.seeds)
    grid = G.cells(G.ROADS, G.SPEEDS, tuple(G.PLANTS))
    summaries = {}
    with Pool(args.workers) as pool:
        for spec in args.laws:
            law, _, gains = spec.partition("=")
            s = G.evaluate(law, json.loads(gains) if gains else {}, grid, seeds, args.duration, pool)
            summaries[spec] = s
            text = table(spec, s) + "\n" + gap_table(spec, s)
            print(text, flush=True)
            if args.out:
                with Path(args.out).open("a") as f:
                    f.write(text + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps(summaries, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
