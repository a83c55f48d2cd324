"""A campaign's configuration: everything that determines its results (and nothing that does
not), with its JSON form for ``config.json`` and ``--resume``."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rhoguide.campaign import storage
from rhoguide.campaign.dispersions import (
    DispersionSpec,
    parse_dispersions,
)
from rhoguide.campaign.entry import EntryDispersions
from rhoguide.errors import ConfigError

__all__ = [
    "CampaignConfig",
    "auto_chunk_size",
    "without_legacy_chunk",
]

#: Bounds of the automatic chunk size and the number of chunks it aims at: fewer, larger
#: chunks amortise the per-step NumPy calls of the estimators (the lstm's above all) over
#: more cases; 8 chunks keep two local workers balanced and a shard small enough to lose.
CHUNK_MIN, CHUNK_MAX, CHUNKS_AIMED = 50, 250, 8


def auto_chunk_size(cases: int) -> int:
    """The chunk size a campaign of ``cases`` cases gets when none is given: ceil(cases / 8)
    rounded up to a multiple of 50, within [50, 250] (50, the earlier fixed default, up to
    400 cases; 1000 cases: 150; 2000 and more: 250).

    The results do not depend on it: every case draws from its own generator, every step of
    the closed loop is row-wise, and the lstm steps its chunk in blocks of 50 cases
    (``learning.inference.BLOCK_ROWS``), so a chunk whose size is a multiple of 50 flies
    every case bit for bit as chunks of 50 do (tests/test_campaign.py)."""
    n = -(-int(cases) // CHUNKS_AIMED)
    return int(min(CHUNK_MAX, max(CHUNK_MIN, -(-n // CHUNK_MIN) * CHUNK_MIN)))


def without_legacy_chunk(d: Mapping[str, Any]) -> dict[str, Any]:
    """``d`` (a stored study config, nested dicts included) without ``chunk_size`` entries of
    50 or None: the fixed default of earlier versions and the automatic one of this, which
    give the same results; a curriculum or reproduction stored before the automatic chunk
    size resumes under it (its campaigns keep their stored chunks, ``run_campaign``)."""
    return {k: (without_legacy_chunk(v) if isinstance(v, Mapping) else v)
            for k, v in d.items() if not (k == "chunk_size" and v in (None, 50))}


def _version() -> str:
    from rhoguide import __version__

    return __version__


def _to_plain(obj: Any) -> Any:
    """JSON-ready form of a config object (dataclass, mapping or None)."""
    if obj is None:
        return None
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def _build(kind: str, value: Any) -> Any:
    """Mission / Vehicle / guidance config object from an object, a dict or None (default)."""
    cls = _config_class(kind)
    if value is None:
        return cls() if cls is not None else None
    if isinstance(value, Mapping):
        if cls is None:
            raise ConfigError(f"{kind}: no config class available to build it from a dict")
        try:
            return cls(**dict(value))
        except TypeError as exc:
            names = ", ".join(f.name for f in dataclasses.fields(cls))
            raise ConfigError(f"{kind}: {exc}; allowed fields: {names}") from None
    return value


def _config_class(kind: str) -> Any:
    if kind == "mission":
        from rhoguide.mission import Mission

        return Mission
    if kind == "vehicle":
        from rhoguide.vehicle import Vehicle

        return Vehicle
    from rhoguide.guidance.fnpeg import GuidanceConfig

    return GuidanceConfig


@dataclass(frozen=True)
class CampaignConfig:
    """Everything that determines a campaign's results (and nothing that does not).

    Attributes:
        estimator: estimator name for ``rhoguide.estimators.make_estimator``.
        cases: number of cases (>= 1).
        estimator_options: keyword options for the estimator (JSON-able).
        dispersions: dispersion spec string (see ``rhoguide.campaign.dispersions``).
        seed: campaign seed (>= 0); case i draws from ``default_rng([seed, i])``.
        chunk_size: cases per chunk and shard; None (the default): ``auto_chunk_size(cases)``.
            Stored in ``config.json`` so that a resumed run finds its shards; the results do
            not depend on it (nor on the workers).
        noise: fly with the paper's measurement noise (``sensors.NoiseModel()``).
        gamma0: entry flight-path angle [rad]; None keeps the mission's default.
        save_dataset: also record features, truth density on the LSTM grid, etc.
        mission, vehicle, guidance: config objects, dicts of their fields, or None (defaults).
        entry_dispersions: entry-state and vehicle dispersions (``campaign.entry``: an
            ``EntryDispersions``, its ``to_dict`` form, or None: none). Recorded in
            ``config.json`` only when some field is dispersed, so campaigns without them keep
            their stored config (and its hash) unchanged.
    """

    estimator: str
    cases: int
    estimator_options: Mapping[str, Any] = field(default_factory=dict)
    dispersions: str = "paper"
    seed: int = 0
    chunk_size: int | None = None
    noise: bool = False
    gamma0: float | None = None
    save_dataset: bool = False
    mission: Any = None
    vehicle: Any = None
    guidance: Any = None
    entry_dispersions: Any = None
    #: True where ``chunk_size`` was left to ``auto_chunk_size`` (a resume then takes the
    #: stored campaign's chunk size)
    chunk_auto: bool = field(default=False, init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.estimator, str) or not self.estimator:
            raise ConfigError(f"estimator must be a non-empty name, got {self.estimator!r}")
        if self.chunk_size is None:
            c = self.cases
            if not isinstance(c, bool) and isinstance(c, (int, np.integer)) and c >= 1:
                object.__setattr__(self, "chunk_size", auto_chunk_size(int(c)))
                object.__setattr__(self, "chunk_auto", True)
        for name, low in (("cases", 1), ("chunk_size", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ConfigError(f"{name} must be an integer >= {low}, got {v!r}")
        if self.gamma0 is not None:
            g = float(self.gamma0)
            if not math.isfinite(g) or not -math.pi / 3 <= g <= 0.0:
                raise ConfigError(f"gamma0 = {self.gamma0!r} rad is outside [-pi/3, 0] rad")
        spec = parse_dispersions(self.dispersions)
        object.__setattr__(self, "dispersions", spec.name)
        object.__setattr__(self, "estimator_options", dict(self.estimator_options))
        for kind in ("mission", "vehicle", "guidance"):
            object.__setattr__(self, kind, _build(kind, getattr(self, kind)))
        if self.gamma0 is not None and self.mission is not None:
            object.__setattr__(self, "mission", self.mission.with_gamma0(float(self.gamma0)))
        entry = EntryDispersions.from_dict(self.entry_dispersions)
        if entry.active:
            entry.check(self.mission, self.vehicle)
        object.__setattr__(self, "entry_dispersions", entry if entry.active else None)

    @property
    def spec(self) -> DispersionSpec:
        return parse_dispersions(self.dispersions)

    @property
    def n_chunks(self) -> int:
        return -(-self.cases // self.chunk_size)

    @property
    def entry_flight_path_angle(self) -> float | None:
        m = self.mission
        return None if m is None else float(m.entry_flight_path_angle)

    def to_dict(self) -> dict[str, Any]:
        """The resolved config (what ``config.json`` holds), JSON-ready."""
        return {
            "estimator": self.estimator,
            "estimator_options": _to_plain(self.estimator_options),
            "cases": int(self.cases),
            "dispersions": self.dispersions,
            "seed": int(self.seed),
            "chunk_size": int(self.chunk_size),
            "noise": bool(self.noise),
            "gamma0": self.entry_flight_path_angle,
            "save_dataset": bool(self.save_dataset),
            "mission": _to_plain(self.mission),
            "vehicle": _to_plain(self.vehicle),
            "guidance": _to_plain(self.guidance),
            "rhoguide_version": _version(),
        } | ({} if self.entry_dispersions is None
             else {"entry_dispersions": self.entry_dispersions.to_dict()})

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CampaignConfig:
        """Rebuild a config from :meth:`to_dict` output (e.g. a stored ``config.json``)."""
        d = {k: v for k, v in d.items()
             if k not in ("rhoguide_version", "truth_sha256", "truth_sha256_components")}
        names = {f.name for f in dataclasses.fields(cls) if f.init}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"campaign config: unknown fields {unknown}; allowed {sorted(names)}")
        return cls(**d)

    @classmethod
    def load(cls, out_dir: str | Path) -> CampaignConfig:
        """The config stored in a campaign directory."""
        stored = storage.read_config(Path(out_dir))
        if stored is None:
            raise FileNotFoundError(f"{out_dir} holds no {storage.CONFIG_FILE}")
        return cls.from_dict(stored)
