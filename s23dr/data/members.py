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

The organisers' own 2024 conventions (``docs/hoho_format.md`` §4) are read as the same row:
``ade20k`` / ``gestalt`` / ``depthcm`` per view (centimetres, known from the name), ``k`` / ``r`` /
``t`` in either case, per view or stacked, the COLMAP model as its raw files (``cameras``,
``images``, ``points3d``, ``.bin`` or ``.txt``, zipped here into the canonical field), the GT in
``wireframe.npz`` / ``mesh.npz`` (``edge_semantics`` -> ``wf_classifications``), and image-id
view tokens without an ``image_ids`` member (the ids are then the sorted tokens). Layouts that
nobody foresaw are one ``--members 'NAME=FIELD[:UNIT],...'`` away (``MEMBERS_ENV``).

Members that cannot be mapped are dropped with a warning; a sample that then lacks a field
the ``Scene`` needs is a ``DataError`` naming both (the readers turn it into an error row).
"""
from __future__ import annotations

import io
import json
import logging
import zipfile
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from PIL import Image

from ..depth import depth_unit, to_mm
from .names import (COLMAP_FIELDS, COLMAP_NEEDED, COLMAP_PARTS, FLOAT32_FIELDS, IMAGE_EXTS, IMAGE_FIELDS,
                    KNOWN_FIELDS, REQUIRED_FIELDS, DataError, Member, member_names, parse_member)

log = logging.getLogger("s23dr.data")

#: the file signatures of the images an encoded row keeps as bytes (PNG, JPEG, WebP)
ENCODED_MAGIC: tuple[bytes, ...] = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"RIFF")
#: the field of an error row holding why its sample could not be decoded
ERROR_KEY = "__error__"
#: fields of a bad sample's JSON kept in its error row (so its GT still scores)
ERROR_ROW_FIELDS: tuple[str, ...] = ("wf_vertices", "wf_edges", "wf_classifications")
#: the field of a row whose depth unit its layout named (``depthcm``): an encoded row's depth files
#: are brought to millimetres by it in ``Scene.from_row``
DEPTH_UNIT_KEY = "__depth_unit__"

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
    depth_unit: str | None = None  # the unit a member's name gave ("depthcm")
    unused_fields: list[str] = field(default_factory=list)  # "member:field" left out of npz objects
    renamed: dict[str, str] = field(default_factory=dict)  # "member:field" -> canonical field
    colmap_files: list[str] = field(default_factory=list)  # the raw COLMAP files zipped into the row
    derived_ids: bool = False  # image_ids came from the view tokens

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
    basis: str  # "guess" (from the values), "name" (the member's, "depthcm") or "env" (S23DR_DEPTH_UNIT)
    median_raw: float  # median of the valid (> 0) raw values
    converted: bool  # True when the images were rescaled or re-typed to 16-bit mm

    @property
    def guessed(self) -> bool:
        return self.basis == "guess"


# --------------------------------------------------------------------------- decoding

def map_sample(key: str, members: Mapping[str, Any], where: str = "<sample>", encoded: bool = False) -> MappedSample:
    """Map and decode every member of sample ``key``; problems are collected, not raised.
    ``encoded``: image files stay bytes (the module docstring)."""
    out = MappedSample(key, where, {}, [])
    row = out.row
    names = member_names()
    views: dict[str, dict[str, Any]] = {}
    counts: dict[str, int] = {}
    colmap_files: dict[str, tuple[bytes, str | None]] = {}
    for suffix in sorted(members):
        m = parse_member(suffix, names)
        if m.field is not None and m.problem is None:
            try:
                value = _decode(members[suffix], m.ext, m.field, encoded)
            except Exception as exc:
                out.problems.append(f"cannot decode member {key}.{suffix}: {exc}")
                out.members.append(m)
                continue
            if m.unit is not None:
                out.depth_unit = m.unit
            if m.field == "__meta__":
                if not isinstance(value, dict):
                    out.problems.append(f"member {key}.{suffix} is not a JSON object")
                else:
                    counts = value.pop("_images", None) or counts
                    fields = _object_fields(out, value, names, keep_unknown=m.ext == "json", member=suffix)
                    out.meta_fields.extend(f for f in fields if f not in out.meta_fields)
                    _merge(out, fields, f"{key}.{suffix}")
            elif m.field in COLMAP_PARTS and m.view is None:
                colmap_files[m.field] = (value, m.ext)
            elif m.view is not None:
                views.setdefault(m.field, {})[m.view] = value
            else:
                _merge(out, {m.field: _per_view_stack(m.field, value)}, f"{key}.{suffix}")
        out.members.append(m)
    for m in out.unmapped:
        log.warning("%s: cannot map member %s.%s (%s)", where, key, m.suffix, m.problem)
    if colmap_files:
        _colmap_from_files(out, colmap_files)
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
    if isinstance(row.get("depth"), list) and row["depth"]:
        if not all(is_encoded(d) for d in row["depth"]):
            try:
                row["depth"], out.depth = normalise_depth(row["depth"], out.depth_unit)
            except Exception as exc:
                out.problems.append(f"sample {key}: cannot read the depth images: {exc}")
        elif out.depth_unit is not None:
            row[DEPTH_UNIT_KEY] = out.depth_unit
    missing = out.missing
    if missing:
        out.problems.append(f"sample {key}: no member gives the field(s) {missing}" + "".join(
            f"; cannot map member {key}.{m.suffix} ({m.problem})" for m in out.unmapped))
    return out


def _object_fields(out: MappedSample, value: dict[str, Any], names: Mapping[str, tuple[str, str | None]],
                   keep_unknown: bool, member: str) -> dict[str, Any]:
    """The fields of a JSON or npz object under their canonical names (``edge_semantics`` ->
    ``wf_classifications``). Arrays become lists; fields of no HoHo meaning are kept from JSON
    (small) and left out of npz archives (``mesh.npz``'s meshes), listed in ``unused_fields``."""
    fields: dict[str, Any] = {}
    for name, v in value.items():
        canon = names.get(name, (name, None))[0]
        if canon not in KNOWN_FIELDS:
            if keep_unknown:
                fields[name] = v
            else:
                out.unused_fields.append(f"{member}:{name}")
            continue
        if canon != name:
            out.renamed[f"{member}:{name}"] = canon
        fields[canon] = v.tolist() if isinstance(v, np.ndarray) else v
    return fields


def _colmap_from_files(out: MappedSample, files: dict[str, tuple[bytes, str | None]]) -> None:
    """The COLMAP model given as its raw files -> the canonical ZIP field (``colmap_binary`` for
    a binary model, ``colmap`` for a text one), as ``Scene.from_row`` reads it."""
    lacking = [p for p in COLMAP_NEEDED if p not in files]
    if lacking:
        out.problems.append(f"sample {out.key}: the COLMAP model's files lack {lacking} "
                            f"(has {sorted(files)})")
        return
    kinds = {ext if ext in ("bin", "txt") else ("txt" if _is_text(blob) else "bin") for blob, ext in files.values()}
    if len(kinds) != 1:
        out.problems.append(f"sample {out.key}: the COLMAP files mix binary and text ({sorted(files)})")
        return
    ext = kinds.pop()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for part, (blob, _) in files.items():
            zf.writestr(f"{part}.{ext}", blob)
    out.colmap_files = sorted(files)
    _merge(out, {"colmap_binary" if ext == "bin" else "colmap": buf.getvalue()}, f"{out.key}.(COLMAP files)")


def _is_text(blob: bytes) -> bool:
    """A bare COLMAP file is text when it has no NUL byte (binary models start with uint64 counts)."""
    return b"\x00" not in blob[:4096]


def decode_sample(key: str, members: Mapping[str, Any], where: str = "<sample>", encoded: bool = False) -> dict:
    """One canonical row from the members of sample ``key``; ``DataError`` if it cannot be one."""
    mapped = map_sample(key, members, where, encoded)
    if mapped.problems:
        raise DataError(f"{where}: " + "; ".join(mapped.problems))
    return mapped.row


def error_row(key: str, members: Mapping[str, Any], problem: str) -> dict:
    """The row standing for a sample that cannot be decoded: ``{"order_id", "__error__"}``
    (plus the GT fields of its JSON member when that decodes); logs ``problem``. The order_id
    is the one a good sample would get: the first member in suffix order that gives one (an
    object of fields or an ``order_id`` member), else the key (``order_ids`` reads it so)."""
    row: dict[str, Any] = {}
    names = member_names()
    for suffix in sorted(members):  # the JSON or npz objects (wireframe.npz) that decode
        m = parse_member(suffix, names)
        if m.field == "order_id" and m.view is None and m.problem is None and "order_id" not in row:
            try:
                row["order_id"] = _decode(members[suffix], m.ext, "order_id")
            except Exception:
                pass
            continue
        if m.field != "__meta__":
            continue
        try:
            value = _decode(members[suffix], m.ext, "__meta__")
        except Exception:  # the object itself is what is broken
            continue
        if isinstance(value, dict):
            value = {names.get(k, (k, None))[0]: v for k, v in value.items()}
            row.update({k: (v.tolist() if isinstance(v, np.ndarray) else v)
                        for k, v in value.items() if k in ("order_id", *ERROR_ROW_FIELDS) and k not in row})
    row.setdefault("order_id", key.rsplit("/", 1)[-1])
    row["order_id"] = str(row["order_id"])
    row[ERROR_KEY] = problem
    log.error("sample %s (order_id %s) cannot be read, going on without it: %s", key, row["order_id"], problem)
    return row


def _merge(out: MappedSample, fields: Mapping[str, Any], member: str) -> None:
    """Add fields to the row; a field given twice is a problem unless both give the same value
    (``wireframe.npz`` and ``mesh.npz`` may both hold ``edge_semantics``)."""
    for name, value in fields.items():
        if name not in out.row:
            out.row[name] = value
        elif not _same(out.row[name], value):
            out.problems.append(f"member {member!r} repeats field {name!r} with another value")


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (bytes, bytearray, str)) or isinstance(b, (bytes, bytearray, str)):
        return a == b
    try:
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    except Exception:
        return False


