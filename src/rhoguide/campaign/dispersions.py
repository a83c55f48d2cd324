"""Dispersion specifications and per-case draws.

A :class:`DispersionSpec` says *what* varies from case to case; it knows nothing about the
simulator. :func:`draw` turns ``(spec, campaign_seed, case_index)`` into the case's
:class:`CaseParams` using a generator seeded with ``[campaign_seed, case_index]`` only, so any
single case can be re-flown by its index, whatever the chunking, the number of workers or the
backend. No global RNG state is touched.

Spec strings (what ``--dispersions`` and :attr:`CampaignConfig.dispersions` take):

``paper``
    Table 5 of the paper: dust optical depth U(0.1, 3.0), mean wave offset U(1.5, 2.5),
    GRAM-like random seed integer U(1, 9e8), perturbation scale 2.
``clear``
    dust 0.1, wave offset 1, perturbation scale 0: the unperturbed clear-sky mean atmosphere
    (``nominal`` is its former name, still read, so stored campaigns resume; it is not the
    "nominal atmosphere of the paper's dispersions", the centre of their ranges, that
    ``campaign.truth.nominal_truth`` gives).
``uniform:dust=LO..HI,wave=LO..HI,rpscale=X``
    user-defined uniform ranges (a single number fixes a parameter; omitted keys keep the
    ``paper`` values). Ranges are validated: dust in [0.1, 3.0], wave offset in [0.1, 3.0],
    perturbation scale in [0, 2] (GRAM's cap).
``uniform:...,thermal=LO..HI,thermal_sd=X``
    also change the mean profile's temperature by a relative offset U(LO, HI) plus a smooth
    random altitude structure of standard deviation X, the column re-derived hydrostatically
    with its surface pressure kept (``rhoguide.atmosphere.mars.thermal_factor``): the
    site-and-season variability of real atmospheres, which dust and wave offset do not reach.
``mix:SPEC1|SPEC2|...``
    a mixture: case *i* is case *i // K* of component *i mod K* (K components; a ``gram:``
    component flies its profile *i // K*), drawn with that component's rules from the same
    ``(seed, i)`` stream. Components may not be mixtures.
``gram:PATH``
    case *i* flies profile *i* of ``rhoguide.atmosphere.load_marsgram(PATH)``. Profiles are
    **not** wrapped: a campaign with more cases than profiles is refused (a wrapped campaign
    would fly the same atmosphere twice and overstate its sample size). The drawn dust, wave
    offset and perturbation scale are NaN and the atmosphere seed is -1 (they are properties
    of the file, not of the draw; the perturbation scale is K for ``gram:PATH,rpscale=K``);
    the noise seed is drawn as for every other spec.
``gram:PATH,rpscale=K``
    the same profiles with their random perturbation re-scaled as MarsGRAM's own ``rpscale``
    scales it: the file's deviation from its mean profile is mapped back to GRAM's unit
    perturbation z (inverting the split transform with the file's sigma, the file being at
    perturbation scale 1) and re-applied at scale K in [0, 2] (pressure scaled with density,
    temperature kept). A stress test at perturbation scales the file was not made with; it
    needs a file with a mean profile (every MarsGRAM LAT and CPEG file has one).
``gram:PATH,scale=LO..HI`` (with or without ``rpscale=K``)
    the same profiles with the density and pressure of the whole column times a log-uniform
    factor drawn per case (a single number fixes it; in [0.1, 10]), the temperature kept:
    another surface pressure, as another season gives (Mars' surface pressure swings by
    about +-10-20 % over the year), on the file's own vertical structure. Unscaled specs draw
    a NaN factor, as before.

Every spec draws the same variates in the same order, so the noise seed of case *i* does not
depend on the spec.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from rhoguide.campaign.entry import ENTRY_FIELDS, EntryDispersions
from rhoguide.errors import ConfigError, check_range

if TYPE_CHECKING:
    from rhoguide.atmosphere import AtmosphereTable

__all__ = [
    "NAMED_SPECS",
    "SEED_RANGE",
    "CaseParams",
    "DispersionSpec",
    "draw",
    "draw_many",
    "gram_profile_count",
    "parse_dispersions",
    "rescale_perturbation",
    "scale_column",
    "source_tag",
    "truth_source_hash",
    "truth_table",
]

#: Spec strings that are names, not ``kind:...`` (``nominal`` is ``clear``'s former name).
NAMED_SPECS: tuple[str, ...] = ("paper", "clear", "nominal")
#: GRAM-like random seed range (paper Table 5: U(1, 9e8)), inclusive.
SEED_RANGE: tuple[int, int] = (1, 900_000_000)
_DUST_LIMITS = (0.1, 3.0)
_WAVE_LIMITS = (0.1, 3.0)
_RPSCALE_LIMITS = (0.0, 2.0)
_SCALE_LIMITS = (0.1, 10.0)
_THERMAL_LIMITS = (-0.5, 0.5)
DISPERSION_FORMS: tuple[str, ...] = ("paper", "clear", "uniform:...", "gram:PATH", "mix:A|B")


@dataclass(frozen=True)
class DispersionSpec:
    """What varies between cases. Build it with :func:`parse_dispersions` or the classmethods.

    Attributes:
        kind: ``"uniform"`` (dust, wave and seed drawn) or ``"gram"`` (profiles from a file).
        dust: (low, high) of the uniform dust optical depth [-]; low == high fixes it.
        wave_offset: (low, high) of the uniform mean wave offset (GRAM ``WaveA0``) [-].
        rpscale: density perturbation scale [-]; 0 gives the mean atmosphere.
        gram_path: MarsGRAM output for ``kind == "gram"``.
        name: the canonical spec string (round-trips through :func:`parse_dispersions`).
        scale: (low, high) of a log-uniform factor on the whole profile's density and
            pressure [-] (1 = the model's mean level): real MarsGRAM atmospheres at other
            sites and seasons lie at 0.4-0.5x to 2-3x the built-in model's central mean, far
            outside what dust and wave offset reach.
    """

    kind: Literal["uniform", "gram", "mix"]
    dust: tuple[float, float] = (0.1, 3.0)
    wave_offset: tuple[float, float] = (1.5, 2.5)
    rpscale: float = 2.0
    gram_path: str | None = None
    name: str = "paper"
    scale: tuple[float, float] = (1.0, 1.0)
    #: (low, high) of the uniform relative mean-temperature offset [-]
    thermal: tuple[float, float] = (0.0, 0.0)
    #: standard deviation of the smooth thermal structure [-]
    thermal_sd: float = 0.0
    #: the components of a ``mix:`` spec
    components: tuple[DispersionSpec, ...] = ()

    def __post_init__(self) -> None:
        if self.kind == "mix":
            if len(self.components) < 2:
                raise ConfigError("dispersions mix: needs at least two components, "
                                  "e.g. mix:paper|gram:PATH")
            if any(c.kind == "mix" for c in self.components):
                raise ConfigError("dispersions mix: a component cannot itself be a mixture")
            return
        if self.kind == "gram":
            if not self.gram_path:
                raise ConfigError("dispersions gram:PATH needs a path")
            if math.isfinite(self.rpscale):
                check_range("dispersions gram rpscale", self.rpscale, *_RPSCALE_LIMITS)
            self._check_scale()
            return
        if self.kind != "uniform":
            raise ConfigError(f"dispersion kind must be 'uniform', 'gram' or 'mix', got "
                              f"{self.kind!r}")
        for field, (lo, hi), limits in (
            ("dust", self.dust, _DUST_LIMITS),
            ("wave", self.wave_offset, _WAVE_LIMITS),
        ):
            check_range(f"dispersions {field} low", lo, *limits)
            check_range(f"dispersions {field} high", hi, *limits)
            if lo > hi:
                raise ConfigError(f"dispersions {field} range {lo}..{hi} has low > high")
        check_range("dispersions rpscale", self.rpscale, *_RPSCALE_LIMITS)
        self._check_scale()
        check_range("dispersions thermal low", self.thermal[0], *_THERMAL_LIMITS)
        check_range("dispersions thermal high", self.thermal[1], *_THERMAL_LIMITS)
        if self.thermal[0] > self.thermal[1]:
            raise ConfigError(f"dispersions thermal range {self.thermal[0]}..{self.thermal[1]} "
                              "has low > high")
        check_range("dispersions thermal_sd", self.thermal_sd, 0.0, 0.3)

    def _check_scale(self) -> None:
        check_range("dispersions scale low", self.scale[0], *_SCALE_LIMITS)
        check_range("dispersions scale high", self.scale[1], *_SCALE_LIMITS)
        if self.scale[0] > self.scale[1]:
            raise ConfigError(f"dispersions scale range {self.scale[0]}..{self.scale[1]} has "
                              "low > high")

    @property
    def thermal_active(self) -> bool:
        """Whether cases of this spec change the mean profile's temperature."""
        return self.thermal != (0.0, 0.0) or self.thermal_sd > 0.0

    @classmethod
    def paper(cls) -> DispersionSpec:
        """Paper Table 5."""
        return cls("uniform", (0.1, 3.0), (1.5, 2.5), 2.0, None, "paper")

    @classmethod
    def clear(cls, name: str = "clear") -> DispersionSpec:
        """The unperturbed clear-sky mean atmosphere: dust 0.1, wave offset 1, no
        perturbation. ``name`` is what it is recorded as (``nominal`` for the former spelling,
        so a stored campaign's config hash does not change)."""
        return cls("uniform", (0.1, 0.1), (1.0, 1.0), 0.0, None, name)

    @classmethod
    def uniform(
        cls,
        dust: tuple[float, float] | float = (0.1, 3.0),
        wave_offset: tuple[float, float] | float = (1.5, 2.5),
        rpscale: float = 2.0,
        scale: tuple[float, float] | float = (1.0, 1.0),
        thermal: tuple[float, float] | float = (0.0, 0.0),
        thermal_sd: float = 0.0,
    ) -> DispersionSpec:
        """A user-defined uniform spec (validated ranges, see the module docstring)."""
        d = _as_range(dust)
        w = _as_range(wave_offset)
        f = _as_range(scale)
        t = _as_range(thermal)
        name = f"uniform:dust={_fmt(d)},wave={_fmt(w)},rpscale={float(rpscale):g}"
        if f != (1.0, 1.0):
            name += f",scale={_fmt(f)}"
        if t != (0.0, 0.0):
            name += f",thermal={_fmt(t)}"
        if thermal_sd:
            name += f",thermal_sd={float(thermal_sd):g}"
        return cls("uniform", d, w, float(rpscale), None, name, f, t, float(thermal_sd))

    @classmethod
    def mix(cls, components: tuple[DispersionSpec, ...] | list[DispersionSpec]
            ) -> DispersionSpec:
        """A mixture: case i is case i // K of component i mod K."""
        comps = tuple(components)
        return cls("mix", (math.nan, math.nan), (math.nan, math.nan), math.nan, None,
                   "mix:" + "|".join(c.name for c in comps), components=comps)

    @classmethod
    def gram(cls, path: str, rpscale: float | None = None,
             scale: tuple[float, float] | float = (1.0, 1.0)) -> DispersionSpec:
        """Case i flies profile i of ``load_marsgram(path)``; with ``rpscale`` its random
        perturbation re-scaled to that perturbation scale (:func:`rescale_perturbation`);
        with ``scale`` its whole column's density and pressure times a log-uniform factor
        drawn per case (:func:`scale_column`: another surface pressure, as another season
        gives, with the file's temperatures)."""
        f = _as_range(scale)
        name = f"gram:{path}"
        if rpscale is not None:
            check_range("dispersions gram rpscale", float(rpscale), *_RPSCALE_LIMITS)
            name += f",rpscale={float(rpscale):g}"
        if f != (1.0, 1.0):
            name += f",scale={_fmt(f)}"
        return cls("gram", (math.nan, math.nan), (math.nan, math.nan),
                   math.nan if rpscale is None else float(rpscale), str(path), name, f)


def _as_range(value: tuple[float, float] | float) -> tuple[float, float]:
    if isinstance(value, (int, float)):
        return (float(value), float(value))
    lo, hi = value
    return (float(lo), float(hi))


def _fmt(r: tuple[float, float]) -> str:
    return f"{r[0]:g}" if r[0] == r[1] else f"{r[0]:g}..{r[1]:g}"


#: Options a ``gram:PATH`` spec may end with, in the order of its canonical name.
_GRAM_OPTIONS: tuple[str, ...] = ("rpscale", "scale")


def _gram_options(body: str) -> tuple[str, dict[str, str]]:
    """Split ``PATH[,rpscale=K][,scale=LO..HI]`` (options in any order, each at most once)
    into the path and the options' raw values."""
    path, opts = body, {}
    while True:
        head, sep, tail = path.rpartition(",")
        key, eq, value = tail.partition("=")
        if not (sep and eq and key.strip() in _GRAM_OPTIONS and key.strip() not in opts):
            return path, opts
        opts[key.strip()] = value.strip()
        path = head


def parse_dispersions(text: str | DispersionSpec) -> DispersionSpec:
    """Parse a spec string (see the module docstring); raise ConfigError naming the choices."""
    if isinstance(text, DispersionSpec):
        return text
    s = str(text).strip()
    if s == "paper":
        return DispersionSpec.paper()
    if s in NAMED_SPECS:
        return DispersionSpec.clear(s)
    if s.startswith("mix:"):
        parts = [p.strip() for p in s[len("mix:"):].split("|")]
        if any(not p for p in parts):
            raise ConfigError(f"dispersions = {s!r}: an empty mix component; expected "
                              "mix:SPEC1|SPEC2|...")
        return DispersionSpec.mix([parse_dispersions(p) for p in parts])
    if s.startswith("gram:"):
        path, opts = _gram_options(s[len("gram:"):])
        rpscale = None
        if "rpscale" in opts:
            try:
                rpscale = float(opts["rpscale"])
            except ValueError:
                raise ConfigError(f"dispersions = {s!r}: rpscale value {opts['rpscale']!r} is "
                                  "not a number") from None
        scale: tuple[float, float] = (1.0, 1.0)
        if "scale" in opts:
            try:
                lo, _, hi = opts["scale"].partition("..")
                scale = (float(lo), float(hi or lo))
            except ValueError:
                raise ConfigError(f"dispersions = {s!r}: scale value {opts['scale']!r} is not "
                                  "a number or a range LO..HI") from None
        return DispersionSpec.gram(path, rpscale=rpscale, scale=scale)
    if s.startswith("uniform:") or s == "uniform":
        kwargs: dict[str, tuple[float, float] | float] = {}
        body = s[len("uniform:"):] if ":" in s else ""
        keys = {"dust": "dust", "wave": "wave_offset", "wave_offset": "wave_offset",
                "rpscale": "rpscale", "scale": "scale", "thermal": "thermal",
                "thermal_sd": "thermal_sd"}
        for item in filter(None, (p.strip() for p in body.split(","))):
            key, sep, val = item.partition("=")
            if not sep or key.strip() not in keys:
                raise ConfigError(
                    f"dispersions: bad item {item!r}; expected dust=LO..HI, wave=LO..HI, "
                    "rpscale=X, scale=LO..HI, thermal=LO..HI, thermal_sd=X"
                )
            try:
                lo, _, hi = val.partition("..")
                rng = (float(lo), float(hi or lo))
            except ValueError:
                raise ConfigError(f"dispersions: {key.strip()} value {val!r} is not a number "
                                  "or a range LO..HI") from None
            name = keys[key.strip()]
            if name in kwargs:
                raise ConfigError(f"dispersions: {key.strip()} is given twice in {s!r}")
            if name in ("rpscale", "thermal_sd") and hi:
                raise ConfigError(f"dispersions: {key.strip()} = {val!r}: one number, not a "
                                  "range (it is not drawn per case)")
            kwargs[name] = rng[0] if name in ("rpscale", "thermal_sd") else rng
        return DispersionSpec.uniform(**kwargs)  # type: ignore[arg-type]
    raise ConfigError(
        f"dispersions = {s!r} is not one of: paper, clear, gram:PATH, mix:A|B, "
        "uniform:dust=LO..HI,wave=LO..HI,rpscale=X,scale=LO..HI,thermal=LO..HI,thermal_sd=X"
    )


@dataclass(frozen=True)
class CaseParams:
    """One case's draw. SI / dimensionless; NaN or -1 where a spec does not define a value.

    Attributes:
        case_index: the case's index in the campaign (0-based).
        dust: dust optical depth [-].
        wave_offset: mean wave offset (GRAM ``WaveA0``) [-].
        atmosphere_seed: seed of the truth atmosphere's random perturbation (-1: none).
        rpscale: density perturbation scale [-] (NaN for gram, K for gram:PATH,rpscale=K).
        profile_index: MarsGRAM profile flown (``gram:PATH``), else -1.
        noise_seed: seed of the case's measurement noise stream.
        density_scale: factor on the profile's density and pressure [-] (NaN for a gram spec
            without ``scale=``).
        thermal_offset: relative mean-temperature offset [-] (NaN for gram).
        thermal_sd: standard deviation of the thermal structure [-] (NaN for gram).
        thermal_seed: seed of the thermal structure (-1 for gram).
        component: mixture component flown (``mix:``), else -1.
        entry_offsets: offsets of the entry state and vehicle (``campaign.entry``; SI), by
            field of ``ENTRY_FIELDS``; empty without entry dispersions.
    """

    case_index: int
    dust: float
    wave_offset: float
    atmosphere_seed: int
    rpscale: float
    profile_index: int
    noise_seed: int
    density_scale: float = 1.0
    thermal_offset: float = 0.0
    thermal_sd: float = 0.0
    thermal_seed: int = 0
    component: int = -1
    entry_offsets: Mapping[str, float] = dataclasses.field(default_factory=dict)


def draw(spec: DispersionSpec, campaign_seed: int, case_index: int,
         entry: EntryDispersions | None = None) -> CaseParams:
    """Draw case ``case_index`` from ``np.random.default_rng([campaign_seed, case_index])``;
    with ``entry`` also its entry-state and vehicle offsets (drawn after every other
    variate: ``campaign.entry``)."""
    if campaign_seed < 0 or case_index < 0:
        raise ConfigError(f"seed and case index must be >= 0, got {campaign_seed}, {case_index}")
    rng = np.random.default_rng([int(campaign_seed), int(case_index)])
    # Always the same variates in the same order, whatever the spec.
    u_dust, u_wave = rng.random(2)
    atmosphere_seed = int(rng.integers(SEED_RANGE[0], SEED_RANGE[1], endpoint=True))
    noise_seed = int(rng.integers(0, 2**63 - 1))
    # each later variate is drawn after the earlier ones: adding one never changed those
    u_scale = float(rng.random())
    u_thermal = float(rng.random())
    thermal_seed = int(rng.integers(0, 2**31 - 1))
    offsets: dict[str, float] = {}
    if entry is not None and entry.active:
        offsets = entry.offsets(rng.random(len(ENTRY_FIELDS)))
    if spec.kind == "mix":
        k = len(spec.components)
        comp = spec.components[case_index % k]
        sub = _draw_values(comp, case_index, case_index // k, u_dust, u_wave, atmosphere_seed,
                           noise_seed, u_scale, u_thermal, thermal_seed)
        return dataclasses.replace(sub, component=int(case_index % k), entry_offsets=offsets)
    sub = _draw_values(spec, case_index, case_index, u_dust, u_wave, atmosphere_seed,
                       noise_seed, u_scale, u_thermal, thermal_seed)
    return dataclasses.replace(sub, entry_offsets=offsets) if offsets else sub


def _draw_values(spec: DispersionSpec, case_index: int, profile: int, u_dust: float,
                 u_wave: float, atmosphere_seed: int, noise_seed: int, u_scale: float,
                 u_thermal: float, thermal_seed: int) -> CaseParams:
    lo, hi = np.log(spec.scale[0]), np.log(spec.scale[1])
    if spec.kind == "gram":  # the column factor only where one is asked for (else NaN)
        f = float(np.exp(lo + (hi - lo) * u_scale)) if spec.scale != (1.0, 1.0) else math.nan
        return CaseParams(int(case_index), math.nan, math.nan, -1, float(spec.rpscale),
                          int(profile), noise_seed, f, math.nan, math.nan, -1)
    dust = spec.dust[0] + (spec.dust[1] - spec.dust[0]) * float(u_dust)
    wave = spec.wave_offset[0] + (spec.wave_offset[1] - spec.wave_offset[0]) * float(u_wave)
    t_lo, t_hi = spec.thermal
    return CaseParams(int(case_index), float(dust), float(wave), atmosphere_seed,
                      float(spec.rpscale), -1, noise_seed, float(np.exp(lo + (hi - lo) * u_scale)),
                      float(t_lo + (t_hi - t_lo) * u_thermal), float(spec.thermal_sd),
                      thermal_seed if spec.thermal_active else 0)


def draw_many(spec: DispersionSpec, campaign_seed: int, case_indices: range | list[int],
              entry: EntryDispersions | None = None) -> list[CaseParams]:
    """:func:`draw` for several indices (identical to drawing them one by one)."""
    return [draw(spec, campaign_seed, int(i), entry) for i in case_indices]


@functools.lru_cache(maxsize=4)
def _gram_profiles(path: str):  # noqa: ANN202 - MarsGramProfiles, imported lazily
    from rhoguide.atmosphere import load_marsgram

    return load_marsgram(path)


def source_tag(source: str) -> str:
    """A short, file-system-safe tag of a dispersion source. For
    ``gram:PATH[,rpscale=K][,scale=F]`` the file or folder name without its extensions,
    ``_rpK`` appended for a re-scaled perturbation and ``_scF`` for a column factor
    (``LAT00N``, ``LAT00N_rp2``, ``LAT00N_sc0.8..0.9``, ``cpeg-montecarlo-rpscale1``); for any
    other spec its name with every character outside ``A-Za-z0-9._=-`` replaced by ``_``
    (``uniform_dust=0.1..3,wave=...`` -> ``uniform_dust=0.1..3_wave=...``)."""
    import re
    from pathlib import Path

    if not source.startswith("gram:"):
        return re.sub(r"[^A-Za-z0-9._=-]", "_", parse_dispersions(source).name)
    path, opts = _gram_options(source.removeprefix("gram:"))
    name = Path(path).name
    for ext in (".txt.gz", ".tar.gz", ".txt", ".tgz", ".tar"):
        name = name.removesuffix(ext)
    if "rpscale" in opts:
        name += f"_rp{opts['rpscale']}"
    if "scale" in opts:
        name += f"_sc{opts['scale']}"
    return name


def gram_profile_count(spec: DispersionSpec) -> int:
    """Number of profiles behind a ``gram:PATH`` spec."""
    if spec.kind != "gram" or spec.gram_path is None:
        raise ConfigError(f"dispersions {spec.name!r} is not a gram:PATH spec")
    return len(_gram_profiles(spec.gram_path))


def truth_source_hash(spec: DispersionSpec) -> str:
    """SHA-256 (hex) of the content behind a ``gram:PATH`` spec: of the file, or for a
    directory of every ``out*.csv`` under it (relative name and bytes, in name order)."""
    import hashlib
    from pathlib import Path

    if spec.kind != "gram" or spec.gram_path is None:
        raise ConfigError(f"dispersions {spec.name!r} is not a gram:PATH spec")
    path = Path(spec.gram_path)
    if not path.exists():
        raise ConfigError(f"--dispersions gram:{path}: no such file or directory")
    h = hashlib.sha256()
    files = sorted(path.rglob("out*.csv")) if path.is_dir() else [path]
    for f in files:
        if path.is_dir():
            h.update(f.relative_to(path).as_posix().encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):  # noqa: B023 - fh is per loop
                h.update(block)
    return h.hexdigest()


def rescale_perturbation(table: AtmosphereTable, rpscale: float, source: str = "profile"
                         ) -> AtmosphereTable:
    """``table`` (a real profile, made at perturbation scale 1) with its random perturbation at
    scale ``rpscale``, as MarsGRAM scales it.

    The file's deviation x = rho/mean - 1 is GRAM's split transform of a unit perturbation z
    (``atmosphere.mars.split_deviation``); ``table.perturbation`` holds that z (recovered
    with the file's sigma when the profile was read), and the new deviation is the split
    transform of the same z at ``rpscale`` (clipped as GRAM clips it). Pressure scales with
    density and the temperature is kept, so the ideal-gas law and the stagnation-pressure
    ratio P02 / (rho V^2) of the profile are unchanged.
    """
    from rhoguide.atmosphere.mars import split_deviation

    if table.mean_density is None or table.perturbation is None or table.relative_sigma is None:
        raise ConfigError(f"dispersions gram:...,rpscale=: {source} has no mean profile, so its "
                          "perturbation cannot be re-scaled")
    rho = table.mean_density * (1.0 + split_deviation(table.perturbation,
                                                        table.relative_sigma, rpscale))
    ratio = rho / table.density
    return dataclasses.replace(table, density=rho, pressure=table.pressure * ratio,
                               rpscale=float(rpscale))


def truth_table(params: CaseParams, spec: DispersionSpec, latitude: float, longitude: float
                ) -> AtmosphereTable:
    """The case's truth atmosphere on ``TRUTH_GRID``. ``latitude``/``longitude`` in rad."""
    if spec.kind == "mix":
        if not 0 <= params.component < len(spec.components):
            raise ConfigError(f"case {params.case_index} names mixture component "
                              f"{params.component} of {len(spec.components)}")
        spec = spec.components[params.component]
    if spec.kind == "gram":
        assert spec.gram_path is not None
        profiles = _gram_profiles(spec.gram_path)
        if not 0 <= params.profile_index < len(profiles):
            raise ConfigError(
                f"case {params.case_index} needs MarsGRAM profile {params.profile_index}, but "
                f"{spec.gram_path} holds {len(profiles)} profiles (profiles are not reused)"
            )
        table = profiles[params.profile_index]
        if math.isfinite(spec.rpscale):
            table = rescale_perturbation(table, spec.rpscale, f"{spec.gram_path} profile "
                                         f"{params.profile_index}")
        if math.isfinite(params.density_scale) and params.density_scale != 1.0:
            table = scale_column(table, params.density_scale)
        return table
    from rhoguide.atmosphere import MarsAtmosphere

    table = MarsAtmosphere(
        dust=params.dust,
        wave_offset=params.wave_offset,
        seed=params.atmosphere_seed,
        rpscale=params.rpscale,
        latitude=latitude,
        longitude=longitude,
        thermal_offset=params.thermal_offset,
        thermal_sd=params.thermal_sd,
        thermal_seed=max(params.thermal_seed, 0),
    ).table()
    f = params.density_scale
    if f == 1.0 or not math.isfinite(f):
        return table
    return scale_column(table, f)


def scale_column(table: AtmosphereTable, factor: float) -> AtmosphereTable:
    """``table`` with density, pressure and mean density times ``factor`` at every altitude
    (the ``scale=`` knob); the temperature, and so P02 / (rho V^2), is unchanged."""
    return dataclasses.replace(
        table, density=table.density * factor, pressure=table.pressure * factor,
        mean_density=None if table.mean_density is None else table.mean_density * factor)
