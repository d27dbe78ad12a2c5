"""The kernel runtime: import without side effects, the per-user kernel cache (and without one), processes
that start together compiling once, the TBB preload, and the package data."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numba
import pytest

from nullspace_formation.sim import runtime

SRC = str(Path(runtime.__file__).resolve().parents[2])


def _run(code: str, env: dict[str, str] | None = None, read_only: bool = False, timeout: float = 1800):
    """Run ``code`` in a fresh interpreter on this checkout's sources; returns the completed process.
    ``read_only``: permission bits bind the child even as root (see :func:`_obey_permissions`)."""
    full = {k: v for k, v in os.environ.items() if not k.startswith(("NSF_", "NUMBA_CACHE"))}
    full["PYTHONPATH"] = SRC + os.pathsep + full.get("PYTHONPATH", "")
    full.update(env or {})
    pre = _obey_permissions if read_only and os.geteuid() == 0 else None
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          env=full, timeout=timeout, preexec_fn=pre, cwd=tempfile.gettempdir())  # fmt: skip


def _obey_permissions() -> None:
    """In the child, before exec: drop CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH and CAP_FOWNER from the
    capability bounding set (prctl PR_CAPBSET_DROP), so that root, too, cannot write a read-only directory."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2, 3):
        if libc.prctl(24, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP) failed")


def _shared_tmp() -> Path:
    """A temporary directory that another user (the unprivileged one below) can read."""
    d = Path(tempfile.mkdtemp(prefix="nsf-test-"))
    d.chmod(0o755)
    return d


# --------------------------------------------------------------------------------------------------------
# import
# --------------------------------------------------------------------------------------------------------
def test_import_only_registers():
    """``import nullspace_formation`` registers the env and nothing else: no environment variable, no numba
    setting, no TBB load, no cache directory, no kernel module imported."""
    cache = Path(tempfile.gettempdir()) / f"nsf-never-created-{os.getpid()}"
    out = _run(
        """
        import json, os, sys
        before = dict(os.environ)
        import numba.core.config as cfg
        cache_dir = cfg.CACHE_DIR
        import gymnasium as gym
        import nullspace_formation
        maps = open("/proc/self/maps").read() if os.path.exists("/proc/self/maps") else ""
        print(json.dumps({
            "env_changed": sorted(k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k)),
            "numba_cache_dir_changed": cfg.CACHE_DIR != cache_dir,
            "tbb_loaded": "libtbb" in maps,
            "registered": nullspace_formation.ENV_ID in gym.registry,
            "kernels_imported": [m for m in sys.modules if m.startswith("nullspace_formation.")
                                 and m.split(".")[1] in ("physics", "rl", "scenarios", "frontends", "tools")],
        }))
        """,
        env={"NSF_CACHE_DIR": str(cache)},
    )
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.splitlines()[-1])
    assert got == {"env_changed": [], "numba_cache_dir_changed": False, "tbb_loaded": False, "registered": True,
                   "kernels_imported": []}  # fmt: skip
    assert not cache.exists()


def test_lazy_names_resolve():
    import nullspace_formation as m

    assert m.load("paper_exp1").name == "paper_exp1"
    assert m.State is __import__("nullspace_formation.sim.core", fromlist=["State"]).State
    assert set(m.__all__) <= set(dir(m))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        m.nope  # noqa: B018


# --------------------------------------------------------------------------------------------------------
# where kernels cache
# --------------------------------------------------------------------------------------------------------
def test_package_functions_cache_through_its_locator_and_others_do_not():
    """The package's locator is first in numba's list (an internal: this fails if numba renames it) and
    serves the package's functions only, in the kernel directory of the current source hash."""
    from numba.core.caching import _CacheLocator

    from nullspace_formation.physics.geometry import wrap_angle

    cls = runtime._locator_class()
    assert issubclass(cls, _CacheLocator)
    assert runtime._locator_list()[0] is cls
    loc = wrap_angle._cache._impl.locator
    assert isinstance(loc, cls)
    assert Path(loc.get_cache_path()) == runtime.kernel_dir().path / "physics"
    assert loc.get_source_stamp() == runtime.source_hash()
    assert runtime.kernel_dir().path.name == f"kernels-{runtime.source_hash()}"

    @numba.njit(cache=True)
    def foreign(x):  # a function of another package (this test file) keeps numba's own locators
        return x + 1

    assert not isinstance(foreign._cache._impl.locator, cls)