def _order_views(out: MappedSample, views: dict[str, dict[str, Any]]) -> None:
    """Per-view members -> lists: by index, or by image id in the order of ``image_ids``."""
    ids = [str(i) for i in out.row.get("image_ids") or []]
    tokens = {t for items in views.values() for t in items}
    if "image_ids" not in out.row and tokens and not any(t.isdigit() for t in tokens):
        # views keyed by image id and no image_ids member (the 2024 template): the ids are the
        # tokens, sorted as the hub's image_ids are
        ids = sorted(tokens)
        out.row["image_ids"] = ids
        out.derived_ids = True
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
    if ext == "npz":  # raw bytes, or already opened (datasets' webdataset reader gives an NpzFile)
        if isinstance(value, (bytes, bytearray)):
            with np.load(io.BytesIO(value), allow_pickle=False) as npz:
                return {k: npz[k] for k in npz.files}
        if hasattr(value, "files"):
            return {k: value[k] for k in value.files}
        return dict(value)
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

def normalise_depth(images: list[Any], named: str | None = None) -> tuple[list[Any], DepthInfo]:
    """Depth images -> 16-bit millimetre PIL images (unchanged when they already are);
    ``named``: the unit the members' name gave (``depth_unit``)."""
    arrays = [img if isinstance(img, np.ndarray) else np.asarray(_image(img)) for img in images]
    arrays = [a[..., 0] if a.ndim == 3 else a for a in arrays]
    unit, basis, median = depth_unit(arrays, named)
    pil16 = all(isinstance(img, Image.Image) and img.mode in ("I;16", "I;16L", "I;16B") for img in images)
    kinds = {f"{a.dtype}" for a in arrays}
    src = ("16-bit PNG" if pil16 else ", ".join(sorted(kinds)) + " "
           + ("array" if isinstance(images[0], np.ndarray) else getattr(images[0], "format", None) or "image"))
    if pil16 and unit == "mm":
        return list(images), DepthInfo(src, unit, basis, median, False)
    return [Image.fromarray(to_mm(a, unit)) for a in arrays], DepthInfo(src, unit, basis, median, True)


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
