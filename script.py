#!/usr/bin/env python
"""S23DR competition entry: params.json -> test shards -> method -> submission.parquet.

In the competition (a ``params.json`` in the working directory, or ``--params``): reads the
test shards under ``/tmp/data`` (public, then private; snapshot from the hub when missing),
predicts every sample within ``time_limit`` and writes ``output_path/submission.parquet``
(and any other ``submission_filenames``; a ``.json`` name gets a JSON list of rows).

Locally::

    python script.py                                 # demo: 8 synthetic scenes, prints the score table
    python script.py --data DIR --output sub.parquet # any source s23dr.data reads (folder, glob, hub id)
    python script.py --data OWNER/NAME --split validation   # one split of a hub dataset (streamed)
    python script.py --data DIR --method baseline --limit 20 --workers 2 --time-limit 600
    python script.py --data DIR --weights runs/NAME/weights   # an entry from another weights folder

Every sample gets one row, in input order; a sample that fails gets the empty solution.
Logs go to stderr; the score table (when the data has GT) to stdout.

Why one file of about 560 lines: the competition runs this one file, before anything outside the
standard library may be imported (``bootstrap.ensure`` installs from ``packages/`` first), so the
plan (``params.json``, flags, the time limit), the choice of method and the writer of the rows stay
here; the stages themselves are ``s23dr``'s.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable

START = time.monotonic()  # the time limit counts from here
REPO = Path(__file__).resolve().parent
#: what the PointNet methods import when they run (an image may lack them: s23dr/bootstrap.py)
POINTNET_PACKAGES: tuple[str, ...] = ("torch", "safetensors")
COMPETITION_DATA_ENV = "S23DR_COMPETITION_DATA"  # overrides /tmp/data (tests, s23dr.submit check)
CACHE_ENV = "S23DR_CACHE"  # overrides ~/.cache/s23dr
#: a file that gets one JSON line per sample as it is written (method, reason, seconds):
#: what ``s23dr.submit check`` reports per sample
RUN_REPORT_ENV = "S23DR_RUN_REPORT"

log = logging.getLogger("s23dr.script")


# --------------------------------------------------------------------------- configuration

@dataclass(frozen=True)
class Params:
    """The keys of the competition's ``params.json`` this script uses."""

    competition_id: str | None = None
    dataset: str | None = None
    output_path: str = "/tmp/model"
    time_limit: float = 7200.0
    submission_filenames: tuple[str, ...] = ("submission.parquet",)
    token: str | None = None  # passed to the hub download, never logged

    @classmethod
    def read(cls, path: Path) -> "Params":
        """Read ``params.json``; unknown keys are ignored."""
        raw = json.loads(path.read_text())
        known = {f.name for f in fields(cls)}
        kw: dict[str, Any] = {k: v for k, v in raw.items() if k in known and v is not None}
        if "submission_filenames" in kw:
            names = kw["submission_filenames"]
            kw["submission_filenames"] = (names,) if isinstance(names, str) else tuple(names)
        if "time_limit" in kw:
            kw["time_limit"] = float(kw["time_limit"])
        return cls(**kw)


@dataclass(frozen=True)
class Demo:
    """The embedded local default: a small synthetic set, made once and cached."""

    scenes: int = 8
    seed: int = 0
    variants: tuple[str, ...] = ("2025", "2026")
    image_size: tuple[int, int] = (256, 192)
    version: str = "v1"  # bump to remake cached demo sets

    @property
    def folder(self) -> Path:
        root = Path(os.environ.get(CACHE_ENV, Path.home() / ".cache" / "s23dr"))
        return root / f"demo-{self.version}-{self.scenes}x{self.image_size[0]}x{self.image_size[1]}-s{self.seed}"


@dataclass(frozen=True)
class Plan:
    """What one run does: read ``source``, predict with ``method``, write ``outputs``."""

    mode: str  # "competition", "local" or "demo"
    source: str
    outputs: tuple[Path, ...]
    method: str
    fallback: str | None
    workers: int
    time_limit: float | None
    limit: int | None
    split: str | None = None
    revision: str | None = None
    trust_remote_code: bool = False
    token: str | None = field(default=None, repr=False)  # params.json's; never logged
    net_server: bool | None = None  # the nets in this process for all workers (None: where CUDA is)
    device: str = "auto"  # "auto": CUDA where available, after the first-sample check (s23dr.gpu_check)


