"""The synthetic scene generator writes rows a user can trust: right schema, frames, flaws."""
from __future__ import annotations

import functools
import importlib.util
from types import SimpleNamespace

import numpy as np
import pytest

from s23dr.colors import GESTALT, VERTEX_CLASSES
from s23dr.sample import Scene
from s23dr.synth import SynthConfig, make_row, make_scene, scene
from s23dr.synth.cameras import rotation_angle_deg

SIZE = (256, 192)
#: a lighter cloud for the structural tests (same code paths, fewer points to write)
LIGHT = SynthConfig(house_density=(15.0, 30.0), density_scale_2026=1.0)
HAVE_HOUSES = importlib.util.find_spec("s23dr.synth.houses") is not None

# --------------------------------------------------------------------------- stand-in house
_PARTS = ("roof", "horizontal_siding", "brick", "window", "door")


def _standin_house(rng: np.random.Generator) -> SimpleNamespace:
    """A box with a gable roof, in the houses.py schema (used only while houses.py is missing)."""
    x, y = rng.uniform(4, 7), rng.uniform(3, 5)
    hw, hr = rng.uniform(2.6, 5.5), rng.uniform(1.5, 3.0)
    g = np.array([[-x, -y, 0], [x, -y, 0], [x, y, 0], [-x, y, 0]])
    e = g + [0, 0, hw]
    r = np.array([[-x, 0, hw + hr], [x, 0, hw + hr]])
    V = np.vstack([g, e, r])
    F, P = [], []

    def quad(a, b, c, d, part):
        F.extend([[a, b, c], [a, c, d]])
        P.extend([part, part])

    quad(0, 1, 5, 4, 1), quad(2, 3, 7, 6, 1), quad(1, 2, 6, 5, 2), quad(3, 0, 4, 7, 2)
    F.extend([[4, 7, 8], [5, 6, 9]])
    P.extend([2, 2])
    quad(4, 5, 9, 8, 0), quad(6, 7, 8, 9, 0)
    extra = []
    for cx, cz, w, h, part in [(-x / 2, hw * 0.6, 1.2, 1.2, 3), (x / 2, hw * 0.6, 1.2, 1.2, 3), (0, 1.0, 1.0, 2.0, 4)]:
        b = len(V) + len(extra)
        extra += [[cx - w / 2, -y - 0.02, cz - h / 2], [cx + w / 2, -y - 0.02, cz - h / 2],
                  [cx + w / 2, -y - 0.02, cz + h / 2], [cx - w / 2, -y - 0.02, cz + h / 2]]
        quad(b, b + 1, b + 2, b + 3, part)
    V = np.vstack([V, extra])
    return SimpleNamespace(
        vertices=V, faces=np.array(F), face_part=np.array(P), wf_vertices=np.vstack([e, r]),
        wf_edges=np.array([[0, 1], [2, 3], [0, 4], [3, 4], [1, 5], [2, 5], [4, 5]]),
        wf_classes=np.array([2, 2, 5, 5, 5, 5, 6]), wf_vertex_kind=np.array([1, 1, 1, 1, 0, 0]),
        posts=np.array([[g[i], e[i]] for i in range(4)]),
        ground_lines=np.array([[g[i], g[(i + 1) % 4]] for i in range(4)]), kind="standin-gable")


@pytest.fixture(autouse=True, scope="module")
def _houses():
    """Use the stand-in house only while ``s23dr/synth/houses.py`` does not exist."""
    if HAVE_HOUSES:
        yield
        return
    saved = scene.house_source
    scene.house_source = lambda rng: (_standin_house(rng), _PARTS)
    _scene.cache_clear()
    yield
    scene.house_source = saved
    _scene.cache_clear()


@functools.lru_cache(maxsize=None)
def _scene(seed: int, variant: str, size: tuple[int, int] | None = SIZE, cfg: SynthConfig = LIGHT):
    return make_scene(seed, variant, size, cfg)


def _row_bytes(row: dict) -> bytes:
    blob = row.get("colmap_binary") or row["colmap"]
    parts = [blob, repr(row["image_ids"]).encode(), repr(row["wf_vertices"]).encode()]
    for key in ("gestalt", "ade", "depth"):
        parts += [im.tobytes() for im in row[key]]
    parts += [np.asarray(a).tobytes() for key in ("K", "R", "t") for a in row[key]]
    return b"".join(parts)


# --------------------------------------------------------------------------- tests

