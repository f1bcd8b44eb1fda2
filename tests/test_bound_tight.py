"""Tightening the certified bound: the assignment bound (step 0 of docs/optimality.md) and
the local search on the exact model (incumbents only)."""

from __future__ import annotations

import numpy as np
import pytest

from baselines import bound as bound_mod
from baselines import bound_snapshot
from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt.network import draw_channel

PAPER = ScenarioConfig()
CONFIGS = {
    "paper": PAPER.replace(**{"map_radio.capacity_ues": 2}),
    "shared": PAPER.replace(**{"link.bandwidth_mode": "shared", "map_radio.capacity_ues": 2}),
    "max_snr": PAPER.replace(**{"link.association_rule": "max_snr", "map_radio.capacity_ues": 3}),
    "mixed": PAPER.replace(**{"mbs.bandwidth_mode": "shared", "map_radio.capacity_ues": 2}),
    "random_los": PAPER.replace(**{"link.los_mode": "random", "map_radio.capacity_ues": 2}),
}
ZONE = np.array([PAPER.zone_low_m, PAPER.zone_high_m])


def _case(seed: int, k: int, m: int, cfg: ScenarioConfig = PAPER):
    rng = np.random.default_rng(seed)
    ues = np.concatenate([rng.uniform(20, 180, (k, 2)), np.full((k, 1), 1.5)], axis=1)
    demand = rng.integers(500, 1500, k) * 1e6
    centre = rng.uniform(ZONE[0] + 20, ZONE[1] - 20, (m, 3))
    half = rng.uniform(5, 60, (m, 3))
    boxes = np.stack([np.maximum(centre - half, ZONE[0]), np.minimum(centre + half, ZONE[1])], 1)
    draws = draw_channel(np.random.default_rng(seed + 1), 1, k, m, cfg)
    return ues, demand, boxes, bound_mod._as_draws(draws, k, m)


# -- the assignment bound (step 0) -------------------------------------------------------
@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_assignment_bound_is_above_every_placement_and_below_the_demand(name):
    """Mean channel (one shared box) and the slot's draws (a box per MAP): the bound is
    above 100 random placements and the ones right above the UEs, and below the demand
    bound where the MAPs' seats (2 x capacity) are fewer than the UEs."""
    cfg = CONFIGS[name]
    rng = np.random.default_rng(len(name))
    for seed in range(3):
        ues, demand, boxes, draws = _case(seed, 8, 2, cfg)
        zone = np.array([cfg.zone_low_m, cfg.zone_high_m])
        for region, d in ((zone[None], None), (boxes, draws)):
            wide = np.repeat(region, 2, 0) if d is not None and region.shape[0] == 1 else region
            prob = bound_mod._Problem(cfg, ues, demand, wide, 2, d)
            bound = prob.assignment_bound()
            lo, hi = np.broadcast_to(region[:, 0], (2, 3)), np.broadcast_to(region[:, 1], (2, 3))
            pts = rng.uniform(lo, hi, (100, 2, 3))
            above = np.concatenate([ues[rng.integers(0, 8, (30, 2)), :2],
                                    rng.uniform(10, 30, (30, 2, 1))], axis=2)  # fmt: skip
            pts = np.concatenate([pts, np.clip(above, lo, hi)])
            best = prob.best_of(pts)[1]  # the exact model, mean channel or the draws
            assert best <= bound, (seed, best, bound)
            assert bound < prob.demand_cap()


def test_assignment_bound_is_exact_at_a_point_with_one_map():
    """One MAP at a point over K <= capacity UEs, demands it meets: nothing is relaxed."""
    rng = np.random.default_rng(3)
    ues = np.concatenate([rng.uniform(90, 110, (5, 2)), np.full((5, 1), 1.5)], axis=1)
    demand = np.full(5, 2e8)
    point = np.array([[[100.0, 100.0, 60.0], [100.0, 100.0, 60.0]]])
    prob = bound_mod._Problem(PAPER, ues, demand, point, 1)
    exact = evaluate_snapshot(point[0, :1], ues, demand).sum_rate_bps
    assert exact == pytest.approx(demand.sum(), rel=1e-9)  # every UE served at its demand
    assert exact <= prob.assignment_bound() <= exact * (1 + 1e-5)
    # with the MAP 150 m away every UE is outside the cone: the MBS caps alone
    far = np.array([[[10.0, 10.0, 12.0], [10.0, 10.0, 12.0]]])
    prob = bound_mod._Problem(PAPER, ues, demand, far, 1)
    exact = evaluate_snapshot(far[0, :1], ues, demand).sum_rate_bps
    assert exact <= prob.assignment_bound() <= exact * (1 + 1e-5)


