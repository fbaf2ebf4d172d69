"""Benchmark: the entry against the official baseline, per scene, on the same rows in one run.

For each ``--data`` source (e.g. synthetic scenes at the real resolutions 1024x765 and 768x576),
scene by scene and interleaved, decoding included: the official ``predict_wireframe`` on the row
as ``datasets`` gives it (PIL images: ``members.canonical_row`` of the encoded row, timed with
it), and ``Scene.from_row(row)`` + ``method.predict(scene)`` of each ``--methods`` entry on the
encoded row that ``script.py`` reads (PNG bytes, decoded in ``from_row``). With
``--decoded-rows`` both get rows decoded before the clock starts (the decoding outside the
timed work). With ``--other-tree DIR`` the same
methods are also timed from another checkout (e.g. the code before a change), in a child
process that times the same rows in turn with the others, so every column sees the same load
(its rows decoded before timing, as older trees read no encoded rows: use ``--decoded-rows``
to compare it with this tree).

Prints per source the median wall seconds per scene of each and the ratios official / entry,
and the median CPU seconds. The first row is run once untimed by every timer (imports, weights).

    python benchmarks/bench_entry.py --data data/speed25 --data data/speed26 --scenes 8 \\
        [--methods pointnet-tuned] [--other-tree /tmp/base] [--threads 1]
    python benchmarks/bench_entry.py ... --methods pointnet-fused-tuned,pointnet-tuned@weights/ablation

A method ``NAME@DIR`` is made, and its nets loaded, with the weights of folder ``DIR``.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("bench_entry")


def _rows(src: str, n: int, encoded: bool = False) -> list[dict]:
    from s23dr.data import iter_rows

    out = []
    for k, row in enumerate(iter_rows(src, encoded=True) if encoded else iter_rows(src)):
        if k >= n:
            break
        out.append(row)
    return out


def _timed(fn) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def official(row: dict) -> None:
    """The organisers' baseline on a row (prints silenced; a crash counts as done); an encoded
    row is first decoded as ``datasets`` would give it (PIL images, 16-bit millimetre depth)."""
    from hoho2025.example_solutions import predict_wireframe

    from s23dr.data.members import canonical_row, is_encoded

    if any(is_encoded(g) for g in row.get("gestalt", ())):
        row = canonical_row(row)
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            predict_wireframe(row)
        except Exception as exc:  # the official crashes on some rows
            log.warning("official failed on %s: %r", row.get("order_id"), exc)


def entry_timer(methods: list[str], net_threads: list[int | None] = ()):
    """``time(row) -> {method: (wall, cpu)}`` of ``Scene.from_row`` + ``predict``; with
    ``net_threads``, the PointNet methods also with ``PipelineConfig.threads`` set to each value."""
    from dataclasses import replace

    from s23dr.methods import get_method, method_spec
    from s23dr.sample import Scene

    ms = {m: method_spec(m) for m in methods}
    for m in methods:
        if hasattr(ms[m], "cfg") and hasattr(ms[m].cfg, "threads"):
            for t in net_threads:
                method = get_method(m)
                method.cfg = replace(method.cfg, threads=t)
                ms[f"{m} (net threads {t or 'torch default'})"] = method
    methods = list(ms)

    def time_row(row: dict) -> dict[str, tuple[float, float]]:
        return {m: _timed(lambda: ms[m].predict(Scene.from_row(row))) for m in methods}

    return time_row


def child(args: argparse.Namespace) -> None:
    """``--serve``: time rows of the sources on request (one ``SRC_INDEX ROW_INDEX`` per stdin line)."""
    rows = {i: _rows(src, args.scenes) for i, src in enumerate(args.data)}
    timer = entry_timer(args.methods.split(","))
    print("ready", flush=True)
    for line in sys.stdin:
        s, k = map(int, line.split())
        print(json.dumps(timer(rows[s][k])), flush=True)


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True, help="shards (repeatable: one table each)")
    if "--serve" not in sys.argv:  # this tree's s23dr; a --serve child takes the other tree's from PYTHONPATH
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from s23dr.data import add_members_arg

    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=8, help="scenes per --data")
    ap.add_argument("--methods", default="pointnet-fused-tuned")
    ap.add_argument("--other-tree", type=Path, help="also time --methods from this checkout (child process)")
    ap.add_argument("--threads", type=int, help="torch / cv2 threads of every timer (default: the libraries')")
    ap.add_argument("--net-threads", default="", help="also time the PointNet methods with these "
                    "PipelineConfig.threads, e.g. 1,2,0 (0: torch's default)")
    ap.add_argument("--decoded-rows", action="store_true", help="decode the rows before timing (not in the times)")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(message)s")
    if args.threads:
        import cv2
        import torch

        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    if args.serve:  # s23dr comes from PYTHONPATH (the other tree)
        child(args)
        return

    methods = args.methods.split(",")
    timer = entry_timer(methods, [int(t) or None for t in args.net_threads.split(",") if t.strip()])
    other = None
    if args.other_tree:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--serve", "--scenes", str(args.scenes),
               "--methods", args.methods] + [a for src in args.data for a in ("--data", str(Path(src).resolve()))]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        env = {**os.environ, "PYTHONPATH": str(args.other_tree.resolve())}
        other = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
                                 cwd=str(args.other_tree))
        assert other.stdout.readline().strip() == "ready"

    def ask(s: int, k: int) -> dict[str, tuple[float, float]]:
        other.stdin.write(f"{s} {k}\n")
        other.stdin.flush()
        return {m: tuple(v) for m, v in json.loads(other.stdout.readline()).items()}

    import torch

    from s23dr.sample import Scene

    print("rows: " + ("decoded before timing" if args.decoded_rows else "encoded, decoding timed") +
          f"; torch threads {torch.get_num_threads()}; machine: {os.cpu_count()} cores, load "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    for s, src in enumerate(args.data):
        rows = _rows(src, args.scenes, encoded=not args.decoded_rows)
        size = Scene.from_row(rows[0]).views[0].size
        official(rows[0])
        timer(rows[0])
        if other:
            ask(s, 0)
        cols: dict[str, list[tuple[float, float]]] = {"official": []}
        for k, row in enumerate(rows):
            cols["official"].append(_timed(lambda: official(row)))
            for m, t in timer(row).items():
                cols.setdefault(m, []).append(t)
            if other:
                for m, t in ask(s, k).items():
                    cols.setdefault(f"{m} ({args.other_tree})", []).append(t)
        med = {c: np.median(np.array(v), axis=0) for c, v in cols.items()}
        print(f"\n{src}: {len(rows)} scenes at {size[0]}x{size[1]}")
        print(f"{'':<44}{'median wall s':>14}{'median CPU s':>14}{'official / it':>15}")
        for c, (w, cpu) in med.items():
            print(f"{c:<44}{w:>14.3f}{cpu:>14.3f}{med['official'][0] / w:>14.2f}x")
        if other:
            for m in methods:
                a, b = med[f"{m} ({args.other_tree})"][0], med[m][0]
                print(f"{m}: {args.other_tree} / this tree = {a / b:.2f}x (median wall)")
    if other:
        other.stdin.close()
        other.wait()


if __name__ == "__main__":
    main()
