"""``mapopt robustness``: which of the paper's rankings and claims survive a more realistic model.

The ``extra`` part of :mod:`evaluation.reproduce` (the table of every planner on the long
moving experiment and the generalisation grid) runs under both presets of
:data:`mapopt.config.PRESETS`, ``paper`` and ``realistic``, with the same seed, sizes and
planners: each side is one resumable :func:`evaluation.reproduce.reproduce` in
``OUT/<preset>`` (``paper_dir`` reuses the sweeps of an existing paper reproduction: they
are resumed where they are, ``paper_dir/sweeps``, with ``paper_dir`` as their write root, and
no link is made). The
realistic side also runs DA-PPO retrained on that model (:data:`RETRAINED_POLICY`) when its
checkpoint is there; the shipped DA-PPO was trained on the paper's model only.

Then the two sides are compared, always on paired differences: run r of every planner
and preset has the same scenario seed (the harness's common random numbers), so each
comparison of two planners is the mean of their per-deployment differences, with its
95 % t interval (:func:`paired`).

* the planners side by side: sum-rate with 95 % CI, rank, realistic / paper;
* the orderings that flip (:func:`orderings`): a pair flips only when the interval of its
  paired difference excludes 0 under both presets, with opposite signs;
* the claims of the paper's Section IV (:data:`CLAIMS`), each a set of tests ``d > t`` on a
  paired per-deployment quantity ``d``: a test *holds* when its 95 % interval lies above
  ``t``, *does not hold* when it lies below, and is *not separable* otherwise; a claim holds
  when all its tests hold and fails when one fails (:func:`check_claim`);
* the grid: DA-PPO / centralized tau_c = 1 per cell under each preset;
* the figures ``figures/robustness_*.png`` (with their CSVs) of where an answer changes:
  per-planner sum-rates under both presets, the share of the UEs the planners leave to the
  MBS (1 - MAP coverage: runs store no per-tier rate, and the realistic model changes the
  MBS tier most, by sharing its band), the claims' margins and the grid's ratios.

``OUT/robustness.md`` (prose: ``robustness_template.md`` beside this module) and
``OUT/robustness.json`` hold the result; with ``doc_dir`` the page and its figures are also
written there (``mapopt robustness --doc``: ``docs/robustness.md``, ``docs/figures``).
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import math
import os
import shlex
import string
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from evaluation import reproduce as rep
from evaluation.cost import format_duration
from evaluation.harness import cores
from evaluation.policies import PolicyError, available, parse_policy
from evaluation.stats import FAILS, HOLDS, UNSEPARATED, Interval, interval, paired
from evaluation.store import config_to_json, dumps_json, load_run, loads_json
from evaluation.store import sweep_fingerprint as _fingerprint
from mapopt.storage import as_path, atomic_write, make_directory
from mapopt.units import BPS_PER_MBPS, MS_PER_S
from mapopt.validation import (
    Boolean,
    Constraint,
    InstanceOf,
    Optional,
    Options,
    Validated,
    Vector,
    invalid,
    validate,
)

SIDES = ("paper", "realistic")
"""The two presets compared, the paper's first."""
RETRAINED_POLICY = "da-ppo-realistic"
"""DA-PPO retrained on the realistic preset by the shipped ``da-ppo``'s recipe (link state,
moving training UEs, fine-tuned on the sum-rate alone, 18 sensed UEs:
``learned.policy.SHIPPED_COMMANDS``), drawn greedy as
the shipped ``da-ppo`` is (:data:`evaluation.reproduce.DEFAULT_DA_POLICY`)."""
MATCH_TOLERANCE = 0.02
"""Two sum-rates "match" (the paper's Fig. hist wording) within this fraction of the
reference; also the largest drop called "no drop" (Fig. moving_1000). Ours: the paper gives
no number."""
GRID_TOLERANCE = 0.10
"""DA-PPO "manages" a grid cell when within this fraction of centralized tau_c = 1 (ours)."""
LOAD_TRADE = (0.10, 0.30)
"""The paper's "about 20 %" less MAP load than tau_c = 1 (Fig. moving_1000), read as 10-30 %."""
NOT_APPLICABLE = "n/a"  # beside stats' HOLDS, FAILS and UNSEPARATED
FIGURES = ("robustness_planners", "robustness_claims", "robustness_grid")
"""Stems of the figures (PNG and CSV) in ``OUT/figures``."""
DOCS_DIR = Path(__file__).resolve().parents[1] / "docs"
"""Where ``--doc`` writes ``robustness.md`` and ``figures/robustness_*``."""

_PATH = InstanceOf((str, os.PathLike), "a path")


# -- settings ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobustnessSettings(Validated):
    """What ``mapopt robustness`` runs: reproduce's sizes, and where the paper side's sweeps are."""

    base: rep.Settings = field(default_factory=rep.Settings)
    """Sizes, seed, planners and jobs of both sides (its ``preset``, ``figures`` and
    ``extra_policies`` are set per side: :func:`side_settings`)."""
    paper_dir: str | None = None
    """An existing paper reproduction whose sweeps the paper side reuses (None: its own)."""
    retrained: str = RETRAINED_POLICY
    """The DA-PPO retrained on the realistic model, run on the realistic side when available."""

    _parameter_constraints: ClassVar[dict[str, Constraint]] = {
        "base": InstanceOf(rep.Settings),
        "paper_dir": Optional(_PATH),
        "retrained": InstanceOf(str, "a policy string"),
    }

    def _check(self) -> None:
        try:
            name = parse_policy(self.retrained).name
        except PolicyError as err:
            raise PolicyError(f"retrained: {err}") from None
        if name not in ("da-ppo", "da-ppo-realistic"):
            raise invalid("retrained", self.retrained, "a da-ppo or da-ppo-realistic policy")


def side_settings(rs: RobustnessSettings, preset: str, retrained: bool) -> rep.Settings:
    """Reproduce's settings of one side: the ``extra`` part under ``preset``; the realistic
    side also runs the retrained DA-PPO when ``retrained`` (it is available)."""
    validate("rs", rs, InstanceOf(RobustnessSettings))
    validate("preset", preset, Options(SIDES))
    retrained = validate("retrained", retrained, Boolean())
    extra = (rs.retrained,) if preset == "realistic" and retrained else ()
    return rs.base.replace(preset=preset, figures=("extra",), extra_policies=extra)


def side_dirs(rs: RobustnessSettings, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Where each side's sweeps are (the paper's: ``paper_dir`` when given)."""
    out = Path(out_dir)
    dirs = {preset: out / preset for preset in SIDES}
    if rs.paper_dir is not None:
        dirs["paper"] = Path(rs.paper_dir)
    return dirs


def retrained_status(rs: RobustnessSettings) -> str | None:
    """None when the retrained DA-PPO can be built now, else why not (one line). Options
    its planner does not take are an error (a ``PolicyError``), not a pending policy."""
    parse_policy(rs.retrained).check_options()
    return available([rs.retrained])[rs.retrained]


def check_paper_dir(rs: RobustnessSettings) -> None:
    """Refuse a ``paper_dir`` that is not a paper reproduction whose sweeps fit these sizes
    (a ``ValueError`` naming it), before any run."""
    if rs.paper_dir is None:
        return
    where = Path(rs.paper_dir)
    flag = f"--paper-dir {rs.paper_dir}"
    if not where.is_dir():
        raise ValueError(f"{flag}: no such directory")
    meta_path = where / "reproduce.json"
    try:
        meta = loads_json(meta_path.read_text())
        preset = meta["settings"].get("preset", rep.DEFAULT_PRESET)  # older: paper only
    except FileNotFoundError:
        raise ValueError(f"{flag}: not a mapopt reproduce output (no reproduce.json)") from None
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as err:
        raise ValueError(f"{flag}: unreadable reproduce.json ({err})") from None
    if preset != "paper":
        raise ValueError(f"{flag}: a reproduction of the {preset!r} preset, not 'paper'")
    for exp in rep.plan(side_settings(rs, "paper", False)):
        manifest = where / "sweeps" / exp.name / "sweep.json"
        if not manifest.is_file():
            continue  # not run there yet: it will be
        try:
            stored = loads_json(manifest.read_text()).get("fingerprint")
        except (OSError, ValueError, AttributeError):
            continue  # the sweep recomputes what it cannot read
        if stored is not None and stored != _fingerprint(exp.config, exp.seed, exp.steps):
            raise ValueError(
                f"{flag}: sweeps/{exp.name} holds another config, seed or slot count than "
                f"{exp.steps} slots with seed {exp.seed} (give the sizes it was run with)"
            )


# -- per-run data --------------------------------------------------------------------------


@dataclass(frozen=True)
class PerRun:
    """One planner's runs under one preset; row r is run r (scenario seed r for every planner)."""

    rate_mbps: np.ndarray
    """(N, T) sum-rate R(t)."""
    load: np.ndarray
    """(N, T) MAP load L(t), the mean over the MAPs."""
    coverage: np.ndarray
    """(N, T) share of the active UEs that a MAP serves (the rest are on the MBS)."""
    decision_ms: np.ndarray
    """(N,) mean wall time of one decision."""

    @property
    def sum_rate_mbps(self) -> np.ndarray:
        """(N,) time-averaged sum-rate of each run (the P1 objective)."""
        return self.rate_mbps.mean(axis=1)

    @property
    def mbs_share(self) -> np.ndarray:
        """(N,) share of the active UEs left to the MBS, time-averaged."""
        return 1.0 - self.coverage.mean(axis=1)


