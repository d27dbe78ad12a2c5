"""Compile the kernels a task needs once per cache, whichever process gets there first.

The first :class:`~nullspace_formation.rl.task.FormationTask` of a process calls :func:`ensure_compiled` for
its path: ``"single"`` (B below ``core.PARALLEL_MIN_BATCH``, on the calling thread: the gymnasium Env,
PettingZoo, small vector envs) or ``"vector"`` (the parallel kernels of large batches). If the kernel cache
(:mod:`nullspace_formation.sim.runtime`) has no marker for that path yet, it takes the cache's file lock,
runs a small task of that path through reset, steps with and without restarts, and the info (which compiles
every kernel those calls reach and caches it), and leaves the marker. Processes that start together wait at
the lock and then load the cached kernels instead of compiling them again. ``nsf compile`` does the same for
both paths ahead of time.

A marker written when the warm-up loaded prebuilt kernels (shipped in the wheel,
:func:`~nullspace_formation.sim.runtime.prebuilt_dir`) and compiled nothing says ``prebuilt``: it stands only
while their lookup is on (``NSF_PREBUILT=0`` and ``nsf compile`` compile the host's kernels instead).

A marker is checked, not trusted: the first call of a process also checks the cache's files
(:func:`~nullspace_formation.sim.runtime.check`). When one is damaged, it is set aside under the lock and the
path warmed up again, which recompiles what was set aside and loads the rest: one process repairs, the others
wait and load, as on a first compile.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..sim import core, runtime
from .streams import Streams

#: The paths and what they cover, for progress messages.
PATHS = {
    "single": "single env (gym.make, PettingZoo, vector envs below B = {min_batch}: the calling thread)",
    "vector": "large vector env (B >= {min_batch}: the parallel kernels)",
}
#: Roughly what a cold compile takes on a quiet 2-core machine (docs/benchmarks.md, "First use").
TYPICAL_S = {"single": 100, "vector": 30}

_DONE: set[str] = set()
_BUSY: list[str] = []
_CHECKED: list[bool] = []  # the cache's files were found intact by this process


def path_of(num_envs: int) -> str:
    return "vector" if num_envs >= core.PARALLEL_MIN_BATCH else "single"


def warm_up(path: str, task_class: Callable[..., Any]) -> None:
    """Run a task of ``path`` (``"single"`` or ``"vector"``; ``task_class`` is
    :class:`~nullspace_formation.rl.task.FormationTask`) through the calls the front ends make, so that every
    kernel they reach is compiled (or loaded from the cache)."""
    if path not in PATHS:
        raise ValueError(f"path must be one of {sorted(PATHS)}, got {path!r}")
    vector = path == "vector"
    b = core.PARALLEL_MIN_BATCH if vector else 1
    task = task_class(b, fresh_outputs=vector)
    gens = [np.random.default_rng(i) for i in range(b)]
    task.reset_envs(np.arange(b), gens)  # the single env's reset
    streams = Streams([np.random.default_rng(i) for i in range(b)])
    task.detach()
    task.reset_envs(np.arange(b), streams)  # the vector env's reset
    restart = np.zeros(b, dtype=bool)
    restart[0] = True
    for dtype in (np.float32, np.float64):  # the action space's dtype, and what numpy makes by default
        task.step(np.zeros((b, task.action_size), dtype=dtype))
        task.step(np.zeros((b, task.action_size), dtype=dtype), restart=restart, rngs=streams)
    task.infos()
    task.infos(0)


def ensure_compiled(name: str, run: Callable[[], None], what: str,
                    progress: Callable[[str], None] | None = None) -> bool:  # fmt: skip
    """Call ``run`` (which compiles the kernels of ``name``) unless the cache's marker for ``name`` says they
    are there; under the cache's file lock, so that one process compiles and the others wait, then find the
    marker and load the kernels from the cache as they use them. Returns True when this call ran ``run``.
    ``what`` names the kernels in messages; ``progress`` gets them."""
    if name in _DONE or _BUSY:
        return False
    mark = runtime.marker(name)
    if _marked(mark) and _intact():
        _DONE.add(name)
        return False
    with runtime.compile_lock(what):
        # another process may have compiled or repaired them while this one waited
        if _marked(mark) and _intact(again=True):
            _DONE.add(name)
            return False
        runtime.repair()  # damaged files: set aside (with a warning) and markers deleted; compiled again below
        if progress is not None:
            if runtime.prebuilt_dir() is not None:
                progress(f"loading {what.split(': about')[0]}, prebuilt in the package (a kernel it lacks "
                         f"compiles into {runtime.where_message()})")  # fmt: skip
            else:
                progress(f"compiling {what} into {runtime.where_message()}")
        t0 = time.perf_counter()
        before = dict(runtime.SOURCES)
        _BUSY.append(name)
        try:
            run()
        finally:
            _BUSY.remove(name)
        write_marker(mark, time.perf_counter() - t0, before)
        _CHECKED[:] = [True]
    _DONE.add(name)
    return True


def write_marker(mark, seconds: float, before: dict[str, int]) -> None:
    """Record that a warm-up (begun when :data:`~nullspace_formation.sim.runtime.SOURCES` was ``before``) left
    its kernels loadable: ``prebuilt`` when it compiled none and loaded prebuilt ones."""
    now = runtime.SOURCES
    prebuilt = now["compiled"] == before["compiled"] and now["prebuilt"] > before["prebuilt"]
    mark.write_text(("prebuilt " if prebuilt else "") + f"{seconds:.1f} s\n")


def _marked(mark) -> bool:
    """Whether the marker ``mark`` says its kernels are there: a ``prebuilt`` one only while the prebuilt
    kernels are looked up."""
    try:
        text = mark.read_text()
    except OSError:
        return False
    return not text.startswith("prebuilt") or runtime.prebuilt_dir() is not None


def _intact(again: bool = False) -> bool:
    """Whether the kernel directory's files all load (checked once per process; ``again``: check anew)."""
    if _CHECKED and not again:
        return True
    ok = not runtime.check()
    _CHECKED[:] = [True] if ok else []
    return ok


def describe(path: str) -> str:
    """``path``'s kernels and roughly how long they take to compile, for messages."""
    return (f"the kernels of the {PATHS[path].format(min_batch=core.PARALLEL_MIN_BATCH)}: about "
            f"{TYPICAL_S[path]} s on a quiet 2-core machine, then loaded from the kernel cache")  # fmt: skip


def ensure_path_compiled(path: str, task_class: Callable[..., Any],
                         progress: Callable[[str], None] | None = None) -> bool:  # fmt: skip
    """:func:`ensure_compiled` of :func:`warm_up` for ``path`` (``"single"`` or ``"vector"``)."""
    if path not in PATHS:
        raise ValueError(f"path must be one of {sorted(PATHS)}, got {path!r}")
    return ensure_compiled(path, lambda: warm_up(path, task_class), describe(path), progress)
