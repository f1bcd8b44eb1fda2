"""Receding-horizon trajectory optimisation of the MAPs on the smooth surrogate.

Each replanning slot the planner chooses H waypoints per MAP that maximise the
predicted surrogate sum-rate (:mod:`baselines.surrogate`; by default its
expectation under Rayleigh fading) summed over the horizon, subject to

* C4: every waypoint inside the zone box;
* C5: ``||p_{h+1} - p_h||^2 <= step_m^2`` (a smooth quadratic constraint);
* a minimum MAP separation ``||p_i - p_k|| >= separation_m`` (relaxed to
  ``min(separation_m, d_0 + h step_m)`` for a pair that starts closer, so the
  problem stays feasible while they move apart).

UE positions are predicted by constant-velocity extrapolation of the last two
observations, demands by their mean (``traffic.demand_mean_bps``).
:class:`ClairvoyantPlanner` is the offline variant: it reads them from the episode's known
future instead (``foresee``), and scores its candidates on the future's true channel draws
where it carries them (``true_draws``), the reference for what foresight is worth.

The NLP (CasADi Opti, IPOPT) is built once per (config, M, K_max, H); each
slot only its parameters change (``opti.set_value``) and it is warm-started
from the shifted previous plan, primal and dual (``opti.lam_g``). The first
slot of an episode is multi-started (hover, straight to the KMeans targets,
random directions). The first move is made exactly feasible by a projection
onto {zone box, ``||d|| <= step_m``} solved with cvxpy + OSQP (a DPP problem
built once: the ball is handled by iterated tangent half-spaces, a QP), then
shrunk by ``1 - 1e-9`` so :func:`mapopt.kinematics.apply_moves` passes it
unchanged. Candidates (the new plan, the previous plan shifted, the straight
flight to the KMeans targets, hover) are scored on the *exact* model
(:class:`mapopt.network.NetworkModel`, mean channel) over the horizon at the
predicted UE positions, plus a short rollout of a base policy beyond it (the
better of hovering and flying to the KMeans targets), and the best is flown:
the rollout is what frees a plan stuck in a poor local optimum of the
surrogate (its gain is measured in docs/performance.md).
A solver failure or time-out (IPOPT ``max_cpu_time``) never stops a run: the
planner falls back to the previous plan (or hover) and counts the failure.

Real time by default: every decision has a wall-clock budget ``deadline_s`` (None:
:data:`DEADLINE_SHARE` of the slot, 0.8 s of the default 1 s slot), counted from the start
of ``act`` as :func:`mapopt.planning.rollout` times it. What can be done ahead is done in
``reset``, which no decision time counts (it is the mission's set-up, the initial state
known): the IPOPT solver and its derivatives (one trivial solve), the OSQP projection's
compilation, the exact model's first call, and the first slot's multi-start solves from
the initial state, with their random draws in the same order (slot 0 took 3.1 s at the
paper scale, 2.5 s of it in these solves and IPOPT's construction, 0.8 s in the model's
first call; ``act`` then scores them and flies the best). There the cost of a scored
placement is measured too. In ``act``, IPOPT is stopped (an iteration callback) once the
budget less the estimated cost of what must follow (the exact scores of the candidates and
the projection, re-measured every slot) is spent: the iterate it reached, made feasible
step by step, competes as candidate ``iterate``. When not even the scores fit, the planner
flies the step towards the KMeans targets unscored (hover if that breaks the separation).
Each slot where the deadline cut or skipped a solve or left the candidates unscored is
counted in ``deadline_hits`` (``stats["deadline"]`` says what it did); a slot without one
is decided exactly as with no deadline (``deadline_s=inf``), bit for bit, so runs with no
hit do not depend on the machine's speed.

The structure follows the size (``size_rule``): from :data:`SCALE_RULE_MIN_LINKS` MAP-UE
links (M x K UE slots) on, the fields of :data:`SCALE_OPTIONS` the caller did not set take
their values (:meth:`RecedingHorizonPlanner.settings_for`); below it, at the paper scale
(3 x 25 = 75 links) included, the settings are used as given.

At scale (more UE slots than ``max_ue_groups``, 64 by default) the NLP does not
see the UEs one by one: they are clustered each slot into that many
demand-weighted groups (Lloyd iterations on their next predicted positions,
warm-started from the last slot's centroids), each group a column carrying its
size and its members' mean predicted track (``SurrogateModel.casadi_function(
grouped=True)`` scales loads and served rates by the size). The NLP is then
built once whatever K (its solver constructed in ``reset``, as at every size),
while the candidates are still scored
on the exact model over every UE. With ten MAPs or more the L-BFGS Hessian uses
the SR1 update. At the paper scale (K = 25) none of this applies.
:data:`SCALE_OPTIONS` are the settings measured to decide within half a slot
at (M, K) = (20, 1000) on an idle machine (docs/performance.md, "Scale"); the size rule
applies them there, and the defaults stay those of the paper scale.

``energy_weight_bits_per_j`` (0 by default) prices the MAPs' propulsion energy
(:mod:`mapopt.energy`): the NLP then maximises the surrogate's bits minus that many
bits per joule, on the one power law :func:`mapopt.energy.slot_power_w` built in
CasADi (its climb kink smoothed, :data:`CLIMB_SMOOTHING_MPS`), and the candidates'
exact scores are charged the exact energy of their moves, horizon and continuation
alike (docs/model.md, section 19). With weight 0 neither term exists.

>>> from mapopt import ScenarioConfig
>>> from mapopt.planning import rollout
>>> planner = RecedingHorizonPlanner(horizon=2)
>>> run = rollout(planner, ScenarioConfig(), seed=0, steps=3)
>>> int(run.violations.sum()), planner.stats["builds"], len(planner.stats["status"])
(0, 1, 3)
>>> planner.deadline_s, planner.deadline_hits <= 3
(0.8, True)
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import version as _version
from types import MappingProxyType
from typing import Any

import casadi as ca
import cvxpy as cp
import numpy as np

from baselines import casadi_ops
from baselines.checks import (
    MAX_NLP_TERMS,
    MAX_RANDOM_STARTS,
    MAX_SCORE_ELEMENTS,
    Episode,
    check_act,
    check_nlp_terms,
    check_reset,
)
from baselines.surrogate import MAP_LOS_HARMONICS, SurrogateModel, SurrogateSettings
from mapopt import energy
from mapopt.city import los_mask
from mapopt.config import MobilityConfig, ObservationConfig, RewardConfig, ScenarioConfig
from mapopt.energy import RotaryWingConfig
from mapopt.network import ChannelDraws, NetworkModel, draw_channel
from mapopt.planning import EpisodeFuture, PlannerState
from mapopt.targets import assign_targets, cluster_ues
from mapopt.validation import (
    REJECT,
    Boolean,
    Constraint,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
    Validated,
    as_positions,
    invalid,
    invalid_type,
    validate,
)

_CONFIG = InstanceOf(ScenarioConfig)
_ENERGY_MODEL = Optional(InstanceOf(RotaryWingConfig))

#: Radial safety factor on the executed step: C5 is then met despite rounding.
STEP_SAFETY = 1.0 - 1e-9
#: The values of ``RecedingHorizonSettings.hessian``.
HESSIANS = ("auto", "exact", "limited-memory")
#: Largest M for which ``hessian="auto"`` uses IPOPT's exact Hessian (else L-BFGS).
_EXACT_HESSIAN_MAX_MAPS = 3
#: Smallest M for which the L-BFGS Hessian uses the SR1 update rather than BFGS: at
#: M = 20 BFGS ran into the iteration cap where SR1 converged in a few iterations, at
#: M = 6 BFGS planned better (a development measurement; the choice is in docs/model.md).
_SR1_MIN_MAPS = 10
#: OSQP renamed ``polish`` to ``polishing`` in 1.0 (the old name still works, with a warning).
_OSQP_POLISH = {"polishing" if int(_version("osqp").split(".")[0]) >= 1 else "polish": True}
#: Extra metres added to the separation inside the NLP, so IPOPT's constraint
#: tolerance never lets a pair end below ``separation_m``.
_SEPARATION_MARGIN_M = 1e-2
#: Width w (m/s) of the NLP's smooth climb term: W max(v_z, 0) becomes W (v_z + sqrt(v_z^2 +
#: w^2)) / 2, at most W w / 2 above it (0.5 W at v_z = 0 for W = 20 N, 0.3 % of the hover
#: power; 0.01 W at a 1 m/s climb). The exact scores use the exact law.
CLIMB_SMOOTHING_MPS = 0.05
#: Floor (m^2) under the squared horizontal step of the NLP's energy term: V^3 = V^2 sqrt(V^2)
#: has no second derivative at V = 0, and the hover start sits exactly there. It lowers the
#: hover power by 1.4e-4 W (the slope of the induced power at V = 0, times 1e-4 m^2/s^2).
_ENERGY_HORIZ_EPS_M2 = 1e-4
#: Settings for (M, K) = (20, 1000) (``RecedingHorizonPlanner(**SCALE_OPTIONS)``): a
#: horizon of 3, 32 UE groups and no random first-slot start cut IPOPT's work and the
#: exact scoring, so every slot of 40 at that size was decided in under 0.5 s, slot 0
#: included, against 1.06 s at slot 0 and 0.80 s at worst with the defaults, at the
#: same sum-rate (docs/performance.md, "Scale"). The size rule applies them from
#: SCALE_RULE_MIN_LINKS links on, to the fields the caller did not set.
SCALE_OPTIONS: Mapping[str, Any] = MappingProxyType(
    {"horizon": 3, "max_ue_groups": 32, "n_random_starts": 0}
)
#: Default per-slot deadline of a decision, as a share of ``config.slot_duration_s``
#: (``RecedingHorizonSettings.deadline_s=None``): the rest of the slot is left to what
#: surrounds the planner (observation, the flight command) and to the scheduler's jitter.
DEADLINE_SHARE = 0.8
#: Smallest M x K (MAPs times UE slots) from which the size rule applies SCALE_OPTIONS to the
#: fields the caller left unset: above every cell of ``mapopt reproduce``'s grid (at most
#: (6, 100), 600 links, whose defaults decide within the slot; docs/performance.md, "Scale"),
#: so no shipped result below the table at scale (20 000 links) changes; sizes between were
#: not measured, 1000 is a round number between the two.
SCALE_RULE_MIN_LINKS = 1000
#: Safety factor and margin (s) on the estimated cost of what follows the solve (the exact
#: scores and the projection, each measured in the slot before): the load of a shared
#: machine moves them by a few tens of per cent from one slot to the next.
_RESERVE_FACTOR = 1.25
_RESERVE_MARGIN_S = 5e-3
#: Placements of hovering MAPs the exact model scores in ``reset`` to measure its cost.
_CALIBRATION_ROWS = 4
#: Largest ``horizon``: the NLP is built step by step (about 45 us of CasADi graph per MAP,
#: UE column and step, measured at H = 40), and 1000 steps already outlast any episode the
#: experiments run (300 slots by default).
MAX_HORIZON = 1000
#: Largest ``continuation_slots``: beyond 10**5 slots the continuation's rates weigh
#: nothing under any discount below 1 - 1e-4, and its waypoints are held in memory.
MAX_CONTINUATION_SLOTS = 10**5
#: Largest ``score_draws``: common channel draws per scored slot, each one more exact
#: evaluation of every candidate.
MAX_SCORE_DRAWS = 10**4
#: IPOPT's iteration counter is a 32-bit int: a larger ``max_iter`` wrapped to a negative
#: value that IPOPT refused, and every solve fell back silently.
MAX_IPOPT_ITER = 2**31 - 1
#: Largest ``move_weight`` (per step_m^2): the normalised sum-rate is O(1), so beyond 10**6
#: the penalty is all IPOPT sees; at 1e308 the objective overflowed and every solve failed.
MAX_MOVE_WEIGHT = 1e6
#: Largest ``energy_weight_bits_per_j``: 10**7 times the bits per joule the MAPs deliver
#: (about 10**8); at 1e308 every energy price was inf and no plan could be scored.
MAX_ENERGY_WEIGHT_BITS_PER_J = 1e15


# -- the NLP ----------------------------------------------------------------------------
class _StopAt(ca.Callback):
    """IPOPT's iteration callback: asks IPOPT to stop once ``time.perf_counter()`` reaches
    ``stop_at`` (inf: never). It only reads the clock, so a solve it does not stop runs
    exactly as without it; a stopped one ends with status ``User_Requested_Stop``."""

    def __init__(self, n_x: int, n_g: int, n_p: int) -> None:
        ca.Callback.__init__(self)
        self._sizes = {"x": n_x, "lam_x": n_x, "g": n_g, "lam_g": n_g, "lam_p": n_p, "f": 1}
        self.stop_at = math.inf
        self.construct("deadline", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        n = self._sizes.get(ca.nlpsol_out(i))
        return ca.Sparsity(0, 0) if n is None else ca.Sparsity.dense(n)

    def eval(self, arg: Any) -> list[int]:
        return [int(time.perf_counter() >= self.stop_at)]


class HorizonNLP:
    """The horizon NLP of M MAPs, K UE slots and H steps, built once.

    Decision ``X[h]`` (3, M), h = 1..H; parameters: current positions ``P0``,
    predicted UE positions, activity, demand and MBS constants per step, the
    separation bound per pair and step, and the surrogate settings. Constraint
    blocks are laid out step by step (C5, C4, separation), so the duals of one
    step are a contiguous block that :meth:`shift_duals` can move.

    With an ``energy_model`` the objective also charges the propulsion energy of
    every move: ``energy_weight`` (a parameter, bits/J) times the slot power of
    :func:`mapopt.energy.slot_power_w` (W, summed over steps and MAPs), divided
    by ``norm`` (bps) as the sum-rate is, i.e. ``weight x E / (norm x slot
    duration)`` per step, E in J: the planner maximises delivered bits minus
    ``weight`` x joules. The climb term is smoothed (:data:`CLIMB_SMOOTHING_MPS`)
    and the squared horizontal step floored (``_ENERGY_HORIZ_EPS_M2``). Without
    an ``energy_model`` (the planner's weight 0) no such term exists, so the NLP
    is today's, bit for bit.

    ``map_aware=True`` (a config with a city): the surrogate's LoS probability follows the
    buildings (``SurrogateModel(map_aware=True)``), the UE columns' skylines one more
    parameter per step (``set_parameters(skyline_deg=...)``); False builds today's NLP.
    """

    def __init__(
        self,
        config: ScenarioConfig,
        n_maps: int,
        n_ues: int,
        horizon: int,
        ipopt_options: dict[str, Any],
        move_weight: float,
        fading: bool = False,
        grouped: bool = False,
        energy_model: RotaryWingConfig | None = None,
        map_aware: bool = False,
    ) -> None:
        validate("config", config, _CONFIG)
        n_maps = validate("n_maps", n_maps, Integer(1))
        n_ues = validate("n_ues", n_ues, Integer(1))
        horizon = validate("horizon", horizon, Integer(1, MAX_HORIZON))
        check_nlp_terms({"horizon": horizon, "n_maps": n_maps, "n_ues": n_ues})
        ipopt_options = _nlp_ipopt_options(ipopt_options)
        move_weight = validate("move_weight", move_weight, Real(0, MAX_MOVE_WEIGHT))
        fading = validate("fading", fading, Boolean())
        grouped = validate("grouped", grouped, Boolean())
        energy_model = validate("energy_model", energy_model, _ENERGY_MODEL)
        map_aware = validate("map_aware", map_aware, Boolean())
        self.config, self.m, self.k, self.h = config, n_maps, n_ues, horizon
        self.grouped = grouped
        self.energy_model = energy_model
        self.surrogate = SurrogateModel(config, fading=fading, map_aware=map_aware)
        f = self.surrogate.casadi_function(n_maps, n_ues, grouped=grouped)
        m, k, H = n_maps, n_ues, horizon
        self.pairs = [(i, j) for i in range(m) for j in range(i + 1, m)]
        opti = ca.Opti()
        self.X = [opti.variable(3, m) for _ in range(H)]
        self.P0 = opti.parameter(3, m)
        self.U = [opti.parameter(3, k) for _ in range(H)]
        self.active = opti.parameter(k)
        self.demand = opti.parameter(k)
        self.snr = [opti.parameter(k) for _ in range(H)]
        self.se = [opti.parameter(k) for _ in range(H)]
        self.served_mbs = [opti.parameter(k) for _ in range(H)]
        self.sep2 = opti.parameter(max(len(self.pairs), 1), H)
        self.settings = opti.parameter(3)
        self.norm = opti.parameter()
        #: bits per joule of propulsion energy (None: built without the energy term)
        self.energy_weight = None if energy_model is None else opti.parameter()
        #: per step, the (2N + 1, K) skyline coefficients of the UE columns (``map_aware``)
        n_coef = 2 * MAP_LOS_HARMONICS + 1
        self.skyline = [opti.parameter(n_coef, k) for _ in range(H)] if map_aware else []
        #: per step, the (1, M) smooth slot power (W) of each MAP's move (energy term only)
        self.power_w: list[Any] = []
        lo, hi = np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)
        lo_m, hi_m = np.tile(lo[:, None], m), np.tile(hi[:, None], m)
        step2 = config.step_m**2
        objective = 0
        prev = self.P0
        for h in range(H):
            x = self.X[h]
            objective -= f(
                x,
                self.U[h],
                self.active,
                self.demand,
                self.snr[h],
                self.se[h],
                self.served_mbs[h],
                self.settings,
                self.norm,
                *self.skyline[h : h + 1],
            )
            move2 = ca.sum1((x - prev) ** 2)
            objective += move_weight * ca.sum2(move2) / step2
            if energy_model is not None:
                power = self.step_power_w(x - prev)
                self.power_w.append(power)
                # W x bits/J = bps, scaled by norm as the sum-rate: weight E / (norm dt)
                objective += self.energy_weight * ca.sum2(power) / self.norm
            opti.subject_to(move2 <= step2)  # C5
            opti.subject_to(opti.bounded(lo_m, x, hi_m))  # C4
            for p, (i, j) in enumerate(self.pairs):
                opti.subject_to(ca.sumsqr(x[:, i] - x[:, j]) >= self.sep2[p, h])
            prev = x
        self.block = m + 3 * m + len(self.pairs)  # constraints per step
        opti.minimize(objective / H)
        #: the per-solve deadline (``solve(stop_at=...)``); kept alive with the NLP
        self._stop = _StopAt(opti.nx, opti.ng, opti.np)
        opti.solver("ipopt", {**ipopt_options, "iteration_callback": self._stop})
        self.opti = opti
        if opti.ng != H * self.block:  # the dual shift relies on this layout
            raise RuntimeError(f"unexpected constraint layout: {opti.ng} != {H} x {self.block}")

    def step_power_w(self, step_m: Any) -> Any:
        """(1, M) smooth propulsion power (W) of the moves ``step_m`` (3, M) made in one slot.

        :func:`mapopt.energy.slot_power_w` built over :mod:`baselines.casadi_ops`, at the
        squared horizontal speed plus ``_ENERGY_HORIZ_EPS_M2`` / dt^2 and with the climb
        term smoothed by :data:`CLIMB_SMOOTHING_MPS` (needs an ``energy_model``).
        """
        if self.energy_model is None:
            raise ValueError("energy_model=None: this NLP was built without an energy term")
        dt = self.config.slot_duration_s
        v2 = (step_m[0, :] ** 2 + step_m[1, :] ** 2 + _ENERGY_HORIZ_EPS_M2) / dt**2
        return energy.slot_power_w(
            v2,
            step_m[2, :] / dt,
            self.energy_model,
            xp=casadi_ops,
            climb_smoothing_mps=CLIMB_SMOOTHING_MPS,
        )

    def set_parameters(
        self,
        p0: np.ndarray,
        ue_pred: np.ndarray,
        active: np.ndarray,
        demand: np.ndarray,
        snr: np.ndarray,
        se: np.ndarray,
        served_mbs: np.ndarray,
        sep_lb: np.ndarray,
        settings: SurrogateSettings,
        norm_bps: float | None = None,
        energy_weight_bits_per_j: float = 0.0,
        skyline: np.ndarray | None = None,
    ) -> None:
        """Load one slot: ``p0`` (M, 3), ``ue_pred`` (H, K, 3), ``active``/``demand`` (K,),
        ``snr``/``se`` (H, K), ``sep_lb`` (pairs, H) metres; ``norm_bps`` the objective's
        scale (None: the total demand ``demand.sum()``; a grouped NLP passes the UEs');
        ``energy_weight_bits_per_j`` the price of a joule in bits (nonzero only for an
        NLP built with an ``energy_model``; a parameter: changing it rebuilds nothing);
        ``skyline`` (H, K, 2N + 1) the UE columns' skyline coefficients per step
        (``SurrogateModel.skyline_inputs``; a ``map_aware`` NLP needs them, any other
        refuses them)."""
        o = self.opti
        if bool(self.skyline) != (skyline is not None):
            need = "needs" if self.skyline else "takes no"
            raise ValueError(f"skyline is invalid: this NLP {need} skylines (map_aware)")
        for h, sky in enumerate(self.skyline):
            o.set_value(sky, np.asarray(skyline[h], float).T)
        o.set_value(self.P0, p0.T)
        for h in range(self.h):
            o.set_value(self.U[h], ue_pred[h].T)
            o.set_value(self.snr[h], snr[h])
            o.set_value(self.se[h], se[h])
            o.set_value(self.served_mbs[h], served_mbs[h])
        o.set_value(self.active, active)
        o.set_value(self.demand, demand)
        sep2 = np.zeros((max(len(self.pairs), 1), self.h))
        if self.pairs:
            sep2[:] = sep_lb**2
        o.set_value(self.sep2, sep2)
        o.set_value(self.settings, settings.as_vector())
        total = float(demand.sum()) if norm_bps is None else float(norm_bps)
        o.set_value(self.norm, max(total, 1.0))
        if self.energy_weight is not None:
            o.set_value(self.energy_weight, float(energy_weight_bits_per_j))
        elif energy_weight_bits_per_j != 0:
            raise ValueError(
                f"energy_weight_bits_per_j={energy_weight_bits_per_j!r} is invalid: must be 0 "
                "for an NLP built without an energy_model"
            )

    def solve(
        self, x0: np.ndarray, lam0: np.ndarray | None, stop_at: float = math.inf
    ) -> tuple[np.ndarray | None, np.ndarray | None, dict[str, Any]]:
        """Solve from plan ``x0`` (H, M, 3) and duals ``lam0`` (or None: zeros), stopping
        IPOPT at the first iteration that ends after ``stop_at`` (a ``time.perf_counter()``
        instant; inf: no deadline).

        Returns ``(plan (H, M, 3) or None, lam_g or None, info)``; ``None`` on
        failure (any exception of IPOPT/CasADi is caught). ``info`` has
        ``status``, ``iterations``, ``success`` and ``cut``: True when the deadline
        stopped IPOPT, in which case ``plan`` is the last iterate (None if not finite;
        not necessarily feasible) and ``lam_g`` None.
        """
        o = self.opti
        # one call for the whole plan: o.x stacks X[0..H-1], each (3, M) column-major,
        # which is x0 (H, M, 3) in C order (a call per step costs ms each at scale)
        o.set_initial(o.x, np.asarray(x0, float).reshape(-1))
        o.set_initial(o.lam_g, np.zeros(o.ng) if lam0 is None else lam0)
        self._stop.stop_at = float(stop_at)
        try:
            sol = o.solve()
        except Exception as err:  # noqa: BLE001 - any failure falls back, never stops a run
            status = _status(o, err)
            info = {"status": status, "iterations": _iterations(o), "success": False}
            info["cut"] = status == "User_Requested_Stop"
            return (self._last_iterate() if info["cut"] else None), None, info
        finally:
            self._stop.stop_at = math.inf
        plan = np.stack([np.asarray(sol.value(x), float).reshape(3, self.m).T for x in self.X])
        lam = np.asarray(sol.value(o.lam_g), float).ravel()
        stats = sol.stats()
        info = {
            "status": stats["return_status"],
            "iterations": stats["iter_count"],
            "success": True,
            "cut": False,
        }
        if not np.all(np.isfinite(plan)):
            info["success"] = False
            return None, None, info
        return plan, lam, info

    def _last_iterate(self) -> np.ndarray | None:
        """(H, M, 3) the iterate IPOPT stopped at, or None (not finite, or unreadable)."""
        try:
            plan = np.stack(
                [np.asarray(self.opti.debug.value(x), float).reshape(3, self.m).T for x in self.X]
            )
        except Exception:  # noqa: BLE001 - no iterate to read: the deadline's fallback applies
            return None
        return plan if np.all(np.isfinite(plan)) else None

    def warm_up(self, settings: SurrogateSettings) -> dict[str, Any]:
        """Construct IPOPT and its derivative functions now, by one trivial solve.

        Opti builds the solver lazily, at the first :meth:`solve`: seconds at scale,
        which would land in the episode's first decision. Here the MAPs sit inside
        the zone with nothing to serve and no separation bound, so the start is
        optimal and IPOPT stops at once; later solves reuse the built solver (each
        IPOPT run starts afresh, so what they return does not depend on this one).
        """
        lo, hi = np.asarray(self.config.zone_low_m), np.asarray(self.config.zone_high_m)
        frac = (np.arange(self.m, dtype=float)[:, None] + 1.0) / (self.m + 1.0)
        p0 = lo + (hi - lo) * frac
        zeros_hk = np.zeros((self.h, self.k))
        centre = np.append((lo[:2] + hi[:2]) / 2.0, self.config.link.ue_height_m)
        self.set_parameters(
            p0,
            np.broadcast_to(centre, (self.h, self.k, 3)),
            np.zeros(self.k),
            np.zeros(self.k),
            zeros_hk,
            np.ones((self.h, self.k)),
            zeros_hk,
            np.zeros((len(self.pairs), self.h)),
            settings,
            norm_bps=1.0,
            skyline=np.zeros((self.h, self.k, 2 * MAP_LOS_HARMONICS + 1)) if self.skyline else None,
        )
        _, _, info = self.solve(np.repeat(p0[None], self.h, axis=0), None)
        return info

    def shift_duals(self, lam: np.ndarray) -> np.ndarray:
        """Duals of the plan shifted by one step (the last step's block repeated)."""
        blocks = lam.reshape(self.h, self.block)
        return np.concatenate([blocks[1:], blocks[-1:]]).ravel()


def _nlp_ipopt_options(value: Any) -> dict[str, Any]:
    """``value`` as a dict of CasADi/IPOPT solver options (str names), or a TypeError naming
    ``ipopt_options``; whether IPOPT accepts them is known at the first solve."""
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise invalid_type(
            "ipopt_options", value, "a mapping of CasADi/IPOPT option names (str) to values"
        )
    return dict(value)


def _status(opti: ca.Opti, err: Exception) -> str:
    try:
        return str(opti.stats()["return_status"])
    except Exception:  # noqa: BLE001 - no stats when the solver never ran
        return type(err).__name__


def _iterations(opti: ca.Opti) -> int:
    try:
        return int(opti.stats()["iter_count"])
    except Exception:  # noqa: BLE001
        return 0


# -- the exact step projection --------------------------------------------------------------
class StepProjector:
    """Projection of M displacements onto {zone box, ``||d_i|| <= step_m``}, cvxpy + OSQP.

    ``min ||d - d_target||^2`` s.t. ``lo - p0 <= d <= hi - p0`` and, per MAP,
    ``a_c . d_i <= step_m`` for ``n_cuts`` tangent half-spaces of the ball; the
    normals ``a_c`` are parameters, refined from the previous iterate until the
    result lies in the ball (a QP each time, so OSQP applies). Built once, DPP.

    >>> import numpy as np
    >>> from mapopt import ScenarioConfig
    >>> proj = StepProjector(ScenarioConfig(), 1)
    >>> proj.problem.is_dpp()
    True
    >>> d = proj.project(np.array([[100.0, 100.0, 50.0]]), np.array([[8.0, 0.0, 0.0]]))
    >>> bool(np.linalg.norm(d) <= 5.0)
    True
    """

    def __init__(self, config: ScenarioConfig, n_maps: int, n_cuts: int = 4) -> None:
        validate("config", config, _CONFIG)
        n_maps = validate("n_maps", n_maps, Integer(1, MAX_NLP_TERMS))
        n_cuts = validate("n_cuts", n_cuts, Integer(1, 100))
        self.config, self.m, self.n_cuts = config, n_maps, n_cuts
        self.step = config.step_m
        self.lo, self.hi = np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)
        self.d = cp.Variable((n_maps, 3))
        self.target = cp.Parameter((n_maps, 3))
        self.lo_d = cp.Parameter((n_maps, 3))
        self.hi_d = cp.Parameter((n_maps, 3))
        self.cuts = [cp.Parameter((n_maps, 3)) for _ in range(n_cuts)]
        cons = [self.d >= self.lo_d, self.d <= self.hi_d]
        cons += [cp.sum(cp.multiply(a, self.d), axis=1) <= self.step for a in self.cuts]
        self.problem = cp.Problem(cp.Minimize(cp.sum_squares(self.d - self.target)), cons)
        self.solves = 0
        self._cold = False  # the next QP is set up afresh, not warm-started from the last

    def warm_up(self) -> float:
        """Compile the QP now (cvxpy canonicalises a parametrised problem at its first
        solve: tens of ms at M = 20 that would land in the first decision), and return
        the seconds of one projection once compiled. The next projection is solved as
        with no warm-up (OSQP set up afresh, not warm-started from these)."""
        centre = np.array(np.broadcast_to((self.lo + self.hi) / 2.0, (self.m, 3)))
        target = np.zeros((self.m, 3))
        target[:, 0] = self.step  # on the ball's boundary: one cut, as a typical projection
        solves = self.solves  # counts the decisions' QPs only
        self.solve_qp(centre, target)
        t0 = time.perf_counter()
        self.solve_qp(centre, target)
        seconds = time.perf_counter() - t0
        self.solves = solves
        self._cold = True
        return seconds

    def project(self, p0: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Feasible displacement (M, 3) closest to ``target``; ``p0`` (M, 3) in the zone.

        A target already feasible up to ``1e-6`` (an IPOPT solution within its
        constraint tolerance) skips the QP: the radial shrink and clip of
        :func:`safe_displacement` are then the projection to that accuracy.
        """
        p0 = _moves("p0", p0, self.m)
        target = _moves("target", target, self.m)
        norm_t = np.linalg.norm(target, axis=1)
        end = p0 + target
        slack = 1e-6 * max(1.0, float(np.max(np.abs(self.hi))))
        if np.all(norm_t <= self.step * (1.0 + 1e-6)) and np.all(
            (end >= self.lo - slack) & (end <= self.hi + slack)
        ):
            return safe_displacement(p0, target, self.config)
        return self.solve_qp(p0, target)

    def solve_qp(self, p0: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The OSQP projection itself (iterated tangent cuts), then :func:`safe_displacement`."""
        self.target.value = target
        self.lo_d.value = self.lo - p0
        self.hi_d.value = self.hi - p0
        normals = np.zeros((self.n_cuts, self.m, 3))
        n0 = np.linalg.norm(target, axis=1, keepdims=True)
        normals[0] = np.where(n0 > 0, target / np.maximum(n0, 1e-300), 0.0)
        d = target
        for c in range(self.n_cuts):
            for a, value in zip(self.cuts, normals, strict=True):
                a.value = value
            try:
                self.problem.solve(
                    solver=cp.OSQP,
                    warm_start=not self._cold,
                    eps_abs=1e-7,
                    eps_rel=1e-7,
                    **_OSQP_POLISH,
                )
                self.solves += 1
                self._cold = False
            except cp.error.SolverError:
                break
            if self.d.value is None:
                break
            d = np.asarray(self.d.value, float)
            norm = np.linalg.norm(d, axis=1, keepdims=True)
            out = norm[:, 0] > self.step * (1.0 + 1e-9)
            if not out.any() or c + 1 == self.n_cuts:
                break
            normals[c + 1] = np.where(out[:, None], d / np.maximum(norm, 1e-300), 0.0)
        return safe_displacement(p0, d, self.config)


def safe_displacement(p0: np.ndarray, d: np.ndarray, config: ScenarioConfig) -> np.ndarray:
    """``d`` (M, 3) shrunk into the ball (by :data:`STEP_SAFETY`) and the zone, exactly.

    After this, ``apply_moves(p0, d)`` leaves the move unchanged: the norm is
    below ``step_m`` and ``p0 + d`` is inside the zone in floating point too.
    ``p0`` (M, 3) finite; a non-finite entry of ``d`` (an IPOPT iterate gone astray)
    counts as 0, a hover along that axis.
    """
    validate("config", config, _CONFIG)
    p0 = _moves("p0", p0)
    allowed = f"a numeric (integer or real) array of p0's shape {p0.shape}"
    try:
        raw = np.asarray(d)
    except (TypeError, ValueError, OverflowError):  # e.g. ragged nested lists
        raise invalid("d", d, allowed) from None
    if raw.shape != p0.shape or raw.dtype.kind not in "iuf":
        shown = raw.tolist() if raw.size <= 6 else f"<array of shape {raw.shape}>"
        raise invalid("d", shown, f"{allowed} (this one is {raw.dtype} {raw.shape})")
    d = raw.astype(float)
    lo, hi = np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)
    d = np.where(np.isfinite(d), d, 0.0)
    with np.errstate(over="ignore"):
        norm = np.linalg.norm(d, axis=1, keepdims=True)
    huge = ~np.isfinite(norm)
    if huge.any():  # |d_i|^2 overflowed (|d_i| ~ 1e154 or more): shrink d_i / max|d_i| instead,
        rows = huge[:, 0]  # the same direction
        d[rows] = d[rows] / np.max(np.abs(d[rows]), axis=1, keepdims=True)
        norm[rows] = np.linalg.norm(d[rows], axis=1, keepdims=True)
    limit = config.step_m * STEP_SAFETY
    d = d * np.where((norm > limit) | huge, limit / np.maximum(norm, 1e-300), 1.0)
    p0c = np.clip(p0, lo, hi)
    d = np.clip(p0 + d, lo, hi) - p0 if np.array_equal(p0c, p0) else d
    for _ in range(8):  # p0 + d may round across a face: step toward zero by ulps
        t = p0 + d
        bad = (t < lo) | (t > hi)
        if not bad.any():
            break
        d = np.where(bad, np.nextafter(d, 0.0), d)
    return d


def _moves(name: str, value: Any, m: int | None = None) -> np.ndarray:
    """(M, 3) finite positions or displacements within +-MAX_COORDINATE_M (M fixed if given)."""
    arr = as_positions(name, value)
    if m is not None and arr.shape[0] != m:
        raise ValueError(f"{name} must have shape ({m}, 3), got {arr.shape}")
    return arr


# -- the planner ------------------------------------------------------------------------------
class _IpoptOptions(Constraint):
    """None (no extra option) or a mapping of IPOPT option names to values.

    Stored as a sorted tuple of ``(name, value)`` pairs, so the settings stay frozen and hashable.
    """

    def convert(self, value: Any) -> Any:
        if value is None:
            return ()
        if isinstance(value, tuple) and all(isinstance(p, tuple) and len(p) == 2 for p in value):
            value = dict(value)
        if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
            return REJECT
        try:
            return tuple(sorted(value.items(), key=lambda kv: kv[0]))
        except TypeError:
            return REJECT

    def describe(self) -> str:
        return "None or a mapping of IPOPT option names (str) to values"


@dataclass(frozen=True)
class RecedingHorizonSettings(Validated):
    """Every setting of :class:`RecedingHorizonPlanner`, each checked when it is built.

    The literal reading of the method (mean-channel surrogate; plan, previous plan
    and hover scored on the next slot only) is ``RecedingHorizonSettings(
    fading_aware=False, score_steps=1, continuation_slots=0, target_candidate=False)``.

    >>> RecedingHorizonSettings(horizon=3).scored_steps
    3
    >>> RecedingHorizonSettings(horizon=2, score_steps=3)
    Traceback (most recent call last):
    ...
    ValueError: score_steps=3 is invalid: must be None or an integer in [1, 2] (at most horizon=2)
    """

    horizon: int = 5
    """H, the waypoints planned per MAP."""
    replan_every: int = 1
    """Slots between two solves; in between the MAPs fly the current plan."""
    separation_m: float = 10.0
    """Minimum distance between two MAPs (0: none)."""
    surrogate: SurrogateSettings = SurrogateSettings(2.0, 1.5, 0.05)
    """Smoothing of the surrogate that the NLP maximises."""
    fading_aware: bool = True
    """Maximise the surrogate's expected rate under Rayleigh fading
    (``SurrogateModel(fading=True)``) rather than the mean channel's rate."""
    n_random_starts: int = 1
    """Random starts at an episode's first slot, beside hover and straight-to-KMeans."""
    max_iter: int = 100
    """IPOPT iteration limit per solve."""
    max_cpu_time_s: float = 2.0
    """IPOPT CPU-time limit per solve; a solve that hits it falls back (see ``stats``)."""
    tol: float = 1e-4
    """IPOPT convergence tolerance."""
    hessian: str = "auto"
    """``"auto"`` (exact Hessian up to M = 3 MAPs, L-BFGS above), ``"exact"`` or
    ``"limited-memory"``."""
    ipopt_options: tuple[tuple[str, Any], ...] = ()
    """Extra IPOPT options, applied last: a mapping (or None: none), stored as sorted pairs."""
    warm_start: bool = True
    """False re-builds the NLP and solves from hover every slot (the cold reference)."""
    move_weight: float = 1e-4
    """Penalty on squared moves, per step_m^2, that keeps flat stretches of the
    objective well-posed."""
    score_steps: int | None = None
    """Waypoints of each candidate scored on the exact model (None: all H; 1: the
    next slot only)."""
    continuation_slots: int = 20
    """Slots of the base-policy rollout (the better of hovering and flying to the
    KMeans targets) scored after the last scored waypoint (0: none)."""
    discount: float = 0.95
    """Discount per slot of the exact scores."""
    target_candidate: bool = True
    """Add the straight flight to the KMeans targets to the candidates."""
    score_draws: int = 0
    """Score with this many common shadowing/fading draws (the expected realised
    rate) instead of the mean channel (0)."""
    max_ue_groups: int | None = 64
    """Largest number of UE columns in the NLP: with more UE slots than this, the
    NLP sees this many demand-weighted groups of the UEs (Lloyd clustering of
    their positions, warm-started slot to slot; a group carries its size and its
    members' mean predicted track), so it is built once at that size whatever K;
    candidates are still scored on the exact model over every UE. None: never
    group. At the paper scale (K = 25) the default leaves the planner unchanged."""
    osqp_projection: bool = True
    """Fly the OSQP projection of the chosen waypoint; candidates are screened with
    the closed-form radial shrink and clip, which agrees with it to 1e-6 for the
    near-feasible waypoints IPOPT returns. False flies the screened move (no QP)."""
    energy_weight_bits_per_j: float = 0.0
    """Price of a joule of propulsion energy, in bits: the planner maximises the bits
    delivered minus this times the joules its MAPs spend (``energy_model``). In the
    NLP a term ``weight x E / (norm x slot_duration_s)`` per step and MAP (E in J, the
    sum-rate being divided by ``norm`` too), with a smoothed climb term; in the exact
    scores ``weight x E / slot_duration_s`` (bps) per slot of the horizon and of the
    continuation, discounted as the rates. 0 (the default): no energy term at all,
    today's planner bit for bit. docs/model.md, section 19, has the trade-off measured."""
    energy_model: RotaryWingConfig = RotaryWingConfig()
    """The propulsion model the energy term charges (the harness scores energy with
    ``RotaryWingConfig()`` too); it enters the NLP only with a nonzero weight."""
    deadline_s: float | None = None
    """Wall-clock budget (s) of one decision, from the start of ``act``: None is
    DEADLINE_SHARE (0.8) of the config's slot_duration_s, inf no deadline. IPOPT stops
    when the budget less the estimated cost of the scores and projection is spent (its
    iterate, made feasible, is a candidate); when the scores do not fit either, the
    planner flies the step towards the KMeans targets unscored. Slots it changed are
    counted in ``deadline_hits``; in the others the moves are those of inf, bit for bit."""
    map_aware: bool = False
    """Optimise the LoS of the city's buildings (a config with a city only): the NLP's
    surrogate takes each link's LoS probability from the UEs' skylines (smoothed,
    ``SurrogateModel(map_aware=True)``, recomputed as the UEs move) instead of the
    S-curve; and a candidate MAP's first move that would meet a building (a move the
    environment holds, a violation) is scored, and flown, as the hover it would be.
    The exact scores use the config's own LoS either way. False: today's planner, bit
    for bit (docs/city.md, "The receding horizon on the map")."""
    size_rule: bool = True
    """Fit the structure to the size: from SCALE_RULE_MIN_LINKS MAP-UE links (M x K UE
    slots) on, the fields of SCALE_OPTIONS (horizon, max_ue_groups, n_random_starts) that
    the caller did not set take its values (``RecedingHorizonPlanner.settings_for``);
    False: the settings as given at every size."""

    _parameter_constraints = {
        "horizon": Integer(1, MAX_HORIZON),
        "replan_every": Integer(1),
        "separation_m": Real(0),
        "surrogate": InstanceOf(SurrogateSettings),
        "fading_aware": Boolean(),
        "n_random_starts": Integer(0, MAX_RANDOM_STARTS),
        "max_iter": Integer(0, MAX_IPOPT_ITER),
        "max_cpu_time_s": Real(0, closed="right"),
        "tol": Real(0, closed="right"),
        "hessian": Options(HESSIANS),
        "ipopt_options": _IpoptOptions(),
        "warm_start": Boolean(),
        "move_weight": Real(0, MAX_MOVE_WEIGHT),
        "score_steps": Optional(Integer(1)),
        "continuation_slots": Integer(0, MAX_CONTINUATION_SLOTS),
        "discount": Real(0, 1, closed="right"),
        "target_candidate": Boolean(),
        "score_draws": Integer(0, MAX_SCORE_DRAWS),
        "osqp_projection": Boolean(),
        "max_ue_groups": Optional(Integer(1)),
        "energy_weight_bits_per_j": Real(0, MAX_ENERGY_WEIGHT_BITS_PER_J),
        "energy_model": InstanceOf(RotaryWingConfig),
        "deadline_s": Optional(Real(0, None, closed="neither", allow_inf=True)),
        "size_rule": Boolean(),
        "map_aware": Boolean(),
    }

    def _check(self) -> None:
        if self.score_steps is not None and self.score_steps > self.horizon:
            allowed = Optional(Integer(1, self.horizon)).describe()
            raise invalid(
                "score_steps", self.score_steps, f"{allowed} (at most horizon={self.horizon})"
            )
        if self.ipopt_options:
            _probe_ipopt_options(self.ipopt_options)

    @property
    def scored_steps(self) -> int:
        """``score_steps``, None resolved to ``horizon``."""
        return self.horizon if self.score_steps is None else self.score_steps


def _probe_ipopt_options(extra: tuple[tuple[str, Any], ...]) -> None:
    """Refuse IPOPT options that IPOPT or CasADi reject, by one trivial solve with them.

    Without it an unknown option, a value of the wrong type or an unavailable linear solver
    failed every solve of the episode, each falling back silently (counted in ``failures``).
    """
    x = ca.SX.sym("x")
    opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "error_on_fail": False}
    opts.update(extra)
    try:
        solver = ca.nlpsol("probe", "ipopt", {"x": x, "f": (x - 1.0) ** 2}, opts)
        solver(x0=0.0)
        status = str(solver.stats().get("return_status", ""))
    except Exception as err:  # noqa: BLE001 - CasADi raises RuntimeError for any bad option
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        why = lines[-1][:200] if lines else type(err).__name__
        raise invalid(
            "ipopt_options", dict(extra), f"options CasADi and IPOPT accept ({why})"
        ) from None
    if status == "Invalid_Option":
        raise invalid(
            "ipopt_options", dict(extra), "options IPOPT accepts (it answered Invalid_Option)"
        )


@dataclass
class _Solved:
    """One replanning slot up to its solves: the fixed candidates and the solver's plans."""

    hover_plan: np.ndarray
    previous: np.ndarray | None
    goal: np.ndarray
    line: np.ndarray
    plans: list[tuple[np.ndarray, np.ndarray]] = dataclasses.field(default_factory=list)
    cut_plans: list[np.ndarray] = dataclasses.field(default_factory=list)
    events: list[str] = dataclasses.field(default_factory=list)
    iterations: int = 0
    status: str = "not_run"
    solve_s: float = 0.0


@dataclass
class _Pending:
    """The first slot solved in ``reset`` from its initial state, for the first ``act``."""

    map_positions_m: np.ndarray
    ue_positions_m: np.ndarray
    ue_mask: np.ndarray
    solved: _Solved

    def state_is(self, state: PlannerState) -> bool:
        """Whether ``state`` is the one solved (``rollout`` gives ``reset``'s state again)."""
        return (
            np.array_equal(state.map_positions_m, self.map_positions_m)
            and np.array_equal(state.ue_positions_m, self.ue_positions_m, equal_nan=True)
            and np.array_equal(state.ue_mask, self.ue_mask)
        )


_SETTINGS = Optional(
    InstanceOf(
        RecedingHorizonSettings,
        "a RecedingHorizonSettings (the surrogate's smoothing is its field surrogate)",
    )
)
_SETTING_NAMES = tuple(f.name for f in dataclasses.fields(RecedingHorizonSettings))
_DEFAULTS = {f.name: f.default for f in dataclasses.fields(RecedingHorizonSettings)}


class RecedingHorizonPlanner:
    """Receding-horizon MAP placement on the surrogate (see the module docstring).

    Built from a :class:`RecedingHorizonSettings`, from keyword overrides of its
    fields (``RecedingHorizonPlanner(horizon=5, replan_every=1)``, as policy
    strings pass them), or both (the keywords override the given settings).

    ``stats`` (reset per episode, ``builds`` cumulative): per replanning slot
    ``slot``, ``solve_s`` (IPOPT wall time, all starts), ``iterations``,
    ``status`` (IPOPT return status, ``fallback:<why>``, or ``deadline:<why>`` when the
    deadline left no converged plan), ``choice`` (the flown candidate: ``plan``,
    ``iterate`` (a solve the deadline cut), ``previous``, ``target`` or ``hover``),
    ``deadline`` (what the deadline did: ``""`` nothing, else ``cut`` (IPOPT stopped),
    ``skipped`` (a start not begun), ``unscored`` (no time for the exact scores: the step
    towards the KMeans targets flown), joined by ``+``); and ``failures`` (slots where no
    solve gave a plan for a reason other than the deadline), ``deadline_hits`` (slots
    where the deadline did something; also :attr:`deadline_hits`), ``builds``,
    ``decision_s``.

    Real time by default: each decision keeps within :attr:`deadline_s` (the setting
    ``deadline_s``, None resolved to :data:`DEADLINE_SHARE` of the slot), apart from the
    work that cannot be cut (the UE prediction and grouping, the KMeans targets, the
    cold reference's rebuild, one IPOPT iteration, the fallback's projection); the
    solver, the projection, the exact model's first call and the first slot's solves
    (from ``reset``'s state: a first ``act`` on another state plans it afresh) are done
    in ``reset``, and the first slot's ``solve_s`` is their time there. An episode
    without a hit is bit-identical to one with ``deadline_s=inf``, so ``deadline_hits ==
    0`` says a run did not depend on the machine's speed.
    :attr:`settings` are the settings
    in effect (after ``reset``, the size rule's choice for its M and K;
    :meth:`settings_for`), :attr:`requested_settings` those it was built with.

    Every move is at most ``step_m`` long and ends in the zone (C4, C5). The states it
    plans for are those :mod:`baselines.checks` accepts, as every planner of
    :mod:`baselines`: every MAP in the zone (the NLP keeps its waypoints there, so no plan
    exists from farther out; the environment never produces such a state), the M, the K
    UE slots and the config of the state ``reset`` was given, and ``reset`` before ``act``.

    >>> RecedingHorizonPlanner(horizon=3, score_draws=2).settings.score_draws
    2
    >>> s = RecedingHorizonPlanner(horizon=4).settings_for(20, 1000)
    >>> s.horizon, s.max_ue_groups, s.n_random_starts
    (4, 32, 0)
    >>> RecedingHorizonPlanner(horizon=0)
    Traceback (most recent call last):
    ...
    ValueError: horizon=0 is invalid: must be an integer in [1, 1000]
    """

    name = "receding-horizon"

    def __init__(self, settings: RecedingHorizonSettings | None = None, **overrides: Any) -> None:
        base = validate("settings", settings, _SETTINGS)
        unknown = sorted(set(overrides) - set(_SETTING_NAMES))
        if unknown:
            raise ValueError(
                f"{unknown[0]}={overrides[unknown[0]]!r} is invalid: not a setting of "
                f"RecedingHorizonPlanner (settings: {', '.join(_SETTING_NAMES)})"
            )
        named = set(overrides)
        if base is None:
            base = RecedingHorizonSettings()
        else:  # a field of a given settings object set away from its default is set
            named |= {f for f in _SETTING_NAMES if getattr(base, f) != _DEFAULTS[f]}
        self._named = frozenset(named)
        #: the settings as built (the size rule applies to them at each ``reset``)
        self.requested_settings = dataclasses.replace(base, **overrides) if overrides else base
        self._settings = self.requested_settings
        self._deadline_s = self._resolve_deadline(None)
        self._row_s = 0.0  # seconds per placement of the exact scores (measured)
        self._post_s = 0.0  # seconds of the rest after the solve (projections; measured)
        self.n_builds = 0
        self._nlp: HorizonNLP | None = None
        self._nlp_key: tuple | None = None
        self._projector: StepProjector | None = None
        self._pending: _Pending | None = None
        self._episode: Episode | None = None
        self.stats: dict[str, Any] = self._fresh_stats()

    # -- the size rule and the deadline ---------------------------------------------------
    @property
    def settings(self) -> RecedingHorizonSettings:
        """The settings in effect: :attr:`requested_settings` until ``reset``, then
        :meth:`settings_for` the episode's M and K. Assigning settings replaces the
        requested ones (their fields away from the defaults count as set)."""
        return self._settings

    @settings.setter
    def settings(self, value: RecedingHorizonSettings) -> None:
        value = validate("settings", value, InstanceOf(RecedingHorizonSettings))
        self._named |= {f for f in _SETTING_NAMES if getattr(value, f) != _DEFAULTS[f]}
        self.requested_settings = self._settings = value

    def settings_for(self, n_maps: int, n_ue_slots: int) -> RecedingHorizonSettings:
        """The settings this planner uses for M MAPs and K UE slots (the size rule).

        With ``size_rule`` and ``n_maps * n_ue_slots >= SCALE_RULE_MIN_LINKS``, the
        fields of :data:`SCALE_OPTIONS` that the caller did not set (by keyword, or in a
        given settings object away from their default) take its values; otherwise the
        settings as built (at the paper scale, 3 x 25 links, always).
        """
        n_maps = validate("n_maps", n_maps, Integer(1))
        n_ue_slots = validate("n_ue_slots", n_ue_slots, Integer(0))
        req = self.requested_settings
        if not req.size_rule or n_maps * n_ue_slots < SCALE_RULE_MIN_LINKS:
            return req
        rule = {f: v for f, v in SCALE_OPTIONS.items() if f not in self._named}
        if req.score_steps is not None and "horizon" in rule:  # keep score_steps <= horizon
            rule["horizon"] = max(rule["horizon"], req.score_steps)
        return dataclasses.replace(req, **rule) if rule else req

    def _resolve_deadline(self, config: ScenarioConfig | None) -> float:
        d = self.requested_settings.deadline_s
        if d is not None:
            return float(d)
        slot = ScenarioConfig.slot_duration_s if config is None else config.slot_duration_s
        return DEADLINE_SHARE * slot

    @property
    def deadline_s(self) -> float:
        """The per-slot deadline in seconds (``settings.deadline_s``, None resolved to
        :data:`DEADLINE_SHARE` of the slot of the config ``reset`` was given; inf: none)."""
        return self._deadline_s

    @property
    def deadline_hits(self) -> int:
        """Slots of this episode where the deadline cut or skipped a solve or left the
        candidates unscored (``stats["deadline_hits"]``; 0: every decision as with none)."""
        return int(self.stats["deadline_hits"])

    @property
    def scores_on_true_draws(self) -> bool:
        """Whether the candidates are scored on the true channel draws of their slots:
        never for this causal planner (:class:`ClairvoyantPlanner` may)."""
        return False

    # -- options and building -------------------------------------------------------------
    def _hessian_for(self, n_maps: int) -> str:
        if self.settings.hessian != "auto":
            return self.settings.hessian
        # the exact Hessian costs ~3M sweeps of the graph, L-BFGS one gradient; where the
        # crossover lies was measured (docs/performance.md)
        return "exact" if n_maps <= _EXACT_HESSIAN_MAX_MAPS else "limited-memory"

    def ipopt_options(self, n_maps: int = 3) -> dict[str, Any]:
        """IPOPT options of the NLP for M MAPs (silent; warm-start aware; bounded time)."""
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "print_time": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": self.settings.max_iter,
            "ipopt.max_cpu_time": float(self.settings.max_cpu_time_s),
            "ipopt.tol": float(self.settings.tol),
            "ipopt.acceptable_tol": 1e-3,
            "ipopt.acceptable_iter": 5,
            "expand": True,
        }
        if self._hessian_for(n_maps) == "limited-memory":
            opts["ipopt.hessian_approximation"] = "limited-memory"
            if n_maps >= _SR1_MIN_MAPS:
                opts["ipopt.limited_memory_update_type"] = "sr1"
        if self.settings.warm_start:
            opts.update(
                {
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-6,
                    "ipopt.warm_start_slack_bound_push": 1e-6,
                    "ipopt.warm_start_mult_bound_push": 1e-6,
                    "ipopt.mu_init": 1e-3,
                }
            )
        opts.update(self.settings.ipopt_options)
        return opts

    def _nlp_columns(self, k: int) -> tuple[int, bool]:
        """UE columns of the NLP for K UE slots, and whether they are groups."""
        g = self.settings.max_ue_groups
        return (k, False) if g is None or k <= g else (g, True)

    def _build(self, config: ScenarioConfig, m: int, k: int) -> None:
        opts = self.ipopt_options(m)
        cols, grouped = self._nlp_columns(k)
        self._nlp = HorizonNLP(
            config,
            m,
            cols,
            self.settings.horizon,
            opts,
            self.settings.move_weight,
            fading=self.settings.fading_aware,
            grouped=grouped,
            energy_model=self._energy_model(),
            map_aware=self.settings.map_aware,
        )
        # build the solver, the QP and the exact model's first call now rather than in the
        # first decision (2.5 s of slot 0 at the paper scale, seconds at scale), and measure
        # what a scored placement and a projection cost; not in the cold reference, which
        # rebuilds every slot: there it would only add a solve
        self._projector = StepProjector(config, m)
        if self.settings.warm_start:
            self._nlp.warm_up(self.settings.surrogate)
            self._post_s = self._projector.warm_up()
            self._row_s = self._time_scores(m, k)
        self._nlp_key = self._key(config, m, k)
        self.n_builds += 1
        self.stats["builds"] = self.n_builds

    def _energy_model(self) -> RotaryWingConfig | None:
        """The NLP's energy model: None with weight 0, so that NLP is today's exactly."""
        return self.settings.energy_model if self.settings.energy_weight_bits_per_j > 0 else None

    def _time_scores(self, m: int, k: int) -> float:
        """Seconds per placement of the exact (mean-channel) scores at M MAPs and K UE slots,
        on hovering MAPs; the model's first call (0.8 s of one-off costs) is paid here."""
        cfg = self._config
        lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
        frac = (np.arange(m, dtype=float)[:, None] + 1.0) / (m + 1.0)
        maps = np.broadcast_to(lo + (hi - lo) * frac, (_CALIBRATION_ROWS, m, 3))
        w = cfg.area_size_m
        ues = np.broadcast_to((w / 2.0, w / 2.0, cfg.link.ue_height_m), (_CALIBRATION_ROWS, k, 3))
        mask = np.ones(k, bool)
        self._rates_flat(maps[:1], ues[:1], mask)
        t0 = time.perf_counter()
        self._rates_flat(maps, ues, mask)
        return (time.perf_counter() - t0) / _CALIBRATION_ROWS

    def _key(self, config: ScenarioConfig, m: int, k: int) -> tuple:
        """The build key: :func:`_build_key`, the horizon (the size rule may change it
        between episodes) and whether (and with what model) the NLP charges energy; the
        weight itself is a parameter, so it is not part of it."""
        key = _build_key(config, m, k, self.settings.max_ue_groups)
        return (*key, self.settings.horizon, self._energy_model(), self.settings.map_aware)

    def _check_size(self, m: int, k: int) -> None:
        """Refuse an NLP or an exact scoring too large for M MAPs and K UE slots."""
        s = self.settings
        cols, _ = self._nlp_columns(k)
        check_nlp_terms(
            {"horizon": s.horizon, "M": m, "UE columns": cols},
            name="horizon",
            hint=f" with K={k}; lower horizon or max_ue_groups",
        )
        cands = s.n_random_starts + 5  # the starts' plans, previous, target, hover
        slots = s.scored_steps + s.continuation_slots
        if self.scores_on_true_draws:  # hover scored slot by slot too, on each slot's draws
            slots += s.continuation_slots
        elements = cands * slots * max(s.score_draws, 1) * k * m
        if elements > MAX_SCORE_ELEMENTS:
            raise invalid(
                "continuation_slots" if s.score_draws == 0 else "score_draws",
                s.continuation_slots if s.score_draws == 0 else s.score_draws,
                f"small enough for M={m}, K={k}: candidates x slots x draws x K x M = {cands} x "
                f"{slots} x {max(s.score_draws, 1)} x {k} x {m} = {elements:.3g} link values "
                f"scored at once, beyond MAX_SCORE_ELEMENTS={MAX_SCORE_ELEMENTS:g} (8 bytes each: "
                f"{elements * 8 / 1e9:.3g} GB a copy); lower score_draws, continuation_slots, "
                "score_steps or n_random_starts",
            )

    def _fresh_stats(self) -> dict[str, Any]:
        return {
            "slot": [],
            "solve_s": [],
            "iterations": [],
            "status": [],
            "choice": [],
            "decision_s": [],
            "deadline": [],
            "failures": 0,
            "deadline_hits": 0,
            "builds": getattr(self, "n_builds", 0),
        }

    # -- episode ------------------------------------------------------------------------
    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Start an episode; (re)build the NLP only if the config or the shapes changed.

        The settings in effect become :meth:`settings_for` this M and K (the size rule),
        the deadline :data:`DEADLINE_SHARE` of this config's slot unless set. Refuses
        (``ValueError``) an NLP or an exact scoring whose size would be absurd for this M
        and K (``MAX_NLP_TERMS``, ``MAX_SCORE_ELEMENTS``), with the estimate. A (re)build
        also constructs the solver and the projection and times the exact scores (no
        decision time counts ``reset``).
        """
        episode = check_reset(initial_state, rng)
        cfg = initial_state.config
        m, k = episode.n_maps, episode.n_ue_slots
        self._settings = self.settings_for(m, k)
        if self._settings.map_aware and cfg.city.model == "none":
            raise ValueError(
                "map_aware=True is invalid: the LoS on the map needs a city in the config "
                "(city.model='none'; set city.model, or use ScenarioConfig.preset('city'))"
            )
        self._check_size(m, k)
        self._deadline_s = self._resolve_deadline(cfg)
        self._episode = episode
        self._rng = rng
        self._config = cfg
        self._model = NetworkModel(cfg)
        self.stats = self._fresh_stats()
        key = self._key(cfg, m, k)
        if k > 0 and (self._nlp is None or self._nlp_key != key):
            self._build(cfg, m, k)
        self._slot = 0
        self._plan: np.ndarray | None = None  # (H, M, 3) waypoints; _plan[0] is next
        self._lam: np.ndarray | None = None
        self._prev_ues: np.ndarray | None = None
        #: (demand (H, K), mask (H, K)) of the next H slots where they are known (the
        #: clairvoyant's ``_predict`` sets them); None: the mean demand and today's mask
        self._traffic: tuple[np.ndarray, np.ndarray] | None = None
        #: the true channel draws of the next H + continuation_slots slots, row r that of
        #: the slot r after this one's start (the clairvoyant's ``_predict`` sets them, with
        #: ``true_draws``); None: the mean channel, or ``score_draws`` random draws
        self._draws: ChannelDraws | None = None
        self._prev_mask: np.ndarray | None = None
        self._group_xy: np.ndarray | None = None  # (G, 2) centroids of the last grouping
        #: (UE columns (H, K, 3), their skyline coefficients) of the last slot (map_aware)
        self._skylines: tuple[np.ndarray, np.ndarray] | None = None
        self._first = True
        self._pending = None
        if k > 0 and self.settings.warm_start:  # the first slot's solves, before it starts
            self._pending = self._solve_first(initial_state)

    def _solve_first(self, state: PlannerState) -> _Pending | None:
        """The first slot's solves from ``reset``'s state (no deadline: ``reset`` is not a
        decision), in the order ``act`` would run them, random draws included."""
        mask = np.asarray(state.ue_mask, bool)
        if not mask.any():
            return None
        p0 = np.asarray(state.map_positions_m, float)
        ue_pred = self._predict(state)
        solved = self._solve(state, p0, ue_pred, mask, math.inf)
        return _Pending(
            np.array(state.map_positions_m),
            np.array(state.ue_positions_m),
            np.array(state.ue_mask),
            solved,
        )

    def act(self, state: PlannerState) -> np.ndarray:
        """Displacements (M, 3) for this slot; they satisfy C4, C5 and the separation."""
        t_start = time.perf_counter()
        check_act(state, self._episode, same_ue_slots=True)
        p0 = np.asarray(state.map_positions_m, float)
        ue_pred = self._predict(state)
        if self._slot % self.settings.replan_every == 0 or self._plan is None:
            move = self._replan(state, p0, ue_pred, t_start + self._deadline_s)
        else:
            move = self._follow(p0)
        self._slot += 1
        self.stats["decision_s"].append(time.perf_counter() - t_start)
        return move

    # -- pieces -------------------------------------------------------------------------
    def _predict(self, state: PlannerState) -> np.ndarray:
        """(H, K, 3) UE positions predicted for the next H slots (constant velocity)."""
        ues = np.asarray(state.ue_positions_m, float)
        mask = np.asarray(state.ue_mask, bool)
        vel = np.zeros_like(ues)
        if self._prev_ues is not None and self._prev_ues.shape == ues.shape:
            both = mask & self._prev_mask
            vel[both] = ues[both] - self._prev_ues[both]
        self._prev_ues, self._prev_mask = ues.copy(), mask.copy()
        steps = np.arange(1, self.settings.horizon + 1, dtype=float)[:, None, None]
        pred = ues[None] + steps * vel[None]
        w = self._config.area_size_m
        pred[..., :2] = np.clip(pred[..., :2], 0.0, w)
        # inactive slots carry weight 0, but NaN * 0 is NaN: park them anywhere finite
        pred[:, ~mask] = (w / 2.0, w / 2.0, self._config.link.ue_height_m)
        return pred

    def _grouped(
        self, ue_pred: np.ndarray, mask: np.ndarray, demand: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The NLP's view of K UEs as G groups: ``(pred (H, G, 3), size (G,), demand (G,))``.

        The active UEs are clustered by their next predicted position (Lloyd
        iterations from the last slot's centroids, or from a farthest-point
        seeding at the first slot); a group's track is its members' mean
        prediction, its size their count and its demand their mean (per UE, as
        the surrogate takes it; an empty group has size and demand 0).
        """
        assert self._nlp is not None
        g = self._nlp.k
        xy = ue_pred[0, mask, :2]
        cent = _lloyd(xy, g, self._group_xy, iterations=10 if self._group_xy is None else 3)
        self._group_xy = cent
        label = np.argmin(_sq_dist(xy, cent), axis=1)
        size = np.bincount(label, minlength=g).astype(float)
        sums = np.zeros((ue_pred.shape[0], g, 3))
        np.add.at(sums, (slice(None), label), ue_pred[:, mask])
        w = self._config.area_size_m
        park = np.array([w / 2.0, w / 2.0, self._config.link.ue_height_m])
        pred = np.where(size[None, :, None] > 0, sums / np.maximum(size, 1.0)[None, :, None], park)
        dem = np.bincount(label, weights=demand[mask], minlength=g) / np.maximum(size, 1.0)
        return pred, size, dem

    def _skyline(self, nlp: HorizonNLP, pred: np.ndarray) -> np.ndarray:
        """(H, K, 2N + 1) skyline coefficients of the NLP's UE columns ``pred`` (H, K, 3),
        recomputed only where a column moved since the last slot (static UEs: once)."""
        if self._skylines is None or self._skylines[0].shape != pred.shape:
            table = nlp.surrogate.skyline_inputs(pred)
        else:
            last, table = self._skylines
            moved = np.any(pred != last, axis=-1)
            table = table.copy()
            if moved.any():
                table[moved] = nlp.surrogate.skyline_inputs(pred[moved])
        self._skylines = (pred.copy(), table)
        return table

    def _separation_bounds(self, p0: np.ndarray) -> np.ndarray:
        """(pairs, H) separation lower bound per pair and step (relaxed if they start close)."""
        assert self._nlp is not None
        sep = (
            self.settings.separation_m + _SEPARATION_MARGIN_M
            if self.settings.separation_m > 0
            else 0.0
        )
        out = np.zeros((len(self._nlp.pairs), self.settings.horizon))
        step = self._config.step_m
        for p, (i, j) in enumerate(self._nlp.pairs):
            d0 = float(np.linalg.norm(p0[i] - p0[j]))
            out[p] = np.minimum(sep, d0 + step * np.arange(1, self.settings.horizon + 1))
        return out

    def _replan(
        self,
        state: PlannerState,
        p0: np.ndarray,
        ue_pred: np.ndarray,
        deadline_at: float = math.inf,
    ) -> np.ndarray:
        """Solve, score the candidates and fly the best, within ``deadline_at`` (a
        ``time.perf_counter()`` instant): see the class docstring for what it cuts.
        The first slot's solves ran in ``reset``, from the same state."""
        mask = np.asarray(state.ue_mask, bool)
        if not mask.any():  # nothing to serve
            hover_plan = np.repeat(p0[None], self.settings.horizon, axis=0)
            self._record(0.0, 0, "no_active_ues", "hover")
            self._plan = hover_plan[1:] if self.settings.horizon > 1 else None
            return np.zeros_like(p0)
        pending, self._pending = self._pending, None
        if pending is not None and pending.state_is(state):
            solved = pending.solved
        else:
            if pending is not None:  # not reset's state: plan this one from scratch
                self._first, self._lam, self._group_xy = True, None, None
            solved = self._solve(state, p0, ue_pred, mask, deadline_at)
        return self._decide(solved, p0, ue_pred, mask, deadline_at)

    def _solve(
        self,
        state: PlannerState,
        p0: np.ndarray,
        ue_pred: np.ndarray,
        mask: np.ndarray,
        deadline_at: float,
    ) -> _Solved:
        """Load the NLP with this slot and solve it from each start, until ``deadline_at``
        less the reserve for what follows (:meth:`_reserve_s`)."""
        cfg = self._config
        hover_plan = np.repeat(p0[None], self.settings.horizon, axis=0)
        if not self.settings.warm_start:  # cold reference: rebuild, solve from hover
            self._build(cfg, p0.shape[0], state.ue_positions_m.shape[0])
        nlp = self._nlp
        assert nlp is not None and self._projector is not None
        if self._traffic is None:
            demand = np.where(mask, cfg.traffic.demand_mean_bps, 0.0)
        else:  # one demand per UE in the NLP: its mean over the horizon's known ones
            demand = np.where(mask, self._traffic[0].mean(axis=0), 0.0)
        if nlp.grouped:  # the NLP sees G demand-weighted groups; the scores see every UE
            nlp_pred, nlp_active, nlp_demand = self._grouped(ue_pred, mask, demand)
        else:
            nlp_pred, nlp_active, nlp_demand = ue_pred, mask.astype(float), demand
        snr, se, served_mbs = nlp.surrogate.mbs_terms(nlp_pred, nlp_demand)
        nlp.set_parameters(
            p0,
            nlp_pred,
            nlp_active,
            nlp_demand,
            snr,
            se,
            served_mbs,
            self._separation_bounds(p0),
            self.settings.surrogate,
            norm_bps=float(demand.sum()) if nlp.grouped else None,
            energy_weight_bits_per_j=self.settings.energy_weight_bits_per_j,
            skyline=self._skyline(nlp, nlp_pred) if self.settings.map_aware else None,
        )
        previous = self._shifted_previous(p0)
        goal = self._goal(p0, ue_pred[-1], mask)
        line = _line(p0, goal, cfg.step_m, self.settings.horizon)
        if self._first or not self.settings.warm_start or self._lam is None:
            starts = self._starts(p0, goal) if self.settings.warm_start else [hover_plan]
            lam0 = None
        else:
            starts = [previous if previous is not None else hover_plan]
            lam0 = nlp.shift_duals(self._lam)
        out = _Solved(hover_plan, previous, goal, line)
        # the solves may run until the deadline less what must follow them (the scores of
        # every candidate, each plan estimated by its start, and the projections)
        fixed = [previous] if previous is not None else []
        fixed += [line] if self.settings.target_candidate else []
        stop_at = deadline_at - self._reserve_s([*starts, *fixed, hover_plan], goal)
        t0 = time.perf_counter()
        for start in starts:
            if time.perf_counter() >= stop_at:
                out.events.append("skipped")
                break
            plan, lam, info = nlp.solve(_untangle(start), lam0, stop_at=stop_at)
            out.iterations += int(info["iterations"])
            out.status = str(info["status"])
            if info.get("cut"):
                out.events.append("cut")
                if plan is not None:
                    out.cut_plans.append(self._feasible_plan(p0, plan))
            elif plan is not None:
                out.plans.append((plan, lam))
        out.solve_s = time.perf_counter() - t0
        self._first = False
        return out

    def _decide(
        self,
        solved: _Solved,
        p0: np.ndarray,
        ue_pred: np.ndarray,
        mask: np.ndarray,
        deadline_at: float,
    ) -> np.ndarray:
        """Score the candidates on the exact model and fly the best (or, when the scores
        would end after ``deadline_at``, the unscored step towards the KMeans targets)."""
        assert self._projector is not None
        plans, goal, status = solved.plans, solved.goal, solved.status
        # candidates: the optimizer's plans, the previous plan shifted, the KMeans line, hover
        cands: list[tuple[str, np.ndarray, np.ndarray | None]] = []
        for plan, lam in plans:
            cands.append(("plan", plan, lam))
        for plan in solved.cut_plans:
            cands.append(("iterate", plan, None))
        if solved.previous is not None:
            cands.append(("previous", solved.previous, None))
        if self.settings.target_candidate:
            cands.append(("target", solved.line, None))
        cands.append(("hover", solved.hover_plan, None))
        events = list(solved.events)
        if not plans:
            if events:
                status = f"deadline:{status}"
            else:
                self.stats["failures"] += 1
                status = f"fallback:{status}"
        t_post = time.perf_counter()
        # the solve kept a safety factor for this: here the estimate itself must fit
        need_s = self._reserve_s([c[1] for c in cands], goal, factor=1.0, margin_s=0.0)
        if t_post + need_s > deadline_at:
            events.append("unscored")
            move, choice = self._unscored_move(p0, solved.line, solved.hover_plan)
            if plans:  # the line's first step was flown: keep the converged duals
                self._lam = plans[0][1]
            self._record(solved.solve_s, solved.iterations, status, choice, events)
            return move
        firsts, feasible = [], []
        for _, plan, _ in cands:
            d = self._held(p0, self._projector.project(p0, plan[0] - p0))
            firsts.append(d)
            feasible.append(self._separated(p0, p0 + d))
        t_scores = time.perf_counter()
        scored = [
            np.concatenate([(p0 + d)[None], plan[1:]])
            for d, (_, plan, _) in zip(firsts, cands, strict=True)
        ]
        scores = self._exact_scores(scored, ue_pred, mask, goal, p0)
        t_scored = time.perf_counter()
        scores = np.where(feasible, scores, -np.inf)
        best = int(np.argmax(scores))  # first best: the optimizer wins ties
        if not np.isfinite(scores[best]):  # nothing separated (cannot happen for hover)
            best = len(cands) - 1
        choice, plan, lam = cands[best]
        best_lam = None
        if lam is not None:
            best_lam = lam
        elif plans:
            best_lam = plans[0][1]
        self._lam = best_lam if best_lam is not None else self._lam
        move = self._final_move(p0, plan[0] - p0, firsts[best])
        executed = np.concatenate([(p0 + move)[None], plan[1:]])
        self._plan = executed[1:] if self.settings.horizon > 1 else None
        # the costs the next slot's reserve is estimated from
        self._row_s = (t_scored - t_scores) / max(self._score_rows(scored, goal), 1)
        self._post_s = time.perf_counter() - t_post - (t_scored - t_scores)
        self._record(solved.solve_s, solved.iterations, status, choice, events)
        return move

    def _reserve_s(
        self,
        plans: list[np.ndarray],
        goal: np.ndarray,
        factor: float = _RESERVE_FACTOR,
        margin_s: float = _RESERVE_MARGIN_S,
    ) -> float:
        """Seconds to keep for scoring ``plans`` (each (H, M, 3)) and projecting the move:
        the last slot's costs (or those measured in ``reset``), times ``factor``, plus
        ``margin_s``; 0 without a deadline."""
        if not math.isfinite(self._deadline_s):
            return 0.0
        rows = self._score_rows(plans, goal)
        return factor * (rows * self._row_s + self._post_s) + margin_s

    def _score_rows(self, plans: list[np.ndarray], goal: np.ndarray) -> int:
        """Placements :meth:`_exact_scores` evaluates for ``plans`` (each (H, M, 3))."""
        s = self.settings
        h, big_l, n = s.scored_steps, s.continuation_slots, len(plans)
        if self._draws is not None:  # every slot its own draws: hover and line, L rows each
            return n * (h + 2 * big_l)
        if s.score_draws:
            return s.score_draws * n * (h + (1 + big_l if big_l else 0))
        rows = n * h
        if big_l:
            step = self._config.step_m
            rows += n + sum(_distinct_slots(_line(p[h - 1], goal, step, big_l)) for p in plans)
        return rows

    def _feasible_plan(self, p0: np.ndarray, plan: np.ndarray) -> np.ndarray:
        """``plan`` (H, M, 3), an iterate the deadline cut, made to meet C4/C5 step by step
        (each step shrunk into the ball and the zone by :func:`safe_displacement`)."""
        out = np.empty_like(plan)
        prev = p0
        for h in range(plan.shape[0]):
            prev = prev + safe_displacement(prev, plan[h] - prev, self._config)
            out[h] = prev
        return out

    def _unscored_move(
        self, p0: np.ndarray, line: np.ndarray, hover_plan: np.ndarray
    ) -> tuple[np.ndarray, str]:
        """The deadline's fallback: the first step of the straight flight to the KMeans
        targets ``line`` (H, M, 3), unscored, or hover if it breaks the separation."""
        assert self._projector is not None
        d = self._held(p0, self._projector.project(p0, line[0] - p0))
        if self._separated(p0, p0 + d):
            plan, choice = line, "target"
        else:
            d, plan, choice = np.zeros_like(p0), hover_plan, "hover"
        executed = np.concatenate([(p0 + d)[None], plan[1:]])
        self._plan = executed[1:] if self.settings.horizon > 1 else None
        return d, choice

    def _follow(self, p0: np.ndarray) -> np.ndarray:
        """Fly the next waypoint of the current plan (projected), or hover at its end."""
        assert self._projector is not None
        if self._plan is None or self._plan.shape[0] == 0:
            self._plan = None
            return np.zeros_like(p0)
        target = self._plan[0]
        d = self._held(p0, self._projector.project(p0, target - p0))
        if self._separated(p0, p0 + d):
            d = self._final_move(p0, target - p0, d)
        else:
            d = np.zeros_like(p0)
        self._plan = self._plan[1:] if self._plan.shape[0] > 1 else None
        return d

    def _final_move(self, p0: np.ndarray, target: np.ndarray, screened: np.ndarray) -> np.ndarray:
        """The flown displacement: the OSQP projection of ``target`` (``osqp_projection``),
        or ``screened`` (the fast projection the candidate was screened with) if the QP
        result were to break the separation the screened move kept."""
        assert self._projector is not None
        if not self.settings.osqp_projection:
            return screened
        d = self._held(p0, self._projector.solve_qp(p0, target))
        return d if self._separated(p0, p0 + d) else screened

    def _shifted_previous(self, p0: np.ndarray) -> np.ndarray | None:
        """The remaining previous plan, padded to H by hovering at its end."""
        if self._plan is None or self._plan.shape[0] == 0:
            return None
        rest = self._plan
        pad = np.repeat(rest[-1:], self.settings.horizon - rest.shape[0], axis=0)
        return np.concatenate([rest, pad]) if pad.size else rest.copy()

    def _starts(self, p0: np.ndarray, goal: np.ndarray) -> list[np.ndarray]:
        """Multi-start plans (H, M, 3): hover, straight to the KMeans targets, random headings."""
        cfg = self._config
        lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
        steps = cfg.step_m * np.arange(1, self.settings.horizon + 1, dtype=float)[:, None, None]
        starts = [
            np.repeat(p0[None], self.settings.horizon, axis=0),
            _line(p0, goal, cfg.step_m, self.settings.horizon),
        ]
        for _ in range(self.settings.n_random_starts):
            head = self._rng.normal(size=p0.shape)
            head /= np.maximum(np.linalg.norm(head, axis=1, keepdims=True), 1e-12)
            starts.append(np.clip(p0[None] + steps * head[None], lo, hi))
        return starts

    def _goal(self, p0: np.ndarray, ue_final: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(M, 3) KMeans targets of the UEs predicted at the horizon's end, one per MAP."""
        cfg = self._config
        targets = cluster_ues(ue_final[None], mask[None], cfg, self._rng)[0]
        return targets[assign_targets(p0[None], targets[None])[0]]

    def _held(self, p0: np.ndarray, d: np.ndarray) -> np.ndarray:
        """With ``map_aware``: ``d`` (M, 3) with the move of each MAP whose straight path
        meets a building set to 0, as the environment would hold it (a violation there);
        otherwise ``d`` itself. The candidates are scored, and flown, as they would end."""
        city = self._model.city
        if not self.settings.map_aware or city is None:
            return d
        clear = los_mask(city, p0, p0 + d)
        return d if clear.all() else np.where(clear[:, None], d, 0.0)

    def _separated(self, p_old: np.ndarray, p_new: np.ndarray) -> bool:
        """Every pair at least ``separation_m`` apart, or no closer than before."""
        if self.settings.separation_m <= 0 or p_new.shape[0] < 2:
            return True
        i, j = np.triu_indices(p_new.shape[0], 1)
        d_new = np.linalg.norm(p_new[i] - p_new[j], axis=1)
        d_old = np.linalg.norm(p_old[i] - p_old[j], axis=1)
        return bool(np.all((d_new >= self.settings.separation_m) | (d_new >= d_old)))

    def _exact_scores(
        self,
        plans: list[np.ndarray],
        ue_pred: np.ndarray,
        mask: np.ndarray,
        goal: np.ndarray,
        p0: np.ndarray | None = None,
    ) -> np.ndarray:
        """(N,) exact value of each plan (H, M, 3): horizon plus continuation.

        The discounted sum-rate over the first ``score_steps`` waypoints at the
        predicted UE positions, plus, from the last scored waypoint, the better
        of two base policies over ``continuation_slots`` more slots with the UEs
        held at their last prediction: hover there, or fly straight to the KMeans
        targets ``goal`` (M, 3). The continuation (a rollout of a base policy)
        is what lets a plan that leaves a poor local optimum beat one that stays.
        Rates are the mean channel's, or with ``score_draws`` the average over
        that many shadowing/fading draws (common to all plans), or, where the draws of
        the coming slots are known (the clairvoyant's ``true_draws``), the rate on those
        draws: :meth:`_scores_on_known_draws`.

        With the mean channel a placement's rate is a function of the placement
        alone, so the straight flight is scored only up to the slot where every
        MAP has arrived; that slot's rate stands for the rest (the same value,
        computed once: at scale the scores are most of a slot's cost).

        With ``energy_weight_bits_per_j`` > 0 each slot's rate is charged the exact
        propulsion energy (:func:`mapopt.energy.slot_energy_j`) of that slot's moves,
        from the current positions ``p0`` (M, 3) on, as ``weight x E / slot_duration_s``
        (bps) with the same discount (:meth:`_energy_costs_bps`); each base policy of
        the continuation pays its own (hover power, or the line's moves), so the better
        one is chosen net of energy. With weight 0 the scores are the rates alone.
        """
        h, big_l = self.settings.scored_steps, self.settings.continuation_slots
        cfg = self._config
        gamma = self.settings.discount
        n = len(plans)
        horizon = np.stack([p[:h] for p in plans])  # (N, h, M, 3)
        if self._draws is not None:
            return self._scores_on_known_draws(horizon, ue_pred, mask, goal, p0)
        hover_v = line_v = np.zeros(n)
        if self.settings.score_draws:  # per-slot draws: every slot is its own placement
            steps = np.arange(h)
            value = self._rates(horizon, ue_pred[:h], mask, steps) @ (gamma ** np.arange(h))
            if big_l:
                w_c = gamma ** np.arange(h, h + big_l)
                ue_end = ue_pred[h - 1][None]
                ends = horizon[:, -1]
                last = np.full(1, h - 1)
                hover_v = self._rates(ends[:, None], ue_end, mask, last)[:, 0] * w_c.sum()
                lines = np.stack([_line(e, goal, cfg.step_m, big_l) for e in ends])
                ue_line = np.repeat(ue_end, big_l, axis=0)
                line_v = self._rates(lines, ue_line, mask, np.full(big_l, h - 1)) @ w_c
            return self._net_of_energy(value, hover_v, line_v, horizon, goal, p0)
        # mean channel: one batch of the distinct placements, each at its UE positions
        maps = [horizon.reshape(n * h, *horizon.shape[2:])]
        ues = [np.broadcast_to(ue_pred[:h][None], (n, *ue_pred[:h].shape)).reshape(n * h, -1, 3)]
        line_rows: list[tuple[int, int]] = []  # (first row, distinct slots) per plan
        if big_l:
            ends = horizon[:, -1]
            maps.append(ends)  # the hover continuation
            row = n * h + n
            for e in ends:
                line = _line(e, goal, cfg.step_m, big_l)
                distinct = _distinct_slots(line)
                maps.append(line[:distinct])
                line_rows.append((row, distinct))
                row += distinct
            ues.append(np.broadcast_to(ue_pred[h - 1], (row - n * h, *ue_pred.shape[1:])))
        # the horizon step whose demand and mask each row is scored with (the continuation
        # holds the UEs at the last scored one, so its traffic too)
        held = sum(a.shape[0] for a in maps) - n * h
        steps = np.concatenate([np.tile(np.arange(h), n), np.full(held, h - 1)])
        rates = self._rates_flat(np.concatenate(maps), np.concatenate(ues), mask, steps)
        value = rates[: n * h].reshape(n, h) @ (gamma ** np.arange(h))
        if big_l:
            w_c = gamma ** np.arange(h, h + big_l)
            hover_v = rates[n * h : n * h + n] * w_c.sum()
            line_v = np.empty(n)
            for i, (row, distinct) in enumerate(line_rows):
                r = rates[row : row + distinct]
                line_v[i] = r[:-1] @ w_c[: distinct - 1] + r[-1] * w_c[distinct - 1 :].sum()
        return self._net_of_energy(value, hover_v, line_v, horizon, goal, p0)

    def _scores_on_known_draws(
        self,
        horizon: np.ndarray,
        ue_pred: np.ndarray,
        mask: np.ndarray,
        goal: np.ndarray,
        p0: np.ndarray | None,
    ) -> np.ndarray:
        """(N,) :meth:`_exact_scores` of the plans ``horizon`` (N, h, M, 3) on the known
        draws ``self._draws``: every scored slot, horizon and continuation, is evaluated on
        the draws of the slot it stands for (horizon step i: row i, the slot the MAPs arrive
        at waypoint i in; continuation slot j: row h + j), with the UEs and the traffic as
        in the mean-channel scores (held at the last scored step through the
        continuation). With per-slot draws a placement's rate is no longer one number, so
        hovering and the straight flight are scored slot by slot, all in one batch."""
        assert self._draws is not None
        h, big_l = self.settings.scored_steps, self.settings.continuation_slots
        gamma = self.settings.discount
        n = horizon.shape[0]
        maps = [horizon.reshape(n * h, *horizon.shape[2:])]
        ues = [np.tile(ue_pred[:h], (n, 1, 1))]
        steps = [np.tile(np.arange(h), n)]  # the traffic's horizon step of each row
        rows = [np.tile(np.arange(h), n)]  # its draws' row
        if big_l:
            ends = horizon[:, -1]  # (N, M, 3)
            hover = np.repeat(ends[:, None], big_l, axis=1)  # (N, L, M, 3)
            lines = np.stack([_line(e, goal, self._config.step_m, big_l) for e in ends])
            cont = np.concatenate([hover, lines])  # (2N, L, M, 3)
            maps.append(cont.reshape(2 * n * big_l, *cont.shape[2:]))
            ues.append(np.broadcast_to(ue_pred[h - 1], (2 * n * big_l, *ue_pred.shape[1:])))
            steps.append(np.full(2 * n * big_l, h - 1))
            rows.append(np.tile(np.arange(h, h + big_l), 2 * n))
        flat_steps, flat_rows = np.concatenate(steps), np.concatenate(rows)
        flat_ues = np.concatenate(ues)
        demand, active = self._traffic_rows(flat_steps, mask, flat_ues.shape[:2])
        draws = _take_draws(self._draws, flat_rows)
        state = self._model.evaluate(np.concatenate(maps), flat_ues, demand, active, draws)
        rates = state.sum_rate_bps
        value = rates[: n * h].reshape(n, h) @ (gamma ** np.arange(h))
        hover_v = line_v = np.zeros(n)
        if big_l:
            w_c = gamma ** np.arange(h, h + big_l)
            cont_v = rates[n * h :].reshape(2 * n, big_l) @ w_c
            hover_v, line_v = cont_v[:n], cont_v[n:]
        return self._net_of_energy(value, hover_v, line_v, horizon, goal, p0)

    def _net_of_energy(
        self,
        value: np.ndarray,
        hover_v: np.ndarray,
        line_v: np.ndarray,
        horizon: np.ndarray,
        goal: np.ndarray,
        p0: np.ndarray | None,
    ) -> np.ndarray:
        """(N,) horizon value plus the better continuation, each less its energy price.

        ``value``, ``hover_v``, ``line_v`` (N,) discounted rates (bps) of the horizon and
        of the two continuations (ignored without one); ``horizon`` (N, h, M, 3). With
        weight 0 nothing is charged and the arithmetic is the rates' alone.
        """
        if self.settings.energy_weight_bits_per_j > 0:
            if p0 is None:
                raise ValueError("p0 is needed to charge the energy of the first move")
            cost_h, cost_hover, cost_line = self._energy_costs_bps(horizon, goal, p0)
            value, hover_v, line_v = value - cost_h, hover_v - cost_hover, line_v - cost_line
        if self.settings.continuation_slots:
            value = value + np.maximum(hover_v, line_v)
        return value

    def _energy_costs_bps(
        self, horizon: np.ndarray, goal: np.ndarray, p0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Discounted energy prices (bps, ``weight x E / slot_duration_s``) of N plans.

        ``horizon`` (N, h, M, 3) the scored waypoints, flown from ``p0`` (M, 3); returns
        three (N,) arrays: the horizon's moves, then over ``continuation_slots`` from the
        last waypoint hovering (hover power every slot) and flying the straight line to
        ``goal`` (M, 3) (each slot's move, hover power once arrived). Exact law
        (:func:`mapopt.energy.slot_energy_j`, all MAPs summed).
        """
        s, cfg = self.settings, self._config
        dt, model = cfg.slot_duration_s, s.energy_model
        price = s.energy_weight_bits_per_j / dt  # bits/J over s: J per slot -> bps
        n, h = horizon.shape[:2]
        big_l, gamma = s.continuation_slots, s.discount
        path = np.concatenate([np.broadcast_to(p0, (n, 1, *p0.shape)), horizon], axis=1)
        cost_h = price * (energy.slot_energy_j(path, dt, model).sum(-1) @ gamma ** np.arange(h))
        if not big_l:
            return cost_h, np.zeros(n), np.zeros(n)
        w_c = gamma ** np.arange(h, h + big_l)
        ends = horizon[:, -1]  # (N, M, 3)
        hover_j = energy.slot_energy_j(np.stack([ends, ends], axis=1), dt, model)[:, 0]
        cost_hover = price * hover_j.sum(-1) * w_c.sum()
        lines = np.stack([_line(e, goal, cfg.step_m, big_l) for e in ends])  # (N, L, M, 3)
        line_j = energy.slot_energy_j(np.concatenate([ends[:, None], lines], axis=1), dt, model)
        cost_line = price * (line_j.sum(-1) @ w_c)
        return cost_h, cost_hover, cost_line

    def _traffic_rows(
        self, steps: np.ndarray | None, mask: np.ndarray, shape: tuple[int, int]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Demands and masks, each ``shape`` (R, K), of R scored rows, row r at horizon step
        ``steps[r]`` (0: the next slot): the mean demand and today's ``mask`` (K,) without
        foresight (or with ``steps`` None), else the known ones of that step."""
        if steps is None or self._traffic is None:
            demand = np.full(shape, self._config.traffic.demand_mean_bps)
            return demand, np.broadcast_to(mask, shape)
        known, active = self._traffic
        return known[steps], active[steps]

    def _rates_flat(
        self, maps: np.ndarray, ues: np.ndarray, mask: np.ndarray, steps: np.ndarray | None = None
    ) -> np.ndarray:
        """(N,) mean-channel sum-rate of N placements ``maps`` (N, M, 3), UEs ``ues`` (N, K, 3);
        ``steps`` (N,) the horizon step of each row, for its traffic (:meth:`_traffic_rows`)."""
        demand, active = self._traffic_rows(steps, mask, ues.shape[:2])
        state = self._model.evaluate(maps, ues, demand, active)
        return state.sum_rate_bps

    def _rates(
        self, maps: np.ndarray, ues: np.ndarray, mask: np.ndarray, steps: np.ndarray | None = None
    ) -> np.ndarray:
        """(N, T) exact sum-rate of N placements over T slots: ``maps`` (N, T, M, 3), ``ues``
        (T, K, 3), ``steps`` (T,) the horizon step of each slot, for its traffic; the mean over
        ``score_draws`` common channel draws (at least 1 draw)."""
        n, t, m = maps.shape[:3]
        s = max(self.settings.score_draws, 1)
        k = ues.shape[1]
        one = draw_channel(self._rng, t * s, k, m, self._config)  # indexed (slot, draw)
        draws = _tile_draws(one, n)
        flat_maps = np.repeat(maps, s, axis=1).reshape(n * t * s, m, 3)
        flat_ues = np.tile(np.repeat(ues, s, axis=0), (n, 1, 1))
        flat_steps = None if steps is None else np.tile(np.repeat(steps, s), n)
        demand, active = self._traffic_rows(flat_steps, mask, flat_ues.shape[:2])
        state = self._model.evaluate(flat_maps, flat_ues, demand, active, draws)
        return state.sum_rate_bps.reshape(n, t, s).mean(axis=2)

    def _record(
        self, solve_s: float, iters: int, status: str, choice: str, events: Sequence[str] = ()
    ) -> None:
        s = self.stats
        s["slot"].append(self._slot)
        s["solve_s"].append(solve_s)
        s["iterations"].append(iters)
        s["status"].append(status)
        s["choice"].append(choice)
        s["deadline"].append("+".join(events))
        s["deadline_hits"] += bool(events)


#: The clairvoyant's own defaults, over :class:`RecedingHorizonSettings`: a horizon of 15
#: (what the known future is worth grows with it: level with the causal planner at 5, 3 %
#: above it at 15 on the (3, 25) moving scenario; decisions about 2-3 times as long as at 5,
#: docs/optimality.md, "The offline planner") and no deadline (it is offline: its numbers
#: must not depend on the machine's load).
CLAIRVOYANT_DEFAULTS: Mapping[str, Any] = MappingProxyType({"horizon": 15, "deadline_s": math.inf})


class ClairvoyantPlanner(RecedingHorizonPlanner):
    """The receding horizon with perfect foresight: an offline planner, not a causal one.

    It is :class:`RecedingHorizonPlanner` whose prediction reads the episode's true future
    (:class:`mapopt.planning.EpisodeFuture`, which :func:`mapopt.planning.rollout` hands it
    through ``foresee`` before ``reset``) instead of extrapolating: the UE positions of the
    next H slots, their masks and demands (the NLP takes each UE's mean demand over the
    horizon; the exact scores each slot's demand and mask). With ``true_draws`` (the
    default) and a future that carries the channel draws (``EpisodeFuture.draws``:
    ``link.shadowing_correlation='independent'``), the candidates' exact scores are the
    rates on the true draws of the slots they score (the move planned at slot t on slot t's
    draws, those of the slot the MAPs arrive in), in place of the mean channel (and of
    ``score_draws``' random draws); the NLP keeps the surrogate, their expectation, either
    way. ``true_draws=False``, or a future without draws (``'distance'``, ``'field'``: the
    draws there depend on the paths flown), scores on the mean channel as the causal
    planner does. Its moves meet C4 and C5 as the causal planner's do, so its sum-rate is
    that of a feasible trajectory: an achievable value, at most the optimum and at most the
    certified bound U(t) (docs/optimality.md, "The offline planner").

    The settings are those of :class:`RecedingHorizonSettings` with
    :data:`CLAIRVOYANT_DEFAULTS` for the fields not given (a settings object given is used
    as it is); ``true_draws`` is the clairvoyant's own keyword, not a setting. ``reset``
    without a future, or with one of another episode, and ``act`` on a state that is not
    the foreseen episode's are refused (``ValueError``).

    true_draws: score candidates on the future's true channel draws, else the mean channel.

    >>> from mapopt import ScenarioConfig
    >>> from mapopt.planning import rollout
    >>> planner = ClairvoyantPlanner(horizon=2, n_random_starts=0)
    >>> planner.settings.deadline_s
    inf
    >>> run = rollout(planner, ScenarioConfig(), seed=0, steps=2)
    >>> int(run.violations.sum()), planner.deadline_hits, planner.scores_on_true_draws
    (0, 0, True)
    """

    name = "clairvoyant"
    #: its own keyword beside the settings' fields (``evaluation.policies`` reads it)
    option_constraints: dict[str, Constraint] = {"true_draws": Boolean()}

    def __init__(
        self,
        settings: RecedingHorizonSettings | None = None,
        *,
        true_draws: bool = True,
        **overrides: Any,
    ) -> None:
        defaults = {} if settings is not None else {
            k: v for k, v in CLAIRVOYANT_DEFAULTS.items() if k not in overrides
        }  # fmt: skip
        super().__init__(settings, **defaults, **overrides)
        # its defaults are not the caller's choice: the size rule may still change them
        self._named = self._named - set(defaults)
        #: score the candidates on the future's true channel draws where it carries them
        rule = self.option_constraints["true_draws"]
        self.true_draws: bool = validate("true_draws", true_draws, rule)
        self._future: EpisodeFuture | None = None

    @property
    def scores_on_true_draws(self) -> bool:
        """Whether the candidates are scored on the true channel draws: ``true_draws`` and
        a foreseen future that carries them (False before ``foresee``)."""
        return self.true_draws and self._future is not None and self._future.draws is not None

    def foresee(self, future: EpisodeFuture) -> None:
        """Take the coming episode's whole future (what :func:`mapopt.planning.rollout`
        calls before ``reset``)."""
        if not isinstance(future, EpisodeFuture):
            raise invalid_type(
                "future", future, "an EpisodeFuture (mapopt.planning.episode_future)"
            )
        self._future = future

    def _need_future(self, call: str) -> EpisodeFuture:
        if self._future is None:
            raise ValueError(
                f"ClairvoyantPlanner.{call} needs the episode's future: it is an offline "
                "planner; call foresee(mapopt.planning.episode_future(config, seed, steps)) "
                "first (mapopt.planning.rollout does)"
            )
        return self._future

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        """Start the foreseen episode (see :meth:`RecedingHorizonPlanner.reset`); refuses a
        start that is not the future's first row (a future of another seed or config)."""
        future = self._need_future("reset")
        check_reset(initial_state, rng)
        self._check_row(future, initial_state)
        super().reset(initial_state, rng)

    def act(self, state: PlannerState) -> np.ndarray:
        """Displacements (M, 3) for this slot, planned on the known future."""
        self._need_future("act")
        return super().act(state)

    @staticmethod
    def _check_row(future: EpisodeFuture, state: PlannerState) -> None:
        t = int(state.t)
        same = (
            0 <= t < future.steps
            and future.ue_positions_m.shape[1:] == np.shape(state.ue_positions_m)
            and np.array_equal(future.ue_positions_m[t], state.ue_positions_m, equal_nan=True)
            and np.array_equal(future.ue_mask[t], state.ue_mask)
        )
        if not same:
            raise ValueError(
                f"state (t={t}) is invalid: must be slot t of the foreseen episode (its UEs "
                f"as the future's row t; the future has seed={future.seed}, "
                f"{future.steps} slots): give foresee the future of this seed and config"
            )

    def _predict(self, state: PlannerState) -> np.ndarray:
        """(H, K, 3) the true UE positions of the next H slots (the last row repeated past the
        episode's end); sets their demands and masks for the NLP and the scores, and with
        :attr:`scores_on_true_draws` the channel draws of the next H + continuation_slots
        slots for the scores (past the end too the last slot's)."""
        future = self._need_future("act")
        self._check_row(future, state)
        t, h = int(state.t), self.settings.horizon
        rows = np.minimum(np.arange(t + 1, t + 1 + h), future.steps)  # position rows
        slots = np.minimum(np.arange(t, t + h), future.steps - 1)  # demand rows
        pred = np.array(future.ue_positions_m[rows], dtype=float)
        w = self._config.area_size_m
        park = np.array([w / 2.0, w / 2.0, self._config.link.ue_height_m])
        # inactive rows weigh 0, but NaN * 0 is NaN: park a non-finite placeholder
        pred = np.where(np.isfinite(pred), pred, park)
        self._traffic = (np.array(future.demand_bps[slots]), np.array(future.ue_mask[rows]))
        if self.scores_on_true_draws:
            assert future.draws is not None
            # the env draws after moving: the move made at slot t is scored on slot t's
            # draws (row t, with demand row t and position row t + 1), the next on t + 1's
            n_slots = h + self.settings.continuation_slots
            drawn = np.minimum(np.arange(t, t + n_slots), future.steps - 1)
            self._draws = _take_draws(future.draws, drawn)
        return pred


def _planner_signature(
    overrides: Mapping[str, Any] | None = None, extra: Mapping[str, Any] | None = None
) -> inspect.Signature:
    """``(settings=None, *, horizon=5, ...)``: the keywords the planner accepts, for
    ``help()`` and for the checks of policy strings (``**overrides`` would hide them);
    ``overrides``: defaults of a subclass that differ from the settings'; ``extra``: a
    subclass's own keywords and their defaults, first."""
    params = [inspect.Parameter("settings", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=None)]
    for name, default in (extra or {}).items():
        params.append(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default))
    for f in dataclasses.fields(RecedingHorizonSettings):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        default = (overrides or {}).get(f.name, default)
        params.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=default))
    return inspect.Signature(params)