Cell = tuple[int, int, float]
"""A grid cell: (M, K, UE speed in m/s)."""


@dataclass(frozen=True)
class Side:
    """What one preset's reproduction gives the comparison."""

    preset: str
    planners: dict[str, PerRun]
    """Long moving experiment, by policy string, in the table's order."""
    grid: dict[Cell, dict[str, np.ndarray]]
    """Per cell: per policy string, (N,) time-averaged sum-rate of each run."""
    demand_mbps: float = float("nan")
    """Mean total demand of the long experiment (the bound no planner exceeds)."""
    config: dict[str, Any] = field(default_factory=dict)
    """The long experiment's config (:func:`evaluation.store.config_to_json`)."""


def _per_run(summary: Any, policy: str) -> PerRun:
    runs = [
        load_run(summary.out_dir, policy, r, config=summary.config) for r in range(summary.runs)
    ]
    return PerRun(
        rate_mbps=np.stack([a["sum_rate_bps"] for a in runs]) / BPS_PER_MBPS,
        load=np.stack([a["load"].mean(axis=1) for a in runs]),
        coverage=np.stack([a["coverage"] for a in runs]),
        decision_ms=np.array([a["decision_s"].mean() * MS_PER_S for a in runs]),
    )


def side_from(result: rep.Reproduction) -> Side:
    """The :class:`Side` of a finished ``extra`` reproduction (reads its stored runs)."""
    s, done = result.settings, result.summaries
    long = done[rep.LONG_SWEEP]
    grid: dict[Cell, dict[str, np.ndarray]] = {}
    for v in s.grid_speeds:
        for m in s.grid_maps:
            for k in s.grid_ues:
                cell = done[rep.grid_name(m, k, float(v))]
                grid[(m, k, float(v))] = {
                    p: np.asarray(sc.per_run_sum_rate_mbps) for p, sc in cell.policies.items()
                }
    return Side(
        preset=s.preset,
        planners={p: _per_run(long, p) for p in long.policies},
        grid=grid,
        demand_mbps=next(iter(long.policies.values())).demand_mbps,
        config=config_to_json(long.config),
    )


# -- paired statistics: Interval, interval and paired (evaluation.harness) ----------------


def ranking(side: Side) -> list[str]:
    """The planners by mean sum-rate, best first."""
    return sorted(side.planners, key=lambda p: -float(side.planners[p].sum_rate_mbps.mean()))


@dataclass(frozen=True)
class Ordering:
    """R(first) - R(second), paired per deployment, under each preset."""

    first: str
    second: str
    paper: Interval
    realistic: Interval

    @property
    def flipped(self) -> bool:
        """Separated under both presets, with opposite signs: the rule of a flip."""
        return self.paper.sign * self.realistic.sign == -1

    @property
    def weakened(self) -> bool:
        """Separated under exactly one preset (a change short of a flip)."""
        return (self.paper.sign == 0) != (self.realistic.sign == 0)


def orderings(paper: Side, realistic: Side) -> list[Ordering]:
    """Every pair of planners run under both presets, ``first`` ahead under the paper's."""
    common = [p for p in ranking(paper) if p in realistic.planners]
    out = []
    for i, a in enumerate(common):
        for b in common[i + 1 :]:
            out.append(
                Ordering(
                    a,
                    b,
                    paired(paper.planners[a].sum_rate_mbps, paper.planners[b].sum_rate_mbps),
                    paired(
                        realistic.planners[a].sum_rate_mbps, realistic.planners[b].sum_rate_mbps
                    ),
                )
            )
    return out


def kendall_tau(paper: Side, realistic: Side) -> float:
    """Kendall's tau between the two rankings of the planners both presets ran."""
    from scipy import stats

    common = [p for p in paper.planners if p in realistic.planners]
    if len(common) < 2:
        return float("nan")
    a = [float(paper.planners[p].sum_rate_mbps.mean()) for p in common]
    b = [float(realistic.planners[p].sum_rate_mbps.mean()) for p in common]
    return float(stats.kendalltau(a, b).statistic)


# -- claims --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Test:
    """One check ``d > threshold`` (or ``d < threshold``) of a claim, ``d`` a paired
    per-run quantity."""

    label: str
    diff: Interval
    threshold: float
    scale: float
    """A positive reference (e.g. the compared planner's mean) for margins in per cent."""
    unit: str = "Mbps"
    """Of ``diff``; ``""`` for a fraction (shown in per cent)."""
    planners: tuple[str, ...] = ()
    """The policies it compares (for the lines that say why an answer changed)."""
    above: bool = True
    """The claim is ``d > threshold``; False: ``d < threshold``."""

    def margins(self) -> tuple[float, float, float]:
        """(low, mean, high) of the claim's side of the threshold: ``d - threshold`` (its
        negative when ``above`` is False) with the 95 % interval; NaN ends without one."""
        sign = 1.0 if self.above else -1.0
        mid = sign * (self.diff.mean - self.threshold)
        if not math.isfinite(self.diff.ci95):
            return math.nan, mid, math.nan
        return mid - self.diff.ci95, mid, mid + self.diff.ci95

    @property
    def verdict(self) -> str:
        low, _, high = self.margins()
        return HOLDS if low > 0 else FAILS if high < 0 else UNSEPARATED

    def margin_pct(self) -> tuple[float, float, float]:
        """:meth:`margins` in per cent of ``scale``."""
        return tuple(100.0 * x / self.scale for x in self.margins())  # type: ignore[return-value]

    def describe(self) -> str:
        d, op = self.diff, ">" if self.above else "<"
        ci = "n/a" if not math.isfinite(d.ci95) else None
        if not self.unit:  # a fraction, in per cent
            amount = f"{100 * d.mean:+.1f} ± {ci or f'{100 * d.ci95:.1f}'} %"
            return f"{self.label}: {amount}, needs {op} {100 * self.threshold:+.0f} %"
        n = _digits(max(abs(d.mean), d.ci95 if math.isfinite(d.ci95) else 0.0))
        amount = f"{d.mean:+.{n}f} ± {ci or f'{d.ci95:.{n}f}'}"
        rel = f" ({100 * d.mean / self.scale:+.1f} %)" if self.scale > 0 else ""
        if self.threshold == 0:
            need = f"{op} 0"
        else:
            need = f"{op} {100 * self.threshold / self.scale:+.0f} %"
        return f"{self.label}: {amount} {self.unit}{rel}, needs {need}"


def _pct(fraction: float, digits: int = 0) -> str:
    """A fraction in per cent, with the space of the rest of the project's prose.

    >>> _pct(0.02), _pct(0.1234, 1)
    ('2 %', '12.3 %')
    """
    return f"{100 * fraction:.{digits}f} %"


