"""PPO hyperparameters, generalised advantage estimation and the clipped loss.

The paper minimises "the (eps1, eps2)-clipped proximal loss" of an earlier
paper that it does not reproduce, with (eps1, eps2) = (0.01, 0.5). Dual-clip
PPO needs a bound c > 1, so 0.5 cannot be its c. One general loss covers the
plausible readings (``PPOConfig.reading``):

* ``asymmetric`` (the default *reading* of the paper): ratio clip
  [1 - eps1, 1 + eps2] = [0.99, 1.5];
* ``policy_value``: policy ratio clip eps1 = 0.01 on both sides and value clip
  eps2 = 0.5;
* ``standard``: the usual symmetric ratio clip 0.2, no value clip.

**Defaults.** :class:`PPOConfig` defaults to ``standard`` and a learning
rate of 1e-3 decayed linearly over the run (``anneal_lr``: the full rate at
the first update, ``learning_rate / updates`` at the last, never zero), not to
the paper's reading and a constant 1e-4, because those learned several times
more slowly per run (measured in ``learned/README.md``): with a lower clip of
0.01, every negative-advantage sample stops contributing once its
probability has dropped by 1 %, within the first minibatch steps of an
update, and the 0.01 symmetric clip of ``policy_value`` behaves the same.
The paper's settings are one call away:
``PPOConfig.reading("asymmetric", learning_rate=1e-4, anneal_lr=False)``
(``mapopt train --clip-reading asymmetric --lr 1e-4 --constant-lr``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

from mapopt.validation import (
    Boolean,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
    Validated,
    validate,
)

CLIP_READINGS: dict[str, dict[str, Any]] = {
    "asymmetric": {"clip_low": 0.01, "clip_high": 0.5, "dual_clip": None, "value_clip": None},
    "policy_value": {"clip_low": 0.01, "clip_high": 0.01, "dual_clip": None, "value_clip": 0.5},
    "standard": {"clip_low": 0.2, "clip_high": 0.2, "dual_clip": None, "value_clip": None},
}
"""The readings of the paper's (eps1, eps2) = (0.01, 0.5) and the standard PPO clip."""


@dataclass(frozen=True)
class PPOConfig(Validated):
    """Every PPO setting (see the module docstring for where the defaults leave the paper).

    >>> PPOConfig().clip_low, PPOConfig().clip_high, PPOConfig().gamma
    (0.2, 0.2, 0.6)
    >>> PPOConfig.reading("asymmetric", learning_rate=1e-4).clip_high
    0.5
    >>> PPOConfig.reading("policy_value").value_clip
    0.5
    >>> PPOConfig(dual_clip=0.5)
    Traceback (most recent call last):
    ...
    ValueError: dual_clip=0.5 is invalid: must be None or a finite number in (1, inf)
    """

    learning_rate: float = 1e-3
    """Adam step size at the first update (Section IV: 1e-4; see the module docstring)."""
    anneal_lr: bool = True
    """Decay the step size linearly over the run's updates, to learning_rate / updates
    at the last one (CleanRL's default; not in the paper)."""
    adam_eps: float = 1e-5
    """Adam epsilon (CleanRL's PPO value; not in the paper)."""
    gamma: float = 0.6
    """Discount factor (Section IV: 0.6)."""
    gae_lambda: float = 0.95
    """GAE lambda (not in the paper; the common PPO value)."""
    clip_low: float = 0.2
    """Lower ratio clip: rho >= 1 - clip_low (standard PPO 0.2; the paper's eps1 = 0.01 in
    the asymmetric reading)."""
    clip_high: float = 0.2
    """Upper ratio clip: rho <= 1 + clip_high (standard PPO 0.2; the paper's eps2 = 0.5 in
    the asymmetric reading)."""
    dual_clip: float | None = None
    """Dual-clip bound c > 1 on negative-advantage terms (Ye et al. 2020); None: off."""
    value_clip: float | None = None
    """Clip of V - V_old in the value loss; None: unclipped (``policy_value`` reading: 0.5)."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus (not in the paper; CleanRL's value)."""
    value_coef: float = 0.5
    """Weight of the value loss (not in the paper; CleanRL's value)."""
    epochs: int = 4
    """Passes over each batch of runs (not in the paper)."""
    minibatch_size: int = 512
    """Agent-steps per gradient step (not in the paper; a batch of 16 runs of 300
    slots and 3 MAPs, 14 400 agent-steps, gives 29 minibatches per epoch)."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip (not in the paper; CleanRL's value)."""
    normalize_advantages: bool = True
    """Standardise advantages per minibatch (not in the paper; CleanRL default)."""
    target_kl: float | None = None
    """Stop an update's epochs early once the approximate KL exceeds this; None: never."""

    _parameter_constraints = {
        "learning_rate": Real(0, 1, closed="right"),
        "anneal_lr": Boolean(),
        "adam_eps": Real(0, 1, closed="right"),
        "gamma": Real(0, 1, closed="left"),
        "gae_lambda": Real(0, 1),
        "clip_low": Real(0, 1, closed="left"),
        "clip_high": Real(0, 1e6),
        "dual_clip": Optional(Real(1, None, closed="neither")),
        "value_clip": Optional(Real(0, 1e6, closed="right")),
        "entropy_coef": Real(0, 1e3),
        "value_coef": Real(0, 1e3),
        "epochs": Integer(1),
        "minibatch_size": Integer(1),
        "max_grad_norm": Real(0, 1e6, closed="right"),
        "normalize_advantages": Boolean(),
        "target_kl": Optional(Real(0, 1e6, closed="right")),
    }

    @classmethod
    def reading(cls, name: str, **changes: Any) -> PPOConfig:
        """The config of one clip reading (:data:`CLIP_READINGS`), with changes."""
        validate("reading", name, Options(tuple(CLIP_READINGS)))
        return cls(**{**CLIP_READINGS[name], **changes})

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of every field."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PPOConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown PPOConfig field(s) {sorted(unknown)}")
        return cls(**data)


