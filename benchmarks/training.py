"""Speed of the learned agents: training throughput and decision latency (not timed tests).

Run from the repository root::

    python3 benchmarks/training.py             # default training config, a few minutes
    python3 benchmarks/training.py --quick     # shorter runs (100-slot episodes)

Measures, at the default :class:`learned.train.TrainConfig` (16 runs of 300
slots per update, 3 MAPs, PPO defaults):

* rollout throughput (agent-steps/s) of one batch of runs, the environment
  alone (random moves) and with the policy (sampling, feasibility masks);
* update throughput (agent-steps of experience per second) of one PPO update
  (GAE, ``epochs`` passes of minibatch Adam steps);
* the projected wall time of the paper's 10 000 runs at these rates, and of the shipped
  recipe's two stages (10 000 runs, then 3 200 fine-tuning runs: ``TUNE_RUNS``);
* the decision latency of DA-PPO for all agents of one slot (``act`` on one
  PlannerState, as in Algorithm 2) for M = 3 and M = 20.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import torch

from learned.model import ActorCritic, ModelConfig
from learned.policy import SHIPPED, LearnedPlanner, load_policy, shipped_path
from learned.ppo import PPOConfig
from learned.train import TrainConfig, collect_runs, derived_seed, ppo_update
from mapopt import ScenarioConfig
from mapopt.env import VectorEnv
from mapopt.planning import planner_state, sensed_config

PAPER_RUNS = 10_000
TUNE_RUNS = 3_200  # the shipped recipe's second stage (learned.policy.SHIPPED_COMMANDS)


def bench_training(cfg: TrainConfig, repeats: int) -> dict[str, float]:
    """Agent-steps per second of rollout and update at ``cfg`` (best of ``repeats``)."""
    scen = cfg.scenario
    model = ActorCritic(cfg.model, generator=torch.Generator().manual_seed(0))  # type: ignore[arg-type]
    opt = torch.optim.Adam(model.parameters(), lr=cfg.ppo.learning_rate, eps=cfg.ppo.adam_eps)
    gen = torch.Generator().manual_seed(1)
    env = VectorEnv(scen, cfg.num_envs, auto_reset=False)
    steps = cfg.num_envs * scen.episode_length_slots * scen.n_maps
    env_s, roll_s, upd_s = [], [], []
    for r in range(repeats):
        env.reset(seed=r)
        acts = np.random.default_rng(r).integers(0, 7, (scen.episode_length_slots, *env.t.shape))
        acts = np.repeat(acts[..., None], scen.n_maps, axis=-1)
        t0 = time.perf_counter()
        for a in acts:
            env.step(a)
        env_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        rollout, _ = collect_runs(model, env, derived_seed(0, 3, r), gen, True)
        roll_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ppo_update(model, opt, rollout, cfg.ppo, gen, True)
        upd_s.append(time.perf_counter() - t0)
    e, ro, up = min(env_s), min(roll_s), min(upd_s)
    return {
        "agent_steps_per_update": steps,
        "env_only_steps_per_s": steps / e,
        "rollout_steps_per_s": steps / ro,
        "update_steps_per_s": steps / up,
        "overall_steps_per_s": steps / (ro + up),
        "rollout_s": ro,
        "update_s": up,
    }


def bench_latency(m: int, calls: int, threads: int, name: str) -> dict[str, float]:
    """Per-slot decision time of the shipped policy ``name`` (``act``: all M agents of one
    scenario); untrained weights of the same architecture when the file is missing."""
    torch.set_num_threads(threads)
    if shipped_path(name).exists():
        planner = load_policy(name)
    else:  # same architecture, untrained weights: the latency is the same
        model = ActorCritic(TrainConfig().model, generator=torch.Generator().manual_seed(0))  # type: ignore[arg-type]
        planner = LearnedPlanner(model, "da-ppo", ScenarioConfig())
    cfg = sensed_config(planner, ScenarioConfig(n_maps=m))  # the UEs it senses deployed
    env = VectorEnv(cfg, num_envs=1)
    obs = env.reset(seed=0)
    for _ in range(3):  # a few slots, so that the link state holds an association
        obs, *_ = env.step(np.full((1, m), 6))
    state = planner_state(env, 0, obs)
    planner.reset(state, np.random.default_rng(0))
    for _ in range(10):
        planner.act(state)
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        planner.act(state)
        times.append(time.perf_counter() - t0)
    times.sort()
    return {
        "median_ms": statistics.median(times) * 1e3,
        "p95_ms": times[int(0.95 * (len(times) - 1))] * 1e3,
        "per_agent_us": statistics.median(times) / m * 1e6,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="100-slot episodes, one repeat")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--num-envs", type=int, default=16, help="runs per update (default 16)")
    p.add_argument(
        "--link-features",
        action="store_true",
        help="train a network that reads the link state (ModelConfig.link_features)",
    )
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"python {platform.python_version()}, torch {torch.__version__}, "
        f"{os.cpu_count()} CPUs, torch threads {torch.get_num_threads()}, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    scen = ScenarioConfig(episode_length_slots=100) if args.quick else ScenarioConfig()
    model = ModelConfig(link_features=args.link_features)
    cfg = TrainConfig(num_envs=args.num_envs, scenario=scen, ppo=PPOConfig(), model=model)
    r = bench_training(cfg, repeats=1 if args.quick else 2)
    print(
        f"training, {cfg.num_envs} runs x {scen.episode_length_slots} slots x {scen.n_maps} "
        f"MAPs = {r['agent_steps_per_update']} agent-steps per update, link features "
        f"{'on' if args.link_features else 'off'}, "
        f"{cfg.ppo.epochs} epochs, minibatch {cfg.ppo.minibatch_size}:"
    )
    print(f"  environment alone (random moves): {r['env_only_steps_per_s']:10.0f} agent-steps/s")
    print(
        f"  rollout with the policy:          {r['rollout_steps_per_s']:10.0f} agent-steps/s "
        f"({r['rollout_s']:.2f} s per batch)"
    )
    print(
        f"  PPO update:                       {r['update_steps_per_s']:10.0f} agent-steps/s "
        f"({r['update_s']:.2f} s per update)"
    )
    print(f"  overall:                          {r['overall_steps_per_s']:10.0f} agent-steps/s")
    paper_steps = PAPER_RUNS * 300 * 3
    hours = paper_steps / r["overall_steps_per_s"] / 3600
    print(
        f"  paper scale ({PAPER_RUNS} runs x 300 slots x 3 MAPs = {paper_steps / 1e6:.0f}M "
        f"agent-steps): about {hours:.1f} h at this rate"
    )
    print(
        f"  shipped recipe ({PAPER_RUNS} + {TUNE_RUNS} runs): about "
        f"{hours * (PAPER_RUNS + TUNE_RUNS) / PAPER_RUNS:.1f} h at this rate"
    )
    for name, m in ((n, m) for n in SHIPPED if n.startswith("da-ppo") for m in (3, 20)):
        lat = bench_latency(m, calls=100 if args.quick else 500, threads=args.threads, name=name)
        print(
            f"{name} decision latency, M={m:2d} (all agents of one slot): median "
            f"{lat['median_ms']:.2f} ms, p95 {lat['p95_ms']:.2f} ms "
            f"({lat['per_agent_us']:.0f} us per agent)"
        )


if __name__ == "__main__":
    main()
