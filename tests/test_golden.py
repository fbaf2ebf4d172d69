"""The golden check (``tests/golden.py``): the shipped entry, the COLMAP-only ablation entry and the
tuned baseline give, on a fixed set of scenes, exactly the wireframes stored when the file was written,
in the numeric environment it was written in (``tests.golden.environment``)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tests.golden import GOLDEN, METHODS, SCENES, environment, predictions

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def stored():
    return json.loads(GOLDEN.read_text())


@pytest.fixture(scope="module")
def same_environment(stored):
    here = environment()
    other = {k: (v, here.get(k)) for k, v in stored["environment"].items() if here.get(k) != v}
    if other:
        pytest.skip(f"written under another numeric environment (stored, here): {other}; the last bits differ "
                    f"there, so to-the-float is not defined (python -m tests.golden --write from a trusted commit)")


@pytest.fixture(scope="module")
def now():
    return predictions()


def test_the_golden_file_covers_the_scenes_and_methods(stored):
    assert set(stored["scenes"]) == {f"{v}-{s}" for s, v in SCENES}
    assert set(stored["methods"]) == set(METHODS)


def test_the_file_records_its_environment(stored):
    assert set(stored["environment"]) == set(environment())


def test_the_scenes_are_the_stored_ones(stored, same_environment, now):
    changed = [k for k in stored["scenes"] if stored["scenes"][k]["digest"] != now[k]["digest"]]
    assert not changed, (f"the generator gave other inputs for {changed}: the golden check compares pipelines on "
                         f"the same scenes only (python -m tests.golden --write, after checking why)")


@pytest.mark.parametrize("label", list(METHODS))
def test_the_wireframes_are_identical_to_the_float(stored, same_environment, now, label):
    for key, want in stored["scenes"].items():
        got = now[key][label]
        v0, v1 = np.asarray(want[label]["vertices"], np.float64), np.asarray(got["vertices"], np.float64)
        e0, e1 = np.asarray(want[label]["edges"]), np.asarray(got["edges"])
        assert v0.shape == v1.shape and e0.shape == e1.shape, f"{label} on {key}: {v1.shape}/{e1.shape}, stored {v0.shape}/{e0.shape}"
        assert np.array_equal(v0, v1), f"{label} on {key}: vertices differ by up to {np.abs(v0 - v1).max():.3g} m"
        assert np.array_equal(e0, e1), f"{label} on {key}: other edges"