def _check_tensors(named: dict[str, torch.Tensor], episode_end: torch.Tensor | None = None) -> None:
    """Real tensors of one shape with finite values (``episode_end``: bools of that shape)."""
    shape = None
    for name, x in named.items():
        if not isinstance(x, torch.Tensor) or not x.is_floating_point():
            what = f"a tensor of {x.dtype}" if isinstance(x, torch.Tensor) else type(x).__name__
            raise TypeError(f"{name} must be a floating-point torch.Tensor, got {what}")
        if shape is None:
            shape = x.shape
        elif x.shape != shape:
            first = next(iter(named))
            raise ValueError(
                f"{name} has shape {tuple(x.shape)}; it must match {first}'s {tuple(shape)}"
            )
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{name} contains NaN or infinite values")
    if episode_end is not None:
        if not isinstance(episode_end, torch.Tensor) or episode_end.dtype != torch.bool:
            what = (
                f"a tensor of {episode_end.dtype}"
                if isinstance(episode_end, torch.Tensor)
                else type(episode_end).__name__
            )
            raise TypeError(f"episode_end must be a bool torch.Tensor, got {what}")
        if episode_end.shape != shape:
            raise ValueError(
                f"episode_end has shape {tuple(episode_end.shape)}; it must match rewards' "
                f"{tuple(shape)}"
            )


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    episode_end: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over a (T, ...) rollout.

    ``values[t]`` = V(s_t), ``next_values[t]`` = V(s_{t+1}) of the same episode
    (at a truncation, the value of the final observation: time limits are
    bootstrapped), ``episode_end[t]`` True where s_{t+1} starts a new episode
    (the recursion does not carry across it). Returns ``(advantages, returns)``.

    >>> r = torch.tensor([1.0, 1.0]); z = torch.zeros(2)
    >>> gae(r, z, z, torch.tensor([False, True]), 0.5, 1.0)[0].tolist()
    [1.5, 1.0]
    """
    if episode_end is None:  # _check_tensors reads None as "no mask"; gae needs one
        raise TypeError("episode_end=None is invalid: must be a bool torch.Tensor")
    _check_tensors({"rewards": rewards, "values": values, "next_values": next_values}, episode_end)
    if rewards.ndim < 1:
        raise ValueError("rewards must have a leading time axis (T, ...), got a scalar")
    gamma = validate("gamma", gamma, Real(0, 1))
    lam = validate("lam", lam, Real(0, 1))
    adv = torch.zeros_like(rewards)
    carry = torch.zeros_like(rewards[0])
    for t in range(rewards.shape[0] - 1, -1, -1):
        delta = rewards[t] + gamma * next_values[t] - values[t]
        carry = delta + gamma * lam * (~episode_end[t]).to(rewards.dtype) * carry
        adv[t] = carry
    return adv, adv + values


def ppo_loss(
    new_logp: torch.Tensor,
    old_logp: torch.Tensor,
    advantages: torch.Tensor,
    new_values: torch.Tensor,
    old_values: torch.Tensor,
    returns: torch.Tensor,
    entropy: torch.Tensor,
    cfg: PPOConfig,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The general clipped PPO loss of the module docstring, on one minibatch.

    All inputs are (N,) tensors; ``advantages`` are used as given (normalise
    beforehand). Returns ``(loss, stats)`` with detached ``policy_loss``,
    ``value_loss``, ``entropy``, ``approx_kl`` (the low-variance estimator
    E[(rho - 1) - log rho]) and ``clip_frac`` (share of ratios outside the clip
    range).
    """
    _check_tensors(
        {
            "new_logp": new_logp,
            "old_logp": old_logp,
            "advantages": advantages,
            "new_values": new_values,
            "old_values": old_values,
            "returns": returns,
            "entropy": entropy,
        }
    )
    validate("cfg", cfg, InstanceOf(PPOConfig))
    log_ratio = new_logp - old_logp
    ratio = log_ratio.exp()
    surr = ratio * advantages
    clipped = torch.clamp(ratio, 1.0 - cfg.clip_low, 1.0 + cfg.clip_high) * advantages
    objective = torch.minimum(surr, clipped)
    if cfg.dual_clip is not None:
        objective = torch.where(
            advantages < 0, torch.maximum(objective, cfg.dual_clip * advantages), objective
        )
    policy_loss = -objective.mean()
    err = (new_values - returns) ** 2
    if cfg.value_clip is not None:
        v_clip = old_values + torch.clamp(new_values - old_values, -cfg.value_clip, cfg.value_clip)
        err = torch.maximum(err, (v_clip - returns) ** 2)
    value_loss = 0.5 * err.mean()
    ent = entropy.mean()
    loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * ent
    with torch.no_grad():
        stats = {
            "policy_loss": policy_loss.detach(),
            "value_loss": value_loss.detach(),
            "entropy": ent.detach(),
            "approx_kl": ((ratio - 1.0) - log_ratio).mean(),
            "clip_frac": ((ratio < 1.0 - cfg.clip_low) | (ratio > 1.0 + cfg.clip_high))
            .float()
            .mean(),
        }
    return loss, stats
