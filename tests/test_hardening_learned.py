"""Issue 22, the learned package: no write through a planted link, every stored byte of a
checkpoint under a checksum, no checkpoint played under another algorithm's name, and the
learned planner's (and trainer's) inputs refused with a message naming them."""

from __future__ import annotations

import os
import re
import shutil
import struct
import zipfile

import numpy as np
import pytest
import torch

from evaluation.plots import read_metrics
from learned.model import ActorCritic, ModelConfig, flatten_obs
from learned.policy import (
    CHECKPOINT_DIR,
    FORMAT_VERSION,
    SHIPPED,
    LearnedPlanner,
    checkpoint_digest,
    load_checkpoint,
    load_policy,
    make_checkpoint,
    policy_from_checkpoint,
    save_checkpoint,
    tensors_digest,
    upgrade_checkpoint,
)
from learned.ppo import PPOConfig, gae, ppo_loss
from learned.train import TrainConfig, resume_config, rollout_memory_bytes, train
from mapopt import ScenarioConfig
from mapopt.env import VectorEnv
from mapopt.planning import PlannerNotReset, planner_state, rollout
from mapopt.storage import UnsafePathError

VICTIM = b"precious bytes that no checkpoint may overwrite\n"

#: The shipped weights' checksums before the re-save in format 3 (git history): the
#: re-save sealed the metadata and left every tensor bit-identical.
SHIPPED_TENSORS_SHA256 = {
    "da-ppo": "5572f84ddb7c129016f62275bb30d3457aee352b56b327bd5019b112265c59b5",
    "sa-ppo": "5b6f16b10eadf63d43f5d4b165580d8cdecdd938236bc09b36830702e1b9fb8f",
    "da-ppo-paper": "eba28f4be44acc5fd73d90a5437af8b3e0f6044623538b74dc8b00e88b31c392",
    "sa-ppo-paper": "4eb20ef80ddac223d27e5c2de1be03a8f28e795ec7f54b8e874fe9ad83f597ef",
    "da-ppo-realistic": "294e303f11202f5849f49576e0af149c613d4fb2d0abd591941699e85891bff2",
}


def _tiny(tmp_path, name="run", **kw) -> TrainConfig:
    base = dict(
        runs=2,
        num_envs=2,
        scenario=ScenarioConfig(episode_length_slots=4),
        out_dir=str(tmp_path),
        run_name=name,
        progress=False,
        checkpoint_every=1,
    )
    base.update(kw)
    return TrainConfig(**base)


def _victim(tmp_path, content: bytes = VICTIM):
    outside = tmp_path / "outside"
    outside.mkdir(exist_ok=True)
    victim = outside / "victim"
    victim.write_bytes(content)
    return victim


def _untrained_checkpoint(algo: str = "da-ppo") -> dict:
    model = ActorCritic(ModelConfig.for_algorithm(algo), generator=torch.Generator())
    return make_checkpoint(
        kind="policy",
        model=model,
        algo=algo,
        scenario_config=ScenarioConfig(),
        train_config={"mask_infeasible_moves": True},
        seed=0,
        updates_done=0,
        runs_done=0,
        agent_steps=0,
        training_wall_s=0.0,
        final_metrics={"reward_mean": 0.5, "explained_variance": float("nan")},
        commit=None,
    )


@pytest.fixture(scope="module")
def shipped_copy(tmp_path_factory):
    """A copy of the shipped da-ppo.pt in a temporary directory (never edit the original)."""
    path = tmp_path_factory.mktemp("shipped") / "da-ppo.pt"
    shutil.copyfile(CHECKPOINT_DIR / SHIPPED["da-ppo"], path)
    return path


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    return train(_tiny(tmp_path_factory.mktemp("tiny"), "ck"))


# -- 1. links ----------------------------------------------------------------------------


