"""The multi-agent environment: a batched core and a PettingZoo adapter."""

from mapopt.env.core import VectorEnv, gompertz_delta  # noqa: F401 (kept importable)

# gompertz_delta is importable from here but is a reward kernel, not in __all__ (see
# mapopt.env.core).
__all__ = ["VectorEnv", "parallel_env"]


def parallel_env(config=None, render_mode=None):
    """PettingZoo ``ParallelEnv`` over one copy of the batched core.

    See :mod:`mapopt.env.pettingzoo`.
    """
    from mapopt.env.pettingzoo import MAPParallelEnv

    return MAPParallelEnv(config, render_mode=render_mode)
