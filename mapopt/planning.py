"""The one small interface every planner implements, and the one loop that drives it.

A planner controls the M MAPs of one scenario. The driver calls
``reset(initial_state, rng)`` once per episode and ``act(state)`` once per
slot; ``act`` returns the moves of all MAPs for this slot, either integer move
indices (M,) in ``range(7)`` or finite displacements (M, 3) in metres (the
rule of :func:`mapopt.kinematics.as_displacements`). Moves must already
satisfy C4 and C5: the environment's enforcement (:func:`mapopt.kinematics.apply_moves`)
must accept them unchanged, and :func:`rollout` counts every move it had to
change as a violation.

:func:`rollout` is the only episode loop: the comparison harness, the command
line and the reproduction scripts all call it, so the loop that is tested is
the loop that produces the published numbers.

``state`` is a :class:`PlannerState` of one scenario (no batch axis). What a
planner may use is its own business, but the comparisons are fair only if
each family keeps to its information: centralized planners read the global
fields, decentralised agents their ``observation``.

A planner whose agents sense a different neighbourhood than the scenario's
(``ScenarioConfig.observation``) says so in an optional attribute
``observation_overrides``, a mapping of :class:`~mapopt.config.ObservationConfig`
fields to values (e.g. ``{"max_neighbour_ues": 20}``); :func:`rollout` then builds
the observations with them. They change what the agents see, never the network:
the realisation of a seed stays the same (see :func:`sensed_config`). One whose agents
read the map's per-move clearance of their UEs (``ue_clearance``) sets an optional
attribute ``map_observation = True``, and :func:`rollout` builds its environment with
``VectorEnv(..., map_observation=True)``.

Foresight is opt-in and explicit: a planner that defines ``foresee(future)`` (an offline
planner, e.g. ``baselines.receding_horizon.ClairvoyantPlanner``) is handed the episode's
:class:`EpisodeFuture` (every slot's UE positions, masks and demands, and the channel
draws where they hold for every planner: :func:`episode_future`) by :func:`rollout` before
``reset``; a causal planner defines no ``foresee`` and never sees it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mapopt.config import MAX_SLOTS, ScenarioConfig
from mapopt.env.core import VectorEnv, env_bytes
from mapopt.kinematics import as_displacements
from mapopt.network import ChannelDraws, draw_channel
from mapopt.validation import (
    InstanceOf,
    Integer,
    Optional,
    as_float_array,
    as_positions,
    check_memory,
    invalid,
    invalid_type,
    validate,
)


@dataclass(frozen=True)
class PlannerState:
    """What a planner sees at the start of a slot, for one scenario."""

    t: int
    """Slots elapsed in the episode."""
    map_positions_m: np.ndarray
    """(M, 3) current MAP positions."""
    ue_positions_m: np.ndarray
    """(K_max, 3) UE positions as observed now (inactive slots included)."""
    ue_mask: np.ndarray
    """(K_max,) bool: active UEs."""
    observation: dict[str, np.ndarray]
    """Per-agent observations, each array with a leading M axis (see VectorEnv)."""
    config: ScenarioConfig
    """The scenario's configuration (zone, step, radio model)."""


