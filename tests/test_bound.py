"""The certified snapshot bound: soundness, each relaxation step alone, tightness, inputs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from baselines import (
    BoundResult,
    CentralizedPlanner,
    EpisodeBound,
    HoverPlanner,
    RandomPlanner,
    RecedingHorizonPlanner,
    bound_episode,
    bound_snapshot,
    solve_snapshot,
)
from baselines import bound as bound_mod
from baselines.bound import episode_slots, reachable_region, unsupported
from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt.env import VectorEnv
from mapopt.network import ChannelDraws, NetworkModel, draw_channel, spectral_efficiency
from mapopt.planning import rollout

PAPER = ScenarioConfig()
ZONE = np.array([PAPER.zone_low_m, PAPER.zone_high_m])
CONFIGS = {
    "paper": PAPER,
    "shared": PAPER.replace(**{"link.bandwidth_mode": "shared", "map_radio.capacity_ues": 2}),
    "max_snr": PAPER.replace(**{"link.association_rule": "max_snr", "map_radio.capacity_ues": 3}),
    "mixed": PAPER.replace(**{"mbs.bandwidth_mode": "shared", "map_radio.capacity_ues": 2}),
}


def _snapshot(seed: int, k: int, spread_m: float = 60.0):
    rng = np.random.default_rng(seed)
    centre = rng.uniform(40, 160, 2)
    ues = np.clip(centre + rng.uniform(-spread_m, spread_m, (k, 2)), 0, 200)
    return ues, rng.integers(500, 1500, k) * 1e6


def _random_placements(rng: np.random.Generator, n: int, m: int, lo, hi) -> np.ndarray:
    return rng.uniform(lo, hi, (n, m, 3))


# -- soundness ---------------------------------------------------------------------------
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10**6),
    k=st.integers(1, 6),
    m=st.integers(1, 2),
    name=st.sampled_from(sorted(CONFIGS)),
)
def test_bound_is_above_every_random_placement(seed, k, m, name):
    cfg = CONFIGS[name]
    ues, demand = _snapshot(seed, k)
    res = bound_snapshot(ues, demand, m, cfg, time_budget_s=0.3, gap_target=0.0)
    rng = np.random.default_rng(seed)
    low = _random_placements(rng, 40, m, ZONE[0], [200, 200, 40])  # near the UEs' heights
    anywhere = _random_placements(rng, 40, m, ZONE[0], ZONE[1])
    # adversarial: MAPs right above UEs, at the lowest altitude and at the cone's edge
    above = np.concatenate(
        [ues[rng.integers(0, k, (40, m))], rng.uniform(10, 30, (40, m, 1))], axis=2
    )
    for pos in np.concatenate([low, anywhere, above]):
        assert evaluate_snapshot(pos, ues, demand, cfg).sum_rate_bps <= res.bound_bps
    assert res.best_sum_rate_bps <= res.bound_bps


def test_bound_is_above_the_snapshot_solver_and_the_grid_optimum():
    for seed, m in [(1, 1), (2, 2), (3, 2)]:
        ues, demand = _snapshot(seed, 6, spread_m=90.0)
        cfg = PAPER.replace(**{"map_radio.capacity_ues": 2})
        res = bound_snapshot(ues, demand, m, cfg, time_budget_s=1.0, gap_target=0.0)
        _, nlp = solve_snapshot(ues, demand, cfg, n_maps=m, method="nlp", n_random_starts=2)
        _, grid = solve_snapshot(
            ues, demand, cfg, n_maps=m, method="grid", grid_spacing_m=25.0,
            grid_altitudes_m=(10.0, 20.0, 35.0, 60.0, 120.0),
        )  # fmt: skip
        assert nlp.sum_rate_bps <= res.bound_bps
        assert grid.sum_rate_bps <= res.bound_bps
        # the bound is not vacuous: within 10 % of the best of the three
        best = max(nlp.sum_rate_bps, grid.sum_rate_bps, res.best_sum_rate_bps)
        assert res.bound_bps <= 1.10 * best


def test_result_is_consistent():
    ues, demand = _snapshot(5, 5)
    region = np.array([[20.0, 20.0, 15.0], [180.0, 180.0, 60.0]])
    res = bound_snapshot(ues, demand, 2, region=region, time_budget_s=0.5)
    assert isinstance(res, BoundResult)
    assert res.best_placement_m.shape == (2, 3)
    assert np.all(res.best_placement_m >= region[0]) and np.all(res.best_placement_m <= region[1])
    exact = evaluate_snapshot(res.best_placement_m, ues, demand).sum_rate_bps
    assert res.best_sum_rate_bps == exact
    assert res.gap == pytest.approx(res.bound_bps / exact - 1.0)
    assert res.proven == (res.gap <= 0.01)
    assert res.bound_bps <= demand.sum() * (1 + 1e-6)


# -- each relaxation step alone ----------------------------------------------------------
def test_step1_dropping_interference_only_raises_the_value():
    rng = np.random.default_rng(0)
    for _ in range(50):
        ues, demand = _snapshot(int(rng.integers(1e6)), 8, spread_m=80.0)
        pos = rng.uniform(ZONE[0], [200, 200, 60], (3, 3))
        res = evaluate_snapshot(pos, ues, demand)
        own = np.where(res.serving >= 0, res.serving, 3)
        snr = 10 ** (res.snr_db[np.arange(8), own] / 10)
        band = np.where(res.serving >= 0, 500e6, 10e6)
        no_interference = np.minimum(demand, band * spectral_efficiency(snr)).sum()
        assert res.sum_rate_bps <= no_interference * (1 + 1e-12)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_step3_a_cell_bounds_the_link_budget_of_each_of_its_points(name):
    cfg = CONFIGS[name]
    rng = np.random.default_rng(1)
    ues, demand = _snapshot(1, 6, spread_m=90.0)
    prob = bound_mod._Problem(cfg, _u3(ues), demand, ZONE[None], 1)
    lo = rng.uniform(ZONE[0], ZONE[1] - [30, 30, 30], (60, 3))
    hi = lo + rng.uniform(0, 30, (60, 3))
    se_ub, allowed, certain = prob.link_bounds(lo, hi)
    for c in range(60):
        for pt in rng.uniform(lo[c], hi[c], (5, 3)):
            res = evaluate_snapshot(pt[None], ues, demand, cfg)
            se = spectral_efficiency(10 ** (res.snr_db[:, 0] / 10))
            inside = _inside(pt, _u3(ues), cfg)
            assert np.all(se[allowed[:, c]] <= se_ub[allowed[:, c], c] * (1 + 1e-9))
            if name != "max_snr":  # under coverage_max_snr only the cone serves
                assert np.all(allowed[inside, c])
            assert not np.any(certain[~inside, c])  # "certain": inside from every point


def _u3(ues: np.ndarray) -> np.ndarray:
    return np.concatenate([ues, np.full((ues.shape[0], 1), 1.5)], axis=1)


def _inside(pt: np.ndarray, ues: np.ndarray, cfg: ScenarioConfig) -> np.ndarray:
    h = np.hypot(*(ues[:, :2] - pt[:2]).T)
    elev = np.degrees(np.arctan2(pt[2] - ues[:, 2], h))
    return elev >= 90 - cfg.map_radio.aperture_deg / 2 - 1e-9


def test_step3_finer_cells_only_lower_the_bound():
    ues, demand = _snapshot(7, 6, spread_m=90.0)
    cfg = CONFIGS["shared"]
    prob = bound_mod._Problem(cfg, _u3(ues), demand, ZONE[None], 2)
    lo, hi, grp = prob.initial_cells()
    coarse = prob.solve(lo, hi, grp, 10.0).bound_bps
    fine_lo, fine_hi, fine_grp = bound_mod._split(lo, hi, grp, np.arange(lo.shape[0]))
    fine = prob.solve(fine_lo, fine_hi, fine_grp, 10.0).bound_bps
    assert fine <= coarse * (1 + 1e-9)
    # one big cell per box is the loosest partition
    one = prob.solve(ZONE[0][None], ZONE[1][None], np.zeros(1, int), 10.0).bound_bps
    assert coarse <= one * (1 + 1e-9)


@pytest.mark.parametrize("name", ["paper", "shared"])
def test_step5_stability_rows_only_lower_the_bound(name):
    ues, demand = _snapshot(11, 6, spread_m=90.0)
    cfg = CONFIGS[name].replace(**{"map_radio.capacity_ues": 2})
    prob = bound_mod._Problem(cfg, _u3(ues), demand, ZONE[None], 2)
    lo, hi, grp = prob.initial_cells()
    with_rows = prob.solve(lo, hi, grp, 10.0).bound_bps
    prob.stability = False
    without = prob.solve(lo, hi, grp, 10.0).bound_bps
    assert with_rows <= without * (1 + 1e-9)


# -- step 7: the interference rows -------------------------------------------------------
IDLE = PAPER.replace(
    **{"link.interference_from_idle_maps": True, "link.intra_cell_interference_factor": 0.5}
)


def _received_inr(cfg: ScenarioConfig, pt: np.ndarray, ues: np.ndarray, draws, i: int):
    """(K,) power MAP i at ``pt`` delivers to each UE (fading included), in noise units."""
    maps = np.tile(pt, (1, 2, 1))  # two MAPs (the draws' columns), both at the point
    rx_dbm, _ = NetworkModel(cfg).map_links(maps, ues[None], draws)
    noise = bound_mod._Problem(cfg, ues, np.ones(len(ues)), ZONE[None], 1).noise_dbm
    inr = 10 ** ((rx_dbm[0, :, i] - noise) / 10)
    if draws is not None and draws.fading_map is not None:
        inr = inr * draws.fading_map[0][:, i]
    return inr


def _close_pair():
    """Two MAPs over two UE pairs 16 m apart: their interference binds every rate."""
    ues = np.array([[90.0, 100.0], [95.0, 100.0], [105.0, 100.0], [110.0, 100.0]])
    pos = np.array([[92.0, 100.0, 20.0], [108.0, 100.0, 20.0]])
    return ues, np.full(4, 5e9), pos


def test_step7_dropping_the_interference_rows_only_raises_the_bound():
    ues, demand, pos = _close_pair()
    for half_m, draws in [(2.0, None), (2.0, _draws(PAPER, 3, 4, 2)), (20.0, None)]:
        region = np.stack([pos - half_m, pos + half_m], axis=1)
        wd = None if draws is None else bound_mod._as_draws(draws, 4, 2)
        prob = bound_mod._Problem(PAPER, _u3(ues), demand, region, 2, wd, interference=True)
        lo, hi, grp = prob.initial_cells()
        with_rows = prob.solve(lo, hi, grp, 10.0).bound_bps
        prob.interference = False
        without = prob.solve(lo, hi, grp, 10.0).bound_bps
        assert with_rows <= without * (1 + 1e-9), half_m


def test_step7_rows_lower_the_bound_where_interference_binds_and_stay_sound():
    """At boxes of +-0.5 m around the two MAPs the rows cut the bound (without them it is
    the SNR's), and it stays above every placement tried in the boxes. Capacity 2: one MAP
    cannot take all four UEs and leave the other silent (a relaxed association may)."""
    ues, demand, pos = _close_pair()
    region = np.stack([pos - 0.5, pos + 0.5], axis=1)
    rng = np.random.default_rng(0)
    tried = rng.uniform(region[:, 0], region[:, 1], (200, 2, 3))
    two = {"map_radio.capacity_ues": 2}
    for cfg in (PAPER.replace(**two), IDLE, CONFIGS["shared"]):
        kw = dict(region=region, gap_target=0.0, max_programmes=3)
        on = bound_snapshot(ues, demand, 2, cfg, interference_rows=True, **kw)
        off = bound_snapshot(ues, demand, 2, cfg, **kw)
        assert on.bound_bps < 0.9 * off.bound_bps, cfg.link
        values = [evaluate_snapshot(x, ues, demand, cfg).sum_rate_bps for x in tried]
        assert max(values) <= on.bound_bps and on.best_sum_rate_bps <= on.bound_bps
    # at the two points the rows make the bound exact (without them: 6 times the value)
    cfg = PAPER.replace(**two)
    point = np.stack([pos, pos], axis=1)
    exact = evaluate_snapshot(pos, ues, demand, cfg).sum_rate_bps
    res = bound_snapshot(ues, demand, 2, cfg, region=point, interference_rows=True)
    assert exact <= res.bound_bps <= exact * (1 + 1e-5)


@pytest.mark.parametrize("name", ["paper", "random_los", "constant", "idle", "mean"])
def test_step7_a_cell_bounds_the_interference_of_each_of_its_points(name):
    """The least power of a cell (farthest point, worst lobe, worst LoS end and shadowing,
    the MAP's fading) is below what a MAP at any of its points delivers to each UE."""
    cfg = {**DRAW_CONFIGS, "idle": IDLE, "mean": CONFIGS["max_snr"]}[name]
    rng = np.random.default_rng(3)
    ues, demand = _snapshot(4, 6, spread_m=90.0)
    draws = None if name == "mean" else bound_mod._as_draws(_draws(cfg, 7, 6, 2), 6, 2)
    prob = bound_mod._Problem(cfg, _u3(ues), demand, np.repeat(ZONE[None], 2, 0), 2, draws)
    lo = rng.uniform(ZONE[0], ZONE[1] - [30, 30, 30], (60, 3))
    lo[:20, 2] = 10.0  # low cells: short links, the cone's edge inside the cell
    hi = lo + rng.uniform(0, 30, (60, 3))
    grp = rng.integers(0, 2, 60)
    inr_lb = prob.interference_lb(lo, hi, grp)
    assert np.all(inr_lb >= 0)
    for c in range(60):
        for pt in rng.uniform(lo[c], hi[c], (5, 3)):
            got = _received_inr(cfg, pt, _u3(ues), draws, int(grp[c]))
            assert np.all(inr_lb[:, c] <= got * (1 + 1e-9)), (c, pt)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10**6),
    k=st.integers(2, 6),
    m=st.integers(2, 3),
    half_m=st.sampled_from([0.5, 3.0, 15.0]),
    name=st.sampled_from(["paper", "idle", "shared"]),
)
def test_bound_with_interference_rows_is_above_every_placement_in_small_boxes(
    seed, k, m, half_m, name
):
    """Boxes of a few metres around random MAP positions near the UEs, where the rows bind:
    the bound stays above random placements in the boxes, with and without draws."""
    cfg = {"paper": PAPER, "idle": IDLE, "shared": CONFIGS["shared"]}[name]
    ues, demand = _snapshot(seed, k, spread_m=30.0)
    rng = np.random.default_rng(seed)
    centre = np.concatenate([ues[rng.integers(0, k, m)], rng.uniform(12, 40, (m, 1))], 1)
    region = np.stack([np.clip(centre - half_m, ZONE[0], ZONE[1]),
                       np.clip(centre + half_m, ZONE[0], ZONE[1])], axis=1)  # fmt: skip
    tried = rng.uniform(region[:, 0], region[:, 1], (60, m, 3))
    kw = dict(region=region, max_programmes=3, gap_target=0.0, interference_rows=True)
    res = bound_snapshot(ues, demand, m, cfg, **kw)
    mean = [evaluate_snapshot(x, ues, demand, cfg).sum_rate_bps for x in tried]
    assert max(mean) <= res.bound_bps
    draws = _draws(cfg, seed, k, m)
    res = bound_snapshot(ues, demand, m, cfg, draws=draws, **kw)
    assert np.all(_realised(cfg, tried, ues, demand, draws).sum_rate_bps <= res.bound_bps)


