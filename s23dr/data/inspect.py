"""What s23dr made of the first samples of a source: the check to run first on real data.

For each sample: every tar member (or hub column) and the canonical field it became, the
members that could not be mapped, the fields a ``Scene`` needs and did not get, and what
was decoded: views, image sizes and modes per modality, the depth unit (guessed from the
values), the COLMAP model (binary or text, legacy or rigs/frames, cameras, images, points),
pose-only views, the up axis and the GT counts. ``python -m s23dr.data inspect SOURCE``.
"""
from __future__ import annotations

import io
import logging
import os
import tempfile
import zipfile
from collections import Counter
from dataclasses import dataclass, field
from itertools import islice
from typing import Any, Iterator, Mapping

import numpy as np

from .members import ERROR_KEY, MappedSample, canonical_row, map_sample
from .names import COLMAP_FIELDS, COLMAP_PARTS, IMAGE_EXTS, IMAGE_FIELDS, KNOWN_FIELDS, MEMBERS_ENV, Member
from .shards import file_samples, is_parquet
from .sources import resolve

log = logging.getLogger("s23dr.data")

EDGE_CLASSES: tuple[str, ...] = ("cornice_return", "cornice_strip", "eave", "flashing", "hip", "rake",
                                 "ridge", "step_flashing", "transition_line", "valley")


@dataclass(frozen=True)
class RawSample:
    """One sample as stored: tar members (``kind`` "tar") or hub/parquet columns ("columns")."""

    key: str
    members: dict[str, Any]
    where: str
    kind: str
    problem: str | None = None


@dataclass
class SampleReport:
    """The inspection of one sample; ``ok`` when it maps cleanly and becomes a ``Scene``."""

    key: str
    where: str
    lines: list[str] = field(default_factory=list)
    unmapped: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    scene_error: str | None = None
    unused: list[Member] = field(default_factory=list)  # mapped to a field of no HoHo meaning
    suggestion: str | None = None  # a --members value that would map unused members to missing fields

    @property
    def ok(self) -> bool:
        return not self.unmapped and not self.missing and self.scene_error is None


# --------------------------------------------------------------------------- raw samples

def source_samples(source: str | os.PathLike, split: str | None = None, revision: str | None = None,
                token: str | None = None) -> Iterator[RawSample]:
    """Samples of any source as stored, before mapping."""
    src = resolve(source, split)
    if src.kind != "hub":
        for f in src.files:
            yield from _file_samples(str(f), lambda: open(f, "rb"))
        return
    from .hub import hub_errors, open_repo

    repo = open_repo(src.ref, revision, token)
    if repo.script is not None:
        from huggingface_hub import HfFileSystem

        fs = HfFileSystem(token=repo.token)
        _, files = repo.files_of(split)
        for path in files:
            with hub_errors(repo.repo_id, revision):
                yield from _file_samples(f"hf://{repo.url(path)}",
                                         lambda p=path: fs.open(repo.url(p), "rb", block_size=1 << 23))
        return
    import datasets

    with hub_errors(repo.repo_id, revision):
        ds = datasets.load_dataset(repo.repo_id, split=split, streaming=True, revision=revision, token=repo.token)
    if isinstance(ds, datasets.IterableDatasetDict):
        from .sources import several_splits_error

        if len(ds) > 1:
            raise several_splits_error(repo.repo_id, list(ds))
        ds = next(iter(ds.values()))
    for n, row in enumerate(ds):
        if "__key__" in row:
            members = {k: v for k, v in row.items() if not k.startswith("__") and v is not None}
            yield RawSample(str(row["__key__"]), members, str(row.get("__url__", repo.repo_id)), "tar")
        else:
            yield RawSample(str(row.get("order_id", f"row{n}")), dict(row), f"hub {repo.repo_id}", "columns")


def _file_samples(where: str, opener) -> Iterator[RawSample]:
    with opener() as f:
        for key, members, problem in file_samples(f, where):
            yield RawSample(key, members, where, "columns" if is_parquet(where) else "tar", problem)


# --------------------------------------------------------------------------- one sample

