"""Running a trained VertexNet / EdgeNet over (P, N, C) point patches at inference.

- ``run_patches``: a batched no-grad forward of channels-last patches, chunked, on any device;
  what ``PointNetPipeline`` calls per scene and ``net_server.NetServer`` per batch of scenes;
- ``ChannelsLast``: the nets' eval forward without the transposes, BatchNorms folded;
- ``torch_threads``: torch's CPU thread count set for a block.
"""
from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # torch is imported on first use only
    import torch
    from torch import Tensor, nn

log = logging.getLogger(__name__)


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """torch runs on ``n`` CPU threads inside (unchanged for None or when already ``n``)."""
    import torch

    before = torch.get_num_threads()
    if n is None or n == before:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)



class ChannelsLast:
    """Eval-mode forward of a ``VertexNet`` / ``EdgeNet`` on channels-last patches (P, N, C).

    The nets take (P, C, N) and every point-wise layer transposes to (P, N, C) and back; here
    the points stay (P, N, C), each point-wise layer and the BatchNorm after it are one folded
    ``addmm``, and the masked means are one ``bmm``. The pooled (P, C) part runs the net's own
    modules. Built from a net in eval mode whose layers are as ``models.py`` builds them; the
    first call compares it with the net on random patches and, if they differ by more than
    float rounding (or the net is in training mode), it calls the net instead and logs why.
    """

    def __init__(self, net: nn.Module) -> None:
        from .models import EdgeNet, VertexNet

        self.net = net
        self.kind = "vertex" if isinstance(net, VertexNet) else "edge" if isinstance(net, EdgeNet) else None
        self.layers: list[tuple] = []
        try:  # the weights are read now: build it again after changing them
            self.layers = [self._fold(seq) for seq in net.convs] if self.kind else []
        except (TypeError, ValueError, AttributeError) as exc:  # a layer layout this class does not know
            log.warning("ChannelsLast does not fit this net (%r); using its own forward", exc)
            self.kind = None
        self.checked: bool | None = None

    @staticmethod
    def _fold(seq: nn.Sequential) -> tuple[Tensor, Tensor, nn.Module]:
        """(weight (out, in), bias (out,), activation) of a PointConv + BatchNorm1d (eval) + activation."""
        import torch

        conv, bn, act = seq
        with torch.no_grad():
            s = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            w = (conv.weight[..., 0] * s[:, None]).t().contiguous()  # (in, out) for addmm
            b = ((conv.bias - bn.running_mean) * s + bn.bias).contiguous()
        return w, b, act

    def _convs(self, x: Tensor) -> Tensor:
        """The point-wise layers on (P, N, C)."""
        import torch

        p, n, _ = x.shape
        for i, (w, b, act) in enumerate(self.layers):
            y = act(torch.addmm(b, x.reshape(p * n, -1), w).view(p, n, -1))
            x = y + x if (self.kind == "vertex" and i == self.net.conf.residual_conv) else y
        return x

    def _outputs(self, x: Tensor, mask: Tensor | None) -> tuple[Tensor, ...]:
        """Outputs of the net for channels-last ``x`` (P, N, C), mask (P, N) (no checks)."""
        import torch
        from torch.nn import functional as F

        from .models import EdgeOutput, VertexOutput, _clean_mask

        mask = _clean_mask(mask)
        x = self._convs(x)
        neg = ~mask.unsqueeze(2)
        if self.kind == "edge":
            return EdgeOutput(logit=self.net.mlp(x.masked_fill_(neg, float("-inf")).amax(dim=1)).squeeze(-1))  # x: ours
        net = self.net
        w = mask.to(x.dtype)
        w = (w / w.sum(dim=1, keepdim=True).clamp_min(1.0)).unsqueeze(1)  # (P, 1, N)
        fc = net.attention.fc  # PointConv, ReLU, PointConv, Sigmoid on (P, C, 1): Linear on (P, C)
        alpha = fc[3](F.linear(fc[1](F.linear(torch.bmm(w, x).squeeze(1), fc[0].weight[..., 0], fc[0].bias)),
                               fc[2].weight[..., 0], fc[2].bias))
        x = x * alpha.unsqueeze(1)
        mw = net.conf.max_weight
        mean = torch.bmm(w, x).squeeze(1)
        g = mw * x.masked_fill_(neg, float("-inf")).amax(dim=1) + (1.0 - mw) * mean  # in place: x is not read again
        for i, layer in enumerate(net.shared):
            g = layer(g) + g if i == net.conf.residual_shared else layer(g)
        return VertexOutput(offset=net.position_head(g), score=net.score_head(g).squeeze(-1),
                            logit=net.class_head(g).squeeze(-1))

    def _check(self, device: torch.device) -> bool:
        """Whether this forward matches the net's on random patches (some padded), in eval mode."""
        import torch

        if self.kind is None or self.net.training:
            log.info("ChannelsLast: %s, using the net's own forward",
                     "unknown net" if self.kind is None else "net in training mode")
            return False
        gen = torch.Generator().manual_seed(0)
        c, n = self.net.conf.in_channels, 32
        x = torch.randn(6, n, c, generator=gen).to(device)
        mask = (torch.arange(n)[None, :] < torch.tensor([n, 1, 5, n, 17, 31])[:, None]).to(device)
        try:
            mine = self._outputs(x, mask)
            ref = self.net(x.transpose(1, 2).contiguous(), mask)
        except Exception as exc:  # a layer layout this class does not know
            log.warning("ChannelsLast does not fit this %s net (%r); using its own forward", self.kind, exc)
            return False
        ok = all(torch.allclose(a, b, rtol=1e-4, atol=1e-4) for a, b in zip(mine, ref))
        if not ok:
            log.warning("ChannelsLast differs from the %s net's forward; using its own forward", self.kind)
        return ok

    def __call__(self, x: Tensor, mask: Tensor | None) -> tuple[Tensor, ...]:
        """The net's outputs for channels-last patches ``x`` (P, N, C) and real-point ``mask`` (P, N)."""
        if self.checked is None:
            self.checked = self._check(x.device)
        if not self.checked or self.net.training:
            return self.net(x.transpose(1, 2).contiguous(), mask)
        return self._outputs(x, mask)


