"""Submission rows and files: round trips, the empty solution, a file complete on disk at every moment."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from s23dr.sample import Wireframe
from s23dr.submission import (
    COLUMNS, FLUSH_ROWS_ENV, FLUSH_SECONDS_ENV, SubmissionWriter, WriterConfig, convert, empty_row, read_rows,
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
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"submission{suffix}"]  # no temporary left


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


def _ids(path) -> list[str]:
    return [r["order_id"] for r in read_rows(path)]


def test_the_file_holds_every_row_from_the_start_and_fills_in_order(tmp_path):
    """Given the order_ids, the file is whole before any row is written; each flush rewrites it
    with the rows so far in their slots, the rest the empty solution; copies follow it."""
    path, copy = tmp_path / "submission.parquet", tmp_path / "submission.json"
    ids = [f"scene{k:03d}" for k in range(5)]
    rows = _rows(5)
    with SubmissionWriter(path, WriterConfig(flush_rows=2, flush_seconds=0), ids, copies=[path, copy]) as writer:
        for p in (path, copy):
            assert read_rows(p) == [empty_row(i) for i in ids]
        writer.write(rows[0])
        assert read_rows(path)[0] == empty_row(ids[0])  # pending: 1 < flush_rows
        writer.write(rows[1])
        for p in (path, copy):
            got = read_rows(p)
            assert _ids(p) == ids and got[:2] == rows[:2]
            assert got[2:] == [empty_row(i) for i in ids[2:]]
        writer.write(submission_row("stray", _wf(9)))  # not in the first pass: appended
        writer.write(rows[2])
        assert _ids(path) == ids + ["stray"]
    assert _ids(path) == _ids(copy) == ids + ["stray"]
    assert read_rows(path)[3:5] == [empty_row(i) for i in ids[3:]]
    assert writer.n_rows == 4 and writer.n_file_rows == 6


def test_duplicate_order_ids_fill_their_slots_in_turn(tmp_path):
    path = tmp_path / "submission.parquet"
    with SubmissionWriter(path, WriterConfig(flush_rows=1), ["a", "b", "a"]) as writer:
        writer.write_wireframe("a", _wf(1))
        writer.write_wireframe("b", _wf(2))
    got = read_submission(path)  # the last duplicate wins there, so read the rows
    rows = read_rows(path)
    assert [r["order_id"] for r in rows] == ["a", "b", "a"]
    assert len(rows[0]["wf_vertices"]) == len(_wf(1).vertices) and rows[2] == empty_row("a")
    assert set(got) == {"a", "b"}


def test_rows_wait_at_most_flush_seconds_even_when_no_row_follows(tmp_path):
    """The timer rewrites the file while the writing thread is blocked (a hung worker)."""
    path = tmp_path / "submission.parquet"
    with SubmissionWriter(path, WriterConfig(flush_rows=100, flush_seconds=0.2), ["a", "b"]) as writer:
        writer.write_wireframe("a", _wf(1))
        deadline = time.monotonic() + 10
        while read_rows(path)[0] == empty_row("a") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert read_rows(path)[0] != empty_row("a")
        assert read_rows(path)[1] == empty_row("b")


def test_a_hard_kill_leaves_a_whole_file_with_the_rows_flushed(tmp_path):
    """A process killed mid-way (no close, no finally) leaves a complete, readable file."""
    path = tmp_path / "submission.parquet"
    code = (
        "import os, sys\n"
        "from s23dr.sample import Wireframe\n"
        "from s23dr.submission import SubmissionWriter, WriterConfig\n"
        f"w = SubmissionWriter({str(path)!r}, WriterConfig(flush_rows=2, flush_seconds=0),\n"
        "                      [f's{k}' for k in range(6)])\n"
        "for k in range(5):\n"
        "    w.write_wireframe(f's{k}', Wireframe(Wireframe.empty().vertices + 1, Wireframe.empty().edges))\n"
        "os._exit(9)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 9, proc.stderr
    rows = read_rows(path)
    assert [r["order_id"] for r in rows] == [f"s{k}" for k in range(6)]
    assert [r["wf_vertices"][0] for r in rows] == [[1.0] * 3] * 4 + [[0.0] * 3] * 2  # the 5th was pending


def test_flush_settings_from_the_environment(monkeypatch):
    monkeypatch.setenv(FLUSH_ROWS_ENV, "1")
    monkeypatch.setenv(FLUSH_SECONDS_ENV, "0.5")
    assert WriterConfig.from_env() == WriterConfig(1, 0.5)
    monkeypatch.delenv(FLUSH_ROWS_ENV)
    monkeypatch.delenv(FLUSH_SECONDS_ENV)
    assert WriterConfig.from_env() == WriterConfig()


def test_a_fork_waits_for_a_rewrite_in_progress():
    """A fork (the worker pool's) while a writer's timer thread is inside a rewrite waits for it to
    end, so the child never inherits pyarrow's locks held mid-write."""
    import os
    import threading
    import time

    from s23dr import submission

    inside, done = threading.Event(), []

    def rewrite():
        with submission._REWRITING:
            inside.set()
            time.sleep(0.5)
            done.append(time.monotonic())

    t = threading.Thread(target=rewrite)
    t.start()
    inside.wait()
    pid = os.fork()
    if pid == 0:
        os._exit(0)
    forked = time.monotonic()
    os.waitpid(pid, 0)
    t.join()
    assert done and forked >= done[0]
