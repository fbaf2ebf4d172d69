"""Which device the nets run on: one rule for the pipeline, the net server, the runner and the worker pools.

``S23DR_DEVICE`` (set by ``script.py --device``, inherited by the worker processes) is
``cpu``, ``cuda`` (or ``cuda:N``) or unset / ``auto``: CUDA where torch sees a GPU, else the
CPU. An explicit device of a config (``PipelineConfig.device``) wins over it.
"""
from __future__ import annotations

import os
import sys

DEVICE_ENV = "S23DR_DEVICE"


def wanted() -> str:
    """``S23DR_DEVICE`` as given (``auto`` when unset)."""
    return os.environ.get(DEVICE_ENV, "").strip().lower() or "auto"


def torch_device(explicit: str | None = None):
    """The ``torch.device`` the nets run on (``explicit``, else ``S23DR_DEVICE``, else auto)."""
    import torch

    want = (explicit or wanted()).lower()
    if want == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(want)


def cuda_in_use() -> bool:
    """Whether the nets will run on CUDA: not when ``S23DR_DEVICE=cpu``; else whether torch sees a
    GPU (torch is imported only when the choice is not already cpu)."""
    want = wanted()
    if want == "cpu":
        return False
    try:
        import torch
    except ImportError:
        return False
    return want.startswith("cuda") or bool(torch.cuda.is_available())


def cuda_initialised() -> bool:
    """Whether this process has set up CUDA (a forked child could not use it); never imports torch."""
    torch = sys.modules.get("torch")
    return torch is not None and bool(torch.cuda.is_initialized())
