"""The one worker-pool policy: how every process pool of the project starts its workers.

Used by the streaming runner, the passes of the evaluator and the threshold sweep, patch
generation, training's DataLoader, the generator and the baseline's tuner:

- ``start_method(cuda)``: ``spawn`` where the workers may use CUDA (a forked child cannot use its
  parent's CUDA context), else ``fork`` on Linux (workers inherit the imported modules and
  methods), the platform default elsewhere. Never ``forkserver`` (Python 3.14's default on Linux):
  it talks to its server over a socket, and the leaderboard's seccomp filter refuses socket
  traffic. Torch is never imported just to ask;
- ``ThreadLimit``: the parent's cv2 and torch at one thread while it forks workers, so that the
  children inherit one-thread pools (calling ``cv2.setNumThreads`` in a forked child can deadlock
  on the parent's pool);
- ``init_worker()``: a worker's start: one OpenMP thread for libraries imported from then on, the
  default SIGTERM action (not the parent's handler), and, in a spawned worker (a fresh interpreter
  that has not imported cv2), cv2 at one thread;
- ``executor(workers)`` / ``parallel_map(fn, items, workers)``: a ``ProcessPoolExecutor`` started
  that way, and ``map`` in input order over one, a bounded chunk of items at a time.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor
from itertools import islice
from typing import Any, Callable, Iterable, Iterator

from .device import cuda_initialised, wanted


def start_method(cuda: bool | None = None) -> str | None:
    """The start method of a pool whose workers use CUDA (``cuda=True``), do not (``False``), or
    may (``None``: a GPU is visible and not turned off by ``S23DR_DEVICE=cpu``); ``spawn`` whenever
    this process has initialised CUDA."""
    torch = sys.modules.get("torch")
    if cuda is None:
        cuda = torch is not None and wanted() != "cpu" and bool(torch.cuda.is_available())
    if cuda or cuda_initialised():
        return "spawn"
    return "fork" if sys.platform.startswith("linux") else None


def context(cuda: bool | None = None):
    """The multiprocessing context of ``start_method(cuda)``."""
    method = start_method(cuda)
    return mp.get_context(method) if method else mp.get_context()


class ThreadLimit:
    """One thread for cv2 and torch in this process while worker processes are forked from it."""

    def __init__(self) -> None:
        self.saved: dict[str, int] | None = None

    def apply(self) -> None:
        if self.saved is not None:
            return
        self.saved = {}
        cv2, torch = sys.modules.get("cv2"), sys.modules.get("torch")
        if cv2 is not None:
            self.saved["cv2"] = cv2.getNumThreads()
            cv2.setNumThreads(1)
        if torch is not None and hasattr(torch, "get_num_threads"):
            self.saved["torch"] = torch.get_num_threads()
            torch.set_num_threads(1)

    def restore(self) -> None:
        if self.saved is None:
            return
        if "cv2" in self.saved:
            sys.modules["cv2"].setNumThreads(self.saved["cv2"])
        if "torch" in self.saved:
            sys.modules["torch"].set_num_threads(self.saved["torch"])
        self.saved = None

    def __enter__(self) -> "ThreadLimit":
        self.apply()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.restore()


def init_worker() -> None:
    """A worker process's start (see the module docstring)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if "cv2" not in sys.modules:  # spawned: no parent pool inherited, so setting it here is safe
        import cv2

        cv2.setNumThreads(1)


def executor(workers: int, cuda: bool | None = None, initializer: Callable[..., None] | None = None,
             initargs: tuple = ()) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes started by this policy; ``initializer`` runs after ``init_worker``.
    Start it inside ``ThreadLimit`` where it forks."""
    return ProcessPoolExecutor(workers, mp_context=context(cuda), initializer=_start,
                               initargs=(initializer, initargs))


def _start(initializer: Callable[..., None] | None, initargs: tuple) -> None:
    init_worker()
    if initializer is not None:
        initializer(*initargs)


def parallel_map(fn: Callable[[Any], Any], items: Iterable[Any], workers: int, chunk: int = 64,
                 initializer: Callable[..., None] | None = None, initargs: tuple = ()) -> Iterator[Any]:
    """``map(fn, items)`` in input order over ``workers`` processes (inline for one), a bounded chunk
    of ``chunk * workers`` items at a time, so memory stays flat however long ``items`` is."""
    if workers <= 1:
        yield from map(fn, items)
        return
    it = iter(items)
    with ThreadLimit(), executor(workers, initializer=initializer, initargs=initargs) as ex:
        while batch := list(islice(it, chunk * workers)):
            yield from ex.map(fn, batch, chunksize=max(1, len(batch) // (4 * workers)))