@pytest.mark.parametrize(("edited", "changes"), [
    (("physics/elementary.py",), True),
    (("tools/cli.py", "frontends/env.py", "__init__.py"), False),
])  # fmt: skip
def test_the_source_hash_follows_the_layers_that_compile(edited, changes, tmp_path, monkeypatch):
    """numba keys a cached function by its own file only (numba issue #1833); the kernel directory's hash
    covers every source file of the layers that compile, so editing a helper that another file's kernel
    inlines starts a fresh cache, and an edit above them (a front end, a tool) keeps it."""
    pkg = tmp_path / "nullspace_formation"
    shutil.copytree(runtime.PACKAGE_DIR, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(runtime, "PACKAGE_DIR", pkg)
    runtime.source_hash.cache_clear()
    try:
        first = runtime.source_hash()
        for name in edited:
            (pkg / name).write_text((pkg / name).read_text() + "\n# edited\n")
        runtime.source_hash.cache_clear()
        assert (runtime.source_hash() != first) is changes
    finally:
        runtime.source_hash.cache_clear()


def test_the_layers_above_the_kernels_compile_nothing():
    """Why the hash can leave them out: they define no compiled function, and the kernels cannot import them
    (tests/test_architecture.py)."""
    for layer in ("frontends", "tools"):
        for f in (runtime.PACKAGE_DIR / layer).rglob("*.py"):
            text = f.read_text()
            assert "njit" not in text and "@numba" not in text and "from numba" not in text, f


def test_cache_root_overrides(monkeypatch, tmp_path):
    monkeypatch.setenv("NSF_CACHE_DIR", str(tmp_path / "a"))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "b"))
    assert runtime.cache_root() == tmp_path / "a"
    monkeypatch.delenv("NSF_CACHE_DIR")
    assert runtime.cache_root() == tmp_path / "b" / "nullspace_formation"
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    import platformdirs

    assert runtime.cache_root() == Path(platformdirs.user_cache_dir("nullspace_formation", appauthor=False))


def test_prune_is_explicit_and_keeps_the_current_version(monkeypatch, tmp_path):
    monkeypatch.setenv("NSF_CACHE_DIR", str(tmp_path))
    cur = tmp_path / f"kernels-{runtime.source_hash()}"
    old = [tmp_path / f"kernels-{i:012d}" for i in range(3)]
    for age, d in enumerate([*old, cur]):
        d.mkdir()
        (d / "k.nbc").write_bytes(b"x")
        os.utime(d, (1_000_000 + age, 1_000_000 + age))
    (tmp_path / "unrelated").mkdir()
    assert runtime.kernel_dirs()[0] == cur
    assert runtime.prune(keep=2) == [old[1], old[0]]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([cur.name, old[2].name, "unrelated"])
    assert runtime.prune() == [old[2]]
    with pytest.raises(ValueError, match="keep must be >= 1"):
        runtime.prune(keep=0)


def test_works_when_nothing_persistent_is_writable(tmp_path):
    """No writable HOME and a cache directory that cannot be created: the package imports, compiles into a
    private temporary directory and runs (today's numba alone: ``RuntimeError: cannot cache function``)."""
    ro = _shared_tmp()
    try:
        (ro / "home").mkdir()
        for d in (ro / "home", ro):
            d.chmod(0o555)
        out = _run(
            """
            import numpy as np
            from nullspace_formation.sim import runtime
            from nullspace_formation.physics.geometry import wrap_angle
            assert abs(wrap_angle(7.0) - (7.0 - 2 * np.pi)) < 1e-12
            kd = runtime.kernel_dir()
            print(kd.kind, kd.preferred.parent, kd.path.parent, wrap_angle.stats.cache_misses)
            """,
            env={"HOME": str(ro / "home"), "NSF_CACHE_DIR": str(ro / "cache"), "XDG_CACHE_HOME": str(ro / "x"),
                 "TMPDIR": str(tmp_path)},
            read_only=True,
        )
        assert out.returncode == 0, out.stderr[-3000:]
        kind, parent, where, _ = out.stdout.split(maxsplit=3)
        assert (kind, parent, where) == ("fallback", str(ro / "cache"), str(tmp_path))
        assert not (ro / "cache").exists()
    finally:
        for d in (ro, ro / "home"):
            d.chmod(0o755)
        shutil.rmtree(ro)


def test_a_filled_read_only_cache_is_loaded_not_recompiled(tmp_path):
    """A cache filled beforehand (``nsf compile`` in an image) and then read-only: every kernel of
    ``gym.make`` + reset + step loads from it; nothing compiles."""
    import gymnasium as gym

    import nullspace_formation  # noqa: F401

    env = gym.make("NullSpaceFormation-v0")  # fills this process's cache with the single env's kernels
    env.reset(seed=0)
    env.step(env.action_space.sample())
    ro = _shared_tmp()
    try:
        src = runtime.kernel_dir().path
        shutil.copytree(src, ro / src.name, ignore=shutil.ignore_patterns("compile.lock"))
        for p in sorted(ro.rglob("*"), reverse=True):
            p.chmod(0o444 if p.is_file() else 0o555)
        ro.chmod(0o555)
        out = _run(
            """
            import sys, gymnasium as gym, numba
            import nullspace_formation
            from nullspace_formation.sim import runtime
            env = gym.make("NullSpaceFormation-v0")
            env.reset(seed=0)
            env.step(env.action_space.sample())
            disp = [d for name, m in list(sys.modules.items()) if name.startswith("nullspace_formation.")
                    for d in vars(m).values() if isinstance(d, numba.core.registry.CPUDispatcher)]
            hits = sum(sum(d.stats.cache_hits.values()) for d in disp)
            misses = sum(sum(d.stats.cache_misses.values()) for d in disp)
            print(runtime.kernel_dir().kind, hits, misses)
            """,
            env={"HOME": str(ro), "NSF_CACHE_DIR": str(ro), "TMPDIR": str(tmp_path)},
            read_only=True,
        )
        assert out.returncode == 0, out.stderr[-3000:]
        kind, hits, misses = out.stdout.split()
        assert kind == "fallback" and int(hits) > 0 and int(misses) == 0, out.stdout
    finally:
        for p in [ro, *ro.rglob("*")]:
            p.chmod(0o755)
        shutil.rmtree(ro)


