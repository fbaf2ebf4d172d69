"""The members of one sample (tar members or hub columns) -> one canonical row.

A sample is ``{member suffix: bytes or an already decoded value}``, the suffix being
everything after the sample key's first dot (webdataset's convention). Each suffix is
mapped to a canonical field of ``docs/hoho_format.md`` §1 by its shape, so every layout of
``docs/data_layouts.md`` decodes to the same row:

- ``json`` / ``meta.json``: a JSON object of fields (``_images``: our per-field view counts);
- ``FIELD.EXT`` (``K.npy``, ``wf_vertices.json``, ``order_id.txt``, ``colmap.zip``);
- a bare ``FIELD`` for the COLMAP bytes (``colmap_binary``, ``colmap``);
- per-view members ``FIELD.V.EXT``, ``FIELD_V.EXT``, ``FIELD-V.EXT`` (images, or per-view
  ``K``/``R``/``t``) where ``V`` is a view index (``0``, ``00``) or one of the row's
  ``image_ids`` (ordered as ``image_ids``).

Depth is brought to the canonical 16-bit millimetres whatever it came as: a 16-bit PNG, a
float TIFF or an ``.npy`` array, in millimetres, centimetres or metres. The unit is guessed
from the values (``guess_depth_unit``) unless ``S23DR_DEPTH_UNIT`` names it.

*Encoded rows* (``encoded=True``, what ``script.py`` and ``s23dr.evaluate`` read): the PNG,
JPEG and WebP members of the image fields stay the file's bytes, so a row crosses to a worker
process as its compressed images (tens of kB a view, not the 2-6 MB of the raster), and
``Scene.from_row`` decodes them there. Depth kept as bytes is brought to millimetres there,
by the same rule (``depth_mm``); a row whose depth views are not all such files has its depth
decoded here as before.

Members that cannot be mapped are dropped with a warning; a sample that then lacks a field
the ``Scene`` needs is a ``DataError`` naming both (the readers turn it into an error row).
"""
from __future__ import annotations

import io
import json
import logging
import os
import re
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from PIL import Image

log = logging.getLogger("s23dr.data")

#: per-view image fields of a canonical row
IMAGE_FIELDS: tuple[str, ...] = ("gestalt", "ade", "depth")
COLMAP_FIELDS: tuple[str, ...] = ("colmap_binary", "colmap")
#: camera fields stored as float32 (as on the hub)
FLOAT32_FIELDS: tuple[str, ...] = ("K", "R", "t")
#: fields with one value per view, which may come as one member per view
PER_VIEW_FIELDS: tuple[str, ...] = (*IMAGE_FIELDS, *FLOAT32_FIELDS, "pose_only_in_colmap")
#: what a ``Scene`` needs besides one of ``COLMAP_FIELDS``
REQUIRED_FIELDS: tuple[str, ...] = ("image_ids", *IMAGE_FIELDS, *FLOAT32_FIELDS)
#: fields of the documented schema that a sample may have
KNOWN_FIELDS: frozenset[str] = frozenset({
    "order_id", *REQUIRED_FIELDS, *COLMAP_FIELDS, "pose_only_in_colmap",
    "wf_vertices", "wf_edges", "wf_classifications"})
#: other names for canonical fields seen in foreign layouts
ALIASES: dict[str, str] = {"ade20k": "ade", "ade_20k": "ade", "depths": "depth", "gestalts": "gestalt"}
IMAGE_EXTS: frozenset[str] = frozenset({"png", "jpg", "jpeg", "webp", "tif", "tiff", "bmp"})
#: the file signatures of the images an encoded row keeps as bytes (PNG, JPEG, WebP)
ENCODED_MAGIC: tuple[bytes, ...] = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"RIFF")
VALUE_EXTS: frozenset[str] = frozenset({"json", "npy", "txt", "zip", "bin"})
#: the field of an error row holding why its sample could not be decoded
ERROR_KEY = "__error__"
#: fields of a bad sample's JSON kept in its error row (so its GT still scores)
ERROR_ROW_FIELDS: tuple[str, ...] = ("wf_vertices", "wf_edges", "wf_classifications")
#: environment variable that fixes the depth unit ("mm", "cm" or "m") instead of guessing it
DEPTH_UNIT_ENV = "S23DR_DEPTH_UNIT"
DEPTH_SCALE_TO_MM: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0}

