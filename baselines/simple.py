"""The floor every planner must clear: hover in place, or move at random."""

from __future__ import annotations

import numpy as np

from mapopt.kinematics import HOVER, feasible_actions
from mapopt.planning import PlannerState


class HoverPlanner:
    """Every MAP stays at its start position.

    >>> import numpy as np
    >>> from mapopt import ScenarioConfig
    >>> from mapopt.planning import rollout
    >>> run = rollout(HoverPlanner(), ScenarioConfig(), seed=0, steps=3)
    >>> run.map_positions_m[0].tolist() == run.map_positions_m[-1].tolist()
    True
    """

    name = "hover"

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Nothing to remember: hovering needs no state and no randomness."""

    def act(self, state: PlannerState) -> np.ndarray:
        return np.full(state.map_positions_m.shape[0], HOVER, dtype=np.int64)


class RandomPlanner:
    """Each MAP picks uniformly among the moves that keep it inside the zone (C4)."""

    name = "random"

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` draws every move."""
        self._rng = rng

    def act(self, state: PlannerState) -> np.ndarray:
        ok = feasible_actions(state.map_positions_m, state.config)  # (M, 7)
        # uniform over the feasible moves of each MAP: argmax of masked uniforms
        u = np.where(ok, self._rng.random(ok.shape), -1.0)
        return u.argmax(axis=1).astype(np.int64)


__all__ = ["HoverPlanner", "RandomPlanner"]
