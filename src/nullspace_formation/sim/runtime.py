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

When that directory cannot be written (a read-only install or HOME), the kernels cache in a fallback
directory under the system's temporary directory, ``nsf-kernels-UID-HASH`` (one per user and source
version, mode 0700): every process of that user shares it, under the same lock, so N workers compile once; it
stays until the system cleans its temporary directory. What the read-only directory already holds is still
loaded (so a cache filled at build time, e.g. by ``nsf compile`` in a container image, is used by every user).
Only when that fallback is unusable too (taken by another user, no temporary directory) does a process compile
into a private directory, removed at exit (also on SIGTERM and SIGHUP) and by the next process if it was killed.
``nsf cache`` shows the directory, ``nsf cache --prune`` deletes the directories of other source versions.

**Checked, not trusted.** Every index (``.nbi``) and data (``.nbc``) file the package's functions write carries
a header with its length and a BLAKE2 checksum (:class:`CheckedCacheFile`). A file that is truncated, corrupted
or cannot be unpickled is a cache miss: it is moved aside to ``*.damaged`` with a :class:`KernelCacheWarning`
naming the file and the kernel, and the kernel compiles again. :func:`repair` does that for the whole directory
before a compile, under :func:`compile_lock` (``nsf cache`` lists damaged entries, ``nsf cache --repair`` and
``nsf compile --force`` recover from them).

**Prebuilt kernels.** A wheel built by the project's ``setup.py`` carries the kernels compiled ahead of time
for any x86-64 CPU (``NUMBA_CPU_NAME=generic``) in ``_prebuilt/kernels-HASH/`` inside the package (HASH: the
same source hash, which covers the installed files' contents, not their install time). A kernel that the
kernel directory does not hold is loaded from there when one was built for the same signature, bytecode,
numba version, Python version and platform (numba's key with the portable CPU model in place of the host's);
otherwise it compiles for the host CPU as without them. ``NSF_PREBUILT=0`` turns the lookup off; ``nsf
compile`` turns it off too and compiles host-tuned kernels into the kernel directory, which later processes
load first.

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
import io
import os
import pickle
import shutil
import signal
import stat
import sys
import tempfile
import threading
import time
import warnings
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
    """The directory this process caches kernels in. ``kind``: ``"persistent"`` (``preferred``, the per-user
    cache), ``"fallback"`` (``preferred`` cannot be written: the per-user directory under the system's
    temporary directory) or ``"private"`` (neither: this process's own, removed at exit). ``shared``: other
    processes use it too, so compiles take :func:`compile_lock`."""

    path: Path
    shared: bool
    preferred: Path
    kind: str = "persistent"


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return False
    return True


def _uid() -> str:
    getuid = getattr(os, "getuid", None)
    if getuid is not None:
        return str(getuid())
    import getpass

    return getpass.getuser()


def fallback_dir(base: str | None = None) -> Path:
    """The directory shared by this user's processes when the cache root cannot be written."""
    return Path(base or tempfile.gettempdir()) / f"nsf-kernels-{_uid()}-{source_hash()}"


def _own_dir(path: Path) -> bool:
    """Create ``path`` (mode 0700) if missing; True when it is a real directory of this user that nobody else
    can write. The system's temporary directory is shared: another user could have taken the name first, and
    loading kernels from a directory someone else can write would run their code."""
    try:
        path.mkdir(mode=0o700, exist_ok=True)
        st = os.lstat(path)
    except OSError:
        return False
    if not stat.S_ISDIR(st.st_mode):
        return False
    if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & 0o022):
        return False
    return _writable(path)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # it exists, owned by someone else
        return True
    return True


def _sweep_private_dirs(base: Path) -> None:
    """Delete the private directories of this user's processes that were killed (SIGKILL, a crash: no exit
    handler ran); their names carry the pid."""
    prefix = f"nsf-kernels-{_uid()}-p"
    with contextlib.suppress(OSError):
        for d in base.iterdir():
            if not d.name.startswith(prefix):
                continue
            pid = d.name[len(prefix) :].split("-", 1)[0]
            if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
                shutil.rmtree(d, ignore_errors=True)


def _sweep_stale_temporaries(path: Path, age_s: float = 3600.0) -> None:
    """Delete numba's half-written ``*.tmp.*`` files left by processes killed while writing (a write takes
    milliseconds: an hour-old one is abandoned)."""
    cutoff = time.time() - age_s
    with contextlib.suppress(OSError):
        for f in path.rglob("*.tmp.*"):
            with contextlib.suppress(OSError):
                if f.lstat().st_mtime < cutoff:
                    f.unlink()


