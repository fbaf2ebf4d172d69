"""The data side of training: patch shards, point sampling, augmentation and the epochs' batches.

Shards are the ``*.safetensors`` files ``dataset_gen.py`` writes, all files under a folder
(recursively: the parts several processes wrote are one set). ``open_shards`` maps them as one
table (``patch_store.py``), read a batch at a time so memory stays flat however large the set;
``load_shards`` reads them into memory instead. Vertex shards hold ``points`` (P, N, 11) float32,
``is_vertex`` (P,) and ``offset`` (P, 3); edge shards hold ``points`` (P, N, 6) (10 with
``--edge-features xyz_rgb_gestalt``) and ``label`` (P,). Optional in both: ``n_valid`` (P,) int,
the number of real points at the front of each patch (the rest being repeats, as
``models.pad_points`` writes them), and ``vertex_class`` (P,). Channels 0:3 are xyz in metres
with up = +z.

``PatchDataset`` turns rows into batches: ``sample_points`` keeps ``n_points`` of the real
points (padding by repetition), and ``augment_batch`` applies the configured point dropout,
rotation about +z, scaling and jitter to training batches. ``epoch_batches`` deals each rank its
shuffled share of an epoch; for EdgeNet, ``balanced_pool`` first balances it between positives
and negatives, as the paper trains it.
"""
from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import Tensor
from torch.utils.data import Dataset

from .config import AugmentConfig
from .patch_store import PatchStore, open_store, shard_files

if TYPE_CHECKING:
    from .distributed import Dist

log = logging.getLogger("s23dr.training.train")  # the training stage's logger

REQUIRED = {"vertex": ("points", "is_vertex", "offset"), "edge": ("points", "label")}
OPTIONAL = ("n_valid", "vertex_class")
XYZ = slice(0, 3)

__all__ = ["OPTIONAL", "REQUIRED", "XYZ", "PatchDataset", "augment_batch", "balanced_pool", "epoch_batches",
           "load_shards", "open_shards", "sample_points", "shard_files", "split_tail", "synthetic_patches",
           "write_shards"]


# ----------------------------------------------------------------------------- shards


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


# ----------------------------------------------------------------------------- sampling and augmentation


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


# ----------------------------------------------------------------------------- datasets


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


# ----------------------------------------------------------------------------- epochs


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
