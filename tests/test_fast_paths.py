"""The speed paths give what the plain code gave: cv2 PNG decode, bulk COLMAP
access, cached Gestalt class images, channels-last nets, one batched forward for all turns."""
from __future__ import annotations

import gc
import io
from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from s23dr import sample
from s23dr.colors import GESTALT, VERTEX_CLASSES
from s23dr.pointnet import gestalt as gestalt_mod
from s23dr.training.config import CONFIGS
from s23dr.pointnet.models import EdgeNet, VertexNet
from s23dr.pointnet.pairs import PairConfig, edge_labels
from s23dr.pointnet.patches import Patches, SceneContext
from s23dr.pointnet.forward import ChannelsLast
from s23dr.pointnet.predict import PointNetPipeline, PipelineConfig, tta_rotation_matrices
from s23dr.sample import Scene

torch.set_num_threads(1)


def _png(arr: np.ndarray, mode: str | None = None, **kw) -> bytes:
    img = Image.fromarray(arr) if mode is None else Image.fromarray(arr).convert(mode)
    buf = io.BytesIO()
    img.save(buf, format="PNG", **kw)
    return buf.getvalue()


def _pil_array(data: bytes) -> np.ndarray:
    img = Image.open(io.BytesIO(data))
    return np.array(img.convert("RGB") if img.mode == "P" else img)


