"""Registers the methods "baseline" (official defaults) and "baseline-tuned" (the weights folder's baseline_tuned.json)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from s23dr.entry import BASELINE_JSON, weights_file
from s23dr.methods import register
from s23dr.sample import Scene, Wireframe

from .params import Params, load_params
from .predict import predict

@dataclass(frozen=True)
class Baseline:
    """The handcrafted 2D-lifting baseline with fixed ``params``."""

    name: str
    params: Params

    def predict(self, scene: Scene) -> Wireframe:
        """Predict the roof wireframe of one scene."""
        return predict(scene, self.params)


@register("baseline")
def baseline() -> Baseline:
    """The organisers' baseline as published (default ``Params``)."""
    return Baseline("baseline", Params())


@register("baseline-tuned")
def baseline_tuned(path: Path | None = None) -> Baseline:
    """The baseline with the tuned ``Params`` from ``baseline_tuned.json`` in the weights folder (``weights/``)."""
    path = Path(path) if path is not None else weights_file(BASELINE_JSON)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: make it with "
            "`python -m handcrafted_baseline.tune --data DIR --trials N` "
            "(or `--synth-seed S --synth-scenes N` for synthetic rows)")
    return Baseline("baseline-tuned", load_params(path))
