"""Training losses of the paper's §III-B.

Vertex: BCE(class logit, is_vertex) + Smooth L1(offset, gt offset) + Smooth L1(score, ||offset - gt||_2).
The offset and score terms run over positives only (a negative candidate has no vertex to move
to). The score target is the detached L2 error of the predicted offset, so the score learns
to predict that error and the gradient of the score loss does not reach the offset.
Edge: BCE(logit, label).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ..pointnet.models import EdgeOutput, VertexOutput


def vertex_loss(
    out: VertexOutput,
    is_vertex: Tensor,
    offset: Tensor,
    w_class: float = 1.0,
    w_offset: float = 1.0,
    w_score: float = 1.0,
    beta: float = 1.0,
) -> dict[str, Tensor]:
    """Weighted multi-task loss; returns ``loss`` (total) and the unweighted ``class``, ``offset``, ``score``."""
    is_vertex = is_vertex.float()
    cls = F.binary_cross_entropy_with_logits(out.logit.float(), is_vertex)
    pos = is_vertex > 0.5
    if pos.any():
        pred, gt = out.offset[pos].float(), offset[pos].float()
        off = F.smooth_l1_loss(pred, gt, beta=beta)
        err = torch.linalg.vector_norm(pred.detach() - gt, dim=-1)
        score = F.smooth_l1_loss(out.score[pos].float(), err, beta=beta)
    else:  # keep the graph connected (DDP needs every parameter to get a gradient)
        off = (out.offset * 0.0).sum()
        score = (out.score * 0.0).sum()
    loss = w_class * cls + w_offset * off + w_score * score
    return {"loss": loss, "class": cls.detach(), "offset": off.detach(), "score": score.detach()}


def edge_loss(out: EdgeOutput, label: Tensor) -> dict[str, Tensor]:
    """BCE on the edge logit; returns ``loss`` and ``class`` (the same value)."""
    cls = F.binary_cross_entropy_with_logits(out.logit.float(), label.float())
    return {"loss": cls, "class": cls.detach()}
