"""Gestalt rasters as class images: one table lookup per pixel, then every colour mask, blob and
blob depth of a view is cheap.

``gestalt_classes(seg)`` gives each pixel the index of its colour in ``GESTALT_COLOURS`` (computed
once per image and kept while the image lives, ``image_cache``); ``colour_mask``, ``colour_blobs``
and ``blob_stats`` read it. Stage 1 (``candidates.py``: the vertex blobs), the stroke ends
(``lines.py``), the multi-view dots (``multiview.py``), the pair scores (``pairs.py``) and the depth
fusion's house mask (``fusion.py``) all use them.
"""
from __future__ import annotations

import threading
import weakref

import cv2
import numpy as np

from ..colors import GESTALT, GESTALT_EDGE_CLASSES, VERTEX_CLASSES

#: the distinct Gestalt colours; ``gestalt_classes`` indexes them
GESTALT_COLOURS: tuple[tuple[int, int, int], ...] = tuple(dict.fromkeys(tuple(c) for c in GESTALT.values()))
_COLOUR_INDEX: dict[tuple[int, int, int], int] = {c: i for i, c in enumerate(GESTALT_COLOURS)}
NO_CLASS = 255  #: ``gestalt_classes`` value of a colour not in ``GESTALT_COLOURS``
#: the thin or small classes (the vertex dots and the edge strokes), whose pixels ``class_pixels`` lists in one
#: pass over the image, so that their masks, blobs and strokes cost their own pixels, not the image's
SPARSE_CLASSES: tuple[str, ...] = VERTEX_CLASSES + GESTALT_EDGE_CLASSES
_SPARSE = np.zeros(256, dtype=bool)
_SPARSE[[_COLOUR_INDEX[tuple(GESTALT[name])] for name in SPARSE_CLASSES]] = True
_SPARSE_LUT = np.where(_SPARSE, 255, 0).astype(np.uint8)
_LUT: np.ndarray | None = None  # (2**24,) uint8: packed 0xRRGGBB -> colour index
_IMAGE_CACHE: dict[int, tuple[weakref.ref, dict]] = {}  # id(image) -> (image, its derived products)
_CACHE_LOCK = threading.Lock()


def _lut() -> np.ndarray:
    global _LUT
    if _LUT is None:
        lut = np.full(1 << 24, NO_CLASS, dtype=np.uint8)
        keys = np.array([(r << 16) | (g << 8) | b for r, g, b in GESTALT_COLOURS], dtype=np.int64)
        lut[keys] = np.arange(len(keys))
        _LUT = lut
    return _LUT


def image_cache(img: np.ndarray) -> dict | None:
    """A dict of products derived from the raster ``img``, kept while ``img`` lives (keyed by its
    identity; rasters are treated as immutable, as ``Scene``'s are); None if it cannot be kept."""
    key = id(img)
    hit = _IMAGE_CACHE.get(key)
    if hit is not None and hit[0]() is img:
        return hit[1]
    try:
        ref = weakref.ref(img, lambda _r, k=key: _IMAGE_CACHE.pop(k, None))
    except TypeError:  # no weak references to this object
        return None
    with _CACHE_LOCK:
        _IMAGE_CACHE[key] = (ref, {})
    return _IMAGE_CACHE[key][1]


def gestalt_classes(seg: np.ndarray) -> np.ndarray:
    """uint8 (H, W): per pixel of ``seg`` (H, W, 3) uint8 the index of its colour in
    ``GESTALT_COLOURS`` (``NO_CLASS`` for any other colour): one table lookup per pixel, computed
    once per image (``image_cache``), so every colour mask of a view is then one ``cv2.compare``."""
    cache = image_cache(seg)
    if cache is not None and "classes" in cache:
        return cache["classes"]
    packed = cv2.cvtColor(np.ascontiguousarray(seg), cv2.COLOR_RGB2BGRA).view(np.uint32)[..., 0]  # 0xAARRGGBB
    np.bitwise_and(packed, np.uint32(0xFFFFFF), out=packed)
    cls = np.take(_lut(), packed)
    cls.flags.writeable = False
    if cache is not None:
        cache["classes"] = cls
    return cls


