"""Where rows come from: hub ids, local tar shards, the competition's ``/tmp/data``.

Every reader yields *canonical rows*: exactly a decoded hub row (``docs/hoho_format.md``
§1): ``PIL.Image`` lists for ``gestalt``/``ade``/``depth`` (depth 16-bit, millimetres),
``bytes`` for ``colmap_binary``/``colmap``, plain (nested) lists and scalars for the rest.

Sources, detected from the argument of ``load``/``iter_rows``/``list_shards``:

- an existing file, folder or glob of ``.tar`` shards: a local source. A folder whose
  shard paths contain ``public`` or ``private`` is the competition layout
  (``COMPETITION_DATA``): public shards first, then private, each in natural sort order;
  other shards beside them come last, with a warning. Other files (the 2026 ``.py``
  loader) are ignored. ``split`` keeps the shards whose path has ``split`` as a token.
- ``owner/name`` that is not a local path: a hub dataset id, read with
  ``datasets.load_dataset(id, split=split, streaming=True)``; rows are normalised to the
  canonical form (``canonical_row``).

Shard layout (what ``write_shards`` writes; ``read_shard`` reads it back losslessly)::

    {prefix}-00000.tar, {prefix}-00001.tar, ...   (``shard_size`` samples each)
    per sample, KEY = order_id (or ``sample{n:08d}`` when order_id is not [A-Za-z0-9_-]+):
      KEY.meta.json            every non-image, non-bytes field (order_id, image_ids, K, R, t,
                               wf_vertices, wf_edges, wf_classifications, pose_only_in_colmap,
                               ...) as JSON; K/R/t stored as float32 values (exact: JSON
                               floats round-trip; NaN/Infinity as Python's json writes them),
                               "_images": {field: view count} (checked on reading)
      KEY.colmap_binary.zip    2025 rows (the raw bytes), or
      KEY.colmap.zip           2026 rows
      KEY.gestalt.NN.png       RGB, NN = view index (two digits or more)
      KEY.ade.NN.png           RGB
      KEY.depth.NN.png         16-bit grayscale PNG, millimetres
      KEY.FIELD.png / .NN.png  any other image (list) field; KEY.FIELD.bin any other bytes

Shards are plain USTAR tars (readable by ``tar``, webdataset and ``datasets``' webdataset
builder); members are written sorted by name within a sample, with mtime 0, uid/gid 0,
empty user/group names and mode 0444, so the same rows give the same shard bytes.

The reader groups consecutive members by key (webdataset convention: the basename up to
its first dot, plus the folder) and maps each member ``KEY.FIELD[.NN].EXT`` (also
``FIELD_NN``/``FIELD-NN``) by its field name and extension, so it also reads similarly
laid-out foreign tars (hub shards' names are unpublished, §2).

Bad samples do not end the stream: a sample whose members cannot be mapped or decoded
(or that repeats a member) is logged and yielded as an *error row*
``{"order_id": ..., "__error__": "SHARD: cannot decode member KEY.gestalt.00.png: ..."}``
(``ERROR_KEY``; order_id from the sample's ``meta.json`` when that still decodes, else from
the key; the GT fields ``wf_*`` of that ``meta.json`` are kept so the scene still scores 0).
``Scene.from_row`` raises ``SceneError`` for an error row, so the runner writes the empty
solution for it and goes on. ``decode_sample`` and ``row_at`` still raise ``DataError``. A shard
that is not a readable tar at all still raises (its later samples cannot be found).
``count(source)`` counts the samples from the tar headers alone (no member is decoded).
"""
from __future__ import annotations

import glob as globlib
import io
import json
import logging
import os
import re
import tarfile
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np
from PIL import Image

log = logging.getLogger(__name__)

