"""The compiled line-of-sight kernel of :mod:`mapopt.city` (numba).

Kept apart, as :mod:`mapopt.matching`, so that numba is imported, and the kernel compiled
(then cached on disk), only when :func:`mapopt.city.los_mask` first runs. The algorithm is
the numpy kernel's (``mapopt.city._blocked``): per segment, the part below the tallest roof
and over the area; a walk through the grid cells its ground track crosses (Amanatides and
Woo's traversal), skipping cells whose tallest roof the rising segment is already above;
and the Cyrus-Beck test against each listed convex piece. Compiled, a segment stops at the
first piece that blocks it, which numpy's whole-batch arrays cannot do.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__: list[str] = []


@numba.njit(cache=True, error_model="numpy")
def _meets(p, x0, y0, z0, dx, dy, dz, nx, ny, offset, internal, height) -> bool:
    """Whether ``p0 + t d``, t in [0, 1], meets the open prism of piece ``p``."""
    t_lo = 0.0
    t_hi = 1.0
    if dz > 0:
        t_hi = min(t_hi, (height[p] - z0) / dz)
    elif z0 >= height[p]:
        return False
    for k in range(nx.shape[1]):
        num = offset[p, k] - (nx[p, k] * x0 + ny[p, k] * y0)
        den = nx[p, k] * dx + ny[p, k] * dy
        if den > 0:
            t_hi = min(t_hi, num / den)
        elif den < 0:
            t_lo = max(t_lo, num / den)
        elif not (num > 0 or (internal[p, k] and num >= 0)):
            return False
        if t_lo >= t_hi:
            return False
    return t_lo < t_hi


@numba.njit(cache=True, error_model="numpy")
def los_clear(
    a: np.ndarray,
    b: np.ndarray,
    area: float,
    cell: float,
    n: int,
    cell_start: np.ndarray,
    cell_pieces: np.ndarray,
    cell_max: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    offset: np.ndarray,
    internal: np.ndarray,
    height: np.ndarray,
) -> np.ndarray:
    """``clear[i]``: segment ``a[i] -> b[i]`` meets no piece's open prism."""
    top = 0.0
    for c in range(cell_max.size):
        top = max(top, cell_max[c])
    clear = np.ones(a.shape[0], np.bool_)
    for s in range(a.shape[0]):
        if a[s, 2] <= b[s, 2]:  # upward: z rises with t
            x0, y0, z0 = a[s, 0], a[s, 1], a[s, 2]
            dx, dy, dz = b[s, 0] - x0, b[s, 1] - y0, b[s, 2] - z0
        else:
            x0, y0, z0 = b[s, 0], b[s, 1], b[s, 2]
            dx, dy, dz = a[s, 0] - x0, a[s, 1] - y0, a[s, 2] - z0
        lo = 0.0
        hi = 1.0
        if dz > 0:
            hi = min(hi, (top - z0) / dz)
        elif z0 >= top:
            continue
        if dx != 0:
            t1, t2 = -x0 / dx, (area - x0) / dx
            lo = max(lo, min(t1, t2))
            hi = min(hi, max(t1, t2))
        elif x0 < 0 or x0 > area:
            continue
        if dy != 0:
            t1, t2 = -y0 / dy, (area - y0) / dy
            lo = max(lo, min(t1, t2))
            hi = min(hi, max(t1, t2))
        elif y0 < 0 or y0 > area:
            continue
        if lo > hi:
            continue
        ix = min(max(int(math.floor((x0 + lo * dx) / cell)), 0), n - 1)
        iy = min(max(int(math.floor((y0 + lo * dy) / cell)), 0), n - 1)
        step_x = 1 if dx > 0 else -1
        step_y = 1 if dy > 0 else -1
        t = lo
        blocked = False
        while True:
            c = ix * n + iy
            if z0 + t * dz < cell_max[c]:
                for q in range(cell_start[c], cell_start[c + 1]):
                    if _meets(
                        cell_pieces[q], x0, y0, z0, dx, dy, dz, nx, ny, offset, internal, height
                    ):
                        blocked = True
                        break
            if blocked:
                break
            # the next grid line crossed, computed afresh (no accumulated rounding)
            tx = ((ix + (step_x > 0)) * cell - x0) / dx if dx != 0 else math.inf
            ty = ((iy + (step_y > 0)) * cell - y0) / dy if dy != 0 else math.inf
            if tx <= ty:
                t = tx
                ix += step_x
            else:
                t = ty
                iy += step_y
            if t > hi or ix < 0 or ix >= n or iy < 0 or iy >= n:
                break
        clear[s] = not blocked
    return clear