def _remove_on_exit(path: Path) -> None:
    """Remove ``path`` when this process exits normally, on an uncaught exception or Ctrl-C (atexit), and on
    SIGTERM or SIGHUP when nobody else handles them (the default action would skip atexit). A forked child
    inherits the handlers: only the process that created ``path`` removes it."""
    owner = os.getpid()

    def cleanup() -> None:
        if os.getpid() == owner:
            shutil.rmtree(path, ignore_errors=True)

    atexit.register(cleanup)
    if threading.current_thread() is not threading.main_thread():
        return  # signal handlers can only be set from the main thread; atexit still covers normal exits
    for signum in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)):
        if signum is None or signal.getsignal(signum) is not signal.SIG_DFL:
            continue  # the application handles it: leave its handler alone

        def on_signal(num, frame, _cleanup=cleanup):
            _cleanup()
            signal.signal(num, signal.SIG_DFL)
            os.kill(os.getpid(), num)  # then die of the signal, as without the handler

        with contextlib.suppress(ValueError, OSError):
            signal.signal(signum, on_signal)


def _link_read_only_cache(preferred: Path, into: Path) -> None:
    """Make what a read-only cache already holds loadable from ``into``: link its files in (numba replaces a
    link by a file when it writes one; an existing file or link is kept)."""
    if not preferred.is_dir():
        return
    for f in preferred.rglob("*"):
        if f.is_file() and not f.name.endswith((".lock", ".damaged")) and ".tmp." not in f.name:
            dst = into / f.relative_to(preferred)
            with contextlib.suppress(OSError):
                dst.parent.mkdir(parents=True, exist_ok=True)
                dst.symlink_to(f)


@functools.lru_cache(maxsize=1)
def kernel_dir() -> KernelDir:
    """Chosen once per process, at the first compiled function the package defines."""
    preferred = cache_root() / f"{KERNELS_PREFIX}{source_hash()}"
    if _writable(preferred):
        _sweep_stale_temporaries(preferred)
        return KernelDir(preferred, True, preferred, "persistent")
    # the temporary directory (TMPDIR, /tmp, ...), else shared memory: the first that can be written
    base = next((b for b in (tempfile.gettempdir(), "/dev/shm") if _writable(Path(b))), None)
    private = None
    if base is not None:
        _sweep_private_dirs(Path(base))
        shared = fallback_dir(base)
        if _own_dir(shared):
            _sweep_stale_temporaries(shared)
            _link_read_only_cache(preferred, shared)
            return KernelDir(shared, True, preferred, "fallback")
        with contextlib.suppress(OSError):
            private = Path(tempfile.mkdtemp(prefix=f"nsf-kernels-{_uid()}-p{os.getpid()}-", dir=base))
    if private is None:
        raise RuntimeError(
            f"nullspace_formation: no writable directory for compiled kernels: {preferred} cannot be written "
            "and neither can a temporary directory; set NSF_CACHE_DIR to a writable directory"
        )
    _remove_on_exit(private)
    _link_read_only_cache(preferred, private)
    return KernelDir(private, False, preferred, "private")


def where_message(kd: KernelDir | None = None) -> str:
    """Where the kernels go and, when it is not the persistent cache, why and how to change it."""
    kd = kd or kernel_dir()
    if kd.kind == "persistent":
        return str(kd.path)
    why = f"{kd.preferred} cannot be written"
    if kd.kind == "fallback":
        return (f"{kd.path} ({why}: a temporary directory shared by this user's processes, which compile "
                "once and load from it until the system cleans its temporary directory; set NSF_CACHE_DIR "
                "to a writable directory to keep the kernels)")  # fmt: skip
    return (f"{kd.path} ({why}, nor can {fallback_dir()}: a directory of this process only, deleted at exit, "
            "so every process compiles again; set NSF_CACHE_DIR to a writable directory)")  # fmt: skip


# --------------------------------------------------------------------------------------------------------
# prebuilt kernels (shipped in the wheel)
# --------------------------------------------------------------------------------------------------------
#: Where a wheel ships kernels compiled ahead of time: ``PREBUILT_ROOT / "kernels-HASH"``, laid out as a kernel
#: directory (``setup.py`` fills it at build time).
PREBUILT_ROOT = PACKAGE_DIR / "_prebuilt"
#: numba's CPU model of the prebuilt kernels (``NUMBA_CPU_NAME``; its features are then none): code for any
#: CPU of the platform.
PORTABLE_CPU = "generic"
#: This process's own switch (``nsf compile`` turns it off); ``NSF_PREBUILT=0`` turns it off too.
_PREBUILT_ON = [True]
#: How this process got the package's kernels: loaded from the kernel directory (``cache``), loaded from the
#: prebuilt ones (``prebuilt``), or compiled (``compiled``, counted when numba saves one): one count per
#: compiled function and signature.
SOURCES = {"cache": 0, "prebuilt": 0, "compiled": 0}


