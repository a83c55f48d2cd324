"""Estimators by name. ``make_estimator("fading-memory", beta=0.9)``.

Three ways to bring one's own :class:`~rhoguide.estimators.base.Estimator`:

- ``register(name, factory)`` (``rhoguide.register_estimator``): a factory (an Estimator
  subclass or any callable returning an Estimator) under a name, in this process. Campaigns
  ship a factory registered this way to their worker processes (pickled by value with
  cloudpickle), so it needs no importable module and no ``__main__`` guard.
- an installed package's entry point in the group :data:`ENTRY_POINT_GROUP`
  (``[project.entry-points."rhoguide.estimators"] mine = "pkg.module:MyEstimator"``), found
  by name in every process.
- a spec ``"pkg.module:Attr"`` or ``"path/to/file.py:Attr"`` given as the name: the module is
  imported (the file loaded) in every process that builds the estimator; what the CLI takes.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rhoguide.errors import ConfigError
from rhoguide.estimators.base import Estimator

_REGISTRY: dict[str, Callable[..., Estimator]] = {}
#: Estimators that live in higher layers register themselves when their module is imported.
_PLUGINS: dict[str, str] = {"lstm": "rhoguide.learning.estimator",
                           "ekf": "rhoguide.estimators.kalman"}
#: Names registered at run time (by users, not by rhoguide's own modules): what campaigns
#: ship to their workers.
_RUNTIME: set[str] = set()
#: Entry-point group read for installed estimator plug-ins.
ENTRY_POINT_GROUP = "rhoguide.estimators"
_BUILTIN_MODULES = ("rhoguide.",)


def register(name: str, factory: Callable[..., Estimator], *, runtime: bool | None = None
             ) -> None:
    """Register ``factory`` (an Estimator subclass or a callable returning one; keyword
    options are passed through) under ``name``; a later registration replaces it.

    ``runtime``: ship the factory to campaign workers (default: when it is not defined in a
    rhoguide module, which the workers import by themselves)."""
    if not isinstance(name, str) or not name or name != name.strip():
        raise ConfigError(f"estimator name = {name!r}: need a non-empty name without spaces")
    if not callable(factory):
        raise ConfigError(f"estimator {name!r}: the factory {factory!r} is not callable")
    _REGISTRY[name] = factory
    module = str(getattr(factory, "__module__", "") or "")
    if runtime is None:
        runtime = not module.startswith(_BUILTIN_MODULES)
    if runtime:
        _RUNTIME.add(name)
    else:
        _RUNTIME.discard(name)


def _entry_points() -> dict[str, Any]:
    from importlib.metadata import entry_points

    try:
        return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}
    except Exception:  # noqa: BLE001 - a broken installed distribution must not break us
        return {}


def available() -> list[str]:
    """Every estimator name known here: registered, rhoguide's plug-ins, entry points."""
    return sorted(set(_REGISTRY) | set(_PLUGINS) | set(_entry_points()))


def is_builtin(name: str) -> bool:
    """Whether ``name`` is one of rhoguide's own estimators (registered by a rhoguide module,
    or one of the lazily imported plug-ins), not a user's run-time registration."""
    return name in _PLUGINS or (name in _REGISTRY and name not in _RUNTIME)


def is_spec(name: str) -> bool:
    """Whether ``name`` is a ``module:attr`` or ``file.py:attr`` spec."""
    return ":" in name and not name.startswith(":") and not name.endswith(":")


def _load_spec(spec: str) -> Callable[..., Estimator]:
    where, _, attr = spec.rpartition(":")
    if where.endswith(".py"):
        path = Path(where).expanduser().resolve()
        if not path.is_file():
            raise ConfigError(f"estimator = {spec!r}: no file {path}")
        key = "rhoguide_plugin_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
        module = sys.modules.get(key)
        if module is None:
            loader_spec = importlib.util.spec_from_file_location(key, path)
            if loader_spec is None or loader_spec.loader is None:
                raise ConfigError(f"estimator = {spec!r}: cannot load {path} as Python")
            module = importlib.util.module_from_spec(loader_spec)
            sys.modules[key] = module
            try:
                loader_spec.loader.exec_module(module)
            except BaseException:
                sys.modules.pop(key, None)
                raise
    else:
        try:
            module = importlib.import_module(where)
        except ImportError as exc:
            raise ConfigError(f"estimator = {spec!r}: cannot import {where!r} ({exc})") from None
    factory = getattr(module, attr, None)
    if factory is None or not callable(factory):
        raise ConfigError(f"estimator = {spec!r}: {where} has no callable {attr!r}")
    return factory


def factory_for(name: str) -> Callable[..., Estimator]:
    """The factory behind ``name`` (registered, plug-in, entry point or spec)."""
    if name not in _REGISTRY and name in _PLUGINS:
        importlib.import_module(_PLUGINS[name])
    if name in _REGISTRY:
        return _REGISTRY[name]
    eps = _entry_points()
    if name in eps:
        factory = eps[name].load()
        _REGISTRY[name] = factory
        return factory
    if is_spec(name):
        factory = _load_spec(name)
        _REGISTRY[name] = factory
        return factory
    raise ConfigError(f"estimator = {name!r}: allowed {', '.join(available())}, a name given "
                      "to rhoguide.register_estimator, or MODULE:ATTR / FILE.py:ATTR")


def make_estimator(name: str, **options: object) -> Estimator:
    """Build an estimator by name with keyword options."""
    est = factory_for(name)(**options)
    if not isinstance(est, Estimator):
        raise ConfigError(f"estimator = {name!r}: the factory returned {type(est).__name__}, "
                          "not a rhoguide.Estimator")
    return est


def shippable(name: str) -> bytes | None:
    """The factory of a name registered at run time, pickled by value for another process
    (cloudpickle: classes of ``__main__`` travel by value), or None when that process finds
    the name by itself (rhoguide's own estimators, entry points, specs)."""
    if name not in _RUNTIME or name not in _REGISTRY:
        return None
    import cloudpickle

    return cloudpickle.dumps(_REGISTRY[name])


class Prototype:
    """A factory that hands out deep copies of one estimator instance (what
    ``register_estimator(instance)`` registers); takes no options."""

    def __init__(self, estimator: Estimator) -> None:
        if not isinstance(estimator, Estimator):
            raise ConfigError(f"{estimator!r} is not a rhoguide.Estimator instance")
        self.estimator = estimator

    def __call__(self, **options: object) -> Estimator:
        import copy

        if options:
            raise ConfigError(f"estimator {type(self.estimator).__name__} was registered as "
                              f"an instance: it takes no options, got {sorted(options)}")
        return copy.deepcopy(self.estimator)


def receive(name: str, payload: bytes | None) -> None:
    """Register ``name`` from a :func:`shippable` payload unless this process knows it."""
    if payload is None or name in _REGISTRY:
        return
    import cloudpickle

    _REGISTRY[name] = cloudpickle.loads(payload)
    _RUNTIME.add(name)
