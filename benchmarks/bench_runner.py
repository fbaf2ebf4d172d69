"""Benchmark: the runner's throughput with 1 and 2 workers (and in-flight limits), same rows, one run.

Streams ``--data`` through ``s23dr.runner.predict_rows`` as ``script.py`` does (rows decoded by
``s23dr.data.iter_rows`` in this process, predicted in the workers; no scoring) for every
setting in turn, ``--repeat`` rounds with the settings interleaved, and prints the median
wall seconds per scene of each and its speed-up over ``workers=1``.

    python benchmarks/bench_runner.py --data data/speed25 --data data/speed26 --scenes 8 \\
        [--method pointnet-tuned] [--settings 1:2,2:2,2:4,2:8] [--repeat 2]

A setting is ``WORKERS:MAX_INFLIGHT``; ``workers=1`` runs inline (this process's threads).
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

from s23dr.data import iter_rows  # noqa: E402
from s23dr.runner import predict_rows  # noqa: E402


def rows(sources: list[str], n: int):
    """The first ``n`` rows of each source, streamed."""
    for src in sources:
        yield from itertools.islice(iter_rows(src), n)


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True)
    ap.add_argument("--scenes", type=int, default=8, help="rows per --data")
    ap.add_argument("--method", default="pointnet-tuned")
    ap.add_argument("--settings", default="1:2,2:2,2:4,2:8", help="WORKERS:MAX_INFLIGHT,...")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    settings = [tuple(int(x) for x in s.split(":")) for s in args.settings.split(",")]
    n = args.scenes * len(args.data)
    predict_rows(rows(args.data, 1), args.method, workers=1, fallback=None, score=False, progress=False)  # warm-up
    walls: dict[tuple[int, int], list[float]] = {s: [] for s in settings}
    print(f"{n} rows per run; {os.cpu_count()} cores, load {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    for _ in range(args.repeat):
        for w, inflight in settings:
            t0 = time.perf_counter()
            summary = predict_rows(rows(args.data, args.scenes), args.method, workers=w, fallback=None, score=False,
                                   progress=False, max_inflight=inflight)
            walls[(w, inflight)].append((time.perf_counter() - t0) / n)
            assert summary.n == n, summary
    base = np.median(walls[settings[0]])
    print(f"{'workers:inflight':<18}{'median s/scene':>16}{'speed-up':>10}")
    for s in settings:
        m = float(np.median(walls[s]))
        print(f"{s[0]}:{s[1]:<16}{m:>16.3f}{base / m:>9.2f}x")


if __name__ == "__main__":
    main()
