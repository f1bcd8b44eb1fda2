"""MAP kinematics and the constraints C4 (operating zone) and C5 (step bound).

:func:`apply_moves` is the one place where C4 and C5 are enforced; every
planner and the environment go through it. Positions are (B, M, 3) arrays in
metres, x and y in [0, W], z in [min_altitude_m, max_altitude_m].

:func:`as_displacements` and :func:`check_move_indices` (the move rule) validate what a
planner or a user hands in. The per-step helpers (:func:`apply_moves`,
:func:`action_displacements`, :func:`feasible_actions`, :func:`in_zone`,
:func:`zone_bounds`, :func:`lattice_axes`, :func:`random_deployment`) are hot-path kernels:
:class:`mapopt.env.VectorEnv` and the planners call them every slot with arrays that
:func:`as_displacements` and :class:`~mapopt.config.ScenarioConfig` already validated, so
they do not check again; they stay public but out of ``__all__``, and
``tests/test_kernels.py`` checks that they map finite in-zone inputs to finite outputs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mapopt.config import MAX_COUNT, ScenarioConfig
from mapopt.validation import MAX_COORDINATE_M, Integer, Real, Vector, validate

__all__ = [
    "ACTIONS_RULE",
    "ACTION_NAMES",
    "HOVER",
    "N_ACTIONS",
    "as_displacements",
    "check_move_indices",
    "unit_moves",
]

#: The paper's action set A, in its order (Section III). Axis conventions:
#: forward/backward = +x/-x, up/down = +z/-z, left/right = +y/-y.
ACTION_NAMES: tuple[str, ...] = ("forward", "backward", "up", "down", "left", "right", "hover")
N_ACTIONS = len(ACTION_NAMES)
HOVER = ACTION_NAMES.index("hover")
_UNIT_MOVES = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1], [0, 1, 0], [0, -1, 0], [0, 0, 0]], dtype=float
)
# Relative slack on C5: a displacement of exactly step_m must pass despite rounding.
_STEP_TOLERANCE = 1e-9


def unit_moves() -> np.ndarray:
    """(7, 3) unit displacement of each discrete action."""
    return _UNIT_MOVES.copy()


def action_displacements(actions: np.ndarray, step_m: float) -> np.ndarray:
    """(..., 3) displacement in metres of integer actions (...,)."""
    return _UNIT_MOVES[actions] * step_m


ACTIONS_RULE = (
    f"integer move indices in 0..{N_ACTIONS - 1} or finite displacements (M, 3) in metres"
)
"""What an action is, as every entry point's error message states it."""


def _bad_actions(value: np.ndarray) -> ValueError:
    return ValueError(f"actions must be {ACTIONS_RULE}; got {value.dtype} {value.item()!r}")


def check_move_indices(actions: np.ndarray) -> np.ndarray:
    """``actions`` (any shape) as int64 move indices, or the move rule's ``ValueError``.

    Only integer dtypes are move indices: a float, even an integral 2.0, and a
    bool are refused rather than truncated or cast, so a planner that computes
    a move as a float fails loudly instead of moving "forward" by accident.

    >>> check_move_indices(np.array([0, 6])).tolist()
    [0, 6]
    >>> check_move_indices(np.array([0.7]))
    Traceback (most recent call last):
    ...
    ValueError: actions must be integer move indices in 0..6 ...; got float64 0.7
    """
    try:
        arr = np.asarray(actions)
    except (TypeError, ValueError):  # ragged nested lists: no array at all
        raise ValueError(
            f"actions must be {ACTIONS_RULE}; got a ragged {type(actions).__name__} "
            "(rows of different lengths)"
        ) from None
    if arr.dtype.kind not in "iu":
        flat = arr.ravel()
        if arr.dtype.kind == "f":  # name a fractional or non-finite entry when there is one
            odd = np.flatnonzero(~np.isfinite(flat) | (flat != np.round(flat)))
            flat = flat[odd] if odd.size else flat
        raise _bad_actions(flat[:1].reshape(()))
    if arr.size and (arr.min() < 0 or arr.max() >= N_ACTIONS):
        raise _bad_actions(arr[(arr < 0) | (arr >= N_ACTIONS)][:1].reshape(()))
    return arr.astype(np.int64, copy=False)


