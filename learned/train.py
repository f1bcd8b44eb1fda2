"""Training of DA-PPO and SA-PPO (Algorithm 1), CleanRL style: the whole loop in one file.

One **update** plays ``num_envs`` runs in parallel on a :class:`VectorEnv`
(each run: a random MAP deployment, static UEs, T_e = 300 slots, per
Algorithm 1), then takes ``epochs`` passes of minibatch Adam steps on the
PPO loss over every agent-step of those runs. ``runs`` counts episodes (the
paper trains 10 000). Every agent is one sample stream of one shared policy
(parameter sharing), its value from its own observation; by default each agent
learns the team-mean reward (``team_reward``, see its docstring for why) and
the learning rate decays linearly from ``PPOConfig.learning_rate`` at the first
update to ``learning_rate / updates`` at the last (``PPOConfig.anneal_lr``).

Outputs, in ``out_dir / run_name`` (default name ``<algo>-seed<seed>``):

* ``metrics.csv``: one row per update, flushed as it is written (columns in
  :data:`METRIC_COLUMNS`, per-agent columns ``reward_agent_i`` and
  ``delta_agent_i`` after ``reward_mean`` and ``delta_mean``);
* ``checkpoint.pt``: training checkpoint (weights, Adam state, torch generator
  state, counters) every ``checkpoint_every`` updates, at the end and on
  KeyboardInterrupt (then with the state after the last *completed* update, so
  nothing finished is lost);
* ``policy.pt``: the same weights without optimizer state, for
  :func:`learned.load_policy`.

**Seeding and resume.** Nothing touches the global random state. The network
is initialised from a ``torch.Generator`` seeded from ``seed``; actions and
minibatches are drawn from a second one whose state is checkpointed. The
environment is reset at every update with a seed derived from ``(seed,
update index)``, so the runs of an update never depend on the previous
updates and no environment state has to be saved (there is no numpy
Generator of the trainer's own). Resuming from a checkpoint therefore
continues exactly the curve an uninterrupted run would have produced (same
rows in ``metrics.csv`` except the timing columns); rows the CSV holds beyond
the checkpoint (written after it, before a crash) are dropped first.

**Fine-tuning.** ``init_from`` starts a new run from another checkpoint's weights
(same architecture) instead of the seeded initialisation: a fresh optimizer, schedule,
counters and curve, the source's checksum kept in ``init_tensors_sha256``. The shipped
recipe uses it for its second stage, on the sum-rate reward (``reward.delta_mode =
"none"``; learned/README.md, "Lever 7").

**Rollout blocks and Ray.** With ``rollout_block`` = G the runs of an update are
played as blocks of G envs, each block with its own ``VectorEnv`` seeded from
``(seed, update, block)``, its own action generator seeded likewise and its own
policy forward pass (a forward pass over more rows is not bit-identical per row,
so blocks never share one). A block's arrays then depend only on the weights and
on ``(seed, update, block)``, and ``backend="ray"`` plays consecutive runs of
blocks on Ray actors (one torch thread each; weights sent each update with
``ray.put``), concatenates them in env order and updates as locally: the metrics
and weights equal ``backend="local"`` with the same G bit for bit (on machines
whose CPUs compute the network the same way). Minibatches still come from the
learner's generator, so resume works as above, on either backend. The default
(None) keeps the single batch and single generator of the shipped runs.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from learned.model import (
    ALGORITHMS,
    UE_MAP_FEATURES,
    ActorCritic,
    ModelConfig,
    flatten_obs,
    masked_logits,
)
from learned.policy import (
    CheckpointNotFoundError,
    git_commit,
    load_checkpoint,
    make_checkpoint,
    save_checkpoint,
)
from learned.ppo import PPOConfig, gae, ppo_loss
from mapopt.config import PRESETS, ScenarioConfig
from mapopt.env import VectorEnv
from mapopt.kinematics import feasible_actions
from mapopt.storage import atomic_write, make_directory, open_lock_file
from mapopt.units import BPS_PER_MBPS
from mapopt.validation import (
    REJECT,
    Boolean,
    Constraint,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
    Validated,
    available_memory_bytes,
    invalid,
    validate,
)

METRIC_COLUMNS = (
    "update",
    "runs_done",
    "agent_steps",
    "wall_s",
    "rollout_s",
    "update_s",
    "reward_mean",
    "delta_mean",
    "sum_rate_mbps",
    "load_mean",
    "coverage",
    "target_distance_m",
    "final_target_distance_m",
    "reached_frac",
    "final_sum_rate_mbps",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_frac",
    "explained_variance",
    "learning_rate",
)
"""CSV columns; ``reward_agent_i`` / ``delta_agent_i`` follow ``reward_mean`` / ``delta_mean``.

``reward_*`` and ``delta_*`` (Gompertz delta of Remark 1), ``sum_rate_mbps``
(R(t)), ``load_mean`` (mean over MAPs of L_i, the share of UEs a MAP serves),
``coverage`` (share of UEs served by a MAP) and ``target_distance_m`` are
means over every slot of the update's runs; ``final_*`` and ``reached_frac``
(share of MAPs within d_0 of their assigned centroid) over the last 10 % of
slots. Losses are means over the update's minibatches.
"""

_STREAM_INIT, _STREAM_SAMPLING, _STREAM_ENV = 1, 2, 3
_STREAM_BLOCK_ENV, _STREAM_BLOCK_SAMPLING = 4, 5

MAX_THREADS = 1024
"""Most torch threads a run may ask for: far beyond any machine's cores (torch would try to
start every one of them)."""
SECONDS_PER_AGENT_STEP = 5.2e-5
"""Single-core seconds of one agent-step of the rollout, and again of one agent-step of
each PPO epoch, at the default architecture: the shipped ``da-ppo-paper`` run's
``rollout_s`` (0.75 s) and ``update_s`` (3.0 s, 4 epochs) per 14 400 agent-steps
(``learned/checkpoints/da-ppo-paper-metrics.csv``). Only the up-front refusal reads it."""
MAX_TRAINING_CPU_S = 100 * 365.25 * 86_400.0
"""A run estimated (:func:`training_cpu_s`) to take longer on one core than this (100
years) is refused at construction rather than started."""
_YEAR_S = 365.25 * 86_400.0


def training_cpu_s(config: TrainConfig) -> float:
    """Estimated single-core seconds of ``config``'s whole run (rollouts and PPO epochs)."""
    validate("config", config, InstanceOf(TrainConfig))
    scen = config.scenario
    agent_steps = config.runs * scen.episode_length_slots * scen.n_maps
    try:
        return float(agent_steps) * SECONDS_PER_AGENT_STEP * (1 + config.ppo.epochs)
    except OverflowError:  # an int beyond the float range
        return math.inf