def inspect_sample(raw: RawSample) -> SampleReport:
    """Map and decode one sample, try to make it a ``Scene``, and describe all of it."""
    from ..sample import Scene

    rep = SampleReport(raw.key, raw.where)
    out = rep.lines
    out.append(f"sample {raw.key}  ({raw.where})")
    if raw.kind == "tar":
        mapped = map_sample(raw.key, raw.members, raw.where)
        row = mapped.row
        out.append(f"  members ({len(raw.members)}):")
        for m in mapped.members:
            size = _size(raw.members[m.suffix])
            note = "" if m.field in KNOWN_FIELDS or m.field in COLMAP_PARTS or m.field in (None, "__meta__") \
                else "  (not a HoHo field: unused)"
            if note:
                rep.unused.append(m)
            out.append(f"    {raw.key}.{m.suffix:<28} {size:>10}  -> {m.target}{note}")
            if m.field is None:
                rep.unmapped.append(f"{raw.key}.{m.suffix}")
        if mapped.meta_fields:
            out.append(f"  fields from objects: {', '.join(mapped.meta_fields)}")
        if mapped.renamed:
            out.append("  renamed: " + ", ".join(f"{k} -> {v}" for k, v in mapped.renamed.items()))
        if mapped.unused_fields:
            out.append(f"  unused (not HoHo fields): {', '.join(mapped.unused_fields)}")
        if mapped.colmap_files:
            out.append(f"  COLMAP files zipped into the row: {', '.join(mapped.colmap_files)}")
        if mapped.derived_ids:
            out.append("  image_ids: none stored; taken from the view tokens (sorted)")
        if mapped.view_order:
            out.append("  views ordered by: " + ", ".join(f"{k} {v}" for k, v in sorted(mapped.view_order.items())))
        problems = ([raw.problem] if raw.problem else []) + mapped.problems
        depth = mapped.depth
    else:
        row = canonical_row(raw.members)
        out.append(f"  columns ({len(raw.members)}):")
        for name, value in raw.members.items():
            note = "" if name in KNOWN_FIELDS else "  (not a HoHo field: unused)"
            out.append(f"    {name:<32} {_describe_column(value):>18}  -> {name}{note}")
        problems = [row[ERROR_KEY]] if ERROR_KEY in row else []
        depth = None
        if row.get("depth") and ERROR_KEY not in row:
            depth = map_sample(raw.key, {f"depth.{i}.png": d for i, d in enumerate(row["depth"])}).depth
    rep.missing = MappedSample(raw.key, raw.where, row, []).missing if ERROR_KEY not in row else []
    if rep.unmapped:
        out.append(f"  UNMAPPED members: {', '.join(rep.unmapped)}")
    if rep.missing:
        out.append(f"  MISSING fields the Scene needs: {', '.join(rep.missing)}")
        rep.suggestion = suggest_members(rep.unused + [m for m in mapped.unmapped] if raw.kind == "tar" else [],
                                         rep.missing, raw.members)
        if rep.suggestion:
            out.append(f"  try: --members '{rep.suggestion}'  (or {MEMBERS_ENV}; see docs/data_layouts.md)")
    out.extend(_decoded(row, depth))
    try:
        if problems:
            raise ValueError("; ".join(problems))
        scene = Scene.from_row(row)
    except Exception as exc:
        rep.scene_error = str(exc)
        out.append(f"  Scene: FAILED: {exc}")
        return rep
    out.extend(_scene_lines(scene))
    out.append("  Scene: OK" + ("" if not rep.unmapped else " (but some members were not mapped)"))
    return rep


#: what a member must look like to stand for a missing field: a per-view image, an array, bytes
_IMAGE_LIKE = IMAGE_FIELDS
_ARRAY_LIKE = ("K", "R", "t")


