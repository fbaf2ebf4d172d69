"""Benchmark: process CPU seconds of a method's ``predict`` per scene, one thread, rows decoded first.

For each ``--data`` source, the first ``--scenes`` rows are read as ``script.py`` reads them, made
``Scene``s (``Scene.from_row``, not timed), one scene predicted untimed (imports, weights), then all
predicted ``--passes`` times; prints the best pass's process CPU seconds per scene. With torch and
cv2 on one thread the number is the work itself, not the machine's load: run it from two checkouts
in turn (``cd OTHER && PYTHONPATH=. python /path/to/this/benchmarks/predict_cpu.py ...``) to compare
their code on the same rows.

    python benchmarks/predict_cpu.py --data data/speed25 --data data/speed26 [--scenes 8] [--passes 3]
        [--method pointnet-fused-tuned]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def predict_cpu(src: str, method: str, scenes: int, passes: int) -> float:
    """Best-of-``passes`` process CPU seconds per scene of ``method.predict`` on the first rows of ``src``."""
    from s23dr.data import iter_rows
    from s23dr.methods import method_spec
    from s23dr.sample import Scene

    m = method_spec(method)
    rows = [r for _, r in zip(range(scenes), iter_rows(src, encoded=True))]
    decoded = [Scene.from_row(r) for r in rows]
    m.predict(decoded[0])
    best = float("inf")
    for _ in range(passes):
        t = time.process_time()
        for scene in decoded:
            m.predict(scene)
        best = min(best, (time.process_time() - t) / len(decoded))
    return best


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True, help="shards (repeatable)")
    ap.add_argument("--scenes", type=int, default=8, help="rows per --data")
    ap.add_argument("--passes", type=int, default=3, help="timed passes over the rows; the best is printed")
    ap.add_argument("--method", default="pointnet-fused-tuned")
    args = ap.parse_args()
    sys.path.insert(0, str(Path.cwd()))  # the checkout it is run from
    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    for src in args.data:
        sec = predict_cpu(src, args.method, args.scenes, args.passes)
        print(f"{src}: {args.method} predict {sec:.4f} s CPU per scene (best of {args.passes}, 1 thread)")


if __name__ == "__main__":
    main()
