"""VertexNet / EdgeNet: the paper's widths, output contracts, padding invariance, losses, weights I/O."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from torch import nn

from s23dr.pointnet.config import EdgeNetConfig, VertexNetConfig, from_dict, to_dict
from s23dr.training.config import CONFIGS, Preset
from s23dr.training.losses import edge_loss, vertex_loss
from s23dr.pointnet.models import EdgeNet, VertexNet, VertexOutput, pad_points
from s23dr.training.data import PatchDataset, synthetic_patches
from s23dr.pointnet.weights import load_header, load_model, save_model

torch.set_num_threads(1)  # tiny nets: one thread beats two on a shared machine
TINY = CONFIGS["tiny"]


def linear_params(a: int, b: int) -> int:
    """Weight + bias of a Linear / kernel-1 Conv1d."""
    return a * b + b


def chain(widths: list[int]) -> list[tuple[int, int]]:
    return list(zip(widths[:-1], widths[1:]))


def expected_vertex_params() -> int:
    """Algorithm 1 counted by hand: conv+BN, SE attention, Linear+GroupNorm, three 5-layer heads."""
    convs = chain([11, 64, 128, 256, 512, 1024, 1024, 2048])
    n = sum(linear_params(a, b) + 2 * b for a, b in convs)  # BN: weight + bias
    n += linear_params(2048, 128) + linear_params(128, 2048)
    n += sum(linear_params(a, b) + 2 * b for a, b in chain([2048, 1024, 512, 512]))  # GroupNorm affine
    for out in (3, 1, 1):
        n += sum(linear_params(a, b) for a, b in chain([512, 512, 256, 128, 64, out]))
    return n


def expected_edge_params() -> int:
    """Algorithm 2 counted by hand: conv+BN, then a 6-layer MLP."""
    n = sum(linear_params(a, b) + 2 * b for a, b in chain([6, 64, 128, 256, 512, 1024, 2048]))
    return n + sum(linear_params(a, b) for a, b in chain([2048, 1024, 512, 256, 128, 64, 1]))


def widths(module: nn.Module, cls: type) -> list[tuple[int, int]]:
    """(in, out) of every ``cls`` layer in registration order."""
    out = []
    for m in module.modules():
        if isinstance(m, cls):
            w = m.weight
            out.append((w.shape[1], w.shape[0]))
    return out


def test_paper_vertexnet_layers_and_parameter_count():
    net = VertexNet()
    assert widths(net.convs, nn.Conv1d) == chain([11, 64, 128, 256, 512, 1024, 1024, 2048])
    assert all(m.kernel_size == (1,) for m in net.convs.modules() if isinstance(m, nn.Conv1d))
    assert [type(m) for m in net.convs[0]][1:] == [nn.BatchNorm1d, nn.LeakyReLU]
    assert widths(net.attention, nn.Conv1d) == [(2048, 128), (128, 2048)]
    assert widths(net.shared, nn.Linear) == chain([2048, 1024, 512, 512])
    assert all(isinstance(s[1], nn.GroupNorm) for s in net.shared)
    assert widths(net.position_head, nn.Linear) == chain([512, 512, 256, 128, 64, 3])
    assert widths(net.score_head, nn.Linear) == chain([512, 512, 256, 128, 64, 1])
    assert isinstance(net.score_head[-1], nn.Softplus)
    assert widths(net.class_head, nn.Linear) == chain([512, 512, 256, 128, 64, 1])
    assert net.conf.residual_conv == 5 and net.conf.residual_shared == 2 and net.conf.max_weight == 0.7
    assert sum(p.numel() for p in net.parameters()) == expected_vertex_params() == 8_579_845


def test_paper_edgenet_layers_and_parameter_count():
    net = EdgeNet()
    assert widths(net.convs, nn.Conv1d) == chain([6, 64, 128, 256, 512, 1024, 2048])
    assert all(isinstance(m, nn.ReLU) for m in (c[2] for c in net.convs))
    assert widths(net.mlp, nn.Linear) == chain([2048, 1024, 512, 256, 128, 64, 1])
    drops = [m.p for m in net.mlp if isinstance(m, nn.Dropout)]
    assert len(drops) == 5 and all(0.3 <= p <= 0.5 for p in drops)
    assert isinstance(net.mlp[-1], nn.Linear)  # no activation / dropout after the last layer
    assert sum(p.numel() for p in net.parameters()) == expected_edge_params() == 5_601_473


def test_output_shapes_and_ranges_paper_widths():
    torch.manual_seed(0)
    v, e = VertexNet().eval(), EdgeNet().eval()
    with torch.no_grad():
        out = v(torch.randn(3, 11, 24) * 5)
        edge = e(torch.randn(3, 6, 24))
    assert isinstance(out, VertexOutput)
    assert out.offset.shape == (3, 3) and out.score.shape == (3,) and out.logit.shape == (3,)
    assert edge.logit.shape == (3,)
    assert (out.score >= 0).all() and all(torch.isfinite(t).all() for t in (*out, edge.logit))


def test_named_configs():
    assert CONFIGS["paper"].vertex == VertexNetConfig() and CONFIGS["paper"].edge == EdgeNetConfig()
    assert CONFIGS["paper"].train.batch_size == 128 and not CONFIGS["paper"].train.augment.any
    cpu = CONFIGS["cpu"]
    assert sum(p.numel() for p in VertexNet(cpu.vertex).parameters()) < 8_579_845 / 20
    for preset in CONFIGS.values():
        assert from_dict(Preset, json.loads(json.dumps(to_dict(preset)))) == preset
    with pytest.raises(dataclasses.FrozenInstanceError):
        cpu.vertex.n_points = 7  # type: ignore[misc]
    with pytest.raises(ValueError):
        VertexNetConfig(conv_widths=(64, 128, 256, 512, 1024, 512, 2048))  # residual needs equal widths


def test_pad_points():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(10, 4)).astype(np.float32)
    out = pad_points(pts, 32, rng)
    assert out.shape == (32, 4) and out.dtype == np.float32
    np.testing.assert_array_equal(out[:10], pts)  # real points first: mask = arange(n) < M
    counts = [np.all(out == p, axis=1).sum() for p in pts]
    assert sum(counts) == 32 and max(counts) - min(counts) <= 1  # repeats spread evenly
    sub = pad_points(pts, 6, rng)
    assert len(np.unique(sub, axis=0)) == 6 and all(np.any(np.all(pts == s, axis=1)) for s in sub)
    assert not pad_points(pts[:0], 5, rng).any()


@pytest.mark.parametrize("kind", ["vertex", "edge"])
def test_padding_and_permutation_invariance(kind):
    torch.manual_seed(0)
    conf = TINY.vertex if kind == "vertex" else TINY.edge
    net = (VertexNet(conf) if kind == "vertex" else EdgeNet(conf)).eval()
    rng = np.random.default_rng(1)
    m, n = 37, 64
    pts = rng.normal(size=(m, conf.in_channels)).astype(np.float32)
    padded = pad_points(pts, n, rng)
    mask = torch.arange(n)[None] < m
    x, xp = torch.from_numpy(pts).T[None], torch.from_numpy(padded).T[None]
    with torch.no_grad():
        ref = net(x)
        perm = torch.randperm(n)
        for got in (net(xp, mask), net(xp[..., perm], mask[:, perm])):
            for a, b in zip(ref, got):
                torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
        # a patch tiled a whole number of times needs no mask: max and mean are both unchanged
        tiled = net(x[..., :16].repeat(1, 1, 4))
        for a, b in zip(net(x[..., :16]), tiled):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
        perm = torch.randperm(m)  # permutation invariance
        for a, b in zip(ref, net(x[..., perm])):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    if kind == "edge":  # max pooling alone: padding by repetition needs no mask at all
        with torch.no_grad():
            torch.testing.assert_close(net(xp).logit, ref.logit, atol=1e-5, rtol=1e-5)


def test_vertex_loss_terms():
    torch.manual_seed(0)
    offset = torch.randn(4, 3, requires_grad=True)
    score = torch.rand(4, requires_grad=True)
    logit = torch.randn(4, requires_grad=True)
    is_vertex = torch.tensor([1.0, 0.0, 1.0, 0.0])
    gt = torch.randn(4, 3)
    out = VertexOutput(offset, score, logit)
    parts = vertex_loss(out, is_vertex, gt, w_class=0.0, w_offset=0.0, w_score=1.0)
    err = (offset.detach() - gt).norm(dim=-1)[[0, 2]]
    expected = nn.functional.smooth_l1_loss(score[[0, 2]], err)
    torch.testing.assert_close(parts["score"], expected.detach())
    parts["loss"].backward()
    assert offset.grad is None or not offset.grad.any()  # the score target is detached
    assert score.grad[[1, 3]].abs().sum() == 0  # negatives carry no score / offset loss
    none = vertex_loss(VertexOutput(offset, score, logit), torch.zeros(4), gt)
    assert torch.isfinite(none["loss"]) and none["offset"] == 0
    none["loss"].backward()  # graph stays connected without positives
    e = edge_loss(type("E", (), {"logit": logit})(), is_vertex)
    torch.testing.assert_close(e["loss"], nn.functional.binary_cross_entropy_with_logits(logit, is_vertex))


@pytest.mark.parametrize("kind", ["vertex", "edge"])
def test_loss_decreases_on_toy_problem(kind):
    torch.manual_seed(0)
    conf = TINY.vertex if kind == "vertex" else TINY.edge
    ds = PatchDataset(synthetic_patches(kind, 512, conf.n_points, seed=3), kind)
    net = VertexNet(conf) if kind == "vertex" else EdgeNet(conf)
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        b = ds[torch.randint(0, len(ds), (32,))]
        out = net(b["points"].transpose(1, 2), b["mask"])
        loss = vertex_loss(out, b["is_vertex"], b["offset"])["loss"] if kind == "vertex" else edge_loss(out, b["label"])["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < 0.6 * np.mean(losses[:5])


def test_save_load_round_trip(tmp_path):
    torch.manual_seed(0)
    net = VertexNet(TINY.vertex)
    net.train()
    for _ in range(3):  # move BN running stats away from their init
        net(torch.randn(8, 11, 20))
    net.eval()
    stem = save_model(net, tmp_path / "vertex_tiny", meta={"epoch": 3, "val_loss": float("nan")})
    assert stem.with_suffix(".safetensors").exists() and stem.with_suffix(".json").exists()
    header = load_header(tmp_path / "vertex_tiny.json")
    assert header["kind"] == "vertex" and header["config"]["conv_widths"] == list(TINY.vertex.conv_widths)
    assert header["meta"] == {"epoch": 3, "val_loss": None}  # strict JSON
    x = torch.randn(5, 11, 30)
    for ref in (tmp_path / "vertex_tiny", tmp_path / "vertex_tiny.safetensors", str(stem)):
        loaded = load_model(ref)
        assert not loaded.training and loaded.conf == TINY.vertex
        with torch.no_grad():
            for a, b in zip(net(x), loaded(x)):
                torch.testing.assert_close(a, b, atol=0, rtol=0)
    edge = EdgeNet(TINY.edge).eval()
    loaded = load_model(save_model(edge, tmp_path / "e"))
    assert isinstance(loaded, EdgeNet)
    torch.testing.assert_close(edge(x[:, :6]).logit, loaded(x[:, :6]).logit, atol=0, rtol=0)
