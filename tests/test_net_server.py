"""The nets in one process, batched across scenes (pointnet/net_server.py), give each scene
the outputs and the wireframe of its own forward. Run on the CPU here; on a GPU the server is
the same code with ``device="cuda"``."""
from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from s23dr.pointnet.forward import ChannelsLast, run_patches
from s23dr.pointnet.net_server import NetClient, NetServer, ServerConfig
from s23dr.pointnet.weights import load_model, stem
from s23dr.run.runner import predict_rows

torch.set_num_threads(1)


def _patches(rng: np.random.Generator, p: int, n: int, c: int) -> tuple[np.ndarray, np.ndarray]:
    points = rng.normal(size=(p, n, c)).astype(np.float32)
    n_valid = rng.integers(1, n + 1, size=p)
    return points, n_valid


@pytest.mark.parametrize("name", ["vertex_net", "edge_net"])
def test_one_forward_serves_several_scenes_as_their_own(name):
    """Three clients send at once; the server answers them with one forward, and each gets the
    rows its patches alone give."""
    net = load_model(name)
    conf = net.conf
    rng = np.random.default_rng(0)
    scenes = [_patches(rng, p, conf.n_points, conf.in_channels) for p in (37, 5, 120)]
    alone = [run_patches(net, ChannelsLast(net), pts, nv, 1024, torch.device("cpu"), 1) for pts, nv in scenes]

    server = NetServer(3, ServerConfig(device="cpu", wait_s=2.0, threads=1))
    clients = [NetClient(*server.worker_args()) for _ in scenes]
    assert sorted(c.index for c in clients) == [0, 1, 2]
    key = str(stem(name).resolve())
    got: dict[int, list[np.ndarray]] = {}
    with server:
        threads = [threading.Thread(target=lambda i=i: got.__setitem__(i, clients[i].run(key, *scenes[i])))
                   for i in range(len(scenes))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
    assert server.stats.forwards == 1 and server.stats.max_requests_per_forward == 3
    assert server.stats.patches == 37 + 5 + 120
    for i, ref in enumerate(alone):
        assert len(got[i]) == len(ref)
        for a, b in zip(got[i], ref):
            assert a.shape == b.shape
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_a_failing_forward_raises_in_its_worker_only():
    server = NetServer(1, ServerConfig(device="cpu", wait_s=0.0))
    client = NetClient(*server.worker_args())
    with server:
        with pytest.raises(RuntimeError, match="net server: .*"):
            client.run("/nonexistent/net", np.zeros((2, 4, 3), np.float32), np.array([4, 4]))
    assert server.stats.errors == 1


def test_workers_with_a_net_server_give_the_inline_wireframes(synth_row):
    """The entry through the runner: 2 spawned workers whose nets run in this process, against
    the entry run inline scene by scene."""
    rows = [synth_row(seed, variant) for seed, variant in ((11, "2025"), (12, "2026"), (13, "2025"), (14, "2026"))]
    inline, served = [], []
    predict_rows(rows, "pointnet-tuned", workers=1, fallback=None, score=False, progress=False,
                 on_result=inline.append)
    summary = predict_rows(rows, "pointnet-tuned", workers=2, fallback=None, score=False, progress=False,
                           net_server=True, on_result=served.append)
    stats = summary.net_server
    assert stats is not None and stats["requests"] >= len(rows) and stats["errors"] == 0
    assert [r.method for r in served] == [r.method for r in inline] == ["pointnet-tuned"] * len(rows)
    for a, b in zip(served, inline):
        assert np.array_equal(a.wireframe.edges, b.wireframe.edges)
        np.testing.assert_allclose(a.wireframe.vertices, b.wireframe.vertices, atol=1e-5)
    assert any(len(r.wireframe.edges) for r in inline)  # not a comparison of empty solutions


def test_script_net_server_flag_runs_the_entry_through_the_server(tmp_path, synth_row):
    """``script.py --net-server`` on a local source: the run logs the server and its forwards,
    and writes one row per sample."""
    import os
    import re
    import subprocess
    import sys
    from pathlib import Path

    import pyarrow.parquet as pq

    from s23dr.data import write_shards

    repo = Path(__file__).resolve().parents[1]
    write_shards([synth_row(21), synth_row(22, "2026")], tmp_path / "shards")
    out = tmp_path / "sub.parquet"
    proc = subprocess.run([sys.executable, str(repo / "script.py"), "--data", str(tmp_path / "shards"),
                           "--method", "pointnet-tuned", "--workers", "2", "--net-server", "--output", str(out)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "S23DR_CACHE": str(tmp_path / "cache"), "HF_HUB_OFFLINE": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "net server: the nets run in this process on cpu for 2 workers" in proc.stderr
    served = re.search(r"net server: (\d+) forwards for (\d+) requests", proc.stderr)
    assert served and int(served.group(2)) >= 2, proc.stderr[-3000:]
    assert pq.read_table(out).num_rows == 2
