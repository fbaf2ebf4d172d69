"""Submission rows and files: the empty solution, an incremental crash-tolerant writer, a reader.

A submission has one row per scene with the columns of ``docs/hoho_format.md`` §4::

    order_id (str) | wf_vertices (list of [x, y, z]) | wf_edges (list of [i, j]) | wf_classifications (list of int)

``SubmissionWriter`` is made for a long run that may be cut short. Rows are buffered and
flushed every ``flush_rows`` rows or ``flush_seconds`` seconds as one small, complete parquet
file under ``<path>.parts/``; ``close()`` merges the parts into ``path`` (written to a
temporary name and renamed, so ``path`` is never half-written) and removes them. If the
process dies before ``close()``, everything flushed survives in the parts:
``finalize(path)`` (or ``read_submission``) recovers it. A path ending in ``.json`` is
finalised as a JSON list of row objects (the 2026 ``submission.json``); any other as parquet.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from .sample import Wireframe

log = logging.getLogger(__name__)

COLUMNS: tuple[str, ...] = ("order_id", "wf_vertices", "wf_edges", "wf_classifications")
PARTS_SUFFIX = ".parts"


def schema():
    """The pyarrow schema of a submission (imported lazily: pyarrow is heavy)."""
    import pyarrow as pa

    return pa.schema(
        [
            ("order_id", pa.string()),
            ("wf_vertices", pa.list_(pa.list_(pa.float64()))),
            ("wf_edges", pa.list_(pa.list_(pa.int64()))),
            ("wf_classifications", pa.list_(pa.int64())),
        ]
    )


def submission_row(order_id: str, wireframe: Wireframe) -> dict[str, Any]:
    """The submission row of one scene."""
    return {"order_id": str(order_id), **wireframe.to_row()}


def empty_row(order_id: str) -> dict[str, Any]:
    """The row of the competition's "empty solution" (scores 0, keeps the scene)."""
    return submission_row(order_id, Wireframe.empty())


def wireframe_of(row: Mapping[str, Any]) -> Wireframe:
    """The ``Wireframe`` of a submission (or GT) row."""
    classes = row.get("wf_classifications")
    edges = row.get("wf_edges")
    if classes is not None and edges is not None and len(classes) != len(edges):
        classes = None
    return Wireframe(_nested(row.get("wf_vertices"), 3), _nested(edges, 2), classes)


def _nested(value: Any, width: int) -> np.ndarray:
    """A list of lists (possibly numpy object arrays from parquet) as an (n, width) array."""
    if value is None or len(value) == 0:
        return np.zeros((0, width))
    return np.asarray([np.asarray(v, dtype=np.float64) for v in value]).reshape(-1, width)


# --------------------------------------------------------------------------- writer

@dataclass(frozen=True)
class WriterConfig:
    """When the writer flushes its buffer to a part file."""

    flush_rows: int = 16
    flush_seconds: float = 30.0