def use_prebuilt(on: bool) -> None:
    """Turn this process's lookup of prebuilt kernels on or off (for the kernels it has not loaded yet)."""
    _PREBUILT_ON[0] = bool(on)


def prebuilt_dir() -> Path | None:
    """The prebuilt kernel directory of this source version when it is shipped and its lookup is on, else
    None."""
    if not _PREBUILT_ON[0] or os.environ.get("NSF_PREBUILT", "1").strip() == "0":
        return None
    d = PREBUILT_ROOT / f"{KERNELS_PREFIX}{source_hash()}"
    return d if d.is_dir() else None


def portable_key(key: tuple) -> tuple:
    """numba's index key of a function's overload (signature, ``codegen.magic_tuple()`` = (target triple, CPU
    name, CPU features), bytecode hashes) with the portable CPU model in place of the host's."""
    sig, magic, code = key
    return sig, (magic[0], PORTABLE_CPU, ""), code


@functools.cache
def _prebuilt_reader(path: str, filename_base: str, source_stamp: str):
    _OUR_CACHE_PATHS.add(path)
    reader = _cache_file_class()(path, filename_base, source_stamp)
    reader._prebuilt = True
    return reader


# --------------------------------------------------------------------------------------------------------
# checked cache files
# --------------------------------------------------------------------------------------------------------
class KernelCacheWarning(RuntimeWarning):
    """A kernel cache file could not be loaded (it was set aside and its kernel compiles again) or written."""


#: Header of every cache file the package's functions write: magic, body length (8 bytes), BLAKE2b-128 digest.
_MAGIC = b"NSFKC1\n"
_HEADER = len(_MAGIC) + 8 + 16


def _seal(body: bytes) -> bytes:
    return _MAGIC + len(body).to_bytes(8, "little") + hashlib.blake2b(body, digest_size=16).digest() + body


def _unseal(raw: bytes) -> bytes:
    """The body of a sealed file; ValueError saying what is wrong with it."""
    if len(raw) < _HEADER or not raw.startswith(_MAGIC):
        raise ValueError(f"no valid header ({len(raw)} bytes: truncated, overwritten, or not written by "
                         "this package's cache)")  # fmt: skip
    size = int.from_bytes(raw[len(_MAGIC) : len(_MAGIC) + 8], "little")
    body = raw[_HEADER:]
    if len(body) != size:
        raise ValueError(f"truncated: {len(body)} of {size} bytes")
    if hashlib.blake2b(body, digest_size=16).digest() != raw[len(_MAGIC) + 8 : _HEADER]:
        raise ValueError("checksum mismatch: its contents changed on disk")
    return body


class _Damaged(Exception):
    """A cache file that cannot be loaded: ``path``, ``reason`` and its stat when it was read."""

    def __init__(self, path: str, reason: str, st: os.stat_result | None):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason, self.st = path, reason, st


def _read(path: str) -> tuple[bytes, os.stat_result]:
    with open(path, "rb") as f:
        return f.read(), os.fstat(f.fileno())


def _parse_index(body: bytes, path: str, st) -> tuple:
    """``(numba version, (source stamp, overloads))`` of an index file's body."""
    try:
        f = io.BytesIO(body)
        version = pickle.load(f)
        rest = pickle.loads(f.read()) if version == _numba_version() else None
    except Exception as exc:  # what unpickling garbage raises is anything
        raise _Damaged(path, f"cannot be unpickled ({type(exc).__name__}: {exc})", st) from exc
    if rest is not None and not (isinstance(rest, tuple) and len(rest) == 2 and isinstance(rest[1], dict)):
        raise _Damaged(path, "unpickles to something other than an index", st)
    return version, rest


def _numba_version() -> str:
    import numba

    return numba.__version__


