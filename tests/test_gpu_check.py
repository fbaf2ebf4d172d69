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


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["same", "wrong"])
def test_script_goes_cpu_only_when_the_gpu_disagrees(tmp_path, rows, mode):
    """The whole entry with 2 workers (spawned, as where CUDA is): the log says what the check found,
    and the submission is the CPU run's either way."""
    write_shards(rows, tmp_path / "data", shard_size=2)
    outs = {}
    for name, extra, env in (("cpu", ["--device", "cpu"], {}), (mode, [], {"FAKE_CUDA": mode})):
        out = tmp_path / f"{name}.parquet"
        proc = subprocess.run([sys.executable, str(REPO / "script.py"), "--data", str(tmp_path / "data"),
                               "--method", "pointnet-tuned", "--workers", "2", "--output", str(out), *extra],
                              env={**os.environ, "PYTHONPATH": f"{TESTS}{os.pathsep}{REPO}", **env},
                              cwd=tmp_path, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-4000:]
        outs[name] = pq.read_table(out).to_pylist()
        log = proc.stderr
    if mode == "same":
        assert "GPU check: the GPU and the CPU agree" in log and "the nets run on CUDA" in log
    else:
        assert "GPU check: the GPU's wireframe differs from the CPU's" in log and "CPU-only" in log
    assert outs["cpu"] == outs[mode]
    assert any(len(r["wf_edges"]) > 1 for r in outs["cpu"])  # real wireframes were compared
