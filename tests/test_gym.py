"""The Gymnasium view :class:`mapopt.env.MapoptGymEnv` and its registration."""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mapopt.env
from mapopt import ScenarioConfig
from mapopt.env import ENV_ID, MapoptGymEnv, VectorEnv
from mapopt.kinematics import HOVER, N_ACTIONS
from mapopt.planning import rollout
from mapopt.units import BPS_PER_GBPS

SHORT = {"episode_length_slots": 12}
MOVING = {"mobility.model": "group_random_waypoint"}
CHURN = {
    **MOVING,
    "mobility.join_probability": 0.2,
    "mobility.leave_probability": 0.2,
    "mobility.max_ues": 30,
    "n_ues": 10,
}
CASES = pytest.mark.parametrize(
    "changes", [{}, MOVING, CHURN], ids=["static", "moving", "joins_leaves"]
)


def _cfg(**changes) -> ScenarioConfig:
    return ScenarioConfig().replace(**{**SHORT, **changes})


def _moves(seed: int, steps: int, m: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, N_ACTIONS, (steps, m))


@CASES
def test_check_env_passes_without_a_warning(changes):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # through make(), so that the checker also tries the other render modes by the spec
        check_env(gymnasium.make(ENV_ID, config=_cfg(**changes)).unwrapped)
        check_env(gymnasium.make(ENV_ID, config=_cfg(**changes), render_mode="ansi").unwrapped)


def test_spaces_follow_the_config():
    cfg = _cfg(n_maps=4, n_ues=7, n_clusters=2)
    env = MapoptGymEnv(cfg)
    assert env.action_space == gymnasium.spaces.MultiDiscrete([N_ACTIONS] * 4)
    space = env.observation_space
    assert space["map_positions_m"].shape == (4, 3)
    assert space["ue_positions_m"].shape == (7, 3)
    assert space["ue_mask"].shape == (7,)
    assert space["targets_m"].shape == (2, 3)
    assert space["demand_bps"].shape == (7,)
    np.testing.assert_array_equal(space["map_positions_m"].low[0], cfg.zone_low_m)
    np.testing.assert_array_equal(space["map_positions_m"].high[0], cfg.zone_high_m)
    assert space["t"].high == cfg.episode_length_slots
    for key, box in space.spaces.items():
        if isinstance(box, gymnasium.spaces.Box):
            assert np.isfinite(box.low).all() and np.isfinite(box.high).all(), key


def test_no_ue_slot_has_valid_spaces():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gymnasium.make(ENV_ID, config=_cfg(n_ues=0)).unwrapped)


def test_make_by_id_passes_the_config_and_render_mode():
    cfg = _cfg(n_maps=2)
    env = gymnasium.make(ENV_ID, config=cfg, render_mode="ansi")
    assert ENV_ID == "mapopt/MultiMAP-v0"
    assert isinstance(env.unwrapped, MapoptGymEnv) and env.unwrapped.config == cfg
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # make()'s passive checker: no warning on a step
        obs, reward, terminated, truncated, info = env.step(np.full(2, HOVER))
    assert reward == info["sum_rate_bps"] / 1e6
    assert "slot 1/12" in env.render()
    assert gymnasium.make(ENV_ID).unwrapped.config == ScenarioConfig()