def kernel_of(path: Path, root: Path | None = None) -> str:
    """The kernel a cache file belongs to, from numba's file name ``MODULE.QUALNAME-LINE.pyXY...``:
    ``physics/geometry.py: wrap_angle (line 12)``."""
    root = root or kernel_dir().path
    try:
        folder = path.parent.relative_to(root).as_posix()
    except ValueError:
        folder = path.parent.name
    base, _, rest = path.name.partition("-")
    module, _, qualname = base.partition(".")
    line = rest.split(".py", 1)[0]
    return f"{folder}/{module}.py: {qualname} (line {line})"


_WARNED: set[str] = set()


def _set_aside(path: str, reason: str, st: os.stat_result | None, root: Path | None = None) -> Path | None:
    """Move a damaged file to ``*.damaged`` and warn once. Not if the file changed since it was read:
    another process already replaced it by a good one. Returns the new path, or None."""
    p = Path(path)
    try:
        now = os.stat(p)
    except OSError:
        return None  # gone: another process set it aside
    if st is not None and (now.st_ino, now.st_size, now.st_mtime_ns) != (st.st_ino, st.st_size, st.st_mtime_ns):
        return None
    aside = p.with_name(p.name + ".damaged")
    try:
        os.replace(p, aside)
    except OSError as exc:
        reason += f"; it could not be moved aside ({exc}): delete it, or run `nsf cache --repair`"
        aside = None
    if path not in _WARNED:
        _WARNED.add(path)
        where = f"moved to {aside.name}, " if aside else ""
        warnings.warn(f"nullspace_formation: damaged kernel cache file {path} ({kernel_of(p, root)}): {reason}; "
                      f"{where}that kernel compiles again. `nsf cache` lists damaged entries.",
                      KernelCacheWarning, stacklevel=3)  # fmt: skip
    return aside


#: The cache folders our locator hands out: only their files are checked (numba's class serves the rest).
_OUR_CACHE_PATHS: set[str] = set()


@functools.lru_cache(maxsize=1)
def _cache_file_class():
    """numba's per-function cache file (``IndexDataCacheFile``), checked: sealed on write, verified and
    unpickled defensively on read, a damaged file set aside as a miss, a failed write a warning."""
    from numba.core import caching

    base = getattr(caching.IndexDataCacheFile, "_numba_class", caching.IndexDataCacheFile)

    class CheckedCacheFile(base):
        _numba_class = base
        _prebuilt = False  # a reader of the prebuilt kernels: no further lookup

        def __new__(cls, cache_path, filename_base, source_stamp):
            if os.fspath(cache_path) not in _OUR_CACHE_PATHS:
                # another library's function: numba's own class, exactly as without this package
                return base(cache_path, filename_base, source_stamp)
            return super().__new__(cls)

        def _load_index(self):
            try:
                raw, st = _read(self._index_path)
            except FileNotFoundError:
                return {}
            try:
                body = _unseal(raw)
            except ValueError as exc:
                raise _Damaged(self._index_path, str(exc), st) from None
            version, rest = _parse_index(body, self._index_path, st)
            if rest is None:
                return {}  # another numba version: numba starts a fresh index, as it does itself
            stamp, overloads = rest
            return overloads if stamp == self._source_stamp else {}

        def _save_index(self, overloads):
            body = pickle.dumps(self._version, protocol=-1) + self._dump((self._source_stamp, overloads))
            with self._open_for_write(self._index_path) as f:
                f.write(_seal(body))

        def _load_data(self, name):
            path = self._data_path(name)
            raw, st = _read(path)  # OSError: missing, numba's load treats it as a miss
            try:
                return pickle.loads(_unseal(raw))
            except Exception as exc:
                raise _Damaged(path, str(exc) if isinstance(exc, ValueError) else
                               f"cannot be unpickled ({type(exc).__name__}: {exc})", st) from None  # fmt: skip

        def _save_data(self, name, data):
            with self._open_for_write(self._data_path(name)) as f:
                f.write(_seal(self._dump(data)))

        def load(self, key):
            try:
                data = super().load(key)
            except _Damaged as d:
                _set_aside(d.path, d.reason, d.st)
                data = None
            if self._prebuilt:
                return data
            if data is not None:
                SOURCES["cache"] += 1
                return data
            data = self._load_prebuilt(key)
            if data is not None:
                SOURCES["prebuilt"] += 1
            return data

        def _load_prebuilt(self, key):
            """The overload of ``key`` compiled for the portable CPU in the prebuilt kernels, or None."""
            root = prebuilt_dir()
            if root is None:
                return None
            try:
                rel = Path(self._cache_path).relative_to(kernel_dir().path)
            except ValueError:
                return None
            path = root / rel
            if path == Path(self._cache_path):  # building the prebuilt kernels themselves
                return None
            name = self._index_name[: -len(".nbi")]
            return _prebuilt_reader(str(path), name, self._source_stamp).load(portable_key(key))

        def save(self, key, data):
            SOURCES["compiled"] += 1
            try:
                try:
                    super().save(key, data)
                except _Damaged as d:  # a damaged index: set it aside and start a fresh one
                    _set_aside(d.path, d.reason, d.st)
                    super().save(key, data)
            except (OSError, _Damaged) as exc:  # a full disk, a read-only file: the kernel still runs
                warnings.warn(f"nullspace_formation: could not write the kernel cache in {self._cache_path} "
                              f"({exc}); the kernel works in this process and compiles again in the next. Free "
                              "space, or set NSF_CACHE_DIR to a writable directory.",
                              KernelCacheWarning, stacklevel=3)  # fmt: skip

    return CheckedCacheFile


