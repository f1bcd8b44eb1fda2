"""The one figure kit (matplotlib on its own Agg canvas, no pyplot state): declared panels
(:func:`panels_figure`), ``mapopt compare``'s figures and the training figure
(``python -m evaluation.plots --da X --sa Y --out F``). Legends sit off the data."""

from __future__ import annotations

import argparse
import csv
import math
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mapopt.storage import atomic_write
from mapopt.units import BPS_PER_GBPS, BPS_PER_MBPS
from mapopt.validation import (
    InstanceOf,
    Integer,
    Options,
    Real,
    Vector,
    as_float_array,
    invalid,
    validate,
)

MAX_OVERLAID = 4  # policies sharing one axes in compare's figures; more get a panel each
DPI = 120
DEMAND_LABEL = "demand bound (total demand)"
BOUND_LABEL = "certified bound U(t)"
MAX_FIGURE_INCHES = 500.0  # 60 000 pixels at DPI, inside the Agg canvas's 2**16 a side
_INCHES = Real(0, MAX_FIGURE_INCHES, closed="neither")
_LINE_STYLES = ("-", "--", "-.", ":")
#: The tab10 colour of each planner by position ("-": spare, for the other planners).
_TAB10 = "centralized - receding-horizon da-ppo sa-ppo random - hover sa-ppo-paper da-ppo-paper"


