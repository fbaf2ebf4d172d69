"""What an image member holds, read off its pixels: depth, a Gestalt or an ADE20K segmentation.

``inspect`` uses it to suggest ``--members`` for a layout whose member names say nothing
(``KEY.seg2d.ID.png``, ``KEY.sem.ID.png``, ``KEY.dmap.ID.png``):

- one channel of more than 8 bits (a 16-bit PNG, a 32-bit integer or float image or array)
  is depth;
- a colour image is the segmentation whose palette (``s23dr.colors``: Gestalt's 28 classes,
  all 150 of ADE20K) holds most of its pixels: each distinct colour counts for the palette
  with the nearest entry, when that entry is within ``KindConfig.tolerance`` (a lossy JPEG
  shifts colours a little). The palettes' closest pairs (Gestalt "soffit" and ADE "car",
  3.6 apart; "unknown" and "wall", 12.1) are decided by the nearest entry.

Anything else (an 8-bit grey image, a photograph, colours of neither palette) is None.
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..colors import ADE20K, GESTALT

#: the kinds, as the canonical fields they are
KINDS: tuple[str, ...] = ("gestalt", "ade", "depth")


@dataclass(frozen=True)
class KindConfig:
    """How sure the palette test must be."""

    tolerance: float = 20.0  # largest RGB distance from a palette entry that still counts as that entry
    min_fraction: float = 0.5  # of the pixels, in the winning palette
    max_pixels: int = 65536  # pixels looked at (a regular subsample of larger images)


def image_kind(value: Any, config: KindConfig = KindConfig()) -> str | None:
    """"depth", "gestalt", "ade" or None for an image member's bytes (or a decoded image / array)."""
    arr = _pixels(value)
    if arr is None:
        return None
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim == 2:
        return "depth" if arr.dtype.itemsize > 1 or arr.dtype.kind == "f" else None
    if arr.ndim != 3 or arr.shape[2] < 3 or arr.dtype != np.uint8:
        return None
    fractions = palette_fractions(arr[..., :3], config)
    best = max(fractions, key=fractions.get)
    return best if fractions[best] >= config.min_fraction else None


def palette_fractions(rgb: np.ndarray, config: KindConfig = KindConfig()) -> dict[str, float]:
    """The fraction of the pixels of an (H, W, 3) uint8 image that fall in each palette."""
    flat = rgb.reshape(-1, 3)
    if len(flat) > config.max_pixels:
        flat = flat[:: int(np.ceil(len(flat) / config.max_pixels))]
    codes, counts = np.unique(flat.astype(np.int32) @ np.array([1 << 16, 1 << 8, 1]), return_counts=True)
    colours = np.stack([codes >> 16, (codes >> 8) & 255, codes & 255], axis=1)
    palettes = {"gestalt": np.array(list(GESTALT.values()), float), "ade": np.array(list(ADE20K.values()), float)}
    table = np.concatenate(list(palettes.values()))
    owner = np.repeat(np.arange(len(palettes)), [len(p) for p in palettes.values()])
    dist = np.linalg.norm(colours[:, None, :].astype(float) - table[None], axis=2)  # (colours, entries)
    nearest = dist.argmin(axis=1)
    near = dist[np.arange(len(colours)), nearest] <= config.tolerance
    total = counts.sum()
    return {name: float(counts[near & (owner[nearest] == k)].sum() / total) for k, name in enumerate(palettes)}


def _pixels(value: Any) -> np.ndarray | None:
    """The pixel array of an image value: file bytes (PNG, JPEG, TIFF, ... or ``.npy``), a hub
    ``{"bytes": ...}``, a PIL image or an array; None when it is none of them."""
    from PIL import Image

    if isinstance(value, Mapping) and "bytes" in value:
        value = value["bytes"]
    if isinstance(value, np.ndarray):
        return value
    if isinstance(value, (bytes, bytearray, memoryview)):
        blob = bytes(value)
        if blob.startswith(b"\x93NUMPY"):
            return np.load(io.BytesIO(blob), allow_pickle=False)
        try:
            value = Image.open(io.BytesIO(blob))
            value.load()
        except Exception:
            return None
    if isinstance(value, Image.Image):
        if value.mode in ("P", "PA", "LA", "CMYK", "YCbCr"):
            value = value.convert("RGB")
        return np.asarray(value)
    return None