def rollout_memory_bytes(config: TrainConfig) -> int:
    """Estimated peak memory of one update's rollout and PPO pass: per agent-step the
    float32 observations (kept twice while they are stacked), the feasibility, actions,
    log-probabilities, values and rewards, plus the network's activations over a forward
    pass (the batch's agents while playing, a minibatch with gradients while learning)."""
    validate("config", config, InstanceOf(TrainConfig))
    scen, model = config.scenario, config.model
    assert model is not None
    k = scen.observation.max_neighbour_ues
    j = scen.observation.max_neighbour_maps
    floats = 3 + 3 * k + 3 * j + (4 * k + j + 1 if model.link_features else 0)
    floats += UE_MAP_FEATURES * k if model.map_features else 0  # ue_clearance
    per_step = 2 * (4 * floats + k + j) + 200
    batch = min(config.num_envs, config.runs)
    steps = scen.episode_length_slots * batch * scen.n_maps
    rows = max(batch * scen.n_maps, min(config.ppo.minibatch_size, steps))
    hidden = max((*model.hidden_sizes, 1))
    activations = rows * ((k + j + 1) * model.embed_dim * 3 * model.encoder_layers + hidden) * 4
    return steps * per_step + 4 * activations  # activations: forward, gradients, temporaries


def check_fits(config: TrainConfig) -> None:
    """Refuse (``ValueError``, with the estimate) a run whose update would not fit in the
    memory available now (:func:`rollout_memory_bytes`)."""
    need = rollout_memory_bytes(config)  # checks config
    have = available_memory_bytes()
    if have is not None and need > have:
        raise invalid(
            "num_envs",
            config.num_envs,
            f"small enough for one update to fit in memory: estimated {need / 2**30:.3g} GiB, "
            f"{have / 2**30:.3g} GiB available (fewer envs, slots, MAPs or sensed UEs)",
        )


BACKENDS = ("local", "ray")
"""Where the rollouts of :func:`train` run: in the process, or on Ray actors."""
DEFAULT_ROLLOUT_BLOCK = 8
"""Envs per rollout block when ``backend="ray"`` and ``rollout_block`` is None."""


def derived_seed(seed: int, stream: int, index: int = 0, *more: int) -> int:
    """A 63-bit seed for one purpose, independent across ``(stream, index, *more)`` (each a
    non-negative integer).

    >>> derived_seed(0, 1) == derived_seed(0, 1) != derived_seed(0, 2)
    True
    """
    entropy = [validate(n, x, Integer(0)) for n, x in (("seed", seed), ("stream", stream),
               ("index", index), *((f"more[{i}]", x) for i, x in enumerate(more)))]  # fmt: skip
    return int(np.random.SeedSequence(entropy).generate_state(1, np.uint64)[0] >> 1)


class _Path(Constraint):
    """A path (str or os.PathLike), stored as a str so that the config stays JSON."""

    def convert(self, value: Any) -> Any:
        if not isinstance(value, (str, os.PathLike)):
            return REJECT
        text = os.fspath(value)
        return text if isinstance(text, str) and text else REJECT

    def describe(self) -> str:
        return "a non-empty path (str or os.PathLike)"


