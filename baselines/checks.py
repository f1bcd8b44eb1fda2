"""The checks every planner of :mod:`baselines` applies to ``reset`` and ``act``, and the bounds
on its size parameters.

One rule for all of them, so a bad call fails alike whichever planner received it:

* ``state`` must be a :class:`~mapopt.planning.PlannerState` (``TypeError`` naming
  ``state``) whose fields pass :func:`mapopt.planning.check_planner_state`;
* ``rng`` must be a :class:`numpy.random.Generator` (``TypeError`` naming ``rng``);
* every MAP of the state lies in the operating zone (C4, within rounding): a planner's
  moves must meet C4 and C5 on their own, which no move can for a MAP more than a step
  outside, and the environment never produces such a state (its moves end in the zone);
* ``act`` before ``reset`` is a :class:`~mapopt.planning.PlannerNotReset` (a ``ValueError``
  and a ``RuntimeError``: "act before reset: call reset(initial_state, rng) first");
* ``act`` on a state of another scenario than the one ``reset`` was given (another M,
  another config, for the receding horizon another K) is a ``ValueError`` naming it:
  the plan, the lattice and the NLP were made for that scenario.

It also holds the bounds on the planners' size parameters (``MAX_*``, listed in
docs/model.md, section 2.2). Every name here is public: the planners of :mod:`baselines`
import them from this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

import numpy as np

from mapopt.config import ScenarioConfig
from mapopt.planning import PlannerNotReset, PlannerState, check_planner_state
from mapopt.validation import InstanceOf, Integer, invalid, validate_fields

__all__ = [
    "MAX_KMEANS_INIT",
    "MAX_NLP_TERMS",
    "SECONDS_PER_NLP_TERM",
    "MAX_SCORE_ELEMENTS",
    "MAX_RANDOM_STARTS",
    "MAX_SEED",
    "Episode",
    "check_act",
    "check_reset",
]

#: Largest count of random starts (``solve_snapshot``, ``RecedingHorizonSettings``): each is
#: one to three IPOPT solves of up to seconds of CPU each (their ``max_cpu_time``), so 1000
#: starts may already take hours; 10**9 ran forever.
MAX_RANDOM_STARTS = 1000
#: Largest KMeans restart count (``CentralizedSettings.n_init``): each restart is a full
#: KMeans run (about a millisecond at K = 25); 1000 of them per re-clustering is already
#: a second per slot.
MAX_KMEANS_INIT = 1000
#: Largest NLP the receding horizon and the snapshot solver build: (steps x) M x UE columns
#: link terms of the surrogate, at about 45 us of CasADi build each (measured at H = 40), so
#: 10**6 terms is most of a minute before the first solve (375 at the paper scale, 1920 with
#: the receding horizon's SCALE_OPTIONS at M = 20).
MAX_NLP_TERMS = 10**6
#: CasADi build time of one surrogate term (measured at H = 40), for the estimate in messages.
SECONDS_PER_NLP_TERM = 45e-6


def check_nlp_terms(sizes: dict[str, int], name: str | None = None, hint: str = "") -> None:
    """Refuse an NLP whose surrogate terms, the product of ``sizes`` (factor name -> count),
    exceed :data:`MAX_NLP_TERMS`: a ``ValueError`` naming ``name`` (default: the largest
    factor, the one that made it so), every factor and the build-time estimate.

    >>> check_nlp_terms({"n_maps": 3, "n_ues": 25})
    >>> check_nlp_terms({"n_maps": 10**4, "n_ues": 10**3})
    Traceback (most recent call last):
    ...
    ValueError: n_maps=10000 is invalid: must be small enough that n_maps x n_ues = ...
    """
    terms = math.prod(sizes.values())
    if terms <= MAX_NLP_TERMS:
        return
    name = max(sizes, key=sizes.__getitem__) if name is None else name
    factors, values = " x ".join(sizes), " x ".join(str(v) for v in sizes.values())
    raise invalid(
        name,
        sizes[name],
        f"small enough that {factors} = {values} = {terms:.3g} surrogate terms fit "
        f"MAX_NLP_TERMS={MAX_NLP_TERMS:g} (about {terms * SECONDS_PER_NLP_TERM:.3g} s to "
        f"build){hint}",
    )


#: Largest exact evaluation done at once: placements x K x M link values (8 bytes each, with
#: several temporaries of that size), so 10**8 is about 1 GB a copy.
MAX_SCORE_ELEMENTS = 10**8
#: Largest seed scikit-learn's KMeans takes (its ``random_state`` is a 32-bit seed).
MAX_SEED = 2**32 - 1
#: Relative slack (of the zone's largest coordinate) within which a MAP counts as inside it,
#: as :func:`mapopt.kinematics.feasible_actions` allows.
_ZONE_TOLERANCE = 1e-9


def _check_state(state: Any, name: str = "state") -> PlannerState:
    """``state`` itself if it is a valid :class:`PlannerState` with every MAP in the zone."""
    check_planner_state(state, name=name)
    cfg = state.config
    maps = np.asarray(state.map_positions_m, dtype=float)
    lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
    tol = _ZONE_TOLERANCE * max(1.0, float(np.max(np.abs(hi))))
    out = np.flatnonzero(np.any((maps < lo - tol) | (maps > hi + tol), axis=1))
    if out.size:
        i = int(out[0])
        raise invalid(
            f"map_positions_m[{i}]",
            tuple(maps[i].tolist()),
            f"inside the operating zone {tuple(lo.tolist())} .. {tuple(hi.tolist())} (C4): "
            "a planner's moves keep every MAP there, and none can meet C4 and C5 from farther out",
        )
    return state


def _check_rng(rng: Any) -> np.random.Generator:
    """``rng`` itself if it is a numpy Generator (the planner's only source of randomness)."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"rng={rng!r} is invalid: must be a numpy.random.Generator "
            "(numpy.random.default_rng(seed))"
        )
    return rng


