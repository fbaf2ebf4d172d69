"""Data files -> canonical rows: tar shards (grouped by ``webdataset``) and parquet files.

Tar shards, local or streamed from the hub, are read with ``webdataset``'s tar iterator and
its grouping of consecutive members by key (the basename up to its first dot, plus the
folder); every sample is then mapped by ``members.map_sample``. Members whose basename
starts with ``.`` or ``_`` and names with no dot are skipped. A sample that cannot be mapped
or decoded, or that repeats a member, is logged and yielded as an error row
(``members.error_row``): the stream goes on. A file that is not a readable tar still raises.

Parquet files (a downloaded plain hub repo) are read in record batches with ``pyarrow``;
each row goes through ``members.canonical_row``.
"""
from __future__ import annotations

import logging
import os
import tarfile
from pathlib import Path
from typing import IO, Any, Iterator

from .members import canonical_row, decode_sample, error_row
from .names import DataError

log = logging.getLogger("s23dr.data")

#: rows per parquet record batch
PARQUET_BATCH = 8


def is_parquet(name: str | os.PathLike) -> bool:
    return os.fspath(name).endswith(".parquet")


def _wanted(name: str) -> bool:
    base = os.path.basename(name)
    return "." in base and not base.startswith((".", "_"))


def sample_key(name: str) -> tuple[str, str] | None:
    """``(key, suffix)`` of a tar member name as ``webdataset`` groups it (the folder and the
    basename up to its first dot; the rest), or None for a member the readers skip."""
    if not _wanted(name):
        return None
    folder, base = os.path.split(name)
    stem, suffix = base.split(".", 1)
    return (f"{folder}/{stem}" if folder else stem), suffix


def tar_headers(path: str | os.PathLike) -> Iterator[tuple[tarfile.TarFile, tarfile.TarInfo, str, str]]:
    """``(tar, info, key, suffix)`` of every member the readers keep, from the headers alone
    (an uncompressed tar is read by seeking past the data; ``tar`` can read a member's bytes)."""
    with tarfile.open(path, mode="r:*") as tar:
        while (info := tar.next()) is not None:
            if info.isfile() and (named := sample_key(info.name)) is not None:
                yield tar, info, *named


def tar_samples(fileobj: IO[bytes], where: str) -> Iterator[tuple[str, dict[str, bytes], str | None]]:
    """``(key, {member suffix: bytes}, problem)`` of each sample of a tar stream, undecoded.

    ``problem`` is None, or why the sample is bad although its members could be read
    (a member that appears twice).
    """
    from webdataset.tariterators import base_plus_ext, group_by_keys, tar_file_expander

    problems: dict[str, str] = {}

    def on_duplicate(exc: Exception) -> bool:  # group_by_keys' only error: a repeated member
        message = str(exc.args[0]) if exc.args else str(exc)
        name = message.split(": duplicate", 1)[0]
        key = base_plus_ext(name)[0] or name
        problems.setdefault(key, f"member {name!r} appears twice")
        return True  # keep the first copy, read on

    files = tar_file_expander([{"url": where, "stream": fileobj}], select_files=_wanted)
    for sample in group_by_keys(files, lcase=False, handler=on_duplicate):
        key = sample.pop("__key__")
        sample.pop("__url__", None)
        sample.pop("__local_path__", None)
        yield key, sample, problems.pop(key, None)


def read_tar(fileobj: IO[bytes], where: str, encoded: bool = False) -> Iterator[dict]:
    """Canonical rows (or error rows) of one tar stream (``encoded``: ``members`` docstring)."""
    for key, members, problem in tar_samples(fileobj, where):
        if problem is None:
            try:
                yield decode_sample(key, members, where, encoded)
                continue
            except DataError as exc:
                problem = str(exc)
        else:
            problem = f"{where}: {problem}"
        yield error_row(key, members, problem)


def read_parquet(fileobj: IO[bytes] | str, where: str, encoded: bool = False) -> Iterator[dict]:
    """Canonical rows of one parquet file, read a record batch at a time."""
    import pyarrow.parquet as pq

    for batch in pq.ParquetFile(fileobj).iter_batches(batch_size=PARQUET_BATCH):
        for row in batch.to_pylist():
            yield canonical_row(row, encoded)


def read_shard(path: str | os.PathLike, encoded: bool = False) -> Iterator[dict]:
    """Canonical rows of one local data file (tar shard or parquet); ``encoded``: image files
    stay bytes (``members`` docstring)."""
    where = os.fspath(path)
    if is_parquet(where):
        yield from read_parquet(where, where, encoded)
        return
    with open(where, "rb") as f:
        yield from read_tar(f, where, encoded)


def file_samples(fileobj: IO[bytes], where: str) -> Iterator[tuple[str, dict[str, Any], str | None]]:
    """Undecoded samples of one open data file: tar members, or a parquet row's columns."""
    if is_parquet(where):
        import pyarrow.parquet as pq

        for n, batch in enumerate(pq.ParquetFile(fileobj).iter_batches(batch_size=PARQUET_BATCH)):
            for k, row in enumerate(batch.to_pylist()):
                yield str(row.get("order_id", f"row{n * PARQUET_BATCH + k}")), row, None
        return
    yield from tar_samples(fileobj, where)


def raw_samples(path: str | os.PathLike) -> Iterator[tuple[str, dict[str, Any], str | None]]:
    """Undecoded samples of a local data file (``file_samples``)."""
    where = os.fspath(path)
    with open(where, "rb") as f:
        yield from file_samples(f, where)


def count_file(path: Path) -> int:
    """Samples of one data file, from the tar headers or the parquet metadata (nothing decoded)."""
    if is_parquet(path):
        import pyarrow.parquet as pq

        return pq.ParquetFile(path).metadata.num_rows
    n, key = 0, None
    for _, _, k, _ in tar_headers(path):
        if k != key:
            key, n = k, n + 1
    return n
