"""The learned vote Stage 1 (research, ``s23dr/research/vote/``): clustering, inputs, training, the
weights' round trip, the frame of the candidates and the routes."""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch

from rowfactory import tiny_row
from s23dr.colors import ADE, GESTALT
from s23dr.geometry import Camera, look_at
from s23dr.pointnet.stage1.candidates import concat_candidates
from s23dr.pointnet.stage1 import ROUTES, run_stage1
from s23dr.research.vote import source
from s23dr.research.vote.config import VoteConfig, VoteNetConfig, VoteTrainConfig
from s23dr.research.vote.cluster import cluster_votes
from s23dr.research.vote.features import K_FAR, K_NEAR, N_CHANNELS, net_inputs, neighbours, point_features, voxel_pick
from s23dr.research.vote.infer import load_vote_net, predict_points, save_vote_net, vote_candidates
from s23dr.research.vote.model import VoteNet
from s23dr.research.vote.train import cache_scene, scene_loss, scene_targets
from s23dr.pointnet.patches import SceneContext
from s23dr.sample import Points, Scene, View


@functools.lru_cache(maxsize=None)
def tiny_scene(variant: str = "2025") -> Scene:
    return Scene.from_row(tiny_row(variant, n_views=4, size=(160, 120), n_points=1500))


def test_cluster_votes_finds_two_weighted_blobs_and_ignores_noise():
    rng = np.random.default_rng(0)
    a, b = np.array([0.0, 0.0, 0.0]), np.array([5.0, 1.0, 2.0])
    votes = np.concatenate([a + rng.normal(0, 0.05, (60, 3)), b + rng.normal(0, 0.05, (30, 3)),
                            rng.uniform(-10, 10, (20, 3))])
    w = np.concatenate([np.ones(90), np.full(20, 0.5)])
    centres, score = cluster_votes(votes, w, 0.5)
    assert np.all(np.diff(score) <= 0)
    np.testing.assert_allclose(centres[0], a, atol=0.05)
    np.testing.assert_allclose(centres[1], b, atol=0.05)
    assert score[0] == pytest.approx(60, abs=1) and score[1] == pytest.approx(30, abs=1)
    assert (score[2:] < 2).all()  # the noise: lone votes
    assert len(cluster_votes(np.zeros((0, 3)), np.zeros(0), 0.5)[0]) == 0


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_inputs_have_the_documented_shapes_and_are_finite(variant):
    ctx = SceneContext(tiny_scene(variant))
    f = point_features(ctx)
    assert f.shape == (len(ctx.xyz), N_CHANNELS) == (len(ctx.xyz), VoteNetConfig().in_channels)
    assert f.dtype == np.float32 and np.isfinite(f).all()
    keep, feats, nb = net_inputs(ctx, 0.2)
    assert len(keep) <= len(ctx.xyz) and np.all(np.diff(keep) > 0)
    np.testing.assert_array_equal(feats, f[keep])
    assert nb.shape == (len(keep), K_NEAR + K_FAR) and nb.min() >= 0 and nb.max() < len(keep)
    np.testing.assert_array_equal(nb[:, 0], np.arange(len(keep)))  # each point is its own nearest
    # one point per occupied voxel
    cells = np.floor(ctx.xyz_f[keep] / 0.2).astype(np.int64)
    assert len(np.unique(cells, axis=0)) == len(keep) == len(np.unique(np.floor(ctx.xyz_f / 0.2), axis=0))
    assert neighbours(np.zeros((3, 3))).shape == (3, K_NEAR + K_FAR)  # fewer points than neighbours


def test_a_few_steps_on_a_tiny_scene_lower_the_loss():
    s = cache_scene(tiny_row("2026", n_views=4, size=(160, 120), n_points=1500), 0.2)
    dist, off = scene_targets(s)
    assert np.isfinite(dist).all() and (dist <= 1.0).any()
    torch.manual_seed(0)
    model = VoteNet(VoteNetConfig(width=16))
    tc = VoteTrainConfig()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        loss, m = scene_loss(model, s["feats"], s["xyz"], s["nb"], dist, off, tc)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(m["loss"])
    assert losses[-1] < 0.9 * losses[0] and losses[-1] < min(losses[:5]), losses


def test_save_load_round_trip(tmp_path):
    torch.manual_seed(1)
    model = VoteNet(VoteNetConfig(width=8, rounds=("near", "far")))
    stem = save_vote_net(model, tmp_path / "v" / "net", {"note": "test"})
    back = load_vote_net(stem.with_suffix(".safetensors"))
    assert back.conf == model.conf
    ctx = SceneContext(tiny_scene())
    keep, feats, nb = net_inputs(ctx, model.conf.voxel)
    a = predict_points(model.eval(), feats, ctx.xyz_f[keep], nb)
    b = predict_points(back, feats, ctx.xyz_f[keep], nb)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(FileNotFoundError):
        load_vote_net(tmp_path / "nothing")


