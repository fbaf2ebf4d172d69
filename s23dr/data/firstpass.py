"""The order_ids of a local source, in reading order, from a cheap first pass over its files.

``script.py`` writes the whole submission (the empty solution in every row) before the first
prediction, so that a run killed at any moment leaves a complete file. The pass reads what
names a sample and nothing else:

- a tar shard: the member headers (an uncompressed tar is read by seeking past the data)
  and the few members that can hold the order_id: the JSON objects (``KEY.json``,
  ``KEY.meta.json``), a member of the ``order_id`` field (``order_id.txt``) and the
  ``order_id`` entry of an ``.npz`` object, never an image;
- a parquet file: its ``order_id`` column only (or, for webdataset rows, ``__key__`` and the
  JSON columns).

Each sample gets the order_id the readers give its row (``members.map_sample``,
``members.error_row``): the first such member in suffix order that names one, else the
sample key. A row with none (a parquet file without an ``order_id`` column) is named as the
runner names it, ``<row N>``. A hub id has no local files: ``None``.
"""
from __future__ import annotations

import json
import logging
import os
from typing import Any, Iterator, Mapping

from .members import _decode
from .names import Member, member_names, parse_member
from .shards import is_parquet, tar_headers
from .sources import resolve

log = logging.getLogger("s23dr.data")

_NONE = object()  # no member of the sample named an order_id


def order_ids(source: str | os.PathLike, split: str | None = None) -> list[str] | None:
    """The order_id of every sample of a local source, in the order the readers yield them;
    None for a hub id. A file that cannot be read ends the list there (so does the stream)."""
    src = resolve(source, split)
    if src.kind == "hub":
        return None
    out: list[str] = []
    for f in src.files:
        try:
            out.extend(parquet_order_ids(f, len(out)) if is_parquet(f) else tar_order_ids(f))
        except Exception as exc:
            log.warning("first pass over %s stopped at sample %d: %s: %s", f, len(out), type(exc).__name__, exc)
            break
    return out


def tar_order_ids(path: str | os.PathLike) -> Iterator[str]:
    """The order_ids of one tar shard's samples (headers and small members only)."""
    names = member_names()
    key: str | None = None
    found: dict[str, Any] = {}
    for tar, info, k, suffix in tar_headers(path):
        if k != key:
            if key is not None:
                yield _resolve(key, found)
            key, found = k, {}
        m = parse_member(suffix, names)
        if suffix in found or not _names_order_id(m):
            continue
        try:
            value = _member_value(tar.extractfile(info), m, names)
        except Exception:  # an unreadable member: the readers skip it too
            continue
        if value is not _NONE:
            found[suffix] = value
    if key is not None:
        yield _resolve(key, found)


def parquet_order_ids(path: str | os.PathLike, offset: int = 0) -> list[str]:
    """The order_ids of one parquet file (``offset``: rows before it in the stream)."""
    import pyarrow.parquet as pq

    pf = pq.ParquetFile(path)
    columns = pf.schema_arrow.names
    n = pf.metadata.num_rows
    if "__key__" in columns:  # webdataset rows: mapped as a tar sample's members
        names = member_names()
        wanted = [c for c in columns if c != "__key__" and _names_order_id(parse_member(c, names))]
        table = pf.read(columns=["__key__", *wanted]).to_pylist()
        return [_resolve(str(r["__key__"]), _row_values(r, wanted, names)) for r in table]
    if "order_id" not in columns:
        return [f"<row {offset + i}>" for i in range(n)]
    ids = pf.read(columns=["order_id"]).column(0).to_pylist()
    return [f"<row {offset + i}>" if v is None else str(v) for i, v in enumerate(ids)]


def _names_order_id(m: Member) -> bool:
    """A member that may give the row its order_id: an object of fields, or the field itself."""
    return m.problem is None and m.view is None and (m.field == "__meta__" or m.field == "order_id")


def _member_value(fileobj, m: Member, names: Mapping[str, tuple[str, str | None]]) -> Any:
    """The order_id a member gives (``_NONE`` if none); an ``.npz`` reads its one entry only."""
    if m.field == "order_id":
        return _decode(fileobj.read(), m.ext, "order_id")
    if m.ext == "npz":
        import numpy as np

        with np.load(fileobj, allow_pickle=False) as npz:
            keys = [k for k in npz.files if names.get(k, (k, None))[0] == "order_id"]
            return npz[keys[-1]].tolist() if keys else _NONE
    return _object_order_id(json.loads(fileobj.read()), names)


def _object_order_id(value: Any, names: Mapping[str, tuple[str, str | None]]) -> Any:
    """The order_id of a JSON object of fields, under any name mapped to it (the last wins)."""
    if not isinstance(value, dict):
        return _NONE
    out = _NONE
    for k, v in value.items():
        if names.get(k, (k, None))[0] == "order_id":
            out = v
    return out


def _row_values(row: Mapping[str, Any], columns: list[str], names) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for c in columns:
        v = row.get(c)
        if v is None:
            continue
        m = parse_member(c, names)
        try:
            value = (_decode(v, m.ext, "order_id") if m.field == "order_id"
                     else _object_order_id(_decode(v, m.ext, "__meta__"), names))
        except Exception:
            continue
        if value is not _NONE:
            out[c] = value
    return out


def _resolve(key: str, found: Mapping[str, Any]) -> str:
    """The first order_id in suffix order (as the readers merge members), else the key's basename."""
    for suffix in sorted(found):
        return str(found[suffix])
    return key.rsplit("/", 1)[-1]
