"""Gymnasium single-agent view of the network: one centralized controller moves every MAP.

:class:`MapoptGymEnv` wraps ``VectorEnv(config, num_envs=1, auto_reset=False)``. Its
observation is the global state a centralized planner sees (every MAP and UE position, the
UE mask, the clustering targets, the last slot's demands and the slot index), its action
the M move indices of the :class:`~mapopt.planning.Planner` protocol, and its reward the
slot's sum-rate R(t) in Mbps (not the per-agent reward of the paper, which is in
``info["agent_rewards"]``). The numbers are the core's: for the same seed and moves the
sum-rates equal a ``VectorEnv(num_envs=1)`` run and :func:`mapopt.planning.rollout`'s.

It is registered as ``"mapopt/MultiMAP-v0"`` when :mod:`mapopt.env` is imported;
``gymnasium.make("mapopt/MultiMAP-v0", config=cfg)`` passes the config.

>>> from mapopt import ScenarioConfig
>>> env = MapoptGymEnv(ScenarioConfig().replace(episode_length_slots=2))
>>> obs, info = env.reset(seed=0)
>>> obs["map_positions_m"].shape, env.action_space
((3, 3), MultiDiscrete([7 7 7]))
>>> obs, reward, terminated, truncated, info = env.step(np.full(3, 6))  # all hover
>>> reward == info["sum_rate_bps"] / 1e6, terminated, truncated
(True, False, False)
>>> truncated = env.step(np.zeros(3, np.int64))[3]  # all forward: the last slot
>>> truncated
True
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from mapopt.config import ScenarioConfig
from mapopt.env.core import VectorEnv, ansi_slot, move_positions_m, segment_clearance
from mapopt.kinematics import ACTION_NAMES, N_ACTIONS, check_move_indices
from mapopt.units import BPS_PER_MBPS
from mapopt.validation import Boolean, InstanceOf, Optional, Options, validate

__all__ = ["ENV_ID", "MapoptGymEnv"]

ENV_ID = "mapopt/MultiMAP-v0"
"""The id under which :mod:`mapopt.env` registers :class:`MapoptGymEnv` with gymnasium."""
#: Largest finite float32: Poisson demands have no finite bound, but every one fits here,
#: and a finite bound keeps gymnasium's checker from warning about an infinite Box.
_F32_MAX = float(np.finfo(np.float32).max)


def _mask_space(n: int) -> spaces.Space:
    # gymnasium's MultiBinary refuses n = 0 (a config may leave no UE slot)
    if n == 0:
        return spaces.Box(low=0, high=1, shape=(0,), dtype=np.int8)
    return spaces.MultiBinary(n)


class MapoptGymEnv(gymnasium.Env):
    """The multi-MAP network as a Gymnasium ``Env`` for one centralized controller.

    * action space: ``MultiDiscrete([7] * M)``, one move of
      :data:`mapopt.kinematics.ACTION_NAMES` per MAP (forward, backward, up, down, left,
      right, hover), each ``step_m`` along one axis; C4/C5 may change a move (counted in
      ``info["violations"]``);
    * observation space: a ``Dict`` with finite bounds (float32 positions, int8 mask):
      ``map_positions_m`` (M, 3) inside the zone; ``ue_positions_m`` (K_max, 3) inside the
      area, zeros for vacant UE slots; ``ue_mask`` (K_max,); ``targets_m`` (C, 3), the
      clustering targets, inside the zone; ``demand_bps`` (K_max,), the demands D_j of the
      slot just played (zeros before the first step and for vacant slots; demands are
      drawn afresh every slot); ``t`` (), the slots elapsed; with ``map_observation=True``
      also ``ue_clearance`` (M, K_max, 7) in [0, 1]: per MAP, UE slot and move, whether the
      segment from where the move would put the MAP to the UE clears every building (the
      rule of :class:`~mapopt.env.VectorEnv`'s ``ue_clearance``, over every UE slot instead
      of a MAP's nearest; zeros for vacant slots, ones for the rest without a city);
    * reward: the slot's sum-rate R(t) in **Mbps**;
    * ``terminated`` is always False; ``truncated`` is True after ``episode_length_slots``
      slots, and the next :meth:`step` needs a :meth:`reset`;
    * info after a step: ``sum_rate_bps``, ``total_demand_bps``, ``coverage`` and
      ``n_active_ues`` (floats/int), ``t``, and per MAP (arrays (M,)) ``load``,
      ``violations`` and ``agent_rewards`` (the paper's per-agent reward).

    ``reset(seed=s)`` seeds the core exactly as ``VectorEnv.reset(seed=s)``: the same seed
    gives the same episode; ``seed=None`` continues the current random streams. No global
    random state is used. ``render_mode="ansi"`` makes :meth:`render` return a short text.
    """

    #: ``render_fps`` is set per instance: one frame per slot of the config, in real time
    metadata = {"render_modes": ["ansi"], "render_fps": 1.0}

    def __init__(
        self,
        config: ScenarioConfig | None = None,
        render_mode: str | None = None,
        *,
        map_observation: bool = False,
    ) -> None:
        self.render_mode = validate(
            "render_mode", render_mode, Optional(Options(tuple(self.metadata["render_modes"])))
        )
        self.map_observation = validate("map_observation", map_observation, Boolean())
        # the core's own ue_clearance is per listed neighbour: this view computes its own
        self.core = VectorEnv(config, num_envs=1, auto_reset=False)
        self.config: ScenarioConfig = self.core.config
        cfg = self.config
        self.metadata = {**self.metadata, "render_fps": 1.0 / cfg.slot_duration_s}
        self.action_space = spaces.MultiDiscrete([N_ACTIONS] * cfg.n_maps)
        self.observation_space = self._build_observation_space()
        self._demand_bps = np.zeros(cfg.ue_capacity)
        self._last_info: dict[str, Any] | None = None
        self._started = False

    def _build_observation_space(self) -> spaces.Dict:
        cfg = self.config
        m, k, c = cfg.n_maps, cfg.ue_capacity, cfg.clusters
        zone_lo = np.asarray(cfg.zone_low_m, np.float32)
        zone_hi = np.asarray(cfg.zone_high_m, np.float32)
        ue_lo = np.zeros(3, np.float32)  # vacant slots are zeros
        ue_hi = np.asarray(
            [cfg.area_size_m, cfg.area_size_m, max(cfg.max_altitude_m, cfg.link.ue_height_m)],
            np.float32,
        )
        t_max = cfg.episode_length_slots
        boxes: dict[str, spaces.Space] = {
            "map_positions_m": spaces.Box(
                np.tile(zone_lo, (m, 1)), np.tile(zone_hi, (m, 1)), dtype=np.float32
            ),
            "ue_positions_m": spaces.Box(
                np.tile(ue_lo, (k, 1)), np.tile(ue_hi, (k, 1)), dtype=np.float32
            ),
            "ue_mask": _mask_space(k),
            "targets_m": spaces.Box(
                np.tile(zone_lo, (c, 1)), np.tile(zone_hi, (c, 1)), dtype=np.float32
            ),
            "demand_bps": spaces.Box(0.0, _F32_MAX, (k,), np.float32),
            "t": spaces.Box(0, t_max, (), np.int64),
        }
        if self.map_observation:
            boxes["ue_clearance"] = spaces.Box(0.0, 1.0, (m, k, N_ACTIONS), np.float32)
        return spaces.Dict(boxes)

    def _clearance(self, g: dict[str, np.ndarray]) -> np.ndarray:
        """(M, K_max, 7) ``ue_clearance`` of the global state ``g`` (see the class docstring)."""
        city, m = self.core.model.city, self.config.n_maps
        moves = move_positions_m(g["map_positions_m"], self.config, city)  # (1, M, 7, 3)
        ues = np.broadcast_to(g["ue_positions_m"][:, None], (1, m, *g["ue_positions_m"].shape[1:]))
        mask = np.broadcast_to(g["ue_mask"][:, None], (1, m, g["ue_mask"].shape[1]))
        return segment_clearance(city, moves, ues, mask)[0]

    def _observation(self) -> dict[str, np.ndarray]:
        g = self.core.global_state()
        mask = g["ue_mask"][0]
        obs = {
            "map_positions_m": g["map_positions_m"][0].astype(np.float32),
            "ue_positions_m": np.where(mask[:, None], g["ue_positions_m"][0], 0.0).astype(
                np.float32
            ),
            "ue_mask": mask.astype(np.int8),
            "targets_m": g["targets_m"][0].astype(np.float32),
            "demand_bps": self._demand_bps.astype(np.float32),
            "t": np.asarray(g["t"][0], np.int64),
        }
        if self.map_observation:
            obs["ue_clearance"] = self._clearance(g)
        return obs

    # -- episode -------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode; ``seed`` as in :meth:`VectorEnv.reset`. ``options`` is unused."""
        validate("options", options, Optional(InstanceOf(dict)))
        self.core.reset(seed=seed)  # validates the seed, with the library's message
        # gymnasium's own generator (unused by the dynamics, seeded for its checker and
        # for users who draw from env.np_random)
        super().reset(seed=None if seed is None else int(seed))
        self._demand_bps = np.zeros(self.core.last_serving.shape[1])  # K_max UE slots
        self._last_info = None
        self._started = True
        return self._observation(), {}

    def _moves(self, action: Any) -> np.ndarray:
        m = self.config.n_maps
        moves = check_move_indices(action)  # the environment's move rule, and its message
        if moves.shape != (m,):
            raise ValueError(
                f"action must be {m} move indices in [0, {N_ACTIONS - 1}] "
                f"({', '.join(ACTION_NAMES)}), one per MAP, shape ({m},); "
                f"got shape {moves.shape}"
            )
        return moves

    def step(self, action: Any):
        """Move every MAP one slot: ``(observation, reward_mbps, terminated, truncated, info)``.

        Raises ``RuntimeError`` before :meth:`reset` or after the episode ended, and
        ``ValueError`` for an action that is not M integer move indices in 0..6.
        """
        if not self._started:
            raise RuntimeError("the episode is over (or never started): call reset() before step()")
        moves = self._moves(action)
        _, rewards, terminated, truncated, info = self.core.step(moves[None])
        self._last_info = info
        self._demand_bps = info["demand_bps"][0]
        sum_rate_bps = float(info["sum_rate_bps"][0])
        out_info = {
            "sum_rate_bps": sum_rate_bps,
            "total_demand_bps": float(info["total_demand_bps"][0]),
            "coverage": float(info["coverage"][0]),
            "n_active_ues": int(info["n_active_ues"][0]),
            "t": int(info["t"][0]),
            "load": info["load"][0].copy(),
            "violations": info["violations"][0].copy(),
            "agent_rewards": rewards[0].copy(),
        }
        if terminated[0] or truncated[0]:
            self._started = False
        obs = self._observation()
        return obs, sum_rate_bps / BPS_PER_MBPS, bool(terminated[0]), bool(truncated[0]), out_info

    # -- rendering ---------------------------------------------------------------------
    def render(self) -> str | None:
        """``ansi``: the slot, sum-rate (Gbps), each MAP's position and load (``ansi_slot``)."""
        return ansi_slot(
            self.core,
            self._last_info,
            self.render_mode,
            [f"MAP {i}" for i in range(self.core.n_agents)],
        )

    def close(self) -> None:
        """Nothing to release."""
