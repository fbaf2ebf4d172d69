"""The registry of wireframe methods: every method is ``predict(scene) -> Wireframe``.

``script.py``, the evaluator, the tuner and the tests all get methods from here::

    method = get_method("baseline-tuned")
    wireframe = method.predict(scene)

Modules register their methods with ``@register("name")`` on a zero-argument factory;
the modules that hold methods are imported lazily on first lookup so that importing
this registry stays cheap.

Methods read their weights (``vertex_net.*``, ``edge_net.*``, ``pointnet_tuned.json``,
``baseline_tuned.json``) from ``weights_dir()``: the repository's ``weights/``, or the folder
that ``use_weights(DIR)`` (``script.py --weights DIR``, ``s23dr.evaluate --weights DIR``)
chose. The choice travels in the ``S23DR_WEIGHTS`` environment variable, so worker
processes (forked or spawned) see it too.
"""
from __future__ import annotations

import importlib
import logging
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, Protocol

from .sample import Scene, Wireframe


class Method(Protocol):
    """A wireframe predictor."""

    name: str

    def predict(self, scene: Scene) -> Wireframe:
        """Predict the roof wireframe of one scene."""
        ...


#: the shipped entry's weights (the default of ``weights_dir``)
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
WEIGHTS_ENV = "S23DR_WEIGHTS"


def weights_dir() -> Path:
    """The folder the methods read their weights from (``DEFAULT_WEIGHTS`` unless ``use_weights``)."""
    return Path(os.environ.get(WEIGHTS_ENV) or DEFAULT_WEIGHTS)


def use_weights(folder: str | os.PathLike | None) -> Path:
    """Read the methods' weights from ``folder`` from now on, here and in worker processes started later.

    ``None`` goes back to ``DEFAULT_WEIGHTS``. Method instances the runner cached for the
    previous folder are dropped.
    """
    if folder is None:
        os.environ.pop(WEIGHTS_ENV, None)
    else:
        path = Path(folder).expanduser().resolve()
        if not path.is_dir():
            raise FileNotFoundError(f"weights folder {path} does not exist")
        os.environ[WEIGHTS_ENV] = str(path)
    runner = sys.modules.get("s23dr.runner")
    if runner is not None:
        runner._METHODS.clear()  # per-process instances, built with the previous folder's weights
    return weights_dir()


@contextmanager
def weights_folder(folder: str | os.PathLike) -> Iterator[Path]:
    """``use_weights(folder)`` for the duration of a ``with`` block, then the previous folder again."""
    previous = os.environ.get(WEIGHTS_ENV)
    try:
        yield use_weights(folder)
    finally:
        use_weights(previous)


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
        for net in ("vertex_net", "edge_net"):  # loaded now, from DIR
            getattr(method, net, None)
    return method
