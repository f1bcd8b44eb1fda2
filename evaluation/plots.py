"""Figures of a sweep (matplotlib, Agg canvas: no display, no global pyplot state).

* ``sum_rate.png``: R(t) in Mbps (as the table of ``mapopt compare``), mean across runs with
  its 95 % confidence band, per policy, with the demand bound (the total demand of the active
  UEs: no planner can exceed it);
* ``load.png``: mean MAP load L(t) and MAP coverage over time, per policy, with their bands;
* ``trajectories.png``: run 0, per policy: the top view (x-y) of the MAPs' paths (start o,
  end ^) over the UEs' tracks, and beside it each MAP's altitude over time with the allowed
  altitude range.

The legends sit outside the axes (right of them, or below the panels). With more than
:data:`MAX_OVERLAID` policies, ``sum_rate.png`` and ``load.png`` draw one panel per policy
(small multiples on shared axes, the other policies' means in grey behind), so that the bands
stay readable.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mapopt.storage import atomic_write
from mapopt.validation import InstanceOf, Real, invalid_type, validate

MAX_OVERLAID = 4
"""Up to this many policies share one axes; more get one panel each."""
DPI = 120
DEMAND_LABEL = "demand bound (total demand)"
MAX_FIGURE_INCHES = 500.0
"""Largest width or height of a figure, inches: at :data:`DPI` that is 60 000 pixels, inside
the 2**16 pixels per side that the Agg canvas can draw."""
_INCHES = Real(0, MAX_FIGURE_INCHES, closed="neither")


def new_figure(width: float, height: float):
    """A figure of ``width`` x ``height`` inches on its own Agg canvas (constrained layout);
    each in (0, :data:`MAX_FIGURE_INCHES`]."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width, height = validate("width", width, _INCHES), validate("height", height, _INCHES)

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(
    fig: Any, path: Path, dpi: int = DPI, *, root: str | os.PathLike | None = None
) -> Path:
    """Write ``fig`` to ``path`` as a PNG at ``dpi``, atomically; returns ``path``.

    Matplotlib writes into the file object :func:`mapopt.storage.atomic_write` opened
    (``savefig(path)`` would open the path itself and follow a link planted there);
    ``root``: the directory the write must stay in (links below it are refused).
    """
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=dpi), root=root)
    return path


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


_FIXED_COLOUR = {
    "centralized": 0,
    "receding-horizon": 2,
    "da-ppo": 3,
    "sa-ppo": 4,
    "hover": 7,
    "da-ppo-paper": 9,
    "sa-ppo-paper": 8,
}
_FIXED_COLOUR["random"] = 5


def policy_colours(policies: Sequence[str]) -> dict[str, Any]:
    """One colour per policy string, the same planner in the same colour in every figure.

    Centralized benchmarks with several tau_c get shades of blue (darker: larger tau_c
    in the order given); two policies of another planner get distinct tab10 colours.
    """
    if isinstance(policies, str) or not isinstance(policies, Sequence):
        raise invalid_type("policies", policies, "a list of policy strings")
    for i, policy in enumerate(policies):
        validate(f"policies[{i}]", policy, InstanceOf(str, "a policy string"))
    from matplotlib import colormaps

    from evaluation.policies import parse_policy

    cmap = colormaps["tab10"]
    names = {p: parse_policy(p).name for p in policies}
    taus = [p for p in policies if names[p] == "centralized"]
    blues = colormaps["Blues"]
    out: dict[str, Any] = {}
    used: set[int] = set()
    spare = [i for i in range(10) if i not in _FIXED_COLOUR.values()]
    for p in policies:
        if names[p] == "centralized" and len(taus) > 1:
            out[p] = blues(0.45 + 0.5 * taus.index(p) / max(1, len(taus) - 1))
            continue
        index = _FIXED_COLOUR.get(names[p])
        if index is None or index in used:
            index = spare.pop(0) if spare else 9
        used.add(index)
        out[p] = cmap(index)
    return out


def draw_band(
    ax: Any,
    mean: np.ndarray,
    ci: np.ndarray,
    colour: Any,
    label: str | None = None,
    ls: str = "-",
    lw: float = 1.3,
) -> None:
    """The curve ``mean`` over its index with the band ``mean +/- ci`` (where ``ci`` is finite)."""
    mean = np.asarray(mean, dtype=float)
    t = np.arange(mean.size)
    ax.plot(t, mean, color=colour, lw=lw, ls=ls, label=label)
    ci = np.asarray(ci, dtype=float)
    ok = np.isfinite(ci)
    if ok.any():
        ax.fill_between(t, mean - ci, mean + ci, where=ok, color=colour, alpha=0.2, lw=0)