def _digits(x: float) -> int:
    """Decimals that show a number to about 3 significant digits (at least none)."""
    if not math.isfinite(x) or x == 0:
        return 0
    return max(0, 2 - int(math.floor(math.log10(abs(x)))))


@dataclass(frozen=True)
class Roles:
    """The planners a claim speaks of, under one column of the claims table."""

    da: str
    sa: str
    retrained: bool = False
    """The DA-PPO is the retrained one (claims about SA-PPO then compare unlike training)."""


@dataclass(frozen=True)
class Claim:
    """A claim of the paper's Section IV, as the tests that decide it."""

    key: str
    source: str
    """Where the paper makes it (figure label and paragraph of Section IV)."""
    statement: str
    """The claim in our words, with its tolerance."""
    tests: Callable[[Side, Roles], list[Test]]
    uses_da: bool = True
    """It involves DA-PPO (so the retrained column checks it again)."""
    uses_sa: bool = False


def _c(tau_c: int) -> str:
    return rep.centralized_policy(tau_c)


def short(policy: str) -> str:
    """A short name for tests and figures: ``τc = 200``, ``DA-PPO (sampled)``."""
    try:
        spec = parse_policy(policy)
    except PolicyError:  # a name of no planner (synthetic sides): itself
        return policy
    if spec.name == "centralized":
        return f"τc = {int(spec.options.get('tau_c', 1))}"
    return rep.label(policy)


def _rates(side: Side, policy: str) -> np.ndarray:
    return side.planners[policy].sum_rate_mbps


def _order(side: Side, a: str, b: str, frac: float = 0.0, ref: str | None = None) -> Test:
    """R(a) - R(b) > frac * mean R(ref) (ref: b)."""
    scale = float(_rates(side, b if ref is None else ref).mean())
    diff = paired(_rates(side, a), _rates(side, b))
    return Test(f"{short(a)} − {short(b)}", diff, frac * scale, scale, planners=(a, b))


