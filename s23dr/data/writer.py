"""Canonical rows -> tar shards in the project's own layout (``docs/data_layouts.md``).

::

    {prefix}-00000.tar, {prefix}-00001.tar, ...   (``shard_size`` samples each)
    per sample, KEY = order_id (or ``sample{n:08d}`` when order_id is not [A-Za-z0-9_-]+):
      KEY.meta.json            every non-image, non-bytes field as JSON; K/R/t as float32
                               values (exact: JSON floats round-trip); "_images": {field:
                               view count} (checked on reading)
      KEY.colmap_binary.zip    2025 rows (the raw bytes), or KEY.colmap.zip (2026 rows)
      KEY.gestalt.NN.png       RGB, NN = view index (two digits or more); KEY.ade.NN.png
      KEY.depth.NN.png         16-bit grayscale PNG, millimetres
      KEY.FIELD.png / .NN.png  any other image (list) field; KEY.FIELD.bin any other bytes

Shards are plain USTAR tars; members are written sorted by name within a sample, with
mtime 0, uid/gid 0, empty user/group names and mode 0444, so the same rows give the same
shard bytes. Written to ``NAME.part`` and renamed into place when complete.
"""
from __future__ import annotations

import io
import json
import logging
import os
import re
import tarfile
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
from PIL import Image

from .members import float32_lists
from .names import COLMAP_FIELDS, FLOAT32_FIELDS, IMAGE_FIELDS, DataError

log = logging.getLogger("s23dr.data")

#: PNG zlib level per image mode: 16-bit depth compresses slowly and little
PNG_LEVEL: dict[str, int] = {"I;16": 1}
PNG_LEVEL_DEFAULT = 6

_SAFE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_FIELD = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def write_shards(rows: Iterable[Mapping[str, Any]], out_dir: str | os.PathLike, shard_size: int = 64,
                 prefix: str = "shard") -> list[Path]:
    """Write canonical rows as ``{prefix}-NNNNN.tar`` shards of ``shard_size`` samples.

    The layout is in this module's docstring; the bytes depend only on the rows.
    """
    if shard_size < 1:
        raise ValueError("shard_size must be >= 1")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    sink: _ShardSink | None = None
    try:
        for n, row in enumerate(rows):
            if n % shard_size == 0:
                if sink is not None:
                    sink.commit()
                paths.append(out / f"{prefix}-{len(paths):05d}.tar")
                sink = _ShardSink(paths[-1])
            sink.write(encode_sample(row, n), row)
        if sink is not None:
            sink.commit()
            sink = None
    finally:
        if sink is not None:
            sink.abort()
    stale = sorted(set(out.glob(f"{prefix}-*.tar")) - set(paths))
    if stale:
        log.warning("%s holds %d older %s-*.tar shards not written now: %s", out, len(stale), prefix,
                    [p.name for p in stale])
    log.info("wrote %d shards to %s", len(paths), out)
    return paths


class _ShardSink:
    """One shard being written to ``PATH.part``; ``commit`` renames it into place.

    Plain ``tarfile`` (webdataset's TarWriter would do the same, but importing webdataset
    imports torch: seconds per writer process).
    """

    def __init__(self, path: Path):
        self.path, self.tmp = path, path.with_name(path.name + ".part")
        self.file = open(self.tmp, "wb")
        self.tar = tarfile.open(fileobj=self.file, mode="w|", format=tarfile.USTAR_FORMAT)
        self.keys: set[str] = set()

    def write(self, sample: dict[str, Any], row: Mapping[str, Any]) -> None:
        key = sample["__key__"]
        if key in self.keys:
            raise DataError(f"duplicate order_id {row.get('order_id')!r} in shard {self.path}")
        self.keys.add(key)
        for suffix in sorted(k for k in sample if k != "__key__"):
            blob = sample[suffix]
            info = tarfile.TarInfo(f"{key}.{suffix}")
            info.size, info.mtime, info.mode = len(blob), 0, 0o444
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            self.tar.addfile(info, io.BytesIO(blob))

    def commit(self) -> None:
        self.tar.close()
        self.file.close()
        self.tmp.replace(self.path)

    def abort(self) -> None:
        self.tar.close()
        self.file.close()
        self.tmp.unlink(missing_ok=True)


def encode_sample(row: Mapping[str, Any], index: int = 0) -> dict[str, Any]:
    """``{"__key__": KEY, member suffix: bytes}`` of one canonical row."""
    order_id = str(row.get("order_id", ""))
    key = order_id if _SAFE_KEY.fullmatch(order_id) else f"sample{index:08d}"
    sample: dict[str, Any] = {"__key__": key}
    meta: dict[str, Any] = {}
    counts: dict[str, int] = {}
    for name, value in row.items():
        if not _FIELD.fullmatch(name):
            raise DataError(f"row {order_id!r}: field name {name!r} cannot be a member name")
        if name in IMAGE_FIELDS and isinstance(value, (list, tuple)) or _is_image_list(value):
            counts[name] = len(value)
            for i, img in enumerate(value):
                sample[f"{name}.{i:02d}.png"] = _png_bytes(img, f"{order_id}/{name}[{i}]")
        elif isinstance(value, Image.Image):
            sample[f"{name}.png"] = _png_bytes(value, f"{order_id}/{name}")
        elif isinstance(value, (bytes, bytearray, memoryview)):
            sample[f"{name}.zip" if name in COLMAP_FIELDS else f"{name}.bin"] = bytes(value)
        elif name in FLOAT32_FIELDS and value is not None:
            meta[name] = float32_lists(_jsonable(value))
        else:
            meta[name] = _jsonable(value)
    meta["_images"] = counts
    sample["meta.json"] = json.dumps(meta, sort_keys=True, separators=(",", ":")).encode("utf-8")
    return sample


def _is_image_list(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and len(value) > 0 and all(isinstance(v, Image.Image) for v in value)


def _png_bytes(img: Any, what: str) -> bytes:
    """Lossless PNG bytes of an image (16-bit depth stays 16-bit)."""
    if isinstance(img, Mapping) and "bytes" in img:
        img = Image.open(io.BytesIO(img["bytes"]))
    if isinstance(img, np.ndarray):
        img = Image.fromarray(img)
    if not isinstance(img, Image.Image):
        raise DataError(f"{what}: not an image ({type(img).__name__})")
    if img.mode in ("I", "I;16B", "I;16L", "I;16N"):  # PNG holds 16 bits: check the range
        arr = np.asarray(img)
        if arr.size and (arr.min() < 0 or arr.max() > 65535):
            raise DataError(f"{what}: {img.mode} image values outside 0..65535 cannot be stored")
        img = Image.fromarray(arr.astype(np.uint16))
    buf = io.BytesIO()
    try:
        img.save(buf, format="PNG", compress_level=PNG_LEVEL.get(img.mode, PNG_LEVEL_DEFAULT))
    except OSError as exc:
        raise DataError(f"{what}: cannot store a {img.mode} image as PNG: {exc}") from exc
    return buf.getvalue()


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    raise DataError(f"cannot store a {type(value).__name__} value in meta.json")
