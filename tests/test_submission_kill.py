"""script.py SIGKILLed at seeded random moments, as the competition's runner kills it at its time
limit: after every kill each submission file is whole (every row, in order) and holds every
row predicted before the kill."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from rowfactory import tiny_row
from s23dr.data import write_shards
from s23dr.submission import empty_row, read_rows
from standin_methods import RUNNER

N_SCENES = 16
KILLS = 3
NAMES = ("submission.parquet", "submission.json")


def _competition(tmp_path: Path) -> tuple[Path, dict, list[str]]:
    """``/tmp/data`` (public then private shards) and a work folder with ``params.json``."""
    rows = [tiny_row("2025" if s % 2 == 0 else "2026", seed=s, n_views=2, size=(48, 36), n_points=80)
            for s in range(N_SCENES)]
    for r in rows:  # test data: no GT
        for k in ("wf_vertices", "wf_edges", "wf_classifications"):
            r.pop(k)
    data = tmp_path / "data"
    write_shards(rows[:6], data / "data" / "public", shard_size=4, prefix="test")
    write_shards(rows[6:], data / "data" / "private", shard_size=4, prefix="test")
    work = tmp_path / "work"
    work.mkdir()
    env = {**os.environ, "S23DR_COMPETITION_DATA": str(data), "S23DR_CACHE": str(tmp_path / "cache"),
           "HF_HUB_OFFLINE": "1", "S23DR_FLUSH_ROWS": "1", "S23DR_FLUSH_SECONDS": "0.2"}
    return work, env, [r["order_id"] for r in rows]


def _start(work: Path, out: Path, env: dict, report: Path) -> subprocess.Popen:
    (work / "params.json").write_text(json.dumps({
        "competition_id": "usm3d/S23DR", "competition_type": "script", "dataset": "usm3d/test-data",
        "output_path": str(out), "time_limit": 600, "submission_filenames": list(NAMES)}))
    cmd = [sys.executable, "-c", RUNNER, "--method", "standin-slow-points", "--fallback", "none", "--workers", "2"]
    # a session of its own: the kill takes the workers with it, as the runner's does
    return subprocess.Popen(cmd, cwd=work, env={**env, "S23DR_RUN_REPORT": str(report)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def _wait_for(ready, proc: subprocess.Popen, timeout: float = 90) -> float:
    """When ``ready()`` first holds (polled), while the run goes on."""
    t0 = time.monotonic()
    while not ready():
        assert proc.poll() is None, proc.stderr.read().decode()[-3000:]
        assert time.monotonic() - t0 < timeout
        time.sleep(0.01)
    return time.monotonic()


def _reported(report: Path) -> list[str]:
    """The order_ids of the run report's lines (one per row written, after the writer had it)."""
    if not report.exists():
        return []
    return [json.loads(line)["order_id"] for line in report.read_text().splitlines() if line.endswith("}")]


def test_sigkill_at_random_moments_leaves_whole_files_with_the_rows_made(tmp_path):
    work, env, want_ids = _competition(tmp_path)

    # the full run: the rows every kill is compared with, and when its phases begin and end
    out, report = tmp_path / "full", tmp_path / "full.jsonl"
    proc = _start(work, out, env, report)
    t_file = _wait_for((out / NAMES[0]).exists, proc)
    t_first = _wait_for(lambda: bool(_reported(report)), proc)
    t_end = _wait_for(lambda: len(_reported(report)) == N_SCENES, proc)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err.decode()[-3000:]
    full = read_rows(out / NAMES[0])
    assert [r["order_id"] for r in full] == want_ids and read_rows(out / NAMES[1]) == full
    assert all(r != empty_row(r["order_id"]) for r in full)

    # one kill while the file holds only empty rows (first-sample check, workers starting),
    # the others while rows are predicted; each at a seeded random moment of its phase
    rng = np.random.default_rng(33)
    made = []
    for k, u in enumerate(rng.uniform(0.0, 1.0, size=KILLS)):
        out, report = tmp_path / f"kill{k}", tmp_path / f"kill{k}.jsonl"
        proc = _start(work, out, env, report)
        if k == 0:
            _wait_for((out / NAMES[0]).exists, proc)
            time.sleep(u * (t_first - t_file))
        else:
            _wait_for(lambda: bool(_reported(report)), proc)
            time.sleep(u * (t_end - t_first))
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        predicted = _reported(report)
        for name in NAMES:
            rows = read_rows(out / name)  # readable, whole
            assert [r["order_id"] for r in rows] == want_ids, (name, k)
            kept = [i for i, r in enumerate(rows) if r != empty_row(r["order_id"])]
            assert all(rows[i] == full[i] for i in kept), (name, k)
            # every row reported before the kill had been written: it is in the file
            assert set(predicted) <= {want_ids[i] for i in kept}, (name, k, predicted, kept)
        made.append(len(kept))
    assert any(0 < n < N_SCENES for n in made), made  # some kills landed mid-run