@dataclass(frozen=True)
class TrainConfig(Validated):
    """One training run of DA-PPO or SA-PPO.

    >>> cfg = TrainConfig(algo="sa-ppo", runs=32, seed=3)
    >>> cfg.name, cfg.model.use_map_attention, cfg.updates
    ('sa-ppo-seed3', False, 2)
    >>> TrainConfig(num_envs=0)
    Traceback (most recent call last):
    ...
    ValueError: num_envs=0 is invalid: must be an integer in [1, inf]
    """

    algo: str = "da-ppo"
    """``da-ppo`` (dual attention, the paper's method) or ``sa-ppo`` (UE attention only)."""
    runs: int = 10_000
    """Training runs (episodes) in total (Section IV: 10 000)."""
    num_envs: int = 16
    """Runs played in parallel per PPO update (the last batch may be smaller)."""
    seed: int = 0
    """Seeds the network initialisation, the action sampling and every run's scenario."""
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    """The training scenario; the default is the paper's (static UEs, T_e = 300 slots)."""
    scenario_preset: str | None = None
    """Name of the ``ScenarioConfig.preset`` that ``scenario`` was built from (metadata
    kept in the checkpoints; ``scenario`` is the whole truth); None if not recorded."""
    model: ModelConfig | None = None
    """Architecture; None: ``ModelConfig.for_algorithm(algo)``."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO settings (default: standard 0.2 clip, lr 1e-3 decayed linearly over the run;
    see :mod:`learned.ppo`)."""
    mask_infeasible_moves: bool = True
    """Give zero probability to moves that would leave the operating zone (C4), in
    training and in testing, so the environment never has to clip a move (not in
    the paper; without it such a move is a wasted hover)."""
    team_reward: float = 1.0
    """Weight w of the team reward in each agent's training signal,
    (1 - w) r_i + w mean_j r_j. The paper trains each agent on its own r_i (w = 0);
    with w = 0 the reward rose, then fell as the policy sharpened, with the MAPs
    converging on one cluster: the one-to-one target assignment couples the
    agents' rewards, and independent PPO ignores the effect of an agent's moves on
    the others' assignments and rewards. w = 1 (every agent learns the mean reward)
    aligns each update with the team objective and trained stably. The metrics
    always report the environment's own r_i."""
    threads: int = 1
    """``torch.set_num_threads`` for the run."""
    out_dir: str = "runs"
    """Parent directory of the run directory."""
    run_name: str | None = None
    """Run directory name; None: ``<algo>-seed<seed>``."""
    checkpoint_every: int = 10
    """Write the training checkpoint every this many updates (and at the end)."""
    resume_from: str | None = None
    """Training checkpoint to continue from (see :func:`resume_config`)."""
    init_from: str | None = None
    """Policy or training checkpoint whose network weights start this run (fine-tuning):
    its ``model_config`` must equal ``model``; the optimizer, the learning-rate schedule,
    the counters and the curve start afresh. None: the seeded initialisation."""
    init_tensors_sha256: str | None = None
    """Set by :func:`train` from the ``init_from`` file (its weights' checksum), so a
    checkpoint names the weights it started from; leave None."""
    progress: bool = True
    """Show a tqdm progress bar (reward, sum-rate, coverage) on stderr."""
    rollout_block: int | None = None
    """None (with ``backend="local"``): one ``VectorEnv`` of the whole batch and one
    action generator, as in the shipped runs. An integer G: the batch is played as
    blocks of G envs (the last one may be smaller), each block its own ``VectorEnv``
    with its own seed and its own action generator, both derived from ``(seed,
    update, block)``, and its own policy forward pass; the result then does not
    depend on which process plays which block, so ``backend="ray"`` gives the same
    numbers as ``backend="local"`` with the same G. Changes the numbers against
    None. With ``backend="ray"``, None becomes :data:`DEFAULT_ROLLOUT_BLOCK`."""
    backend: str = "local"
    """``local``: rollouts in this process. ``ray``: each update's blocks are split
    across ``rollout_workers`` Ray actors (needs the ``ray`` package)."""
    address: str | None = None
    """Ray cluster to join (``ray.init(address=...)``); None: start a local Ray
    instance with ``rollout_workers`` CPUs and shut it down at the end. Only with
    ``backend="ray"``."""
    rollout_workers: int = 2
    """Ray actors that play the rollouts (one CPU and one torch thread each); only used
    with ``backend="ray"``. More workers than blocks leaves some idle."""

    _parameter_constraints = {
        "algo": Options(ALGORITHMS),
        "runs": Integer(1),
        "num_envs": Integer(1),
        "seed": Integer(0),
        "scenario": InstanceOf(ScenarioConfig),
        "scenario_preset": Optional(Options(PRESETS)),
        "model": Optional(InstanceOf(ModelConfig)),
        "ppo": InstanceOf(PPOConfig),
        "mask_infeasible_moves": Boolean(),
        "team_reward": Real(0, 1),
        "threads": Integer(1, MAX_THREADS),
        "out_dir": _Path(),
        "run_name": Optional(InstanceOf(str, "a plain directory name")),
        "checkpoint_every": Integer(1),
        "resume_from": Optional(_Path()),
        "init_from": Optional(_Path()),
        "init_tensors_sha256": Optional(InstanceOf(str, "None or a hex checksum")),
        "progress": Boolean(),
        "rollout_block": Optional(Integer(1)),
        "backend": Options(BACKENDS),
        "address": Optional(InstanceOf(str, "None or a Ray address such as 'auto'")),
        "rollout_workers": Integer(1),
    }

    def _check(self) -> None:
        if self.model is None:
            object.__setattr__(self, "model", ModelConfig.for_algorithm(self.algo))
        model = self.model
        assert model is not None
        if model.use_map_attention != (self.algo == "da-ppo"):
            raise invalid(
                "model.use_map_attention",
                model.use_map_attention,
                f"{self.algo == 'da-ppo'} for algo={self.algo!r}",
            )
        if not model.shared_parameters and model.n_agents != self.scenario.n_maps:
            raise invalid(
                "model.n_agents", model.n_agents, f"scenario.n_maps={self.scenario.n_maps}"
            )
        if self.init_tensors_sha256 is not None and self.init_from is None:
            raise invalid("init_tensors_sha256", self.init_tensors_sha256, "None without init_from")
        name = self.run_name
        if name is not None and (not name or "/" in name or name in (".", "..")):
            raise invalid("run_name", name, "None or a plain directory name")
        if self.backend == "ray" and self.rollout_block is None:
            object.__setattr__(self, "rollout_block", DEFAULT_ROLLOUT_BLOCK)
        if self.address is not None:
            if self.backend != "ray":
                raise invalid("address", self.address, "None with backend='local'")
            if not self.address.strip():
                raise invalid("address", self.address, "None or a non-empty Ray address")
        cpu_s = training_cpu_s(self)
        if cpu_s > MAX_TRAINING_CPU_S:
            raise invalid(
                "runs",
                self.runs,
                f"small enough to train in at most {MAX_TRAINING_CPU_S / _YEAR_S:.0f} CPU-years "
                f"(MAX_TRAINING_CPU_S); estimated {cpu_s / _YEAR_S:.3g} CPU-years for "
                f"{self.runs} runs of {self.scenario.episode_length_slots} slots and "
                f"{self.scenario.n_maps} MAPs with {self.ppo.epochs} epochs",
            )

    @property
    def name(self) -> str:
        """The run's name: ``run_name`` or ``<algo>-seed<seed>``."""
        return self.run_name or f"{self.algo}-seed{self.seed}"

    @property
    def run_dir(self) -> Path:
        """Where the metrics and checkpoints go."""
        return Path(self.out_dir) / self.name

    @property
    def updates(self) -> int:
        """PPO updates for ``runs`` runs in batches of ``num_envs``."""
        return -(-self.runs // self.num_envs)  # exact for any size (a float ceil overflows)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (for checkpoints; JSON-serialisable)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["scenario"] = self.scenario.to_dict()
        d["model"] = self.model.to_dict()  # type: ignore[union-attr]
        d["ppo"] = self.ppo.to_dict()
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s) {sorted(unknown)}")
        d = dict(data)
        d["scenario"] = ScenarioConfig.from_dict(d.get("scenario", {}))
        d["model"] = ModelConfig.from_dict(d["model"]) if d.get("model") else None
        d["ppo"] = PPOConfig.from_dict(d.get("ppo", {}))
        return cls(**d)


