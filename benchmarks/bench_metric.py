"""Benchmark: ``s23dr.metric.hss`` against the official ``hoho2025.metric_helper.hss``.

Times both implementations on the same generated roof-like scenes (20-40 vertices, 30-60
edges, in a 20 m box; predictions are the ground truth with vertex noise, dropped and extra
edges), interleaved scene by scene, and prints per-implementation mean seconds per scene
(the minimum of ``--repeat`` timings of each scene, robust to load from other processes),
the speed ratio and the largest difference of the scores.

``--gt noisy`` (default) jitters the ground truth by 2 cm, like annotated data.  ``--gt exact``
keeps it noise-free (level eaves, rakes in the gable walls' planes, clipped gables, at a
random yaw), like the synthetic data: there most scenes have prisms touching cap to cap and,
with manifold3d 3.x, ``s23dr`` replays the official's booleans (``engine="auto"``; with 4.0 it
takes the analytic engine, the official being exact there).  Its cache of ground-truth
unions is cleared before every call (timings of a first call) unless ``--warm`` (timings of
a ground truth scored again, as when tuning).

    python benchmarks/bench_metric.py [--scenes 30] [--seed 0] [--repeat 3] [--gt noisy|exact] [--warm]
    python benchmarks/bench_metric.py --sweep 20 [--scenes 10] [--gt exact]   # many predictions per GT
    python benchmarks/bench_metric.py --gt exact --profile   # + the engine each scene takes, cProfile of s23dr

Each run also prints how many scenes ``engine="auto"`` sends to the exact engine and how many to
the replica (the replay of the official's manifold3d calls), the manifold3d release, and whether
the exact engine ran compiled (numba) or as numpy (``S23DR_NUMBA=0 python benchmarks/...``).
"""
from __future__ import annotations

import argparse
import cProfile
import importlib.metadata
import logging
import pstats
import sys
import time
from pathlib import Path

import numpy as np

try:
    from s23dr import metric
except ImportError:  # run from a checkout without installing the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from s23dr import metric
hss = metric.hss

log = logging.getLogger("bench_metric")


def roof_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """4-6 gable/hip roof blocks (6 vertices, 9 edges each), possibly intersecting."""
    vs, es = [], []
    for _ in range(int(rng.integers(4, 7))):
        w, d = rng.uniform(4, 12), rng.uniform(4, 9)
        x0, z0 = rng.uniform(0, 20 - w), rng.uniform(0, 20 - d)
        he = rng.uniform(2.5, 6.0)
        hr = he + rng.uniform(1.5, 4.0)
        inset = min(w, d) / 2 if rng.random() < 0.5 else 0.0
        v = np.array(
            [[x0, he, z0], [x0 + w, he, z0], [x0 + w, he, z0 + d], [x0, he, z0 + d],
             [x0 + inset, hr, z0 + d / 2], [x0 + w - inset, hr, z0 + d / 2]]
        )
        if rng.random() < 0.5:
            c = v[:, [0, 2]].mean(axis=0)
            v[:, [0, 2]] = (v[:, [2, 0]] - c[::-1]) * [1, -1] + c
        e = np.array([(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (0, 4), (3, 4), (1, 5), (2, 5)])
        es.append(e + sum(len(x) for x in vs))
        vs.append(v)
    v = np.concatenate(vs)
    return v + rng.normal(0, 0.02, v.shape), np.concatenate(es)


def exact_roof_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """4-6 noise-free gable, hip or clipped-gable blocks (pitch 11-45 degrees) at a shared eave
    height, the whole house at a random yaw."""
    vs, es = [], []
    he = rng.uniform(2.5, 6.0)
    for _ in range(int(rng.integers(4, 7))):
        w, d = rng.uniform(4, 12), rng.uniform(4, 9)
        x0, z0 = rng.uniform(0, 20 - w), rng.uniform(0, 20 - d)
        hr = he + rng.uniform(0.2, 1.0) * d / 2
        style = int(rng.integers(3))  # gable, hip, clipped gable
        inset = (0.0, min(w, d) / 2, rng.uniform(0.5, 1.5))[style]
        v = np.array(
            [[x0, he, z0], [x0 + w, he, z0], [x0 + w, he, z0 + d], [x0, he, z0 + d],
             [x0 + inset, hr, z0 + d / 2], [x0 + w - inset, hr, z0 + d / 2]]
        )
        e = np.array([(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (0, 4), (3, 4), (1, 5), (2, 5)])
        if style == 2:  # the gable walls are trapezoids with hips above them
            f = rng.uniform(0.3, 0.8)
            hc, a = he + f * (hr - he), f * d / 2
            clip = [[x0, hc, z0 + a], [x0, hc, z0 + d - a], [x0 + w, hc, z0 + a], [x0 + w, hc, z0 + d - a]]
            v = np.concatenate([v, clip])
            e = np.array([(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (0, 6), (6, 7), (7, 3), (6, 4), (7, 4),
                          (1, 8), (8, 9), (9, 2), (8, 5), (9, 5)])
        if rng.random() < 0.5:
            c = v[:, [0, 2]].mean(axis=0)
            v[:, [0, 2]] = (v[:, [2, 0]] - c[::-1]) * [1, -1] + c
        es.append(e + sum(len(x) for x in vs))
        vs.append(v)
    v = np.concatenate(vs)
    yaw = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(yaw), 0, -np.sin(yaw)], [0, 1, 0], [np.sin(yaw), 0, np.cos(yaw)]])
    return v @ rot.T, np.concatenate(es)


