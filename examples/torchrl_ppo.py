#!/usr/bin/env python
"""PPO with TorchRL on each of the env's three forms.

    python examples/torchrl_ppo.py --form vector --num-envs 32 --frames 100000    # native vector env
    python examples/torchrl_ppo.py --form single --frames 20000                   # GymEnv, one env
    python examples/torchrl_ppo.py --form pettingzoo --frames 20000               # one policy, every robot

- ``single``: ``GymEnv("nullspace_formation:NullSpaceFormation-v0")``.
- ``vector``: ``GymWrapper`` over the native vector env made with ``autoreset_mode=DISABLED``: TorchRL resets
  the finished environments itself (``reset(options={"reset_mask": ...})``), which is the mode it prefers
  (it refuses gymnasium's default ``NEXT_STEP``).
- ``pettingzoo``: ``PettingZooWrapper`` over ``nullspace_formation.parallel_env(...)``. TorchRL groups the
  agents ``robot_0 .. robot_{N-1}`` as ``"robot"``: one network applied to each robot's observation is one
  policy shared by the robots, each acting on its own ``(u, omega)`` residual; each robot gets the team reward.

Residual actions: a zero action is the analytical controller, so the policy's mean starts near zero.

In the vector form the environments' first episodes are staggered (``stagger_episodes=True``, docs/env.md), so
that episodes end from the first batches on, and
:class:`~nullspace_formation.tools.curve.RecordLearningCurve` prints the return, collision rate and success rate
of the training episodes at eight points, then a table of them. The other forms print TorchRL's mean episode
return of each batch.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import Compose, DoubleToFloat, GymEnv, GymWrapper, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import nullspace_formation
from nullspace_formation.tools.curve import LearningCurve, RecordLearningCurve

ENV_ID = "nullspace_formation:NullSpaceFormation-v0"
FORMS = ("single", "vector", "pettingzoo")


def make_env(form: str, num_envs: int = 16, seed: int = 0, curve: LearningCurve | None = None, **env_kwargs):
    """The TorchRL env of one form (see the module docstring), with float32 rewards and episode returns;
    ``curve`` records the vector form's episodes."""
    if form == "single":
        env = GymEnv(ENV_ID, **env_kwargs)
    elif form == "vector":
        venv = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                            autoreset_mode=gym.vector.AutoresetMode.DISABLED, **env_kwargs)  # fmt: skip
        env = GymWrapper(venv if curve is None else RecordLearningCurve(venv, curve))
    elif form == "pettingzoo":
        env = PettingZooWrapper(nullspace_formation.parallel_env(**env_kwargs))
    else:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    env.set_seed(seed)
    group = ("robot",) if form == "pettingzoo" else ()
    returns = RewardSum(in_keys=[group + ("reward",)], out_keys=[group + ("episode_reward",)])
    return TransformedEnv(env, Compose(DoubleToFloat(), StepCounter(), returns))


def make_actor_critic(env, form: str, hidden: int = 64):
    """A Gaussian policy and a value network over the env's observation (each robot's, for ``pettingzoo``)."""
    group = ("robot",) if form == "pettingzoo" else ()
    obs_key, act_key = group + ("observation",), group + ("action",)
    n_obs, n_act = env.full_observation_spec[obs_key].shape[-1], env.full_action_spec[act_key].shape[-1]
    net = MLP(in_features=n_obs, out_features=2 * n_act, num_cells=[hidden, hidden], activation_class=torch.nn.Tanh)
    with torch.no_grad():  # residual actions: start near the analytical controller, small exploration
        net[-1].weight.mul_(0.01)
        net[-1].bias.zero_()
        net[-1].bias[n_act:] = -2.0
    module = TensorDictModule(torch.nn.Sequential(net, NormalParamExtractor()), in_keys=[obs_key],
                              out_keys=[group + ("loc",), group + ("scale",)])  # fmt: skip
    spec = env.full_action_spec[act_key]
    actor = ProbabilisticActor(module, spec=spec, in_keys=[group + ("loc",), group + ("scale",)],
                               out_keys=[act_key], distribution_class=TanhNormal,
                               distribution_kwargs={"low": spec.space.low, "high": spec.space.high},
                               return_log_prob=True, log_prob_key=group + ("action_log_prob",))  # fmt: skip
    value = ValueOperator(MLP(in_features=n_obs, out_features=1, num_cells=[hidden, hidden],
                              activation_class=torch.nn.Tanh),
                          in_keys=[obs_key], out_keys=[group + ("state_value",)])  # fmt: skip
    return actor, value


