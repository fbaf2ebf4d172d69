"""Where rows come from: hub ids, local shards, the competition's ``/tmp/data``.

Every reader yields *canonical rows*: exactly a decoded hub row (``docs/hoho_format.md``
§1): ``PIL.Image`` lists for ``gestalt``/``ade``/``depth`` (depth 16-bit, millimetres; or,
read with ``encoded=True``, the PNG / JPEG / WebP files' bytes, decoded by ``Scene.from_row``),
``bytes`` for ``colmap_binary``/``colmap``, plain (nested) lists and scalars for the rest.
A sample that cannot be read becomes an *error row* ``{"order_id", "__error__": why}``
(``ERROR_KEY``), which ``Scene.from_row`` refuses, so the entry writes the empty solution
for it and goes on.

The package, one module a concern:

- ``sources``  what a source argument names (local files, ``/tmp/data``, hub id) and splits;
- ``names``    what a member's name stands for (field, view, extension; ``--members``);
- ``members``  one sample's members (tar members or hub columns) -> one canonical row;
- ``shards``   tar shards through ``webdataset``, parquet through ``pyarrow``;
- ``firstpass`` the order_ids of a local source, from the tar headers and small members only;
- ``hub``      hub ids: plain data repos via ``datasets``, loading-script repos via their files;
- ``writer``   canonical rows -> our own tar layout;
- ``inspect``  what each member of the first samples became (``python -m s23dr.data inspect``);
- ``download`` one split of a hub repo to a local folder (``python -m s23dr.data download``).

The layouts read are listed in ``docs/data_layouts.md``.
"""
from __future__ import annotations

import argparse
import logging
import os
from itertools import islice
from typing import Any, Iterator

from ..depth import DEPTH_UNIT_ENV
from .firstpass import order_ids
from .members import ERROR_KEY, ERROR_ROW_FIELDS, canonical_row, decode_sample, error_row, map_sample
from .names import (COLMAP_FIELDS, FLOAT32_FIELDS, IMAGE_FIELDS, MEMBERS_ENV, REQUIRED_FIELDS, DataError,
                    check_members)
from .shards import count_file, is_parquet, raw_samples, read_shard
from .sources import (COMPETITION_DATA, SHARD_SUFFIXES, Source, canonical_split, list_shards, resolve,
                      split_of)
from .writer import encode_sample, write_shards

log = logging.getLogger("s23dr.data")

__all__ = [
    "COLMAP_FIELDS", "COMPETITION_DATA", "DEPTH_UNIT_ENV", "ERROR_KEY", "ERROR_ROW_FIELDS", "FLOAT32_FIELDS",
    "IMAGE_FIELDS", "MEMBERS_ENV", "REQUIRED_FIELDS", "SHARD_SUFFIXES", "DataError", "Source", "add_members_arg",
    "add_source_args",
    "canonical_row", "canonical_split", "count", "decode_sample", "encode_sample", "error_row", "iter_rows",
    "list_shards", "load", "map_sample", "order_ids", "part_of", "read_shard", "resolve", "row_at", "source_options",
    "split_of", "write_shards",
]


def load(source: str | os.PathLike = COMPETITION_DATA, split: str | None = None, *,
         revision: str | None = None, token: str | None = None, trust_remote_code: bool = False,
         encoded: bool = False):
    """A streaming ``datasets.IterableDataset`` of canonical rows from any source.

    Local sources and loading-script hub repos have one generator shard per data file, so
    ``datasets.distributed.split_dataset_by_node`` and DataLoader workers split them without
    overlap. Rows pass through untouched (PIL images and bytes are not re-encoded). With
    ``encoded`` the PNG / JPEG / WebP images stay their files' bytes, for ``Scene.from_row`` to
    decode where the row is predicted (``members`` docstring).
    """
    import datasets

    src = resolve(source, split)
    if src.kind == "hub":
        from .hub import hub_dataset

        return hub_dataset(src.ref, split, revision, token, trust_remote_code, encoded)
    return datasets.IterableDataset.from_generator(_rows_of_files, gen_kwargs={"files": [str(s) for s in src.files],
                                                                               "encoded": encoded})