def class_pixels(seg: np.ndarray, idx: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Rows and columns (int64, raster order) of the pixels of colour index ``idx`` in ``seg``, or None when ``idx``
    is not one of ``SPARSE_CLASSES``. The first call on an image lists every sparse class's pixels at once (one
    ``cv2.findNonZero`` over the image, kept in ``image_cache``)."""
    if not (0 <= idx < len(_SPARSE) and _SPARSE[idx]):
        return None
    cache = image_cache(seg)
    table = cache.get("sparse_pixels") if cache is not None else None
    if table is None:
        cls = gestalt_classes(seg)
        nz = cv2.findNonZero(cv2.LUT(cls, _SPARSE_LUT))  # x, y in raster order; None when empty
        nz = np.zeros((0, 2), np.int64) if nz is None else nz.reshape(-1, 2).astype(np.int64)
        xs, ys = nz[:, 0], nz[:, 1]
        c = cls[ys, xs]
        order = np.argsort(c, kind="stable")  # by class, raster order within each
        table = (ys[order], xs[order], np.searchsorted(c[order], np.arange(len(_SPARSE) + 1)))
        if cache is not None:
            cache["sparse_pixels"] = table
    ys, xs, bounds = table
    return ys[bounds[idx]:bounds[idx + 1]], xs[bounds[idx]:bounds[idx + 1]]


def subsampled_pixels(seg: np.ndarray, idx: int, f: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns (raster order) of the pixels of colour index ``idx`` in ``gestalt_classes(seg)[::f, ::f]``:
    from ``class_pixels`` for a sparse class, else from a pass over the subsampled class image."""
    pix = class_pixels(seg, idx)
    if pix is None:
        return np.nonzero(gestalt_classes(seg)[::f, ::f] == idx)
    ys, xs = pix
    if f > 1:
        on = (ys % f == 0) & (xs % f == 0)
        ys, xs = ys[on] // f, xs[on] // f
    return ys, xs


def pixel_crop(ys: np.ndarray, xs: np.ndarray, even: bool = False) -> tuple[np.ndarray, int, int]:
    """A uint8 mask (255 on the pixels ``ys``, ``xs``, which must not be empty) of their bounding box, and its
    corner (x0, y0); with ``even`` the corner is rounded down to even coordinates, so that ``cv2``'s block-based
    labelling sees the 2x2 blocks it sees in the whole image and numbers the components as it would there."""
    x0, y0 = int(xs.min()), int(ys.min())
    if even:
        x0, y0 = x0 & ~1, y0 & ~1
    crop = np.zeros((int(ys.max()) - y0 + 1, int(xs.max()) - x0 + 1), dtype=np.uint8)
    crop[ys - y0, xs - x0] = 255
    return crop, x0, y0


