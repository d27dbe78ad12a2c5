"""The old import paths of moved modules: each keeps working, as its new module, with a ``DeprecationWarning``.

:data:`MOVED_MODULES` is the one list of them (CHANGELOG.md and docs/api.md say the same, generated or
checked from it). ``import nullspace_formation`` appends :class:`MovedModuleFinder` to ``sys.meta_path``; it
answers only for the names of that table, after every other finder, so it never hides a real module. The old
name then *is* the new module (``nullspace_formation.core is nullspace_formation.sim.core``): every name,
private ones included, ``monkeypatch`` and old pickles keep working.

A module that moves is added here, with the release it moved in; its alias stays for at least one release
after that (:data:`KEPT_UNTIL`).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from pathlib import Path
from types import ModuleType

PACKAGE = __name__.rpartition(".")[0]

#: old module path -> where it lives now (both without the package prefix), moved in 0.2.0 (the package in
#: layers: physics, sim, scenarios, rl, frontends, tools).
MOVED_MODULES: dict[str, str] = {
    "config": "physics.config",
    "controller": "physics.controller",
    "elementary": "physics.elementary",
    "geometry": "physics.geometry",
    "kinematics": "physics.kinematics",
    "potential": "physics.potential",
    "sensing": "physics.sensing",
    "trajectory": "physics.trajectory",
    "core": "sim.core",
    "batching": "scenarios.batching",
    "family": "scenarios.family",
    "scenario": "scenarios.scenario",
    "observation": "rl.observation",
    "streams": "rl.streams",
    "task": "rl.task",
    "transition": "rl.transition",
    "env": "frontends.env",
    "parallel": "frontends.pettingzoo_env",
    "render": "frontends.render",
    "sb3": "frontends.sb3",
    "sb3_agents": "frontends.sb3_agents",
    "vector": "frontends.vector",
    "cli": "tools.cli",
    "metrics": "tools.metrics",
    "policy": "tools.policy",
    "reproduce": "tools.reproduce",
    "scoring": "tools.scoring",
    "training": "tools.training",
}
#: The release that may drop the aliases of :data:`MOVED_MODULES`, at the earliest.
KEPT_UNTIL = "0.3.0"

#: the frames to look past for the importer: this module, the package's ``__init__`` (its ``__getattr__``)
_HERE = {__file__, str(Path(__file__).with_name("__init__.py"))}
#: and the import system's (``importlib.import_module``, the frozen bootstrap)
_IMPORT_SYSTEM = (str(Path(importlib.__file__).parent), "<frozen importlib.")


def new_path(old: str) -> str:
    """The full module path that the full module path ``old`` (a key of :data:`MOVED_MODULES`) moved to."""
    return f"{PACKAGE}.{MOVED_MODULES[old.removeprefix(PACKAGE + '.')]}"


def warning_text(old: str) -> str:
    """The ``DeprecationWarning`` of importing the full module path ``old``."""
    return (f"{old} is deprecated: the module moved to {new_path(old)}; import it from there (the old path "
            f"stays an alias until {KEPT_UNTIL} at the earliest)")  # fmt: skip


def _warn_at_importer(message: str) -> None:
    """``DeprecationWarning`` attributed to the first frame outside the import system and this package's top
    level: the user's ``import`` line, so that Python's default filters show it there (in ``__main__``) and
    ``-W error`` or pytest's filters see it as the importer's."""
    frame = sys._getframe(1)
    while frame is not None and (frame.f_code.co_filename in _HERE
                                 or frame.f_code.co_filename.startswith(_IMPORT_SYSTEM)):  # fmt: skip
        frame = frame.f_back
    if frame is None:  # pragma: no cover (an import always has an importer)
        warnings.warn(message, DeprecationWarning, stacklevel=2)
        return
    globs = frame.f_globals
    warnings.warn_explicit(message, DeprecationWarning, frame.f_code.co_filename, frame.f_lineno,
                           module=globs.get("__name__", "<unknown>"),
                           registry=globs.setdefault("__warningregistry__", {}))  # fmt: skip


class _AliasLoader(importlib.abc.Loader):
    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return None

    def exec_module(self, module: ModuleType) -> None:
        _warn_at_importer(warning_text(module.__name__))
        # the import system returns what sys.modules holds for the name once this returns: the new module
        sys.modules[module.__name__] = importlib.import_module(new_path(module.__name__))


class MovedModuleFinder(importlib.abc.MetaPathFinder):
    """Finds the old paths of :data:`MOVED_MODULES` (nothing else)."""

    def find_spec(self, fullname: str, path=None, target=None) -> importlib.machinery.ModuleSpec | None:
        if fullname.startswith(PACKAGE + ".") and fullname.removeprefix(PACKAGE + ".") in MOVED_MODULES:
            return importlib.machinery.ModuleSpec(fullname, _AliasLoader())
        return None


def install() -> None:
    """Serve the old paths (once per process; last among the finders)."""
    if not any(isinstance(f, MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.append(MovedModuleFinder())


def alias_attribute(name: str) -> ModuleType | None:
    """``nullspace_formation.NAME`` for an old module name (``nullspace_formation.core``, as the package gave
    it without an import before the move): the new module, with the warning; None for other names."""
    if name not in MOVED_MODULES:
        return None
    return importlib.import_module(f"{PACKAGE}.{name}")
