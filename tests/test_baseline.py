"""The handcrafted baseline: parity with the organisers' code, validity, empty scenes, determinism."""
from __future__ import annotations

import contextlib
import io
import json

import cv2
import numpy as np
import pytest
from PIL import Image

from handcrafted_baseline import Params, load_params, predict, save_params
from handcrafted_baseline.detect import detect_view
from handcrafted_baseline.merge import merge_views
from handcrafted_baseline.tune import score
from s23dr.colors import ADE, GESTALT
from s23dr.sample import Scene, Wireframe

ex = pytest.importorskip("hoho2025.example_solutions")

SIZE = (256, 192)
ROWS = [(11, "2025"), (12, "2026"), (13, "2025"), (14, "2026")]
ALL_ON = Params(vertex_classes=("apex", "eave_end_point", "flashing_end_point"),
                edge_classes=("eave", "ridge", "rake", "valley", "hip", "flashing", "step_flashing"),
                edge_th=20.0, camera="bpo", merge_mode="components", merge_same_type=False, min_vertex_views=2,
                min_edge_views=2, keep_largest=True, snap_th=0.2, min_blob_px=3, prune_dist=2.0,
                background_classes=("grass", "sky", "tree"), px_ref_width=512.0)


def _official(row: dict) -> Wireframe:
    with contextlib.redirect_stdout(io.StringIO()):
        v, e = ex.predict_wireframe(row)
    return Wireframe(np.asarray(v, dtype=np.float64).reshape(-1, 3), np.asarray(e).reshape(-1, 2))


