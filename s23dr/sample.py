"""The canonical HoHo row and the typed ``Scene`` every method works on.

A *row* is exactly a decoded hub row (``docs/hoho_format.md`` §1): per-view lists
``image_ids``, ``gestalt``, ``ade``, ``depth``, ``K``, ``R``, ``t``; a zipped COLMAP model
(``colmap_binary`` in 2025, ``colmap`` text in 2026 with ``pose_only_in_colmap``) and the GT
wireframe ``wf_vertices``/``wf_edges``/``wf_classifications`` when present.

``Scene.from_row`` is the only place that touches bytes and PIL images. An image may also be
its file's bytes (rows read with ``s23dr.data.load(..., encoded=True)``): it is decoded here,
in the process that predicts the row, and encoded depth is brought to millimetres by the data
layer's rule. All per-view rasters
are brought to the size of the view's COLMAP camera, so pixel coordinates of every modality
and of both camera sets agree.
"""
from __future__ import annotations

import io
import logging
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import cv2
import numpy as np
from PIL import Image

from . import colmap
from .arrays import unique_sorted
from .depth import depth_mm
from .geometry import Camera, up_from_cameras

log = logging.getLogger(__name__)

PER_VIEW_KEYS: tuple[str, ...] = ("image_ids", "gestalt", "ade", "depth", "K", "R", "t")


class SceneError(ValueError):
    """A row that cannot be turned into a Scene; the message names the scene and the problem."""

    def __init__(self, order_id: str, problem: str):
        super().__init__(f"scene {order_id!r}: {problem}")
        self.order_id = order_id
        self.problem = problem


@dataclass(frozen=True)
class Wireframe:
    """A 3D wireframe: vertices (N, 3) metres, edges (M, 2) indices, optional edge classes (M,)."""

    vertices: np.ndarray
    edges: np.ndarray
    classes: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "vertices", np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3))
        object.__setattr__(self, "edges", np.asarray(self.edges, dtype=np.int64).reshape(-1, 2))
        if self.classes is not None:
            object.__setattr__(self, "classes", np.asarray(self.classes, dtype=np.int64).reshape(-1))

    @classmethod
    def empty(cls) -> "Wireframe":
        """The competition's "empty solution": two vertices at the origin and the edge (0, 1)."""
        return cls(np.zeros((2, 3)), np.array([[0, 1]]), np.zeros(1, dtype=np.int64))

    @property
    def is_empty(self) -> bool:
        """True for no edges, or the empty solution (all vertices at the origin)."""
        return len(self.edges) == 0 or not np.any(self.vertices)

    def to_row(self) -> dict[str, list]:
        """Submission columns ``wf_vertices``, ``wf_edges``, ``wf_classifications``."""
        classes = self.classes if self.classes is not None else np.zeros(len(self.edges), dtype=np.int64)
        return {
            "wf_vertices": self.vertices.tolist(),
            "wf_edges": self.edges.tolist(),
            "wf_classifications": classes.tolist(),
        }


@dataclass(frozen=True)
class Points:
    """The COLMAP sparse point cloud: xyz (N, 3), rgb (N, 3) uint8, COLMAP ids (N,), track lengths (N,)."""

    xyz: np.ndarray
    rgb: np.ndarray
    ids: np.ndarray
    track_len: np.ndarray

    def __len__(self) -> int:
        return len(self.xyz)


