#!/usr/bin/env python
"""Train a policy on NullSpaceFormation (also ``nsf train``).

    python train.py                                  # the choice recipe of baselines/choice_ppo_realistic/
    python train.py --config recipes/demo.toml       # the same on make demo's budget (about 3 minutes)
    python train.py --config recipes/residual_v0.toml --out runs/ppo   # a residual PPO
    python train.py --config my_run.toml             # TrainConfig fields as TOML keys; flags override them
    python train.py --resume runs/train/checkpoints/ppo_100000_steps.zip --timesteps 100000 --out runs/more

By default: behaviour cloning and DAgger of the observed planner on SB3's policy, then sb3-contrib's
MaskablePPO on the semi-MDP of its decisions near obstacles, on the realistic family over baseline_plus.

Writes OUT/best_model.zip (+ .json env kwargs, + .vecnormalize.pkl), OUT/final_model.zip, checkpoints,
tensorboard logs (OUT/tb), OUT/eval_log.json and OUT/summary.json; score a model with
``nsf score --policy OUT/best_model.zip --suite realistic``. A resumed run keeps the checkpoint's env
settings (flags that contradict them are an error). Ctrl-C saves a checkpoint and the summary, exit code 130. The commands that trained the
committed policies are in ``baselines/INTRO.md``; docs/training.md describes every option.
"""

from __future__ import annotations

import argparse
import os
import sys

# Before torch starts its OpenMP runtime: idle OpenMP workers sleep instead of spinning. Spinning workers took
# the cores from the env step: 40,960 PPO steps took 148 s with the default policy and 16 s with PASSIVE on
# the 2-core machine (docs/training.md). A value the user set wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from nullspace_formation.tools.training import add_arguments, config_from_args, run_command  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
        cfg.validate()
    except (ValueError, TypeError) as exc:  # ScenarioError (a bad config file) is a ValueError
        parser.error(str(exc))
    return run_command(cfg, args, "train.py")


if __name__ == "__main__":
    sys.exit(main())
