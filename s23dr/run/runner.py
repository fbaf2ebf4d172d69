"""The streaming prediction loop shared by ``script.py`` and ``s23dr.evaluate``.

``predict_rows(rows, method, workers, time_limit, fallback, on_result)`` turns every input
row into exactly one ``Result``, in input order, and never raises for a bad sample:

- each row is decoded (``Scene.from_row``) and predicted in a worker process; a row that
  cannot be decoded, a method that raises, a worker that crashes or hangs past
  ``task_timeout`` all give the empty solution and a logged reason (a method that raises
  is first retried with the fallback method);
- at most ``max_inflight`` rows are in flight (default ``2 * workers``), so memory stays flat
  however long the stream; ``workers=1`` runs inline, in this process;
- a time guard: with a ``time_limit``, the work must end ``margin`` seconds before it
  (``TimeGuard``). When the budget per remaining sample, ``time_left * workers / remaining``,
  drops below ``factor`` times the running mean seconds per sample of the main method,
  samples go to the fallback method; below ``factor`` times the fallback's mean, to the empty
  solution. Past the deadline every remaining sample is the empty solution;
- when a row holds a GT wireframe, the worker scores the prediction with ``s23dr.metric.hss``
  (in parallel); a tqdm bar shows the running mean HSS.

- on a CUDA machine with several workers (``RunConfig.net_server``), the nets live once in this
  process (``pointnet.net_server.NetServer``) and batch the patches of the workers' scenes into
  one forward; the workers, spawned, do the decoding and every CPU stage. Without CUDA each
  worker runs its own nets on the CPU, as with one worker.

A method may expose extra per-scene numbers as a dict attribute ``last_metrics`` set by
``predict``; they are copied into ``Result.extras``.

Why one module of about 630 lines: the loop's guarantees (one result per row, in order,
whatever a worker does; the time guard; bounded memory) live in the interplay of its worker
side (``_run_task``) and its parent side (``_Loop``: the pool, the slots, timeouts, a dead
worker's rerun, the net server), which are kept in one place to be read together. Passes of a
method over many scenes for the evaluator and the sweep are in ``passes.py``.
"""
from __future__ import annotations

import logging
import sys
import time
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable, Iterator, Mapping

import numpy as np

from .. import entry, workers
from ..sample import Scene, Wireframe

log = logging.getLogger(__name__)

EMPTY = "empty"  #: ``Result.method`` of an empty-solution row


# --------------------------------------------------------------------------- configs and results

@dataclass(frozen=True)
class TimeGuard:
    """How a time limit is spent: stop ``margin`` before it; switch methods at ``factor`` x mean."""

    time_limit: float | None = None  # seconds, counted from RunConfig.start
    safety_fraction: float = 0.08  # margin = max(fraction * limit, min(seconds, limit / 4))
    safety_seconds: float = 60.0
    factor: float = 1.5

    @property
    def margin(self) -> float:
        """Seconds kept free at the end (writing the file, reading the rows left)."""
        if self.time_limit is None:
            return 0.0
        limit = self.time_limit
        return max(self.safety_fraction * limit, min(self.safety_seconds, limit / 4))

    def deadline(self, start: float) -> float | None:
        """``time.monotonic()`` value after which no prediction starts or is waited for."""
        return None if self.time_limit is None else start + self.time_limit - self.margin


@dataclass(frozen=True)
class RunConfig:
    """Everything ``run`` needs besides the rows."""

    method: str
    fallback: str | None = "baseline"
    workers: int = 1
    guard: TimeGuard = TimeGuard()
    start: float | None = None  # time.monotonic() the time limit counts from; None: now
    total: int | Callable[[], int | None] | None = None  # number of rows, or a callable that may know it later
    score: bool = True  # score against the row's GT when present
    progress: bool = True
    max_inflight: int | None = None  # None: 2 * workers
    task_timeout: float | None = 900.0  # seconds one sample may take in a worker process
    retry_with_fallback: bool = True  # a sample whose main method raises is retried with the fallback
    start_method: str | None = None  # "fork" | "spawn"; None: the worker-pool policy's (``workers.start_method``)
    #: the nets in this process for all workers, forwards batched across scenes
    #: (``pointnet.net_server``); None: where CUDA is available and there are several workers
    net_server: bool | None = None