# -- tightness where the relaxation is exact ---------------------------------------------
def test_exact_at_a_point_region_with_one_map():
    """One MAP at a fixed point, K <= capacity: only rounding margins separate the two."""
    ues, demand = _snapshot(3, 6, spread_m=20.0)
    point = np.array([[ues[0, 0], ues[0, 1], 40.0]] * 2)
    res = bound_snapshot(ues, demand, 1, region=point, gap_target=0.0, time_budget_s=2.0)
    exact = evaluate_snapshot(point[:1], ues, demand).sum_rate_bps
    assert res.best_sum_rate_bps == exact
    assert exact <= res.bound_bps <= exact * (1 + 1e-5)


def test_exact_with_two_far_maps_at_their_demand():
    """Two MAPs in two point boxes, each over its own group: every UE reaches its demand."""
    ues = np.array([[20.0, 20.0], [25.0, 22.0], [180.0, 180.0], [178.0, 175.0]])
    demand = np.array([1e9, 8e8, 9e8, 1.1e9])
    region = np.array([[[22, 21, 12.0], [22, 21, 12.0]], [[179, 178, 12.0], [179, 178, 12.0]]])
    res = bound_snapshot(ues, demand, 2, region=region, gap_target=0.0, time_budget_s=2.0)
    assert res.best_sum_rate_bps == pytest.approx(demand.sum(), rel=1e-12)
    assert res.bound_bps <= demand.sum() * (1 + 1e-5)
    assert res.proven is False or res.gap <= 1e-5