# --------------------------------------------------------------------------------------------------------
# processes that start together
# --------------------------------------------------------------------------------------------------------
def _start_together(tmp_path: Path, code: str, env: dict[str, str], n: int = 3, read_only: bool = False):
    """Start ``n`` interpreters running ``code``, released together once all have imported (each touches
    ``ready-PID``, then waits for ``go``); returns their (stdout, stderr) and the processes."""
    full = {k: v for k, v in os.environ.items() if not k.startswith(("NSF_", "NUMBA_CACHE"))}
    full["PYTHONPATH"] = SRC + os.pathsep + full.get("PYTHONPATH", "")
    full.update(env)
    pre = _obey_permissions if read_only and os.geteuid() == 0 else None
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], env=full, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, preexec_fn=pre) for _ in range(n)]  # fmt: skip
    deadline = time.monotonic() + 600
    while len(list(tmp_path.glob("ready-*"))) < n and time.monotonic() < deadline:
        if any(p.poll() is not None for p in procs):
            break
        time.sleep(0.05)
    (tmp_path / "go").touch()
    return [p.communicate(timeout=1800) for p in procs], procs


_GEOMETRY_WORKER = """
    import json, os, sys, time
    from nullspace_formation.rl.warmup import ensure_compiled
    from nullspace_formation.physics import geometry as g
    from nullspace_formation.sim import runtime
    import numpy as np
    kernels = (g.wrap_angle, g.wrap_angles, g.posture_1)
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    def run():
        g.wrap_angle(1.0); g.wrap_angles(np.zeros(3)); g.posture_1(pos, 3, np.zeros(3))
    open(os.path.join(TMP, f"ready-{os.getpid()}"), "w").close()
    while not os.path.exists(os.path.join(TMP, "go")):
        time.sleep(0.01)
    compiled = ensure_compiled("test-geometry", run, "a few geometry kernels",
                               progress=lambda m: print(m, file=sys.stderr))
    run()
    print(json.dumps({"compiled": compiled, "dir": str(runtime.kernel_dir().path),
                      "misses": sum(sum(k.stats.cache_misses.values()) for k in kernels),
                      "hits": sum(sum(k.stats.cache_hits.values()) for k in kernels)}))
    """


def _compiled_once(outs, procs):
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    got = sorted(((json.loads(o[0].splitlines()[-1]), o[1]) for o in outs), key=lambda r: not r[0]["compiled"])
    rows = [r for r, _ in got]
    assert [r["compiled"] for r in rows] == [True, False, False], rows
    assert rows[0]["misses"] == 3 and rows[0]["hits"] == 0, rows
    assert all(r["misses"] == 0 and r["hits"] == 3 for r in rows[1:]), rows
    assert len({r["dir"] for r in rows}) == 1, rows
    return Path(rows[0]["dir"]), got[0][1]


def test_processes_starting_together_compile_once(tmp_path):
    """Three processes on an empty cache, released together: one compiles (its kernels miss the cache), the
    other two wait at the file lock and then load what it compiled (no miss)."""
    code = f"TMP = {str(tmp_path)!r}\n" + textwrap.dedent(_GEOMETRY_WORKER)
    outs, procs = _start_together(tmp_path, code, {"NSF_CACHE_DIR": str(tmp_path / "cache")})
    where, _ = _compiled_once(outs, procs)
    assert where == tmp_path / "cache" / f"kernels-{runtime.source_hash()}"
    assert (where / "test-geometry.compiled").exists()


def test_read_only_cache_workers_share_one_fallback_and_compile_once(tmp_path):
    """A cache directory that cannot be written and three workers: they share one fallback directory under
    the temporary directory (per user and source version), one compiles under its lock, the others load; the
    message names the read-only directory, the fallback and NSF_CACHE_DIR. Before: each compiled into its own
    private directory, without a lock."""
    ro = _shared_tmp()
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    try:
        ro.chmod(0o555)
        code = f"TMP = {str(tmp_path)!r}\n" + textwrap.dedent(_GEOMETRY_WORKER)
        outs, procs = _start_together(tmp_path, code, {"NSF_CACHE_DIR": str(ro / "cache"), "TMPDIR": str(tmp)},
                                      read_only=True)  # fmt: skip
        where, message = _compiled_once(outs, procs)
        assert where == runtime.fallback_dir(str(tmp)) and (where / "test-geometry.compiled").exists()
        assert oct(where.stat().st_mode & 0o777) == "0o700"
        assert str(ro / "cache") in message and str(where) in message and "NSF_CACHE_DIR" in message, message
        assert not (ro / "cache").exists()
    finally:
        ro.chmod(0o755)
        shutil.rmtree(ro)


