"""The floor every planner must clear: hover in place, or move at random."""

from __future__ import annotations

import numpy as np

from baselines.checks import Episode, check_act, check_reset
from mapopt.kinematics import HOVER, feasible_actions
from mapopt.planning import PlannerState


class HoverPlanner:
    """Every MAP stays at its start position.

    ``reset`` and ``act`` check their arguments as every planner of :mod:`baselines` does
    (:mod:`baselines.checks`): a state with a MAP outside the zone, or of another M than
    at ``reset``, is refused, and ``act`` before ``reset`` is a ``RuntimeError``.

    >>> import numpy as np
    >>> from mapopt import ScenarioConfig
    >>> from mapopt.planning import rollout
    >>> run = rollout(HoverPlanner(), ScenarioConfig(), seed=0, steps=3)
    >>> run.map_positions_m[0].tolist() == run.map_positions_m[-1].tolist()
    True
    """

    name = "hover"

    def __init__(self) -> None:
        self._episode: Episode | None = None

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Start an episode: hovering needs no state and no randomness beyond the checks."""
        self._episode = check_reset(initial_state, rng)

    def act(self, state: PlannerState) -> np.ndarray:
        check_act(state, self._episode)
        return np.full(self._episode.n_maps, HOVER, dtype=np.int64)


class RandomPlanner:
    """Each MAP picks uniformly among the moves that keep it inside the zone (C4).

    Hover is always among them (the states it accepts have every MAP in the zone), so
    every move meets C4 and C5.
    """

    name = "random"

    def __init__(self) -> None:
        self._episode: Episode | None = None

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` draws every move."""
        self._episode = check_reset(initial_state, rng)
        self._rng = rng

    def act(self, state: PlannerState) -> np.ndarray:
        check_act(state, self._episode)
        pos = np.asarray(state.map_positions_m, dtype=float)
        ok = feasible_actions(pos, state.config)  # (M, 7)
        # uniform over the feasible moves of each MAP: argmax of masked uniforms
        u = np.where(ok, self._rng.random(ok.shape), -1.0)
        return u.argmax(axis=1).astype(np.int64)


__all__ = ["HoverPlanner", "RandomPlanner"]
