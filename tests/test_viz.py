"""The viz commands write non-empty PNGs of the expected layout for tiny rows."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from rowfactory import tiny_row
from s23dr import data, viz
from s23dr.viz import cli as viz_cli
from s23dr.sample import Scene, Wireframe


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    out = tmp_path_factory.mktemp("viz") / "shards"
    data.write_shards([tiny_row("2025", seed=3), tiny_row("2026", seed=4)], out)
    return out


def _png_ok(path) -> tuple[int, int]:
    img = Image.open(path)
    assert img.format == "PNG"
    arr = np.asarray(img.convert("RGB"))
    assert arr.std() > 5  # not blank
    return img.size


@pytest.mark.parametrize("index", [0, 1])
def test_sheet_command(shards, tmp_path, index):
    out = tmp_path / "sheet.png"
    viz_cli.main(["sheet", "--data", str(shards), "--index", str(index), "--out", str(out)])
    w, h = _png_ok(out)
    assert abs((h / w) / (3 * 48 / (3 * 64)) - 1) < 0.25  # 3 views (rows) x 3 columns of 64x48


@pytest.mark.parametrize("index", [0, 1])
def test_scene3d_command_with_prediction(shards, tmp_path, index):
    scene = Scene.from_row(data.row_at(shards, index))
    pred = tmp_path / "pred.json"
    wf = Wireframe(scene.gt.vertices + 0.2, scene.gt.edges[:-1])
    pred.write_text(json.dumps([{"order_id": scene.order_id, **wf.to_row()}]))
    for kind in ("scene3d", "wireframes"):
        out = tmp_path / f"{kind}.png"
        viz_cli.main([kind, "--data", str(shards), "--index", str(index), "--out", str(out), "--pred", str(pred)])
        _png_ok(out)


def test_python_m_entry_point(shards, tmp_path):
    out = tmp_path / "s.png"
    subprocess.run([sys.executable, "-m", "s23dr.viz", "scene3d", "--data", str(shards), "--index", "0",
                    "--out", str(out)], check=True, capture_output=True)
    _png_ok(out)


def test_draw_functions_without_gt_or_prediction(tmp_path):
    row = tiny_row("2026", seed=5)
    for k in ("wf_vertices", "wf_edges", "wf_classifications"):
        row.pop(k)
    scene = Scene.from_row(row)
    _png_ok(viz.draw_scene3d(scene, None, tmp_path / "a.png"))
    _png_ok(viz.draw_wireframes(scene, Wireframe.empty(), tmp_path / "b.png"))


def test_depth_colours_and_plot_basis():
    depth = np.array([[0.0, 5.0], [15.0, 60.0]], dtype=np.float32)
    rgb = viz.depth_rgb(depth)
    assert rgb.shape == (2, 2, 3) and rgb.dtype == np.uint8
    assert tuple(rgb[0, 0]) == tuple(viz.depth_rgb(np.zeros((1, 1)))[0, 0])  # invalid = colormap start
    assert rgb[1, 1, 0] > 200 and rgb[1, 1, 2] < 60  # far is red
    for up in ((0, -1, 0), (0, 1, 0), (0, 0, 1)):
        basis, _ = viz.plot_basis(np.array(up, float))
        np.testing.assert_allclose(basis @ basis.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(basis) > 0 and np.allclose(basis[2], up)


def test_split_picks_the_rows_of_one_split(tmp_path):
    """--split works as for every other command: a folder of train + validation needs it."""
    root = tmp_path / "two"
    data.write_shards([tiny_row("2025", seed=5)], root / "train")
    data.write_shards([tiny_row("2026", seed=6)], root / "validation")
    with pytest.raises(SystemExit, match=r"several splits \(train, validation\)"):
        viz_cli.main(["sheet", "--data", str(root), "--out", str(tmp_path / "x.png")])
    out = tmp_path / "val.png"
    viz_cli.main(["sheet", "--data", str(root), "--split", "val", "--index", "0", "--out", str(out)])
    _png_ok(out)
    with pytest.raises(SystemExit, match="has no row 1"):  # validation holds one row
        viz_cli.main(["sheet", "--data", str(root), "--split", "validation", "--index", "1", "--out", str(out)])
