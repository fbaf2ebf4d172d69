"""Patch dataset, augmentation, training loop, checkpoints / resume and a 2-process DDP run."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from s23dr.training.config import AugmentConfig
from s23dr.training.data import (PatchDataset, augment_batch, load_shards, sample_points, split_tail,
                                 synthetic_patches, write_shards)
from s23dr.training.train import train
from s23dr.pointnet.weights import load_header, load_model

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def vertex_shards(tmp_path_factory):
    """Three shards of 96 toy vertex patches of 64 points (tiny config size)."""
    folder = tmp_path_factory.mktemp("vertex_patches")
    write_shards(synthetic_patches("vertex", 288, 64, seed=0), folder, shard_size=96)
    return folder


def test_shards_load_and_index(vertex_shards, tmp_path):
    data = load_shards(vertex_shards, "vertex")
    assert data["points"].shape == (288, 64, 11) and data["offset"].shape == (288, 3)
    assert data["n_valid"].dtype == torch.int64
    ds = PatchDataset(data, "vertex", n_points=32)
    item = ds[5]
    assert item["points"].shape == (32, 11) and item["mask"].shape == (32,) and item["offset"].shape == (3,)
    batch = ds[[1, 2, 3]]
    assert batch["points"].shape == (3, 32, 11) and batch["is_vertex"].shape == (3,)
    train_ds, val_ds = split_tail(ds, 0.25)
    assert len(train_ds) == 216 and len(val_ds) == 72 and not val_ds.train
    assert torch.equal(val_ds[0]["points"], val_ds[0]["points"])  # evaluation resampling is deterministic
    write_shards({"points": torch.zeros(4, 8, 11)}, tmp_path)
    with pytest.raises(KeyError):
        load_shards(tmp_path, "vertex")  # no labels


def test_sample_points_pads_by_repetition():
    torch.manual_seed(0)
    pts = torch.arange(2 * 10, dtype=torch.float32).reshape(2, 10, 1)
    n_valid = torch.tensor([4, 10])
    out, mask = sample_points(pts, n_valid, 8)
    assert out.shape == (2, 8, 1) and mask.tolist() == [[True] * 4 + [False] * 4, [True] * 8]
    assert set(out[0, :4, 0].tolist()) == {0, 1, 2, 3}  # the real points, each once
    assert out[0, 4:, 0].tolist() == out[0, :4, 0].tolist()  # then repeats of them
    assert len(set(out[1, :, 0].tolist())) == 8  # a random subset, without repeats


def test_augmentation_moves_points_and_offset_together():
    torch.manual_seed(0)
    B, n = 6, 20
    pts = torch.randn(B, n, 11)
    offset = torch.randn(B, 3)
    pts[:, 0, :3] = offset  # point 0 sits on the target vertex
    mask = torch.ones(B, n, dtype=torch.bool)
    conf = AugmentConfig(rotate_z=True, scale=True, scale_range=(0.5, 2.0))
    new, new_off, new_mask = augment_batch(pts, offset, mask, conf)
    torch.testing.assert_close(new[:, 0, :3], new_off)  # still on the vertex
    torch.testing.assert_close(new[..., 3:], pts[..., 3:])  # features other than xyz untouched
    # rotation about +z and a uniform scale: the same similarity for all points of a patch
    rel_old = pts[:, :, :3] - offset[:, None]
    rel_new = new[:, :, :3] - new_off[:, None]
    ratio = rel_new.norm(dim=-1) / rel_old.norm(dim=-1).clamp_min(1e-9)
    assert torch.allclose(ratio[:, 1:], ratio[:, 1:2].expand(-1, n - 1), atol=1e-4)
    z_ratio = new[:, :, 2] / pts[:, :, 2]
    torch.testing.assert_close(z_ratio, z_ratio[:, :1].expand(-1, n))  # z only scaled, never rotated
    assert not torch.allclose(new[..., :2], pts[..., :2])
    assert torch.equal(new_mask, mask)


def test_point_dropout_duplicates_kept_points():
    torch.manual_seed(0)
    pts = torch.randn(4, 50, 6)
    mask = torch.ones(4, 50, dtype=torch.bool)
    new, off, new_mask = augment_batch(pts, None, mask, AugmentConfig(point_dropout=True, dropout_max=0.8))
    assert off is None and (~new_mask).any()
    for b in range(4):
        kept = new[b][new_mask[b]]
        torch.testing.assert_close(kept, pts[b][new_mask[b]])  # kept points stay in place
        for p in new[b][~new_mask[b]]:  # dropped slots hold copies of kept points
            assert (kept == p).all(dim=1).any()


def test_jitter_only_moves_xyz():
    torch.manual_seed(0)
    pts = torch.randn(2, 30, 11)
    new, _, _ = augment_batch(pts, torch.zeros(2, 3), torch.ones(2, 30, dtype=torch.bool),
                              AugmentConfig(jitter=True, jitter_sigma=0.01, jitter_clip=0.02))
    d = (new - pts).abs()
    assert d[..., 3:].max() == 0 and 0 < d[..., :3].max() <= 0.02 + 1e-6


def test_train_checkpoints_and_resume(vertex_shards, tmp_path):
    out = tmp_path / "run"
    final = train("vertex", vertex_shards, out, "tiny", epochs=1, device="cpu")
    meta = load_header(out / "checkpoints" / "last.json")["meta"]
    assert meta["epoch"] == 1 and len(meta["history"]) == 1
    steps = meta["step"]
    assert steps > 0 and (out / "checkpoints" / "last_optim.pt").exists()
    assert (out / "curves.png").stat().st_size > 0
    hist = json.loads((out / "history.json").read_text())
    assert {"train_loss", "val_loss", "val_accuracy", "val_precision", "val_recall", "val_offset_err"} <= set(hist[0])
    assert isinstance(load_model(final), torch.nn.Module)

    train("vertex", vertex_shards, out, "tiny", epochs=2, resume=True, device="cpu")
    meta = load_header(out / "checkpoints" / "last.json")["meta"]
    assert meta["epoch"] == 2 and [h["epoch"] for h in meta["history"]] == [1, 2]
    assert meta["step"] == 2 * steps  # the scheduler (and optimizer) state continued
    state = torch.load(out / "checkpoints" / "last_optim.pt", weights_only=True)
    assert state["epoch"] == 2 and state["scheduler"]["last_epoch"] == 2 * steps
    assert all(math.isfinite(h["train_loss"]) for h in meta["history"])


def test_cli_edge_with_val_folder_and_augment(tmp_path):
    from s23dr.training.train import main

    write_shards(synthetic_patches("edge", 96, 64, seed=1), tmp_path / "train")
    write_shards(synthetic_patches("edge", 32, 64, seed=2), tmp_path / "val")
    main(["edge", "--data", str(tmp_path / "train"), "--val", str(tmp_path / "val"), "--config", "tiny",
          "--out", str(tmp_path / "out"), "--augment", "all", "--device", "cpu"])
    header = load_header(tmp_path / "out" / "edge.json")
    assert header["kind"] == "edge" and header["meta"]["preset"]["train"]["augment"]["rotate_z"]
    assert header["meta"]["history"][0]["val_f1"] is not None


def test_ddp_two_processes_gloo(vertex_shards, tmp_path):
    """``torchrun --nproc_per_node 2`` on CPU: gloo, rank-0 writes one checkpoint."""
    out = tmp_path / "ddp"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "s23dr.training.train", "vertex", "--data", str(vertex_shards), "--config", "tiny",
           "--out", str(out), "--epochs", "1", "--device", "cpu", "--threads", "1"]
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-3000:]
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "best.json", "best.safetensors", "last.json", "last.safetensors", "last_optim.pt"]
    meta = load_header(out / "checkpoints" / "last.json")["meta"]
    assert meta["epoch"] == 1 and meta["world_size"] == 2 and len(meta["history"]) == 1
    assert (out / "vertex.safetensors").exists()


def test_cli_vertex_source_flag_patches_need_and_take_the_flag(tmp_path):
    from s23dr.training.train import main

    data = synthetic_patches("vertex", 64, 64, seed=3)
    data["points"] = torch.cat([data["points"], torch.ones_like(data["points"][..., :1])], dim=-1)  # + the flag
    write_shards(data, tmp_path / "train")
    args = ["vertex", "--data", str(tmp_path / "train"), "--config", "tiny", "--val-fraction", "0.25",
            "--out", str(tmp_path / "out"), "--device", "cpu"]
    with pytest.raises(ValueError, match="--source-flag"):
        main(args)
    main([*args, "--source-flag"])
    assert load_header(tmp_path / "out" / "vertex.json")["config"]["in_channels"] == 12
