"""The figure kit (evaluation.plots): compare's figures on synthetic sweep data (files written,
legends outside the axes, bands on every curve, the demand bound, altitude shown, one panel per
policy beyond MAX_OVERLAID, units on the axes), every item of panels_figure, its validation, and
the training figure with its command line."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.collections import LineCollection, PolyCollection

from evaluation import plots
from evaluation.plots import Bars, Dots, Line, Marks, Panel, Points
from mapopt import ScenarioConfig
from mapopt.units import BPS_PER_GBPS, BPS_PER_MBPS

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
        demand_gbps = demand_mbps * BPS_PER_MBPS / BPS_PER_GBPS  # stored Mbps, drawn in Gbps
        assert any(np.allclose(ln.get_ydata(), demand_gbps) for ln in dashed), ax.get_title()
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


# -- the generic figure ----------------------------------------------------------------------

GROUPS = ["a", "b", "c"]


def every_kind() -> list[Panel]:
    nan = np.nan
    bars = Panel("bars", "group [-]", "R [Gbps]", GROUPS, [
        Bars("paper", [1.0, 2.0, 3.0], [0.1, nan, 0.2], "C0"),
        Bars("realistic", [1.5, nan, 2.5], None, ["C1", "C2", "C3"]),
        Marks("demand", [4.0, 4.0, 4.0]),
        Line("reference", 2.0, 0.3, "C4", "--"),
    ])  # fmt: skip
    dots = Panel("dots", "margin [%]", "", GROUPS, [
        Line(None, 0.0), Dots("d", [5.0, nan, -50.0], [1.0, nan, -80.0], [9.0, nan, nan]),
    ], horizontal=True, xscale="symlog", shade=[1])  # fmt: skip
    scatter = Panel("points", "share [%]", "ratio [-]", items=[
        Points([1.0, 1.01, 5.0], [0.80, 0.801, 0.9], ["p", "q", "r"]),
        Line("band", np.arange(4.0), np.full(4, 0.2), "C5", xs=[0.0, 1.0, 2.0, 6.0]),
    ])  # fmt: skip
    return [bars, dots, scatter]


def test_panels_figure_draws_every_item_kind(tmp_path):
    fig = plots._figure(every_kind(), columns=3, size_in=(12, 4))
    ax_bars, ax_dots, ax_points = visible_axes(fig)
    from matplotlib.container import BarContainer

    bars = [b for c in ax_bars.containers if isinstance(c, BarContainer) for b in c]
    rects = [b for b in bars if np.isfinite(b.get_height())]
    assert len(rects) == 5  # 3 + 2: a NaN mean draws no bar
    segments = [len(c.get_segments()) for c in ax_bars.collections if isinstance(c, LineCollection)]
    assert sum(segments) == 2 + 3  # the finite whiskers (none where ci95 is NaN) and the marks
    assert [t.get_text() for t in ax_bars.get_xticklabels()] == GROUPS
    assert bands(ax_points) == 1 and len(ax_points.texts) == 3  # every point labelled
    assert any(t.arrow_patch is not None for t in ax_points.texts)  # the crowded pair set apart
    assert ax_dots.get_xscale() == "symlog" and ax_dots.yaxis_inverted()
    assert [t.get_text() for t in ax_dots.get_yticklabels()] == GROUPS
    dots = [ln for ln in ax_dots.get_lines() if ln.get_marker() == "o"]
    assert len(dots) == 1 and len(dots[0].get_xdata()) == 2  # the NaN value is left out
    assert_legends_outside(fig)
    labels = [t.get_text() for leg in legends(fig) for t in leg.get_texts()]
    assert labels == ["paper", "realistic", "demand", "reference", "d", "band"]
    path = plots.panels_figure(every_kind(), tmp_path / "kinds.png", columns=3, legend="right")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_right_legends_sit_off_the_data():
    assert_legends_outside(plots._figure(every_kind(), columns=1, size_in=(8, 9), legend="right"))


@pytest.mark.parametrize(
    ("panels", "kw", "match"),
    [
        (
            [Panel(groups=GROUPS, items=[Bars("x", [1.0, 2.0])])],
            {},
            r"panels\[0\]\.items\[0\]\.means=",
        ),
        ([Panel(groups=GROUPS, items=[Dots("x", [1, 2, 3], [1, 2], [1, 2, 3])])], {}, r"\.lows="),
        ([Panel(items=[Line("x", [1.0, 2.0], [0.1])])], {}, r"items\[0\]\.ci95=.*shape \(2,\)"),
        ([Panel(items=[Line("x", [1.0, 2.0], xs=[1.0])])], {}, r"items\[0\]\.xs="),
        ([Panel(items=[Line("x", 1.0, style="o")])], {}, r"items\[0\]=.*a number with a style"),
        ([Panel(items=[Points([1.0], [1.0], ["a", "b"])])], {}, r"items\[0\]\.labels="),
        ([Panel(xscale="cubic")], {}, r"panels\[0\]\.xscale='cubic' is invalid"),
        ([Panel(groups=GROUPS, shade=[3])], {}, r"panels\[0\]\.shade=3 is invalid"),
        ([Panel()], {"legend": "inside"}, r"legend='inside' is invalid"),
        ([Panel()], {"size_in": (0.0, 4.0)}, r"size_in=.* is invalid"),
        ([Panel()], {"size_in": (4.0, -1.0)}, r"size_in=.* is invalid"),
        ([Panel()], {"columns": 0}, r"columns=0 is invalid"),
    ],
)
def test_panels_figure_refuses_what_it_cannot_draw_naming_the_field(tmp_path, panels, kw, match):
    with pytest.raises(ValueError, match=match):
        plots.panels_figure(panels, tmp_path / "f.png", **kw)
    assert not (tmp_path / "f.png").exists()


@pytest.mark.parametrize("panels", [None, Panel(), [], ["panel"], [Panel(items=["line"])]])
def test_panels_figure_refuses_what_is_not_a_panel_list(tmp_path, panels):
    with pytest.raises((TypeError, ValueError), match=r"^panels(\[0\])?(\.items\[0\])?="):
        plots.panels_figure(panels, tmp_path / "f.png")


def test_label_spots_sets_a_crowd_apart_and_leaves_lone_points_beside():
    spots = plots.label_spots([0.0, 0.01, 10.0], [1.0, 1.0, 5.0])
    assert spots[2] is None and spots[0] is not None and spots[1] is not None
    assert spots[0][0] == spots[1][0] and spots[0][1] != spots[1][1]  # one column, apart
    with pytest.raises(ValueError, match=r"^ys="):
        plots.label_spots([0.0, 1.0], [1.0])


def _metrics(path, agents=2, updates=6):
    cols = ["update", "runs_done"] + [
        f"{k}_agent_{i}" for k in ("reward", "delta") for i in range(agents)
    ]
    rows = [[u + 1, 4 * (u + 1), *np.linspace(-1, 1, 2 * agents)] for u in range(updates)]
    path.write_text("\n".join(",".join(map(str, r)) for r in [cols, *rows]) + "\n")
    return path


def test_training_figure_from_a_metrics_csv(tmp_path):
    csv_path = _metrics(tmp_path / "metrics.csv")
    out = plots.training_figure({"DA-PPO": csv_path, "SA-PPO": csv_path}, tmp_path / "t.png",
                                window=3, d0_delta=0.669)  # fmt: skip
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    svg = plots.training_figure({"DA-PPO": csv_path}, tmp_path / "t.svg", window=1)
    assert b"<svg" in svg.read_bytes()[:400]
    with pytest.raises(ValueError, match="no training runs"):
        plots.training_figure({}, tmp_path / "u.png")


def test_the_trailing_mean_of_the_training_figure(tmp_path, monkeypatch):
    csv_path = _metrics(tmp_path / "metrics.csv", agents=1, updates=4)
    csv_path.write_text("runs_done,reward_agent_0,delta_agent_0\n1,1,0\n2,3,0\n3,5,0\n4,7,0\n")
    drawn = []
    monkeypatch.setattr(plots, "draw_band", lambda ax, mean, *a, **k: drawn.append(mean))
    plots.training_figure({"DA-PPO": csv_path}, tmp_path / "t.png", window=2)
    np.testing.assert_allclose(drawn[0], [1.0, 2.0, 4.0, 6.0])  # fewer updates at the start


def test_main_draws_the_figure_and_exits_2_on_bad_input(tmp_path, capsys):
    csv_path = _metrics(tmp_path / "metrics.csv")
    assert plots.main(["--da", str(csv_path), "--out", str(tmp_path / "g.png")]) == 0
    assert (tmp_path / "g.png").is_file() and capsys.readouterr().out.strip().endswith("g.png")
    bad = [
        [],  # neither --da nor --sa
        ["--da", str(csv_path), "--window", "0"],
        ["--da", str(csv_path), "--window", "x"],
        ["--da", str(tmp_path / "missing.csv")],
        ["--da", str(csv_path), "--out", str(tmp_path / "f.xyz")],
        ["--bogus"],
    ]
    for argv in bad:
        argv = argv if "--out" in argv else [*argv, "--out", str(tmp_path / "h.png")]
        assert plots.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("evaluation.plots: error: ") and err.count("\n") == 1, err
    assert not (tmp_path / "h.png").exists()


# -- the city on the trajectories figure ----------------------------------------------------

CITY_CFG = ScenarioConfig.preset("city")


def top_views(fig):
    return [ax for ax in visible_axes(fig) if ax.get_title().endswith("top view")]


def altitude_axes(fig):
    return [ax for ax in visible_axes(fig) if ax.get_ylabel() == "altitude z [m]"]


def test_without_a_city_the_figures_draw_no_buildings():
    tr = tracks(["hover", "random"])
    fig = plots.trajectories_figure(tr, CFG)
    assert len(visible_axes(fig)) == 4  # two panels a policy, no colour bar
    for ax in top_views(fig):
        assert len(ax.collections) == 0
        assert len(ax.get_lines()) == 2 * K + 3 * M + 1  # UE tracks and ends, MAPs, the MBS
    for ax in altitude_axes(fig):
        assert plots.ROOF_LABEL not in ax.get_legend_handles_labels()[1]
        assert plots.ROOFS_LABEL not in ax.get_legend_handles_labels()[1]


def test_top_view_draws_the_buildings_grey_by_height_under_the_tracks():
    from mapopt.city import scenario_city

    city = scenario_city(CITY_CFG)
    fig = plots.trajectories_figure(tracks(["hover"]), CITY_CFG)
    (ax,) = top_views(fig)
    (polys,) = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(polys.get_paths()) == len(city.heights_m)
    for path, footprint in zip(polys.get_paths(), city.footprints_m, strict=True):
        assert np.allclose(path.vertices[: len(footprint)], footprint)
    grey = polys.get_facecolors()[:, :3].mean(axis=1)  # lighter: higher value
    order = np.argsort(city.heights_m)
    assert np.all(np.diff(grey[order]) <= 1e-12) and grey[order[0]] > grey[order[-1]]
    assert polys.get_zorder() < min(line.get_zorder() for line in ax.get_lines())
    bars = [a for a in fig.get_axes() if a.get_ylabel() == "roof height [m]"]
    assert len(bars) == 1 and bars[0].get_ylim()[1] == pytest.approx(city.heights_m.max())
    labels = [t.get_text() for leg in legends(fig) for t in leg.get_texts()]
    assert plots.BUILDINGS_LABEL in labels
    assert_legends_outside(fig)
    assert_units(fig)


def test_altitude_panel_shows_the_roof_under_each_map():
    from mapopt.city import scenario_city

    city = scenario_city(CITY_CFG)
    tr = tracks(["hover", "random"])
    fig = plots.trajectories_figure(tr, CITY_CFG)
    for ax, arr in zip(altitude_axes(fig), tr.values(), strict=True):
        roofs = plots._roof_under(city, arr["map_positions_m"][:, :, :2])
        assert (roofs > 0).any() and (roofs == 0).any()  # over roofs and streets both
        for i, roof in enumerate(roofs.T):
            (shade,) = [c for c in ax.collections if c.get_gid() == f"roof under MAP {i}"]
            tops = {float(y) for path in shade.get_paths() for y in path.vertices[:, 1] if y > 0}
            assert tops == set(roof[roof > 0].tolist())  # the roofs under MAP i, only those
        band = [p for p in ax.patches if p.get_label() == plots.ROOFS_LABEL]
        assert len(band) == 1
        lo, hi = band[0].get_extents().transformed(ax.transData.inverted()).intervaly
        assert (lo, hi) == pytest.approx((city.heights_m.min(), city.heights_m.max()))
    assert_legends_outside(fig)


def test_roof_under_is_the_tallest_roof_over_open_interiors():
    from mapopt.city import inside_buildings, read_footprints, scenario_city

    city = scenario_city(CITY_CFG)
    xy = np.random.default_rng(2).uniform(0, CITY_CFG.area_size_m, (4000, 2))
    roof = plots._roof_under(city, xy)
    assert np.array_equal(roof > 0, inside_buildings(city, xy))
    assert set(np.unique(roof[roof > 0])) <= set(city.heights_m)
    corner = city.footprints_m[0][0]  # on a wall or corner: the street, as the kernel says
    mid = city.footprints_m[0].mean(axis=0)
    assert plots._roof_under(city, [corner, mid]).tolist() == [0.0, city.heights_m[0]]
    # an overlapping pair and a concave L: the taller roof wins, the notch is a street
    square = [[0, 0], [10, 0], [10, 10], [0, 10]]
    ell = [[5, 5], [30, 5], [30, 15], [15, 15], [15, 30], [5, 30]]
    feats = [{"type": "Feature", "properties": {"height_m": h},
              "geometry": {"type": "Polygon", "coordinates": [[*ring, ring[0]]]}}
             for ring, h in ((square, 8.0), (ell, 20.0))]  # fmt: skip
    two = read_footprints({"type": "FeatureCollection", "features": feats}, 50.0)
    got = plots._roof_under(two, [[2, 2], [7, 7], [25, 25], [20, 10], [12, 20], [40, 40]])
    assert got.tolist() == [8.0, 20.0, 0.0, 20.0, 20.0, 0.0]