@dataclass(frozen=True)
class Score:
    """HSS, vertex F1 and edge IoU of one scene."""

    hss: float
    f1: float
    iou: float


@dataclass(frozen=True)
class Result:
    """The outcome of one input row.

    ``method`` made ``wireframe`` (the main method, the fallback, or ``EMPTY``); ``reason``
    says why it is not the main method's prediction; ``failed`` is True when an error
    (not the time guard) caused that; ``seconds`` is decode + predict time in the worker.
    """

    index: int
    order_id: str
    wireframe: Wireframe
    method: str
    seconds: float = 0.0
    reason: str | None = None
    failed: bool = False
    score: Score | None = None
    extras: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RunSummary:
    """Counts and means of a finished run."""

    n: int
    by_method: dict[str, int]
    n_failed: int
    n_scored: int
    mean_hss: float | None
    mean_f1: float | None
    mean_iou: float | None
    wall_seconds: float  # of this loop (not counting time before it, e.g. making data)
    data_error: str | None = None  # why reading the rows stopped early, if it did
    net_server: dict[str, float] | None = None  # the net server's counts (``ServerStats``), if one ran


# --------------------------------------------------------------------------- worker side

@dataclass(frozen=True)
class _Task:
    index: int
    order_id: str
    row: Any
    methods: tuple[str, ...]  # tried in order until one succeeds
    score: bool


_METHODS: dict[str, Any] = {}  # per process: name -> method instance, or the exception making it
entry.ON_CHANGE.append(lambda _folder: _METHODS.clear())  # instances built with another folder's weights


def _method(name: str):
    if name not in _METHODS:
        from ..methods import get_method

        try:
            _METHODS[name] = get_method(name)
        except Exception as exc:  # remembered so a broken method is not rebuilt per sample
            _METHODS[name] = exc
    got = _METHODS[name]
    if isinstance(got, Exception):
        raise RuntimeError(f"cannot create method {name!r}: {type(got).__name__}: {got}")
    return got


def _cuda_available() -> bool:
    """Whether the nets will run on a GPU (``device.cuda_in_use``; may import torch)."""
    from ..device import cuda_in_use

    return cuda_in_use()


def _checked(pred: Any) -> Wireframe:
    """A method's output as a submittable Wireframe; raises ValueError when it is not one."""
    if not isinstance(pred, Wireframe):
        raise TypeError(f"predict returned {type(pred).__name__}, not Wireframe")
    if not np.isfinite(pred.vertices).all():
        raise ValueError("non-finite vertices")
    e = pred.edges
    if len(e) and (e.min() < 0 or e.max() >= len(pred.vertices)):
        raise ValueError("edge index out of range")
    if pred.classes is not None and len(pred.classes) != len(e):
        pred = Wireframe(pred.vertices, pred.edges, None)
    if len(e) == 0:  # scores 0 anyway; the empty solution is a row every scorer accepts
        return Wireframe.empty()
    return pred


def _row_gt(row: Any) -> Wireframe | None:
    """GT of a row that could not be decoded into a Scene (so its 0 still counts)."""
    try:
        if isinstance(row, Mapping) and row.get("wf_vertices") is not None and row.get("wf_edges") is not None:
            return Wireframe(row["wf_vertices"], row["wf_edges"])
    except Exception:
        pass
    return None


def _score(pred: Wireframe, gt: Wireframe | None) -> tuple[Score | None, str | None]:
    if gt is None:
        return None, None
    try:
        from ..metric import hss

        r = hss(pred.vertices, pred.edges, gt.vertices, gt.edges)
        return Score(float(r.hss), float(r.f1), float(r.iou)), None
    except Exception as exc:
        return None, f"scoring failed: {type(exc).__name__}: {exc}"


