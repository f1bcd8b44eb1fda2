"""The map observation ``ue_clearance`` (VectorEnv(..., map_observation=True)), its adapters
and the learned networks that read it (``ModelConfig.map_features``)."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
import torch

from mapopt import ScenarioConfig
from mapopt.city import los_mask
from mapopt.env import MapoptGymEnv, VectorEnv
from mapopt.env.core import env_bytes, move_positions_m
from mapopt.kinematics import N_ACTIONS, unit_moves

SHORT = {"episode_length_slots": 12, "mobility.model": "group_random_waypoint"}


def _city(**changes) -> ScenarioConfig:
    return ScenarioConfig.preset("city").replace(**{**SHORT, **changes})


def _moves_brute_force(position_m: np.ndarray, cfg: ScenarioConfig, city) -> np.ndarray:
    """(7, 3) where each move puts a MAP at ``position_m``: one step along its axis, clipped
    to the zone, held where its path meets a building (the step rule, written out)."""
    out = np.empty((N_ACTIONS, 3))
    for a, unit in enumerate(unit_moves()):
        target = np.clip(position_m + unit * cfg.step_m, cfg.zone_low_m, cfg.zone_high_m)
        clear = city is None or bool(los_mask(city, position_m, target))
        out[a] = target if clear else position_m
    return out


def _listed_ue(env: VectorEnv, obs, b: int, i: int, n: int) -> np.ndarray:
    """The position of the UE in row ``n`` of agent ``i``'s list (its relative row is exact)."""
    ues = env.ue_positions_m()[b]
    diff = np.abs(env.map_positions_m[b, i] - ues - obs["ue_relative_m"][b, i, n]).sum(axis=1)
    j = int(np.argmin(np.where(env.ues.active[b], diff, np.inf)))
    assert diff[j] == 0.0
    return ues[j]


def test_open_ground_is_clear_on_real_rows_and_zero_on_padding():
    cfg = ScenarioConfig().replace(n_ues=9, **SHORT)  # 15 listed rows: 6 of them padding
    env = VectorEnv(cfg, num_envs=3, map_observation=True)
    obs = env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(3):
        c = obs["ue_clearance"]
        assert c.shape == (3, cfg.n_maps, 15, N_ACTIONS) and c.dtype == np.float32
        mask = obs["ue_mask"]
        assert mask.any() and not mask.all()
        assert np.all(c[mask] == 1.0) and np.all(c[~mask] == 0.0)
        obs, *_ = env.step(rng.integers(0, N_ACTIONS, (3, cfg.n_maps)))


def test_city_clearance_is_a_brute_force_los_mask_of_each_move_and_ue():
    cfg = _city()
    env = VectorEnv(cfg, num_envs=2, map_observation=True)
    city = env.model.city
    obs = env.reset(seed=1)
    rng = np.random.default_rng(3)
    seen = set()
    varies = False
    for _ in range(4):
        c = obs["ue_clearance"]
        for b, i in np.ndindex(2, cfg.n_maps):
            moves = _moves_brute_force(env.map_positions_m[b, i], cfg, city)
            np.testing.assert_array_equal(
                move_positions_m(env.map_positions_m[b, i], cfg, city), moves
            )
            for n in np.flatnonzero(obs["ue_mask"][b, i]):
                ue = _listed_ue(env, obs, b, i, n)
                want = [float(los_mask(city, moves[a], ue)) for a in range(N_ACTIONS)]
                np.testing.assert_array_equal(c[b, i, n], want)
                seen.update(want)
                varies |= len(set(want)) > 1
            assert np.all(c[b, i][~obs["ue_mask"][b, i]] == 0.0)
        obs, *_ = env.step(rng.integers(0, N_ACTIONS, (2, cfg.n_maps)))
    assert seen == {0.0, 1.0} and varies  # both values, and a move that changes one


def test_move_positions_are_where_the_step_puts_the_maps():
    cfg = _city()
    env = VectorEnv(cfg, num_envs=4, map_observation=True)
    env.reset(seed=2)
    rng = np.random.default_rng(5)
    for _ in range(5):
        moves = move_positions_m(env.map_positions_m, cfg, env.model.city)  # (B, M, 7, 3)
        actions = rng.integers(0, N_ACTIONS, (4, cfg.n_maps))
        _, _, _, _, info = env.step(actions)
        want = np.take_along_axis(moves, actions[..., None, None], axis=2)[:, :, 0]
        np.testing.assert_array_equal(env.map_positions_m, want)
    # the hover column is the network's own LoS test of the listed UEs
    obs = env.observe()
    hover = obs["ue_clearance"][..., -1]
    los = info["network"].los  # (B, K, M), of the positions after the last step
    for b, i in np.ndindex(4, cfg.n_maps):
        for n in np.flatnonzero(obs["ue_mask"][b, i]):
            ue = _listed_ue(env, obs, b, i, n)
            j = int(np.flatnonzero((env.ue_positions_m()[b] == ue).all(axis=1))[0])
            assert hover[b, i, n] == float(los[b, j, i])