@dataclass(frozen=True)
class Damage:
    """A cache file that cannot be loaded: its path, the kernel it belongs to, and what is wrong."""

    path: Path
    kernel: str
    reason: str


def check(path: Path | None = None) -> list[Damage]:
    """Every index and data file of the kernel directory ``path`` (default: this process's) that cannot be
    loaded: the checks :class:`CheckedCacheFile` makes when numba loads it, for all files at once."""
    root = path or kernel_dir().path
    found = []
    for f in sorted(root.rglob("*.nb[ic]")):
        try:
            raw, st = _read(str(f))
            body = _unseal(raw)
            if f.suffix == ".nbi":
                _parse_index(body, str(f), st)
            else:
                pickle.loads(body)
        except FileNotFoundError:
            continue  # a broken link into a read-only cache, or removed meanwhile: a miss, not damage
        except _Damaged as d:
            found.append(Damage(f, kernel_of(f, root), d.reason))
        except Exception as exc:
            reason = str(exc) if isinstance(exc, ValueError) else f"cannot be loaded ({type(exc).__name__}: {exc})"
            found.append(Damage(f, kernel_of(f, root), reason))
    return found


def repair(path: Path | None = None) -> list[Damage]:
    """Set aside (``*.damaged``, with a warning) every damaged file of the kernel directory and, if there was
    one, delete its markers, so that the next compile (:func:`compile_lock`) recompiles what is missing.
    Call it holding :func:`compile_lock`. Returns what was set aside."""
    root = path or kernel_dir().path
    damaged = check(root)
    for d in damaged:
        _set_aside(str(d.path), d.reason, None, root)
    if damaged:
        for m in root.glob("*.compiled"):
            with contextlib.suppress(OSError):
                m.unlink()
    return damaged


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
            _OUR_CACHE_PATHS.add(self._cache_path)  # numba opens its cache files in this folder checked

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
    """Put the package's locator first in numba's list and its checked cache file in numba's place
    (idempotent). Both answer only for functions defined under :data:`PACKAGE_DIR`;
    ``NUMBA_CACHE_LOCATOR_CLASSES``, when set, replaces numba's list and wins."""
    lst = _locator_list()
    cls = _locator_class()
    if cls not in lst:
        lst.insert(0, cls)
    from numba.core import caching

    # numba has no hook for how a cache file is read: ``Cache.__init__`` builds its ``IndexDataCacheFile``
    # by this module-level name (tests/test_runtime.py fails if that changes). Our subclass returns numba's own
    # class for every folder our locator did not hand out, so other libraries' caches are untouched.
    caching.IndexDataCacheFile = _cache_file_class()


# --------------------------------------------------------------------------------------------------------
# processes sharing the cache
# --------------------------------------------------------------------------------------------------------
def marker(name: str) -> Path:
    """File that records that the kernels of ``name`` (``"single"``, ``"vector"``) are compiled in the
    current kernel directory."""
    return kernel_dir().path / f"{name}.compiled"


@functools.cache
def _file_lock(path: Path):
    """One lock object per file: filelock counts re-entries of an object, so a process that holds the lock
    (``nsf compile --force`` around a warm-up) can take it again instead of waiting for itself."""
    from filelock import FileLock

    return FileLock(str(path))


@contextlib.contextmanager
def compile_lock(what: str = "the kernels") -> Iterator[None]:
    """Hold the kernel directory's file lock: one process compiles, the others wait here (saying so on
    stderr) and then load its result. A private directory has no other users: no lock."""
    kd = kernel_dir()
    if not kd.shared:
        yield
        return
    from filelock import Timeout

    lock = _file_lock(kd.path / "compile.lock")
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
