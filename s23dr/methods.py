"""The registry of wireframe methods: every method is ``predict(scene) -> Wireframe``.

``script.py``, the evaluator, the tuner and the tests all get methods from here::

    method = get_method("baseline-tuned")
    wireframe = method.predict(scene)

Modules register their methods with ``@register("name")`` on a zero-argument factory;
the modules that hold methods are imported lazily on first lookup so that importing
this registry stays cheap.

Methods read their weights from the folder ``s23dr.entry.weights_dir()`` names (the entry
contract: the layout of a weights folder and how a process chooses one).
"""
from __future__ import annotations

import importlib
import logging
from typing import Callable, Protocol

from .entry import EDGE_NET, VERTEX_NET, weights_folder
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
    "pointnet": "s23dr.pointnet.variants",
}


def register(name: str) -> Callable[[Callable[[], Method]], Callable[[], Method]]:
    """Decorator registering a zero-argument factory under ``name``."""

    def deco(factory: Callable[[], Method]) -> Callable[[], Method]:
        _FACTORIES[name] = factory
        return factory

    return deco


#: providers whose import failed for want of a third-party package: prefix -> that package
UNAVAILABLE: dict[str, str] = {}


def _load_providers(name: str | None = None) -> None:
    """Import the provider modules (of ``name``'s prefix, or all). One that needs a package this
    interpreter lacks (torch for "pointnet" in a bare image) registers nothing: its methods are
    unavailable, said once, and ``UNAVAILABLE`` names the package."""
    for prefix, mod in _PROVIDERS.items():
        if (name is not None and not name.startswith(prefix)) or prefix in UNAVAILABLE:
            continue
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name and mod.startswith(exc.name):  # the provider module itself is absent
                continue
            top = (exc.name or "").split(".")[0]
            if not top or top in ("s23dr", "handcrafted_baseline"):
                raise
            UNAVAILABLE[prefix] = top
            logging.getLogger(__name__).warning("methods %s*: unavailable, package %r is not installed", prefix, top)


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


def method_spec(spec: str) -> Method:
    """``get_method`` of ``"NAME"``, or of ``"NAME@DIR"`` with its nets loaded now from the weights folder
    ``DIR`` (the benchmarks' way to set two entries side by side in one process)."""
    name, _, folder = spec.partition("@")
    if not folder:
        return get_method(name)
    with weights_folder(folder):
        method = get_method(name)
        for net in (VERTEX_NET, EDGE_NET):  # loaded now, from DIR
            getattr(method, net, None)
    return method