_VIEW_SUFFIX = re.compile(r"^(?P<name>.+?)[_-](?P<view>\d+)$")


class DataError(ValueError):
    """A source that cannot be read: nothing there, or a sample that cannot be mapped."""


@dataclass(frozen=True)
class Member:
    """How one member suffix was understood: its canonical field, view token and extension."""

    suffix: str
    field: str | None  # "__meta__" for a JSON object of fields; None when unmapped
    view: str | None = None
    ext: str | None = None  # None for a bare member
    problem: str | None = None

    @property
    def target(self) -> str:
        """What the member became, for people: ``depth[3]``, ``K``, ``(fields)``, ``UNMAPPED``."""
        if self.field is None:
            return f"UNMAPPED: {self.problem}"
        if self.field == "__meta__":
            return "(JSON object of fields)"
        return f"{self.field}[{self.view}]" if self.view is not None else self.field


@dataclass
class MappedSample:
    """The canonical row of one sample and how each member got there (``inspect`` prints it)."""

    key: str
    where: str
    row: dict[str, Any]
    members: list[Member]
    problems: list[str] = field(default_factory=list)  # why the sample is not a usable row
    meta_fields: list[str] = field(default_factory=list)  # fields that came from JSON objects
    view_order: dict[str, str] = field(default_factory=dict)  # field -> "index" | "image id"
    depth: "DepthInfo | None" = None

    @property
    def unmapped(self) -> list[Member]:
        return [m for m in self.members if m.field is None]

    @property
    def missing(self) -> list[str]:
        """Fields a ``Scene`` needs that the sample does not have."""
        gone = [f for f in REQUIRED_FIELDS if f not in self.row]
        if not any(self.row.get(f) is not None for f in COLMAP_FIELDS):
            gone.append(" or ".join(COLMAP_FIELDS))
        return gone


@dataclass(frozen=True)
class DepthInfo:
    """What the depth images were and what was done to them."""

    source: str  # e.g. "16-bit PNG", "float32 TIFF", "float64 npy"
    unit: str  # "mm", "cm" or "m"
    guessed: bool  # False when S23DR_DEPTH_UNIT named it
    median_raw: float  # median of the valid (> 0) raw values
    converted: bool  # True when the images were rescaled or re-typed to 16-bit mm


# --------------------------------------------------------------------------- parsing

def parse_member(suffix: str) -> Member:
    """The field, view token and extension a member suffix stands for (no bytes read)."""
    parts = suffix.split(".")
    if len(parts) == 1:
        name = ALIASES.get(parts[0], parts[0])
        if name.lower() == "json":
            return Member(suffix, "__meta__", ext="json")
        if name in COLMAP_FIELDS:
            return Member(suffix, name)
        return Member(suffix, None, problem="a bare member (no extension) that is not a COLMAP field")
    ext = parts[-1].lower()
    stem = parts[:-1]
    if ext not in IMAGE_EXTS and ext not in VALUE_EXTS:
        return Member(suffix, None, ext=ext, problem=f"unknown extension {ext!r}")
    if len(stem) == 1:
        name, view = ALIASES.get(stem[0], stem[0]), None
        m = _VIEW_SUFFIX.match(stem[0])
        if m and (ext in IMAGE_EXTS or ALIASES.get(m["name"], m["name"]) in PER_VIEW_FIELDS):
            name, view = ALIASES.get(m["name"], m["name"]), m["view"]
        if name == "meta" and ext == "json":
            return Member(suffix, "__meta__", ext="json")
        return Member(suffix, name, view, ext)
    if len(stem) == 2 and stem[0] and stem[1]:
        return Member(suffix, ALIASES.get(stem[0], stem[0]), stem[1], ext)
    return Member(suffix, None, ext=ext, problem="expected FIELD[.VIEW].EXT")


# --------------------------------------------------------------------------- decoding