def test_make_with_the_module_prefix_and_in_a_fresh_interpreter():
    assert isinstance(gymnasium.make(f"mapopt.env:{ENV_ID}").unwrapped, MapoptGymEnv)
    code = (
        "import warnings; warnings.simplefilter('error'); import mapopt.env, gymnasium; "
        f"print(type(gymnasium.make({ENV_ID!r}).unwrapped).__name__)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "MapoptGymEnv" and out.stderr == ""


def test_a_second_import_neither_warns_nor_fails():
    spec = gymnasium.registry[ENV_ID]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is registered again
        importlib.reload(mapopt.env)
    assert gymnasium.registry[ENV_ID] is spec


@CASES
def test_sum_rate_matches_the_vector_env_and_rollout(changes):
    cfg = _cfg(**changes)
    steps, seed = cfg.episode_length_slots, 3
    moves = _moves(7, steps, cfg.n_maps)
    env = MapoptGymEnv(cfg)
    env.reset(seed=seed)
    core = VectorEnv(cfg, num_envs=1, auto_reset=False)
    core.reset(seed=seed)
    rates, rewards = [], []
    for t in range(steps):
        obs, reward, terminated, truncated, info = env.step(moves[t])
        _, agent_rewards, _, core_trunc, core_info = core.step(moves[t][None])
        assert info["sum_rate_bps"] == core_info["sum_rate_bps"][0]
        np.testing.assert_array_equal(info["agent_rewards"], agent_rewards[0])
        np.testing.assert_array_equal(info["load"], core_info["load"][0])
        np.testing.assert_array_equal(obs["map_positions_m"], core.map_positions_m[0])
        assert not terminated and truncated == bool(core_trunc[0]) == (t == steps - 1)
        rates.append(info["sum_rate_bps"])
        rewards.append(reward)

    class Scripted:
        name = "scripted"

        def reset(self, initial_state, rng):
            self.t = 0

        def act(self, state):
            self.t += 1
            return moves[self.t - 1]

    run = rollout(Scripted(), cfg, seed=seed, steps=steps)
    np.testing.assert_array_equal(run.sum_rate_bps, rates)
    np.testing.assert_array_equal(np.asarray(rewards) * 1e6, run.sum_rate_bps)


def test_observation_is_the_global_state_and_the_last_demands():
    cfg = _cfg(**CHURN)
    env = MapoptGymEnv(cfg)
    obs, info = env.reset(seed=1)
    assert info == {} and not obs["demand_bps"].any() and obs["t"] == 0
    for t in range(4):
        obs, _, _, _, info = env.step(np.full(cfg.n_maps, HOVER))
        g = env.core.global_state()
        mask = g["ue_mask"][0]
        np.testing.assert_array_equal(obs["ue_mask"], mask)
        np.testing.assert_array_equal(
            obs["ue_positions_m"][mask], g["ue_positions_m"][0][mask].astype(np.float32)
        )
        assert not obs["ue_positions_m"][~mask].any()
        np.testing.assert_array_equal(obs["targets_m"], g["targets_m"][0].astype(np.float32))
        assert obs["t"] == t + 1 == info["t"]
        assert obs["demand_bps"].sum() == pytest.approx(info["total_demand_bps"], rel=1e-6)
        assert obs in env.observation_space


def _episode(env: MapoptGymEnv, seed: int | None, moves: np.ndarray) -> list[float]:
    env.reset(seed=seed)
    return [env.step(a)[4]["sum_rate_bps"] for a in moves]


def test_the_same_seed_gives_the_same_episode_and_no_global_state_is_used():
    cfg = _cfg(**MOVING)
    moves = _moves(0, cfg.episode_length_slots, cfg.n_maps)
    before = np.random.get_state()[1].copy()  # noqa: NPY002 (the global state must stay)
    first = _episode(MapoptGymEnv(cfg), 5, moves)
    env = MapoptGymEnv(cfg)
    assert _episode(env, 5, moves) == first
    assert _episode(env, 6, moves) != first
    assert _episode(env, 5, moves) == first  # a reseed on a used env starts over
    assert _episode(env, None, moves) != first  # None continues the streams
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # noqa: NPY002


def test_truncation_and_calls_out_of_order():
    env = MapoptGymEnv(_cfg(episode_length_slots=2))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.full(3, HOVER))
    env.reset(seed=0)
    assert env.step(np.full(3, HOVER))[2:4] == (False, False)
    assert env.step(np.full(3, HOVER))[2:4] == (False, True)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.full(3, HOVER))
    env.reset()
    assert env.step(np.full(3, HOVER))[4]["t"] == 1


@pytest.mark.parametrize(
    "action, match",
    [
        (np.full(3, 0.7), "integer move indices"),
        (np.array([0, 1, 7]), "integer move indices"),
        (np.array([-1, 0, 0]), "integer move indices"),
        (np.array([0, 1]), r"action must be 3 move indices .* got shape \(2,\)"),
        (np.zeros((3, 3), np.int64), r"got shape \(3, 3\)"),
        ([[0, 1], [2]], "ragged"),
    ],
    ids=["float", "too_large", "negative", "too_few", "displacement_shape", "ragged"],
)
def test_bad_actions_raise_value_error(action, match):
    env = MapoptGymEnv(_cfg())
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"config": {"n_maps": 2}}, "config=.* is invalid: must be .*ScenarioConfig"),
        ({"render_mode": "human"}, "render_mode='human' is invalid"),
    ],
    ids=["config", "render_mode"],
)
@pytest.mark.filterwarnings("ignore:.*not in the possible render_modes")  # make()'s own notice
def test_bad_arguments_name_themselves(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MapoptGymEnv(**kwargs)
    with pytest.raises(ValueError, match=match):
        gymnasium.make(ENV_ID, **kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"seed": -1}, "seed=-1 is invalid"),
        ({"seed": True}, "seed=True is invalid"),
        ({"seed": 1.5}, "seed=1.5 is invalid"),
        ({"options": "fast"}, "options='fast' is invalid"),
    ],
    ids=["negative_seed", "bool_seed", "float_seed", "options"],
)
def test_bad_reset_arguments_name_themselves(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        MapoptGymEnv(_cfg()).reset(**kwargs)


def test_numpy_seed_is_accepted_and_seeds_np_random():
    env = MapoptGymEnv(_cfg())
    obs, _ = env.reset(seed=np.int64(4))
    again, _ = MapoptGymEnv(_cfg()).reset(seed=4)
    np.testing.assert_array_equal(obs["map_positions_m"], again["map_positions_m"])
    assert env.np_random.bit_generator.state == np.random.default_rng(4).bit_generator.state


def test_ansi_render_reports_gbps():
    env = MapoptGymEnv(_cfg(), render_mode="ansi")
    env.reset(seed=0)
    assert env.render().startswith("slot 0/12, no step yet")
    info = env.step(np.full(3, HOVER))[4]
    text = env.render()
    assert f"sum-rate {info['sum_rate_bps'] / BPS_PER_GBPS:.3f} Gbps" in text  # the CLI's unit
    assert sum(line.startswith("  MAP ") for line in text.splitlines()) == 3  # one per MAP
    quiet = MapoptGymEnv(_cfg())
    quiet.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert quiet.render() is None
