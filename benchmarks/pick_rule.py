"""The adoption rule on a record of draws (tune_grid.py --record): which draws beat a reference draw.

A draw qualifies when it misses fewer (cell, target) pairs than the reference (a_v within the seed spread,
parts, travel, tyre: grid_verdict's rules; the gap clause is not counted), misses none the reference
does not, and its mean a_v ratio is not worse than the reference's by more than the standard error of
the paired difference over the cells. Among those: the fewest misses, then the lowest mean.

    python benchmarks/pick_rule.py docs/tuning/grid-skyhook-heave-light.jsonl --reference 0

With ``--travel-margin M`` a travel max within M below passive soft's counts as missed too (for the reference as
well), unless it is soft's own to the bit: a tie on the tuning seeds lands either side of soft's on held-out ones.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from grid_verdict import verdicts


def misses(cells: list[dict[str, Any]], travel_margin: float = 0.0) -> set[tuple[str, str, float, str]]:
    """The (cell, target) pairs missed; with ``travel_margin`` a travel max above 1 - margin x passive soft's counts
    as missed too, unless it is soft's own to the bit (a law that rode as soft there)."""
    out = {(c["plant"], c["road"], c["speed"], k) for c in cells for k, ok in verdicts(c).items()
           if k != "gap" and ok is False}
    if travel_margin > 0.0:
        out |= {(c["plant"], c["road"], c["speed"], "travel") for c in cells
                if c["travel"] != 1.0 and c["travel"] > 1.0 - travel_margin}
    return out


def paired(cells: list[dict[str, Any]], ref: list[dict[str, Any]]) -> tuple[float, float]:
    """Mean over the cells of the a_v ratio minus the reference's, and the standard error of that mean."""
    d = [c["av"] - r["av"] for c, r in zip(cells, ref, strict=True)]
    m = sum(d) / len(d)
    sd = math.sqrt(sum((x - m) ** 2 for x in d) / (len(d) - 1))
    return m, sd / math.sqrt(len(d))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("record")
    ap.add_argument("--reference", type=int, default=0, help="line (0-based) of the reference draw")
    ap.add_argument("--travel-margin", type=float, default=0.0,
                    help="count a travel max within this fraction below passive soft's as missed (a tie on tuning "
                         "seeds is a coin toss on held-out ones), unless it is soft's to the bit")
    args = ap.parse_args(argv)
    rows = [json.loads(line) for line in Path(args.record).read_text().splitlines() if line.strip()]
    ref = rows[args.reference]
    ref_miss = misses(ref["cells"], args.travel_margin)
    print(f"reference (line {args.reference}): mean {ref['mean_av']:.5f}, {len(ref_miss)} misses: "
          + ", ".join(f"{p} {r} {s:.0f} {k}" for p, r, s, k in sorted(ref_miss)))
    ok = []
    for i, row in enumerate(rows):
        if i == args.reference:
            continue
        m = misses(row["cells"], args.travel_margin)
        dm, se = paired(row["cells"], ref["cells"])
        new = sorted(m - ref_miss)
        gone = sorted(ref_miss - m)
        qualifies = len(m) < len(ref_miss) and not new and dm <= se
        if qualifies:
            ok.append((len(m), row["mean_av"], i))
        searched = {k: v for k, v in row["gains"].items() if k not in ref["gains"] or ref["gains"][k] != v}
        print(f"{i:3d} {'OK ' if qualifies else '   '} mean {row['mean_av']:.5f} d {dm:+.5f} (SE {se:.5f}) "
              f"misses {len(m)} new [{', '.join(f'{p} {r} {s:.0f} {k}' for p, r, s, k in new)}] "
              f"gone [{', '.join(f'{p} {r} {s:.0f} {k}' for p, r, s, k in gone)}] {json.dumps(searched)}")
    if ok:
        n, mean, i = min(ok)
        print(f"pick: line {i} ({n} misses, mean {mean:.5f}) {json.dumps(rows[i]['gains'])}")
    else:
        print("pick: none qualifies")
    return 0


if __name__ == "__main__":
    sys.exit(main())