def test_private_kernel_dirs_are_removed_on_exit_on_sigterm_and_after_a_kill(tmp_path):
    """When the shared fallback is unusable too (here its name is taken by a file), each process compiles
    into a private directory: removed at a normal exit and on SIGTERM; one left by SIGKILL is removed by the
    next process. Before: every private directory stayed until the system cleaned its temporary directory."""
    ro = _shared_tmp()
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    runtime.fallback_dir(str(tmp)).write_text("someone else's")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NSF_", "NUMBA_CACHE"))}
    env.update(PYTHONPATH=SRC + os.pathsep + env.get("PYTHONPATH", ""), NSF_CACHE_DIR=str(ro / "c"), TMPDIR=str(tmp))
    code = """
        import sys, time
        from nullspace_formation.sim import runtime
        kd = runtime.kernel_dir()
        print(kd.kind, kd.path, flush=True)
        if sys.argv[1] == "wait":
            time.sleep(600)
        """
    pre = _obey_permissions if os.geteuid() == 0 else None

    def start(mode):
        p = subprocess.Popen([sys.executable, "-c", textwrap.dedent(code), mode], env=env, stdout=subprocess.PIPE,
                             text=True, preexec_fn=pre)  # fmt: skip
        kind, path = p.stdout.readline().split()
        assert kind == "private" and Path(path).parent == tmp
        assert mode == "exit" or Path(path).is_dir()
        return p, Path(path)

    try:
        ro.chmod(0o555)
        p, path = start("exit")
        p.wait(timeout=120)
        assert not path.exists()
        p, path = start("wait")
        p.terminate()
        p.wait(timeout=120)
        assert p.returncode == -15 and not path.exists()
        p, killed = start("wait")
        p.kill()
        p.wait(timeout=120)
        assert killed.exists()
        p, path = start("exit")
        p.wait(timeout=120)
        assert not killed.exists() and not path.exists()
    finally:
        ro.chmod(0o755)
        shutil.rmtree(ro)


# --------------------------------------------------------------------------------------------------------
# damaged cache files
# --------------------------------------------------------------------------------------------------------
def test_numba_internals_the_checked_cache_relies_on():
    """The checked cache file replaces numba's ``IndexDataCacheFile`` by its module-level name, which
    ``Cache.__init__`` looks up, and overrides its private methods; this fails if numba changes them. The
    package's functions get the checked class and write sealed files; another library's get numba's class."""
    import inspect

    from numba.core import caching

    from nullspace_formation.physics.geometry import wrap_angle

    cls = runtime._cache_file_class()
    base = cls._numba_class
    assert caching.IndexDataCacheFile is cls and "IndexDataCacheFile(" in inspect.getsource(caching.Cache.__init__)
    for name in ("load", "save", "_load_index", "_save_index", "_load_data", "_save_data", "_dump",
                 "_open_for_write", "_data_path"):  # fmt: skip
        assert callable(getattr(base, name)), name
    assert list(inspect.signature(base.__init__).parameters) == ["self", "cache_path", "filename_base",
                                                                "source_stamp"]  # fmt: skip
    wrap_angle(1.0)
    cf = wrap_angle._cache._cache_file
    assert type(cf) is cls
    for attr in ("_index_path", "_cache_path", "_version", "_source_stamp"):
        assert hasattr(cf, attr), attr
    assert Path(cf._index_path).read_bytes().startswith(runtime._MAGIC)

    @numba.njit(cache=True)
    def foreign(x):
        return x + 1

    assert type(foreign._cache._cache_file) is base
    # the prebuilt kernels' lookup (runtime.portable_key): numba's index key is (signature, the codegen's
    # magic tuple (target triple, CPU name, CPU features), bytecode hashes); the base name of a function's files
    assert cf._index_name.endswith(".nbi") and cf._index_path.endswith(cf._index_name)
    codegen = wrap_angle.targetctx.codegen()
    sig = wrap_angle.signatures[0]
    key = wrap_angle._cache._index_key(sig, codegen)
    magic = codegen.magic_tuple()
    assert len(key) == 3 and key[0] == sig and key[1] == magic and len(magic) == 3
    assert magic[1] == (numba.core.config.CPU_NAME or __import__("llvmlite.binding").binding.get_host_cpu_name())
    assert runtime.portable_key(key) == (sig, (magic[0], runtime.PORTABLE_CPU, ""), key[2])


