"""Our baseline (or any registered method) against the organisers' ``predict_wireframe``: speed, or mean HSS.

    python benchmarks/bench_baseline.py --synth-seed 7 --scenes 5          # per-scene seconds, ratio
    python benchmarks/bench_baseline.py --data DIR --scenes 10
    python benchmarks/bench_baseline.py --data DIR --compare 100           # mean HSS of both
    python benchmarks/bench_baseline.py --data DIR --scenes 20 --method pointnet   # the PointNet pipeline

Both run on the same rows in the same process. Ours is timed as ``Scene.from_row`` (the
decode, not our code) plus ``predict``; the official's time includes its own decode.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import logging
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from handcrafted_baseline import Params, load_params, predict  # noqa: E402
from handcrafted_baseline.tune import score  # noqa: E402
from s23dr.sample import Scene, Wireframe  # noqa: E402

log = logging.getLogger("bench_baseline")


def rows(args: argparse.Namespace, n: int) -> Iterator[dict]:
    """The first ``n`` rows of ``--data`` or of the synthetic run ``--synth-seed`` (variants alternate)."""
    if args.data:
        from s23dr.data import iter_rows

        for k, row in enumerate(iter_rows(args.data)):
            if k >= n:
                return
            yield row
    else:
        from s23dr.synth import make_row, scene_seed

        for k in range(n):
            yield make_row(scene_seed(args.synth_seed, k), variant="2025" if k % 2 == 0 else "2026",
                           image_size=tuple(args.size) if args.size else None)


def official(row: dict) -> tuple[Wireframe, bool]:
    """The organisers' prediction (its prints silenced); a crash gives the empty solution."""
    from hoho2025.example_solutions import predict_wireframe

    try:
        with contextlib.redirect_stdout(io.StringIO()):
            v, e = predict_wireframe(row)
        return Wireframe(np.asarray(v, dtype=np.float64).reshape(-1, 3), np.asarray(e).reshape(-1, 2)), True
    except Exception as exc:  # the official crashes e.g. on a view that observes no points
        log.warning("official failed on %s: %r", row.get("order_id"), exc)
        return Wireframe.empty(), False


def ours(args: argparse.Namespace, params: Params) -> Callable[[Scene], Wireframe]:
    """``--method``'s ``predict``, or our baseline with ``params``."""
    if args.method:
        from s23dr.methods import get_method

        return get_method(args.method).predict
    return lambda scene: predict(scene, params)


def bench_speed(args: argparse.Namespace, params: Params) -> None:
    """Per-scene seconds of both, and the ratio official / ours."""
    predict_fn = ours(args, params)
    t_off, t_dec, t_pred = [], [], []
    data = list(rows(args, args.scenes))
    official(data[0])  # warm-up: imports and first-call costs of both are not timed
    predict_fn(Scene.from_row(data[0]))
    print(f"{'scene':<24}{'official s':>12}{'decode s':>10}{'ours s':>10}{'ratio':>8}")
    for row in data:
        t0 = time.perf_counter()
        official(row)
        t1 = time.perf_counter()
        scene = Scene.from_row(row)
        t2 = time.perf_counter()
        predict_fn(scene)
        t3 = time.perf_counter()
        t_off.append(t1 - t0)
        t_dec.append(t2 - t1)
        t_pred.append(t3 - t2)
        print(f"{row['order_id']:<24}{t_off[-1]:>12.3f}{t_dec[-1]:>10.3f}{t_pred[-1]:>10.3f}"
              f"{t_off[-1] / (t_dec[-1] + t_pred[-1]):>8.1f}")
    off, dec, pred = (float(np.mean(x)) for x in (t_off, t_dec, t_pred))
    print(f"mean over {len(t_off)} scenes: official {off:.3f} s, ours {dec + pred:.3f} s "
          f"(decode {dec:.3f} + predict {pred:.3f})")
    print(f"ratio official / ours: {off / (dec + pred):.2f}x end to end, {off / pred:.2f}x predict only")
    med_off, med_ours = float(np.median(t_off)), float(np.median(np.add(t_dec, t_pred)))
    print(f"medians: official {med_off:.3f} s, ours ({args.method or 'baseline'}) {med_ours:.3f} s per scene, "
          f"ratio {med_off / med_ours:.2f}x")


def compare(args: argparse.Namespace, params: Params) -> None:
    """Mean HSS (F1, IoU) of both over ``--compare`` scenes."""
    predict_fn = ours(args, params)
    mine, theirs, failed = [], [], 0
    for k, row in enumerate(rows(args, args.compare)):
        pred_off, ok = official(row)
        failed += not ok
        scene = Scene.from_row(row)
        theirs.append(score(pred_off, scene.gt))
        mine.append(score(predict_fn(scene), scene.gt))
        log.info("%3d %s official %.4f ours %.4f", k, scene.order_id, theirs[-1][0], mine[-1][0])
    o, t = np.array(mine), np.array(theirs)
    d = o[:, 0] - t[:, 0]
    print(f"{len(o)} scenes ({failed} official failures scored as the empty solution)")
    print(f"official: hss {t[:, 0].mean():.4f}  f1 {t[:, 1].mean():.4f}  iou {t[:, 2].mean():.4f}")
    print(f"ours    : hss {o[:, 0].mean():.4f}  f1 {o[:, 1].mean():.4f}  iou {o[:, 2].mean():.4f}")
    sem = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
    print(f"difference ours - official: mean {d.mean():+.4f} (s.e. {sem:.4f}), per-scene |d| max "
          f"{np.abs(d).max():.1e}, identical {int((np.abs(d) < 1e-9).sum())}, better {int((d > 1e-9).sum())}, "
          f"worse {int((d < -1e-9).sum())} of {len(d)}")


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", help="shards (anything s23dr.data.iter_rows reads); default: synthetic rows")
    from s23dr.data import add_members_arg

    add_members_arg(ap)
    ap.add_argument("--synth-seed", type=int, default=7)
    ap.add_argument("--size", type=int, nargs=2, metavar=("W", "H"), help="synthetic image size")
    ap.add_argument("--scenes", type=int, default=5, help="scenes to time")
    ap.add_argument("--compare", type=int, metavar="N", help="compare mean HSS over N scenes instead")
    ap.add_argument("--params", type=Path, help="Params JSON for ours (default: the official defaults)")
    ap.add_argument("--method", help="time / score this registered method instead of our baseline (e.g. pointnet)")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(message)s")
    params = load_params(args.params) if args.params else Params()
    if args.compare:
        compare(args, params)
    else:
        bench_speed(args, params)


if __name__ == "__main__":
    main()