def test_paper_snapshot_is_proven_at_once():
    """The paper's scenario: the KMeans placement meets every demand, the bound proves it."""
    from mapopt.scenario import deploy_ues, draw_demands

    rng = np.random.default_rng(0)
    ues = deploy_ues(rng, 1, PAPER).positions_m(PAPER.link.ue_height_m)[0]
    demand = draw_demands(rng, (25,), PAPER)
    res = bound_snapshot(ues, demand, 3)
    assert res.proven and res.gap <= 1e-5


def test_no_ue_and_no_demand():
    res = bound_snapshot(np.zeros((0, 2)), np.zeros(0), 2)
    assert res.bound_bps == 0.0 and res.gap == 0.0 and res.proven
    res = bound_snapshot([[50.0, 50.0]], [0.0], 1)
    assert res.bound_bps == 0.0 and res.best_sum_rate_bps == 0.0


# -- bad input ---------------------------------------------------------------------------
UES, DEMAND = np.array([[50.0, 50.0], [60.0, 40.0]]), np.array([1e9, 1e9])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(n_maps=0), "n_maps"),
        (dict(n_maps=True), "n_maps"),
        (dict(n_maps=1, time_budget_s=-1.0), "time_budget_s"),
        (dict(n_maps=1, gap_target=float("nan")), "gap_target"),
        (dict(n_maps=1, seed=-1), "seed"),
        (dict(n_maps=1, config="paper"), "config"),
        (dict(n_maps=1, region=np.zeros((3, 3))), "region"),
        (dict(n_maps=1, region=[[0, 0, 50], [10, 10, 40]]), "region"),
        (dict(n_maps=1, region=[[0, 0, 1.0], [10, 10, 40]]), "region"),
        (dict(n_maps=2, region=np.zeros((3, 2, 3))), "region"),
        (dict(n_maps=1, start_m=[[500.0, 0.0, 50.0]]), "start_m"),
        (dict(n_maps=1, start_m=[[0.0, 0.0]]), "start_m"),
    ],
)
def test_bad_input_is_refused(kwargs, field):
    with pytest.raises(ValueError, match=field):
        bound_snapshot(UES, DEMAND, **kwargs)