def default_method(weights: Path | None = None) -> str:
    """The method named in the entry's ``entry.json`` (the shipped choice, made from the measured
    ablation), else "pointnet" when its weights are there and it is registered, else
    "baseline-tuned" when ``baseline_tuned.json`` exists, else "baseline".
    ``weights``: default the methods' folder (``weights/``, or ``--weights DIR``)."""
    from s23dr.entry import ENTRY_JSON, THRESHOLDS_JSON, missing_files, read_entry, weights_dir

    weights = weights if weights is not None else weights_dir()
    name, entry = read_entry(weights).method, weights / ENTRY_JSON
    if name and name.startswith("pointnet") and not pointnet_ready(weights):
        log.warning("%s names %s, which cannot run here (see above, or its weights are missing)", entry, name)
    elif name and name.startswith("pointnet") and THRESHOLDS_JSON in missing_files(weights, name):
        untuned = name.removesuffix("-tuned")  # pointnet-fused-tuned -> pointnet-fused
        log.warning("%s names %s but %s/%s is missing: running %s", entry, name, weights, THRESHOLDS_JSON, untuned)
        return untuned
    elif name and missing_files(weights, name):
        log.warning("%s names %s but %s lacks %s", entry, name, weights, ", ".join(missing_files(weights, name)))
    elif name:
        return name
    if pointnet_ready(weights):
        return "pointnet"
    if not missing_files(weights, "baseline-tuned"):
        return "baseline-tuned"
    return "baseline"


def pointnet_ready(weights: Path | None = None) -> bool:
    """The "pointnet" method is registered and its nets are in ``weights`` (default: the methods' folder)."""
    from s23dr.entry import missing_files, weights_dir

    weights = weights if weights is not None else weights_dir()
    if missing_files(weights, "pointnet"):
        return False
    from s23dr.bootstrap import importable

    lacking = [m for m in POINTNET_PACKAGES if not importable(m)]
    if lacking:
        log.warning("methods pointnet*: unavailable, package %r is not installed", lacking[0])
        return False
    from s23dr.methods import available

    if "pointnet" not in available():
        log.warning("%s has PointNet weights but no 'pointnet' method is registered", weights)
        return False
    return True


def entry_members(weights: Path) -> None:
    """The member names of the data layout the entry was built for (``s23dr.submit build
    --members``: ``entry.json``'s ``members``), where neither ``--members`` nor ``S23DR_MEMBERS``
    gives them: the competition runs ``python script.py`` with no flags."""
    from s23dr.entry import read_entry

    if os.environ.get("S23DR_MEMBERS"):
        return
    members = read_entry(weights).members
    if members:
        os.environ["S23DR_MEMBERS"] = members
        log.info("member names from %s's entry.json: %s", weights, members)


def weights_folder_arg(text: str) -> Path:
    """``--weights``: an existing folder."""
    path = Path(text)
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is not a folder")
    return path


