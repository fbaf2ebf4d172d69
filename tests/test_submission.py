"""Submission rows and files: round trips, the empty solution, rows kept after a crash."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from s23dr.sample import Wireframe
from s23dr.submission import (
    COLUMNS, SubmissionWriter, WriterConfig, convert, empty_row, finalize, parts_dir, read_rows,
    read_submission, submission_row, write_submission,
)

REPO = Path(__file__).resolve().parents[1]


def _wf(k: int) -> Wireframe:
    rng = np.random.default_rng(k)
    n = 3 + k
    return Wireframe(rng.normal(size=(n, 3)), np.array([[i, i + 1] for i in range(n - 1)]), np.arange(n - 1) % 10)


def _rows(n: int) -> list[dict]:
    return [submission_row(f"scene{k:03d}", _wf(k)) for k in range(n)]


@pytest.mark.parametrize("suffix", [".parquet", ".json"])
def test_round_trip_keeps_order_and_values(tmp_path, suffix):
    path = write_submission(_rows(5), tmp_path / f"submission{suffix}")
    rows = read_rows(path)
    assert [r["order_id"] for r in rows] == [f"scene{k:03d}" for k in range(5)]
    assert list(rows[0]) == list(COLUMNS)
    got = read_submission(path)
    for k in range(5):
        wf, want = got[f"scene{k:03d}"], _wf(k)
        np.testing.assert_array_equal(wf.vertices, want.vertices)
        np.testing.assert_array_equal(wf.edges, want.edges)
        np.testing.assert_array_equal(wf.classes, want.classes)
    assert not parts_dir(path).exists()


def test_parquet_schema_and_json_conversion(tmp_path):
    path = write_submission(_rows(3), tmp_path / "submission.parquet")
    table = pq.read_table(path)
    assert table.column_names == list(COLUMNS)
    assert str(table.schema.field("wf_vertices").type) == "list<element: list<element: double>>"
    js = convert(path, tmp_path / "submission.json")
    data = json.loads(js.read_text())
    assert [r["order_id"] for r in data] == ["scene000", "scene001", "scene002"]
    assert data[1]["wf_edges"] == _wf(1).edges.tolist()


def test_empty_row_is_the_empty_solution():
    row = empty_row("x")
    assert row == {"order_id": "x", "wf_vertices": [[0.0] * 3, [0.0] * 3], "wf_edges": [[0, 1]],
                   "wf_classifications": [0]}


def test_writer_keeps_rows_written_before_an_exception(tmp_path):
    path = tmp_path / "submission.parquet"
    with pytest.raises(RuntimeError):
        with SubmissionWriter(path, WriterConfig(flush_rows=2)) as writer:
            for row in _rows(5):
                writer.write(row)
            raise RuntimeError("boom")
    assert [r["order_id"] for r in read_rows(path)] == [f"scene{k:03d}" for k in range(5)]


def test_rows_flushed_before_a_hard_crash_survive(tmp_path):
    """A process killed mid-way (no close, no finally) leaves valid parts; they are recovered."""
    path = tmp_path / "submission.parquet"
    code = (
        "import os, sys\n"
        "from s23dr.sample import Wireframe\n"
        "from s23dr.submission import SubmissionWriter, WriterConfig\n"
        f"w = SubmissionWriter({str(path)!r}, WriterConfig(flush_rows=2))\n"
        "for k in range(5):\n"
        "    w.write_wireframe(f's{k}', Wireframe.empty())\n"
        "os._exit(9)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 9, proc.stderr
    assert not path.exists()
    assert list(read_submission(path)) == ["s0", "s1", "s2", "s3"]  # the 5th was still buffered
    finalize(path)
    assert [r["order_id"] for r in read_rows(path)] == ["s0", "s1", "s2", "s3"]
    assert not parts_dir(path).exists()


def test_a_new_writer_removes_stale_parts(tmp_path):
    path = tmp_path / "submission.parquet"
    w = SubmissionWriter(path, WriterConfig(flush_rows=1))
    w.write(empty_row("old"))  # never closed
    write_submission([empty_row("new")], path)
    assert list(read_submission(path)) == ["new"]