def _run_task(task: _Task) -> Result:
    """Decode, predict (main, then fallback on error), check and score one row; never raises.

    ``Result.seconds`` counts decoding and predicting, not building the method (weights).
    """
    reasons: list[str] = []
    pred, used, extras, gt = None, EMPTY, {}, None
    t0 = time.perf_counter()
    try:
        scene = Scene.from_row(task.row)
        gt = scene.gt
    except Exception as exc:
        scene = None
        gt = _row_gt(task.row)
        reasons.append(f"{type(exc).__name__}: {exc}")
    seconds = time.perf_counter() - t0
    if scene is not None:
        for name in task.methods:
            try:
                method = _method(name)
                t1 = time.perf_counter()
                try:
                    pred = _checked(method.predict(scene))
                finally:
                    seconds += time.perf_counter() - t1
                extras = dict(getattr(method, "last_metrics", None) or {})
                used = name
                break
            except Exception as exc:
                reasons.append(f"{name}: {type(exc).__name__}: {exc}")
    if pred is None:
        pred = Wireframe.empty()
    score, score_error = _score(pred, gt) if task.score else (None, None)
    if score_error:
        extras["score_error"] = score_error
    reason = "; ".join(reasons) or None
    return Result(task.index, task.order_id, pred, used, seconds, reason, used == EMPTY, score, extras)


def _empty_result(task: _Task, reason: str, failed: bool) -> Result:
    """The empty solution for a task that did not run (or whose worker died)."""
    pred = Wireframe.empty()
    score = _score(pred, _row_gt(task.row))[0] if task.score else None
    return Result(task.index, task.order_id, pred, EMPTY, 0.0, reason, failed, score)


# --------------------------------------------------------------------------- parent side

@dataclass
class _Slot:
    task: _Task
    why: str | None = None  # why the plan is not the main method
    future: Future | None = None
    submitted: float = 0.0
    result: Result | None = None


class _Stats:
    """Running counts and means, for the time guard, the progress bar and the summary."""

    def __init__(self) -> None:
        self.n = 0
        self.by_method: dict[str, int] = {}
        self.seconds: dict[str, float] = {}
        self.n_failed = 0
        self.scores: list[Score] = []

    def add(self, r: Result) -> None:
        self.n += 1
        self.by_method[r.method] = self.by_method.get(r.method, 0) + 1
        self.seconds[r.method] = self.seconds.get(r.method, 0.0) + r.seconds
        self.n_failed += r.failed
        if r.score is not None:
            self.scores.append(r.score)

    def mean_seconds(self, method: str | None) -> float | None:
        k = self.by_method.get(method or "", 0)
        return self.seconds[method] / k if k else None

    def mean(self, attr: str) -> float | None:
        return float(np.mean([getattr(s, attr) for s in self.scores])) if self.scores else None


