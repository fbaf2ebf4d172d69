"""``metric.GTCache`` / ``hss_many``: the numbers (and errors) of one ``hss`` call per prediction."""
from __future__ import annotations

import numpy as np
import pytest

from s23dr import metric
from s23dr.metric import GTCache, hss, hss_many
from test_metric import CATEGORIES, exact_roof, make_cases, realistic_prediction


def _score(fn):
    try:
        r = fn()
        return r.hss, r.f1, r.iou
    except (IndexError, ValueError) as exc:
        return type(exc)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("category", list(CATEGORIES))
def test_cache_equals_hss_on_every_case(category):
    for pv, pe, gv, ge in make_cases(category):
        for engine in ("auto", "exact"):
            ref = _score(lambda: hss(pv, pe, gv, ge, engine=engine))
            got = _score(lambda: GTCache(gv, ge, engine=engine).hss(pv, pe))
            if isinstance(ref, tuple):
                assert isinstance(got, tuple) and np.allclose(got, ref, rtol=0, atol=1e-9), (category, engine)
            else:
                assert got is ref, (category, engine)


def test_hss_many_on_noise_free_gt_equals_hss_and_reuses_the_gt_side(monkeypatch):
    rng = np.random.default_rng(7)
    gv, ge = exact_roof(rng, 4)
    preds = [realistic_prediction(rng, gv, ge) for _ in range(6)] + [(gv, ge), (np.zeros((0, 3)), np.zeros((0, 2)))]
    assert GTCache(gv, ge).touching()  # noise-free GT: touching caps
    ref = [hss(v, e, gv, ge) for v, e in preds]
    assert np.allclose(np.array(hss_many(preds, gv, ge)), np.array(ref), rtol=0, atol=1e-9)
    # the replica (auto's path there on manifold3d releases that need it) reuses the GT union
    ref = [hss(v, e, gv, ge, engine="replica") for v, e in preds]
    calls = {"from_mesh": 0}
    real = metric._from_mesh

    def counting(mesh):
        calls["from_mesh"] += 1
        return real(mesh)

    monkeypatch.setattr(metric, "_from_mesh", counting)
    got = hss_many(preds, gv, ge, engine="replica")
    assert np.allclose(np.array(got), np.array(ref), rtol=0, atol=1e-9)
    assert calls["from_mesh"] == (len(preds) - 1) + 1  # one re-import per prediction, the GT's once