RecedingHorizonPlanner.__signature__ = _planner_signature()  # type: ignore[attr-defined]
ClairvoyantPlanner.__signature__ = _planner_signature(  # type: ignore[attr-defined]
    CLAIRVOYANT_DEFAULTS, {"true_draws": True}
)


def _tile_draws(draws: ChannelDraws, reps: int) -> ChannelDraws:
    """The same channel draws for ``reps`` consecutive blocks of scenarios (common numbers)."""
    tiled = {}
    for f in dataclasses.fields(draws):
        v = getattr(draws, f.name)
        tiled[f.name] = None if v is None else np.tile(v, (reps,) + (1,) * (v.ndim - 1))
    return ChannelDraws(**tiled)


def _take_draws(draws: ChannelDraws, rows: np.ndarray) -> ChannelDraws:
    """The scenarios ``rows`` (R,) of ``draws``, in that order (a row may repeat)."""
    taken = {}
    for f in dataclasses.fields(draws):
        v = getattr(draws, f.name)
        taken[f.name] = None if v is None else v[rows]
    return ChannelDraws(**taken)


def _line(p0: np.ndarray, goal: np.ndarray, step_m: float, n: int) -> np.ndarray:
    """(n, M, 3) waypoints flying each MAP straight from ``p0`` to ``goal`` at ``step_m``, then
    hovering there (inside the zone when both ends are: the zone is convex)."""
    to_go = goal - p0
    dist = np.linalg.norm(to_go, axis=1, keepdims=True)
    unit = np.where(dist > 0, to_go / np.maximum(dist, 1e-300), 0.0)
    steps = step_m * np.arange(1, n + 1, dtype=float)[:, None, None]
    return p0[None] + np.minimum(steps, dist[None]) * unit[None]


