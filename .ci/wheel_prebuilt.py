"""Run by .ci/run in a throwaway venv holding only the built wheel, with an empty kernel cache: the first
``gym.make`` step and the first step of a vector env of 1,024 environments load the wheel's prebuilt kernels
and compile none of them.

How "no compile" is detected, three ways: the package's count of kernels numba saved after compiling them
(``runtime.SOURCES["compiled"]``: numba saves every compiled function of the package through its cache file
class) is 0; numba's own counters (``dispatcher.stats.cache_misses``, a miss is a compile) are 0 for every
compiled function of the package; and the empty kernel directory holds no kernel data file (``*.nbc``)
afterwards."""

import sys
import time

t0 = time.perf_counter()
import gymnasium as gym  # noqa: E402
import numba  # noqa: E402
import numpy as np  # noqa: E402

import nullspace_formation  # noqa: E402
from nullspace_formation.sim import runtime  # noqa: E402

assert "site-packages" in nullspace_formation.__file__, nullspace_formation.__file__
assert runtime.prebuilt_dir() is not None, f"the wheel has no prebuilt kernels in {runtime.PREBUILT_ROOT}"
assert not list(runtime.kernel_dir().path.rglob("*.nbc")), "the kernel cache is not empty"
env = gym.make("NullSpaceFormation-v0")
env.reset(seed=0)
env.step(env.action_space.sample())
t_env = time.perf_counter() - t0
t1 = time.perf_counter()
venv = gym.make_vec("NullSpaceFormation-v0", num_envs=1024, vectorization_mode="vector_entry_point")
venv.reset(seed=0)
venv.step(np.zeros(venv.action_space.shape, dtype=np.float32))
t_vec = time.perf_counter() - t1
dispatchers = {id(d): d for name, m in list(sys.modules.items()) if name.startswith("nullspace_formation.")
               for d in vars(m).values() if isinstance(d, numba.core.registry.CPUDispatcher)}.values()  # fmt: skip
misses = {d.py_func.__qualname__: sum(d.stats.cache_misses.values()) for d in dispatchers}
written = sorted(str(p) for p in runtime.kernel_dir().path.rglob("*.nbc"))
print(f"first env.step {t_env:.1f} s (import included), first vector step (B = 1024) {t_vec:.1f} s more; "
      f"kernels {runtime.SOURCES}")
assert runtime.SOURCES["compiled"] == 0 and runtime.SOURCES["prebuilt"] > 0, runtime.SOURCES
assert not any(misses.values()), {k: v for k, v in misses.items() if v}
assert not written, written