def _drawn_views(seed: int, w: int = 320, h: int = 240) -> tuple[np.ndarray, np.ndarray]:
    """A gestalt image of random strokes, blobs and stray pixels, and an ADE image with grass."""
    rng = np.random.default_rng(seed)
    g = np.empty((h, w, 3), np.uint8)
    g[:] = GESTALT["unclassified"]
    pts = rng.uniform([15, 15], [w - 15, h - 15], size=(10, 2)).astype(int)
    for _ in range(12):
        a, b = rng.choice(len(pts), 2, replace=False)
        cls = str(rng.choice(["eave", "ridge", "rake", "valley", "hip"]))
        cv2.line(g, tuple(map(int, pts[a])), tuple(map(int, pts[b])), GESTALT[cls], int(rng.integers(2, 6)))
    for p in pts:
        cls = str(rng.choice(["apex", "eave_end_point"]))
        cv2.circle(g, tuple(map(int, p + rng.integers(-3, 4, 2))), int(rng.integers(2, 6)), GESTALT[cls], -1)
    for _ in range(15):
        g[rng.integers(0, h), rng.integers(0, w)] = GESTALT[str(rng.choice(["apex", "eave", "ridge"]))]
    ade = np.empty_like(g)
    ade[:] = ADE["wall"]
    ade[: h // 4] = ADE["grass"]
    return g, ade


@pytest.mark.parametrize("seed", range(6))
def test_detection_equals_official(seed: int) -> None:
    g, ade = _drawn_views(seed)
    v, c = ex.get_vertices_and_edges_from_segmentation(g, edge_th=10.0)
    v, c = ex.filter_vertices_by_background(v, c, ade)
    det = detect_view(g, ade, Params())
    np.testing.assert_allclose(det.xy, np.array([x["xy"] for x in v]).reshape(-1, 2))
    assert [tuple(e) for e in det.edges.tolist()] == [tuple(map(int, e)) for e in c]


def test_merge_equals_official() -> None:
    rng = np.random.default_rng(0)
    per_view, xyz, apex, view_of, edges = {}, [], [], [], []
    offset = 0
    for i in range(5):
        n = int(rng.integers(3, 12))
        p = rng.uniform(0, 3, size=(n, 3))
        types = rng.random(n) < 0.5
        conns = sorted({tuple(sorted(map(int, rng.choice(n, 2, replace=False)))) for _ in range(n)})
        per_view[i] = ([{"type": "apex" if t else "eave_end_point"} for t in types], conns, p)
        xyz.append(p), apex.append(types), view_of.append(np.full(n, i))
        edges.append(np.array(conns) + offset)
        offset += n
    v_off, e_off, _, _ = ex.merge_vertices_3d(per_view, 0.5)
    edges = np.concatenate(edges)
    g = merge_views(np.concatenate(xyz), np.concatenate(apex), np.concatenate(view_of), edges,
                    np.zeros(len(edges), dtype=np.int64), Params())
    np.testing.assert_allclose(g.vertices, v_off)
    assert [tuple(e) for e in g.edges.tolist()] == [tuple(e) for e in e_off]


def test_scores_match_official(synth_row) -> None:
    ours, theirs, same = [], [], 0
    for seed, variant in ROWS:
        row = synth_row(seed, variant, SIZE)
        scene = Scene.from_row(row)
        mine, official = predict(scene), _official(row)
        ours.append(score(mine, scene.gt)[0])
        theirs.append(score(official, scene.gt)[0])
        same += mine.vertices.shape == official.vertices.shape and np.allclose(
            np.sort(mine.vertices, axis=0), np.sort(official.vertices, axis=0), atol=1e-4)
    assert abs(np.mean(ours) - np.mean(theirs)) <= 0.05, (ours, theirs)
    assert same >= len(ROWS) - 1  # the same wireframes, not only similar scores


@pytest.mark.parametrize("params", [Params(), ALL_ON], ids=["default", "all-switches"])
def test_output_is_valid(synth_row, params: Params) -> None:
    for seed, variant in ROWS[:2]:
        wf = predict(Scene.from_row(synth_row(seed, variant, SIZE)), params)
        assert wf.vertices.shape[1] == 3 and np.isfinite(wf.vertices).all()
        assert len(wf.edges) >= 1
        assert wf.edges.min() >= 0 and wf.edges.max() < len(wf.vertices)
        assert (wf.edges[:, 0] != wf.edges[:, 1]).all()
        assert len({tuple(sorted(e)) for e in wf.edges.tolist()}) == len(wf.edges)
        if not wf.is_empty:  # every vertex is used by an edge
            assert set(wf.edges.reshape(-1).tolist()) == set(range(len(wf.vertices)))


def test_no_detections_gives_empty_solution(synth_row) -> None:
    row = dict(synth_row(11, "2025", SIZE))
    blank = np.empty((SIZE[1], SIZE[0], 3), np.uint8)
    blank[:] = GESTALT["unclassified"]
    row["gestalt"] = [Image.fromarray(blank) for _ in row["gestalt"]]
    wf = predict(Scene.from_row(row))
    assert wf.is_empty and len(wf.vertices) == 2 and wf.edges.tolist() == [[0, 1]]


def test_deterministic_and_memo_neutral(synth_row) -> None:
    scene = Scene.from_row(synth_row(12, "2026", SIZE))
    a, b = predict(scene, ALL_ON), predict(scene, ALL_ON)
    memo: dict = {}
    predict(scene, Params(), memo)
    c = predict(scene, ALL_ON, memo)
    for other in (b, c):
        np.testing.assert_array_equal(a.vertices, other.vertices)
        np.testing.assert_array_equal(a.edges, other.edges)


def test_params_round_trip_and_tuned_method(tmp_path) -> None:
    path = tmp_path / "tuned.json"
    save_params(path, ALL_ON, {"trials": 3})
    assert load_params(path) == ALL_ON
    assert json.loads(path.read_text())["meta"]["trials"] == 3
    from handcrafted_baseline.methods import baseline_tuned

    assert baseline_tuned(path).params == ALL_ON
    with pytest.raises(FileNotFoundError, match="handcrafted_baseline.tune"):
        baseline_tuned(tmp_path / "missing.json")


def test_tune_reads_one_split_of_its_data(tmp_path) -> None:
    """The tuner's --split / --val-split reach the data layer: train and validation of one folder."""
    from rowfactory import tiny_row

    from s23dr.data import DataError, write_shards
    from handcrafted_baseline.tune import DataSpec

    write_shards([tiny_row("2025", seed=1, order_id="t0"), tiny_row("2025", seed=2, order_id="t1")],
                 tmp_path / "train")
    write_shards([tiny_row("2026", seed=3, order_id="v0")], tmp_path / "validation")
    assert [r["order_id"] for _, r in DataSpec(str(tmp_path), split="train").rows()] == ["t0", "t1"]
    assert [r["order_id"] for _, r in DataSpec(str(tmp_path), split="val").rows()] == ["v0"]
    assert "split val" in DataSpec(str(tmp_path), split="val").describe()
    with pytest.raises(DataError, match="several splits"):
        list(DataSpec(str(tmp_path)).rows())
