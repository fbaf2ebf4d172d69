"""The methods on imperfect inputs: every corruption of ``s23dr/synth/corrupt.py`` at its severities, both variants.

    python benchmarks/robustness.py [--scenes 8] [--image-size 640 480] [--severities 1,2]
        [--methods official,baseline-tuned,pointnet-fused-tuned] [--cache runs/robustness]
        [--figure docs/figures/robustness.png] [--json runs/robustness.json] [--workers 2]

Each scene is drawn once (``synth.scene.iter_scenes``) and assembled clean and under each corruption of
``corrupt.PRESETS`` at each ``--severities`` (1 = mild, 2 = the typical real error, 3 = bad); every method
predicts every row and is scored by the official metric (``s23dr.metric.hss``, which agrees with
``hoho2025.metric_helper.hss``). ``official`` is the organisers' ``hoho2025`` ``predict_wireframe`` on the
row, unmodified; the other names are registered methods (``s23dr.methods``), run on ``Scene.from_row``, or
``NAME+multiview.FIELD=VALUE`` (that method with a triangulation setting changed, e.g.
``pointnet-fused-tuned+multiview.rejection=all``).

Printed per variant, corruption and severity: each method's mean HSS and the share of its clean score it
keeps (ratio of paired means, delta-method standard error), and the entry's paired change against clean
(mean +- SE over the same scenes: a significant gain says a clean input misled it).

Results are cached per (scene, corruption, severity, method), one JSON line each in ``--cache``/<variant>_<seed>
.jsonl, so an interrupted run resumes where it stopped. The cache does not know the code: use a fresh
``--cache`` after changing a method or the generator.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import sys
import time
from concurrent.futures import FIRST_COMPLETED, wait
from pathlib import Path
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.synth.config import Corruption  # noqa: E402
from s23dr.synth.corrupt import PRESETS  # noqa: E402

log = logging.getLogger("robustness")

CLEAN = "none"
#: a scene's seed: ``seed_base(variant) * SEED_STRIDE + k`` (the generator CLI's rule)
SEED_STRIDE = 1_000_003
DEFAULT_METHODS = ("official", "baseline-tuned", "pointnet-fused-tuned")

_METHODS: dict[str, Any] = {}


def _predict(name: str, row: dict, scene: Callable[[], Any]) -> tuple[np.ndarray, np.ndarray]:
    """One method's wireframe (vertices, edges) for a decoded row (``scene()``: its ``Scene``)."""
    if name == "official":
        from hoho2025.example_solutions import predict_wireframe

        with contextlib.redirect_stdout(io.StringIO()):  # it prints warnings
            v, e = predict_wireframe(row)
        return np.asarray(v, np.float64).reshape(-1, 3), np.asarray(e, np.int64).reshape(-1, 2)
    if name not in _METHODS:
        _METHODS[name] = make_method(name)
    wf = _METHODS[name].predict(scene())
    return np.asarray(wf.vertices, np.float64).reshape(-1, 3), np.asarray(wf.edges, np.int64).reshape(-1, 2)


def make_method(spec: str) -> Any:
    """A registered method, or ``NAME+multiview.FIELD=VALUE[+...]``: the PointNet variant ``NAME`` with fields of
    its ``MultiViewConfig`` set (a value parsed as JSON where it parses, else kept as a string)."""
    from dataclasses import replace

    from s23dr.methods import get_method

    name, *sets = spec.split("+")
    method = get_method(name)
    for s in sets:
        key, _, val = s.partition("=")
        part, _, fld = key.partition(".")
        if part != "multiview" or not fld:
            raise ValueError(f"{spec!r}: only multiview.FIELD=VALUE may be set, not {s!r}")
        try:
            value = json.loads(val)
        except json.JSONDecodeError:
            value = val
        method.cfg = replace(method.cfg, multiview=replace(method.cfg.multiview, **{fld: value}))
    return method


def cells(severities: tuple[int, ...], names: tuple[str, ...] | None = None) -> list[tuple[str, int, Corruption]]:
    """(corruption, severity, settings): clean first (severity 0), then each preset at each severity."""
    out = [(CLEAN, 0, Corruption())]
    for n, levels in PRESETS.items():
        if names is None or n in names:
            out += [(n, s, levels[s - 1]) for s in severities]
    return out


def _load(path: Path) -> list[dict]:
    if not path.exists():
        return []
    recs = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError):  # a line cut off by an interrupted run
            recs.append(json.loads(line))
    return recs


class _Lazy:
    """A value made on the first call and kept (one row's ``Scene``, shared by the methods)."""

    def __init__(self, make: Callable[[], Any]) -> None:
        self.make, self.value, self.made = make, None, False

    def __call__(self) -> Any:
        if not self.made:
            self.value, self.made = self.make(), True
        return self.value


