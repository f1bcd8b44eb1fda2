"""The dual-attention actor-critic of the paper (Section III-B, Fig. 2).

Agent i receives messages from two neighbourhoods r in {UE, MAP}. For every
neighbour j it forms a key and a value from the relative position l_i - l_j,
and one query from its own position l_i (all in R^n, n = 128)::

    k_ij = f_k(l_i - l_j),  v_ij = f_v(l_i - l_j),  q_i = f_q(l_i)
    alpha_ij = softmax_j(q_i . k_ij / sqrt(n))   over the real neighbours j
    phi_i^(r) = sum_j alpha_ij v_ij

phi^(UE) and phi^(MAP) are concatenated (optionally with the scaled own
position) and fed to an actor MLP (logits of the 7 moves) and a critic MLP
(state value), each with hidden layers of 2n units. SA-PPO is the same
network with the UE attention only.

Choices the paper leaves open (each a :class:`ModelConfig` field):

* **Scaling.** Positions enter in metres in the paper. Here every position and
  relative position is divided by ``length_scale_m`` (default 200 m, the area
  side) inside the network, so the inputs are O(1). With raw metres
  (``length_scale_m=1``) the first-layer pre-activations and the attention
  logits are hundreds of times larger, and a short training run learned far
  worse (measured in ``learned/README.md``).
* **The learnable maps f_k, f_v, f_q.** The paper writes them as matrices in
  R^{n x 3} "(e.g. a hidden layer of dimension n)". A purely linear map makes
  phi an affine function of one weighted mean of the relative positions (three
  numbers) and lets the attention logits depend on l_i - l_j only linearly, so
  it cannot even prefer the nearest neighbours. The default is one hidden
  layer: Linear(3, n) followed by ReLU (``encoder_layers=1``,
  ``encoder_activation="relu"``); ``encoder_activation="none"`` gives the
  literal linear matrices (plus a bias), ``encoder_layers=2`` a two-layer MLP.
* **Own position.** The paper feeds only [phi^(UE), phi^(MAP)] to the actor
  and critic; l_i enters through the queries alone. ``include_own_position``
  (default True) also appends l_i / length_scale_m, which tells the agent where
  the zone's walls and altitude bounds are.
* **Parameter sharing.** One set of parameters for every agent (default), so
  one policy drives any number of MAPs; ``shared_parameters=False`` gives each
  of ``n_agents`` agents its own network (then M is fixed).
* **Absent neighbours.** Padded rows are masked out of the softmax; an agent
  with no real neighbour in a neighbourhood gets phi = 0 (no NaN), and a
  neighbourhood of size zero works the same way.

The encoders are invariant to the order and the number of neighbours by
construction (a masked softmax-weighted sum).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from mapopt.kinematics import N_ACTIONS
from mapopt.validation import (
    MAX_COORDINATE_M,
    Boolean,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
    Validated,
    Vector,
    invalid,
    validate,
)

ALGORITHMS = ("da-ppo", "sa-ppo")
ACTIVATIONS = ("tanh", "relu", "none")
OBS_KEYS = ("position_m", "ue_relative_m", "ue_mask", "map_relative_m", "map_mask")
#: The link-state observations (``VectorEnv.observe``) a ``link_features`` network reads.
LINK_OBS_KEYS = ("ue_link", "map_load", "own_load")
#: Features per UE message / per MAP message / of the agent itself in ``link_features``.
UE_LINK_FEATURES, MAP_LINK_FEATURES, OWN_LINK_FEATURES = 4, 1, 1
#: The map observation (``VectorEnv(..., map_observation=True)``) a ``map_features``
#: network reads.
MAP_OBS_KEYS = ("ue_clearance",)
#: Features per UE message in ``map_features``: the clearance after each of the 7 moves.
UE_MAP_FEATURES = N_ACTIONS


#: Most weights a :class:`ModelConfig` may have: 1e9 float32 parameters take 16 GB to
#: train (weights, gradients, Adam's two moments), 7 000 times the default's 1.4e5; beyond,
#: building the network would exhaust memory rather than fail with a message.
MAX_PARAMETERS = 10**9


@dataclass(frozen=True)
class ModelConfig(Validated):
    """Architecture of the (dual-)attention actor-critic.

    >>> ModelConfig().embed_dim, ModelConfig().hidden_sizes
    (128, (256,))
    >>> ModelConfig(embed_dim=0)
    Traceback (most recent call last):
    ...
    ValueError: embed_dim=0 is invalid: must be an integer in [1, inf]
    """

    use_map_attention: bool = True
    """True: dual attention over UEs and MAPs (DA-PPO); False: UE attention
    only, no MAP messages (SA-PPO benchmark, Section IV)."""
    embed_dim: int = 128
    """n, the size of keys, values, queries and of each phi (Section IV: n = 128)."""
    encoder_layers: int = 1
    """Linear layers in each key/value/query map; each has n units (1: Linear(3, n)
    then the activation, "a hidden layer of dimension n")."""
    encoder_activation: str = "relu"
    """Activation after every encoder layer: ``relu``, ``tanh`` or ``none`` (``none``
    with one layer is the paper's literal matrices Theta in R^{n x 3}, plus a bias).
    ReLU rather than tanh: cheaper over the encoders' 15 neighbours per agent, and it
    learned at least as well (measured in ``learned/README.md``)."""
    hidden_sizes: tuple[int, ...] = (256,)
    """Hidden layers of the actor and of the critic MLPs (Section IV: one MLP of 2n)."""
    activation: str = "tanh"
    """Activation of the actor and critic hidden layers (CleanRL's PPO default)."""
    include_own_position: bool = True
    """Append l_i / length_scale_m to [phi^(UE), phi^(MAP)] (not in the paper; it
    gives the agent its position relative to the zone bounds)."""
    length_scale_m: float = 200.0
    """Positions are divided by this inside the network (the area side; the paper
    feeds raw metres, which saturate the encoders)."""
    n_actions: int = 7
    """Size of the move set A = {forward, backward, up, down, left, right, hover}."""
    shared_parameters: bool = True
    """One network for every agent (any number of MAPs); False: one per agent."""
    n_agents: int | None = None
    """Number of agents when ``shared_parameters`` is False (ignored otherwise)."""
    link_features: bool = False
    """Also read the link state of ``VectorEnv.observe`` (not in the paper): each UE
    message carries [inside my aperture, served by me, by another MAP, by the MBS],
    each MAP message that MAP's load over its capacity, and the agent's own load
    enters the queries and the actor-critic input. All of it a MAP knows or hears
    from its neighbours, so execution stays decentralised (learned/README.md says
    which deficit each field addresses). False: the paper's messages (positions)."""
    map_features: bool = False
    """Also read the map observation (not in the paper): each UE message carries the
    ``ue_clearance`` of ``VectorEnv(..., map_observation=True)``, whether the segment from
    where each of the 7 moves would put the MAP to that UE clears every building (after
    the link features when both are on). What a MAP can compute from a map it carries and
    the UEs it senses, so execution stays decentralised; the planner asks its
    environment for it (``LearnedPlanner.map_observation``). False: no map."""

    _parameter_constraints = {
        "use_map_attention": Boolean(),
        "embed_dim": Integer(1),
        "encoder_layers": Integer(1),
        "encoder_activation": Options(ACTIVATIONS),
        "hidden_sizes": Vector(None, Integer(1)),
        "activation": Options(ACTIVATIONS),
        "include_own_position": Boolean(),
        # below a millimetre a 1000 km coordinate overflows float32 inside the network
        "length_scale_m": Real(1e-3, 1e9),
        "n_actions": Integer(N_ACTIONS, N_ACTIONS),  # the environment's move set
        "shared_parameters": Boolean(),
        "n_agents": Optional(Integer(1)),
        "link_features": Boolean(),
        "map_features": Boolean(),
    }

    @property
    def obs_keys(self) -> tuple[str, ...]:
        """The observation keys this network reads."""
        return (
            OBS_KEYS
            + (LINK_OBS_KEYS if self.link_features else ())
            + (MAP_OBS_KEYS if self.map_features else ())
        )

    @property
    def ue_message_features(self) -> int:
        """Features of each UE message beyond its 3 scaled relative coordinates."""
        return (UE_LINK_FEATURES if self.link_features else 0) + (
            UE_MAP_FEATURES if self.map_features else 0
        )

    @property
    def parameter_count(self) -> int:
        """Weights and biases of the whole network (every agent's when not shared)."""
        n, layers = self.embed_dim, self.encoder_layers
        own = OWN_LINK_FEATURES if self.link_features else 0

        def encoder(inputs: int) -> int:  # Linear(inputs, n), then layers - 1 Linear(n, n)
            return inputs * n + n + (layers - 1) * (n * n + n)

        def mlp(sizes: list[int]) -> int:
            return sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:], strict=True))

        count = encoder(3 + own) + 2 * encoder(3 + self.ue_message_features)
        if self.use_map_attention:
            mp = MAP_LINK_FEATURES if self.link_features else 0
            count += encoder(3 + own) + 2 * encoder(3 + mp)
        width = n * (2 if self.use_map_attention else 1)
        width += (3 if self.include_own_position else 0) + own
        hidden = list(self.hidden_sizes)
        count += mlp([width, *hidden, self.n_actions]) + mlp([width, *hidden, 1])
        return count * (1 if self.shared_parameters else int(self.n_agents or 1))

    def _check(self) -> None:
        if not self.shared_parameters and self.n_agents is None:
            raise invalid("n_agents", None, "an integer in [1, inf] when shared_parameters=False")
        count = self.parameter_count
        if count > MAX_PARAMETERS:
            agents = 1 if self.shared_parameters else int(self.n_agents or 1)
            hidden_part = sum(self.hidden_sizes) * max(self.hidden_sizes)
            if count // agents <= MAX_PARAMETERS:
                name = "n_agents"
            elif hidden_part > self.embed_dim**2 * self.encoder_layers:
                name = "hidden_sizes"
            elif self.encoder_layers > self.embed_dim:
                name = "encoder_layers"
            else:
                name = "embed_dim"
            # float32 weights, their gradients and Adam's two moments: 16 bytes each
            raise invalid(
                name,
                getattr(self, name),
                f"small enough for at most {MAX_PARAMETERS:.0e} parameters (MAX_PARAMETERS); "
                f"this architecture has {count:.3g} (about {count * 16 / 2**30:.3g} GiB to "
                "train)",
            )

    @classmethod
    def for_algorithm(cls, algo: str, **changes: Any) -> ModelConfig:
        """The architecture of ``da-ppo`` (dual attention) or ``sa-ppo`` (UE attention only)."""
        validate("algo", algo, Options(ALGORITHMS))
        return cls(use_map_attention=(algo == "da-ppo"), **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists for tuples), the inverse of :meth:`from_dict`."""
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Build from :meth:`to_dict` output; unknown keys raise ``ValueError``."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"unknown ModelConfig field(s) {sorted(unknown)}")
        return cls(**data)  # hidden_sizes given as a list is stored as a tuple


def _activation(name: str) -> nn.Module:
    return {"tanh": nn.Tanh, "relu": nn.ReLU, "none": nn.Identity}[name]()


def _mlp(sizes: list[int], activation: str, final_activation: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if final_activation or i < len(sizes) - 2:
            layers.append(_activation(activation))
    return nn.Sequential(*layers)


def masked_attention(
    query: torch.Tensor, keys: torch.Tensor, values: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """Scaled dot-product attention of one query over a masked set.

    ``query`` (..., n), ``keys``/``values`` (..., N, n), ``mask`` (..., N) bool
    (True = real neighbour) -> (..., n). Masked rows get weight exactly 0; with
    no real row (or N = 0) the result is the zero vector.

    >>> q = torch.ones(1, 2); k = torch.zeros(1, 3, 2); v = torch.arange(6.).view(1, 3, 2)
    >>> masked_attention(q, k, v, torch.tensor([[True, True, False]])).tolist()
    [[1.0, 2.0]]
    >>> masked_attention(q, k, v, torch.zeros(1, 3, dtype=torch.bool)).tolist()
    [[0.0, 0.0]]
    """
    _check_attention(query, keys, values, mask)
    return _masked_attention(query, keys, values, mask)


def _check_attention(
    query: torch.Tensor, keys: torch.Tensor, values: torch.Tensor, mask: torch.Tensor
) -> None:
    """The argument checks of :func:`masked_attention` (left out of the network's forward
    pass, whose inputs :func:`flatten_obs` has checked)."""
    for name, x in (("query", query), ("keys", keys), ("values", values)):
        _float_tensor(name, x)
    if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool:
        what = f"a tensor of {mask.dtype}" if isinstance(mask, torch.Tensor) else type(mask)
        raise TypeError(f"mask must be a bool torch.Tensor, got {what}")
    if query.ndim < 1 or keys.ndim < 2:
        raise ValueError(
            f"query must have shape (..., n) and keys (..., N, n), got {tuple(query.shape)} "
            f"and {tuple(keys.shape)}"
        )
    n = query.shape[-1]
    if keys.shape[-1] != n:
        raise ValueError(f"keys must end in n={n} (query's last axis), got {tuple(keys.shape)}")
    try:  # the leading axes broadcast, as the arithmetic does
        torch.broadcast_shapes(query.shape[:-1], keys.shape[:-2])
    except RuntimeError:
        raise ValueError(
            f"keys' leading axes {tuple(keys.shape[:-2])} do not broadcast with query's "
            f"{tuple(query.shape[:-1])}"
        ) from None
    if tuple(values.shape) != tuple(keys.shape):
        raise ValueError(f"values must have keys' shape {tuple(keys.shape)}, got {values.shape}")
    if tuple(mask.shape) != tuple(keys.shape[:-1]):
        raise ValueError(f"mask must have shape {tuple(keys.shape[:-1])}, got {tuple(mask.shape)}")


def _float_tensor(name: str, x: Any) -> None:
    """A floating-point tensor of finite values, or an error naming ``name``."""
    if not isinstance(x, torch.Tensor) or not x.is_floating_point():
        what = f"a tensor of {x.dtype}" if isinstance(x, torch.Tensor) else type(x).__name__
        raise TypeError(f"{name} must be a floating-point torch.Tensor, got {what}")
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} contains NaN or infinite values")


def _masked_attention(
    query: torch.Tensor, keys: torch.Tensor, values: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """:func:`masked_attention` without the argument checks."""
    n = query.shape[-1]
    # broadcast-multiply-sum: on CPU about twice as fast as einsum's batched matmul here
    logits = (query.unsqueeze(-2) * keys).sum(-1) / math.sqrt(n)
    any_real = mask.any(dim=-1, keepdim=True)
    # -inf on padded rows; a row with no real entry gets finite logits (then zero weights)
    logits = logits.masked_fill(~mask, float("-inf"))
    logits = torch.where(any_real, logits, torch.zeros_like(logits))
    weights = torch.softmax(logits, dim=-1) * mask
    return (weights.unsqueeze(-1) * values).sum(-2)


class MessageEncoder(nn.Module):
    """phi_i^(r): attention of the agent's own position over one neighbourhood."""

    def __init__(self, cfg: ModelConfig, message_features: int = 0, own_features: int = 0) -> None:
        super().__init__()
        validate("cfg", cfg, InstanceOf(ModelConfig))
        # the link-state features are a handful; 1024 keeps the first layer's size sane
        message_features = validate("message_features", message_features, Integer(0, 1024))
        own_features = validate("own_features", own_features, Integer(0, 1024))
        n = cfg.embed_dim
        hidden = [n] * cfg.encoder_layers
        act = cfg.encoder_activation
        self.query = _mlp([3 + own_features, *hidden], act, final_activation=True)
        self.key = _mlp([3 + message_features, *hidden], act, final_activation=True)
        self.value = _mlp([3 + message_features, *hidden], act, final_activation=True)

    def forward(self, own: torch.Tensor, messages: torch.Tensor, mask: torch.Tensor):
        """``own`` (N, 3 + own features), ``messages`` (N, K, 3 + message features), ``mask``
        (N, K) -> (N, n); scaled positions first in both."""
        return _masked_attention(self.query(own), self.key(messages), self.value(messages), mask)


