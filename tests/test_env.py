"""The batched environment core, :class:`mapopt.env.core.VectorEnv`."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from mapopt import ScenarioConfig
from mapopt.env.core import VectorEnv, gompertz_delta
from mapopt.kinematics import HOVER, N_ACTIONS

MOVING = {"mobility.model": "group_random_waypoint"}
# K(t) varies: UEs join and leave, with room for 40
CHURN = {**MOVING, "mobility.join_probability": 0.2, "mobility.leave_probability": 0.1}
CHURN_ROOM = {**CHURN, "mobility.max_ues": 40}


def _cfg(**changes) -> ScenarioConfig:
    return ScenarioConfig().replace(**changes)


def _rollout(env: VectorEnv, seed: int, actions: np.ndarray):
    """Reset with ``seed``, play ``actions`` (T, B, M[, 3]) and record everything numeric."""
    rec = {"obs0": env.reset(seed=seed), "obs": [], "rew": [], "trunc": [], "info": []}
    for a in actions:
        obs, rew, term, trunc, info = env.step(a)
        assert not term.any()
        rec["obs"].append(obs)
        rec["rew"].append(rew)
        rec["trunc"].append(trunc)
        rec["info"].append(
            {
                k: info[k]
                for k in (
                    "sum_rate_bps",
                    "load",
                    "demand_bps",
                    "served_bps",
                    "serving",
                    "delta",
                    "target_distance_m",
                    "assigned_target",
                    "n_active_ues",
                )
            }
            | {"ue_positions_m": info["state"]["ue_positions_m"]}
            | {"targets_m": info["state"]["targets_m"]}
        )
    return rec


def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    else:
        np.testing.assert_array_equal(a, b)


def _random_moves(seed: int, steps: int, b: int, m: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, N_ACTIONS, (steps, b, m))


# -- determinism and the independence of the random streams ------------------------------
@pytest.mark.parametrize("changes", [{}, MOVING], ids=["static", "moving"])
def test_same_seed_same_trajectory_over_300_slots(changes):
    cfg = _cfg(**changes)
    moves = _random_moves(1, 300, 2, cfg.n_maps)
    first = _rollout(VectorEnv(cfg, 2), 123, moves)
    second = _rollout(VectorEnv(cfg, 2), 123, moves)
    _assert_same(first, second)
    assert first["trunc"][-1].all() and not np.any(first["trunc"][:-1])
    # the run is not trivially constant
    rates = np.array([i["sum_rate_bps"] for i in first["info"]])
    assert np.unique(rates).size > 100
    if changes:
        ue0 = first["info"][0]["ue_positions_m"]
        ue1 = first["info"][-1]["ue_positions_m"]
        assert not np.array_equal(ue0, ue1)


@pytest.mark.parametrize("changes", [{}, MOVING], ids=["static", "moving"])
def test_different_seeds_differ(changes):
    cfg = _cfg(**changes)
    moves = _random_moves(1, 20, 1, cfg.n_maps)
    a = _rollout(VectorEnv(cfg, 1), 1, moves)
    b = _rollout(VectorEnv(cfg, 1), 2, moves)
    assert not np.array_equal(a["obs0"]["position_m"], b["obs0"]["position_m"])
    assert not np.array_equal(a["info"][0]["ue_positions_m"], b["info"][0]["ue_positions_m"])
    assert not np.array_equal(a["info"][0]["demand_bps"], b["info"][0]["demand_bps"])
    assert not np.array_equal(np.array(a["rew"]), np.array(b["rew"]))


def test_batch_copies_are_independent():
    env = VectorEnv(num_envs=2)
    obs = env.reset(seed=0)
    assert not np.array_equal(obs["position_m"][0], obs["position_m"][1])
    ue = env.ue_positions_m()
    assert not np.array_equal(ue[0], ue[1])


def test_reset_seed_none_continues_the_streams_and_seed_restarts_them():
    env = VectorEnv()
    first = env.reset(seed=5)
    again = env.reset(seed=5)
    _assert_same(first, again)
    cont = env.reset()
    assert not np.array_equal(cont["position_m"], first["position_m"])
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed="5")
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=1.5)
    with pytest.raises(ValueError, match=r"seed=-1 is invalid: must be None or an integer in \[0"):
        env.reset(seed=-1)
    _assert_same(env.reset(seed=np.int64(5)), first)  # numpy integers are integers


@pytest.mark.parametrize("changes", [MOVING, CHURN_ROOM], ids=["moving", "joins_leaves"])
def test_ue_traffic_channel_streams_ignore_the_actions(changes):
    cfg = _cfg(**changes)
    steps, b, m = 80, 2, cfg.n_maps
    hover = np.full((steps, b, m), HOVER)
    wander = _random_moves(9, steps, b, m)
    env_a, env_b = VectorEnv(cfg, b), VectorEnv(cfg, b)
    env_a.reset(seed=77)
    env_b.reset(seed=77)
    positions_differ = False
    for act_a, act_b in zip(hover, wander, strict=True):
        _, _, _, _, ia = env_a.step(act_a)
        _, _, _, _, ib = env_b.step(act_b)
        np.testing.assert_array_equal(ia["state"]["ue_positions_m"], ib["state"]["ue_positions_m"])
        np.testing.assert_array_equal(ia["state"]["ue_mask"], ib["state"]["ue_mask"])
        np.testing.assert_array_equal(ia["demand_bps"], ib["demand_bps"])
        np.testing.assert_array_equal(ia["state"]["targets_m"], ib["state"]["targets_m"])
        positions_differ |= not np.array_equal(
            ia["state"]["map_positions_m"], ib["state"]["map_positions_m"]
        )
    assert positions_differ


@pytest.mark.parametrize("changes", [{}, CHURN_ROOM], ids=["static", "joins_leaves"])
def test_channel_draws_ignore_the_actions(changes):
    """A MAP that steps out and back sees the very channel of one that hovered."""
    cfg = _cfg(**changes)
    start = np.array([[[100.0, 100.0, 60.0], [50.0, 150.0, 40.0], [150.0, 50.0, 80.0]]] * 2)
    env_a, env_b = VectorEnv(cfg, 2), VectorEnv(cfg, 2)
    for env in (env_a, env_b):
        env.reset(seed=31)
        env.map_positions_m = start.copy()
    hover = np.full((2, 3), HOVER)
    away_and_back = (np.array([[0, 2, 5], [4, 3, 1]]), np.array([[1, 3, 4], [5, 2, 0]]))
    rates_differ = False
    for t in range(40):
        _, rew_a, _, _, ia = env_a.step(hover)
        _, rew_b, _, _, ib = env_b.step(away_and_back[t % 2])
        if t % 2:  # back at the start: same geometry, so the same draws give the same numbers
            np.testing.assert_array_equal(ib["state"]["map_positions_m"], start)
            for key in ("serving", "served_bps", "sum_rate_bps", "load"):
                np.testing.assert_array_equal(ia[key], ib[key])
            np.testing.assert_array_equal(rew_a, rew_b)
        else:
            rates_differ |= not np.array_equal(ia["sum_rate_bps"], ib["sum_rate_bps"])
    assert rates_differ


# -- kinematics: C4 and C5 through the environment ---------------------------------------
def _check_moves(cfg, before, after):
    lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
    assert np.all(after >= lo) and np.all(after <= hi)
    length = np.linalg.norm(after - before, axis=-1)
    assert np.all(length <= cfg.step_m * (1 + 1e-9))


def test_int_moves_stay_in_zone_and_within_one_step():
    cfg = _cfg(episode_length_slots=1000)
    env = VectorEnv(cfg, 4)
    env.reset(seed=3)
    # biased walks push the MAPs into walls and corners
    rng = np.random.default_rng(0)
    clipped_seen = False
    for t in range(250):
        bias = (t // 50) % N_ACTIONS
        moves = np.where(rng.random((4, cfg.n_maps)) < 0.7, bias, rng.integers(0, 7, (4, 3)))
        before = env.map_positions_m.copy()
        obs, rew, _, _, info = env.step(moves)
        after = obs["position_m"]
        _check_moves(cfg, before, after)
        moved = np.linalg.norm(after - before, axis=-1)
        # an int move is exactly one step unless the zone clipped it (then flagged)
        exact = np.isclose(moved, np.where(moves == HOVER, 0.0, cfg.step_m), rtol=0, atol=1e-9)
        np.testing.assert_array_equal(info["violations"], ~exact)
        clipped_seen |= bool(info["violations"].any())
        assert np.all(np.isfinite(rew))
    assert clipped_seen


def test_float_moves_stay_in_zone_within_one_step_and_flag_rescaled_moves():
    cfg = _cfg(episode_length_slots=1000)
    env = VectorEnv(cfg, 3)
    env.reset(seed=4)
    rng = np.random.default_rng(1)
    for t in range(200):
        scale = [0.5, 5.0, 1e3, 1e9][t % 4]
        disp = rng.normal(0.0, scale, (3, cfg.n_maps, 3))
        before = env.map_positions_m.copy()
        obs, rew, _, _, info = env.step(disp)
        after = obs["position_m"]
        _check_moves(cfg, before, after)
        long_ = np.linalg.norm(disp, axis=-1) > cfg.step_m * (1 + 1e-9)
        # a move too long for C5 is always flagged
        assert np.all(info["violations"][long_])
        assert np.all(np.isfinite(rew))


def test_huge_float_displacement_is_scaled_back_onto_the_step():
    cfg = _cfg()
    env = VectorEnv(cfg, 1)
    env.reset(seed=0)
    start = np.array([[[100.0, 100.0, 60.0], [50.0, 150.0, 40.0], [150.0, 50.0, 80.0]]])
    env.map_positions_m = start.copy()
    disp = np.array([[[1e6, 0.0, 0.0], [3e8, -4e8, 0.0], [0.0, 0.0, -1e12]]])
    obs, _, _, _, info = env.step(disp)
    moved = obs["position_m"] - start
    expected = np.array([[[5.0, 0.0, 0.0], [3.0, -4.0, 0.0], [0.0, 0.0, -5.0]]])
    np.testing.assert_allclose(moved, expected, rtol=0, atol=1e-12)
    assert info["violations"].all()
    # a move shorter than the step, away from the walls, is applied as is and not flagged
    env.map_positions_m = start.copy()
    small = np.array([[[1.0, 2.0, -2.0], [0.0, 0.0, 0.0], [-3.0, 0.0, 4.0]]])
    obs, _, _, _, info = env.step(small)
    np.testing.assert_array_equal(obs["position_m"], start + small)
    assert not info["violations"].any()


def test_astronomically_long_finite_displacement_still_moves_one_step():
    """Finite displacements pass validation, so even 1e200 m must become a 5 m move."""
    cfg = _cfg()
    env = VectorEnv(cfg, 1)
    env.reset(seed=0)
    start = np.array([[[100.0, 100.0, 60.0], [50.0, 150.0, 40.0], [150.0, 50.0, 80.0]]])
    env.map_positions_m = start.copy()
    disp = np.array([[[1e200, 0.0, 0.0], [0.0, -1e300, 0.0], [0.0, 0.0, 1e155]]])
    obs, _, _, _, info = env.step(disp)
    moved = obs["position_m"] - start
    expected = np.array([[[5.0, 0.0, 0.0], [0.0, -5.0, 0.0], [0.0, 0.0, 5.0]]])
    np.testing.assert_allclose(moved, expected, rtol=0, atol=1e-12)
    assert info["violations"].all()


# -- observations ------------------------------------------------------------------------
def _brute_nearest(origins, others, mask, count, exclude_self, range_m=math.inf):
    """Per origin: the ``count`` nearest valid others as (index, origin - other), nearest first."""
    out = []
    for i, o in enumerate(origins):
        cands = []
        for j, p in enumerate(others):
            if (mask is not None and not mask[j]) or (exclude_self and i == j):
                continue
            rel = o - p
            d = math.sqrt(float(rel[0] ** 2 + rel[1] ** 2 + rel[2] ** 2))
            if d <= range_m:
                cands.append((d, j, rel))
        cands.sort(key=lambda c: (c[0], c[1]))
        out.append(cands[:count])
    return out


def _check_against_brute(cfg, obs, ue_pos, ue_mask):
    ocfg = cfg.observation
    nu, nm = ocfg.max_neighbour_ues, ocfg.max_neighbour_maps
    for b in range(obs["position_m"].shape[0]):
        maps = obs["position_m"][b]
        ue_near = _brute_nearest(maps, ue_pos[b], ue_mask[b], nu, False, ocfg.sensing_range_m)
        map_near = _brute_nearest(maps, maps, None, nm, True, ocfg.sensing_range_m)
        for i in range(maps.shape[0]):
            for key, near, n in (("ue", ue_near[i], nu), ("map", map_near[i], nm)):
                rel = obs[f"{key}_relative_m"][b, i]
                msk = obs[f"{key}_mask"][b, i]
                assert rel.shape == (n, 3) and msk.shape == (n,)
                want_mask = np.arange(n) < len(near)
                np.testing.assert_array_equal(msk, want_mask)
                want_rel = np.zeros((n, 3))
                for r, (_, _, v) in enumerate(near):
                    want_rel[r] = v
                np.testing.assert_array_equal(rel, want_rel)
                dist = np.linalg.norm(rel[msk], axis=-1)
                assert np.all(np.diff(dist) >= 0)


@pytest.mark.parametrize(
    "changes",
    [{}, CHURN_ROOM, {"observation.sensing_range_m": 60.0, "n_maps": 5}],
    ids=["default", "joins_leaves", "sensing_range"],
)
def test_neighbours_match_brute_force_nearest_first(changes):
    cfg = _cfg(**changes)
    env = VectorEnv(cfg, 2)
    obs = env.reset(seed=11)
    _check_against_brute(cfg, obs, env.ue_positions_m(), env.ues.active)
    moves = _random_moves(2, 30, 2, cfg.n_maps)
    for t, a in enumerate(moves):
        obs, _, _, _, info = env.step(a)
        if t % 10 == 9:
            st = info["state"]
            _check_against_brute(cfg, obs, st["ue_positions_m"], st["ue_mask"])


def test_neighbour_ties_go_to_the_lower_index():
    cfg = _cfg(n_maps=4)
    env = VectorEnv(cfg, 1)
    env.reset(seed=0)
    # MAP 0 at the centre, MAPs 1..3 all 5 m away: the order must be 1, 2, 3
    env.map_positions_m = np.array(
        [[[100.0, 100, 50], [105, 100, 50], [95, 100, 50], [100, 105, 50]]]
    )
    obs = env.observe()
    np.testing.assert_array_equal(
        obs["map_relative_m"][0, 0], [[-5.0, 0, 0], [5.0, 0, 0], [0, -5.0, 0]]
    )
    assert obs["map_mask"][0, 0].all()


def test_masks_when_fewer_neighbours_exist():
    cfg = _cfg(n_maps=2, n_ues=5, **{"observation.max_neighbour_maps": 4})
    env = VectorEnv(cfg, 3)
    obs = env.reset(seed=2)
    for o in (obs, env.step(_random_moves(0, 1, 3, 2)[0])[0]):
        assert o["ue_relative_m"].shape == (3, 2, 15, 3)
        assert o["map_relative_m"].shape == (3, 2, 4, 3)
        np.testing.assert_array_equal(o["ue_mask"], np.broadcast_to(np.arange(15) < 5, (3, 2, 15)))
        np.testing.assert_array_equal(o["map_mask"], np.broadcast_to(np.arange(4) < 1, (3, 2, 4)))
        assert np.all(o["ue_relative_m"][~o["ue_mask"]] == 0.0)
        assert np.all(o["map_relative_m"][~o["map_mask"]] == 0.0)
        # the one neighbour of each MAP is the other MAP
        pos = o["position_m"]
        np.testing.assert_array_equal(o["map_relative_m"][:, 0, 0], pos[:, 0] - pos[:, 1])
        np.testing.assert_array_equal(o["map_relative_m"][:, 1, 0], pos[:, 1] - pos[:, 0])
        # visible UEs are real (non-zero offsets: the MAPs fly above the UEs)
        assert np.all(np.abs(o["ue_relative_m"][o["ue_mask"]][:, 2]) > 0)


def test_single_map_and_no_ue_have_empty_neighbourhoods():
    cfg = _cfg(n_maps=1, n_ues=0)
    env = VectorEnv(cfg, 2)
    obs = env.reset(seed=0)
    assert not obs["ue_mask"].any() and not obs["map_mask"].any()
    assert np.all(obs["ue_relative_m"] == 0) and np.all(obs["map_relative_m"] == 0)
    obs, rew, _, _, info = env.step(np.full((2, 1), HOVER))
    assert np.all(np.isfinite(rew))
    np.testing.assert_array_equal(info["sum_rate_bps"], 0.0)
    np.testing.assert_array_equal(info["n_active_ues"], 0)


def test_observation_sizes_stay_fixed_while_k_varies():
    # K(t) wanders around 15 = Nu, so both full and partly empty neighbourhoods occur
    churn = {**CHURN, "mobility.join_probability": 0.1, "mobility.leave_probability": 0.1}
    cfg = _cfg(n_ues=10, **churn, **{"mobility.max_ues": 40})
    assert cfg.ue_capacity == 40 > cfg.n_ues
    env = VectorEnv(cfg, 2)
    obs = env.reset(seed=6)
    shapes = {k: v.shape for k, v in obs.items()}
    counts = set()
    nu = cfg.observation.max_neighbour_ues
    for a in _random_moves(3, 120, 2, cfg.n_maps):
        obs, rew, _, _, info = env.step(a)
        assert {k: v.shape for k, v in obs.items()} == shapes
        k_active = info["n_active_ues"]
        counts.update(k_active.tolist())
        np.testing.assert_array_equal(k_active, info["state"]["ue_mask"].sum(axis=1))
        np.testing.assert_array_equal(
            obs["ue_mask"].sum(axis=2), np.minimum(nu, k_active)[:, None].repeat(cfg.n_maps, 1)
        )
        assert np.all(obs["ue_relative_m"][~obs["ue_mask"]] == 0.0)
        assert info["demand_bps"].shape == (2, 40)
        assert np.all(info["demand_bps"][~info["state"]["ue_mask"]] == 0.0)
        assert np.all(np.isfinite(rew))
    assert len(counts) > 5
    assert min(counts) < nu < max(counts)


# -- reward ------------------------------------------------------------------------------
def _hand_reward(cfg, info, delta):
    d = info["target_distance_m"]
    d_max = cfg.zone_diagonal_m
    rate = info["sum_rate_bps"] / (
        np.maximum(info["n_active_ues"], 1) * cfg.traffic.demand_mean_bps
    )
    return (delta - 1.0) * d / d_max + delta * (rate[:, None] - cfg.reward.d0_m / d_max)


def _check_targets(env, obs, info):
    targets = info["state"]["targets_m"]
    pos = obs["position_m"]
    for b in range(pos.shape[0]):
        assigned = info["assigned_target"][b]
        assert sorted(assigned.tolist()) == list(range(targets.shape[1]))
        d = np.linalg.norm(pos[b] - targets[b][assigned], axis=-1)
        np.testing.assert_allclose(info["target_distance_m"][b], d, rtol=1e-13, atol=1e-12)
        # the assignment minimises the total distance (brute force over permutations)
        best = min(
            sum(np.linalg.norm(pos[b, i] - targets[b, p[i]]) for i in range(pos.shape[1]))
            for p in itertools.permutations(range(targets.shape[1]))
        )
        assert d.sum() <= best * (1 + 1e-12)


@pytest.mark.parametrize("changes", [{}, CHURN_ROOM], ids=["static", "joins_leaves"])
def test_reward_equals_hand_computation(changes):
    cfg = _cfg(**changes)
    assert cfg.reward.d0_m == 10.0 and cfg.reward.delta_mode == "gompertz"
    env = VectorEnv(cfg, 3)
    env.reset(seed=21)
    for a in _random_moves(4, 5, 3, cfg.n_maps):
        obs, rew, _, _, info = env.step(a)
        _check_targets(env, obs, info)
        d = info["target_distance_m"]
        # Remark 1, with the paper's constants written out
        delta = 1.0 - 0.9 * np.exp(-np.exp(-0.06 * (d - 10.0)))
        np.testing.assert_allclose(info["delta"], delta, rtol=1e-14, atol=0)
        np.testing.assert_allclose(rew, _hand_reward(cfg, info, delta), rtol=1e-12, atol=1e-15)
        # the network numbers the reward is built on are consistent
        np.testing.assert_allclose(
            info["sum_rate_bps"], info["served_bps"].sum(axis=1), rtol=1e-13, atol=0
        )
        assert np.all(info["served_bps"] <= info["demand_bps"])
        np.testing.assert_allclose(info["coverage"], info["load"].sum(axis=1), rtol=1e-13)


def test_gompertz_delta_values():
    d = np.array([0.0, 10.0, 50.0, 1e4])
    got = gompertz_delta(d, 10.0, 0.9, 0.06)
    want = 1.0 - 0.9 * np.exp(-np.exp(-0.06 * (d - 10.0)))
    np.testing.assert_allclose(got, want, rtol=1e-15)
    np.testing.assert_allclose(got[1], 1.0 - 0.9 / math.e, rtol=1e-15)
    assert got[0] > got[1] > got[2] > got[3] >= 0.1 - 1e-12


def test_reward_without_distance_shaping_is_the_normalised_sum_rate():
    cfg = _cfg(**{"reward.delta_mode": "none"})
    env = VectorEnv(cfg, 2)
    env.reset(seed=8)
    for t in range(6):
        _, rew, _, _, info = env.step(np.full((2, cfg.n_maps), t % 7))
        assert np.all(info["delta"] == 1.0)
        rate = info["sum_rate_bps"] / (cfg.n_ues * cfg.traffic.demand_mean_bps)
        # every agent gets R / R_scale, wherever its target is (no d_0 offset either)
        np.testing.assert_allclose(rew, np.repeat(rate[:, None], cfg.n_maps, 1), rtol=1e-12)
        assert np.ptp(info["target_distance_m"]) > 0


def test_reward_with_step_delta():
    cfg = _cfg(**{"reward.delta_mode": "step", "reward.d0_m": 30.0})
    env = VectorEnv(cfg, 2)
    env.reset(seed=8)
    targets = env.global_state()["targets_m"]
    # MAP 0 sits on a target (d = 0), the others stay where they were deployed
    pos = env.map_positions_m.copy()
    pos[:, 0] = targets[:, 0]
    env.map_positions_m = pos
    seen = set()
    for t in range(15):
        obs, rew, _, _, info = env.step(np.full((2, cfg.n_maps), HOVER if t == 0 else t % 6))
        d = info["target_distance_m"]
        delta = (d <= 30.0).astype(float)
        np.testing.assert_array_equal(info["delta"], delta)
        np.testing.assert_allclose(rew, _hand_reward(cfg, info, delta), rtol=1e-12, atol=1e-15)
        if t == 0:
            assert np.all(d[:, 0] == 0.0)
            rate = info["sum_rate_bps"] / (cfg.n_ues * cfg.traffic.demand_mean_bps)
            np.testing.assert_allclose(
                rew[:, 0], rate - 30.0 / cfg.zone_diagonal_m, rtol=1e-12, atol=1e-15
            )
        seen.update(delta.ravel().tolist())
    assert seen == {0.0, 1.0}


def test_reward_fixed_rate_normalisation_and_max_distance():
    cfg = _cfg(
        **{
            "reward.rate_normalisation": "fixed",
            "reward.rate_scale_bps": 5e9,
            "reward.max_distance_m": 100.0,
        }
    )
    env = VectorEnv(cfg, 2)
    env.reset(seed=1)
    _, rew, _, _, info = env.step(_random_moves(0, 1, 2, 3)[0])
    d = info["target_distance_m"]
    delta = 1.0 - 0.9 * np.exp(-np.exp(-0.06 * (d - 10.0)))
    rate = (info["sum_rate_bps"] / 5e9)[:, None]
    want = (delta - 1.0) * d / 100.0 + delta * (rate - 10.0 / 100.0)
    np.testing.assert_allclose(rew, want, rtol=1e-12, atol=1e-15)


# -- episodes and resets -----------------------------------------------------------------
def test_auto_reset_same_step_and_unbounded_stepping():
    cfg = _cfg(episode_length_slots=40, **MOVING)
    env = VectorEnv(cfg, 2)
    env.reset(seed=0)
    moves = _random_moves(5, 130, 2, cfg.n_maps)
    for step, a in enumerate(moves, start=1):
        before = env.map_positions_m.copy()
        obs, rew, term, trunc, info = env.step(a)
        assert not term.any()
        end = step % 40 == 0
        np.testing.assert_array_equal(trunc, np.full(2, end))
        assert ("final_observation" in info) == end
        assert np.all(info["t"] == (40 if end else step % 40))
        if end:
            final = info["final_observation"]
            # the final observation is the one after the last move, the returned one a fresh start
            _check_moves(cfg, before, final["position_m"])
            np.testing.assert_array_equal(final["position_m"], info["state"]["map_positions_m"])
            assert not np.array_equal(obs["position_m"], final["position_m"])
            np.testing.assert_array_equal(env.t, 0)
            np.testing.assert_array_equal(obs["position_m"], env.map_positions_m)
            # the new deployment lies on the lattice, like any reset
            assert np.all(np.mod(obs["position_m"] - np.asarray(cfg.zone_low_m), cfg.step_m) == 0)
        else:
            _check_moves(cfg, before, obs["position_m"])
            np.testing.assert_array_equal(env.t, step % 40)
        assert np.all(np.isfinite(rew))
    np.testing.assert_array_equal(env.t, 130 % 40)


def test_no_auto_reset_requires_reset_after_the_end():
    cfg = _cfg(episode_length_slots=5)
    env = VectorEnv(cfg, 2, auto_reset=False)
    env.reset(seed=0)
    for step in range(1, 6):
        obs, _, _, trunc, info = env.step(np.full((2, 3), HOVER))
        assert trunc.all() == (step == 5)
        assert "final_observation" not in info
    np.testing.assert_array_equal(env.t, 5)
    np.testing.assert_array_equal(obs["position_m"], env.map_positions_m)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.full((2, 3), HOVER))
    env.reset()
    _, _, _, trunc, _ = env.step(np.full((2, 3), HOVER))
    assert not trunc.any()


def test_step_before_reset_raises():
    env = VectorEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.full((1, 3), HOVER))


# -- validation --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "actions",
    [
        np.full((2, 4), HOVER),  # wrong M
        np.full((3, 3), HOVER),  # wrong B
        np.full((3,), HOVER),  # no batch axis
        np.full((2, 3, 2), 0.0),  # displacement of the wrong size
        np.full((2, 3), 1.0),  # floats where moves are expected
        np.full((2, 3), True),  # booleans
        np.array([[0, 1, 7], [0, 0, 0]]),  # move index out of range
        np.array([[0, -1, 0], [0, 0, 0]]),
        np.array([[[0.0, np.nan, 0.0]] * 3] * 2),
        np.array([[[np.inf, 0.0, 0.0]] * 3] * 2),
        [["up", "up", "up"], ["up", "up", "up"]],
    ],
    ids=[
        "wrong_m",
        "wrong_b",
        "unbatched",
        "disp_size",
        "float_moves",
        "bools",
        "index_7",
        "index_neg",
        "nan",
        "inf",
        "strings",
    ],
)
def test_bad_actions_raise_value_error_naming_actions(actions):
    env = VectorEnv(num_envs=2)
    env.reset(seed=0)
    before = env.map_positions_m.copy()
    with pytest.raises(ValueError, match="actions"):
        env.step(actions)
    # nothing moved and the environment still works
    np.testing.assert_array_equal(env.map_positions_m, before)
    np.testing.assert_array_equal(env.t, 0)
    env.step(np.full((2, 3), HOVER))


@pytest.mark.parametrize("num_envs", [0, -1, 1.0, True, "2"])
def test_bad_num_envs_raise(num_envs):
    with pytest.raises(ValueError, match="num_envs"):
        VectorEnv(num_envs=num_envs)


def test_numpy_num_envs_and_a_non_bool_auto_reset():
    assert VectorEnv(num_envs=np.int64(2)).num_envs == 2
    with pytest.raises(ValueError, match="auto_reset=1 is invalid: must be True or False"):
        VectorEnv(auto_reset=1)


@pytest.mark.parametrize("config", [{"n_maps": 3}, "default", 3])
def test_non_config_raises(config):
    with pytest.raises(ValueError, match="ScenarioConfig"):
        VectorEnv(config)


# -- degenerate geometry -----------------------------------------------------------------
def test_maps_on_the_boundary_pushing_outwards_stay_put_with_finite_rewards():
    cfg = _cfg()
    w, lo_z, hi_z = cfg.area_size_m, cfg.min_altitude_m, cfg.max_altitude_m
    env = VectorEnv(cfg, 2)
    env.reset(seed=0)
    corners = np.array(
        [
            [[0.0, 0.0, lo_z], [w, w, hi_z], [0.0, w, hi_z]],
            [[w, 0.0, lo_z], [0.0, 100.0, 60.0], [100.0, 100.0, hi_z]],
        ]
    )
    # forward=+x, backward=-x, up=+z, down=-z, left=+y, right=-y
    outward = [
        ([1, 5, 3], [0, 4, 2], [1, 4, 2]),
        ([0, 5, 3], [1, 1, 1], [2, 2, 2]),
    ]
    for k in range(3):
        env.map_positions_m = corners.copy()
        moves = np.array([[outward[b][i][k] for i in range(3)] for b in range(2)])
        obs, rew, _, _, info = env.step(moves)
        np.testing.assert_array_equal(obs["position_m"], corners)
        assert info["violations"].all()
        assert np.all(np.isfinite(rew))
        assert np.all(np.isfinite(info["sum_rate_bps"]))
    # float pushes outwards along a wall slide along it but never leave the zone
    env.map_positions_m = corners.copy()
    obs, rew, _, _, info = env.step(np.full((2, 3, 3), -1e3))
    _check_moves(cfg, corners, obs["position_m"])
    assert np.all(np.isfinite(rew))


def test_coincident_maps_and_flat_zone_give_finite_rewards():
    cfg = _cfg(min_altitude_m=30.0, max_altitude_m=30.0)
    env = VectorEnv(cfg, 1)
    env.reset(seed=3)
    assert np.all(env.map_positions_m[..., 2] == 30.0)
    ue = env.ue_positions_m()[0]
    # all MAPs on one point, right above a UE
    env.map_positions_m = np.broadcast_to([ue[0, 0], ue[0, 1], 30.0], (1, 3, 3)).copy()
    for a in ([2, 3, 6], [3, 3, 3], [6, 6, 6]):
        obs, rew, _, _, info = env.step(np.array([a]))
        assert np.all(obs["position_m"][..., 2] == 30.0)
        assert np.all(np.isfinite(rew))
        assert np.all(np.isfinite(info["sum_rate_bps"]))
    assert obs["map_mask"][0, :, :2].all()
    np.testing.assert_array_equal(obs["map_relative_m"][0, :, :2], 0.0)


def test_smallest_first_is_the_stable_sort_on_every_neighbour(monkeypatch):
    import mapopt.env.core as core

    monkeypatch.setattr(core, "_PARTITION_MIN", 0)  # partition even the small arrays
    rng = np.random.default_rng(5)
    for trial in range(300):
        b, m, n = rng.integers(1, 4), rng.integers(1, 5), rng.integers(1, 200)
        if trial % 2:  # few distinct distances: ties at the cut
            dist = rng.integers(0, rng.integers(1, 40), (b, m, n)).astype(float)
        else:
            dist = rng.random((b, m, n))
        dist[rng.random((b, m, n)) < 0.3] = np.inf  # no neighbour there
        take = int(rng.integers(1, n + 1))
        got = core._smallest_first(dist, take)
        want = np.argsort(dist, axis=2, kind="stable")[..., :take]
        near = np.take_along_axis(dist, want, axis=2)
        np.testing.assert_array_equal(np.take_along_axis(dist, got, axis=2), near)
        finite = np.isfinite(near)  # which infinite entry fills a row is not observed
        np.testing.assert_array_equal(got[finite], want[finite])


def test_chunked_observations_equal_one_chunk_and_the_brute_force(monkeypatch):
    import mapopt.env.core as core

    cfg = _cfg(**{**CHURN_ROOM, "n_ues": 30, "mobility.max_ues": 90, "n_maps": 4})
    env = VectorEnv(cfg, 5)
    env.reset(seed=2)
    env.step(_random_moves(3, 1, 5, cfg.n_maps)[0])
    whole = env.observe()
    monkeypatch.setattr(core, "_CHUNK_PAIRS", 2 * cfg.n_maps * 90)  # chunks of 2 envs
    monkeypatch.setattr(core, "_PARTITION_MIN", 0)  # and partitioned, not sorted
    parts = env.observe()
    for key in whole:
        np.testing.assert_array_equal(parts[key], whole[key])
    _check_against_brute(cfg, parts, env.ue_positions_m(), env.ues.active)


# -- link state (the observations of ``link_features`` policies) --------------------------
@pytest.mark.parametrize(
    "changes", [{}, CHURN_ROOM, {"n_maps": 5, "observation.max_neighbour_ues": 40}]
)
def test_link_state_is_the_last_association_seen_from_each_map(changes):
    cfg = ScenarioConfig().replace(**{"mobility.model": "group_random_waypoint", **changes})
    env = VectorEnv(cfg, num_envs=3)
    obs = env.reset(seed=2)
    # before the first slot there is no association: serving flags and loads are zero
    assert not obs["ue_link"][..., 1:].any()
    assert not obs["own_load"].any() and not obs["map_load"].any()
    rng = np.random.default_rng(0)
    for _ in range(4):
        moves = rng.integers(0, 7, (3, cfg.n_maps))
        obs, _, _, _, info = env.step(moves)
    net = info["network"]
    ue_pos, ue_mask = env.ue_positions_m(), env.ues.active
    nu, nm = cfg.observation.max_neighbour_ues, cfg.observation.max_neighbour_maps
    capacity = cfg.map_radio.capacity_ues
    served = (net.serving[:, :, None] == np.arange(cfg.n_maps)).sum(axis=1)
    np.testing.assert_allclose(obs["own_load"], served / capacity)
    assert obs["own_load"].max() <= 1.0
    for b in range(3):
        maps = obs["position_m"][b]
        ue_near = _brute_nearest(maps, ue_pos[b], ue_mask[b], nu, False)
        map_near = _brute_nearest(maps, maps, None, nm, True)
        for i in range(cfg.n_maps):
            want = np.zeros((nu, 4))
            for r, (_, j, _) in enumerate(ue_near[i]):
                s = net.serving[b, j]
                want[r] = [net.in_aperture[b, j, i], s == i, s >= 0 and s != i, s == -1]
            np.testing.assert_array_equal(obs["ue_link"][b, i], want)
            want_load = np.zeros(nm)
            for r, (_, j, _) in enumerate(map_near[i]):
                want_load[r] = served[b, j] / capacity
            np.testing.assert_allclose(obs["map_load"][b, i], want_load)
    # an auto-reset episode starts again with no association
    env2 = VectorEnv(ScenarioConfig(episode_length_slots=2), num_envs=2)
    env2.reset(seed=0)
    env2.step(np.full((2, 3), 6))
    obs2, *_ = env2.step(np.full((2, 3), 6))
    assert not obs2["ue_link"][..., 1:].any() and not obs2["own_load"].any()
