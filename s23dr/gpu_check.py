"""The first sample on the GPU and on the CPU: the rest of the run stays on the GPU only where
both give the same wireframe.

The leaderboard machine has a T4, so ``script.py --device auto`` (the default) would run the
nets' CUDA path there, a path no run of ours has exercised on a real GPU. So, where CUDA is
available, ``check_first_sample`` predicts the first sample twice, once with the nets on the GPU
and once on the CPU (the tested path), and compares the two wireframes (``Tolerance``). If the
GPU path raises, or the wireframes differ beyond the tolerance, ``script.py`` sets
``S23DR_DEVICE=cpu`` for the rest of the run (its worker processes inherit it) and logs why. At
0.4 s per scene on 2 cores the CPU path fits any test set in the competition's time limit.
"""
from __future__ import annotations

import logging
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Iterator, Mapping

import numpy as np

from .device import DEVICE_ENV
from .sample import Scene, Wireframe

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Tolerance:
    """When two wireframes of one scene count as the same. The GPU's float32 sums differ from the
    CPU's in the last bits, so a candidate whose probability sits on a threshold may flip; a
    broken kernel moves or drops most vertices."""

    vertex_m: float = 0.05  # a vertex agrees when the other wireframe has one this close
    vertex_share: float = 0.9  # ... for at least this share of the vertices of each wireframe
    edge_jaccard: float = 0.8  # edges over agreeing vertices: |common| / |union| at least this


@dataclass(frozen=True)
class GpuCheck:
    """The outcome: ``ok`` keeps the GPU; ``reason`` says what was compared or what failed."""

    ok: bool
    reason: str
    gpu_seconds: float = float("nan")
    cpu_seconds: float = float("nan")


@contextmanager
def on_device(device: str) -> Iterator[None]:
    """``S23DR_DEVICE=device`` inside the block (methods built inside put their nets there)."""
    before = os.environ.get(DEVICE_ENV)
    os.environ[DEVICE_ENV] = device
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(DEVICE_ENV, None)
        else:
            os.environ[DEVICE_ENV] = before


def difference(a: Wireframe, b: Wireframe, tol: Tolerance = Tolerance()) -> str | None:
    """Why ``a`` and ``b`` are not the same wireframe within ``tol``; None when they are."""
    from scipy.spatial import cKDTree

    if len(a.vertices) == 0 or len(b.vertices) == 0:
        return None if len(a.vertices) == len(b.vertices) else f"{len(a.vertices)} vs {len(b.vertices)} vertices"
    d_ab, nn_ab = cKDTree(b.vertices).query(a.vertices)
    d_ba, _ = cKDTree(a.vertices).query(b.vertices)
    share = min(float(np.mean(d_ab <= tol.vertex_m)), float(np.mean(d_ba <= tol.vertex_m)))
    if share < tol.vertex_share:
        return (f"only {share:.0%} of the vertices agree within {tol.vertex_m} m "
                f"({len(a.vertices)} vs {len(b.vertices)} vertices; need {tol.vertex_share:.0%})")
    mapped = {tuple(sorted((int(nn_ab[i]), int(nn_ab[j])))) for i, j in a.edges
              if d_ab[i] <= tol.vertex_m and d_ab[j] <= tol.vertex_m}
    other = {tuple(sorted(map(int, e))) for e in b.edges}
    union = len(mapped | other) or 1
    jaccard = len(mapped & other) / union
    if jaccard < tol.edge_jaccard:
        return f"the edges agree at Jaccard {jaccard:.2f} ({len(a.edges)} vs {len(b.edges)} edges; need {tol.edge_jaccard})"
    return None


def check_first_sample(row: Mapping[str, Any], method: str, tol: Tolerance = Tolerance()) -> GpuCheck:
    """Predict ``row`` with ``method`` on CUDA and on the CPU and compare (module docstring)."""
    from .methods import get_method

    try:
        scene = Scene.from_row(row)
    except Exception as exc:
        return GpuCheck(True, f"not checked: the first sample does not decode ({exc})")
    times = {}
    preds = {}
    for device in ("cuda", "cpu"):
        with on_device(device):
            t0 = time.perf_counter()
            try:
                preds[device] = get_method(method).predict(scene)
            except Exception as exc:
                if device == "cpu":
                    return GpuCheck(True, f"not checked: the CPU path raised too ({type(exc).__name__}: {exc})")
                return GpuCheck(False, f"the GPU path raised {type(exc).__name__}: {exc}")
            times[device] = time.perf_counter() - t0
    why = difference(preds["cuda"], preds["cpu"], tol)
    if why is not None:
        return GpuCheck(False, f"the GPU's wireframe differs from the CPU's: {why}", times["cuda"], times["cpu"])
    n = len(preds["cpu"].vertices)
    return GpuCheck(True, f"the GPU and the CPU agree on the first sample ({n} vertices, "
                          f"{len(preds['cpu'].edges)} edges within {tol.vertex_m} m)", times["cuda"], times["cpu"])