@dataclass(frozen=True)
class View:
    """One view: rasters at the COLMAP camera's size, both camera sets, the points it observes."""

    image_id: str
    gestalt: np.ndarray  # (H, W, 3) uint8
    ade: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 = invalid
    colmap: Camera  # the COLMAP estimate of this view
    bpo: Camera | None  # the BPO camera (row K/R/t); None for pose-only views
    point_idx: np.ndarray  # indices into Scene.points of the points this image observes

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` shared by all rasters and cameras of this view."""
        return self.colmap.width, self.colmap.height


@dataclass(frozen=True)
class Scene:
    """Typed numpy form of one HoHo row."""

    order_id: str
    views: list[View]
    points: Points
    up: np.ndarray  # unit world up vector (estimated from the cameras)
    variant: str  # "2025" (binary COLMAP) or "2026" (text COLMAP)
    gt: Wireframe | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_row(cls, row: Mapping[str, Any]) -> "Scene":
        """Decode a canonical row; raises ``SceneError`` for malformed rows."""
        return _scene_from_row(row)


# --------------------------------------------------------------------------- decoding

def _scene_from_row(row: Mapping[str, Any]) -> Scene:
    order_id = str(row.get("order_id", "<no order_id>"))
    if "__error__" in row:  # a sample s23dr.data could not decode (an error row)
        raise SceneError(order_id, str(row["__error__"]))

    def fail(problem: str) -> SceneError:
        return SceneError(order_id, problem)

    missing = [k for k in PER_VIEW_KEYS if k not in row]
    if missing:
        raise fail(f"missing keys {missing}")
    bad = [k for k in PER_VIEW_KEYS if not isinstance(row[k], (list, tuple, np.ndarray))]
    if bad:
        raise fail(f"per-view keys {bad} are not lists")
    n = len(row["image_ids"])
    if n == 0:
        raise fail("no views")
    lengths = {k: len(row[k]) for k in PER_VIEW_KEYS}
    pose_only = row.get("pose_only_in_colmap")
    if pose_only is not None and not isinstance(pose_only, (list, tuple, np.ndarray)):
        raise fail("'pose_only_in_colmap' is not a list")
    if pose_only is not None:
        lengths["pose_only_in_colmap"] = len(pose_only)
    if len(set(lengths.values())) != 1:
        raise fail(f"per-view lists have different lengths {lengths}")
    pose_only = [bool(p) for p in pose_only] if pose_only is not None else [False] * n

    if "colmap_binary" in row and row["colmap_binary"] is not None:
        variant, blob = "2025", row["colmap_binary"]
    elif "colmap" in row and row["colmap"] is not None:
        variant, blob = "2026", row["colmap"]
    else:
        raise fail("no COLMAP model (neither 'colmap_binary' nor 'colmap')")
    # the images decode in a thread while the model is read (cv2's inflate releases the GIL)
    with ThreadPoolExecutor(1) as pool:
        decoding = pool.submit(_decode_files, [row["gestalt"], row["ade"], row["depth"]])
        try:
            images, points = read_colmap_zip(blob)
        except Exception as exc:  # corrupt zip, unreadable model
            raise fail(f"cannot read the COLMAP model: {exc}") from exc
    try:
        gestalts, ades, depth_files = decoding.result()
    except Exception as exc:  # each view's image is decoded again below, for the error message
        gestalts, ades, depth_files = row["gestalt"], row["ade"], row["depth"]
        log.debug("scene %s: threaded decode failed (%r), decoding view by view", order_id, exc)
    try:
        depths = _depth_views(depth_files, row.get("__depth_unit__"))
    except Exception as exc:
        raise fail(f"cannot decode the depth images: {exc}") from exc
    id_to_idx = _index_of(points.ids)
    views: list[View] = []
    for i in range(n):
        image_id = str(row["image_ids"][i])
        cim = _match_image(images, image_id)
        if cim is None:
            raise fail(f"image id {image_id!r} (view {i}) is not in the COLMAP model")
        colmap_cam = cim["camera"]
        if not all(np.isfinite(a).all() for a in (colmap_cam.K, colmap_cam.R, colmap_cam.t)):
            raise fail(f"view {i}: non-finite COLMAP camera")
        bpo = None
        if not pose_only[i]:
            K, R, t = (np.asarray(row[k][i], dtype=np.float64) for k in ("K", "R", "t"))
            if K.shape != (3, 3) or R.shape != (3, 3) or t.size != 3:
                raise fail(f"view {i}: camera shapes K{K.shape} R{R.shape} t{t.shape}")
            if not (np.isfinite(K).all() and np.isfinite(R).all() and np.isfinite(t).all()):
                raise fail(f"view {i}: non-finite BPO camera")
            if np.any(K):
                bpo = _bpo_camera(K, R, t.reshape(3), colmap_cam.width, colmap_cam.height)
        try:
            size = colmap_cam.size
            gestalt = _rgb(gestalts[i], size, cv2.INTER_NEAREST)
            ade = _rgb(ades[i], size, cv2.INTER_NEAREST)
            depth = _depth(depths[i], size)
        except Exception as exc:
            raise fail(f"view {i}: cannot decode images: {exc}") from exc
        obs = cim["point_ids"]
        point_idx = id_to_idx(obs)
        views.append(View(image_id, gestalt, ade, depth, colmap_cam, bpo, point_idx))

    up = up_from_cameras(np.stack([v.colmap.R for v in views]))
    gt = None
    if row.get("wf_vertices") is not None and row.get("wf_edges") is not None:
        try:
            gt = Wireframe(row["wf_vertices"], row["wf_edges"], row.get("wf_classifications"))
        except ValueError as exc:
            raise fail(f"bad GT wireframe: {exc}") from exc
        if len(gt.edges) and (gt.edges.min() < 0 or gt.edges.max() >= len(gt.vertices)):
            raise fail("GT wireframe edge index out of range")
        if len(gt.edges) and np.any(np.asarray(row["wf_edges"], dtype=np.float64).reshape(-1, 2) != gt.edges):
            raise fail("GT wireframe edge indices are not whole numbers")
        if gt.classes is not None and len(gt.classes) != len(gt.edges):
            raise fail(f"{len(gt.classes)} edge classes for {len(gt.edges)} GT edges")
    return Scene(order_id, views, points, up, variant, gt)


def _match_image(images: dict[str, dict[str, Any]], image_id: str) -> dict[str, Any] | None:
    """The COLMAP image of ``image_id``: exact name or file stem first, else the substring rule."""
    for name, im in images.items():
        if name == image_id or Path(name).stem == image_id:
            return im
    hits = [im for name, im in images.items() if image_id in name]
    return hits[0] if hits else None


def _bpo_camera(K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int, height: int) -> Camera:
    """BPO camera expressed at the view size; its native size is about (2 cx, 2 cy)."""
    native_w, native_h = 2.0 * K[0, 2], 2.0 * K[1, 2]
    cam = Camera(K, R, t, width, height)
    if native_w > 0 and native_h > 0 and (abs(native_w / width - 1) > 0.05 or abs(native_h / height - 1) > 0.05):
        cam = Camera(K, R, t, int(round(native_w)), int(round(native_h))).resized(width, height)
    return cam


def _index_of(ids: np.ndarray):
    order = np.argsort(ids)
    sorted_ids = ids[order]

    def lookup(query: np.ndarray) -> np.ndarray:
        query = np.asarray(query, dtype=np.int64)
        if len(sorted_ids) == 0 or len(query) == 0:
            return np.zeros(0, dtype=np.int64)
        pos = np.clip(np.searchsorted(sorted_ids, query), 0, len(sorted_ids) - 1)
        ok = sorted_ids[pos] == query
        return unique_sorted(order[pos[ok]])

    return lookup


def _is_file(img: Any) -> bool:
    """Whether an image value is still its file's bytes (an encoded row's)."""
    if isinstance(img, Mapping):
        img = img.get("bytes")
    return isinstance(img, (bytes, bytearray, memoryview))


class _Decoded:
    """An encoded row's image, decoded (``_decode_files``) but still known to have been a file."""

    __slots__ = ("array",)

    def __init__(self, array: np.ndarray) -> None:
        self.array = array


def _decode_files(lists: Sequence[Sequence[Any]]) -> list[list[Any]]:
    """``lists`` of images with the files' bytes among them decoded (``_Decoded``) on ``cv2``'s
    thread count: the PNG inflate (zlib, in ``cv2.imdecode``) releases the GIL, so a row's 3 x V
    images decode side by side where cv2 may use several threads, one by one in the runner's
    workers (one thread each). Arrays and PIL images pass through."""
    jobs = [(li, i) for li, images in enumerate(lists) for i, img in enumerate(images) if _is_file(img)]
    out = [list(images) for images in lists]
    if not jobs:
        return out
    n = min(cv2.getNumThreads(), len(jobs), 8)
    if n > 1:
        with ThreadPoolExecutor(n) as pool:
            arrays = list(pool.map(lambda job: _to_array(lists[job[0]][job[1]]), jobs))
    else:
        arrays = [_to_array(lists[li][i]) for li, i in jobs]
    for (li, i), arr in zip(jobs, arrays):
        out[li][i] = _Decoded(arr)
    return out


def _depth_views(images: Sequence[Any], unit: str | None = None) -> Sequence[Any]:
    """The depth views; those of an encoded row (files' bytes) decoded here and brought to 16-bit
    millimetres by the data layer's own rule (``s23dr.depth.depth_mm``: ``S23DR_DEPTH_UNIT``,
    else ``unit``, the one the row's layout named (``__depth_unit__``), else the unit guessed from
    all views), as it does for the rows it decodes itself."""
    if not any(_is_file(d) or isinstance(d, _Decoded) for d in images):
        return images
    return depth_mm([_to_array(d) for d in images], unit)


def _to_array(img: Any) -> np.ndarray:
    if isinstance(img, np.ndarray):
        return img
    if isinstance(img, _Decoded):
        return img.array
    if isinstance(img, Mapping) and "bytes" in img:
        img = img["bytes"]
    if isinstance(img, (bytes, bytearray, memoryview)):
        arr = decode_image_bytes(img)
        if arr is not None:
            return arr
        img = Image.open(io.BytesIO(img))
    if isinstance(img, Image.Image):
        if img.mode == "P":  # palette images: colours, not indices
            img = img.convert("RGB")
        return np.array(img)
    raise TypeError(f"unsupported image type {type(img).__name__}")


#: PNG colour types ``cv2.imdecode`` gives exactly what ``np.array(PIL.Image.open(...))`` gives
#: (after BGR -> RGB): 0 grey (8- or 16-bit), 2 RGB, 3 palette (PIL: after ``convert("RGB")``, as
#: ``_to_array`` does), 6 RGBA (8-bit), no transparency chunk. The rest (16-bit colour, which PIL
#: cuts to 8 bits, grey + alpha, bit depths under 8, ``tRNS``) goes to PIL.
_CV2_PNG_TYPES = {0: (8, 16), 2: (8,), 3: (8,), 6: (8,)}


def decode_image_bytes(data: bytes | bytearray | memoryview) -> np.ndarray | None:
    """Encoded image bytes -> the array ``_to_array`` makes of the PIL image, with ``cv2.imdecode``
    (1.0-1.25x the speed of PIL on the synthetic rows' PNGs, benchmarks/profile_entry.py); None where
    cv2 would not give the same array."""
    buf = np.frombuffer(data, dtype=np.uint8)
    head = bytes(buf[:33])
    if len(head) < 33 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    depth, colour = head[24], head[25]
    if depth not in _CV2_PNG_TYPES.get(colour, ()) or b"tRNS" in bytes(buf[: min(len(buf), 1 << 16)]):
        return None
    arr = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if arr is None:
        return None
    if arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_BGRA2RGBA if arr.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return arr


def _rgb(img: Any, size: tuple[int, int], interp: int) -> np.ndarray:
    arr = _to_array(img)
    if arr.ndim == 2:
        arr = np.repeat(arr[..., None], 3, axis=2)
    arr = np.ascontiguousarray(arr[..., :3]).astype(np.uint8, copy=False)
    if (arr.shape[1], arr.shape[0]) != size:
        arr = cv2.resize(arr, size, interpolation=interp)
    return arr


def _depth(img: Any, size: tuple[int, int]) -> np.ndarray:
    arr = _to_array(img)
    if arr.ndim == 3:
        arr = arr[..., 0]
    depth = arr.astype(np.float32) / 1000.0
    if (depth.shape[1], depth.shape[0]) != size:
        depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
    return depth


# --------------------------------------------------------------------------- COLMAP

def read_colmap_zip(blob: bytes) -> tuple[dict[str, dict[str, Any]], Points]:
    """Read a zipped COLMAP model (binary or text) into per-image dicts and ``Points``.

    Returns ``{image name: {"camera": Camera, "point_ids": (k,) int64}}`` and the point cloud, as
    pycolmap reads them: with ``colmap.read_zip`` (numpy), or with pycolmap for a model that does
    not cover (``colmap.Unsupported``).
    """
    try:
        model = colmap.read_zip(blob)
    except colmap.Unsupported as exc:
        log.debug("COLMAP model read with pycolmap: %s", exc)
        return _read_colmap_pycolmap(blob)
    images = {name: {"camera": cam, "point_ids": ids} for name, (cam, ids) in model.images.items()}
    return images, _points(model.xyz, model.rgb, model.ids, images)


def _read_colmap_pycolmap(blob: bytes) -> tuple[dict[str, dict[str, Any]], Points]:
    """``read_colmap_zip`` through ``pycolmap.Reconstruction``."""
    import pycolmap

    with tempfile.TemporaryDirectory() as tmp:
        with zipfile.ZipFile(io.BytesIO(bytes(blob))) as zf:
            zf.extractall(tmp)
        model_dir = _model_dir(Path(tmp))
        rec = pycolmap.Reconstruction(str(model_dir))
    images = _images_of(rec)
    return images, _points_of(rec, images)


def _model_dir(root: Path) -> Path:
    for ext in ("bin", "txt"):
        found = sorted(root.rglob(f"cameras.{ext}"))
        if found:
            return found[0].parent
    raise ValueError("no cameras.bin or cameras.txt in the ZIP")


def _pose(image: Any) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) world->camera of a pycolmap image (``cam_from_world`` is a method since 3.12)."""
    pose = image.cam_from_world
    pose = pose() if callable(pose) else pose
    m = np.asarray(pose.matrix(), dtype=np.float64)
    return m[:3, :3], m[:3, 3]


def _images_of(rec: Any) -> dict[str, dict[str, Any]]:
    """Per image name its COLMAP camera and the ids of the 3D points it observes (in 2D-point order)."""
    out: dict[str, dict[str, Any]] = {}
    for image in rec.images.values():
        cam = rec.cameras[image.camera_id]
        R, t = _pose(image)
        K = np.asarray(cam.calibration_matrix(), dtype=np.float64)
        obs = image.get_observation_points2D()  # the 2D points with a 3D point, in order
        ids = np.fromiter((p.point3D_id for p in obs), dtype=np.int64, count=len(obs))
        out[image.name] = {"camera": Camera(K, R, t, int(cam.width), int(cam.height)), "point_ids": ids}
    return out


def _points_of(rec: Any, images: dict[str, dict[str, Any]] | None = None) -> Points:
    """The point cloud in ``rec.points3D`` order. Track lengths are counted from the images'
    observations when ``images`` (``_images_of(rec)``) is given: in a consistent model they are
    the same, and one ``bincount`` replaces a ``track.length()`` call per point."""
    pts = rec.points3D
    n = len(pts)
    ids = np.fromiter(pts.keys(), dtype=np.int64, count=n)
    vals = list(pts.values())
    xyz = np.array([p.xyz for p in vals], dtype=np.float64).reshape(n, 3)
    rgb = np.array([p.color for p in vals], dtype=np.uint8).reshape(n, 3)
    if images is None:
        track = np.fromiter((p.track.length() for p in vals), dtype=np.int64, count=n)
        return Points(xyz, rgb, ids, track)
    return _points(xyz, rgb, ids, images)


def _points(xyz: np.ndarray, rgb: np.ndarray, ids: np.ndarray, images: dict[str, dict[str, Any]]) -> Points:
    """``Points`` with each point's track length counted from the images' observations."""
    n = len(ids)
    obs = np.concatenate([im["point_ids"] for im in images.values()] + [np.zeros(0, np.int64)])
    order = np.argsort(ids)
    pos = np.clip(np.searchsorted(ids[order], obs), 0, max(n - 1, 0))
    ok = ids[order][pos] == obs if n else np.zeros(0, bool)
    track = np.bincount(order[pos[ok]], minlength=n).astype(np.int64)
    return Points(xyz, rgb, ids, track)
