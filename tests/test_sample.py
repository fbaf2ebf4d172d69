"""Scene.from_row on canonical rows of both variants, and every malformed row it must refuse."""
from __future__ import annotations

import copy
import functools

import numpy as np
import pytest

from rowfactory import corrupt_zip, tiny_row, zip_without
from s23dr.sample import Scene, SceneError

COLMAP_KEY = {"2025": "colmap_binary", "2026": "colmap"}


@functools.lru_cache(maxsize=None)
def _cached(variant: str, **kw) -> dict:
    return tiny_row(variant, **kw)


def row_of(variant: str, **kw) -> dict:
    """A fresh (mutable) copy of a cached tiny row."""
    return copy.copy(_cached(variant, **kw))


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_views_cameras_points(variant):
    row = row_of(variant)
    scene = Scene.from_row(row)
    assert scene.order_id == row["order_id"]
    assert scene.variant == variant
    assert len(scene.views) == len(row["image_ids"]) == 3
    assert [v.image_id for v in scene.views] == row["image_ids"]
    pose_only = row.get("pose_only_in_colmap", [False] * 3)
    for view, only in zip(scene.views, pose_only):
        assert view.size == (64, 48) == view.colmap.size
        assert (view.bpo is None) == only
        if view.bpo is not None:
            np.testing.assert_allclose(view.bpo.K, np.asarray(row["K"][scene.views.index(view)]), rtol=1e-6)
        idx = view.point_idx
        assert len(idx) > 0 and idx.dtype.kind == "i"
        assert idx.min() >= 0 and idx.max() < len(scene.points)
        assert np.all(np.diff(idx) > 0)  # unique, sorted
    assert len(scene.points) == 300
    assert scene.points.rgb.dtype == np.uint8 and scene.points.xyz.shape == (300, 3)


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_rasters_and_depth_in_metres(variant):
    row = row_of(variant)
    scene = Scene.from_row(row)
    for i, view in enumerate(scene.views):
        assert view.gestalt.shape == view.ade.shape == (48, 64, 3)
        assert view.gestalt.dtype == view.ade.dtype == np.uint8
        np.testing.assert_array_equal(view.gestalt, np.array(row["gestalt"][i]))
        assert view.depth.dtype == np.float32 and view.depth.shape == (48, 64)
        np.testing.assert_allclose(view.depth, np.array(row["depth"][i], dtype=np.float64) / 1000.0, rtol=1e-6)
    house = scene.views[1].depth[24, 32]
    assert 8.0 < house < 20.0  # the house is 13-16 m from the cameras


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_rasters_brought_to_colmap_camera_size(variant):
    sizes = (("gestalt", (128, 96)), ("ade", (32, 24)), ("depth", (96, 72)))
    row = row_of(variant, raster_sizes=sizes)
    assert row["gestalt"][0].size == (128, 96) and row["ade"][0].size == (32, 24)
    scene = Scene.from_row(row)
    ref = Scene.from_row(row_of(variant))
    for view, same in zip(scene.views, ref.views):
        assert view.size == view.colmap.size == (64, 48)
        assert view.gestalt.shape == view.ade.shape == (48, 64, 3)
        assert view.depth.shape == (48, 64)
        # nearest resampling of a 2x upsampled image gives back the original exactly
        np.testing.assert_array_equal(view.gestalt, same.gestalt)
        # depth stays metric (not rescaled) when resized
        assert abs(np.median(view.depth[view.depth > 0]) - np.median(same.depth[same.depth > 0])) < 0.5


def test_bpo_camera_expressed_at_view_size():
    """A BPO K at another native size (2 cx, 2 cy) is rescaled to the COLMAP image size."""
    row = row_of("2025")
    scene = Scene.from_row(row)
    row2 = dict(row, K=[(np.asarray(k, np.float32) * np.array([[2], [2], [1]], np.float32)).tolist() for k in row["K"]])
    scene2 = Scene.from_row(row2)
    for a, b in zip(scene.views, scene2.views):
        assert b.bpo.size == (64, 48)
        np.testing.assert_allclose(b.bpo.K, a.bpo.K, rtol=1e-5)


