"""Submission rows and files: the empty solution, a writer whose file is always complete, a reader.

A submission has one row per scene with the columns of ``docs/hoho_format.md`` §4::

    order_id (str) | wf_vertices (list of [x, y, z]) | wf_edges (list of [i, j]) | wf_classifications (list of int)

``SubmissionWriter`` is made for a run that may be killed at any moment (the competition's
runner SIGKILLs the entry at its time limit, then uploads whatever file is there, and a
missing file fails the submission). Given the run's ``order_ids`` (``s23dr.data.order_ids``,
a cheap first pass over the data), it writes the whole submission at once, the empty
solution in every row, and then rewrites it as predictions fill the rows: every
``flush_rows`` rows, every ``flush_seconds`` seconds (a background thread, so rows made
before a hang are on disk too) and at ``close()``. Every rewrite goes to a temporary name
and is renamed over the file (``os.replace``), so the file on disk is always a complete,
readable submission. A path ending in ``.json`` is written as a JSON list of row objects
(the 2026 ``submission.json``); any other as parquet. ``copies`` are more paths rewritten
with it (every name of ``submission_filenames``).
"""
from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .sample import Wireframe

log = logging.getLogger(__name__)

COLUMNS: tuple[str, ...] = ("order_id", "wf_vertices", "wf_edges", "wf_classifications")

#: held while any writer rewrites its files. The worker pool forks while a writer's timer thread
#: may be inside pyarrow: a fork waits for the rewrite to end, so no child inherits a lock held by it
_REWRITING = threading.Lock()
if hasattr(os, "register_at_fork"):
    os.register_at_fork(before=_REWRITING.acquire, after_in_parent=_REWRITING.release,
                        after_in_child=_REWRITING.release)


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

#: environment variables overriding ``WriterConfig``'s fields (``WriterConfig.from_env``)
FLUSH_ROWS_ENV = "S23DR_FLUSH_ROWS"
FLUSH_SECONDS_ENV = "S23DR_FLUSH_SECONDS"


@dataclass(frozen=True)
class WriterConfig:
    """When the writer rewrites its file(s): after ``flush_rows`` new rows, or ``flush_seconds``
    after the first row not yet on disk (0 or less: only by rows and at close)."""

    flush_rows: int = 16
    flush_seconds: float = 30.0

    @classmethod
    def from_env(cls) -> "WriterConfig":
        """The defaults, overridden by ``S23DR_FLUSH_ROWS`` / ``S23DR_FLUSH_SECONDS`` where set."""
        default = cls()
        rows = os.environ.get(FLUSH_ROWS_ENV)
        seconds = os.environ.get(FLUSH_SECONDS_ENV)
        return cls(max(1, int(rows)) if rows else default.flush_rows,
                   float(seconds) if seconds else default.flush_seconds)


