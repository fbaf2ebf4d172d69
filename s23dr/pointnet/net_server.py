"""The nets in one process per GPU, their forwards batched across scenes.

On a CUDA machine the runner's worker processes do the CPU work of every scene (decoding,
Stage 1, patch extraction, triangulation, pair proposal) and never load a net. The parent
process holds each net once on its GPU in a ``NetServer``; in a worker, ``PointNetPipeline``
gets a ``RemoteNet`` per net (its config only, for the patch sizes and features), and each of
its forwards becomes a request to the server::

    worker 1 ─┐ (net, patches)                         ┌─> reply queue 1 (outputs)
    worker 2 ─┼─> request queue ─> server thread ──────┼─> reply queue 2
    worker k ─┘   (the requests that arrive within     └─> ...
                   ``wait_s`` of the first, grouped by net: one forward per net)

Each patch's outputs depend on that patch alone (eval mode, no batch statistics), so a scene
gets what its own forward gives, up to float rounding (``tests/test_net_server.py``).

The runner starts a server where CUDA is available and it has several workers
(``RunConfig.net_server``), with ``spawn``ed workers: the parent initialises CUDA.
"""
from __future__ import annotations

import itertools
import logging
import multiprocessing as mp
import os
import queue
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServerConfig:
    """How the server batches and runs the forwards."""

    device: str | None = None  # None: S23DR_DEVICE, else cuda when available (device.torch_device)
    batch_size: int = 4096  # patches per forward (a larger batch is split)
    max_patches: int = 32768  # a batch closes once it holds this many patches ...
    wait_s: float = 0.005  # ... or this long after its first request
    fast_forward: bool = True  # the channels-last forward with folded BatchNorms (forward.ChannelsLast)
    threads: int | None = None  # torch threads of a CPU server; None: torch's setting
    reply_timeout_s: float = 600.0  # a worker waiting longer for its reply raises


@dataclass
class ServerStats:
    """What the server did: forwards run, requests (one per scene and net) and patches served."""

    forwards: int = 0
    requests: int = 0
    patches: int = 0
    max_requests_per_forward: int = 0
    busy_s: float = 0.0
    errors: int = 0

    def as_dict(self) -> dict[str, float]:
        d = asdict(self)
        d["requests_per_forward"] = self.requests / self.forwards if self.forwards else 0.0
        return d