class _Loop:
    """One run of the streaming loop; see the module docstring."""

    def __init__(self, config: RunConfig):
        self.cfg = config
        self.workers = max(1, int(config.workers))
        self.max_inflight = config.max_inflight or 2 * self.workers
        self.began = time.monotonic()
        self.start = config.start if config.start is not None else self.began
        self.deadline = config.guard.deadline(self.start)
        self.stats = _Stats()
        self.inflight: deque[_Slot] = deque()
        self.executor: ProcessPoolExecutor | None = None
        self.server = None  # pointnet.net_server.NetServer, started with the first pool that uses it
        self.threads = workers.ThreadLimit()
        self.expired = False
        self.data_error: str | None = None
        self.n_read = 0
        self._warned = set()

    # ---- planning

    def total(self) -> int | None:
        """The number of rows, if known (yet)."""
        t = self.cfg.total
        return t() if callable(t) else t

    def _plan(self) -> tuple[tuple[str, ...] | None, str | None]:
        """Methods for the next sample (None: empty solution) and why not the main one."""
        main, fb = self.cfg.method, self.cfg.fallback
        chain = (main, fb) if fb and fb != main and self.cfg.retry_with_fallback else (main,)
        if self.deadline is None:
            return chain, None
        left = self.deadline - time.monotonic()
        if left <= 0 or self.expired:
            return None, "time limit reached"
        total = self.total()
        if total is None:
            return chain, None
        remaining = max(total - self.stats.n, 1)
        budget = left * self.workers / remaining
        factor = self.cfg.guard.factor
        mean_main = self.stats.mean_seconds(main)
        if mean_main is None or budget >= factor * mean_main:
            return chain, None
        mean_fb = self.stats.mean_seconds(fb) if fb else None
        if fb and fb != main and (mean_fb is None or budget >= factor * mean_fb):
            self._warn_once("fallback", "time guard: %.1f s per sample left, %s needs %.1f s: using %s",
                            budget, main, mean_main, fb)
            return (fb,), f"time guard: {budget:.2f} s/sample left < {factor} x {mean_main:.2f} s of {main}"
        self._warn_once("empty", "time guard: %.2f s per sample left: writing empty solutions", budget)
        return None, f"time guard: {budget:.2f} s/sample left, no method fits"

    def _warn_once(self, key: str, msg: str, *args: Any) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning(msg, *args)

    # ---- executor

    def _use_server(self) -> bool:
        wanted = self.cfg.net_server
        return self.workers > 1 and (wanted if wanted is not None else _cuda_available())

    def _executor(self) -> ProcessPoolExecutor:
        if self.executor is None:
            from ..methods import available

            available()  # import the method modules once here, so forked workers inherit them
            server = self._use_server()
            # the server's thread (and CUDA) live in this process: its workers are spawned
            cuda = True if server else (None if self.cfg.start_method is None else self.cfg.start_method == "spawn")
            self.threads.apply()
            if server and self.server is None:
                from ..pointnet.net_server import NetServer

                self.server = NetServer(self.workers, ctx=workers.context(cuda)).start()
                log.info("net server: the nets run in this process on %s for %d workers",
                         self.server.device, self.workers)
            if self.server is not None:
                from ..pointnet.net_server import connect

                init, args = connect, self.server.worker_args()
            else:
                init, args = None, ()
            self.executor = workers.executor(self.workers, cuda=cuda, initializer=init, initargs=args)
        return self.executor

    def _kill_executor(self) -> None:
        """Stop the pool now, killing running tasks (used after a crash, a hang or the deadline)."""
        ex, self.executor = self.executor, None
        if ex is None:
            return
        procs = list((getattr(ex, "_processes", None) or {}).values())
        for p in procs:
            if p.is_alive():
                p.kill()
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.join(timeout=5)

    def _submit(self, slot: _Slot) -> None:
        slot.future = self._executor().submit(_run_task, slot.task)
        slot.submitted = time.monotonic()

    # ---- waiting

    def _timeout_for(self, slot: _Slot) -> tuple[float | None, str]:
        """Seconds to wait for ``slot`` and what ends the wait ("deadline" or "task")."""
        now = time.monotonic()
        waits: list[tuple[float, str]] = []
        if self.deadline is not None:
            waits.append((self.deadline - now, "deadline"))
        if self.cfg.task_timeout is not None:
            waits.append((slot.submitted + self.cfg.task_timeout - now, "task"))
        if not waits:
            return None, ""
        t, why = min(waits)
        return max(t, 0.0), why

    def _harvest(self, slot: _Slot) -> bool:
        """Take a finished future's result into the slot; False when there is none."""
        f = slot.future
        if slot.result is None and f is not None and f.done() and not f.cancelled() and f.exception() is None:
            slot.result = f.result()
        return slot.result is not None

    def _expire(self) -> None:
        """The deadline has passed: every unfinished sample becomes the empty solution."""
        if not self.expired:
            log.warning("time limit reached: the remaining samples get the empty solution")
        self.expired = True
        for s in self.inflight:
            self._harvest(s)
        self._kill_executor()
        for s in self.inflight:
            if s.result is None:
                s.result = _empty_result(s.task, "time limit reached", failed=False)

    def _wait(self, slot: _Slot, isolated: bool = False) -> None:
        """Fill ``slot.result``, recovering from a crashed or hung worker."""
        if slot.result is not None:
            return
        timeout, why = self._timeout_for(slot)
        try:
            slot.result = slot.future.result(timeout=timeout)
            return
        except FutureTimeout:
            if why == "deadline":
                self._expire()
                return
            problem = f"timed out after {self.cfg.task_timeout:.0f} s (worker killed)"
        except Exception as exc:  # BrokenProcessPool: a worker died
            problem = f"worker crashed ({type(exc).__name__}: {exc})"
        if isolated:  # slot alone in the pool: it is the culprit
            self._kill_executor()
            slot.result = _empty_result(slot.task, problem, failed=True)
            return
        if why == "task" and problem.startswith("timed out"):
            slot.result = _empty_result(slot.task, problem, failed=True)
        self._recover()

    def _recover(self) -> None:
        """After a crash or a kill: keep finished results, rerun the others one at a time."""
        for s in self.inflight:
            self._harvest(s)
        self._kill_executor()
        suspects = [s for s in self.inflight if s.result is None]
        if suspects:
            log.warning("a worker died; rerunning %d in-flight samples one at a time", len(suspects))
        for s in suspects:
            if self.expired:
                break
            self._submit(s)
            self._wait(s, isolated=True)

    # ---- the loop

    def _read(self, rows: Iterable[Any]) -> Iterator[tuple[int, Any]]:
        """Enumerate the rows; a failing row iterator ends the stream with a logged error."""
        it = iter(rows)
        while True:
            try:
                row = next(it)
            except StopIteration:
                return
            except Exception as exc:
                self.data_error = f"{type(exc).__name__}: {exc}"
                log.error("reading the rows failed after %d rows (%s); stopping there", self.n_read, self.data_error)
                return
            yield self.n_read, row
            self.n_read += 1

    def _slot(self, index: int, row: Any) -> _Slot:
        """Plan one row: run it inline, submit it, or give it the empty solution."""
        methods, why = self._plan()
        oid = row.get("order_id") if isinstance(row, Mapping) else None
        oid = str(oid) if oid is not None else f"<row {index}>"
        slot = _Slot(_Task(index, oid, row, methods or (), self.cfg.score), why)
        if methods is None:
            slot.result = _empty_result(slot.task, why or "", failed=False)
        elif self.workers == 1:
            slot.result = _run_task(slot.task)
        else:
            self._submit(slot)
        return slot

    def run(self, rows: Iterable[Any]) -> Iterator[Result]:
        """Yield one Result per row, in order."""
        try:
            for index, row in self._read(rows):
                self.inflight.append(self._slot(index, row))
                while self.inflight and (self.workers == 1 or len(self.inflight) >= self.max_inflight):
                    yield self._pop()
            while self.inflight:
                yield self._pop()
        finally:
            if self.inflight:
                self._kill_executor()
            else:
                self._shutdown()
            self.threads.restore()
            if self.server is not None:
                self.server.stop()
                st = self.server.stats
                log.info("net server: %d forwards for %d requests (%.1f per forward, at most %d), "
                         "%d patches, %.1f s busy", st.forwards, st.requests,
                         st.as_dict()["requests_per_forward"], st.max_requests_per_forward, st.patches, st.busy_s)

    def _pop(self) -> Result:
        slot = self.inflight[0]
        self._wait(slot)
        self.inflight.popleft()
        return self._emit(slot)

    def _shutdown(self) -> None:
        if self.executor is not None:
            self.executor.shutdown(wait=True)
            self.executor = None

    def _emit(self, slot: _Slot) -> Result:
        result = slot.result
        if slot.why and result.reason is None and result.method != self.cfg.method:
            result = replace(result, reason=slot.why)
        broken = result.reason and "cannot create method" in result.reason
        if broken:  # the same reason for every scene: say it once
            self._warn_once("create", "%s (every scene is affected; now scene %s)", result.reason, result.order_id)
        if result.failed and not broken:
            log.warning("scene %s: %s -> empty solution", result.order_id, result.reason)
        elif result.method != self.cfg.method and result.reason and result.method != EMPTY:
            log.log(logging.DEBUG if broken else logging.INFO, "scene %s: %s used (%s)",
                    result.order_id, result.method, result.reason)
        if "score_error" in result.extras:
            self._warn_once("score", "scene %s: %s", result.order_id, result.extras["score_error"])
        self.stats.add(result)
        return result

    def summary(self) -> RunSummary:
        s = self.stats
        return RunSummary(
            n=s.n, by_method=dict(s.by_method), n_failed=s.n_failed, n_scored=len(s.scores),
            mean_hss=s.mean("hss"), mean_f1=s.mean("f1"), mean_iou=s.mean("iou"),
            wall_seconds=time.monotonic() - self.began, data_error=self.data_error,
            net_server=self.server.stats.as_dict() if self.server is not None else None,
        )