def cpu_count() -> int:
    """Cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


# --------------------------------------------------------------------------- data

def competition_data_dir() -> Path:
    """Where the competition puts the test repo (``/tmp/data``)."""
    return Path(os.environ.get(COMPETITION_DATA_ENV, "/tmp/data"))


def fetch_test_data(params: Params, folder: Path) -> bool:
    """Snapshot the test dataset into ``folder`` when it is missing; False if that fails."""
    if folder.exists() and any(folder.iterdir()):
        return True
    if not params.dataset:
        log.error("no test data at %s and params.json names no dataset", folder)
        return False
    log.info("no test data at %s: downloading %s from the hub", folder, params.dataset)
    try:
        from huggingface_hub import snapshot_download

        from s23dr.data.hub import hub_errors

        with hub_errors(params.dataset):
            snapshot_download(params.dataset, repo_type="dataset", local_dir=str(folder), token=params.token or None)
        return True
    except Exception as exc:
        log.error("could not download the test dataset %s into %s: %s", params.dataset, folder,
                  exc if type(exc).__name__ == "DataError" else f"{type(exc).__name__}: {exc}")
        return False


def make_demo(demo: Demo) -> Path:
    """Synthesise the demo set as shards (reused when already there)."""
    folder = demo.folder
    marker = folder / "DONE"
    if marker.is_file():
        log.info("demo set: %s (cached)", folder)
        return folder
    from s23dr.data import write_shards

    try:
        from s23dr.synth import make_row
    except ModuleNotFoundError as exc:
        if exc.name is None or not exc.name.startswith("s23dr"):
            raise
        log.error("no data to run on: no params.json here, no --data, and this repo has no synthetic generator "
                  "for the demo (a submission repo made by s23dr.submit build). Run it with --data SOURCE, or "
                  "with a params.json as the competition does")
        raise SystemExit(2) from None

    log.info("making the demo set (%d synthetic scenes) in %s", demo.scenes, folder)
    rows = (make_row(demo.seed + i, variant=demo.variants[i % len(demo.variants)], image_size=demo.image_size)
            for i in range(demo.scenes))
    write_shards(rows, folder, shard_size=max(1, demo.scenes // 2))
    marker.write_text(json.dumps({"scenes": demo.scenes, "seed": demo.seed}))
    return folder


def count_in_background(source: str, split: str | None = None) -> Callable[[], int | None]:
    """Count the samples of a local source in a thread; the callable returns None until done."""
    box: dict[str, int | None] = {"n": None}

    def work() -> None:
        try:
            t0 = time.monotonic()
            box["n"] = count_samples(source, split)
            if box["n"] is not None:
                log.info("%d samples in %s (counted in %.1f s)", box["n"], source, time.monotonic() - t0)
        except Exception as exc:
            log.warning("could not count the samples of %s: %s", source, exc)

    threading.Thread(target=work, name="count-samples", daemon=True).start()
    return lambda: box["n"]


def count_samples(source: str, split: str | None = None) -> int | None:
    """Samples of a local source (``s23dr.data.count``, tar headers only); None for a hub id."""
    from s23dr.data import count, resolve

    if resolve(source, split).kind == "hub":
        return None
    return count(source, split)


# --------------------------------------------------------------------------- planning

def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    from s23dr.data import add_source_args

    add_source_args(p, required=False, help="source: shard folder/glob, competition folder or hub id (default: "
                                            "competition data with params.json, else the synthetic demo)")
    p.add_argument("--method", help="method name (default: pointnet / baseline-tuned / baseline, "
                                    "whichever weights/ supports)")
    p.add_argument("--fallback", default="baseline", help="cheaper method for failures and the time guard "
                                                          "('none' to disable; default: baseline)")
    p.add_argument("--output", type=Path, help="submission file (.parquet or .json)")
    p.add_argument("--limit", type=int, help="predict only the first N samples")
    p.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    p.add_argument("--time-limit", type=float, help="seconds for the whole run (default: params' time_limit)")
    p.add_argument("--params", type=Path, help="params.json (default: ./params.json when present)")
    p.add_argument("--weights", type=weights_folder_arg, help="entry folder to run (vertex_net.*, edge_net.*, "
                                                              "*_tuned.json, entry.json; default: weights/)")
    p.add_argument("--device", choices=("auto", "cuda", "cpu"), default="auto",
                   help="where the nets run; auto (default): CUDA where there is a GPU, after the first sample "
                        "gave the same wireframe on the GPU and on the CPU (else the CPU for the whole run)")
    p.add_argument("--net-server", action=argparse.BooleanOptionalAction, default=None,
                   help="run the nets once in this process, batched across the workers' scenes "
                        "(default: on where CUDA is available and there are several workers)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p.parse_args(argv)


def make_plan(args: argparse.Namespace) -> Plan:
    """Decide mode, source, outputs and time limit from the flags and params.json."""
    params_path = args.params or (Path("params.json") if Path("params.json").is_file() else None)
    method = args.method or default_method()
    fallback = None if (args.fallback or "").lower() in ("", "none") else args.fallback
    workers = args.workers or cpu_count()
    plan = _make_plan(args, params_path, method, fallback, workers)
    return replace(plan, net_server=args.net_server, device=args.device)


def _make_plan(args: argparse.Namespace, params_path: Path | None, method: str, fallback: str | None,
               workers: int) -> Plan:
    if params_path is not None:
        params = Params.read(params_path)
        log.info("competition mode: %s (competition %s, dataset %s, time limit %.0f s)",
                 params_path, params.competition_id, params.dataset, params.time_limit)
        source = args.data
        if source is None:
            folder = competition_data_dir()
            if not fetch_test_data(params, folder):
                raise SystemExit(1)
            source = str(folder)
        outputs = (args.output,) if args.output else tuple(Path(params.output_path) / n for n in params.submission_filenames)
        limit_s = args.time_limit if args.time_limit is not None else params.time_limit
        return Plan("competition", source, outputs, method, fallback, workers, limit_s, args.limit,
                    args.split, args.revision, args.trust_remote_code, params.token)
    if args.data is not None:
        return Plan("local", args.data, (args.output or Path("submission.parquet"),), method, fallback,
                    workers, args.time_limit, args.limit, args.split, args.revision, args.trust_remote_code)
    folder = make_demo(Demo())
    # beside the demo set, not in it: a parquet in the folder would be read as data by the next run
    output = args.output or folder.with_name(f"{folder.name}-submission.parquet")
    return Plan("demo", str(folder), (output,), method, fallback, workers, args.time_limit, args.limit)


# --------------------------------------------------------------------------- running

def run(plan: Plan):
    """Stream the rows through the method into the submission file(s); returns the RunSummary."""
    from itertools import chain, islice

    from s23dr.data import DataError, load
    from s23dr.run.runner import predict_rows
    from s23dr.submission import SubmissionWriter, WriterConfig

    if plan.fallback == plan.method:
        plan = Plan(**{**plan.__dict__, "fallback": None})
    log.info("%s: %s -> %s with %s (fallback %s), %d workers, time limit %s",
             plan.mode, plan.source, ", ".join(map(str, plan.outputs)), plan.method, plan.fallback,
             plan.workers, f"{plan.time_limit:.0f} s" if plan.time_limit else "none")
    if plan.mode == "competition" and Path(plan.source).exists():
        offline()
    if plan.device == "cuda" and plan.method.startswith("pointnet"):
        import torch

        if not torch.cuda.is_available():
            log.error("--device cuda, but torch %s sees no GPU: use --device auto or cpu", torch.__version__)
            raise SystemExit(2)
    # the whole file at once, an empty row per sample, rewritten as predictions fill it: a kill leaves it whole
    primary = sorted(plan.outputs, key=lambda p: p.suffix.lower() == ".json")[0]
    ids = first_pass(plan)
    # without a first pass (a hub id), no file until the data proves readable: a wrong --split writes nothing
    writer = SubmissionWriter(primary, WriterConfig.from_env(), ids, copies=plan.outputs) if ids is not None else None
    try:
        # encoded: the images travel to the workers as their PNG bytes and are decoded there
        rows = iter(load(plan.source, plan.split, revision=plan.revision, token=plan.token,
                         trust_remote_code=plan.trust_remote_code, encoded=True))
        first = next(rows, None)
    except Exception as exc:  # nothing readable there: say what and where, no traceback
        log.error("cannot read the data %s: %s", plan.source, exc if isinstance(exc, DataError)
                  else f"{type(exc).__name__}: {exc}")
        if writer is not None:
            writer.close()
        raise SystemExit(1) from exc
    if writer is None:
        writer = SubmissionWriter(primary, WriterConfig.from_env(), None, copies=plan.outputs)
    if first is not None:
        if check_first_row(first, plan) and plan.device == "auto":
            check_gpu(first, plan)
        rows = chain([first], rows)
    if plan.limit is not None:
        rows = islice(rows, plan.limit)
    counter = (lambda: len(ids)) if ids is not None else count_in_background(plan.source, plan.split)
    watch = ReadWatch(plan)
    total = (lambda: min(plan.limit, counter() or plan.limit)) if plan.limit is not None else counter

    report = RunReport(os.environ.get(RUN_REPORT_ENV))
    with writer, report:
        summary = predict_rows(
            rows, plan.method, workers=plan.workers, time_limit=plan.time_limit, fallback=plan.fallback,
            on_result=lambda r: (writer.write_wireframe(r.order_id, r.wireframe), watch.add(r), report.add(r)),
            total=total, start=START, net_server=plan.net_server,
        )
    watch.finish()
    log.info("wrote %d rows (%d predicted) to %s", writer.n_file_rows, writer.n_rows, ", ".join(map(str, plan.outputs)))
    if summary.data_error:
        log.error("the data stopped early (%s): the samples after row %d %s", summary.data_error, summary.n,
                  "keep the empty solution" if ids is not None else "are missing from the submission")
    if watch.mostly_unreadable:
        log.error("%d of %d samples could not be read (empty rows written); run `%s`", watch.unreadable, watch.n,
                  inspect_command(plan))
        if plan.mode != "competition":  # locally, a failing exit status; the competition keeps its file
            raise SystemExit(1)
    return summary


def first_pass(plan: Plan) -> list[str] | None:
    """The order_ids the submission starts with (``s23dr.data.order_ids``: tar headers and small
    members, parquet order_id columns), cut to ``--limit``; None for a hub id or a failed pass
    (the file then grows as rows are predicted)."""
    from s23dr.data import order_ids

    t0 = time.monotonic()
    try:
        ids = order_ids(plan.source, plan.split)
    except Exception as exc:
        log.warning("no first pass over %s (%s): the submission grows as rows are predicted", plan.source, exc)
        return None
    if ids is None:
        log.info("%s is a hub id: the submission grows as rows are predicted", plan.source)
        return None
    ids = ids[:plan.limit] if plan.limit is not None else ids
    log.info("%d samples in %s (first pass in %.2f s): the submission starts as their empty rows", len(ids),
             plan.source, time.monotonic() - t0)
    return ids


def offline() -> None:
    """The competition's data is here: no client may try the network (every ``connect()`` is
    refused there), so the hub clients are told they are offline before they are imported."""
    for name in ("HF_HUB_OFFLINE", "HF_DATASETS_OFFLINE"):
        os.environ.setdefault(name, "1")


def check_gpu(first: dict, plan: Plan) -> None:
    """``--device auto`` where CUDA is available: the first sample on the GPU and on the CPU; the
    run goes CPU-only (``S23DR_DEVICE=cpu``, inherited by the workers) when they disagree."""
    if not plan.method.startswith("pointnet"):
        return
    from s23dr.device import DEVICE_ENV, cuda_in_use

    if not cuda_in_use():
        return
    from s23dr.gpu_check import check_first_sample

    result = check_first_sample(first, plan.method)
    if result.ok:
        log.info("GPU check: %s (GPU %.2f s, CPU %.2f s); the nets run on CUDA", result.reason,
                 result.gpu_seconds, result.cpu_seconds)
        return
    os.environ[DEVICE_ENV] = "cpu"
    log.warning("GPU check: %s; the rest of the run is CPU-only", result.reason)


def inspect_command(plan: Plan) -> str:
    """The ``inspect`` command line for the plan's source."""
    extra = "".join(f" --{k} {v}" for k, v in (("split", plan.split), ("revision", plan.revision)) if v)
    members = os.environ.get("S23DR_MEMBERS")
    extra += f" --members '{members}'" if members else ""
    return f"python -m s23dr.data inspect {plan.source}{extra} --n 3"


