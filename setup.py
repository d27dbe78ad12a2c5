"""setuptools' build (the metadata is in pyproject.toml) with one step more: a wheel carries the kernels
compiled ahead of time, so that its first ``env.step`` loads them instead of compiling for about 100 s.

``build_py`` copies the package into the build directory, then compiles the kernels of the single env and
of the large vector env there (``nsf compile`` in a subprocess that imports the copied package) into
``nullspace_formation/_prebuilt/kernels-HASH/``, for numba's portable CPU model (``NUMBA_CPU_NAME=generic``:
code for every CPU of the platform). The package loads them when its kernel cache has no kernel of the host's
own (src/nullspace_formation/sim/runtime.py, "Prebuilt kernels"). The compile takes about two minutes on a
2-core machine; ``NSF_BUILD_KERNELS=0`` builds without it (the kernels then compile at first use, as from a
checkout). An editable install (``pip install -e .``) compiles nothing here: its sources change.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

COMPILE = "import sys; from nullspace_formation.tools.cli import main; sys.exit(main(['compile']))"


def prebuild_kernels(build_lib: Path) -> Path:
    """Compile the kernels of the package copied under ``build_lib`` into its ``_prebuilt`` folder (portable
    CPU model); only numba's index and data files are kept. Returns the folder."""
    out = build_lib / "nullspace_formation" / "_prebuilt"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    env = dict(os.environ, PYTHONPATH=str(build_lib), NSF_CACHE_DIR=str(out), NUMBA_CPU_NAME="generic",
               NUMBA_CPU_FEATURES="", NSF_PREBUILT="0")  # fmt: skip
    for name in ("NUMBA_CACHE_DIR", "NUMBA_DISABLE_JIT", "NUMBA_CACHE_LOCATOR_CLASSES"):
        env.pop(name, None)
    print(f"compiling the kernels into {out} (portable CPU model; NSF_BUILD_KERNELS=0 skips this) ...",
          flush=True)  # fmt: skip
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", COMPILE], env=env, cwd=str(build_lib))
    if done.returncode != 0:
        raise SystemExit(f"compiling the prebuilt kernels failed (exit {done.returncode}); set "
                         "NSF_BUILD_KERNELS=0 to build without them")  # fmt: skip
    for f in sorted(out.rglob("*"), reverse=True):
        if f.is_file() and f.suffix not in (".nbi", ".nbc"):
            f.unlink()
    kept = list(out.rglob("*.nbc"))
    if not kept:
        raise SystemExit(f"compiling the prebuilt kernels left no kernel in {out}")
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"  {len(kept)} kernels, {size / 2**20:.1f} MiB, in {time.perf_counter() - t0:.0f} s", flush=True)
    return out


class BuildPyWithKernels(build_py):
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False) or os.environ.get("NSF_BUILD_KERNELS", "1").strip() == "0":
            return
        prebuild_kernels(Path(self.build_lib).resolve())


setup(cmdclass={"build_py": BuildPyWithKernels})