def test_same_seed_same_bytes_other_seed_other_bytes():
    a = make_row(11, "2025", SIZE, LIGHT)
    assert _row_bytes(a) == _row_bytes(make_row(11, "2025", SIZE, LIGHT))
    assert _row_bytes(a) != _row_bytes(_scene(12, "2025").row)
    b = make_row(11, "2026", SIZE, LIGHT)
    assert _row_bytes(b) == _row_bytes(make_row(11, "2026", SIZE, LIGHT)) != _row_bytes(a)


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_rows_have_the_hub_schema_and_read_through_scene(variant):
    row = _scene(3, variant).row
    n = len(row["image_ids"])
    assert 4 <= n <= 12
    assert row["image_ids"] == sorted(row["image_ids"])
    assert all(len(i) == 11 and int(i, 16) >= 0 for i in row["image_ids"])
    for key in ("gestalt", "ade"):
        assert all(im.mode == "RGB" and im.size == SIZE for im in row[key])
    assert all(im.mode == "I;16" for im in row["depth"])
    assert all(np.asarray(k).dtype == np.float32 and np.asarray(k).shape == (3, 3) for k in row["K"])
    assert all(np.asarray(t).shape == (3, 1) for t in row["t"])
    assert len(row["wf_edges"]) == len(row["wf_classifications"]) > 0
    sc = Scene.from_row(row)
    assert sc.variant == variant and len(sc.views) == n and sc.gt is not None
    if variant == "2025":
        assert "colmap" not in row and isinstance(row["colmap_binary"], bytes)
    else:
        assert "colmap_binary" not in row and isinstance(row["colmap"], bytes)
        assert len(row["pose_only_in_colmap"]) == n


def test_2026_pose_only_views_are_zero_and_names_have_jpg():
    from s23dr.sample import read_colmap_zip

    seen_pose_only = False
    for seed in range(4):
        row = _scene(seed, "2026").row
        images, _ = read_colmap_zip(row["colmap"])
        assert sorted(images) == [f"{i}.jpg" for i in row["image_ids"]]
        for p, K, R, t in zip(row["pose_only_in_colmap"], row["K"], row["R"], row["t"]):
            zero = not (np.any(K) or np.any(R) or np.any(t))
            assert zero == p
            seen_pose_only |= p
    assert seen_pose_only
    images, _ = read_colmap_zip(_scene(0, "2025").row["colmap_binary"])
    assert sorted(images) == _scene(0, "2025").row["image_ids"]


@pytest.mark.parametrize("variant,up", [("2025", (0, -1, 0)), ("2026", (0, 1, 0))])
def test_up_axis(variant, up):
    for seed in range(3):
        assert np.allclose(Scene.from_row(_scene(seed, variant).row).up, up, atol=0.05)


def test_gt_vertices_land_on_gestalt_vertex_dots():
    """Unoccluded GT vertices project (aligned BPO camera) onto a vertex-class dot."""
    dot = [np.array(GESTALT[c]) for c in VERTEX_CLASSES]
    hits = total = 0
    for seed in range(4):
        s = _scene(seed, "2025")
        sc = Scene.from_row(s.row)
        for view, aligned, true, scale in zip(sc.views, s.bpo_aligned, s.true_cams, s.depth_scale):
            if not aligned:
                continue
            uv, z = view.bpo.project(sc.gt.vertices)
            m = 8
            ok = view.bpo.in_image(uv, z) & (uv[:, 0] > m) & (uv[:, 1] > m) & (uv[:, 0] < SIZE[0] - m) & (uv[:, 1] < SIZE[1] - m)
            # unoccluded: nothing in the (true) depth map clearly in front of the vertex (0 = sky)
            tuv, tz = true.project(sc.gt.vertices)
            ti = np.clip(np.round(tuv).astype(int), 0, [SIZE[0] - 1, SIZE[1] - 1])
            d = np.array([view.depth[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].max() for u, v in ti]) / scale
            ok &= (d == 0) | (d > tz - 0.6 - 0.05 * tz)
            mask = np.zeros(view.gestalt.shape[:2], dtype=bool)
            for c in dot:
                mask |= np.all(view.gestalt == c, axis=-1)
            for u, v in uv[ok]:
                total += 1
                hits += mask[int(v) - 5:int(v) + 6, int(u) - 5:int(u) + 6].any()
    assert total > 10
    assert hits / total > 0.7, (hits, total)  # the rest: missed dots, vertices hidden by the house


def test_gt_vertex_views_count_the_views_that_draw_the_vertex_dot():
    """``stats["gt_vertex_views"]`` counts the views whose Gestalt image shows a vertex: with no dots missed,
    jittered or made up, a dot-class vertex shown by a view has its dot at its (true) projection there,
    and a vertex no view shows has none anywhere."""
    from dataclasses import replace

    cfg = replace(LIGHT, miss_dot_prob=0.0, occluded_miss_prob=0.0, dot_jitter_px=0.0, occluded_jitter_px=0.0,
                  spurious_blob_rate=0.0)
    dot = [np.array(GESTALT[c]) for c in VERTEX_CLASSES]
    agree = checked = 0
    for seed in range(3):
        s = make_scene(seed, "2025", SIZE, cfg)
        gv = np.asarray(s.row["wf_vertices"], dtype=np.float64)
        views, clear = s.stats["gt_vertex_views"], s.stats["gt_vertex_views_clear"]
        assert views.shape == clear.shape == (len(gv),)
        assert (clear <= views).all() and (views <= len(s.true_cams)).all()
        drawn = np.zeros(len(gv), np.int64)
        for img, cam in zip(s.row["gestalt"], s.true_cams):
            g = np.asarray(img)
            mask = np.zeros(g.shape[:2], dtype=bool)
            for c in dot:
                mask |= np.all(g == c, axis=-1)
            uv, z = cam.project(gv)
            ok = cam.in_image(uv, z)
            ij = np.clip(np.round(uv[ok]).astype(int), 0, [SIZE[0] - 1, SIZE[1] - 1])
            drawn[ok] += mask[ij[:, 1], ij[:, 0]]
        kind = np.asarray(scene.house_source(scene.scene_rng(seed, "2025").spawn(7)[0])[0].wf_vertex_kind)
        has_dot = (kind >= 0) & (kind < len(VERTEX_CLASSES))
        checked += int(has_dot.sum())
        agree += int((drawn[has_dot] == views[has_dot]).sum())
        assert (drawn[views == 0] == 0).all()
    assert checked > 20
    assert agree / checked > 0.9, (agree, checked)  # the rest: a neighbour's dot drawn over the vertex's pixel


