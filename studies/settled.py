"""Paired ratios and settled flight of the stored runs of one sweep directory.

The numbers behind the validation tables of learned/README.md: for each policy, its
time-averaged sum-rate as the ratio of the means to a reference planner's on the same
deployments (the 95 % interval from the paired differences,
:func:`evaluation.stats.paired_ratio`) and the lowest per-deployment ratio; and,
over the settled slots (:func:`evaluation.study.settled_start` onwards), the
sum-rate, the MAPs' mean altitude, the share of the active UEs a MAP serves, the
closest horizontal MAP pair and the mean distance flown per slot. It reads the runs that
``mapopt compare --out DIR`` (or a reproduce sweep) stored through the public loader
(:func:`evaluation.store.load_run`), and plays nothing. A study, not product: a script
outside the installed package, run from the repository root::

    python3 studies/settled.py runs/val-moving --runs 20 --reference receding-horizon \\
        --policies centralized,da-ppo,da-ppo:greedy=false
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from diagnose import pair_distances  # the sibling study (studies/ is this script's path)

from evaluation.policies import parse_policies
from evaluation.stats import paired_ratio
from evaluation.store import load_record, load_run
from evaluation.study import settled_start
from mapopt.units import BPS_PER_GBPS, BPS_PER_MBPS


@dataclass(frozen=True)
class Settled:
    """One policy's runs against the reference (ratios of means) and its settled flight."""

    policy: str
    runs: int
    sum_rate_gbps: float
    ratio: tuple[float, float, float]
    """Ratio of the means to the reference's, and the 95 % interval's ends."""
    lowest_ratio: float
    settled_sum_rate_gbps: float
    altitude_m: float
    served_by_maps: float
    closest_pair_m: float
    """Horizontal distance of the closest MAP pair, mean over settled slots and runs."""
    speed_m_per_slot: float


def _rates_mbps(out_dir: str | os.PathLike, policy: str, runs: int) -> np.ndarray:
    return np.array([load_record(out_dir, policy, r)["sum_rate_mbps"] for r in range(runs)])


def settled(out_dir: str | os.PathLike, policy: str, reference: str, runs: int) -> Settled:
    """The measures of ``policy``'s first ``runs`` runs in ``out_dir`` against ``reference``."""
    if runs < 2:
        raise ValueError(f"runs={runs} is invalid: a paired interval needs at least 2")
    rate, ref = _rates_mbps(out_dir, policy, runs), _rates_mbps(out_dir, reference, runs)
    per_run = []
    for r in range(runs):
        a = load_run(out_dir, policy, r)
        start = settled_start(a["sum_rate_bps"].size)
        pos = a["map_positions_m"][start + 1 :]  # row t + 1: the positions after slot t's move
        gaps = pair_distances(pos[..., :2])
        per_run.append(
            (
                a["sum_rate_bps"][start:].mean() / BPS_PER_GBPS,
                pos[..., 2].mean(),
                a["coverage"][start:].mean(),
                gaps.min(axis=1).mean() if gaps.size else np.nan,
                np.linalg.norm(np.diff(a["map_positions_m"][start:], axis=0), axis=-1).mean(),
            )
        )
    means = np.mean(per_run, axis=0)
    return Settled(
        policy,
        runs,
        float(rate.mean()) * BPS_PER_MBPS / BPS_PER_GBPS,
        paired_ratio(rate, ref),
        float(np.min(rate / ref)),
        *(float(m) for m in means),
    )


def table(rows: Sequence[Settled], reference: str) -> str:
    """The rows as a Markdown table."""
    head = (
        f"| policy | runs | R [Gbps] | / {reference} [95 % CI] | lowest | settled R [Gbps] | "
        "altitude [m] | served by MAPs | closest pair [m] | flown [m/slot] |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = [
        f"| `{s.policy}` | {s.runs} | {s.sum_rate_gbps:.2f} | {s.ratio[0]:.3f} "
        f"[{s.ratio[1]:.3f}, {s.ratio[2]:.3f}] | {s.lowest_ratio:.3f} | "
        f"{s.settled_sum_rate_gbps:.2f} | {s.altitude_m:.1f} | {s.served_by_maps:.3f} | "
        f"{s.closest_pair_m:.1f} | {s.speed_m_per_slot:.2f} |"
        for s in rows
    ]
    return head + "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python3 studies/settled.py", description=__doc__.splitlines()[0]
    )
    p.add_argument("out_dir", help="a sweep directory (mapopt compare --out DIR)")
    p.add_argument("--reference", required=True, help="the policy string of the reference")
    p.add_argument("--policies", required=True, help="comma-separated policy strings")
    p.add_argument("--runs", type=int, required=True, help="the first N runs of each policy")
    args = p.parse_args(argv)
    try:
        rows = [
            settled(args.out_dir, pol, args.reference, args.runs)
            for pol in [args.reference, *(s.text for s in parse_policies(args.policies))]
        ]
    except (OSError, ValueError) as err:
        print(f"settled.py: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    print(table(rows, args.reference), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