def check_planner_state(
    state: Any, observation_keys: Iterable[str] = (), *, name: str = "state"
) -> None:
    """Refuse a state a planner cannot act on, naming the offending field (``name``: the
    argument the state came in, ``state`` or ``initial_state``; a non-state is a
    ``TypeError`` naming it).

    Positions of inactive UE rows are placeholders: only the active ones must be finite.
    ``observation`` must be a mapping; each of ``observation_keys`` (the fields a planner
    reads, e.g. ``("position_m", "ue_relative_m")``) must be in it, as a numeric array
    with a leading M axis (one row per MAP) and finite values (a missing field, an all-NaN
    observation or a ragged one is refused here, naming ``observation[key]``).

    >>> check_planner_state(None)
    Traceback (most recent call last):
    ...
    TypeError: state=None is invalid: must be a PlannerState
    """
    if not isinstance(state, PlannerState):
        raise invalid_type(name, state, "a PlannerState")
    if isinstance(observation_keys, (str, bytes)) or not isinstance(observation_keys, Iterable):
        raise invalid_type(
            "observation_keys", observation_keys, "an iterable of observation field names"
        )
    observation_keys = tuple(observation_keys)
    maps = as_positions("map_positions_m", state.map_positions_m)
    if maps.shape[0] < 1:
        raise invalid("map_positions_m", maps, "an (M, 3) array with M >= 1")
    ues = np.asarray(state.ue_positions_m, dtype=float)
    if ues.ndim != 2 or ues.shape[1] != 3:
        raise ValueError(f"ue_positions_m must have shape (K, 3), got {ues.shape}")
    mask = np.asarray(state.ue_mask, dtype=bool)
    if mask.shape != (ues.shape[0],):
        raise ValueError(f"ue_mask must have shape ({ues.shape[0]},), got {mask.shape}")
    as_positions("ue_positions_m", ues[mask])
    validate("config", state.config, InstanceOf(ScenarioConfig))
    observation = state.observation
    if not isinstance(observation, Mapping):
        raise invalid("observation", observation, "a mapping of field names to arrays")
    for key in observation_keys:
        name = f"observation[{key!r}]"
        if key not in observation:
            raise ValueError(
                f"{name} is missing: the planner reads it; the observation has "
                f"{sorted(map(str, observation))}"
            )
        raw = observation[key]
        if isinstance(raw, np.ndarray) and raw.dtype == bool:  # the masks
            raw = raw.view(np.uint8)
        arr = as_float_array(name, raw)  # numeric and finite
        if arr.ndim == 0 or arr.shape[0] != maps.shape[0]:
            raise ValueError(
                f"{name} must have a leading M axis of {maps.shape[0]} rows (one per MAP), "
                f"got shape {arr.shape}"
            )


class PlannerNotReset(ValueError, RuntimeError):
    """``act`` called before ``reset``: a misuse of the :class:`Planner` protocol, refused
    alike by every planner of the project (a ``ValueError`` as every refusal of bad input,
    and a ``RuntimeError``, what a call out of order has been in Python)."""