def legend_right(ax: Any, **kwargs: Any) -> Any:
    """The legend of ``ax`` to the right of it, outside the data."""
    kw = {"fontsize": "small", "loc": "upper left", "bbox_to_anchor": (1.01, 1.0)}
    kw.update(kwargs)
    return ax.legend(**kw)


def legend_below(fig: Any, handles: Sequence[Any], labels: Sequence[str], **kwargs: Any) -> Any:
    """A figure legend under every panel (constrained layout keeps it off the axes)."""
    kw = {"fontsize": "small", "loc": "outside lower center", "ncol": min(4, len(labels))}
    kw.update(kwargs)
    return fig.legend(handles, labels, **kw)


def time_label(config: Any = None) -> str:
    dt = getattr(config, "slot_duration_s", None)
    return "time slot t [slots]" if dt is None else f"time slot t [slots of {dt:g} s]"


def _panels(fig: Any, n: int, cols: int = 4) -> list[Any]:
    cols = min(n, cols)
    rows = math.ceil(n / cols)
    axes = list(fig.subplots(rows, cols, squeeze=False, sharex=True, sharey=True).ravel())
    for ax in axes[n:]:
        ax.set_axis_off()
    return axes


def _panel_size(n: int, cols: int = 4) -> tuple[float, float]:
    cols = min(n, cols)
    return 3.4 * cols + 0.4, 2.7 * math.ceil(n / cols) + 1.2


