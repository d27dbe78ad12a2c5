"""``NAME=VALUE,...`` options of a policy spec (``planner:samples=32,horizon=20``, ``PATH.npz:search=4``)."""

from __future__ import annotations

from typing import Any


def option_values(opts: str, types: dict[str, Any], what: str) -> dict[str, int | float]:
    """``NAME=VALUE,...`` -> ``{NAME: VALUE}``, each VALUE an int or a float as ``types[NAME]`` says (``int``
    or ``"int"``, else float); an unknown or repeated NAME, or a VALUE that is not one, is a ``ValueError``
    that names it (``WHAT option ...``)."""
    kw: dict[str, int | float] = {}
    for item in opts.split(","):
        name, eq, value = item.partition("=")
        name = name.strip()
        if not eq or name not in types:
            raise ValueError(f"{what} option {item!r}: expected NAME=VALUE with NAME one of {sorted(types)}")
        if name in kw:
            raise ValueError(f"{what} option {name} is given twice")
        integer = types[name] in ("int", int)
        try:
            kw[name] = int(value) if integer else float(value)
        except ValueError as exc:
            raise ValueError(f"{what} option {name}={value!r}: not {'an integer' if integer else 'a number'}") from exc
    return kw