def test_bad_arrays_are_refused():
    with pytest.raises(ValueError, match="demands_bps"):
        bound_snapshot(UES, [1e9], 1)
    with pytest.raises(ValueError, match="ue_positions_m"):
        bound_snapshot([["a", "b"]], [1e9], 1)


def test_unsupported_model_is_refused():
    cfg = ScenarioConfig.preset("realistic")  # TR 36.777: bounded; its 'distance' shadowing
    with pytest.raises(ValueError, match="shadowing_correlation"):  # with draws: refused
        bound_snapshot(UES, DEMAND, 1, cfg, draws=GOOD)


def test_the_city_is_bounded_not_refused():
    """LoS by geometry is bounded (step 8; tests/test_bound_city.py checks it)."""
    city = ScenarioConfig.preset("city")
    assert unsupported(city) is None and unsupported(city, with_draws=False) is None


# -- with the slot's channel draws (issue 24, step 2) ------------------------------------
MOVING = PAPER.replace(**{"mobility.model": "group_random_waypoint"})
DRAW_CONFIGS = {
    "paper": PAPER,
    "random_los": PAPER.replace(**{"link.los_mode": "random", "map_radio.capacity_ues": 3}),
    "constant": PAPER.replace(**{"map_radio.shadowing_mode": "constant", "link.nakagami_m": 2.0}),
    "shared": CONFIGS["shared"],
}


