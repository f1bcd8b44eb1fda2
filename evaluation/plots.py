"""Figures of a sweep (matplotlib, Agg canvas: no display, no global pyplot state).

* ``sum_rate.png``: R(t), mean across runs with its 95 % confidence band, per policy;
* ``load.png``: mean MAP load L(t) and MAP coverage over time, per policy;
* ``trajectories.png``: top view (x-y) of run 0, one panel per policy: the
  MAPs' paths (start o, end ^) over the UEs' tracks and final positions.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from evaluation._io import atomic_write


def new_figure(width: float, height: float):
    """A figure of ``width`` x ``height`` inches on its own Agg canvas (constrained layout)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Any, path: Path) -> Path:
    """Write ``fig`` to ``path`` as a 120 dpi PNG, atomically; returns ``path``."""
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=120))
    return path


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def plot_sum_rate(per_slot: dict[str, dict[str, np.ndarray]], path: Path, runs: int) -> Path:
    """R(t) in Mbps per policy, mean across runs with the 95 % CI band."""
    fig = new_figure(8, 4.5)
    ax = fig.add_subplot()
    for colour, (policy, cols) in zip(_colours(len(per_slot)), per_slot.items(), strict=True):
        mean = cols["sum_rate_mbps_mean"]
        t = np.arange(mean.size)
        ax.plot(t, mean, color=colour, lw=1.2, label=policy)
        ci = cols["sum_rate_mbps_ci95"]
        if np.all(np.isfinite(ci)):
            ax.fill_between(t, mean - ci, mean + ci, color=colour, alpha=0.15, lw=0)
    ax.set_xlabel("slot t")
    ax.set_ylabel("sum-rate R(t) [Mbps]")
    ax.set_title(f"Sum-rate, mean of {runs} runs with 95 % confidence band")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", loc="best")
    return save_png(fig, path)


def plot_load(per_slot: dict[str, dict[str, np.ndarray]], path: Path) -> Path:
    """Mean MAP load and MAP coverage (fraction of UEs served by MAPs) over time."""
    fig = new_figure(8, 6)
    ax_load, ax_cov = fig.subplots(2, 1, sharex=True)
    for colour, (policy, cols) in zip(_colours(len(per_slot)), per_slot.items(), strict=True):
        t = np.arange(cols["load_mean"].size)
        ax_load.plot(t, cols["load_mean"], color=colour, lw=1.2, label=policy)
        ax_cov.plot(t, cols["coverage_mean"], color=colour, lw=1.2, label=policy)
    ax_load.set_ylabel("mean MAP load L_i(t)")
    ax_cov.set_ylabel("MAP coverage  sum_i L_i(t)")
    ax_cov.set_xlabel("slot t")
    for ax in (ax_load, ax_cov):
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
    ax_load.legend(fontsize="small", loc="best")
    ax_load.set_title("Load of the MAPs, mean across runs")
    return save_png(fig, path)


def plot_trajectories(
    tracks: dict[str, dict[str, np.ndarray]], config: Any, path: Path, run: int = 0
) -> Path:
    """Top view of one run per policy: MAP paths over the UE tracks, the MBS as a square."""
    n = len(tracks)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig = new_figure(4.2 * cols, 4.0 * rows)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    w = config.area_size_m
    mbs = config.mbs_position_m
    for ax, (policy, arr) in zip(axes, tracks.items(), strict=False):
        ue = arr["ue_xy_m"]
        mask = arr["ue_mask"]
        for j in range(ue.shape[1]):
            if mask[:, j].any():
                xy = np.where(mask[:, j, None], ue[:, j], np.nan)
                ax.plot(xy[:, 0], xy[:, 1], color="0.75", lw=0.6, zorder=1)
        last = mask[-1]
        ax.scatter(ue[-1, last, 0], ue[-1, last, 1], s=8, color="0.35", zorder=2, label="UEs")
        maps = arr["map_positions_m"]
        for i, colour in enumerate(_colours(maps.shape[1])):
            ax.plot(maps[:, i, 0], maps[:, i, 1], color=colour, lw=1.4, zorder=3, label=f"MAP {i}")
            ax.plot(*maps[0, i, :2], "o", color=colour, ms=5, zorder=4)
            ax.plot(*maps[-1, i, :2], "^", color=colour, ms=7, zorder=4, mec="k", mew=0.5)
        ax.plot(mbs[0], mbs[1], "s", color="k", ms=6, zorder=4, label="MBS")
        ax.set_xlim(0, w)
        ax.set_ylim(0, w)
        ax.set_aspect("equal")
        ax.set_title(policy, fontsize="medium")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.2)
    axes[0].legend(fontsize="x-small", loc="best")
    for ax in axes[n:]:
        ax.set_axis_off()
    fig.suptitle(f"Run {run}: MAP trajectories (o start, ^ end) over the UE tracks")
    return save_png(fig, path)


def write_figures(
    summary: Any, tracks: dict[str, dict[str, np.ndarray]], out_dir: str | os.PathLike
) -> dict[str, Path]:
    """All figures of a :class:`~evaluation.harness.Summary`; ``tracks``: run 0 per policy."""
    out = Path(out_dir)
    return {
        "sum_rate_png": plot_sum_rate(summary.per_slot, out / "sum_rate.png", summary.runs),
        "load_png": plot_load(summary.per_slot, out / "load.png"),
        "trajectories_png": plot_trajectories(tracks, summary.config, out / "trajectories.png"),
    }


__all__ = [
    "new_figure",
    "plot_load",
    "plot_sum_rate",
    "plot_trajectories",
    "save_png",
    "write_figures",
]
