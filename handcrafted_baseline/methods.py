"""Registers the methods "baseline" (official defaults) and "baseline-tuned" (weights/baseline_tuned.json)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from s23dr.methods import register
from s23dr.sample import Scene, Wireframe

from .params import Params, load_params
from .predict import predict

TUNED_PATH = Path(__file__).resolve().parents[1] / "weights" / "baseline_tuned.json"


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
def baseline_tuned(path: Path = TUNED_PATH) -> Baseline:
    """The baseline with the tuned ``Params`` from ``weights/baseline_tuned.json``."""
    if not Path(path).is_file():
        raise FileNotFoundError(
            f"{path} is missing: make it with "
            "`python -m handcrafted_baseline.tune --data DIR --trials N` "
            "(or `--synth-seed S --synth-scenes N` for synthetic rows)")
    return Baseline("baseline-tuned", load_params(path))
