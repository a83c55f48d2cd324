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


class DeviceChoice(StrEnum):
    """``--device``: where the LSTM trains (``learning.train.resolve_device``)."""

    auto = "auto"
    cpu = "cpu"
    cuda = "cuda"


class PresetChoice(StrEnum):
    """``--preset``: the training and study presets (``learning.presets.TRAINING_PRESETS``,
    ``reproduce.get_study_preset``)."""

    quick = "quick"
    paper = "paper"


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


#: Help text of ``--config`` (every command that takes a mission file).
CONFIG_HELP = ("mission file (TOML; start from `rhoguide config`): mission, vehicle, guidance, "
               "atmosphere, dispersions. Options given on the command line override its values")


def load_mission_file(path: Any):  # noqa: ANN201 - rhoguide.missionfile.MissionConfig | None
    """``--config FILE``: the validated mission file, or None without the option."""
    if path is None:
        return None
    from rhoguide.missionfile import load_config

    return load_config(path)


def differs_from_defaults(file: Any, allowed: tuple[str, ...] = ("lateral",)) -> list[str]:
    """The keys of a mission file that differ from the paper's defaults, as ``[section] key``,
    beyond the guidance fields in ``allowed`` (for commands that fly the paper's mission
    only)."""
    import tomllib

    from rhoguide.missionfile import MissionConfig

    new = tomllib.loads(file.to_toml())
    ref = tomllib.loads(MissionConfig().to_toml())
    out = []
    for section, values in new.items():
        for key, value in values.items():
            if section == "guidance" and key in allowed:
                continue
            if ref.get(section, {}).get(key) != value:
                out.append(f"[{section}] {key}")
    return out