def test_off_by_default_and_nothing_else_changes():
    cfg = _city()
    on = VectorEnv(cfg, num_envs=2, map_observation=True)
    off = VectorEnv(cfg, num_envs=2)
    assert off.map_observation is False
    obs_on, obs_off = on.reset(seed=7), off.reset(seed=7)
    rng = np.random.default_rng(1)
    for _ in range(cfg.episode_length_slots + 2):  # across an auto-reset too
        assert "ue_clearance" not in obs_off
        assert set(obs_on) == set(obs_off) | {"ue_clearance"}
        for key, value in obs_off.items():
            np.testing.assert_array_equal(obs_on[key], value, err_msg=key)
        actions = rng.integers(0, N_ACTIONS, (2, cfg.n_maps))
        obs_on, r_on, *_ = on.step(actions)
        obs_off, r_off, *_ = off.step(actions)
        np.testing.assert_array_equal(r_on, r_off)
    with pytest.raises(ValueError, match="map_observation"):
        VectorEnv(cfg, map_observation=1)


def _observe_peak_bytes(env: VectorEnv) -> int:
    tracemalloc.start()
    try:
        env.observe()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_env_bytes_covers_the_clearance_it_allocates():
    cfg, b = _city(), 64
    on = VectorEnv(cfg, num_envs=b, map_observation=True)
    off = VectorEnv(cfg, num_envs=b)
    on.reset(seed=0), off.reset(seed=0)
    on.observe()  # compilations outside the count
    measured = _observe_peak_bytes(on) - _observe_peak_bytes(off)
    extra = env_bytes(cfg, b, map_observation=True) - env_bytes(cfg, b)
    assert measured <= extra <= 5 * measured
    wide = cfg.replace(**{"observation.max_neighbour_ues": 30})
    assert env_bytes(wide, b, map_observation=True) - env_bytes(wide, b) > extra


def test_gym_view_exposes_clearance_over_every_ue_slot():
    cfg = _city()
    env = MapoptGymEnv(cfg, map_observation=True)
    plain = MapoptGymEnv(cfg)
    obs, _ = env.reset(seed=3)
    assert "ue_clearance" not in plain.reset(seed=3)[0]
    assert "ue_clearance" not in plain.observation_space.spaces
    city = env.core.model.city
    for _ in range(2):
        assert env.observation_space.contains(obs)
        c = obs["ue_clearance"]
        assert c.shape == (cfg.n_maps, cfg.ue_capacity, N_ACTIONS)
        ues, mask = obs["ue_positions_m"], obs["ue_mask"].astype(bool)
        true_ues = env.core.ue_positions_m()[0]
        for i in range(cfg.n_maps):
            moves = _moves_brute_force(env.core.map_positions_m[0, i], cfg, city)
            for j in range(cfg.ue_capacity):
                want = [float(mask[j] and los_mask(city, moves[a], true_ues[j])) for a in range(7)]
                np.testing.assert_array_equal(c[i, j], want)
        assert np.all(c[:, ~mask] == 0.0) and ues.shape[0] == cfg.ue_capacity
        obs, *_ = env.step(np.full(cfg.n_maps, 6))


# -- the learned side ------------------------------------------------------------------


def _map_model(**changes):
    from learned.model import ActorCritic, ModelConfig

    cfg = ModelConfig.for_algorithm("da-ppo", link_features=True, map_features=True, **changes)
    return ActorCritic(cfg, generator=torch.Generator().manual_seed(0))


def test_a_map_features_network_reads_the_city_clearance():
    from learned.model import ModelConfig, flatten_obs

    model = _map_model()
    assert model.cfg.obs_keys[-1] == "ue_clearance"
    assert "ue_clearance" not in ModelConfig().obs_keys
    assert sum(p.numel() for p in model.parameters()) == model.cfg.parameter_count
    env = VectorEnv(_city(), num_envs=2, map_observation=True)
    obs = env.reset(seed=0)
    flat, index, b, m = flatten_obs(obs, model.cfg.obs_keys)
    with torch.no_grad():
        logits, values = model(flat, index)
        assert logits.shape == (b * m, N_ACTIONS) and values.shape == (b * m,)
        assert bool(torch.isfinite(logits).all())
        flipped = dict(flat, ue_clearance=1.0 - flat["ue_clearance"])
        assert not torch.equal(model(flipped, index)[0], logits)  # the clearance is read
    with pytest.raises(ValueError, match="ue_clearance"):  # an env that was not asked for it
        flatten_obs(VectorEnv(_city()).reset(seed=0), model.cfg.obs_keys)
    bad = dict(obs, ue_clearance=obs["ue_clearance"][..., :4])
    with pytest.raises(ValueError, match="ue_clearance must have shape"):
        flatten_obs(bad, model.cfg.obs_keys)


