"""The CPU-cost model behind the estimates that ``mapopt compare`` and ``mapopt reproduce``
print before a large run (the only readers of it).

Kept apart from both so that the harness does not import the reproduction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from evaluation.policies import LEARNED, parse_policy
from mapopt.units import MS_PER_S
from mapopt.validation import Constraint, Integer, Real, Validated, invalid, validate

MAX_COST_S = 1e6
"""Largest time coefficient of :class:`CostModel` (s or ms per unit, about 11 days): far
above any fit, and small enough that an estimate at any accepted size stays finite."""
MAX_COST_EXPONENT = 4.0
"""Largest exponent of :class:`CostModel`'s power laws (the fits are 0.5 to 1.5)."""
MAX_COST_SIZE = 10**6
"""Largest reference size (MAPs, UEs, horizon, starts, tau_c) of :class:`CostModel`."""

_TIME = Real(0, MAX_COST_S)
_SIZE = Integer(1, MAX_COST_SIZE)


@dataclass(frozen=True)
class CostModel(Validated):
    """CPU seconds of the runs of a reproduction: what the estimate printed first is made of.

    A hand fit to single runs measured one at a time, single-threaded, with
    ``time.process_time`` on the development machine (2 cores): the environment step with
    the harness's bookkeeping, then each planner's own decisions. The form of the fit and how
    its predictions compare with measured runs are in ``docs/performance.md`` ("The estimate
    of mapopt reproduce"). On another machine the seconds scale with the speed of one core;
    nothing but the estimate reads this model.
    """

    run_setup_s: float = 0.05
    """Per run: the environment's reset and writing the run's files."""
    env_ms_per_slot: float = 0.5
    """The environment step and the harness's bookkeeping, per slot..."""
    env_ms_per_link_slot: float = 0.007
    """... and per MAP-UE pair and slot."""
    centralized_first_flight_s_per_map: float = 0.6
    """tau_c = 1, per MAP: the flight to the first targets, re-planned every slot (its Dijkstra
    searches are long while a MAP is far from its target)."""
    centralized_ms_per_map_slot: float = 1.7
    """tau_c = 1, per MAP and slot once near the targets: KMeans and short searches..."""
    centralized_slowdown_per_mps: float = 0.15
    """... more by this fraction per m/s of UE speed above :attr:`reference_speed_mps`."""
    reference_speed_mps: float = 0.8
    centralized_far_replan_s_per_map: float = 0.11
    """tau_c > 1, per MAP: one re-plan towards far targets (the first; every one for static UEs
    and for tau_c >= :attr:`centralized_far_tau_c`, whose targets moved far)."""
    centralized_far_tau_c: int = 100
    centralized_replan_s_per_map_at_10: float = 0.0033
    """tau_c > 1, moving UEs, per MAP: a later re-plan at tau_c = 10 (targets moved little),
    times (tau_c / 10) ** :attr:`centralized_replan_exponent`, at most a far re-plan."""
    centralized_replan_exponent: float = 0.8
    rh_first_slot_s: float = 1.5
    """Receding horizon: the NLP build and the first slot (M = 3, K = 25, H = 5) with
    :attr:`rh_reference_random_starts` random starts beside the fixed ones; it is taken as
    proportional to the number of starts (each random one adds a third at the reference)."""
    rh_ms_per_slot_moving: float = 34.0
    """Receding horizon: a warm-started slot, moving UEs (M = 3, K = 25, H = 5)..."""
    rh_ms_per_slot_static: float = 15.0
    """... and static UEs; both scale with (M / 3) ** 1.5 (C / 25) ** 0.5 H / 5, C the NLP's
    UE columns: K, or ``max_ue_groups`` where K exceeds it."""
    rh_reference_maps: int = 3
    rh_reference_ues: int = 25
    rh_reference_horizon: int = 5
    rh_reference_random_starts: int = 1
    """The measured size and first-slot random starts."""
    rh_fixed_starts: int = 2
    """First-slot starts the planner always makes: hovering and straight to the KMeans
    targets."""
    rh_maps_exponent: float = 1.5
    rh_ues_exponent: float = 0.5
    learned_load_s: float = 0.2
    """DA-PPO / SA-PPO: loading the checkpoint."""
    learned_ms_per_map_slot: float = 0.3
    learned_ms_offset: float = 0.2
    learned_min_ms_per_slot: float = 0.3
    """DA-PPO / SA-PPO per slot: ``max(min, per_map * M - offset)`` ms."""
    reproduce_start_s: float = 8.0
    """Wall seconds of a reproduction outside its runs: imports and figure 3..."""
    sweep_s: float = 2.0
    """... and per sweep: starting workers, the summary and the figures."""

    _parameter_constraints: ClassVar[dict[str, Constraint]] = {
        "run_setup_s": _TIME,
        "env_ms_per_slot": _TIME,
        "env_ms_per_link_slot": _TIME,
        "centralized_first_flight_s_per_map": _TIME,
        "centralized_ms_per_map_slot": _TIME,
        "centralized_slowdown_per_mps": Real(0, MAX_COST_S),
        "reference_speed_mps": Real(0, MAX_COST_S),
        "centralized_far_replan_s_per_map": _TIME,
        "centralized_far_tau_c": _SIZE,
        "centralized_replan_s_per_map_at_10": _TIME,
        "centralized_replan_exponent": Real(0, MAX_COST_EXPONENT),
        "rh_first_slot_s": _TIME,
        "rh_ms_per_slot_moving": _TIME,
        "rh_ms_per_slot_static": _TIME,
        "rh_reference_maps": _SIZE,
        "rh_reference_ues": _SIZE,
        "rh_reference_horizon": _SIZE,
        "rh_reference_random_starts": Integer(0, MAX_COST_SIZE),
        "rh_fixed_starts": Integer(0, MAX_COST_SIZE),
        "rh_maps_exponent": Real(0, MAX_COST_EXPONENT),
        "rh_ues_exponent": Real(0, MAX_COST_EXPONENT),
        "learned_load_s": _TIME,
        "learned_ms_per_map_slot": _TIME,
        "learned_ms_offset": _TIME,
        "learned_min_ms_per_slot": _TIME,
        "reproduce_start_s": _TIME,
        "sweep_s": _TIME,
    }

    def _check(self) -> None:
        if self.rh_fixed_starts + self.rh_reference_random_starts < 1:
            raise invalid(
                "rh_fixed_starts",
                self.rh_fixed_starts,
                "at least 1 together with rh_reference_random_starts (the first slot's starts)",
            )

    def run_cpu_s(
        self,
        policy: str,
        maps: int,
        ues: int,
        steps: int,
        speed_mps: float = 0.8,
        static: bool = False,
    ) -> float:
        """Estimated CPU seconds of one run of ``policy``."""
        spec = parse_policy(policy)
        per_slot_ms = self.env_ms_per_slot + self.env_ms_per_link_slot * maps * ues
        seconds = self.run_setup_s + steps * per_slot_ms / MS_PER_S
        if spec.name == "centralized":
            tau_c = int(spec.options.get("tau_c", 1))  # the planner's default: 1
            if tau_c <= 1:
                above = max(0.0, speed_mps - self.reference_speed_mps)
                pace = 1.0 + (0.0 if static else self.centralized_slowdown_per_mps * above)
                steady_s = steps * self.centralized_ms_per_map_slot * pace / MS_PER_S
                seconds += maps * (self.centralized_first_flight_s_per_map + steady_s)
            else:
                replans = math.ceil(steps / tau_c)
                far = self.centralized_far_replan_s_per_map
                if tau_c >= self.centralized_far_tau_c or static:
                    later = far
                else:
                    growth = (tau_c / 10) ** self.centralized_replan_exponent
                    later = min(far, self.centralized_replan_s_per_map_at_10 * growth)
                seconds += maps * (far + (replans - 1) * later)
        elif spec.name == "receding-horizon":
            from baselines.receding_horizon import RecedingHorizonSettings as defaults

            opts = spec.options
            horizon = int(opts.get("horizon", defaults.horizon))
            every = max(1, int(opts.get("replan_every", defaults.replan_every)))
            groups = opts.get("max_ue_groups", defaults.max_ue_groups)
            columns = ues if groups is None else min(ues, int(groups))
            starts = int(opts.get("n_random_starts", defaults.n_random_starts))
            scale = (
                (maps / self.rh_reference_maps) ** self.rh_maps_exponent
                * (columns / self.rh_reference_ues) ** self.rh_ues_exponent
                * horizon
                / self.rh_reference_horizon
            )
            fixed = self.rh_fixed_starts
            first_s = self.rh_first_slot_s * scale * (fixed + starts)
            first_s /= fixed + self.rh_reference_random_starts
            slot_ms = self.rh_ms_per_slot_static if static else self.rh_ms_per_slot_moving
            seconds += first_s + steps * (slot_ms * scale / every) / MS_PER_S
        elif spec.name in LEARNED:
            slot_ms = max(
                self.learned_min_ms_per_slot,
                self.learned_ms_per_map_slot * maps - self.learned_ms_offset,
            )
            seconds += self.learned_load_s + steps * slot_ms / MS_PER_S
        return seconds


COST_MODEL = CostModel()


def format_duration(seconds: float) -> str:
    """A duration for people: seconds below 90 s, minutes below 90 min, else hours.

    >>> format_duration(42), format_duration(600), format_duration(7200)
    ('42 s', '10 min', '2.0 h')
    """
    seconds = validate("seconds", seconds, Real(0, None, allow_inf=True))
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


__all__ = [
    "COST_MODEL",
    "CostModel",
    "MAX_COST_EXPONENT",
    "MAX_COST_S",
    "MAX_COST_SIZE",
    "format_duration",
]