def new_figure(width_in: float, height_in: float) -> Any:
    """A figure of ``width_in`` x ``height_in`` inches (each in (0, 500]), constrained layout."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    size = validate("width_in", width_in, _INCHES), validate("height_in", height_in, _INCHES)
    FigureCanvasAgg(fig := Figure(figsize=size, layout="constrained"))
    return fig


def save_png(fig: Any, path: str | os.PathLike, *, root: Any = None, fmt: str = "png") -> Path:
    """``fig`` written atomically into the file :func:`mapopt.storage.atomic_write` opens (a
    link planted at ``path`` is replaced); ``root``: the directory not to leave by a link."""
    atomic_write(path, lambda f: fig.savefig(f, format=fmt, dpi=DPI), root=root)
    return Path(path)


def policy_colours(policies: Sequence[str]) -> dict[str, Any]:
    """One colour per policy, the same planner in the same colour in every figure; several
    centralized tau_c get shades of blue (darker: later in the order given)."""
    from matplotlib import colormaps

    from evaluation.policies import parse_policy

    if isinstance(policies, str) or not isinstance(policies, Sequence):
        raise TypeError(f"policies={policies!r} is invalid: must be a list of policy strings")
    names = [parse_policy(validate(f"policies[{i}]", p, InstanceOf(str, "a policy string"))).name
             for i, p in enumerate(policies)]  # fmt: skip
    taus = [p for p, n in zip(policies, names, strict=True) if n == "centralized"]
    table = _TAB10.split()
    spare, used, out = [i for i, n in enumerate(table) if n == "-"], set(), {}
    for p, name in zip(policies, names, strict=True):
        if p in taus and len(taus) > 1:
            out[p] = colormaps["Blues"](0.45 + 0.5 * taus.index(p) / (len(taus) - 1))
            continue
        index = table.index(name) if name in table else None
        index = (spare.pop(0) if spare else 9) if index is None or index in used else index
        used.add(index)
        out[p] = colormaps["tab10"](index)
    return out


def draw_band(ax: Any, mean: Any, ci95: Any, colour: Any, *, label=None, ls="-", xs=None,
              band=None, runs=None) -> None:  # fmt: skip
    """``mean`` over ``xs`` (default: its index; ``ls`` a matplotlib format, "-" or "o") with,
    in this order of preference: ``runs`` (N, T) each run's values as thin lines, the band
    ``band`` = (lo, hi), or the band ``mean +/- ci95`` where ``ci95`` is finite."""
    mean = np.asarray(mean, dtype=float)
    t = np.arange(mean.size) if xs is None else np.asarray(xs, dtype=float)
    ax.plot(t, mean, ls, color=colour, lw=1.3, ms=4, label=label)
    if runs is not None:
        ax.plot(t, np.asarray(runs, dtype=float).T, "-", color=colour, lw=0.6, alpha=0.45)
        return
    if band is not None:
        lo, hi = (np.asarray(b, dtype=float) for b in band)
        ax.fill_between(t, lo, hi, color=colour, alpha=0.2, lw=0)
        return
    ci = np.broadcast_to(np.asarray(np.nan if ci95 is None else ci95, dtype=float), mean.shape)
    if (ok := np.isfinite(ci)).any():
        ax.fill_between(t, mean - ci, mean + ci, where=ok, color=colour, alpha=0.2, lw=0)


def legend_right(ax: Any, **kw: Any) -> Any:
    """The legend of ``ax`` right of it, outside the data."""
    return ax.legend(**{"fontsize": "small", "loc": "upper left", "bbox_to_anchor": (1.01, 1)} | kw)


def legend_below(fig: Any, handles: Sequence[Any], labels: Sequence[str], **kw: Any) -> Any:
    """A figure legend under every panel (constrained layout keeps it off the axes)."""
    kw = {"fontsize": "small", "loc": "outside lower center", "ncol": min(4, len(labels))} | kw
    return fig.legend(handles, labels, **kw)


def time_label(config: Any = None) -> str:
    dt = getattr(config, "slot_duration_s", None)
    return "time slot t [slots]" if dt is None else f"time slot t [slots of {dt:g} s]"


# -- the generic figure: panels of declared items ------------------------------------------


@dataclass(frozen=True)
class Line:  # (N,) mean over x = 0..N-1 (or xs) with its band; a number: a line across
    label: str | None
    mean: Any
    ci95: Any = None
    colour: Any = "k"
    style: str = "-"
    xs: Any = None
    band: Any = None  # (lo, hi), each (N,): the band drawn instead of mean +/- ci95
    runs: Any = None  # (R, N): each run's values, thin, instead of any band


@dataclass(frozen=True)
class Bars:  # a bar per group, NaN ci95: no whisker; several Bars of a panel side by side
    label: str | None
    means: Any
    ci95: Any = None
    colours: Any = None


@dataclass(frozen=True)
class Marks:  # a short mark across each group at its value (e.g. each cell's demand)
    label: str | None
    values: Any
    colour: Any = "k"
    style: str = "--"


@dataclass(frozen=True)
class Dots:  # a point per group with its interval [lows, highs]; NaN value: left out
    label: str | None
    values: Any
    lows: Any
    highs: Any
    colour: Any = "k"


@dataclass(frozen=True)
class Points:  # a labelled scatter, crowded labels set apart with leader lines
    xs: Any
    ys: Any
    labels: Sequence[str]
    colour: Any = "k"


@dataclass(frozen=True)
class Panel:  # one axes; groups: tick labels of its Bars/Marks/Dots (horizontal: down y)
    title: str = ""
    xlabel: str = ""
    ylabel: str = ""
    groups: Sequence[str] = ()
    items: Sequence[Line | Bars | Marks | Dots | Points] = ()
    horizontal: bool = False
    xscale: str = "linear"
    xlim: tuple | None = None
    ylim: tuple | None = None
    shade: Sequence[int] = ()
    grid: bool = True


def _array(name: str, value: Any, shape: tuple | None = None, what: str = "") -> np.ndarray:
    try:
        out = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise invalid(name, value, "numbers") from None
    if shape is not None and out.shape != shape:
        raise invalid(name, value, f"an array of shape {shape}{what}")
    return out


def _draw_panel(ax: Any, p: Panel, at: str = "panel") -> None:
    """``p`` on ``ax``; a ValueError (TypeError: a wrong type) names the field that is wrong."""
    validate(at, p, InstanceOf(Panel, "a Panel"))
    validate(f"{at}.xscale", p.xscale, Options(("linear", "log", "symlog")))
    h, g = p.horizontal, np.arange(len(p.groups))
    shade = [validate(f"{at}.shade", s, Integer(0, g.size - 1)) for s in p.shade]
    n = {kind: sum(isinstance(it, kind) for it in p.items) for kind in (Bars, Dots)}
    seen, per_group = {Bars: 0, Dots: 0}, (g.size,)
    err = {"fmt": "none", "ecolor": "0.25", "elinewidth": 1.0, "capsize": 2, "zorder": 4}
    xy = (lambda v, a: (v, a)) if h else (lambda v, a: (a, v))  # value along x when horizontal
    for j, it in enumerate(p.items):
        name, kind = f"{at}.items[{j}]", type(it)
        if kind in seen:  # several Bars (Dots) of a panel: side by side within each group
            pos = g + (seen[kind] - (n[kind] - 1) / 2) * 0.8 / n[kind]
            seen[kind] += 1
        if kind is Line:
            mean = _array(f"{name}.mean", it.mean)
            if mean.ndim > 1 or (mean.ndim == 0 and it.style not in _LINE_STYLES):
                raise invalid(name, it, f"a 1-d mean, or a number with a style of {_LINE_STYLES}")
            for field in ("ci95", "xs"):
                if np.ndim(getattr(it, field)) != 0:
                    _array(f"{name}.{field}", getattr(it, field), mean.shape, " (that of mean)")
            if it.band is not None:
                _array(f"{name}.band", it.band, (2, *mean.shape), " (lo and hi, each as mean)")
            if it.runs is not None:
                runs = _array(f"{name}.runs", it.runs)
                if runs.ndim != 2 or runs.shape[1:] != mean.shape:
                    raise invalid(f"{name}.runs", it.runs, f"an array of shape (R, {mean.size})")
            if mean.ndim == 1:
                draw_band(ax, mean, it.ci95, it.colour, label=it.label, ls=it.style, xs=it.xs,
                          band=it.band, runs=it.runs)  # fmt: skip
                continue
            ci = float(np.nan if it.ci95 is None else it.ci95)
            (ax.axvline if h else ax.axhline)(
                mean, color=it.colour, ls=it.style, lw=1.3, label=it.label, zorder=3
            )
            if math.isfinite(ci):
                span = ax.axvspan if h else ax.axhspan
                span(mean - ci, mean + ci, color=it.colour, alpha=0.18, lw=0, zorder=1)
        elif kind is Bars:
            means = _array(f"{name}.means", it.means, per_group, ", one a group")
            ci = _array(f"{name}.ci95", np.nan if it.ci95 is None else it.ci95)
            ci = _array(f"{name}.ci95", np.broadcast_to(ci, per_group) if ci.ndim == 0 else ci,
                        per_group, ", one a group")  # fmt: skip
            colours = f"C{seen[Bars] - 1}" if it.colours is None else it.colours
            (ax.barh if h else ax.bar)(pos, means, 0.8 / n[Bars], color=colours, label=it.label)
            ok = np.isfinite(ci) & np.isfinite(means)
            ax.errorbar(*xy(means[ok], pos[ok]), **{"xerr" if h else "yerr": ci[ok]}, **err)
        elif kind is Marks:
            v = _array(f"{name}.values", it.values, per_group, ", one a group")
            mark = ax.vlines if h else ax.hlines
            mark(v, g - 0.45, g + 0.45, colors=it.colour, linestyles=it.style, label=it.label)
        elif kind is Dots:
            v, lo, hi = (_array(f"{name}.{f}", getattr(it, f), per_group, ", one a group")
                         for f in ("values", "lows", "highs"))  # fmt: skip
            ok = np.isfinite(v)
            e = np.nan_to_num(np.stack([v - lo, hi - v])[:, ok], nan=0.0)
            dot = err | {"fmt": "o", "ms": 4, "color": it.colour, "ecolor": it.colour}
            ax.errorbar(*xy(v[ok], pos[ok]), **{"xerr" if h else "yerr": e}, **dot, label=it.label)
        elif kind is Points:
            xs = _array(f"{name}.xs", it.xs)
            _array(f"{name}.ys", it.ys, xs.shape, " (that of xs)")
            if isinstance(it.labels, str) or len(it.labels) != xs.size:
                raise invalid(f"{name}.labels", it.labels, f"{xs.size} labels, one a point")
            ax.scatter(it.xs, it.ys, color=it.colour, s=18, zorder=3)
            arrow = {"arrowstyle": "-", "color": "0.6", "lw": 0.5, "shrinkB": 3}
            for text, x, y, spot in zip(it.labels, it.xs, it.ys, label_spots(it.xs, it.ys),
                                        strict=True):  # fmt: skip
                kw = {"xytext": (4, 2), "textcoords": "offset points"} if spot is None else {
                    "xytext": spot, "arrowprops": arrow}  # fmt: skip
                ax.annotate(text, (x, y), fontsize="x-small", va="center", **kw)
        else:
            raise TypeError(
                f"{name}={it!r} is invalid: must be a Line, Bars, Marks, Dots or Points"
            )
    for s in shade:
        (ax.axhspan if h else ax.axvspan)(s - 0.45, s + 0.45, color="0.88", lw=0, zorder=0)
    # before the ticks (a scale resets them); symlog: linear within +/-10, logarithmic beyond
    ax.set_xscale(p.xscale, **({"linthresh": 10.0} if p.xscale == "symlog" else {}))
    if p.groups:
        size = "x-small" if g.size > 8 else "small"
        (ax.set_yticks if h else ax.set_xticks)(g, list(p.groups), fontsize=size)
        if h and not ax.yaxis_inverted():  # top first (once: shared axes invert together)
            ax.invert_yaxis()
    ax.set_title(p.title, fontsize="medium")
    ax.set(xlabel=p.xlabel, ylabel=p.ylabel)
    for lim, set_lim in ((p.xlim, ax.set_xlim), (p.ylim, ax.set_ylim)):
        if lim is not None:
            set_lim(*lim)
    if p.grid:
        ax.grid(alpha=0.3, axis=("x" if h else "y") if p.groups else "both")


def _figure(panels: Sequence[Panel], columns=1, size_in=(11.0, 4.5), sharex=False,
            sharey=False, height_ratios=None, width_ratios=None, legend="below",
            suptitle=None) -> Any:  # fmt: skip
    if isinstance(panels, Panel) or not isinstance(panels, Sequence) or not panels:
        raise TypeError(f"panels={panels!r} is invalid: must be a non-empty list of Panel")
    columns = min(validate("columns", columns, Integer(1)), len(panels))
    legend = validate("legend", legend, Options(("below", "right")))
    fig = new_figure(*validate("size_in", size_in, Vector(2, _INCHES)))
    ratios = {"height_ratios": height_ratios, "width_ratios": width_ratios}
    ratios = {k: v for k, v in ratios.items() if v is not None}
    rows = -(-len(panels) // columns)
    grid = fig.subplots(rows, columns, squeeze=False, sharex=sharex, sharey=sharey, **ratios)
    axes, found = list(grid.ravel()), {}
    for ax in axes[len(panels) :]:
        ax.set_axis_off()
    for i, (ax, p) in enumerate(zip(axes, panels, strict=False)):
        _draw_panel(ax, p, f"panels[{i}]")
        if sharex:  # shared x: labels under the lowest panel of each column only
            ax.tick_params(labelbottom=(last := i + columns >= len(panels)))
            ax.set_xlabel(p.xlabel if last else "")
        if sharey and i % columns:
            ax.set_ylabel("")
        own = dict(zip(*reversed(ax.get_legend_handles_labels()), strict=True))
        order = [getattr(it, "label", None) for it in p.items]  # the legend in declared order
        own = dict(sorted(own.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else 0))
        if legend == "right" and own:
            legend_right(ax, handles=list(own.values()), labels=list(own))
        found |= {k: v for k, v in own.items() if k not in found}
    if legend == "below" and found:
        legend_below(fig, list(found.values()), list(found))
    if suptitle:
        fig.suptitle(suptitle)
    return fig


def panels_figure(panels: Sequence[Panel], path: str | os.PathLike, *, root=None, columns=1,
                  size_in=(11.0, 4.5), sharex=False, sharey=False, height_ratios=None,
                  width_ratios=None, legend="below", suptitle=None) -> Path:  # fmt: skip
    """``panels`` on a grid of ``columns``, saved to ``path`` as PNG; ``legend``: "below" (one,
    under the figure) or "right" (each panel's, beside it)."""
    fig = _figure(panels, columns, size_in, sharex, sharey, height_ratios, width_ratios,
                  legend, suptitle)  # fmt: skip
    return save_png(fig, path, root=root)


#: Points nearer than these shares of the x and y spans are a crowd; the gap to its label
#: column and the step between its labels, as shares of the spans.
_LABEL_CROWD, _LABEL_COLUMN = (0.12, 0.05), (0.04, 0.035)


def label_spots(xs: Sequence[float], ys: Sequence[float]) -> list[tuple[float, float] | None]:
    """Where to write each point's label (data coordinates; None: beside it): a crowd of
    points chained by nearness gets a column of labels right of it, ordered by y."""
    x, y = as_float_array("xs", xs), as_float_array("ys", ys)  # finite reals only
    if x.ndim != 1:
        raise invalid("xs", xs, "a 1-d array")
    if y.shape != x.shape:  # either may be the wrong one: the message names both
        raise invalid("ys", ys, f"an array of the shape of xs={x.shape}")
    span_x, span_y = (max(float(np.ptp(a)), 1e-12) if a.size else 1.0 for a in (x, y))
    near = np.abs(x[:, None] - x) < _LABEL_CROWD[0] * span_x
    near &= np.abs(y[:, None] - y) < _LABEL_CROWD[1] * span_y
    crowd = np.arange(x.size)
    for _ in range(x.size):  # each point takes the smallest index it is chained to
        crowd = np.where(near, crowd[None, :], x.size).min(axis=1)
    spots: list[tuple[float, float] | None] = [None] * x.size
    for c in np.unique(crowd):
        if (members := np.flatnonzero(crowd == c)).size > 1:
            column_x = float(x[members].max()) + _LABEL_COLUMN[0] * span_x
            top = float(y[members].max())
            for rank, i in enumerate(members[np.argsort(-y[members], kind="stable")]):
                spots[i] = (column_x, top - rank * _LABEL_COLUMN[1] * span_y)
    return spots


# -- mapopt compare's figures --------------------------------------------------------------

_FRACTION = "[fraction of UEs]"
_RATE = {"sum_rate_mbps": "sum-rate R(t) [Gbps]"}  # stored in Mbps, drawn in Gbps
_GBPS_PER_MBPS = BPS_PER_MBPS / BPS_PER_GBPS
_LOAD = {"load": "mean MAP load L(t)", "coverage": "MAP coverage sum_i L_i(t)"}
_LOAD = {k: f"{v}\n{_FRACTION}" for k, v in _LOAD.items()}


def _compare(per_slot: dict, runs: int, config: Any, rate: bool, bound: Any = None) -> Any:
    """Overlaid up to MAX_OVERLAID policies, else a panel each (the others' means in grey);
    below MIN_BOOTSTRAP_RUNS runs each run thin around the mean, else the mean's bootstrap
    band: both within the physical range, where a t band of few runs is not. ``bound``: None,
    or (slots, values) U(t)'s mean across runs on its slots, drawn with markers (rate only)."""
    from evaluation.stats import MIN_BOOTSTRAP_RUNS

    colours, t, keys = policy_colours(list(per_slot)), time_label(config), _RATE if rate else _LOAD
    thin = runs < MIN_BOOTSTRAP_RUNS

    def shown(key: str, x: Any) -> Any:  # a rate (stored in Mbps) in Gbps, a fraction as it is
        if x is None or key not in _RATE:
            return x
        return np.asarray(x, dtype=float) * _GBPS_PER_MBPS

    def line(p: str, key: str, label: str | None, style: str = "-") -> Line:
        c = {k: shown(key, x) for k, x in per_slot[p].items() if k.startswith(key)}
        each = c.get(f"{key}_runs") if thin else None
        band = (c[f"{key}_lo"], c[f"{key}_hi"]) if f"{key}_lo" in c and not thin else None
        ci = None if each is not None or band is not None else c.get(f"{key}_ci95")
        return Line(label, c[f"{key}_mean"], ci, colours[p], style, band=band, runs=each)

    first, extra, rate_key = next(iter(per_slot.values())), [], "sum_rate_mbps"
    if rate and "demand_mbps_mean" in first:  # the same for every policy (common random numbers)
        extra = [Line(DEMAND_LABEL, shown(rate_key, first["demand_mbps_mean"]), None, "k", "--")]
    if rate and bound is not None and len(bound[0]):  # the same slots of every run seed
        extra.append(Line(BOUND_LABEL, shown(rate_key, bound[1]), None, "k", "D", xs=bound[0]))
    what = "Sum-rate R(t)" if rate else "Load of the MAPs"
    how = "and each run (thin)" if thin else "with its 95 % bootstrap band"
    if not any(f"{k}_lo" in c for c in per_slot.values() for k in keys):
        how = "with its 95 % confidence band"  # per-slot arrays without the runs' (older)
    title = f"{what}: mean of {runs} run{'s' * (runs != 1)} {how}"
    if len(per_slot) <= MAX_OVERLAID:
        panels = [Panel("", t, y, items=[*(line(p, k, p) for p in per_slot), *extra],
                        ylim=(0, None)) for k, y in keys.items()]  # fmt: skip
        return _figure(panels, 1, (10, 2 + 2.5 * len(panels)), sharex=True, suptitle=title)
    panels = []
    for p in per_slot:
        own = [line(p, k, "the panel's policy" if rate else y.split("\n")[0],
                    ":" if k == "load" else "-") for k, y in keys.items()]  # fmt: skip
        others = [o for o in per_slot if o != p and rate]
        grey = [Line("the other policies' means", shown(rate_key, per_slot[o][f"{rate_key}_mean"]),
                     colour="0.8") for o in others]  # fmt: skip
        y = _RATE[rate_key] if rate else f"coverage, load {_FRACTION}"
        panels.append(Panel(p, t, y, items=[*grey, *own, *extra], ylim=(0, None if rate else 1.02)))
    cols = min(len(panels), 4)
    size = (3.4 * cols + 0.4, 2.7 * math.ceil(len(panels) / cols) + 1.2)
    return _figure(panels, cols, size, sharex=True, sharey=True, suptitle=title)


def sum_rate_figure(per_slot: dict[str, dict[str, np.ndarray]], runs: int, config: Any = None,
                    bound: Any = None):  # fmt: skip
    """R(t) per policy drawn in Gbps (``per_slot`` holds Mbps, as harness.Summary's), mean
    across runs with the 95 % CI band, the demand bound and (``bound``: (slots, Mbps), e.g. a
    ``BoundSummary``'s slots and slot_bound_mbps) the certified bound U(t), its mean across
    runs on the bounded slots."""
    if bound is not None:
        xs = _array("bound[0]", bound[0])
        bound = (xs, _array("bound[1]", bound[1], xs.shape, " (one value a slot)"))
    return _compare(per_slot, runs, config, rate=True, bound=bound)


def load_figure(per_slot: dict[str, dict[str, np.ndarray]], runs: int, config: Any = None):
    """Mean MAP load and MAP coverage (fractions of the UEs) over time, with 95 % CI bands."""
    return _compare(per_slot, runs, config, rate=False)


#: Grey shades of the buildings: the lowest roof light, the tallest dark, none white.
_ROOF_SHADES = (0.2, 0.7)
BUILDINGS_LABEL = "buildings (shade: roof height)"
ROOF_LABEL = "roof under the MAP (shaded in its colour)"
ROOFS_LABEL = "roof heights of the city"


def _city(config: Any) -> Any:
    """The city of ``config`` (:func:`mapopt.city.scenario_city`), None without one or for an
    object that is no ScenarioConfig (figures of synthetic data)."""
    from mapopt.city import scenario_city
    from mapopt.config import ScenarioConfig

    return scenario_city(config) if isinstance(config, ScenarioConfig) else None


def _roof_colourmap() -> Any:
    from matplotlib import colormaps
    from matplotlib.colors import ListedColormap

    return ListedColormap(colormaps["Greys"](np.linspace(*_ROOF_SHADES, 256)), name="roofs")


def _draw_buildings(ax: Any, city: Any, *, colourbar: bool = True) -> Any:
    """The footprints of ``city`` filled in grey by roof height (``colourbar``: a small colour
    bar beside ``ax`` in metres), under every track; the PolyCollection, labelled."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    heights = np.asarray(city.heights_m, dtype=float)
    shades = ScalarMappable(Normalize(0.0, float(heights.max()) if heights.size else 1.0),
                            _roof_colourmap())  # fmt: skip
    # fixed face colours, not a mapped array: the legend's key then shows a building's grey
    polys = PolyCollection([np.asarray(f) for f in city.footprints_m],
                           facecolors=shades.to_rgba(heights), edgecolors="0.45", linewidths=0.4,
                           zorder=0.5, label=BUILDINGS_LABEL)  # fmt: skip
    ax.add_collection(polys)
    if colourbar:
        bar = ax.figure.colorbar(shades, ax=ax, fraction=0.04, pad=0.02, aspect=25)
        bar.set_label("roof height [m]", fontsize="small")
        bar.ax.tick_params(labelsize="x-small")
    return polys


def _roof_under(city: Any, xy_m: Any) -> np.ndarray:
    """The tallest roof (metres) whose footprint's open interior holds each point of ``xy_m``
    (..., 2), else 0: a point on a wall is in the street, as the city's kernel has it (a MAP
    flying along a wall below its roof is no violation)."""
    xy = np.asarray(xy_m, dtype=float)
    flat = xy.reshape(-1, 2)
    roof = np.zeros(flat.shape[0])
    for footprint, h in zip(city.footprints_m, city.heights_m, strict=True):
        a, b = footprint, np.roll(footprint, -1, axis=0)  # edges a -> b
        x, y = flat[:, None, 0], flat[:, None, 1]
        crosses = (a[:, 1] > y) != (b[:, 1] > y)  # even-odd ray casting towards +x
        with np.errstate(divide="ignore", invalid="ignore"):
            at_x = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
        inside = (np.sum(crosses & (x < at_x), axis=1) % 2).astype(bool)
        e = b - a  # on an edge: the distance to its segment is (about) zero
        u = np.clip(((x - a[:, 0]) * e[:, 0] + (y - a[:, 1]) * e[:, 1]) / np.sum(e * e, 1), 0, 1)
        gap = np.hypot(a[:, 0] + u * e[:, 0] - x, a[:, 1] + u * e[:, 1] - y).min(axis=1)
        inside &= gap > 1e-9 * max(1.0, float(city.area_size_m))
        roof[inside] = np.maximum(roof[inside], float(h))
    return roof.reshape(xy.shape[:-1])


def top_view(ax: Any, config: Any, maps_m: Any, ue_xy_m: Any = None, ue_mask: Any = None) -> None:
    """The zone from above, its artists labelled for a legend: the city's buildings where the
    config has one (grey by roof height, with a colour bar), UE tracks (last positions dotted),
    each MAP's path in colour ``C<i>`` from start (o) to end (^), the MBS."""
    if (city := _city(config)) is not None:
        _draw_buildings(ax, city)
    for j in range(0 if ue_xy_m is None else ue_xy_m.shape[1]):
        xy = np.where(ue_mask[:, j, None], ue_xy_m[:, j], np.nan)
        ax.plot(*xy.T, ".-", color="0.75", lw=0.6, ms=0, label="UE tracks", zorder=1)
        ax.plot(*xy[-1], ".", color="0.35", ms=4, label="UE, last position", zorder=2)
    for i in range(maps_m.shape[1]):
        ax.plot(*maps_m[:, i, :2].T, color=f"C{i}", lw=1.3, label=f"MAP {i}", zorder=3)
        ax.plot(*maps_m[0, i, :2], "o", color=f"C{i}", ms=5, zorder=4, label="start" * (i == 0))
        ax.plot(*maps_m[-1, i, :2], "^", color=f"C{i}", ms=7, mec="k", label="end" * (i == 0))
    ax.plot(*config.mbs_position_m[:2], "s", color="k", ms=6, zorder=4, label="MBS")
    w = config.area_size_m
    ax.set(xlim=(0, w), ylim=(0, w), aspect="equal", xlabel="x [m]", ylabel="y [m]")
    ax.grid(alpha=0.2)


