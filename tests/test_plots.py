"""The figures of ``mapopt compare`` (evaluation.plots) on synthetic sweep data: files written,
legends outside the axes, bands on every curve, the demand bound, altitude shown, one panel per
policy beyond MAX_OVERLAID, units on the axes."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.collections import PolyCollection

from evaluation import plots
from mapopt import ScenarioConfig

T, M, K = 30, 3, 6
CFG = ScenarioConfig()


def per_slot(n: int) -> dict[str, dict[str, np.ndarray]]:
    rng = np.random.default_rng(0)
    names = ["hover", "random", "centralized", "centralized:tau=200", "receding-horizon"]
    names += ["da-ppo", "sa-ppo", "da-ppo:greedy=false"]
    demand = np.full(T, 25_000.0) + rng.normal(0, 100, T)
    out = {}
    for p in names[:n]:
        out[p] = {
            "sum_rate_mbps_mean": rng.uniform(10_000, 24_000, T),
            "sum_rate_mbps_ci95": rng.uniform(100, 1000, T),
            "load_mean": rng.uniform(0.1, 0.3, T),
            "coverage_mean": rng.uniform(0.4, 0.9, T),
            "load_ci95": rng.uniform(0.01, 0.05, T),
            "coverage_ci95": rng.uniform(0.01, 0.1, T),
            "demand_mbps_mean": demand,
        }
    return out


def tracks(policies) -> dict[str, dict[str, np.ndarray]]:
    rng = np.random.default_rng(1)
    out = {}
    for p in policies:
        maps = np.cumsum(rng.normal(0, 2, (T, M, 3)), axis=0) + [100.0, 100.0, 40.0]
        out[p] = {
            "map_positions_m": maps,
            "ue_xy_m": rng.uniform(0, 200, (T, K, 2)),
            "ue_mask": np.ones((T, K), bool),
        }
    return out


def visible_axes(fig):
    return [ax for ax in fig.get_axes() if ax.get_visible() and ax.axison]


def legends(fig):
    subfigs = [fig, *fig.subfigs]
    found = [leg for f in subfigs for leg in f.legends]
    found += [ax.get_legend() for ax in fig.get_axes() if ax.get_legend() is not None]
    return found


def overlap(a, b) -> float:
    """Area of the intersection of two Bbox in the same coordinates."""
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return max(w, 0.0) * max(h, 0.0)


def assert_legends_outside(fig):
    fig.canvas.draw()
    to_fig = fig.transFigure.inverted()
    found = legends(fig)
    assert found, "no legend"
    for leg in found:
        box = leg.get_window_extent().transformed(to_fig)
        assert 0 <= box.x0 and box.x1 <= 1 + 1e-6, "legend cut off the figure"
        for ax in visible_axes(fig):
            area = ax.get_window_extent().transformed(to_fig)
            assert overlap(box, area) < 1e-6, f"legend over the axes {ax.get_title()!r}"


def bands(ax) -> int:
    return sum(isinstance(c, PolyCollection) for c in ax.collections)


def assert_units(fig):
    labels = [lab for ax in visible_axes(fig) for lab in (ax.get_xlabel(), ax.get_ylabel())]
    labels = [lab for lab in labels if lab]
    assert labels
    assert all("[" in lab and "]" in lab for lab in labels), labels


@pytest.mark.parametrize("n", [3, 7])
def test_write_figures_writes_three_pngs(tmp_path, n):
    slots = per_slot(n)
    summary = SimpleNamespace(per_slot=slots, runs=4, config=CFG)
    files = plots.write_figures(summary, tracks(slots), tmp_path)
    assert set(files) == {"sum_rate_png", "load_png", "trajectories_png"}
    for path in files.values():
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("n", [3, 7])
def test_legends_are_outside_the_axes(n):
    slots = per_slot(n)
    assert_legends_outside(plots.sum_rate_figure(slots, 4, CFG))
    assert_legends_outside(plots.load_figure(slots, 4, CFG))
    assert_legends_outside(plots.trajectories_figure(tracks(slots), CFG))


def test_the_overlap_check_can_fail():
    fig = plots.new_figure(6, 4)
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1], label="a")
    ax.legend(loc="center")
    with pytest.raises(AssertionError, match="legend over the axes"):
        assert_legends_outside(fig)


def test_every_curve_has_a_band_overlaid():
    slots = per_slot(3)
    (ax,) = visible_axes(plots.sum_rate_figure(slots, 4, CFG))
    assert bands(ax) == 3
    ax_load, ax_cov = visible_axes(plots.load_figure(slots, 4, CFG))
    assert bands(ax_load) == 3 and bands(ax_cov) == 3


def test_every_curve_has_a_band_in_panels():
    slots = per_slot(7)
    rate_axes = visible_axes(plots.sum_rate_figure(slots, 4, CFG))
    load_axes = visible_axes(plots.load_figure(slots, 4, CFG))
    assert len(rate_axes) == len(load_axes) == 7  # one panel per policy
    assert [ax.get_title() for ax in rate_axes] == list(slots)
    assert all(bands(ax) == 1 for ax in rate_axes)
    assert all(bands(ax) == 2 for ax in load_axes)  # load and coverage


def test_no_band_where_the_ci_does_not_exist():
    slots = per_slot(1)
    cols = slots["hover"]
    cols["sum_rate_mbps_ci95"] = np.full(T, np.nan)  # one run: no interval
    (ax,) = visible_axes(plots.sum_rate_figure(slots, 1, CFG))
    assert bands(ax) == 0


@pytest.mark.parametrize("n", [3, 7])
def test_demand_bound_is_drawn(n):
    slots = per_slot(n)
    demand_mbps = slots["hover"]["demand_mbps_mean"]
    for ax in visible_axes(plots.sum_rate_figure(slots, 4, CFG)):
        dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
        assert any(np.allclose(ln.get_ydata(), demand_mbps) for ln in dashed), ax.get_title()
    fig = plots.sum_rate_figure(slots, 4, CFG)
    assert plots.DEMAND_LABEL in [t.get_text() for leg in legends(fig) for t in leg.get_texts()]


@pytest.mark.parametrize("n", [1, 3, 7])
def test_trajectories_show_altitude(n):
    tr = tracks(list(per_slot(n)))
    fig = plots.trajectories_figure(tr, CFG)
    z_axes = [ax for ax in visible_axes(fig) if ax.get_ylabel() == "altitude z [m]"]
    assert len(z_axes) == n
    for ax, arr in zip(z_axes, tr.values(), strict=True):
        z = arr["map_positions_m"][:, :, 2]
        drawn = [ln.get_ydata() for ln in ax.get_lines() if len(ln.get_ydata()) == T]
        assert all(any(np.allclose(d, z[:, i]) for d in drawn) for i in range(M))
        lo, hi = ax.get_ylim()
        assert lo <= CFG.min_altitude_m and CFG.max_altitude_m <= hi
    assert_units(fig)


@pytest.mark.parametrize("n", [3, 7])
def test_units_on_every_axis(n):
    slots = per_slot(n)
    assert_units(plots.sum_rate_figure(slots, 4, CFG))
    assert_units(plots.load_figure(slots, 4, CFG))


def test_policy_colours_are_distinct_and_stable():
    policies = list(per_slot(8))
    colours = plots.policy_colours(policies)
    assert len({tuple(c) for c in colours.values()}) == len(policies)
    assert plots.policy_colours(["da-ppo"])["da-ppo"] == colours["da-ppo"]


def test_the_sweep_summary_carries_the_bands_and_the_demand(tmp_path):
    from evaluation.harness import run_sweep
    from evaluation.stats import ci95_halfwidth
    from evaluation.store import load_run

    summary = run_sweep(
        CFG, ["hover"], runs=3, steps=4, seed=3, out_dir=tmp_path, progress=False, plots=True
    )
    cols = summary.per_slot["hover"]
    runs = [load_run(tmp_path, "hover", r) for r in range(3)]
    load = np.stack([r["load"].mean(axis=1) for r in runs])
    coverage = np.stack([r["coverage"] for r in runs])
    demand = np.stack([r["total_demand_bps"] for r in runs]) / 1e6
    np.testing.assert_allclose(cols["load_ci95"], ci95_halfwidth(load, axis=0))
    np.testing.assert_allclose(cols["coverage_ci95"], ci95_halfwidth(coverage, axis=0))
    np.testing.assert_allclose(cols["demand_mbps_mean"], demand.mean(axis=0))
    assert (tmp_path / "load.png").is_file()
