"""The batched multi-agent environment (VMAS-style: every array has a leading batch axis).

One :class:`VectorEnv` simulates ``num_envs`` independent copies of the
scenario in lockstep; each MAP is an agent. Per slot:

1. the agents' moves are applied under C5 and C4 (:func:`mapopt.kinematics.apply_moves`)
   and, with a city (``config.city``), kept out of its buildings: a move whose path meets
   a building's prism is not made (the MAP holds), flagged as a violation as C4/C5 are;
2. the UEs move (group random waypoint; in the city's streets), join or leave;
3. the clustering targets are refreshed if the UEs can move (``reward.target_refresh``:
   warm-started Lloyd iterations, or a full re-clustering);
4. demands and channel randomness are drawn (in ``link.shadowing_correlation='distance'``
   the shadowing draws advance each link's AR(1), :class:`mapopt.network.ShadowingField`;
   in ``'field'`` the shadowing is the episode's field at the slot's positions,
   :class:`mapopt.network.SpatialShadowingField`), and the network is evaluated
   (association, SINR, sum-rate R(t));
5. each agent is rewarded per the paper's reward equation and Remark 1;
6. each agent observes itself and its nearest UEs and MAPs (Section III-B).

Randomness comes from six independent streams spawned from the seed (MAP
deployment, UEs, traffic, channel, clustering, the shadowing field), so the UEs, demands and channel
draws of a seeded episode do not depend on what the agents do.

An episode lasts ``episode_length_slots``; with ``auto_reset=True`` (default)
an ended environment is reset within the same ``step`` call: the returned
observation is the first of the new episode and ``info["final_observation"]``
holds the last one of the old (the "same-step" convention of vectorised
simulators), so a caller can step without limit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mapopt.channel import elevation_deg, in_aperture
from mapopt.city import City, los_mask
from mapopt.config import MAX_COUNT, ScenarioConfig
from mapopt.kinematics import N_ACTIONS, apply_moves, as_displacements, unit_moves
from mapopt.network import (
    INACTIVE,
    MBS,
    NetworkModel,
    NetworkState,
    ShadowingField,
    SpatialShadowingField,
    draw_channel,
)
from mapopt.scenario import UEPopulation, deploy_maps, deploy_ues, draw_demands, step_ues
from mapopt.targets import assign_targets, cluster_ues, restarts_for, warm_targets
from mapopt.units import BPS_PER_GBPS
from mapopt.validation import Boolean, InstanceOf, Integer, Optional, check_memory, validate

# gompertz_delta is the reward's element-wise kernel, evaluated every slot by
# VectorEnv._rewards with the validated RewardConfig: public, but out of __all__
# (tests/test_kernels.py checks it maps finite in-range inputs to finite outputs).
__all__ = ["VectorEnv", "env_bytes"]

# "shadowing" last: SeedSequence.spawn gives the first five streams the same seeds as
# before it was added, so every other mode's episodes are unchanged
_STREAMS = ("deployment", "ues", "traffic", "channel", "clustering", "shadowing")
#: (agent, other) pairs per chunk of :func:`_nearest` (about 0.5 MB per float temporary).
_CHUNK_PAIRS = 1 << 16
#: Fewest distances for which :func:`_smallest_first` partitions instead of sorting (its
#: few extra calls cost more than they save on small arrays).
_PARTITION_MIN = 1 << 14


def gompertz_delta(distance_m: np.ndarray, d0_m: float, drop: float, slope_per_m: float):
    """Smooth coverage indicator of Remark 1: ``1 - c exp(-exp(-s (d - d0)))``."""
    # far inside d0 (s (d0 - d) > 709) exp overflows to inf and the indicator is its limit,
    # exactly 1: not a fault to warn about
    with np.errstate(over="ignore"):
        return 1.0 - drop * np.exp(-np.exp(-slope_per_m * (distance_m - d0_m)))


# Working memory of VectorEnv, counted from the arrays it makes (float64 unless said): per
# link (UE slot, access point) the network's (B, K, M + 1) arrays (link budget, powers,
# SNRs, draws, the shadowing field and their temporaries); per UE slot its (B, K) arrays
# (population, demands, rates, serving); per listed neighbour (agent, UE or MAP row) the
# observation rows (relative positions, link state, masks, indices, the previous
# observation); per (restart, UE) of a full clustering the repeated points and k-means++
# arrays; per (MAP, target) the assignment's distances. Measured peaks (tracemalloc, reset
# and steps, the interpreter's own memory left out) lie between 0.35 and 0.8 of it.
_ENV_BYTES_PER_LINK = 20 * 8
_ENV_BYTES_PER_UE = 40 * 8
_ENV_BYTES_PER_NEIGHBOUR = 20 * 8
_ENV_BYTES_PER_RESTART_UE = 12 * 8
_ENV_BYTES_PER_MAP_TARGET = 6 * 8
#: per (feature, end) of the shadowing field: the parameters, the float64 phases, their
#: float32 copies, sines and cosines
_ENV_BYTES_PER_FIELD_FEATURE = 8 * 8
#: per (listed UE row, move) of ``map_observation``: the two float64 segment ends that
#: :func:`mapopt.city.los_mask` makes contiguous, its bool result and the float32 output
_ENV_BYTES_PER_CLEARANCE = 8 * 8
#: per (agent, move) of ``map_observation``: the move positions and apply_moves' temporaries
_ENV_BYTES_PER_MOVE = 32 * 8
_ENV_BYTES_FIXED = 1 << 20  # a few cache-sized chunks (_CHUNK_PAIRS, _CHUNK_LINKS)


def env_bytes(config: ScenarioConfig, num_envs: int, *, map_observation: bool = False) -> int:
    """Estimated peak working memory (bytes) of ``VectorEnv(config, num_envs,
    map_observation=...)``: the arrays of a reset and a step, which grow as ``num_envs (K
    (M + 1) + ...)``.

    >>> env_bytes(ScenarioConfig(), 1) < 2 * 2**20
    True
    """
    validate("config", config, InstanceOf(ScenarioConfig))
    b = validate("num_envs", num_envs, Integer(1))
    map_observation = validate("map_observation", map_observation, Boolean())
    k, m, c = config.ue_capacity, config.n_maps, config.clusters
    obs = config.observation
    neighbours = m * (obs.max_neighbour_ues + obs.max_neighbour_maps)
    restarts = restarts_for(config, k, c)
    # the assignment enumerates the M! permutations of a small square problem
    perms = math.factorial(m) * (m + 1) if m == c and m <= 7 else 0
    per_env = (
        _ENV_BYTES_PER_LINK * k * (m + 1)
        + _ENV_BYTES_PER_UE * k
        + _ENV_BYTES_PER_NEIGHBOUR * neighbours
        + _ENV_BYTES_PER_RESTART_UE * restarts * (k + c)
        + _ENV_BYTES_PER_MAP_TARGET * m * c
        + 8 * perms
        + 8 * 3 * m * m  # the MAP-to-MAP distances of the observation
    )
    if config.link.shadowing_correlation == "field":  # its features and their phases
        n_feat = config.link.shadowing_field_features
        per_env += _ENV_BYTES_PER_FIELD_FEATURE * n_feat * (k + m + 1)
    if map_observation:  # ue_clearance: one segment per (agent, listed UE, move)
        per_env += (
            N_ACTIONS * m * (_ENV_BYTES_PER_CLEARANCE * obs.max_neighbour_ues + _ENV_BYTES_PER_MOVE)
        )
    return int(b * per_env + _ENV_BYTES_FIXED)


class VectorEnv:
    """``num_envs`` copies of the scenario, stepped together.

    Observations are a dict of arrays (shapes for B envs, M agents, ``Nu`` =
    ``max_neighbour_ues``, ``Nm`` = ``max_neighbour_maps``):

    * ``position_m`` (B, M, 3): the agent's own position l_i;
    * ``ue_relative_m`` (B, M, Nu, 3): l_i - l_j for its nearest UEs, nearest first;
    * ``ue_mask`` (B, M, Nu) bool: which of those rows hold a UE;
    * ``map_relative_m`` (B, M, Nm, 3), ``map_mask`` (B, M, Nm): the same for other MAPs;
    * link state, what a MAP knows of the last slot's association and hears from its
      neighbours (not in the paper; used by policies with ``link_features``):
      ``ue_link`` (B, M, Nu, 4) float, per listed UE ``[inside my aperture, served by
      me, served by another MAP, served by the MBS]`` (zeros for padded rows; the
      serving flags are zero before the first slot, when no association exists yet);
      ``map_load`` (B, M, Nm) the listed MAPs' served UEs over their capacity C3;
      ``own_load`` (B, M) the agent's own;
    * map observation, only with ``map_observation=True`` (not in the paper; read by
      policies with ``map_features``): ``ue_clearance`` (B, M, Nu, 7) float32 0/1, per
      listed UE and per move of :data:`mapopt.kinematics.ACTION_NAMES`, whether the
      segment from where that move would put the agent (:func:`move_positions_m`: the
      step's own rule) to the UE clears every building of the city (``config.city``); 1 on
      every real row without a city (open ground), 0 on padded rows.

    ``map_observation`` is off by default, so a step pays nothing for it; it is a keyword
    of the environment, not a config field, because it changes what the agents are told,
    not the scenario (a config field would change every stored sweep's fingerprint).

    ``step(actions)`` takes integer move indices (B, M) in ``range(7)`` (see
    :data:`mapopt.kinematics.ACTION_NAMES`) or finite displacements (B, M, 3)
    in metres (the rule of :func:`mapopt.kinematics.as_displacements`), and
    returns ``(obs, rewards (B, M), terminated (B,), truncated (B,), info)``.
    ``info["violations"]`` (B, M) flags the moves that C4/C5, or a city's buildings
    (a move whose path meets a prism is held), made the environment change;
    ``info["network"].los`` is each MAP link's LoS state in ``link.los_mode='geometry'``;
    ``info["draws"]`` is the slot's :class:`~mapopt.network.ChannelDraws` (arrays
    (B, K_max, M) and (B, K_max), the shadowing already replaced in
    ``link.shadowing_correlation`` ``'distance'`` and ``'field'``): with the MAP and UE
    positions, the demands and the mask it gives ``info["sum_rate_bps"]`` again through
    :meth:`mapopt.network.NetworkModel.evaluate`.

    >>> env = VectorEnv(num_envs=2)
    >>> obs = env.reset(seed=0)
    >>> obs["ue_relative_m"].shape
    (2, 3, 15, 3)
    >>> obs, rew, term, trunc, info = env.step(np.full((2, 3), 6))
    >>> rew.shape, info["sum_rate_bps"].shape
    ((2, 3), (2,))
    """

    def __init__(
        self,
        config: ScenarioConfig | None = None,
        num_envs: int = 1,
        *,
        auto_reset: bool = True,
        map_observation: bool = False,
    ) -> None:
        cfg = validate(
            "config", ScenarioConfig() if config is None else config, InstanceOf(ScenarioConfig)
        )
        self.config = cfg
        num_envs = validate("num_envs", num_envs, Integer(1))
        #: whether :meth:`observe` adds ``ue_clearance`` (see the class docstring)
        self.map_observation = validate("map_observation", map_observation, Boolean())
        check_memory(
            f"VectorEnv(num_envs={num_envs}) with n_maps={cfg.n_maps}, UE slots={cfg.ue_capacity}",
            env_bytes(cfg, num_envs, map_observation=self.map_observation),
            "use fewer environments, UEs, MAPs or observed neighbours",
        )
        # where the memory cannot be read, still no count beyond the config's bound
        self.num_envs = validate("num_envs", num_envs, Integer(1, MAX_COUNT))
        self.n_agents = cfg.n_maps
        self.auto_reset = validate("auto_reset", auto_reset, Boolean())
        self.model = NetworkModel(cfg)
        #: the links' shadowing state: ``link.shadowing_correlation='distance'`` each link's
        #: AR(1), ``'field'`` the field over positions; None in ``'independent'``
        self.shadowing: ShadowingField | SpatialShadowingField | None = None
        if cfg.link.shadowing_correlation == "distance":
            self.shadowing = ShadowingField(cfg)
        elif cfg.link.shadowing_correlation == "field":
            self.shadowing = SpatialShadowingField(cfg)
        self._rngs: dict[str, np.random.Generator] | None = None
        self._moving_ues = cfg.mobility.model != "static" or (
            cfg.mobility.join_probability > 0 or cfg.mobility.leave_probability > 0
        )
        self._d_max = (
            cfg.reward.max_distance_m
            if cfg.reward.max_distance_m is not None
            else cfg.zone_diagonal_m
        )
        self.map_positions_m = np.zeros((self.num_envs, self.n_agents, 3))
        self.ues: UEPopulation | None = None
        self.targets_m = np.zeros((self.num_envs, cfg.clusters, 3))
        self.t = np.zeros(self.num_envs, dtype=np.int64)
        #: (B, K_max) the last slot's serving AP per UE slot (``NetworkState.serving``);
        #: ``INACTIVE`` everywhere before the first slot of an episode
        self.last_serving = np.zeros((self.num_envs, 0), dtype=np.int64)
        self._needs_reset = True

    # -- seeding and reset ---------------------------------------------------
    def _seed(self, seed: int | None) -> None:
        children = np.random.SeedSequence(seed).spawn(len(_STREAMS))
        self._rngs = {
            name: np.random.default_rng(s) for name, s in zip(_STREAMS, children, strict=True)
        }

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start a new episode in every environment and return the observations.

        ``seed`` (an int) restarts every random stream; ``None`` continues the
        current streams (or seeds from fresh entropy on the first call).
        """
        seed = validate("seed", seed, Optional(Integer(0)))
        if seed is not None or self._rngs is None:
            self._seed(seed)
        self._reset_envs(np.ones(self.num_envs, bool))
        self._needs_reset = False
        return self.observe()

    def _reset_envs(self, which: np.ndarray) -> None:
        assert self._rngs is not None
        cfg = self.config
        n = int(which.sum())
        if n == 0:
            return
        self.map_positions_m = self.map_positions_m.copy()
        city = self.model.city  # built once with the model: one city for the whole episode
        deployed = deploy_maps(self._rngs["deployment"], n, self.n_agents, cfg, city=city)
        self.map_positions_m[which] = deployed
        fresh = deploy_ues(self._rngs["ues"], n, cfg, city=city)
        if self.ues is None or n == self.num_envs:
            self.ues = fresh
        else:
            for name in (
                "centres_m",
                "waypoints_m",
                "pause_left",
                "cluster",
                "offsets_m",
                "active",
            ):
                getattr(self.ues, name)[which] = getattr(fresh, name)
        self.t[which] = 0
        k_max = fresh.active.shape[1]
        if self.last_serving.shape != (self.num_envs, k_max):
            self.last_serving = np.full((self.num_envs, k_max), INACTIVE, dtype=np.int64)
        else:
            self.last_serving = self.last_serving.copy()
            self.last_serving[which] = INACTIVE
        if isinstance(self.shadowing, SpatialShadowingField):
            self.shadowing.reset(which, self._rngs["shadowing"])
        elif self.shadowing is not None:
            self.shadowing.reset(which)
        ue_pos = fresh.positions_m(cfg.link.ue_height_m)
        self.targets_m = self.targets_m.copy()
        self.targets_m[which] = cluster_ues(ue_pos, fresh.active, cfg, self._rngs["clustering"])

    # -- observation -----------------------------------------------------------
    def ue_positions_m(self) -> np.ndarray:
        """(B, K_max, 3) current UE positions (see ``ue_mask`` for the active ones)."""
        assert self.ues is not None
        return self.ues.positions_m(self.config.link.ue_height_m)

    def observe(self, ue_positions_m: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Observations of every agent (see the class docstring)."""
        assert self.ues is not None
        obs_cfg = self.config.observation
        maps = self.map_positions_m
        ue_pos = self.ue_positions_m() if ue_positions_m is None else ue_positions_m
        ue_rel, ue_mask, ue_index = _nearest(
            maps,
            ue_pos,
            self.ues.active,
            obs_cfg.max_neighbour_ues,
            obs_cfg.sensing_range_m,
            False,
        )
        map_rel, map_mask, map_index = _nearest(
            maps, maps, None, obs_cfg.max_neighbour_maps, obs_cfg.sensing_range_m, True
        )
        ue_link, map_load, own_load = self._link_state(ue_rel, ue_mask, ue_index, map_index)
        obs = {
            "position_m": maps.copy(),
            "ue_relative_m": ue_rel,
            "ue_mask": ue_mask,
            "map_relative_m": map_rel,
            "map_mask": map_mask,
            "ue_link": ue_link,
            "map_load": map_load,
            "own_load": own_load,
        }
        if self.map_observation:
            # the listed UEs' own positions (not l_i minus the relative rows, which rounds)
            rows = np.arange(maps.shape[0])[:, None, None]
            if ue_pos.shape[1]:
                listed = ue_pos[rows, np.maximum(ue_index, 0)]  # (B, M, Nu, 3)
            else:  # no UE slot at all: every row is padding
                listed = np.zeros((*ue_mask.shape, 3))
            moves = move_positions_m(maps, self.config, self.model.city)
            obs["ue_clearance"] = segment_clearance(self.model.city, moves, listed, ue_mask)
        return obs

    def _link_state(
        self,
        ue_rel: np.ndarray,
        ue_mask: np.ndarray,
        ue_index: np.ndarray,
        map_index: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The link-state fields of :meth:`observe` (see the class docstring)."""
        cfg = self.config
        bsz, m, nu = ue_mask.shape
        # the same arithmetic as NetworkModel.map_links, so the flag is its aperture mask
        horiz = np.sqrt(ue_rel[..., 0] * ue_rel[..., 0] + ue_rel[..., 1] * ue_rel[..., 1])
        # the MAP is at l_i, so l_i - l_j has the MAP's height above the UE in z
        elev = elevation_deg(horiz, ue_rel[..., 2])
        inside = in_aperture(elev, cfg.map_radio.aperture_deg) & ue_mask
        serving = self.last_serving
        rows = np.arange(bsz)[:, None, None]
        if serving.shape[1]:
            server = np.where(ue_mask, serving[rows, np.maximum(ue_index, 0)], INACTIVE)
        else:  # no UE slot at all
            server = np.full(ue_mask.shape, INACTIVE, dtype=np.int64)
        me = np.arange(m)[None, :, None]
        ue_link = np.stack(
            [inside, server == me, (server >= 0) & (server != me), server == MBS], axis=-1
        ).astype(float)
        # served UEs per MAP from the last association (bincount over env-offset indices)
        by_map = serving >= 0
        flat = (serving + np.arange(bsz)[:, None] * m)[by_map]
        counts = np.bincount(flat, minlength=bsz * m).reshape(bsz, m)
        own_load = counts / cfg.map_radio.capacity_ues
        map_load = np.where(
            map_index >= 0,
            own_load[np.arange(bsz)[:, None, None], np.maximum(map_index, 0)],
            0.0,
        )
        return ue_link, map_load, own_load

    def global_state(self, ue_positions_m: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """What a centralized planner sees: every position, the mask and the targets."""
        assert self.ues is not None
        ue_pos = self.ue_positions_m() if ue_positions_m is None else ue_positions_m.copy()
        return {
            "map_positions_m": self.map_positions_m.copy(),
            "ue_positions_m": ue_pos,
            "ue_mask": self.ues.active.copy(),
            "targets_m": self.targets_m.copy(),
            "t": self.t.copy(),
        }

    # -- step --------------------------------------------------------------------
    def step(self, actions: Any):
        """Advance every environment one slot; see the class docstring."""
        if self._needs_reset or self.ues is None or self._rngs is None:
            raise RuntimeError("call reset() before step()")
        cfg = self.config
        disp = as_displacements(actions, self.n_agents, cfg.step_m, (self.num_envs,))
        moved, violations = apply_moves(self.map_positions_m, disp, cfg)
        city = self.model.city
        if city is not None:  # the MAPs start and stay outside, so a blocked path holds
            moved, blocked = _hold_blocked(city, self.map_positions_m, moved)
            violations = violations | blocked
        self.map_positions_m = moved
        was_active = self.ues.active.copy()
        step_ues(self._rngs["ues"], self.ues, cfg, city=city)
        ue_pos = self.ue_positions_m()
        mask = self.ues.active
        if self._moving_ues:
            self._refresh_targets(ue_pos, mask, (mask != was_active).any(axis=1))
        k_max = ue_pos.shape[1]
        demand = draw_demands(self._rngs["traffic"], (self.num_envs, k_max), cfg)
        draws = draw_channel(self._rngs["channel"], self.num_envs, k_max, self.n_agents, cfg)
        if self.shadowing is not None:  # the same normals drawn, replaced by the state's
            draws = self.shadowing.advance(draws, self.map_positions_m, ue_pos, mask & ~was_active)
        net = self.model.evaluate(self.map_positions_m, ue_pos, demand, mask, draws)
        rewards, delta, dist, assignment = self._rewards(net, mask)
        self.last_serving = net.serving
        self.t = self.t + 1
        truncated = self.t >= cfg.episode_length_slots
        terminated = np.zeros(self.num_envs, bool)
        obs = self.observe(ue_pos)
        active = mask.sum(axis=1)
        info: dict[str, Any] = {
            "sum_rate_bps": net.sum_rate_bps,
            "load": net.load,
            "coverage": net.load.sum(axis=1),
            "served_bps": net.served_bps,
            "demand_bps": np.where(mask, demand, 0.0),
            "total_demand_bps": np.where(mask, demand, 0.0).sum(axis=1),
            "serving": net.serving,
            "n_active_ues": active,
            "delta": delta,
            "target_distance_m": dist,
            "assigned_target": assignment,
            "violations": violations,
            "t": self.t.copy(),
            "state": self.global_state(ue_pos),
            "network": net,
            "draws": draws,
        }
        if truncated.any():
            if self.auto_reset:
                info["final_observation"] = obs
                self._reset_envs(truncated)
                obs = self.observe()
            else:
                self._needs_reset = True
        return obs, rewards, terminated, truncated, info

    def _refresh_targets(self, ue_pos: np.ndarray, mask: np.ndarray, joined_or_left) -> None:
        """Refresh the due targets: full re-clustering, or warm Lloyd where that is enough."""
        rcfg = self.config.reward
        due = (self.t + 1) % rcfg.target_update_period_slots == 0
        if not due.any():
            return
        full = due.copy()
        targets = self.targets_m.copy()
        if rcfg.target_refresh == "warm":
            period = rcfg.target_full_refresh_period_slots
            full &= joined_or_left
            if period is not None:
                full |= due & ((self.t + 1) % period == 0)
            warm = np.flatnonzero(due & ~full)
            if warm.size:
                targets[warm], stale = warm_targets(
                    ue_pos[warm], mask[warm], self.targets_m[warm], self.config
                )
                full[warm[stale]] = True
        if full.all():
            targets = cluster_ues(ue_pos, mask, self.config, self._rngs["clustering"])
        elif full.any():
            targets[full] = cluster_ues(
                ue_pos[full], mask[full], self.config, self._rngs["clustering"]
            )
        self.targets_m = targets

    def _rewards(self, net: NetworkState, mask: np.ndarray):
        """Per-agent reward of Eq. (reward) with the normalisations of Remark 1."""
        rcfg = self.config.reward
        assignment = assign_targets(self.map_positions_m, self.targets_m)
        target = np.take_along_axis(self.targets_m, assignment[..., None], axis=1)
        dist = np.linalg.norm(self.map_positions_m - target, axis=-1)
        if rcfg.delta_mode == "gompertz":
            delta = gompertz_delta(dist, rcfg.d0_m, rcfg.gompertz_drop, rcfg.gompertz_slope_per_m)
        elif rcfg.delta_mode == "step":
            delta = (dist <= rcfg.d0_m).astype(float)
        else:  # "none": the sum-rate alone, no pull towards the targets
            delta = np.ones_like(dist)
        if rcfg.rate_normalisation == "total_demand":
            scale = np.maximum(mask.sum(axis=1), 1) * self.config.traffic.demand_mean_bps
        else:
            scale = np.full(self.num_envs, rcfg.rate_scale_bps)
        rate = (net.sum_rate_bps / scale)[:, None]
        d_norm = dist / self._d_max
        d0_norm = 0.0 if rcfg.delta_mode == "none" else rcfg.d0_m / self._d_max
        rewards = (delta - 1.0) * d_norm + delta * (rate - d0_norm)
        return rewards, delta, dist, assignment


def move_positions_m(
    positions_m: np.ndarray, config: ScenarioConfig, city: City | None
) -> np.ndarray:
    """(..., 7, 3) where each move of :data:`mapopt.kinematics.ACTION_NAMES` would put each
    MAP at ``positions_m`` (..., 3): the rule of :meth:`VectorEnv.step`, C5 and C4 by
    :func:`mapopt.kinematics.apply_moves` (a move out of the zone is clipped to it), then,
    with a ``city``, a move whose path meets a building is held (the MAP stays put)."""
    start = np.broadcast_to(positions_m[..., None, :], (*positions_m.shape[:-1], N_ACTIONS, 3))
    disp = np.broadcast_to(unit_moves() * config.step_m, start.shape)
    moved, _ = apply_moves(start, disp, config)
    return moved if city is None else _hold_blocked(city, start, moved)[0]


def _hold_blocked(
    city: City, start_m: np.ndarray, moved_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``moved_m`` with each move whose path from ``start_m`` meets a building held at its
    start (both (..., 3)), and which were held (...) bool: the step's rule, and the rule its
    map observation predicts."""
    blocked = ~los_mask(city, start_m, moved_m)
    if blocked.any():
        moved_m = np.where(blocked[..., None], start_m, moved_m)
    return moved_m, blocked


def segment_clearance(
    city: City | None, move_positions_m: np.ndarray, ue_positions_m: np.ndarray, mask: np.ndarray
) -> np.ndarray:
    """(B, M, N, 7) float32: whether the segment from each move position (B, M, 7, 3) to
    each UE (B, M, N, 3) clears every building (:func:`mapopt.city.los_mask`, MAP end first as
    :class:`mapopt.network.NetworkModel` tests its links); 0 where ``mask`` (B, M, N) is
    False, 1 on every real row without a ``city``. Only the real rows are tested."""
    out = np.zeros((*mask.shape, N_ACTIONS), np.float32)
    if city is None:
        out[mask] = 1.0
        return out
    b, i, _ = np.nonzero(mask)
    out[mask] = los_mask(city, move_positions_m[b, i], ue_positions_m[mask][:, None, :])
    return out


def ansi_slot(
    core: VectorEnv, info: dict[str, Any] | None, render_mode: str | None, names: list[str]
) -> str | None:
    """The ``ansi`` render of scenario 0 of ``core`` that both adapters show: the slot, the
    sum-rate and demand (Gbps, the unit the CLI shows them in), the UEs and the MAP coverage
    of the last step's ``info`` (None: no step yet), then one line per MAP (``names``) with
    its position and load.
    Without a ``render_mode`` it warns as Gymnasium does and returns None."""
    if render_mode is None:
        import gymnasium  # the adapters' dependency, not the core's

        gymnasium.logger.warn(
            "render() was called without a render_mode; "
            "construct the environment with render_mode='ansi'"
        )
        return None
    if core.ues is None:
        raise RuntimeError("call reset() before render()")
    head = f"slot {int(core.t[0])}/{core.config.episode_length_slots}"
    if info is None:
        head += ", no step yet"
    else:
        rate = float(info["sum_rate_bps"][0]) / BPS_PER_GBPS
        demand = float(info["total_demand_bps"][0]) / BPS_PER_GBPS
        head += (
            f", sum-rate {rate:.3f} Gbps of {demand:.3f} Gbps demanded, "
            f"{int(info['n_active_ues'][0])} UEs, MAP coverage {float(info['coverage'][0]):.2f}"
        )
    lines = [head]
    for i, name in enumerate(names):
        x, y, z = core.map_positions_m[0, i]
        load = "" if info is None else f", load {float(info['load'][0, i]):.2f}"
        lines.append(f"  {name}: ({x:.1f}, {y:.1f}, {z:.1f}) m{load}")
    return "\n".join(lines)


def _nearest(
    origins: np.ndarray,
    others: np.ndarray,
    others_mask: np.ndarray | None,
    count: int,
    range_m: float,
    exclude_self: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Relative positions (origin - other) of the ``count`` nearest others.

    ``origins`` (B, M, 3), ``others`` (B, N, 3), ``others_mask`` (B, N) ->
    ``(rel (B, M, count, 3), mask (B, M, count), index (B, M, count))``, nearest
    first, padded with zero rows, False and index -1 where fewer exist. Ties go to
    the lower index.

    Computed a few environments at a time where the (B, M, N) distances are large, so that
    their temporaries stay in cache (row by row, so the result is the same).
    """
    bsz, m = origins.shape[:2]
    step = max(1, _CHUNK_PAIRS // max(m * others.shape[1], 1))
    if step >= bsz:
        return _nearest_chunk(origins, others, others_mask, count, range_m, exclude_self)
    rel = np.empty((bsz, m, count, 3))
    sel_mask = np.empty((bsz, m, count), bool)
    index = np.empty((bsz, m, count), np.int64)
    for lo in range(0, bsz, step):
        part = slice(lo, lo + step)
        rel[part], sel_mask[part], index[part] = _nearest_chunk(
            origins[part],
            others[part],
            None if others_mask is None else others_mask[part],
            count,
            range_m,
            exclude_self,
        )
    return rel, sel_mask, index


def _nearest_chunk(
    origins: np.ndarray,
    others: np.ndarray,
    others_mask: np.ndarray | None,
    count: int,
    range_m: float,
    exclude_self: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_nearest` of one chunk of environments."""
    bsz, m = origins.shape[:2]
    n = others.shape[1]
    # per-coordinate differences: far faster than broadcasting a length-3 axis
    diffs = [origins[:, :, None, a] - others[:, None, :, a] for a in range(3)]  # (B, M, N)
    dist = np.sqrt(diffs[0] * diffs[0] + diffs[1] * diffs[1] + diffs[2] * diffs[2])
    valid = dist <= range_m
    if others_mask is not None:
        valid &= others_mask[:, None, :]
    if exclude_self:
        valid &= ~np.eye(m, n, dtype=bool)
    take = min(count, n)
    rel = np.zeros((bsz, m, count, 3))
    sel_mask = np.zeros((bsz, m, count), bool)
    index = np.full((bsz, m, count), -1, np.int64)
    if take:
        dist = np.where(valid, dist, np.inf)
        order = _smallest_first(dist, take)
        # gather by flat index into the (B, M, N) arrays: cheaper than fancy indexing
        flat = order + (np.arange(bsz * m) * n).reshape(bsz, m, 1)
        picked = valid.ravel().take(flat)
        sel_mask[..., :take] = picked
        for a in range(3):
            rel[..., :take, a] = np.where(picked, diffs[a].ravel().take(flat), 0.0)
        index[..., :take] = np.where(picked, order, -1)
    return rel, sel_mask, index


def _smallest_first(dist: np.ndarray, take: int) -> np.ndarray:
    """Indices of the ``take`` smallest entries of each row of ``dist`` (B, M, N), smallest
    first, ties to the lower index: ``argsort(dist, kind="stable")[..., :take]``.

    Where ``take`` is much smaller than N the rows are partitioned rather than sorted. Among
    infinite entries (no neighbour) the pick may differ: the caller masks those out.
    """
    n = dist.shape[2]
    if dist.size < _PARTITION_MIN or take * 4 > n:
        return np.argsort(dist, axis=2, kind="stable")[..., :take]
    part = np.argpartition(dist, take - 1, axis=2)[..., :take]
    part.sort(axis=2)  # index order, so that the stable sort below breaks ties by index
    near = np.take_along_axis(dist, part, axis=2)
    order = np.take_along_axis(part, np.argsort(near, axis=2, kind="stable"), axis=2)
    # a row whose cut falls inside a tie of finite distances may have kept a higher index
    cut = near.max(axis=2, keepdims=True)
    tie = (np.count_nonzero(dist <= cut, axis=2) > take) & np.isfinite(cut[..., 0])
    if tie.any():
        order[tie] = np.argsort(dist[tie], axis=1, kind="stable")[:, :take]
    return order