def _draws(cfg: ScenarioConfig, seed: int, k: int, m: int):
    return draw_channel(np.random.default_rng(seed), 1, k, m, cfg)


def _realised(cfg: ScenarioConfig, placements: np.ndarray, ues, demand, draws) -> np.ndarray:
    """(B,) NetworkModel.evaluate of B placements (B, M, 3) with one slot's draws."""
    b = placements.shape[0]
    ues3 = _u3(ues) if ues.shape[1] == 2 else ues
    wide = ChannelDraws(
        **{
            f.name: None if v is None else np.broadcast_to(v, (b, *v.shape[1:]))
            for f in dataclasses.fields(ChannelDraws)
            for v in [getattr(draws, f.name)]
        }
    )
    model = NetworkModel(cfg)
    ue_b = np.broadcast_to(ues3, (b, *ues3.shape))
    return model.evaluate(placements, ue_b, np.broadcast_to(demand, (b, len(demand))), None, wide)


def test_env_sum_rate_is_evaluate_with_the_slots_draws():
    """VectorEnv.step's info["draws"] give its sum-rate again, and so does the bound's own
    evaluation of a placement (the quantity bound_snapshot(draws=...) bounds)."""
    env = VectorEnv(MOVING, 1)
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(3):
        *_, info = env.step(rng.integers(0, 7, (1, 3)))
        ues, demand = info["state"]["ue_positions_m"][0], info["demand_bps"][0]
        again = NetworkModel(MOVING).evaluate(env.map_positions_m, ues[None], demand[None],
                                              None, info["draws"])  # fmt: skip
        assert again.sum_rate_bps[0] == info["sum_rate_bps"][0]
        prob = bound_mod._Problem(MOVING, ues, demand, np.repeat(ZONE[None], 3, 0), 3,
                                  bound_mod._as_draws(info["draws"], 25, 3))  # fmt: skip
        assert prob.best_of(env.map_positions_m)[1] == info["sum_rate_bps"][0]


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10**6),
    k=st.integers(1, 6),
    m=st.integers(1, 3),
    name=st.sampled_from(sorted(DRAW_CONFIGS)),
    rows=st.booleans(),
)
def test_bound_with_draws_is_above_every_random_placement(seed, k, m, name, rows):
    cfg = DRAW_CONFIGS[name]
    ues, demand = _snapshot(seed, k)
    draws = _draws(cfg, seed, k, m)
    res = bound_snapshot(ues, demand, m, cfg, draws=draws, time_budget_s=0.3, gap_target=0.0,
                         interference_rows=rows)  # fmt: skip
    rng = np.random.default_rng(seed)
    low = _random_placements(rng, 40, m, ZONE[0], [200, 200, 40])
    anywhere = _random_placements(rng, 40, m, ZONE[0], ZONE[1])
    above = np.concatenate(
        [ues[rng.integers(0, k, (40, m))], rng.uniform(10, 30, (40, m, 1))], axis=2
    )
    values = _realised(cfg, np.concatenate([low, anywhere, above]), ues, demand, draws)
    assert np.all(values.sum_rate_bps <= res.bound_bps)
    assert res.best_sum_rate_bps <= res.bound_bps
    best = _realised(cfg, res.best_placement_m[None], ues, demand, draws).sum_rate_bps[0]
    assert res.best_sum_rate_bps == best


