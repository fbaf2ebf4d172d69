"""The streaming loop: one result per row in order, failures as empty rows, the time guard."""
from __future__ import annotations

import copy
import functools
import logging
import time

import pytest

import standin_methods  # noqa: F401  (registers the stand-in methods)
from rowfactory import corrupt_zip, tiny_row
from s23dr.run.runner import EMPTY, predict_rows


@functools.lru_cache(maxsize=None)
def _row(seed: int, variant: str) -> dict:
    return tiny_row(variant, seed=seed, n_views=2, size=(48, 36), n_points=120)


def rows(n: int, corrupt: tuple[int, ...] = ()) -> list[dict]:
    """``n`` tiny rows (order ids ``tiny{variant}_{k:04d}``), the ``corrupt`` ones with a broken ZIP."""
    out = []
    for k in range(n):
        row = copy.copy(_row(k, "2025" if k % 2 == 0 else "2026"))
        if k in corrupt:
            key = "colmap_binary" if "colmap_binary" in row else "colmap"
            row[key] = corrupt_zip(row[key])
        out.append(row)
    return out


def collect(data, method, **kw):
    results = []
    summary = predict_rows(data, method, on_result=results.append, progress=False, **kw)
    return results, summary


@pytest.mark.parametrize("workers", [1, 2])
def test_one_result_per_row_in_order_and_a_corrupt_row_is_empty(workers, caplog):
    data = rows(5, corrupt=(1,))
    with caplog.at_level(logging.WARNING, logger="s23dr.run.runner"):
        results, summary = collect(data, "standin-gt", workers=workers, fallback=None)
    assert [r.order_id for r in results] == [r["order_id"] for r in data]
    assert [r.index for r in results] == list(range(5))
    bad = results[1]
    assert bad.method == EMPTY and bad.failed and bad.wireframe.is_empty
    assert "COLMAP" in bad.reason
    assert "tiny2026_0001" in caplog.text and "empty solution" in caplog.text
    assert all(r.score.hss > 0.99 for k, r in enumerate(results) if k != 1)
    assert bad.score is not None and bad.score.hss == 0.0  # scored against the row's GT
    assert summary.n == 5 and summary.n_failed == 1 and summary.by_method == {"standin-gt": 4, EMPTY: 1}
    assert results[0].extras == {"n_vertices": 6}


def test_a_raising_method_falls_back_then_empties():
    results, _ = collect(rows(2), "standin-raise", workers=1, fallback="standin-gt")
    assert [r.method for r in results] == ["standin-gt"] * 2
    assert "stand-in failure" in results[0].reason and not results[0].failed
    results, _ = collect(rows(2), "standin-raise", workers=1, fallback="standin-raise")
    assert [r.method for r in results] == [EMPTY] * 2 and all(r.failed for r in results)


def test_no_edges_becomes_the_empty_solution_and_unknown_methods_fail_per_row():
    results, _ = collect(rows(1), "standin-empty", workers=1, fallback=None)
    assert results[0].method == "standin-empty" and results[0].wireframe.is_empty
    results, _ = collect(rows(2), "no-such-method", workers=1, fallback=None)
    assert [r.method for r in results] == [EMPTY] * 2 and "unknown method" in results[0].reason


def test_a_crashing_worker_loses_only_its_row():
    data = rows(5)  # tiny2025_0002 kills its worker
    results, summary = collect(data, "standin-crash", workers=2, fallback=None)
    assert [r.order_id for r in results] == [r["order_id"] for r in data]
    assert [r.method for r in results] == ["standin-crash"] * 2 + [EMPTY] + ["standin-crash"] * 2
    assert "worker crashed" in results[2].reason and results[2].failed


def test_a_hanging_sample_times_out():
    t0 = time.monotonic()
    results, _ = collect(rows(3), "standin-hang", workers=2, fallback=None, task_timeout=1.0)
    assert time.monotonic() - t0 < 20
    assert [r.method for r in results] == [EMPTY] * 3
    assert all("timed out" in r.reason for r in results)