class AgentNetwork(nn.Module):
    """One agent's encoders, actor and critic."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = validate("cfg", cfg, InstanceOf(ModelConfig))
        link = cfg.link_features
        own_extra = OWN_LINK_FEATURES if link else 0
        self.ue_encoder = MessageEncoder(cfg, cfg.ue_message_features, own_extra)
        self.map_encoder = (
            MessageEncoder(cfg, MAP_LINK_FEATURES if link else 0, own_extra)
            if cfg.use_map_attention
            else None
        )
        width = cfg.embed_dim * (2 if cfg.use_map_attention else 1)
        width += 3 if cfg.include_own_position else 0
        width += own_extra
        hidden = list(cfg.hidden_sizes)
        self.actor = _mlp([width, *hidden, cfg.n_actions], cfg.activation, final_activation=False)
        self.critic = _mlp([width, *hidden, 1], cfg.activation, final_activation=False)

    def features(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The actor-critic input [phi^(UE), phi^(MAP), l_i / L] of flat agents (N, ...)."""
        scale = self.cfg.length_scale_m
        own = obs["position_m"] / scale
        ues = obs["ue_relative_m"] / scale
        maps = obs["map_relative_m"] / scale
        query = own
        if self.cfg.link_features:
            own_load = obs["own_load"].unsqueeze(-1)
            query = torch.cat([own, own_load], dim=-1)
            ues = torch.cat([ues, obs["ue_link"]], dim=-1)
            maps = torch.cat([maps, obs["map_load"].unsqueeze(-1)], dim=-1)
        if self.cfg.map_features:
            ues = torch.cat([ues, obs["ue_clearance"]], dim=-1)
        parts = [self.ue_encoder(query, ues, obs["ue_mask"])]
        if self.map_encoder is not None:
            parts.append(self.map_encoder(query, maps, obs["map_mask"]))
        if self.cfg.include_own_position:
            parts.append(own)
        if self.cfg.link_features:
            parts.append(own_load)
        return torch.cat(parts, dim=-1)

    def forward(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.features(obs)
        return self.actor(x), self.critic(x).squeeze(-1)


class ActorCritic(nn.Module):
    """The policy and value networks of every agent (shared or independent parameters).

    ``forward(obs, agent_index)`` takes observations of N agent-slots flattened
    to a leading N axis (see :func:`flatten_obs`) and returns ``(logits (N, 7),
    values (N,))``; ``agent_index`` (N,) picks the network of each row when the
    parameters are not shared.
    """

    def __init__(self, cfg: ModelConfig, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.cfg = validate("cfg", cfg, InstanceOf(ModelConfig))
        validate("generator", generator, Optional(InstanceOf(torch.Generator)))
        count = 1 if cfg.shared_parameters else int(cfg.n_agents)  # type: ignore[arg-type]
        # nn.Linear draws a default init from the global RNG; fork it so that building a
        # network leaves the global state as it was (the weights come from ``generator``)
        with torch.random.fork_rng(devices=[]):
            self.agents = nn.ModuleList(AgentNetwork(cfg) for _ in range(count))
        self.reset_parameters(generator)

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Orthogonal init (CleanRL): gain sqrt(2) hidden, 0.01 policy head, 1 value head.

        ``generator`` makes the draw reproducible; None draws from a fixed seed (0). The
        global RNG is never used.
        """
        if generator is None:
            generator = torch.Generator().manual_seed(0)
        for net in self.agents:
            for module in net.modules():
                if isinstance(module, nn.Linear):
                    _init_linear(module, math.sqrt(2.0), generator)
            _init_linear(net.actor[-1], 0.01, generator)
            _init_linear(net.critic[-1], 1.0, generator)

    def forward(
        self, obs: dict[str, torch.Tensor], agent_index: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if len(self.agents) == 1:
            return self.agents[0](obs)
        if agent_index is None:
            raise ValueError("agent_index is required when parameters are not shared")
        n = obs["position_m"].shape[0]
        logits = obs["position_m"].new_zeros(n, self.cfg.n_actions)
        values = obs["position_m"].new_zeros(n)
        for i, net in enumerate(self.agents):
            sel = agent_index == i
            if bool(sel.any()):
                lg, v = net({k: x[sel] for k, x in obs.items()})
                logits[sel], values[sel] = lg, v
        return logits, values


def _init_linear(layer: nn.Linear, gain: float, generator: torch.Generator | None) -> None:
    with torch.no_grad():
        nn.init.orthogonal_(layer.weight, gain, generator=generator)
        layer.bias.zero_()


#: Trailing shape of each observation after (B, M): a letter is a neighbourhood size that
#: the entries sharing it must agree on (K: UEs sensed, J: other MAPs sensed).
OBS_SHAPES: dict[str, tuple[int | str, ...]] = {
    "position_m": (3,),
    "ue_relative_m": ("K", 3),
    "ue_mask": ("K",),
    "map_relative_m": ("J", 3),
    "map_mask": ("J",),
    "ue_link": ("K", UE_LINK_FEATURES),
    "map_load": ("J",),
    "own_load": (),
    "ue_clearance": ("K", UE_MAP_FEATURES),
}
#: Largest |value| of an observation entry the network is given: positions within
#: ``MAX_COORDINATE_M`` (1000 km), relative positions within twice that, link, load and
#: clearance features (shares and flags, O(1)) within 1e6. Beyond, float32 inputs divided by a
#: 200 m ``length_scale_m`` stay far inside the float32 range, so the scores stay finite.
OBS_LIMITS: dict[str, float] = {
    "position_m": MAX_COORDINATE_M,
    "ue_relative_m": 2 * MAX_COORDINATE_M,
    "map_relative_m": 2 * MAX_COORDINATE_M,
    "ue_link": 1e6,
    "map_load": 1e6,
    "own_load": 1e6,
    "ue_clearance": 1e6,
}


def _as_obs_tensor(key: str, value: Any) -> torch.Tensor:
    """One observation entry as a tensor of a numeric or bool dtype, or a ValueError."""
    if isinstance(value, torch.Tensor):
        x = value.detach()
        if x.is_complex() or not (x.is_floating_point() or x.dtype == torch.bool or _int(x)):
            raise ValueError(f"{key} must be a numeric array, got a tensor of {x.dtype}")
        return x
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):  # e.g. ragged nested lists
        raise ValueError(f"{key} must be a numeric array, got {type(value).__name__}") from None
    if arr.dtype.kind not in "biuf":
        raise ValueError(
            f"{key} must be a numeric array (bools, integers or reals), got an array of "
            f"{arr.dtype.type.__name__}"
        )
    return torch.as_tensor(arr)


def _int(x: torch.Tensor) -> bool:
    return not x.is_floating_point() and not x.is_complex() and x.dtype != torch.bool


def _check_obs(key: str, x: torch.Tensor, b: int, m: int, sizes: dict[str, int]) -> None:
    """Shape (B, M, ...) as :data:`OBS_SHAPES` says, finite values within :data:`OBS_LIMITS`,
    masks of 0/1 only."""
    tail = OBS_SHAPES.get(key)
    if tail is not None:
        want: list[int | str] = []
        ok = x.ndim == 2 + len(tail) and tuple(x.shape[:2]) == (b, m)
        for i, dim in enumerate(tail):
            if isinstance(dim, str):
                if ok and dim not in sizes:
                    sizes[dim] = int(x.shape[2 + i])
                size = sizes.get(dim)
                want.append(dim if size is None else size)
                ok = ok and size == x.shape[2 + i]
            else:
                want.append(dim)
                ok = ok and x.shape[2 + i] == dim
        if not ok:
            shape = ", ".join(str(d) for d in (b, m, *want))
            raise ValueError(
                f"{key} must have shape ({shape}) (B={b}, M={m} from position_m), "
                f"got {tuple(x.shape)}"
            )
    if key.endswith("mask"):
        if x.dtype != torch.bool and not bool(((x == 0) | (x == 1)).all()):
            raise ValueError(f"{key} must hold only True/False (or 0/1)")
        return
    if x.is_floating_point() and not bool(torch.isfinite(x).all()):
        raise ValueError(f"{key} contains NaN or infinite values")
    limit = OBS_LIMITS.get(key)
    if limit is not None and x.numel() and float(x.abs().max()) > limit:
        raise ValueError(f"{key} has a value beyond +-{limit:g} (the largest accepted)")


def flatten_obs(
    obs: dict[str, Any], keys: tuple[str, ...] = OBS_KEYS
) -> tuple[dict[str, torch.Tensor], torch.Tensor, int, int]:
    """(B, M, ...) numpy or torch observations -> flat torch tensors (B*M, ...).

    ``keys``: the entries to keep (a network's ``cfg.obs_keys``). Returns
    ``(flat_obs, agent_index (B*M,), B, M)``; masks become bool, the rest float32.
    Each entry must have the shape of :data:`OBS_SHAPES` (the neighbourhood sizes
    agreeing across entries) and finite values within :data:`OBS_LIMITS`; otherwise a
    ``ValueError`` names the entry.
    """
    if not isinstance(obs, Mapping):
        raise TypeError(f"obs is a {type(obs).__name__}; a dict of observation arrays is needed")
    if not isinstance(keys, tuple | list) or not all(isinstance(k, str) for k in keys):
        raise TypeError(f"keys={keys!r:.80} is invalid: must be a tuple of observation names")
    missing = [k for k in keys if k not in obs]
    if missing:
        raise ValueError(f"observation lacks {missing}; expected keys {list(keys)}")
    if "position_m" not in keys:
        raise ValueError(f"keys must include position_m, got {list(keys)}")
    pos = _as_obs_tensor("position_m", obs["position_m"])
    if pos.ndim != 3 or pos.shape[-1] != 3:
        raise ValueError(f"position_m must have shape (B, M, 3); got {tuple(pos.shape)}")
    b, m = pos.shape[:2]
    sizes: dict[str, int] = {}
    flat: dict[str, torch.Tensor] = {}
    for k in keys:
        x = pos if k == "position_m" else _as_obs_tensor(k, obs[k])
        _check_obs(k, x, b, m, sizes)
        x = x.to(torch.bool) if k.endswith("mask") else x.to(torch.float32)
        flat[k] = x.reshape(b * m, *x.shape[2:])
    index = torch.arange(m).repeat(b)
    return flat, index, b, m


def masked_logits(logits: torch.Tensor, feasible: torch.Tensor | None) -> torch.Tensor:
    """Logits with infeasible moves (``feasible`` False) set to a large negative number.

    ``logits`` (N, A) finite; ``feasible`` None or a bool tensor of the same shape."""
    _float_tensor("logits", logits)
    if feasible is None:
        return logits
    if not isinstance(feasible, torch.Tensor) or feasible.dtype != torch.bool:
        what = (
            f"a tensor of {feasible.dtype}"
            if isinstance(feasible, torch.Tensor)
            else type(feasible).__name__
        )
        raise TypeError(f"feasible must be None or a bool torch.Tensor, got {what}")
    if feasible.shape != logits.shape:
        raise ValueError(
            f"feasible must have logits' shape {tuple(logits.shape)}, got {tuple(feasible.shape)}"
        )
    return logits.masked_fill(~feasible, -1e8)
