"""Benchmark: the runner's throughput with 1 and 2 workers (and in-flight limits), same rows, one run.

Streams ``--data`` through ``s23dr.run.runner.predict_rows`` as ``script.py`` does (rows read by
``s23dr.data.iter_rows`` in this process, predicted in the workers; no scoring) for every
setting in turn, ``--repeat`` rounds with the settings interleaved, and prints the median
wall seconds per scene of each and its speed-up over the first setting.

    python benchmarks/bench_runner.py --data data/speed25 --data data/speed26 --scenes 8 \\
        [--method pointnet-tuned] [--settings 1:2:pil,1:2:enc,2:4:pil,2:4:enc,2:8:enc] [--repeat 2]

A setting is ``WORKERS:MAX_INFLIGHT:ROWS``; ``workers=1`` runs inline (this process's threads).
``ROWS`` is ``enc`` for encoded rows (``iter_rows(encoded=True)``, what ``script.py`` reads: the
PNG bytes go to the worker, which decodes them) or ``pil`` for rows decoded here with PIL and
sent to the workers as rasters (the slower way, for comparison).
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


def rows(sources: list[str], n: int, encoded: bool = True):
    """The first ``n`` rows of each source, streamed."""
    for src in sources:
        yield from itertools.islice(iter_rows(src, encoded=encoded), n)


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True)
    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=8, help="rows per --data")
    ap.add_argument("--method", default="pointnet-fused-tuned")
    ap.add_argument("--settings", default="1:2:pil,1:2:enc,2:4:pil,2:4:enc,2:8:enc",
                    help="WORKERS:MAX_INFLIGHT:ROWS,... (ROWS: enc or pil)")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    settings = [(int(w), int(i), (r or ["enc"])[0]) for w, i, *r in (s.split(":") for s in args.settings.split(","))]
    n = args.scenes * len(args.data)
    predict_rows(rows(args.data, 1), args.method, workers=1, fallback=None, score=False, progress=False)  # warm-up
    walls: dict[tuple[int, int, str], list[float]] = {s: [] for s in settings}
    print(f"{n} rows per run; {os.cpu_count()} cores, load {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    for _ in range(args.repeat):
        for w, inflight, kind in settings:
            t0 = time.perf_counter()
            summary = predict_rows(rows(args.data, args.scenes, kind == "enc"), args.method, workers=w, fallback=None,
                                   score=False, progress=False, max_inflight=inflight)
            walls[(w, inflight, kind)].append((time.perf_counter() - t0) / n)
            assert summary.n == n, summary
    base = np.median(walls[settings[0]])
    print(f"{'workers:inflight:rows':<22}{'median s/scene':>16}{'speed-up':>10}")
    for s in settings:
        m = float(np.median(walls[s]))
        print(f"{':'.join(map(str, s)):<22}{m:>16.3f}{base / m:>9.2f}x")


if __name__ == "__main__":
    main()