# Fields that must agree between a checkpoint and the config that resumes it.
_RESUME_FIXED = (
    "algo",
    "num_envs",
    "seed",
    "scenario",
    "model",
    "ppo",
    "mask_infeasible_moves",
    "team_reward",
    "rollout_block",
)


#: The TrainConfig fields a resumed run may change (the others are the saved run's).
RESUMABLE = (
    "runs",
    "threads",
    "checkpoint_every",
    "progress",
    "backend",
    "address",
    "rollout_workers",
)


def resume_config(checkpoint: str | Path, **changes: Any) -> TrainConfig:
    """The config of a training checkpoint, set to resume it, with ``changes``.

    The run continues in the checkpoint's directory. Only ``runs`` (the new
    total), ``threads``, ``checkpoint_every``, ``progress`` and where the rollouts
    run (``backend``, ``address``, ``rollout_workers``) may change; a run with
    ``rollout_block`` set continues with the same numbers on either backend.
    """
    bad = sorted(set(changes) - set(RESUMABLE))
    if bad:
        raise ValueError(f"cannot change {bad} when resuming; allowed: {sorted(RESUMABLE)}")
    path = _as_checkpoint_path("checkpoint", checkpoint)
    ckpt = load_checkpoint(path, kind="training")
    data = dict(ckpt["train_config"])
    if changes.get("backend") == "local" and "address" not in changes:
        data["address"] = None  # a ray run resumed locally leaves its cluster behind
    data.update(changes)
    data["out_dir"] = str(path.resolve().parent.parent)
    data["run_name"] = path.resolve().parent.name
    data["resume_from"] = str(path)
    return TrainConfig.from_dict(data)


def _as_checkpoint_path(name: str, value: Any) -> Path:
    """An existing file's path, or an error naming ``name`` (TypeError for another type)."""
    if not isinstance(value, str | os.PathLike) or not isinstance(os.fspath(value), str):
        raise TypeError(f"{name}={value!r:.80} is invalid: must be a path (str or os.PathLike)")
    path = Path(os.fspath(value))
    if not os.fspath(value) or not path.is_file():
        raise CheckpointNotFoundError(
            f"{name}={os.fspath(value)!r} is invalid: no checkpoint at {path}"
        )
    return path


@dataclass
class TrainResult:
    """What :func:`train` produced."""

    run_dir: Path
    """The run directory."""
    metrics_path: Path
    """``metrics.csv``."""
    checkpoint_path: Path
    """The last training checkpoint."""
    policy_path: Path
    """The policy file (weights and metadata, no optimizer state)."""
    updates_done: int
    """PPO updates completed (this run and any it resumed)."""
    runs_done: int
    """Training runs (episodes) completed."""
    agent_steps: int
    """Agent-steps (slots x MAPs) of experience used."""
    wall_s: float
    """Training wall time, resumed parts included."""
    interrupted: bool
    """True if a KeyboardInterrupt stopped the run early."""
    final_metrics: dict[str, float]
    """The last metrics row."""


class _MetricsWriter:
    """Appends rows to the CSV and flushes each one.

    The file is opened below ``root`` without following links (:mod:`mapopt.storage`): a
    symbolic link planted at it (dangling or not) or a second hard link is refused, and the
    rows a resume keeps are rewritten into a new file renamed into place, so no write ever
    reaches a file outside ``root``.
    """

    def __init__(
        self,
        path: Path,
        columns: list[str],
        keep_until_update: int | None,
        *,
        root: Path | None = None,
    ) -> None:
        self.path = path
        self.columns = columns
        if keep_until_update is not None and path.exists():
            with path.open(newline="") as fh:
                rows = list(csv.DictReader(fh))
            if rows and list(rows[0]) != columns:
                raise ValueError(f"{path} has other columns than this run writes")
            rows = [r for r in rows if int(r["update"]) <= keep_until_update]

            def rewrite(fh: Any) -> None:
                w = csv.DictWriter(fh, fieldnames=columns)
                w.writeheader()
                w.writerows(rows)

            atomic_write(path, rewrite, binary=False, root=root)
        elif path.exists() and path.stat().st_size > 0:
            raise ValueError(
                f"{path} exists: resume from its checkpoint or choose another run name/out dir"
            )
        fd = open_lock_file(path, root=root)  # a regular file with one link, or refused
        try:
            self._fh = os.fdopen(fd, "a", newline="")  # appends from the end
        except BaseException:
            os.close(fd)
            raise
        self._writer = csv.DictWriter(self._fh, fieldnames=columns)
        if os.fstat(fd).st_size == 0:
            self._writer.writeheader()
            self._fh.flush()

    def write(self, row: dict[str, float]) -> None:
        self._writer.writerow(row)
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


