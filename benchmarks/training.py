#!/usr/bin/env python
"""End-to-end training throughput of ``train.py`` (stable-baselines3 / sb3-contrib on the batched SB3 adapter):
simulator env-steps/s of ``model.learn`` for the default recipe's PPO phase and a few residual PPO sizes, where
the time goes (rollouts: policy inference, env steps and the buffer; updates: the gradient steps), and the
wall time of the default recipe's teacher phase per labelled episode.

    python benchmarks/training.py [--timesteps 500000] [--out docs/benchmarks.md]

Each PPO row is one ``train.py`` run (``tools.training.train``) on the ``realistic`` family with one evaluation
of 8 validation episodes at the end and no checkpoint in between: the first two are ``python train.py``'s
recipe without its teacher phase (MaskablePPO on the semi-MDP of the decisions, and with plain GAE over every
step), the others residual PPO (``recipes/residual_v0.toml``). The teacher row runs the recipe's teacher phase
alone on 128 episodes (behaviour cloning, no DAgger round) and reports its wall time. Prints a table; ``--out``
writes it into the file's ``training`` section and its results file (benchmarks/results/training.json,
benchmarks/tables.py).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as train.py: before torch loads (docs/training.md)

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from nullspace_formation.tools.training import TrainConfig, train  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tables import TRAINING_COLUMNS, block, save, training_cells, training_teacher_line, write_block  # noqa: E402

RESIDUAL = TrainConfig.from_toml(Path(__file__).resolve().parents[1] / "recipes" / "residual_v0.toml")
#: (label, base config, n_envs, n_steps, batch_size, n_epochs, net_arch, other fields)
ROWS = (
    ("choice recipe (default), PPO phase", TrainConfig(), 512, 64, 4096, 4, (256, 256), {"init_from": "none"}),
    ("the same, plain GAE over every step", TrainConfig(), 512, 64, 4096, 4, (256, 256),
     {"init_from": "none", "semi_mdp": False}),
    ("residual, 64 x 64", RESIDUAL, 512, 32, 4096, 4, (64, 64), {}),
    ("residual, more epochs", RESIDUAL, 512, 32, 4096, 10, (64, 64), {}),
    ("residual, wider net", RESIDUAL, 512, 32, 4096, 4, (256, 256), {}),
    ("residual, fewer envs", RESIDUAL, 64, 64, 1024, 5, (64, 64), {}),
)  # fmt: skip
#: the teacher phase's row: its episodes (behaviour cloning only)
TEACHER_EPISODES = 128


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--timesteps", type=int, default=500_000, help="env steps per row")
    ap.add_argument("--rows", type=int, nargs="+", default=None, help="only these rows (0-based)")
    ap.add_argument("--out", default=None, help="write the table into this markdown file's training section")
    args = ap.parse_args()
    console = Console()
    picked = [ROWS[i] for i in (args.rows if args.rows is not None else range(len(ROWS)))]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, base, n_envs, n_steps, batch, epochs, arch, other) in enumerate(picked):
            console.print(f"[{i + 1}/{len(picked)}] {label}: {args.timesteps:,} env steps "
                          f"(about {args.timesteps / 20000:.0f}-{args.timesteps / 4000:.0f} s) ...")  # fmt: skip
            cfg = replace(base, scenario="realistic", timesteps=args.timesteps, n_envs=n_envs,
                          n_steps=n_steps, batch_size=batch, n_epochs=epochs, net_arch=arch,
                          eval_every=10**12, eval_episodes=8, eval_search=0, checkpoint_every=10**12,
                          out=f"{tmp}/{i}", **other)  # fmt: skip
            t0 = time.perf_counter()
            s = train(cfg, progress=False)
            results.append((label, cfg, s, time.perf_counter() - t0))
        console.print(f"teacher phase: {TEACHER_EPISODES} episodes labelled by the observed planner, one fit ...")
        cfg = replace(TrainConfig(), teacher_episodes=TEACHER_EPISODES, dagger_rounds=0, timesteps=1, n_envs=8,
                      n_steps=8, batch_size=64, eval_every=10**12, eval_episodes=8, eval_search=0,
                      checkpoint_every=10**12, out=f"{tmp}/teacher")  # fmt: skip
        teacher_s = train(cfg, progress=False)["timing"]["teacher_s"]
    data = {"timesteps": args.timesteps, "date": time.strftime("%Y-%m-%d %H:%M"), "cpus": os.cpu_count(),
            "rows": [{"run": label, "n_envs": cfg.n_envs, "n_steps": cfg.n_steps, "batch_size": cfg.batch_size,
                      "n_epochs": cfg.n_epochs, "net_arch": list(cfg.net_arch), "env_steps_per_s": s["env_steps_per_s"],
                      "rollout_s": s["timing"]["rollout_s"], "update_s": s["timing"]["update_s"]}
                     for label, cfg, s, _ in results],
            "teacher_episodes": TEACHER_EPISODES, "teacher_s": teacher_s}  # fmt: skip
    t = Table(title="train.py throughput")
    for c in TRAINING_COLUMNS:
        t.add_column(c, justify="right")
    for r in data["rows"]:
        t.add_row(*training_cells(r))
    console.print(t)
    console.print(training_teacher_line(data))
    if args.out:
        write_block("training", block("training", data), args.out)
        console.print(f"wrote {args.out} and {save('training', data, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
