"""The offline planner (issue 24): the foresight hook of ``rollout`` and the clairvoyant
receding horizon, with the sandwich causal <= offline <= U(t) measured on a moving scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest

import mapopt.planning as planning
from baselines.bound import bound_episode
from baselines.receding_horizon import (
    CLAIRVOYANT_DEFAULTS,
    ClairvoyantPlanner,
    RecedingHorizonPlanner,
)
from evaluation.policies import parse_policy
from mapopt import ScenarioConfig
from mapopt.env import VectorEnv
from mapopt.planning import EpisodeFuture, episode_future, planner_state, rollout

MOVING = {"mobility.model": "group_random_waypoint", "mobility.ue_speed_mps": 0.8}
#: UEs that also join and leave (the masks of the future change along the episode)
CHURN = {**MOVING, "mobility.join_probability": 0.1, "mobility.leave_probability": 0.1}
CHURN["mobility.max_ues"] = 30


class _Seer:
    """Random moves, and a record of what the hook and the loop hand it, in order."""

    name = "seer"

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.future: EpisodeFuture | None = None
        self.seen: list[tuple[np.ndarray, np.ndarray]] = []

    def foresee(self, future: EpisodeFuture) -> None:
        self.calls.append("foresee")
        self.future = future

    def reset(self, initial_state, rng) -> None:
        self.calls.append("reset")
        self.rng = rng
        self.seen.append((initial_state.ue_positions_m.copy(), initial_state.ue_mask.copy()))

    def act(self, state) -> np.ndarray:
        self.calls.append("act")
        self.seen.append((state.ue_positions_m.copy(), state.ue_mask.copy()))
        return self.rng.integers(0, 7, state.map_positions_m.shape[0])


def test_rollout_hands_the_future_before_reset_and_it_is_the_episode_s():
    cfg = ScenarioConfig(n_ues=20).replace(**CHURN)
    steps = 15
    demands = []
    seer = _Seer()
    run = rollout(seer, cfg, seed=4, steps=steps, on_step=lambda t, env, info: demands.append(
        info["demand_bps"][0].copy()))  # fmt: skip
    assert seer.calls[:2] == ["foresee", "reset"] and seer.calls.count("foresee") == 1
    future = seer.future
    assert future.seed == 4 and future.steps == steps
    k = cfg.ue_capacity
    assert future.ue_positions_m.shape == (steps + 1, k, 3)
    assert future.ue_mask.shape == (steps + 1, k) and future.demand_bps.shape == (steps, k)
    # the MAPs moved at random, yet the UE side is the hovering replay's, slot for slot
    assert np.ptp(run.map_positions_m, axis=0).max() > 0
    np.testing.assert_array_equal(future.ue_positions_m[:, :, :2].astype(np.float32), run.ue_xy_m)
    np.testing.assert_array_equal(future.ue_mask, run.ue_mask)
    assert future.ue_mask.any(axis=0).sum() > future.ue_mask[0].sum()  # some joined
    np.testing.assert_array_equal(future.demand_bps, np.stack(demands))
    assert len(seer.seen) == steps + 1  # reset, then each act: act t sees row t
    np.testing.assert_array_equal(seer.seen[0][0], future.ue_positions_m[0])
    for t, (ues, mask) in enumerate(seer.seen[1:]):
        np.testing.assert_array_equal(ues, future.ue_positions_m[t])
        np.testing.assert_array_equal(mask, future.ue_mask[t])


def test_a_causal_planner_never_gets_a_future(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("episode_future built for a planner without foresee")

    monkeypatch.setattr(planning, "episode_future", refuse)
    seer = _Seer()
    seer.foresee = None  # an attribute that is not callable is no hook
    run = rollout(seer, ScenarioConfig(), seed=0, steps=2)
    assert seer.calls[0] == "reset" and run.sum_rate_bps.shape == (2,)


def test_episode_future_refuses_bad_arguments():
    with pytest.raises(ValueError, match="steps"):
        episode_future(ScenarioConfig(), seed=0, steps=0)
    with pytest.raises(ValueError, match="seed"):
        episode_future(ScenarioConfig(), seed=-1, steps=3)
    with pytest.raises(ValueError, match="episode_future.*memory"):
        episode_future(ScenarioConfig(), seed=0, steps=10**15)


def test_clairvoyant_refuses_to_plan_without_the_future():
    cfg = ScenarioConfig().replace(**MOVING)
    planner = ClairvoyantPlanner(horizon=1, n_random_starts=0)
    env_state = _state(cfg, seed=0)
    with pytest.raises(ValueError, match="act needs the episode's future"):
        planner.act(env_state)
    with pytest.raises(ValueError, match="reset needs the episode's future"):
        planner.reset(env_state, np.random.default_rng(0))
    with pytest.raises(TypeError, match="future"):
        planner.foresee(env_state.ue_positions_m)  # not an EpisodeFuture
    planner.foresee(episode_future(cfg, seed=1, steps=3))  # another seed's future
    with pytest.raises(ValueError, match="foreseen episode.*seed=1"):
        planner.reset(env_state, np.random.default_rng(0))


def _state(cfg: ScenarioConfig, seed: int):
    env = VectorEnv(cfg, num_envs=1, auto_reset=False)
    return planner_state(env, 0, env.reset(seed=seed))


def test_clairvoyant_defaults_options_and_registry():
    planner = ClairvoyantPlanner()
    assert planner.name == "clairvoyant"
    assert planner.settings.horizon == CLAIRVOYANT_DEFAULTS["horizon"] != 5
    assert planner.deadline_s == math.inf  # offline: no wall-clock budget
    assert ClairvoyantPlanner(horizon=3).settings.horizon == 3
    # its defaults are not the caller's choice: at scale the size rule still shortens them
    assert planner.settings_for(20, 1000).horizon == 3
    assert ClairvoyantPlanner(horizon=7).settings_for(20, 1000).horizon == 7
    made = parse_policy("clairvoyant:horizon=4").make()
    assert isinstance(made, ClairvoyantPlanner) and made.settings.horizon == 4
    assert not hasattr(RecedingHorizonPlanner(), "foresee")  # the causal one stays causal


@pytest.mark.slow
def test_clairvoyant_is_level_with_or_above_causal_and_below_the_bound():
    """M=3, K=25 moving UEs, 30 slots, 3 seeds: the offline planner's mean sum-rate is at
    least the causal receding horizon's less 0.5 % (paired over the seeds; foresight is no
    theorem for a local optimiser: a seed may go either way), and neither exceeds U(t) on
    any bounded slot."""
    cfg = ScenarioConfig().replace(**MOVING)
    steps, seeds = 30, (0, 1, 2)
    causal, offline = [], []
    for seed in seeds:
        rh = rollout(RecedingHorizonPlanner(deadline_s=math.inf), cfg, seed, steps)
        cv = rollout(ClairvoyantPlanner(), cfg, seed, steps)
        assert cv.violations.sum() == 0 and cv.failures == 0
        bound = bound_episode(cfg, seed, steps, slots=3, max_programmes=2)
        for run in (rh, cv):
            assert np.all(run.sum_rate_bps[bound.slots] <= bound.bound_bps * (1 + 1e-9))
        causal.append(rh.mean_sum_rate_bps)
        offline.append(cv.mean_sum_rate_bps)
    assert np.mean(offline) >= np.mean(causal) * (1 - 5e-3), (offline, causal)


# -- the channel draws of the future (true_draws) ------------------------------------------
def _draw_arrays(draws) -> dict[str, np.ndarray]:
    return {
        f: getattr(draws, f) for f in draws.__dataclass_fields__ if getattr(draws, f) is not None
    }


def test_the_future_s_draws_are_those_every_planner_sees_slot_for_slot():
    cfg = ScenarioConfig(n_ues=20).replace(**CHURN)  # UEs join: the draws cover every slot
    steps = 12
    seen = []
    rollout(_Seer(), cfg, seed=5, steps=steps, on_step=lambda t, env, info: seen.append(
        _draw_arrays(info["draws"])))  # fmt: skip
    future = episode_future(cfg, seed=5, steps=steps)
    kept = _draw_arrays(future.draws)
    # the default channel draws shadowing and Rayleigh fading of both tiers
    assert set(kept) == {"shadow_map", "shadow_mbs", "fading_map", "fading_mbs"}
    k, m = cfg.ue_capacity, cfg.n_maps
    assert kept["fading_map"].shape == (steps, k, m) and kept["fading_mbs"].shape == (steps, k)
    for t, slot in enumerate(seen):  # row t: the draws of the slot after the move made at t
        assert set(slot) == set(kept)
        for name, value in slot.items():
            np.testing.assert_array_equal(kept[name][t], value[0], err_msg=f"{name}, slot {t}")
    # the memory estimate counts exactly these arrays, and nothing where none are kept
    cfg_dist = cfg.replace(**{"link.shadowing_correlation": "distance"})
    extra = planning.episode_future_bytes(cfg, steps) - planning.episode_future_bytes(
        cfg_dist, steps
    )
    assert extra == sum(v.nbytes for v in kept.values()) == steps * planning.channel_draw_bytes(cfg)


@pytest.mark.parametrize("correlation", ["distance", "field"])
def test_no_draws_where_they_depend_on_the_paths_flown(correlation):
    cfg = ScenarioConfig().replace(**{**MOVING, "link.shadowing_correlation": correlation})
    future = episode_future(cfg, seed=0, steps=2)
    assert future.draws is None and future.demand_bps.shape == (2, cfg.ue_capacity)
    planner = ClairvoyantPlanner(horizon=1, n_random_starts=0)
    planner.foresee(future)
    assert planner.true_draws and not planner.scores_on_true_draws  # mean channel there
    independent = ClairvoyantPlanner(horizon=1, n_random_starts=0)
    independent.foresee(episode_future(ScenarioConfig().replace(**MOVING), seed=0, steps=2))
    assert independent.scores_on_true_draws
    assert not RecedingHorizonPlanner().scores_on_true_draws


def test_the_future_keeps_no_los_map_in_geometry_mode():
    cfg = ScenarioConfig.preset("city")
    assert cfg.link.los_mode == "geometry"
    future = episode_future(cfg, seed=0, steps=2)
    assert future.draws is not None and future.draws.los_map is None  # the hovering MAPs' LoS
    assert future.draws.fading_map.shape == (2, cfg.ue_capacity, cfg.n_maps)


def _scored(planner: ClairvoyantPlanner) -> list[np.ndarray]:
    """Wrap the planner's exact scores to keep each slot's candidate scores."""
    scores, exact = [], planner._exact_scores

    def keep(*args, **kwargs):
        out = exact(*args, **kwargs)
        scores.append(out)
        return out

    planner._exact_scores = keep
    return scores


def test_true_draws_score_a_move_on_the_draws_of_the_slot_it_arrives_in():
    """Horizon 1, no continuation, the screened move flown as scored: with the true draws
    the best candidate's score is the slot's realised sum-rate, bit for bit (one slot off,
    or the mean channel, and it is not)."""
    cfg = ScenarioConfig().replace(**MOVING)
    steps, options = 6, dict(horizon=1, continuation_slots=0, n_random_starts=0)
    for true_draws in (True, False):
        planner = ClairvoyantPlanner(**options, osqp_projection=False, true_draws=true_draws)
        scores = _scored(planner)
        run = rollout(planner, cfg, seed=3, steps=steps)
        assert run.violations.sum() == 0 and len(scores) == steps
        best = np.array([s.max() for s in scores])
        if true_draws:
            np.testing.assert_allclose(best, run.sum_rate_bps, rtol=1e-12)
        else:  # the mean channel's rate is no slot's realised one
            assert np.all(np.abs(best / run.sum_rate_bps - 1) > 1e-3)


def test_true_draws_option_through_policy_strings():
    assert parse_policy("clairvoyant").make().true_draws is True
    made = parse_policy("clairvoyant:true_draws=false,horizon=4").make()
    assert isinstance(made, ClairvoyantPlanner) and made.true_draws is False
    assert made.settings.horizon == 4
    with pytest.raises(ValueError, match="true_draws"):
        parse_policy("clairvoyant:true_draws=2").make()
    with pytest.raises(ValueError, match="true_draws"):
        parse_policy("receding-horizon:true_draws=false").make()  # the causal one has none