#: Where the competition snapshots the test repo (§2).
COMPETITION_DATA = Path("/tmp/data")
SHARD_SUFFIXES: tuple[str, ...] = (".tar", ".tar.gz", ".tgz")
#: per-view image fields of a canonical row
IMAGE_FIELDS: tuple[str, ...] = ("gestalt", "ade", "depth")
COLMAP_FIELDS: tuple[str, ...] = ("colmap_binary", "colmap")
#: camera fields stored as float32 (as on the hub)
FLOAT32_FIELDS: tuple[str, ...] = ("K", "R", "t")
#: other names for canonical fields seen in foreign tars
ALIASES: dict[str, str] = {"ade20k": "ade"}
IMAGE_EXTS: frozenset[str] = frozenset({"png", "jpg", "jpeg", "webp", "tif", "tiff", "bmp"})
#: PNG zlib level per image mode: 16-bit depth compresses slowly and little
PNG_LEVEL: dict[str, int] = {"I;16": 1}
PNG_LEVEL_DEFAULT = 6

_SAFE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_FIELD = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_MEMBER = re.compile(r"^(?P<name>.+?)(?:[._-](?P<idx>\d+))?\.(?P<ext>[A-Za-z0-9]+)$")
_HUB_ID = re.compile(r"^[\w.-]+/[\w.-]+$")
#: the field of an error row holding why its sample could not be decoded
ERROR_KEY = "__error__"
#: fields of a bad sample's meta.json kept in its error row (so its GT still scores)
ERROR_ROW_FIELDS: tuple[str, ...] = ("wf_vertices", "wf_edges", "wf_classifications")


class DataError(ValueError):
    """A source that cannot be read: nothing there, or a shard member that cannot be mapped."""


# --------------------------------------------------------------------------- sources

@dataclass(frozen=True)
class Source:
    """A resolved source: ``kind`` is "hub", "local" or "competition"."""

    kind: str
    ref: str
    shards: tuple[Path, ...] = ()


def resolve(source: str | os.PathLike = COMPETITION_DATA, split: str | None = None) -> Source:
    """Detect the kind of ``source`` and list its shards (none for a hub id)."""
    text = os.fspath(source)
    path = Path(text).expanduser()
    if path.exists():
        base = path if path.is_dir() else path.parent
        shards = _shards_under(path) if path.is_dir() else [path]
        kind = "local"
        if path.is_dir():
            shards, kind = _competition_order(path, shards)
    elif any(c in text for c in "*?["):
        static = re.split(r"[*?[]", text, maxsplit=1)[0]
        base = Path(os.path.dirname(static) or ".")
        shards = sorted((Path(p) for p in globlib.glob(text, recursive=True) if _is_shard(Path(p))),
                        key=_natural_key)
        if not shards:
            raise DataError(f"no .tar shards match {text!r}")
        kind = "local"
    elif _HUB_ID.match(text) and not text.startswith((".", "~")):
        return Source("hub", text)
    else:
        raise DataError(f"{text!r} does not exist (and is neither a glob nor a hub id 'owner/name')")
    if split is not None:
        kept = [s for s in shards if split.lower() in _tokens(s, base)]
        if not kept:
            raise DataError(f"no shard of {text!r} belongs to split {split!r}: {[str(s) for s in shards]}")
        shards = kept
    if not shards:
        raise DataError(f"no .tar shards under {text!r}")
    log.info("source %s: %s, %d shards", text, kind, len(shards))
    return Source(kind, text, tuple(shards))


def list_shards(source: str | os.PathLike = COMPETITION_DATA, split: str | None = None) -> list[Path]:
    """The shard files of a local source, in reading order."""
    src = resolve(source, split)
    if src.kind == "hub":
        raise DataError(f"{src.ref!r} is a hub dataset id: its shards are not local files")
    return list(src.shards)


def _is_shard(path: Path) -> bool:
    return path.is_file() and path.name.endswith(SHARD_SUFFIXES) and not path.name.startswith(".")


def _shards_under(root: Path) -> list[Path]:
    return sorted((p for p in root.rglob("*") if _is_shard(p)), key=_natural_key)


def _natural_key(path: Path) -> list[Any]:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", str(path))]


def _tokens(path: Path, base: Path) -> set[str]:
    """Lower-case name tokens of ``path`` below ``base`` (folders and file name)."""
    try:
        path = path.relative_to(base)
    except ValueError:
        path = Path(path.name)
    return set(re.split(r"[/\\._-]+", str(path).lower()))