@pytest.mark.parametrize("name", sorted(DRAW_CONFIGS))
def test_step3_with_draws_a_cell_bounds_each_points_realised_snr(name):
    """The interval bound of a cell (shadowing sigma range times z, the LoS state it can be
    in, the link's fading) is above the realised SNR of every point, per MAP's draws."""
    cfg = DRAW_CONFIGS[name]
    rng = np.random.default_rng(2)
    ues, demand = _snapshot(2, 6, spread_m=90.0)
    draws = bound_mod._as_draws(_draws(cfg, 5, 6, 2), 6, 2)
    prob = bound_mod._Problem(cfg, _u3(ues), demand, np.repeat(ZONE[None], 2, 0), 2, draws)
    lo = rng.uniform(ZONE[0], ZONE[1] - [30, 30, 30], (60, 3))
    hi = lo + rng.uniform(0, 30, (60, 3))
    grp = rng.integers(0, 2, 60)
    se_ub, allowed, _ = prob.link_bounds(lo, hi, grp)
    model = NetworkModel(cfg)
    for c in range(60):
        for pt in rng.uniform(lo[c], hi[c], (5, 3)):
            maps = np.repeat(pt[None, None], 2, axis=1)  # both MAPs there: column grp[c]
            rx_dbm, _ = model.map_links(maps, _u3(ues)[None], draws)
            snr = 10 ** (rx_dbm[0, :, grp[c]] / 10) / model._noise_map_mw
            snr = snr * draws.fading_map[0, :, grp[c]]
            se = spectral_efficiency(snr)
            assert np.all(se[allowed[:, c]] <= se_ub[allowed[:, c], c] * (1 + 1e-9))


def test_bound_with_draws_is_above_the_grid_optimum_of_one_map():
    """M = 1, K <= 4, a coarse grid over the zone: the bound is above its best point."""
    axes = [np.arange(0.0, 201.0, 20.0), np.arange(0.0, 201.0, 20.0), [10.0, 20.0, 40.0, 80.0]]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 1, 3)
    for seed, k, name in [(1, 2, "paper"), (2, 4, "random_los"), (3, 4, "constant")]:
        cfg = DRAW_CONFIGS[name].replace(**{"map_radio.capacity_ues": 2})
        ues, demand = _snapshot(seed, k, spread_m=90.0)
        draws = _draws(cfg, seed, k, 1)
        res = bound_snapshot(ues, demand, 1, cfg, draws=draws, time_budget_s=1.0)
        best = _realised(cfg, grid, ues, demand, draws).sum_rate_bps.max()
        assert best <= res.bound_bps
        assert res.bound_bps <= demand.sum() * (1 + 1e-6)


@pytest.mark.parametrize("name", ["paper", "random_los"])
def test_bound_with_draws_is_exact_at_a_point_region(name):
    """One MAP at a fixed point, K <= capacity: the relaxation is exact, and so the bound."""
    cfg = DRAW_CONFIGS[name].replace(**{"map_radio.capacity_ues": 10})
    ues, demand = _snapshot(3, 6, spread_m=20.0)
    point = np.array([[ues[0, 0], ues[0, 1], 40.0]] * 2)
    draws = _draws(cfg, 9, 6, 1)
    res = bound_snapshot(ues, demand, 1, cfg, region=point, draws=draws, gap_target=0.0)
    exact = _realised(cfg, point[None, :1], ues, demand, draws).sum_rate_bps[0]
    assert res.best_sum_rate_bps == exact
    assert exact <= res.bound_bps <= exact * (1 + 1e-5)


def test_each_map_takes_its_own_draws():
    """Two MAPs at two fixed far points: the bound is the exact value with its draws, and
    swapping the two MAPs' draws moves it to the value of the swapped draws, no elsewhere
    (side lobes of -100 dBi: no interference, the one step that is not exact here)."""
    cfg = PAPER.replace(
        **{"map_radio.sidelobe_gain_dbi": -100.0, "map_radio.shadowing_mode": "constant"}
    )
    ues = np.array([[20.0, 20.0], [25.0, 22.0], [180.0, 180.0], [178.0, 175.0]])
    demand = np.full(4, 5e9)  # above what the links carry: every dB shows
    region = np.array([[[22, 21, 12.0], [22, 21, 12.0]], [[179, 178, 12.0], [179, 178, 12.0]]])
    draws = _draws(cfg, 1, 4, 2)
    swapped = ChannelDraws(
        **{
            f.name: None if v is None else (v[..., ::-1] if v.ndim == 3 else v)
            for f in dataclasses.fields(ChannelDraws)
            for v in [getattr(draws, f.name)]
        }
    )
    place = region[:, 0][None]
    values = []
    for d in (draws, swapped):
        res = bound_snapshot(ues, demand, 2, cfg, region=region, draws=d, gap_target=0.0)
        exact = _realised(cfg, place, ues, demand, d).sum_rate_bps[0]
        assert exact <= res.bound_bps <= exact * (1 + 1e-5)
        values.append(res.bound_bps)
    assert abs(values[0] / values[1] - 1) > 1e-3  # the draws of the other MAP differ


