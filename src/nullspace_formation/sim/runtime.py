"""Where the compiled kernels are cached, how processes share that cache, and numba's threads.

Nothing here runs at import: ``import nullspace_formation`` only calls :func:`install_kernel_cache`, which
tells numba where *this package's* functions cache (no other library's functions are affected, and no
environment variable or numba setting is changed).

**Kernel cache.** numba's ``cache=True`` keys a cached function by the source of its own file only, so an
edit to a helper in another file that a kernel inlines would go unnoticed (numba issue #1833). The package's
kernels are therefore cached in a directory named by a hash of the sources of every layer that compiles
(:data:`KERNEL_LAYERS`: physics, sim, scenarios, rl; the front ends and tools compile nothing), under

1. ``$NSF_CACHE_DIR`` when set, else
2. ``$NUMBA_CACHE_DIR/nullspace_formation`` when the user set ``NUMBA_CACHE_DIR``, else
3. the platform's per-user cache directory (``platformdirs.user_cache_dir("nullspace_formation")``,
   ``~/.cache/nullspace_formation`` on Linux).

When that directory cannot be written (a read-only install or HOME), the kernels cache in a private
temporary directory for the life of the process; what the read-only directory already holds is still loaded
(so a cache filled at build time, e.g. by ``nsf compile`` in a container image, is used by every user).
``nsf cache`` shows the directory, ``nsf cache --prune`` deletes the directories of other source versions.

**Processes starting together.** The first process to need the kernels compiles them under a file lock
(:func:`compile_lock`, the ``filelock`` package) and leaves a marker; the others wait at the lock and then
load what it compiled (see :mod:`nullspace_formation.rl.warmup` and ``nsf compile``).

**Threads.** :func:`configure_threads` runs before the package's first parallel kernel
(:func:`~nullspace_formation.sim.core.run_parallel`): it lets numba find Intel TBB (docs/benchmarks.md,
"Threads").
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import hashlib
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

#: The package's root folder: the functions whose source is under it cache through this module.
PACKAGE_DIR = Path(__file__).resolve().parents[1]
#: Prefix of the per-source-version directories under the cache root.
KERNELS_PREFIX = "kernels-"


# --------------------------------------------------------------------------------------------------------
# where
# --------------------------------------------------------------------------------------------------------
#: The package's folders that hold compiled functions, and every module those functions can read (the layers
#: import only downward: tests/test_architecture.py). The front ends and tools above them compile nothing, so
#: editing them leaves the cache as it is (tests/test_runtime.py checks that they define no compiled function).
KERNEL_LAYERS = ("physics", "sim", "scenarios", "rl")


@functools.lru_cache(maxsize=1)
def source_hash() -> str:
    """SHA-1 (12 hex digits) of every ``.py`` file of the :data:`KERNEL_LAYERS`, with their paths, recursively."""
    h = hashlib.sha1()
    for f in sorted(f for layer in KERNEL_LAYERS for f in (PACKAGE_DIR / layer).rglob("*.py")):
        h.update(f.relative_to(PACKAGE_DIR).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def cache_root() -> Path:
    """The folder that holds one kernel directory per source version (``$NSF_CACHE_DIR``,
    ``$NUMBA_CACHE_DIR/nullspace_formation`` or the platform's user cache directory)."""
    if os.environ.get("NSF_CACHE_DIR"):
        return Path(os.environ["NSF_CACHE_DIR"]).expanduser()
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"]).expanduser() / "nullspace_formation"
    import platformdirs

    return Path(platformdirs.user_cache_dir("nullspace_formation", appauthor=False))


@dataclass(frozen=True)
class KernelDir:
    """The directory this process caches kernels in. ``shared``: the persistent per-user one (other
    processes use it too: compiles take :func:`compile_lock`); otherwise a private temporary one, used
    because ``preferred`` could not be written."""

    path: Path
    shared: bool
    preferred: Path


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return False
    return True


@functools.lru_cache(maxsize=1)
def kernel_dir() -> KernelDir:
    """Chosen once per process, at the first compiled function the package defines."""
    preferred = cache_root() / f"{KERNELS_PREFIX}{source_hash()}"
    if _writable(preferred):
        return KernelDir(preferred, True, preferred)
    private = None
    for base in (None, "/dev/shm"):  # the temporary directory (TMPDIR, /tmp, ...), then shared memory
        try:
            private = Path(tempfile.mkdtemp(prefix="nsf-kernels-", dir=base))
            break
        except OSError:
            continue
    if private is None:
        raise RuntimeError(
            f"nullspace_formation: no writable directory for compiled kernels: {preferred} cannot be written "
            "and neither can a temporary directory; set NSF_CACHE_DIR to a writable directory"
        )
    atexit.register(shutil.rmtree, private, True)
    # what a read-only cache already holds stays loadable: link its files in (numba replaces a link by a
    # file when it writes one)
    if preferred.is_dir():
        for f in preferred.rglob("*"):
            if f.is_file():
                dst = private / f.relative_to(preferred)
                dst.parent.mkdir(parents=True, exist_ok=True)
                with contextlib.suppress(OSError):
                    dst.symlink_to(f)
    return KernelDir(private, False, preferred)


# --------------------------------------------------------------------------------------------------------
# numba's cache locator for the package's functions
# --------------------------------------------------------------------------------------------------------
def _locator_base():
    from numba.core.caching import _CacheLocator

    return _CacheLocator


def _locator_list() -> list:
    """numba's list of cache locator classes (``CacheImpl._locator_classes``; ``_CacheImpl`` before numba
    0.64). numba has no public way to add a locator; tests/test_runtime.py checks that this one is used."""
    from numba.core import caching

    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    return impl._locator_classes


@functools.lru_cache(maxsize=1)
def _locator_class():
    base = _locator_base()

    class KernelCacheLocator(base):
        """Caches a function of this package in :func:`kernel_dir`, in the sub-folder of its module's
        folder, with the hash of the kernel layers' sources as its freshness stamp."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            rel = Path(py_file).resolve().parent.relative_to(PACKAGE_DIR)
            self._cache_path = str(kernel_dir().path / rel)

        def ensure_cache_path(self):
            os.makedirs(self._cache_path, exist_ok=True)

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return source_hash()

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            try:
                Path(py_file).resolve().relative_to(PACKAGE_DIR)
            except (ValueError, OSError):
                return None  # not ours: numba's own locators decide
            return cls(py_func, py_file)

    return KernelCacheLocator


def install_kernel_cache() -> None:
    """Put the package's locator first in numba's list (idempotent). It answers only for functions defined
    under :data:`PACKAGE_DIR`; ``NUMBA_CACHE_LOCATOR_CLASSES``, when set, replaces numba's list and wins."""
    lst = _locator_list()
    cls = _locator_class()
    if cls not in lst:
        lst.insert(0, cls)


# --------------------------------------------------------------------------------------------------------
# processes sharing the cache
# --------------------------------------------------------------------------------------------------------
def marker(name: str) -> Path:
    """File that records that the kernels of ``name`` (``"single"``, ``"vector"``) are compiled in the
    current kernel directory."""
    return kernel_dir().path / f"{name}.compiled"


@contextlib.contextmanager
def compile_lock(what: str = "the kernels") -> Iterator[None]:
    """Hold the kernel directory's file lock: one process compiles, the others wait here (saying so on
    stderr) and then load its result. A private directory has no other users: no lock."""
    kd = kernel_dir()
    if not kd.shared:
        yield
        return
    from filelock import FileLock, Timeout

    lock = FileLock(str(kd.path / "compile.lock"))
    try:
        lock.acquire(timeout=1.0)
    except Timeout:
        print(f"nullspace_formation: waiting for another process that compiles {what} into {kd.path}",
              file=sys.stderr, flush=True)  # fmt: skip
        lock.acquire()
    try:
        yield
    finally:
        lock.release()


def kernel_dirs() -> list[Path]:
    """The kernel directories under :func:`cache_root`, the current source version's first."""
    root = cache_root()
    cur = root / f"{KERNELS_PREFIX}{source_hash()}"
    try:
        found = [d for d in root.iterdir() if d.is_dir() and d.name.startswith(KERNELS_PREFIX)]
    except OSError:
        found = []
    found.sort(key=lambda d: (d != cur, -d.stat().st_mtime))
    return found


def dir_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def prune(keep: int = 1) -> list[Path]:
    """Delete the kernel directories of other source versions, all but the ``keep - 1`` most recently
    modified ones besides the current one (which is never deleted). Returns the deleted directories."""
    if keep < 1:
        raise ValueError(f"keep must be >= 1 (the current directory is always kept), got {keep}")
    cur = cache_root() / f"{KERNELS_PREFIX}{source_hash()}"
    others = [d for d in kernel_dirs() if d != cur]
    gone = others[keep - 1 :]
    for d in gone:
        shutil.rmtree(d, ignore_errors=True)
    return gone


# --------------------------------------------------------------------------------------------------------
# threads
# --------------------------------------------------------------------------------------------------------
def tbb_library() -> str | None:
    """Path of the ``tbb`` wheel's ``libtbb.so.12``: under the environment's prefix, the user base
    (``pip install --user``), or wherever the installed distribution's file list puts it."""
    import site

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


_THREADS_CONFIGURED: list[str | None] = []


def configure_threads() -> str | None:
    """Let numba's parallel kernels run on Intel TBB (the ``tbb`` wheel, a dependency on Linux x86-64).

    numba's TBB threading layer links ``libtbb.so.12`` without a search path, and pip installs it in
    ``<prefix>/lib``, which the dynamic loader does not search in a virtual environment: numba would fall
    back to GNU OpenMP. Loading the library by its path (``ctypes``, ``RTLD_GLOBAL``) before numba starts its
    threads lets numba find it. numba picks its layer once per process, at the first parallel region, so
    this must run before that: the package calls it before its first parallel kernel; call it yourself if
    other numba parallel code in the process runs first. TBB was measured 35-45 % faster than OpenMP with
    sleeping workers at B = 1,024-4,096 (docs/benchmarks.md, "Threads"), and it is the only layer numba
    documents as both thread- and fork-safe.

    Does nothing when ``NUMBA_THREADING_LAYER`` names ``omp`` or ``workqueue``, off Linux, or when the wheel
    is absent or broken (numba then falls back to OpenMP). Returns the path loaded, or None. Idempotent.
    """
    if _THREADS_CONFIGURED:
        return _THREADS_CONFIGURED[0]
    path = None
    layer = os.environ.get("NUMBA_THREADING_LAYER", "default").lower()
    if sys.platform.startswith("linux") and layer not in ("omp", "workqueue"):
        path = tbb_library()
        if path is not None:
            import ctypes

            try:
                ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            except OSError:  # a broken install: numba falls back to OpenMP, as without the wheel
                path = None
    _THREADS_CONFIGURED.append(path)
    return path