def as_displacements(
    actions: Any, n_maps: int, step_m: float, batch_shape: tuple[int, ...] = ()
) -> np.ndarray:
    """(*batch_shape, M, 3) displacements in metres of ``actions``: the one move rule.

    ``actions`` are move indices (*batch_shape, M) of an integer dtype in
    ``range(7)`` (see :func:`check_move_indices`), or finite displacements
    (*batch_shape, M, 3) in metres of any real dtype. Anything else raises
    ``ValueError``; the message is the same whichever entry point (the
    environment, the PettingZoo adapter, :func:`mapopt.planning.rollout`)
    received the action, except that a wrong shape names the shape expected
    there.
    """
    n_maps = validate("n_maps", n_maps, Integer(1, MAX_COUNT))
    step_m = validate("step_m", step_m, Real(0, MAX_COORDINATE_M, closed="right"))
    batch_shape = validate("batch_shape", batch_shape, Vector(None, Integer(0, MAX_COUNT)))
    lead = (*batch_shape, n_maps)
    try:
        arr = np.asarray(actions)
    except (TypeError, ValueError):  # ragged nested lists: no array at all
        raise ValueError(
            f"actions must be {ACTIONS_RULE}: of shape {lead} or {(*lead, 3)}; got a ragged "
            f"{type(actions).__name__} (rows of different lengths)"
        ) from None
    if arr.shape == lead:
        return action_displacements(check_move_indices(arr), step_m)
    if arr.shape == (*lead, 3) and arr.dtype.kind in "iuf":
        disp = arr.astype(float)
        if not np.all(np.isfinite(disp)):
            raise _bad_actions(disp[~np.isfinite(disp)][:1].reshape(()))
        return disp
    if arr.shape == (*lead, 3) and arr.size:
        raise _bad_actions(arr.ravel()[:1].reshape(()))
    raise ValueError(
        f"actions must be {ACTIONS_RULE}: of shape {lead} or {(*lead, 3)}; got shape {arr.shape}"
    )


def zone_bounds(config: ScenarioConfig) -> tuple[np.ndarray, np.ndarray]:
    """(3,) lower and upper corners of the operating zone L."""
    return np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)


def apply_moves(
    positions_m: np.ndarray, displacements_m: np.ndarray, config: ScenarioConfig
) -> tuple[np.ndarray, np.ndarray]:
    """New positions after C5 (step bound) and C4 (zone) are enforced.

    A displacement longer than ``step_m`` is scaled back onto the step sphere
    (C5), then the result is clipped to the zone box (C4); clipping can only
    shorten the move, so both hold afterwards. Returns ``(new_positions,
    modified)`` where ``modified`` (B, M) flags moves that were changed.
    """
    step = config.step_m
    # norm of the displacement scaled by its largest component: no overflow
    # for huge (finite) inputs, which must still come out as one full step
    peak = np.max(np.abs(displacements_m), axis=-1, keepdims=True)
    safe_peak = np.where(peak > 0, peak, 1.0)
    unit_norm = np.linalg.norm(displacements_m / safe_peak, axis=-1, keepdims=True)
    with np.errstate(over="ignore"):  # inf for components near the float max: still too long
        too_long = peak * unit_norm > step * (1.0 + _STEP_TOLERANCE)
    direction = displacements_m / safe_peak / np.where(unit_norm > 0, unit_norm, 1.0)
    target = positions_m + np.where(too_long, direction * step, displacements_m)
    lo, hi = zone_bounds(config)
    clipped = np.clip(target, lo, hi)
    modified = too_long[..., 0] | np.any(clipped != target, axis=-1)
    return clipped, modified


def feasible_actions(positions_m: np.ndarray, config: ScenarioConfig) -> np.ndarray:
    """(..., 7) bool: which discrete moves keep each MAP inside the zone (C4).

    ``positions_m`` (..., 3). Hover is always feasible for a MAP in the zone.
    """
    lo, hi = zone_bounds(config)
    target = positions_m[..., None, :] + _UNIT_MOVES * config.step_m
    tol = 1e-9 * max(1.0, float(np.max(np.abs(hi))))
    return np.all((target >= lo - tol) & (target <= hi + tol), axis=-1)


def in_zone(positions_m: np.ndarray, config: ScenarioConfig, atol: float = 1e-9) -> np.ndarray:
    """(...,) bool: position inside the operating zone (C4)."""
    lo, hi = zone_bounds(config)
    return np.all((positions_m >= lo - atol) & (positions_m <= hi + atol), axis=-1)


def lattice_axes(config: ScenarioConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coordinates of the step-``step_m`` lattice inside the zone, per axis."""
    lo, hi = zone_bounds(config)
    axes = []
    for a in range(3):
        count = int(np.floor((hi[a] - lo[a]) / config.step_m + 1e-9)) + 1
        axes.append(lo[a] + config.step_m * np.arange(count))
    return axes[0], axes[1], axes[2]


def random_deployment(
    rng: np.random.Generator, batch: int, n_maps: int, config: ScenarioConfig
) -> np.ndarray:
    """(B, M, 3) MAP positions drawn uniformly on the zone's lattice (Algorithm 1)."""
    xs, ys, zs = lattice_axes(config)
    ix = rng.integers(0, xs.size, (batch, n_maps))
    iy = rng.integers(0, ys.size, (batch, n_maps))
    iz = rng.integers(0, zs.size, (batch, n_maps))
    return np.stack([xs[ix], ys[iy], zs[iz]], axis=-1)