MAX_METRIC_AGENTS = 10**6
"""Most MAPs the metrics CSV names a column pair for (two million columns)."""


def metric_columns(n_agents: int) -> list[str]:
    """The CSV header for ``n_agents`` MAPs (at most ``MAX_METRIC_AGENTS``)."""
    n_agents = validate("n_agents", n_agents, Integer(1, MAX_METRIC_AGENTS))
    cols: list[str] = []
    for c in METRIC_COLUMNS:
        cols.append(c)
        if c in ("reward_mean", "delta_mean"):
            stem = c.split("_")[0]
            cols += [f"{stem}_agent_{i}" for i in range(n_agents)]
    return cols


def collect_runs(
    model: ActorCritic,
    env: VectorEnv,
    env_seed: int,
    generator: torch.Generator,
    mask_infeasible: bool,
    team_reward: float = 0.0,
) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
    """Play one batch of runs to the end with the current policy (sampled actions).

    Returns the rollout as (T, B, M, ...) tensors (observations, feasibility,
    actions, log-probs, values, next values, rewards, episode ends) and the
    batch's environment metrics.
    """
    raw = _play(model, env, env_seed, generator, mask_infeasible)
    return _assemble(raw, env.config, env.n_agents, team_reward)


_RAW_TENSORS = ("feasible", "action", "logp", "value", "next_value")
_RAW_ARRAYS = ("reward", "delta", "rate", "load", "coverage", "dist", "term", "end")


def _play(
    model: ActorCritic,
    env: VectorEnv,
    env_seed: int,
    generator: torch.Generator,
    mask_infeasible: bool,
) -> dict[str, Any]:
    """The raw rollout of one batch: every entry has the runs on axis 1, in env order.

    ``obs`` (a dict) and :data:`_RAW_TENSORS` are (T, B*M, ...) tensors (rows
    env-major); :data:`_RAW_ARRAYS` are (T, B, ...) numpy arrays. Raw rollouts of
    consecutive env slices concatenate along axis 1 into the raw rollout of the
    whole batch (:func:`_concat_raw`).
    """
    cfg = env.config
    steps = cfg.episode_length_slots
    obs = env.reset(seed=env_seed)
    b, m = env.num_envs, env.n_agents
    store: dict[str, list] = {k: [] for k in ("obs", "feasible", "action", "logp", "value")}
    rec: dict[str, list] = {k: [] for k in _RAW_ARRAYS}
    next_obs_values = []
    model.eval()
    with torch.no_grad():
        for _ in range(steps):
            flat, index, _, _ = flatten_obs(obs, model.cfg.obs_keys)
            feas = torch.as_tensor(feasible_actions(obs["position_m"], cfg).reshape(b * m, -1))
            logits, value = model(flat, index)
            logits = masked_logits(logits, feas if mask_infeasible else None)
            action = torch.multinomial(torch.softmax(logits, -1), 1, generator=generator)[:, 0]
            logp = torch.log_softmax(logits, -1).gather(1, action[:, None])[:, 0]
            store["obs"].append(flat)
            store["feasible"].append(feas)
            store["action"].append(action)
            store["logp"].append(logp)
            store["value"].append(value)
            obs, reward, term, trunc, info = env.step(action.view(b, m).numpy())
            rec["reward"].append(reward)
            rec["delta"].append(info["delta"])
            rec["rate"].append(info["sum_rate_bps"])
            rec["load"].append(info["load"])
            rec["coverage"].append(info["coverage"])
            rec["dist"].append(info["target_distance_m"])
            rec["term"].append(term)
            rec["end"].append(term | trunc)
            if (term | trunc).any():
                # auto_reset=False: obs is the last observation of the ended runs
                f2, i2, _, _ = flatten_obs(obs, model.cfg.obs_keys)
                next_obs_values.append(model(f2, i2)[1].view(b, m))
            else:
                next_obs_values.append(None)
        if not rec["end"][-1].all():
            raise RuntimeError("a batch of runs must end together (episode_length_slots)")
    value = torch.stack(store["value"]).view(steps, b, m)
    nxt = torch.empty_like(value)
    for t in range(steps):
        ended = torch.as_tensor(rec["end"][t])[:, None]
        following = value[t + 1] if t + 1 < steps else torch.zeros_like(value[t])
        boot = next_obs_values[t] if next_obs_values[t] is not None else following
        v = torch.where(ended, boot, following)
        nxt[t] = v * (~torch.as_tensor(rec["term"][t]))[:, None]
    raw: dict[str, Any] = {
        "obs": {k: torch.stack([o[k] for o in store["obs"]]) for k in store["obs"][0]},
        "feasible": torch.stack(store["feasible"]),
        "action": torch.stack(store["action"]),
        "logp": torch.stack(store["logp"]),
        "value": value.reshape(steps, b * m),
        "next_value": nxt.reshape(steps, b * m),
    }
    raw.update({k: np.stack(v) for k, v in rec.items()})
    return raw