def _draw_roofs(ax: Any, city: Any, maps_m: np.ndarray) -> None:
    """The band of the city's roof heights (lowest to tallest) and the roof under each MAP."""
    if city.heights_m.size:
        low, tall = float(np.min(city.heights_m)), float(np.max(city.heights_m))
        ax.axhspan(low, tall, color="0.55", alpha=0.18, lw=0, zorder=0.5, label=ROOFS_LABEL)
    roofs = _roof_under(city, maps_m[:, :, :2])
    t = np.arange(roofs.shape[0])
    for i in range(maps_m.shape[1]):  # shaded, not a line: it must not read as a MAP's path
        ax.fill_between(t, 0.0, roofs[:, i], where=roofs[:, i] > 0, step="mid", color=f"C{i}",
                        alpha=0.3, lw=0, zorder=1, gid=f"roof under MAP {i}",
                        label=ROOF_LABEL if i == 0 else None)  # fmt: skip


def trajectories_figure(tracks: dict[str, dict[str, np.ndarray]], config: Any, run: int = 0):
    """Per policy (run ``run``): the top view of the MAP paths over the UE tracks and beside
    it each MAP's altitude over time within the allowed range, each panel titled with its
    policy (a title over the pair would sit between the two panels, owned by neither). With a
    city: the buildings in the top view, and in the altitude panel the city's roof heights as
    a grey band and the roof under each MAP at each slot shaded in its colour."""
    cols = min(len(tracks), 2)
    rows = math.ceil(len(tracks) / cols)
    fig = new_figure(6.6 * cols, 3.4 * rows + 0.9)
    subs = np.atleast_1d(fig.subfigures(rows, cols, squeeze=False)).ravel()
    lo, hi = config.min_altitude_m, config.max_altitude_m
    bounds = [Line("altitude range", z, colour="0.5", style="--") for z in (lo, hi)]
    found: dict[str, Any] = {}
    city = _city(config)
    for sub, (policy, arr) in zip(subs, tracks.items(), strict=False):
        ax, ax_z = sub.subplots(1, 2, width_ratios=(1.0, 0.85))
        top_view(ax, config, maps := arr["map_positions_m"], arr["ue_xy_m"], arr["ue_mask"])
        z = [Line(None, maps[:, i, 2], colour=f"C{i}") for i in range(maps.shape[1])]
        # the altitude panel is the narrower one: a long policy string takes a line of its own
        title = f"{policy}:{chr(10) if len(policy) > 14 else ' '}altitude over time"
        _draw_panel(ax_z, Panel(title, time_label(config), "altitude z [m]", items=[*z, *bounds]))
        ax_z.axhspan(lo, hi, color="0.93", zorder=0)
        if city is not None:  # each MAP's line must stay above its own shading
            _draw_roofs(ax_z, city, maps)
        ax_z.set_ylim(0, hi * 1.08)
        ax.set_title(f"{policy}: top view", fontsize="medium")
        for a in (ax, ax_z):
            found |= dict(zip(*reversed(a.get_legend_handles_labels()), strict=True))
    for sub in subs[len(tracks) :]:
        sub.set_visible(False)
    ncol = 3 if city is not None and cols == 1 else 5  # the city's 3 entries more: narrower
    legend_below(fig, list(found.values()), list(found), ncol=ncol)
    fig.suptitle(f"Run {run}: MAP trajectories, top view and altitude over time")
    return fig