@pytest.mark.parametrize("link", ["symlink", "dangling", "hardlink"])
def test_save_checkpoint_replaces_a_link_planted_at_the_file(tmp_path, link):
    victim = _victim(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    path = out / "policy.pt"
    if link == "symlink":
        path.symlink_to(victim)
    elif link == "dangling":
        path.symlink_to(tmp_path / "outside" / "created-through-the-link")
    else:
        os.link(victim, path)
    save_checkpoint(_untrained_checkpoint(), path)
    assert victim.read_bytes() == VICTIM
    assert not (tmp_path / "outside" / "created-through-the-link").exists()
    assert not path.is_symlink() and path.stat().st_nlink == 1
    assert load_checkpoint(path)["algo"] == "da-ppo"


@pytest.mark.parametrize("link", ["symlink", "dangling"])
def test_a_link_at_the_old_fixed_temporary_name_is_never_written(tmp_path, link):
    victim = _victim(tmp_path)
    path = tmp_path / "policy.pt"
    tmp = tmp_path / "policy.pt.tmp"  # the name the writer used before
    tmp.symlink_to(victim if link == "symlink" else tmp_path / "outside" / "new")
    save_checkpoint(_untrained_checkpoint(), path)
    assert victim.read_bytes() == VICTIM and not (tmp_path / "outside" / "new").exists()
    assert tmp.is_symlink()  # left alone, not followed
    assert not any(p.name.endswith(".tmp") and p != tmp for p in tmp_path.iterdir())


@pytest.mark.parametrize("link", ["symlink", "dangling", "hardlink"])
def test_a_link_at_the_random_temporary_name_is_never_opened(tmp_path, monkeypatch, link):
    import secrets

    import mapopt.storage

    names = iter(["f" * 16])  # the first temporary name drawn is the planted one

    def token_hex(n):
        return next(names, None) or secrets.token_bytes(n).hex()

    monkeypatch.setattr(mapopt.storage.secrets, "token_hex", token_hex)
    victim = _victim(tmp_path)
    tmp = tmp_path / f".policy.pt.{'f' * 16}.tmp"
    if link == "symlink":
        tmp.symlink_to(victim)
    elif link == "dangling":
        tmp.symlink_to(tmp_path / "outside" / "new")
    else:
        os.link(victim, tmp)
    path = save_checkpoint(_untrained_checkpoint(), tmp_path / "policy.pt")
    assert victim.read_bytes() == VICTIM and not (tmp_path / "outside" / "new").exists()
    assert tmp.is_symlink() or tmp.stat().st_nlink == 2  # never opened: left as planted
    assert load_checkpoint(path)["algo"] == "da-ppo"


@pytest.mark.parametrize("target", ["policy.pt", "checkpoint.pt"])
@pytest.mark.parametrize("link", ["symlink", "dangling", "hardlink"])
def test_training_replaces_links_planted_at_its_checkpoints(tmp_path, target, link):
    victim = _victim(tmp_path)
    run_dir = tmp_path / "out" / "run"
    run_dir.mkdir(parents=True)
    if link == "symlink":
        (run_dir / target).symlink_to(victim)
    elif link == "dangling":
        (run_dir / target).symlink_to(tmp_path / "outside" / "new")
    else:
        os.link(victim, run_dir / target)
    result = train(_tiny(tmp_path / "out", "run"))
    assert victim.read_bytes() == VICTIM and not (tmp_path / "outside" / "new").exists()
    for path in (result.policy_path, result.checkpoint_path):
        assert not path.is_symlink() and path.stat().st_nlink == 1
    assert load_policy(result.policy_path).name == "da-ppo"


@pytest.mark.parametrize(
    "link, message",
    [
        ("symlink", "exists"),  # a non-empty file there is an earlier run's, never appended to
        ("empty_symlink", "symbolic link"),
        ("dangling", "symbolic link"),
        ("hardlink", "hard link"),
    ],
)
def test_training_refuses_a_link_planted_at_its_metrics_file(tmp_path, link, message):
    victim = _victim(tmp_path, b"" if link in ("empty_symlink", "hardlink") else VICTIM)
    before = victim.read_bytes()
    run_dir = tmp_path / "out" / "run"
    run_dir.mkdir(parents=True)
    metrics = run_dir / "metrics.csv"
    if link in ("symlink", "empty_symlink"):
        metrics.symlink_to(victim)
    elif link == "dangling":
        metrics.symlink_to(tmp_path / "outside" / "new")
    else:
        os.link(victim, metrics)
    with pytest.raises(ValueError, match=message):
        train(_tiny(tmp_path / "out", "run"))
    assert victim.read_bytes() == before and not (tmp_path / "outside" / "new").exists()
    assert not (run_dir / "policy.pt").exists()


def test_resume_rewrites_a_hard_linked_metrics_file_without_writing_through_it(tmp_path):
    first = train(_tiny(tmp_path, "run"))
    rows = first.metrics_path.read_bytes()
    victim = _victim(tmp_path, rows)  # another file sharing the metrics' inode
    first.metrics_path.unlink()
    os.link(victim, first.metrics_path)
    again = train(resume_config(first.checkpoint_path, runs=4))
    assert victim.read_bytes() == rows
    assert again.metrics_path.stat().st_nlink == 1
    assert len(again.metrics_path.read_text().splitlines()) == 3  # header and two updates


@pytest.mark.parametrize("dangling", [False, True])
def test_training_refuses_a_run_directory_that_is_a_link(tmp_path, dangling):
    outside = tmp_path / "outside"
    outside.mkdir()
    (tmp_path / "out").mkdir()
    target = outside / "missing" if dangling else outside
    (tmp_path / "out" / "run").symlink_to(target, target_is_directory=True)
    with pytest.raises(UnsafePathError, match="symbolic link"):
        train(_tiny(tmp_path / "out", "run"))
    assert list(outside.iterdir()) == []


@pytest.mark.parametrize("link", ["symlink", "dangling", "hardlink"])
def test_the_training_figure_replaces_a_link_at_its_file(tiny_run, tmp_path, link):
    from evaluation.plots import training_figure as plot_training_rewards

    victim = _victim(tmp_path)
    out = tmp_path / "fig.png"
    if link == "symlink":
        out.symlink_to(victim)
    elif link == "dangling":
        out.symlink_to(tmp_path / "outside" / "new")
    else:
        os.link(victim, out)
    plot_training_rewards({"DA-PPO": tiny_run.metrics_path}, out)
    assert victim.read_bytes() == VICTIM and not (tmp_path / "outside" / "new").exists()
    assert not out.is_symlink() and out.read_bytes()[:4] == b"\x89PNG"


def test_the_training_figure_refuses_an_unknown_format(tiny_run, tmp_path):
    from evaluation.plots import training_figure as plot_training_rewards

    with pytest.raises(ValueError, match=r"path=.*fig.xyz.*is invalid: must be a file name endi"):
        plot_training_rewards({"DA-PPO": tiny_run.metrics_path}, tmp_path / "fig.xyz")
    assert list(tmp_path.iterdir()) == []


# -- 2. every byte under a checksum --------------------------------------------------------


def _edit(path, dst, edit):
    ckpt = torch.load(path, weights_only=True)
    edit(ckpt)
    torch.save(ckpt, dst)
    return dst


def _set(section, key, value):
    def edit(ckpt):
        if section is None:
            ckpt[key] = value
        else:
            ckpt[section] = {**ckpt[section], key: value}

    return edit


@pytest.mark.parametrize(
    "edit",
    [
        _set("model_config", "length_scale_m", 400.0),
        _set("model_config", "activation", "relu"),
        _set("train_config", "mask_infeasible_moves", False),
        _set(None, "algo", "sa-ppo"),
        _set("scenario_config", "n_maps", 4),
        _set("final_metrics", "sum_rate_mbps", 1.0),
        _set(None, "seed", 1),
        _set(None, "created_utc", "2000-01-01T00:00:00+00:00"),
        _set(None, "extra_field", 1),
    ],
    ids=[
        "length_scale_m",
        "activation",
        "mask_infeasible_moves",
        "algo",
        "scenario_config",
        "final_metric",
        "seed",
        "created_utc",
        "added_field",
    ],
)
def test_an_edited_metadata_field_is_refused_naming_the_checksum(shipped_copy, tmp_path, edit):
    path = _edit(shipped_copy, tmp_path / "edited.pt", edit)
    message = r"edited.pt is damaged or was edited: .*\(checkpoint_sha256\)"
    with pytest.raises(ValueError, match=message):
        load_checkpoint(path)
    with pytest.raises(ValueError, match=message):
        load_policy(path)


def _flip_pickled_float(src, dst, value: float) -> float:
    """Copy ``src`` with one bit flipped in the pickled float ``value`` (the zip's CRC is
    left stale, as a disk error would leave it); the float it now reads."""
    data = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as z:
        name = next(n for n in z.namelist() if n.endswith("data.pkl"))
        info = z.getinfo(name)
    name_len = int.from_bytes(data[info.header_offset + 26 : info.header_offset + 28], "little")
    extra_len = int.from_bytes(data[info.header_offset + 28 : info.header_offset + 30], "little")
    start = info.header_offset + 30 + name_len + extra_len
    assert info.compress_type == zipfile.ZIP_STORED
    pickled = b"G" + struct.pack(">d", value)  # BINFLOAT
    at = bytes(data[start : start + info.file_size]).index(pickled) + start + 1
    data[at + 1] ^= 0x10  # an exponent-adjacent bit: still a plain, finite float
    dst.write_bytes(bytes(data))
    return struct.unpack(">d", bytes(data[at : at + 8]))[0]


def test_one_flipped_bit_in_the_pickled_metadata_is_refused(shipped_copy, tmp_path):
    path = tmp_path / "flipped.pt"
    now = _flip_pickled_float(shipped_copy, path, 200.0)
    raw = torch.load(path, weights_only=True)  # torch reads it without a word
    assert raw["model_config"]["length_scale_m"] == now != 200.0 and np.isfinite(now)
    with pytest.raises(ValueError, match=r"flipped.pt is damaged or was edited.*checkpoint_sha256"):
        load_policy(path)


def test_the_cli_refuses_a_flipped_metadata_bit_in_one_line(shipped_copy, tmp_path, capsys):
    from evaluation.cli import main

    path = tmp_path / "flipped.pt"
    _flip_pickled_float(shipped_copy, path, 200.0)
    argv = ["compare", "--policies", f"da-ppo:checkpoint={path}", "--runs", "1", "--steps", "2"]
    rc = main([*argv, "--out", str(tmp_path / "out"), "--no-progress", "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert str(path) in err[0] and "checkpoint_sha256" in err[0]


def test_the_checksum_covers_the_optimizer_settings_of_a_training_checkpoint(tiny_run, tmp_path):
    def edit(ckpt):  # a number no tensor holds: Adam's learning rate
        groups = [dict(g) for g in ckpt["optimizer_state"]["param_groups"]]
        groups[0]["lr"] = groups[0]["lr"] * 2
        ckpt["optimizer_state"] = {**ckpt["optimizer_state"], "param_groups": groups}

    path = _edit(tiny_run.checkpoint_path, tmp_path / "lr.pt", edit)
    raw = torch.load(path, weights_only=True)
    assert tensors_digest(raw) == raw["tensors_sha256"]  # the tensors alone would pass
    with pytest.raises(ValueError, match="checkpoint_sha256"):
        load_checkpoint(path, kind="training")


def test_the_digest_tells_ints_floats_bools_and_keys_apart():
    base = {"a": 1, "b": [1.0, True], "c": {0: "x", "0": "y"}}
    digest = checkpoint_digest(base)
    for changed in (
        {**base, "a": 1.0},
        {**base, "a": True},
        {**base, "b": [1.0, 1]},
        {**base, "c": {0: "y", "0": "x"}},
        {**base, "b": [1.0000000000000002, True]},
    ):
        assert checkpoint_digest(changed) != digest, changed
    assert checkpoint_digest(dict(reversed(list(base.items())))) == digest  # order-free
    assert checkpoint_digest({**base, "checkpoint_sha256": "x"}) == digest  # not itself
    with pytest.raises(TypeError, match=r"checkpoint\['a'\] is a ndarray"):
        checkpoint_digest({"a": np.zeros(2)})


def test_save_checkpoint_refuses_what_could_not_be_loaded(tmp_path):
    ckpt = _untrained_checkpoint()
    ckpt["seed"] = 5  # edited after sealing
    with pytest.raises(ValueError, match=r"ckpt is damaged or was edited.*checkpoint_sha256"):
        save_checkpoint(ckpt, tmp_path / "p.pt")
    with pytest.raises(TypeError, match="ckpt is a list"):
        save_checkpoint([], tmp_path / "p.pt")
    with pytest.raises(TypeError, match="path=None is invalid"):
        save_checkpoint(_untrained_checkpoint(), None)
    assert list(tmp_path.iterdir()) == []


def test_policy_from_checkpoint_refuses_an_edited_dict(shipped_copy):
    ckpt = load_checkpoint(shipped_copy)
    ckpt["model_config"] = {**ckpt["model_config"], "length_scale_m": 100.0}
    with pytest.raises(ValueError, match="checkpoint_sha256"):
        policy_from_checkpoint(ckpt)
    with pytest.raises(TypeError, match="ckpt is a NoneType"):
        policy_from_checkpoint(None)


def _version_2(src, dst):
    def edit(ckpt):
        ckpt["format_version"] = 2
        del ckpt["checkpoint_sha256"]

    return _edit(src, dst, edit)


def test_a_version_2_file_is_refused_with_how_to_re_save_it(shipped_copy, tmp_path):
    old = _version_2(shipped_copy, tmp_path / "old.pt")
    message = r"old.pt has checkpoint format version 2; this code reads version 3.*upgrade"
    with pytest.raises(ValueError, match=message):
        load_policy(old)
    out = upgrade_checkpoint(old, tmp_path / "new.pt")
    raw, before = torch.load(out, weights_only=True), torch.load(old, weights_only=True)
    assert raw["format_version"] == FORMAT_VERSION == 3
    assert raw["tensors_sha256"] == before["tensors_sha256"] == tensors_digest(raw)
    assert raw["checkpoint_sha256"] == checkpoint_digest(raw)
    assert load_policy(out).identity["tensors_sha256"] == before["tensors_sha256"]
    with pytest.raises(ValueError, match="only version 2 is upgraded"):
        upgrade_checkpoint(out, tmp_path / "again.pt")


def test_upgrade_refuses_a_version_2_file_with_damaged_tensors(shipped_copy, tmp_path):
    def edit(ckpt):
        ckpt["format_version"] = 2
        del ckpt["checkpoint_sha256"]
        name = next(iter(ckpt["model_state"]))
        ckpt["model_state"] = {**ckpt["model_state"], name: ckpt["model_state"][name] + 1}

    old = _edit(shipped_copy, tmp_path / "old.pt", edit)
    with pytest.raises(ValueError, match=r"old.pt is damaged.*tensors_sha256"):
        upgrade_checkpoint(old, tmp_path / "new.pt")
    assert not (tmp_path / "new.pt").exists()


@pytest.mark.parametrize("name", list(SHIPPED))
def test_the_shipped_files_are_sealed_and_their_tensors_unchanged(name):
    raw = torch.load(CHECKPOINT_DIR / SHIPPED[name], weights_only=True)
    assert raw["format_version"] == FORMAT_VERSION
    assert raw["tensors_sha256"] == SHIPPED_TENSORS_SHA256[name] == tensors_digest(raw)
    assert raw["checkpoint_sha256"] == checkpoint_digest(raw)


def test_the_identity_carries_the_whole_checkpoints_digest(shipped_copy, tmp_path):
    planner = load_policy(shipped_copy)
    raw = torch.load(shipped_copy, weights_only=True)
    assert planner.identity["checkpoint_sha256"] == raw["checkpoint_sha256"]

    def reseal(ckpt):  # same weights, another length scale: other moves, other identity
        ckpt["model_config"] = {**ckpt["model_config"], "length_scale_m": 400.0}
        ckpt["checkpoint_sha256"] = checkpoint_digest(ckpt)

    other = load_policy(_edit(shipped_copy, tmp_path / "resealed.pt", reseal))
    assert other.identity["tensors_sha256"] == planner.identity["tensors_sha256"]
    assert other.identity["checkpoint_sha256"] != planner.identity["checkpoint_sha256"]


# -- 3. an algorithm under another's name --------------------------------------------------


def test_a_checkpoint_is_refused_under_another_algorithms_name():
    sa = CHECKPOINT_DIR / SHIPPED["sa-ppo"]
    message = r"sa-ppo.pt is an sa-ppo checkpoint; policy 'da-ppo' needs a da-ppo checkpoint"
    with pytest.raises(ValueError, match=message):
        load_policy(sa, algo="da-ppo")
    with pytest.raises(ValueError, match=message):
        load_policy("sa-ppo", algo="da-ppo")
    with pytest.raises(ValueError, match="da-ppo.pt is a da-ppo checkpoint; policy 'sa-ppo'"):
        load_policy(CHECKPOINT_DIR / SHIPPED["da-ppo"], algo="sa-ppo")
    assert load_policy(sa, algo="sa-ppo").name == "sa-ppo"
    assert load_policy(sa).name == "sa-ppo"  # no algo: the checkpoint's own
    with pytest.raises(
        ValueError, match="algo='dqn' is invalid: must be None or one of da-ppo, sa-ppo"
    ):
        load_policy(sa, algo="dqn")
    with pytest.raises(ValueError, match="policy 'da-ppo' needs a da-ppo checkpoint"):
        policy_from_checkpoint(load_checkpoint(sa), algo="da-ppo")


# -- 4. the planner's inputs ---------------------------------------------------------------


@pytest.fixture(scope="module")
def planner():
    return load_policy("da-ppo")


def _state(seed=0, **changes):
    env = VectorEnv(ScenarioConfig().replace(**changes), num_envs=1)
    obs = env.reset(seed=seed)
    return env, obs, planner_state(env, 0, obs)


def _reset(planner, state):
    planner.reset(state, np.random.default_rng(0))
    return planner


def _with_observation(state, **entries):
    import dataclasses

    return dataclasses.replace(state, observation={**state.observation, **entries})


def test_act_refuses_an_all_nan_observation_naming_the_key(planner):
    _, _, state = _state()
    _reset(planner, state)
    nan = {k: np.full(np.shape(v), np.nan) for k, v in state.observation.items()}
    with pytest.raises(ValueError, match=r"observation\['position_m'\] contains NaN or infinite"):
        planner.act(_with_observation(state, **nan))


@pytest.mark.parametrize("key", ["position_m", "ue_relative_m", "map_relative_m", "ue_link"])
def test_act_refuses_a_non_finite_observation_entry(planner, key):
    _, _, state = _state()
    _reset(planner, state)
    bad = np.array(state.observation[key], dtype=float)
    bad.reshape(-1)[0] = np.inf
    with pytest.raises(ValueError, match=rf"observation\['{key}'\] contains NaN or infinite"):
        planner.act(_with_observation(state, **{key: bad}))


def test_act_refuses_nan_map_positions(planner):
    import dataclasses

    _, _, state = _state()
    _reset(planner, state)
    maps = state.map_positions_m.copy()
    maps[0, 0] = np.nan
    with pytest.raises(ValueError, match="map_positions_m contains NaN"):
        planner.act(dataclasses.replace(state, map_positions_m=maps))


def test_act_names_a_missing_observation_key_and_those_needed(planner):
    _, _, state = _state()
    _reset(planner, state)
    obs = {k: v for k, v in state.observation.items() if k != "ue_relative_m"}
    import dataclasses

    with pytest.raises(ValueError, match=r"observation\['ue_relative_m'\] is missing: the planner"):
        planner.act(dataclasses.replace(state, observation=obs))
    # (refused by mapopt's check_planner_state, or by the planner's own check)
    with pytest.raises((TypeError, ValueError), match="observation"):
        planner.act(dataclasses.replace(state, observation=None))


def test_act_and_reset_refuse_what_is_not_a_state(planner):
    _, _, state = _state()
    with pytest.raises(TypeError, match="state=None is invalid: must be a PlannerState"):
        planner.act(None)
    with pytest.raises(TypeError, match="initial_state=None is invalid"):
        planner.reset(None, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng=None is invalid: must be a numpy Generator"):
        planner.reset(state, None)
    with pytest.raises(ValueError, match="rng=0 is invalid"):
        planner.reset(state, 0)


def test_act_before_reset_is_refused():
    fresh = load_policy("da-ppo")
    _, _, state = _state()
    with pytest.raises(
        PlannerNotReset, match=r"act before reset: call reset\(initial_state, rng\)"
    ):
        fresh.act(state)
    fresh.reset(state, np.random.default_rng(0))
    assert fresh.act(state).shape == (3,)


def test_sampling_needs_a_generator_and_never_falls_back_to_a_fixed_seed():
    sampler = load_policy("da-ppo", greedy=False)
    _, obs, state = _state()
    with pytest.raises(ValueError, match=r"sampling \(greedy=False\) needs rng="):
        sampler.act_batch(obs)
    a = sampler.act_batch(obs, rng=np.random.default_rng(3))
    assert np.array_equal(a, sampler.act_batch(obs, rng=np.random.default_rng(3)))
    sampler.reset(state, np.random.default_rng(3))
    assert np.array_equal(sampler.act_batch(obs), a)  # the reset's generator


@pytest.mark.parametrize(
    "key, shape, message",
    [
        ("ue_relative_m", (1, 3, 18, 2), r"ue_relative_m must have shape \(1, 3, 18, 3\)"),
        ("ue_mask", (1, 3, 17), r"ue_mask must have shape \(1, 3, 18\)"),
        ("map_relative_m", (1, 2, 3, 3), r"map_relative_m must have shape \(1, 3, J, 3\)"),
        ("map_load", (1, 3, 4), r"map_load must have shape \(1, 3, 3\)"),
        ("own_load", (1, 3, 1), r"own_load must have shape \(1, 3\)"),
        ("ue_link", (1, 3, 18, 3), r"ue_link must have shape \(1, 3, 18, 4\)"),
    ],
)
def test_act_batch_names_a_wrong_shaped_entry_and_the_shape_expected(planner, key, shape, message):
    env = VectorEnv(planner_scenario(planner), num_envs=1)
    obs = dict(env.reset(seed=0))
    obs[key] = np.zeros(shape, dtype=obs[key].dtype)
    with pytest.raises(ValueError, match=message):
        planner.act_batch(obs)


def planner_scenario(planner):
    from mapopt.planning import sensed_config

    return sensed_config(planner, ScenarioConfig())


@pytest.mark.parametrize(
    "value, message",
    [
        ([[[1.0, 2.0, 3.0]], [[1.0, 2.0]]], "position_m must be a numeric array"),
        (np.array([[["a", "b", "c"]]]), "position_m must be a numeric array"),
        (np.zeros((1, 3)), r"position_m must have shape \(B, M, 3\)"),
        (np.full((1, 3, 3), 1e7), r"position_m has a value beyond \+-1e\+06"),
        (np.zeros((1, 3, 3), dtype=complex), "position_m must be a numeric array"),
    ],
)
def test_flatten_obs_refuses_bad_arrays_naming_the_entry(planner, value, message):
    _, obs, _ = _state()
    with pytest.raises(ValueError, match=message):
        flatten_obs({**obs, "position_m": value}, planner.model.cfg.obs_keys)


def test_masks_hold_only_booleans_or_zero_one(planner):
    _, obs, _ = _state()
    keys = planner.model.cfg.obs_keys
    half = obs["ue_mask"].astype(float) * 0.5
    with pytest.raises(ValueError, match=r"ue_mask must hold only True/False \(or 0/1\)"):
        flatten_obs({**obs, "ue_mask": half}, keys)
    ints = flatten_obs({**obs, "ue_mask": obs["ue_mask"].astype(int)}, keys)[0]
    assert torch.equal(ints["ue_mask"], flatten_obs(obs, keys)[0]["ue_mask"])
    with pytest.raises(TypeError, match="obs is a NoneType"):
        flatten_obs(None)


def test_act_batch_refuses_what_is_not_an_observation(planner):
    _, obs, _ = _state()
    with pytest.raises(TypeError, match="obs=None is invalid"):
        planner.act_batch(None)
    with pytest.raises(ValueError, match="config=3 is invalid"):
        planner.act_batch(obs, config=3)
    with pytest.raises(ValueError, match="rng=1 is invalid"):
        planner.act_batch(obs, rng=1)


def test_non_finite_move_scores_are_refused_not_argmaxed():
    model = ActorCritic(ModelConfig(), generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        model.agents[0].actor[-1].bias.fill_(float("inf"))
    planner = LearnedPlanner(model, "da-ppo", ScenarioConfig())
    _, obs, _ = _state()
    with pytest.raises(ValueError, match="move scores are not finite"):
        planner.act_batch(obs)


def test_the_planner_constructor_checks_its_arguments():
    model = ActorCritic(ModelConfig(), generator=torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="model=None is invalid: must be a ActorCritic"):
        LearnedPlanner(None, "da-ppo")
    with pytest.raises(ValueError, match="algo='sa-ppo' is invalid: the network has"):
        LearnedPlanner(model, "sa-ppo")
    with pytest.raises(ValueError, match="scenario_config=1 is invalid"):
        LearnedPlanner(model, "da-ppo", 1)
    with pytest.raises(ValueError, match="metadata=3 is invalid"):
        LearnedPlanner(model, "da-ppo", metadata=3)


@pytest.mark.parametrize("value", [None, 3, b"da-ppo"])
def test_load_policy_names_a_wrong_typed_name_or_path(value):
    with pytest.raises(TypeError, match="name_or_path=.* is invalid: must be a shipped policy"):
        load_policy(value)


def test_empty_paths_are_refused_naming_the_argument():
    with pytest.raises(ValueError, match="name_or_path='' is invalid"):
        load_policy("")
    with pytest.raises(TypeError, match="path=None is invalid"):
        load_checkpoint(None)
    with pytest.raises(ValueError, match="path='' is invalid"):
        load_checkpoint("")


def test_the_learned_planner_still_plays_a_whole_episode(planner):
    run = rollout(planner, ScenarioConfig(), seed=0, steps=5)
    assert run.violations.sum() == 0 and np.all(np.isfinite(run.sum_rate_bps))


# -- the other public functions of learned ------------------------------------------------


def test_gae_checks_its_tensors():
    r, z, end = torch.ones(3), torch.zeros(3), torch.tensor([False, False, True])
    assert gae(r, z, z, end, 0.5, 1.0)[0].shape == (3,)
    with pytest.raises(TypeError, match="rewards must be a floating-point torch.Tensor"):
        gae(None, z, z, end, 0.5, 1.0)
    with pytest.raises(ValueError, match="values contains NaN"):
        gae(r, torch.full((3,), float("nan")), z, end, 0.5, 1.0)
    with pytest.raises(ValueError, match=r"next_values has shape \(2,\); it must match rewards"):
        gae(r, z, torch.zeros(2), end, 0.5, 1.0)
    with pytest.raises(TypeError, match="episode_end must be a bool torch.Tensor"):
        gae(r, z, z, end.float(), 0.5, 1.0)
    with pytest.raises(ValueError, match="gamma=nan is invalid"):
        gae(r, z, z, end, float("nan"), 1.0)
    with pytest.raises(ValueError, match="lam=2 is invalid"):
        gae(r, z, z, end, 0.5, 2)


def test_ppo_loss_checks_its_tensors_and_config():
    x = torch.zeros(4)
    loss, _ = ppo_loss(x, x, x, x, x, x, x, PPOConfig())
    assert torch.isfinite(loss)
    with pytest.raises(ValueError, match="advantages contains NaN"):
        ppo_loss(x, x, torch.full((4,), float("nan")), x, x, x, x, PPOConfig())
    with pytest.raises(ValueError, match="entropy has shape"):
        ppo_loss(x, x, x, x, x, x, torch.zeros(3), PPOConfig())
    with pytest.raises(ValueError, match="cfg=None is invalid"):
        ppo_loss(x, x, x, x, x, x, x, None)


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"embed_dim": 10**6}, "embed_dim"),
        ({"hidden_sizes": (10**9,)}, "hidden_sizes"),
        ({"encoder_layers": 10**9}, "encoder_layers"),
        ({"shared_parameters": False, "n_agents": 10**5}, "n_agents"),
    ],
)
def test_an_architecture_too_large_to_build_is_refused_with_its_size(changes, field):
    with pytest.raises(ValueError, match=f"{field}=.* is invalid: .*MAX_PARAMETERS.*GiB"):
        ModelConfig(**changes)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"n_actions": 5}, r"n_actions=5 is invalid: must be an integer in \[7, 7\]"),
        ({"length_scale_m": 1e-300}, "length_scale_m=1e-300 is invalid"),
        ({"length_scale_m": float("inf")}, "length_scale_m=inf is invalid"),
    ],
)
def test_model_config_refuses_values_the_network_cannot_use(changes, message):
    with pytest.raises(ValueError, match=message):
        ModelConfig(**changes)


