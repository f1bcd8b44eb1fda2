"""CasADi as an array namespace: pass this module as ``xp`` to the laws of :mod:`mapopt.channel`
and :func:`mapopt.energy.slot_power_w`.

The laws are written once over the numpy names they use; this module maps each
name to its CasADi counterpart, so the same definition builds an SX expression
for IPOPT (``mapopt`` itself never imports CasADi). Operations are element-wise
on SX matrices, with Python numbers broadcast as in numpy.

>>> import casadi as ca
>>> from mapopt import channel
>>> from baselines import casadi_ops
>>> d = ca.SX.sym("d")
>>> f = ca.Function("fspl", [d], [channel.free_space_path_loss_db(d, 28e9, xp=casadi_ops)])
>>> round(float(f(100.0)), 2) == round(float(channel.free_space_path_loss_db(100.0, 28e9)), 2)
True
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca

exp = ca.exp
log10 = ca.log10
sqrt = ca.sqrt
arctan2 = ca.atan2
minimum = ca.fmin
maximum = ca.fmax


def asarray(x: Any, dtype: Any = None) -> Any:
    """``x`` itself: SX expressions and Python numbers need no conversion."""
    return x


def degrees(x: Any) -> Any:
    """Radians to degrees, the product ``numpy.degrees`` computes."""
    return x * (180.0 / math.pi)


def zeros_like(x: Any) -> Any:
    """Zeros of the shape of ``x`` (0.0 for a Python number), as ``numpy.zeros_like``."""
    # of x's own type: an SX zero inside an MX expression (Opti's) would not mix
    return type(x).zeros(x.shape) if isinstance(x, (ca.SX, ca.MX, ca.DM)) else 0.0


def where(condition: Any, x: Any, y: Any) -> Any:
    """Element-wise ``x`` where ``condition`` holds, else ``y`` (both branches are built)."""
    return ca.if_else(condition, x, y)


__all__ = [
    "arctan2",
    "asarray",
    "degrees",
    "exp",
    "log10",
    "maximum",
    "minimum",
    "sqrt",
    "where",
    "zeros_like",
]
