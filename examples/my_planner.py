"""A planner of your own, in one file: every MAP flies towards the centroid of the UEs nearest
to it, one step per slot, inside the zone (C4: the box; C5: at most ``step_m`` per slot).

In ``mapopt compare``, named by its path and factory (options after a second ':'):

    mapopt compare --policies hover,examples/my_planner.py:make_planner --runs 1 --steps 20
    mapopt compare --policies examples/my_planner.py:make_planner:share=0.5 --runs 1 --steps 20

or as a plain script, one seeded episode through ``mapopt.planning.rollout``:

    python3 examples/my_planner.py --steps 20
"""

from __future__ import annotations

import argparse

import numpy as np

from mapopt import ScenarioConfig
from mapopt.planning import PlannerNotReset, PlannerState, rollout


class NearestCentroidPlanner:
    """Each MAP flies towards the centroid (x, y) of the active UEs it is nearest to, at its
    own altitude; a MAP nearest to no UE hovers."""

    name = "nearest-centroid"

    def __init__(self, share: float = 1.0) -> None:
        if not 0.0 < share <= 1.0:  # NaN fails this too
            raise ValueError(f"share={share!r} is invalid: must be a number in (0, 1]")
        self.share = share
        self._started = False

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Start an episode: this planner keeps no state and draws nothing from ``rng``."""
        self._started = True

    def act(self, state: PlannerState) -> np.ndarray:
        """Displacements (M, 3) in metres, each at most one step and ending in the zone."""
        if not self._started:
            raise PlannerNotReset("act() before reset()")
        maps = np.asarray(state.map_positions_m, dtype=float)
        ues = np.asarray(state.ue_positions_m, dtype=float)[np.asarray(state.ue_mask, bool)]
        moves = np.zeros_like(maps)
        if len(ues) == 0:
            return moves  # nobody to serve: hover
        # each UE to its nearest MAP (horizontal distance)
        nearest = np.argmin(np.linalg.norm(ues[:, None, :2] - maps[None, :, :2], axis=2), axis=1)
        cfg = state.config
        for i in range(len(maps)):
            mine = ues[nearest == i]
            if len(mine) == 0:
                continue
            toward = np.append(mine[:, :2].mean(axis=0) - maps[i, :2], 0.0)
            length = float(np.linalg.norm(toward))
            step = min(length, self.share * cfg.step_m)  # C5: no longer than one step
            if length > 0:
                moves[i] = toward / length * step
        # C4: clip the end point to the zone; clipping only shortens a move, so C5 still holds
        low, high = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
        return np.clip(maps + moves, low, high) - maps


def make_planner(share: float = 1.0) -> NearestCentroidPlanner:
    """Every MAP towards the centroid of its nearest UEs, one step per slot.

    share: the part of a full step (step_m) a MAP flies per slot, in (0, 1]
    """
    return NearestCentroidPlanner(share=share)


def main() -> None:
    parser = argparse.ArgumentParser(description="one seeded episode of the example planner")
    parser.add_argument("--steps", type=int, default=50, help="slots (50)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    args = parser.parse_args()
    run = rollout(make_planner(), ScenarioConfig(), seed=args.seed, steps=args.steps)
    print(
        f"nearest-centroid, {args.steps} slots, seed {args.seed}: mean sum-rate "
        f"{run.mean_sum_rate_bps / 1e6:.1f} Mbps, violations {int(np.sum(run.violations))}"
    )


if __name__ == "__main__":
    main()
