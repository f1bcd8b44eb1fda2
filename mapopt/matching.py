"""The association's matching kernel, compiled by numba (C1-C3 of Section II).

Kept apart from :mod:`mapopt.network` so that numba is imported, and the kernel
compiled (then cached on disk), only when a slot is first evaluated. A hot-path kernel:
:class:`mapopt.network.NetworkModel` calls it with validated arrays, so it stays out of
``__all__`` (no API of its own).
"""

from __future__ import annotations

import numba
import numpy as np

__all__: list[str] = []


@numba.njit(cache=True)
def _better(u: int, v: int, ap: int, snr: np.ndarray, keys: np.ndarray) -> bool:
    """Whether MAP ``ap`` ranks UE row ``u`` above row ``v``: larger SNR, then larger
    tie keys in order, then the lower row (the lower UE index of one scenario)."""
    if snr[u, ap] != snr[v, ap]:
        return snr[u, ap] > snr[v, ap]
    for q in range(keys.shape[0]):
        if keys[q, u] != keys[q, v]:
            return keys[q, u] > keys[q, v]
    return u < v


@numba.njit(cache=True)
def _lowest(held: np.ndarray, ap: int, capacity: int, snr: np.ndarray, keys: np.ndarray) -> int:
    """Position in ``held[ap]`` (full) of the UE that MAP ``ap`` ranks lowest."""
    lowest = 0
    for i in range(1, capacity):
        if _better(held[ap, lowest], held[ap, i], ap, snr, keys):
            lowest = i
    return lowest


@numba.njit(cache=True)
def deferred_acceptance(
    allowed: np.ndarray,
    pref: np.ndarray,
    snr: np.ndarray,
    keys: np.ndarray,
    n_ues: int,
    capacity: int,
    no_map: int,
    choice: np.ndarray,
) -> None:
    """UE-proposing deferred acceptance, one scenario (``n_ues`` consecutive rows) at a time.

    ``allowed`` (R, M) bool, the MAPs each UE row may propose to; ``pref`` (R, M) the UEs'
    ranking of them (larger first, ties to the lower MAP index); ``snr`` (R, M) and
    ``keys`` (n_keys, R) the MAPs' ranking of UEs (:func:`_better`). Writes each row's
    MAP into ``choice`` (R,), or ``no_map`` where every allowed MAP rejected it. The result, the
    UE-optimal stable matching, does not depend on the order of the proposals.
    """
    n_rows, m = snr.shape
    held = np.empty((m, capacity), dtype=np.int64)
    n_held = np.zeros(m, dtype=np.int64)
    lowest = np.zeros(m, dtype=np.int64)  # position of the lowest held UE of a full MAP
    ranked = np.empty((n_ues, m), dtype=np.int64)  # each UE's allowed MAPs, best first
    n_ranked = np.empty(n_ues, dtype=np.int64)
    next_pick = np.zeros(n_ues, dtype=np.int64)
    free = np.empty(n_ues, dtype=np.int64)  # a stack: each UE is in it at most once
    for first in range(0, n_rows, n_ues):
        n_held[:] = 0
        next_pick[:] = 0
        top = 0
        for j in range(n_ues):
            u = first + j
            count = 0
            for ap in range(m):  # insertion sort; equal preferences keep MAP order
                if not allowed[u, ap]:
                    continue
                i = count
                while i > 0 and pref[u, ranked[j, i - 1]] < pref[u, ap]:
                    ranked[j, i] = ranked[j, i - 1]
                    i -= 1
                ranked[j, i] = ap
                count += 1
            n_ranked[j] = count
            free[top] = u
            top += 1
        while top > 0:
            top -= 1
            u = free[top]
            j = u - first
            if next_pick[j] == n_ranked[j]:
                choice[u] = no_map
                continue
            best = ranked[j, next_pick[j]]
            next_pick[j] += 1
            choice[u] = best
            count = n_held[best]
            if count < capacity:
                held[best, count] = u
                n_held[best] = count + 1
                if count + 1 == capacity:
                    lowest[best] = _lowest(held, best, capacity, snr, keys)
                continue
            loser = held[best, lowest[best]]
            if _better(u, loser, best, snr, keys):
                held[best, lowest[best]] = u
                lowest[best] = _lowest(held, best, capacity, snr, keys)
            else:
                loser = u
            free[top] = loser  # proposes to its next MAP
            top += 1