def sum_rate_figure(
    per_slot: dict[str, dict[str, np.ndarray]], runs: int, config: Any = None
) -> Any:
    """R(t) in Mbps per policy, mean across runs with the 95 % CI band, and the demand bound."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    policies = list(per_slot)
    colours = policy_colours(policies)
    demand = _demand_mbps(per_slot)
    title = f"Sum-rate R(t): mean of {runs} runs with its 95 % confidence band"
    if len(policies) <= MAX_OVERLAID:
        fig = new_figure(10, 4.5)
        ax = fig.add_subplot()
        for p in policies:
            cols = per_slot[p]
            draw_band(ax, _mbps(cols["sum_rate_mbps_mean"]), _mbps(cols["sum_rate_mbps_ci95"]),
                      colours[p], label=p)  # fmt: skip
        if demand is not None:
            ax.plot(np.arange(demand.size), demand, "k--", lw=1.0, label=DEMAND_LABEL)
        _rate_axes(ax, config)
        ax.set_title(title)
        legend_right(ax)
        return fig
    fig = new_figure(*_panel_size(len(policies)))
    axes = _panels(fig, len(policies))
    for ax, p in zip(axes, policies, strict=False):
        for other in policies:
            if other != p:
                ax.plot(_mbps(per_slot[other]["sum_rate_mbps_mean"]), color="0.8", lw=0.7)
        cols = per_slot[p]
        draw_band(ax, _mbps(cols["sum_rate_mbps_mean"]), _mbps(cols["sum_rate_mbps_ci95"]),
                  colours[p])  # fmt: skip
        if demand is not None:
            ax.plot(np.arange(demand.size), demand, "k--", lw=1.0)
        ax.set_title(p, fontsize="medium")
        _rate_axes(ax, config)
    _outer_labels_only(axes, len(policies))
    handles = [
        Line2D([], [], color="0.2", lw=1.3),
        Patch(color="0.2", alpha=0.2, lw=0),
        Line2D([], [], color="0.8", lw=0.7),
    ]
    labels = ["mean of the panel's policy", "95 % confidence band", "the other policies' means"]
    if demand is not None:
        handles.append(Line2D([], [], color="k", ls="--", lw=1.0))
        labels.append(DEMAND_LABEL)
    legend_below(fig, handles, labels)
    fig.suptitle(title)
    return fig


def _rate_axes(ax: Any, config: Any) -> None:
    ax.set_xlabel(time_label(config))
    ax.set_ylabel("sum-rate R(t) [Mbps]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)


def _outer_labels_only(axes: list[Any], n: int) -> None:
    """Axis labels on the left column and the bottom row of used panels only."""
    cols = axes[0].get_gridspec().ncols
    for i, ax in enumerate(axes[:n]):
        if i % cols:
            ax.set_ylabel("")
        if i + cols < n:
            ax.set_xlabel("")
            ax.tick_params(labelbottom=False)
        else:
            ax.tick_params(labelbottom=True)


def _mbps(mbps: Any) -> np.ndarray:
    return np.asarray(mbps, dtype=float)


def _demand_mbps(per_slot: dict[str, dict[str, np.ndarray]]) -> np.ndarray | None:
    """The per-slot demand bound (the same for every policy: common random numbers)."""
    cols = next(iter(per_slot.values()))
    return _mbps(cols["demand_mbps_mean"]) if "demand_mbps_mean" in cols else None


def _ci(cols: dict[str, np.ndarray], key: str) -> np.ndarray:
    return cols.get(f"{key}_ci95", np.full(cols[f"{key}_mean"].shape, np.nan))


def load_figure(per_slot: dict[str, dict[str, np.ndarray]], runs: int, config: Any = None) -> Any:
    """Mean MAP load and MAP coverage (fractions of the UEs) over time, with 95 % CI bands."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    policies = list(per_slot)
    colours = policy_colours(policies)
    title = f"Load of the MAPs: mean of {runs} runs with its 95 % confidence band"
    load_label = "mean MAP load L(t) = mean_i L_i(t) [fraction of UEs]"
    cov_label = "MAP coverage sum_i L_i(t) [fraction of UEs]"
    if len(policies) <= MAX_OVERLAID:
        fig = new_figure(10, 6)
        ax_load, ax_cov = fig.subplots(2, 1, sharex=True)
        for p in policies:
            cols = per_slot[p]
            draw_band(ax_load, cols["load_mean"], _ci(cols, "load"), colours[p], label=p)
            draw_band(ax_cov, cols["coverage_mean"], _ci(cols, "coverage"), colours[p], label=p)
        ax_load.set_ylabel("mean MAP load L(t)\n[fraction of UEs]")
        ax_cov.set_ylabel("MAP coverage sum_i L_i(t)\n[fraction of UEs]")
        ax_cov.set_xlabel(time_label(config))
        for ax in (ax_load, ax_cov):
            ax.grid(alpha=0.3)
            ax.set_ylim(bottom=0)
        legend_right(ax_load)
        ax_load.set_title(title)
        return fig
    fig = new_figure(*_panel_size(len(policies)))
    axes = _panels(fig, len(policies))
    for ax, p in zip(axes, policies, strict=False):
        cols = per_slot[p]
        draw_band(ax, cols["coverage_mean"], _ci(cols, "coverage"), colours[p])
        draw_band(ax, cols["load_mean"], _ci(cols, "load"), colours[p], ls=":", lw=1.6)
        ax.set_title(p, fontsize="medium")
        ax.set_xlabel(time_label(config))
        ax.set_ylabel("coverage, load [fraction of UEs]")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    _outer_labels_only(axes, len(policies))
    handles = [
        Line2D([], [], color="0.2", lw=1.3),
        Line2D([], [], color="0.2", lw=1.6, ls=":"),
        Patch(color="0.2", alpha=0.2, lw=0),
    ]
    labels = [cov_label, load_label, "95 % confidence band"]
    legend_below(fig, handles, labels, ncol=3)
    fig.suptitle(title)
    return fig