# -- the local search --------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_local_search_only_climbs_stays_in_its_boxes_and_is_repeatable(seed):
    ues, demand, boxes, draws = _case(seed, 6, 2)
    prob = bound_mod._Problem(PAPER, ues, demand, boxes, 2, draws)
    start = (boxes[:, 0] + boxes[:, 1]) / 2.0
    start_value = prob.best_of(start[None])[1]
    pos, value = prob.local_search(start, start_value, seed)
    assert value >= start_value
    assert np.all(pos >= boxes[:, 0]) and np.all(pos <= boxes[:, 1])
    assert prob.best_of(pos[None])[1] == value  # its value is the exact model's
    again = prob.local_search(start, start_value, seed)
    np.testing.assert_array_equal(again[0], pos)
    assert value <= prob.assignment_bound()  # below a certificate of the same boxes


def test_local_search_climbs_from_a_displaced_placement():
    """Two MAPs over two clusters, displaced 12 m and 15 m off them: the search recovers
    most of what the displacement cost. A search that never moved would fail here."""
    ues = np.array([[40, 40, 1.5], [46, 44, 1.5], [42, 50, 1.5],
                    [150, 150, 1.5], [156, 146, 1.5], [148, 158, 1.5]])  # fmt: skip
    demand = np.full(6, 1e9)
    draws = bound_mod._as_draws(draw_channel(np.random.default_rng(0), 1, 6, 2, PAPER), 6, 2)
    boxes = np.repeat(np.array([PAPER.zone_low_m, PAPER.zone_high_m])[None], 2, 0)
    prob = bound_mod._Problem(PAPER, ues, demand, boxes, 2, draws)
    start = np.array([[55.0, 40.0, 12.0], [150.0, 135.0, 12.0]])
    start_value = prob.best_of(start[None])[1]
    _, value = prob.local_search(start, start_value, 0)
    assert value > start_value * 1.05, (start_value, value)


def test_the_search_lowers_the_proven_gap(monkeypatch):
    """Three MAPs in boxes of their own over ten UEs, one programme: with the search the
    best placement is better and the gap is proven; without it, it is not."""
    ues, demand, boxes, draws = _case(3, 10, 3)
    with_search = bound_snapshot(ues, demand, 3, PAPER, region=boxes, draws=draws,
                                 max_programmes=1)  # fmt: skip
    monkeypatch.setattr(bound_mod, "SEARCH_ROUNDS", 0)
    without = bound_snapshot(ues, demand, 3, PAPER, region=boxes, draws=draws, max_programmes=1)
    assert with_search.best_sum_rate_bps > without.best_sum_rate_bps * 1.05
    assert with_search.gap < without.gap and without.gap > 0.05 and with_search.proven
    assert with_search.best_sum_rate_bps <= with_search.bound_bps


def test_a_first_partition_past_the_size_limit_is_not_solved(monkeypatch):
    """MAX_FIRST_PROGRAMME_LINKS is a size, not a clock: past it no programme runs under the
    work limit (a 1.93e6-link one at (20, 1000) ran over 40 minutes inside HiGHS), the
    certificate is step 0's, and below it the same call solves its programme."""
    ues, demand, boxes, draws = _case(3, 8, 2)
    calls = []
    real = bound_mod._Problem.solve

    def counted(self, *args):
        calls.append(1)
        return real(self, *args)

    monkeypatch.setattr(bound_mod._Problem, "solve", counted)
    kw = dict(region=boxes, max_programmes=2, gap_target=1e-9)
    solved = bound_snapshot(ues, demand, 2, PAPER, **kw)
    assert len(calls) >= 1 and solved.iterations >= 1
    calls.clear()
    monkeypatch.setattr(bound_mod, "MAX_FIRST_PROGRAMME_LINKS", 1)
    skipped = bound_snapshot(ues, demand, 2, PAPER, **kw)
    assert calls == []  # no programme at all
    prob = bound_mod._Problem(PAPER, ues, demand, boxes, 2, None)
    step0 = min(prob.demand_cap(), prob.assignment_bound())
    assert skipped.bound_bps == pytest.approx(max(step0, skipped.best_sum_rate_bps), rel=1e-12)
    assert skipped.bound_bps >= solved.bound_bps * (1 - 1e-9)  # a programme only lowers it
