"""Corruptions as generator settings (``s23dr/synth/corrupt.py``): off leaves the row as it was, each kind
changes what it names, and the same settings give the same row."""
from __future__ import annotations

import functools
from dataclasses import replace

import cv2
import numpy as np
import pytest

from s23dr.colors import GESTALT, VERTEX_CLASSES
from s23dr.sample import Scene
from s23dr.synth import SynthConfig, make_scene
from s23dr.synth.config import Corruption
from s23dr.synth.corrupt import PRESETS, drop_dots, false_dots
from s23dr.synth.scene import iter_scenes, make_scenes

SIZE = (256, 192)
LIGHT = SynthConfig(house_density=(15.0, 30.0), density_scale_2026=1.0)
KINDS = [Corruption(), Corruption(dot_drop=0.5), Corruption(max_views=2), Corruption(cloud_thin=0.5),
         Corruption(outliers=0.2), Corruption(pose_rot_deg=1.0, pose_pos_m=0.2), Corruption(gestalt_shift_px=12.0)]


@functools.lru_cache(maxsize=None)
def _rows(variant: str) -> tuple[dict, ...]:
    return tuple(s.row for s in make_scenes(21, variant, SIZE, LIGHT, KINDS))


def _dot_blobs(img) -> int:
    g = np.asarray(img)
    m = np.zeros(g.shape[:2], np.uint8)
    for n in VERTEX_CLASSES:
        m |= (g == np.array(GESTALT[n], np.uint8)).all(-1)
    return cv2.connectedComponents(m, connectivity=8)[0] - 1


def _same(a: dict, b: dict, key: str) -> bool:
    va, vb = a[key], b[key]
    if isinstance(va, list):
        return len(va) == len(vb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(va, vb))
    return va == vb


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_clean_settings_give_the_plain_row_and_one_draw_serves_every_corruption(variant):
    plain = make_scene(21, variant, SIZE, LIGHT).row
    rows = _rows(variant)
    for key in plain:
        assert _same(plain, rows[0], key), key
    one = make_scene(21, variant, SIZE, replace(LIGHT, corrupt=KINDS[3])).row  # the same as drawn with the others
    for key in plain:
        assert _same(one, rows[3], key), key
    assert len(list(iter_scenes(21, variant, SIZE, LIGHT, []))) == 0


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_each_kind_changes_what_it_names(variant):
    clean, dots, views, thin, outl, pose, shift = _rows(variant)
    blob = "colmap_binary" if variant == "2025" else "colmap"
    n_clean = sum(_dot_blobs(g) for g in clean["gestalt"])
    n_drop = sum(_dot_blobs(g) for g in dots["gestalt"])
    assert 0 < n_drop < n_clean
    for key in ("depth", "ade", blob, "wf_vertices"):
        assert _same(clean, dots, key), key  # only the Gestalt changed
    assert len(views["gestalt"]) == 2 < len(clean["gestalt"]) and views["image_ids"] == clean["image_ids"][:2]
    pts = {k: len(Scene.from_row(r).points.xyz) for k, r in (("clean", clean), ("thin", thin), ("outl", outl))}
    assert 0.3 * pts["clean"] < pts["thin"] < 0.7 * pts["clean"] and pts["outl"] > pts["clean"]
    for r in (thin, outl, pose):
        for key in ("gestalt", "ade", "depth"):
            assert _same(clean, r, key), key  # the cloud or the COLMAP cameras only
        assert not _same(clean, r, blob)
    c0, c1 = Scene.from_row(clean).views[0].colmap, Scene.from_row(pose).views[0].colmap
    assert 0.05 < np.linalg.norm(c0.center - c1.center) < 0.35
    assert not _same(clean, shift, "gestalt") and _same(clean, shift, blob)
    assert clean["wf_vertices"] == shift["wf_vertices"] == pose["wf_vertices"]


def test_corruptions_are_deterministic_and_their_own_stream():
    a = make_scene(21, "2026", SIZE, replace(LIGHT, corrupt=Corruption(dot_drop=0.5))).row
    b = make_scene(21, "2026", SIZE, replace(LIGHT, corrupt=Corruption(dot_drop=0.5))).row
    assert _same(a, b, "gestalt")
    both = make_scene(21, "2026", SIZE, replace(LIGHT, corrupt=Corruption(dot_drop=0.5, cloud_thin=0.5))).row
    assert _same(a, both, "gestalt")  # adding another kind leaves the dot drop's draws as they were


def test_dot_drop_and_false_dots_on_one_image():
    g = np.zeros((60, 80, 3), np.uint8)
    g[:] = GESTALT["roof"]
    for x in (10, 30, 50, 70):
        cv2.circle(g, (x, 30), 3, GESTALT["apex"], -1)
    rng = np.random.default_rng(0)
    assert _dot_blobs(drop_dots(rng, g, 0.0)) == 4 and _dot_blobs(drop_dots(rng, g, 1.0)) == 0
    out = drop_dots(np.random.default_rng(1), g, 0.5)
    assert ((out == np.array(GESTALT["roof"], np.uint8)).all(-1) | (out == np.array(GESTALT["apex"], np.uint8)).all(-1)).all()
    assert _dot_blobs(false_dots(np.random.default_rng(2), g, 5.0)) > 4


def test_presets_rise_with_severity():
    for name, levels in PRESETS.items():
        assert len(levels) == 3 and all(not c.is_clean() for c in levels), name
        if name == "fewer views":
            assert [c.max_views for c in levels] == sorted((c.max_views for c in levels), reverse=True)
            continue
        size = [sum(abs(getattr(c, f)) for f in c.__dataclass_fields__ if f != "max_views") for c in levels]
        assert size == sorted(size) and size[0] < size[-1], name
