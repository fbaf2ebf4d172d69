"""The GPU path of training without a GPU: AMP dtype and start method under a mocked ``torch.cuda``,
the grad-scaler code path, and memory-mapped patch shards."""
from __future__ import annotations

import pickle

import pytest
import torch

from s23dr.training import train as train_mod
from s23dr.training.patch_store import open_store
from s23dr.training.data import PatchDataset, load_shards, open_shards, synthetic_patches, write_shards
from s23dr.training.distributed import AmpPolicy, amp_policy
from s23dr.training.train import train
from s23dr.workers import start_method

torch.set_num_threads(1)


@pytest.mark.parametrize("capability, dtype, scaler", [
    ((9, 0), torch.bfloat16, False),  # Hopper
    ((8, 0), torch.bfloat16, False),  # Ampere
    ((7, 5), torch.float16, True),  # Turing (T4)
    ((7, 0), torch.float16, True),  # Volta
    ((6, 1), None, False),  # Pascal: no autocast
])
def test_amp_dtype_follows_the_compute_capability(monkeypatch, capability, dtype, scaler):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: capability)
    policy = amp_policy("cuda")
    assert (policy.device_type, policy.dtype, policy.scaler) == ("cuda", dtype, scaler)
    assert amp_policy("cuda", enabled=False).dtype is None  # TrainConfig.amp = False


def test_no_amp_and_default_start_method_on_the_cpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: pytest.fail("asked a GPU"))
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: False)
    assert amp_policy("cpu") == AmpPolicy("cpu") and not amp_policy("cpu").grad_scaler().is_enabled()
    assert start_method(cuda=False) == "fork"  # Linux: the workers inherit the imported modules


def test_workers_are_spawned_once_cuda_is_in_use(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: False)
    assert start_method(cuda=True) == "spawn"
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)  # CUDA up in this process: never fork it
    assert start_method(cuda=False) == "spawn"


def test_training_steps_through_the_grad_scaler(tmp_path, monkeypatch):
    """The float16 path (scale, unscale for clipping, step, update) runs end to end and checkpoints the scaler."""
    write_shards(synthetic_patches("edge", 96, 64, seed=1), tmp_path / "data", shard_size=48)
    policy = AmpPolicy("cpu", torch.bfloat16, scaler=True)  # CPU autocast stands in for the GPU's float16
    monkeypatch.setattr(train_mod, "amp_policy", lambda device, enabled=True: policy)
    out = train("edge", tmp_path / "data", tmp_path / "run", "tiny", epochs=1, device="cpu",
                overrides={"grad_clip": 1.0})
    state = torch.load(tmp_path / "run" / "checkpoints" / "last_optim.pt", weights_only=True)
    assert state["scaler"]["scale"] > 0 and out.with_suffix(".safetensors").exists()
    train("edge", tmp_path / "data", tmp_path / "run", "tiny", epochs=2, resume=True, device="cpu")
    assert torch.load(tmp_path / "run" / "checkpoints" / "last_optim.pt", weights_only=True)["epoch"] == 2


def test_mapped_shards_read_as_the_loaded_ones(tmp_path):
    data = synthetic_patches("vertex", 150, 32, seed=2)
    write_shards(data, tmp_path / "a", shard_size=40)
    write_shards(synthetic_patches("vertex", 30, 32, seed=3), tmp_path / "b", shard_size=30)
    loaded = load_shards(tmp_path, "vertex")
    mapped = open_shards(tmp_path, "vertex")
    assert mapped["points"].shape == loaded["points"].shape == (180, 32, 11) and len(mapped) == 180
    rows = torch.tensor([179, 0, 41, 39, 40, 120, 41])  # across shards, out of order, repeated
    for key in loaded:
        assert torch.equal(mapped[key][rows], loaded[key][rows]), key
    assert mapped["n_valid"][5].dtype == torch.int64 and torch.equal(mapped["offset"][-1], loaded["offset"][-1])
    with pytest.raises(IndexError):
        mapped["points"][[180]]
    clone = pickle.loads(pickle.dumps(mapped))  # what a DataLoader worker gets: no maps, reopened there
    assert not clone._maps and torch.equal(clone["points"][rows], loaded["points"][rows])
    a, b = PatchDataset(tmp_path, "vertex", train=False), PatchDataset(loaded, "vertex", train=False)
    assert isinstance(a.tensors, type(mapped)) and torch.equal(a[rows]["points"], b[rows]["points"])
    with pytest.raises(KeyError):
        open_store(tmp_path, ("points", "label"))  # vertex shards have no edge labels