@pytest.mark.parametrize("kind", ["rgb", "grey", "grey16", "palette", "rgba", "grey_alpha", "rgb_trns"])
def test_png_bytes_decode_like_pil(kind):
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    data = {
        "rgb": lambda: _png(rgb),
        "grey": lambda: _png(rgb[..., 0]),
        "grey16": lambda: _png(rng.integers(0, 65536, (37, 53), dtype=np.uint16)),
        "palette": lambda: _png(rgb[..., :1].repeat(3, axis=2) // 64 * 64, "P"),
        "rgba": lambda: _png(np.dstack([rgb, rgb[..., :1]])),
        "grey_alpha": lambda: _png(rgb[..., 0], "LA"),
        "rgb_trns": lambda: _png(rgb, transparency=(1, 2, 3)),
    }[kind]()
    cv = sample.decode_image_bytes(data)
    expect = _pil_array(data)
    got = sample._to_array(data)
    assert got.dtype == expect.dtype and np.array_equal(got, expect)
    # cv2 takes the common 8/16-bit cases; the others go to PIL
    assert (cv is not None) == (kind in ("rgb", "grey", "grey16", "palette", "rgba"))


def _loop_colmap(blob: bytes) -> tuple[dict, sample.Points]:
    """The per-point reading of ``read_colmap_zip`` as the plain code did it (reference)."""
    import tempfile
    import zipfile
    from pathlib import Path

    import pycolmap

    with tempfile.TemporaryDirectory() as tmp:
        zipfile.ZipFile(io.BytesIO(blob)).extractall(tmp)
        rec = pycolmap.Reconstruction(str(sample._model_dir(Path(tmp))))
    images = {im.name: np.array([p.point3D_id for p in im.points2D if p.has_point3D()], dtype=np.int64)
              for im in rec.images.values()}
    items = list(rec.points3D.items())
    pts = sample.Points(np.array([p.xyz for _, p in items]).reshape(-1, 3), np.array([p.color for _, p in items],
                        dtype=np.uint8).reshape(-1, 3), np.array([k for k, _ in items], dtype=np.int64),
                        np.array([p.track.length() for _, p in items], dtype=np.int64))
    return images, pts


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_colmap_bulk_reading_equals_the_per_point_loop(synth_row, variant):
    row = synth_row(11, variant)
    blob = row["colmap_binary"] if variant == "2025" else row["colmap"]
    images, pts = sample.read_colmap_zip(blob)
    ref_images, ref = _loop_colmap(bytes(blob))
    assert len(pts) > 100
    for k in ("xyz", "rgb", "ids", "track_len"):
        assert np.array_equal(getattr(pts, k), getattr(ref, k)), k
    assert set(images) == set(ref_images)
    assert all(np.array_equal(images[n]["point_ids"], ref_images[n]) for n in images)


def _palette_image(rng: np.random.Generator, h: int = 60, w: int = 80) -> np.ndarray:
    colours = np.array(list(GESTALT.values()) + [(1, 2, 3), (255, 255, 254)], dtype=np.uint8)
    img = colours[rng.integers(0, len(colours), (h // 4, w // 4))].repeat(4, axis=0).repeat(4, axis=1)
    return np.ascontiguousarray(img)


def test_colour_masks_equal_inrange_and_the_cache_follows_the_image():
    rng = np.random.default_rng(0)
    img = _palette_image(rng)
    for rgb in [*GESTALT.values(), (1, 2, 3), (7, 7, 7)]:
        c = np.asarray(rgb, dtype=np.uint8)
        assert np.array_equal(gestalt_mod.colour_mask(img, rgb), cv2.inRange(img, c, c)), rgb
    assert gestalt_mod.gestalt_classes(img) is gestalt_mod.gestalt_classes(img)  # computed once
    other = img.copy()  # another array: its own class image
    other[:4, :4] = GESTALT["apex"]
    assert np.array_equal(gestalt_mod.colour_mask(other, GESTALT["apex"]) > 0, (other == GESTALT["apex"]).all(axis=2))
    n = len(gestalt_mod._IMAGE_CACHE)
    del img, other
    gc.collect()
    assert len(gestalt_mod._IMAGE_CACHE) == n - 2  # entries die with their images


def test_blob_stats_equal_colour_blobs():
    img = _palette_image(np.random.default_rng(1))
    for name in VERTEX_CLASSES:
        _lab, stats, cents = gestalt_mod.colour_blobs(img.copy(), GESTALT[name])
        s2, c2 = gestalt_mod.blob_stats(img, GESTALT[name])  # no colour_blobs call on img yet: computed
        s3, c3 = gestalt_mod.blob_stats(img, GESTALT[name])  # cached
        assert np.array_equal(stats, s2) and np.array_equal(cents, c2) and s3 is s2


def _strokes_image(rng: np.random.Generator, h: int = 301, w: int = 413) -> np.ndarray:
    """A Gestalt-like image: roof and wall areas crossed by lines and dots of the sparse classes (odd sizes)."""
    from s23dr.pointnet.gestalt import SPARSE_CLASSES

    img = np.zeros((h, w, 3), np.uint8)
    img[:] = GESTALT["roof"]
    img[h // 2:] = (200, 100, 50)
    for _ in range(80):
        name = SPARSE_CLASSES[rng.integers(len(SPARSE_CLASSES))]
        a, b = rng.integers(0, [w, h], 2), rng.integers(0, [w, h], 2)
        cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), tuple(int(v) for v in GESTALT[name]),
                 int(rng.integers(1, 6)))
    return img


def test_sparse_class_pixels_equal_the_full_image_passes():
    """``class_pixels`` / ``subsampled_pixels`` list what a pass over the class image finds; blobs and stroke labels
    from their crops equal those of the whole mask (even-cornered crops: cv2's numbering too)."""
    from s23dr.pointnet.gestalt import SPARSE_CLASSES, _COLOUR_INDEX, class_pixels, pixel_crop, subsampled_pixels

    for seed in range(3):
        img = _strokes_image(np.random.default_rng(seed))
        cls = gestalt_mod.gestalt_classes(img)
        for name in SPARSE_CLASSES:
            idx = _COLOUR_INDEX[tuple(GESTALT[name])]
            ys, xs = class_pixels(img, idx)
            assert np.array_equal(np.stack([ys, xs]), np.stack(np.nonzero(cls == idx))), name
            for f in (1, 2, 3):
                sy, sx = subsampled_pixels(img, idx, f)
                assert np.array_equal(np.stack([sy, sx]), np.stack(np.nonzero(cls[::f, ::f] == idx))), (name, f)
                if not len(sy):
                    continue
                full = (cls[::f, ::f] == idx).astype(np.uint8) * 255
                n_full, lab_full = cv2.connectedComponents(full, connectivity=8, ltype=cv2.CV_32S)
                crop, x0, y0 = pixel_crop(sy, sx, even=True)
                n_crop, lab_crop = cv2.connectedComponents(crop, connectivity=8, ltype=cv2.CV_32S)
                assert n_crop == n_full and np.array_equal(lab_crop[sy - y0, sx - x0], lab_full[sy, sx]), (name, f)
            mask = cv2.inRange(img, np.uint8(GESTALT[name]), np.uint8(GESTALT[name]))
            bx, by, bw, bh = cv2.boundingRect(mask)  # the blobs of the mask's bounding box, as before the sparse path
            _n, crop_ref, stats_ref, cents_ref = cv2.connectedComponentsWithStats(
                mask[by:by + bh, bx:bx + bw], connectivity=8, ltype=cv2.CV_32S)
            lab_ref = np.zeros(mask.shape, np.int32)
            lab_ref[by:by + bh, bx:bx + bw] = crop_ref
            lab, stats, cents = gestalt_mod.colour_blobs(img.copy(), GESTALT[name])
            assert np.array_equal(lab, lab_ref), name
            assert np.array_equal(stats[1:, :2] - [bx, by], stats_ref[1:, :2]) and \
                np.array_equal(stats[1:, 2:], stats_ref[1:, 2:]) and np.allclose(cents[1:] - [bx, by], cents_ref[1:])
        assert class_pixels(img, _COLOUR_INDEX[tuple(GESTALT["roof"])]) is None  # not a sparse class


def test_edge_labels_equal_the_per_class_masks(synth_row):
    scene = Scene.from_row(synth_row(5, "2025"))
    cfg = PairConfig()
    labels = edge_labels(SceneContext(scene), cfg)
    for view, lab in zip(scene.views, labels):
        ref = np.zeros(view.gestalt.shape[:2], dtype=np.uint8)
        for c, name in enumerate(cfg.edge_classes):
            col = np.asarray(GESTALT[name], dtype=np.uint8)
            np.maximum(ref, cv2.inRange(view.gestalt, col, col) & np.uint8(c + 1), out=ref)
        r = int(round(cfg.tolerance_px * view.gestalt.shape[1] / 1024.0))
        ref = cv2.dilate(ref, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
        assert np.array_equal(lab, ref)
    assert any(lab.any() for lab in labels)


def _random_eval(net: torch.nn.Module) -> torch.nn.Module:
    """Random weights and BatchNorm statistics, eval mode (a trained net's situation)."""
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.normal_(0, 0.5, generator=gen)
                m.running_var.uniform_(0.5, 2.0, generator=gen)
                m.weight.normal_(1, 0.2, generator=gen)
                m.bias.normal_(0, 0.2, generator=gen)
    return net.eval()


@pytest.mark.parametrize("kind", ["vertex", "edge"])
def test_channels_last_forward_equals_the_net(kind):
    torch.manual_seed(0)
    conf = CONFIGS["cpu"].vertex if kind == "vertex" else CONFIGS["cpu"].edge
    net = _random_eval(VertexNet(conf) if kind == "vertex" else EdgeNet(conf))
    fast = ChannelsLast(net)
    x = torch.randn(9, 40, conf.in_channels)
    mask = torch.arange(40)[None, :] < torch.tensor([40, 1, 3, 40, 20, 39, 7, 40, 0])[:, None]
    with torch.inference_mode():
        mine, ref = fast(x, mask), net(x.transpose(1, 2).contiguous(), mask)
    assert fast.checked is True
    for a, b in zip(mine, ref):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-5)


def test_channels_last_falls_back_to_the_net_in_training_mode():
    net = VertexNet(CONFIGS["tiny"].vertex).train()
    fast = ChannelsLast(net)
    x = torch.randn(4, 16, net.conf.in_channels)
    torch.manual_seed(1)
    mine = fast(x, None)
    torch.manual_seed(1)
    ref = net(x.transpose(1, 2).contiguous(), None)
    assert fast.checked is False and all(torch.equal(a, b) for a, b in zip(mine, ref))


@pytest.mark.parametrize("fast_forward", [True, False])
def test_batched_turns_equal_one_forward_per_turn(fast_forward):
    net = _random_eval(VertexNet(CONFIGS["cpu"].vertex))
    pipe = PointNetPipeline(PipelineConfig(tta_rotations=4, batch_size=7, fast_forward=fast_forward))
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(10, 32, net.conf.in_channels)).astype(np.float32)
    patches = Patches(pts, rng.integers(1, 33, 10))
    off, logit = pipe.vertex_outputs(net, patches)
    offsets, logits = [], []  # the plain loop: one forward per turn, the net's own layout
    mask = torch.from_numpy(np.arange(32)[None, :] < patches.n_valid[:, None])
    for rot in tta_rotation_matrices(4):
        p = pts.copy()
        p[..., :3] = p[..., :3] @ rot.T
        with torch.no_grad():
            o = net(torch.from_numpy(p.transpose(0, 2, 1).copy()), mask)
        offsets.append(o.offset.numpy() @ rot)
        logits.append(o.logit.numpy())
    assert np.allclose(off, np.mean(offsets, axis=0), atol=1e-5)
    assert np.allclose(logit, np.mean(logits, axis=0), atol=1e-5)
    assert not np.allclose(off, offsets[0], atol=1e-3)  # the turns do differ


def test_tta_rotation_matrices():
    rots = tta_rotation_matrices(4)
    assert np.allclose(rots[1] @ [1, 0, 0], [0, 1, 0], atol=1e-7)
    assert np.allclose(rots @ rots.transpose(0, 2, 1), np.eye(3), atol=1e-6)


def test_fast_pipeline_gives_the_wireframe_of_the_plain_one(synth_row):
    from s23dr.methods import get_method

    scene = Scene.from_row(synth_row(4, "2026"))
    fast = get_method("pointnet-tuned")
    plain = PointNetPipeline(replace(fast.cfg, fast_forward=False, threads=None, batch_size=256), name="plain")
    a, b = fast.predict(scene), plain.predict(scene)
    assert len(a.edges) > 0
    assert np.array_equal(a.edges, b.edges) and np.allclose(a.vertices, b.vertices, atol=1e-5)


def test_edge_patches_hold_exactly_the_points_in_each_cylinder(synth_row):
    from s23dr.pointnet.patches import EdgePatchConfig, edge_patches

    scene = Scene.from_row(synth_row(6, "2025"))
    ctx = SceneContext(scene)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(ctx.xyz), (40, 2))
    a, b = ctx.xyz[idx[:, 0]], ctx.xyz[idx[:, 1]] + rng.normal(0, 0.3, (40, 3))
    cfg = EdgePatchConfig(frame="up", n_points=4096)
    patches = edge_patches(ctx, a, b, cfg, np.random.default_rng(1))
    a_f, b_f = ctx.to_frame(a), ctx.to_frame(b)
    for p in range(len(a)):
        d = b_f[p] - a_f[p]
        length = np.linalg.norm(d)
        u, mid = d / length, 0.5 * (a_f[p] + b_f[p])
        rel = ctx.xyz_f - mid
        s = rel @ u
        inside = (np.abs(s) <= length / 2 + cfg.extend) & (np.linalg.norm(rel - s[:, None] * u, axis=1) <= cfg.radius)
        assert patches.n_valid[p] == inside.sum() < cfg.n_points
        got = patches.points[p, : patches.n_valid[p], :3].astype(np.float64)
        assert np.allclose(np.sort(got, axis=0), np.sort(rel[inside], axis=0), atol=1e-5)
    assert patches.n_valid.max() > 10


@pytest.mark.parametrize("n", [0, 1, 2, 7, 5000])
def test_unique_sorted_equals_np_unique(n):
    from s23dr.arrays import unique_sorted

    rng = np.random.default_rng(n)
    a = rng.integers(-50, 50 + n, n).astype(np.int64)
    got = unique_sorted(a)
    assert np.array_equal(got, np.unique(a)) and got.dtype == a.dtype
    m = rng.integers(0, 9, (n, 2))
    assert np.array_equal(unique_sorted(m), np.unique(m))  # flattened, as np.unique


def _component_masks(rng: np.random.Generator, n: int):
    """Random masks: scattered dots, strokes, noise and blocky regions, of odd and even sizes."""
    for t in range(n):
        h, w = int(rng.integers(1, 300)), int(rng.integers(1, 400))
        m = np.zeros((h, w), np.uint8)
        kind = t % 4
        if kind == 0:
            m[rng.uniform(size=(h, w)) < rng.uniform(0.001, 0.6)] = 255
        elif kind == 1:
            for _ in range(int(rng.integers(1, 60))):
                cv2.circle(m, (int(rng.integers(0, w)), int(rng.integers(0, h))), int(rng.integers(0, 8)), 255, -1)
        elif kind == 2:
            for _ in range(int(rng.integers(1, 20))):
                a, b = rng.integers(0, [w, h], 2), rng.integers(0, [w, h], 2)
                cv2.line(m, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 255, int(rng.integers(1, 4)))
        else:
            small = (rng.uniform(size=(max(h // 5, 1), max(w // 5, 1))) < 0.3).astype(np.uint8) * 255
            m = cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)
        yield m


@pytest.mark.parametrize("threads", [1, 2])
def test_pixel_components_number_the_components_as_cv2(threads):
    """The labels from the pixels alone are cv2's on the mask (its block-by-block numbering), crops included."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    try:
        rng = np.random.default_rng(threads)
        checked = 0
        for m in _component_masks(rng, 300):
            ys, xs = np.nonzero(m)
            n, lab = cv2.connectedComponents(m, connectivity=8, ltype=cv2.CV_32S)
            got = gestalt_mod.pixel_components(ys, xs, 0, 0, max_rounds=10_000)
            assert got is not None and got[0] == n and np.array_equal(got[1], lab[ys, xs])
            if len(ys):  # a crop at the pixels' box: labels relative to its corner
                crop, x0, y0 = gestalt_mod.pixel_crop(ys, xs)
                n_c, lab_c = cv2.connectedComponents(crop, connectivity=8, ltype=cv2.CV_32S)
                got = gestalt_mod.pixel_components(ys, xs, x0, y0, max_rounds=10_000)
                assert got[0] == n_c and np.array_equal(got[1], lab_c[ys - y0, xs - x0])
            checked += 1
        assert checked == 300
    finally:
        cv2.setNumThreads(before)


def test_colour_blobs_of_dots_are_cv2s_to_the_bit(monkeypatch):
    """Dots of the vertex classes: the label image, stats (the background row too) and centroids of cv2 on the
    class's bounding box, exactly; a box with no background pixel goes to cv2 itself."""
    calls = []
    labelled = gestalt_mod.pixel_components
    monkeypatch.setattr(gestalt_mod, "pixel_components", lambda *a, **k: calls.append(1) or labelled(*a, **k))
    rng = np.random.default_rng(4)
    cols = [tuple(GESTALT[n]) for n in VERTEX_CLASSES]
    for t in range(60):
        h, w = int(rng.integers(8, 400)), int(rng.integers(8, 500))
        img = np.zeros((h, w, 3), np.uint8)
        for _ in range(int(rng.integers(0, 60))):
            cv2.circle(img, (int(rng.integers(0, w)), int(rng.integers(0, h))), int(rng.integers(0, 9)),
                       cols[int(rng.integers(len(cols)))], -1)
        if t == 0:
            img[:] = cols[0]
        for rgb in cols:
            mask = cv2.inRange(img, np.uint8(rgb), np.uint8(rgb))
            lab_ref = np.zeros(mask.shape, np.int32)
            bx, by, bw, bh = cv2.boundingRect(mask)
            lab, stats, cents = gestalt_mod.colour_blobs(img.copy(), rgb)
            if not bw:
                assert not lab.any() and len(stats) == 1
                continue
            _n, crop, st, ce = cv2.connectedComponentsWithStats(mask[by:by + bh, bx:bx + bw], connectivity=8,
                                                                ltype=cv2.CV_32S)
            lab_ref[by:by + bh, bx:bx + bw] = crop
            st = st.copy()
            st[:, 0] += bx
            st[:, 1] += by
            assert np.array_equal(lab, lab_ref) and stats.dtype == st.dtype and np.array_equal(stats, st)
            assert np.array_equal(cents, ce + [bx, by], equal_nan=True)
    assert len(calls) > 50  # most of the dot classes went the pixels' way


def test_blob_depths_equal_np_percentile_per_box():
    rng = np.random.default_rng(5)
    for t in range(400):
        h, w = int(rng.integers(3, 90)), int(rng.integers(3, 90))
        dtype = np.float32 if t % 4 else np.float64
        depth = (rng.uniform(0.5, 40, (h, w)) * (rng.uniform(size=(h, w)) > rng.uniform())).astype(dtype)
        if t % 5 == 0:
            depth = np.round(depth, 1).astype(dtype)  # ties
        k = int(rng.integers(0, 10))
        stats = np.column_stack([rng.integers(0, w, k), rng.integers(0, h, k), rng.integers(1, 30, (k, 2)),
                                 rng.integers(1, 99, k)]).astype(np.int32).reshape(-1, 5)
        grow, q = int(rng.integers(0, 5)), float(rng.choice([25.0, 10.0, 50.0, 33.3, 0.0, 100.0]))
        want = np.zeros(k)
        for i, (x0, y0, bw, bh, _a) in enumerate(stats):
            win = depth[max(y0 - grow, 0): min(y0 + bh + grow, h), max(x0 - grow, 0): min(x0 + bw + grow, w)]
            if (win > 0).any():
                want[i] = np.percentile(win[win > 0], q)
        assert np.array_equal(gestalt_mod.blob_depths(depth, stats, grow, q), want)


def test_stroke_support_equals_the_test_of_every_pair():
    from s23dr.pointnet.stage1.lines3d import _stroke_support

    rng = np.random.default_rng(6)
    for t in range(100):
        s, n = int(rng.integers(1, 50)), int(rng.integers(0, 3000))
        uv, p0 = rng.uniform(0, 768, (n, 2)), rng.uniform(0, 768, (s, 2))
        p1 = p0 + rng.normal(0, 80, (s, 2))
        if t % 3 == 0:
            p1[:, 0] = p0[:, 0]  # vertical strokes
        d = p1 - p0
        length = np.linalg.norm(d, axis=1)
        u = d / np.maximum(length, 1e-9)[:, None]
        nrm = np.column_stack([-u[:, 1], u[:, 0]])
        rel = uv[None] - p0[:, None]
        along, across = np.einsum("snk,sk->sn", rel, u), np.einsum("snk,sk->sn", rel, nrm)
        si, pi = np.nonzero((np.abs(across) <= 4.5) & (along >= -4.5) & (along <= length[:, None] + 4.5))
        a, b, c = _stroke_support(uv, p0, p1, u, nrm, length, 4.5)
        assert np.array_equal(a, si) and np.array_equal(b, pi) and np.array_equal(c, along[si, pi])


def test_line_members_equal_the_ball_query():
    from scipy.spatial import cKDTree

    from s23dr.pointnet.stage1.lines3d import _members

    rng = np.random.default_rng(7)
    for t in range(30):
        xyz = rng.normal(0, 3, (int(rng.integers(1, 20000)), 3))
        centres = rng.normal(0, 3, (int(rng.integers(1, 16)) if t % 5 else 40, 3))
        want = cKDTree(xyz).query_ball_point(centres, 0.5)
        assert all(np.array_equal(np.asarray(a, np.int64), b) for a, b in zip(want, _members(xyz, centres, 0.5)))