def colour_mask(seg: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    """uint8 (H, W) mask, 255 where ``seg`` (H, W, 3) has exactly colour ``rgb``, else 0.

    Gestalt colours are read off ``gestalt_classes`` (computed once per image); any other colour
    with ``cv2.inRange``. Both give the same mask.
    """
    idx = _COLOUR_INDEX.get(tuple(int(v) for v in rgb))
    if idx is None or seg.dtype != np.uint8 or seg.ndim != 3 or seg.shape[2] != 3:
        c = np.asarray(rgb, dtype=np.uint8)
        return cv2.inRange(np.ascontiguousarray(seg), c, c)
    return cv2.compare(gestalt_classes(seg), idx, cv2.CMP_EQ)


#: ``colour_blobs`` labels a class from its pixels when they fill at most 1 / this of their bounding box (beyond,
#: cv2's pass over the box costs less than the rounds of ``pixel_components``)
_SPARSE_SHARE = 32


def pixel_components(ys: np.ndarray, xs: np.ndarray, x0: int, y0: int, max_rounds: int = 32
                     ) -> tuple[int, np.ndarray] | None:
    """8-connected components of the distinct pixels ``ys``, ``xs``: their count plus one (the background, as
    ``cv2.connectedComponents`` counts) and each pixel's label (1..), numbered as ``cv2.connectedComponents``
    numbers them in a mask of these pixels whose corner is ``(x0, y0)``: by the first 2x2 block of the mask (in
    raster order of the blocks) that each component touches (cv2 labels 8-connected components block by block,
    and the pixels of a 2x2 block are all neighbours). The neighbours are found among the pixels themselves
    (sorted keys) and joined by rounds of min-label hooking and pointer jumping, so the cost is the pixels', not
    the mask's area, for compact blobs (the vertex dots); None after ``max_rounds`` rounds (long strokes: cv2's
    pass over the box is cheaper there)."""
    n = len(ys)
    if n == 0:
        return 1, np.zeros(0, np.int64)
    ys, xs = np.asarray(ys, np.int64), np.asarray(xs, np.int64)
    stride = int(xs.max()) + 3  # a guard column: x - 1 and x + 1 never wrap to another row
    key = ys * stride + (xs + 1)
    order = np.argsort(key, kind="stable")
    key = key[order]
    src, dst = [], []
    for off in (1, stride - 1, stride, stride + 1):  # right, down-left, down, down-right
        q = key + off
        pos = np.minimum(np.searchsorted(key, q), n - 1)
        hit = key[pos] == q
        src.append(np.flatnonzero(hit))
        dst.append(pos[hit])
    src, dst = np.concatenate(src), np.concatenate(dst)
    root = np.arange(n)  # each pixel's smallest known pixel of its component: hook along edges, then jump
    for _ in range(max_rounds):
        low = np.minimum(root[src], root[dst])
        nxt = root.copy()
        np.minimum.at(nxt, src, low)
        np.minimum.at(nxt, dst, low)
        nxt = nxt[nxt]
        if np.array_equal(nxt, root):
            break
        root = nxt
    else:
        return None
    heads, comp = np.unique(root, return_inverse=True)
    n_comp = len(heads)
    ys_s, xs_s = ys[order], xs[order]
    blocks_per_row = (int(xs.max()) - x0) // 2 + 1
    block = ((ys_s - y0) // 2) * blocks_per_row + (xs_s - x0) // 2
    first = np.full(n_comp, np.iinfo(np.int64).max)
    np.minimum.at(first, comp, block)
    rank = np.empty(n_comp, np.int64)
    rank[np.argsort(first)] = np.arange(n_comp)  # a block lies in one component: the firsts are distinct
    labels = np.empty(n, np.int64)
    labels[order] = rank[comp] + 1
    return n_comp + 1, labels


def _pixel_blob_stats(ys: np.ndarray, xs: np.ndarray, labels: np.ndarray, n: int
                      ) -> tuple[np.ndarray, np.ndarray] | None:
    """``cv2.connectedComponentsWithStats``' stats (n, 5) int32 and centroids (n, 2) of the pixels' bounding-box mask
    labelled ``labels`` (``pixel_components``), in image coordinates (the box's corner added after, as
    ``colour_blobs`` does to cv2's); None when the box has no background pixel (cv2's row 0 then is not defined
    here)."""
    x0, y0 = int(xs.min()), int(ys.min())
    cw, ch = int(xs.max()) - x0 + 1, int(ys.max()) - y0 + 1
    bg = cw * ch - len(ys)
    if bg <= 0:
        return None
    lx, ly = xs - x0, ys - y0
    order = np.argsort(labels, kind="stable")
    lab_s = labels[order]
    starts = np.searchsorted(lab_s, np.arange(1, n))
    area = np.diff(np.append(starts, len(lab_s)))
    xo, yo = lx[order], ly[order]
    stats = np.zeros((n, 5), np.int32)
    xmin, ymin = np.minimum.reduceat(xo, starts), np.minimum.reduceat(yo, starts)
    stats[1:, 0], stats[1:, 1] = xmin, ymin
    stats[1:, 2] = np.maximum.reduceat(xo, starts) - xmin + 1
    stats[1:, 3] = np.maximum.reduceat(yo, starts) - ymin + 1
    stats[1:, 4] = area
    sx, sy = np.add.reduceat(xo, starts), np.add.reduceat(yo, starts)
    cents = np.zeros((n, 2))
    cents[1:, 0] = sx / area
    cents[1:, 1] = sy / area
    # the background: the box's pixels not in a blob
    cols = np.flatnonzero(np.bincount(lx, minlength=cw) < ch)
    rows = np.flatnonzero(np.bincount(ly, minlength=ch) < cw)
    stats[0] = (cols[0], rows[0], cols[-1] - cols[0] + 1, rows[-1] - rows[0] + 1, bg)
    cents[0, 0] = (ch * (cw * (cw - 1) // 2) - int(lx.sum())) / bg
    cents[0, 1] = (cw * (ch * (ch - 1) // 2) - int(ly.sum())) / bg
    stats[:, 0] += x0
    stats[:, 1] += y0
    return stats, cents + [x0, y0]


def colour_blobs(seg: np.ndarray, rgb: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """8-connected blobs of colour ``rgb`` in ``seg`` (H, W, 3).

    Returns the label image (H, W) int32 (0 = no blob), ``cv2`` stats (n, 5: x, y, w, h, area)
    and centroids (n, 2) in image coordinates, row 0 being the background. A sparse class whose
    pixels fill little of their bounding box (``_SPARSE_SHARE``) is labelled from its own pixels
    (``pixel_components``: cv2's labels, stats and centroids of that box, at the pixels' cost); any
    other colour by ``cv2`` on its bounding box.
    """
    h, w = seg.shape[:2]
    lab = np.zeros((h, w), dtype=np.int32)
    pix = class_pixels(seg, _COLOUR_INDEX.get(tuple(int(v) for v in rgb), -1)) \
        if seg.dtype == np.uint8 and seg.ndim == 3 and seg.shape[2] == 3 else None
    done = None
    if pix is not None and len(pix[0]) and len(pix[0]) * _SPARSE_SHARE <= \
            (int(pix[1].max()) - int(pix[1].min()) + 1) * (int(pix[0].max()) - int(pix[0].min()) + 1):
        ys, xs = pix  # a few pixels in a large box (dots): labelled from the pixels, at their cost
        found = pixel_components(ys, xs, int(xs.min()), int(ys.min()))
        done = _pixel_blob_stats(ys, xs, found[1], found[0]) if found is not None else None
        if done is not None:
            lab[ys, xs] = found[1]
    if done is not None:
        stats, cents = done
    else:
        if pix is not None:
            box = pixel_crop(*pix) if len(pix[0]) else None
        else:
            full = colour_mask(seg, rgb)
            bx, by, bw, bh = cv2.boundingRect(full)
            box = (full[by:by + bh, bx:bx + bw], bx, by) if bw and bh else None
        if box is None:
            stats, cents = np.zeros((1, 5), np.int32), np.zeros((1, 2))
        else:
            mask, bx, by = box
            bh, bw = mask.shape
            _n, crop, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
            lab[by:by + bh, bx:bx + bw] = crop
            stats = stats.copy()
            stats[:, 0] += bx
            stats[:, 1] += by
            cents = cents + [bx, by]
    cache = image_cache(seg)
    if cache is not None:
        cache[("blob_stats", tuple(int(v) for v in rgb))] = (stats, cents)
    return lab, stats, cents


def blob_stats(seg: np.ndarray, rgb: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``colour_blobs(seg, rgb)``'s stats and centroids, without the label image (reused from an
    earlier ``colour_blobs`` call on the same image when there was one)."""
    cache = image_cache(seg)
    hit = cache.get(("blob_stats", tuple(int(v) for v in rgb))) if cache is not None else None
    if hit is not None:
        return hit
    _lab, stats, cents = colour_blobs(seg, rgb)
    return stats, cents


def blob_depths(depth: np.ndarray, stats: np.ndarray, grow: int, percentile: float) -> np.ndarray:
    """Per blob (stats rows), ``percentile`` of the valid (> 0) depths in its box grown by ``grow`` px; 0 if none.

    Every box's pixels are gathered at once and sorted by blob, then by depth; each blob's percentile is
    ``np.percentile``'s linear rule worked out on its sorted depths (the same index, weight and interpolation
    in the depths' dtype), so the values are those of ``np.percentile`` on each box's valid depths."""
    h, w = depth.shape
    n = len(stats)
    out = np.zeros(n)
    if n == 0:
        return out
    st = np.asarray(stats, dtype=np.int64)
    x0, y0 = np.maximum(st[:, 0] - grow, 0), np.maximum(st[:, 1] - grow, 0)
    bw = np.maximum(np.minimum(st[:, 0] + st[:, 2] + grow, w) - x0, 0)
    bh = np.maximum(np.minimum(st[:, 1] + st[:, 3] + grow, h) - y0, 0)
    size = bw * bh
    blob = np.repeat(np.arange(n), size)
    k = np.arange(len(blob)) - np.repeat(np.cumsum(size) - size, size)
    wb = bw[blob]
    vals = depth[y0[blob] + k // wb, x0[blob] + k % wb]
    valid = vals > 0
    vals, blob = vals[valid], blob[valid]
    vals = vals[np.lexsort((vals, blob))]  # blob-major (blob ids were ascending), ascending depth within
    count = np.bincount(blob, minlength=n)
    has = np.flatnonzero(count)
    if not len(has):
        return out
    cnt = count[has]
    start = (np.cumsum(count) - count)[has]
    vi = (cnt - 1) * np.true_divide(percentile, 100)  # np.percentile's "linear" virtual index
    prev = np.floor(vi)
    top = vi >= cnt - 1  # at or past the last value: the last value, weight from index -1 (as numpy)
    gamma = vi - np.where(top, -1.0, prev)
    i_prev = np.where(top, cnt - 1, prev.astype(np.int64))
    i_next = np.where(top, cnt - 1, prev.astype(np.int64) + 1)
    a, b = vals[start + i_prev], vals[start + i_next]
    g = gamma.astype(vals.dtype)
    diff = b - a
    res = a + diff * g
    hi = gamma >= 0.5
    res[hi] = (b - diff * (1 - gamma).astype(vals.dtype))[hi]
    out[has] = res
    return out
