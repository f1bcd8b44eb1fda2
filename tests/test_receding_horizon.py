"""Receding-horizon planner: constraints on every slot, fallbacks, warm starts, inputs."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from baselines.receding_horizon import (
    STEP_SAFETY,
    RecedingHorizonPlanner,
    RecedingHorizonSettings,
    StepProjector,
    _lloyd,
    safe_displacement,
)
from baselines.surrogate import SurrogateSettings
from mapopt import ScenarioConfig
from mapopt.kinematics import apply_moves, in_zone
from mapopt.planning import PlannerState, rollout

MOVING = {"mobility.model": "group_random_waypoint", "mobility.ue_speed_mps": 0.8}
#: For the tests of the solver's path (counts, statuses, equal runs): a deadline hit on a loaded
#: machine would change it; tests/test_realtime.py tests the deadline.
NO_DEADLINE = {"deadline_s": math.inf}


def _pairwise(pos: np.ndarray) -> np.ndarray:
    i, j = np.triu_indices(pos.shape[0], 1)
    return np.linalg.norm(pos[i] - pos[j], axis=1)


def _check_separation(positions: np.ndarray, sep: float, tol: float = 1e-6) -> None:
    """Each slot: pairs at least ``sep`` apart, or (starting closer) never closer than before."""
    for t in range(1, positions.shape[0]):
        before, after = _pairwise(positions[t - 1]), _pairwise(positions[t])
        ok = (after >= sep - tol) | (after >= before - tol)
        assert ok.all(), (t, before, after)
        # once apart, they stay apart
        assert np.all(after[before >= sep - tol] >= sep - tol), (t, before, after)


@pytest.mark.parametrize("speed", [0.8, 20.0])
def test_rollout_meets_c4_c5_and_separation(speed):
    """UEs slow, and UEs four times faster than a MAP can fly (20 m/s vs 5 m/slot)."""
    cfg = ScenarioConfig().replace(**{**MOVING, "mobility.ue_speed_mps": speed})
    planner = RecedingHorizonPlanner(horizon=3, separation_m=30.0, **NO_DEADLINE)
    run = rollout(planner, cfg, seed=3, steps=12)
    assert run.violations.sum() == 0
    assert in_zone(run.map_positions_m, cfg).all()
    steps = np.linalg.norm(np.diff(run.map_positions_m, axis=0), axis=-1)
    assert steps.max() <= cfg.step_m * (1.0 + 1e-9)
    _check_separation(run.map_positions_m, 30.0)
    assert planner.stats["failures"] == 0
    assert len(planner.stats["status"]) == 12  # one solve per slot
    assert planner._projector.solves >= 12  # every flown move went through OSQP
    assert run.mean_sum_rate_bps > 0


def test_separation_recovers_from_a_close_start():
    """Two MAPs deployed on one point: they part and then keep the separation."""
    cfg = ScenarioConfig(n_maps=2, n_ues=10)
    planner = RecedingHorizonPlanner(horizon=2, separation_m=20.0)
    state = _state(cfg, np.array([[100.0, 100.0, 30.0], [100.0, 100.0, 30.0]]))
    planner.reset(state, np.random.default_rng(0))
    pos = [state.map_positions_m]
    for t in range(6):
        move = planner.act(_state(cfg, pos[-1], t=t))
        new, modified = apply_moves(pos[-1][None], move[None], cfg)
        assert not modified.any()
        pos.append(new[0])
    positions = np.stack(pos)
    _check_separation(positions, 20.0)
    assert _pairwise(positions[-1])[0] >= 20.0 - 1e-6


@pytest.mark.parametrize(
    "kwargs, allowed",
    [
        # the literal reading: mean-channel surrogate, next-slot scoring of 3 candidates
        (
            {
                "fading_aware": False,
                "score_steps": 1,
                "continuation_slots": 0,
                "target_candidate": False,
            },
            {"plan", "previous", "hover"},
        ),
        ({"score_draws": 4}, {"plan", "previous", "target", "hover"}),
    ],
)
def test_scoring_variants_keep_the_constraints(kwargs, allowed):
    cfg = ScenarioConfig().replace(**MOVING)
    planner = RecedingHorizonPlanner(horizon=2, n_random_starts=0, **kwargs)
    run = rollout(planner, cfg, seed=4, steps=4)
    assert run.violations.sum() == 0
    assert set(planner.stats["choice"]) <= allowed


def test_replan_every_flies_the_plan_in_between():
    cfg = ScenarioConfig().replace(**MOVING)
    planner = RecedingHorizonPlanner(horizon=3, replan_every=2)
    run = rollout(planner, cfg, seed=1, steps=6)
    assert run.violations.sum() == 0
    assert planner.stats["slot"] == [0, 2, 4]


def test_forced_failure_falls_back_and_is_counted():
    """max_iter=0: IPOPT stops at once, every solve fails, the run goes on (hover/previous)."""
    cfg = ScenarioConfig().replace(**MOVING)
    planner = RecedingHorizonPlanner(horizon=2, max_iter=0, n_random_starts=0, **NO_DEADLINE)
    run = rollout(planner, cfg, seed=0, steps=4)
    assert run.violations.sum() == 0
    assert planner.stats["failures"] == 4
    assert all(s.startswith("fallback:") for s in planner.stats["status"])
    assert set(planner.stats["choice"]) <= {"previous", "target", "hover"}


def test_solver_exception_falls_back(monkeypatch):
    """Any exception out of Opti.solve is caught: fall back, count, continue."""
    cfg = ScenarioConfig().replace(**MOVING)
    planner = RecedingHorizonPlanner(horizon=2, n_random_starts=0, **NO_DEADLINE)
    calls = {"n": 0}
    real_solve = ca.Opti.solve

    def flaky(self):
        calls["n"] += 1
        if calls["n"] > 3:  # reset's warm-up and slot 0's two starts succeed, then none
            raise RuntimeError("forced failure")
        return real_solve(self)

    monkeypatch.setattr(ca.Opti, "solve", flaky)
    run = rollout(planner, cfg, seed=2, steps=5)
    assert run.violations.sum() == 0
    assert planner.stats["failures"] == 4
    assert not planner.stats["status"][0].startswith("fallback")  # slot 0 solved
    assert set(planner.stats["choice"][1:]) <= {"previous", "target", "hover"}


def test_warm_start_reuses_the_built_problem():
    cfg = ScenarioConfig().replace(**MOVING)
    planner = RecedingHorizonPlanner(horizon=2, n_random_starts=0, **NO_DEADLINE)
    rollout(planner, cfg, seed=0, steps=4)
    assert planner.n_builds == 1
    nlp = planner._nlp
    rollout(planner, cfg, seed=1, steps=3)  # a new episode of the same shapes: no rebuild
    assert planner.n_builds == 1 and planner._nlp is nlp
    assert planner.stats["builds"] == 1
    # later slots are warm: a single solve each, started from the shifted plan
    assert all(
        s in ("Solve_Succeeded", "Solved_To_Acceptable_Level") for s in planner.stats["status"]
    )
    cold = RecedingHorizonPlanner(horizon=2, warm_start=False)
    rollout(cold, cfg, seed=0, steps=3)
    assert cold.n_builds == 1 + 3  # reset, then one rebuild per slot
    other = cfg.replace(n_maps=2)
    rollout(planner, other, seed=0, steps=1)  # a new shape builds once more
    assert planner.n_builds == 2


def test_step_projector_is_dpp_and_feasible():
    cfg = ScenarioConfig()
    proj = StepProjector(cfg, 3)
    assert proj.problem.is_dpp()
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
    for _ in range(20):
        p0 = rng.uniform(lo, hi, (3, 3))
        p0[0] = [0.0, 200.0, 10.0]  # a corner, so the box binds
        target = rng.normal(0, 8, (3, 3))
        d = proj.solve_qp(p0, target)
        new, modified = apply_moves(p0[None], d[None], cfg)
        assert not modified.any()
        assert np.all(np.linalg.norm(d, axis=1) <= cfg.step_m)
    # deep inside the box the projection is the radial one
    p0 = np.full((3, 3), 60.0)
    target = np.array([[8.0, 0.0, 0.0], [0.0, -3.0, 4.0], [1.0, 1.0, 1.0]])
    d = proj.solve_qp(p0, target)
    expect = target * np.minimum(1.0, 5.0 / np.linalg.norm(target, axis=1))[:, None]
    np.testing.assert_allclose(d, expect, atol=1e-6)
    assert proj.solves > 0


def test_safe_displacement_passes_apply_moves_unchanged():
    cfg = ScenarioConfig()
    p0 = np.array([[200.0 - 1e-12, 0.1, 120.0], [50.0, 50.0, 50.0]])
    d = np.array([[3.0, -4.0, 0.0], [5.0 * (1 + 1e-7), 0.0, 0.0]])
    out = safe_displacement(p0, d, cfg)
    _, modified = apply_moves(p0[None], out[None], cfg)
    assert not modified.any()
    assert np.linalg.norm(out[1]) == pytest.approx(5.0 * STEP_SAFETY)


def _state(cfg: ScenarioConfig, maps: np.ndarray, t: int = 0) -> PlannerState:
    rng = np.random.default_rng(7)
    ues = np.concatenate([rng.uniform(60, 140, (cfg.n_ues, 2)), np.full((cfg.n_ues, 1), 1.5)], 1)
    return PlannerState(
        t=t,
        map_positions_m=np.asarray(maps, float),
        ue_positions_m=ues,
        ue_mask=np.ones(cfg.n_ues, bool),
        observation={},
        config=cfg,
    )


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"horizon": True}, "horizon"),
        ({"replan_every": 0}, "replan_every"),
        ({"separation_m": -1.0}, "separation_m"),
        ({"separation_m": float("nan")}, "separation_m"),
        ({"max_cpu_time_s": 0.0}, "max_cpu_time_s"),
        ({"n_random_starts": -1}, "n_random_starts"),
        ({"hessian": "bfgs"}, "hessian"),
        ({"score_steps": 0}, "score_steps"),
        ({"continuation_slots": -1}, "continuation_slots"),
        ({"discount": 0.0}, "discount"),
        ({"discount": 1.5}, "discount"),
        ({"score_draws": -1}, "score_draws"),
        ({"fading_aware": 1}, "fading_aware"),
        ({"target_candidate": "yes"}, "target_candidate"),
        ({"osqp_projection": None}, "osqp_projection"),
        ({"max_ue_groups": 0}, "max_ue_groups"),
        ({"max_ue_groups": 2.5}, "max_ue_groups"),
        ({"horizon": 2, "score_steps": 3}, "score_steps"),
        ({"horizon": "5"}, "horizon"),
        ({"separation_m": "10"}, "separation_m"),
        ({"max_cpu_time_s": True}, "max_cpu_time_s"),
        ({"ipopt_options": [("ipopt.tol", 1e-3)]}, "ipopt_options"),
        ({"surrogate": (2.0, 1.5, 0.05)}, "surrogate"),
        ({"settings": SurrogateSettings()}, "field surrogate"),
        ({"horizon_slots": 5}, "horizon_slots.*not a setting"),
    ],
)
def test_bad_parameters_raise(kwargs, field):
    with pytest.raises(ValueError, match=field):
        RecedingHorizonPlanner(**kwargs)


def test_nan_positions_raise():
    cfg = ScenarioConfig(n_ues=5)
    planner = RecedingHorizonPlanner(horizon=1)
    good = _state(cfg, np.array([[50.0, 50.0, 30.0]] * 3) + np.arange(3)[:, None] * 20)
    planner.reset(good, np.random.default_rng(0))
    bad_maps = good.map_positions_m.copy()
    bad_maps[1, 2] = np.nan
    with pytest.raises(ValueError, match="map_positions_m"):
        planner.act(_state(cfg, bad_maps))
    bad = _state(cfg, good.map_positions_m)
    bad.ue_positions_m[0, 0] = np.nan
    with pytest.raises(ValueError, match="ue_positions_m"):
        planner.act(bad)
    with pytest.raises(ValueError, match="map_positions_m"):
        planner.reset(_state(cfg, bad_maps), np.random.default_rng(0))


def test_ipopt_options_silent_and_sized():
    planner = RecedingHorizonPlanner()
    opts = planner.ipopt_options(3)
    assert opts["ipopt.print_level"] == 0 and opts["print_time"] == 0 and opts["ipopt.sb"] == "yes"
    assert opts["ipopt.max_cpu_time"] == planner.settings.max_cpu_time_s
    assert "ipopt.hessian_approximation" not in opts  # exact Hessian for small M
    assert planner.ipopt_options(6)["ipopt.hessian_approximation"] == "limited-memory"
    assert "ipopt.limited_memory_update_type" not in planner.ipopt_options(6)  # BFGS
    assert planner.ipopt_options(20)["ipopt.limited_memory_update_type"] == "sr1"
    assert "ipopt.warm_start_init_point" not in RecedingHorizonPlanner(
        warm_start=False
    ).ipopt_options(3)


def test_settings_normalise_numpy_scalars_and_keywords_override_them():
    planner = RecedingHorizonPlanner(
        horizon=np.int64(3), separation_m=np.float32(20.0), max_cpu_time_s=np.int32(1)
    )
    s = planner.settings
    assert (s.horizon, s.separation_m, s.max_cpu_time_s) == (3, 20.0, 1)
    assert type(s.horizon) is int and type(s.separation_m) is float
    assert planner.ipopt_options(3)["ipopt.max_cpu_time"] == 1.0
    base = RecedingHorizonSettings(horizon=4, score_draws=2)
    assert RecedingHorizonPlanner(base).settings == base
    both = RecedingHorizonPlanner(base, horizon=2).settings
    assert (both.horizon, both.score_draws, both.scored_steps) == (2, 2, 2)
    assert RecedingHorizonSettings(horizon=4, score_steps=1).scored_steps == 1


def test_policy_strings_reach_the_settings_by_name():
    import inspect

    from evaluation.policies import PolicyError, parse_policy

    params = inspect.signature(RecedingHorizonPlanner).parameters
    assert list(params)[:3] == ["settings", "horizon", "replan_every"]
    assert set(params) == {"settings"} | set(RecedingHorizonSettings.__dataclass_fields__)
    planner = parse_policy("receding-horizon:horizon=2,replan_every=3,score_draws=1").make()
    assert (planner.settings.horizon, planner.settings.replan_every) == (2, 3)
    with pytest.raises(PolicyError, match="horizon_slots"):
        parse_policy("receding-horizon:horizon_slots=2").make()


def test_paper_scale_is_not_grouped():
    """K = 25 <= max_ue_groups: the NLP has one column per UE, exactly as without grouping."""
    cfg = ScenarioConfig().replace(**MOVING)
    default = RecedingHorizonPlanner(horizon=2, **NO_DEADLINE)
    run = rollout(default, cfg, seed=0, steps=3)
    assert default._nlp.k == cfg.n_ues and not default._nlp.grouped
    plain = RecedingHorizonPlanner(horizon=2, max_ue_groups=None, **NO_DEADLINE)
    again = rollout(plain, cfg, seed=0, steps=3)
    np.testing.assert_array_equal(run.map_positions_m, again.map_positions_m)


def test_many_ues_are_grouped_in_the_nlp_and_scored_in_full():
    cfg = ScenarioConfig(n_maps=4, n_ues=60).replace(**MOVING)
    planner = RecedingHorizonPlanner(horizon=2, max_ue_groups=8)
    run = rollout(planner, cfg, seed=1, steps=4)
    nlp = planner._nlp
    assert nlp.k == 8 and nlp.grouped and planner.n_builds == 1
    assert run.violations.sum() == 0 and planner.stats["failures"] == 0
    assert not any(s.startswith("fallback") for s in planner.stats["status"])
    # a new K above the group count reuses the NLP built for 8 groups
    rollout(planner, cfg.replace(n_ues=70), seed=2, steps=2)
    assert planner.n_builds == 1 and planner._nlp is nlp
    # the groups: every active UE in one, tracks the members' mean prediction
    state = _state(
        cfg,
        np.array(
            [[40.0, 40.0, 30.0], [160.0, 40.0, 30.0], [40.0, 160.0, 30.0], [160.0, 160.0, 30.0]]
        ),
    )
    state.ue_mask[:10] = False
    planner.reset(state, np.random.default_rng(0))
    pred = planner._predict(state)
    mask = state.ue_mask
    demand = np.where(mask, cfg.traffic.demand_mean_bps, 0.0)
    g_pred, size, g_demand = planner._grouped(pred, mask, demand)
    assert g_pred.shape == (2, 8, 3) and size.sum() == mask.sum()
    assert np.all(g_demand[size > 0] == cfg.traffic.demand_mean_bps)
    mean_xy = (g_pred[0, :, :2] * size[:, None]).sum(0) / size.sum()
    np.testing.assert_allclose(mean_xy, pred[0, mask, :2].mean(0))


def test_lloyd_is_deterministic_and_fills_every_group():
    xy = np.random.default_rng(0).uniform(0, 200, (50, 2))
    a = _lloyd(xy, 6, None, iterations=10)
    np.testing.assert_array_equal(a, _lloyd(xy, 6, None, iterations=10))
    label = np.argmin(((xy[:, None] - a[None]) ** 2).sum(-1), axis=1)
    assert len(set(label)) == 6
    few = _lloyd(xy[:3], 5, None, iterations=3)  # more groups than points: no NaN
    assert np.isfinite(few).all()
    # no active point: the last centroids are kept as they were
    np.testing.assert_array_equal(_lloyd(xy[:0], 4, a[:4], iterations=3), a[:4])


def _scores_slot_by_slot(planner, plans, ue_pred, mask, goal):
    """The candidates' exact scores with every continuation slot evaluated on its own."""
    from baselines.receding_horizon import _line

    s, cfg = planner.settings, planner._config
    h, big_l, gamma = s.scored_steps, s.continuation_slots, s.discount
    demand = np.full((1, ue_pred.shape[1]), cfg.traffic.demand_mean_bps)

    def rate(maps, ues):
        return planner._model.evaluate(maps[None], ues[None], demand, mask[None]).sum_rate_bps[0]

    out = []
    for plan in plans:
        value = sum(gamma**t * rate(plan[t], ue_pred[t]) for t in range(h))
        w = gamma ** np.arange(h, h + big_l)
        hover = rate(plan[h - 1], ue_pred[h - 1]) * w.sum()
        line = _line(plan[h - 1], goal, cfg.step_m, big_l)
        fly = sum(w[t] * rate(line[t], ue_pred[h - 1]) for t in range(big_l))
        out.append(value + max(hover, fly))
    return np.array(out)


