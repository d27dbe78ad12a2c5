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
writes it into the file's ``training`` section.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as train.py: before torch loads (docs/training.md)

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from nullspace_formation.tools.training import TrainConfig, train  # noqa: E402

BEGIN, END = "<!-- training:begin -->", "<!-- training:end -->"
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
    lines = [f"Command: `python benchmarks/training.py --timesteps {args.timesteps}` ({time.strftime('%Y-%m-%d %H:%M')}; "
             f"`realistic`, {os.cpu_count()} CPUs; env-steps/s of `model.learn`)", "",
             "| run | n_envs x n_steps | batch | epochs | net | env-steps/s | rollouts (s) | updates (s) |",
             "|---|---|---:|---:|---|---:|---:|---:|"]  # fmt: skip
    t = Table(title="train.py throughput")
    for c in ("run", "n_envs x n_steps", "batch", "epochs", "net", "env-steps/s", "rollouts (s)", "updates (s)"):
        t.add_column(c, justify="right")
    for label, cfg, s, _ in results:
        cells = (label, f"{cfg.n_envs} x {cfg.n_steps}", f"{cfg.batch_size}", f"{cfg.n_epochs}",
                 " x ".join(map(str, cfg.net_arch)), f"{s['env_steps_per_s']:,.0f}",
                 f"{s['timing']['rollout_s']:.1f}", f"{s['timing']['update_s']:.1f}")  # fmt: skip
        t.add_row(*cells)
        lines.append("| " + " | ".join(cells) + " |")
    console.print(t)
    teacher_line = (f"Teacher phase (`python train.py`'s behaviour cloning on {TEACHER_EPISODES} episodes, one validation "
                    f"of 8 episodes): {teacher_s:.0f} s, {teacher_s / TEACHER_EPISODES:.2f} s per labelled episode.")  # fmt: skip
    console.print(teacher_line)
    lines += ["", teacher_line]
    if args.out:
        p = Path(args.out)
        doc = p.read_text()
        block = BEGIN + "\n" + "\n".join(lines) + "\n" + END
        if BEGIN in doc:
            doc = re.sub(re.escape(BEGIN) + r".*?" + re.escape(END), block.replace("\\", "\\\\"), doc, flags=re.S)
        else:
            doc = doc.rstrip() + "\n\n" + block + "\n"
        p.write_text(doc)
        console.print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
