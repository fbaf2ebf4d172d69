"""Profile: where each scene's time goes, decode included, for the entry's methods.

For every scene of ``--data`` (rows as ``s23dr.data.iter_rows`` gives them; with ``--encoded``
as ``script.py`` reads them, the images still PNG bytes that ``from_row`` decodes) and every
``--methods`` entry, times ``Scene.from_row`` and ``method.predict`` with the library's stage
functions wrapped by exclusive timers (a stage's time excludes the stages it calls), then
prints per method a table of the mean seconds per scene of each stage and its share of the
total, and the median wall and CPU seconds per scene.

Decode stages: the per-modality conversion of the row's images into the ``Scene`` rasters
(``gestalt``, ``ade``, ``depth``: timed by calling the same converters ``Scene.from_row``
uses on the row's images, outside ``from_row``), the COLMAP parse (``read_colmap_zip``) and
the rest of ``from_row``. Predict stages: whatever of ``STAGES`` the method calls; ``other``
is the predict time outside every named stage.

    python benchmarks/profile_entry.py --data data/speed25 --scenes 8 [--methods pointnet-fused-tuned,pointnet-tuned@weights/ablation]
        [--threads N] [--json out.json]
    python benchmarks/profile_entry.py --data data/speed25 --png    # PNG decode: PIL against cv2

Warm-up: the first scene is predicted once untimed (imports, weight loading).
"""
from __future__ import annotations

import argparse
import functools
import importlib
import json
import logging
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr import sample  # noqa: E402
from s23dr.sample import Scene  # noqa: E402

log = logging.getLogger("profile_entry")

#: (module, attribute, label): the functions timed. ``Class.method`` attributes are methods;
#: ``Class.prop`` of a ``functools.cached_property`` is timed on first computation. Entries a
#: module does not have are skipped (the list covers the code before and after the speed work).
STAGES: tuple[tuple[str, str, str], ...] = (
    ("s23dr.sample", "read_colmap_zip", "decode: COLMAP parse"),
    ("s23dr.pointnet.predict", "stage_scene", "stage 1: depth fusion (fused routes)"),
    ("s23dr.pointnet.stage1.lines3d", "line_candidates", "stage 1: 3D lines (fused-3d)"),
    ("s23dr.pointnet.predict", "find_candidates", "stage 1 (candidates)"),
    ("s23dr.pointnet.predict", "dot_candidates", "dot candidates"),
    ("s23dr.pointnet.patches", "SceneContext.labels", "point labels (views' Gestalt/ADE at points)"),
    ("s23dr.pointnet.predict", "vertex_patches", "vertex patch extraction"),
    ("s23dr.pointnet.predict", "PointNetPipeline.vertex_outputs", "VertexNet (all rotations)"),
    ("s23dr.pointnet.predict", "triangulate", "triangulation"),
    ("s23dr.pointnet.predict", "merge_vertices", "vertex merge"),
    ("s23dr.pointnet.predict", "propose_pairs", "pair proposal"),
    ("s23dr.pointnet.predict", "edge_patches", "edge patch extraction"),
    ("s23dr.pointnet.predict", "PointNetPipeline.edge_probabilities", "EdgeNet"),
    ("s23dr.pointnet.predict", "PointNetPipeline.fallback_wireframe", "fallback (baseline-tuned)"),
    ("handcrafted_baseline.predict", "detect_view", "baseline: 2D detection"),
    ("handcrafted_baseline.predict", "lift_view", "baseline: lift"),
    ("handcrafted_baseline.predict", "merge_views", "baseline: merge"),
    ("handcrafted_baseline.predict", "filter_votes", "baseline: merge"),
    ("handcrafted_baseline.predict", "prune_far", "baseline: prune"),
    ("handcrafted_baseline.predict", "prune_unconnected", "baseline: prune"),
)