def map_sample(key: str, members: Mapping[str, Any], where: str = "<sample>", encoded: bool = False) -> MappedSample:
    """Map and decode every member of sample ``key``; problems are collected, not raised.
    ``encoded``: image files stay bytes (the module docstring)."""
    out = MappedSample(key, where, {}, [])
    row = out.row
    views: dict[str, dict[str, Any]] = {}
    counts: dict[str, int] = {}
    for suffix in sorted(members):
        m = parse_member(suffix)
        if m.field is not None and m.problem is None:
            try:
                value = _decode(members[suffix], m.ext, m.field, encoded)
            except Exception as exc:
                out.problems.append(f"cannot decode member {key}.{suffix}: {exc}")
                out.members.append(m)
                continue
            if m.field == "__meta__":
                if not isinstance(value, dict):
                    out.problems.append(f"member {key}.{suffix} is not a JSON object")
                else:
                    counts = value.pop("_images", None) or counts
                    out.meta_fields.extend(value)
                    _merge(out, value, f"{key}.{suffix}")
            elif m.view is not None:
                views.setdefault(m.field, {})[m.view] = value
            else:
                _merge(out, {m.field: _per_view_stack(m.field, value)}, f"{key}.{suffix}")
        out.members.append(m)
    for m in out.unmapped:
        log.warning("%s: cannot map member %s.%s (%s)", where, key, m.suffix, m.problem)
    _order_views(out, views)
    for name, n in counts.items():
        got = len(row.get(name, []))
        if name not in row and n == 0:
            row[name] = []
        elif got != n:
            out.problems.append(f"sample {key}: {n} {name!r} images expected, {got} found")
    if isinstance(row.get("image_ids"), list) and not row["image_ids"]:
        for name in IMAGE_FIELDS:  # a zero-view sample has no image members at all
            row.setdefault(name, [])
    for name in FLOAT32_FIELDS:  # JSON holds float32 values exactly; keep them float32-exact
        if isinstance(row.get(name), list):
            row[name] = float32_lists(row[name])
    if "order_id" in row:
        row["order_id"] = str(row["order_id"])
    else:
        row["order_id"] = key.rsplit("/", 1)[-1]
    if isinstance(row.get("depth"), list) and row["depth"] and not all(is_encoded(d) for d in row["depth"]):
        try:
            row["depth"], out.depth = normalise_depth(row["depth"])
        except Exception as exc:
            out.problems.append(f"sample {key}: cannot read the depth images: {exc}")
    missing = out.missing
    if missing:
        out.problems.append(f"sample {key}: no member gives the field(s) {missing}" + "".join(
            f"; cannot map member {key}.{m.suffix} ({m.problem})" for m in out.unmapped))
    return out


def decode_sample(key: str, members: Mapping[str, Any], where: str = "<sample>", encoded: bool = False) -> dict:
    """One canonical row from the members of sample ``key``; ``DataError`` if it cannot be one."""
    mapped = map_sample(key, members, where, encoded)
    if mapped.problems:
        raise DataError(f"{where}: " + "; ".join(mapped.problems))
    return mapped.row


def error_row(key: str, members: Mapping[str, Any], problem: str) -> dict:
    """The row standing for a sample that cannot be decoded: ``{"order_id", "__error__"}``
    (plus the GT fields of its JSON member when that decodes); logs ``problem``."""
    row: dict[str, Any] = {}
    for suffix in ("meta.json", "json"):
        if suffix not in members:
            continue
        try:
            value = _decode(members[suffix], "json", "__meta__")
            if isinstance(value, dict):
                row = {k: value[k] for k in ("order_id", *ERROR_ROW_FIELDS) if k in value}
        except Exception:  # the JSON itself is what is broken
            row = {}
        break
    row.setdefault("order_id", key.rsplit("/", 1)[-1])
    row["order_id"] = str(row["order_id"])
    row[ERROR_KEY] = problem
    log.error("sample %s (order_id %s) cannot be read, going on without it: %s", key, row["order_id"], problem)
    return row


def _merge(out: MappedSample, fields: Mapping[str, Any], member: str) -> None:
    for name, value in fields.items():
        if name in out.row:
            out.problems.append(f"member {member!r} repeats field {name!r}")
        else:
            out.row[name] = value


def _order_views(out: MappedSample, views: dict[str, dict[str, Any]]) -> None:
    """Per-view members -> lists: by index, or by image id in the order of ``image_ids``."""
    ids = [str(i) for i in out.row.get("image_ids") or []]
    for name, items in views.items():
        tokens = list(items)
        if ids and all(t in ids for t in tokens):
            absent = [i for i in ids if i not in items]
            if absent:
                out.problems.append(f"sample {out.key}: field {name!r} lacks the views of image ids {absent}")
                continue
            out.view_order[name] = "image id"
            value = [items[i] for i in ids]
        elif all(t.isdigit() for t in tokens):
            by_index = {int(t): v for t, v in items.items()}
            n = max(by_index) + 1
            lacking = sorted(set(range(n)) - set(by_index))
            if lacking:
                out.problems.append(f"sample {out.key}: field {name!r} lacks views {lacking}")
                continue
            out.view_order[name] = "index"
            value = [by_index[i] for i in range(n)]
        else:
            odd = [t for t in tokens if not t.isdigit() and t not in ids]
            out.problems.append(f"sample {out.key}: views {odd} of field {name!r} are neither indices "
                                f"nor image ids of the row")
            continue
        _merge(out, {name: value}, f"{out.key}.{name}.V")