def trajectories_figure(tracks: dict[str, dict[str, np.ndarray]], config: Any, run: int = 0):
    """Per policy, run ``run``: top view of the MAP paths over the UE tracks (MBS: square), and
    beside it the MAPs' altitudes over time between the allowed minimum and maximum."""
    from matplotlib.lines import Line2D

    n = len(tracks)
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig = new_figure(6.6 * cols, 3.4 * rows + 0.9)
    subfigs = np.atleast_1d(fig.subfigures(rows, cols, squeeze=False)).ravel()
    w = config.area_size_m
    mbs = config.mbs_position_m
    lo, hi = config.min_altitude_m, config.max_altitude_m
    n_maps = 0
    for sub, (policy, arr) in zip(subfigs, tracks.items(), strict=False):
        ax, ax_z = sub.subplots(1, 2, width_ratios=(1.0, 0.85))
        ue = arr["ue_xy_m"]
        mask = arr["ue_mask"]
        for j in range(ue.shape[1]):
            if mask[:, j].any():
                xy = np.where(mask[:, j, None], ue[:, j], np.nan)
                ax.plot(xy[:, 0], xy[:, 1], color="0.75", lw=0.6, zorder=1)
        last = mask[-1]
        ax.scatter(ue[-1, last, 0], ue[-1, last, 1], s=8, color="0.35", zorder=2)
        maps = arr["map_positions_m"]
        n_maps = max(n_maps, maps.shape[1])
        t = np.arange(maps.shape[0])
        for i, colour in enumerate(_colours(maps.shape[1])):
            ax.plot(maps[:, i, 0], maps[:, i, 1], color=colour, lw=1.4, zorder=3)
            ax.plot(*maps[0, i, :2], "o", color=colour, ms=5, zorder=4)
            ax.plot(*maps[-1, i, :2], "^", color=colour, ms=7, zorder=4, mec="k", mew=0.5)
            ax_z.plot(t, maps[:, i, 2], color=colour, lw=1.3)
        ax.plot(mbs[0], mbs[1], "s", color="k", ms=6, zorder=4)
        ax.set_xlim(0, w)
        ax.set_ylim(0, w)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.2)
        ax_z.axhspan(lo, hi, color="0.93", zorder=0)
        for z in (lo, hi):
            ax_z.axhline(z, color="0.5", lw=0.8, ls="--")
        ax_z.set_ylim(0, hi * 1.08)
        ax_z.set_xlabel(time_label(config))
        ax_z.set_ylabel("altitude z [m]")
        ax_z.grid(alpha=0.2)
        sub.suptitle(policy, fontsize="medium")
    for sub in subfigs[n:]:
        sub.set_visible(False)
    handles = [Line2D([], [], color=c, lw=1.4) for c in _colours(n_maps)]
    labels = [f"MAP {i}" for i in range(n_maps)]
    handles += [
        Line2D([], [], color="0.5", marker="o", ls="", ms=5),
        Line2D([], [], color="0.5", marker="^", ls="", ms=7, mec="k", mew=0.5),
        Line2D([], [], color="0.75", lw=0.8, marker=".", mfc="0.35", mec="0.35"),
        Line2D([], [], color="k", marker="s", ls="", ms=6),
        Line2D([], [], color="0.5", lw=0.8, ls="--"),
    ]
    labels += ["start", "end", "UE tracks, last positions", "MBS", "altitude range"]
    legend_below(fig, handles, labels, ncol=min(len(labels), 5))
    fig.suptitle(f"Run {run}: MAP trajectories, top view and altitude over time")
    return fig


def plot_sum_rate(
    per_slot: dict[str, dict[str, np.ndarray]], path: Path, runs: int, config: Any = None
) -> Path:
    """:func:`sum_rate_figure` written to ``path``."""
    return save_png(sum_rate_figure(per_slot, runs, config), path)


def plot_load(
    per_slot: dict[str, dict[str, np.ndarray]], path: Path, runs: int = 0, config: Any = None
) -> Path:
    """:func:`load_figure` written to ``path``."""
    return save_png(load_figure(per_slot, runs, config), path)


def plot_trajectories(
    tracks: dict[str, dict[str, np.ndarray]], config: Any, path: Path, run: int = 0
) -> Path:
    """:func:`trajectories_figure` written to ``path``."""
    return save_png(trajectories_figure(tracks, config, run), path)


def write_figures(
    summary: Any,
    tracks: dict[str, dict[str, np.ndarray]],
    out_dir: str | os.PathLike,
    root: str | os.PathLike | None = None,
) -> dict[str, Path]:
    """All figures of a :class:`~evaluation.harness.Summary`; ``tracks``: run 0 per policy.

    ``root`` (default ``out_dir``): the directory each write walks from without following
    links, so nothing is written through a link planted below it."""
    out = Path(out_dir)
    root = out if root is None else root
    cfg, per_slot, runs = summary.config, summary.per_slot, summary.runs
    return {
        "sum_rate_png": save_png(
            sum_rate_figure(per_slot, runs, cfg), out / "sum_rate.png", root=root
        ),
        "load_png": save_png(load_figure(per_slot, runs, cfg), out / "load.png", root=root),
        "trajectories_png": save_png(
            trajectories_figure(tracks, cfg), out / "trajectories.png", root=root
        ),
    }


__all__ = [
    "DEMAND_LABEL",
    "MAX_FIGURE_INCHES",
    "MAX_OVERLAID",
    "draw_band",
    "legend_below",
    "legend_right",
    "load_figure",
    "new_figure",
    "plot_load",
    "plot_sum_rate",
    "plot_trajectories",
    "policy_colours",
    "save_png",
    "sum_rate_figure",
    "time_label",
    "trajectories_figure",
    "write_figures",
]