def check_first_row(row: dict, plan: Plan) -> bool:
    """Log loudly whether the first sample became a ``Scene`` (and what it holds)."""
    from s23dr.data.inspect import check_row

    ok, line = check_row(row)
    if ok:
        log.info("first %s", line)
    else:
        log.error("FIRST SAMPLE UNREADABLE: %s. If the next ones fail too the submission will be empty rows: "
                  "run `%s` to see how each member was mapped", line, inspect_command(plan))
    return ok


class RunReport:
    """One JSON line per sample in the file ``S23DR_RUN_REPORT`` names (nothing when unset),
    flushed as it goes, so a run killed at the time limit still says what it did."""

    def __init__(self, path: str | None):
        self.file = open(path, "a", encoding="utf-8") if path else None

    def add(self, result: Any) -> None:
        if self.file is not None:
            self.file.write(json.dumps({"order_id": result.order_id, "method": result.method,
                                        "failed": bool(result.failed), "reason": result.reason,
                                        "seconds": round(float(result.seconds), 4)}) + "\n")
            self.file.flush()

    def __enter__(self) -> "RunReport":
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.file is not None:
            self.file.close()


class ReadWatch:
    """Counts the samples that could not be read (Scene errors), and says so early and loudly."""

    WINDOW = 10  # results looked at before judging

    def __init__(self, plan: Plan):
        self.plan, self.n, self.unreadable, self.warned = plan, 0, 0, False

    def add(self, result: Any) -> None:
        self.n += 1
        self.unreadable += bool(result.failed and (result.reason or "").startswith("SceneError"))
        if self.n == self.WINDOW:
            self._judge()

    def _judge(self) -> None:
        if not self.warned and self.unreadable * 2 > self.n:
            self.warned = True
            log.error("%d of the first %d samples could not be read and get empty rows: the data layout is "
                      "probably not understood; run `%s`", self.unreadable, self.n, inspect_command(self.plan))

    @property
    def mostly_unreadable(self) -> bool:
        return self.n > 0 and self.unreadable * 2 > self.n

    def finish(self) -> None:
        if self.n < self.WINDOW:
            self._judge()


