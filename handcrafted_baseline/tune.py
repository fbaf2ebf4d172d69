"""Tune the baseline's ``Params`` with optuna (TPE) on mean per-scene HSS.

    python -m handcrafted_baseline.tune --data DIR --trials 200 --workers 2 \\
        --study-db runs/baseline_tune.db --val VAL_DIR
    python -m handcrafted_baseline.tune --synth-seed 1 --synth-scenes 100 --trials 50 \\
        --val-synth-seed 2 --val-synth-scenes 100

Scenes are split across worker processes once; each worker decodes its scenes a single
time and keeps them, with their per-view caches (blobs, strokes, projected points), for
all trials. A study in ``--study-db`` (an SQLite file, or a ``.log``/``.journal`` file for
optuna's journal storage) is resumed by re-running the same command: it continues until
the study holds ``--trials`` finished trials. The best ``Params`` and metadata (trials,
scores, data) are written to ``weights/baseline_tuned.json``.
"""
from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from s23dr.sample import Scene, SceneError, Wireframe

from .params import Params, save_params
from .predict import SceneMemo, predict

log = logging.getLogger(__name__)

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "weights" / "baseline_tuned.json"

BACKGROUNDS: dict[str, tuple[str, ...]] = {
    "none": (),
    "grass": ("grass",),
    "grass+sky": ("grass", "sky"),
    "vegetation+sky": ("grass", "sky", "tree", "plant;flora;plant;life"),
}
EXTRA_EDGE_CLASSES = ("hip", "flashing", "step_flashing")


# --------------------------------------------------------------------------- scoring

def score(pred: Wireframe, gt: Wireframe) -> tuple[float, float, float]:
    """(hss, f1, iou) of one scene with ``s23dr.metric``."""
    from s23dr.metric import hss

    r = hss(pred.vertices, pred.edges, gt.vertices, gt.edges)
    return float(r[0]), float(r[1]), float(r[2])


# --------------------------------------------------------------------------- data

@dataclass(frozen=True)
class DataSpec:
    """Where the scenes come from: shards (``data``) or synthetic rows (``synth_seed``, ``synth_scenes``).

    Synthetic scene ``k`` is ``make_row(scene_seed(synth_seed, k))``, variant 2025 for even
    ``k`` and 2026 for odd ``k``.
    """

    data: str | None = None
    synth_seed: int | None = None
    synth_scenes: int = 0
    synth_size: tuple[int, int] | None = None
    limit: int | None = None
    split: str | None = None  # split of ``data`` (s23dr.data sources)

    def describe(self) -> str:
        """One line naming the data, for logs and the weights' metadata."""
        if self.data is not None:
            return (f"shards {self.data}" + (f" split {self.split}" if self.split else "")
                    + (f" (first {self.limit})" if self.limit else ""))
        size = f", {self.synth_size[0]}x{self.synth_size[1]}" if self.synth_size else ""
        return f"synthetic seed {self.synth_seed}, {self.synth_scenes} scenes, 2025/2026 alternating{size}"

    def synth_jobs(self) -> list[tuple[int, int, str]]:
        """(index, seed, variant) of every synthetic scene."""
        from s23dr.synth import scene_seed

        return [(k, scene_seed(self.synth_seed, k), "2025" if k % 2 == 0 else "2026")
                for k in range(self.synth_scenes)]

    def rows(self) -> Iterator[tuple[int, dict]]:
        """(index, row) of every shard row."""
        from s23dr.data import iter_rows

        for k, row in enumerate(iter_rows(self.data, self.split)):
            if self.limit is not None and k >= self.limit:
                break
            yield k, row


def _scene_of(row: dict) -> Scene | None:
    try:
        scene = Scene.from_row(row)
    except SceneError as exc:
        log.warning("skipping a row: %s", exc)
        return None
    if scene.gt is None:
        log.warning("skipping scene %s: no ground truth", scene.order_id)
        return None
    return scene