def iter_rows(source: str | os.PathLike = COMPETITION_DATA, split: str | None = None, *,
              revision: str | None = None, token: str | None = None,
              trust_remote_code: bool = False, encoded: bool = False) -> Iterator[dict]:
    """Plain-Python iterator of canonical rows (no ``datasets`` machinery for local sources).

    The source is resolved at once: a bad source raises ``DataError`` here, not on the first row.
    """
    src = resolve(source, split)
    if src.kind == "hub":
        return iter(load(source, split, revision=revision, token=token, trust_remote_code=trust_remote_code,
                         encoded=encoded))
    return _rows_of_files([str(s) for s in src.files], encoded)


def row_at(source: str | os.PathLike, index: int, split: str | None = None, **hub: Any) -> dict:
    """The ``index``-th row of a source (local shards skip earlier rows without decoding them).

    Raises ``DataError`` when that sample cannot be decoded, naming why.
    """
    src = resolve(source, split)
    if src.kind == "hub":
        row = next(islice(iter_rows(source, split, **hub), index, None), None)
    else:
        raw = ((key, members, str(f), problem) for f in src.files for key, members, problem in raw_samples(f))
        found = next(islice(raw, index, None), None)
        row = None
        if found is not None:
            key, members, where, problem = found
            if problem is not None:
                raise DataError(f"{where}: {problem}")
            row = canonical_row(members) if is_parquet(where) else decode_sample(key, members, where)
    if row is None:
        raise DataError(f"{os.fspath(source)!r} has no row {index}")
    if ERROR_KEY in row:
        raise DataError(row[ERROR_KEY])
    return row


def count(source: str | os.PathLike = COMPETITION_DATA, split: str | None = None) -> int:
    """Samples (rows ``iter_rows`` yields, error rows included) of a local source, from the tar
    headers and parquet metadata alone. Raises ``DataError`` for a hub id."""
    src = resolve(source, split)
    if src.kind == "hub":
        raise DataError(f"{src.ref!r} is a hub dataset id: its samples cannot be counted locally")
    return sum(count_file(f) for f in src.files)


def part_of(num_shards: int | None = None, shard_index: int | None = None) -> tuple[int, int]:
    """``(index, count)`` of this process's part of the input: the arguments, else torchrun's
    ``RANK`` / ``WORLD_SIZE``, else ``(0, 1)``."""
    num = num_shards if num_shards is not None else int(os.environ.get("WORLD_SIZE", "1"))
    index = shard_index if shard_index is not None else int(os.environ.get("RANK", "0"))
    if not 0 <= index < num:
        raise ValueError(f"shard index {index} is not in [0, {num})")
    return index, num


def _rows_of_files(files: list[str], encoded: bool = False) -> Iterator[dict]:
    for f in files:
        yield from read_shard(f, encoded)


# --------------------------------------------------------------------------- command lines

class MembersAction(argparse.Action):
    """``--members NAME=FIELD[:UNIT],...``: checked at once, then set as ``MEMBERS_ENV`` so that
    every reader of this process and of the workers it starts maps members by it."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, value: Any,
                 option_string: str | None = None) -> None:
        try:
            check_members(value)
        except DataError as exc:
            parser.error(str(exc))
        os.environ[MEMBERS_ENV] = value
        setattr(namespace, self.dest, value)


def add_members_arg(parser: argparse.ArgumentParser) -> None:
    """``--members``: the member names of a layout nobody foresaw (``docs/data_layouts.md``)."""
    parser.add_argument("--members", action=MembersAction, metavar="NAME=FIELD[:UNIT],...",
                        help=f"map tar member names to HoHo fields, e.g. 'dmap=depth:cm,intr=K' "
                             f"(also the {MEMBERS_ENV} environment variable; `inspect` suggests one)")


def add_source_args(parser: argparse.ArgumentParser, *, required: bool = True, default: str | None = None,
                    help: str | None = None) -> None:
    """``--data``, ``--split``, ``--revision``, ``--trust-remote-code``, ``--members``: the same on
    every command."""
    parser.add_argument("--data", required=required, default=default,
                        help=help or "source: shard folder/glob, competition folder or hub dataset id")
    add_members_arg(parser)
    parser.add_argument("--split", help="split to read (train, validation/val, test, public, private, or a "
                                        "path token); required where the source has several")
    parser.add_argument("--revision", help="hub branch, tag or commit (hub ids only)")
    parser.add_argument("--trust-remote-code", action="store_true",
                        help="run a hub repo's loading script (datasets < 4 only; see s23dr/data/hub.py)")


def source_options(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword arguments of ``load``/``iter_rows`` that ``add_source_args`` parsed."""
    return {"split": args.split, "revision": args.revision, "trust_remote_code": args.trust_remote_code}