# --------------------------------------------------------------------------- public API

def _progress(config: RunConfig):
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    total = config.total() if callable(config.total) else config.total
    return tqdm(total=total, disable=not config.progress, file=sys.stderr, unit="scene",
                mininterval=0.5 if tty else 30.0, dynamic_ncols=True, desc=config.method)


def predict_rows(
    rows: Iterable[Any],
    method: str,
    workers: int = 1,
    time_limit: float | None = None,
    fallback: str | None = "baseline",
    on_result: Callable[[Result], None] | None = None,
    **options: Any,
) -> RunSummary:
    """Predict every row with ``method``; call ``on_result`` per row in input order.

    ``options`` are the other ``RunConfig`` fields (``total``, ``start``, ``score``,
    ``progress``, ``max_inflight``, ``task_timeout``, ...) and ``guard`` fields
    (``safety_fraction``, ``safety_seconds``, ``factor``).
    """
    guard_keys = {"safety_fraction", "safety_seconds", "factor"}
    guard = TimeGuard(time_limit=time_limit, **{k: options.pop(k) for k in list(options) if k in guard_keys})
    config = RunConfig(method=method, fallback=fallback, workers=workers, guard=guard, **options)
    return run(rows, config, on_result)


def run(rows: Iterable[Any], config: RunConfig, on_result: Callable[[Result], None] | None = None) -> RunSummary:
    """``predict_rows`` with a ready ``RunConfig``."""
    loop = _Loop(config)
    bar = _progress(config)
    try:
        for result in loop.run(rows):
            _update_bar(bar, loop)
            if on_result is not None:
                on_result(result)
    finally:
        bar.close()
    summary = loop.summary()
    log.info("%d scenes in %.1f s: %s%s", summary.n, summary.wall_seconds,
             ", ".join(f"{k} {v}" for k, v in sorted(summary.by_method.items())),
             f"; mean HSS {summary.mean_hss:.4f}" if summary.mean_hss is not None else "")
    return summary


def _update_bar(bar, loop: _Loop) -> None:
    if bar.total is None and loop.total() is not None:
        bar.total = loop.total()
    bar.update(1)
    stats = loop.stats
    post = {"hss": f"{stats.mean('hss'):.3f}"} if stats.scores else {}
    post.update({k: v for k, v in stats.by_method.items() if k != loop.cfg.method})
    if post:
        bar.set_postfix(post, refresh=False)