def test_depth_scale_error_within_range():
    cfg = SynthConfig()
    for seed in range(3):
        s = _scene(seed, "2025")
        err = np.abs(s.depth_scale - 1)
        assert np.all((err >= cfg.depth_scale_err[0] - 1e-9) & (err <= cfg.depth_scale_err[1] + 1e-9))
        # measured: depth map vs true depth of the house points each view observes
        sc = Scene.from_row(s.row)
        is_house = s.cloud_source[sc.points.ids - 1] == 0  # COLMAP point id = generator index + 1
        for cam, view, scale in zip(s.true_cams, sc.views, s.depth_scale):
            idx = view.point_idx[is_house[view.point_idx]]
            uv, z = cam.project(sc.points.xyz[idx])
            ok = cam.in_image(uv, z)
            d = view.depth[np.round(uv[ok, 1]).astype(int).clip(0, SIZE[1] - 1),
                           np.round(uv[ok, 0]).astype(int).clip(0, SIZE[0] - 1)]
            good = d > 0
            if good.sum() < 200:
                continue
            ratio = np.median(d[good] / z[ok][good])
            assert abs(ratio - scale) < 0.05, (ratio, scale)


def test_bpo_cameras_aligned_or_offset_in_range():
    cfg = SynthConfig()
    n_off = n_al = 0
    for seed in range(4):
        s = _scene(seed, "2025")
        sc = Scene.from_row(s.row)
        for view, aligned in zip(sc.views, s.bpo_aligned):
            dc = np.linalg.norm(view.bpo.center - view.colmap.center)
            ang = rotation_angle_deg(view.bpo.R, view.colmap.R)
            if aligned:
                n_al += 1
                assert dc < 1e-3 and np.abs(view.bpo.R - view.colmap.R).max() < 1e-5
            else:
                n_off += 1
                assert cfg.bpo_offset_m[0] - 1e-3 <= dc <= cfg.bpo_offset_m[1] + 1e-3
                assert cfg.bpo_rot_deg[0] - 0.01 <= ang <= cfg.bpo_rot_deg[1] + 0.01
    assert n_al and n_off


def test_colmap_cameras_are_close_to_true_and_segmentations_from_true():
    s = _scene(1, "2025")
    for true, est in zip(s.true_cams, s.colmap_cams):
        assert np.linalg.norm(true.center - est.center) < 0.2
        assert rotation_angle_deg(true.R, est.R) < 0.5


def test_points_per_scene_at_default_size():
    n = [len(Scene.from_row(make_row(seed, variant, None)).points) for seed, variant in ((0, "2025"), (1, "2026"))]
    assert all(1000 <= k <= 60000 for k in n), n


def test_every_image_observes_points_and_tracks_have_two_views():
    sc = Scene.from_row(_scene(2, "2026").row)
    assert all(len(v.point_idx) > 0 for v in sc.views)
    assert sc.points.track_len.min() >= 2


def test_the_command_writes_a_manifest_of_what_made_the_shards(tmp_path):
    """``python -m s23dr.synth`` records its settings, the code and library versions; the readers skip it."""
    import json
    from importlib import metadata

    from s23dr.data import iter_rows
    from s23dr.synth.__main__ import MANIFEST, main

    main(["--out", str(tmp_path), "--scenes", "2", "--seed", "3", "--variant", "2026", "--shard-size", "1",
          "--image-size", "128", "96"])
    doc = json.loads((tmp_path / MANIFEST).read_text())
    assert doc["settings"]["scenes"] == 2 and doc["settings"]["variant"] == "2026"
    assert doc["settings"]["shards"] == ["synth2026-00000.tar", "synth2026-00001.tar"]
    assert doc["libraries"]["numpy"] == np.__version__ and doc["libraries"]["scipy"] == metadata.version("scipy")
    assert set(doc["code_version"]) == {"describe", "commit"}
    assert len(list(iter_rows(str(tmp_path)))) == 2