@runtime_checkable
class Planner(Protocol):
    """Plans the moves of the M MAPs of one scenario, slot by slot.

    ``act`` before the first ``reset`` raises :class:`PlannerNotReset`.

    Optional, and no part of what :func:`check_planner` asks: ``foresee(future)``. Only an
    offline planner defines it; :func:`rollout` then calls it once per episode, before
    ``reset``, with the episode's :class:`EpisodeFuture`, so its rates are no causal result.
    """

    name: str

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` is the planner's only source of randomness."""

    def act(self, state: PlannerState) -> np.ndarray:
        """Moves of all MAPs for this slot: ints (M,) or displacements (M, 3)."""


_PLANNER_RULE = (
    "a Planner: an object with methods reset(initial_state, rng) and act(state) "
    "(mapopt.planning.Planner)"
)


def check_planner(planner: Any) -> None:
    """Refuse (``TypeError`` naming ``planner``) an object that is no :class:`Planner`.

    >>> check_planner(None)
    Traceback (most recent call last):
    ...
    TypeError: planner=None is invalid: must be a Planner: an object with methods ...
    """
    if isinstance(planner, type):  # the class, not a planner: its methods want a self
        raise invalid_type("planner", planner, _PLANNER_RULE + ", an instance, not a class")
    for method in ("reset", "act"):
        if not callable(getattr(planner, method, None)):
            raise invalid_type("planner", planner, _PLANNER_RULE)


def rollout_bytes(config: ScenarioConfig, steps: int) -> int:
    """Estimated memory (bytes) of :func:`rollout`: its environment
    (:func:`mapopt.env.core.env_bytes`) and the :class:`Rollout` arrays of ``steps`` slots.

    >>> rollout_bytes(ScenarioConfig(), 10**13) > 2**50  # 10^13 slots: petabytes
    True
    """
    validate("config", config, InstanceOf(ScenarioConfig))
    steps = validate("steps", steps, Integer(1))
    m, k = config.n_maps, config.ue_capacity
    per_slot = 8 * 5 + 8 * 2 * m  # the (T,) series, load and rewards (T, M)
    per_position = 8 * 3 * m + (4 * 2 + 1) * k  # MAP positions, UE xy (float32), UE mask
    return env_bytes(config, 1) + steps * per_slot + (steps + 1) * per_position


def planner_state(env: VectorEnv, index: int, observation: dict[str, np.ndarray]) -> PlannerState:
    """The :class:`PlannerState` of scenario ``index`` of a :class:`~mapopt.env.VectorEnv`.

    ``observation`` is the mapping ``env.reset``/``env.step`` returned (arrays with a
    leading batch axis).
    """
    validate("env", env, InstanceOf(VectorEnv))
    index = validate("index", index, Integer(0, env.num_envs - 1))
    if not isinstance(observation, Mapping):
        raise invalid("observation", observation, "a mapping of field names to arrays")
    return PlannerState(
        t=int(env.t[index]),
        map_positions_m=env.map_positions_m[index].copy(),
        ue_positions_m=env.ue_positions_m()[index],
        ue_mask=env.ues.active[index].copy(),
        observation={k: v[index] for k, v in observation.items()},
        config=env.config,
    )


@dataclass(frozen=True)
class Rollout:
    """Per-slot record of one episode driven by a planner (T slots, M MAPs, K_max UE slots)."""

    sum_rate_bps: np.ndarray
    """(T,) R(t)."""
    total_demand_bps: np.ndarray
    """(T,) total demand of the active UEs."""
    load: np.ndarray
    """(T, M) L_i(t)."""
    coverage: np.ndarray
    """(T,) share of the active UEs that a MAP serves (the env's ``info["coverage"]``)."""
    violations: np.ndarray
    """(T,) int64: moves the environment had to change (C4/C5 not met by the planner)."""
    decision_s: np.ndarray
    """(T,) wall time of each ``act`` call."""
    map_positions_m: np.ndarray
    """(T + 1, M, 3) MAP positions, the start included."""
    ue_xy_m: np.ndarray
    """(T + 1, K_max, 2) float32 horizontal UE positions, the start included (for figures)."""
    ue_mask: np.ndarray
    """(T + 1, K_max) bool: active UEs, the start included."""
    rewards: np.ndarray
    """(T, M) training rewards, for reference."""
    failures: int | None
    """The planner's ``stats["failures"]`` at the end (see :func:`planner_failures`)."""
    deadline_hits: int | None = None
    """Slots where the planner's own per-slot deadline cut its work (its
    ``stats["deadline_hits"]`` at the end; None: it keeps no such count). Those slots' moves
    depend on the machine's load."""

    @property
    def mean_sum_rate_bps(self) -> float:
        """The P1 estimate: time-averaged sum-rate."""
        return float(self.sum_rate_bps.mean())


def sensed_config(planner: Any, config: ScenarioConfig) -> ScenarioConfig:
    """``config`` with the planner's ``observation_overrides`` applied (none: ``config``).

    >>> class Wide:
    ...     observation_overrides = {"max_neighbour_ues": 20}
    >>> sensed_config(Wide(), ScenarioConfig()).observation.max_neighbour_ues
    20
    """
    overrides = getattr(planner, "observation_overrides", None)
    if not overrides:
        return config
    if not isinstance(overrides, Mapping):
        raise invalid("observation_overrides", overrides, "a mapping of ObservationConfig fields")
    return config.replace(**{f"observation.{k}": v for k, v in overrides.items()})


def planner_failures(planner: Any) -> int | None:
    """How often ``planner`` failed to solve, from its ``stats``; None if it keeps no count.

    ``stats["failures"]`` (or ``"solver_failures"``) may be a count or a
    sequence of failures.
    """
    return planner_count(planner, "failures", "solver_failures")


def planner_count(planner: Any, *keys: str) -> int | None:
    """The first of ``keys`` in ``planner.stats`` as a count (a sequence counts its items);
    None if the planner keeps none of them.

    >>> class P:
    ...     stats = {"deadline_hits": 2}
    >>> planner_count(P(), "deadline_hits"), planner_count(P(), "failures")
    (2, None)
    """
    stats = getattr(planner, "stats", None)
    if not isinstance(stats, Mapping):
        return None
    for key in keys:
        if key in stats:
            value = stats[key]
            if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
                return int(value)
            try:
                return len(value)
            except TypeError:
                return None
    return None


@dataclass(frozen=True)
class EpisodeFuture:
    """The whole UE side of one seeded episode of T slots (K_max UE slots), known ahead: what
    an offline planner is given (``foresee``), never a causal one.

    Row ``t`` of the positions and mask is the state a planner sees at ``PlannerState.t ==
    t`` (row 0 the start); slot ``t`` is evaluated at row ``t + 1`` with ``demand_bps[t]``
    and ``draws`` row ``t``: the move a planner returns at ``PlannerState.t == t`` is the
    one scored on them (the environment draws after moving). The draws are there only
    where they hold for every planner (see :func:`episode_future`).
    """

    seed: int
    """The scenario seed (``rollout``'s ``seed``) it is the future of."""
    ue_positions_m: np.ndarray
    """(T + 1, K_max, 3) UE positions, the start included (inactive slots included)."""
    ue_mask: np.ndarray
    """(T + 1, K_max) bool: active UEs, the start included."""
    demand_bps: np.ndarray
    """(T, K_max) demand D_j(t) of slot t (0 for the inactive UE slots)."""
    draws: ChannelDraws | None = None
    """The channel draws of every slot, a :class:`~mapopt.network.ChannelDraws` whose batch
    axis is the slot (arrays (T, K_max, M) and (T, K_max); ``los_map`` never set), exactly
    what ``info["draws"]`` of the environment holds at slot t; None where they depend on
    the paths flown (``link.shadowing_correlation`` ``'distance'`` or ``'field'``)."""

    @property
    def steps(self) -> int:
        """T, the slots of the episode."""
        return int(self.demand_bps.shape[0])


def episode_future_bytes(config: ScenarioConfig, steps: int) -> int:
    """Estimated memory (bytes) of :func:`episode_future`: its replay (:func:`rollout_bytes`)
    and the :class:`EpisodeFuture` arrays, the channel draws included where it keeps them
    (:func:`channel_draw_bytes` per slot).

    >>> episode_future_bytes(ScenarioConfig(), 10) > rollout_bytes(ScenarioConfig(), 10)
    True
    """
    validate("config", config, InstanceOf(ScenarioConfig))
    steps = validate("steps", steps, Integer(1))
    k = config.ue_capacity
    ues = (steps + 1) * k * (3 * 8 + 1) + steps * k * 8
    draws = steps * channel_draw_bytes(config) if _keeps_draws(config) else 0
    return rollout_bytes(config, steps) + ues + draws


def channel_draw_bytes(config: ScenarioConfig) -> int:
    """Bytes of one slot's :func:`~mapopt.network.draw_channel` for one scenario of
    ``config`` (its M MAPs and ``ue_capacity`` UE slots): what the config draws is read
    from one draw of a single link, so the count follows ``draw_channel`` itself.

    >>> channel_draw_bytes(ScenarioConfig())  # shadowing, fading: 2 x 8 B x (25 x 3 + 25)
    1600
    """
    validate("config", config, InstanceOf(ScenarioConfig))
    one = draw_channel(np.random.default_rng(0), 1, 1, 1, config)
    per_link = {3: config.ue_capacity * config.n_maps, 2: config.ue_capacity}  # by ndim
    arrays = (getattr(one, f.name) for f in dataclasses.fields(one))
    return sum(a.itemsize * per_link[a.ndim] for a in arrays if a is not None)


def _keeps_draws(config: ScenarioConfig) -> bool:
    """Whether :func:`episode_future` keeps the draws: only where no move changes them."""
    return config.link.shadowing_correlation == "independent"


class _Replay:
    """Every MAP hovers, and the UE side of each slot is kept (and, with ``steps``, the
    channel draws, in arrays of ``steps`` slots filled in place so that no second copy is
    made): :func:`episode_future`'s run."""

    name = "hover"

    def __init__(self, steps: int | None = None) -> None:
        self.positions: list[np.ndarray] = []
        self.masks: list[np.ndarray] = []
        self.demands: list[np.ndarray] = []
        self._steps = steps
        self.draws: dict[str, np.ndarray | None] | None = None

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        self._m = initial_state.map_positions_m.shape[0]
        self.positions.append(np.array(initial_state.ue_positions_m))
        self.masks.append(np.array(initial_state.ue_mask))

    def act(self, state: PlannerState) -> np.ndarray:
        return np.zeros((self._m, 3))

    def record(self, t: int, env: VectorEnv, info: dict[str, Any]) -> None:
        self.positions.append(np.array(info["state"]["ue_positions_m"][0]))
        self.masks.append(np.array(info["state"]["ue_mask"][0]))
        self.demands.append(np.array(info["demand_bps"][0]))
        if self._steps is None:
            return
        draws: ChannelDraws = info["draws"]
        if self.draws is None:  # allocated at the first slot, when the shapes are known
            self.draws = {}
            for f in dataclasses.fields(draws):
                v = getattr(draws, f.name)
                # los_map is the hovering MAPs' LoS (geometry mode), no draw: not kept
                keep = v is not None and f.name != "los_map"
                self.draws[f.name] = (
                    np.empty((self._steps, *v.shape[1:]), v.dtype) if keep else None
                )
        for name, out in self.draws.items():
            if out is not None:
                out[t] = getattr(draws, name)[0]

    def channel_draws(self) -> ChannelDraws:
        """The kept draws, one batch row per slot."""
        assert self.draws is not None, "no slot was recorded with steps"
        return ChannelDraws(**self.draws)


def episode_future(config: ScenarioConfig, seed: int, steps: int) -> EpisodeFuture:
    """The :class:`EpisodeFuture` of ``rollout(planner, config, seed, steps)``, any planner.

    The UEs (mobility, joins and leaves) and the demands come from their own random streams
    of the seed (``ues``, ``traffic``: :mod:`mapopt.env.core`), advanced by nothing the MAPs
    do, so one replay with every MAP hovering gives them for every planner (a test checks it
    against another planner's record). So do the channel draws (``channel`` stream, whose
    :func:`~mapopt.network.draw_channel` reads only the shapes) in
    ``link.shadowing_correlation='independent'``: the future keeps them (``draws``; in
    ``los_mode='geometry'`` without the replay's ``los_map``, which is the LoS of the
    hovering MAPs, not a draw). In ``'distance'`` the shadowing is each link's AR(1) in the
    distance its ends moved and in ``'field'`` the field at the slot's positions, so the
    draws depend on the paths flown and none would hold for every planner: ``draws`` is
    None there. Refuses ``steps`` whose arrays would not fit in memory.

    >>> future = episode_future(ScenarioConfig(), seed=0, steps=3)
    >>> future.ue_positions_m.shape, future.demand_bps.shape, future.steps
    ((4, 25, 3), (3, 25), 3)
    >>> future.draws.fading_map.shape  # (T, K_max, M): slot t's draws are row t
    (3, 25, 3)
    """
    validate("config", config, InstanceOf(ScenarioConfig))
    seed = validate("seed", seed, Integer(0))
    steps = validate("steps", steps, Integer(1))
    check_memory(
        f"episode_future(steps={steps}) with n_maps={config.n_maps}, UE slots={config.ue_capacity}",
        episode_future_bytes(config, steps),
        "use fewer steps (the future keeps every slot's UEs) or UEs",
    )
    keep = _keeps_draws(config)
    replay = _Replay(steps if keep else None)
    rollout(replay, config, seed, steps, on_step=replay.record)
    return EpisodeFuture(
        seed=seed,
        ue_positions_m=np.stack(replay.positions),
        ue_mask=np.stack(replay.masks),
        demand_bps=np.stack(replay.demands),
        draws=replay.channel_draws() if keep else None,
    )


def rollout(
    planner: Planner,
    config: ScenarioConfig,
    seed: int,
    steps: int,
    planner_seed: int | None = None,
    *,
    on_step: Callable[[int, VectorEnv, dict[str, Any]], None] | None = None,
) -> Rollout:
    """Drive ``planner`` through one seeded episode of ``steps`` slots.

    The scenario (deployment, UEs, demands, channel) depends on ``seed``
    alone, so two planners given the same seed face identical realisations;
    the planner's generator is seeded by ``planner_seed`` (default ``seed``).
    The observations use the planner's ``observation_overrides`` if it has any.
    Moves that break the move rule raise ``ValueError``
    (:func:`mapopt.kinematics.as_displacements`); an object without ``reset`` and ``act``
    raises ``TypeError`` naming ``planner``; ``steps`` whose arrays would not fit in the
    memory available are refused up front (``ValueError`` with the estimate).

    ``actions`` may be move indices (M,) or displacements (M, 3) of any length: a step
    longer than ``step_m`` (or one leaving the zone) is shortened by the environment and
    counted in ``violations``, so stored paths can be replayed through this loop.

    A planner that defines ``foresee`` (an offline one) gets the episode's
    :class:`EpisodeFuture` (:func:`episode_future`) before ``reset``; no other does.

    ``on_step(t, env, info)``, when given, is called after the step of every slot ``t``
    with the single-episode :class:`~mapopt.env.VectorEnv` (already advanced: its
    ``map_positions_m``, ``targets_m``, ``ues`` are those after the step) and the
    ``info`` dict that ``env.step`` returned (``"network"``, ``"state"``,
    ``"sum_rate_bps"``, ...); it lets a diagnosis read per-slot details without its own
    episode loop. It must not change ``env``.
    """
    check_planner(planner)
    if on_step is not None and not callable(on_step):
        raise invalid_type("on_step", on_step, "a callable on_step(t, env, info) or None")
    validate("config", config, InstanceOf(ScenarioConfig))
    seed = validate("seed", seed, Integer(0))
    steps = validate("steps", steps, Integer(1))
    planner_seed = validate("planner_seed", planner_seed, Optional(Integer(0)))
    check_memory(
        f"rollout(steps={steps}) with n_maps={config.n_maps}, UE slots={config.ue_capacity}",
        rollout_bytes(config, steps),
        "use fewer steps (the record keeps every slot's positions), UEs or MAPs",
    )
    steps = validate("steps", steps, Integer(1, MAX_SLOTS))  # where memory cannot be read
    foresee = getattr(planner, "foresee", None)
    if callable(foresee):  # an offline planner: the episode's future, before its reset
        foresee(episode_future(config, seed, steps))
    config = sensed_config(planner, config)
    # a planner whose agents read the map says so (``map_observation``, e.g. a LearnedPlanner)
    map_obs = getattr(planner, "map_observation", False)
    env = VectorEnv(
        config.replace(episode_length_slots=steps),
        num_envs=1,
        auto_reset=False,
        map_observation=map_obs,
    )
    obs = env.reset(seed=seed)
    rng = np.random.default_rng(seed if planner_seed is None else planner_seed)
    planner.reset(planner_state(env, 0, obs), rng)
    m, k = config.n_maps, env.ues.active.shape[1]
    rate = np.zeros(steps)
    demand = np.zeros(steps)
    load = np.zeros((steps, m))
    coverage = np.zeros(steps)
    violations = np.zeros(steps, dtype=np.int64)
    decision = np.zeros(steps)
    rewards = np.zeros((steps, m))
    maps = np.zeros((steps + 1, m, 3))
    ue_xy = np.zeros((steps + 1, k, 2), dtype=np.float32)
    ue_mask = np.zeros((steps + 1, k), dtype=bool)
    maps[0] = env.map_positions_m[0]
    ue_xy[0] = env.ue_positions_m()[0, :, :2]
    ue_mask[0] = env.ues.active[0]
    for t in range(steps):
        state = planner_state(env, 0, obs)
        t0 = time.perf_counter()
        moves = planner.act(state)
        decision[t] = time.perf_counter() - t0
        disp = as_displacements(moves, m, config.step_m)
        obs, r, _, _, info = env.step(disp[None])
        rate[t] = info["sum_rate_bps"][0]
        demand[t] = info["total_demand_bps"][0]
        load[t] = info["load"][0]
        coverage[t] = info["coverage"][0]
        violations[t] = int(info["violations"][0].sum())
        rewards[t] = r[0]
        maps[t + 1] = env.map_positions_m[0]
        ue_xy[t + 1] = info["state"]["ue_positions_m"][0, :, :2]
        ue_mask[t + 1] = info["state"]["ue_mask"][0]
        if on_step is not None:
            on_step(t, env, info)
    return Rollout(
        sum_rate_bps=rate,
        total_demand_bps=demand,
        load=load,
        coverage=coverage,
        violations=violations,
        decision_s=decision,
        map_positions_m=maps,
        ue_xy_m=ue_xy,
        ue_mask=ue_mask,
        rewards=rewards,
        failures=planner_failures(planner),
        deadline_hits=planner_count(planner, "deadline_hits"),
    )
