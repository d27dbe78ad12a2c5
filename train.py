#!/usr/bin/env python
"""Train a residual PPO policy on NullSpaceFormation (also ``nsf train``).

    python train.py                                  # realistic family, 200k steps, 16 envs, seed 0
    python train.py --timesteps 50000 --n-envs 8 --out runs/quick
    python train.py --config my_run.toml             # TrainConfig fields as TOML keys; flags override them
    python train.py --resume runs/train/checkpoints/ppo_100000_steps.zip --timesteps 100000 --out runs/more

Writes OUT/best_model.zip (+ .json env kwargs, + .vecnormalize.pkl), OUT/final_model.zip, checkpoints,
tensorboard logs (OUT/tb), OUT/eval_log.json and OUT/summary.json; score a model with
``nsf score --policy OUT/best_model.zip --suite realistic``. A resumed run keeps the checkpoint's env
settings (flags that contradict them are an error). Ctrl-C saves a checkpoint and the summary, exit code 130. The commands that trained the committed policy
(``baselines/ppo_realistic/``) are in ``baselines/INTRO.md``; docs/training.md describes every option.
"""

from __future__ import annotations

import argparse
import sys

from nullspace_formation.tools.training import (
    EXIT_INTERRUPTED,
    add_arguments,
    config_from_args,
    given_fields,
    train,
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
        cfg.validate()
    except (ValueError, TypeError) as exc:  # ScenarioError (a bad config file) is a ValueError
        parser.error(str(exc))
    try:
        summary = train(cfg, progress=not args.no_progress, given=given_fields(args))
    except (ValueError, FileNotFoundError) as exc:
        print(f"train.py: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # before learning started: nothing to save
        print("train.py: interrupted before training started", file=sys.stderr)
        return EXIT_INTERRUPTED
    if summary["interrupted"]:
        print(f"train.py: interrupted at {summary['timesteps']} steps; saved {summary['last_checkpoint']}",
              file=sys.stderr)  # fmt: skip
        return EXIT_INTERRUPTED
    return 0


if __name__ == "__main__":
    sys.exit(main())
