"""Patch shards read in place: every tensor of every ``*.safetensors`` shard memory-mapped, rows gathered on demand.

``open_store(folder, keys)`` lists the shards under ``folder`` (recursively, sorted: the parts
that several processes or machines wrote side by side are read as one set) and parses only
their headers. ``store[key][rows]`` gathers the rows of one key (an int, a sequence or a
tensor of global row numbers) from the mapped files into a new tensor, so a training process
holds one batch at a time, not the data set; the page cache, shared by all DataLoader workers,
holds what was read. A store pickles without its maps (workers reopen them), so it crosses
process boundaries cheaply.
"""
from __future__ import annotations

import json
import os
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import torch
from torch import Tensor

#: safetensors dtype names -> numpy
DTYPES: dict[str, np.dtype] = {"F64": np.dtype("<f8"), "F32": np.dtype("<f4"), "F16": np.dtype("<f2"),
                               "I64": np.dtype("<i8"), "I32": np.dtype("<i4"), "I16": np.dtype("<i2"),
                               "I8": np.dtype("i1"), "U8": np.dtype("u1"), "BOOL": np.dtype("?")}
#: keys read as int64 (counts and classes); everything else as float32, as ``train.load_shards``
INTEGER_KEYS = ("n_valid", "vertex_class")


@dataclass(frozen=True)
class TensorInfo:
    """Where one tensor lies in its shard file."""

    dtype: np.dtype
    shape: tuple[int, ...]
    offset: int  # bytes from the start of the file


def read_header(path: str | os.PathLike) -> dict[str, TensorInfo]:
    """The tensors of a safetensors file (its JSON header only; no data is read)."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
    header.pop("__metadata__", None)
    out = {}
    for key, h in header.items():
        if h["dtype"] not in DTYPES:
            raise ValueError(f"{path}: {key} has dtype {h['dtype']}, not one of {sorted(DTYPES)}")
        out[key] = TensorInfo(DTYPES[h["dtype"]], tuple(h["shape"]), 8 + n + h["data_offsets"][0])
    return out


class Column:
    """One key across all shards of a store: ``len``, ``shape`` and ``col[rows]`` (a new tensor)."""

    def __init__(self, store: "PatchStore", key: str) -> None:
        self.store, self.key = store, key
        self.np_dtype = np.dtype(np.int64 if key in INTEGER_KEYS else np.float32)

    @property
    def shape(self) -> tuple[int, ...]:
        """``(rows, *row shape)``."""
        return (len(self.store), *self.store.row_shapes[self.key])

    def __len__(self) -> int:
        return len(self.store)

    def __getitem__(self, index: int | Sequence[int] | Tensor | np.ndarray) -> Tensor:
        idx = np.asarray(index.cpu() if isinstance(index, Tensor) else index, dtype=np.int64)
        single = idx.ndim == 0
        idx = idx.reshape(-1)
        n = len(self.store)
        if idx.size and (idx.min() < -n or idx.max() >= n):
            raise IndexError(f"row index out of range for {n} rows")
        idx = np.where(idx < 0, idx + n, idx)
        out = np.empty((len(idx), *self.store.row_shapes[self.key]), dtype=self.np_dtype)
        shard = np.searchsorted(self.store.ends, idx, side="right")
        for s in np.unique(shard):
            sel = np.flatnonzero(shard == s)
            local = idx[sel] - self.store.starts[s]
            order = np.argsort(local, kind="stable")  # ascending reads: sequential pages
            out[sel[order]] = self.store.array(int(s), self.key)[local[order]]
        t = torch.from_numpy(out)
        return t[0] if single else t


class PatchStore(Mapping):
    """The shards of a folder as one table of ``keys`` (see the module docstring)."""

    def __init__(self, files: Sequence[Path], keys: Sequence[str]) -> None:
        self.files = [Path(f) for f in files]
        self.keys_ = tuple(keys)
        self.headers = [read_header(f) for f in self.files]
        sizes = []
        self.row_shapes: dict[str, tuple[int, ...]] = {}
        for f, h in zip(self.files, self.headers):
            missing = set(self.keys_) - set(h)
            if missing:
                raise KeyError(f"{f} lacks {sorted(missing)}")
            rows = {h[k].shape[0] for k in self.keys_}
            if len(rows) != 1:
                raise ValueError(f"{f}: keys {self.keys_} have different row counts {sorted(rows)}")
            sizes.append(rows.pop())
            for k in self.keys_:
                shape = h[k].shape[1:]
                if self.row_shapes.setdefault(k, shape) != shape:
                    raise ValueError(f"{f}: {k} has rows of shape {shape}, other shards {self.row_shapes[k]}")
        self.ends = np.cumsum(sizes, dtype=np.int64)
        self.starts = self.ends - np.asarray(sizes, dtype=np.int64)
        self._maps: dict[tuple[int, str], np.ndarray] = {}

    def __len__(self) -> int:  # rows (Mapping's len would be the key count; the dataset wants rows)
        return int(self.ends[-1]) if len(self.ends) else 0

    def __getitem__(self, key: str) -> Column:
        if key not in self.keys_:
            raise KeyError(key)
        return Column(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self.keys_)

    def __contains__(self, key: object) -> bool:
        return key in self.keys_

    def array(self, shard: int, key: str) -> np.ndarray:
        """The memory map of ``key`` in shard ``shard`` (opened on first use in this process)."""
        got = self._maps.get((shard, key))
        if got is None:
            info = self.headers[shard][key]
            if info.shape[0] == 0:
                got = np.zeros(info.shape, info.dtype)
            else:
                got = np.memmap(self.files[shard], dtype=info.dtype, mode="r", offset=info.offset, shape=info.shape)
            self._maps[(shard, key)] = got
        return got

    def nbytes(self) -> int:
        """Bytes of the stored tensors of ``keys``."""
        return sum(h[k].dtype.itemsize * int(np.prod(h[k].shape)) for h in self.headers for k in self.keys_)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_maps"] = {}  # maps do not travel: each process opens its own
        return state


def shard_files(folder: str | os.PathLike) -> list[Path]:
    """Sorted ``*.safetensors`` files under ``folder`` (recursively)."""
    return sorted(Path(folder).rglob("*.safetensors"))


def open_store(folder: str | os.PathLike, required: Sequence[str], optional: Sequence[str] = ()) -> PatchStore:
    """The shards under ``folder`` with the ``required`` keys and those ``optional`` keys every shard has."""
    files = shard_files(folder)
    if not files:
        raise FileNotFoundError(f"no *.safetensors shards under {folder}")
    common = set(optional)
    for f in files:
        common &= set(read_header(f))
    return PatchStore(files, [*required, *sorted(common)])