def run_scene(task: tuple) -> int:
    """Every missing (corruption, severity, method) of one scene, appended to its cache file; returns how many."""
    from s23dr.metric import hss
    from s23dr.sample import Scene
    from s23dr.synth.config import SynthConfig
    from s23dr.synth.scene import iter_scenes

    variant, seed, size, todo, methods, path = task
    path = Path(path)
    done = {(r["corruption"], r["severity"], r["method"]) for r in _load(path)}
    need = [(n, s, c) for n, s, c in todo if any((n, s, m) not in done for m in methods)]
    if not need:
        return 0
    count = 0
    with path.open("a") as f:
        for (name, sev, _c), sc in zip(need, iter_scenes(seed, variant, size, SynthConfig(), [c for *_, c in need])):
            row = sc.row
            gv, ge = np.asarray(row["wf_vertices"], np.float64), np.asarray(row["wf_edges"], np.int64).reshape(-1, 2)
            scene = _Lazy(lambda row=row: Scene.from_row(row))
            for m in methods:
                if (name, sev, m) in done:
                    continue
                t0 = time.perf_counter()
                try:
                    pv, pe = _predict(m, row, scene)
                    err = ""
                except Exception as exc:  # a crash on a corrupted row is a result: it scores 0
                    log.warning("%s on %s seed %d (%s %d): %r", m, variant, seed, name, sev, exc)
                    pv, pe, err = np.zeros((0, 3)), np.zeros((0, 2), np.int64), repr(exc)
                dt = time.perf_counter() - t0
                r = hss(pv, pe, gv, ge)
                f.write(json.dumps({"variant": variant, "seed": seed, "corruption": name, "severity": sev,
                                    "method": m, "hss": r.hss, "f1": r.f1, "iou": r.iou, "n_pred": int(len(pv)),
                                    "n_gt": int(len(gv)), "seconds": dt, "error": err}) + "\n")
                f.flush()
                count += 1
    return count


# --------------------------------------------------------------------------- statistics

