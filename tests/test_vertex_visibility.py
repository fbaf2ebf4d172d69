"""benchmarks/vertex_visibility.py: GT vertices by the views that show them, and each route's recall among them."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from s23dr.pointnet.stage1 import ROUTES, run_stage1
from s23dr.sample import Scene
from s23dr.synth import scene_seed
from s23dr.synth.scene import make_scene

_spec = importlib.util.spec_from_file_location(
    "vertex_visibility", Path(__file__).resolve().parents[1] / "benchmarks" / "vertex_visibility.py")
vv = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(vv)

SIZE = (256, 192)


def test_counts_add_up_to_the_scenes_gt_and_the_routes_recall(tmp_path):
    res = vv.measure(77, "2026", 2, ["colmap"], 1.0, SIZE)
    n_gt, hits = 0, 0
    for k in range(2):
        synth = make_scene(scene_seed(77, k), "2026", SIZE)
        scene = Scene.from_row(synth.row)
        n_gt += len(scene.gt.vertices)
        _, cands = run_stage1(scene, ROUTES["colmap"])
        hits += int((cKDTree(cands.centers).query(scene.gt.vertices)[0] <= 1.0).sum()) if len(cands) else 0
    shown, found = np.array(res["shown"]), np.array(res["found"]["colmap"])
    assert shown.sum() == np.sum(res["clear"]) == n_gt
    assert found.sum() == np.sum(res["found_clear"]["colmap"]) == hits
    assert (found <= shown).all()
    one = res["single"]
    assert one["dot"] <= one["n"] == shown[1]
    assert one["found_dot"]["colmap"] + one["found_no_dot"]["colmap"] == found[1]
    assert len(one["lift_m"]) == one["dot"]
    text = vv.report(res)
    assert f"{hits / n_gt:.3f}" in text.splitlines()[4]
    path = tmp_path / "v.json"
    path.write_text(json.dumps([res]))
    fig = tmp_path / "v.png"
    vv.figure(json.loads(path.read_text()), fig)
    assert fig.stat().st_size > 1000


def test_view_classes_cap_at_three():
    assert vv.view_class(np.array([0, 1, 2, 3, 7])).tolist() == [0, 1, 2, 3, 3]