# -- the episode -------------------------------------------------------------------------
def test_episode_slots():
    assert episode_slots(5).tolist() == [0, 1, 2, 3, 4]
    assert episode_slots(1000, 4).tolist() == [125, 375, 625, 875]
    assert episode_slots(40, 20).tolist() == list(range(1, 40, 2))
    assert episode_slots(7, 7).tolist() == list(range(7))
    assert episode_slots(10, [7, 2, 3]).tolist() == [2, 3, 7]
    assert episode_slots(10, np.array([9])).tolist() == [9]


def test_every_planner_faces_the_same_ues_demands_and_draws():
    """The premise of bound_episode: the slot's UEs, demands and draws are the seed's."""
    seen = []
    for planner in (HoverPlanner(), RandomPlanner(), CentralizedPlanner(tau_c=1)):
        slots: list[tuple] = []

        def grab(t, env, info, slots=slots):
            d, state = info["draws"], info["state"]
            fields = (d.shadow_map, d.fading_map, d.fading_mbs, d.shadow_mbs)
            slots.append((state["ue_positions_m"], info["demand_bps"], *fields))

        run = rollout(planner, MOVING, 3, 12, on_step=grab)
        seen.append((run, slots))
    (hover, ref), *others = seen
    for run, slots in others:
        assert not np.array_equal(run.map_positions_m, hover.map_positions_m)  # they moved
        for a, b in zip(ref, slots, strict=True):
            for x, y in zip(a, b, strict=True):
                assert np.array_equal(x, y)


def test_reachable_boxes_hold_every_planners_positions():
    cases = [(RandomPlanner(), 0), (RandomPlanner(), 1), (_Dash(), 1)]
    cases.append((CentralizedPlanner(tau_c=1), 0))
    for planner, seed in cases:
        run = rollout(planner, MOVING, seed, 20)
        for t in range(20):
            box = reachable_region(MOVING, run.map_positions_m[0], t)
            pos = run.map_positions_m[t + 1]
            assert np.all(box[:, 0] <= pos) and np.all(pos <= box[:, 1]), (planner, t)
    # tight: a MAP flying +x at full speed touches the box's face (inside the zone)
    run = rollout(_Dash(), MOVING, 0, 5)
    box = reachable_region(MOVING, run.map_positions_m[0], 4)
    gap = box[:, 1, 0] - run.map_positions_m[5, :, 0]
    assert np.all(gap <= 25.0 * 1e-6 + 1e-9)


class _Dash(HoverPlanner):
    """Every MAP flies +x one full step per slot (a planner that leaves the hover box)."""

    name = "dash"

    def act(self, state):
        return np.zeros(state.map_positions_m.shape[0], dtype=np.int64)  # "forward"


@pytest.mark.slow
def test_episode_bound_is_consistent():
    ep = bound_episode(MOVING, 2, 12, slots=4, time_budget_s=0.3)
    assert isinstance(ep, EpisodeBound)
    assert ep.seed == 2 and ep.steps == 12 and ep.slots.tolist() == [1, 4, 7, 10]
    for arr in (ep.bound_bps, ep.best_bps, ep.gap, ep.proven, ep.elapsed_s):
        assert arr.shape == (4,)
    assert np.all(ep.best_bps <= ep.bound_bps)
    assert ep.gap == pytest.approx(ep.bound_bps / ep.best_bps - 1.0)
    # the hover placement is an incumbent: the best found is at least hover's R(t)
    hover = rollout(HoverPlanner(), MOVING, 2, 12).sum_rate_bps[ep.slots]
    assert np.all(hover <= ep.best_bps * (1 + 1e-12))


@pytest.mark.slow
def test_episode_bound_is_above_every_planners_sum_rate():
    """U(t) >= R(t) of hover, random, centralized (tau_c = 1) and the receding horizon in
    every bounded slot: 2 seeds x 20 slots of the paper's (3, 25) moving scenario (seed 0
    with the interference rows of step 7, seed 1 without)."""
    planners = [HoverPlanner(), RandomPlanner(), CentralizedPlanner(tau_c=1), _Dash()]
    planners.append(RecedingHorizonPlanner(horizon=3, max_cpu_time_s=0.5))
    for seed in (0, 1):
        ep = bound_episode(MOVING, seed, 40, slots=20, time_budget_s=0.3,
                           interference_rows=seed == 0)  # fmt: skip
        for planner in planners:
            rate = rollout(planner, MOVING, seed, 40).sum_rate_bps[ep.slots]
            assert np.all(rate <= ep.bound_bps), (planner.name, seed, rate / ep.bound_bps)


# -- bad input with draws and episodes -----------------------------------------------------
def _with(draws: ChannelDraws, **changes) -> ChannelDraws:
    return dataclasses.replace(draws, **changes)


GOOD = draw_channel(np.random.default_rng(0), 1, 2, 1, PAPER)


