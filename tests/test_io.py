"""One atomic writer (rhoguide._io.atomic_path): no partial files, the umask's mode, used by all."""

from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

from rhoguide._io import atomic_path, file_mode, write_json_atomic, write_text_atomic

SRC = Path(__file__).resolve().parents[1] / "src" / "rhoguide"


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path) -> None:
    final = tmp_path / "result.json"
    write_json_atomic(final, {"a": 1})
    with pytest.raises(RuntimeError), atomic_path(final) as tmp:
        tmp.write_text('{"a": 2, "trunc')
        raise RuntimeError("killed mid-write")
    assert final.read_text().replace(" ", "").replace("\n", "") == '{"a":1}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_mode_follows_the_umask_and_folders_are_made(tmp_path) -> None:
    old = os.umask(0o027)
    try:
        p = write_text_atomic(tmp_path / "deep" / "er" / "report.md", "x\n")
        assert p.stat().st_mode & 0o777 == 0o640 == file_mode()
    finally:
        os.umask(old)


def test_strict_json_has_no_nan(tmp_path) -> None:
    p = write_json_atomic(tmp_path / "s.json", {"x": float("nan"), "y": float("inf")})
    assert p.read_text().replace(" ", "").replace("\n", "") == '{"x":null,"y":"inf"}'


def test_no_module_has_its_own_temporary_file_writer() -> None:
    """``tempfile.mkstemp`` and ``os.replace``/``Path.replace`` over a result belong to
    ``_io.atomic_path`` alone (``storage._set_aside`` renames a corrupt shard, not a write)."""
    allowed = {("_io.py", "mkstemp"), ("_io.py", "replace"),
               ("campaign/storage.py", "replace")}
    found = set()
    for f in sorted(SRC.rglob("*.py")):
        rel = f.relative_to(SRC).as_posix()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Attribute) and node.attr in ("mkstemp", "replace") \
                    and isinstance(node.value, ast.Name) and node.value.id in ("tempfile", "os"):
                found.add((rel, node.attr))
    assert found <= allowed, sorted(found - allowed)