def _competition_order(root: Path, shards: list[Path]) -> tuple[list[Path], str]:
    """Public shards, then private ones, then others; kind "competition" if any matched."""
    groups: dict[str, list[Path]] = {"public": [], "private": [], "other": []}
    for s in shards:
        rel = str(s.relative_to(root)).lower()
        groups["public" if "public" in rel else "private" if "private" in rel else "other"].append(s)
    if not groups["public"] and not groups["private"]:
        return shards, "local"
    if groups["other"]:
        log.warning("%s: %d shards are neither public nor private; read after them: %s",
                    root, len(groups["other"]), [str(p) for p in groups["other"]])
    log.info("%s: competition layout, %d public + %d private shards", root,
             len(groups["public"]), len(groups["private"]))
    return groups["public"] + groups["private"] + groups["other"], "competition"


# --------------------------------------------------------------------------- readers

def load(source: str | os.PathLike = COMPETITION_DATA, split: str | None = None,
         streaming: bool = True):
    """A ``datasets.IterableDataset`` of canonical rows from any source.

    Local sources have one generator shard per tar file, so
    ``datasets.distributed.split_dataset_by_node`` and DataLoader workers split them
    without overlap. The dataset has no Arrow ``features``: rows pass through untouched
    (PIL images and bytes are not re-encoded), so operations that infer features
    (``concatenate_datasets``, ``interleave_datasets``) do not apply: pass a folder or glob
    instead. Hub ids are loaded with ``streaming`` (``False`` downloads first).
    """
    import datasets

    src = resolve(source, split)
    if src.kind == "hub":
        return _load_hub(src.ref, split, streaming)
    return datasets.IterableDataset.from_generator(
        _rows_of_shards, gen_kwargs={"shards": [str(s) for s in src.shards]}
    )


def iter_rows(source: str | os.PathLike = COMPETITION_DATA, split: str | None = None) -> Iterator[dict]:
    """Plain-Python iterator of canonical rows (no ``datasets`` machinery for local sources).

    The source is resolved at once: a bad source raises here, not on the first row.
    """
    src = resolve(source, split)
    if src.kind == "hub":
        return iter(_load_hub(src.ref, split, True))
    return _rows_of_shards([str(s) for s in src.shards])


def row_at(source: str | os.PathLike, index: int, split: str | None = None) -> dict:
    """The ``index``-th row of a source (local shards skip earlier rows without decoding them)."""
    src = resolve(source, split)
    if src.kind == "hub":
        row = next(islice(iter(_load_hub(src.ref, split, True)), index, None), None)
    else:
        raw = (s for shard in src.shards for s in _samples(shard))
        found = next(islice(raw, index, None), None)
        if found is not None and found[3] is not None:
            raise DataError(found[3])
        row = decode_sample(*found[:3]) if found is not None else None
    if row is None:
        raise DataError(f"{os.fspath(source)!r} has no row {index}")
    return row


def _rows_of_shards(shards: list[str]) -> Iterator[dict]:
    for shard in shards:
        yield from read_shard(shard)


def _load_hub(repo_id: str, split: str | None, streaming: bool):
    import datasets

    log.info("loading hub dataset %s (split=%s, streaming=%s)", repo_id, split, streaming)
    ds = datasets.load_dataset(repo_id, split=split, streaming=streaming)
    if isinstance(ds, Mapping):  # no split: every split, in the hub's order
        log.info("%s: reading splits %s", repo_id, list(ds))
        parts = [d if streaming else d.to_iterable_dataset() for d in ds.values()]
        ds = parts[0] if len(parts) == 1 else datasets.concatenate_datasets(parts)
    elif not streaming:
        ds = ds.to_iterable_dataset()
    # map() updates rows; drop the hub's own columns (e.g. webdataset's "gestalt.0.png")
    return ds.map(canonical_row, remove_columns=ds.column_names)