class SceneSet:
    """Decoded scenes with their per-view caches; evaluates ``Params`` on all of them."""

    def __init__(self) -> None:
        self.scenes: dict[int, Scene] = {}
        self.memos: dict[int, SceneMemo] = {}

    def add_row(self, index: int, row: dict) -> None:
        """Decode and keep one row (rows that cannot be scored are skipped with a warning)."""
        scene = _scene_of(row)
        if scene is not None:
            self.scenes[index] = scene
            self.memos[index] = {}

    def add_synth(self, index: int, seed: int, variant: str, size: tuple[int, int] | None) -> None:
        """Generate, decode and keep one synthetic scene."""
        from s23dr.synth import make_row

        self.add_row(index, make_row(seed, variant=variant, image_size=size))

    def evaluate(self, params: Params) -> list[tuple[int, float, float, float]]:
        """(index, hss, f1, iou) of every scene under ``params``."""
        out = []
        for k, scene in self.scenes.items():
            try:
                pred = predict(scene, params, self.memos[k])
            except Exception:  # a bug must not kill a long study; it scores as the empty solution
                log.exception("predict failed on %s with %s", scene.order_id, params)
                pred = Wireframe.empty()
            out.append((k, *score(pred, scene.gt)))
        return out

    def widths(self) -> list[int]:
        """Image widths of all views."""
        return [v.size[0] for s in self.scenes.values() for v in s.views]


def _serve(conn: Any, level: int) -> None:
    """Worker loop: receive scenes, then evaluate params until told to stop."""
    logging.basicConfig(level=level, format="%(asctime)s %(processName)s %(levelname)s %(message)s")
    scenes = SceneSet()
    while True:
        msg = conn.recv()
        kind = msg[0]
        if kind == "row":
            scenes.add_row(msg[1], msg[2])
        elif kind == "synth":
            scenes.add_synth(*msg[1:])
        elif kind == "loaded":
            conn.send(scenes.widths())
        elif kind == "eval":
            conn.send(scenes.evaluate(Params.from_dict(msg[1])))
        elif kind == "stop":
            return


class ScenePool:
    """Scenes split across ``workers`` processes (``workers=1``: in this process)."""

    def __init__(self, spec: DataSpec, workers: int = 1) -> None:
        self.spec = spec
        self.workers = max(1, int(workers))
        self._local: SceneSet | None = None
        self._conns: list[Any] = []
        self._procs: list[Any] = []
        self._widths: list[int] = []

    def __enter__(self) -> "ScenePool":
        t0 = time.time()
        if self.workers == 1:
            self._local = SceneSet()
            send = [lambda msg: self._apply_local(msg)]
        else:
            ctx = mp.get_context("spawn")
            for w in range(self.workers):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_serve, args=(child, logging.getLogger().level), daemon=True,
                                   name=f"tune-worker-{w}")
                proc.start()
                self._conns.append(parent)
                self._procs.append(proc)
            send = [c.send for c in self._conns]
        if self.spec.data is not None:
            for k, row in self.spec.rows():
                send[k % self.workers](("row", k, row))
        else:
            for k, seed, variant in self.spec.synth_jobs():
                send[k % self.workers](("synth", k, seed, variant, self.spec.synth_size))
        if self._local is not None:
            self._widths = self._local.widths()
        else:
            for c in self._conns:
                c.send(("loaded",))
            self._widths = [w for c in self._conns for w in c.recv()]
        log.info("loaded %s in %.0f s (%d views)", self.spec.describe(), time.time() - t0, len(self._widths))
        return self

    def _apply_local(self, msg: tuple) -> None:
        if msg[0] == "row":
            self._local.add_row(msg[1], msg[2])
        else:
            self._local.add_synth(*msg[1:])

    def __exit__(self, *exc: Any) -> None:
        for c in self._conns:
            c.send(("stop",))
        for p in self._procs:
            p.join(timeout=10)
        self._conns, self._procs = [], []

    @property
    def ref_width(self) -> int:
        """The most common view width (the pixel scale of tuned thresholds)."""
        vals, counts = np.unique(self._widths, return_counts=True)
        return int(vals[np.argmax(counts)]) if len(vals) else 0

    def evaluate(self, params: Params) -> np.ndarray:
        """(n_scenes, 3) hss, f1, iou in scene order."""
        if self._local is not None:
            res = self._local.evaluate(params)
        else:
            d = params.to_dict()
            for c in self._conns:
                c.send(("eval", d))
            res = [r for c in self._conns for r in c.recv()]
        res.sort(key=lambda r: r[0])
        return np.array([r[1:] for r in res], dtype=np.float64).reshape(-1, 3)


