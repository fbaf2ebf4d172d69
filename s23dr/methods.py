"""The registry of wireframe methods: every method is ``predict(scene) -> Wireframe``.

``script.py``, the evaluator, the tuner and the tests all get methods from here::

    method = get_method("baseline-tuned")
    wireframe = method.predict(scene)

Modules register their methods with ``@register("name")`` on a zero-argument factory;
the modules that hold methods are imported lazily on first lookup so that importing
this registry stays cheap.
"""
from __future__ import annotations

import importlib
from typing import Callable, Protocol

from .sample import Scene, Wireframe


class Method(Protocol):
    """A wireframe predictor."""

    name: str

    def predict(self, scene: Scene) -> Wireframe:
        """Predict the roof wireframe of one scene."""
        ...


_FACTORIES: dict[str, Callable[[], Method]] = {}
#: modules whose import registers methods, by method-name prefix (imported only when needed,
#: so that e.g. the baseline never pays for importing torch)
_PROVIDERS: dict[str, str] = {
    "baseline": "handcrafted_baseline.methods",
    "pointnet": "s23dr.pointnet.predict",
}


def register(name: str) -> Callable[[Callable[[], Method]], Callable[[], Method]]:
    """Decorator registering a zero-argument factory under ``name``."""

    def deco(factory: Callable[[], Method]) -> Callable[[], Method]:
        _FACTORIES[name] = factory
        return factory

    return deco


def _load_providers(name: str | None = None) -> None:
    for prefix, mod in _PROVIDERS.items():
        if name is not None and not name.startswith(prefix):
            continue
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name is None or not mod.startswith(exc.name):
                raise


def available() -> list[str]:
    """Names of all registered methods."""
    _load_providers()
    return sorted(_FACTORIES)


def get_method(name: str) -> Method:
    """A new instance of the method registered as ``name``."""
    if name not in _FACTORIES:
        _load_providers(name)
    if name not in _FACTORIES:
        _load_providers()
    if name not in _FACTORIES:
        raise KeyError(f"unknown method {name!r}; available: {', '.join(sorted(_FACTORIES)) or 'none'}")
    return _FACTORIES[name]()