def _concat_raw(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Raw rollouts of consecutive env slices, joined in env order (axis 1)."""
    if len(parts) == 1:
        return parts[0]
    out: dict[str, Any] = {
        "obs": {k: torch.cat([p["obs"][k] for p in parts], 1) for k in parts[0]["obs"]}
    }
    out.update({k: torch.cat([p[k] for p in parts], 1) for k in _RAW_TENSORS})
    out.update({k: np.concatenate([p[k] for p in parts], 1) for k in _RAW_ARRAYS})
    return out


def _assemble(
    raw: dict[str, Any], cfg: ScenarioConfig, m: int, team_reward: float
) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
    """The rollout for :func:`ppo_update` and the batch's metrics from a raw rollout."""
    steps = cfg.episode_length_slots
    reward = raw["reward"]  # (T, B, M)
    b = reward.shape[1]
    signal = reward
    if team_reward:
        signal = (1.0 - team_reward) * signal + team_reward * signal.mean(axis=2, keepdims=True)
    rollout = {
        "obs": raw["obs"],
        "feasible": raw["feasible"],
        "action": raw["action"],
        "logp": raw["logp"],
        "value": raw["value"],
        "next_value": raw["next_value"],
        "reward": torch.as_tensor(signal, dtype=torch.float32).view(steps, -1),
        "end": torch.as_tensor(raw["end"])[:, :, None].expand(steps, b, m),
        "index": torch.arange(m).repeat(b),
    }
    rollout["end"] = rollout["end"].reshape(steps, b * m)
    delta = raw["delta"]
    dist = raw["dist"]
    tail = max(1, steps // 10)
    d0 = cfg.reward.d0_m
    metrics: dict[str, float] = {"reward_mean": float(reward.mean())}
    for i in range(m):
        metrics[f"reward_agent_{i}"] = float(reward[:, :, i].mean())
    metrics["delta_mean"] = float(delta.mean())
    for i in range(m):
        metrics[f"delta_agent_{i}"] = float(delta[:, :, i].mean())
    rate = raw["rate"]
    metrics.update(
        sum_rate_mbps=float(rate.mean() / BPS_PER_MBPS),
        load_mean=float(raw["load"].mean()),
        coverage=float(raw["coverage"].mean()),
        target_distance_m=float(dist.mean()),
        final_target_distance_m=float(dist[-tail:].mean()),
        reached_frac=float((dist[-tail:] <= d0).mean()),
        final_sum_rate_mbps=float(rate[-tail:].mean() / BPS_PER_MBPS),
    )
    return rollout, metrics


MAX_BLOCKS = 10**6
"""Most rollout blocks one update is split into (a million VectorEnvs is already far beyond
any memory)."""


def block_sizes(batch: int, rollout_block: int) -> list[int]:
    """Envs of each rollout block of a batch: blocks of ``rollout_block``, the last smaller.

    At most :data:`MAX_BLOCKS` blocks (a batch is ``num_envs`` runs, each block a
    ``VectorEnv``)."""
    batch = validate("batch", batch, Integer(0))
    rollout_block = validate("rollout_block", rollout_block, Integer(1))
    if batch // rollout_block > MAX_BLOCKS:
        raise invalid(
            "batch",
            batch,
            f"at most {MAX_BLOCKS} blocks of rollout_block={rollout_block} envs (MAX_BLOCKS)",
        )
    full, rest = divmod(batch, rollout_block)
    return [rollout_block] * full + ([rest] if rest else [])


class _BlockPlayer:
    """Plays rollout blocks (see ``TrainConfig.rollout_block``): the same code locally
    and inside a Ray actor, so both give the same arrays for a block."""

    def __init__(
        self,
        scenario: ScenarioConfig,
        model: ActorCritic | ModelConfig,
        seed: int,
        mask: bool,
    ) -> None:
        self.scenario, self.seed, self.mask = scenario, seed, mask
        if isinstance(model, ModelConfig):  # its weights arrive with each play()
            model = ActorCritic(model, generator=torch.Generator().manual_seed(0))
        self.model = model
        self._envs: dict[int, VectorEnv] = {}

    def play(
        self,
        state: dict[str, torch.Tensor] | None,
        update: int,
        blocks: list[tuple[int, int]],
    ) -> dict[str, Any]:
        """The raw rollout of ``blocks`` (``(block index, envs)`` pairs, consecutive), joined
        in env order; ``state``: the policy weights (None: keep the current ones)."""
        if state is not None:
            self.model.load_state_dict(state)
        parts = []
        for block, size in blocks:
            env = self._envs.get(size)
            if env is None:
                env = self._envs[size] = VectorEnv(
                    self.scenario,
                    size,
                    auto_reset=False,
                    map_observation=self.model.cfg.map_features,
                )
            env_seed = derived_seed(self.seed, _STREAM_BLOCK_ENV, update, block)
            gen = torch.Generator().manual_seed(
                derived_seed(self.seed, _STREAM_BLOCK_SAMPLING, update, block)
            )
            parts.append(_play(self.model, env, env_seed, gen, self.mask))
        return _concat_raw(parts)


class _RolloutActor(_BlockPlayer):
    """The Ray actor's class: a :class:`_BlockPlayer` on one torch thread."""

    def __init__(self, *args: Any) -> None:
        torch.set_num_threads(1)
        super().__init__(*args)


class _RayRollouts:
    """The Ray side of ``backend="ray"``: starts (or joins) Ray, holds the actors, and
    splits each update's blocks across them in consecutive runs of blocks."""

    def __init__(self, config: TrainConfig) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError(
                "backend='ray' needs the ray package (pip install 'ray>=2.9', or the "
                "project's ray extra)"
            ) from None
        self.ray = ray
        self.started = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {
                "include_dashboard": False,
                "log_to_driver": False,
                "logging_level": logging.WARNING,
            }
            try:
                if config.address is None:
                    ray.init(num_cpus=config.rollout_workers, **kwargs)
                else:
                    ray.init(address=config.address, **kwargs)
            except Exception as err:  # ray raises ConnectionError, RuntimeError, ...
                first = (str(err).strip().splitlines() or [type(err).__name__])[0]
                raise ValueError(
                    f"address={config.address!r}: could not start or join Ray ({first[:200]})"
                ) from None
            self.started = True
        cpus = ray.cluster_resources().get("CPU", 0)
        if cpus < config.rollout_workers:  # the actors would wait for CPUs forever
            if self.started:
                ray.shutdown()
            raise invalid(
                "rollout_workers",
                config.rollout_workers,
                f"at most the Ray cluster's {cpus:g} CPUs (one actor per CPU)",
            )
        actor = ray.remote(num_cpus=1)(_RolloutActor)
        args = (config.scenario, config.model, config.seed, config.mask_infeasible_moves)
        self.actors = [actor.remote(*args) for _ in range(config.rollout_workers)]

    def play(
        self, model: ActorCritic, update: int, blocks: list[tuple[int, int]]
    ) -> dict[str, Any]:
        state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        ref = self.ray.put(state)
        shares = [s for s in np.array_split(np.arange(len(blocks)), len(self.actors)) if s.size]
        futures = [
            actor.play.remote(ref, update, [blocks[i] for i in share])
            for actor, share in zip(self.actors, shares, strict=False)
        ]
        parts = self.ray.get(futures)
        for part in parts:  # ray hands back numpy arrays read-only (zero-copy)
            part.update({k: np.array(part[k]) for k in _RAW_ARRAYS})
        return _concat_raw(parts)

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor)
        self.actors = []
        if self.started:
            self.ray.shutdown()


def ppo_update(
    model: ActorCritic,
    optimizer: torch.optim.Optimizer,
    rollout: dict[str, Any],
    cfg: PPOConfig,
    generator: torch.Generator,
    mask_infeasible: bool,
) -> dict[str, float]:
    """GAE, then ``cfg.epochs`` passes of minibatch Adam steps on the PPO loss."""
    adv, ret = gae(
        rollout["reward"],
        rollout["value"],
        rollout["next_value"],
        rollout["end"],
        cfg.gamma,
        cfg.gae_lambda,
    )
    n = adv.numel()
    flat_obs = {k: v.reshape(n, *v.shape[2:]) for k, v in rollout["obs"].items()}
    feasible = rollout["feasible"].reshape(n, -1)
    actions = rollout["action"].reshape(n)
    old_logp = rollout["logp"].reshape(n)
    old_values = rollout["value"].reshape(n)
    index = rollout["index"].repeat(rollout["reward"].shape[0])
    adv, ret = adv.reshape(n), ret.reshape(n)
    sums: dict[str, float] = {}
    count = 0
    model.train()
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=generator)
        epoch_kl = []
        for start in range(0, n, cfg.minibatch_size):
            mb = perm[start : start + cfg.minibatch_size]
            logits, values = model({k: v[mb] for k, v in flat_obs.items()}, index[mb])
            logits = masked_logits(logits, feasible[mb] if mask_infeasible else None)
            logp_all = torch.log_softmax(logits, -1)
            new_logp = logp_all.gather(1, actions[mb, None])[:, 0]
            entropy = -(logp_all.exp() * logp_all).sum(-1)
            a = adv[mb]
            if cfg.normalize_advantages and a.numel() > 1:
                a = (a - a.mean()) / (a.std() + 1e-8)
            loss, stats = ppo_loss(
                new_logp, old_logp[mb], a, values, old_values[mb], ret[mb], entropy, cfg
            )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            optimizer.step()
            for k, v in stats.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            count += 1
            epoch_kl.append(float(stats["approx_kl"]))
        if cfg.target_kl is not None and np.mean(epoch_kl) > cfg.target_kl:
            break
    out = {k: v / max(count, 1) for k, v in sums.items()}
    var = float(ret.var())
    out["explained_variance"] = (
        float("nan") if var == 0 else 1.0 - float((ret - old_values).var()) / var
    )
    return out