@pytest.mark.parametrize(
    "draws, field",
    [
        (_with(GOOD, shadow_map=np.zeros((2, 2))), "draws.shadow_map"),
        (_with(GOOD, fading_map=np.zeros((2, 1, 1))), "draws.fading_map"),
        (_with(GOOD, fading_mbs=np.zeros(3)), "draws.fading_mbs"),
        (_with(GOOD, shadow_mbs=np.array([np.nan, 0.0])), "draws.shadow_mbs"),
        (_with(GOOD, fading_map=-np.ones((2, 1))), "draws.fading_map"),
        (_with(GOOD, los_uniform_map=np.full((2, 1), 1.5)), "draws.los_uniform_map"),
        (_with(GOOD, shadow_map=np.full((2, 1), "a")), "draws.shadow_map"),
    ],
)
def test_bad_draws_are_refused(draws, field):
    with pytest.raises(ValueError, match=field):
        bound_snapshot(UES, DEMAND, 1, draws=draws)


def test_draws_of_the_wrong_type_and_path_dependent_shadowing_are_refused():
    with pytest.raises(TypeError, match="draws"):
        bound_snapshot(UES, DEMAND, 1, draws={"fading_map": np.ones((2, 1))})
    cfg = PAPER.replace(**{"link.shadowing_correlation": "distance"})
    with pytest.raises(ValueError, match="link.shadowing_correlation"):
        bound_snapshot(UES, DEMAND, 1, cfg, draws=GOOD)
    bound_snapshot(UES, DEMAND, 1, cfg, time_budget_s=0.1)  # the mean channel: no draws
    with pytest.raises(ValueError, match="link.shadowing_correlation"):
        bound_episode(cfg, 0, 5)
    with pytest.raises(ValueError, match="link.shadowing_correlation"):
        bound_episode(ScenarioConfig.preset("realistic"), 0, 5)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(seed=-1), "seed"),
        (dict(seed=1.0), "seed"),
        (dict(steps=0), "steps"),
        (dict(steps=True), "steps"),
        (dict(slots=0), "slots"),
        (dict(slots=11), "slots"),
        (dict(slots=[3, 3]), "slots"),
        (dict(slots=[10]), "slots"),
        (dict(slots=[]), "slots"),
        (dict(slots=[1.5]), "slots"),
        (dict(slots="all"), "slots"),
        (dict(time_budget_s=0.0), "time_budget_s"),
        (dict(gap_target=-0.1), "gap_target"),
        (dict(config="paper"), "config"),
    ],
)
def test_bad_episode_arguments_are_refused(kwargs, field):
    args = {"config": MOVING, "seed": 0, "steps": 10, **kwargs}
    with pytest.raises(ValueError, match=field):
        bound_episode(args.pop("config"), args.pop("seed"), args.pop("steps"), **args)


def test_reachable_region_refuses_a_start_outside_the_zone():
    with pytest.raises(ValueError, match="start_m"):
        reachable_region(PAPER, [[0.0, 0.0, 5.0]], 0)
    with pytest.raises(ValueError, match="slot"):
        reachable_region(PAPER, [[0.0, 0.0, 50.0]], -1)


@pytest.mark.slow
def test_the_snapshot_nlp_is_within_one_percent_of_the_bound_on_100_snapshots():
    """Issue 24's measure: solve_snapshot's ``nlp`` placement reaches at least 0.99 of the
    certified bound on 100 random snapshots of the paper's (3, 25) (seeds 0-99)."""
    from mapopt.scenario import deploy_ues, draw_demands

    cfg = ScenarioConfig(n_maps=3, n_ues=25)
    shares = []
    for seed in range(100):
        rng = np.random.default_rng(seed)
        ues = deploy_ues(rng, 1, cfg).positions_m(cfg.link.ue_height_m)[0]
        demand = draw_demands(rng, (25,), cfg)
        _, nlp = solve_snapshot(ues, demand, cfg, n_maps=3, method="nlp", seed=seed)
        res = bound_snapshot(ues, demand, 3, cfg, time_budget_s=2.0)
        assert nlp.sum_rate_bps <= res.bound_bps, seed  # soundness on the way
        shares.append(nlp.sum_rate_bps / res.bound_bps)
    assert min(shares) >= 0.99, (int(np.argmin(shares)), min(shares))


def test_a_work_limit_gives_the_same_bound_on_every_call():
    """max_programmes replaces the time budget: the certificate no longer depends on how far
    the search got before a clock ran out (the harness bounds its sweeps this way)."""
    cfg = PAPER.replace(**{"mobility.model": "group_random_waypoint"})
    first, again = (bound_episode(cfg, 5, 12, slots=2, max_programmes=1) for _ in range(2))
    for name in ("slots", "bound_bps", "best_bps", "gap", "proven"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name), name)
    assert np.all(first.best_bps <= first.bound_bps)
    with pytest.raises(ValueError, match="max_programmes"):
        bound_episode(cfg, 5, 12, slots=2, max_programmes=0)
