"""What a member's name stands for: the field, view token and extension of a tar member's suffix.

The vocabulary of a canonical row (``docs/hoho_format.md`` §1) and the other names foreign
layouts use for its fields (``NAMES``: the organisers' 2024 template's ``ade20k``, ``depthcm``,
``k``/``r``, ``points3d``, ``wireframe.npz``, ...), to which ``--members`` / ``S23DR_MEMBERS``
adds. ``parse_member`` reads a suffix (``depthcm.5c1b0e7a9f2.png``, ``K.npy``, ``colmap_binary``)
without touching its bytes; ``members.map_sample`` decodes them.
"""
from __future__ import annotations

import functools
import os
import re
from dataclasses import dataclass
from typing import Mapping

from ..depth import DEPTH_SCALE_TO_MM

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
#: the files of a COLMAP model, as the raw members of a sample (``points3d`` in the 2024 template)
COLMAP_PARTS: tuple[str, ...] = ("cameras", "images", "points3D", "rigs", "frames")
#: the parts a model needs (``rigs`` / ``frames`` only in COLMAP's newer layout)
COLMAP_NEEDED: tuple[str, ...] = COLMAP_PARTS[:3]
#: what a member may be mapped to: a canonical field, a COLMAP part, or ``fields`` (an object of fields)
OBJECT_TARGET = "fields"
#: other names of canonical fields in foreign layouts -> ``(field, depth unit named by it)``; the
#: organisers' 2024 template's among them (``docs/hoho_format.md`` §4). ``--members`` adds to it.
NAMES: dict[str, tuple[str, str | None]] = {
    "ade20k": ("ade", None), "ade_20k": ("ade", None), "depths": ("depth", None), "gestalts": ("gestalt", None),
    "depthcm": ("depth", "cm"), "depth_cm": ("depth", "cm"), "depthmm": ("depth", "mm"), "depth_mm": ("depth", "mm"),
    "k": ("K", None), "r": ("R", None), "T": ("t", None),
    "points3d": ("points3D", None), "points3D": ("points3D", None), "cameras": ("cameras", None),
    "images": ("images", None), "rigs": ("rigs", None), "frames": ("frames", None),
    "edge_semantics": ("wf_classifications", None), "wireframe": (OBJECT_TARGET, None), "mesh": (OBJECT_TARGET, None),
}
#: environment variable holding extra ``NAME=FIELD[:UNIT]`` entries (``--members`` sets it)
MEMBERS_ENV = "S23DR_MEMBERS"
IMAGE_EXTS: frozenset[str] = frozenset({"png", "jpg", "jpeg", "webp", "tif", "tiff", "bmp"})
VALUE_EXTS: frozenset[str] = frozenset({"json", "npy", "npz", "txt", "zip", "bin"})
#: extensions of a member that holds an object of fields
OBJECT_EXTS: frozenset[str] = frozenset({"json", "npz"})
_VIEW_SUFFIX = re.compile(r"^(?P<name>.+?)[_-](?P<view>\d+)$")


class DataError(ValueError):
    """A source that cannot be read: nothing there, or a sample that cannot be mapped (the error
    of every module of ``s23dr.data``)."""


@dataclass(frozen=True)
class Member:
    """How one member suffix was understood: its canonical field, view token and extension."""

    suffix: str
    field: str | None  # "__meta__" for an object of fields (JSON, npz); None when unmapped
    view: str | None = None
    ext: str | None = None  # None for a bare member
    problem: str | None = None
    unit: str | None = None  # the depth unit its name gives ("depthcm": "cm")
    name: str | None = None  # the name as stored, where it is not the field's ("depthcm", "k")

    @property
    def target(self) -> str:
        """What the member became, for people: ``depth[3]``, ``K``, ``(fields)``, ``UNMAPPED``."""
        if self.field is None:
            return f"UNMAPPED: {self.problem}"
        if self.field == "__meta__":
            return f"({'JSON' if self.ext == 'json' else self.ext} object of fields)"
        if self.field in COLMAP_PARTS:
            return f"COLMAP {self.field}"
        out = f"{self.field}[{self.view}]" if self.view is not None else self.field
        return out + (f" (in {self.unit})" if self.unit else "")


