"""PettingZoo ``ParallelEnv`` adapter over one copy of the batched core.

:class:`MAPParallelEnv` wraps ``VectorEnv(config, num_envs=1, auto_reset=False)``
and exposes each MAP as an agent ``"map_<i>"`` with the paper's seven discrete
moves (Section III) and the local observation of Section III-B: its own
position and its nearest UEs and MAPs, as masked, fixed-size arrays. The
numbers are the core's: for the same seed and the same moves, rewards and
sum-rates are identical to a ``VectorEnv(num_envs=1)`` run, and observations
are the core's cast to float32 (masks to int8) so that they lie in the
declared spaces.

An episode ends by truncation after ``episode_length_slots`` slots (the
paper's T_e); nothing terminates early. At that step every agent reports
``truncated=True`` and :attr:`MAPParallelEnv.agents` is emptied; call
:meth:`MAPParallelEnv.reset` to start the next episode.

>>> from mapopt import ScenarioConfig
>>> env = MAPParallelEnv(ScenarioConfig().replace(episode_length_slots=2))
>>> obs, infos = env.reset(seed=0)
>>> env.agents
['map_0', 'map_1', 'map_2']
>>> obs["map_0"]["ue_relative_m"].shape, obs["map_0"]["ue_relative_m"].dtype
((15, 3), dtype('float32'))
>>> obs, rewards, terms, truncs, infos = env.step({a: 6 for a in env.agents})  # all hover
>>> sorted(infos["map_0"])[:3]
['assigned_target', 'coverage', 'delta']
>>> obs, rewards, terms, truncs, infos = env.step({a: 0 for a in env.agents})  # all forward
>>> truncs["map_0"], env.agents
(True, [])
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from mapopt.config import ScenarioConfig
from mapopt.env.core import VectorEnv, ansi_slot
from mapopt.kinematics import ACTION_NAMES, N_ACTIONS, check_move_indices
from mapopt.validation import InstanceOf, Optional, Options, validate

AGENT_PREFIX = "map_"
_ACTION_DICT = InstanceOf(dict, f"a dict from agent name to a move index in [0, {N_ACTIONS - 1}]")


def _mask_space(n: int) -> spaces.Space:
    # gymnasium's MultiBinary refuses n = 0 (a zero-size neighbourhood is a valid config)
    if n == 0:
        return spaces.Box(low=0, high=1, shape=(0,), dtype=np.int8)
    return spaces.MultiBinary(n)


class MAPParallelEnv(ParallelEnv):
    """The multi-MAP placement game as a PettingZoo ``ParallelEnv``.

    * agents: ``"map_0" .. "map_{M-1}"`` (all live for a whole episode);
    * action space: ``Discrete(7)``, the moves of
      :data:`mapopt.kinematics.ACTION_NAMES` (forward, backward, up, down,
      left, right, hover), each ``step_m`` along one axis;
    * observation space: a ``Dict`` of float32 ``Box`` es with finite bounds and
      binary masks: ``position_m`` (3,) inside the zone corners;
      ``ue_relative_m`` (Nu, 3), l_i - l_j for the nearest UEs, nearest first,
      within +/- the largest MAP-to-UE distance (the diagonal of the box from
      UE height to the top altitude); ``ue_mask`` (Nu,); ``map_relative_m``
      (Nm, 3) within +/- the zone diagonal; ``map_mask`` (Nm,). Masked rows
      are zero; the link state ``ue_link`` (Nu, 4), ``map_load`` (Nm,) and ``own_load``
      (); with ``map_observation=True`` also ``ue_clearance`` (Nu, 7) in [0, 1], per
      listed UE and move whether the segment from the move's position to the UE clears
      every building (:class:`~mapopt.env.VectorEnv`);
    * rewards: the core's per-agent reward (Eq. (reward), Remark 1) as floats;
    * infos (per agent, after a step): ``sum_rate_bps`` R(t) and ``coverage``
      (shared), the agent's ``load`` L_i(t), ``delta``, ``target_distance_m``,
      ``assigned_target``, ``violation`` (C4/C5 made the core change the move), and the
      shared ``n_active_ues`` and slot ``t``;
    * :meth:`state`: a flat float32 vector of every MAP position, every UE
      position (zeros for vacant slots), the UE mask, the centroid targets and
      the slot index (see :attr:`state_space`).

    ``render_mode="ansi"`` makes :meth:`render` return a short text of the
    positions, loads and sum-rate.

    The adapter holds the core as :attr:`core`; seeding ``reset(seed=s)``
    seeds it exactly like ``VectorEnv.reset(seed=s)``.
    """

    metadata = {"name": "mapopt_v0", "render_modes": ["ansi"], "is_parallelizable": True}

    def __init__(
        self,
        config: ScenarioConfig | None = None,
        render_mode: str | None = None,
        *,
        map_observation: bool = False,
    ) -> None:
        validate(
            "render_mode", render_mode, Optional(Options(tuple(self.metadata["render_modes"])))
        )
        self.core = VectorEnv(config, num_envs=1, auto_reset=False, map_observation=map_observation)
        self.config: ScenarioConfig = self.core.config
        self.render_mode = render_mode
        cfg = self.config
        self.possible_agents: list[str] = [f"{AGENT_PREFIX}{i}" for i in range(cfg.n_maps)]
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self._last_info: dict[str, Any] | None = None
        # Per-instance caches: the same space object comes back for an agent
        # (PettingZoo's guidance), without a class-level cache keeping every
        # environment alive.
        self._observation_space = functools.lru_cache(maxsize=None)(self._build_observation_space)
        self._action_space = functools.lru_cache(maxsize=None)(self._build_action_space)
        self.state_space = self._build_state_space()

    # -- spaces ------------------------------------------------------------------
    def _check_agent(self, agent: str) -> None:
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r}: agents are {self.possible_agents}")

    def observation_space(self, agent: str) -> spaces.Dict:
        """The (cached) observation space of ``agent``."""
        self._check_agent(agent)
        return self._observation_space(agent)

    def action_space(self, agent: str) -> spaces.Discrete:
        """The (cached) action space of ``agent``: ``Discrete(7)``."""
        self._check_agent(agent)
        return self._action_space(agent)

    def _build_action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(N_ACTIONS)

    def _ue_reach_m(self) -> float:
        """Largest MAP-to-UE distance: bounds every component of ``ue_relative_m``."""
        cfg = self.config
        low_z = min(cfg.link.ue_height_m, cfg.min_altitude_m)
        return math.sqrt(2.0 * cfg.area_size_m**2 + (cfg.max_altitude_m - low_z) ** 2)

    def _build_observation_space(self, agent: str) -> spaces.Dict:
        cfg = self.config
        nu = cfg.observation.max_neighbour_ues
        nm = cfg.observation.max_neighbour_maps
        ue_reach = self._ue_reach_m()
        map_reach = cfg.zone_diagonal_m
        boxes: dict[str, spaces.Space] = {
            "position_m": spaces.Box(
                low=np.asarray(cfg.zone_low_m, np.float32),
                high=np.asarray(cfg.zone_high_m, np.float32),
                dtype=np.float32,
            ),
            "ue_relative_m": spaces.Box(-ue_reach, ue_reach, (nu, 3), np.float32),
            "ue_mask": _mask_space(nu),
            "map_relative_m": spaces.Box(-map_reach, map_reach, (nm, 3), np.float32),
            "map_mask": _mask_space(nm),
            "ue_link": spaces.Box(0.0, 1.0, (nu, 4), np.float32),
            "map_load": spaces.Box(0.0, 1.0, (nm,), np.float32),
            "own_load": spaces.Box(0.0, 1.0, (), np.float32),
        }
        if self.core.map_observation:
            boxes["ue_clearance"] = spaces.Box(0.0, 1.0, (nu, N_ACTIONS), np.float32)
        return spaces.Dict(boxes)

    def _build_state_space(self) -> spaces.Box:
        cfg = self.config
        m, k, c = cfg.n_maps, cfg.ue_capacity, cfg.clusters
        zone_lo, zone_hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
        ue_lo = np.zeros(3)
        ue_hi = np.array([cfg.area_size_m, cfg.area_size_m, cfg.max_altitude_m])
        low = np.concatenate(
            [np.tile(zone_lo, m), np.tile(ue_lo, k), np.zeros(k), np.tile(zone_lo, c), [0.0]]
        )
        high = np.concatenate(
            [
                np.tile(zone_hi, m),
                np.tile(ue_hi, k),
                np.ones(k),
                np.tile(zone_hi, c),
                [float(cfg.episode_length_slots)],
            ]
        )
        return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)

    # -- episode -------------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` as in :meth:`VectorEnv.reset`. ``options`` is unused."""
        obs = self.core.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._last_info = None
        return self._agent_obs(obs), {agent: {} for agent in self.agents}

    def _actions_array(self, actions: Any) -> np.ndarray:
        validate("actions", actions, _ACTION_DICT)
        unknown = sorted(set(actions) - set(self.agents), key=str)
        if unknown:
            raise ValueError(f"actions name unknown agent(s) {unknown}: agents are {self.agents}")
        missing = [agent for agent in self.agents if agent not in actions]
        if missing:
            raise ValueError(f"actions are missing for agent(s) {missing}")
        out = np.empty((1, len(self.possible_agents)), dtype=np.int64)
        for agent in self.agents:
            arr = np.asarray(actions[agent])
            if arr.shape != ():
                raise ValueError(
                    f"action of {agent} must be one move index in [0, {N_ACTIONS - 1}] "
                    f"({', '.join(ACTION_NAMES)}), got shape {arr.shape}"
                )
            # the environment's move rule, and its message
            out[0, self._index[agent]] = check_move_indices(arr)
        return out

    def step(self, actions: dict[str, Any]):
        """Move every agent one slot.

        Returns ``(observations, rewards, terminations, truncations, infos)``,
        dicts keyed by agent. Raises ``RuntimeError`` before :meth:`reset` or
        after the episode ended, ``ValueError`` for a missing, unknown or
        out-of-range action.
        """
        if not self.agents:
            raise RuntimeError("the episode is over (or never started): call reset() before step()")
        moves = self._actions_array(actions)
        obs, rewards, terminated, truncated, info = self.core.step(moves)
        self._last_info = info
        agents = self.agents
        observations = self._agent_obs(obs)
        reward = {a: float(rewards[0, self._index[a]]) for a in agents}
        terms = {a: bool(terminated[0]) for a in agents}
        truncs = {a: bool(truncated[0]) for a in agents}
        shared = {
            "sum_rate_bps": float(info["sum_rate_bps"][0]),
            "coverage": float(info["coverage"][0]),
            "n_active_ues": int(info["n_active_ues"][0]),
            "t": int(info["t"][0]),
        }
        infos = {}
        for a in agents:
            i = self._index[a]
            infos[a] = {
                **shared,
                "load": float(info["load"][0, i]),
                "delta": float(info["delta"][0, i]),
                "target_distance_m": float(info["target_distance_m"][0, i]),
                "assigned_target": int(info["assigned_target"][0, i]),
                "violation": bool(info["violations"][0, i]),
            }
        if terminated[0] or truncated[0]:
            self.agents = []
        return observations, reward, terms, truncs, infos

    def _agent_obs(self, obs: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        pos = obs["position_m"][0].astype(np.float32)
        ue_rel = obs["ue_relative_m"][0].astype(np.float32)
        ue_mask = obs["ue_mask"][0].astype(np.int8)
        map_rel = obs["map_relative_m"][0].astype(np.float32)
        map_mask = obs["map_mask"][0].astype(np.int8)
        ue_link = obs["ue_link"][0].astype(np.float32)
        map_load = obs["map_load"][0].astype(np.float32)
        own_load = obs["own_load"][0].astype(np.float32)
        # (the core's ue_clearance is float32 already; a copy, as the other entries are)
        clearance = obs["ue_clearance"][0].copy() if "ue_clearance" in obs else None
        out = {}
        for agent, i in self._index.items():
            if agent not in self.agents:
                continue
            out[agent] = {
                "position_m": pos[i],
                "ue_relative_m": ue_rel[i],
                "ue_mask": ue_mask[i],
                "map_relative_m": map_rel[i],
                "map_mask": map_mask[i],
                "ue_link": ue_link[i],
                "map_load": map_load[i],
                "own_load": own_load[i],
            }
            if clearance is not None:
                out[agent]["ue_clearance"] = clearance[i]
        return out

    # -- global view and rendering ---------------------------------------------------
    def state(self) -> np.ndarray:
        """Flat float32 global state (see the class docstring and :attr:`state_space`)."""
        if self.core.ues is None:
            raise RuntimeError("call reset() before state()")
        g = self.core.global_state()
        mask = g["ue_mask"][0]
        ues = np.where(mask[:, None], g["ue_positions_m"][0], 0.0)
        return np.concatenate(
            [
                g["map_positions_m"][0].ravel(),
                ues.ravel(),
                mask.astype(float),
                g["targets_m"][0].ravel(),
                g["t"][:1].astype(float),
            ]
        ).astype(np.float32)

    def render(self) -> str | None:
        """``ansi``: the slot, sum-rate (Gbps), each MAP's position and load (``ansi_slot``)."""
        return ansi_slot(self.core, self._last_info, self.render_mode, list(self._index))

    def close(self) -> None:
        """Nothing to release."""