# --------------------------------------------------------------------------- search space

def suggest(trial: Any, ref_width: float) -> Params:
    """Sample ``Params`` for an optuna trial; pixel thresholds are at ``ref_width`` px."""
    vertex_classes = ("apex", "eave_end_point")
    if trial.suggest_categorical("flashing_end_point", [False, True]):
        vertex_classes += ("flashing_end_point",)
    edge_classes = ("eave", "ridge", "rake", "valley")
    edge_classes += tuple(c for c in EXTRA_EDGE_CLASSES if trial.suggest_categorical(f"edge_{c}", [False, True]))
    return Params(
        vertex_classes=vertex_classes,
        edge_classes=edge_classes,
        close_kernel=trial.suggest_categorical("close_kernel", [0, 3, 5, 7, 9]),
        edge_th=trial.suggest_float("edge_th", 3.0, 60.0, log=True),
        min_blob_px=trial.suggest_int("min_blob_px", 0, 40),
        background_classes=BACKGROUNDS[trial.suggest_categorical("background", list(BACKGROUNDS))],
        camera=trial.suggest_categorical("camera", ["colmap", "bpo"]),
        colmap_search_px=trial.suggest_float("colmap_search_px", 2.0, 100.0, log=True),
        depth_search_radius=trial.suggest_int("depth_search_radius", 0, 20),
        merge_th=trial.suggest_float("merge_th", 0.1, 2.5),
        merge_mode=trial.suggest_categorical("merge_mode", ["official", "components"]),
        merge_same_type=trial.suggest_categorical("merge_same_type", [True, False]),
        min_vertex_views=trial.suggest_int("min_vertex_views", 1, 3),
        min_edge_views=trial.suggest_int("min_edge_views", 1, 2),
        prune_dist=trial.suggest_float("prune_dist", 0.2, 6.0),
        keep_largest=trial.suggest_categorical("keep_largest", [False, True]),
        snap_th=trial.suggest_float("snap_th", 0.0, 0.6),
        px_ref_width=float(ref_width),
    )


def default_trial_values() -> dict[str, Any]:
    """The search-space values that give the official ``Params()``."""
    d = Params()
    keys = ("close_kernel", "edge_th", "min_blob_px", "camera", "colmap_search_px",
            "depth_search_radius", "merge_th", "merge_mode", "merge_same_type", "min_vertex_views",
            "min_edge_views", "prune_dist", "keep_largest", "snap_th")
    return {"flashing_end_point": False, **{f"edge_{c}": False for c in EXTRA_EDGE_CLASSES},
            "background": "grass", **{k: getattr(d, k) for k in keys}}


def _storage(path: str | None) -> Any:
    import optuna

    if path is None:
        return None
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if p.suffix in (".log", ".journal"):
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend

        return JournalStorage(JournalFileBackend(str(p)))
    return optuna.storages.RDBStorage(f"sqlite:///{p.resolve()}")


def _summary(scores: np.ndarray) -> dict[str, float]:
    return {"hss": float(scores[:, 0].mean()), "f1": float(scores[:, 1].mean()),
            "iou": float(scores[:, 2].mean()), "n": int(len(scores))}


