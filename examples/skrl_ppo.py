#!/usr/bin/env python
"""PPO with skrl 2 on the native vector env (all environments in one batched core call).

    python examples/skrl_ppo.py --num-envs 64 --timesteps 2000 --out runs/skrl

The vector env resets an environment in the step its episode ends (``autoreset_mode=SAME_STEP``). skrl's
gymnasium wrapper stores every step it is given as a transition and, for a vector env, leaves resets to the
env: under gymnasium's default ``NEXT_STEP`` it would store each reset step (from an episode's last
observation to the next one's first, reward 0) as a transition of the finished episode. ``--timesteps``
counts vector steps (skrl's unit), each of ``--num-envs`` environments.

The environments' first episodes are staggered (``stagger_episodes=True``, docs/env.md), so that episodes end
from the first updates on, and :class:`~nullspace_formation.tools.curve.RecordLearningCurve` prints the return,
collision rate and success rate of the training episodes at eight points, then a table of them.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import torch
from skrl.agents.torch.ppo import PPO, PPO_CFG
from skrl.envs.wrappers.torch import wrap_env
from skrl.memories.torch import RandomMemory
from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
from skrl.resources.preprocessors.torch import RunningStandardScaler
from skrl.trainers.torch import SequentialTrainer
from skrl.utils import set_seed

from nullspace_formation.tools.curve import LearningCurve, RecordLearningCurve

ENV_ID = "nullspace_formation:NullSpaceFormation-v0"


class Policy(GaussianMixin, Model):
    def __init__(self, observation_space, state_space, action_space, device):
        Model.__init__(self, observation_space=observation_space, state_space=state_space,
                       action_space=action_space, device=device)  # fmt: skip
        GaussianMixin.__init__(self, clip_actions=True, clip_log_std=True, min_log_std=-20, max_log_std=2)
        self.net = torch.nn.Sequential(torch.nn.Linear(self.num_observations, 64), torch.nn.Tanh(),
                                       torch.nn.Linear(64, 64), torch.nn.Tanh(),
                                       torch.nn.Linear(64, self.num_actions))  # fmt: skip
        torch.nn.init.zeros_(self.net[-1].bias)  # residual actions: a zero mean is the analytical controller
        self.net[-1].weight.data.mul_(0.01)
        self.log_std_parameter = torch.nn.Parameter(torch.full((self.num_actions,), -2.0))

    def compute(self, inputs, role):
        return self.net(inputs["observations"]), {"log_std": self.log_std_parameter}


class Value(DeterministicMixin, Model):
    def __init__(self, observation_space, state_space, action_space, device):
        Model.__init__(self, observation_space=observation_space, state_space=state_space,
                       action_space=action_space, device=device)  # fmt: skip
        DeterministicMixin.__init__(self)
        self.net = torch.nn.Sequential(torch.nn.Linear(self.num_observations, 64), torch.nn.Tanh(),
                                       torch.nn.Linear(64, 64), torch.nn.Tanh(), torch.nn.Linear(64, 1))  # fmt: skip

    def compute(self, inputs, role):
        return self.net(inputs["observations"]), {}


def train(num_envs: int = 64, timesteps: int = 2000, rollouts: int = 64, seed: int = 0, out: str = "runs/skrl",
          curve: LearningCurve | None = None, **env_kwargs):  # fmt: skip
    """Train PPO for ``timesteps`` vector steps; returns the agent (its memory holds the last rollout).
    ``curve`` records the training episodes."""
    set_seed(seed)
    venv = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP, **env_kwargs)  # fmt: skip
    if curve is not None:
        venv = RecordLearningCurve(venv, curve)
    env = wrap_env(venv, wrapper="gymnasium")
    device = env.device
    memory = RandomMemory(memory_size=rollouts, num_envs=env.num_envs, device=device)
    models = {"policy": Policy(env.observation_space, env.state_space, env.action_space, device),
              "value": Value(env.observation_space, env.state_space, env.action_space, device)}  # fmt: skip
    cfg = PPO_CFG()
    cfg.rollouts = rollouts
    cfg.learning_epochs = 5
    cfg.mini_batches = 4
    cfg.learning_rate = 3e-4
    cfg.grad_norm_clip = 0.5
    cfg.observation_preprocessor = RunningStandardScaler
    cfg.observation_preprocessor_kwargs = {"size": env.observation_space, "device": device}
    cfg.value_preprocessor = RunningStandardScaler
    cfg.value_preprocessor_kwargs = {"size": 1, "device": device}
    cfg.experiment.directory = out
    cfg.experiment.write_interval = "auto"
    cfg.experiment.checkpoint_interval = "auto"
    agent = PPO(models=models, memory=memory, cfg=cfg, observation_space=env.observation_space,
                state_space=env.state_space, action_space=env.action_space, device=device)  # fmt: skip
    trainer = SequentialTrainer(cfg={"timesteps": timesteps, "headless": True, "disable_progressbar": True},
                                env=env, agents=agent)  # fmt: skip
    trainer.train()
    env.close()
    return agent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--timesteps", type=int, default=2000, help="vector steps (x num-envs env steps)")
    ap.add_argument("--rollouts", type=int, default=64, help="vector steps per PPO update")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/skrl")
    args = ap.parse_args()
    t0 = time.time()
    steps = args.timesteps * args.num_envs
    curve = LearningCurve(every=max(1, steps // 8))
    train(args.num_envs, args.timesteps, args.rollouts, args.seed, args.out, curve=curve, scenario=args.scenario,
          terminate_on_collision=False, stagger_episodes=True)  # fmt: skip
    dt = time.time() - t0
    print(curve.table())
    print(f"{steps} env steps in {dt:.0f} s ({steps / dt:.0f} env steps/s with updates) -> {args.out}")


if __name__ == "__main__":
    main()
