"""The learned agents: attention encoders, PPO loss, training, checkpoints, planner, CLI."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import math
import signal

import numpy as np
import pytest
import torch

from learned.model import ActorCritic, MessageEncoder, ModelConfig, flatten_obs, masked_attention
from learned.policy import (
    CHECKPOINT_DIR,
    LearnedPlanner,
    load_checkpoint,
    load_policy,
    policy_from_checkpoint,
)
from learned.ppo import PPOConfig, gae, ppo_loss
from learned.train import TrainConfig, metric_columns, resume_config, train
from mapopt import ScenarioConfig
from mapopt.env import VectorEnv
from mapopt.planning import Planner, rollout

TIMING = {"wall_s", "rollout_s", "update_s"}


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _no_timing(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def _tiny(tmp_path, name="run", **kw) -> TrainConfig:
    base = dict(
        runs=4,
        num_envs=2,
        scenario=ScenarioConfig(episode_length_slots=6),
        out_dir=str(tmp_path),
        run_name=name,
        progress=False,
        checkpoint_every=1,
    )
    base.update(kw)
    return TrainConfig(**base)


def _resealed(ckpt):
    """``ckpt`` with both checksums recomputed, so that a test edit reaches the checks
    behind them (an edit alone is refused by the checksum first)."""
    from learned.policy import checkpoint_digest, tensors_digest

    ckpt["tensors_sha256"] = tensors_digest(ckpt)
    ckpt["checkpoint_sha256"] = checkpoint_digest(ckpt)
    return ckpt


def _obs_batch(seed=0, b=3, **changes):
    env = VectorEnv(ScenarioConfig().replace(**changes), num_envs=b)
    return env.reset(seed=seed)


# -- attention ---------------------------------------------------------------------------


def _encoder_inputs(n=5, k=7, seed=0):
    g = torch.Generator().manual_seed(seed)
    own = torch.rand(n, 3, generator=g)
    rel = torch.randn(n, k, 3, generator=g)
    mask = torch.rand(n, k, generator=g) > 0.3
    mask[:, 0] = True
    return own, rel, mask


@pytest.mark.parametrize("activation", ["relu", "tanh", "none"])
def test_attention_is_invariant_to_neighbour_order(activation):
    torch.manual_seed(0)  # test-local: module init only
    enc = MessageEncoder(ModelConfig(encoder_activation=activation, embed_dim=16))
    own, rel, mask = _encoder_inputs()
    out = enc(own, rel, mask)
    perm = torch.randperm(rel.shape[1], generator=torch.Generator().manual_seed(1))
    assert torch.allclose(enc(own, rel[:, perm], mask[:, perm]), out, atol=1e-6)


def test_masked_neighbours_have_no_influence():
    torch.manual_seed(0)
    enc = MessageEncoder(ModelConfig(embed_dim=16, encoder_layers=2))
    own, rel, mask = _encoder_inputs()
    out = enc(own, rel, mask)
    changed = torch.where(mask[..., None], rel, torch.randn_like(rel) * 100.0)
    assert torch.equal(enc(own, changed, mask), out)
    # dropping the masked rows altogether (a smaller neighbourhood) gives the same vector
    row = 0
    keep = mask[row]
    alone = enc(own[row : row + 1], rel[row : row + 1, keep], mask[row : row + 1, keep])
    assert torch.allclose(alone, out[row : row + 1], atol=1e-6)


@pytest.mark.parametrize("size", [0, 1, 3, 40])
def test_attention_works_for_any_neighbourhood_size(size):
    torch.manual_seed(0)
    enc = MessageEncoder(ModelConfig(embed_dim=8))
    own = torch.rand(4, 3)
    rel = torch.randn(4, size, 3)
    mask = torch.ones(4, size, dtype=torch.bool)
    out = enc(own, rel, mask)
    assert out.shape == (4, 8) and torch.isfinite(out).all()
    if size == 0:
        assert torch.equal(out, torch.zeros(4, 8))


def test_all_masked_neighbourhood_gives_zero_and_finite_gradients():
    q = torch.randn(2, 4, requires_grad=True)
    k = torch.randn(2, 3, 4, requires_grad=True)
    v = torch.randn(2, 3, 4, requires_grad=True)
    mask = torch.tensor([[False, False, False], [True, False, True]])
    out = masked_attention(q, k, v, mask)
    assert torch.equal(out[0], torch.zeros(4))
    out.sum().backward()
    assert all(torch.isfinite(t.grad).all() for t in (q, k, v))
    # the one real row's weights are a softmax over its two real neighbours
    w = torch.softmax((q[1] @ k[1, [0, 2]].T) / 2.0, dim=-1)
    assert torch.allclose(out[1], w @ v[1, [0, 2]], atol=1e-6)


def test_sa_ppo_ignores_map_messages_and_da_ppo_uses_them():
    obs = _obs_batch()
    flat, index, _, _ = flatten_obs(obs)
    moved = dict(flat)
    moved["map_relative_m"] = flat["map_relative_m"] + 30.0
    for algo, uses in (("sa-ppo", False), ("da-ppo", True)):
        model = ActorCritic(
            ModelConfig.for_algorithm(algo), generator=torch.Generator().manual_seed(0)
        )
        a, _ = model(flat, index)
        b, _ = model(moved, index)
        assert torch.equal(a, b) != uses


def test_model_handles_empty_neighbourhoods_from_the_env():
    obs = _obs_batch(**{"observation.max_neighbour_maps": 0, "observation.max_neighbour_ues": 0})
    assert obs["ue_relative_m"].shape[2] == 0 and obs["map_relative_m"].shape[2] == 0
    model = ActorCritic(ModelConfig(), generator=torch.Generator().manual_seed(0))
    logits, values = model(*flatten_obs(obs)[:2])
    assert torch.isfinite(logits).all() and torch.isfinite(values).all()


def test_single_map_has_no_map_neighbours_and_still_acts():
    cfg = ScenarioConfig(n_maps=1, n_clusters=1)
    model = ActorCritic(ModelConfig(), generator=torch.Generator().manual_seed(0))
    planner = LearnedPlanner(model, "da-ppo", cfg)
    run = rollout(planner, cfg, seed=0, steps=3)
    assert run.violations.sum() == 0


def test_independent_parameters_route_each_agent_to_its_network():
    cfg = ModelConfig(shared_parameters=False, n_agents=3)
    model = ActorCritic(cfg, generator=torch.Generator().manual_seed(0))
    obs = _obs_batch()
    flat, index, b, m = flatten_obs(obs)
    logits, _ = model(flat, index)
    same = {k: v[:1].expand(3, *v.shape[1:]) for k, v in flat.items()}  # one obs, 3 agents
    out, _ = model(same, torch.arange(3))
    assert not torch.allclose(out[0], out[1])
    single, _ = model.agents[1]({k: v[1:2] for k, v in flat.items()})
    assert torch.allclose(logits[1:2], single)
    with pytest.raises(ValueError, match="agent_index"):
        model(flat)


# -- link features (ModelConfig.link_features) ------------------------------------------------


def _link_model(algo="da-ppo", seed=0):
    cfg = ModelConfig.for_algorithm(algo, link_features=True, embed_dim=32)
    return ActorCritic(cfg, generator=torch.Generator().manual_seed(seed))


def _stepped_obs(b=3, steps=3, **changes):
    """Observations after a few slots, so that the serving flags and loads are set."""
    env = VectorEnv(ScenarioConfig().replace(**changes), num_envs=b)
    obs = env.reset(seed=1)
    for _ in range(steps):
        obs, *_ = env.step(np.full((b, env.n_agents), 6))
    assert obs["ue_link"][..., 1:].any() and obs["own_load"].any()
    return obs


def test_link_model_reads_the_link_state_and_the_paper_model_ignores_it():
    model = _link_model()
    keys = model.cfg.obs_keys
    assert keys[-3:] == ("ue_link", "map_load", "own_load")
    flat, index, _, _ = flatten_obs(_stepped_obs(), keys)
    base, _ = model(flat, index)
    for key in ("ue_link", "map_load", "own_load"):
        changed = dict(flat)
        changed[key] = 1.0 - flat[key]
        assert not torch.allclose(model(changed, index)[0], base), key
    with pytest.raises(ValueError, match="ue_link"):
        flatten_obs({k: v for k, v in _obs_batch().items() if k != "ue_link"}, keys)
    paper = ActorCritic(ModelConfig(), generator=torch.Generator().manual_seed(0))
    assert "ue_link" not in paper.cfg.obs_keys
    pflat, pindex, _, _ = flatten_obs(_stepped_obs())
    assert set(pflat) == set(paper.cfg.obs_keys)
    # handed the link state anyway, the paper network's outputs do not change
    plain, _ = paper(pflat, pindex)
    changed = {**flat, **{k: 1.0 - flat[k] for k in ("ue_link", "map_load", "own_load")}}
    assert torch.equal(paper(changed, pindex)[0], plain)


@pytest.mark.parametrize("algo", ["da-ppo", "sa-ppo"])
def test_link_model_is_invariant_to_neighbour_order_and_ignores_padded_rows(algo):
    model = _link_model(algo)
    obs = _stepped_obs(**{"observation.max_neighbour_ues": 30})  # K = 25: 5 padded rows
    flat, index, _, _ = flatten_obs(obs, model.cfg.obs_keys)
    assert not flat["ue_mask"].all()
    base, base_v = model(flat, index)
    g = torch.Generator().manual_seed(3)
    perm_u = torch.randperm(flat["ue_mask"].shape[1], generator=g)
    perm_m = torch.randperm(flat["map_mask"].shape[1], generator=g)
    moved = dict(flat)
    for key in ("ue_relative_m", "ue_mask", "ue_link"):
        moved[key] = flat[key][:, perm_u]
    for key in ("map_relative_m", "map_mask", "map_load"):
        moved[key] = flat[key][:, perm_m]
    logits, values = model(moved, index)
    assert torch.allclose(logits, base, atol=1e-5) and torch.allclose(values, base_v, atol=1e-5)
    padded = dict(flat)
    pad = ~flat["ue_mask"]
    padded["ue_link"] = torch.where(
        pad[..., None], torch.rand(flat["ue_link"].shape, generator=g), flat["ue_link"]
    )
    assert torch.equal(model(padded, index)[0], base)


def test_link_model_handles_empty_neighbourhoods_and_a_single_map():
    obs = _obs_batch(**{"observation.max_neighbour_maps": 0, "observation.max_neighbour_ues": 0})
    assert obs["ue_link"].shape[2:] == (0, 4) and obs["map_load"].shape[2] == 0
    model = _link_model()
    logits, values = model(*flatten_obs(obs, model.cfg.obs_keys)[:2])
    assert torch.isfinite(logits).all() and torch.isfinite(values).all()
    cfg = ScenarioConfig(n_maps=1, n_clusters=1)
    run = rollout(LearnedPlanner(model, "da-ppo", cfg), cfg, seed=0, steps=3)
    assert run.violations.sum() == 0


def test_link_model_checkpoint_round_trip(tmp_path):
    result = train(
        _tiny(
            tmp_path, "link", runs=2, model=ModelConfig.for_algorithm("da-ppo", link_features=True)
        )
    )
    raw = torch.load(result.policy_path, weights_only=True)
    assert raw["model_config"]["link_features"] is True
    planner = load_policy(result.policy_path)
    again = policy_from_checkpoint(load_checkpoint(result.checkpoint_path))
    obs = _stepped_obs(b=4)
    assert np.array_equal(planner.act_batch(obs), again.act_batch(obs))
    env = VectorEnv(ScenarioConfig(), num_envs=2)
    from mapopt.planning import planner_state

    obs = env.reset(seed=3)
    for _ in range(2):
        obs, *_ = env.step(planner.act_batch(obs))
    batch = planner.act_batch(obs)
    for i in range(2):
        planner.reset(planner_state(env, i, obs), np.random.default_rng(0))
        assert np.array_equal(planner.act(planner_state(env, i, obs)), batch[i])
    # a checkpoint without the link fields (the shipped paper agents) still loads as such
    ckpt = torch.load(result.policy_path, weights_only=True)
    del ckpt["model_config"]["link_features"]
    path = tmp_path / "no_field.pt"
    torch.save(_resealed(ckpt), path)
    with pytest.raises(ValueError, match="do not match the architecture"):
        load_policy(path)


def test_model_config_validation_names_the_field():
    with pytest.raises(ValueError, match="encoder_activation"):
        ModelConfig(encoder_activation="gelu")
    with pytest.raises(ValueError, match="length_scale_m"):
        ModelConfig(length_scale_m=0.0)
    with pytest.raises(ValueError, match="n_agents"):
        ModelConfig(shared_parameters=False)
    assert ModelConfig.from_dict(ModelConfig().to_dict()) == ModelConfig()
    with pytest.raises(ValueError, match="embed_dim='16' is invalid: must be an integer"):
        ModelConfig(embed_dim="16")
    with pytest.raises(ValueError, match="link_features"):
        ModelConfig(link_features="yes")
    with pytest.raises(ValueError, match="hidden_sizes"):
        ModelConfig(hidden_sizes=(64, 0))
    cfg = ModelConfig(embed_dim=np.int64(16), hidden_sizes=[32, np.int32(8)])
    assert cfg.embed_dim == 16 and cfg.hidden_sizes == (32, 8)
    assert cfg == ModelConfig(embed_dim=16, hidden_sizes=(32, 8))


# -- PPO loss -------------------------------------------------------------------------------

NEW_LOGP = [math.log(0.5), math.log(0.2), math.log(0.9), math.log(0.1)]
OLD_LOGP = [math.log(0.4), math.log(0.4), math.log(0.3), math.log(0.3)]
ADV = [1.0, -2.0, 0.5, -1.0]
NEW_V = [0.5, -1.0, 2.0, 0.0]
OLD_V = [0.0, 0.0, 0.0, 0.0]
RET = [1.0, -0.5, 0.2, 3.0]
ENT = [1.0, 1.2, 0.8, 1.0]
ASYM = PPOConfig.reading("asymmetric")


def _loss(cfg):
    t = [torch.tensor(x, dtype=torch.float64) for x in (NEW_LOGP, OLD_LOGP, ADV, NEW_V, OLD_V)]
    return ppo_loss(*t, torch.tensor(RET, dtype=torch.float64), torch.tensor(ENT), cfg)


def _hand(lo, hi, dual=None, vclip=None, ent_coef=0.01, v_coef=0.5):
    # ratios 1.25, 0.5, 3.0, 1/3
    terms = []
    for nl, ol, a in zip(NEW_LOGP, OLD_LOGP, ADV, strict=True):
        r = math.exp(nl - ol)
        t = min(r * a, min(max(r, 1 - lo), 1 + hi) * a)
        if dual is not None and a < 0:
            t = max(t, dual * a)
        terms.append(t)
    pol = -sum(terms) / 4
    errs = []
    for v, vo, g in zip(NEW_V, OLD_V, RET, strict=True):
        e = (v - g) ** 2
        if vclip is not None:
            e = max(e, (vo + min(max(v - vo, -vclip), vclip) - g) ** 2)
        errs.append(e)
    val = 0.5 * sum(errs) / 4
    return pol + v_coef * val - ent_coef * sum(ENT) / 4, pol, val


@pytest.mark.parametrize(
    "cfg, hand",
    [
        (ASYM, dict(lo=0.01, hi=0.5)),  # the paper's asymmetric reading [0.99, 1.5]
        (PPOConfig(), dict(lo=0.2, hi=0.2)),  # the default: standard 0.2
        (PPOConfig.reading("asymmetric", dual_clip=3.0), dict(lo=0.01, hi=0.5, dual=3.0)),
        (PPOConfig.reading("policy_value"), dict(lo=0.01, hi=0.01, vclip=0.5)),
        (PPOConfig(dual_clip=2.0, value_clip=0.3), dict(lo=0.2, hi=0.2, dual=2.0, vclip=0.3)),
    ],
)
def test_ppo_loss_matches_a_hand_computation(cfg, hand):
    loss, stats = _loss(cfg)
    total, pol, val = _hand(**hand)
    assert float(loss) == pytest.approx(total, rel=1e-6)
    assert float(stats["policy_loss"]) == pytest.approx(pol, rel=1e-6)
    assert float(stats["value_loss"]) == pytest.approx(val, rel=1e-6)


def test_ppo_loss_numbers_of_the_asymmetric_clip_by_hand():
    # ratios (1.25, 0.5, 3, 1/3) x A (1, -2, 0.5, -1); clip [0.99, 1.5]:
    # min(1.25, 1.25) = 1.25; min(-1, -1.98) = -1.98; min(1.5, 0.75) = 0.75;
    # min(-1/3, -0.99) = -0.99  ->  policy loss = -(1.25 - 1.98 + 0.75 - 0.99) / 4
    _, stats = _loss(ASYM)
    assert float(stats["policy_loss"]) == pytest.approx(0.2425, rel=1e-9)
    assert float(stats["clip_frac"]) == pytest.approx(0.75)  # only 1.25 is inside
    # the dual clip binds where a large ratio meets a negative advantage: rho = 3, A = -0.5
    # gives min(-1.5, 1.5 * -0.5) = -1.5, lifted by c = 2 to max(-1.5, 2 * -0.5) = -1.0
    one = [torch.tensor([x], dtype=torch.float64) for x in (math.log(0.9), math.log(0.3), -0.5)]
    zero = torch.zeros(1, dtype=torch.float64)
    args = (*one, zero, zero, zero, zero)
    dual = PPOConfig.reading("asymmetric", dual_clip=2.0)
    assert float(ppo_loss(*args, ASYM)[1]["policy_loss"]) == pytest.approx(1.5)
    assert float(ppo_loss(*args, dual)[1]["policy_loss"]) == pytest.approx(1.0)
    # value clip 0.5: V = (0.5, -1, 2, 0) vs G = (1, -0.5, 0.2, 3), V_old = 0:
    # errs max((V-G)^2, (clip(V, -0.5, 0.5) - G)^2) = (0.25, 0.25, 3.24, 9) -> 0.5 * 12.74 / 4
    _, vc = _loss(PPOConfig(value_clip=0.5))
    assert float(vc["value_loss"]) == pytest.approx(0.5 * 12.74 / 4, rel=1e-9)


def test_gae_by_hand_with_a_bootstrapped_truncation():
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [1.0], [0.0]])
    nxt = torch.tensor([[1.0], [0.0], [4.0]])  # last: value of the final observation
    end = torch.tensor([[False], [False], [True]])
    adv, ret = gae(r, v, nxt, end, gamma=0.5, lam=0.5)
    d = [1.0 + 0.5 * 1.0 - 0.5, 0.0 + 0.5 * 0.0 - 1.0, 2.0 + 0.5 * 4.0 - 0.0]
    a2 = d[2]
    a1 = d[1] + 0.25 * a2
    a0 = d[0] + 0.25 * a1
    assert adv[:, 0].tolist() == pytest.approx([a0, a1, a2])
    assert torch.allclose(ret, adv + v)


def test_ppo_config_validation_names_the_field():
    for field, value in [
        ("learning_rate", 0.0),
        ("gamma", 1.0),
        ("clip_low", 1.0),
        ("dual_clip", 1.0),
        ("value_clip", -0.1),
        ("epochs", 0),
        ("minibatch_size", 0),
        ("normalize_advantages", 1),
    ]:
        with pytest.raises(ValueError, match=field):
            PPOConfig(**{field: value})
    with pytest.raises(ValueError, match="reading"):
        PPOConfig.reading("symmetric")
    with pytest.raises(ValueError, match="learning_rate='1e-3' is invalid: must be a finite"):
        PPOConfig(learning_rate="1e-3")
    with pytest.raises(ValueError, match="anneal_lr"):
        PPOConfig(anneal_lr=np.int64(1))
    ppo = PPOConfig(learning_rate=np.float32(0.5), epochs=np.int64(2), anneal_lr=np.bool_(False))
    assert (ppo.learning_rate, ppo.epochs, ppo.anneal_lr) == (0.5, 2, False)
    assert type(ppo.epochs) is int and type(ppo.anneal_lr) is bool
    assert PPOConfig.from_dict(PPOConfig().to_dict()) == PPOConfig()


# -- training -------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("link_features", [False, True])
def test_short_training_run_improves_the_reward(tmp_path, link_features):
    cfg = TrainConfig(
        model=ModelConfig(link_features=link_features),
        runs=200,
        num_envs=8,
        seed=0,
        scenario=ScenarioConfig(episode_length_slots=50),
        ppo=PPOConfig.reading("standard", learning_rate=1e-3, anneal_lr=False),
        team_reward=0.0,
        out_dir=str(tmp_path),
        progress=False,
        checkpoint_every=100,
    )
    result = train(cfg)
    rows = _rows(result.metrics_path)
    assert [int(r["update"]) for r in rows] == list(range(1, 26))
    reward = np.array([float(r["reward_mean"]) for r in rows])
    dist = np.array([float(r["final_target_distance_m"]) for r in rows])
    assert reward[-3:].mean() > reward[:3].mean() + 0.05, reward
    assert dist[-3:].mean() < dist[:3].mean() - 10.0, dist
    assert result.runs_done == 200 and result.agent_steps == 200 * 50 * 3


def test_metrics_csv_columns_and_run_naming(tmp_path):
    cfg = _tiny(tmp_path, run_name=None, algo="sa-ppo", seed=7, runs=5)
    assert cfg.name == "sa-ppo-seed7"
    result = train(cfg)
    assert result.run_dir == tmp_path / "sa-ppo-seed7"
    rows = _rows(result.metrics_path)
    assert list(rows[0]) == metric_columns(3)
    for col in ("reward_agent_2", "delta_agent_0", "sum_rate_mbps", "coverage", "clip_frac"):
        assert col in rows[0]
    # 5 runs in batches of 2: 2 + 2 + 1
    assert [int(r["runs_done"]) for r in rows] == [2, 4, 5]
    with pytest.raises(ValueError, match="exists"):
        train(cfg)  # would overwrite the run


def test_learning_rate_decays_linearly_and_team_reward_mixes(tmp_path):
    rows = _rows(train(_tiny(tmp_path, "lr", runs=8)).metrics_path)
    lr = [float(r["learning_rate"]) for r in rows]
    assert lr == pytest.approx([1e-3, 7.5e-4, 5e-4, 2.5e-4])
    rows = _rows(train(_tiny(tmp_path, "flat", ppo=PPOConfig(anneal_lr=False))).metrics_path)
    assert {float(r["learning_rate"]) for r in rows} == {1e-3}

    from learned.train import collect_runs

    cfg = ScenarioConfig(episode_length_slots=4)
    model = ActorCritic(ModelConfig(), generator=torch.Generator().manual_seed(0))
    out = {}
    for w in (0.0, 0.5, 1.0):
        env = VectorEnv(cfg, 2, auto_reset=False)
        roll, metrics = collect_runs(model, env, 11, torch.Generator().manual_seed(0), True, w)
        out[w] = roll["reward"].view(4, 2, 3)
    own, team = out[0.0], out[0.0].mean(dim=2, keepdim=True)
    assert torch.allclose(out[1.0], team.expand_as(own))
    assert torch.allclose(out[0.5], 0.5 * own + 0.5 * team)


def test_training_is_seeded_and_leaves_global_rng_alone(tmp_path):
    torch.manual_seed(123)
    before = torch.get_rng_state()
    np_before = np.random.get_state()[1].copy()  # noqa: NPY002 (the global state must stay)
    a = train(_tiny(tmp_path, "a"))
    b = train(_tiny(tmp_path, "b"))
    assert torch.equal(torch.get_rng_state(), before)
    assert np.array_equal(np.random.get_state()[1], np_before)  # noqa: NPY002
    assert _no_timing(_rows(a.metrics_path)) == _no_timing(_rows(b.metrics_path))
    c = train(_tiny(tmp_path, "c", seed=1))
    assert _no_timing(_rows(c.metrics_path)) != _no_timing(_rows(a.metrics_path))


def test_resume_continues_the_same_curve(tmp_path):
    # extending a finished run to more runs: with a constant learning rate the
    # schedule does not depend on the total, so the curve is the longer run's
    flat = PPOConfig(anneal_lr=False)
    full = train(_tiny(tmp_path, "full", runs=8, ppo=flat))
    part = train(_tiny(tmp_path, "part", runs=4, ppo=flat))
    assert len(_rows(part.metrics_path)) == 2
    resumed = train(resume_config(part.checkpoint_path, runs=8, progress=False))
    rows = _rows(resumed.metrics_path)
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4]
    wall = [float(r["wall_s"]) for r in rows]
    assert wall == sorted(wall)
    assert _no_timing(rows) == _no_timing(_rows(full.metrics_path))
    assert resumed.runs_done == 8 and resumed.updates_done == 4
    a = torch.load(full.policy_path, weights_only=True)["model_state"]
    b = torch.load(resumed.policy_path, weights_only=True)["model_state"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_drops_rows_written_after_the_checkpoint(tmp_path):
    run = train(_tiny(tmp_path, "r", runs=6, checkpoint_every=2))
    # pretend the last checkpoint was taken at update 2 and the run then crashed
    ckpt = torch.load(run.checkpoint_path, weights_only=True)
    assert ckpt["updates_done"] == 3
    early = train(_tiny(tmp_path, "early", runs=4))
    import shutil

    shutil.copy(early.checkpoint_path, run.checkpoint_path)
    resumed = train(resume_config(run.checkpoint_path, runs=6, progress=False))
    rows = _rows(resumed.metrics_path)
    assert [int(r["update"]) for r in rows] == [1, 2, 3]


def test_resume_rejects_a_changed_setting(tmp_path):
    part = train(_tiny(tmp_path, "p"))
    with pytest.raises(ValueError, match="cannot change"):
        resume_config(part.checkpoint_path, seed=3)
    cfg = resume_config(part.checkpoint_path, progress=False)

    bad = dataclasses.replace(cfg, ppo=PPOConfig(learning_rate=5e-4))
    with pytest.raises(ValueError, match="ppo differs"):
        train(bad)
    with pytest.raises(ValueError, match="training checkpoint"):
        resume_config(part.policy_path)


def test_init_from_starts_from_the_weights_and_records_them(tmp_path):
    base = train(_tiny(tmp_path, "base"))
    base_ckpt = load_checkpoint(base.policy_path)
    still = PPOConfig(learning_rate=1e-9)  # Adam moves each weight by about lr per step
    cfg = _tiny(tmp_path, "tuned", init_from=str(base.policy_path), ppo=still)
    tuned = train(cfg)
    ckpt = load_checkpoint(tuned.policy_path)
    fresh = load_checkpoint(train(_tiny(tmp_path, "fresh", ppo=still)).policy_path)

    def close(a, b):
        return all(torch.allclose(a[k], b[k], rtol=0, atol=1e-6) for k in a)

    # the run started from the loaded weights, not from the seeded initialisation
    assert close(ckpt["model_state"], base_ckpt["model_state"])
    assert not close(fresh["model_state"], base_ckpt["model_state"])
    assert ckpt["train_config"]["init_from"] == str(base.policy_path)
    assert ckpt["train_config"]["init_tensors_sha256"] == base_ckpt["tensors_sha256"]
    # a fresh run: its own counters and curve, not the base run's
    assert ckpt["updates_done"] == len(_rows(tuned.metrics_path)) == cfg.updates
    # resuming the fine-tuned run continues its own checkpoint
    resumed = train(resume_config(tuned.checkpoint_path, runs=cfg.runs + 2, progress=False))
    assert resumed.updates_done == cfg.updates + 1


def test_init_from_refuses_another_architecture(tmp_path):
    sa = train(_tiny(tmp_path, "sa", algo="sa-ppo"))
    with pytest.raises(ValueError, match="init_from.*model_config differs"):
        train(_tiny(tmp_path, "da", init_from=str(sa.policy_path)))
    with pytest.raises(FileNotFoundError):
        train(_tiny(tmp_path, "none", init_from=str(tmp_path / "missing.pt")))
    with pytest.raises(ValueError, match="init_tensors_sha256"):
        _tiny(tmp_path, "x", init_tensors_sha256="ab" * 32)  # names weights it never loaded


def test_keyboard_interrupt_checkpoints_the_last_finished_update(tmp_path, monkeypatch):
    import importlib

    lt = importlib.import_module("learned.train")

    real = lt.ppo_update
    calls = {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(lt, "ppo_update", flaky)
    result = train(_tiny(tmp_path, "int", runs=8))
    assert result.interrupted and result.updates_done == 1 and result.runs_done == 2
    assert len(_rows(result.metrics_path)) == 1
    assert load_checkpoint(result.checkpoint_path, kind="training")["updates_done"] == 1
    monkeypatch.setattr(lt, "ppo_update", real)
    resumed = train(resume_config(result.checkpoint_path, progress=False))
    full = train(_tiny(tmp_path, "ref", runs=8))
    assert _no_timing(_rows(resumed.metrics_path)) == _no_timing(_rows(full.metrics_path))


def test_train_config_validation_names_the_field():
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(algo="ppo")
    with pytest.raises(ValueError, match="runs"):
        TrainConfig(runs=0)
    with pytest.raises(ValueError, match="model.use_map_attention"):
        TrainConfig(algo="sa-ppo", model=ModelConfig())
    with pytest.raises(ValueError, match="model.n_agents"):
        TrainConfig(model=ModelConfig(shared_parameters=False, n_agents=2))
    cfg = TrainConfig(algo="sa-ppo", ppo=PPOConfig.reading("standard"))
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="num_envs='4' is invalid"):
        TrainConfig(num_envs="4")
    with pytest.raises(ValueError, match="team_reward"):
        TrainConfig(team_reward=True)
    with pytest.raises(ValueError, match="run_name"):
        TrainConfig(run_name="a/b")
    from pathlib import Path

    cfg = TrainConfig(runs=np.int64(8), num_envs=np.int32(4), out_dir=Path("x") / "y")
    assert (cfg.runs, cfg.num_envs, cfg.updates, cfg.out_dir) == (8, 4, 2, str(Path("x/y")))


# -- rollout blocks and the ray backend -------------------------------------------------------


def _weights(result):
    return torch.load(result.policy_path, weights_only=True)["model_state"]


def _same_weights(a, b):
    return set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a)


def _same_raw(a, b):
    if set(a) != set(b):
        return False
    for k in a:
        if k == "obs":
            if not all(torch.equal(a[k][o], b[k][o]) for o in a[k]):
                return False
        elif isinstance(a[k], torch.Tensor):
            if not torch.equal(a[k], b[k]):
                return False
        elif not np.array_equal(a[k], b[k]):
            return False
    return True


def test_rollout_blocks_do_not_depend_on_how_they_are_split():
    from learned.train import _BlockPlayer, _concat_raw, block_sizes

    scen = ScenarioConfig(episode_length_slots=5)
    model = ActorCritic(ModelConfig(), generator=torch.Generator().manual_seed(1))
    state = model.state_dict()
    blocks = list(enumerate(block_sizes(5, 2)))
    assert blocks == [(0, 2), (1, 2), (2, 1)]
    whole = _BlockPlayer(scen, model, 7, True).play(None, 3, blocks)
    # fresh players (as the Ray actors are) given the weights, in other groupings
    for split in ([[0], [1], [2]], [[0, 1], [2]], [[0], [1, 2]]):
        parts = [
            _BlockPlayer(scen, ModelConfig(), 7, True).play(state, 3, [blocks[i] for i in g])
            for g in split
        ]
        assert _same_raw(_concat_raw(parts), whole), split
    assert whole["reward"].shape == (5, 5, 3) and whole["action"].shape == (5, 15)
    other = _BlockPlayer(scen, model, 7, True).play(None, 4, blocks)  # another update
    assert not np.array_equal(other["reward"], whole["reward"])


def test_rollout_block_mode_is_seeded_and_leaves_the_default_alone(tmp_path):
    torch.manual_seed(5)
    before = torch.get_rng_state()
    a = train(_tiny(tmp_path, "a", rollout_block=1))
    b = train(_tiny(tmp_path, "b", rollout_block=1))
    assert torch.equal(torch.get_rng_state(), before)
    assert _no_timing(_rows(a.metrics_path)) == _no_timing(_rows(b.metrics_path))
    assert _same_weights(_weights(a), _weights(b))
    shared = train(_tiny(tmp_path, "shared"))  # one VectorEnv and one generator: other numbers
    assert _no_timing(_rows(shared.metrics_path)) != _no_timing(_rows(a.metrics_path))
    assert TrainConfig().rollout_block is None and TrainConfig().backend == "local"


def test_backend_settings_are_validated():
    with pytest.raises(ValueError, match="backend='spark' is invalid"):
        TrainConfig(backend="spark")
    with pytest.raises(ValueError, match="address='auto' is invalid: must be None with backend"):
        TrainConfig(address="auto")
    with pytest.raises(ValueError, match="address=' ' is invalid"):
        TrainConfig(backend="ray", address=" ")
    with pytest.raises(ValueError, match="rollout_workers=0 is invalid"):
        TrainConfig(backend="ray", rollout_workers=0)
    with pytest.raises(ValueError, match="rollout_block=0 is invalid"):
        TrainConfig(rollout_block=0)
    from learned.train import DEFAULT_ROLLOUT_BLOCK

    cfg = TrainConfig(backend="ray", address="auto", rollout_workers=3)
    assert cfg.rollout_block == DEFAULT_ROLLOUT_BLOCK
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    old = {k: v for k, v in TrainConfig().to_dict().items() if k not in ("backend",)}
    del old["rollout_block"], old["address"], old["rollout_workers"]
    assert TrainConfig.from_dict(old).rollout_block is None  # checkpoints from before


def test_ray_backend_without_ray_is_a_value_error(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ValueError, match="needs the ray package"):
        train(_tiny(tmp_path, "noray", backend="ray"))
    assert not (tmp_path / "noray").exists()


@pytest.mark.slow
def test_ray_backend_gives_the_local_result(tmp_path):
    ray = pytest.importorskip("ray")
    flat = PPOConfig(anneal_lr=False)
    # 3 envs an update in blocks of 2: blocks (2, 1) on 2 actors; resumed to 8 runs, the
    # last batch has 2
    kw = dict(runs=6, num_envs=3, rollout_block=2, ppo=flat)
    local = train(_tiny(tmp_path, "local", **kw))
    assert not ray.is_initialized()
    remote = train(_tiny(tmp_path, "ray", backend="ray", rollout_workers=2, **kw))
    assert not ray.is_initialized()  # the instance it started is shut down
    assert _no_timing(_rows(remote.metrics_path)) == _no_timing(_rows(local.metrics_path))
    assert _same_weights(_weights(remote), _weights(local))
    # a ray run resumed locally continues the local curve
    longer = train(_tiny(tmp_path, "longer", **{**kw, "runs": 8}))
    resumed = train(resume_config(remote.checkpoint_path, runs=8, backend="local", progress=False))
    assert resumed.updates_done == 3
    assert _no_timing(_rows(resumed.metrics_path)) == _no_timing(_rows(longer.metrics_path))
    assert _same_weights(_weights(resumed), _weights(longer))
    # joining a running instance: it stays up; more actors than its CPUs are refused
    ray.init(num_cpus=1, include_dashboard=False)
    try:
        with pytest.raises(ValueError, match="rollout_workers=2 is invalid: must be at most"):
            train(_tiny(tmp_path, "big", backend="ray", rollout_workers=2, **kw))
        joined = train(_tiny(tmp_path, "one", backend="ray", rollout_workers=1, **kw))
        assert ray.is_initialized()
        assert _no_timing(_rows(joined.metrics_path)) == _no_timing(_rows(local.metrics_path))
    finally:
        ray.shutdown()


# -- checkpoints and the planner ------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ckpt")
    return train(_tiny(tmp, "ck", runs=2))


def test_checkpoint_round_trip_gives_identical_actions(tiny_run):
    raw = torch.load(tiny_run.policy_path, weights_only=True)
    for key in ("seed", "runs_done", "training_wall_s", "final_metrics", "code_version"):
        assert key in raw
    assert raw["runs_done"] == 2 and raw["kind"] == "policy"
    planner = load_policy(tiny_run.policy_path)
    assert isinstance(planner, Planner) and planner.name == "da-ppo"
    obs = _obs_batch(seed=4, b=5)
    # the same weights in a fresh model give the same greedy moves
    again = policy_from_checkpoint(load_checkpoint(tiny_run.checkpoint_path))
    assert np.array_equal(planner.act_batch(obs), again.act_batch(obs))
    sampled_a = load_policy(tiny_run.policy_path, greedy=False)
    sampled_b = load_policy(tiny_run.policy_path, greedy=False)
    rng = np.random.default_rng
    assert np.array_equal(
        sampled_a.act_batch(obs, rng=rng(1)), sampled_b.act_batch(obs, rng=rng(1))
    )
    moves = planner.act_batch(obs)
    assert moves.shape == (5, 3) and moves.dtype == np.int64


def test_act_matches_act_batch_and_rollout_has_no_violations(tiny_run):
    planner = load_policy(tiny_run.policy_path)
    env = VectorEnv(ScenarioConfig(), num_envs=2)
    obs = env.reset(seed=3)
    from mapopt.planning import planner_state

    batch = planner.act_batch(obs)
    for i in range(2):
        planner.reset(planner_state(env, i, obs), np.random.default_rng(0))
        assert np.array_equal(planner.act(planner_state(env, i, obs)), batch[i])
    run = rollout(planner, ScenarioConfig(), seed=0, steps=20)
    assert run.violations.sum() == 0


def test_shared_policy_drives_any_number_of_maps(tiny_run):
    planner = load_policy(tiny_run.policy_path)
    for m in (1, 5):
        cfg = ScenarioConfig(n_maps=m)
        run = rollout(planner, cfg, seed=0, steps=3)
        assert run.map_positions_m.shape == (4, m, 3)


@pytest.mark.parametrize(
    "damage",
    ["garbage", "truncated", "not_a_checkpoint", "old_format", "missing_field"],
)
def test_damaged_checkpoint_raises_a_clear_value_error(tiny_run, tmp_path, damage):
    path = tmp_path / "bad.pt"
    data = tiny_run.policy_path.read_bytes()
    if damage == "garbage":
        path.write_bytes(b"this is not a checkpoint" * 10)
    elif damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    else:
        ckpt = torch.load(tiny_run.policy_path, weights_only=True)
        if damage == "not_a_checkpoint":
            ckpt = {"weights": torch.zeros(3)}
        elif damage == "old_format":
            ckpt["format_version"] = 0
        else:
            del ckpt["model_config"]
        torch.save(ckpt, path)
    with pytest.raises(ValueError, match="bad.pt"):
        load_policy(path)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"model_config": {"embed_dim": 64}}, "do not match the architecture"),
        ({"model_config": {"link_features": True}}, "do not match the architecture"),
        ({"model_config": {"use_map_attention": False}}, "does not match algorithm"),
        ({"model_config": {"embed_dim": -1}}, "invalid configuration"),
        ({"algo": "dqn"}, "unknown algorithm"),
    ],
)
def test_mismatched_checkpoint_raises_a_clear_value_error(tiny_run, tmp_path, change, message):
    ckpt = torch.load(tiny_run.policy_path, weights_only=True)
    for key, value in change.items():
        if isinstance(value, dict):
            ckpt[key] = {**ckpt[key], **value}
        else:
            ckpt[key] = value
    path = tmp_path / "mismatch.pt"
    torch.save(_resealed(ckpt), path)
    with pytest.raises(ValueError, match=message):
        load_policy(path)


def _flip_tensor_bytes(src, dst, record="archive/data/0", at=100):
    """Copy ``src`` with bytes inside one tensor's stored data flipped (the zip's CRC is
    left stale, as a disk error would leave it)."""
    import zipfile

    data = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as z:
        info = z.getinfo(record)
    name_len = int.from_bytes(data[info.header_offset + 26 : info.header_offset + 28], "little")
    extra_len = int.from_bytes(data[info.header_offset + 28 : info.header_offset + 30], "little")
    start = info.header_offset + 30 + name_len + extra_len
    assert info.compress_type == zipfile.ZIP_STORED and at + 4 <= info.file_size
    for i in range(at, at + 4):
        data[start + i] ^= 0xFF
    dst.write_bytes(bytes(data))


@pytest.mark.parametrize("which", ["policy", "training"])
def test_flipped_bytes_in_tensor_data_are_refused(tiny_run, tmp_path, which):
    src = tiny_run.policy_path if which == "policy" else tiny_run.checkpoint_path
    path = tmp_path / "flipped.pt"
    _flip_tensor_bytes(src, path)
    raw = torch.load(path, weights_only=True)  # torch itself reads it without a word
    assert not all(
        torch.equal(raw["model_state"][k], v)
        for k, v in torch.load(src, weights_only=True)["model_state"].items()
    )
    with pytest.raises(ValueError, match=r"flipped.pt is damaged: .*checksum"):
        load_checkpoint(path)
    if which == "policy":
        with pytest.raises(ValueError, match="flipped.pt"):
            load_policy(path)


def test_checkpoint_checksum_covers_every_tensor(tiny_run):
    from learned.policy import tensors_digest

    raw = torch.load(tiny_run.checkpoint_path, weights_only=True)
    assert raw["format_version"] == 3 and raw["tensors_sha256"] == tensors_digest(raw)
    for key in ("model_state", "optimizer_state", "torch_rng_state"):
        changed = dict(raw)
        if key == "torch_rng_state":
            changed[key] = raw[key].clone()
            changed[key][-1] ^= 1
        elif key == "model_state":
            name = next(iter(raw[key]))
            changed[key] = {**raw[key], name: raw[key][name] + 1e-6}
        else:
            state = raw[key]["state"]
            first = next(iter(state))
            changed[key] = {
                **raw[key],
                "state": {**state, first: {**state[first], "exp_avg": state[first]["exp_avg"] * 2}},
            }
        assert tensors_digest(changed) != raw["tensors_sha256"], key


@pytest.mark.parametrize("damage", ["nan", "inf", "no_checksum", "version_1"])
def test_non_finite_or_unchecked_checkpoints_are_refused(tiny_run, tmp_path, damage):
    from learned.policy import tensors_digest

    ckpt = torch.load(tiny_run.policy_path, weights_only=True)
    if damage in ("nan", "inf"):
        name = next(k for k, v in ckpt["model_state"].items() if v.is_floating_point())
        weights = ckpt["model_state"][name].clone()
        weights.view(-1)[0] = float(damage)
        ckpt["model_state"] = {**ckpt["model_state"], name: weights}
        _resealed(ckpt)  # consistent checksums: the value check catches it
        assert ckpt["tensors_sha256"] == tensors_digest(ckpt)
        message = "weights contain NaN or infinite values"
    elif damage == "no_checksum":
        del ckpt["tensors_sha256"]
        message = r"lacks checkpoint field\(s\) \['tensors_sha256'\]"
    else:  # written before checksums existed
        del ckpt["tensors_sha256"]
        ckpt["format_version"] = 1
        message = "format version 1; this code reads version 3"
    path = tmp_path / f"{damage}.pt"
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match=f"{damage}.pt.*{message}"):
        load_policy(path)


def test_cli_refuses_a_damaged_checkpoint_in_one_line(tiny_run, tmp_path, capsys):
    from evaluation.cli import main

    path = tmp_path / "flipped.pt"
    _flip_tensor_bytes(tiny_run.policy_path, path)
    argv = ["compare", "--policies", f"da-ppo:checkpoint={path}", "--runs", "1", "--steps", "2"]
    rc = main([*argv, "--out", str(tmp_path / "out"), "--no-progress", "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert str(path) in err[0] and "checksum" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "out" / "runs").exists()


def test_missing_checkpoint_is_a_file_not_found_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "nothing.pt")


@pytest.mark.parametrize("name", ["da-ppo", "sa-ppo", "da-ppo-paper", "sa-ppo-paper"])
def test_shipped_policies_load_and_plan(name):
    path = CHECKPOINT_DIR / f"{name}.pt"
    assert path.is_file(), f"{path} is not shipped"
    raw = torch.load(path, weights_only=True)
    algo = name.removesuffix("-paper")
    # the shipped recipe reads the link state on moving UEs and is fine-tuned on the
    # sum-rate alone from a first stage's weights; the paper-faithful agents are neither
    recipe = not name.endswith("-paper")
    runs = 3_200 if recipe else 10_000
    assert raw["algo"] == algo and raw["runs_done"] == runs and raw["kind"] == "policy"
    assert raw["model_config"].get("link_features", False) == recipe
    mobility = raw["scenario_config"]["mobility"]["model"]
    assert mobility == ("group_random_waypoint" if recipe else "static")
    delta_mode = raw["scenario_config"]["reward"]["delta_mode"]
    assert delta_mode == ("none" if recipe else "gompertz")
    started = raw["train_config"].get("init_tensors_sha256")
    assert (started is not None and started != raw["tensors_sha256"]) == recipe
    # the metadata names no directory of the machine it was trained on
    assert not any(str(v).startswith("/") for v in raw["train_config"].values())
    assert path.stat().st_size < 2 * 1024 * 1024
    from learned.policy import FORMAT_VERSION, tensors_digest

    assert raw["format_version"] == FORMAT_VERSION
    assert raw["tensors_sha256"] == tensors_digest(raw)  # the shipped weights are intact
    planner = load_policy(name)
    assert planner.name == algo and isinstance(planner, Planner)
    assert planner.model.cfg.use_map_attention == (algo == "da-ppo")
    run = rollout(planner, ScenarioConfig(), seed=0, steps=5)
    assert run.violations.sum() == 0
    many = planner.act_batch(_obs_batch(b=2, n_maps=20))
    assert many.shape == (2, 20)


def test_the_realistic_policy_is_the_shipped_recipe_on_the_realistic_preset():
    from learned.policy import SHIPPED_NEIGHBOUR_UES, tensors_digest

    raw = torch.load(CHECKPOINT_DIR / "da-ppo-realistic.pt", weights_only=True)
    assert raw["algo"] == "da-ppo" and raw["runs_done"] == 3_200 and raw["kind"] == "policy"
    assert raw["model_config"]["link_features"] is True
    assert raw["scenario_config"]["reward"]["delta_mode"] == "none"
    assert raw["train_config"]["scenario_preset"] == "realistic"
    trained_on = ScenarioConfig.from_dict(raw["scenario_config"])
    realistic = ScenarioConfig.preset("realistic")
    assert trained_on.map_radio == realistic.map_radio and trained_on.mbs == realistic.mbs
    assert trained_on.mobility.model == "group_random_waypoint"
    assert not any(str(v).startswith("/") for v in raw["train_config"].values())
    assert raw["tensors_sha256"] == tensors_digest(raw)
    planner = load_policy("da-ppo-realistic")
    assert planner.neighbour_ues == SHIPPED_NEIGHBOUR_UES["da-ppo-realistic"] == 18
    assert rollout(planner, realistic, seed=0, steps=5).violations.sum() == 0


@pytest.mark.parametrize("name", ["da-ppo", "sa-ppo", "da-ppo-realistic"])
def test_shipped_commands_make_the_shipped_configs(name):
    """Each stage of SHIPPED_COMMANDS parses, and the last one is the config the shipped
    file records (its tuning stage; the first stage's file is where --init-from points)."""
    from evaluation.cli import _train_config_from, build_parser
    from learned.policy import SHIPPED_COMMANDS

    stages = [c.split()[2:] for c in SHIPPED_COMMANDS[name].split(" && ")]
    assert len(stages) == 2 and all(
        c.startswith("mapopt train ") for c in SHIPPED_COMMANDS[name].split(" && ")
    )
    first, last = (_train_config_from(build_parser().parse_args(["train", *s])) for s in stages)
    assert last.init_from == str(first.run_dir / "policy.pt")
    assert first.scenario.reward.delta_mode == "gompertz" and first.runs == 10_000
    raw = torch.load(CHECKPOINT_DIR / f"{name}.pt", weights_only=True)
    saved = raw["train_config"]
    for key in ("algo", "runs", "num_envs", "seed", "team_reward", "threads", "out_dir"):
        assert saved[key] == getattr(last, key), key
    assert saved["init_from"] == last.init_from
    assert ScenarioConfig.from_dict(saved["scenario"]) == last.scenario
    # as configs: the shipped files predate ModelConfig.map_features (no key, default False)
    assert ModelConfig.from_dict(saved["model"]) == last.model
    assert saved["ppo"] == last.ppo.to_dict()


@pytest.mark.parametrize("name", ["da-ppo", "da-ppo-paper"])
def test_separate_stacked_moves_only_the_higher_index_of_a_stacked_pair(name):
    env = VectorEnv(ScenarioConfig(), num_envs=4)
    apart = env.reset(seed=2)
    env.map_positions_m[:, 1] = env.map_positions_m[:, 0]  # MAPs 0 and 1 at one point
    stacked = env.observe()
    for key in stacked:  # identical observations
        assert np.array_equal(stacked[key][:, 0], stacked[key][:, 1]), key
    greedy = load_policy(name)
    separating = load_policy(name, separate_stacked=True)
    plain = greedy.act_batch(stacked)
    assert np.array_equal(plain[:, 0], plain[:, 1])  # argmax: they would move as one
    moves = separating.act_batch(stacked)
    assert np.array_equal(moves[:, [0, 2]], plain[:, [0, 2]])
    assert np.all(moves[:, 1] != plain[:, 1])
    # the second-best move by the policy's own masked logits
    from learned.model import masked_logits
    from mapopt.kinematics import feasible_actions

    flat, index, b, m = flatten_obs(stacked, greedy.model.cfg.obs_keys)
    with torch.inference_mode():
        logits, _ = greedy.model(flat, index)
        feas = feasible_actions(np.asarray(stacked["position_m"]), ScenarioConfig())
        logits = masked_logits(logits, torch.as_tensor(feas.reshape(b * m, -1))).numpy()
    second = np.argsort(-logits.reshape(b, m, -1)[:, 1], axis=1, kind="stable")[:, 1]
    assert np.array_equal(moves[:, 1], second)
    # MAPs apart: the rule changes nothing
    assert np.array_equal(separating.act_batch(apart), greedy.act_batch(apart))
    with pytest.raises(ValueError, match="separate_stacked"):
        load_policy("da-ppo", separate_stacked="yes")
    with pytest.raises(ValueError, match="separate_stacked=True is invalid with greedy=False"):
        load_policy("da-ppo", greedy=False, separate_stacked=True)


class _Recording:
    """Hovers and records what it was shown; senses ``neighbour_ues`` UEs if given."""

    name = "recording"

    def __init__(self, neighbour_ues: int | None = None) -> None:
        if neighbour_ues is not None:
            self.observation_overrides = {"max_neighbour_ues": neighbour_ues}
        self.shown: list[tuple[int, int]] = []

    def reset(self, initial_state, rng) -> None:
        pass

    def act(self, state):
        sensed = state.observation["ue_relative_m"].shape[1]
        self.shown.append((sensed, state.config.observation.max_neighbour_ues))
        return np.zeros(state.map_positions_m.shape[0], dtype=int)


def test_observation_overrides_change_what_agents_see_not_the_network():
    config = ScenarioConfig().replace(n_ues=40)
    plain, wide = _Recording(), _Recording(neighbour_ues=30)
    a = rollout(plain, config, seed=3, steps=4)
    b = rollout(wide, config, seed=3, steps=4)
    assert set(plain.shown) == {(15, 15)} and set(wide.shown) == {(30, 30)}
    for field in ("sum_rate_bps", "total_demand_bps", "load", "coverage", "ue_xy_m"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    bad = _Recording()
    bad.observation_overrides = {"max_neighbour_ues": -1}
    with pytest.raises(ValueError, match="max_neighbour_ues"):
        rollout(bad, config, seed=3, steps=1)
    bad.observation_overrides = {"radius": 3}
    with pytest.raises(ValueError, match="radius"):
        rollout(bad, config, seed=3, steps=1)


def test_neighbour_ues_of_a_learned_planner():
    from evaluation.policies import parse_policy
    from learned.policy import SHIPPED_NEIGHBOUR_UES

    shipped = load_policy("da-ppo")
    assert shipped.neighbour_ues == SHIPPED_NEIGHBOUR_UES["da-ppo"] == 18
    assert shipped.observation_overrides == {"max_neighbour_ues": 18}
    assert load_policy("da-ppo-paper").observation_overrides == {}
    assert load_policy("sa-ppo").neighbour_ues == 18  # the same recipe
    assert load_policy("sa-ppo-paper").neighbour_ues is None
    assert load_policy(CHECKPOINT_DIR / "da-ppo.pt").neighbour_ues is None  # a file: scenario's
    paper_size = parse_policy("da-ppo:neighbour_ues=15").make()
    assert paper_size.observation_overrides == {"max_neighbour_ues": 15}
    # the size reaches the network: a wider neighbourhood is read, and can change the moves
    env = VectorEnv(ScenarioConfig().replace(**{"observation.max_neighbour_ues": 20}), 8)
    obs = env.reset(seed=1)
    narrow = {k: v for k, v in obs.items()}
    for key in ("ue_relative_m", "ue_mask", "ue_link"):
        narrow[key] = obs[key][:, :, :15]
    assert shipped.act_batch(obs).shape == shipped.act_batch(narrow).shape == (8, 3)
    flat, index, _, _ = flatten_obs(obs, shipped.model.cfg.obs_keys)
    flat_narrow, _, _, _ = flatten_obs(narrow, shipped.model.cfg.obs_keys)
    with torch.inference_mode():
        assert not torch.equal(shipped.model(flat, index)[0], shipped.model(flat_narrow, index)[0])
    run = rollout(shipped, ScenarioConfig(), seed=0, steps=3)
    assert run.violations.sum() == 0
    for bad in (0, -2, 1.5, "x"):
        with pytest.raises(ValueError, match="neighbour_ues"):
            load_policy("da-ppo", neighbour_ues=bad)


def test_a_learned_planners_identity_names_its_weights_and_the_options_in_effect():
    shipped, paper = load_policy("da-ppo"), load_policy("da-ppo-paper")
    assert shipped.identity["tensors_sha256"] == shipped.metadata["tensors_sha256"]
    assert paper.identity["tensors_sha256"] != shipped.identity["tensors_sha256"]
    assert shipped.identity["neighbour_ues"] == 18  # the shipped default, not the string's
    other = load_policy("da-ppo", greedy=False, neighbour_ues=15)
    assert {k for k in shipped.identity if shipped.identity[k] != other.identity[k]} == {
        "greedy",
        "neighbour_ues",
    }
    assert load_policy("da-ppo").identity == shipped.identity  # same file, same identity


# (the import boundaries of learned and mapopt are checked in tests/test_layering.py)


# -- the figure and the command line --------------------------------------------------------


def test_training_figure_from_csvs(tiny_run, tmp_path):
    from evaluation.plots import main as plots_main
    from evaluation.plots import training_figure as plot_training_rewards

    out = plot_training_rewards(
        {"DA-PPO": tiny_run.metrics_path, "SA-PPO": tiny_run.metrics_path}, tmp_path / "f.png"
    )
    assert out.stat().st_size > 1000
    assert plots_main(["--da", str(tiny_run.metrics_path), "--out", str(tmp_path / "g.png")]) == 0
    assert plots_main(["--out", str(tmp_path / "h.png")]) == 2
    args = ["--da", str(tiny_run.metrics_path), "--window", "0"]
    assert plots_main([*args, "--out", str(tmp_path / "i.png")]) == 2
    with pytest.raises(ValueError, match="window=0 is invalid"):
        plot_training_rewards({"DA-PPO": tiny_run.metrics_path}, tmp_path / "j.png", window=0)


#: Seconds a command that must be refused may take (a refusal is immediate; an accepted
#: default training run would take hours).
REFUSAL_S = 60


@contextlib.contextmanager
def _fails_after(seconds: int, what: object):
    """Raise AssertionError in the main thread when the block runs past ``seconds``."""

    def expire(signum, frame):
        raise AssertionError(f"{what} ran for {seconds} s instead of being refused")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def test_the_refusal_timer_stops_a_long_block():
    import time

    start = time.monotonic()
    with pytest.raises(AssertionError, match="instead of being refused"):
        with _fails_after(1, "a busy loop"):
            while time.monotonic() - start < 10:
                pass
    assert time.monotonic() - start < 5


def test_cli_train_and_resume(tmp_path, capsys):
    from evaluation.cli import main

    common = ["--episode-slots", "4", "--num-envs", "2", "--no-progress"]
    rc = main(
        ["train", "--algo", "sa-ppo", "--runs", "2", "--seed", "2", "--out", str(tmp_path)]
        + common
        + ["--json"]
    )
    assert rc == 0
    import json

    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["runs"] == 2 and summary["algo"] == "sa-ppo"
    ckpt = tmp_path / "sa-ppo-seed2" / "checkpoint.pt"
    assert main(["train", "--resume", str(ckpt), "--runs", "4", "--no-progress"]) == 0
    assert len(_rows(tmp_path / "sa-ppo-seed2" / "metrics.csv")) == 2
    capsys.readouterr()
    for argv in (
        ["train", "--runs", "2"],
        ["train", "--algo", "da-ppo", "--runs", "0"],
        ["train", "--algo", "xx"],
        ["train", "--algo", "da-ppo", "--lr", "-1"],
        ["train", "--algo", "da-ppo", "--neighbour-ues", "-1"],
        ["train", "--resume", str(ckpt), "--neighbour-ues", "18"],
        ["train", "--algo", "da-ppo", "--delta-mode", "linear"],
        ["train", "--resume", str(ckpt), "--delta-mode", "none"],
        ["train", "--resume", str(ckpt), "--init-from", str(ckpt)],
        [
            "train",
            "--algo",
            "da-ppo",
            "--init-from",
            str(tmp_path / "none.pt"),
            "--out",
            str(tmp_path),
        ]
        + common,
        # an sa-ppo network cannot start a da-ppo run
        ["train", "--algo", "da-ppo", "--init-from", str(ckpt), "--out", str(tmp_path)] + common,
        ["train", "--resume", str(tmp_path / "none.pt")],
        ["train", "--resume", str(ckpt), "--seed", "5"],
        ["train", "--algo", "sa-ppo", "--seed", "2", "--out", str(tmp_path)] + common,
    ):
        with _fails_after(REFUSAL_S, argv):  # accepted by mistake: it fails, it does not train
            assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("mapopt: error:"), (argv, err)


def test_cli_train_backend_options(tmp_path, capsys):
    from evaluation.cli import _train_config_from, build_parser, main

    def config(*extra):
        return _train_config_from(build_parser().parse_args(["train", "--algo", "da-ppo", *extra]))

    cfg = config("--backend", "ray", "--address", "auto", "--workers", "3")
    got = (cfg.backend, cfg.address, cfg.rollout_workers, cfg.rollout_block)
    assert got == ("ray", "auto", 3, 8)
    cfg = config("--rollout-block", "2")
    assert (cfg.backend, cfg.rollout_block) == ("local", 2)
    assert config().rollout_block is None
    # --neighbour-ues takes what ObservationConfig takes: 0 (no UE token; the model runs on
    # its MAP messages alone, tests above) as well as the paper's 15
    assert config("--neighbour-ues", "0").scenario.observation.max_neighbour_ues == 0
    assert config().scenario.observation.max_neighbour_ues == 15
    common = ["train", "--algo", "sa-ppo", "--out", str(tmp_path), "--no-progress"]
    for extra in (
        ["--backend", "spark"],
        ["--backend", "ray", "--workers", "0"],
        ["--workers", "2"],
        ["--address", "auto"],
        ["--rollout-block", "0"],
    ):
        assert main(common + extra) == 2, extra
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("mapopt: error:"), (extra, err)
    # a resumed run may move to another backend, not change its blocks
    assert (
        main(
            common
            + ["--runs", "2", "--num-envs", "2", "--episode-slots", "3", "--rollout-block", "1"]
        )
        == 0
    )
    ckpt = str(tmp_path / "sa-ppo-seed0" / "checkpoint.pt")
    cfg = _train_config_from(
        build_parser().parse_args(["train", "--resume", ckpt, "--backend", "ray", "--workers", "4"])
    )
    assert (cfg.backend, cfg.rollout_workers, cfg.rollout_block) == ("ray", 4, 1)
    capsys.readouterr()
    assert main(["train", "--resume", ckpt, "--rollout-block", "2", "--no-progress"]) == 2
    assert "--rollout-block cannot be set" in capsys.readouterr().err
