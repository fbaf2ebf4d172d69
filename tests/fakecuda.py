"""A stand-in for torch's CUDA on this CPU-only machine, for the entry's GPU check.

``install(mode)`` patches torch (never s23dr): ``torch.cuda.is_available()`` says True; tensors
and modules sent to a CUDA device stay on the CPU (``pin_memory`` is a no-op), so the whole CUDA
path of the pipeline runs; and the "GPU" is a sound one (``"same"``: the CPU's numbers) or one of
two broken ones:

- ``"fail"``: sending a module there raises the error a GPU without kernels for this torch
  build gives (``no kernel image is available``);
- ``"wrong"``: a module sent there has its weights scaled, so its numbers come out wrong, as
  from a miscompiled kernel.

``sitecustomize.py`` next to this file installs it in a subprocess where ``FAKE_CUDA`` is set
(the tests put this folder on ``PYTHONPATH``).
"""
from __future__ import annotations

from typing import Any

MODES = ("same", "fail", "wrong")


def _is_cuda(value: Any) -> bool:
    import torch

    if isinstance(value, torch.device):
        return value.type == "cuda"
    return isinstance(value, str) and value.startswith("cuda")


def _to_cpu_args(args: tuple, kwargs: dict) -> tuple[tuple, dict, bool]:
    hit = any(_is_cuda(a) for a in args) or _is_cuda(kwargs.get("device"))
    args = tuple("cpu" if _is_cuda(a) else a for a in args)
    if _is_cuda(kwargs.get("device")):
        kwargs = {**kwargs, "device": "cpu"}
    return args, kwargs, hit


def install(mode: str, patch: Any = setattr) -> None:
    """Patch torch in this process (see the module docstring); ``patch``: ``setattr``, or a
    pytest ``monkeypatch.setattr`` that undoes it after the test."""
    import torch

    if mode not in MODES:
        raise ValueError(f"FAKE_CUDA={mode!r}: expected one of {MODES}")
    tensor_to, module_to = torch.Tensor.to, torch.nn.Module.to

    def tensor_to_cpu(self, *args, **kwargs):
        args, kwargs, _ = _to_cpu_args(args, kwargs)
        return tensor_to(self, *args, **kwargs)

    def module_to_fake_gpu(self, *args, **kwargs):
        args, kwargs, hit = _to_cpu_args(args, kwargs)
        if hit and mode == "fail":
            raise RuntimeError("CUDA error: no kernel image is available for execution on the device")
        out = module_to(self, *args, **kwargs)
        if hit and mode == "wrong" and not getattr(self, "_fake_cuda_scaled", False):
            with torch.no_grad():
                for p in self.parameters():
                    p.mul_(1.7)
            self._fake_cuda_scaled = True
        return out

    patch(torch.cuda, "is_available", lambda: True)
    patch(torch.cuda, "is_initialized", lambda: True)
    patch(torch.cuda, "device_count", lambda: 1)
    patch(torch.Tensor, "to", tensor_to_cpu)
    patch(torch.Tensor, "pin_memory", lambda self, *a, **k: self)
    patch(torch.nn.Module, "to", module_to_fake_gpu)
