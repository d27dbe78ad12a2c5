"""The recipes' code blocks of docs/integrations.md, by the ``# recipe: NAME`` comment on their first line."""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[2] / "docs" / "integrations.md"


def recipe(name: str) -> str:
    """The python block of docs/integrations.md whose first line is ``# recipe: NAME``."""
    blocks = re.findall(r"```python\n(# recipe: ([\w-]+)\n.*?)```", DOC.read_text(), re.S)
    found = [code for code, tag in blocks if tag == name]
    if len(found) != 1:
        raise LookupError(f"docs/integrations.md has {len(found)} python blocks tagged '# recipe: {name}'")
    return found[0]
