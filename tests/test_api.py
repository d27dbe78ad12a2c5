"""The public API holds (docs/api.md): every name of ``__all__`` imports from the package and is the one of its
module, the page is generated from the declarations, every old path of a moved module imports as the new
module with a DeprecationWarning naming the new path, and every import in the docs resolves without one."""

from __future__ import annotations

import importlib
import re
import runpy
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import nullspace_formation
from nullspace_formation import aliases

ROOT = Path(__file__).resolve().parents[1]
PKG = "nullspace_formation"
OLD_PATHS = [f"{PKG}.{old}" for old in aliases.MOVED_MODULES]


def test_api_page_is_generated_from_the_declarations():
    make_docs = runpy.run_path(str(ROOT / "docs" / "make_docs.py"))
    assert (ROOT / "docs" / "api.md").read_text() == make_docs["api_page"](), "docs/api.md is stale: run python docs/make_docs.py"


def _documented_names() -> list[tuple[str, str]]:
    page = (ROOT / "docs" / "api.md").read_text().split("## Moved modules")[0]
    return re.findall(r"^\| `(\w+)` \| `([\w.]+)` \|", page, re.M)


def test_every_documented_name_imports_from_the_package_and_is_its_modules():
    names = _documented_names()
    assert [n for n, _ in names] == nullspace_formation.__all__ and len(names) >= 30
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no documented name goes through a deprecated path
        for name, module in names:
            ns: dict = {}
            exec(f"from {PKG} import {name}", ns)
            assert ns[name] is getattr(importlib.import_module(module), name), name
    assert set(nullspace_formation.__all__) <= set(dir(nullspace_formation))


@pytest.mark.parametrize("old", OLD_PATHS)
def test_an_old_module_path_is_the_new_module_with_a_warning(old):
    new = aliases.new_path(old)
    sys.modules.pop(old, None)
    parent, _, child = old.rpartition(".")
    vars(sys.modules[parent]).pop(child, None)
    try:
        with pytest.warns(DeprecationWarning, match=re.escape(f"{old} is deprecated: the module moved to {new};")):
            module = importlib.import_module(old)
        assert module is importlib.import_module(new)  # only the new module: every name, the same objects
        assert getattr(sys.modules[parent], child) is module
    finally:
        sys.modules.pop(old, None)
        vars(sys.modules[parent]).pop(child, None)


def test_the_warning_points_at_the_users_import_line():
    """Python's default filters show a DeprecationWarning raised in ``__main__``: the old imports of last
    month's docs (``from nullspace_formation.sb3 import ...``, ``import nullspace_formation.core``,
    ``nullspace_formation.scenario`` as an attribute) work and say where the module went, and
    ``-W error::DeprecationWarning`` makes them errors."""
    code = ("from nullspace_formation.sb3 import make_vec_env\n"
            "import nullspace_formation.core\n"
            "import nullspace_formation as n; n.scenario.load\n"
            "from nullspace_formation.policy import make_policy\n")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    for line, old, new in [(1, "sb3", "frontends.sb3"), (2, "core", "sim.core"), (3, "scenario", "scenarios.scenario"),
                           (4, "policy", "tools.policy")]:  # fmt: skip
        assert (f"<string>:{line}: DeprecationWarning: {PKG}.{old} is deprecated: the module moved to "
                f"{PKG}.{new};") in out.stderr, out.stderr  # fmt: skip
    strict = subprocess.run([sys.executable, "-W", "error::DeprecationWarning", "-c", code.splitlines()[0]],
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    assert strict.returncode != 0 and "DeprecationWarning" in strict.stderr


def test_the_changelog_records_every_move():
    text = (ROOT / "CHANGELOG.md").read_text()
    missing = [old for old in OLD_PATHS if f"`{old}` → `{aliases.new_path(old)}`" not in text]
    assert not missing, f"CHANGELOG.md does not record these moves: {missing}"


def _doc_references() -> list[tuple[str, str]]:
    """(file, reference) for every ``from nullspace_formation... import a, b`` and dotted
    ``nullspace_formation.x.y`` in the README and docs/*.md (docs/api.md's table of old paths aside)."""
    refs = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = path.read_text().split("## Moved modules")[0]
        for mod, group, line in re.findall(r"from (nullspace_formation[\w.]*) import (?:\(([^)]*)\)|([\w, ]+))", text):
            refs += [(path.name, f"{mod}:{n.split()[0]}") for n in (group or line).split(",") if n.strip()]
        refs += [(path.name, m) for m in re.findall(r"(?<![\w/])nullspace_formation(?:\.\w+)+", text)]
    return sorted(set(refs))


def _resolve(ref: str):
    mod, _, name = ref.partition(":")
    if name:
        return getattr(importlib.import_module(mod), name)
    parts = ref.split(".")
    for i in range(len(parts), 0, -1):  # the longest prefix that is a module, then attributes
        path = ".".join(parts[:i])
        try:
            obj = importlib.import_module(path)
        except ModuleNotFoundError as exc:
            if exc.name is None or not (path == exc.name or path.startswith(exc.name + ".")):
                raise  # the module exists, and a library it imports is missing
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(ref)


#: The optional libraries whose front ends import them (``frontends.torchrl_env``, ``frontends.benchmarl_task``,
#: ``frontends.rllib_formations``): a reference to such a module resolves where they are installed (the CI
#: job ``benchmarl`` runs this test there for the first two) and is left out where they are not.
OPTIONAL_LIBRARIES = {"torchrl", "tensordict", "benchmarl", "ray"}


def test_every_import_in_the_docs_resolves_without_an_old_path():
    refs = _doc_references()
    assert len(refs) > 20
    bad = []
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        for where, ref in refs:
            if ref.split(":")[0].removeprefix(PKG + ".").split(".")[0] in aliases.MOVED_MODULES:
                bad.append(f"{where}: {ref} (an old path)")
                continue
            try:
                _resolve(ref)
            except ModuleNotFoundError as exc:
                if (exc.name or "").split(".")[0] not in OPTIONAL_LIBRARIES:
                    bad.append(f"{where}: {ref} ({type(exc).__name__}: {exc})")
            except (ImportError, AttributeError, DeprecationWarning) as exc:
                bad.append(f"{where}: {ref} ({type(exc).__name__}: {exc})")
    assert not bad, "\n".join(bad)