def read_shard(path: str | os.PathLike) -> Iterator[dict]:
    """Canonical rows of one tar shard (consecutive members grouped by key).

    A sample that cannot be decoded gives an error row (``error_row``), logged, and
    reading goes on with the next sample.
    """
    for key, members, where, problem in _samples(path):
        if problem is None:
            try:
                yield decode_sample(key, members, where)
                continue
            except DataError as exc:
                problem = str(exc)
        yield error_row(key, members, problem)


def error_row(key: str, members: Mapping[str, Any], problem: str) -> dict:
    """The row standing for a sample that cannot be decoded: ``{"order_id", "__error__"}``
    (plus the GT fields of its ``meta.json`` when that decodes); logs ``problem``."""
    row: dict[str, Any] = {}
    meta = members.get("meta.json", members.get("json"))
    if meta is not None:
        try:
            value = _decode_value(meta, "json")
            if isinstance(value, dict):
                row = {k: value[k] for k in ("order_id", *ERROR_ROW_FIELDS) if k in value}
        except Exception:  # the meta itself is what is broken
            row = {}
    row.setdefault("order_id", key.rsplit("/", 1)[-1])
    row["order_id"] = str(row["order_id"])
    row[ERROR_KEY] = problem
    log.error("sample %s (order_id %s) cannot be read, going on without it: %s", key, row["order_id"], problem)
    return row


def _member_key(info: tarfile.TarInfo) -> tuple[str, str] | None:
    """``(sample key, member suffix)`` of a tar member, or None for members that are skipped."""
    if not info.isfile():
        return None
    folder, base = os.path.split(info.name)
    if base.startswith((".", "_")) or "." not in base:
        return None
    stem, suffix = base.split(".", 1)
    return (f"{folder}/{stem}" if folder else stem), suffix


def _samples(path: str | os.PathLike) -> Iterator[tuple[str, dict[str, bytes], str, str | None]]:
    """``(key, {member suffix: bytes}, shard, problem)`` of each sample of a shard, undecoded.

    ``problem`` is None, or why the sample is bad although its members could be read
    (a member that appears twice).
    """
    where = os.fspath(path)
    key: str | None = None
    members: dict[str, bytes] = {}
    problem: str | None = None
    with tarfile.open(where, mode="r|*") as tar:
        for info in tar:
            got = _member_key(info)
            if got is None:
                log.debug("%s: skipping member %s", where, info.name)
                continue
            k, suffix = got
            if k != key and key is not None:
                yield key, members, where, problem
                members, problem = {}, None
            key = k
            if suffix in members:
                problem = problem or f"{where}: member {info.name!r} appears twice"
                continue
            members[suffix] = tar.extractfile(info).read()
    if key is not None:
        yield key, members, where, problem


def count(source: str | os.PathLike = COMPETITION_DATA, split: str | None = None) -> int:
    """Number of samples (rows ``iter_rows`` yields, error rows included) of a local source.

    Reads only the tar headers (uncompressed shards are seeked through, nothing is decoded).
    Raises ``DataError`` for a hub id (its size is not known without reading it).
    """
    src = resolve(source, split)
    if src.kind == "hub":
        raise DataError(f"{src.ref!r} is a hub dataset id: its samples cannot be counted locally")
    n = 0
    for shard in src.shards:
        key = None
        with tarfile.open(shard, mode="r:*") as tar:
            while (info := tar.next()) is not None:
                got = _member_key(info)
                if got is not None and got[0] != key:
                    key = got[0]
                    n += 1
    return n


