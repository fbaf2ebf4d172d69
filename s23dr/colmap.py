"""A zipped COLMAP sparse model (``cameras``, ``images``, ``points3D``; binary or text) read with numpy.

It gives what ``pycolmap.Reconstruction`` gives for the same files, bit for bit and in the same
order: the images and points in the iteration order of pycolmap's maps, the poses as pycolmap's
rotation matrices, the intrinsics as its calibration matrices, both column-major as pycolmap's
(Eigen's) arrays are: the layout decides the summation order of some products downstream. It reads no per-point Python
objects: the binary point records are found by a vectorised scan, the text tokens by byte masks.

Anything it does not cover (rig and frame files, camera models outside ``CAMERA_MODELS``, a model
whose tracks disagree with its images' observations, malformed files) raises ``Unsupported``; the
caller then reads the model with pycolmap.

Order: pycolmap keeps images and points in ``std::unordered_map``s filled in file order. With
libstdc++ and integer keys (identity hash), inserting one at a time grows the table through the
bucket counts ``_BUCKETS``; a rehash to ``B`` buckets walks the old list and puts each element at
the front of its bucket's run, a bucket seen for the first time at the front of the list, and an
insertion does the same. So after the elements ``S`` (the list before the last rehash, then the
insertions since), the list holds the buckets (``key % B``) in the reverse order of their first
element in ``S``, each bucket's elements in reverse ``S`` order (``hash_order``).
"""
from __future__ import annotations

import io
import struct
import zipfile
from dataclasses import dataclass

import numpy as np

from .geometry import Camera

#: name -> (binary model id, focal-length parameters, extra parameters after the principal point)
CAMERA_MODELS: dict[str, tuple[int, int, int]] = {
    "SIMPLE_PINHOLE": (0, 1, 0), "PINHOLE": (1, 2, 0), "SIMPLE_RADIAL": (2, 1, 1), "RADIAL": (3, 1, 2),
    "OPENCV": (4, 2, 4), "OPENCV_FISHEYE": (5, 2, 4), "FULL_OPENCV": (6, 2, 8),
}
_MODEL_OF_ID = {v[0]: (k, v[1], v[2]) for k, v in CAMERA_MODELS.items()}

#: the bucket counts of a libstdc++ ``std::unordered_map`` filled one element at a time: 13 at
#: the first insertion, then at each insertion past the bucket count (max load factor 1) the
#: first prime of libstdc++'s ``__prime_list`` at or above twice the count
_BUCKETS: tuple[int, ...] = (
    13, 29, 59, 127, 257, 541, 1109, 2357, 5087, 10273, 20753, 42043, 85229, 172933, 351061, 712697,
    1447153, 2938679, 5967347, 12117689, 24607243, 49969847, 101473717, 206062531, 418451333,
    849749479, 1725587117, 3504151727,
)
_INVALID_ID = np.uint64(2**64 - 1)  # COLMAP's kInvalidPoint3DId


class Unsupported(ValueError):
    """A model this reader does not cover (read it with pycolmap instead)."""


@dataclass(frozen=True)
class Model:
    """A sparse model: per image name (in pycolmap's order) its camera and the ids of the 3D points
    its 2D points observe (in 2D-point order); the points' ids, xyz (N, 3) and rgb (N, 3) uint8 in
    pycolmap's order."""

    images: dict[str, tuple[Camera, np.ndarray]]
    ids: np.ndarray
    xyz: np.ndarray
    rgb: np.ndarray


def hash_order(keys: np.ndarray) -> np.ndarray:
    """Indices into ``keys`` (distinct non-negative integers, in insertion order) in the iteration
    order of a libstdc++ ``std::unordered_map`` they were inserted into one by one."""
    keys = np.asarray(keys, dtype=np.int64)
    n = len(keys)
    if n > _BUCKETS[-1]:
        raise Unsupported(f"{n} elements: past the bucket table")
    order = np.zeros(0, dtype=np.int64)
    start = 0
    for k, buckets in enumerate(_BUCKETS):
        stop = min(n, _BUCKETS[k]) if k + 1 < len(_BUCKETS) else n
        if start >= n:
            break
        seq = np.concatenate([order, np.arange(start, stop)])
        bucket = keys[seq] % buckets
        pos = np.arange(len(seq))
        first = np.zeros(buckets, dtype=np.int64)
        used, first_pos = np.unique(bucket, return_index=True)
        first[used] = first_pos
        order = seq[np.lexsort((-pos, -first[bucket]))]
        start = stop
    return order


