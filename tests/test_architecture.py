"""The package's folders are its layers: every import points to the same folder or one below it, and no
module imports itself back through others (lazy imports inside functions included). A module path once
published keeps importing: as the module, or as the alias of its new path (``nullspace_formation/aliases.py``)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "nullspace_formation"
#: Lowest first. The package's top level (:data:`TOP_LEVEL`) may import any layer.
LAYERS = ("physics", "sim", "scenarios", "rl", "frontends", "tools")
#: The modules outside the layers: the package, the env's registration, and the finder of moved modules' old
#: paths (which imports nothing of the package: the old paths are only its table's entries).
TOP_LEVEL = ("nullspace_formation", "nullspace_formation.registration", "nullspace_formation.aliases")
#: Every module path users have been given. A module that moves keeps its old path here and gets an entry in
#: ``aliases.MOVED_MODULES``; a new module is added here (its path is then kept as well).
PUBLISHED = """
    aliases registration
    frontends frontends.env frontends.pettingzoo_env frontends.render frontends.sb3 frontends.sb3_agents
    frontends.benchmarl_task frontends.rllib_formations frontends.tianshou frontends.torchrl_env frontends.vector
    physics physics.config physics.controller physics.elementary physics.geometry physics.kinematics
    physics.potential physics.sensing physics.trajectory
    rl rl.choice rl.frames rl.layout rl.observation rl.reward rl.snapshot rl.streams rl.task rl.transition rl.validation rl.warmup
    scenarios scenarios.batching scenarios.family scenarios.scenario
    sim sim.core sim.runtime
    tools tools.choice_policy tools.choice_search tools.cli tools.curve tools.distill tools.metrics tools.options
    tools.planner tools.policy tools.reproduce tools.scoring tools.semi_mdp tools.teacher tools.training
    batching cli config controller core elementary env family geometry kinematics metrics observation parallel
    policy potential reproduce render sb3 sb3_agents scenario scoring sensing streams task training trajectory
    transition vector
""".split()


def _module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The package modules that ``path`` imports (absolute names; ``from X import y`` counts as X.y when
    that is a module)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            if not mod.startswith("nullspace_formation"):
                continue
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                found.add(sub if _exists(sub) else mod)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("nullspace_formation"))
    found.discard(name)
    return found


def _exists(mod: str) -> bool:
    rel = Path(*mod.split(".")[1:])
    return (PKG / rel).with_suffix(".py").exists() or (PKG / rel / "__init__.py").exists()


def _layer(mod: str) -> int | None:
    parts = mod.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


GRAPH = {_module_name(p): _imports(p) for p in PKG.rglob("*.py")}


def test_every_module_sits_in_a_layer_or_the_top_level():
    loose = [m for m in GRAPH if _layer(m) is None and m not in TOP_LEVEL]
    assert not loose, f"modules outside the layers {LAYERS}: {loose}"


def test_imports_point_downward():
    upward = []
    for mod, deps in GRAPH.items():
        here = _layer(mod)
        if here is None:
            continue
        for dep in deps:
            there = _layer(dep)
            if there is None and dep != "nullspace_formation":
                upward.append(f"{mod} -> {dep} (top level)")
            elif there is not None and there > here:
                upward.append(f"{mod} -> {dep}")
    assert not upward, "imports that point up a layer:\n" + "\n".join(sorted(upward))


def test_no_import_cycle():
    state: dict[str, int] = {}
    cycles = []

    def visit(m, stack):
        state[m] = 1
        for d in GRAPH.get(m, ()):
            if d not in GRAPH:
                continue
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in GRAPH:
        if m not in state:
            visit(m, [m])
    # the package's __init__ re-exports from below; a subpackage importing "nullspace_formation" itself for
    # a public name would make every module depend on everything
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)



#: The folders beside the package that use it: research/ (experiments) and baselines/ (the scorecards'
#: scripts). The package must work installed, without them, so it never loads them.
OUTSIDE = ("research", "baselines")
#: The calls that load a module or a file by name (``importlib.import_module``, ``spec_from_file_location``,
#: ``runpy``), and the ``sys.path`` edits that would make ``import research`` work.
LOADERS = {"import_module", "__import__", "spec_from_file_location", "run_path", "run_module", "insert", "append"}


def _loads_outside(source: str) -> list[str]:
    """The imports and loader calls of ``source`` (a module's text) that name research/ or baselines/."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names = [node.module or ""]
        elif isinstance(node, ast.Call):
            func = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            if func not in LOADERS or (func in ("insert", "append") and ast.unparse(node.func.value) != "sys.path"):
                continue
            names = [c.value for arg in node.args for c in ast.walk(arg)
                     if isinstance(c, ast.Constant) and isinstance(c.value, str)]  # fmt: skip
        else:
            continue
        if any(part in OUTSIDE for name in names for part in name.replace(".", "/").split("/")):
            found.append(f"line {node.lineno}: {ast.unparse(node)}")
    return found


def test_the_package_never_loads_research_or_baselines():
    found = [f"{p.relative_to(PKG.parent)} {hit}" for p in sorted(PKG.rglob("*.py")) for hit in _loads_outside(p.read_text())]
    assert not found, "the package loads a folder beside it:\n" + "\n".join(found)


@pytest.mark.parametrize("source, loads", [
    ("import research.search_prior", True), ("from baselines.headline import main", True),
    ("import importlib\nimportlib.import_module('research.choice_student')", True),
    ("import importlib.util as u\nu.spec_from_file_location('x', ROOT / 'research' / 'x.py')", True),
    ("import sys\nsys.path.insert(0, 'baselines')", True),
    ("from .policy import make_policy", False), ("import stable_baselines3", False),
    ("names = []\nnames.append('baselines')", False), ('"""written by research/choice_student.py"""', False),
])  # fmt: skip
def test_the_check_sees_imports_and_loads_not_mentions(source, loads):
    assert bool(_loads_outside(source)) is loads


def test_aliases_only_name_modules_that_moved_and_where_they_went():
    """An old path never shadows a real module (the finder answers after every other), and its new path is a
    module of the package; the alias table imports nothing of the package."""
    from nullspace_formation.aliases import MOVED_MODULES

    shadowing = [old for old in MOVED_MODULES if _exists(f"nullspace_formation.{old}")]
    assert not shadowing, f"aliases that are also real modules: {shadowing}"
    lost = {old: new for old, new in MOVED_MODULES.items() if not _exists(f"nullspace_formation.{new}")}
    assert not lost, f"aliases to modules that do not exist: {lost}"
    assert GRAPH["nullspace_formation.aliases"] == set()


def test_every_published_module_path_still_imports():
    """A move or removal without an alias fails here, and so does a module that is not yet listed."""
    from nullspace_formation.aliases import MOVED_MODULES

    here = {m.removeprefix("nullspace_formation.") for m in GRAPH} - {"nullspace_formation"}
    gone = sorted(set(PUBLISHED) - here - set(MOVED_MODULES))
    assert not gone, f"published module paths that no longer import (add them to aliases.MOVED_MODULES): {gone}"
    unlisted = sorted(here - set(PUBLISHED))
    assert not unlisted, f"modules to add to PUBLISHED (their path is then kept): {unlisted}"
