"""What the always-whole submission file costs: the first pass over the data, and a rewrite.

    python benchmarks/bench_submission_file.py --data DIR                 # a folder of tar shards
    python benchmarks/bench_submission_file.py --data DIR --rows 2000 --read 5

- the first pass (``s23dr.data.order_ids``): seconds and the bytes it read (``/proc/self/io``
  ``rchar``) against the data's size, beside the header-only count (``s23dr.data.count``) and
  the per-sample cost of the decoding read (``iter_rows``, the first ``--read`` samples);
- one rewrite of a file of ``--rows`` rows, all predicted (``SubmissionWriter.flush``), parquet
  and JSON, each row a wireframe of ``--vertices`` vertices and ``--edges`` edges.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from itertools import islice
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr import data  # noqa: E402
from s23dr.sample import Wireframe  # noqa: E402
from s23dr.submission import SubmissionWriter, WriterConfig  # noqa: E402


def _rchar() -> int:
    """Bytes this process has read so far (``read``/``pread`` calls, page cache included)."""
    for line in Path("/proc/self/io").read_text().splitlines():
        if line.startswith("rchar:"):
            return int(line.split()[1])
    raise RuntimeError("no rchar in /proc/self/io")


def _timed(fn):
    r0, t0 = _rchar(), time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0, _rchar() - r0


def _rewrite_seconds(suffix: str, n_rows: int, n_vertices: int, n_edges: int, repeats: int = 3) -> float:
    """The median time of one rewrite of a file whose rows are all predicted (the largest it gets)."""
    rng = np.random.default_rng(0)
    wf = Wireframe(rng.normal(size=(n_vertices, 3)), rng.integers(0, n_vertices, size=(n_edges, 2)))
    ids = [f"scene{k:06d}" for k in range(n_rows)]
    with tempfile.TemporaryDirectory() as tmp:
        times = []
        with SubmissionWriter(Path(tmp) / f"submission{suffix}", WriterConfig(flush_rows=n_rows + 1, flush_seconds=0),
                              ids) as writer:
            for oid in ids[:-repeats]:
                writer.write_wireframe(oid, wf)
            for oid in ids[-repeats:]:
                writer.write_wireframe(oid, wf)
                t0 = time.perf_counter()
                writer.flush()
                times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="a local source (tar shards or parquet)")
    p.add_argument("--read", type=int, default=5, help="samples of the decoding read to time")
    p.add_argument("--rows", type=int, default=2000, help="rows of the rewritten file")
    p.add_argument("--vertices", type=int, default=40)
    p.add_argument("--edges", type=int, default=60)
    args = p.parse_args(argv)

    size = sum(f.stat().st_size for f in data.resolve(args.data).files)
    ids, t_pass, b_pass = _timed(lambda: data.order_ids(args.data))
    n, t_count, b_count = _timed(lambda: data.count(args.data))
    assert n == len(ids), (n, len(ids))
    rows, t_read, b_read = _timed(lambda: list(islice(data.iter_rows(args.data), args.read)))
    print(f"data: {args.data}, {len(ids)} samples, {size / 1e6:.1f} MB")
    print(f"first pass (order_ids): {t_pass:.3f} s, {b_pass / 1e6:.2f} MB read "
          f"({100 * b_pass / size:.2f} % of the data)")
    print(f"header count (count):   {t_count:.3f} s, {b_count / 1e6:.2f} MB read")
    print(f"decoding read:          {t_read / len(rows):.3f} s a sample ({len(rows)} samples), "
          f"{b_read / len(rows) / 1e6:.2f} MB a sample")
    for suffix in (".parquet", ".json"):
        s = _rewrite_seconds(suffix, args.rows, args.vertices, args.edges)
        print(f"rewrite, {args.rows} rows of {args.vertices} vertices / {args.edges} edges, {suffix}: {s:.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
