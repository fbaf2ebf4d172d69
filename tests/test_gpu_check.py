"""``script.py --device auto`` on a CUDA machine: the first sample on the GPU and on the CPU, and
the rest CPU-only where they disagree (``s23dr/gpu_check.py``). No GPU here: torch's CUDA is the
stand-in of ``tests/fakecuda.py`` (a sound GPU, one that fails, one that gives wrong numbers)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import fakecuda
from s23dr.data import write_shards
from s23dr.gpu_check import Tolerance, check_first_sample, difference
from s23dr.sample import Wireframe

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
SIZE = (256, 192)


def square(n: int = 20, seed: int = 0) -> Wireframe:
    rng = np.random.default_rng(seed)
    v = rng.uniform(0, 10, (n, 3))
    return Wireframe(v, np.array([[i, (i + 1) % n] for i in range(n)]))


def test_difference_tolerates_float_noise_and_one_flip_not_a_broken_net():
    a = square()
    assert difference(a, Wireframe(a.vertices + 1e-5, a.edges)) is None
    flipped = Wireframe(a.vertices[:-1], a.edges[:-2])  # one vertex of 20 on a threshold, and its edges
    assert difference(a, flipped) is None
    moved = Wireframe(a.vertices + 0.2, a.edges)
    assert "of the vertices agree within 0.05 m" in difference(a, moved)
    rewired = Wireframe(a.vertices, np.array([[i, (i + 2) % 20] for i in range(20)]))
    assert "edges agree at Jaccard 0.00" in difference(a, rewired)
    assert difference(a, flipped, Tolerance(vertex_share=1.0)) is not None  # the tolerance is the config's


@pytest.fixture(scope="module")
def rows(synth_row):
    return [synth_row(seed, variant, SIZE) for seed, variant in ((0, "2025"), (1, "2026"))]


@pytest.mark.parametrize("mode, ok, says", [
    ("same", True, "the GPU and the CPU agree on the first sample"),
    ("fail", False, "the GPU path raised RuntimeError: CUDA error: no kernel image is available"),
    ("wrong", False, "the GPU's wireframe differs from the CPU's"),
])
def test_first_sample_check(monkeypatch, rows, mode, ok, says):
    monkeypatch.delenv("S23DR_DEVICE", raising=False)
    fakecuda.install(mode, monkeypatch.setattr)
    result = check_first_sample(rows[0], "pointnet-tuned")
    assert result.ok is ok and says in result.reason, result.reason
    assert "S23DR_DEVICE" not in os.environ  # the check leaves the choice to script.py


def run_entry(data: Path, out: Path, *extra: str, env: dict[str, str] | None = None) -> tuple[list[dict], str]:
    """``script.py`` on ``data`` with 2 workers (spawned, as where CUDA is); its rows and log."""
    proc = subprocess.run([sys.executable, str(REPO / "script.py"), "--data", str(data), "--method", "pointnet-tuned",
                           "--workers", "2", "--output", str(out), *extra],
                          env={**os.environ, "PYTHONPATH": f"{TESTS}{os.pathsep}{REPO}", **(env or {})},
                          cwd=out.parent, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-4000:]
    return pq.read_table(out).to_pylist(), proc.stderr


@pytest.fixture(scope="module")
def cpu_run(rows, tmp_path_factory) -> tuple[Path, list[dict]]:
    root = tmp_path_factory.mktemp("gpu")
    write_shards(rows, root / "data", shard_size=2)
    got, _ = run_entry(root / "data", root / "cpu.parquet", "--device", "cpu")
    assert any(len(r["wf_edges"]) > 1 for r in got)  # real wireframes are compared
    return root / "data", got


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["same", "wrong"])
def test_script_goes_cpu_only_when_the_gpu_disagrees(cpu_run, tmp_path, mode):
    """The whole entry with 2 workers on the fake CUDA: the log says what the check found, and the
    submission is the CPU run's either way."""
    data, want = cpu_run
    got, log = run_entry(data, tmp_path / f"{mode}.parquet", env={"FAKE_CUDA": mode})
    if mode == "same":
        assert "GPU check: the GPU and the CPU agree" in log and "the nets run on CUDA" in log
        assert "net server: the nets run in this process on cuda for 2 workers" in log
    else:
        assert "GPU check: the GPU's wireframe differs from the CPU's" in log and "CPU-only" in log
    assert got == want