def _distinct_slots(line: np.ndarray) -> int:
    """Slots of a straight flight ``line`` (n, M, 3) (:func:`_line`) up to the one where every
    MAP has arrived, that one included: the placements after it are that one's."""
    arrived = np.all(line == line[-1], axis=(1, 2))  # False..False, True..True
    return int(np.argmax(arrived)) + 1


def _build_key(config: ScenarioConfig, m: int, k: int, max_groups: int | None = None) -> tuple:
    """What the NLP depends on: the config less the fields it never reads, and the shapes
    (K UE slots, or ``max_groups`` columns when there are more slots than that).

    ``rollout`` sets ``episode_length_slots`` per call; mobility, reward and
    observation settings do not enter the NLP either, so they do not force a rebuild.
    """
    core = dataclasses.replace(
        config,
        episode_length_slots=1,
        mobility=MobilityConfig(max_ues=None),
        reward=RewardConfig(),
        observation=ObservationConfig(),
    )
    if max_groups is not None and k > max_groups:  # nor the UE count, once grouped
        return dataclasses.replace(core, n_ues=1), m, "groups", max_groups
    return core, m, k


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, G) squared distances of points ``a`` (N, d) to centres ``b`` (G, d)."""
    return (a * a).sum(1)[:, None] - 2.0 * a @ b.T + (b * b).sum(1)[None]


def _lloyd(xy: np.ndarray, g: int, init: np.ndarray | None, iterations: int) -> np.ndarray:
    """(g, 2) centroids of the points ``xy`` (N, 2): Lloyd iterations from ``init`` (None:
    farthest-point seeding from the point nearest the mean). Deterministic; an empty
    centre moves to the point farthest from its own centre; with no points, zeros."""
    if xy.shape[0] == 0:
        return np.zeros((g, 2)) if init is None else init
    if init is None:
        first = int(np.argmin(((xy - xy.mean(0)) ** 2).sum(1)))
        cent = np.empty((g, 2))
        cent[0] = xy[first]
        near = ((xy - cent[0]) ** 2).sum(1)
        for c in range(1, g):
            cent[c] = xy[int(np.argmax(near))]
            near = np.minimum(near, ((xy - cent[c]) ** 2).sum(1))
    else:
        cent = np.array(init, float)
    for _ in range(iterations):
        d2 = _sq_dist(xy, cent)
        label = np.argmin(d2, axis=1)
        size = np.bincount(label, minlength=g)
        for dim in range(2):
            s = np.bincount(label, weights=xy[:, dim], minlength=g)
            cent[:, dim] = np.where(size > 0, s / np.maximum(size, 1), cent[:, dim])
        empty = np.flatnonzero(size == 0)
        if empty.size:
            own = d2[np.arange(xy.shape[0]), label]
            far = np.argsort(own)[::-1][: empty.size]
            cent[empty[: far.size]] = xy[far]
    return cent


def _untangle(plan: np.ndarray) -> np.ndarray:
    """Nudge coinciding MAPs of a start apart: the separation's gradient vanishes there."""
    out = plan.copy()
    m = out.shape[1]
    for i in range(m):
        for j in range(i + 1, m):
            same = np.linalg.norm(out[:, i] - out[:, j], axis=1) < 1e-6
            out[same, j, 0] += 1e-3 * (j - i)
    return out


__all__ = [
    "CLAIRVOYANT_DEFAULTS",
    "CLIMB_SMOOTHING_MPS",
    "ClairvoyantPlanner",
    "SCALE_OPTIONS",
    "HorizonNLP",
    "RecedingHorizonPlanner",
    "RecedingHorizonSettings",
    "StepProjector",
    "safe_displacement",
]
