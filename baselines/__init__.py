"""Model-based planners: the references the learned agents are judged against.

Every planner implements :class:`mapopt.planning.Planner` (``reset`` /
``act``) and returns moves that satisfy C4 and C5 on their own.
"""

from baselines.bound import BoundResult, EpisodeBound, bound_episode, bound_snapshot
from baselines.centralized import CentralizedPlanner
from baselines.receding_horizon import ClairvoyantPlanner, RecedingHorizonPlanner
from baselines.simple import HoverPlanner, RandomPlanner
from baselines.snapshot import solve_snapshot

__all__ = [
    "BoundResult",
    "CentralizedPlanner",
    "ClairvoyantPlanner",
    "EpisodeBound",
    "HoverPlanner",
    "RandomPlanner",
]
__all__ += ["RecedingHorizonPlanner", "bound_episode", "bound_snapshot", "solve_snapshot"]