class Timers:
    """Exclusive per-label seconds: a wrapped call's time minus that of the wrapped calls inside it."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self._stack: list[float] = []  # per open call: seconds of its wrapped children

    def wrap(self, fn: Callable, label: str) -> Callable:
        """``fn`` timed under ``label``."""

        @functools.wraps(fn)
        def timed(*args: Any, **kwargs: Any) -> Any:
            self._stack.append(0.0)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                children = self._stack.pop()
                self.seconds[label] += dt - children
                if self._stack:
                    self._stack[-1] += dt

        return timed

    def take(self) -> dict[str, float]:
        """The seconds so far, reset."""
        out, self.seconds = dict(self.seconds), defaultdict(float)
        return out


def install(timers: Timers) -> list[str]:
    """Wrap every ``STAGES`` entry that exists; returns the labels installed."""
    done = []
    for mod_name, attr, label in STAGES:
        try:
            mod = importlib.import_module(mod_name)
        except ImportError:
            continue
        owner, name = mod, attr
        if "." in attr:
            cls_name, name = attr.split(".")
            owner = getattr(mod, cls_name, None)
        if owner is None or name not in (vars(owner) if isinstance(owner, type) else vars(owner)):
            continue
        value = vars(owner)[name]
        if isinstance(value, functools.cached_property):
            prop = functools.cached_property(timers.wrap(value.func, label))
            prop.__set_name__(owner, name)
            setattr(owner, name, prop)
        else:
            setattr(owner, name, timers.wrap(value, label))
        done.append(label)
    return done


def decode_modalities(row: dict, timers: Timers) -> None:
    """Time the per-view raster conversions of ``Scene.from_row`` per modality (same converters)."""
    for i in range(len(row["image_ids"])):
        for key in ("gestalt", "ade", "depth"):
            img = row[key][i]
            if isinstance(img, bytes):  # an encoded row's PNG: its size from the IHDR chunk
                size = (int.from_bytes(img[16:20], "big"), int.from_bytes(img[20:24], "big"))
            else:
                size = img.size if hasattr(img, "size") and not isinstance(img, np.ndarray) else img.shape[1::-1]
            t0 = time.perf_counter()
            if key == "depth":
                sample._depth(img, tuple(size))
            else:
                sample._rgb(img, tuple(size), 0)
            timers.seconds[f"decode: {key}"] += time.perf_counter() - t0


def png_decode(sources: list[str]) -> None:
    """PNG decode per modality of the shards' image members: PIL (``Image.open`` + ``load``, as the
    data layer does) against ``sample.decode_image_bytes`` (cv2), checked equal."""
    import io
    import tarfile

    from PIL import Image

    times: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])
    for src in sources:
        for tar in sorted(Path(src).glob("*.tar")) if Path(src).is_dir() else [Path(src)]:
            with tarfile.open(tar) as tf:
                for m in tf.getmembers():
                    if not m.name.endswith(".png"):
                        continue
                    kind = next((k for k in ("gestalt", "ade", "depth") if f".{k}." in m.name), "other")
                    data = tf.extractfile(m).read()
                    t0 = time.perf_counter()
                    img = Image.open(io.BytesIO(data))
                    img.load()
                    ref = np.array(img.convert("RGB") if img.mode == "P" else img)
                    t1 = time.perf_counter()
                    got = sample._to_array(data)
                    t2 = time.perf_counter()
                    if not np.array_equal(ref, got):
                        raise AssertionError(f"{m.name}: cv2 and PIL decode differ")
                    t = times[kind]
                    t[0] += t1 - t0
                    t[1] += t2 - t1
                    t[2] += 1
    print(f"\nPNG decode per image (same bytes, equal arrays): {'modality':<10}{'PIL ms':>9}{'cv2 ms':>9}{'n':>6}")
    for kind, (a, b, n) in times.items():
        print(f"{'':<48}{kind:<10}{1e3 * a / n:>9.2f}{1e3 * b / n:>9.2f}{n:>6}")


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, action="append", help="shards (repeatable)")
    from s23dr.data import add_members_arg

    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=8, help="scenes per --data")
    ap.add_argument("--methods", default="pointnet-fused-tuned,baseline-tuned")
    ap.add_argument("--threads", type=int, help="torch / cv2 threads (default: the libraries' own)")
    ap.add_argument("--json", type=Path, help="write the per-method tables here")
    ap.add_argument("--png", action="store_true", help="instead: PIL against cv2 on the shards' PNG members")
    ap.add_argument("--encoded", action="store_true", help="rows as script.py reads them: PNG bytes decoded in from_row")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(message)s")
    if args.png:
        png_decode(args.data)
        return

    import torch

    from s23dr.data import iter_rows
    from s23dr.methods import method_spec

    if args.threads:
        import cv2

        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    rows = []
    for src in args.data:
        for k, row in enumerate(iter_rows(src, encoded=args.encoded)):
            if k >= args.scenes:
                break
            rows.append(row)
    sizes = sorted({tuple(sample._to_array(r["gestalt"][0]).shape[1::-1]) for r in rows})
    print(f"{len(rows)} scenes from {', '.join(args.data)}; image sizes {sizes}; torch threads "
          f"{torch.get_num_threads()}")

    timers = Timers()
    methods = {name: method_spec(name) for name in args.methods.split(",")}
    for m in methods.values():  # warm-up: imports, weights, first-call costs
        m.predict(Scene.from_row(rows[0]))
    install(timers)
    report = {}
    for name, method in methods.items():
        per_scene: list[dict[str, float]] = []
        wall, cpu = [], []
        for row in rows:
            timers.take()
            decode_modalities(row, timers)
            modal = timers.take()
            w0, c0 = time.perf_counter(), time.process_time()
            scene = Scene.from_row(row)
            w1 = time.perf_counter()
            dec = timers.take()
            method.predict(scene)
            w2, c2 = time.perf_counter(), time.process_time()
            pred = timers.take()
            stages = {**modal}
            # the rest of from_row: its time minus the COLMAP parse and the modality conversions
            stages.update({k: v for k, v in dec.items()})
            stages["decode: rest of from_row"] = max(0.0, (w1 - w0) - sum(dec.values()) - sum(modal.values()))
            stages.update(pred)
            stages["other (predict)"] = max(0.0, (w2 - w1) - sum(pred.values()))
            per_scene.append(stages)
            wall.append(w2 - w0)
            cpu.append(c2 - c0)
        labels = list(dict.fromkeys(k for s in per_scene for k in s))
        mean = {k: float(np.mean([s.get(k, 0.0) for s in per_scene])) for k in labels}
        total = sum(mean.values())
        print(f"\n{name}: median {np.median(wall):.3f} s wall, {np.median(cpu):.3f} s CPU per scene "
              f"(decode + predict; mean {np.mean(wall):.3f} s)")
        print(f"{'stage':<46}{'s/scene':>9}{'%':>7}")
        for k in labels:
            if mean[k] > 0:
                print(f"{k:<46}{mean[k]:>9.4f}{100 * mean[k] / total:>7.1f}")
        print(f"{'total (mean)':<46}{total:>9.4f}{100.0:>7.1f}")
        report[name] = {"median_wall": float(np.median(wall)), "median_cpu": float(np.median(cpu)),
                        "mean_stages": mean}
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