@pytest.mark.parametrize("runs", [10**13, 10**400])
def test_a_training_run_of_absurd_length_is_refused_with_its_estimate(runs):
    with pytest.raises(ValueError, match=r"runs=.* is invalid: .*estimated .* CPU-years"):
        TrainConfig(runs=runs)


def test_updates_are_counted_exactly():
    cfg = TrainConfig(runs=10**9 + 1, num_envs=3)
    assert cfg.updates == (10**9 + 1 + 2) // 3
    assert TrainConfig(runs=32, num_envs=16).updates == 2


def test_threads_beyond_any_machine_are_refused():
    with pytest.raises(ValueError, match=r"threads=1000000000000 is invalid: .*\[1, 1024\]"):
        TrainConfig(threads=10**12)


def test_a_training_batch_that_cannot_fit_in_memory_is_refused_before_any_file(tmp_path):
    cfg = _tiny(tmp_path, "huge", runs=10**8, num_envs=10**8)
    assert rollout_memory_bytes(cfg) > 2**40
    with pytest.raises(ValueError, match=r"num_envs=100000000 is invalid: .*GiB"):
        train(cfg)
    assert list(tmp_path.iterdir()) == []
    assert rollout_memory_bytes(TrainConfig()) < 2**30  # the paper's batch: well inside


