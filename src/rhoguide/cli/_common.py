"""Helpers shared by the command modules: error handling, unit parsing, JSON output."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from enum import Enum, StrEnum
from typing import Any, TypeVar

import typer

from rhoguide.errors import ConfigError

F = TypeVar("F", bound=Callable[..., Any])


def friendly_errors(fn: F) -> F:
    """Turn ConfigError / FileNotFoundError into one-line messages and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (ConfigError, FileNotFoundError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            typer.echo("interrupted: finished work is kept; rerun with --resume to continue",
                       err=True)
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


class Lateral(StrEnum):
    """``--lateral``: the guidance lateral channel (``GuidanceConfig.lateral``)."""

    deadband = "deadband"
    predictive = "predictive"


class BackendChoice(StrEnum):
    """``--backend``: where campaign chunks run (``campaign.executors.BACKENDS``)."""

    local = "local"
    dask = "dask"
    serial = "serial"


def emit_json(obj: dict) -> None:
    """Print ``obj`` as one line of strict JSON (NaN -> null, inf -> "inf") on stdout."""
    from rhoguide._io import dumps_strict

    sys.stdout.write(dumps_strict(obj, default=float) + "\n")
    sys.stdout.flush()


def parse_gamma0(text: str | None) -> float | None | str:
    """'auto' -> 'auto'; a number in degrees -> radians; None -> None (mission default)."""
    from rhoguide.constants import DEG
    from rhoguide.errors import check_range

    if text is None:
        return None
    if text.strip().lower() == "auto":
        return "auto"
    try:
        val = float(text)
    except ValueError:
        raise ConfigError(f"--gamma0 = {text!r}: give degrees in [-60, 0] or 'auto'") from None
    return check_range("--gamma0", val, -60.0, 0.0, "deg") * DEG


def parse_lateral(text: str | Lateral) -> str:
    """``--lateral``: the guidance lateral channel, validated (``GuidanceConfig.lateral``)."""
    from rhoguide.guidance.fnpeg import LATERAL_MODES

    if isinstance(text, Enum):
        text = str(text.value)
    if text not in LATERAL_MODES:
        raise ConfigError(f"--lateral = {text!r}: allowed {', '.join(LATERAL_MODES)}")
    return text


def guidance_for(lateral: str, **changes: Any):
    """The default ``GuidanceConfig`` with ``--lateral`` (and any other field) set."""
    from dataclasses import replace

    from rhoguide.guidance.fnpeg import GuidanceConfig

    return replace(GuidanceConfig(), lateral=parse_lateral(lateral), **changes)