_FORMS_RUN = """
    import json, sys
    from pathlib import Path
    import numba
    import nullspace_formation
    from nullspace_formation.rl import transition  # noqa: F401  (its loop's forms: not called here)
    from nullspace_formation.rl.observation import agent_observe, observe
    from nullspace_formation.scenarios import batching
    from nullspace_formation.scenarios.scenario import load
    from nullspace_formation.sim import core, runtime
    core.PARALLEL_MIN_BATCH = 16
    for bsz in (1, 16):  # each loop's serial form, then its parallel one
        b, s = batching.batch_from_scenarios([load("paper_exp1")] * bsz)
        ev = core.evaluate(s, b)
        nxt = core.advance(s, ev.u_base, b)
        core.step(s, ev.u_base, b)
        observe(nxt, ev, b, 2)
        agent_observe(nxt, ev, b, 2)
    forms = {}
    for mod, m in list(sys.modules.items()):
        for d in vars(m).values() if mod.startswith("nullspace_formation.") else ():
            name = getattr(getattr(d, "py_func", None), "__name__", "")
            if isinstance(d, numba.core.registry.CPUDispatcher) and name.endswith(("_serial", "_parallel")):
                cf = d._cache._cache_file
                code = [runtime._unseal((Path(cf._cache_path) / f).read_bytes()) for f in cf._load_index().values()]
                forms[name] = {
                    "index": cf._index_path, "parallel": d.targetoptions.get("parallel", False),
                    "hits": sum(d.stats.cache_hits.values()), "misses": sum(d.stats.cache_misses.values()),
                    "regions": [b"__numba_parfor_gufunc" in c for c in code]}
    print(json.dumps(forms))
    """


def test_the_serial_and_parallel_forms_of_a_loop_cache_apart():
    """``core.serial_and_parallel`` compiles one function twice, and numba's cache key of a function
    (signature, CPU, bytecode) does not say ``parallel``: under one name the two forms would share an entry and
    load whichever was compiled last for both (a parallel region on the calling thread, or none on numba's
    threads): the same numbers, so no other test would notice. Each form caches in files of its own, the
    parallel form's code has a parallel region and the serial one's none, and a second process loads both
    compiling nothing (the user's cache, which the first process fills if the suite has not)."""
    first = _run(_FORMS_RUN)
    assert first.returncode == 0, first.stderr[-3000:]
    second = _run(_FORMS_RUN)
    assert second.returncode == 0, second.stderr[-3000:]
    forms = json.loads(second.stdout.splitlines()[-1])
    loops = {name.rsplit("_", 1)[0] for name in forms}
    assert {"_eval_chunks", "_advance_chunks", "_step_chunks", "_transition_chunks", "_observe_chunks",
            "_agent_observe_chunks"} <= loops  # fmt: skip
    for loop in loops:
        ser, par = forms[f"{loop}_serial"], forms[f"{loop}_parallel"]
        assert not ser["parallel"] and par["parallel"] and ser["index"] != par["index"], loop
    for loop in loops - {"_transition_chunks"}:  # its serial form is inlined into the bound step (not cached)
        ser, par = forms[f"{loop}_serial"], forms[f"{loop}_parallel"]
        assert ser["hits"] > 0 and par["hits"] > 0 and ser["misses"] == par["misses"] == 0, (loop, ser, par)
        assert ser["regions"] == [False] and par["regions"] == [True], (loop, ser, par)


_PREBUILT_RUN = """
    import json, sys
    from pathlib import Path
    from nullspace_formation.sim import runtime
    if len(sys.argv) > 1:
        runtime.PREBUILT_ROOT = Path(sys.argv[1])
    from nullspace_formation.physics.geometry import wrap_angle
    print(json.dumps({"value": repr(wrap_angle(7.0)), "sources": runtime.SOURCES,
                      "misses": sum(wrap_angle.stats.cache_misses.values())}))
    """


def _prebuilt_run(env: dict, root: Path | None = None) -> dict:
    code = _PREBUILT_RUN if root is None else _PREBUILT_RUN.replace("len(sys.argv) > 1", "True").replace(
        "Path(sys.argv[1])", f"Path({str(root)!r})")
    out = _run(code, env)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _build_prebuilt(tmp_path: Path, cpu: str) -> Path:
    """A prebuilt root as setup.py makes it (the kernels compiled with ``NUMBA_CPU_NAME=cpu``), holding the
    kernel of ``wrap_angle``."""
    root = tmp_path / f"prebuilt-{cpu}"
    made = _prebuilt_run({"NSF_CACHE_DIR": str(root), "NUMBA_CPU_NAME": cpu, "NUMBA_CPU_FEATURES": "",
                          "NSF_PREBUILT": "0"})  # fmt: skip
    assert made["sources"]["compiled"] >= 1 and made["misses"] == 1
    return root