def test_a_missing_checkpoint_is_a_file_not_found_and_a_value_error(tmp_path):
    from learned.policy import CheckpointNotFoundError

    for call, name in (
        (lambda p: load_policy(p), "name_or_path"),
        (lambda p: load_checkpoint(p), "path"),
        (lambda p: resume_config(p), "checkpoint"),
    ):
        with pytest.raises(CheckpointNotFoundError, match=f"{name}=.*no checkpoint at") as err:
            call(tmp_path / "nothing.pt")
        assert isinstance(err.value, FileNotFoundError) and isinstance(err.value, ValueError)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"model": None}, "model=None is invalid"),
        ({"algo": "dqn"}, "algo='dqn' is invalid"),
        ({"scenario_config": None}, "scenario_config=None is invalid"),
        ({"seed": float("nan")}, "seed=nan is invalid"),
        ({"runs_done": -1}, "runs_done=-1 is invalid"),
        ({"training_wall_s": float("inf")}, "training_wall_s=inf is invalid"),
        ({"final_metrics": None}, "final_metrics=None is invalid"),
        ({"final_metrics": {"x": "1"}}, r"final_metrics\['x'\]='1' is invalid"),
        ({"model_state": "weights"}, "model_state='weights' is invalid"),
    ],
)
def test_make_checkpoint_names_a_bad_argument(changes, message):
    model = ActorCritic(ModelConfig(), generator=torch.Generator())
    args = dict(
        kind="policy",
        model=model,
        algo="da-ppo",
        scenario_config=ScenarioConfig(),
        train_config={},
        seed=0,
        updates_done=0,
        runs_done=0,
        agent_steps=0,
        training_wall_s=0.0,
        final_metrics={},
        commit=None,
    )
    with pytest.raises(ValueError, match=message):
        make_checkpoint(**{**args, **changes})