def _windows(steps: int) -> dict[str, tuple[int, int]]:
    """Slot windows of the time claims, as in reproduce's phase lines: the settled phase
    from slot 100 (a third of shorter runs), split at the middle; slots 20-39 (the paper's
    "after about 30 slots", scaled down for short runs); the load from slot 50."""
    start = rep.settled_start(steps)
    mid = max(start + 1, steps // 2)
    early = (min(20, steps // 6), max(min(40, steps // 3), min(20, steps // 6) + 1))
    return {
        "settled": (start, steps),
        "first_half": (start, mid),
        "second_half": (mid, steps),
        "early": early,
        "load": (min(50, steps // 3), steps),
    }


def _window_mean(x: np.ndarray, window: tuple[int, int]) -> np.ndarray:
    a, b = window
    return x[:, a:b].mean(axis=1)


def _tau1_best(side: Side, roles: Roles) -> list[Test]:
    return [_order(side, _c(1), _c(t)) for t in rep.TAU_VALUES[1:]]


def _tau_monotone(side: Side, roles: Roles) -> list[Test]:
    taus = rep.TAU_VALUES
    return [_order(side, _c(a), _c(b)) for a, b in zip(taus, taus[1:], strict=False)]


def _tau10_needed(side: Side, roles: Roles) -> list[Test]:
    return [
        _order(side, _c(10), roles.da, -MATCH_TOLERANCE, ref=roles.da),
        _order(side, roles.da, _c(50), MATCH_TOLERANCE, ref=roles.da),
    ]


def _tau1_costly(side: Side, roles: Roles) -> list[Test]:
    da, c1 = side.planners[roles.da], side.planners[_c(1)]
    cost = Test(
        f"{short(_c(1))} − {short(roles.da)}, ms per decision",
        paired(c1.decision_ms, da.decision_ms),
        0.0,
        float(da.decision_ms.mean()) or 1.0,
        "ms",
        (_c(1), roles.da),
    )
    return [_order(side, _c(1), roles.da, -MATCH_TOLERANCE, ref=roles.da), cost]


def _da_reaches_tau1(side: Side, roles: Roles) -> list[Test]:
    return [_order(side, roles.da, _c(1), -MATCH_TOLERANCE)]


def _da_beats_tau200(side: Side, roles: Roles) -> list[Test]:
    return [_order(side, roles.da, _c(200))]


def _tau200_drops(side: Side, roles: Roles) -> list[Test]:
    rate = side.planners[_c(200)].rate_mbps
    w = _windows(rate.shape[1])
    early, settled = _window_mean(rate, w["early"]), _window_mean(rate, w["settled"])
    label = (
        f"{short(_c(200))}: slots {w['early'][0]}-{w['early'][1] - 1} − "
        f"slots {w['settled'][0]}-{w['settled'][1] - 1}"
    )
    return [Test(label, paired(early, settled), 0.0, float(settled.mean()), planners=(_c(200),))]


def _da_no_drop(side: Side, roles: Roles) -> list[Test]:
    rate = side.planners[roles.da].rate_mbps
    w = _windows(rate.shape[1])
    first, second = _window_mean(rate, w["first_half"]), _window_mean(rate, w["second_half"])
    scale = float(first.mean())
    label = (
        f"{short(roles.da)}: slots {w['second_half'][0]}-{w['second_half'][1] - 1} − "
        f"slots {w['first_half'][0]}-{w['first_half'][1] - 1}"
    )
    diff = paired(second, first)
    return [Test(label, diff, -MATCH_TOLERANCE * scale, scale, planners=(roles.da,))]


def _da_load_trade(side: Side, roles: Roles) -> list[Test]:
    window = _windows(side.planners[roles.da].load.shape[1])["load"]
    da = _window_mean(side.planners[roles.da].load, window)
    c1 = _window_mean(side.planners[_c(1)].load, window)
    with np.errstate(divide="ignore", invalid="ignore"):
        less = np.where(c1 > 0, 1.0 - da / c1, np.nan)  # the share of tau_c = 1's load given up
    iv = interval(less)
    label = f"{short(roles.da)}: share of {short(_c(1))}'s MAP load given up"
    low, high = LOAD_TRADE
    both = (roles.da, _c(1))
    return [
        Test(label, iv, low, 1.0, "", both),
        Test(label, iv, high, 1.0, "", both, above=False),
    ]


def _sa_below_da(side: Side, roles: Roles) -> list[Test]:
    return [_order(side, roles.da, roles.sa)]


def _grid_tests(side: Side, roles: Roles, other: str, frac: float) -> list[Test]:
    out = []
    for (m, k, v), cell in side.grid.items():
        if roles.da not in cell:
            continue
        scale = float(cell[other].mean())
        t = Test(
            f"M = {m}, K = {k}, {v:g} m/s: {short(roles.da)} − {short(other)}",
            paired(cell[roles.da], cell[other]),
            frac * scale,
            scale,
            planners=(roles.da, other),
        )
        out.append(t)
    return out


def _grid_beats_hover(side: Side, roles: Roles) -> list[Test]:
    return _grid_tests(side, roles, "hover", 0.0)


def _grid_near_tau1(side: Side, roles: Roles) -> list[Test]:
    return _grid_tests(side, roles, _c(1), -GRID_TOLERANCE)


CLAIMS: tuple[Claim, ...] = (
    Claim(
        "tau1_best",
        "Fig. moving_1000 and Fig. hist (Sec. IV, robustness to dynamic networks; trade-off "
        "on clustering)",
        "the centralized benchmark is best when it re-clusters every slot: τc = 1 beats "
        "every longer τc",
        _tau1_best,
        uses_da=False,
    ),
    Claim(
        "tau_monotone",
        "Fig. hist (Sec. IV, trade-off on clustering)",
        "the benchmark depends strongly on τc: its sum-rate falls with each longer τc",
        _tau_monotone,
        uses_da=False,
    ),
    Claim(
        "tau10_needed",
        "Fig. hist (Sec. IV, trade-off on clustering)",
        f"the benchmark needs τc = 10 to match DA-PPO: τc = 10 within {_pct(MATCH_TOLERANCE)} "
        f"of DA-PPO or above, τc = 50 more than {_pct(MATCH_TOLERANCE)} below",
        _tau10_needed,
    ),
    Claim(
        "tau1_costly",
        "Fig. moving_1000 (Sec. IV, robustness to dynamic networks)",
        f"τc = 1 is attractive (within {_pct(MATCH_TOLERANCE)} of DA-PPO or above) at a higher "
        "compute cost per decision",
        _tau1_costly,
    ),
    Claim(
        "da_reaches_tau1",
        "issue 12's question, not a claim of the paper (its Fig. moving_1000 has τc = 1 ahead)",
        f"DA-PPO reaches τc = 1 on moving UEs (within {_pct(MATCH_TOLERANCE)} or above)",
        _da_reaches_tau1,
    ),
    Claim(
        "da_beats_tau200",
        "Fig. static_200 (moving UEs) and Fig. moving_1000 (Sec. IV)",
        "DA-PPO beats the benchmark with τc = 200 on moving UEs",
        _da_beats_tau200,
    ),
    Claim(
        "tau200_drops",
        "Fig. moving_1000 (Sec. IV, robustness to dynamic networks)",
        "with τc = 200 the benchmark drops after about 30 slots: its rate around slot 30 "
        "is above its settled rate",
        _tau200_drops,
        uses_da=False,
    ),
    Claim(
        "da_no_drop",
        "Fig. moving_1000 (Sec. IV, robustness to dynamic networks)",
        f"DA-PPO keeps its sum-rate over the long run: the second half of the settled phase "
        f"within {_pct(MATCH_TOLERANCE)} of the first or above",
        _da_no_drop,
    ),
    Claim(
        "da_load_trade",
        "Fig. moving_1000 (Sec. IV, robustness to dynamic networks)",
        f"DA-PPO gives up about 20 % of the MAP load of τc = 1 (read as "
        f"{_pct(LOAD_TRADE[0])} to {_pct(LOAD_TRADE[1])})",
        _da_load_trade,
    ),
    Claim(
        "sa_below_da",
        "Fig. reward2 and its paragraph (Sec. IV, learning convergence; Sec. III)",
        "SA-PPO, without cooperation between MAPs, gets less sum-rate than DA-PPO",
        _sa_below_da,
        uses_sa=True,
    ),
    Claim(
        "grid_beats_hover",
        "Sec. V (other scenarios without re-training), checked on reproduce's grid",
        "DA-PPO beats hovering MAPs on every cell of the generalisation grid",
        _grid_beats_hover,
    ),
    Claim(
        "grid_near_tau1",
        "Sec. V (other scenarios without re-training), checked on reproduce's grid",
        f"DA-PPO stays within {_pct(GRID_TOLERANCE)} of τc = 1 (or above) on every grid cell",
        _grid_near_tau1,
    ),
)
"""The claims checked, in the order of Section IV. Not checked here (they need figures 3
and 4's sweeps, which the robustness run does not repeat; see docs/results.md): the learning
curves of Fig. reward2, and the static-UE match and 10-slot negotiation of Fig. static_200."""


@dataclass(frozen=True)
class ClaimResult:
    claim: Claim
    column: str
    tests: tuple[Test, ...]
    verdict: str

    @property
    def deciding(self) -> Test | None:
        """The test that decides the verdict: the clearest failure, else the closest call."""
        if not self.tests:
            return None
        failing = [t for t in self.tests if t.verdict == FAILS]
        if failing:
            return min(failing, key=lambda t: t.margin_pct()[2])
        return min(self.tests, key=lambda t: _nan_last(t.margin_pct()[0]))

    def describe(self) -> str:
        """The cell of the claims table: verdict, deciding test, how many tests hold."""
        if self.verdict == NOT_APPLICABLE or self.deciding is None:
            return NOT_APPLICABLE
        n = len(self.tests)
        held = sum(t.verdict == HOLDS for t in self.tests)
        count = f" ({held} of {n} tests hold)" if n > 1 else ""
        return f"**{self.verdict}**{count}; {self.deciding.describe()}"


def _nan_last(x: float) -> float:
    return x if math.isfinite(x) else -math.inf


_VERDICTS = Vector(None, Options((HOLDS, FAILS, UNSEPARATED, NOT_APPLICABLE)))


def combine(verdicts: Sequence[str]) -> str:
    """A claim's verdict from its tests': one failure fails it, all must hold for it to hold."""
    verdicts = validate("verdicts", verdicts, _VERDICTS)
    if not verdicts:
        return NOT_APPLICABLE
    if FAILS in verdicts:
        return FAILS
    return HOLDS if all(v == HOLDS for v in verdicts) else UNSEPARATED


def check_claim(claim: Claim, side: Side, roles: Roles, column: str) -> ClaimResult:
    """The claim's tests under one column; n/a where a planner it needs was not run, or
    where it compares SA-PPO with a DA-PPO trained on another model."""
    if claim.uses_sa and roles.retrained:
        return ClaimResult(claim, column, (), NOT_APPLICABLE)
    try:
        tests = tuple(claim.tests(side, roles))
    except KeyError:  # a planner of the claim is not in this side's sweeps
        return ClaimResult(claim, column, (), NOT_APPLICABLE)
    return ClaimResult(claim, column, tests, combine([t.verdict for t in tests]))


@dataclass(frozen=True)
class Column:
    """One column of the claims table: a preset and the DA-PPO checked there."""

    key: str
    title: str
    side: str
    roles: Roles


def columns(s: rep.Settings, retrained: str | None) -> list[Column]:
    """paper (shipped DA-PPO), realistic (shipped), and realistic (retrained) when run."""
    shipped = Roles(s.da_policy, s.sa_policy)
    out = [
        Column("paper", "paper", "paper", shipped),
        Column("realistic", "realistic, DA-PPO as shipped", "realistic", shipped),
    ]
    if retrained is not None:
        roles = Roles(retrained, s.sa_policy, retrained=True)
        out.append(Column("retrained", "realistic, DA-PPO retrained", "realistic", roles))
    return out


def check_claims(
    sides: dict[str, Side], cols: Sequence[Column]
) -> dict[str, dict[str, ClaimResult]]:
    """claim key -> column key -> result (the retrained column only for claims on DA-PPO)."""
    out: dict[str, dict[str, ClaimResult]] = {}
    for claim in CLAIMS:
        row = {}
        for col in cols:
            if col.roles.retrained and not claim.uses_da:
                continue  # the same numbers as the shipped column
            row[col.key] = check_claim(claim, sides[col.side], col.roles, col.key)
        out[claim.key] = row
    return out


# -- markdown ------------------------------------------------------------------------------


@functools.cache
def template() -> dict[str, string.Template]:
    """The blocks of ``robustness_template.md``, by name (as reproduce's report template)."""
    return rep.template_blocks("robustness_template.md")


def _block(name: str, **fields: Any) -> str:
    return template()[name].substitute(fields)


def _rate_text(iv: Interval) -> str:
    ci = "n/a" if not math.isfinite(iv.ci95) else f"{iv.ci95:.0f}"
    return f"{iv.mean:.0f} ± {ci}"


def planners_table(paper: Side, realistic: Side) -> str:
    """(a): every planner, sum-rate [Mbps] with CI and rank under each preset, and the ratio."""
    order = [*paper.planners, *(p for p in realistic.planners if p not in paper.planners)]
    rank = {
        name: {p: i + 1 for i, p in enumerate(ranking(side))}
        for name, side in (("paper", paper), ("realistic", realistic))
    }
    lines = [
        "| planner | policy string | paper R [Mbps] | rank | realistic R [Mbps] | rank "
        "| realistic / paper | UEs on the MBS, paper → realistic |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for p in order:
        cells = []
        for name, side in (("paper", paper), ("realistic", realistic)):
            if p in side.planners:
                cells += [_rate_text(interval(side.planners[p].sum_rate_mbps)), str(rank[name][p])]
            else:
                cells += ["not run", ""]
        ratio, mbs = "", ""
        if p in paper.planners and p in realistic.planners:
            a = float(paper.planners[p].sum_rate_mbps.mean())
            b = float(realistic.planners[p].sum_rate_mbps.mean())
            ratio = f"{b / a:.3f}" if a > 0 else "n/a"
            pa, pb = (float(s.planners[p].mbs_share.mean()) for s in (paper, realistic))
            mbs = f"{_pct(pa, 1)} → {_pct(pb, 1)}"
        elif p in realistic.planners:
            mbs = f"{_pct(float(realistic.planners[p].mbs_share.mean()), 1)}"
        lines.append(f"| {rep.label(p)} | `{p}` | " + " | ".join(cells) + f" | {ratio} | {mbs} |")
    demand = [f"{s.demand_mbps:.0f}" for s in (paper, realistic)]
    lines.append(f"| {rep.DEMAND_LABEL} | | {demand[0]} | | {demand[1]} | | | |")
    return "\n".join(lines)


def _ranking_line(side: Side) -> str:
    return ", ".join(f"{i + 1}. {short(p)}" for i, p in enumerate(ranking(side)))


def _diff_text(iv: Interval) -> str:
    ci = "n/a" if not math.isfinite(iv.ci95) else f"{iv.ci95:.0f}"
    return f"{iv.mean:+.0f} ± {ci} Mbps"


def flips_markdown(orders: Sequence[Ordering], paper: Side, realistic: Side) -> str:
    """(b): the flips and the changes short of a flip, each with both paired differences and
    the planners' share of UEs left to the MBS (the tier the realistic model changes most)."""

    def line(o: Ordering) -> str:
        why = "; ".join(
            f"{short(p)}: realistic / paper {_ratio(paper, realistic, p):.2f}, UEs on the MBS "
            f"{_pct(float(paper.planners[p].mbs_share.mean()), 1)} → "
            f"{_pct(float(realistic.planners[p].mbs_share.mean()), 1)}"
            for p in (o.first, o.second)
        )
        return (
            f"- {short(o.first)} − {short(o.second)}: paper {_diff_text(o.paper)}, realistic "
            f"{_diff_text(o.realistic)} ({why})"
        )

    flipped = [o for o in orders if o.flipped]
    weakened = [o for o in orders if o.weakened]
    parts = [_block("flips_head", n=len(flipped), pairs=len(orders))]
    parts += [line(o) for o in flipped]
    if weakened:
        parts.append("")
        parts.append(_block("weakened_head", n=len(weakened)))
        parts += [line(o) for o in weakened]
    return "\n".join(parts)


def _ratio(paper: Side, realistic: Side, policy: str) -> float:
    a = float(paper.planners[policy].sum_rate_mbps.mean())
    return float(realistic.planners[policy].sum_rate_mbps.mean()) / a if a > 0 else math.nan


def claims_markdown(results: dict[str, dict[str, ClaimResult]], cols: Sequence[Column]) -> str:
    """(c): one row per claim, one cell per column (verdict and the test that decides it)."""
    head = "| claim | paper's source | " + " | ".join(c.title for c in cols) + " |"
    lines = [head, "|---|---|" + "---|" * len(cols)]
    by_key = {c.key: c for c in CLAIMS}
    for key, row in results.items():
        claim = by_key[key]
        cells = []
        for col in cols:
            result = row.get(col.key)
            if result is None:
                cells.append("as shipped (no DA-PPO in it)")
            else:
                cells.append(result.describe())
        lines.append(f"| `{key}`: {claim.statement} | {claim.source} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def changed_claims(results: dict[str, dict[str, ClaimResult]]) -> list[str]:
    """Claims whose verdict differs between the paper and the realistic (shipped) column."""
    return [
        key
        for key, row in results.items()
        if "paper" in row
        and "realistic" in row
        and row["paper"].verdict != row["realistic"].verdict
    ]


def grid_rows(sides: dict[str, Side], cols: Sequence[Column]) -> list[dict[str, Any]]:
    """(d): per cell and column, DA-PPO / centralized tau_c = 1 (ratio of the means) and the
    half-width of the paired difference's interval over tau_c = 1's mean."""
    cells = list(sides["paper"].grid)
    for cell in sides["realistic"].grid:
        if cell not in cells:
            cells.append(cell)
    rows = []
    for cell in cells:
        for col in cols:
            data = sides[col.side].grid.get(cell, {})
            if col.roles.da not in data or _c(1) not in data:
                continue
            base = float(data[_c(1)].mean())
            diff = paired(data[col.roles.da], data[_c(1)])
            ratio = 1.0 + diff.mean / base if base > 0 else math.nan
            half = diff.ci95 / base if base > 0 else math.nan
            rows.append(
                {
                    "maps": cell[0],
                    "ues": cell[1],
                    "speed_mps": cell[2],
                    "column": col.key,
                    "policy": col.roles.da,
                    "ratio_to_centralized": ratio,
                    "ratio_ci95": half,
                    "runs": diff.n,
                }
            )
    return rows


def grid_markdown(rows: Sequence[dict[str, Any]], cols: Sequence[Column]) -> str:
    head = "| M | K | UE speed | " + " | ".join(f"{c.title}: DA-PPO / τc = 1" for c in cols)
    lines = [head + " |", "|---:|---:|---:|" + "---:|" * len(cols)]
    cells: dict[Cell, dict[str, dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault((r["maps"], r["ues"], r["speed_mps"]), {})[r["column"]] = r
    for (m, k, v), by_col in cells.items():
        values = []
        for c in cols:
            r = by_col.get(c.key)
            if r is None:
                values.append("not run")
            else:
                ci = "" if not math.isfinite(r["ratio_ci95"]) else f" ± {r['ratio_ci95']:.2f}"
                values.append(f"{r['ratio_to_centralized']:.2f}{ci}")
        lines.append(f"| {m} | {k} | {v:g} m/s | " + " | ".join(values) + " |")
    return "\n".join(lines)


def config_changes(paper: dict[str, Any], realistic: dict[str, Any]) -> list[str]:
    """``key: paper -> realistic`` for every config entry that differs (dotted keys)."""

    def flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    a, b = flat(paper), flat(realistic)
    return [
        f"`{k}`: {a.get(k)!r} → {b.get(k)!r}"
        for k in sorted(set(a) | set(b))
        if a.get(k) != b.get(k)
    ]


# -- figures -------------------------------------------------------------------------------


def _colours() -> dict[str, Any]:
    from matplotlib import colormaps

    tab = colormaps["tab10"]
    return {"paper": tab(0), "realistic": tab(1), "retrained": tab(2)}


#: Points closer than these shares of the x and y spans are crowded: their labels go apart.
_LABEL_CROWD = (0.12, 0.05)
#: Horizontal gap from a crowd to its column of labels, and the step between the labels,
#: as shares of the x and y spans.
_LABEL_COLUMN = (0.04, 0.035)


def _label_spots(xs: Sequence[float], ys: Sequence[float]) -> list[tuple[float, float] | None]:
    """Where to write each scatter point's label, in data coordinates, or None for beside
    the point: the points of a crowd (chained by nearness) get a column of labels to its
    right, top to bottom in the order of their y, so that the labels of near points do
    not overprint (each joined to its point by a leader line)."""
    x, y = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    n = x.size
    span_x = max(float(np.ptp(x)), 1e-12) if n else 1.0
    span_y = max(float(np.ptp(y)), 1e-12) if n else 1.0
    near = (np.abs(x[:, None] - x[None, :]) < _LABEL_CROWD[0] * span_x) & (
        np.abs(y[:, None] - y[None, :]) < _LABEL_CROWD[1] * span_y
    )
    crowd = np.arange(n)
    for _ in range(n):  # each point takes the smallest index it is chained to
        crowd = np.where(near, crowd[None, :], n).min(axis=1)
    spots: list[tuple[float, float] | None] = [None] * n
    for c in np.unique(crowd):
        members = np.flatnonzero(crowd == c)
        if members.size < 2:
            continue
        column_x = float(x[members].max()) + _LABEL_COLUMN[0] * span_x
        top = float(y[members].max())
        for rank, i in enumerate(members[np.argsort(-y[members], kind="stable")]):
            spots[i] = (column_x, top - rank * _LABEL_COLUMN[1] * span_y)
    return spots


def figure_planners(paper: Side, realistic: Side, fig_dir: Path) -> dict[str, Path]:
    """Per planner: the sum-rate under both presets (95 % CI), the share of UEs left to the
    MBS under both, and the realistic / paper ratio against that share."""
    from matplotlib.patches import Patch

    from evaluation.plots import legend_below, new_figure, save_png

    order = [*paper.planners, *(p for p in realistic.planners if p not in paper.planners)]
    colours = _colours()
    fig = new_figure(16, 0.42 * len(order) + 2.6)
    ax_r, ax_m, ax_s = fig.subplots(1, 3, width_ratios=(1.25, 1, 1.1))
    y = np.arange(len(order))
    h = 0.38
    rows = []
    for j, (name, side) in enumerate((("paper", paper), ("realistic", realistic))):
        means, cis, mbs = [], [], []
        for p in order:
            if p in side.planners:
                iv = interval(side.planners[p].sum_rate_mbps)
                share = float(side.planners[p].mbs_share.mean())
                means.append(iv.mean / 1000.0)
                cis.append(iv.ci95 / 1000.0 if math.isfinite(iv.ci95) else 0.0)
                mbs.append(100.0 * share)
                rows.append([name, p, rep.label(p), iv.mean, iv.ci95, share])
            else:
                means.append(np.nan), cis.append(0.0), mbs.append(np.nan)
        offset = (j - 0.5) * h
        # a planner run under the realistic preset only (the retrained DA-PPO) in its own colour
        tint = [colours["retrained"] if p not in paper.planners else colours[name] for p in order]
        ax_r.barh(y + offset, means, h, xerr=cis, color=tint, label=name, capsize=2)
        ax_m.barh(y + offset, mbs, h, color=tint, label=name)
    for ax in (ax_r, ax_m):
        ax.set_yticks(y, [short(p) for p in order] if ax is ax_r else [""] * len(order))
        ax.invert_yaxis()
        ax.grid(alpha=0.3, axis="x")
    ax_r.set_xlim(left=0)  # a wide interval of a few runs would otherwise reach below 0
    ax_r.set_xlabel("time-averaged sum-rate R [Gbps], 95 % CI")
    ax_r.set_title("Sum-rate per planner")
    keys = [("paper", "paper"), ("realistic", "realistic")]
    if any(p not in paper.planners for p in order):
        keys.append(("retrained", "realistic, run under it only (DA-PPO retrained)"))
    patches = [Patch(color=colours[key]) for key, _ in keys]
    legend_below(fig, patches, [text for _, text in keys])
    ax_m.set_xlabel("UEs left to the MBS, 1 − MAP coverage [%]")
    ax_m.set_title("Where the UEs are served (proxy of the MBS share)")
    common = [p for p in order if p in paper.planners and p in realistic.planners]
    xs = [100.0 * float(realistic.planners[p].mbs_share.mean()) for p in common]
    ys = [_ratio(paper, realistic, p) for p in common]
    ax_s.scatter(xs, ys, color=colours["realistic"], zorder=3)
    for p, xv, yv, spot in zip(common, xs, ys, _label_spots(xs, ys), strict=True):
        if spot is None:
            ax_s.annotate(
                short(p), (xv, yv), fontsize="x-small", xytext=(4, 2), textcoords="offset points"
            )
        else:
            ax_s.annotate(
                short(p),
                (xv, yv),
                xytext=spot,
                fontsize="x-small",
                va="center",
                arrowprops={"arrowstyle": "-", "color": "0.6", "lw": 0.5, "shrinkB": 3},
            )
    ax_s.axhline(1.0, color="0.4", lw=0.8, ls="--")
    ax_s.set_xlabel("UEs left to the MBS under realistic [%]")
    ax_s.set_ylabel("sum-rate realistic / paper")
    ax_s.set_title("Who loses most")
    ax_s.grid(alpha=0.3)
    fig.suptitle(
        f"Long moving experiment under both presets ({paper.planners[order[0]].rate_mbps.shape[0]}"
        " deployments each, common random numbers)",
        fontsize="medium",
    )
    png = save_png(fig, fig_dir / f"{FIGURES[0]}.png", root=fig_dir.parent)
    csv_path = rep.write_csv(
        fig_dir / f"{FIGURES[0]}.csv",
        ("preset", "policy", "planner", "sum_rate_mbps", "ci95_mbps", "mbs_share"),
        rows,
        root=fig_dir.parent,
    )
    return {"planners_png": png, "planners_csv": csv_path}


def figure_claims(
    results: dict[str, dict[str, ClaimResult]], cols: Sequence[Column], fig_dir: Path
) -> dict[str, Path]:
    """Per claim and column: the deciding test's margin (d - threshold) / scale with its
    95 % interval; right of 0 holds, left fails, across 0 is not separable."""
    from evaluation.plots import legend_below, new_figure, save_png

    colours = _colours()
    keys = list(results)
    changed = set(changed_claims(results))
    fig = new_figure(11, 0.5 * len(keys) + 1.8)
    ax = fig.add_subplot()
    rows = []
    step = 0.8 / max(1, len(cols))
    for j, col in enumerate(cols):
        ys, xs, lo, hi = [], [], [], []
        for i, key in enumerate(keys):
            result = results[key].get(col.key)
            test = None if result is None else result.deciding
            if test is None:
                continue
            low, mid, high = test.margin_pct()
            ys.append(i + (j - (len(cols) - 1) / 2) * step)
            xs.append(mid)
            lo.append(mid - low if math.isfinite(low) else 0.0)
            hi.append(high - mid if math.isfinite(high) else 0.0)
            rows.append([key, col.key, test.label, result.verdict, low, mid, high])
        ax.errorbar(
            xs,
            ys,
            xerr=[lo, hi],
            fmt="o",
            ms=4,
            capsize=2,
            color=colours[col.key],
            label=col.title,
        )
    for i, key in enumerate(keys):
        if key in changed:
            ax.axhspan(i - 0.45, i + 0.45, color="0.85", zorder=0)
    ax.axvline(0.0, color="k", lw=0.9)
    ax.set_xscale("symlog", linthresh=10.0, linscale=2.0)
    ticks = [-1000, -100, -30, -10, -3, 0, 3, 10, 30, 100, 1000]
    ax.set_xticks(ticks, [f"{v:+d}" if v else "0" for v in ticks])
    ax.set_xlim(-2000, 2000)
    ax.set_yticks(np.arange(len(keys)), keys)
    ax.invert_yaxis()
    ax.set_xlabel(
        "margin of the deciding test over its threshold [% of its reference], 95 % CI (symlog)"
    )
    ax.set_title(
        "Claims: > 0 holds, < 0 does not hold, across 0 not separable "
        "(shaded: the verdict changes)",
        fontsize="medium",
    )
    ax.grid(alpha=0.3, axis="x")
    legend_below(fig, *ax.get_legend_handles_labels())
    png = save_png(fig, fig_dir / f"{FIGURES[1]}.png", root=fig_dir.parent)
    csv_path = rep.write_csv(
        fig_dir / f"{FIGURES[1]}.csv",
        (
            "claim",
            "column",
            "deciding_test",
            "verdict",
            "margin_low_pct",
            "margin_pct",
            "margin_high_pct",
        ),
        rows,
        root=fig_dir.parent,
    )
    return {"claims_png": png, "claims_csv": csv_path}


def figure_grid(rows: Sequence[dict[str, Any]], cols: Sequence[Column], fig_dir: Path):
    """DA-PPO / centralized tau_c = 1 per grid cell and column, with the 95 % interval."""
    from evaluation.plots import legend_below, new_figure, save_png

    colours = _colours()
    cells = list(dict.fromkeys((r["maps"], r["ues"], r["speed_mps"]) for r in rows))
    fig = new_figure(max(9.0, 0.75 * len(cells) + 2.5), 4.8)
    ax = fig.add_subplot()
    x = np.arange(len(cells))
    width = 0.8 / max(1, len(cols))
    for j, col in enumerate(cols):
        by = {(r["maps"], r["ues"], r["speed_mps"]): r for r in rows if r["column"] == col.key}
        ratio = [by[c]["ratio_to_centralized"] if c in by else np.nan for c in cells]
        ci = [
            by[c]["ratio_ci95"] if c in by and math.isfinite(by[c]["ratio_ci95"]) else 0.0
            for c in cells
        ]
        ax.bar(
            x + (j - (len(cols) - 1) / 2) * width,
            ratio,
            width,
            yerr=ci,
            capsize=2,
            color=colours[col.key],
            label=col.title,
        )
    ax.axhline(1.0, color="k", lw=0.9)
    ax.axhline(
        1.0 - GRID_TOLERANCE,
        color="0.4",
        lw=0.8,
        ls="--",
        label=f"{_pct(1 - GRID_TOLERANCE)} of τc = 1",
    )
    ax.set_xticks(x, [f"M={m}\nK={k}\n{v:g} m/s" for m, k, v in cells], fontsize="x-small")
    ax.set_ylabel("DA-PPO / centralized τc = 1")
    finite = [r["ratio_to_centralized"] for r in rows if math.isfinite(r["ratio_to_centralized"])]
    ax.set_ylim(0, max([1.3, *(v + 0.1 for v in finite)]))  # bars from 0; long CIs clipped
    ax.set_title(
        "Generalisation grid under both presets\n(ratio of the means; 95 % CI of the paired "
        "difference over τc = 1's mean)",
        fontsize="medium",
    )
    ax.grid(alpha=0.3, axis="y")
    legend_below(fig, *ax.get_legend_handles_labels())
    png = save_png(fig, fig_dir / f"{FIGURES[2]}.png", root=fig_dir.parent)
    header = (
        "maps",
        "ues",
        "speed_mps",
        "column",
        "policy",
        "ratio_to_centralized",
        "ratio_ci95",
        "runs",
    )
    csv_path = rep.write_csv(
        fig_dir / f"{FIGURES[2]}.csv",
        header,
        ([r[h] for h in header] for r in rows),
        root=fig_dir.parent,
    )
    return {"grid_png": png, "grid_csv": csv_path}


# -- why an answer changed -----------------------------------------------------------------


def why_lines(
    results: dict[str, dict[str, ClaimResult]],
    orders: Sequence[Ordering],
    paper: Side,
    realistic: Side,
) -> list[str]:
    """For each claim whose verdict changes between the presets (shipped DA-PPO) and each
    flip: the planners involved, their realistic / paper ratio and their share of UEs left
    to the MBS under both presets."""

    def planner_text(p: str) -> str:
        if p not in paper.planners or p not in realistic.planners:
            return short(p)
        return (
            f"{short(p)} keeps {_pct(_ratio(paper, realistic, p))} of its paper sum-rate and "
            f"leaves {_pct(float(paper.planners[p].mbs_share.mean()), 1)} → "
            f"{_pct(float(realistic.planners[p].mbs_share.mean()), 1)} of the UEs to the MBS"
        )

    by_key = {c.key: c for c in CLAIMS}
    lines = []
    for key in changed_claims(results):
        row = results[key]
        before, after = row["paper"], row["realistic"]
        planners = [p for t in (before.deciding, after.deciding) if t for p in t.planners]
        involved = "; ".join(planner_text(p) for p in dict.fromkeys(planners))
        lines.append(
            f"- *{by_key[key].statement}*: {before.verdict} under paper, {after.verdict} under "
            f"realistic. {involved}."
        )
    for o in orders:
        if o.flipped:
            lines.append(
                f"- flip {short(o.first)} / {short(o.second)}: "
                f"{planner_text(o.first)}; {planner_text(o.second)}."
            )
    return lines


def mbs_correlation(paper: Side, realistic: Side) -> float:
    """Pearson r, across the planners both presets ran, of the realistic / paper ratio with
    the share of UEs left to the MBS under realistic (NaN with fewer than 3 planners)."""
    common = [p for p in paper.planners if p in realistic.planners]
    if len(common) < 3:
        return float("nan")
    x = [float(realistic.planners[p].mbs_share.mean()) for p in common]
    y = [_ratio(paper, realistic, p) for p in common]
    if np.std(x) == 0 or np.std(y) == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


# -- the command ---------------------------------------------------------------------------


@dataclass
class Robustness:
    """What :func:`robustness` made."""

    out_dir: Path
    settings: RobustnessSettings
    side_settings: dict[str, rep.Settings]
    retrained_why: str | None
    """None when the retrained DA-PPO ran on the realistic side, else why it did not."""
    sides: dict[str, Side] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    wall_s: dict[str, float] = field(default_factory=dict)
    estimates: dict[str, dict[str, Any]] = field(default_factory=dict)


def robustness_argv(rs: RobustnessSettings) -> list[str]:
    """Arguments of ``mapopt robustness`` that give ``rs`` (as reproduce's settings_argv)."""
    pairs = (
        ("--runs", "runs"),
        ("--steps", "steps"),
        ("--grid-runs", "grid_runs"),
        ("--grid-steps", "grid_steps"),
        ("--seed", "seed"),
    )
    argv = rep.changed_argv(rs.base, pairs)
    if rs.paper_dir is not None:
        argv += ["--paper-dir", str(rs.paper_dir)]
    if rs.retrained != RETRAINED_POLICY:
        argv += ["--retrained", rs.retrained]
    return argv


def estimate(rs: RobustnessSettings, out_dir: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Reproduce's estimate of each side (the paper's against ``paper_dir``'s sweeps)."""
    validate("rs", rs, InstanceOf(RobustnessSettings))
    as_path("out_dir", out_dir)
    retrained = retrained_status(rs) is None
    dirs = side_dirs(rs, out_dir)
    out = {}
    for preset in SIDES:
        s = side_settings(rs, preset, retrained)
        out[preset] = rep.estimate(rep.plan(s), dirs[preset], s.jobs)
    return out


def robustness(
    rs: RobustnessSettings,
    out_dir: str | os.PathLike,
    *,
    doc_dir: str | os.PathLike | None = None,
    progress: bool = True,
    command: str | None = None,
    log: Callable[[str], None] | None = None,
) -> Robustness:
    """Run (resuming) both sides, compare them, write ``out_dir/robustness.md`` and
    ``robustness.json`` and the figures (and into ``doc_dir`` when given)."""
    validate("rs", rs, InstanceOf(RobustnessSettings))
    as_path("out_dir", out_dir)
    say = log if log is not None else (lambda text: print(text, file=sys.stderr, flush=True))
    started = time.perf_counter()
    check_paper_dir(rs)
    why = retrained_status(rs)
    settings = {preset: side_settings(rs, preset, why is None) for preset in SIDES}
    for s in settings.values():
        rep.check(s)
    out = Path(out_dir)
    result = Robustness(out, rs, settings, why, estimates=estimate(rs, out))
    if why is not None:
        say(f"mapopt robustness: the retrained DA-PPO is pending ({why})")
    # the paper side resumes the sweeps of paper_dir where they are (paper_dir is their
    # write root: a link planted below it is refused) and writes its report in out/paper
    sweeps_roots = side_dirs(rs, out)
    reproductions = {}
    for preset in SIDES:
        t0 = time.perf_counter()
        make_directory(out / preset, root=out)  # a link planted at a side is refused
        say(f"mapopt robustness: the {preset} preset, in {out / preset}")
        reproductions[preset] = rep.reproduce(
            settings[preset],
            out / preset,
            progress=progress,
            log=say,
            sweeps_root=sweeps_roots[preset],
        )
        result.wall_s[preset] = time.perf_counter() - t0
        result.sides[preset] = side_from(reproductions[preset])
    result.wall_s["total"] = time.perf_counter() - started
    cmd = command or shlex.join(["mapopt", "robustness", *robustness_argv(rs), "--out", str(out)])
    write_outputs(result, cmd)
    if doc_dir is not None:
        result.files.update(copy_to_docs(result, Path(doc_dir)))
    result.wall_s["total"] = time.perf_counter() - started
    return result


def _finite(x: Any) -> Any:
    """A float for strict JSON: None where it is NaN or infinite."""
    x = float(x)
    return x if math.isfinite(x) else None


def _interval_json(iv: Interval) -> dict[str, Any]:
    return {"mean": _finite(iv.mean), "ci95": _finite(iv.ci95), "runs": iv.n}


def write_outputs(result: Robustness, command: str) -> dict[str, Path]:
    """The figures, ``robustness.md`` and ``robustness.json`` of a finished comparison."""
    from learned.policy import git_commit  # one implementation of the code version

    out, sides = result.out_dir, result.sides
    paper, realistic = sides["paper"], sides["realistic"]
    fig_dir = out / "figures"
    make_directory(fig_dir, root=out)  # a link planted at figures/ is refused, not followed
    cols = columns(
        result.settings.base, None if result.retrained_why else result.settings.retrained
    )
    claims = check_claims(sides, cols)
    orders = orderings(paper, realistic)
    rows = grid_rows(sides, cols)
    files = result.files
    files.update(figure_planners(paper, realistic, fig_dir))
    files.update(figure_claims(claims, cols, fig_dir))
    files.update(figure_grid(rows, cols, fig_dir))
    commit = git_commit()
    md = markdown(result, command, commit, claims, cols, orders, rows)
    files["robustness_md"] = rep.write_text(out / "robustness.md", md, root=out)
    meta = {
        "command": command,
        "commit": commit,
        "versions": rep.versions(),
        "cores": cores(),
        "wall_s": result.wall_s,
        "paper_dir": None if result.settings.paper_dir is None else str(result.settings.paper_dir),
        "retrained": {
            "policy": result.settings.retrained,
            "run": result.retrained_why is None,
            "why_not": result.retrained_why,
        },
        "sides": {
            preset: {
                "dir": preset,
                "settings": dataclasses.asdict(result.side_settings[preset]),
                "config": sides[preset].config,
                "estimate": result.estimates.get(preset),
            }
            for preset in SIDES
        },
        "config_changes": config_changes(paper.config, realistic.config),
        "planners": {
            preset: {
                p: {
                    **_interval_json(interval(r.sum_rate_mbps)),
                    "rank": i + 1,
                    "mbs_share": _finite(r.mbs_share.mean()),
                }
                for i, (p, r) in enumerate(
                    (q, sides[preset].planners[q]) for q in ranking(sides[preset])
                )
            }
            for preset in SIDES
        },
        "orderings": [
            {
                "first": o.first,
                "second": o.second,
                "paper": _interval_json(o.paper),
                "realistic": _interval_json(o.realistic),
                "flipped": o.flipped,
                "weakened": o.weakened,
            }
            for o in orders
        ],
        "claims": {
            key: {
                col: {
                    "verdict": r.verdict,
                    "tests": [
                        {
                            "label": t.label,
                            **_interval_json(t.diff),
                            "threshold": _finite(t.threshold),
                            "above": t.above,
                            "scale": _finite(t.scale),
                            "unit": t.unit,
                            "verdict": t.verdict,
                        }
                        for t in r.tests
                    ],
                }
                for col, r in row.items()
            }
            for key, row in claims.items()
        },
        "grid": [
            {k: (_finite(v) if isinstance(v, float) else v) for k, v in r.items()} for r in rows
        ],
        "files": {k: rep.relative_path(Path(v), out) for k, v in files.items()},
    }
    files["robustness_json"] = rep.write_text(
        out / "robustness.json", dumps_json(meta, indent=2) + "\n", root=out
    )
    return files


def copy_to_docs(result: Robustness, doc_dir: Path) -> dict[str, Path]:
    """``doc_dir/robustness.md`` and ``doc_dir/figures/robustness_*`` (the page links
    ``figures/...`` only, so it reads the same there)."""
    out: dict[str, Path] = {}
    make_directory(doc_dir / "figures", root=doc_dir)

    def copy(source: Path, target: Path) -> None:  # never through a link planted in doc_dir
        data = Path(source).read_bytes()
        atomic_write(target, lambda f: f.write(data), root=doc_dir)

    for name, path in list(result.files.items()):
        path = Path(path)
        if path.parent == result.out_dir / "figures" and path.stem in FIGURES:
            copy(path, doc_dir / "figures" / path.name)
            out[f"doc_{name}"] = doc_dir / "figures" / path.name
    copy(result.files["robustness_md"], doc_dir / "robustness.md")
    out["doc_robustness_md"] = doc_dir / "robustness.md"
    return out


def markdown(
    result: Robustness,
    command: str,
    commit: str | None,
    claims: dict[str, dict[str, ClaimResult]],
    cols: Sequence[Column],
    orders: Sequence[Ordering],
    grid: Sequence[dict[str, Any]],
) -> str:
    """robustness.md: the template's blocks filled from the comparison."""
    rs, sides = result.settings, result.sides
    paper, realistic = sides["paper"], sides["realistic"]
    s = result.side_settings["realistic"]
    changes = config_changes(paper.config, realistic.config)
    common = {
        "runs": s.runs,
        "steps": s.steps,
        "seed": s.seed,
        "grid_runs": s.grid_runs,
        "grid_steps": s.grid_steps,
        "grid_maps": list(s.grid_maps),
        "grid_ues": list(s.grid_ues),
        "grid_speeds": [float(v) for v in s.grid_speeds],
        "da_policy": s.da_policy,
        "sa_policy": s.sa_policy,
        "retrained": rs.retrained,
        "match": f"{_pct(MATCH_TOLERANCE)}",
        "grid_tolerance": f"{_pct(GRID_TOLERANCE)}",
    }
    estimates = result.estimates
    computed = sum(e["runs_pending"] for e in estimates.values())
    total = sum(e["runs_total"] for e in estimates.values())
    paper_source = (
        f"`{rs.paper_dir}/sweeps` (`--paper-dir`)" if rs.paper_dir is not None else "`paper/sweeps`"
    )
    blocks = [_block("title")]
    if s.quick:
        blocks.append(_block("quick"))
    blocks.append(
        _block(
            "intro",
            **common,
            command=command,
            when=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            took=format_duration(result.wall_s.get("total", 0.0)),
            computed=computed,
            total=total,
            commit=commit or "unknown",
            versions=", ".join(f"{k} {v}" for k, v in rep.versions().items()),
            cores=cores(),
            jobs=s.jobs if s.jobs != -1 else "all cores",
            paper_text=rep.PRESET_DESCRIPTIONS["paper"],
            realistic_text=rep.PRESET_DESCRIPTIONS["realistic"],
            paper_source=paper_source,
            changes="\n".join(f"- {c}" for c in changes) or "- none",
        )
    )
    if result.retrained_why is not None:
        blocks.append(_block("retrained_pending", **common, why=result.retrained_why))
    blocks.append(_block("rule", **common))
    blocks.append(_block("planners", **common, table=planners_table(paper, realistic)))
    tau = kendall_tau(paper, realistic)
    blocks.append(
        _block(
            "ranking",
            paper_ranking=_ranking_line(paper),
            realistic_ranking=_ranking_line(realistic),
            kendall="n/a" if not math.isfinite(tau) else f"{tau:.2f}",
            flips=flips_markdown(orders, paper, realistic),
        )
    )
    blocks.append(_block("claims", **common, table=claims_markdown(claims, cols)))
    blocks.append(_block("grid", **common, table=grid_markdown(grid, cols)))
    why = why_lines(claims, orders, paper, realistic)
    r = mbs_correlation(paper, realistic)
    blocks.append(
        _block(
            "figures",
            why="\n".join(why) if why else _block("why_none"),
            correlation="n/a" if not math.isfinite(r) else f"{r:+.2f}",
        )
    )
    return "\n\n".join(blocks).rstrip() + "\n"


__all__ = [
    "CLAIMS",
    "RETRAINED_POLICY",
    "SIDES",
    "Claim",
    "ClaimResult",
    "Ordering",
    "PerRun",
    "Robustness",
    "RobustnessSettings",
    "Side",
    "Test",
    "check_claim",
    "check_claims",
    "combine",
    "estimate",
    "orderings",
    "robustness",
    "side_settings",
]
