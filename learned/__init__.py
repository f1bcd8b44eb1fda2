"""Learned planners: DA-PPO (dual attention) and SA-PPO (UE attention only).

The agents of the paper's Section III: attention message encoders over the
nearest UEs (and MAPs), an actor-critic trained with PPO (Algorithm 1), and
decentralised greedy execution (Algorithm 2).

* :mod:`learned.model`: the attention actor-critic and its ``ModelConfig``;
* :mod:`learned.ppo`: ``PPOConfig``, GAE and the general clipped loss;
* :mod:`learned.train`: ``TrainConfig`` and ``learned.train.train`` (metrics CSV,
  checkpoints, resume);
* :mod:`learned.policy`: checkpoints and ``LearnedPlanner`` (the Planner protocol).

``load_policy("da-ppo")`` and ``load_policy("sa-ppo")`` (the shipped agents, which read
the link state), ``load_policy("da-ppo-paper")`` and ``"sa-ppo-paper"`` (the
paper-faithful ones) and ``"da-ppo-realistic"`` load a shipped policy from ``learned/checkpoints/``
(``learned.policy.SHIPPED``). This package imports torch; ``mapopt`` does not.
"""

from learned.model import ActorCritic, ModelConfig
from learned.policy import LearnedPlanner, load_checkpoint, load_policy
from learned.ppo import PPOConfig
from learned.train import TrainConfig, TrainResult, resume_config

__all__ = [
    "ActorCritic",
    "LearnedPlanner",
    "ModelConfig",
    "PPOConfig",
    "TrainConfig",
    "TrainResult",
    "load_checkpoint",
    "load_policy",
    "resume_config",
]