def train(form: str = "vector", frames: int = 100_000, frames_per_batch: int = 2048, num_envs: int = 16,
          epochs: int = 4, minibatch: int = 256, seed: int = 0, curve: LearningCurve | None = None,
          **env_kwargs) -> dict:  # fmt: skip
    """PPO for ``frames`` env steps; returns the mean episode return of each batch, the speed and the last
    batch (a TensorDict). ``curve`` records the vector form's episodes."""
    torch.manual_seed(seed)
    env = make_env(form, num_envs, seed, curve, **env_kwargs)
    actor, value = make_actor_critic(env, form)
    group = ("robot",) if form == "pettingzoo" else ()
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=frames)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(),
                          batch_size=minibatch)  # fmt: skip
    loss = ClipPPOLoss(actor, value, clip_epsilon=0.2, entropy_coeff=0.0, normalize_advantage=True)
    keys = {"advantage": group + ("advantage",), "value_target": group + ("value_target",),
            "value": group + ("state_value",), "sample_log_prob": group + ("action_log_prob",),
            "action": group + ("action",), "reward": group + ("reward",)}  # fmt: skip
    if form == "pettingzoo":  # the robots' own done flags (the group's), shaped as their rewards
        keys.update(done=("robot", "done"), terminated=("robot", "terminated"))
    loss.set_keys(**keys)
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=value, average_gae=False)
    gae.set_keys(**{k: v for k, v in keys.items() if k not in ("sample_log_prob", "action")})
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)

    returns, t0, n = [], time.time(), 0
    for data in collector:
        n += data.numel()
        with torch.no_grad():
            gae(data)
        done = data["next", "done"].squeeze(-1)  # the env's (for pettingzoo: any robot's, i.e. the team's)
        if done.any():
            returns.append(float(data["next"][group + ("episode_reward",)][done].mean()))
        buffer.extend(data.reshape(-1))
        for _ in range(epochs):
            for _ in range(frames_per_batch // minibatch):
                batch = buffer.sample()
                terms = loss(batch)
                total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                optim.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                optim.step()
        collector.update_policy_weights_()
    collector.shutdown()
    dt = time.time() - t0
    return {"frames": n, "seconds": dt, "returns": returns, "last": data}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--form", choices=FORMS, default="vector")
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--frames", type=int, default=100_000, help="env steps (vector form: all environments')")
    ap.add_argument("--frames-per-batch", type=int, default=2048)
    ap.add_argument("--num-envs", type=int, default=16, help="vector form only")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-episode-steps", type=int, default=None, help="default: the scenario's horizon")
    args = ap.parse_args()
    env_kwargs = {"scenario": args.scenario, "terminate_on_collision": False}
    if args.max_episode_steps is not None:
        env_kwargs["max_episode_steps"] = args.max_episode_steps
    curve = None
    if args.form == "vector":
        curve = LearningCurve(every=max(1, args.frames // 8))
        env_kwargs["stagger_episodes"] = True
    out = train(args.form, args.frames, args.frames_per_batch, args.num_envs, seed=args.seed, curve=curve,
                **env_kwargs)  # fmt: skip
    if curve is not None:
        print(curve.table())
    else:
        points = out["returns"][:: max(1, len(out["returns"]) // 8)]
        print("mean episode return of every few batches:", " ".join(f"{r:.1f}" for r in points) or "none ended")
    print(f"{args.form}: {out['frames']} env steps in {out['seconds']:.0f} s "
          f"({out['frames'] / out['seconds']:.0f} env steps/s with updates)")  # fmt: skip


if __name__ == "__main__":
    main()