class SubmissionWriter:
    """Append submission rows; flushed parts survive a crash, ``close()`` writes ``path``.

    Use as a context manager; on an exception the rows written so far are still finalised.
    """

    def __init__(self, path: str | Path, config: WriterConfig = WriterConfig()):
        self.path = Path(path)
        self.config = config
        self.parts_dir = parts_dir(self.path)
        self._buffer: list[dict[str, Any]] = []
        self._n_parts = 0
        self._n_rows = 0
        self._last_flush = time.monotonic()
        self._closed = False
        if self.parts_dir.exists():
            log.warning("removing stale parts of an earlier run in %s", self.parts_dir)
            shutil.rmtree(self.parts_dir)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.parts_dir.mkdir(parents=True)

    @property
    def n_rows(self) -> int:
        """Rows written so far (flushed or buffered)."""
        return self._n_rows

    def write(self, row: Mapping[str, Any]) -> None:
        """Append one submission row (see ``submission_row``)."""
        if self._closed:
            raise ValueError(f"writer for {self.path} is closed")
        self._buffer.append({k: row[k] for k in COLUMNS})
        self._n_rows += 1
        due = time.monotonic() - self._last_flush >= self.config.flush_seconds
        if len(self._buffer) >= self.config.flush_rows or due:
            self.flush()

    def write_wireframe(self, order_id: str, wireframe: Wireframe) -> None:
        """Append the row of ``wireframe``."""
        self.write(submission_row(order_id, wireframe))

    def flush(self) -> None:
        """Write the buffered rows as one complete part file."""
        self._last_flush = time.monotonic()
        if not self._buffer:
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist(self._buffer, schema=schema())
        part = self.parts_dir / f"part-{self._n_parts:06d}.parquet"
        tmp = part.with_suffix(".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, part)
        self._n_parts += 1
        self._buffer.clear()

    def close(self) -> Path:
        """Flush, merge the parts into ``path`` and remove them; idempotent."""
        if not self._closed:
            self.flush()
            self._closed = True
            finalize(self.path)
        return self.path

    def __enter__(self) -> "SubmissionWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            log.error("finalising %s with the %d rows made before: %s", self.path, self._n_rows, exc_type.__name__)
        self.close()


def parts_dir(path: str | Path) -> Path:
    """Where the writer of ``path`` keeps its part files."""
    path = Path(path)
    return path.with_name(path.name + PARTS_SUFFIX)


def _read_parts(folder: Path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [pq.read_table(p) for p in sorted(folder.glob("part-*.parquet"))]
    if not tables:
        return pa.Table.from_pylist([], schema=schema())
    return pa.concat_tables(tables)


def finalize(path: str | Path) -> Path:
    """Merge the part files of ``path`` into ``path`` (atomically) and remove them."""
    path = Path(path)
    folder = parts_dir(path)
    if not folder.exists():
        raise FileNotFoundError(f"no parts to finalise for {path}")
    write_table(_read_parts(folder), path)
    shutil.rmtree(folder)
    return path


def write_table(table, path: str | Path) -> Path:
    """Write a submission table as parquet, or as a JSON list of rows when ``path`` ends in .json."""
    import pyarrow.parquet as pq

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if path.suffix.lower() == ".json":
        tmp.write_text(json.dumps(table.to_pylist()))
    else:
        pq.write_table(table, tmp, row_group_size=1024)
    os.replace(tmp, path)
    return path


def write_submission(rows: Iterable[Mapping[str, Any]], path: str | Path) -> Path:
    """Write a whole submission at once (rows from ``submission_row``)."""
    with SubmissionWriter(path) as writer:
        for row in rows:
            writer.write(row)
    return Path(path)


# --------------------------------------------------------------------------- reader

def read_table(path: str | Path):
    """The submission at ``path`` as a pyarrow table; falls back to its parts if unfinished."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.exists() and parts_dir(path).exists():
        log.warning("%s was not finalised; reading its parts", path)
        return _read_parts(parts_dir(path))
    if path.suffix.lower() == ".json":
        return pa.Table.from_pylist(json.loads(path.read_text()), schema=schema())
    return pq.read_table(path)


def read_rows(path: str | Path) -> list[dict[str, Any]]:
    """The submission rows at ``path``, in file order."""
    return read_table(path).to_pylist()


def read_submission(path: str | Path) -> dict[str, Wireframe]:
    """``order_id -> Wireframe`` of a submission file (parquet or JSON); the last duplicate wins."""
    out: dict[str, Wireframe] = {}
    for row in read_rows(path):
        oid = str(row["order_id"])
        if oid in out:
            log.warning("%s: duplicate order_id %r, keeping the last", path, oid)
        out[oid] = wireframe_of(row)
    return out


def convert(src: str | Path, dst: str | Path) -> Path:
    """Copy a submission to another file, converting between parquet and JSON by suffix."""
    return write_table(read_table(src), dst)