def test_prebuilt_portable_kernels_load_instead_of_compiling_with_the_same_value(tmp_path):
    """Kernels compiled for numba's portable CPU model in the prebuilt folder (what a wheel ships) load into a
    process with an empty cache and the host's CPU model: nothing compiles, the same value; the next process
    loads them again (they are not copied into the cache). ``NSF_PREBUILT=0`` compiles instead."""
    root = _build_prebuilt(tmp_path, runtime.PORTABLE_CPU)
    empty = {"NSF_CACHE_DIR": str(tmp_path / "user")}
    first = _prebuilt_run(empty, root)
    assert first["sources"] == {"cache": 0, "prebuilt": 1, "compiled": 0} and first["misses"] == 0
    again = _prebuilt_run(empty, root)
    assert again["sources"]["prebuilt"] == 1 and again["sources"]["compiled"] == 0
    off = _prebuilt_run({**empty, "NSF_PREBUILT": "0", "NSF_CACHE_DIR": str(tmp_path / "user-off")}, root)
    assert off["sources"] == {"cache": 0, "prebuilt": 0, "compiled": 1}
    assert first["value"] == again["value"] == off["value"]
    # the host's own kernels, once compiled into the cache, are loaded first
    host = _prebuilt_run({"NSF_CACHE_DIR": str(tmp_path / "user-off")}, root)
    assert host["sources"] == {"cache": 1, "prebuilt": 0, "compiled": 0} and host["value"] == first["value"]
    # a read-only install (root too cannot write it: _run's read_only) is read as well
    for f in sorted(root.rglob("*"), reverse=True):
        f.chmod(0o444 if f.is_file() else 0o555)
    code = _PREBUILT_RUN.replace("len(sys.argv) > 1", "True").replace("Path(sys.argv[1])", f"Path({str(root)!r})")
    ro = _run(code, {"NSF_CACHE_DIR": str(tmp_path / "user-ro")}, read_only=True)
    assert ro.returncode == 0, ro.stderr[-3000:]
    got = json.loads(ro.stdout.strip().splitlines()[-1])
    assert got["sources"] == first["sources"] and got["value"] == first["value"]


def test_prebuilt_kernels_of_another_cpu_model_or_damaged_fall_back_to_compiling(tmp_path):
    """Prebuilt kernels compiled for another CPU model than the portable one are never loaded (numba's key
    names the model): the kernel compiles for the host. A damaged prebuilt file is a miss with a warning."""
    other = _build_prebuilt(tmp_path, "nehalem")
    got = _prebuilt_run({"NSF_CACHE_DIR": str(tmp_path / "user")}, other)
    assert got["sources"] == {"cache": 0, "prebuilt": 0, "compiled": 1}
    root = _build_prebuilt(tmp_path, runtime.PORTABLE_CPU)
    (data,) = root.rglob("geometry.wrap_angle-*.nbc")
    data.write_bytes(data.read_bytes()[:300])
    code = _PREBUILT_RUN.replace("len(sys.argv) > 1", "True").replace("Path(sys.argv[1])", f"Path({str(root)!r})")
    out = _run(code, {"NSF_CACHE_DIR": str(tmp_path / "user2")})
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(out.stdout.strip().splitlines()[-1])["sources"]["compiled"] == 1
    assert "damaged kernel cache file" in out.stderr and "truncated" in out.stderr


def test_a_prebuilt_marker_stands_only_while_the_prebuilt_kernels_are_looked_up(tmp_path, monkeypatch):
    from nullspace_formation.rl import warmup

    mark = tmp_path / "single.compiled"
    before = dict(runtime.SOURCES)
    monkeypatch.setitem(runtime.SOURCES, "prebuilt", before["prebuilt"] + 3)
    warmup.write_marker(mark, 1.0, before)
    assert mark.read_text().startswith("prebuilt")
    monkeypatch.setattr(runtime, "prebuilt_dir", lambda: tmp_path)
    assert warmup._marked(mark)
    monkeypatch.setattr(runtime, "prebuilt_dir", lambda: None)
    assert not warmup._marked(mark)
    monkeypatch.setitem(runtime.SOURCES, "compiled", before["compiled"] + 1)
    warmup.write_marker(mark, 1.0, before)
    assert warmup._marked(mark) and not mark.read_text().startswith("prebuilt")
    assert not warmup._marked(tmp_path / "absent.compiled")


def test_a_damaged_kernel_file_is_a_miss_set_aside_with_a_warning(tmp_path):
    """A data file truncated under a running cache: the next process warns naming the file and the kernel,
    moves it to ``*.damaged``, compiles that kernel again (one miss) and gets the same value; the one after
    loads it. Before: ``_pickle.UnpicklingError: pickle data was truncated`` from inside numba."""
    code = """
        import warnings
        warnings.simplefilter("always")
        from nullspace_formation.physics.geometry import wrap_angle
        print(repr(wrap_angle(7.0)), sum(wrap_angle.stats.cache_misses.values()))
        """
    env = {"NSF_CACHE_DIR": str(tmp_path)}
    first = _run(code, env)
    assert first.returncode == 0, first.stderr[-3000:]
    (data,) = tmp_path.rglob("geometry.wrap_angle-*.nbc")
    data.write_bytes(data.read_bytes()[:300])
    again = _run(code, env)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.split() == [first.stdout.split()[0], "1"]
    assert "damaged kernel cache file" in again.stderr and str(data) in again.stderr, again.stderr
    assert "physics/geometry.py: wrap_angle" in again.stderr and "truncated" in again.stderr
    assert data.with_name(data.name + ".damaged").exists()
    third = _run(code, env)
    assert third.stdout.split() == [first.stdout.split()[0], "0"] and "damaged" not in third.stderr


