#!/usr/bin/env python
"""MAPPO or IPPO with BenchMARL on the batched multi-agent TorchRL env (each robot an agent, one shared policy).

    python examples/benchmarl_mappo.py --algorithm mappo --num-envs 64 --iterations 20 --out runs/benchmarl
    python examples/benchmarl_mappo.py --algorithm ippo --num-envs 64 --iterations 20 --out runs/benchmarl

BenchMARL's Python ``Experiment`` API with the package's task
(:class:`~nullspace_formation.frontends.benchmarl_task.NullSpaceFormationTask`): ``--num-envs`` formations step
in one core call, BenchMARL's collector resets the ended ones through TorchRL's ``"_reset"`` masks. MAPPO's
critic reads ``"state"`` (the whole formation's observation), IPPO's each robot's own observation. Residual
actions, BenchMARL's default MLPs and PPO settings except the ones below; its CSV logger writes under
``--out``. Prints the mean return of the training episodes that ended in each iteration (BenchMARL's
``collection/reward/episode_reward_mean``, NaN in an iteration in which none ended), read from that log.

Sets ``OMP_WAIT_POLICY=PASSIVE`` unless it is set (before torch starts its OpenMP workers): workers that spin
after each parallel torch operation take the cores from the env's kernels and from each other; on the 2-core
development machine collection took a third of the time and PPO's update half with it.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch is imported (docs/integrations.md, BenchMARL)

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from benchmarl.algorithms import IppoConfig, MappoConfig  # noqa: E402
from benchmarl.experiment import Experiment, ExperimentConfig  # noqa: E402
from benchmarl.models.mlp import MlpConfig  # noqa: E402

from nullspace_formation.frontends.benchmarl_task import NullSpaceFormationTask  # noqa: E402

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig}


def logged(folder: Path, name: str) -> list[float]:
    """The values of the scalar ``name`` that BenchMARL's CSV logger wrote, one per iteration (NaN where it had
    none: an iteration in which no episode ended)."""
    path = folder / "scalars" / f"{name}.csv"
    return [float(line.split(",")[1]) for line in path.read_text().splitlines() if line.strip()]


def train(algorithm: str = "mappo", iterations: int = 20, num_envs: int = 64, frames_per_batch: int = 6400,
          max_episode_steps: int | None = None, minibatch: int = 800, epochs: int = 4, seed: int = 0,
          out: str = "runs/benchmarl", scenario: str = "random", evaluation: bool = False,
          **task_config: Any) -> dict[str, Any]:  # fmt: skip
    """Run ``iterations`` BenchMARL iterations of ``algorithm``; returns the frames, the iterations run, the
    per-iteration mean returns and the wall time."""
    task = NullSpaceFormationTask[scenario.upper()].get_task(
        {"max_episode_steps": max_episode_steps, "stagger_episodes": True, **task_config})  # fmt: skip
    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters, config.max_n_frames = iterations, None
    config.on_policy_n_envs_per_worker = num_envs
    config.on_policy_collected_frames_per_batch = frames_per_batch
    config.on_policy_minibatch_size = minibatch
    config.on_policy_n_minibatch_iters = epochs * frames_per_batch // minibatch
    config.lr = 3e-4
    config.evaluation = evaluation
    config.evaluation_interval = frames_per_batch * max(1, iterations // 2)
    config.evaluation_episodes = 4
    config.render = False
    config.loggers = ["csv"]
    config.create_json = False
    config.checkpoint_at_end = False
    Path(out).mkdir(parents=True, exist_ok=True)
    config.save_folder = str(Path(out).resolve())
    experiment = Experiment(task=task, algorithm_config=ALGORITHMS[algorithm].get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                            seed=seed, config=config)  # fmt: skip
    t0 = time.perf_counter()
    experiment.run()
    seconds = time.perf_counter() - t0
    logs = experiment.folder_name / experiment.name
    return {"frames": experiment.total_frames, "iterations": experiment.n_iters_performed, "seconds": seconds,
            "returns": logged(logs, "collection_reward_episode_reward_mean"), "folder": str(logs)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algorithm", choices=sorted(ALGORITHMS), default="mappo")
    ap.add_argument("--scenario", choices=[t.name.lower() for t in NullSpaceFormationTask], default="random")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--frames-per-batch", type=int, default=6400, help="env steps per iteration")
    ap.add_argument("--max-episode-steps", type=int, default=None, help="default: the scenario's horizon")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--evaluation", action="store_true", help="BenchMARL's evaluation rollouts, twice a run")
    ap.add_argument("--out", default="runs/benchmarl")
    args = ap.parse_args()
    out = train(args.algorithm, args.iterations, args.num_envs, args.frames_per_batch, args.max_episode_steps,
                seed=args.seed, out=args.out, scenario=args.scenario, evaluation=args.evaluation)  # fmt: skip
    for i, r in enumerate(out["returns"]):
        print(f"iteration {i + 1:4d} | mean return of the episodes ended: {r:9.1f}")
    print(f"{args.algorithm}: {out['iterations']} iterations, {out['frames']:,} env steps in {out['seconds']:.0f} s "
          f"({out['frames'] / out['seconds']:,.0f} env steps/s); logs in {out['folder']}")  # fmt: skip


if __name__ == "__main__":
    main()