def member_names(extra: str | None = None) -> dict[str, tuple[str, str | None]]:
    """``NAMES`` plus the entries of ``extra`` (default: ``MEMBERS_ENV``), which win."""
    spec = os.environ.get(MEMBERS_ENV, "") if extra is None else extra
    return {**NAMES, **_parse_names(spec)} if spec.strip() else NAMES


@functools.lru_cache(maxsize=16)
def _parse_names(spec: str) -> dict[str, tuple[str, str | None]]:
    out: dict[str, tuple[str, str | None]] = {}
    for entry in filter(None, (e.strip() for e in spec.split(","))):
        name, eq, target = entry.partition("=")
        field, _, unit = target.strip().partition(":")
        name, field, unit = name.strip(), field.strip(), unit.strip() or None
        if not eq or not name or not field:
            raise DataError(f"--members entry {entry!r}: expected NAME=FIELD or NAME=depth:UNIT")
        if field not in KNOWN_FIELDS and field not in COLMAP_PARTS and field != OBJECT_TARGET:
            raise DataError(f"--members entry {entry!r}: {field!r} is not a field of a HoHo row (one of "
                            f"{', '.join(sorted(KNOWN_FIELDS))}), a COLMAP file ({', '.join(COLMAP_PARTS)}) "
                            f"or {OBJECT_TARGET!r} (an object of fields)")
        if unit is not None and (field != "depth" or unit not in DEPTH_SCALE_TO_MM):
            raise DataError(f"--members entry {entry!r}: a unit is given for depth only, one of "
                            f"{', '.join(DEPTH_SCALE_TO_MM)}")
        out[name] = (field, unit)
    return out


def check_members(spec: str) -> str:
    """``spec`` when it parses as ``--members`` entries; ``DataError`` naming the bad entry if not."""
    _parse_names(spec)
    return spec


def parse_member(suffix: str, names: Mapping[str, tuple[str, str | None]] | None = None) -> Member:
    """The field, view token and extension a member suffix stands for (no bytes read).
    ``names``: other names of fields (default ``member_names()``)."""
    names = member_names() if names is None else names

    def field(stored: str, view: str | None, ext: str | None) -> Member:
        name, unit = names.get(stored, (stored, None))
        if name == OBJECT_TARGET:
            if ext in OBJECT_EXTS and view is None:
                return Member(suffix, "__meta__", ext=ext, name=stored)
            return Member(suffix, None, view, ext, f"{stored!r} holds fields, but is not a .json or .npz object")
        if name in COLMAP_PARTS and view is None and ext not in ("bin", "txt", None):
            name = stored  # a COLMAP file is .bin, .txt or bare; "images.png" is no such file
        return Member(suffix, name, view, ext, unit=unit, name=stored if name != stored else None)

    parts = suffix.split(".")
    if len(parts) == 1:
        if parts[0].lower() == "json":
            return Member(suffix, "__meta__", ext="json")
        name = names.get(parts[0], (parts[0], None))[0]
        if name in COLMAP_FIELDS or name in COLMAP_PARTS:
            return field(parts[0], None, None)
        return Member(suffix, None, problem="a bare member (no extension) that is not a COLMAP field or file")
    ext = parts[-1].lower()
    stem = parts[:-1]
    if ext not in IMAGE_EXTS and ext not in VALUE_EXTS:
        return Member(suffix, None, ext=ext, problem=f"unknown extension {ext!r}")
    if len(stem) == 1:
        if stem[0] == "meta" and ext == "json":
            return Member(suffix, "__meta__", ext="json")
        m = _VIEW_SUFFIX.match(stem[0])
        if m and (ext in IMAGE_EXTS or names.get(m["name"], (m["name"],))[0] in PER_VIEW_FIELDS):
            return field(m["name"], m["view"], ext)
        if ext == "npz":  # an archive of named arrays: always an object of fields
            return Member(suffix, "__meta__", ext=ext, name=stem[0])
        return field(stem[0], None, ext)
    if len(stem) == 2 and stem[0] and stem[1]:
        return field(stem[0], stem[1], ext)
    return Member(suffix, None, ext=ext, problem="expected FIELD[.VIEW].EXT")