@pytest.mark.parametrize("variant,up", [("2025", (0, -1, 0)), ("2026", (0, 1, 0))])
def test_up_axis(variant, up):
    scene = Scene.from_row(row_of(variant))
    assert np.dot(scene.up, up) > 0.99
    # the GT roof is above its eaves along the scene's up
    h = scene.gt.vertices @ scene.up
    assert h[4:].min() > h[:4].max()


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_gt_wireframe(variant):
    row = row_of(variant)
    gt = Scene.from_row(row).gt
    assert gt.vertices.shape == (6, 3) and gt.edges.shape == (7, 2)
    np.testing.assert_array_equal(gt.classes, row["wf_classifications"])
    np.testing.assert_allclose(gt.vertices, row["wf_vertices"])
    assert not gt.is_empty


def test_row_without_gt_has_no_wireframe():
    row = row_of("2026")
    for k in ("wf_vertices", "wf_edges", "wf_classifications"):
        row.pop(k)
    assert Scene.from_row(row).gt is None


# --------------------------------------------------------------------------- malformed rows

def _nan_camera(row):
    K = [list(map(list, k)) for k in row["K"]]
    K[1][0][0] = float("nan")
    row["K"] = K


def _no_views(row):
    for k in ("image_ids", "gestalt", "ade", "depth", "K", "R", "t"):
        row[k] = []
    row.pop("pose_only_in_colmap", None)


def _unknown_image_id(row):
    row["image_ids"] = row["image_ids"][:-1] + ["deadbeef000"]


MALFORMED = {
    "corrupt zip": (lambda r: r.__setitem__(COLMAP_KEY[r["_v"]], corrupt_zip(r[COLMAP_KEY[r["_v"]]])),
                    "cannot read the COLMAP model"),
    "zip without a model": (lambda r: r.__setitem__(COLMAP_KEY[r["_v"]], zip_without(r[COLMAP_KEY[r["_v"]]], "cameras")),
                            "cannot read the COLMAP model"),
    "no views": (_no_views, "no views"),
    "mismatched lengths": (lambda r: r.__setitem__("depth", r["depth"][:-1]), "different lengths"),
    "NaN camera": (_nan_camera, "non-finite"),
    "image id not in COLMAP": (_unknown_image_id, "'deadbeef000' (view 2) is not in the COLMAP model"),
    "missing COLMAP key": (lambda r: r.pop(COLMAP_KEY[r["_v"]]), "no COLMAP model"),
    "missing per-view key": (lambda r: r.pop("ade"), "missing keys ['ade']"),
    "bad camera shape": (lambda r: r.__setitem__("K", [[[1.0, 0.0]]] * 3), "camera shapes"),
    "edge index out of range": (lambda r: r.__setitem__("wf_edges", r["wf_edges"] + [[0, 99]]), "edge index out of range"),
    "undecodable image": (lambda r: r.__setitem__("gestalt", [b"not an image"] * 3), "cannot decode images"),
}


@pytest.mark.parametrize("variant", ["2025", "2026"])
@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_rows_raise_scene_error(case, variant):
    edit, problem = MALFORMED[case]
    if case == "NaN camera" and variant == "2026":
        pass  # view 1 of a 2026 tiny row has a BPO pose, so the NaN is checked
    row = row_of(variant)
    row["_v"] = variant
    edit(row)
    with pytest.raises(SceneError) as err:
        Scene.from_row(row)
    msg = str(err.value)
    assert row["order_id"] in msg, msg
    assert problem in msg, msg
    assert err.value.order_id == row["order_id"]


def test_nan_in_pose_only_view_is_ignored():
    """Pose-only views carry no BPO camera: their K/R/t are not looked at."""
    row = row_of("2026")
    assert row["pose_only_in_colmap"][0]
    row["K"] = [[[float("nan")] * 3] * 3] + row["K"][1:]
    assert Scene.from_row(row).views[0].bpo is None
