"""CleanRL's ``ppo_continuous_action.py`` with the changes of docs/integrations.md ("CleanRL").

CleanRL is a set of scripts, not a library: the test runs the documented blocks (the script's ``make_env``
under ``SyncVectorEnv``, and its episode logging) in the script's rollout loop, with random actions in place
of the agent, and checks what the script relies on: the step after an episode's end is the first step of
the next episode, so every stored transition belongs to an episode and each episode is stored with the
length the env reports.
"""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
from docblocks import recipe

NUM_ENVS, NUM_STEPS = 2, 620  # more than one 500-step episode per environment


class _Writer:
    def __init__(self) -> None:
        self.scalars: list[tuple[str, float, int]] = []

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self.scalars.append((tag, float(value), step))


def _envs(autoreset_mode: str | None = None) -> dict:
    code = recipe("cleanrl-env")
    if autoreset_mode is not None:  # the control below: the same script on gymnasium's default mode
        assert "autoreset_mode=gym.vector.AutoresetMode.SAME_STEP" in code
        code = code.replace("AutoresetMode.SAME_STEP", f"AutoresetMode.{autoreset_mode}")
    args = SimpleNamespace(env_id="nullspace_formation:NullSpaceFormation-v0", num_envs=NUM_ENVS,
                           capture_video=False, gamma=0.99, seed=1, total_timesteps=NUM_STEPS * NUM_ENVS)  # fmt: skip
    ns: dict = {"args": args, "run_name": "test"}
    exec(compile(code, "docs/integrations.md", "exec"), ns)
    assert isinstance(ns["envs"].single_action_space, gym.spaces.Box)  # the script's assertion
    return ns


def test_cleanrl_loop_stores_each_episode_once():
    ns = _envs()
    envs, log, writer = ns["envs"], [], _Writer()
    ns.update(print=log.append, writer=writer)
    next_obs, _ = envs.reset(seed=ns["args"].seed)
    envs.action_space.seed(0)
    stored = np.zeros(NUM_ENVS, int)  # transitions the script has stored in the current episode
    stored_lengths, reported = [], []
    log_code = compile(recipe("cleanrl-log"), "docs/integrations.md", "exec")
    for global_step in range(NUM_STEPS):
        assert np.all(np.abs(next_obs) <= 10)  # make_env's clip
        next_obs, reward, terminations, truncations, infos = envs.step(envs.action_space.sample())
        stored += 1
        ns.update(infos=infos, global_step=global_step)
        exec(log_code, ns)
        for i in np.flatnonzero(np.logical_or(terminations, truncations)):
            stored_lengths.append(int(stored[i]))
            stored[i] = 0
            reported.append(int(infos["final_info"]["episode"]["l"][i]))
    envs.close()
    # the first episodes are staggered: they end at different steps, and the curve counts the ones after them
    assert len(set(stored_lengths[:NUM_ENVS])) == NUM_ENVS
    curve = ns["curve"]
    assert len(curve.rows) == 8  # its last row closes at the last step
    assert sum(r["episodes"] for r in curve.rows) == len(stored_lengths) - NUM_ENVS
    assert len(stored_lengths) >= NUM_ENVS  # every environment finished an episode
    assert stored_lengths == reported  # no transition outside an episode
    assert len(log) == len(stored_lengths) and all(line.startswith("global_step=") for line in log)
    assert [t for t, *_ in writer.scalars] == ["charts/episodic_return", "charts/episodic_length"] * len(log)


def test_next_step_autoreset_would_store_reset_steps():
    # The script assumes same-step resets (gymnasium 0.29's). Under gymnasium 1.x's default it would store
    # one transition per episode end from the last observation to the reset one (reward 0), which the
    # recipe's SAME_STEP rules out.
    envs = _envs("NEXT_STEP")["envs"]
    envs.reset(seed=1)
    envs.action_space.seed(0)
    reset_steps, prev_done = 0, np.zeros(NUM_ENVS, bool)
    for _ in range(NUM_STEPS):
        _, reward, term, trunc, _ = envs.step(envs.action_space.sample())
        reset_steps += int(np.sum(prev_done & (reward == 0) & ~term & ~trunc))
        prev_done = term | trunc
    envs.close()
    assert reset_steps >= NUM_ENVS