def run_patches(net: "nn.Module", fast: ChannelsLast | None, points: np.ndarray, n_valid: np.ndarray,
                batch_size: int, device: "torch.device", threads: int | None = None) -> list[np.ndarray]:
    """No-grad forward of (P, N, C) patches with ``n_valid`` real points each -> the net's outputs
    as float32 numpy arrays on the CPU, one per output field, P rows each.

    At most ``batch_size`` patches go through the net at once; with ``fast`` (``ChannelsLast`` of
    ``net``) the patches stay channels-last, else they are transposed for ``net``. On a CPU the
    forward runs on ``threads`` torch threads; on CUDA the copies go through pinned memory.
    Each patch's outputs depend on that patch alone (eval mode), so batching patches of several
    scenes together gives each scene the outputs of its own forward, up to float rounding.
    """
    import torch

    outs = []
    mask_all = np.arange(points.shape[1])[None, :] < np.maximum(n_valid, 1)[:, None]
    cuda = device.type == "cuda"

    def to_device(a: np.ndarray) -> "Tensor":
        t = torch.from_numpy(a)
        return t.pin_memory().to(device, non_blocking=True) if cuda else t.to(device)

    with torch.inference_mode(), torch_threads(None if cuda or device.type != "cpu" else threads):
        for s in range(0, len(points), batch_size):
            chunk = np.ascontiguousarray(points[s : s + batch_size], dtype=np.float32)
            m = to_device(np.ascontiguousarray(mask_all[s : s + batch_size]))
            if fast is not None:
                out = fast(to_device(chunk), m)
            else:
                out = net(to_device(np.ascontiguousarray(chunk.transpose(0, 2, 1))), m)
            outs.append([t.float().cpu().numpy() for t in out])
    return [np.concatenate([o[k] for o in outs]) for k in range(len(outs[0]))] if outs else []