def predict(rng: np.random.Generator, v: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GT with 0.1-0.4 m vertex noise, ~15 % edges dropped, 0-5 spurious (new, distinct) edges."""
    pv = v + rng.normal(0, rng.uniform(0.1, 0.4), v.shape)
    pe = e[rng.random(len(e)) > 0.15]
    have = {tuple(sorted(x)) for x in e.tolist()}
    extra: list[tuple[int, int]] = []
    n_extra = int(rng.integers(0, 6))
    while len(extra) < n_extra:
        i, j = (int(x) for x in rng.integers(0, len(v), 2))
        if i != j and tuple(sorted((i, j))) not in have:
            have.add(tuple(sorted((i, j))))
            extra.append((i, j))
    return pv, np.concatenate([pe, np.array(extra, dtype=int).reshape(-1, 2)])


def route(pv: np.ndarray, pe: np.ndarray, gv: np.ndarray, ge: np.ndarray, radius: float = 0.5) -> str:
    """The engine ``s23dr.metric.edge_iou(engine="auto")`` takes for a scene (or ``"none"``: an
    empty side or disjoint boxes)."""
    ends_a, ends_b = metric._edge_endpoints(pv, pe), metric._edge_endpoints(gv, ge)
    if not len(ends_a[0]) or not len(ends_b[0]):
        return "none"
    pa, pb = metric._prisms(*ends_a, radius), metric._prisms(*ends_b, radius)
    (lo_a, hi_a), (lo_b, hi_b) = metric._bounds(pa), metric._bounds(pb)
    if np.any(hi_a.max(0) < lo_b.min(0)) or np.any(lo_a.min(0) > hi_b.max(0)):
        return "none"
    if hasattr(metric, "_auto_engine"):
        return metric._auto_engine(ends_a, ends_b, pa, pb, radius)
    touching = metric._touching_caps(pa) or metric._touching_caps(pb)  # the scorer without _auto_engine
    return "replica" if metric._needs_replica(ends_a, ends_b, radius) or touching else "exact"


def log_routes(scenes: list[tuple[np.ndarray, ...]]) -> None:
    """How many scenes take each engine, with the installed manifold3d."""
    routes = [route(*case) for case in scenes]
    counts = {k: routes.count(k) for k in ("exact", "replica", "none") if k in routes}
    log.info("manifold3d %s: auto engine per scene %s (touching caps replayed: %s)",
             importlib.metadata.version("manifold3d"), counts, getattr(metric, "_coplanar_replay", lambda: True)())
    union = getattr(metric, "prism_union", None)  # the compiled exact engine
    log.info("exact engine: %s", f"compiled (numba {importlib.metadata.version('numba')})"
             if union is not None and union.AVAILABLE else "numpy")


def profile(scenes: list[tuple[np.ndarray, ...]], top: int = 20) -> None:
    """cProfile of ``s23dr.metric.hss`` over the scenes (cold union cache), by own time."""
    prof = cProfile.Profile()
    for case in scenes:
        metric._UNION_CACHE.clear()
        prof.runcall(hss, *case)
    pstats.Stats(prof).sort_stats("tottime").print_stats(top)


def bench_sweep(args: argparse.Namespace, rng: np.random.Generator, official_hss) -> None:
    """``--sweep K``: per GT, K predictions scored by the official, by ``hss`` and by ``hss_many``."""
    gts = [roof_scene(rng) if args.gt == "noisy" else exact_roof_scene(rng) for _ in range(args.scenes)]
    preds = [[predict(rng, gv, ge) for _ in range(args.sweep)] for gv, ge in gts]
    hss(*preds[0][0], *gts[0])  # warm up imports
    official_hss(*preds[0][0], *gts[0])
    wall = {k: 0.0 for k in ("official", "s23dr hss", "s23dr hss_many")}
    cpu = dict(wall)
    worst = 0.0
    for (gv, ge), ps in zip(gts, preds):  # per GT in turn, so that load changes hit all three alike
        out = {}
        for name in wall:
            metric._UNION_CACHE.clear()  # every GT starts cold (its union is then cached by hss as well)
            t_cpu, t_wall = time.process_time(), time.perf_counter()
            if name == "official":
                out[name] = [tuple(map(float, official_hss(pv, pe, gv, ge))) for pv, pe in ps]
            elif name == "s23dr hss":
                out[name] = [tuple(hss(pv, pe, gv, ge)) for pv, pe in ps]
            else:
                out[name] = [tuple(r) for r in metric.hss_many(ps, gv, ge)]
            wall[name] += time.perf_counter() - t_wall
            cpu[name] += time.process_time() - t_cpu
        for name in ("s23dr hss", "s23dr hss_many"):
            worst = max(worst, float(np.abs(np.subtract(out[name], out["official"])).max()))
    n = args.scenes * args.sweep
    n_touch = sum(metric._touching_caps(metric._prisms(*metric._edge_endpoints(gv, ge), 0.5)) for gv, ge in gts)
    log.info("%d GT scenes (%s GT, %d with touching caps) x %d predictions", args.scenes, args.gt, n_touch, args.sweep)
    log.info("%-16s %18s %18s %12s", "impl", "wall s / pred", "cpu s / pred", "official /")
    for name in wall:
        log.info("%-16s %18.4f %18.4f %11.2fx", name, wall[name] / n, cpu[name] / n, wall["official"] / wall[name])
    log.info("max |difference| from the official in (hss, f1, iou): %.2e", worst)
    flat = [(*p, gv, ge) for (gv, ge), ps in zip(gts, preds) for p in ps]
    log_routes(flat)
    if args.profile:
        profile(flat)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=3, help="timings per scene; the minimum is kept")
    parser.add_argument("--gt", choices=("noisy", "exact"), default="noisy", help="ground truth: 2 cm jitter or none")
    parser.add_argument("--warm", action="store_true", help="keep s23dr's cache of ground-truth unions")
    parser.add_argument("--sweep", type=int, metavar="K",
                        help="instead: K predictions per GT (a threshold sweep's shape), scored by the official, "
                             "by one s23dr hss call each and by one hss_many per GT")
    parser.add_argument("--profile", action="store_true", help="also print a cProfile of s23dr over the scenes")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from hoho2025.metric_helper import hss as official_hss

    rng = np.random.default_rng(args.seed)
    if args.sweep:
        bench_sweep(args, rng, official_hss)
        return
    scenes = []
    for _ in range(args.scenes):
        gv, ge = roof_scene(rng) if args.gt == "noisy" else exact_roof_scene(rng)
        scenes.append((*predict(rng, gv, ge), gv, ge))
    hss(*scenes[0])  # warm up imports and caches
    official_hss(*scenes[0])
    impls = (("official", official_hss), ("s23dr", hss))
    wall = {name: np.full((len(scenes), args.repeat), np.inf) for name, _ in impls}
    cpu = {name: np.full((len(scenes), args.repeat), np.inf) for name, _ in impls}
    worst = 0.0
    for rep in range(args.repeat):
        for s, case in enumerate(scenes):
            out = {}
            for name, fn in impls:  # interleaved, so that load changes hit both alike
                if not args.warm:
                    metric._UNION_CACHE.clear()  # time first calls (a ground truth's union is cached)
                t_cpu, t_wall = time.process_time(), time.perf_counter()
                out[name] = fn(*case)
                wall[name][s, rep] = time.perf_counter() - t_wall
                cpu[name][s, rep] = time.process_time() - t_cpu
            diff = np.subtract(tuple(out["s23dr"]), tuple(map(float, out["official"])))
            worst = max(worst, float(np.max(np.abs(diff))))
    n_v = [len(c[2]) for c in scenes]
    n_e = [len(c[3]) for c in scenes]
    n_p = [len(c[1]) for c in scenes]
    n_touch = sum(
        metric._touching_caps(metric._prisms(*metric._edge_endpoints(c[2], c[3]), 0.5)) for c in scenes
    )
    log.info(
        "%d scenes (%s GT, %d with touching caps): GT %d-%d vertices, %d-%d edges; predictions %d-%d edges; "
        "%d repeats (per-scene minimum)",
        len(scenes), args.gt, n_touch, min(n_v), max(n_v), min(n_e), max(n_e), min(n_p), max(n_p), args.repeat,
    )
    log.info("%-10s %15s %15s %15s %15s", "impl", "mean wall (s)", "median wall (s)", "max wall (s)", "mean cpu (s)")
    best_wall = {k: v.min(axis=1) for k, v in wall.items()}
    best_cpu = {k: v.min(axis=1) for k, v in cpu.items()}
    for name in wall:
        w = best_wall[name]
        log.info("%-10s %15.4f %15.4f %15.4f %15.4f", name, w.mean(), np.median(w), w.max(), best_cpu[name].mean())
    ratio_wall = best_wall["official"].mean() / best_wall["s23dr"].mean()
    ratio_cpu = best_cpu["official"].mean() / best_cpu["s23dr"].mean()
    per_scene = best_wall["official"] / best_wall["s23dr"]
    log.info(
        "speed ratio official / s23dr: %.2fx wall, %.2fx cpu (per scene: min %.2fx, median %.2fx)",
        ratio_wall, ratio_cpu, per_scene.min(), np.median(per_scene),
    )
    log.info("max |difference| in (hss, f1, iou): %.2e", worst)
    log_routes(scenes)
    if args.profile:
        profile(scenes)


if __name__ == "__main__":
    main()
