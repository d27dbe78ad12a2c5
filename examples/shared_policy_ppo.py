#!/usr/bin/env python
"""Train one residual PPO policy shared by every robot (parameter sharing), then score it with ``nsf score``.

    python examples/shared_policy_ppo.py --timesteps 30000 --out runs/shared
    nsf score --policy runs/shared/shared_policy.zip --suite standard --episodes 32

The environment is the batched multi-agent form (:mod:`nullspace_formation.frontends.sb3_agents`): B environments x
N agents in one core call, one SB3 slot per agent. Each agent sees its PettingZoo observation and acts on its
own (u, omega) residual; the team reward is shared. The saved model's sidecar marks it ``shared_agents`` so
that ``nsf score`` runs it robot by robot on the suite's episodes.
"""

from __future__ import annotations

import argparse
import time

from rich.console import Console
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from nullspace_formation.frontends.sb3_agents import make_agent_vec_env
from nullspace_formation.tools.policy import save_policy
from nullspace_formation.tools.scoring import score
from nullspace_formation.tools.training import init_residual_head


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--timesteps", type=int, default=30_000, help="agent-slot steps (B x N per env step)")
    ap.add_argument("--n-envs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/shared")
    ap.add_argument("--score-suite", default="standard")
    ap.add_argument("--score-episodes", type=int, default=16)
    args = ap.parse_args()

    env_kwargs = {"scenario": args.scenario, "action_mode": "residual", "residual_scale": 0.3,
                  "w_proximity": 1.0, "terminate_on_collision": False}
    venv = VecNormalize(VecMonitor(make_agent_vec_env(args.n_envs, seed=args.seed, **env_kwargs)))
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=512, n_epochs=5, seed=args.seed, device="cpu",
                policy_kwargs={"net_arch": [64, 64], "log_std_init": -2.0}, verbose=0)
    init_residual_head(model, 0.1)
    t0 = time.time()
    model.learn(args.timesteps, progress_bar=True)
    path = f"{args.out}/shared_policy.zip"
    save_policy(model, venv, path, env_kwargs, {"policy_kind": "shared_agents"})
    Console().print(f"trained {args.timesteps} agent steps in {time.time() - t0:.0f} s -> {path}")
    score(path, args.score_suite, episodes=args.score_episodes)


if __name__ == "__main__":
    main()
