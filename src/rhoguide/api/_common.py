"""Shared pieces of the public API: atmospheres by name, estimators by name or object."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from rhoguide.errors import ConfigError

if TYPE_CHECKING:
    from rhoguide.atmosphere.base import AtmosphereTable
    from rhoguide.mission import Mission

def nominal_atmosphere(dispersions: str = "paper", mission: Mission | None = None
                       ) -> AtmosphereTable:
    """The nominal truth atmosphere of a dispersion preset, realised where campaigns realise
    theirs (the middle of the mission's track): the centre of each uniform range with no
    random perturbation; for ``gram:PATH`` the mean profile of profile 0. What ``fly`` flies
    with ``atmosphere="mars"`` and no seed, and what ``gamma0_deg="auto"`` trims against."""
    from rhoguide.campaign.truth import nominal_truth

    return nominal_truth(dispersions, mission)


def dispersed_atmosphere(seed: int, case: int = 0, dispersions: str = "paper",
                         mission: Mission | None = None) -> AtmosphereTable:
    """The truth atmosphere of case ``case`` of a campaign with seed ``seed`` and
    ``dispersions``: exactly what that campaign case flies."""
    from rhoguide.campaign.dispersions import draw, parse_dispersions, truth_table
    from rhoguide.campaign.truth import truth_site
    from rhoguide.mission import Mission

    _check_index("seed", seed)
    _check_index("case", case)
    spec = parse_dispersions(dispersions)
    params = draw(spec, int(seed), int(case))
    lat, lon = truth_site(mission if mission is not None else Mission())
    return truth_table(params, spec, lat, lon)


def _check_index(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"{name} = {value!r}: must be an integer >= 0")
    return int(value)


def resolve_atmosphere(atmosphere: Any, seed: int | None, case: int,
                       mission: Mission | None = None, dispersions: str = "paper"
                       ) -> tuple[AtmosphereTable, dict[str, Any]]:
    """Truth table and its description for ``atmosphere``: ``"exponential"``, ``"mars"``
    (the nominal atmosphere of ``dispersions`` without ``seed``, else case ``case`` of a
    campaign with those dispersions and that seed),
    ``"gram:PATH"`` (profile ``seed``, else ``case``), or an Atmosphere / AtmosphereTable."""
    from rhoguide.atmosphere import ExponentialAtmosphere, load_marsgram
    from rhoguide.atmosphere.base import TRUTH_GRID, Atmosphere, AtmosphereTable
    from rhoguide.campaign.dispersions import draw, parse_dispersions

    _check_index("case", case)
    if seed is not None:
        _check_index("seed", seed)
    if isinstance(atmosphere, AtmosphereTable):
        return atmosphere, {"atmosphere": "table"}
    if isinstance(atmosphere, Atmosphere):
        return atmosphere.table(TRUTH_GRID), {"atmosphere": type(atmosphere).__name__}
    if not isinstance(atmosphere, str):
        raise ConfigError(f"atmosphere = {atmosphere!r}: allowed exponential, mars, gram:PATH "
                          "or an Atmosphere object")
    if atmosphere == "exponential":
        if seed is not None or case != 0:
            raise ConfigError("seed and case do not apply to atmosphere 'exponential' (it has "
                              "no dispersions); leave them out")
        return ExponentialAtmosphere().table(), {"atmosphere": "exponential"}
    if atmosphere == "mars":
        if seed is None:
            if case != 0:
                raise ConfigError(f"case = {case} needs a seed (atmosphere 'mars' without a "
                                  "seed is the nominal atmosphere)")
            return nominal_atmosphere(dispersions, mission), {
                "atmosphere": "mars", "dispersions": f"nominal of {dispersions}"}
        spec = parse_dispersions(dispersions)
        params = draw(spec, seed, case)
        table = dispersed_atmosphere(seed, case, spec.name, mission)
        return table, {"atmosphere": "mars", "dispersions": spec.name, "seed": seed,
                       "case": case, "dust": params.dust, "wave_offset": params.wave_offset,
                       "atmosphere_seed": params.atmosphere_seed, "rpscale": params.rpscale}
    if atmosphere.startswith("gram:"):
        path = atmosphere[5:]
        profiles = load_marsgram(path)
        index = seed if seed is not None else case
        if not 0 <= index < len(profiles):
            raise ConfigError(f"seed = {index}: {path} holds profiles 0..{len(profiles) - 1}")
        return profiles[index], {"atmosphere": "gram", "path": path, "profile": index}
    raise ConfigError(f"atmosphere = {atmosphere!r}: allowed exponential, mars, gram:PATH")


def estimator_name(estimator: Any, model: Any = None) -> str:
    """Register an Estimator instance or subclass (under its ``name``) and return the name;
    check a name. ``model`` is for the ``lstm`` estimator only.

    A class that is already registered under its name (a built-in one passed as a class)
    is used by name. An instance or another class must not take a built-in name: its
    registration would replace the built-in for the rest of the process."""
    from rhoguide.estimators.base import Estimator
    from rhoguide.estimators.registry import factory_for, is_builtin

    if isinstance(estimator, Estimator) or (isinstance(estimator, type)
                                            and issubclass(estimator, Estimator)):
        cls = estimator if isinstance(estimator, type) else type(estimator)
        name = getattr(cls, "name", None)
        if isinstance(name, str) and is_builtin(name):
            if estimator is factory_for(name):
                return _check_model(name, model)
            raise ConfigError(
                f"estimator {cls.__name__} carries the built-in name {name!r}: give the class "
                f"its own `name`, or pass estimator={name!r} with estimator_options")
        name = register_estimator(estimator)
    elif isinstance(estimator, str):
        name = estimator
        factory_for(name)  # a bad name fails here, in the caller, with the allowed names
    else:
        raise ConfigError(f"estimator = {estimator!r}: give a name, an Estimator instance or "
                          "an Estimator subclass")
    return _check_model(name, model)


def model_option(model: Any) -> str | list[str]:
    """The ``model`` argument as the JSON-able estimator option: one path as a string, an
    ensemble (a list or tuple of paths) as a list of strings."""
    if isinstance(model, (list, tuple)):
        return [str(m) for m in model]
    return str(model)


def _check_model(name: str, model: Any) -> str:
    if model is not None and name != "lstm":
        raise ConfigError(f"model = {str(model)!r} is for estimator 'lstm' only (estimator is "
                          f"{name!r})")
    return name


def register_estimator(estimator: Any, name: str | None = None) -> str:
    """Make an estimator available by name to ``fly``, ``campaign`` (worker processes
    included) and ``make_estimator``; return the name.

    ``estimator``: an :class:`~rhoguide.estimators.base.Estimator` subclass (built with the
    estimator options of each flight), an instance (each flight or chunk gets a deep copy),
    or a factory callable returning an Estimator (then ``name`` is required). ``name``
    defaults to the class's ``name`` attribute and must not be a built-in estimator's.
    The CLI finds estimators of installed
    packages through the entry-point group ``rhoguide.estimators``, or a ``FILE.py:CLASS``
    spec given as ``--estimator``.
    """
    from rhoguide.estimators.base import Estimator
    from rhoguide.estimators.registry import Prototype, register

    if isinstance(estimator, Estimator):
        factory: Any = Prototype(estimator)
        default = getattr(type(estimator), "name", None)
    elif isinstance(estimator, type) and issubclass(estimator, Estimator):
        factory, default = estimator, getattr(estimator, "name", None)
    elif callable(estimator):
        factory, default = estimator, None
    else:
        raise ConfigError(f"register_estimator: {estimator!r} is neither an Estimator subclass, "
                          "an instance nor a factory")
    name = name if name is not None else default
    if not isinstance(name, str) or not name:
        raise ConfigError("register_estimator: give name=..., or a class attribute "
                          "`name: ClassVar[str]` on the Estimator subclass")
    from rhoguide.estimators.registry import is_builtin

    if is_builtin(name):
        raise ConfigError(f"register_estimator: {name!r} is a built-in estimator's name; "
                          "choose another name")
    register(name, factory, runtime=True)
    return name


def finite_or_none(x: float) -> float | None:
    """``float(x)`` when finite, else None (strict JSON)."""
    v = float(x)
    return v if math.isfinite(v) else None
