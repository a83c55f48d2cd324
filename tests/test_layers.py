"""Imports only go down the layers (docs/architecture.md): a static check of every module."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "src" / "rhoguide"

#: Layer of each top-level module or package of ``rhoguide``, lowest first.
LAYERS: dict[str, int] = {
    "constants": 0, "errors": 0, "_io": 0, "frames": 0, "vehicle": 0, "mission": 0,
    "atmosphere": 1, "dynamics": 2, "sensors": 3, "estimators": 4, "guidance": 5,
    "simulation": 6, "campaign": 7, "trim": 7, "learning": 8, "evaluation": 9, "_plotting": 0,
    "reproduce": 10, "generalize": 10, "missionfile": 10, "api": 11, "cli": 12, "__init__": 12,
    "_environment": 0,
}

#: Tolerated upward imports: none since the library refactor. The test fails on any new one,
#: and on a listed one once it is gone (so the list cannot go stale).
KNOWN_DEBT: set[tuple[str, str]] = set()


def upward_imports() -> set[tuple[str, str]]:
    found = set()
    for f in sorted(ROOT.rglob("*.py")):
        rel = f.relative_to(ROOT).with_suffix("")
        mine = LAYERS.get(rel.parts[0])
        assert mine is not None, f"{rel}: give its top-level module a layer in LAYERS"
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                parts = name.split(".")
                if parts[0] == "rhoguide" and len(parts) > 1 and parts[1] in LAYERS \
                        and LAYERS[parts[1]] > mine:
                    found.add(("/".join(rel.parts), name.split(".", 2)[0] + "." + parts[1]))
    return found


def test_no_upward_imports():
    found = upward_imports()
    new = found - KNOWN_DEBT
    assert not new, f"modules import from a higher layer: {sorted(new)}"
    gone = KNOWN_DEBT - found
    assert not gone, f"remove these from KNOWN_DEBT, they are fixed: {sorted(gone)}"
