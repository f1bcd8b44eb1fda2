"""Quality of the shipped DA-PPO / SA-PPO policies against the baselines.

    python3 benchmarks/learned_eval.py static          # 20 static deployments, 300 slots
    python3 benchmarks/learned_eval.py moving          # 10 moving deployments, 1000 slots
    python3 benchmarks/learned_eval.py general greedy  # M x K grid, no re-training

Prints one line per planner and writes results/learned_eval_<mode>.json. The DA-PPO
played is the shipped ``da-ppo``; set ``MAPOPT_DA_POLICY=da-ppo-paper`` for the
paper-faithful agent (the numbers of learned/README.md that predate the link state).
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

import learned
from baselines import CentralizedPlanner, HoverPlanner
from mapopt import ScenarioConfig
from mapopt.planning import rollout

_CACHE: dict = {}


DA_POLICY = os.environ.get("MAPOPT_DA_POLICY", "da-ppo")


def policy(name: str, greedy: bool = True):
    """One loaded policy per (name, mode): loading costs about a second."""
    name = DA_POLICY if name == "da-ppo" else name
    if (name, greedy) not in _CACHE:
        _CACHE[name, greedy] = learned.load_policy(name, greedy=greedy)
    return _CACHE[name, greedy]


def score(make, cfg: ScenarioConfig, seeds: list[int], steps: int):
    """Mean and 95 % half-width of the time-averaged sum-rate (Mbps), and the mean R(t) curve."""
    means, curves = [], []
    for s in seeds:
        run = rollout(make(), cfg, seed=s, steps=steps)
        means.append(run.mean_sum_rate_bps / 1e6)
        curves.append(run.sum_rate_bps / 1e6)
    half = 1.96 * np.std(means, ddof=1) / np.sqrt(len(means))
    return float(np.mean(means)), float(half), np.mean(curves, axis=0)


MODES = ("static", "moving", "general")


def main(mode: str, decision: str = "greedy") -> None:
    static = ScenarioConfig()
    moving = static.replace(**{"mobility.model": "group_random_waypoint"})
    central = {t: (lambda t=t: CentralizedPlanner(tau_c=t, search="astar")) for t in (1, 200)}
    res: dict = {}
    if mode == "static":
        planners = {
            "hover": HoverPlanner,
            "centralized": central[1],
            "da-ppo greedy": lambda: policy("da-ppo"),
            "da-ppo sampled": lambda: policy("da-ppo", False),
            "sa-ppo greedy": lambda: policy("sa-ppo"),
        }
        for name, make in planners.items():
            m, ci, c = score(make, static, list(range(5000, 5020)), 300)
            res[name] = {"mbps": m, "ci95": ci, "t20_40": float(c[20:40].mean())}
            res[name]["t100_300"] = float(c[100:].mean())
            print(name, res[name], flush=True)
    elif mode == "moving":
        planners = {
            "hover": HoverPlanner,
            "centralized tau=200": central[200],
            "centralized tau=1": central[1],
            "da-ppo greedy": lambda: policy("da-ppo"),
            "da-ppo sampled": lambda: policy("da-ppo", False),
        }
        for name, make in planners.items():
            m, ci, c = score(make, moving, list(range(6000, 6010)), 1000)
            res[name] = {"mbps": m, "ci95": ci, "first_100": float(c[:100].mean())}
            res[name]["last_500"] = float(c[500:].mean())
            print(name, res[name], flush=True)
    else:
        greedy = decision == "greedy"
        for m_ in (2, 4, 6):
            for k in (10, 50, 100):
                cfg = moving.replace(n_maps=m_, n_ues=k)
                seeds = list(range(7000, 7006))
                h = score(HoverPlanner, cfg, seeds, 300)[0]
                d = score(lambda: policy("da-ppo", greedy), cfg, seeds, 300)[0]
                res[f"M={m_},K={k}"] = {"hover": h, "da": d, "ratio": d / h}
                print(m_, k, res[f"M={m_},K={k}"], flush=True)
    os.makedirs("results", exist_ok=True)
    with open(f"results/learned_eval_{mode}.json", "w") as fh:
        json.dump(res, fh, indent=1)


if __name__ == "__main__":
    if not 2 <= len(sys.argv) <= 3 or sys.argv[1] not in MODES or "-h" in sys.argv[1:]:
        # --help (or a wrong argument) prints the usage instead of starting a long run
        print(__doc__.strip(), file=sys.stderr)
        sys.exit(0 if sys.argv[1:2] in (["-h"], ["--help"]) else 2)
    main(*sys.argv[1:])