_ENV_RUN = """
    import hashlib, json, sys, warnings
    import numpy as np, gymnasium as gym, numba
    import nullspace_formation
    warnings.simplefilter("always")
    env = gym.make("NullSpaceFormation-v0")
    obs, _ = env.reset(seed=3)
    h = hashlib.sha256(obs.tobytes())
    rng = np.random.default_rng(0)
    for _ in range(25):
        obs, r, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        h.update(obs.tobytes()); h.update(np.float64(r).tobytes())
    disp = list({id(d): d for name, m in list(sys.modules.items()) if name.startswith("nullspace_formation.")
                 for d in vars(m).values() if isinstance(d, numba.core.registry.CPUDispatcher)}.values())
    loaded = {d._cache._cache_file._index_path: sorted(d._cache._cache_file._load_index().values())
              for d in disp if sum(d.stats.cache_hits.values())}
    print(json.dumps({"digest": h.hexdigest(), "loaded": loaded,
                      "misses": sum(sum(d.stats.cache_misses.values()) for d in disp)}))
    """


def _env_numbers():
    """The digest of an episode's observations and rewards in this process (which fills its cache)."""
    import hashlib

    import gymnasium as gym
    import numpy as np

    import nullspace_formation  # noqa: F401

    env = gym.make("NullSpaceFormation-v0")
    obs, _ = env.reset(seed=3)
    h = hashlib.sha256(obs.tobytes())
    rng = np.random.default_rng(0)
    for _ in range(25):
        obs, r, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        h.update(obs.tobytes())
        h.update(np.float64(r).tobytes())
    return h.hexdigest()


def _damage(loaded: dict[str, list[str]]) -> tuple[dict[str, Path], int]:
    """Damage three kernels that ``gym.make`` loads (``loaded``: their index files and data files): truncate
    one's data file, flip bytes in the middle of another's (same size), overwrite the third's index with
    garbage. Returns the files and how many compiled functions that damages at most."""
    small = sorted(loaded, key=lambda i: (Path(i).parent / loaded[i][0]).stat().st_size)[:3]
    truncated, corrupted = (Path(i).parent / loaded[i][0] for i in small[:2])
    index = Path(small[2])
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size // 2])
    raw = bytearray(corrupted.read_bytes())
    mid = len(raw) // 2
    raw[mid : mid + 16] = bytes(b ^ 0xFF for b in raw[mid : mid + 16])
    corrupted.write_bytes(bytes(raw))
    index.write_bytes(b"\x80\x05garbage" * 10)
    return {"truncated": truncated, "corrupted": corrupted, "index": index}, len(loaded[small[2]]) + 2


def _cli(args: list[str], env: dict[str, str]):
    return _run(f"import sys; from nullspace_formation.tools.cli import main; sys.exit(main({args!r}))", env)


def test_damaged_cache_files_are_reported_set_aside_and_recompiled_with_the_same_numbers(tmp_path):
    """A copy of a filled cache with three kernels of the single env damaged (a data file truncated, one
    corrupted in the middle, an index overwritten): ``nsf cache`` names each file and kernel and exits 1;
    ``gym.make`` warns about each, sets them aside, recompiles them under the compile lock and gives the same
    episode, bit for bit; then ``nsf cache`` is clean. Before: ``UnpicklingError`` from ``gym.make`` and
    ``nsf compile --force``, and ``nsf cache`` reported the directory as compiled."""
    reference, kdir, env, clean = _copied_cache(tmp_path)
    assert clean.returncode == 0, clean.stderr[-3000:]
    got = json.loads(clean.stdout.splitlines()[-1])
    assert got["digest"] == reference and got["misses"] == 0, got
    hit, most = _damage(got["loaded"])

    report = _cli(["cache"], env)
    assert report.returncode == 1, report.stdout + report.stderr
    for f in hit.values():
        assert str(f.relative_to(kdir)) in report.stdout, report.stdout
        assert runtime.kernel_of(f, kdir) in report.stdout, report.stdout
    out = _run(_ENV_RUN, env)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.splitlines()[-1])
    assert got["digest"] == reference, got
    assert 1 <= got["misses"] <= most, (got, most)  # only what was damaged compiles again
    for f in hit.values():
        assert str(f) in out.stderr and f.with_name(f.name + ".damaged").exists(), out.stderr
    assert "compiling the kernels of the single env" in out.stderr  # under the lock, as a first compile
    assert (kdir / "single.compiled").exists()
    after = _cli(["cache"], env)
    assert after.returncode == 0 and "DAMAGED" not in after.stdout, after.stdout
    again = _run(_ENV_RUN, env)
    assert json.loads(again.stdout.splitlines()[-1])["misses"] == 0 and "damaged" not in again.stderr


