#!/usr/bin/env python
"""Apply docs/integrations.md's CleanRL changes to a copy of CleanRL's ``ppo_continuous_action.py``.

    python research/cleanrl_patch.py ppo_continuous_action.py cleanrl_nsf.py
    python cleanrl_nsf.py --env-id nullspace_formation:NullSpaceFormation-v0 --num-envs 8 --no-cuda \
        --total-timesteps 200000

The script of vwxyzjn/cleanrl at commit fe8d8a03 (needs ``tyro`` and ``tensorboard``). The changes are those the
docs list (gymnasium 1.x's ``TransformObservation`` and ``SAME_STEP``, the batched ``final_info``), the staggered
first episodes and the learning curve; the per-episode and SPS prints are dropped so that the curve is
readable. The docs' "Learning curves" table has this run's first and last rows.
"""

from __future__ import annotations

import sys
from pathlib import Path

EDITS = [
    ("import tyro\n", "import tyro\nfrom nullspace_formation.tools.curve import LearningCurve, RecordLearningCurve\n"),
    ('env = gym.make(env_id, render_mode="rgb_array")', 'env = gym.make(env_id, render_mode="rgb_array", stagger_episodes=True)'),
    ("            env = gym.make(env_id)\n", "            env = gym.make(env_id, stagger_episodes=True)\n"),
    ("lambda obs: np.clip(obs, -10, 10))", "lambda obs: np.clip(obs, -10, 10), env.observation_space)"),
    ("""    envs = gym.vector.SyncVectorEnv(
        [make_env(args.env_id, i, args.capture_video, run_name, args.gamma) for i in range(args.num_envs)]
    )""", """    curve = LearningCurve(every=args.total_timesteps // 8)
    envs = RecordLearningCurve(gym.vector.SyncVectorEnv(
        [make_env(args.env_id, i, args.capture_video, run_name, args.gamma) for i in range(args.num_envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    ), curve)"""),
    ("""            if "final_info" in infos:
                for info in infos["final_info"]:
                    if info and "episode" in info:
                        print(f"global_step={global_step}, episodic_return={info['episode']['r']}")
                        writer.add_scalar("charts/episodic_return", info["episode"]["r"], global_step)
                        writer.add_scalar("charts/episodic_length", info["episode"]["l"], global_step)""",
     """            if "final_info" in infos and "episode" in infos["final_info"]:
                episode = infos["final_info"]["episode"]
                for i in np.flatnonzero(infos["final_info"]["_episode"]):
                    writer.add_scalar("charts/episodic_return", episode["r"][i], global_step)
                    writer.add_scalar("charts/episodic_length", episode["l"][i], global_step)"""),
    ('        print("SPS:", int(global_step / (time.time() - start_time)))\n', ""),
    ("    envs.close()\n    writer.close()", "    print(curve.table())\n    envs.close()\n    writer.close()"),
]


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    text = Path(sys.argv[1]).read_text()
    for old, new in EDITS:
        if old not in text:
            print(f"{sys.argv[1]}: not the script this patch knows (missing: {old.splitlines()[0].strip()!r})",
                  file=sys.stderr)  # fmt: skip
            return 1
        text = text.replace(old, new, 1)
    Path(sys.argv[2]).write_text(text)
    print(f"wrote {sys.argv[2]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
