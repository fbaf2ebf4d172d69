"""Train ``VertexNet`` or ``EdgeNet`` on patch shards, on one device or many (torchrun + DDP).

Data: a folder of ``*.safetensors`` shards written by ``dataset_gen.py`` (all files under it,
recursively: the parts several processes wrote are one set), memory-mapped and read a batch
at a time (``patch_store.py``), so memory stays flat however large the set. Vertex shards hold
``points`` (P, N, 11) float32, ``is_vertex`` (P,) and ``offset`` (P, 3); edge shards hold
``points`` (P, N, 6) (10 with ``--edge-features xyz_rgb_gestalt``) and ``label`` (P,).
Optional in both: ``n_valid`` (P,) int, the number of real points at the front of each patch
(the rest being repeats, as ``models.pad_points`` writes them), and ``vertex_class`` (P,).
Channels 0:3 are xyz in metres with up = +z.

Outputs under ``--out``: ``checkpoints/last.{safetensors,json}`` + ``last_optim.pt`` every
epoch (``--resume`` continues from them), ``checkpoints/best.*`` (lowest val loss),
``history.json`` + ``curves.png``, and ``KIND.{safetensors,json}`` (the best model, loadable by
``weights.load_model``).

On CUDA, training runs under autocast where the card supports it (``amp_policy``: bfloat16 on
Ampere and newer, float16 with a gradient scaler on Volta / Turing such as the T4, none on
older cards and on the CPU), copies batches from pinned memory without blocking, and starts
DataLoader workers with ``spawn`` (``worker_start_method``: a forked child of a process that
initialised CUDA cannot use it).

    python -m s23dr.pointnet.train vertex --data patches/vertex/train --val patches/vertex/val \\
        --config cpu --out runs/vertex_cpu
    torchrun --standalone --nproc_per_node 2 -m s23dr.pointnet.train edge --data D --out O
    python -m s23dr.pointnet.train vertex --config paper --bench   # time forward+backward
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import shutil
import sys
import time
from collections.abc import Mapping
from contextlib import AbstractContextManager, nullcontext
from datetime import timedelta
from pathlib import Path
from typing import Any, Sequence

import torch
import torch.distributed as dist
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from .config import AUGMENTATIONS, CONFIGS, EDGE_FEATURES, AugmentConfig, Preset, TrainConfig, from_dict, get_preset, to_dict
from .losses import edge_loss, vertex_loss
from .models import build_model
from .patch_store import PatchStore, open_store
from .weights import jsonable, load_header, save_model

log = logging.getLogger("s23dr.pointnet.train")

REQUIRED = {"vertex": ("points", "is_vertex", "offset"), "edge": ("points", "label")}
OPTIONAL = ("n_valid", "vertex_class")
XYZ = slice(0, 3)


# ----------------------------------------------------------------------------- data


def shard_files(folder: str | os.PathLike) -> list[Path]:
    """Sorted ``*.safetensors`` files under ``folder`` (recursively)."""
    return sorted(Path(folder).rglob("*.safetensors"))


def open_shards(folder: str | os.PathLike, kind: str) -> PatchStore:
    """All shards of ``folder`` memory-mapped as one table (``load_shards`` without reading them into memory)."""
    store = open_store(folder, REQUIRED[kind], OPTIONAL)
    shape = store.row_shapes["points"]
    log.info("mapped %d %s patches (N=%d, C=%d, %.1f MB) from %d shards in %s",
             len(store), kind, shape[0], shape[1], store.nbytes() / 1e6, len(store.files), folder)
    return store


def load_shards(folder: str | os.PathLike, kind: str) -> dict[str, Tensor]:
    """All shards of ``folder`` concatenated in memory (one preallocated tensor per key; ``open_shards`` maps them instead)."""
    files = shard_files(folder)
    if not files:
        raise FileNotFoundError(f"no *.safetensors shards under {folder}")
    sizes, shapes, keys = [], {}, None
    for f in files:
        with safe_open(str(f), framework="pt") as h:
            present = set(h.keys())
            missing = set(REQUIRED[kind]) - present
            if missing:
                raise KeyError(f"{f} lacks {sorted(missing)} for {kind} patches")
            mine = set(REQUIRED[kind]) | (present & set(OPTIONAL))
            keys = mine if keys is None else keys & mine
            sizes.append(h.get_slice("points").get_shape()[0])
            for k in mine:
                shape = tuple(h.get_slice(k).get_shape()[1:])
                if shapes.setdefault(k, shape) != shape:
                    raise ValueError(f"{f}: {k} has shape {shape}, other shards {shapes[k]}")
    out: dict[str, Tensor] = {}
    start = 0
    for f, n in zip(files, sizes):
        with safe_open(str(f), framework="pt") as h:
            for k in keys:
                t = h.get_tensor(k)
                if k not in out:
                    dtype = torch.int64 if k in ("n_valid", "vertex_class") else torch.float32
                    out[k] = torch.empty((sum(sizes), *shapes[k]), dtype=dtype)
                out[k][start:start + n] = t
        start += n
    log.info("loaded %d %s patches (N=%d, C=%d) from %d shards in %s",
             start, kind, shapes["points"][0], shapes["points"][1], len(files), folder)
    return out


def write_shards(tensors: dict[str, Tensor], folder: str | os.PathLike, shard_size: int = 10_000) -> list[Path]:
    """Write patch tensors as ``shard_00000.safetensors``, ... (``shard_size`` patches each)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = len(tensors["points"])
    paths = []
    for i, s in enumerate(range(0, n, shard_size)):
        p = folder / f"shard_{i:05d}.safetensors"
        save_file({k: v[s:s + shard_size].contiguous() for k, v in tensors.items()}, str(p))
        paths.append(p)
    return paths


