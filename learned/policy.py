"""Checkpoints of the learned agents, and the planner that plays them (Algorithm 2).

A checkpoint is one ``torch.save`` of a plain dict: tensors (the network
weights; for training checkpoints also the Adam state and the torch generator
state) and plain metadata (configs as dicts, seed, counts, training time,
final metrics, code version and git commit, format version), the sha256
of its tensors (``tensors_sha256``, see :func:`tensors_digest`) and the sha256
of everything else too (``checkpoint_sha256``, see :func:`checkpoint_digest`):
every byte that can change a number is covered. It loads with
``torch.load(path, weights_only=True)``; :func:`load_checkpoint` adds the
checks (format version, both checksums, metadata, finite weights that fit the
architecture), so a damaged or hand-edited file raises ``ValueError`` naming it.
The checksums matter: torch reads the tensor data of the zip without checking
its CRC, and a flipped bit in the pickled metadata (``length_scale_m``, say)
would otherwise load silently and change every move.

Checkpoints are written with :func:`mapopt.storage.atomic_write` (a random
temporary created with ``O_EXCL | O_NOFOLLOW``, then renamed into place), so a
link planted at the file or its temporary is replaced, never written through.

:func:`load_policy` returns a :class:`LearnedPlanner`, which implements the
:class:`mapopt.planning.Planner` protocol and, for fast evaluation, a batched
``act_batch``. At test time (Algorithm 2) the agents act **greedily** (argmax
of the policy) by default; ``greedy=False`` samples from the policy with the
planner's ``rng``. Moves that would leave the operating zone are masked out,
as in training, so the environment never has to change a move.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import numbers
import os
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

import mapopt
from learned.model import ALGORITHMS, ActorCritic, ModelConfig, flatten_obs, masked_logits
from mapopt.config import ScenarioConfig
from mapopt.kinematics import feasible_actions
from mapopt.planning import PlannerNotReset, PlannerState, check_planner_state
from mapopt.storage import atomic_write
from mapopt.validation import (
    Boolean,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
    invalid,
    validate,
)

FORMAT = "mapopt.learned.checkpoint"
"""Value of the ``format`` key of every checkpoint."""
FORMAT_VERSION = 3
"""Bumped when the layout of the dict changes incompatibly (2: ``tensors_sha256`` added;
3: ``checkpoint_sha256`` over every field added). A version-2 file is refused; once its
metadata are known to be right, :func:`upgrade_checkpoint` re-saves it as version 3."""
CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
"""The shipped policies (:data:`SHIPPED`)."""
SHIPPED: dict[str, str] = {
    "da-ppo": "da-ppo.pt",
    "sa-ppo": "sa-ppo.pt",
    "da-ppo-paper": "da-ppo-paper.pt",
    "sa-ppo-paper": "sa-ppo-paper.pt",
    "da-ppo-realistic": "da-ppo-realistic.pt",
}
"""Name -> file in :data:`CHECKPOINT_DIR` of each shipped policy; its algorithm is the
checkpoint's own ``algo``. ``da-ppo`` and ``sa-ppo`` read the link state
(``ModelConfig.link_features``), were trained with moving UEs on the paper's reward and
then fine-tuned on the sum-rate alone (``reward.delta_mode="none"``, learned/README.md,
"Lever 7"); ``da-ppo-paper`` and ``sa-ppo-paper`` are the paper-faithful agents (position
messages, static training UEs, the paper's reward); ``da-ppo-realistic`` is DA-PPO made by
``da-ppo``'s recipe on ``ScenarioConfig.preset("realistic")``. How each was made:
:data:`SHIPPED_COMMANDS`."""
_PAPER_SCALE = "--runs 10000 --num-envs 16 --seed 0"
_SHIPPED_RECIPE = "--link-features --mobility group_random_waypoint"
# the fine-tuning stage: 3 200 runs from the first stage's weights, a fresh optimizer and
# schedule, rewarded with the sum-rate alone; two torch threads (not bit-identical to one)
_TUNE = (
    f"--runs 3200 --num-envs 16 --seed 0 --threads 2 {_SHIPPED_RECIPE} --delta-mode none --lr 3e-4"
)


def _tuned(algo: str, base_out: str, tuned_out: str, first_threads: int, extra: str = "") -> str:
    """The shipped recipe's two stages: the shaped run, then the tuning run from its weights;
    ``extra``: options both stages add (a preset, the map features)."""
    first = f"mapopt train --algo {algo}{extra} {_PAPER_SCALE} --threads {first_threads}"
    then = f"mapopt train --algo {algo}{extra} {_TUNE}"
    return (
        f"{first} {_SHIPPED_RECIPE} --out {base_out} && {then} "
        f"--init-from {base_out}/{algo}-seed0/policy.pt --out {tuned_out}"
    )


SHIPPED_COMMANDS: dict[str, str] = {
    "da-ppo": _tuned("da-ppo", "runs", "runs/tuned", first_threads=1),
    "sa-ppo": _tuned("sa-ppo", "runs", "runs/tuned", first_threads=1),
    "da-ppo-paper": f"mapopt train --algo da-ppo {_PAPER_SCALE} --threads 1",
    "sa-ppo-paper": f"mapopt train --algo sa-ppo {_PAPER_SCALE} --threads 1",
    # two torch threads for the first stage too: 27 min instead of about 50
    "da-ppo-realistic": _tuned(
        "da-ppo",
        "runs/realistic",
        "runs/realistic-tuned",
        first_threads=2,
        extra=" --preset realistic",
    ),
    # the recipe on the city, reading the map (ModelConfig.map_features); not trained yet,
    # so not in SHIPPED (whose every file the tests and benchmarks open)
    "da-ppo-city": _tuned(
        "da-ppo",
        "runs/city",
        "runs/city-tuned",
        first_threads=2,
        extra=" --preset city --map-features",
    ),
}
"""How a shipped policy that may be missing from a checkout is made (then copy the last
command's ``policy.pt`` to the file of :data:`SHIPPED`). ``da-ppo-city`` (the recipe on
``ScenarioConfig.preset("city")`` with the map observation) has a command but no file yet,
so it is not in :data:`SHIPPED`."""
SHIPPED_NEIGHBOUR_UES: dict[str, int] = {"da-ppo": 18, "sa-ppo": 18, "da-ppo-realistic": 18}
"""UEs each MAP of a shipped policy senses when deployed, where it is not the scenario's
(the paper's 15, which every policy trains on): the shipped recipe's ``da-ppo``,
``sa-ppo`` and ``da-ppo-realistic`` sense their 18 nearest, the size chosen for ``da-ppo``
on validation deployments (seed 1) and then measured on the reported ones
(learned/README.md, "Lever 5 measured"); kept, not chosen again, for the realistic one."""
_KINDS = ("policy", "training")
_REQUIRED = (
    "format",
    "format_version",
    "kind",
    "algo",
    "model_state",
    "model_config",
    "scenario_config",
    "train_config",
    "seed",
    "updates_done",
    "runs_done",
    "agent_steps",
    "training_wall_s",
    "final_metrics",
    "code_version",
    "git_commit",
    "tensors_sha256",
    "checkpoint_sha256",
)
_TRAINING_ONLY = ("optimizer_state", "torch_rng_state")


def git_commit() -> str | None:
    """The commit of the source tree (``+dirty`` if modified), or None without git."""
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def tensors_digest(ckpt: dict[str, Any]) -> str:
    """sha256 over every tensor of a checkpoint dict (weights; for training checkpoints
    also the Adam state and the generator state): each one's path in the dict, dtype,
    shape and bytes, in a fixed order. Other values are not hashed."""
    if not isinstance(ckpt, Mapping):
        raise TypeError(f"ckpt is a {type(ckpt).__name__}; a checkpoint dict is needed")
    h = hashlib.sha256()

    def walk(path: str, value: Any) -> None:
        if isinstance(value, torch.Tensor):
            t = value.detach().cpu().contiguous()
            h.update(f"{path}|{t.dtype}|{tuple(t.shape)}|".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(value, dict):
            for key in sorted(value, key=repr):
                walk(f"{path}/{key!r}", value[key])
        elif isinstance(value, list | tuple):
            for i, item in enumerate(value):
                walk(f"{path}/{i}", item)

    for key in ("model_state", *_TRAINING_ONLY):
        if key in ckpt:
            walk(key, ckpt[key])
    return h.hexdigest()


def _canonical(value: Any, path: str) -> str:
    """``value`` as canonical JSON text: dict keys sorted by their own encoding (so int and
    str keys never collide), floats by their exact ``repr`` (NaN and inf included), ints
    apart from floats and bools, each tensor as its dtype, shape and the sha256 of its bytes.
    A type the checkpoint format does not use raises ``TypeError`` naming where it is."""
    if value is None or isinstance(value, bool | str):
        return json.dumps(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        # repr round-trips exactly; NaN (a constant value's explained variance) and inf too
        return repr(value) if math.isfinite(value) else json.dumps(repr(value))
    if isinstance(value, torch.Tensor):
        t = value.detach().cpu().contiguous()
        data = hashlib.sha256(t.reshape(-1).view(torch.uint8).numpy().tobytes()).hexdigest()
        return json.dumps(["<tensor>", str(t.dtype), list(t.shape), data])
    if isinstance(value, list | tuple):
        return "[" + ",".join(_canonical(v, f"{path}[{i}]") for i, v in enumerate(value)) + "]"
    if isinstance(value, dict):
        items = sorted(
            (json.dumps(_canonical(k, f"{path} key")), _canonical(v, f"{path}[{k!r}]"))
            for k, v in value.items()
        )
        return "{" + ",".join(f"{k}:{v}" for k, v in items) + "}"
    raise TypeError(
        f"{path} is a {type(value).__name__}; a checkpoint holds only None, bools, ints, "
        "floats, strings, lists, tuples, dicts and tensors"
    )


def checkpoint_digest(ckpt: Mapping[str, Any]) -> str:
    """sha256 over every field of a checkpoint dict but ``checkpoint_sha256`` itself: the
    metadata byte for byte (configs, counts, metrics, versions) and every tensor (see
    :func:`_canonical`), so no edit of a stored value goes unnoticed."""
    if not isinstance(ckpt, Mapping):
        raise TypeError(f"ckpt is a {type(ckpt).__name__}; a checkpoint dict is needed")
    body = {k: v for k, v in ckpt.items() if k != "checkpoint_sha256"}
    text = _canonical(body, "checkpoint")
    return hashlib.sha256(text.encode()).hexdigest()


def _check_digests(ckpt: Mapping[str, Any], source: str) -> None:
    """Refuse a checkpoint dict whose stored checksums do not match its contents."""
    if tensors_digest(dict(ckpt)) != ckpt.get("tensors_sha256"):
        raise ValueError(
            f"{source} is damaged: its tensors do not match their stored checksum (tensors_sha256)"
        )
    try:
        digest = checkpoint_digest(ckpt)
    except TypeError as err:
        raise ValueError(f"{source} is not a checkpoint of this format ({err})") from None
    if digest != ckpt.get("checkpoint_sha256"):
        raise ValueError(
            f"{source} is damaged or was edited: its contents do not match their stored "
            "checksum (checkpoint_sha256)"
        )


def make_checkpoint(
    *,
    kind: str,
    model: ActorCritic,
    algo: str,
    scenario_config: ScenarioConfig,
    train_config: dict[str, Any],
    seed: int,
    updates_done: int,
    runs_done: int,
    agent_steps: int,
    training_wall_s: float,
    final_metrics: dict[str, float],
    commit: str | None,
    optimizer_state: dict[str, Any] | None = None,
    torch_rng_state: torch.Tensor | None = None,
    model_state: dict[str, torch.Tensor] | None = None,
) -> dict[str, Any]:
    """The checkpoint dict (see the module docstring); training ones carry optimizer and RNG.

    ``final_metrics`` maps names to real numbers (NaN allowed: a metric such as the
    explained variance of constant returns has no value)."""
    validate("kind", kind, Options(_KINDS))
    validate("model", model, InstanceOf(ActorCritic))
    algo = validate("algo", algo, Options(ALGORITHMS))
    validate("scenario_config", scenario_config, InstanceOf(ScenarioConfig))
    validate("train_config", train_config, InstanceOf(dict, "a dict"))
    seed = validate("seed", seed, Integer(0))
    updates_done = validate("updates_done", updates_done, Integer(0))
    runs_done = validate("runs_done", runs_done, Integer(0))
    agent_steps = validate("agent_steps", agent_steps, Integer(0))
    training_wall_s = validate("training_wall_s", training_wall_s, Real(0))
    validate("final_metrics", final_metrics, InstanceOf(Mapping, "a mapping of names to numbers"))
    for key, value in final_metrics.items():
        if not isinstance(key, str) or not (
            isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)
        ):
            raise invalid(f"final_metrics[{key!r}]", value, "a real number under a str name")
    validate("commit", commit, Optional(InstanceOf(str, "None or a str")))
    if model_state is not None and not (
        isinstance(model_state, Mapping)
        and all(isinstance(v, torch.Tensor) for v in model_state.values())
    ):
        raise invalid("model_state", model_state, "None or a mapping of names to tensors")
    state = model.state_dict() if model_state is None else model_state
    ckpt: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "algo": algo,
        "model_state": {k: v.detach().clone() for k, v in state.items()},
        "model_config": model.cfg.to_dict(),
        "scenario_config": scenario_config.to_dict(),
        "train_config": train_config,
        "seed": int(seed),
        "updates_done": int(updates_done),
        "runs_done": int(runs_done),
        "agent_steps": int(agent_steps),
        "training_wall_s": float(training_wall_s),
        "final_metrics": {k: float(v) for k, v in final_metrics.items()},
        "code_version": mapopt.__version__,
        "git_commit": commit,
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    if kind == "training":
        if optimizer_state is None or torch_rng_state is None:
            raise ValueError("a training checkpoint needs optimizer_state and torch_rng_state")
        ckpt["optimizer_state"] = optimizer_state
        ckpt["torch_rng_state"] = torch_rng_state
    ckpt["tensors_sha256"] = tensors_digest(ckpt)
    ckpt["checkpoint_sha256"] = checkpoint_digest(ckpt)
    return ckpt


class CheckpointNotFoundError(FileNotFoundError, ValueError):
    """No checkpoint at the path given: a ``FileNotFoundError`` (as documented) that is a
    ``ValueError`` too, like every other refused argument."""


def _missing(name: str, path: Path) -> CheckpointNotFoundError:
    return CheckpointNotFoundError(f"{name}={str(path)!r} is invalid: no checkpoint at {path}")


def _as_path(name: str, value: Any) -> Path:
    """``value`` as a Path: a non-empty str or os.PathLike (TypeError for another type)."""
    if not isinstance(value, str | os.PathLike):
        raise TypeError(f"{name}={value!r} is invalid: must be a path (str or os.PathLike)")
    text = os.fspath(value)
    if not isinstance(text, str):
        raise TypeError(f"{name}={value!r} is invalid: must be a path (str or os.PathLike)")
    if not text:
        raise ValueError(f"{name}='' is invalid: must be a non-empty path")
    return Path(text)


def save_checkpoint(
    ckpt: dict[str, Any], path: str | os.PathLike, *, root: str | os.PathLike | None = None
) -> Path:
    """Write atomically (a new temporary file beside it, then a rename) and return the path.

    ``root``: the directory the write must stay in (default: the file's own directory; a
    training run passes its ``out_dir``); a link below it raises
    :class:`mapopt.storage.UnsafePathError` (a ``ValueError``), and a link or hard link at
    ``path`` is replaced, not written through. A dict whose checksums do not match its
    contents (made other than by :func:`make_checkpoint`, or edited since) is refused:
    it could not be loaded.
    """
    if not isinstance(ckpt, dict):
        raise TypeError(f"ckpt is a {type(ckpt).__name__}; a checkpoint dict is needed")
    path = _as_path("path", path)
    if root is not None:
        base = _as_path("root", root)
        if base not in path.parents:
            raise ValueError(f"root={os.fspath(root)!r} is invalid: must contain path={path}")
    _check_digests(ckpt, "ckpt")
    atomic_write(path, lambda f: torch.save(ckpt, f), binary=True, root=root)
    return path


def upgrade_checkpoint(path: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Re-save a format-version-2 checkpoint as version 3 (``checkpoint_sha256`` added) at
    ``out`` (``path`` itself to upgrade in place; no default, so nothing is rewritten by
    accident) and return ``out``.

    Version 2 covered only the tensors, so the new checksum seals the metadata as they
    are now: check them first (or train again). The tensors are checked against their
    stored checksum and stay bit-identical.
    """
    path = _as_path("path", path)
    out = _as_path("out", out)
    if not path.is_file():
        raise _missing("path", path)
    ckpt = _torch_load(path)
    if ckpt.get("format_version") != 2:
        raise ValueError(
            f"{path} has checkpoint format version {ckpt.get('format_version')!r}; "
            "only version 2 is upgraded"
        )
    if tensors_digest(ckpt) != ckpt.get("tensors_sha256"):
        raise ValueError(
            f"{path} is damaged: its tensors do not match their stored checksum (tensors_sha256)"
        )
    ckpt["format_version"] = FORMAT_VERSION
    ckpt.pop("checkpoint_sha256", None)
    ckpt["checkpoint_sha256"] = checkpoint_digest(ckpt)
    _validated(ckpt, str(path))  # the result must load
    return save_checkpoint(ckpt, out)


def _torch_load(path: Path) -> dict[str, Any]:
    """``torch.load`` (weights only) of a file that must hold a mapopt checkpoint dict."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for damaged files
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{path} is not a readable checkpoint ({first[:200]})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise ValueError(f"{path} is not a mapopt learned-agent checkpoint")
    return ckpt


def load_checkpoint(path: str | os.PathLike, kind: str | None = None) -> dict[str, Any]:
    """Read and check a checkpoint; ``kind`` ``"training"`` demands optimizer and RNG state.

    Raises ``FileNotFoundError`` for a missing file (:class:`CheckpointNotFoundError`,
    also a ``ValueError``) and ``ValueError`` for a file that is not a readable
    checkpoint of this format, whose checksums do not match, or whose weights do not
    match its architecture.
    """
    return _read_checkpoint(path, kind)[0]


def _read_checkpoint(
    path: str | os.PathLike, kind: str | None = None, name: str = "path"
) -> tuple[dict[str, Any], ActorCritic]:
    """:func:`load_checkpoint`, and the network it checked the weights with."""
    validate("kind", kind, Optional(Options(_KINDS)))
    path = _as_path(name, path)
    if not path.is_file():
        raise _missing(name, path)
    ckpt = _torch_load(path)
    version = ckpt.get("format_version")
    if version != FORMAT_VERSION:
        how = (
            "; its metadata are covered by no checksum: re-save it with "
            "learned.policy.upgrade_checkpoint(path, out) once they are checked, or train it "
            "again"
            if version == 2
            else " (train it again)"
        )
        raise ValueError(
            f"{path} has checkpoint format version {version!r}; "
            f"this code reads version {FORMAT_VERSION}{how}"
        )
    if ckpt.get("kind") not in _KINDS:
        raise ValueError(f"{path} has unknown checkpoint kind {ckpt.get('kind')!r}")
    if kind is not None and ckpt["kind"] != kind:
        raise ValueError(f"{path} is a {ckpt['kind']} checkpoint; a {kind} checkpoint is needed")
    model = _validated(ckpt, str(path))
    return ckpt, model


def _validated(ckpt: dict[str, Any], source: str) -> ActorCritic:
    """Check a checkpoint dict's fields, checksums, algorithm and weights; its network."""
    missing = [k for k in _REQUIRED if k not in ckpt]
    if ckpt.get("kind") == "training":
        missing += [k for k in _TRAINING_ONLY if k not in ckpt]
    if missing:
        raise ValueError(f"{source} lacks checkpoint field(s) {missing}")
    _check_digests(ckpt, source)
    if ckpt["algo"] not in ALGORITHMS:
        raise ValueError(f"{source} has unknown algorithm {ckpt['algo']!r}")
    return build_model(ckpt, source=source)  # architecture and weights must agree


def build_model(ckpt: dict[str, Any], source: str = "checkpoint") -> ActorCritic:
    """The network of a checkpoint dict with its weights loaded (eval mode)."""
    if not isinstance(ckpt, Mapping):
        raise TypeError(f"ckpt is a {type(ckpt).__name__}; a checkpoint dict is needed")
    missing = [
        k for k in ("algo", "model_config", "scenario_config", "model_state") if k not in ckpt
    ]
    if missing:
        raise ValueError(f"{source} lacks checkpoint field(s) {missing}")
    try:
        cfg = ModelConfig.from_dict(ckpt["model_config"])
        ScenarioConfig.from_dict(ckpt["scenario_config"])
    except (ValueError, TypeError) as err:
        raise ValueError(f"{source} has an invalid configuration: {err}") from None
    if cfg.use_map_attention != (ckpt["algo"] == "da-ppo"):
        raise ValueError(
            f"{source}: model_config.use_map_attention={cfg.use_map_attention} "
            f"does not match algorithm {ckpt['algo']!r}"
        )
    model = ActorCritic(cfg)
    state = ckpt["model_state"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{source}: model_state is not a dict of tensors")
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    bad = [k for k in expected if k in state and state[k].shape != expected[k].shape]
    if missing or extra or bad:
        parts = []
        if missing:
            parts.append(f"missing {missing[:3]}{'...' if len(missing) > 3 else ''}")
        if extra:
            parts.append(f"unexpected {extra[:3]}{'...' if len(extra) > 3 else ''}")
        if bad:
            k = bad[0]
            parts.append(
                f"shape of {k} is {tuple(state[k].shape)}, the architecture needs "
                f"{tuple(expected[k].shape)}"
            )
        raise ValueError(
            f"{source}: weights do not match the architecture in model_config ("
            + "; ".join(parts)
            + ")"
        )
    model.load_state_dict(state)
    if not all(bool(torch.isfinite(v).all()) for v in state.values() if v.is_floating_point()):
        raise ValueError(f"{source}: weights contain NaN or infinite values")
    model.eval()
    return model


class LearnedPlanner:
    """A trained DA-PPO or SA-PPO policy as a :class:`mapopt.planning.Planner`.

    Each MAP decides from its own observation (its position and the messages
    of its nearest UEs and, for DA-PPO, MAPs). With shared parameters any
    number of MAPs works.

    ``separate_stacked`` (greedy only): a MAP within :data:`STACK_RADIUS_M` of a
    MAP with a lower index takes its second-best move instead of the best. Two
    MAPs at one point observe the same and, under argmax, would move as one for
    ever (learned/README.md, "Diagnosis"); the rule needs only what a MAP senses
    (the neighbour's position) and hears (its index).

    ``neighbour_ues``: how many nearest UEs each MAP senses when deployed (the
    ``observation.max_neighbour_ues`` of :func:`mapopt.planning.rollout`, through
    ``observation_overrides``); None keeps the scenario's. The attention reads a set,
    so a network trained on one size runs on another.
    """

    def __init__(
        self,
        model: ActorCritic,
        algo: str,
        scenario_config: ScenarioConfig | None = None,
        *,
        greedy: bool = True,
        mask_infeasible_moves: bool = True,
        separate_stacked: bool = False,
        neighbour_ues: int | None = None,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        self.model = validate("model", model, InstanceOf(ActorCritic)).eval()
        self.algo = validate("algo", algo, Options(ALGORITHMS))
        if model.cfg.use_map_attention != (algo == "da-ppo"):
            raise ValueError(
                f"algo={algo!r} is invalid: the network has use_map_attention="
                f"{model.cfg.use_map_attention}, the architecture of "
                f"{'da-ppo' if model.cfg.use_map_attention else 'sa-ppo'}"
            )
        self.name = algo
        self.config = validate(
            "scenario_config", scenario_config, Optional(InstanceOf(ScenarioConfig))
        )
        self.greedy = validate("greedy", greedy, Boolean())
        self.mask_infeasible_moves = validate(
            "mask_infeasible_moves", mask_infeasible_moves, Boolean()
        )
        self.separate_stacked = validate("separate_stacked", separate_stacked, Boolean())
        if self.separate_stacked and not self.greedy:
            raise ValueError(
                "separate_stacked=True is invalid with greedy=False: the rule acts on argmax "
                "moves (sampling separates stacked MAPs by itself)"
            )
        self.neighbour_ues = validate("neighbour_ues", neighbour_ues, Optional(Integer(1)))
        metadata = validate("metadata", metadata, Optional(InstanceOf(Mapping, "a mapping")))
        self.metadata = dict(metadata or {})
        # set by reset: sampling before it would silently draw from a fixed seed
        self._rng: np.random.Generator | None = None

    @property
    def identity(self) -> dict[str, Any]:
        """What decides the moves besides the scenario: the checkpoint's checksums (the
        weights', and that of every field, since the metadata change moves too: the
        architecture's ``length_scale_m``, the masking) and the options in effect. The
        harness stores it with each run and plays a stored run again when it differs (a
        retrained or re-saved checkpoint, a changed default such as ``neighbour_ues``)."""
        return {
            "tensors_sha256": self.metadata.get("tensors_sha256"),
            "checkpoint_sha256": self.metadata.get("checkpoint_sha256"),
            "greedy": self.greedy,
            "separate_stacked": self.separate_stacked,
            "neighbour_ues": self.neighbour_ues,
            "mask_infeasible_moves": self.mask_infeasible_moves,
        }

    @property
    def map_observation(self) -> bool:
        """Whether the network reads ``ue_clearance`` (``ModelConfig.map_features``): read by
        :func:`mapopt.planning.rollout`, which then asks its ``VectorEnv`` for it."""
        return self.model.cfg.map_features

    @property
    def observation_overrides(self) -> dict[str, Any]:
        """What the MAPs sense beyond the scenario's observation (read by ``rollout``)."""
        return {} if self.neighbour_ues is None else {"max_neighbour_ues": self.neighbour_ues}

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` drives the sampling when ``greedy`` is False."""
        _check_state("initial_state", initial_state)
        self._rng = validate("rng", rng, InstanceOf(np.random.Generator, "a numpy Generator"))
        self._check_agents(initial_state.map_positions_m.shape[0])

    def act(self, state: PlannerState) -> np.ndarray:
        """(M,) move indices of all MAPs from ``state.observation`` (after :meth:`reset`)."""
        keys = self.model.cfg.obs_keys
        # mapopt's check: every key this policy reads present, numeric, finite, one row a MAP
        _check_state("state", state, keys)
        if self._rng is None:
            raise PlannerNotReset("act before reset: call reset(initial_state, rng) first")
        obs = {k: np.asarray(state.observation[k])[None] for k in keys}
        return self.act_batch(obs, config=state.config)[0]

    def act_batch(
        self,
        obs: dict[str, np.ndarray],
        config: ScenarioConfig | None = None,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """(B, M) move indices from batched observations (B, M, ...) of a VectorEnv.

        ``config`` gives the operating zone for masking moves (default: the
        scenario the policy was trained on); ``rng`` overrides the planner's
        generator when sampling (without it, sampling needs :meth:`reset` first).
        Observations are checked by :func:`learned.model.flatten_obs` (keys, shapes,
        finite values within range).
        """
        if not isinstance(obs, Mapping):
            raise TypeError(f"obs={obs!r:.80} is invalid: must be a dict of observation arrays")
        config = validate("config", config, Optional(InstanceOf(ScenarioConfig)))
        rng = validate("rng", rng, Optional(InstanceOf(np.random.Generator, "a numpy Generator")))
        if not self.greedy and rng is None and self._rng is None:
            raise ValueError("sampling (greedy=False) needs rng= or a reset(initial_state, rng)")
        flat, index, b, m = flatten_obs(obs, self.model.cfg.obs_keys)
        self._check_agents(m)
        with torch.inference_mode():
            logits, _ = self.model(flat, index)
            if not bool(torch.isfinite(logits).all()):
                raise ValueError(
                    "the network's move scores are not finite for this observation (values "
                    "too large for its length_scale_m?)"
                )
            if self.mask_infeasible_moves:
                cfg = config if config is not None else self.config
                if cfg is None:
                    raise ValueError("a ScenarioConfig is needed to mask moves leaving the zone")
                feas = feasible_actions(np.asarray(obs["position_m"], dtype=float), cfg)
                logits = masked_logits(logits, torch.as_tensor(feas.reshape(b * m, -1)))
            if self.greedy:
                moves = logits.argmax(dim=-1).numpy()
                if self.separate_stacked:
                    moves = _yield_when_stacked(moves, logits.numpy(), obs["position_m"])
            else:
                probs = torch.softmax(logits.double(), dim=-1).numpy()
                gen = self._rng if rng is None else rng
                assert gen is not None
                u = gen.random((b * m, 1))
                moves = (probs.cumsum(axis=1) < u).sum(axis=1)
                moves = np.minimum(moves, probs.shape[1] - 1)
        return moves.reshape(b, m).astype(np.int64)

    def _check_agents(self, m: int) -> None:
        cfg = self.model.cfg
        if not cfg.shared_parameters and m != cfg.n_agents:
            raise ValueError(
                f"this policy has independent parameters for {cfg.n_agents} agents; got {m} MAPs"
            )


def _check_state(name: str, state: Any, observation_keys: tuple[str, ...] = ()) -> None:
    """A :class:`PlannerState` (TypeError otherwise) whose fields, and the observation
    fields ``observation_keys``, are sound (:func:`mapopt.planning.check_planner_state`)."""
    try:
        check_planner_state(state, observation_keys, name=name)
    except ValueError as err:
        raise ValueError(f"{name}: {err}") from None


#: Two MAPs closer than this are stacked (on the 5 m move lattice: at one point).
STACK_RADIUS_M = 1.0


def _yield_when_stacked(moves: np.ndarray, logits: np.ndarray, position_m: Any) -> np.ndarray:
    """``moves`` (B M,) with each MAP that has a lower-index MAP within :data:`STACK_RADIUS_M`
    moved to its second-best move by ``logits`` (B M, A), where it has a feasible one."""
    pos = np.asarray(position_m, dtype=float)  # (B, M, 3)
    b, m = pos.shape[:2]
    gap = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)  # (B, M, M)
    yields = np.tril(gap < STACK_RADIUS_M, k=-1).any(axis=2).reshape(b * m)
    if not yields.any():
        return moves
    rows = np.flatnonzero(yields)
    second = logits[rows].copy()
    second[np.arange(rows.size), moves[rows]] = -np.inf
    alternative = second.argmax(axis=1)
    feasible = np.isfinite(second[np.arange(rows.size), alternative])
    out = moves.copy()
    out[rows[feasible]] = alternative[feasible]
    return out


def policy_from_checkpoint(
    ckpt: dict[str, Any],
    *,
    greedy: bool = True,
    separate_stacked: bool = False,
    neighbour_ues: int | None = None,
    source: str = "checkpoint",
    model: ActorCritic | None = None,
    algo: str | None = None,
) -> LearnedPlanner:
    """A :class:`LearnedPlanner` from a loaded checkpoint dict (its fields and checksums are
    checked again, so an edited dict is refused as an edited file is).

    ``model``: the checkpoint's network when the caller has already built it
    (as :func:`load_policy` has), so it is not built twice. ``algo``: the algorithm
    the caller plays it as; a checkpoint of another one is refused.
    """
    if not isinstance(ckpt, dict):
        raise TypeError(f"ckpt is a {type(ckpt).__name__}; a checkpoint dict is needed")
    algo = validate("algo", algo, Optional(Options(ALGORITHMS)))
    if model is None:
        model = _validated(ckpt, source)
    else:  # built from this dict by the caller: the contents must still be the sealed ones
        _check_digests(ckpt, source)
    _check_algo(ckpt, source, algo)
    scenario = ScenarioConfig.from_dict(ckpt["scenario_config"])
    train_config = ckpt["train_config"]
    if not isinstance(train_config, dict):
        raise ValueError(f"{source}: train_config is not a dict")
    mask = train_config.get("mask_infeasible_moves", True)
    if not isinstance(mask, bool):
        raise ValueError(
            f"{source}: train_config.mask_infeasible_moves={mask!r} is invalid: must be True "
            "or False"
        )
    meta = {k: v for k, v in ckpt.items() if k not in ("model_state", "optimizer_state")}
    meta.pop("torch_rng_state", None)
    return LearnedPlanner(
        model,
        ckpt["algo"],
        scenario,
        greedy=greedy,
        mask_infeasible_moves=mask,
        separate_stacked=separate_stacked,
        neighbour_ues=neighbour_ues,
        metadata=meta,
    )


def _check_algo(ckpt: dict[str, Any], source: str, algo: str | None) -> None:
    """Refuse to play a checkpoint under another algorithm's name."""
    if algo is not None and ckpt["algo"] != algo:
        raise ValueError(
            f"{source} is {_article(ckpt['algo'])} {ckpt['algo']} checkpoint; policy {algo!r} "
            f"needs {_article(algo)} {algo} checkpoint"
        )


def _article(algo: str) -> str:
    return "an" if algo.startswith("s") else "a"  # "an sa-ppo" (ess-ay), "a da-ppo"


def _shown(path: Path) -> str:
    """``path`` relative to the repository when inside it (messages end up in documents)."""
    try:
        return path.resolve().relative_to(Path(__file__).resolve().parents[1]).as_posix()
    except ValueError:
        return str(path)


def shipped_path(name: str) -> Path:
    """The file of the shipped policy ``name`` (a key of :data:`SHIPPED`), present or not."""
    validate("name", name, Options(tuple(SHIPPED)))
    return CHECKPOINT_DIR / SHIPPED[name]  # read at the call: tests point it elsewhere


def load_policy(
    name_or_path: str | os.PathLike = "da-ppo",
    *,
    greedy: bool = True,
    separate_stacked: bool = False,
    neighbour_ues: int | None = None,
    algo: str | None = None,
) -> LearnedPlanner:
    """Load a shipped policy (a name of :data:`SHIPPED`) or any checkpoint file.

    ``neighbour_ues`` (see :class:`LearnedPlanner`) defaults to the shipped policy's
    :data:`SHIPPED_NEIGHBOUR_UES`, and for a file to the scenario's. ``algo``
    (``da-ppo`` or ``sa-ppo``): the algorithm the caller plays it as; a checkpoint
    of another algorithm raises ``ValueError`` naming the file and both (so
    ``sa-ppo.pt`` never plays under the DA-PPO label).

    >>> planner = load_policy("da-ppo")
    >>> planner.name, planner.metadata["algo"], planner.neighbour_ues
    ('da-ppo', 'da-ppo', 18)
    >>> load_policy("sa-ppo", algo="da-ppo")
    Traceback (most recent call last):
    ...
    ValueError: learned/checkpoints/sa-ppo.pt is an sa-ppo checkpoint; policy 'da-ppo' needs ...
    """
    if not isinstance(name_or_path, str | os.PathLike) or not isinstance(
        os.fspath(name_or_path), str
    ):
        raise TypeError(
            f"name_or_path={name_or_path!r:.80} is invalid: must be a shipped policy name "
            f"({', '.join(SHIPPED)}) or a checkpoint path (str or os.PathLike)"
        )
    algo = validate("algo", algo, Optional(Options(ALGORITHMS)))
    text = os.fspath(name_or_path)
    if not text:
        raise ValueError(
            "name_or_path='' is invalid: must be a shipped policy name or a checkpoint path"
        )
    if text in SHIPPED:
        path = shipped_path(text)
        if not path.is_file():
            how = SHIPPED_COMMANDS.get(text)
            made = f"; make it with `{how}` and copy the last run's policy.pt there" if how else ""
            raise FileNotFoundError(
                f"the shipped policy {text!r} is missing ({_shown(path)}){made}"
            )
        if neighbour_ues is None:
            neighbour_ues = SHIPPED_NEIGHBOUR_UES.get(text)
    elif text in SHIPPED_COMMANDS and not Path(text).exists():  # a recipe, no checkpoint yet
        raise CheckpointNotFoundError(
            f"the policy {text!r} is not trained yet (no checkpoint is shipped); make it with "
            f"`{SHIPPED_COMMANDS[text]}` and load the last run's policy.pt"
        )
    else:
        path = Path(text)
    ckpt, model = _read_checkpoint(path, name="name_or_path")  # read and build once
    source = _shown(path) if text in SHIPPED else str(path)
    return policy_from_checkpoint(
        ckpt,
        greedy=greedy,
        separate_stacked=separate_stacked,
        neighbour_ues=neighbour_ues,
        source=source,
        model=model,
        algo=algo,
    )
