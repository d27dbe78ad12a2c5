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


def test_works_when_nothing_persistent_is_writable():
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
            print(kd.shared, kd.preferred.parent, wrap_angle.stats.cache_misses)
            """,
            env={"HOME": str(ro / "home"), "NSF_CACHE_DIR": str(ro / "cache"), "XDG_CACHE_HOME": str(ro / "x")},
            read_only=True,
        )
        assert out.returncode == 0, out.stderr[-3000:]
        shared, parent, _ = out.stdout.split(maxsplit=2)
        assert (shared, parent) == ("False", str(ro / "cache"))
        assert not (ro / "cache").exists()
    finally:
        for d in (ro, ro / "home"):
            d.chmod(0o755)
        shutil.rmtree(ro)


def test_a_filled_read_only_cache_is_loaded_not_recompiled():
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
            print(runtime.kernel_dir().shared, hits, misses)
            """,
            env={"HOME": str(ro), "NSF_CACHE_DIR": str(ro)},
            read_only=True,
        )
        assert out.returncode == 0, out.stderr[-3000:]
        shared, hits, misses = out.stdout.split()
        assert shared == "False" and int(hits) > 0 and int(misses) == 0, out.stdout
    finally:
        for p in [ro, *ro.rglob("*")]:
            p.chmod(0o755)
        shutil.rmtree(ro)


# --------------------------------------------------------------------------------------------------------
# processes that start together
# --------------------------------------------------------------------------------------------------------
def test_processes_starting_together_compile_once(tmp_path):
    """Three processes on an empty cache, released together: one compiles (its kernels miss the cache), the
    other two wait at the file lock and then load what it compiled (no miss)."""
    go = tmp_path / "go"
    code = f"""
        import json, os, sys, time
        from nullspace_formation.rl.warmup import ensure_compiled
        from nullspace_formation.physics import geometry as g
        import numpy as np
        kernels = (g.wrap_angle, g.wrap_angles, g.posture_1)
        pos = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
        def run():
            g.wrap_angle(1.0); g.wrap_angles(np.zeros(3)); g.posture_1(pos, 3, np.zeros(3))
        open(os.path.join({str(tmp_path)!r}, f"ready-{{os.getpid()}}"), "w").close()
        while not os.path.exists({str(go)!r}):
            time.sleep(0.01)
        compiled = ensure_compiled("test-geometry", run, "a few geometry kernels")
        run()
        print(json.dumps({{"compiled": compiled,
                           "misses": sum(sum(k.stats.cache_misses.values()) for k in kernels),
                           "hits": sum(sum(k.stats.cache_hits.values()) for k in kernels)}}))
        """
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NSF_", "NUMBA_CACHE"))}
    env["PYTHONPATH"] = SRC + os.pathsep + env.get("PYTHONPATH", "")
    env["NSF_CACHE_DIR"] = str(tmp_path / "cache")
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(3)]  # fmt: skip
    deadline = time.monotonic() + 600
    while len(list(tmp_path.glob("ready-*"))) < 3 and time.monotonic() < deadline:
        if any(p.poll() is not None for p in procs):
            break
        time.sleep(0.05)
    go.touch()
    outs = [p.communicate(timeout=1800) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    got = sorted((json.loads(o[0].splitlines()[-1]) for o in outs), key=lambda r: not r["compiled"])
    assert [r["compiled"] for r in got] == [True, False, False], got
    assert got[0]["misses"] == 3 and got[0]["hits"] == 0, got
    assert all(r["misses"] == 0 and r["hits"] == 3 for r in got[1:]), got
    assert (tmp_path / "cache" / f"kernels-{runtime.source_hash()}" / "test-geometry.compiled").exists()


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