def rotation_matrix(qvec: np.ndarray) -> np.ndarray:
    """The rotation of a unit quaternion ``(w, x, y, z)``, computed as Eigen's ``toRotationMatrix``."""
    w, x, y, z = (float(v) for v in qvec)
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    return np.array([[1.0 - (tyy + tzz), txy - twz, txz + twy],
                     [txy + twz, 1.0 - (txx + tzz), tyz - twx],
                     [txz - twy, tyz + twx, 1.0 - (txx + tyy)]], dtype=np.float64, order="F")


def _camera(model: str, width: int, height: int, params: list[float]) -> tuple[np.ndarray, int, int]:
    if model not in CAMERA_MODELS:
        raise Unsupported(f"camera model {model}")
    _, n_focal, n_extra = CAMERA_MODELS[model]
    if len(params) != n_focal + 2 + n_extra:
        raise Unsupported(f"{model} with {len(params)} parameters")
    fx, fy = (params[0], params[0]) if n_focal == 1 else (params[0], params[1])
    cx, cy = params[n_focal], params[n_focal + 1]
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64, order="F")
    return K, int(width), int(height)


def _finish(cams: dict[int, tuple[np.ndarray, int, int]], image_rows: list[tuple[int, str, int, np.ndarray,
            np.ndarray, np.ndarray]], ids: np.ndarray, xyz: np.ndarray, rgb: np.ndarray) -> Model:
    """The model in pycolmap's order from the images' rows ``(id, name, camera id, qvec, tvec, point ids)``
    and the points in file order."""
    if len({r[0] for r in image_rows}) != len(image_rows) or len(np.unique(ids)) != len(ids):
        raise Unsupported("repeated image or point ids")
    images = {}
    for k in hash_order(np.array([r[0] for r in image_rows], dtype=np.int64)):
        _, name, cam_id, qvec, tvec, point_ids = image_rows[k]
        if cam_id not in cams or name in images:
            raise Unsupported(f"image {name!r}: unknown camera {cam_id} or repeated name")
        K, width, height = cams[cam_id]
        images[name] = (Camera(K, rotation_matrix(qvec), np.array(tvec, dtype=np.float64), width, height), point_ids)
    order = hash_order(ids)
    return Model(images, ids[order], xyz[order], rgb[order])


# --------------------------------------------------------------------------- binary


def _read_binary(files: dict[str, bytes]) -> Model:
    cams: dict[int, tuple[np.ndarray, int, int]] = {}
    data = files["cameras.bin"]
    (n,), off = struct.unpack_from("<Q", data, 0), 8
    for _ in range(n):
        cam_id, model_id, width, height = struct.unpack_from("<IiQQ", data, off)
        off += 24
        if model_id not in _MODEL_OF_ID:
            raise Unsupported(f"camera model id {model_id}")
        name, n_focal, n_extra = _MODEL_OF_ID[model_id]
        k = n_focal + 2 + n_extra
        cams[cam_id] = _camera(name, width, height, list(struct.unpack_from(f"<{k}d", data, off)))
        off += 8 * k

    rows = []
    data = files["images.bin"]
    (n,), off = struct.unpack_from("<Q", data, 0), 8
    rec = np.dtype([("xy", "<f8", 2), ("id", "<u8")])
    for _ in range(n):
        image_id, *pose = struct.unpack_from("<I7d", data, off)
        (cam_id,) = struct.unpack_from("<I", data, off + 60)
        end = data.index(b"\0", off + 64)
        name = data[off + 64:end].decode()
        (n2d,) = struct.unpack_from("<Q", data, end + 1)
        obs = np.frombuffer(data, dtype=rec, count=n2d, offset=end + 9)["id"]
        rows.append((image_id, name, cam_id, np.array(pose[:4]), np.array(pose[4:]),
                     obs[obs != _INVALID_ID].astype(np.int64)))
        off = end + 9 + 24 * n2d

    ids, xyz, rgb = _points_binary(files["points3D.bin"], rows)
    return _finish(cams, rows, ids, xyz, rgb)


