"""The certified snapshot bound: soundness, each relaxation step alone, tightness, inputs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from baselines import BoundResult, bound_snapshot, solve_snapshot
from baselines import bound as bound_mod
from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt.network import spectral_efficiency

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
    cfg = ScenarioConfig.preset("realistic")
    with pytest.raises(ValueError, match="air_to_ground_model"):
        bound_snapshot(UES, DEMAND, 1, cfg)
