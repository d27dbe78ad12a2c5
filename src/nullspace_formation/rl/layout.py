"""Flat layouts declared once: an observation as a list of named blocks, each repeated a number of times that
is linear in N (robots) and K (obstacle slots).

A :class:`Layout` is the one declaration of an observation: its size, each block's and part's offset (as
the kernels read them), the planar vectors that :mod:`.frames` turns, the padding of one layout into a larger
one, the names and sizes a saved policy records, and the docs' tables all come from it. The observations of
the task are declared with it in :mod:`.observation`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class Count(NamedTuple):
    """A count linear in N and K: ``per_robot * N + per_slot * K + const``."""

    per_robot: int = 0
    per_slot: int = 0
    const: int = 0

    def __call__(self, n: int, k: int) -> int:
        return self.per_robot * n + self.per_slot * k + self.const

    def __add__(self, other: Count) -> Count:  # type: ignore[override]
        return Count(*(a + b for a, b in zip(self, other, strict=True)))

    def __mul__(self, w: int) -> Count:  # type: ignore[override]
        return Count(*(a * w for a in self))

    def text(self) -> str:
        """``2N - 3``, ``K``, ``1``: how the docs write it."""
        terms = [f"{c if c != 1 else ''}{sym}" for c, sym in ((self.per_robot, "N"), (self.per_slot, "K")) if c]
        s = " + ".join(terms)
        if self.const or not s:
            s = f"{s} {'-' if self.const < 0 else '+'} {abs(self.const)}" if s else str(self.const)
        return s


ONE = Count(const=1)


class Part(NamedTuple):
    """``width`` consecutive values of one meaning, each divided by ``scale`` (a number, or the name of a
    per-scenario value) before the clip. ``vector``: the part is a planar vector ``(x, y)`` in the world's frame
    (turned by ``observation_frame="reference"``)."""

    name: str
    width: int
    meaning: str
    unit: str = "1"
    scale: float | str = 1.0
    vector: bool = False

    def scale_text(self) -> str:
        if isinstance(self.scale, str):
            return self.scale
        return "pi" if self.scale == math.pi else f"{self.scale:g}"


class Block(NamedTuple):
    """``count`` repeats of ``parts``, one after the other (``robot`` 0, then robot 1, ...)."""

    name: str
    count: Count
    parts: tuple[Part, ...]
    meaning: str = ""

    @property
    def width(self) -> int:
        """Values per repeat."""
        return sum(p.width for p in self.parts)

    def at(self, part: str) -> int:
        """Offset of ``part`` within one repeat."""
        off = 0
        for p in self.parts:
            if p.name == part:
                return off
            off += p.width
        raise KeyError(f"block {self.name!r} has no part {part!r}; its parts are {[p.name for p in self.parts]}")


class Layout(NamedTuple):
    """The blocks of one flat observation, in order."""

    name: str
    blocks: tuple[Block, ...]

    def block(self, name: str) -> Block:
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(f"{self.name} has no block {name!r}; its blocks are {[b.name for b in self.blocks]}")

    def start(self, name: str) -> Count:
        """Where block ``name`` starts, as a count linear in N and K."""
        at = Count()
        for b in self.blocks:
            if b.name == name:
                return at
            at = at + b.count * b.width
        raise KeyError(f"{self.name} has no block {name!r}; its blocks are {[b.name for b in self.blocks]}")

    def size(self, n: int, k: int) -> int:
        """Values of the observation for ``n`` robots and ``k`` slots."""
        return sum(b.count(n, k) * b.width for b in self.blocks)

    def size_text(self) -> str:
        """The size as a formula, ``(2N - 3) + 5 + 9N + 5K``."""
        terms = [(b.count * b.width).text() for b in self.blocks]
        return " + ".join(f"({t})" if " " in t else t for t in terms)

    def fields(self, n: int, k: int) -> dict[str, int]:
        """``{"block.part": values, ...}`` for ``n`` robots and ``k`` slots, in order: what a saved policy
        records of the observation it was trained on."""
        return {f"{b.name}.{p.name}": b.count(n, k) * p.width for b in self.blocks for p in b.parts}

    def vector_columns(self, n: int, k: int) -> list[tuple[int, int]]:
        """The columns ``(x, y)`` of every planar vector part, in order."""
        cols = []
        for b in self.blocks:
            start = self.start(b.name)(n, k)
            for r in range(b.count(n, k)):
                cols += [(x, x + 1) for p in b.parts if p.vector for x in [start + r * b.width + b.at(p.name)]]
        return cols

    def rows(self) -> list[tuple[str, str, str, str, str]]:
        """The docs' table: ``(index, values, field: meaning, unit, scale)`` per part, in Markdown. ``index``
        is where the part starts, ``i`` numbering the repeats of its block; ``values`` is ``count x width``."""
        out = []
        for b in self.blocks:
            for p in b.parts:
                at = (self.start(b.name) + Count(const=b.at(p.name))).text()
                if b.count == ONE:
                    index, values = at, str(p.width)
                else:
                    step = f"{b.width}i" if b.width > 1 else "i"
                    index = step if at == "0" else f"{at} + {step}"
                    count = b.count.text()
                    values = (f"({count}) x {p.width}" if " " in count else f"{count} x {p.width}") if p.width > 1 else count
                meaning = p.meaning.replace("``", "`")
                out.append((f"`{index}`", values, f"`{b.name}.{p.name}`: {meaning}", p.unit, p.scale_text()))
        return out

    def markdown(self) -> str:
        """:meth:`rows` as a Markdown table, then what each repeated block repeats."""
        lines = ["| index | values | field: meaning | unit | scale (divided by) |", "|---|---|---|---|---|"]
        lines += [f"| {' | '.join(r)} |" for r in self.rows()]
        notes = [f"`{b.name}` (x {b.count.text()}): {b.meaning.replace('``', '`')}" for b in self.blocks if b.meaning]
        return "\n".join(lines) + ("\n\nBlocks: " + "; ".join(notes) + "." if notes else "")

    def differences(self, recorded: dict[str, int], n: int, k: int) -> list[str]:
        """The fields of ``recorded`` (:meth:`fields` of a saved policy) that differ from this layout's for
        ``n`` and ``k``: ``"name: 3 values, here 4"``, ``"name: not in this layout"``, ``"name: new in this
        layout"``, or that the order differs."""
        mine = self.fields(n, k)
        theirs = {str(name): int(size) for name, size in recorded.items()}
        out = [f"{f}: {theirs[f]} values, here {mine[f]}" for f in theirs if f in mine and theirs[f] != mine[f]]
        out += [f"{f}: not in this layout" for f in theirs if f not in mine]
        out += [f"{f}: new in this layout" for f in mine if f not in theirs]
        if not out and list(theirs) != list(mine):
            out.append(f"the fields' order differs: recorded {list(theirs)}")
        return out

    def unpack(self, obs: np.ndarray, n: int, k: int) -> dict[str, np.ndarray]:
        """Each part of ``obs`` (..., size(n, k)) by its name ``block.part``: a view (..., count, width)."""
        if obs.shape[-1] != self.size(n, k):
            raise ValueError(f"{self.name}: expected {self.size(n, k)} values for N = {n}, K = {k}, got {obs.shape}")
        out = {}
        for b in self.blocks:
            start, count = self.start(b.name)(n, k), b.count(n, k)
            rows = obs[..., start : start + count * b.width].reshape(*obs.shape[:-1], count, b.width)
            for p in b.parts:
                out[f"{b.name}.{p.name}"] = rows[..., b.at(p.name) : b.at(p.name) + p.width]
        return out

    def pad(self, obs: np.ndarray, source: Layout, n: int, n_max: int, k: int) -> np.ndarray:
        """``obs`` (..., source.size(n, k)) in this layout for ``n_max`` robots (..., size(n_max, k)): each
        block's ``count(n, k)`` repeats copied in front of its ``count(n_max, k)``, the rest zeros. A part that
        the source has not must be a ``present`` flag: 1 on the copied repeats, so that padding reads as
        absent."""
        out = np.zeros((*obs.shape[:-1], self.size(n_max, k)), dtype=obs.dtype)
        have, put = source.unpack(obs, n, k), self.unpack(out, n_max, k)
        for b in self.blocks:
            copied = source.block(b.name).count(n, k)
            for p in b.parts:
                name = f"{b.name}.{p.name}"
                if name in have:
                    put[name][..., :copied, :] = have[name]
                elif p.name == "present":
                    put[name][..., :copied, :] = 1.0
                else:
                    raise ValueError(f"{self.name}: {name} is neither in {source.name} nor a presence flag")
        return out