class SubmissionWriter:
    """Fill the rows of a submission file that is complete on disk from the start.

    ``order_ids``: the run's samples in input order; each gets the empty solution until its
    row is written. A row is put in the first unfilled slot of its order_id; a row whose
    order_id has no slot left is appended after them (``order_ids`` None: every row is).
    Use as a context manager; on an exception the rows written so far are still written.
    """

    def __init__(self, path: str | Path, config: WriterConfig = WriterConfig(),
                 order_ids: Sequence[str] | None = None, copies: Iterable[str | Path] = ()):
        self.path = Path(path)
        self.paths = (self.path, *(Path(p) for p in copies if Path(p) != self.path))
        self.config = config
        empty = empty_row("")
        self._rows: list[dict[str, Any]] = [{**empty, "order_id": str(oid)} for oid in order_ids or ()]
        self._parquet = [p for p in self.paths if p.suffix.lower() != ".json"]
        self._json = [p for p in self.paths if p.suffix.lower() == ".json"]
        # a JSON file is rewritten from each row's text, made once: re-serialising every row at
        # every rewrite costs seconds on a file of thousands
        blank = _json_text(empty)[len('{"order_id": ""'):]  # the empty solution's text after its order_id
        self._texts = [f'{{"order_id": {json.dumps(r["order_id"])}{blank}' for r in self._rows] if self._json else []
        self._slots: dict[str, deque[int]] = {}
        for i, row in enumerate(self._rows):
            self._slots.setdefault(row["order_id"], deque()).append(i)
        self._extra: list[dict[str, Any]] = []
        self._extra_texts: list[str] = []
        self._n_rows = 0
        self._pending = 0  # rows written since the last rewrite
        self._since: float | None = None  # when the first of them came
        self._closed = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._warned = False
        for p in self.paths:
            p.parent.mkdir(parents=True, exist_ok=True)
        with self._lock:
            self._rewrite()
        self._thread: threading.Thread | None = None
        if config.flush_seconds > 0:
            self._thread = threading.Thread(target=self._tick, name="submission-writer", daemon=True)
            self._thread.start()

    @property
    def n_rows(self) -> int:
        """Rows written so far (on disk or pending)."""
        return self._n_rows

    @property
    def n_file_rows(self) -> int:
        """Rows the file holds: one per order_id, and those that came without a slot."""
        return len(self._rows) + len(self._extra)

    def write(self, row: Mapping[str, Any]) -> None:
        """Put one submission row (see ``submission_row``) in its slot."""
        if self._closed:
            raise ValueError(f"writer for {self.path} is closed")
        row = {k: row[k] for k in COLUMNS}
        row["order_id"] = str(row["order_id"])
        with self._lock:
            slots = self._slots.get(row["order_id"])
            if slots:
                i = slots.popleft()
                self._rows[i] = row
                if self._json:
                    self._texts[i] = _json_text(row)
            else:
                if self._rows and not self._warned:
                    self._warned = True
                    log.warning("%s: order_id %r is not among the %d of the first pass; appending it (and any "
                                "other such) after them", self.path, row["order_id"], len(self._rows))
                self._extra.append(row)
                if self._json:
                    self._extra_texts.append(_json_text(row))
            self._n_rows += 1
            self._pending += 1
            if self._since is None:
                self._since = time.monotonic()
            if self._pending >= self.config.flush_rows or self._due():
                self._rewrite()

    def write_wireframe(self, order_id: str, wireframe: Wireframe) -> None:
        """Write the row of ``wireframe``."""
        self.write(submission_row(order_id, wireframe))

    def flush(self) -> None:
        """Rewrite the file(s) now if rows came since the last rewrite."""
        with self._lock:
            if self._pending:
                self._rewrite()

    def close(self) -> Path:
        """Stop the timer and write the file(s) a last time; idempotent."""
        if not self._closed:
            self._closed = True
            self._stop.set()
            if self._thread is not None:
                self._thread.join()
            with self._lock:
                self._rewrite()
        return self.path

    def _due(self) -> bool:
        return (self.config.flush_seconds > 0 and self._since is not None
                and time.monotonic() - self._since >= self.config.flush_seconds)

    def _tick(self) -> None:
        """The timer: rewrite when rows have waited ``flush_seconds`` (the main thread may be
        blocked waiting on a worker)."""
        step = min(1.0, max(0.05, self.config.flush_seconds / 4))
        while not self._stop.wait(step):
            with self._lock:
                if self._pending and self._due():
                    self._rewrite()

    def _rewrite(self) -> None:
        """Every path rewritten atomically with all the rows (the lock held)."""
        with _REWRITING:
            self._write_files()
        self._pending, self._since = 0, None

    def _write_files(self) -> None:
        if self._parquet:
            import pyarrow as pa

            table = pa.Table.from_pylist(self._rows + self._extra, schema=schema())
            for p in self._parquet:
                write_table(table, p)
        if self._json:
            text = "[" + ", ".join(self._texts + self._extra_texts) + "]"  # what json.dumps gives the list
            for p in self._json:
                _replace(p, lambda tmp: tmp.write_text(text))

    def __enter__(self) -> "SubmissionWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            log.error("writing %s with the %d rows made before: %s", self.path, self._n_rows, exc_type.__name__)
        self.close()


def write_table(table, path: str | Path) -> Path:
    """Write a submission table as parquet, or as a JSON list of rows when ``path`` ends in .json."""
    import pyarrow.parquet as pq

    path = Path(path)
    if path.suffix.lower() == ".json":
        return _replace(path, lambda tmp: tmp.write_text(json.dumps(table.to_pylist())))
    return _replace(path, lambda tmp: pq.write_table(table, tmp, row_group_size=1024))


def _replace(path: Path, write) -> Path:
    """``write(tmp)`` to a temporary name beside ``path``, then renamed over it: ``path`` is
    always either the old file or the new one, whole."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)
    return path


def _json_text(row: Mapping[str, Any]) -> str:
    """One row as the JSON file holds it: its values cast to the schema's types first."""
    import pyarrow as pa

    return json.dumps(pa.Table.from_pylist([row], schema=schema()).to_pylist()[0])


def write_submission(rows: Iterable[Mapping[str, Any]], path: str | Path) -> Path:
    """Write a whole submission at once (rows from ``submission_row``)."""
    with SubmissionWriter(path) as writer:
        for row in rows:
            writer.write(row)
    return Path(path)


# --------------------------------------------------------------------------- reader

def read_table(path: str | Path):
    """The submission at ``path`` as a pyarrow table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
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