def test_the_attention_and_masking_helpers_check_their_tensors():
    from learned.model import masked_attention, masked_logits

    q, k, mask = torch.ones(1, 2), torch.zeros(1, 3, 2), torch.ones(1, 3, dtype=torch.bool)
    assert masked_attention(q, k, k, mask).shape == (1, 2)
    with pytest.raises(ValueError, match="keys contains NaN"):
        masked_attention(q, torch.full((1, 3, 2), float("nan")), k, mask)
    with pytest.raises(ValueError, match=r"mask must have shape \(1, 3\)"):
        masked_attention(q, k, k, mask[:, :2])
    with pytest.raises(TypeError, match="mask must be a bool torch.Tensor"):
        masked_attention(q, k, k, mask.float())
    logits = torch.zeros(2, 7)
    with pytest.raises(ValueError, match="logits contains NaN"):
        masked_logits(torch.full((2, 7), float("nan")), None)
    with pytest.raises(ValueError, match=r"feasible must have logits' shape \(2, 7\)"):
        masked_logits(logits, torch.ones(2, 6, dtype=torch.bool))
    with pytest.raises(ValueError, match="cfg=None is invalid: must be a ModelConfig"):
        ActorCritic(None)


def test_block_sizes_and_metric_columns_refuse_absurd_sizes():
    from learned.train import block_sizes, metric_columns

    assert block_sizes(5, 2) == [2, 2, 1]
    with pytest.raises(ValueError, match="rollout_block=0 is invalid"):
        block_sizes(5, 0)
    with pytest.raises(ValueError, match=r"batch=.* is invalid: .*MAX_BLOCKS"):
        block_sizes(10**12, 1)
    with pytest.raises(ValueError, match="n_agents=1000000000000 is invalid"):
        metric_columns(10**12)