def _snapshot(model, optimizer, generator) -> dict[str, Any]:
    return {
        "model": {k: v.detach().clone() for k, v in model.state_dict().items()},
        "optimizer": copy.deepcopy(optimizer.state_dict()),
        "rng": generator.get_state(),
    }


def _initialise_from(model: ActorCritic, config: TrainConfig) -> TrainConfig:
    """Load ``config.init_from``'s weights into ``model``; the config with their checksum."""
    assert config.init_from is not None
    ckpt = load_checkpoint(config.init_from)
    # as configs, not dicts: a checkpoint older than a field (map_features) lacks its key
    theirs = ModelConfig.from_dict(ckpt["model_config"])
    if theirs != config.model:
        raise ValueError(
            f"init_from={config.init_from!r}: its model_config differs from this run's "
            "(fine-tuning keeps the architecture)"
        )
    model.load_state_dict(ckpt["model_state"])
    return dataclasses.replace(config, init_tensors_sha256=ckpt["tensors_sha256"])


def train(config: TrainConfig) -> TrainResult:
    """Train per Algorithm 1 (see the module docstring); returns where everything went."""
    torch.set_num_threads(config.threads)
    scen, ppo = config.scenario, config.ppo
    init_gen = torch.Generator().manual_seed(derived_seed(config.seed, _STREAM_INIT))
    gen = torch.Generator().manual_seed(derived_seed(config.seed, _STREAM_SAMPLING))
    model = ActorCritic(config.model, generator=init_gen)  # type: ignore[arg-type]
    if config.init_from is not None and config.resume_from is None:
        config = _initialise_from(model, config)
    optimizer = torch.optim.Adam(model.parameters(), lr=ppo.learning_rate, eps=ppo.adam_eps)
    updates_done = runs_done = agent_steps = 0
    wall_before = 0.0
    last_row: dict[str, float] = {}
    run_dir = config.run_dir
    if config.resume_from is not None:
        ckpt = load_checkpoint(config.resume_from, kind="training")
        saved = TrainConfig.from_dict(ckpt["train_config"])
        for name in _RESUME_FIXED:
            if getattr(saved, name) != getattr(config, name):
                raise ValueError(
                    f"{name} differs between the config and checkpoint {config.resume_from}; "
                    "a resumed run keeps it"
                )
        model.load_state_dict(ckpt["model_state"])
        optimizer.load_state_dict(ckpt["optimizer_state"])
        gen.set_state(ckpt["torch_rng_state"])
        updates_done, runs_done = ckpt["updates_done"], ckpt["runs_done"]
        agent_steps, wall_before = ckpt["agent_steps"], ckpt["training_wall_s"]
        last_row = dict(ckpt["final_metrics"])
    check_fits(config)
    # every file goes below out_dir without following a link planted there (mapopt.storage)
    root = Path(config.out_dir)
    # Ray first: a run that cannot start its workers leaves no metrics file behind
    remote = _RayRollouts(config) if config.backend == "ray" else None
    try:
        make_directory(run_dir, root=root)
        columns = metric_columns(scen.n_maps)
        writer = _MetricsWriter(
            run_dir / "metrics.csv",
            columns,
            updates_done if config.resume_from else None,
            root=root,
        )
    except BaseException:
        if remote is not None:
            remote.close()
        raise
    commit = git_commit()
    ckpt_path, policy_path = run_dir / "checkpoint.pt", run_dir / "policy.pt"
    snap = _snapshot(model, optimizer, gen)
    done = {"updates": updates_done, "runs": runs_done, "steps": agent_steps}
    t_start = time.perf_counter()

    def write_checkpoints(s: dict[str, Any], counts: dict[str, int], wall: float) -> None:
        common = dict(
            model=model,
            algo=config.algo,
            scenario_config=scen,
            train_config=config.to_dict(),
            seed=config.seed,
            updates_done=counts["updates"],
            runs_done=counts["runs"],
            agent_steps=counts["steps"],
            training_wall_s=wall,
            final_metrics=last_row,
            commit=commit,
            model_state=s["model"],
        )
        save_checkpoint(
            make_checkpoint(
                kind="training", optimizer_state=s["optimizer"], torch_rng_state=s["rng"], **common
            ),
            ckpt_path,
            root=root,
        )
        save_checkpoint(make_checkpoint(kind="policy", **common), policy_path, root=root)

    pbar = tqdm(
        total=config.updates,
        initial=min(updates_done, config.updates),
        desc=config.name,
        unit="update",
        disable=not config.progress,
        dynamic_ncols=True,
    )
    env: VectorEnv | None = None
    local_blocks: _BlockPlayer | None = None
    interrupted = False
    try:
        if remote is None and config.rollout_block is not None:
            # plays with the learner's own network
            local_blocks = _BlockPlayer(scen, model, config.seed, config.mask_infeasible_moves)
        while runs_done < config.runs:
            batch = min(config.num_envs, config.runs - runs_done)
            if config.rollout_block is None and (env is None or env.num_envs != batch):
                env = VectorEnv(
                    scen, batch, auto_reset=False, map_observation=model.cfg.map_features
                )
            if ppo.anneal_lr:  # linear decay over the run's updates (CleanRL)
                frac = max(1.0 - updates_done / config.updates, 1.0 / config.updates)
                for group in optimizer.param_groups:
                    group["lr"] = frac * ppo.learning_rate
            t0 = time.perf_counter()
            if config.rollout_block is None:
                assert env is not None
                env_seed = derived_seed(config.seed, _STREAM_ENV, updates_done)
                rollout, env_metrics = collect_runs(
                    model, env, env_seed, gen, config.mask_infeasible_moves, config.team_reward
                )
            else:
                sizes = block_sizes(batch, config.rollout_block)
                blocks = list(enumerate(sizes))
                if remote is not None:
                    raw = remote.play(model, updates_done, blocks)
                else:
                    assert local_blocks is not None
                    raw = local_blocks.play(None, updates_done, blocks)
                rollout, env_metrics = _assemble(raw, scen, scen.n_maps, config.team_reward)
            t1 = time.perf_counter()
            loss_metrics = ppo_update(
                model, optimizer, rollout, ppo, gen, config.mask_infeasible_moves
            )
            t2 = time.perf_counter()
            updates_done += 1
            runs_done += batch
            agent_steps += batch * scen.episode_length_slots * scen.n_maps
            row = {
                "update": updates_done,
                "runs_done": runs_done,
                "agent_steps": agent_steps,
                "wall_s": wall_before + (t2 - t_start),
                "rollout_s": t1 - t0,
                "update_s": t2 - t1,
                **env_metrics,
                **loss_metrics,
                "learning_rate": optimizer.param_groups[0]["lr"],
            }
            writer.write(row)
            last_row = {k: float(v) for k, v in row.items()}
            snap = _snapshot(model, optimizer, gen)
            done = {"updates": updates_done, "runs": runs_done, "steps": agent_steps}
            pbar.set_postfix(
                reward=f"{row['reward_mean']:.3f}",
                rate=f"{row['sum_rate_mbps'] / 1e3:.2f}Gbps",
                cov=f"{row['coverage']:.2f}",
                refresh=False,
            )
            pbar.update(1)
            if updates_done % config.checkpoint_every == 0:
                write_checkpoints(snap, done, row["wall_s"])
    except KeyboardInterrupt:
        interrupted = True
    finally:
        pbar.close()
        writer.close()
        if remote is not None:
            remote.close()
    wall = last_row.get("wall_s", wall_before)
    write_checkpoints(snap, done, wall)
    return TrainResult(
        run_dir=run_dir,
        metrics_path=run_dir / "metrics.csv",
        checkpoint_path=ckpt_path,
        policy_path=policy_path,
        updates_done=done["updates"],
        runs_done=done["runs"],
        agent_steps=done["steps"],
        wall_s=wall,
        interrupted=interrupted,
        final_metrics=last_row,
    )