def suggest_members(candidates: list[Member], missing: list[str],
                    contents: Mapping[str, Any] | None = None) -> str | None:
    """A ``--members`` value mapping members of no HoHo meaning to the missing fields they may be:
    a per-view image member for an image field, an array member for a camera field, a bare or
    ``.zip`` member for the COLMAP model. An image member whose pixels say what it is
    (``imagekind``: one channel of more than 8 bits is depth, the Gestalt and ADE20K palettes
    are known) stands for that field only; ``contents`` gives the members' bytes by suffix.
    Among the rest that fit, the name most like the field's wins (``dmap`` -> depth); a name
    holding ``cm`` / ``mm`` gives depth that unit. None when nothing fits."""
    import difflib

    by_name: dict[str, list[Member]] = {}
    for m in candidates:
        by_name.setdefault(m.name or m.field or m.suffix.split(".")[0], []).append(m)
    kinds = {n: _content_kind(ms, contents) for n, ms in by_name.items()}

    def fits(n: str, want: str) -> bool:
        m = by_name[n][0]
        if want in _IMAGE_LIKE:
            return (m.ext in IMAGE_EXTS or (m.ext == "npy" and m.view is not None)) and kinds[n] in (None, want)
        if kinds[n] is not None:  # an image of known kind is no camera or COLMAP field
            return False
        if want in _ARRAY_LIKE:
            return m.ext in ("npy", "json", "txt")
        return m.ext in (None, "zip", "bin")

    wanted = [f.split(" or ")[0] for f in missing]  # "colmap_binary or colmap": a zip, binary first
    entries, used = [], set()
    for want in wanted:
        fit = [n for n in by_name if n not in used and fits(n, want)]
        fit = [n for n in fit if kinds[n] == want] or fit
        if not fit:
            continue
        best = max(fit, key=lambda n: difflib.SequenceMatcher(None, n.lower(), want.lower()).ratio())
        used.add(best)
        unit = next((u for u in ("cm", "mm") if u in best.lower()), None) if want == "depth" else None
        entries.append(f"{best}={want}" + (f":{unit}" if unit else ""))
    return ",".join(entries) or None


def _content_kind(members: list[Member], contents: Mapping[str, Any] | None, views: int = 3) -> str | None:
    """What the first ``views`` image members of one name hold, by their pixels (the most common
    answer), or None where the bytes are not given or say nothing."""
    if not contents:
        return None
    from .imagekind import image_kind

    found = Counter(k for m in members[:views]
                    if (m.ext in IMAGE_EXTS or m.ext == "npy") and m.suffix in contents
                    and (k := image_kind(contents[m.suffix])) is not None)
    return found.most_common(1)[0][0] if found else None


def _size(value: Any) -> str:
    n = len(value) if isinstance(value, (bytes, bytearray)) else None
    return f"{n:,} B" if n is not None else type(value).__name__


