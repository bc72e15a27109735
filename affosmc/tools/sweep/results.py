"""A sweep's results: the table, the summary and the figures.

Rows are grouped per cell and seed (road, speed, plant, seed); in each group ``gap_closed``,
``gap_closed_wk`` and ``gap_closed_av`` (on RMS heave, Wk heave and ISO 2631-1 a_v) are filled
exactly as ``affosmc sim`` fills them, and every comfort metric gets a ratio to the best passive
law of the group (``ratio_<metric>``), travel max a ratio to passive soft's (``travel_ratio_soft``,
the travel limit). The summary gives, per cell and law, the mean and the spread (sample standard
deviation) over the seeds of each ratio and of each gap.
"""

from __future__ import annotations

import importlib.util
import json
import math
import pathlib
import re
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from affosmc.base.laws import CONTROLLERS, PASSIVE
from affosmc.tools.metrics import METRIC_KEYS, fill_gap_closed

GROUP = ("road", "speed_kmh", "plant", "seed")
CELL = ("road", "speed_kmh", "plant")
# Metrics compared with the best passive law (lower is better).
RATIO_KEYS = (*(k for k in METRIC_KEYS if k.endswith(("_mps2", "_radps2")) and not k.startswith("tracking")),
              "tyre_load_rms_ratio")
SOFT = "passive-soft"
GAP_KEYS = ("gap_closed", "gap_closed_wk", "gap_closed_av")  # what metrics.fill_gap_closed sets
# The identity columns of a row (runs.spec_columns), the table's first columns.
IDENTITY = ("road", "speed_kmh", "plant", "load_kg", "damper_deviation", "friction_n", "seed", "controller",
            "duration_s", "gains")


def ratio_keys(rows: Iterable[dict[str, Any]]) -> tuple[str, ...]:
    """RATIO_KEYS plus any comfort metric a newer ``sim --json`` row carries (``*_mps2`` etc.)."""
    seen = dict.fromkeys(RATIO_KEYS)
    for r in rows:
        for k, v in r.items():
            if k.endswith(("_mps2", "_radps2")) and not k.startswith(("tracking", "ratio_")) and \
                    isinstance(v, (int, float)):
                seen.setdefault(k)
    return tuple(seen)


def complete_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Copies of ``rows`` with gap_closed (as ``affosmc sim``) and the ratio columns filled in."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in GROUP), []).append(dict(r))
    keys = ratio_keys(rows)
    out: list[dict[str, Any]] = []
    for group in groups.values():
        fill_gap_closed(group)
        passive = [r for r in group if r["controller"] in PASSIVE]
        soft = next((r for r in group if r["controller"] == SOFT), None)
        for r in group:
            for k in keys:
                vals = [p[k] for p in passive if isinstance(p.get(k), (int, float))]
                best = min(vals) if vals else None
                v = r.get(k)
                r[f"ratio_{k}"] = v / best if isinstance(v, (int, float)) and best else None
            limit = soft["travel_max_mm"] if soft else None
            r["travel_ratio_soft"] = r["travel_max_mm"] / limit if limit else None
        out.extend(group)
    return out


def _flat(value: Any) -> Any:
    if isinstance(value, (list, dict)):
        return json.dumps(value, sort_keys=True)
    return value


def to_frame(rows: Sequence[dict[str, Any]]) -> pd.DataFrame:
    """The table: one row per cell x law x seed; list or mapping values as JSON text."""
    if not rows:  # every run failed: an empty table with the identity columns
        return pd.DataFrame(columns=[*IDENTITY, "key"])
    frame = pd.DataFrame([{k: _flat(v) for k, v in r.items()} for r in rows])
    for col in frame.columns:  # a column mixing numbers and JSON text (scalar and per-corner plants)
        if frame[col].map(lambda v: isinstance(v, str)).any() and col not in ("road", "plant", "controller", "key"):
            frame[col] = frame[col].map(lambda v: v if isinstance(v, str) else json.dumps(v))
    return frame.sort_values(["road", "speed_kmh", "plant", "seed", "controller"], kind="stable").reset_index(
        drop=True)


def has_parquet() -> bool:
    return importlib.util.find_spec("pyarrow") is not None


TABLE_NAMES = ("table.parquet", "table.csv")  # what write_table can write: the one it does not is removed


def write_table(frame: pd.DataFrame, out_dir: pathlib.Path, fmt: str = "auto") -> pathlib.Path:
    """``table.parquet`` when pyarrow is there (or ``fmt='parquet'``), else ``table.csv``."""
    use_parquet = fmt == "parquet" or (fmt == "auto" and has_parquet())
    path = out_dir / TABLE_NAMES[0 if use_parquet else 1]
    tmp = path.with_name(f".{path.name}.tmp")
    if use_parquet:
        frame.to_parquet(tmp, index=False)
    else:
        frame.to_csv(tmp, index=False, float_format="%.17g")
    tmp.replace(path)
    return path


def remove_stale_tables(out_dir: pathlib.Path, keep: pathlib.Path) -> list[pathlib.Path]:
    """Remove the table of the other format (``TABLE_NAMES``) an earlier sweep wrote into ``out_dir``: a rerun
    with another ``--format`` (or with pyarrow installed or removed since) would leave it beside ``keep``, and a
    reader taking either name would read a stale table. Returns the removed paths."""
    stale = [out_dir / name for name in TABLE_NAMES if name != keep.name and (out_dir / name).is_file()]
    for path in stale:
        path.unlink()
    return stale


def read_table(path: str | pathlib.Path) -> pd.DataFrame:
    p = pathlib.Path(path)
    return pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)


