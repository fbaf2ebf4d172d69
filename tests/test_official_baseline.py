"""The official hoho2025 baseline runs unmodified on synthetic rows and scores like on real ones."""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest

pytest.importorskip("hoho2025")
pytest.importorskip("trimesh")
pytest.importorskip("manifold3d")

from s23dr.synth import scene, scene_seed  # noqa: E402
from s23dr.synth.calibrate import evaluate_scene  # noqa: E402
from s23dr.synth.config import SynthConfig  # noqa: E402

SIZE = (512, 384)


@pytest.fixture(autouse=True, scope="module")
def _houses():
    """The stand-in house of test_synth while ``s23dr/synth/houses.py`` does not exist."""
    if importlib.util.find_spec("s23dr.synth.houses") is not None:
        yield
        return
    from test_synth import _PARTS, _standin_house

    saved = scene.house_source
    scene.house_source = lambda rng: (_standin_house(rng), _PARTS)
    yield
    scene.house_source = saved


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_official_baseline_scores_in_a_loose_band(variant):
    records = [evaluate_scene(scene_seed(7, k), variant, SIZE, SynthConfig()) for k in range(3)]
    scores = np.array([r["hss"] for r in records])
    assert np.isfinite(scores).all()
    assert 0.03 <= scores.mean() <= 0.6, scores