def check_methods(plan: Plan) -> Plan:
    """Unknown method names: stop with the list locally; in the competition, carry on without them."""
    from s23dr.methods import available

    names = available()
    unknown = [m for m in (plan.method, plan.fallback) if m is not None and m not in names]
    if not unknown:
        return plan
    log.error("unknown method %s; available: %s", ", ".join(unknown), ", ".join(names) or "none")
    if plan.mode != "competition":
        raise SystemExit(2)
    fallback = plan.fallback if plan.fallback in names else None
    method = plan.method if plan.method in names else fallback or (names[0] if names else plan.method)
    log.warning("carrying on with %s (fallback %s)", method, fallback)
    return Plan(**{**plan.__dict__, "method": method, "fallback": fallback if fallback != method else None})


def print_table(summary, method: str) -> None:
    """The local score table (mean per-scene HSS, F1, IoU) when the data had GT."""
    if not summary.n_scored:
        return
    used = ", ".join(f"{k} {v}" for k, v in sorted(summary.by_method.items()))
    print(f"{'method':<16} {'n':>5} {'HSS':>7} {'F1':>7} {'IoU':>7}  rows by method")
    print(f"{method:<16} {summary.n_scored:>5} {summary.mean_hss:>7.4f} {summary.mean_f1:>7.4f} "
          f"{summary.mean_iou:>7.4f}  {used}")


def _terminate(signum: int, _frame: Any) -> None:
    raise SystemExit(128 + signum)  # unwinds through the writer, which writes the file a last time


def main(argv: list[str] | None = None) -> int:
    verbose = any(a in ("-v", "--verbose") for a in (sys.argv[1:] if argv is None else argv))
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname).1s %(name)s: %(message)s", datefmt="%H:%M:%S")
    from s23dr.bootstrap import ensure

    ensure()  # before anything outside the standard library is imported: installs from packages/
    args = parse_args(argv)
    from s23dr.entry import weights_dir, weights_folder

    entry_members(args.weights or weights_dir())
    if args.device != "auto":
        os.environ["S23DR_DEVICE"] = args.device  # s23dr.device: here and in the workers
    previous = signal.signal(signal.SIGTERM, _terminate)
    from contextlib import nullcontext

    try:
        with weights_folder(args.weights) if args.weights else nullcontext():
            plan = check_methods(make_plan(args))
            summary = run(plan)
    finally:
        signal.signal(signal.SIGTERM, previous)
    print_table(summary, plan.method)
    return 0


if __name__ == "__main__":
    sys.exit(main())