def sample_points(points: Tensor, n_valid: Tensor, n: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
    """(B, N, C) with ``n_valid`` real points in front -> (B, n, C) and mask (B, n) of real, distinct points.

    Keeps a random subset of the real points when there are more than ``n``, and fills up by
    cycling through the kept ones otherwise (padding by repetition).
    """
    B, N, C = points.shape
    n_valid = n_valid.clamp(0, N)
    if n == N and bool((n_valid >= N).all()):
        return points, torch.ones(B, N, dtype=torch.bool)
    col = torch.arange(N)
    keys = torch.rand(B, N, generator=generator) + 2.0 * (col[None] >= n_valid[:, None])
    order = keys.argsort(dim=1)  # real points first, in random order
    k = n_valid.clamp(max=n)
    j = torch.arange(n)
    src = order.gather(1, j[None] % k.clamp_min(1)[:, None])
    return points.gather(1, src[..., None].expand(-1, -1, C)), j[None] < k[:, None]


def augment_batch(
    points: Tensor, offset: Tensor | None, mask: Tensor, conf: AugmentConfig, generator: torch.Generator | None = None
) -> tuple[Tensor, Tensor | None, Tensor]:
    """Point dropout, rotation about +z, scaling (xyz and offset together) and jitter (xyz) of a batch."""
    B, n, C = points.shape
    points = points.clone()
    offset = offset.clone() if offset is not None else None
    if conf.point_dropout:
        rate = torch.rand(B, generator=generator) * conf.dropout_max
        drop = torch.rand(B, n, generator=generator) < rate[:, None]
        drop[:, 0] = False  # position 0 is a real point whenever there is one
        kept_first = (drop.float() + 0.5 * torch.rand(B, n, generator=generator)).argsort(dim=1)
        k = (~drop).sum(dim=1)
        pick = torch.minimum((torch.rand(B, n, generator=generator) * k[:, None]).long(), k[:, None] - 1)
        src = torch.where(drop, kept_first.gather(1, pick), torch.arange(n)[None])
        points = points.gather(1, src[..., None].expand(-1, -1, C))
        mask = mask & ~drop
    if conf.rotate_z:
        theta = torch.rand(B, generator=generator) * (2 * math.pi)
        c, s = torch.cos(theta), torch.sin(theta)
        rot = torch.zeros(B, 3, 3)
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
        points[..., XYZ] = points[..., XYZ] @ rot.transpose(1, 2)
        if offset is not None:
            offset = (rot @ offset[..., None])[..., 0]
    if conf.scale:
        lo, hi = conf.scale_range
        f = lo + (hi - lo) * torch.rand(B, generator=generator)
        points[..., XYZ] *= f[:, None, None]
        if offset is not None:
            offset = offset * f[:, None]
    if conf.jitter:
        noise = torch.randn(B, n, 3, generator=generator) * conf.jitter_sigma
        points[..., XYZ] += noise.clamp(-conf.jitter_clip, conf.jitter_clip)
    return points, offset, mask


class PatchDataset(Dataset):
    """Patches of one kind (memory-mapped shards, or tensors); ``ds[i]`` is one patch, ``ds[list_or_tensor]`` a batch.

    Each item: ``points`` (n, C) float32, ``mask`` (n,) bool (real, distinct points), and
    ``is_vertex`` + ``offset`` (vertex) or ``label`` (edge). Training sets resample points and
    augment on the fly; evaluation sets resample deterministically and never augment.
    """

    def __init__(
        self,
        data: str | os.PathLike | Mapping[str, Tensor] | PatchStore,
        kind: str,
        n_points: int | None = None,
        augment: AugmentConfig = AugmentConfig(),
        train: bool = True,
        rows: Tensor | None = None,
    ) -> None:
        self.kind = kind
        self.tensors = data if isinstance(data, Mapping) else open_shards(data, kind)
        self.n_points = n_points or self.tensors["points"].shape[1]
        self.augment = augment
        self.train = train
        self.rows = rows if rows is not None else torch.arange(self.tensors["points"].shape[0])

    @property
    def channels(self) -> int:
        """Features per point."""
        return self.tensors["points"].shape[2]

    def __len__(self) -> int:
        return len(self.rows)

    def subset(self, rows: Tensor, train: bool | None = None) -> "PatchDataset":
        """A view on ``rows`` of this dataset (sharing the tensors)."""
        return PatchDataset(self.tensors, self.kind, self.n_points, self.augment,
                            self.train if train is None else train, self.rows[rows])

    def __getitem__(self, index: int | Sequence[int] | Tensor) -> dict[str, Tensor]:
        idx = torch.as_tensor(index, dtype=torch.long)
        single = idx.ndim == 0
        idx = idx.reshape(-1)
        rows = self.rows[idx]
        t = self.tensors
        pts = t["points"][rows]
        n_valid = t["n_valid"][rows] if "n_valid" in t else torch.full((len(rows),), pts.shape[1])
        gen = None if self.train else torch.Generator().manual_seed(int(rows[0]) if len(rows) else 0)
        pts, mask = sample_points(pts, n_valid, self.n_points, gen)
        item: dict[str, Tensor] = {}
        offset = t["offset"][rows] if self.kind == "vertex" else None
        if self.train and self.augment.any:
            pts, offset, mask = augment_batch(pts, offset, mask, self.augment)
        item["points"], item["mask"] = pts, mask
        if self.kind == "vertex":
            item["is_vertex"], item["offset"] = t["is_vertex"][rows], offset
        else:
            item["label"] = t["label"][rows]
        if "vertex_class" in t:
            item["vertex_class"] = t["vertex_class"][rows]
        return {k: v[0] for k, v in item.items()} if single else item


def split_tail(ds: PatchDataset, fraction: float) -> tuple[PatchDataset, PatchDataset]:
    """Train / val by the last ``fraction`` of patches in shard order (fewer scenes straddle the cut than with a random split)."""
    n = len(ds)
    n_val = min(n - 1, max(1, round(fraction * n))) if fraction > 0 and n > 1 else 0
    idx = torch.arange(n)
    return ds.subset(idx[: n - n_val]), ds.subset(idx[n - n_val:], train=False)


def synthetic_patches(kind: str, n_patches: int, n_points: int, seed: int = 0) -> dict[str, Tensor]:
    """A separable toy patch set (positives: points gathered at the vertex / along the edge) for tests and smoke runs."""
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(n_patches, generator=g) < 0.5
    xyz = torch.rand(n_patches, n_points, 3, generator=g) * 4 - 2
    n_valid = torch.randint(n_points // 4, n_points + 1, (n_patches,), generator=g)
    if kind == "vertex":
        offset = (torch.rand(n_patches, 3, generator=g) - 0.5) * torch.tensor([1.0, 1.0, 0.6])
        near = offset[:, None] + 0.1 * torch.randn(n_patches, n_points, 3, generator=g)
        near_pt = torch.rand(n_patches, n_points, generator=g) < 0.7
        xyz = torch.where((pos[:, None] & near_pt)[..., None], near, xyz)
        rest = torch.rand(n_patches, n_points, 8, generator=g) * 2 - 1
        rest[..., 7] = ((xyz - offset[:, None]).norm(dim=-1) < 0.5).float()
        feats = torch.cat([xyz, rest], dim=-1)
        out = {"is_vertex": pos.float(), "offset": torch.where(pos[:, None], offset, torch.zeros(3))}
    else:
        t = torch.rand(n_patches, n_points, generator=g) * 4 - 2
        line = torch.cat([t[..., None], 0.05 * torch.randn(n_patches, n_points, 2, generator=g)], dim=-1)
        xyz = torch.where(pos[:, None, None], line, xyz)
        feats = torch.cat([xyz, torch.rand(n_patches, n_points, 3, generator=g) * 2 - 1], dim=-1)
        out = {"label": pos.float()}
    # pad by repetition behind n_valid real points, as the patch producer does
    j = torch.arange(n_points)
    src = torch.where(j[None] < n_valid[:, None], j[None], j[None] % n_valid[:, None])
    out["points"] = feats.gather(1, src[..., None].expand(-1, -1, feats.shape[-1])).float().contiguous()
    out["n_valid"] = n_valid
    return out


# ----------------------------------------------------------------------------- distributed


@dataclasses.dataclass(frozen=True)
class Dist:
    """Who this process is: ``rank`` of ``world`` processes, running on ``device``."""

    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")
    owns_group: bool = False  # this call initialised the process group (and tears it down)

    @property
    def main(self) -> bool:
        """Rank 0: the one that logs and writes."""
        return self.rank == 0


def setup_distributed(device: str | None = None, timeout: timedelta | None = None) -> Dist:
    """Init the process group under torchrun (nccl on CUDA, gloo on CPU) unless one is up; pick the device."""
    want = device or ("cuda" if torch.cuda.is_available() else "cpu")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist(device=torch.device(want))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if want.startswith("cuda"):
        torch.cuda.set_device(local)
        dev = torch.device("cuda", local)
    else:
        dev = torch.device("cpu")
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo", **({"timeout": timeout} if timeout else {}))
    return Dist(dist.get_rank(), dist.get_world_size(), dev, owns)


def all_sum(x: Tensor, d: Dist) -> Tensor:
    """Sum a tensor over ranks (identity on one process)."""
    if d.world > 1:
        x = x.to(d.device)
        dist.all_reduce(x, op=dist.ReduceOp.SUM)
    return x.cpu()


def balanced_pool(labels: Tensor, epoch: int, seed: int) -> Tensor:
    """Indices of one balanced epoch: every sample of the rarer class and as many random ones of the other.

    The paper trains EdgeNet on "a balanced dataset of positive and negative pairs"; drawing the
    majority class anew each epoch uses all of it over the run.
    """
    g = torch.Generator().manual_seed(seed * 100_019 + epoch)
    pos, neg = torch.nonzero(labels > 0.5).flatten(), torch.nonzero(labels <= 0.5).flatten()
    few, many = (pos, neg) if len(pos) <= len(neg) else (neg, pos)
    return torch.cat([few, many[torch.randperm(len(many), generator=g)[:len(few)]]])


def epoch_batches(n: int, batch: int, epoch: int, seed: int, d: Dist, pool: Tensor | None = None) -> list[Tensor]:
    """This rank's shuffled index batches of an epoch; every rank gets the same count (DDP needs it).

    ``pool`` restricts the epoch to those indices (e.g. ``balanced_pool``); default all ``n``.
    """
    perm = torch.randperm(n if pool is None else len(pool), generator=torch.Generator().manual_seed(seed * 100_003 + epoch))
    if pool is not None:
        perm = pool[perm]
    n = len(perm)
    per_rank = n // d.world
    mine = perm[d.rank * per_rank:(d.rank + 1) * per_rank]
    return [mine[i:i + batch] for i in range(0, per_rank - batch + 1, batch)]  # drop_last: BN needs B > 1


# ----------------------------------------------------------------------------- device policy


@dataclasses.dataclass(frozen=True)
class AmpPolicy:
    """Mixed precision of one device: autocast ``dtype`` (None: full float32) and whether a grad scaler is needed."""

    device_type: str = "cpu"
    dtype: torch.dtype | None = None
    scaler: bool = False

    def autocast(self) -> AbstractContextManager:
        """The autocast context of this policy (a no-op without a dtype)."""
        return torch.autocast(self.device_type, dtype=self.dtype) if self.dtype is not None else nullcontext()

    def grad_scaler(self) -> torch.amp.GradScaler:
        """A gradient scaler, enabled only where float16 needs one."""
        return torch.amp.GradScaler(self.device_type, enabled=self.scaler)


def amp_policy(device: torch.device | str, enabled: bool = True) -> AmpPolicy:
    """bfloat16 on CUDA cards of compute capability 8.0+ (Ampere on), float16 + grad scaler on 7.x
    (Volta, Turing: the T4), float32 on older cards, on the CPU and when not ``enabled``."""
    device = torch.device(device)
    if not enabled or device.type != "cuda":
        return AmpPolicy(device.type)
    major, _minor = torch.cuda.get_device_capability(device)
    if major >= 8:
        return AmpPolicy("cuda", torch.bfloat16)
    if major == 7:
        return AmpPolicy("cuda", torch.float16, scaler=True)
    return AmpPolicy("cuda")


def worker_start_method(device: torch.device | str) -> str | None:
    """Start method of DataLoader / pool workers: ``spawn`` once CUDA is (or will be) used in this
    process, since a forked child cannot use its parent's CUDA context; else the platform default."""
    if torch.device(device).type == "cuda" or torch.cuda.is_initialized():
        return "spawn"
    return None


# ----------------------------------------------------------------------------- training


def make_optimizer(model: nn.Module, conf: TrainConfig) -> torch.optim.Optimizer:
    """AdamW with weight decay on weight matrices only (not on biases and norm parameters)."""
    decay = [p for p in model.parameters() if p.ndim > 1]
    no_decay = [p for p in model.parameters() if p.ndim <= 1]
    groups = [{"params": decay, "weight_decay": conf.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=conf.lr, betas=conf.betas)


def make_schedule(opt: torch.optim.Optimizer, conf: TrainConfig, steps_per_epoch: int) -> torch.optim.lr_scheduler.LambdaLR:
    """Per-step LR factor: linear warmup, then cosine to 0 / step decay / constant."""
    total = max(1, conf.epochs * steps_per_epoch)
    warm = conf.warmup_steps

    def factor(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        if conf.schedule == "cosine":
            return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warm) / max(1, total - warm))))
        if conf.schedule == "step":
            return conf.step_gamma ** (step // max(1, conf.step_epochs * steps_per_epoch))
        return 1.0

    return torch.optim.lr_scheduler.LambdaLR(opt, factor)


def compute_loss(kind: str, model: nn.Module, batch: dict[str, Tensor], conf: TrainConfig) -> tuple[dict[str, Tensor], Any]:
    """Forward a batch (B, n, C) and its loss dict."""
    out = model(batch["points"].transpose(1, 2), batch["mask"])
    if kind == "vertex":
        losses = vertex_loss(out, batch["is_vertex"], batch["offset"], conf.w_class, conf.w_offset,
                             conf.w_score, conf.smooth_l1_beta)
    else:
        losses = edge_loss(out, batch["label"])
    return losses, out


def to_device(batch: dict[str, Tensor], device: torch.device) -> dict[str, Tensor]:
    """Move a batch dict to ``device`` (asynchronous from pinned memory on CUDA)."""
    return {k: v.to(device, non_blocking=device.type == "cuda") for k, v in batch.items()}


@torch.no_grad()
def evaluate(kind: str, model: nn.Module, ds: PatchDataset, conf: TrainConfig, d: Dist) -> dict[str, float]:
    """Validation loss, accuracy / precision / recall / F1, and (vertex) offset errors; summed over ranks."""
    model.eval()
    rows = torch.arange(len(ds))[d.rank::d.world]
    keys = ["n", "loss", "tp", "fp", "fn", "tn", "n_pos", "err", "err_zero", "score_err"]
    acc = dict.fromkeys(keys, 0.0)
    amp = amp_policy(d.device, conf.amp)
    for i in range(0, len(rows), conf.batch_size):
        batch = to_device(ds[rows[i:i + conf.batch_size]], d.device)
        with amp.autocast():
            losses, out = compute_loss(kind, model, batch, conf)
        y = (batch["is_vertex"] if kind == "vertex" else batch["label"]) > 0.5
        p = torch.sigmoid(out.logit.float()) >= conf.threshold
        b = len(y)
        acc["n"] += b
        acc["loss"] += float(losses["loss"]) * b
        acc["tp"] += float((p & y).sum())
        acc["fp"] += float((p & ~y).sum())
        acc["fn"] += float((~p & y).sum())
        acc["tn"] += float((~p & ~y).sum())
        if kind == "vertex" and y.any():
            gt = batch["offset"][y].float()
            err = torch.linalg.vector_norm(out.offset[y].float() - gt, dim=-1)
            acc["n_pos"] += float(y.sum())
            acc["err"] += float(err.sum())
            acc["err_zero"] += float(torch.linalg.vector_norm(gt, dim=-1).sum())
            acc["score_err"] += float((out.score[y].float() - err).abs().sum())
    s = dict(zip(keys, all_sum(torch.tensor([acc[k] for k in keys], dtype=torch.float64), d).tolist()))
    div = lambda a, b: a / b if b > 0 else float("nan")  # noqa: E731
    m = {
        "val_loss": div(s["loss"], s["n"]),
        "val_accuracy": div(s["tp"] + s["tn"], s["n"]),
        "val_precision": div(s["tp"], s["tp"] + s["fp"]),
        "val_recall": div(s["tp"], s["tp"] + s["fn"]),
    }
    m["val_f1"] = div(2 * s["tp"], 2 * s["tp"] + s["fp"] + s["fn"])
    if kind == "vertex":
        m["val_offset_err"] = div(s["err"], s["n_pos"])  # metres, mean L2 over true vertices
        m["val_offset_err_zero"] = div(s["err_zero"], s["n_pos"])  # the same for "no offset" (candidate centre)
        m["val_score_mae"] = div(s["score_err"], s["n_pos"])  # |score - actual offset error|
    return m


def plot_history(history: list[dict[str, float]], path: str | os.PathLike, kind: str) -> None:
    """Loss, classification metrics and (vertex) offset error per epoch as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]

    def series(key: str) -> list[float]:
        return [float("nan") if h.get(key) is None else h[key] for h in history]  # None: NaN read back from JSON

    panels = 3 if kind == "vertex" else 2
    fig, axes = plt.subplots(1, panels, figsize=(4.5 * panels, 3.5))
    axes[0].plot(ep, series("train_loss"), "o-", label="train")
    axes[0].plot(ep, series("val_loss"), "o-", label="val")
    axes[0].set(xlabel="epoch", ylabel="loss", title=f"{kind} loss")
    for k in ("val_accuracy", "val_precision", "val_recall", "val_f1"):
        axes[1].plot(ep, series(k), "o-", label=k[4:])
    axes[1].set(xlabel="epoch", title="validation classification", ylim=(0, 1.02))
    if kind == "vertex":
        axes[2].plot(ep, series("val_offset_err"), "o-", label="predicted offset")
        axes[2].plot(ep, series("val_offset_err_zero"), "--", label="no offset")
        axes[2].set(xlabel="epoch", ylabel="m", title="val vertex position error", ylim=(0, None))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _save_checkpoint(ckpt: Path, model: nn.Module, opt: torch.optim.Optimizer, sched: Any, meta: dict[str, Any],
                     scaler: torch.amp.GradScaler | None = None) -> None:
    """Optimizer state (torch.save, tensors + plain types only) then weights + JSON (the JSON marks it complete)."""
    tmp = ckpt / "last_optim.pt.tmp"
    state = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "epoch": meta["epoch"]}
    if scaler is not None and scaler.is_enabled():
        state["scaler"] = scaler.state_dict()
    torch.save(state, tmp)
    os.replace(tmp, ckpt / "last_optim.pt")
    save_model(model, ckpt / "last", meta)


def train(
    kind: str,
    data: str | os.PathLike,
    out: str | os.PathLike,
    preset: Preset | str = "paper",
    *,
    val: str | os.PathLike | None = None,
    epochs: int | None = None,
    resume: bool = False,
    augment: AugmentConfig | None = None,
    overrides: dict[str, Any] | None = None,
    model_overrides: dict[str, Any] | None = None,
    device: str | None = None,
) -> Path:
    """Train ``kind`` on the shards in ``data``; returns the exported model's stem (``out/KIND``).

    ``overrides`` replace ``TrainConfig`` fields, ``model_overrides`` fields of the net's config.
    """
    d = setup_distributed(device)
    out = Path(out)
    ckpt = out / "checkpoints"
    preset = get_preset(preset) if isinstance(preset, str) else preset
    start_epoch, history, best = 0, [], (float("inf"), 0)
    resume_from = ckpt / "last.json" if resume and (ckpt / "last.json").exists() else None
    if resume and resume_from is None:
        log.warning("--resume: no checkpoint in %s, starting fresh", ckpt)
    if resume_from is not None:
        meta = load_header(resume_from)["meta"]
        preset = from_dict(Preset, meta["preset"])  # the run's own config wins over --config
        log.info("resuming with the checkpoint's config (epochs / overrides from the command line still apply)")
        start_epoch, history = meta["epoch"], meta["history"]
        best = (meta.get("best_val_loss") or float("inf"), meta.get("best_epoch") or 0)
    tconf = preset.train
    changes = dict(overrides or {})
    if epochs is not None:
        changes["epochs"] = epochs
    if augment is not None:
        changes["augment"] = augment
    tconf = dataclasses.replace(tconf, **changes)
    mconf = dataclasses.replace(getattr(preset, kind), **(model_overrides or {}))
    preset = dataclasses.replace(preset, train=tconf, **{kind: mconf})
    torch.manual_seed(tconf.seed + 7919 * d.rank + 104_729 * start_epoch)

    full = PatchDataset(data, kind, mconf.n_points, tconf.augment, train=True)
    if val is not None:
        train_ds, val_ds = full, PatchDataset(val, kind, mconf.n_points, train=False)
    else:
        train_ds, val_ds = split_tail(full, tconf.val_fraction)
    if full.channels != mconf.in_channels:
        hint = (f" (features {mconf.features!r}: make the patches with dataset_gen --edge-features {mconf.features}, "
                f"or train with --edge-features matching them)") if kind == "edge" else ""
        raise ValueError(f"{kind} patches have {full.channels} channels, the model expects {mconf.in_channels}{hint}")
    batch = max(2, tconf.batch_size // d.world)
    labels = train_ds.tensors["label"][train_ds.rows] if kind == "edge" and tconf.balance_edges else None
    n_epoch = len(train_ds) if labels is None else len(balanced_pool(labels, 0, tconf.seed))
    steps = n_epoch // d.world // batch
    if steps == 0:
        raise ValueError(f"{len(train_ds)} training patches are fewer than one batch of {batch} per rank")

    model = build_model(kind, mconf).to(d.device)
    opt = make_optimizer(model, tconf)
    sched = make_schedule(opt, tconf, steps)
    amp = amp_policy(d.device, tconf.amp)
    scaler = amp.grad_scaler()
    if resume_from is not None:
        model.load_state_dict(load_file(str(ckpt / "last.safetensors")))
        state = torch.load(ckpt / "last_optim.pt", map_location=d.device, weights_only=True)
        if state["epoch"] == start_epoch:
            opt.load_state_dict(state["optimizer"])
            sched.load_state_dict(state["scheduler"])
            if "scaler" in state and scaler.is_enabled():
                scaler.load_state_dict(state["scaler"])
        else:
            log.warning("optimizer state is from epoch %s, weights from %s: fresh optimizer", state["epoch"], start_epoch)
        log.info("resumed %s at epoch %d from %s", kind, start_epoch, ckpt)
    net = nn.parallel.DistributedDataParallel(model, device_ids=[d.device.index] if d.device.type == "cuda" else None) \
        if d.world > 1 else model
    n_params = sum(p.numel() for p in model.parameters())
    log.info("%s net: %d parameters, %d train / %d val patches, %d steps/epoch of %d x %d ranks on %s (autocast %s%s)",
             kind, n_params, len(train_ds), len(val_ds), steps, batch, d.world, d.device,
             str(amp.dtype).replace("torch.", "") if amp.dtype else "off", ", grad scaler" if amp.scaler else "")
    if d.main:
        ckpt.mkdir(parents=True, exist_ok=True)

    for epoch in range(start_epoch + 1, tconf.epochs + 1):
        t0 = time.time()
        net.train()
        loader = DataLoader(train_ds, batch_size=None, sampler=epoch_batches(
            len(train_ds), batch, epoch, tconf.seed, d, None if labels is None else balanced_pool(labels, epoch, tconf.seed)),
                            num_workers=tconf.num_workers, pin_memory=d.device.type == "cuda",
                            multiprocessing_context=worker_start_method(d.device) if tconf.num_workers else None)
        sums: dict[str, Tensor] = {}
        bar = tqdm(loader, desc=f"{kind} {epoch}/{tconf.epochs}", disable=not d.main, leave=False, dynamic_ncols=True,
                   mininterval=0.5 if sys.stderr.isatty() else 60.0)  # sparse updates in log files
        for i, b in enumerate(bar):
            b = to_device(b, d.device)
            with amp.autocast():
                losses, _ = compute_loss(kind, net, b, tconf)
            opt.zero_grad(set_to_none=True)
            scaler.scale(losses["loss"]).backward()
            if tconf.grad_clip > 0:
                scaler.unscale_(opt)
                nn.utils.clip_grad_norm_(model.parameters(), tconf.grad_clip)
            scaler.step(opt)  # skipped (and the scale lowered) on inf / NaN gradients under float16
            scaler.update()
            sched.step()
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + v.detach().float()
            if d.main and (i % 10 == 0 or i == steps - 1):
                bar.set_postfix(loss=f"{float(sums['loss']) / (i + 1):.4f}", lr=f"{sched.get_last_lr()[0]:.2e}")
        names = sorted(sums)
        mean = all_sum(torch.stack([sums[k] for k in names]).double().cpu(), d) / (steps * d.world)
        row: dict[str, float] = {"epoch": epoch, **{f"train_{k}": float(v) for k, v in zip(names, mean)}}
        row.update(evaluate(kind, model, val_ds, tconf, d) if len(val_ds) else {})
        row["lr"] = sched.get_last_lr()[0]
        row["time_s"] = time.time() - t0
        history.append(row)
        log.info("epoch %d/%d %s", epoch, tconf.epochs,
                 " ".join(f"{k}={v:.4g}" for k, v in row.items() if k != "epoch"))
        if d.main:
            vloss = row.get("val_loss", float("nan"))
            if not math.isnan(vloss) and vloss < best[0]:
                best = (vloss, epoch)
            meta = {"epoch": epoch, "step": int(sched.last_epoch), "preset": to_dict(preset), "history": history,
                    "best_val_loss": best[0], "best_epoch": best[1], "data": str(data), "val": str(val) if val else None,
                    "world_size": d.world, "n_params": n_params}
            _save_checkpoint(ckpt, model, opt, sched, meta, scaler)
            if best[1] == epoch:
                save_model(model, ckpt / "best", meta)
            (out / "history.json").write_text(json.dumps(jsonable(history), indent=1))
            plot_history(history, out / "curves.png", kind)
        if d.world > 1:
            dist.barrier()

    final = out / kind
    if d.main:
        src = ckpt / ("best" if (ckpt / "best.json").exists() else "last")
        for suffix in (".safetensors", ".json"):
            shutil.copyfile(src.with_suffix(suffix), final.with_suffix(suffix))
        log.info("wrote %s.{safetensors,json} (from %s)", final, src.name)
    if d.world > 1:
        dist.barrier()
        if d.owns_group:
            dist.destroy_process_group()
    return final


# ----------------------------------------------------------------------------- timing


def reference_gflops(device: str = "cpu", n: int = 1024, reps: int = 5) -> float:
    """GFLOP/s of an n x n float32 matmul: the yardstick that makes timings comparable across machines."""
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    best = float("inf")
    for _ in range(reps + 1):
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t = time.perf_counter()
        a @ b
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def benchmark(kind: str, preset: Preset | str, batch: int = 128, reps: int = 5, device: str = "cpu") -> dict[str, float]:
    """Seconds per training step (forward + backward + AdamW) and per eval forward of a random batch.

    Reports the minimum over ``reps`` warm repetitions (the least disturbed by other load) and
    the median, with ``reference_gflops`` measured in the same run.
    """
    preset = get_preset(preset) if isinstance(preset, str) else preset
    conf = getattr(preset, kind)
    model = build_model(kind, conf).to(device)
    opt = make_optimizer(model, preset.train)
    x = torch.randn(batch, conf.in_channels, conf.n_points, device=device)
    y = (torch.rand(batch, device=device) < 0.5).float()
    off = torch.randn(batch, 3, device=device)

    cpu_times: dict[Any, list[float]] = {}

    def timed(fn: Any) -> float:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t, c = time.perf_counter(), time.process_time()
        fn()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        cpu_times.setdefault(fn, []).append(time.process_time() - c)
        return time.perf_counter() - t

    def step() -> None:
        model.train()
        out = model(x)
        loss = vertex_loss(out, y, off)["loss"] if kind == "vertex" else edge_loss(out, y)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    def forward() -> None:
        model.eval()
        with torch.no_grad():
            model(x)

    train_t = [timed(step) for _ in range(reps + 1)][1:]  # first rep: warm-up
    fwd_t = [timed(forward) for _ in range(reps + 1)][1:]
    med = lambda v: sorted(v)[len(v) // 2]  # noqa: E731
    return {"kind": kind, "batch": batch, "n_points": conf.n_points, "params": sum(p.numel() for p in model.parameters()),
            "train_step_s": min(train_t), "train_step_median_s": med(train_t),
            "forward_s": min(fwd_t), "forward_median_s": med(fwd_t), "forward_per_patch_ms": 1e3 * min(fwd_t) / batch,
            # process CPU seconds / threads: close to the wall time on an otherwise idle machine
            "train_step_cpu_s": med(cpu_times[step][1:]) / torch.get_num_threads(),
            "forward_cpu_s": med(cpu_times[forward][1:]) / torch.get_num_threads(),
            "threads": torch.get_num_threads(), "device": device, "reference_gflops": reference_gflops(device)}


# ----------------------------------------------------------------------------- CLI


def parse_augment(names: list[str] | None) -> AugmentConfig | None:
    """``--augment`` names -> AugmentConfig (None: keep the config's)."""
    if names is None:
        return None
    if names == ["all"]:
        names = list(AUGMENTATIONS)
    if names == ["none"]:
        names = []
    return AugmentConfig(**{k: True for k in names})


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description="Train the S23DR vertex / edge PointNet on patch shards.")
    ap.add_argument("kind", choices=["vertex", "edge"])
    ap.add_argument("--data", type=Path, help="folder of *.safetensors patch shards")
    ap.add_argument("--val", type=Path, help="validation shards (default: the tail --val-fraction of --data)")
    ap.add_argument("--val-fraction", type=float)
    ap.add_argument("--config", default="paper", choices=sorted(CONFIGS))
    ap.add_argument("--out", type=Path)
    ap.add_argument("--epochs", type=int, help="total epochs (also when resuming)")
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--lr", type=float)
    ap.add_argument("--smooth-l1-beta", type=float, help="vertex offset/score Smooth L1 beta in metres")
    ap.add_argument("--w-offset", type=float, help="weight of the vertex offset loss")
    ap.add_argument("--edge-features", choices=sorted(EDGE_FEATURES),
                    help="EdgeNet patch features (default: the config's, xyz_rgb as the paper)")
    ap.add_argument("--n-points", type=int, help="points per patch fed to the net (default: the config's)")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints/last")
    ap.add_argument("--augment", nargs="+", choices=[*AUGMENTATIONS, "all", "none"])
    ap.add_argument("--num-workers", type=int)
    ap.add_argument("--device", help="cpu | cuda (default: cuda when available)")
    ap.add_argument("--threads", type=int, help="torch CPU threads")
    ap.add_argument("--bench", action="store_true", help="only time forward+backward on random patches")
    ap.add_argument("--reps", type=int, default=5, help="--bench repetitions")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if int(os.environ.get("RANK", "0")) == 0 else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.bench:
        dev = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
        print(json.dumps(benchmark(args.kind, args.config, args.batch_size or 128, args.reps, dev)))
        return
    if args.data is None or args.out is None:
        ap.error("--data and --out are required (unless --bench)")
    overrides = {k: v for k, v in {"batch_size": args.batch_size, "lr": args.lr, "val_fraction": args.val_fraction,
                                   "num_workers": args.num_workers,
                                   "smooth_l1_beta": args.smooth_l1_beta, "w_offset": args.w_offset}.items() if v is not None}
    model_overrides = {}
    if args.edge_features:
        if args.kind != "edge":
            ap.error("--edge-features is for the edge net")
        model_overrides = {"features": args.edge_features, "in_channels": EDGE_FEATURES[args.edge_features]}
    if args.n_points:
        model_overrides["n_points"] = args.n_points
    train(args.kind, args.data, args.out, args.config, val=args.val, epochs=args.epochs, resume=args.resume,
          augment=parse_augment(args.augment), overrides=overrides, model_overrides=model_overrides,
          device=args.device)


if __name__ == "__main__":
    main()
