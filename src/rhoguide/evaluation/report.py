"""Markdown reports: text, tables and relative links to figures, plus the software versions."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

from rhoguide._environment import environment_info, write_environment
from rhoguide._io import strict_json, write_text_atomic

__all__ = ["ReportSection", "environment_info", "write_environment", "write_report"]


@dataclass(frozen=True)
class ReportSection:
    """One section of a report: a title, free Markdown text, a Markdown table, figures."""

    title: str
    text: str = ""
    table_md: str | None = None
    figures: Sequence[str | PathLike[str]] = field(default_factory=tuple)


def _link(fig: str | PathLike[str], out_dir: Path) -> str:
    p = Path(fig)
    if not p.is_absolute():
        p = (out_dir / p) if not (Path.cwd() / p).exists() else (Path.cwd() / p)
    try:
        rel = os.path.relpath(p.resolve(), out_dir.resolve())
    except ValueError:  # another drive on Windows
        rel = str(p)
    return Path(rel).as_posix()


def write_report(
    out_dir: str | PathLike[str],
    title: str,
    sections: Sequence[ReportSection],
    *,
    environment: Mapping[str, Any] | None = None,
    filename: str = "report.md",
) -> Path:
    """Write ``out_dir/report.md`` and return its path.

    Figure links are relative to ``out_dir``; a figure given as a relative path that exists
    from the current directory is resolved from there, else from ``out_dir``. An
    "Environment" section (``environment``, default :func:`environment_info`) ends the report.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(environment_info() if environment is None else environment)
    lines: list[str] = [f"# {title}", ""]
    for sec in sections:
        lines += [f"## {sec.title}", ""]
        if sec.text:
            lines += [sec.text.rstrip(), ""]
        if sec.table_md:
            lines += [sec.table_md.rstrip(), ""]
        for fig in sec.figures:
            rel = _link(fig, out)
            lines += [f"![{Path(rel).stem}]({rel})", ""]
    lines += ["## Environment", "", "```json",
              json.dumps(strict_json(env), indent=2, default=str), "```", ""]
    path = out / filename
    return write_text_atomic(path, "\n".join(lines))
