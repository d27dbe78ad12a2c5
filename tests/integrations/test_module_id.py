"""``nullspace_formation:NullSpaceFormation-v0`` works in a fresh process that never imported the package.

Remote workers (RLlib's env runners, a ``SubprocVecEnv`` started with ``spawn``, another Ray node) build the
env from its id alone. gymnasium imports the module named before the colon, which registers the env; the
bare ``NullSpaceFormation-v0`` is unknown in such a process. The children here are started with ``spawn``
(a new interpreter), and this module imports neither the package nor gymnasium at its top level, so the
children start without them.
"""

from __future__ import annotations

import multiprocessing as mp

import pytest

MODULE_ID = "nullspace_formation:NullSpaceFormation-v0"


def _make_single(env_id: str) -> tuple[bool, tuple[int, ...], float]:
    import sys

    import gymnasium as gym
    import numpy as np

    imported_before = "nullspace_formation" in sys.modules
    env = gym.make(env_id)
    obs, _ = env.reset(seed=3)
    _, reward, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
    env.close()
    return imported_before, obs.shape, float(reward)


def _make_vector(env_id: str) -> tuple[bool, str, tuple[int, ...]]:
    import sys

    import gymnasium as gym

    imported_before = "nullspace_formation" in sys.modules
    venv = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point")
    obs, _ = venv.reset(seed=3)
    venv.close()
    return imported_before, type(venv.unwrapped).__name__, obs.shape


def _make_bare_id() -> str:
    import gymnasium as gym

    try:
        gym.make("NullSpaceFormation-v0")
    except gym.error.Error as e:  # NameNotFound: nothing registered it in this process
        return type(e).__name__
    return "made"


@pytest.fixture
def pool():
    """A fresh interpreter for each test."""
    with mp.get_context("spawn").Pool(1) as p:
        yield p


def test_module_id_makes_the_env_in_a_fresh_process(pool):
    imported_before, shape, reward = pool.apply(_make_single, (MODULE_ID,))
    assert not imported_before  # the child really started without the package
    # the same episode as in this process (seeded), so the id names the same env
    import gymnasium as gym
    import numpy as np

    import nullspace_formation  # noqa: F401

    env = gym.make("NullSpaceFormation-v0")
    obs, _ = env.reset(seed=3)
    _, r, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
    assert shape == obs.shape and reward == float(r)


def test_module_id_makes_the_native_vector_env_in_a_fresh_process(pool):
    imported_before, name, shape = pool.apply(_make_vector, (MODULE_ID,))
    assert not imported_before
    assert name == "NullSpaceFormationVectorEnv" and shape[0] == 3


def test_bare_id_is_unknown_in_a_fresh_process(pool):
    assert pool.apply(_make_bare_id) == "NameNotFound"