def _points_binary(data: bytes, rows: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The point records of ``points3D.bin`` (id u64, xyz 3 f64, rgb 3 u8, error f64, track length
    u64, track (u32, u32) each), found without walking them one by one: a record starts at an
    offset where the u64 is the id of an observed point and the u64 43 bytes on is that point's
    number of observations; the records found must tile the file."""
    (n,) = struct.unpack_from("<Q", data, 0)
    obs = np.concatenate([r[5] for r in rows] + [np.zeros(0, np.int64)])
    uid, count = np.unique(obs, return_counts=True)
    if len(uid) != n:
        raise Unsupported(f"{n} points, {len(uid)} observed")
    if n == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    size = len(data)
    m = size - 58  # the offsets 8 .. size - 51 where a record could start

    def at(shift: int, dtype: str) -> np.ndarray:  # the value ``shift`` bytes past every such offset
        return np.ndarray((m,), dtype=dtype, buffer=data, offset=8 + shift, strides=(1,))

    if m <= 0:
        raise Unsupported("points3D.bin too short")
    head = at(0, "<u8")
    cand = np.flatnonzero((head >= np.uint64(uid[0])) & (head <= np.uint64(uid[-1])))
    vals = head[cand].astype(np.int64)
    pos = np.minimum(np.searchsorted(uid, vals), n - 1)
    ok = uid[pos] == vals
    cand, pos = cand[ok], pos[ok]
    track = at(43, "<u8")[cand].astype(np.int64)
    ok = track == count[pos]
    cand, pos, track = cand[ok], pos[ok], track[ok]
    nxt = cand + 51 + 8 * track
    if len(cand) != n or cand[0] != 0 or nxt[-1] != m + 50 or np.any(nxt[:-1] != cand[1:]):
        raise Unsupported("point records do not tile points3D.bin")
    xyz = np.stack([at(8 + 8 * j, "<f8")[cand] for j in range(3)], axis=1)
    rgb = np.stack([at(32 + j, "u1")[cand] for j in range(3)], axis=1)
    return uid[pos], xyz, rgb


# --------------------------------------------------------------------------- text

_WHITE = np.zeros(256, dtype=bool)
_WHITE[[9, 10, 11, 12, 13, 32]] = True


def _tokens(buf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end offsets of the whitespace-separated tokens of ``buf`` (uint8)."""
    word = ~_WHITE[buf]
    edge = np.diff(np.concatenate([[False], word, [False]]).view(np.int8))
    return np.flatnonzero(edge == 1), np.flatnonzero(edge == -1)


def _parse(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, dtype: type) -> np.ndarray:
    """The tokens ``buf[starts[i]:ends[i]]`` as numbers, by numpy's string conversion (for float64
    the nearest float64 to each decimal, as ``float(token)`` and COLMAP's stream reader give)."""
    if len(starts) == 0:
        return np.zeros(0, dtype=dtype)
    width = int((ends - starts).max())
    if width > 40:
        raise Unsupported("a token longer than 40 characters")
    rows = np.lib.stride_tricks.sliding_window_view(np.concatenate([buf, np.zeros(width, np.uint8)]), width)
    chars = rows[starts]
    chars[np.arange(width) >= (ends - starts)[:, None]] = 0
    try:
        return chars.view(f"S{width}").ravel().astype(dtype)
    except ValueError as exc:
        raise Unsupported(f"a token is not a number: {exc}") from exc


def _ints(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Tokens of an optional ``-`` and at most 18 decimal digits as int64, digit column by digit
    column from the right."""
    size = ends - starts
    if len(size) == 0:
        return np.zeros(0, dtype=np.int64)
    if size.min() < 1 or size.max() > 18:
        raise Unsupported("an integer token of more than 18 characters")
    neg = buf[starts] == ord("-")
    value = np.zeros(len(starts), dtype=np.int64)
    bad = neg & (size == 1)
    for k in range(int(size.max())):
        on = k < size - neg
        d = buf[np.maximum(ends - 1 - k, 0)].astype(np.int64) - ord("0")
        bad |= on & ((d < 0) | (d > 9))
        value += np.where(on, d, 0) * 10**k
    if bad.any():
        raise Unsupported("a token that is not an integer")
    return np.where(neg, -value, value)


def _lines(text: bytes) -> list[bytes]:
    return [line.strip() for line in text.split(b"\n")]


def _read_text(files: dict[str, bytes]) -> Model:
    cams: dict[int, tuple[np.ndarray, int, int]] = {}
    for line in _lines(files["cameras.txt"]):
        if not line or line.startswith(b"#"):
            continue
        f = line.split()
        cams[int(f[0])] = _camera(f[1].decode(), int(f[2]), int(f[3]), [float(v) for v in f[4:]])

    rows = []
    lines = _lines(files["images.txt"])
    k = 0
    while k < len(lines):
        line = lines[k]
        k += 1
        if not line or line.startswith(b"#"):
            continue
        f = line.split()
        if len(f) < 10 or k >= len(lines):
            raise Unsupported("an image line without its points line")
        pts = np.frombuffer(lines[k], dtype=np.uint8)
        k += 1
        s, e = _tokens(pts)
        if len(s) % 3:
            raise Unsupported("a points line whose tokens are not (x, y, id) triples")
        obs = _ints(pts, s[2::3], e[2::3])
        rows.append((int(f[0]), f[9].decode(), int(f[8]), np.array([float(v) for v in f[1:5]]),
                     np.array([float(v) for v in f[5:8]]), obs[obs != -1]))

    ids, xyz, rgb = _points_text(np.frombuffer(files["points3D.txt"], dtype=np.uint8))
    return _finish(cams, rows, ids, xyz, rgb)


def _points_text(buf: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ids, xyz and rgb of the point lines of ``points3D.txt`` (``ID X Y Z R G B ERROR`` then the
    track's ``IMAGE_ID POINT2D_IDX`` pairs), in file order."""
    s, e = _tokens(buf)
    line = np.searchsorted(np.flatnonzero(buf == 10), s)  # the line of each token
    head = np.flatnonzero(np.concatenate([[True], line[1:] != line[:-1]]))[: len(s)]
    n_tok = np.diff(np.concatenate([head, [len(s)]]))
    data = buf[s[head]] != ord("#")  # the lines that are not comments, by their first token
    head, n_tok = head[data], n_tok[data]
    if np.any(n_tok < 8) or np.any((n_tok - 8) % 2):
        raise Unsupported("a points3D line that is not id, xyz, rgb, error and (image, point) pairs")
    xyz_tok, rgb_tok = np.add.outer(head, [1, 2, 3]).ravel(), np.add.outer(head, [4, 5, 6]).ravel()
    ids = _ints(buf, s[head], e[head])
    xyz = _parse(buf, s[xyz_tok], e[xyz_tok], np.float64).reshape(-1, 3)
    rgb = (_ints(buf, s[rgb_tok], e[rgb_tok]) & 255).astype(np.uint8).reshape(-1, 3)
    return ids, xyz, rgb


def read_zip(blob: bytes) -> Model:
    """The model in a ZIP's ``cameras``/``images``/``points3D`` files (``.bin`` or ``.txt``, in any folder)."""
    with zipfile.ZipFile(io.BytesIO(bytes(blob))) as zf:
        names = [n for n in zf.namelist() if not n.endswith("/")]
        for ext, reader in (("bin", _read_binary), ("txt", _read_text)):
            cams = sorted(n for n in names if n.rsplit("/", 1)[-1] == f"cameras.{ext}")
            if not cams:
                continue
            folder = cams[0][: -len(f"cameras.{ext}")]
            if any(n.startswith(folder) and n[len(folder):] in (f"rigs.{ext}", f"frames.{ext}") for n in names):
                raise Unsupported("a model with rigs or frames")
            files = {}
            for part in ("cameras", "images", "points3D"):
                if f"{folder}{part}.{ext}" not in names:
                    raise Unsupported(f"no {part}.{ext} beside cameras.{ext}")
                files[f"{part}.{ext}"] = zf.read(f"{folder}{part}.{ext}")
            try:
                return reader(files)
            except (struct.error, IndexError, UnicodeDecodeError, ValueError) as exc:
                if isinstance(exc, Unsupported):
                    raise
                raise Unsupported(f"malformed {ext} model: {exc!r}") from exc
    raise Unsupported("no cameras.bin or cameras.txt in the ZIP")
