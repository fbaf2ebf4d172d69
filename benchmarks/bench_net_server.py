"""Benchmark: the runner with the nets in each worker against the nets in one process (``NetServer``).

Streams the same rows through ``s23dr.run.runner.predict_rows`` with ``--workers`` workers, with
and without the net server (interleaved, ``--repeat`` rounds), and prints the median wall
seconds per scene of each, their ratio, the server's batching (requests per forward: how many
scenes' patches shared a forward) and whether both gave the same wireframes. On a CUDA machine
the server runs the nets on the GPU; on a CPU machine on the CPU, which measures the cost of
the queue round trips and spawned workers rather than a gain (the runner turns it on only
where CUDA is available).

    python benchmarks/bench_net_server.py --data data/speed25 --scenes 8 --workers 2 [--method pointnet-tuned]
"""
from __future__ import annotations

import argparse
import itertools
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.data import add_members_arg, iter_rows  # noqa: E402
from s23dr.run.runner import predict_rows  # noqa: E402


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True)
    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=8, help="rows per --data")
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--method", default="pointnet-fused-tuned")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    rows = [r for src in args.data for r in itertools.islice(iter_rows(src, encoded=True), args.scenes)]
    import torch

    print(f"{len(rows)} rows, {args.workers} workers, {args.method}; {os.cpu_count()} cores, load "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}; CUDA: "
          f"{torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'none'}")
    walls: dict[bool, list[float]] = {False: [], True: []}
    out: dict[bool, list] = {}
    stats = None
    for _ in range(args.repeat):
        for served in (False, True):
            got: list = []
            t0 = time.perf_counter()
            summary = predict_rows(rows, args.method, workers=args.workers, fallback=None, score=True,
                                   progress=False, net_server=served, on_result=got.append)
            walls[served].append((time.perf_counter() - t0) / len(rows))
            out[served] = got
            if served:
                stats = summary.net_server
    same = all(np.array_equal(a.wireframe.edges, b.wireframe.edges)
               and np.allclose(a.wireframe.vertices, b.wireframe.vertices, atol=1e-5)
               for a, b in zip(out[False], out[True]))
    hss = {k: float(np.mean([r.score.hss for r in v if r.score is not None])) for k, v in out.items()}
    a, b = float(np.median(walls[False])), float(np.median(walls[True]))
    print(f"{'nets':<28}{'median s/scene':>16}{'mean HSS':>10}")
    print(f"{'in each worker':<28}{a:>16.3f}{hss[False]:>10.4f}")
    print(f"{'one process (net server)':<28}{b:>16.3f}{hss[True]:>10.4f}")
    print(f"net server / in each worker: {a / b:.2f}x speed; same wireframes: {same}")
    print(f"server: {stats['forwards']} forwards for {stats['requests']} requests "
          f"({stats['requests_per_forward']:.2f} per forward, at most {stats['max_requests_per_forward']}), "
          f"{stats['patches']} patches, {stats['busy_s']:.2f} s busy")


if __name__ == "__main__":
    main()