def tune(train: DataSpec, trials: int, workers: int = 1, study_db: str | None = None,
         val: DataSpec | None = None, out: Path = DEFAULT_OUT, study_name: str = "baseline",
         seed: int = 0, max_minutes: float | None = None) -> dict[str, Any]:
    """Run (or resume) the study, write the best ``Params`` to ``out``; returns the metadata.

    ``max_minutes`` stops starting new trials after that much wall time (the study can be resumed).
    """
    import optuna
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = _storage(study_db)
    study = optuna.create_study(study_name=study_name, storage=storage, direction="maximize", load_if_exists=True)
    # A resumed study must not replay the random start-up trials: offset the seed by its size.
    study.sampler = optuna.samplers.TPESampler(seed=seed + len(study.trials), multivariate=True,
                                               n_startup_trials=15)
    if study.user_attrs.get("data", train.describe()) != train.describe():
        log.warning("study %r was run on %s, now %s", study_name, study.user_attrs["data"], train.describe())
    study.set_user_attr("data", train.describe())
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not study.trials:
        study.enqueue_trial(default_trial_values())
    t0 = time.time()
    with ScenePool(train, workers) as pool:
        ref = pool.ref_width
        default_train = _summary(pool.evaluate(Params()))
        log.info("default params on train: hss %.4f (f1 %.4f, iou %.4f)", default_train["hss"],
                 default_train["f1"], default_train["iou"])
        remaining = max(0, trials - len(done))
        with logging_redirect_tqdm(), tqdm(total=trials, initial=len(done), desc="trials") as bar:
            for _ in range(remaining):
                if max_minutes is not None and time.time() - t0 > 60 * max_minutes:
                    log.info("time budget of %.0f min spent: stopping", max_minutes)
                    break
                trial = study.ask()
                params = suggest(trial, ref)
                s = pool.evaluate(params)
                for k, v in _summary(s).items():
                    trial.set_user_attr(k, v)
                study.tell(trial, float(s[:, 0].mean()))
                bar.update(1)
                bar.set_postfix(best=f"{study.best_value:.4f}", last=f"{s[:, 0].mean():.4f}")
                log.debug("trial %d: %.4f %s", trial.number, s[:, 0].mean(), trial.params)
    best = study.best_trial
    params = suggest(optuna.trial.FixedTrial(best.params), ref)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    meta: dict[str, Any] = {
        "trials": len(complete),
        "best_trial": best.number,
        "train": {"data": train.describe(), "tuned": {k: best.user_attrs.get(k) for k in ("hss", "f1", "iou", "n")},
                  "default": default_train},
        "search_params": best.params,
        "trial_seconds": round(sum(t.duration.total_seconds() for t in complete), 1),
    }
    if val is not None:
        with ScenePool(val, workers) as vpool:
            meta["val"] = {"data": val.describe(), "tuned": _summary(vpool.evaluate(params)),
                           "default": _summary(vpool.evaluate(Params()))}
        log.info("validation: default %.4f -> tuned %.4f", meta["val"]["default"]["hss"], meta["val"]["tuned"]["hss"])
    save_params(out, params, meta)
    log.info("best trial %d: train hss %.4f; wrote %s", best.number, best.value, out)
    return meta


def _spec(data: str | None, seed: int | None, n: int, size: Sequence[int] | None, limit: int | None,
          split: str | None = None) -> DataSpec | None:
    if data is None and seed is None:
        return None
    return DataSpec(data, seed, n, tuple(size) if size else None, limit, split)


def main(argv: Sequence[str] | None = None) -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", help="training shards (anything s23dr.data.iter_rows reads)")
    from s23dr.data import add_members_arg

    add_members_arg(ap)
    ap.add_argument("--split", help="split of --data (required where it has several)")
    ap.add_argument("--synth-seed", type=int, help="generate training rows with make_row instead")
    ap.add_argument("--synth-scenes", type=int, default=100)
    ap.add_argument("--synth-size", type=int, nargs=2, metavar=("W", "H"), help="synthetic image size")
    ap.add_argument("--val", help="validation shards")
    ap.add_argument("--val-split", help="split of --val (e.g. validation when --val is the same hub id)")
    ap.add_argument("--val-synth-seed", type=int, help="synthetic validation rows (seed disjoint from train)")
    ap.add_argument("--val-synth-scenes", type=int, default=100)
    ap.add_argument("--limit", type=int, help="use only the first N rows of --data/--val")
    ap.add_argument("--trials", type=int, required=True, help="total finished trials the study should hold")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--study-db", help="SQLite (or .log journal) file: the study is resumed from it")
    ap.add_argument("--study-name", default="baseline")
    ap.add_argument("--seed", type=int, default=0, help="TPE sampler seed")
    ap.add_argument("--max-minutes", type=float, help="start no new trial after this much wall time")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if a.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    train = _spec(a.data, a.synth_seed, a.synth_scenes, a.synth_size, a.limit, a.split)
    if train is None:
        ap.error("give --data DIR or --synth-seed S")
    if a.data is None and a.val_synth_seed == a.synth_seed:
        ap.error("--val-synth-seed must differ from --synth-seed (disjoint scenes)")
    val = _spec(a.val, a.val_synth_seed, a.val_synth_scenes, a.synth_size, a.limit, a.val_split)
    tune(train, a.trials, a.workers, a.study_db, val, a.out, a.study_name, a.seed, a.max_minutes)


if __name__ == "__main__":
    main()