def test_a_map_features_checkpoint_round_trips_and_plays_in_rollout(tmp_path):
    from learned.policy import checkpoint_digest, load_policy, make_checkpoint, save_checkpoint
    from mapopt.planning import rollout

    model, cfg = _map_model(), _city()
    ckpt = make_checkpoint(kind="policy", model=model, algo="da-ppo", scenario_config=cfg,
                           train_config={}, seed=0, updates_done=0, runs_done=0, agent_steps=0,
                           training_wall_s=0.0, final_metrics={}, commit=None)  # fmt: skip
    path = save_checkpoint(ckpt, tmp_path / "city.pt")
    raw = torch.load(path, weights_only=True)
    assert raw["model_config"]["map_features"] is True
    planner = load_policy(path)
    assert planner.model.cfg == model.cfg and planner.map_observation is True
    for key, value in model.state_dict().items():
        assert torch.equal(planner.model.state_dict()[key], value), key
    run = rollout(planner, cfg, seed=0, steps=3)  # rollout asks its env for the clearance
    assert run.sum_rate_bps.shape == (3,)
    # a checkpoint from before the field (the shipped da-ppo: no map_features key) loads
    # as a network without it, and its planner asks for no map
    from learned.policy import CHECKPOINT_DIR, SHIPPED

    shipped = torch.load(CHECKPOINT_DIR / SHIPPED["da-ppo"], weights_only=True)
    assert "map_features" not in shipped["model_config"]
    old = load_policy("da-ppo")
    assert old.model.cfg.map_features is False and old.map_observation is False
    # the same weights read without their 7 clearance inputs are refused by their shapes
    legacy = dict(raw)
    legacy["model_config"] = {k: v for k, v in raw["model_config"].items() if k != "map_features"}
    legacy["checkpoint_sha256"] = checkpoint_digest(legacy)
    torch.save(legacy, tmp_path / "legacy.pt")
    with pytest.raises(ValueError, match="do not match the architecture"):
        load_policy(tmp_path / "legacy.pt")


def test_the_city_recipe_parses_and_is_not_yet_shipped():
    from evaluation.cli import _train_config_from, build_parser
    from learned.policy import SHIPPED, SHIPPED_COMMANDS, CheckpointNotFoundError, load_policy

    assert "da-ppo-city" not in SHIPPED
    stages = [c.split()[2:] for c in SHIPPED_COMMANDS["da-ppo-city"].split(" && ")]
    first, last = (_train_config_from(build_parser().parse_args(["train", *s])) for s in stages)
    for stage in (first, last):
        assert stage.scenario_preset == "city" and stage.scenario.link.los_mode == "geometry"
        assert stage.model.map_features and stage.model.link_features
    assert last.init_from == str(first.run_dir / "policy.pt") and first.runs == 10_000
    assert last.scenario.reward.delta_mode == "none"
    with pytest.raises(CheckpointNotFoundError, match="not trained yet"):
        load_policy("da-ppo-city")


def test_one_training_update_on_the_city_with_map_features(tmp_path, capsys):
    from evaluation.cli import main

    out = tmp_path / "runs"
    argv = ["train", "--algo", "da-ppo", "--preset", "city", "--map-features", "--runs", "1",
            "--num-envs", "1", "--episode-slots", "4", "--out", str(out), "--no-progress",
            "--json"]  # fmt: skip
    assert main(argv) == 0
    raw = torch.load(out / "da-ppo-seed0" / "policy.pt", weights_only=True)
    assert raw["model_config"]["map_features"] is True and raw["updates_done"] == 1
    assert raw["train_config"]["scenario_preset"] == "city"
    assert '"preset": "city"' in capsys.readouterr().out


def test_the_training_memory_estimate_counts_the_clearance():
    from learned.model import ModelConfig
    from learned.train import TrainConfig, rollout_memory_bytes

    base = TrainConfig(runs=16, scenario=_city(), model=ModelConfig(link_features=True))
    with_map = TrainConfig(
        runs=16, scenario=_city(), model=ModelConfig(link_features=True, map_features=True)
    )
    steps = 16 * base.scenario.episode_length_slots * base.scenario.n_maps
    # 7 float32 per listed UE and agent-step, held twice while the rollout is stacked
    extra = rollout_memory_bytes(with_map) - rollout_memory_bytes(base)
    assert extra == steps * 2 * 4 * N_ACTIONS * base.scenario.observation.max_neighbour_ues