def _up_voter(path, up_m: float):
    """A net voting ``up_m`` metres straight up (patch-frame +z) from every point, objectness ~1."""
    model = VoteNet(VoteNetConfig(width=8))
    last = model.head[-1]
    with torch.no_grad():
        last.weight.zero_()
        m = model.conf.max_offset
        last.bias.copy_(torch.tensor([10.0, 0.0, 0.0, m * math.atanh(up_m / m)]))
    return save_vote_net(model, path)


def _blob_scene(variant: str, centre: np.ndarray, up: np.ndarray) -> Scene:
    """Forty points within 1 cm of ``centre``, two views of them (blank segmentations)."""
    rng = np.random.default_rng(2)
    xyz = centre + rng.uniform(-0.01, 0.01, (40, 3))
    w, h = 64, 48
    views = []
    for eye in (centre + [6.0, 2.0, -8.0], centre + [-7.0, 3.0, -5.0]):
        R, t = look_at(eye, centre, up)
        cam = Camera(np.array([[60.0, 0, w / 2], [0, 60.0, h / 2], [0, 0, 1]]), R, t, w, h)
        g = np.zeros((h, w, 3), np.uint8)
        g[:] = GESTALT["unclassified"]
        a = np.zeros((h, w, 3), np.uint8)
        a[:] = ADE["sky"] if "sky" in ADE else 0
        views.append(View(f"v{len(views)}", g, a, np.zeros((h, w), np.float32), cam, None, np.arange(len(xyz))))
    pts = Points(xyz, np.full((len(xyz), 3), 128, np.uint8), np.arange(len(xyz)), np.full(len(xyz), 2))
    return Scene("blob", views, pts, up, variant)


@pytest.mark.parametrize("variant,up", [("2025", (0.0, -1.0, 0.0)), ("2026", (0.0, 1.0, 0.0)),
                                        ("2026", (0.3, 0.2, 0.93))])
def test_vote_candidates_come_back_in_the_world_frame(tmp_path, variant, up):
    up = np.asarray(up) / np.linalg.norm(up)
    centre = np.array([3.0, -2.0, 10.0])
    stem = _up_voter(tmp_path / "up", 2.0)
    scene = _blob_scene(variant, centre, up)
    cfg = VoteConfig(weights=str(stem), min_score=0.5)
    centres, members, score = vote_candidates(scene, np.zeros((0, 3)), cfg)
    assert len(centres) == 1 and score[0] > 0.9
    np.testing.assert_allclose(centres[0], centre + 2.0 * up, atol=0.03)  # 2 m above the blob, world frame
    assert len(members[0]) == 0  # no point within member_radius of the vote
    # an existing candidate there clears it; one far away does not
    assert len(vote_candidates(scene, centres, cfg)[0]) == 0
    assert len(vote_candidates(scene, centre[None] - 5.0 * up, cfg)[0]) == 1


def test_the_vote_source_adds_its_candidates_away_from_the_others(tmp_path):
    scene = tiny_scene()
    stem = _up_voter(tmp_path / "up", 2.5)
    route = ROUTES["fused-3d"]
    s, base = run_stage1(scene, route)
    new = source.candidates(s, base, route.n_classes, VoteConfig(weights=str(stem), min_score=0.5, max_new=7))
    cands = concat_candidates(base, new)
    assert 0 < len(cands) - len(base) <= 7
    np.testing.assert_array_equal(cands.centers[: len(base)], base.centers)
    assert cands.class_votes.shape == (len(cands), route.n_classes)
    assert (cands.class_votes[len(base):] == 0).all() and not cands.from_depth[len(base):].any()
    d = np.linalg.norm(cands.centers[len(base):, None] - base.centers[None], axis=2).min(axis=1)
    assert (d > VoteConfig().clearance).all()  # clearance


def test_the_vote_routes_run_on_the_shipped_net_and_only_add_candidates():
    assert all(("vote" in r.extra) == n.endswith("-vote") for n, r in ROUTES.items())
    assert load_vote_net(VoteConfig().weights).conf.in_channels == N_CHANNELS  # weights/research/vote
    scene = tiny_scene("2026")
    for base in ("fused", "fused-3d"):
        _, plain = run_stage1(scene, ROUTES[base])
        _, voted = run_stage1(scene, ROUTES[f"{base}-vote"])
        assert len(voted) - len(plain) <= VoteConfig().max_new
        np.testing.assert_array_equal(voted.centers[: len(plain)], plain.centers)


def test_voxel_pick_keeps_every_point_at_size_zero():
    xyz = np.random.default_rng(3).normal(size=(50, 3))
    np.testing.assert_array_equal(voxel_pick(xyz, 0.0), np.arange(50))
    assert len(voxel_pick(np.zeros((0, 3)), 0.2)) == 0