def paired(clean: np.ndarray, other: np.ndarray) -> dict[str, float]:
    """Mean of ``other``, its SE, the share of the clean mean it keeps (delta-method SE, paired) and the paired
    change ``other - clean`` (mean, SE)."""
    n = len(clean)
    m0, m1 = float(clean.mean()), float(other.mean())
    se = lambda x: float(x.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    kept = m1 / m0 if m0 > 0 else float("nan")
    return {"n": n, "mean": m1, "se": se(other), "kept": kept,
            "kept_se": se(other - kept * clean) / m0 if m0 > 0 else float("nan"),
            "diff": m1 - m0, "diff_se": se(other - clean)}


def summarise(recs: list[dict]) -> dict:
    """{variant: {method: {(corruption, severity): paired(...)}}} over the scenes every cell of a method has."""
    out: dict = {}
    for v in sorted({r["variant"] for r in recs}):
        for m in sorted({r["method"] for r in recs if r["variant"] == v}):
            by = {}
            for r in recs:
                if r["variant"] == v and r["method"] == m:
                    by.setdefault((r["corruption"], r["severity"]), {})[r["seed"]] = r["hss"]
            if (CLEAN, 0) not in by:
                continue
            for key, d in by.items():
                seeds = sorted(set(d) & set(by[(CLEAN, 0)]))
                if seeds:
                    out.setdefault(v, {}).setdefault(m, {})[key] = paired(
                        np.array([by[(CLEAN, 0)][s] for s in seeds]), np.array([d[s] for s in seeds]))
    return out


def table(summary: dict, methods: tuple[str, ...], entry: str) -> str:
    """Markdown: per corruption and severity, per variant each method's HSS (share kept), and the entry's change."""
    variants = sorted(summary)
    keys = sorted({k for v in variants for m in summary[v].values() for k in m},
                  key=lambda k: (k[0] != CLEAN, list(PRESETS).index(k[0]) if k[0] in PRESETS else -1, k[1]))
    head = ["corruption", "sev."]
    for v in variants:
        head += [f"{v}: " + " / ".join(methods), f"{v}: {entry} change"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in keys:
        row = [k[0], str(k[1])]
        for v in variants:
            cellv = []
            for m in methods:
                p = summary[v].get(m, {}).get(k)
                cellv.append("-" if p is None else (f"{p['mean']:.3f}" if k[0] == CLEAN
                                                    else f"{p['mean']:.3f} ({100 * p['kept']:.0f} ± {100 * p['kept_se']:.0f} %)"))
            row.append(" / ".join(cellv))
            p = summary[v].get(entry, {}).get(k)
            row.append("-" if p is None or k[0] == CLEAN else
                       f"{p['diff']:+.3f} ± {p['diff_se']:.3f}" + (" **" if p["diff"] > 2 * p["diff_se"] else ""))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def figure(summary: dict, methods: tuple[str, ...], path: Path) -> None:
    """HSS against severity, one panel per corruption; colour = method, solid 2025, dashed 2026; bars = SE."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in PRESETS if any((n, s) in d for v in summary.values() for d in v.values() for s in (1, 2, 3))]
    cols = 4
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), sharey=True, squeeze=False)
    colours = dict(zip(methods, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for ax, n in zip(axes.flat, names):
        for v, style in zip(sorted(summary), ("-", "--")):
            for m in methods:
                d = summary[v].get(m, {})
                ks = [(CLEAN, 0)] + sorted(k for k in d if k[0] == n)
                ks = [k for k in ks if k in d]
                ax.errorbar([k[1] for k in ks], [d[k]["mean"] for k in ks], yerr=[d[k]["se"] for k in ks],
                            color=colours[m], ls=style, marker="o", ms=3, capsize=2, lw=1.2,
                            label=f"{m} {v}")
        ax.set_title(n, fontsize=9)
        ax.set_xticks(range(1 + max((k[1] for d in summary.values() for m in d.values() for k in m), default=0)))
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(names):]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("mean HSS")
    for ax in axes[-1]:
        ax.set_xlabel("severity")
    h, lab = axes.flat[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower right", fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- command line

def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=8, help="scenes per variant")
    ap.add_argument("--variants", default="2025,2026")
    ap.add_argument("--seed", type=int, default=7001, help="2025 scene k: seed*1000003+k; 2026: (seed+1)*1000003+k")
    ap.add_argument("--image-size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    ap.add_argument("--severities", default="1,2", help="of 1 (mild), 2 (typical), 3 (bad)")
    ap.add_argument("--corruptions", default="", help="comma-separated names of corrupt.PRESETS (default all)")
    ap.add_argument("--methods", default=",".join(DEFAULT_METHODS))
    ap.add_argument("--entry", default="pointnet-fused-tuned", help="the method whose paired change is printed")
    ap.add_argument("--cache", default="runs/robustness")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--figure", default="docs/figures/robustness.png")
    ap.add_argument("--json", default="", help="write the summary here")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    from tqdm import tqdm

    from s23dr.workers import ThreadLimit, executor

    methods = tuple(m for m in args.methods.split(",") if m)
    sev = tuple(int(s) for s in args.severities.split(","))
    names = tuple(n for n in args.corruptions.split(",") if n) or None
    unknown = set(names or ()) - set(PRESETS)
    if unknown:
        ap.error(f"unknown corruptions {sorted(unknown)}; known: {list(PRESETS)}")
    todo = cells(sev, names)
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    tasks = []
    for i, v in enumerate(args.variants.split(",")):
        for k in range(args.scenes):
            seed = (args.seed + i) * SEED_STRIDE + k
            tasks.append((v, seed, tuple(args.image_size), todo, methods, str(cache / f"{v}_{seed}.jsonl")))
    wanted = {(v, s, n, sv, m) for v, s, _sz, td, ms, _p in tasks for n, sv, _c in td for m in ms}

    def finished() -> list[dict]:
        return [r for t in tasks for r in _load(Path(t[5]))
                if (r["variant"], r["seed"], r["corruption"], r["severity"], r["method"]) in wanted]

    bar = tqdm(total=len(wanted), initial=len(finished()), unit="pred", desc="robustness", file=sys.stderr)
    if args.workers <= 1:
        for t in tasks:
            bar.update(run_scene(t))
    else:
        with ThreadLimit(), executor(args.workers, cuda=False) as ex:
            futs = {ex.submit(run_scene, t) for t in tasks}
            while futs:
                done, futs = wait(futs, timeout=5, return_when=FIRST_COMPLETED)
                for f in done:
                    f.result()
                bar.n = len(finished())
                bar.refresh()
    bar.close()
    recs = finished()
    summary = summarise(recs)
    print(f"{args.scenes} + {args.scenes} scenes at {args.image_size[0]}x{args.image_size[1]}, severities {sev}; "
          f"HSS (share of clean kept +- SE); the entry's paired change vs clean (** > 2 SE)")
    print(table(summary, methods, args.entry))
    secs = {m: np.mean([r["seconds"] for r in recs if r["method"] == m]) for m in methods}
    print("mean seconds per prediction: " + ", ".join(f"{m} {s:.2f}" for m, s in secs.items()))
    errs = [r for r in recs if r["error"]]
    if errs:
        print(f"{len(errs)} predictions raised (scored 0): " +
              ", ".join(sorted({f'{r["method"]} {r["corruption"]} {r["severity"]}' for r in errs})))
    if args.figure:
        figure(summary, methods, Path(args.figure))
        print(f"figure: {args.figure}")
    if args.json:
        Path(args.json).write_text(json.dumps({v: {m: {f"{k[0]}|{k[1]}": p for k, p in d.items()}
                                                   for m, d in s.items()} for v, s in summary.items()}, indent=1))


if __name__ == "__main__":
    main()
