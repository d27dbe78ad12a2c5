#!/usr/bin/env python
"""PPO with Tianshou 2 on the native vector env (all environments in one batched core call).

    python examples/tianshou_ppo.py --num-envs 16 --epochs 4 --epoch-steps 25000 --out runs/tianshou

Tianshou's ``Collector`` takes the native vector env through the adapter
:class:`~nullspace_formation.frontends.tianshou.TianshouVectorEnv` (its vector envs step a subset of
environments by id and reset the finished ones by id). The test collector plays whole episodes on the same
adapter. Residual actions: a zero action is the analytical controller, so the actor's mean starts near zero.

The training environments' first episodes are staggered (``stagger_episodes=True``, docs/env.md), so that
episodes end from the first collections on, and :class:`~nullspace_formation.tools.curve.RecordLearningCurve`
prints the return, collision rate and success rate of the training episodes at eight points, then a table.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tianshou.algorithm import PPO
from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Collector, CollectStats, VectorReplayBuffer
from tianshou.trainer import OnPolicyTrainerParams
from tianshou.utils.net.common import Net
from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic
from torch.distributions import Independent, Normal

from nullspace_formation.frontends.tianshou import TianshouVectorEnv
from nullspace_formation.tools.curve import LearningCurve, RecordLearningCurve

ENV_ID = "nullspace_formation:NullSpaceFormation-v0"


def make_env(num_envs: int, seed: int, curve: LearningCurve | None = None, **env_kwargs) -> TianshouVectorEnv:
    venv = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **env_kwargs)
    env = TianshouVectorEnv(venv if curve is None else RecordLearningCurve(venv, curve))
    env.seed(seed)
    return env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--epoch-steps", type=int, default=25_000, help="env steps per epoch")
    ap.add_argument("--collect-steps", type=int, default=2048, help="env steps per policy update")
    ap.add_argument("--test-episodes", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/tianshou")
    args = ap.parse_args()

    torch.manual_seed(args.seed)
    env_kwargs = {"scenario": args.scenario, "terminate_on_collision": False}
    curve = LearningCurve(every=max(1, args.epochs * args.epoch_steps // 8))
    train_envs = make_env(args.num_envs, args.seed, curve, stagger_episodes=True, **env_kwargs)
    test_envs = make_env(min(args.num_envs, args.test_episodes), args.seed + 10_000, **env_kwargs)
    obs_shape, act_shape = train_envs.observation_space.shape, train_envs.action_space.shape

    actor = ContinuousActorProbabilistic(
        preprocess_net=Net(state_shape=obs_shape, hidden_sizes=[64, 64], activation=torch.nn.Tanh),
        action_shape=act_shape, unbounded=True,
    )  # fmt: skip
    critic = ContinuousCritic(preprocess_net=Net(state_shape=obs_shape, hidden_sizes=[64, 64], activation=torch.nn.Tanh))
    torch.nn.init.constant_(actor.sigma_param, -2.0)  # small residuals first: the start is the baseline
    for m in actor.mu.modules():
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.zeros_(m.bias)
            m.weight.data.mul_(0.01)

    def dist(loc_scale):
        loc, scale = loc_scale
        return Independent(Normal(loc, scale), 1)

    policy = ProbabilisticActorPolicy(actor=actor, dist_fn=dist, action_scaling=True, action_bound_method="clip",
                                      action_space=train_envs.action_space)  # fmt: skip
    algorithm = PPO(policy=policy, critic=critic, optim=AdamOptimizerFactory(lr=3e-4), gamma=0.99,
                    gae_lambda=0.95, max_grad_norm=0.5, vf_coef=0.5, ent_coef=0.0, return_scaling=True)  # fmt: skip

    buffer = VectorReplayBuffer(args.collect_steps, len(train_envs))
    train_collector = Collector[CollectStats](algorithm, train_envs, buffer, exploration_noise=True)
    test_collector = Collector[CollectStats](algorithm, test_envs)
    t0 = time.time()
    result = algorithm.run_training(
        OnPolicyTrainerParams(
            training_collector=train_collector, test_collector=test_collector, max_epochs=args.epochs,
            epoch_num_steps=args.epoch_steps, collection_step_num_env_steps=args.collect_steps,
            update_step_num_repetitions=4, batch_size=256, test_step_num_episodes=args.test_episodes,
            test_in_training=False,
        )
    )  # fmt: skip
    dt = time.time() - t0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.save(algorithm.state_dict(), out / "policy.pth")
    steps = train_collector.collect_step
    print(curve.table())
    print(f"{steps} env steps in {dt:.0f} s ({steps / dt:.0f} env steps/s with updates); "
          f"best test return {np.round(result.best_reward, 2)} -> {out / 'policy.pth'}")  # fmt: skip


if __name__ == "__main__":
    main()
