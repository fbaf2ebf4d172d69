"""The compiled analytic engine (``s23dr.prism_union``) against the vectorised numpy engine
it replaces (``metric._union_volumes_numpy``), on the scorer tests' generated cases; its
agreement with the official scorer is ``tests/test_metric.py`` (which runs through it)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from s23dr import metric, prism_union

from test_metric import CATEGORIES, _coplanar_cases, make_cases

pytestmark = pytest.mark.skipif(not prism_union.AVAILABLE, reason="numba is not installed")


def _sides(case) -> tuple[metric._Prisms, metric._Prisms] | None:
    """The two sides' prisms of a scorer case, or None where a side is empty or invalid."""
    try:
        ends = [metric._edge_endpoints(*case[:2]), metric._edge_endpoints(*case[2:])]
    except IndexError:
        return None
    if any(len(e[0]) == 0 for e in ends):
        return None
    return metric._prisms(*ends[0], 0.5), metric._prisms(*ends[1], 0.5)


def _compiled(pa: metric._Prisms, pb: metric._Prisms, **kw) -> tuple[float, float, float] | None:
    side = np.r_[np.zeros(len(pa.centre), dtype=np.int64), np.ones(len(pb.centre), dtype=np.int64)]
    return prism_union.union_volumes(
        np.concatenate([pa.bottom, pb.bottom]), np.concatenate([pa.top, pb.top]),
        np.concatenate([pa.centre, pb.centre]), side, metric._PERTURB, **kw,
    )


def test_matches_numpy_engine() -> None:
    """Every generated case (roofs, random, duplicates, collinear, touching caps, float32,
    noise-free GT...): the three union volumes within 1e-9 of the numpy engine's (relative,
    or absolute in m³ below 1 m³; they agree to ~1e-12 but on the sub-micrometre edges)."""
    cases = [c for cat in CATEGORIES for c in make_cases(cat)]
    cases += [c for _, c in _coplanar_cases(np.random.default_rng(4242))]
    n, worst = 0, 0.0
    for case in cases:
        sides = _sides(case)
        if sides is None:
            continue
        got, ref = _compiled(*sides), metric._union_volumes_numpy(*sides)
        assert got is not None
        rel = np.abs(np.subtract(got, ref)) / np.maximum(np.abs(ref), 1.0)  # m³: 1e-9 of a cubic metre
        worst = max(worst, float(rel.max()))
        assert rel.max() <= 1e-9, (got, ref)
        n += 1
    assert n >= 400, n
    print(f"prism_union: {n} cases, largest relative difference {worst:.1e}")


def test_dense_scene() -> None:
    """59 edges per side in a 3 m box: every prism meets nearly every other (the neighbour list
    outgrows its first allocation); the volumes still match the numpy engine's."""
    rng = np.random.default_rng(1)
    v = rng.uniform(0, 3, (40, 3))
    e = rng.integers(0, 40, (60, 2))
    e = e[e[:, 0] != e[:, 1]]
    pa, pb = _sides((v, e, v + 0.05, e))
    got, ref = _compiled(pa, pb), metric._union_volumes_numpy(pa, pb)
    assert np.allclose(got, ref, rtol=1e-9, atol=0)


def test_scorer_takes_the_compiled_engine() -> None:
    """``metric._union_volumes`` gives the kernel's volumes, and they make the exact IoU."""
    pa, pb = _sides(make_cases("roof")[0])
    assert metric._union_volumes(pa, pb) == _compiled(pa, pb)
    va, vb, vu = _compiled(pa, pb)
    assert metric._iou_exact(pa, pb) == pytest.approx((va + vb - vu) / vu, abs=1e-15)


def test_overflow_gives_none() -> None:
    """A clipped polygon that outgrows its slots returns None (the scorer then takes numpy)."""
    pa, pb = _sides(make_cases("roof")[0])
    assert _compiled(pa, pb, max_vertices=3) is None
    assert _compiled(pa, pb, max_vertices=prism_union.MAX_VERTICES) is not None


def test_disjoint_and_single_prisms() -> None:
    """Known volumes: one prism is its own hexagonal prism; far apart sides do not meet."""
    v = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [100.0, 0.0, 0.0], [104.0, 0.0, 0.0]])
    ends_a = metric._edge_endpoints(v, np.array([[0, 1]]))
    ends_b = metric._edge_endpoints(v, np.array([[2, 3]]))
    pa, pb = metric._prisms(*ends_a, 0.5), metric._prisms(*ends_b, 0.5)
    va, vb, vu = _compiled(pa, pb)
    hexagon = 1.5 * np.sqrt(3) * 0.25  # regular hexagon of circumradius 0.5 (the official frame is
    # sheared only where the edge is not along an axis)
    assert va == pytest.approx(4.0 * hexagon, rel=1e-7)
    assert vb == pytest.approx(va, rel=1e-7)
    assert vu == pytest.approx(va + vb, rel=1e-7)


def test_turned_off_by_environment() -> None:
    """``S23DR_NUMBA=0``: the scorer takes the numpy engine, with the same score."""
    import json
    import os
    import subprocess
    import sys

    pv, pe, gv, ge = make_cases("roof")[0]
    code = (
        "import json, sys, numpy as np\n"
        "from s23dr import metric, prism_union\n"
        "a = [np.asarray(x) for x in json.loads(sys.stdin.read())]\n"
        "print(json.dumps([prism_union.AVAILABLE, metric.hss(*a).iou]))\n"
    )
    env = {**os.environ, "S23DR_NUMBA": "0"}
    out = subprocess.run([sys.executable, "-c", code], input=json.dumps([x.tolist() for x in (pv, pe, gv, ge)]),
                         capture_output=True, text=True, env=env, check=True, cwd=Path(__file__).parents[1])
    available, iou = json.loads(out.stdout)
    assert available is False
    assert iou == pytest.approx(metric.hss(pv, pe, gv, ge).iou, abs=1e-12)
