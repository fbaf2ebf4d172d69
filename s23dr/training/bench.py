"""``train --bench``: seconds per training step and per eval forward of a net on a random batch.

Timings are only comparable across machines with a yardstick beside them: ``benchmark``
reports ``reference_gflops`` (a float32 matmul) measured in the same run, the minimum over warm
repetitions (the least disturbed by other load) and the median.
"""
from __future__ import annotations

import time
from typing import Any

import torch

from .config import Preset, get_preset
from .losses import edge_loss, vertex_loss
from ..pointnet.models import build_model
from .step import make_optimizer

__all__ = ["benchmark", "reference_gflops"]


def reference_gflops(device: str = "cpu", n: int = 1024, reps: int = 5) -> float:
    """GFLOP/s of an n x n float32 matmul: the yardstick that makes timings comparable across machines."""
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    best = float("inf")
    for _ in range(reps + 1):
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t = time.perf_counter()
        a @ b
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def benchmark(kind: str, preset: Preset | str, batch: int = 128, reps: int = 5, device: str = "cpu") -> dict[str, float]:
    """Seconds per training step (forward + backward + AdamW) and per eval forward of a random batch.

    Reports the minimum over ``reps`` warm repetitions (the least disturbed by other load) and
    the median, with ``reference_gflops`` measured in the same run.
    """
    preset = get_preset(preset) if isinstance(preset, str) else preset
    conf = getattr(preset, kind)
    model = build_model(kind, conf).to(device)
    opt = make_optimizer(model, preset.train)
    x = torch.randn(batch, conf.in_channels, conf.n_points, device=device)
    y = (torch.rand(batch, device=device) < 0.5).float()
    off = torch.randn(batch, 3, device=device)

    cpu_times: dict[Any, list[float]] = {}

    def timed(fn: Any) -> float:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t, c = time.perf_counter(), time.process_time()
        fn()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        cpu_times.setdefault(fn, []).append(time.process_time() - c)
        return time.perf_counter() - t

    def step() -> None:
        model.train()
        out = model(x)
        loss = vertex_loss(out, y, off)["loss"] if kind == "vertex" else edge_loss(out, y)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    def forward() -> None:
        model.eval()
        with torch.no_grad():
            model(x)

    train_t = [timed(step) for _ in range(reps + 1)][1:]  # first rep: warm-up
    fwd_t = [timed(forward) for _ in range(reps + 1)][1:]
    med = lambda v: sorted(v)[len(v) // 2]  # noqa: E731
    return {"kind": kind, "batch": batch, "n_points": conf.n_points, "params": sum(p.numel() for p in model.parameters()),
            "train_step_s": min(train_t), "train_step_median_s": med(train_t),
            "forward_s": min(fwd_t), "forward_median_s": med(fwd_t), "forward_per_patch_ms": 1e3 * min(fwd_t) / batch,
            # process CPU seconds / threads: close to the wall time on an otherwise idle machine
            "train_step_cpu_s": med(cpu_times[step][1:]) / torch.get_num_threads(),
            "forward_cpu_s": med(cpu_times[forward][1:]) / torch.get_num_threads(),
            "threads": torch.get_num_threads(), "device": device, "reference_gflops": reference_gflops(device)}