def decode_sample(key: str, members: Mapping[str, Any], where: str = "<sample>") -> dict:
    """One canonical row from ``{member suffix: bytes or decoded value}`` of sample ``key``."""
    row: dict[str, Any] = {}
    lists: dict[str, dict[int, Any]] = {}
    counts: dict[str, int] = {}
    for suffix in sorted(members):
        value = members[suffix]
        m = _MEMBER.match(suffix if "." in suffix else f"{'meta' if suffix == 'json' else suffix}.{suffix}")
        if m is None:
            raise DataError(f"{where}: cannot map member {key}.{suffix} (expected FIELD[.NN].EXT)")
        name, idx, ext = ALIASES.get(m["name"], m["name"]), m["idx"], m["ext"].lower()
        try:
            value = _decode_value(value, ext)
        except DataError:
            raise DataError(f"{where}: cannot map member {key}.{suffix}: unknown extension {ext!r}") from None
        except Exception as exc:
            raise DataError(f"{where}: cannot decode member {key}.{suffix}: {exc}") from exc
        if ext == "json" and name == "meta" and idx is None:
            if not isinstance(value, dict):
                raise DataError(f"{where}: member {key}.{suffix} is not a JSON object")
            counts = value.pop("_images", {}) or {}
            _merge(row, value, where, f"{key}.{suffix}")
        elif idx is not None:
            lists.setdefault(name, {})[int(idx)] = value
        else:
            _merge(row, {name: value}, where, f"{key}.{suffix}")
    for name, items in lists.items():
        n = max(items) + 1
        missing = sorted(set(range(n)) - set(items))
        if missing:
            raise DataError(f"{where}: sample {key}: field {name!r} lacks views {missing}")
        _merge(row, {name: [items[i] for i in range(n)]}, where, f"{key}.{name}.NN")
    for name, n in counts.items():
        got = len(row.get(name, []))
        if name not in row and n == 0:
            row[name] = []
        elif got != n:
            raise DataError(f"{where}: sample {key}: {n} {name!r} images expected, {got} found")
    for name in FLOAT32_FIELDS:  # JSON holds float32 values exactly; keep them float32-exact
        if isinstance(row.get(name), list):
            row[name] = _float32_lists(row[name])
    row.setdefault("order_id", key.rsplit("/", 1)[-1])
    return row


def _merge(row: dict, fields: Mapping[str, Any], where: str, member: str) -> None:
    for name, value in fields.items():
        if name in row:
            raise DataError(f"{where}: member {member!r} repeats field {name!r}")
        row[name] = value


def _decode_value(value: Any, ext: str) -> Any:
    """Decode raw member bytes by extension; values already decoded pass through."""
    if ext in IMAGE_EXTS:
        if isinstance(value, Image.Image):
            return value
        if isinstance(value, Mapping) and "bytes" in value:
            value = value["bytes"]
        img = Image.open(io.BytesIO(bytes(value)))
        img.load()
        return img
    if ext == "json":
        return json.loads(value) if isinstance(value, (bytes, bytearray, str)) else value
    if ext == "npy":
        if isinstance(value, (bytes, bytearray)):
            value = np.load(io.BytesIO(value), allow_pickle=False)
        return np.asarray(value).tolist()
    if ext in ("zip", "bin"):
        return bytes(value)
    if ext == "txt":
        return value.decode("utf-8") if isinstance(value, (bytes, bytearray)) else str(value)
    raise DataError(ext)


def _float32_lists(value: Any) -> Any:
    try:
        return np.asarray(value, dtype=np.float32).tolist()
    except (TypeError, ValueError):  # ragged or non-numeric: leave as stored
        return value


def canonical_row(row: Mapping[str, Any]) -> dict:
    """A hub row in canonical form: webdataset-style rows are mapped, arrays become lists,
    ``{"bytes": ...}`` images become PIL images."""
    if "__key__" in row:
        members = {k: v for k, v in row.items() if not k.startswith("__") and v is not None}
        key = str(row["__key__"])
        try:
            return decode_sample(key, members, str(row.get("__url__", "<hub>")))
        except DataError as exc:  # one bad sample must not end the stream
            return error_row(key, members, str(exc))
    out: dict[str, Any] = {}
    for name, value in row.items():
        if name in IMAGE_FIELDS and isinstance(value, (list, tuple)):
            out[name] = [_decode_value(v, "png") if v is not None else None for v in value]
        elif isinstance(value, (bytes, bytearray, memoryview)):
            out[name] = bytes(value)
        elif isinstance(value, np.ndarray):
            out[name] = value.tolist()
        elif isinstance(value, (list, tuple)):
            out[name] = [v.tolist() if isinstance(v, np.ndarray) else v for v in value]
        else:
            out[name] = value
    return out


# --------------------------------------------------------------------------- writer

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
            meta[name] = _float32_lists(_jsonable(value))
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
