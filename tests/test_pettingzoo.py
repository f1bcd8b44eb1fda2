"""The PettingZoo adapter :class:`mapopt.env.pettingzoo.MAPParallelEnv`."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils.conversions import parallel_to_aec

from mapopt import ScenarioConfig
from mapopt.env import VectorEnv, parallel_env
from mapopt.env.pettingzoo import MAPParallelEnv
from mapopt.kinematics import HOVER, N_ACTIONS
from mapopt.units import BPS_PER_GBPS

SHORT = {"episode_length_slots": 40}
MOVING = {"mobility.model": "group_random_waypoint"}
CHURN = {
    **MOVING,
    "mobility.join_probability": 0.1,
    "mobility.leave_probability": 0.1,
    "mobility.max_ues": 40,
    "n_ues": 10,
}
#: ScenarioConfig.preset("city")'s changes, whose buildings make ue_clearance vary
CITY = {**MOVING, "city.model": "generated", "link.los_mode": "geometry"}
OBS_KEYS = (
    "position_m",
    "ue_relative_m",
    "ue_mask",
    "map_relative_m",
    "map_mask",
    "ue_link",
    "map_load",
    "own_load",
)


def _cfg(**changes) -> ScenarioConfig:
    return ScenarioConfig().replace(**{**SHORT, **changes})


@pytest.mark.parametrize("changes", [{}, MOVING, CHURN], ids=["static", "moving", "joins_leaves"])
def test_parallel_api_test_passes(changes):
    env = parallel_env(_cfg(**changes))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the parallel API test must pass without a warning
        parallel_api_test(env, num_cycles=60)  # longer than an episode: truncation is exercised


def test_aec_api_test_and_seed_test_pass():
    cfg = _cfg(episode_length_slots=15)
    with warnings.catch_warnings():
        # the AEC checker merely recommends Box/Discrete observations; ours is a Dict on purpose
        warnings.filterwarnings("ignore", message="Observation space for each agent probably")
        warnings.filterwarnings("ignore", message="Observation is not a NumPy array")
        api_test(parallel_to_aec(MAPParallelEnv(cfg)), num_cycles=30)
    parallel_seed_test(lambda: MAPParallelEnv(cfg), num_cycles=30)


def test_agents_spaces_and_metadata():
    cfg = _cfg(n_maps=4)
    env = MAPParallelEnv(cfg)
    assert env.possible_agents == ["map_0", "map_1", "map_2", "map_3"]
    assert env.agents == []
    assert env.metadata["name"] == "mapopt_v0"
    assert "ansi" in env.metadata["render_modes"]
    diag = cfg.zone_diagonal_m
    for agent in env.possible_agents:
        act = env.action_space(agent)
        assert isinstance(act, spaces.Discrete) and act.n == N_ACTIONS == 7
        assert env.action_space(agent) is act
        space = env.observation_space(agent)
        assert env.observation_space(agent) is space
        assert isinstance(space, spaces.Dict) and set(space.spaces) == set(OBS_KEYS)
        for key in ("position_m", "ue_relative_m", "map_relative_m"):
            box = space[key]
            assert isinstance(box, spaces.Box) and box.dtype == np.float32
            assert np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high))
        np.testing.assert_array_equal(space["position_m"].low, cfg.zone_low_m)
        np.testing.assert_array_equal(space["position_m"].high, cfg.zone_high_m)
        assert space["ue_relative_m"].shape == (15, 3)
        assert space["map_relative_m"].shape == (3, 3)
        assert np.all(space["map_relative_m"].high == np.float32(diag))
        assert np.all(space["ue_relative_m"].high >= np.float32(diag))
        assert isinstance(space["ue_mask"], spaces.MultiBinary) and space["ue_mask"].n == 15
        assert isinstance(space["map_mask"], spaces.MultiBinary) and space["map_mask"].n == 3
    # separate objects per agent, so seeding one agent's space leaves the others alone
    assert env.action_space("map_0") is not env.action_space("map_1")
    with pytest.raises(ValueError, match="unknown agent"):
        env.observation_space("map_4")
    with pytest.raises(ValueError, match="unknown agent"):
        env.action_space("uav_0")


def test_empty_neighbourhoods_have_valid_spaces():
    cfg = _cfg(
        n_maps=1, **{"observation.max_neighbour_maps": 0, "observation.max_neighbour_ues": 0}
    )
    env = MAPParallelEnv(cfg)
    obs, _ = env.reset(seed=0)
    space = env.observation_space("map_0")
    assert obs["map_0"]["ue_relative_m"].shape == (0, 3)
    assert space.contains(obs["map_0"])
    obs, *_ = env.step({"map_0": 2})
    assert space.contains(obs["map_0"])


def _core_agent_obs(obs, i):
    return {
        "position_m": obs["position_m"][0, i].astype(np.float32),
        "ue_relative_m": obs["ue_relative_m"][0, i].astype(np.float32),
        "ue_mask": obs["ue_mask"][0, i].astype(np.int8),
        "map_relative_m": obs["map_relative_m"][0, i].astype(np.float32),
        "map_mask": obs["map_mask"][0, i].astype(np.int8),
        "ue_link": obs["ue_link"][0, i].astype(np.float32),
        "map_load": obs["map_load"][0, i].astype(np.float32),
        "own_load": obs["own_load"][0, i].astype(np.float32),
        **({"ue_clearance": obs["ue_clearance"][0, i]} if "ue_clearance" in obs else {}),
    }


def _assert_obs_equal(got, want):
    assert set(got) == set(want) >= set(OBS_KEYS)
    for key in want:
        assert got[key].dtype == want[key].dtype, key
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)


@pytest.mark.parametrize(
    ("changes", "map_observation"),
    [({}, False), (MOVING, False), (CHURN, False), (CITY, True), (CHURN, True)],
    ids=["static", "moving", "joins_leaves", "city_map_observation", "open_map_observation"],
)
def test_parity_with_the_vector_env_over_a_full_episode(changes, map_observation):
    cfg = _cfg(**changes)
    m, steps = cfg.n_maps, cfg.episode_length_slots
    moves = np.random.default_rng(42).integers(0, N_ACTIONS, (steps, m))
    env = MAPParallelEnv(cfg, map_observation=map_observation)
    core = VectorEnv(cfg, num_envs=1, map_observation=map_observation)
    space = env.observation_space(env.possible_agents[0])
    assert ("ue_clearance" in space.spaces) == map_observation
    obs, infos = env.reset(seed=2024)
    core_obs = core.reset(seed=2024)
    assert set(obs) == set(infos) == set(env.possible_agents)
    for i, agent in enumerate(env.possible_agents):
        _assert_obs_equal(obs[agent], _core_agent_obs(core_obs, i))
        assert env.observation_space(agent).contains(obs[agent])
    np.testing.assert_array_equal(env.state()[: 3 * m], core_obs["position_m"].ravel())
    for t, row in enumerate(moves, start=1):
        actions = {agent: np.int64(row[i]) for i, agent in enumerate(env.agents)}
        obs, rew, term, trunc, infos = env.step(actions)
        core_obs, core_rew, core_term, core_trunc, core_info = core.step(row[None])
        if t == steps:
            # the core auto-resets; the adapter ends the episode on the same (final) observation
            core_obs = core_info["final_observation"]
        for i, agent in enumerate(env.possible_agents):
            _assert_obs_equal(obs[agent], _core_agent_obs(core_obs, i))
            assert env.observation_space(agent).contains(obs[agent])
            assert type(rew[agent]) is float and rew[agent] == core_rew[0, i]
            assert term[agent] is False and term[agent] == core_term[0]
            assert trunc[agent] is (t == steps) and trunc[agent] == core_trunc[0]
            info = infos[agent]
            assert info["sum_rate_bps"] == core_info["sum_rate_bps"][0]
            assert info["coverage"] == core_info["coverage"][0]
            assert info["load"] == core_info["load"][0, i]
            assert info["delta"] == core_info["delta"][0, i]
            assert info["target_distance_m"] == core_info["target_distance_m"][0, i]
            assert info["assigned_target"] == core_info["assigned_target"][0, i]
            assert info["violation"] == core_info["violations"][0, i]
            assert info["n_active_ues"] == core_info["n_active_ues"][0]
            assert info["t"] == t
        assert env.state_space.contains(env.state())
        assert env.agents == ([] if t == steps else env.possible_agents)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({agent: HOVER for agent in env.possible_agents})


def test_state_is_the_global_state():
    cfg = _cfg(**CHURN)
    env = MAPParallelEnv(cfg)
    env.reset(seed=3)
    for _ in range(5):
        env.step({agent: 0 for agent in env.agents})
    g = env.core.global_state()
    state = env.state()
    m, k, c = cfg.n_maps, cfg.ue_capacity, cfg.clusters
    assert state.dtype == np.float32 and state.shape == (3 * m + 4 * k + 3 * c + 1,)
    assert env.state_space.shape == state.shape and env.state_space.contains(state)
    mask = g["ue_mask"][0]
    ues = np.where(mask[:, None], g["ue_positions_m"][0], 0.0)
    want = np.concatenate(
        [g["map_positions_m"][0].ravel(), ues.ravel(), mask, g["targets_m"][0].ravel(), [5.0]]
    ).astype(np.float32)
    np.testing.assert_array_equal(state, want)


def _episode(env, seed, moves):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for row in moves:
        if not env.agents:
            break
        out.append(env.step({agent: int(row[i]) for i, agent in enumerate(env.agents)}))
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(np.array_equal(a, b))


@pytest.mark.parametrize("changes", [{}, MOVING], ids=["static", "moving"])
def test_seeding_reproduces_episodes(changes):
    cfg = _cfg(**changes, episode_length_slots=25)
    moves = np.random.default_rng(0).integers(0, N_ACTIONS, (25, cfg.n_maps))
    a, b = MAPParallelEnv(cfg), MAPParallelEnv(cfg)
    first = _episode(a, 9, moves)
    assert len(first) == 26
    assert _same(first, _episode(b, 9, moves))
    # re-seeding the same instance replays the episode; another seed does not
    assert _same(first, _episode(a, 9, moves))
    assert not _same(first, _episode(a, 10, moves))
    # reset() without a seed continues the streams: a new episode
    a.reset(seed=9)
    assert not _same(first[0], a.reset()[0])


def _ready_env(**changes):
    env = MAPParallelEnv(_cfg(**changes))
    env.reset(seed=0)
    return env


@pytest.mark.parametrize(
    ("actions", "match"),
    [
        ({"map_0": 0, "map_1": 0}, r"missing.*map_2"),
        ({"map_0": 0, "map_1": 0, "map_2": 0, "map_3": 0}, r"unknown agent.*map_3"),
        ({"map_0": 0, "map_1": 7, "map_2": 0}, r"0\.\.6.*got int64 7$"),
        ({"map_0": -1, "map_1": 0, "map_2": 0}, r"0\.\.6.*got int64 -1$"),
        ({"map_0": 0, "map_1": 0, "map_2": 1.0}, r"integer move indices.*got float64 1\.0$"),
        ({"map_0": True, "map_1": 0, "map_2": 0}, r"integer move indices.*got bool True$"),
        ({"map_0": np.array([1, 2]), "map_1": 0, "map_2": 0}, r"map_0.*one move index.*\(2,\)"),
        ({"map_0": "up", "map_1": 0, "map_2": 0}, r"integer move indices.*got <U2 'up'$"),
        ({"map_0": None, "map_1": 0, "map_2": 0}, r"integer move indices.*got object None$"),
        ([0, 0, 0], r"dict"),
        (np.zeros((1, 3), dtype=int), r"dict"),
    ],
    ids=[
        "missing",
        "unknown",
        "too_big",
        "negative",
        "float",
        "bool",
        "array",
        "string",
        "none",
        "list",
        "ndarray",
    ],
)
def test_bad_actions_raise_value_error(actions, match):
    env = _ready_env()
    before = env.state()
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    # nothing happened, and good actions still work
    np.testing.assert_array_equal(env.state(), before)
    _, _, _, _, infos = env.step({"map_0": np.int32(0), "map_1": 6, "map_2": np.array(2)})
    assert infos["map_0"]["t"] == 1


def test_step_before_reset_raises():
    env = MAPParallelEnv(_cfg())
    with pytest.raises(RuntimeError, match="reset"):
        env.step({agent: HOVER for agent in env.possible_agents})
    with pytest.raises(RuntimeError, match="reset"):
        env.state()


def test_reset_after_the_end_starts_a_new_episode():
    env = MAPParallelEnv(_cfg(episode_length_slots=3))
    env.reset(seed=1)
    for _ in range(3):
        _, _, _, trunc, _ = env.step({agent: HOVER for agent in env.agents})
    assert all(trunc.values()) and env.agents == []
    obs, infos = env.reset()
    assert env.agents == env.possible_agents and set(obs) == set(env.agents)
    _, _, _, trunc, infos = env.step({agent: HOVER for agent in env.agents})
    assert not any(trunc.values()) and infos["map_0"]["t"] == 1


def test_ansi_render_and_render_modes():
    env = MAPParallelEnv(_cfg(), render_mode="ansi")
    env.reset(seed=0)
    text = env.render()
    assert isinstance(text, str) and "slot 0/40" in text
    pos = env.core.map_positions_m[0]
    for i in range(3):
        assert f"map_{i}: ({pos[i, 0]:.1f}, {pos[i, 1]:.1f}, {pos[i, 2]:.1f}) m" in text
    _, _, _, _, infos = env.step({agent: HOVER for agent in env.agents})
    text = env.render()
    assert "slot 1/40" in text
    # the unit of the CLI and the Gymnasium env's render: Gbps
    assert f"sum-rate {infos['map_0']['sum_rate_bps'] / BPS_PER_GBPS:.3f} Gbps" in text
    assert f"load {infos['map_1']['load']:.2f}" in text
    with pytest.raises(ValueError, match="render_mode"):
        MAPParallelEnv(_cfg(), render_mode="human")
    quiet = MAPParallelEnv(_cfg())
    quiet.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert quiet.render() is None


def test_parallel_env_factory_and_config_validation():
    env = parallel_env(_cfg(n_maps=2), render_mode="ansi")
    assert isinstance(env, MAPParallelEnv) and env.possible_agents == ["map_0", "map_1"]
    assert parallel_env().config == ScenarioConfig()
    assert "ue_clearance" not in env.observation_space("map_0").spaces
    seeing = parallel_env(_cfg(n_maps=2), map_observation=True)
    assert "ue_clearance" in seeing.observation_space("map_0").spaces
    with pytest.raises(ValueError, match="ScenarioConfig"):
        parallel_env({"n_maps": 2})
