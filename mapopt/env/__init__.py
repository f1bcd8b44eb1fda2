"""The multi-agent environment: a batched core, a PettingZoo adapter and a Gymnasium view.

Importing this package registers :class:`MapoptGymEnv` with gymnasium as
``"mapopt/MultiMAP-v0"`` (``gymnasium.make("mapopt/MultiMAP-v0", config=cfg)``; without
importing it first, ``gymnasium.make("mapopt.env:mapopt/MultiMAP-v0")`` imports it).
"""

import gymnasium

from mapopt.env.core import VectorEnv, gompertz_delta  # noqa: F401 (kept importable)
from mapopt.env.gym import ENV_ID, MapoptGymEnv

# gompertz_delta is importable from here but is a reward kernel, not in __all__ (see
# mapopt.env.core).
__all__ = ["ENV_ID", "MapoptGymEnv", "VectorEnv", "parallel_env"]

# a reload or a second interpreter-level import must neither warn ("overriding environment")
# nor fail; the entry point is a string, so the registry never holds a stale class
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="mapopt.env.gym:MapoptGymEnv")


def parallel_env(config=None, render_mode=None, map_observation=False):
    """PettingZoo ``ParallelEnv`` over one copy of the batched core; ``map_observation``
    adds each agent's ``ue_clearance`` (see :class:`VectorEnv`).

    See :mod:`mapopt.env.pettingzoo`.
    """
    from mapopt.env.pettingzoo import MAPParallelEnv

    return MAPParallelEnv(config, render_mode=render_mode, map_observation=map_observation)