# -- wave 2: read_metrics and gae's mask --------------------------------------------------------
@pytest.mark.parametrize("path", [None, 1.5, object()])
def test_read_metrics_refuses_a_non_path_naming_it(path):
    with pytest.raises(TypeError, match=r"^path=.* is invalid: must be a path"):
        read_metrics(path)


@pytest.mark.parametrize(("which", "why"), [("", "empty"), ("missing", "no file"), (".", "dir")])
def test_read_metrics_refuses_a_missing_or_non_regular_file_naming_path(tmp_path, which, why):
    path = "" if which == "" else str(tmp_path / "missing.csv") if which == "missing" else tmp_path
    with pytest.raises(ValueError, match=rf"^path=.* is invalid: must be a metrics.csv .*{why}"):
        read_metrics(path)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("a,b\n1,2\n3\n", "line 3 has 1 cells"),
        ("a,b\n1,2,3\n", "line 2 has 3 cells"),
        ("a,b\n1,x\n", "line 2, column 'b' holds 'x'"),
        ("a,b\n1,1_000\n", "holds '1_000'"),
        ("a,b\n1,\n", "holds ''"),
        ("a,a\n1,2\n", "repeats a column"),
        ("a,b\n", "header and metrics rows"),
        ("", "header and metrics rows"),
    ],
)
def test_read_metrics_refuses_a_bad_cell_or_column_naming_path(tmp_path, text, match):
    path = tmp_path / "metrics.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=rf"^path=.* is invalid: .*{re.escape(match)}"):
        read_metrics(path)


def test_read_metrics_reads_what_training_writes(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("update,explained_variance,x\n1,nan,-1.5e-3\n2,0.25,inf\n")
    m = read_metrics(path)
    assert list(m) == ["update", "explained_variance", "x"]
    assert m["update"].tolist() == [1.0, 2.0] and np.isnan(m["explained_variance"][0])
    assert m["x"].tolist() == [-1.5e-3, np.inf]


def test_gae_refuses_a_missing_episode_end():
    r = torch.ones(4, 2)
    with pytest.raises(TypeError, match="episode_end=None is invalid"):
        gae(r, r, r, None, 0.9, 0.95)