def _decode(value: Any, ext: str | None, name: str, encoded: bool = False) -> Any:
    """Decode raw member bytes by extension; values already decoded (hub columns) pass through.
    ``encoded``: PNG, JPEG and WebP files of the image fields stay bytes (``keeps_encoded``)."""
    if ext is None or ext in ("zip", "bin"):
        if isinstance(value, Mapping) and "bytes" in value:
            value = value["bytes"]
        return bytes(value)
    if ext in IMAGE_EXTS:
        if encoded and name in IMAGE_FIELDS and keeps_encoded(value):
            return bytes(value["bytes"] if isinstance(value, Mapping) else value)
        return _image(value)
    if ext == "json":
        return json.loads(value) if isinstance(value, (bytes, bytearray, str)) else value
    if ext == "npy":
        if isinstance(value, (bytes, bytearray)):
            value = np.load(io.BytesIO(value), allow_pickle=False)
        arr = np.asarray(value)
        return arr if name in IMAGE_FIELDS else arr.tolist()
    if ext == "txt":
        return value.decode("utf-8").strip() if isinstance(value, (bytes, bytearray)) else str(value)
    raise DataError(f"unknown extension {ext!r}")


def is_encoded(value: Any) -> bool:
    """Whether an image value is still its file's bytes (raw, or a hub ``{"bytes": ...}``)."""
    if isinstance(value, Mapping):
        value = value.get("bytes")
    return isinstance(value, (bytes, bytearray, memoryview))


def keeps_encoded(value: Any) -> bool:
    """Whether an encoded row keeps this image value as bytes: a PNG, JPEG or WebP file."""
    if not is_encoded(value):
        return False
    head = bytes((value["bytes"] if isinstance(value, Mapping) else value)[:12])
    return head.startswith(ENCODED_MAGIC[:2]) or (head.startswith(ENCODED_MAGIC[2]) and head[8:12] == b"WEBP")


def _image(value: Any) -> Image.Image:
    if isinstance(value, Image.Image):
        return value
    if isinstance(value, Mapping) and "bytes" in value:
        value = value["bytes"]
    img = Image.open(io.BytesIO(bytes(value)))
    img.load()
    return img


def _per_view_stack(name: str, value: Any) -> Any:
    """An image field given as one stacked array (``depth.npy`` of shape (V, H, W)) -> a list."""
    if name in IMAGE_FIELDS and isinstance(value, np.ndarray):
        return list(value)
    return value


def float32_lists(value: Any) -> Any:
    try:
        return np.asarray(value, dtype=np.float32).tolist()
    except (TypeError, ValueError):  # ragged or non-numeric: leave as stored
        return value


# --------------------------------------------------------------------------- depth

def guess_depth_unit(median: float, is_float: bool) -> str:
    """The unit of depth values whose valid median is ``median``.

    A house seen from the 10-40 m of the HoHo cameras has a median depth of about 8-40 m:
    8 000-40 000 in millimetres, 800-4 000 in centimetres, 8-40 in metres. 16-bit PNGs are
    documented as millimetres and are only called centimetres below 2 000 (2 m in mm);
    float images are metres below 500.
    """
    if is_float:
        return "m" if median < 500 else "cm" if median < 5500 else "mm"
    return "m" if median < 200 else "cm" if median < 2000 else "mm"