@dataclass(frozen=True)
class Episode:
    """What ``reset`` fixed for the episode: the scenario every later ``act`` must match."""

    n_maps: int
    """M, the MAPs of the state ``reset`` was given."""
    n_ue_slots: int
    """K, its UE slots (active or not)."""
    config: ScenarioConfig
    """Its scenario."""

    def __post_init__(self) -> None:
        # the table of a Validated class, without its default-constructible contract
        validate_fields(self, _EPISODE_FIELDS)


_EPISODE_FIELDS = {
    "n_maps": Integer(1),
    "n_ue_slots": Integer(0),
    "config": InstanceOf(ScenarioConfig),
}


def _first_difference(a: Any, b: Any, prefix: str = "") -> tuple[str, Any, Any]:
    """The dotted path of the first field in which dataclasses ``a`` and ``b`` differ, and
    the two values there ("" and the objects themselves when they are not alike dataclasses)."""
    if not (is_dataclass(a) and is_dataclass(b)) or type(a) is not type(b):
        return prefix.rstrip("."), a, b
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if x != y:
            return _first_difference(x, y, f"{prefix}{f.name}.")
    return prefix.rstrip("."), a, b


def check_reset(initial_state: Any, rng: Any) -> Episode:
    """Check ``reset``'s arguments; the :class:`Episode` that ``act`` will hold states to."""
    state = _check_state(initial_state, "initial_state")
    _check_rng(rng)
    return Episode(
        np.shape(state.map_positions_m)[0], np.shape(state.ue_positions_m)[0], state.config
    )


def check_act(state: Any, episode: Episode | None, *, same_ue_slots: bool = False) -> PlannerState:
    """Check ``act``'s ``state`` against the ``episode`` of the last ``reset`` (None: none yet).

    ``same_ue_slots`` also holds the count of UE slots K to the one at reset (the receding
    horizon's NLP is built for it).
    """
    if not isinstance(state, PlannerState):
        raise TypeError(f"state={state!r} is invalid: must be a PlannerState")
    if episode is None:
        raise PlannerNotReset("act before reset: call reset(initial_state, rng) first")
    if not isinstance(episode, Episode):
        raise TypeError(f"episode={episode!r} is invalid: must be an Episode (check_reset's)")
    _check_state(state)
    m = np.shape(state.map_positions_m)[0]
    if m != episode.n_maps:
        raise invalid(
            "map_positions_m.shape",
            np.shape(state.map_positions_m),
            f"({episode.n_maps}, 3): the planner was reset with M={episode.n_maps} MAPs, this "
            f"state has M={m} (call reset() with it to plan for {m})",
        )
    k = np.shape(state.ue_positions_m)[0]
    if same_ue_slots and k != episode.n_ue_slots:
        raise invalid(
            "ue_positions_m.shape",
            np.shape(state.ue_positions_m),
            f"({episode.n_ue_slots}, 3): the planner was reset with K={episode.n_ue_slots} UE "
            f"slots, this state has K={k} (call reset() with it to plan for {k})",
        )
    if state.config is not episode.config and state.config != episode.config:
        path, now, then = _first_difference(state.config, episode.config)
        raise invalid(
            f"config.{path}" if path else "config",
            now,
            f"{then!r}, as in the config the planner was reset with (call reset() to plan for "
            "another scenario)",
        )
    return state