def _describe_column(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return f"list[{len(value)}]"
    if isinstance(value, (bytes, bytearray)):
        return f"{len(value):,} B"
    return type(value).__name__


def _decoded(row: dict[str, Any], depth) -> list[str]:
    out = []
    ids = row.get("image_ids")
    if isinstance(ids, list):
        out.append(f"  views: {len(ids)} (image ids {', '.join(map(str, ids[:4]))}{', ...' if len(ids) > 4 else ''})")
    for name in IMAGE_FIELDS:
        imgs = row.get(name)
        if isinstance(imgs, list) and imgs:
            kinds = Counter(f"{getattr(i, 'size', ('?', '?'))[0]}x{getattr(i, 'size', ('?', '?'))[1]} "
                            f"{getattr(i, 'mode', type(i).__name__)}" for i in imgs)
            out.append(f"  {name}: {len(imgs)} images, " + ", ".join(f"{n} x {k}" for k, n in kinds.items()))
    if depth is not None:
        basis = {"guess": "guessed from", "env": "set by S23DR_DEPTH_UNIT;",
                 "name": "named by the member;"}[depth.basis]
        out.append(f"  depth: stored as {depth.source}, unit {depth.unit} "
                   f"({basis} valid median "
                   f"{depth.median_raw:g} = {depth.median_raw * {'mm': 1e-3, 'cm': 1e-2, 'm': 1.0}[depth.unit]:.1f} m)"
                   + ("; converted to 16-bit mm" if depth.converted else ""))
    for name in COLMAP_FIELDS:
        if isinstance(row.get(name), (bytes, bytearray)):
            out.append(f"  COLMAP: {name}, " + _colmap_summary(row[name]))
    pose_only = row.get("pose_only_in_colmap")
    if isinstance(pose_only, list):
        out.append(f"  pose-only views: {sum(bool(p) for p in pose_only)} of {len(pose_only)}")
    if row.get("wf_vertices") is not None:
        classes = Counter(int(c) for c in row.get("wf_classifications") or [])
        names = ", ".join(f"{EDGE_CLASSES[c] if 0 <= c < len(EDGE_CLASSES) else c} {n}"
                          for c, n in sorted(classes.items()))
        out.append(f"  GT: {len(row['wf_vertices'])} vertices, {len(row.get('wf_edges') or [])} edges"
                   + (f", classes: {names}" if names else ""))
    else:
        out.append("  GT: none (test data)")
    return out


def _colmap_summary(blob: bytes) -> str:
    """Model kind and sizes of a zipped COLMAP model, read with pycolmap."""
    import pycolmap

    try:
        with zipfile.ZipFile(io.BytesIO(bytes(blob))) as zf:
            names = [os.path.basename(n) for n in zf.namelist()]
            kind = ("binary" if "cameras.bin" in names else "text" if "cameras.txt" in names else "unknown")
            layout = "rigs/frames" if any(n.startswith(("rigs.", "frames.")) for n in names) else "legacy"
            with tempfile.TemporaryDirectory() as tmp:
                zf.extractall(tmp)
                cams = [os.path.join(r, n) for r, _, fs in os.walk(tmp) for n in fs if n.startswith("cameras.")]
                rec = pycolmap.Reconstruction(os.path.dirname(cams[0]))
    except Exception as exc:
        return f"UNREADABLE ({type(exc).__name__}: {exc})"
    return (f"{kind} model, {layout} layout ({', '.join(sorted(set(names)))}): {len(rec.cameras)} cameras, "
            f"{len(rec.images)} images, {len(rec.points3D):,} points")


def _scene_lines(scene) -> list[str]:
    axis = int(np.argmax(np.abs(scene.up)))
    sign = "+" if scene.up[axis] > 0 else "-"
    sizes = Counter(f"{v.size[0]}x{v.size[1]}" for v in scene.views)
    return [f"  Scene: {len(scene.views)} views at COLMAP size {', '.join(sizes)}, {len(scene.points):,} points, "
            f"{sum(v.bpo is not None for v in scene.views)} BPO cameras, up axis {sign}{'XYZ'[axis]} "
            f"(|cos| {abs(scene.up[axis]):.2f}), variant {scene.variant}"]


# --------------------------------------------------------------------------- whole source

def inspect_source(source: str | os.PathLike, split: str | None = None, n: int = 3, revision: str | None = None,
                   token: str | None = None) -> list[SampleReport]:
    """Reports of the first ``n`` samples of a source."""
    return [inspect_sample(raw) for raw in islice(source_samples(source, split, revision, token), n)]


def summary_line(reports: list[SampleReport]) -> str:
    """One line: how many samples were understood, and what to look at when not."""
    bad = [r for r in reports if not r.ok]
    if not bad:
        return f"all {len(reports)} inspected samples map cleanly and become Scenes"
    unmapped = sorted({m.split(".", 1)[1] for r in bad for m in r.unmapped})
    missing = sorted({m for r in bad for m in r.missing})
    hints = sorted({r.suggestion for r in bad if r.suggestion})
    return (f"{len(bad)} of {len(reports)} inspected samples are not understood"
            + (f"; unmapped members: {', '.join(unmapped)}" if unmapped else "")
            + (f"; missing fields: {', '.join(missing)}" if missing else "")
            + "".join(f"; try --members '{h}'" for h in hints)
            + ("; Scene errors: " + " | ".join(r.scene_error for r in bad if r.scene_error)
               if any(r.scene_error for r in bad) else ""))


def check_row(row: dict[str, Any]) -> tuple[bool, str]:
    """``(ok, one line)``: whether a decoded row becomes a ``Scene``, and what it holds or why not."""
    from ..sample import Scene

    order_id = row.get("order_id", "?")
    if ERROR_KEY in row:
        return False, f"sample {order_id} could not be read: {row[ERROR_KEY]}"
    try:
        scene = Scene.from_row(row)
    except Exception as exc:
        return False, f"sample {order_id} does not become a Scene: {exc}"
    view = scene.views[0]
    gt = f"GT {len(scene.gt.vertices)} vertices / {len(scene.gt.edges)} edges" if scene.gt is not None else "no GT"
    return True, (f"sample {order_id} read: {len(scene.views)} views at {view.size[0]}x{view.size[1]}, "
                  f"{len(scene.points):,} COLMAP points, variant {scene.variant}, {gt}")