def depth_unit(arrays: list[np.ndarray]) -> tuple[str, bool, float]:
    """``(unit, guessed, median of the valid raw values)`` of one sample's depth arrays (2-D):
    ``S23DR_DEPTH_UNIT`` when set, else ``guess_depth_unit`` on every 7th pixel of every view."""
    is_float = any(a.dtype.kind == "f" for a in arrays)
    sample = np.concatenate([a[::7, ::7].ravel() for a in arrays]).astype(np.float64)
    valid = sample[np.isfinite(sample) & (sample > 0)]
    median = float(np.median(valid)) if valid.size else 0.0
    fixed = os.environ.get(DEPTH_UNIT_ENV, "").strip().lower()
    if fixed and fixed not in DEPTH_SCALE_TO_MM:
        raise DataError(f"{DEPTH_UNIT_ENV}={fixed!r}: expected one of {sorted(DEPTH_SCALE_TO_MM)}")
    return fixed or (guess_depth_unit(median, is_float) if valid.size else "mm"), not fixed, median


def _to_mm(a: np.ndarray, unit: str) -> np.ndarray:
    """A depth array in ``unit`` -> 16-bit millimetres (non-finite -> 0, clipped to 65 535)."""
    mm = np.nan_to_num(a.astype(np.float64) * DEPTH_SCALE_TO_MM[unit], nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(mm), 0, 65535).astype(np.uint16)


def depth_mm(arrays: list[np.ndarray]) -> list[np.ndarray]:
    """One sample's decoded depth arrays, in any unit -> 16-bit millimetre arrays, by the rule of
    ``normalise_depth`` (what ``Scene.from_row`` applies to the depth of an encoded row)."""
    arrays = [a[..., 0] if a.ndim == 3 else a for a in arrays]
    unit = depth_unit(arrays)[0]
    if unit == "mm" and all(a.dtype == np.uint16 for a in arrays):
        return arrays
    return [_to_mm(a, unit) for a in arrays]


def normalise_depth(images: list[Any]) -> tuple[list[Any], DepthInfo]:
    """Depth images -> 16-bit millimetre PIL images (unchanged when they already are)."""
    arrays = [img if isinstance(img, np.ndarray) else np.asarray(_image(img)) for img in images]
    arrays = [a[..., 0] if a.ndim == 3 else a for a in arrays]
    unit, guessed, median = depth_unit(arrays)
    fixed = not guessed
    pil16 = all(isinstance(img, Image.Image) and img.mode in ("I;16", "I;16L", "I;16B") for img in images)
    kinds = {f"{a.dtype}" for a in arrays}
    src = ("16-bit PNG" if pil16 else ", ".join(sorted(kinds)) + " "
           + ("array" if isinstance(images[0], np.ndarray) else getattr(images[0], "format", None) or "image"))
    if pil16 and unit == "mm":
        return list(images), DepthInfo(src, unit, not fixed, median, False)
    return [Image.fromarray(_to_mm(a, unit)) for a in arrays], DepthInfo(src, unit, not fixed, median, True)


# --------------------------------------------------------------------------- hub rows

def canonical_row(row: Mapping[str, Any], encoded: bool = False) -> dict:
    """A hub row in canonical form: webdataset-style rows (``__key__``) are mapped like tar
    samples, column rows get lists for arrays, PIL images for ``{"bytes": ...}`` images (their
    bytes with ``encoded``, for PNG / JPEG / WebP) and 16-bit millimetre depth."""
    if "__key__" in row:
        members = {k: v for k, v in row.items() if not k.startswith("__") and v is not None}
        key = str(row["__key__"])
        try:
            return decode_sample(key, members, str(row.get("__url__", "<hub>")), encoded)
        except DataError as exc:  # one bad sample must not end the stream
            return error_row(key, members, str(exc))
    out: dict[str, Any] = {}
    try:
        for name, value in row.items():
            if name in IMAGE_FIELDS and isinstance(value, (list, tuple)):
                out[name] = [None if v is None else _decode(v, "png", name, encoded) for v in value]
            elif isinstance(value, (bytes, bytearray, memoryview)):
                out[name] = bytes(value)
            elif isinstance(value, np.ndarray):
                out[name] = value.tolist()
            elif isinstance(value, (list, tuple)):
                out[name] = [v.tolist() if isinstance(v, np.ndarray) else v for v in value]
            else:
                out[name] = value
        depth = out.get("depth")
        if depth and all(d is not None for d in depth) and not all(is_encoded(d) for d in depth):
            out["depth"], _ = normalise_depth(depth)
    except Exception as exc:  # an undecodable column value: an error row, the stream goes on
        key = str(row.get("order_id", "<hub row>"))
        return error_row(key, {}, f"cannot decode hub row {key}: {type(exc).__name__}: {exc}")
    return out