@pytest.mark.parametrize("spread_m", [0.0, 3.0, 80.0])
def test_scores_of_arrived_flights_equal_slot_by_slot_scores(spread_m):
    """The straight flight is scored up to the slot where every MAP has arrived and that
    slot's rate stands for the rest: equal to evaluating each slot (goals 0, 3 and 80 m
    away: arrival at once, after a slot, late in the continuation)."""
    cfg = ScenarioConfig(n_maps=3, n_ues=25).replace(**MOVING)
    planner = RecedingHorizonPlanner(horizon=3)
    p0 = np.array([[40.0, 40.0, 30.0], [160.0, 40.0, 40.0], [100.0, 160.0, 50.0]])
    state = _state(cfg, p0)
    planner.reset(state, np.random.default_rng(0))
    ue_pred = planner._predict(state)
    goal = p0 + np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.6, 0.8, 0.0]]) * spread_m
    rng = np.random.default_rng(3)
    plans = [np.repeat(p0[None], 3, axis=0)]
    plans += [np.clip(p0 + rng.normal(0, 4, (3, 3, 3)), 15, 110) for _ in range(3)]
    got = planner._exact_scores(plans, ue_pred, state.ue_mask, goal)
    want = _scores_slot_by_slot(planner, plans, ue_pred, state.ue_mask, goal)
    np.testing.assert_allclose(got, want, rtol=1e-12)