def _copied_cache(tmp_path):
    """This process's filled kernel cache copied under ``tmp_path``: the env's reference numbers, the copy's
    folder, the environment variables that point a process at it, and a first run there."""
    reference = _env_numbers()
    src = runtime.kernel_dir().path
    kdir = tmp_path / src.name
    shutil.copytree(src, kdir, ignore=shutil.ignore_patterns("compile.lock", "*.damaged"))
    env = {"NSF_CACHE_DIR": str(tmp_path)}
    return reference, kdir, env, _run(_ENV_RUN, env)


@pytest.mark.parametrize("command", [["cache", "--repair"], ["compile", "--force", "single"]])
def test_nsf_cache_repair_and_nsf_compile_force_recover_a_damaged_cache(tmp_path, command):
    """``nsf cache --repair`` and ``nsf compile --force`` on a damaged cache: set aside, compiled again, and
    the next ``gym.make`` loads everything (no miss, no warning) with the same numbers."""
    reference, kdir, env, clean = _copied_cache(tmp_path)
    hit, _ = _damage(json.loads(clean.stdout.splitlines()[-1])["loaded"])
    fixed = _cli(command, env)
    assert fixed.returncode == 0, fixed.stderr[-3000:]
    for f in hit.values():
        assert str(f) in fixed.stdout + fixed.stderr
    assert _cli(["cache"], env).returncode == 0
    out = _run(_ENV_RUN, env)
    got = json.loads(out.stdout.splitlines()[-1])
    assert got["digest"] == reference and got["misses"] == 0 and "damaged" not in out.stderr, (got, out.stderr)


# --------------------------------------------------------------------------------------------------------
# threads
# --------------------------------------------------------------------------------------------------------
def test_parallel_kernels_run_on_tbb_when_the_wheel_is_installed():
    """Before its first parallel kernel the package loads the ``tbb`` wheel's library by path
    (:func:`runtime.configure_threads`, a ``ctypes`` preload) so that numba finds its TBB layer in a virtual
    environment; without it numba falls back to OpenMP, 35-45 % slower at B = 1,024-4,096
    (docs/benchmarks.md, "Threads"). A fresh interpreter: the layer is chosen once per process."""
    if not (sys.platform.startswith("linux") and runtime.tbb_library()):
        pytest.skip("the tbb wheel is a dependency on Linux x86-64 only")
    out = _run(
        """
        import os, numba
        import nullspace_formation
        from nullspace_formation.scenarios.scenario import load
        from nullspace_formation.scenarios import batching
        from nullspace_formation.sim import core
        assert "libtbb" not in open("/proc/self/maps").read()  # not at import
        b, s = batching.batch_from_scenarios([load('paper_exp1')] * core.PARALLEL_MIN_BATCH)
        core.evaluate(s, b)
        print(numba.threading_layer())
        """,
        env={"NUMBA_THREADING_LAYER": "default"},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == "tbb"


def test_an_explicit_threading_layer_is_respected(monkeypatch):
    monkeypatch.setattr(runtime, "_THREADS_CONFIGURED", [])
    monkeypatch.setenv("NUMBA_THREADING_LAYER", "omp")
    assert runtime.configure_threads() is None
    assert runtime._THREADS_CONFIGURED == [None]


# --------------------------------------------------------------------------------------------------------
# package data
# --------------------------------------------------------------------------------------------------------
def test_scenario_files_are_package_data(monkeypatch):
    from nullspace_formation.scenarios.family import load_any
    from nullspace_formation.scenarios.scenario import DATA_DIR, envs_dir
    from nullspace_formation.tools.scoring import load_suite

    monkeypatch.delenv("NSF_ENVS_DIR", raising=False)
    assert envs_dir() == DATA_DIR and DATA_DIR.is_relative_to(runtime.PACKAGE_DIR)
    for name in ("random", "realistic", "bench_3obs", "paper_exp1", "paper_exp2", "paper_fig12"):
        assert Path(load_any(name).source).resolve().parent == DATA_DIR
    for suite in ("paper", "standard", "realistic", "large"):
        assert load_suite(suite).entries
    import tomllib

    pyproject = tomllib.loads((Path(SRC).parent / "pyproject.toml").read_text())
    globs = pyproject["tool"]["setuptools"]["package-data"]["nullspace_formation"]
    shipped = {p for g in globs for p in runtime.PACKAGE_DIR.glob(g)}
    assert set(DATA_DIR.rglob("*.toml")) <= shipped


def test_envs_dir_override(monkeypatch, tmp_path):
    from nullspace_formation.scenarios.scenario import DATA_DIR, ScenarioError, envs_dir, load

    shutil.copy(DATA_DIR / "paper_exp1.toml", tmp_path / "mine.toml")
    monkeypatch.setenv("NSF_ENVS_DIR", str(tmp_path))
    assert envs_dir() == tmp_path
    assert load("mine").source == str(tmp_path / "mine.toml")
    with pytest.raises(ScenarioError, match="paper_exp2"):
        load("paper_exp2")
