"""NullSpaceFormation: a formation of unicycle robots under the null-space controller of Leica et al.

``import nullspace_formation`` registers the gymnasium environment ``NullSpaceFormation-v0`` (when the
gymnasium front end is present). The physics lives in one batched core: :mod:`nullspace_formation.sim.core`.
"""

from __future__ import annotations

import os

__version__ = "0.1.0"


def _numba_cache_dir() -> None:
    """Key numba's on-disk cache by a hash of this package's sources.

    numba's ``cache=True`` does not notice an edit to a jitted function in *another* file (numba issue
    #1833): a kernel that inlines an edited helper would keep running the old code. A cache directory per
    source hash makes every edit start from a fresh cache. ``NUMBA_CACHE_DIR`` set by the user wins.
    """
    import hashlib
    from pathlib import Path

    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    here = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for f in sorted(here.rglob("*.py")):
        h.update(str(f.relative_to(here)).encode())
        h.update(f.read_bytes())
    path = here / "__pycache__" / f"numba-{h.hexdigest()[:12]}"
    try:  # mark the current cache as the most recently used one
        os.utime(path)
    except OSError:
        pass
    _prune_caches(path, keep=3)
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    import numba.core.config

    numba.core.config.CACHE_DIR = str(path)


def _prune_caches(current, keep: int) -> None:
    """Delete all but the ``keep`` most recently used cache directories (by modification time, which each
    import of their sources refreshes); each edit of the package leaves one of about 5 MB behind. Best
    effort, and never the current one."""
    import shutil

    try:
        old = [d for d in current.parent.glob("numba-*") if d.is_dir() and d != current]
        old.sort(key=lambda d: d.stat().st_mtime, reverse=True)
    except OSError:
        return
    for d in old[max(0, keep - 1) :]:
        shutil.rmtree(d, ignore_errors=True)


_numba_cache_dir()


def _tbb_library() -> str | None:
    """Path of the ``tbb`` wheel's ``libtbb.so.12``: under the environment's prefix, the user base
    (``pip install --user``), or wherever the installed distribution's file list puts it."""
    import site
    import sys

    for base in dict.fromkeys((sys.prefix, sys.base_prefix, site.getuserbase())):
        path = os.path.join(base, "lib", "libtbb.so.12")
        if os.path.exists(path):
            return path
    try:
        from importlib.metadata import PackageNotFoundError, distribution

        files = distribution("tbb").files or []
    except (ImportError, PackageNotFoundError):
        return None
    for f in files:
        if f.name == "libtbb.so.12":
            path = str(f.locate())
            return path if os.path.exists(path) else None
    return None


def _preload_tbb() -> None:
    """Let numba's parallel kernels run on Intel TBB (the ``tbb`` wheel, a dependency on Linux x86-64).

    numba's TBB threading layer links ``libtbb.so.12`` without a search path, and pip installs it in
    ``<prefix>/lib``, which the dynamic loader does not search in a virtual environment: numba would then
    fall back to GNU OpenMP. Loading the library by its path first lets numba find it, provided no numba
    parallel region has run yet in the process (numba picks its layer once). TBB is numba's first choice when
    it loads, and the only layer numba documents as both thread- and fork-safe. On this project's machines it
    is 25-70 % faster than OpenMP with sleeping workers at B = 1,024-4,096, within 5 % of spinning ones, and
    as fast as sleeping ones when other processes share the cores (docs/benchmarks.md, "Threads"). Nothing
    happens when the library is absent, or when ``NUMBA_THREADING_LAYER`` names another layer.
    """
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return
    if os.environ.get("NUMBA_THREADING_LAYER", "default").lower() in ("omp", "workqueue"):
        return
    path = _tbb_library()
    if path is not None:
        try:
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
        except OSError:  # a broken install: numba falls back to OpenMP, as without the wheel
            pass


_preload_tbb()

# Every GNU OpenMP runtime in the process (numba's fallback layer, torch's threads) spins while it waits by
# default, which made numba's kernels 4-100x slower whenever another process shared the cores (measured in
# docs/benchmarks.md). So idle OpenMP threads sleep, whichever layer numba uses. Set before the first
# parallel region starts a runtime; an explicit OMP_WAIT_POLICY wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .scenarios.batching import batch_from_scenarios  # noqa: E402
from .scenarios.scenario import Scenario, ScenarioError, load  # noqa: E402
from .sim.core import Batch, Evaluation, Log, State, advance, evaluate, rollout  # noqa: E402

try:  # the gymnasium front end is a core dependency; registering must never break a physics-only import
    from .registration import ENV_ID, register_envs

    register_envs()
except ImportError:  # pragma: no cover
    ENV_ID = "NullSpaceFormation-v0"



def parallel_env(**kwargs):
    """A PettingZoo ``ParallelEnv`` in which each robot is an agent (see :mod:`nullspace_formation.frontends.pettingzoo_env`)."""
    from .frontends.pettingzoo_env import parallel_env as _parallel_env

    return _parallel_env(**kwargs)


__all__ = [
    "ENV_ID", "Batch", "Evaluation", "Log", "Scenario", "ScenarioError", "State",
    "advance", "batch_from_scenarios", "evaluate", "load", "parallel_env", "rollout",
]  # fmt: skip