class NetServer:
    """The nets on one device, serving the forwards of ``n_workers`` worker processes.

    ``worker_args()`` is what each worker passes to ``connect`` when it starts (the queues are
    made in the multiprocessing context ``ctx`` of the workers). Nets are loaded by their
    weights path on first request. Use as a context manager, or ``start()`` / ``stop()``.
    """

    def __init__(self, n_workers: int, cfg: ServerConfig = ServerConfig(), ctx: Any = None):
        ctx = ctx or mp.get_context()
        self.cfg = cfg
        self.requests = ctx.Queue()
        self.replies = tuple(ctx.Queue() for _ in range(max(1, n_workers)))
        for q in self.replies:  # a reply to a killed worker is never read: exiting must not wait on it
            q.cancel_join_thread()
        self.counter = ctx.Value("i", 0)
        self.stats = ServerStats()
        self._nets: dict[str, tuple[Any, Any]] = {}
        self._thread: threading.Thread | None = None
        self._device = None

    def worker_args(self) -> tuple:
        """The arguments of ``connect`` in a worker."""
        return self.requests, self.replies, self.counter, self.cfg.reply_timeout_s

    @property
    def device(self):
        from ..device import torch_device

        if self._device is None:
            self._device = torch_device(self.cfg.device)
        return self._device

    def start(self) -> "NetServer":
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name="s23dr-net-server", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Serve what is queued, then end the thread."""
        if self._thread is not None:
            self.requests.put(None)
            self._thread.join(timeout=60)
            self._thread = None

    def __enter__(self) -> "NetServer":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # ---------------------------------------------------------------- serving

    def _net(self, key: str) -> tuple[Any, Any]:
        """(net, its ChannelsLast forward or None) for a weights path, loaded once."""
        if key not in self._nets:
            from .forward import ChannelsLast
            from .weights import load_model

            net = load_model(key, device=self.device)
            self._nets[key] = (net, ChannelsLast(net) if self.cfg.fast_forward else None)
            log.info("net server: %s on %s", key, self.device)
        return self._nets[key]

    def _serve(self) -> None:
        stopping = False
        while not stopping:
            first = self.requests.get()
            if first is None:
                return
            batch, n = [first], len(first[3])
            closes = time.monotonic() + self.cfg.wait_s
            while n < self.cfg.max_patches:
                try:
                    req = self.requests.get(timeout=max(0.0, closes - time.monotonic()))
                except queue.Empty:
                    break
                if req is None:
                    stopping = True
                    break
                batch.append(req)
                n += len(req[3])
            self.serve(batch)

    def serve(self, batch: list[tuple]) -> None:
        """Answer a batch of requests ``(worker, request id, net key, points, n_valid)``: one
        forward per net over the concatenated patches, each worker sent its own rows."""
        from .forward import run_patches

        t0 = time.perf_counter()
        by_net: dict[str, list[tuple]] = {}
        for req in batch:
            by_net.setdefault(req[2], []).append(req)
        for key, reqs in by_net.items():
            try:
                net, fast = self._net(key)
                sizes = [len(r[3]) for r in reqs]
                points = np.concatenate([r[3] for r in reqs]) if len(reqs) > 1 else reqs[0][3]
                n_valid = np.concatenate([r[4] for r in reqs]) if len(reqs) > 1 else reqs[0][4]
                outs = run_patches(net, fast, points, n_valid, self.cfg.batch_size, self.device, self.cfg.threads)
                bounds = np.cumsum([0, *sizes])
                answers: list[Any] = [[o[a:b] for o in outs] for a, b in zip(bounds[:-1], bounds[1:])]
                self.stats.forwards += 1
                self.stats.max_requests_per_forward = max(self.stats.max_requests_per_forward, len(reqs))
                self.stats.patches += int(bounds[-1])
            except Exception as exc:  # the workers raise it, the runner gives those scenes its fallback
                log.warning("net server: forward of %s failed: %s: %s", key, type(exc).__name__, exc)
                answers = [f"{type(exc).__name__}: {exc}"] * len(reqs)
                self.stats.errors += 1
            self.stats.requests += len(reqs)
            for req, answer in zip(reqs, answers):
                self.replies[req[0]].put((req[1], answer))
        self.stats.busy_s += time.perf_counter() - t0


# -------------------------------------------------------------------- worker side

class NetClient:
    """A worker's end: sends its forwards to the server and waits for their outputs."""

    def __init__(self, requests: Any, replies: tuple, counter: Any, timeout: float):
        with counter.get_lock():
            self.index = counter.value % len(replies)
            counter.value += 1
        self.requests, self.reply, self.timeout = requests, replies[self.index], timeout
        self._ids = itertools.count()

    def net(self, name: str) -> "RemoteNet":
        """The server-side net of a weights name or path (its config read here, no weights)."""
        from .config import from_dict
        from .models import CONFIG_CLASSES
        from .weights import load_header, stem

        path = stem(name)
        header = load_header(path)
        return RemoteNet(str(path.resolve()), from_dict(CONFIG_CLASSES[header["kind"]], header["config"]), self)

    def run(self, key: str, points: np.ndarray, n_valid: np.ndarray) -> list[np.ndarray]:
        """The server's outputs of net ``key`` for these patches."""
        rid = (os.getpid(), next(self._ids))
        self.requests.put((self.index, rid, key, np.ascontiguousarray(points, dtype=np.float32),
                           np.asarray(n_valid)))
        closes = time.monotonic() + self.timeout
        while True:
            try:
                got, answer = self.reply.get(timeout=max(0.0, closes - time.monotonic()))
            except queue.Empty:
                raise RuntimeError(f"net server: no reply in {self.timeout:.0f} s") from None
            if got != rid:  # meant for a killed worker that had this queue before
                continue
            if isinstance(answer, str):
                raise RuntimeError(f"net server: {answer}")
            return answer


@dataclass(frozen=True)
class RemoteNet:
    """A net held by the server: its config (``n_points``, ``features``) and its forward."""

    key: str
    conf: Any
    client: NetClient

    def run(self, points: np.ndarray, n_valid: np.ndarray) -> list[np.ndarray]:
        return self.client.run(self.key, points, n_valid)


_CLIENT: NetClient | None = None


def connect(requests: Any, replies: tuple, counter: Any, timeout: float) -> None:
    """Make this process a worker of the server whose ``worker_args()`` these are."""
    global _CLIENT
    _CLIENT = NetClient(requests, replies, counter, timeout)


def client() -> NetClient | None:
    """This process's connection to a server, if it is one of its workers."""
    return _CLIENT