def write_figures(summary: Any, tracks: dict, out_dir: str | os.PathLike, root=None) -> dict:
    """sum_rate.png, load.png and trajectories.png of a Summary (``tracks``: run 0 per policy);
    ``root`` (default ``out_dir``): the directory no write may leave through a link."""
    out, cfg, per_slot, runs = Path(out_dir), summary.config, summary.per_slot, summary.runs
    b = getattr(summary, "bound", None)  # U(t) where the sweep bounded slots
    bound = (b.slots, b.slot_bound_mbps) if b is not None and b.available else None
    figures = {"sum_rate": sum_rate_figure(per_slot, runs, cfg, bound), "load": load_figure(
               per_slot, runs, cfg), "trajectories": trajectories_figure(tracks, cfg)}  # fmt: skip
    root = out if root is None else root
    return {f"{k}_png": save_png(f, out / f"{k}.png", root=root) for k, f in figures.items()}


# -- the training figure (the paper's Fig. 3) ------------------------------------------------

#: A metrics.csv cell as learned.train writes it: a decimal number or nan/inf (``float``
#: alone would also read ``1_000``, `` 1 `` or ``infinity``).
_CELL = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf)")


def read_metrics(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The columns of a training ``metrics.csv`` as float arrays (TypeError for a non-path;
    ValueError naming ``path``: no regular file, no header or row, a bad or missing cell)."""
    if not isinstance(path, str | os.PathLike) or not isinstance(os.fspath(path), str):
        raise TypeError(f"path={path!r} is invalid: must be a path (str or os.PathLike)")
    file, bad = Path(path), f"path={str(path)!r} is invalid:"
    if not os.fspath(path) or not file.is_file():
        why = "empty" if not os.fspath(path) else "a directory" if file.is_dir() else "no file"
        raise ValueError(f"{bad} must be a metrics.csv file ({why})")
    with file.open(newline="") as fh:
        header, *rows = list(csv.reader(fh)) or [[]]
    if not header or not rows:
        raise ValueError(f"{bad} must hold a header and metrics rows")
    if len(set(header)) != len(header):
        raise ValueError(f"{bad} its header repeats a column")
    for line, row in enumerate(rows, start=2):
        if len(row) != len(header):
            raise ValueError(f"{bad} line {line} has {len(row)} cells, the header "
                             f"{len(header)} (a missing or an extra column)")  # fmt: skip
        for column, cell in zip(header, row, strict=True):
            if not _CELL.fullmatch(cell):
                raise ValueError(f"{bad} line {line}, column {column!r} holds {cell!r}, "
                                 "not a number")  # fmt: skip
    return {k: np.array([float(r[i]) for r in rows]) for i, k in enumerate(header)}


def training_figure(sources: dict[str, str | Path], path: str | os.PathLike, *, window: int = 5,
                    d0_delta: float | None = None, root=None) -> Path:  # fmt: skip
    """Per-agent reward and Gompertz delta against the training runs of ``sources`` (label ->
    metrics.csv; solid, dashed, ...), trailing means over ``window`` updates; ``d0_delta``: a
    reference line; the format (PNG, PDF, SVG, ...) from ``path``'s suffix."""
    if not sources:
        raise ValueError("no training runs to plot")
    window, panels = validate("window", window, Integer(1)), {"reward": [], "delta": []}
    for k, (label, source) in enumerate(sources.items()):
        m = read_metrics(source)
        for i in sorted(int(c.rsplit("_", 1)[1]) for c in m if c.startswith("reward_agent_")):
            for key, items in panels.items():  # trailing mean (fewer updates at the start)
                c = np.cumsum(np.insert(m[f"{key}_agent_{i}"], 0, 0.0))
                u = np.arange(1, c.size)
                y = (c[u] - c[np.maximum(0, u - window)]) / np.minimum(u, window)
                items.append(Line(f"{label} agent {i}", y, None, f"C{i}", _LINE_STYLES[k % 4],
                                  m["runs_done"]))  # fmt: skip
    panels["reward"].append(Line(None, 0.0, colour="0.6"))
    if d0_delta is not None:
        panels["delta"].append(Line("delta at d_0", float(d0_delta), colour="0.6", style=":"))
    fig = _figure([Panel(ylabel="training reward $r_i$", items=panels["reward"]),
                   Panel(xlabel="training runs", ylabel=r"Gompertz $\delta_i$",
                         items=panels["delta"])], 1, (8.0, 6.5), sharex=True, legend="right",
                  suptitle=f"Training rewards (moving average over {window} updates)")  # fmt: skip
    fmt = Path(path).suffix[1:].lower() or "png"
    if fmt not in (supported := fig.canvas.get_supported_filetypes()):
        kinds = ", ".join("." + k for k in sorted(supported))
        raise invalid("path", str(path), f"a file name ending in one of {kinds}")
    return save_png(fig, path, root=root, fmt=fmt)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise ValueError(message)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m evaluation.plots``: the training figure; bad input exits 2, one line."""
    p = _Parser(prog="python -m evaluation.plots", description="The paper's Fig. 3.")
    p.add_argument("--da", help="metrics.csv of a DA-PPO run")
    p.add_argument("--sa", help="metrics.csv of an SA-PPO run")
    p.add_argument("--out", default="training_rewards.png", help="image file (PNG, PDF, SVG)")
    p.add_argument("--window", type=int, default=5, help="moving-average window in updates")
    try:
        args = p.parse_args(argv)
        sources = {k: v for k, v in (("DA-PPO", args.da), ("SA-PPO", args.sa)) if v}
        if not sources:
            raise ValueError("give --da and/or --sa metrics files")
        validate("--window", args.window, Integer(1))
        from mapopt import ScenarioConfig
        from mapopt.env import gompertz_delta

        r = ScenarioConfig().reward
        ref = gompertz_delta(np.array(r.d0_m), r.d0_m, r.gompertz_drop, r.gompertz_slope_per_m)
        out = training_figure(sources, args.out, window=args.window, d0_delta=float(ref))
    except (OSError, ValueError, TypeError, KeyError) as err:
        print(f"evaluation.plots: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