def _stats(values: Sequence[Any]) -> dict[str, float | int | None]:
    vals = np.array([float(v) for v in values if v is not None and math.isfinite(float(v))])
    if vals.size == 0:
        return {"mean": None, "std": None, "n": 0}
    std = float(vals.std(ddof=1)) if vals.size > 1 else None  # one seed has no spread to report
    return {"mean": float(vals.mean()), "std": std, "n": int(vals.size)}


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per cell and law: mean and spread over seeds of every ratio and of the three gaps closed."""
    keys = [f"ratio_{k}" for k in ratio_keys(rows)] + ["travel_ratio_soft", *GAP_KEYS]
    cells: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault((*(r[k] for k in CELL), r["controller"]), []).append(r)
    out = []
    for (road, speed, plant, law), group in cells.items():
        entry: dict[str, Any] = {"road": road, "speed_kmh": speed, "plant": plant, "controller": law,
                                 "seeds": sorted(r["seed"] for r in group)}
        for k in keys:
            entry[k] = _stats([r.get(k) for r in group])
        out.append(entry)
    return out


def write_summary(summary: dict[str, Any], out_dir: pathlib.Path) -> pathlib.Path:
    path = out_dir / "summary.json"
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(summary, indent=1, allow_nan=False, default=float))
    tmp.replace(path)
    return path


# ---------------------------------------------------------------------------------------- figures


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower()


def heat_map(frame: pd.DataFrame, law: str, path: pathlib.Path, value: str = "gap_closed") -> pathlib.Path:
    """Road x speed, colour = mean ``value`` over seeds; one panel per plant variant."""
    plt = _pyplot()
    from matplotlib.colors import TwoSlopeNorm

    rows = frame[frame["controller"] == law]
    plants = list(dict.fromkeys(rows["plant"]))
    roads = list(dict.fromkeys(frame["road"]))
    speeds = sorted(set(frame["speed_kmh"]))
    fig, axes = plt.subplots(1, len(plants), figsize=(1.2 + 1.1 * len(speeds) * len(plants), 1.0 + 0.55 * len(roads)),
                             squeeze=False, constrained_layout=True)
    mean = rows.groupby(["plant", "road", "speed_kmh"])[value].mean()
    vals = np.array([v for v in mean.to_numpy() if np.isfinite(v)]) if len(mean) else np.array([0.0])
    lim = max(0.05, float(np.max(np.abs(vals))) if vals.size else 0.05)
    norm = TwoSlopeNorm(vcenter=0.0, vmin=-lim, vmax=lim)
    image = None
    for ax, plant in zip(axes[0], plants, strict=True):
        grid = np.full((len(roads), len(speeds)), np.nan)
        for i, road in enumerate(roads):
            for j, speed in enumerate(speeds):
                key = (plant, road, speed)
                if key in mean.index:
                    grid[i, j] = mean[key]
        image = ax.imshow(grid, cmap="RdBu", norm=norm, aspect="auto")
        for i in range(len(roads)):
            for j in range(len(speeds)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(speeds)), [f"{s:g}" for s in speeds])
        ax.set_yticks(range(len(roads)), roads)
        ax.set_xlabel("speed [km/h]")
        ax.set_title(f"plant {plant}", fontsize=9)
    axes[0][0].set_ylabel("road")
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), label=f"{value} (mean over seeds)")
    fig.suptitle(f"{law}: {value}", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def box_plot(frame: pd.DataFrame, laws: Sequence[str], path: pathlib.Path,
             value: str = "ratio_heave_rms_mps2") -> pathlib.Path:
    """Distribution over every cell and seed of ``value`` per law; 1 = the best passive law."""
    plt = _pyplot()
    data = [frame.loc[frame["controller"] == law, value].dropna().to_numpy(dtype=float) for law in laws]
    fig, ax = plt.subplots(figsize=(1.5 + 0.9 * len(laws), 4.0), constrained_layout=True)
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(laws) + 1), list(laws), rotation=30, ha="right")
    ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
    ax.set_ylabel(f"{value.removeprefix('ratio_')} / best passive")
    ax.set_title("heave RMS ratio to the best passive law, every cell and seed", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def heat_map_name(law: str) -> str:
    return f"gap-closed-{_slug(law)}.png"


BOX_PLOT_NAME = "heave-ratio-box.png"
# Every figure name write_figures can give: those of an earlier sweep that this one does not make are removed.
FIGURE_NAMES = frozenset({*(heat_map_name(law) for law in CONTROLLERS), BOX_PLOT_NAME})


def write_figures(frame: pd.DataFrame, laws: Sequence[str], out_dir: pathlib.Path) -> list[pathlib.Path]:
    """A heat map per law (passive laws have none: their gap is 0 or below by definition) and the box plot."""
    out_dir.mkdir(parents=True, exist_ok=True)
    present = set(frame["controller"]) if len(frame) else set()
    with_rows = [law for law in laws if law in present]  # a law whose every run failed has no figure
    paths = [heat_map(frame, law, out_dir / heat_map_name(law)) for law in with_rows if law not in PASSIVE]
    if with_rows:
        paths.append(box_plot(frame, with_rows, out_dir / BOX_PLOT_NAME))
    return paths


def remove_stale_figures(out_dir: pathlib.Path, keep: Sequence[pathlib.Path]) -> list[pathlib.Path]:
    """Remove the figures an earlier sweep wrote into ``out_dir`` (``FIGURE_NAMES``) that are not in ``keep``:
    a law no longer in the grid, or one whose every run failed, or every figure when none is made now.
    Nothing else in the folder is touched. Returns the removed paths."""
    kept = {p.name for p in keep}
    stale = [out_dir / name for name in sorted(FIGURE_NAMES - kept) if (out_dir / name).is_file()]
    for path in stale:
        path.unlink()
    return stale