def warm_up(n: int) -> list[dict]:
    """The rows, with imports and method instances made beforehand (they are not what is timed)."""
    data = rows(n)
    collect(data[:1], "standin-gt", workers=1, fallback=None)
    return data


def test_time_guard_switches_to_the_fallback():
    n, limit = 10, 4.0  # margin 1 s: 3 s for 10 samples of 0.4 s -> must switch
    data = warm_up(n)
    t0 = time.monotonic()
    results, summary = collect(data, "standin-slow", workers=1, time_limit=limit, fallback="standin-gt",
                               total=n, start=t0)
    assert time.monotonic() - t0 < limit
    assert len(results) == n and results[0].method == "standin-slow"
    switched = [r for r in results if r.method == "standin-gt"]
    assert switched and all("time guard" in r.reason for r in switched)
    assert summary.n_failed == 0 and EMPTY not in summary.by_method


def test_time_guard_writes_empty_rows_when_nothing_fits():
    n, limit = 20, 4.0  # 20 x 0.4 s on 2 workers: 4 s of work, 3 s to do it
    data = warm_up(n)
    t0 = time.monotonic()
    results, summary = collect(data, "standin-slow", workers=2, time_limit=limit, fallback="standin-slow2",
                               total=n, start=t0)
    assert time.monotonic() - t0 < limit
    assert len(results) == n and summary.by_method.get(EMPTY, 0) > 0
    empties = [r for r in results if r.method == EMPTY]
    assert all(("time guard" in r.reason or "time limit" in r.reason) and not r.failed for r in empties)


def test_the_deadline_stops_waiting_without_a_total():
    t0 = time.monotonic()
    results, _ = collect(rows(4), "standin-hang", workers=2, time_limit=2.0, fallback=None, start=t0)
    assert time.monotonic() - t0 < 5
    assert [r.method for r in results] == [EMPTY] * 4


def test_memory_stays_flat_and_a_failing_iterator_keeps_what_was_read():
    data = rows(6)
    pulled, emitted, ahead = [0], [0], []

    def stream():
        for k, row in enumerate(data):
            if k == 5:
                raise OSError("shard truncated")
            pulled[0] += 1
            ahead.append(pulled[0] - emitted[0])
            yield row

    def on_result(_):
        emitted[0] += 1

    summary = predict_rows(stream(), "standin-gt", workers=2, fallback=None, on_result=on_result,
                           progress=False, max_inflight=2)
    assert max(ahead) <= 3
    assert summary.n == 5 and "shard truncated" in summary.data_error


def test_workers_are_spawned_where_cuda_may_be_used(monkeypatch):
    """A forked child cannot use its parent's CUDA context: spawn when a GPU is visible or in use."""
    import torch

    from s23dr import workers
    from s23dr.run import runner

    monkeypatch.delenv("S23DR_DEVICE", raising=False)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: False)
    # fork, named: never the platform's forkserver (Python 3.14), whose socket the leaderboard refuses
    assert workers.start_method() == "fork"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert workers.start_method() == "spawn"
    monkeypatch.setenv("S23DR_DEVICE", "cpu")  # script.py --device cpu, or the GPU check failed
    assert workers.start_method() == "fork" and not runner._cuda_available()
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)
    assert workers.start_method() == "spawn"


def test_spawned_workers_give_the_forked_results():
    """The CUDA-safe start method runs the same tasks (the workers import the methods themselves)."""
    from s23dr.run.runner import predict_rows

    rows = [tiny_row("2025", seed=60 + i) for i in range(3)]
    got = {}
    for method in ("fork", "spawn"):
        out = []
        predict_rows(rows, "baseline", workers=2, start_method=method, fallback=None, on_result=out.append)
        got[method] = [(r.order_id, r.method, r.wireframe.vertices.tolist()) for r in out]
    assert got["fork"] == got["spawn"] and all(m == "baseline" for _, m, _ in got["spawn"])
