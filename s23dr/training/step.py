"""What the training loop computes: the optimiser and its LR schedule, the loss of a batch, the validation metrics.

AdamW with weight decay on the weight matrices only, and a per-step learning-rate factor
(linear warm-up, then cosine to zero, step decay or constant; the paper gives neither, see
``TrainConfig``). ``compute_loss`` forwards a batch and returns ``losses.py``'s loss dict (the
paper's §III-B: classification + offset + score for VertexNet, binary cross-entropy for
EdgeNet). ``evaluate`` runs the validation set (each rank its share, summed over ranks) for
its loss, accuracy / precision / recall / F1 and, for vertices, the offset errors.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor, nn

from .config import TrainConfig
from .losses import edge_loss, vertex_loss
from .distributed import AmpPolicy, Dist, all_sum, amp_policy, to_device

if TYPE_CHECKING:
    from .data import PatchDataset

__all__ = ["compute_loss", "evaluate", "make_optimizer", "make_schedule"]


def make_optimizer(model: nn.Module, conf: TrainConfig) -> torch.optim.Optimizer:
    """AdamW with weight decay on weight matrices only (not on biases and norm parameters)."""
    decay = [p for p in model.parameters() if p.ndim > 1]
    no_decay = [p for p in model.parameters() if p.ndim <= 1]
    groups = [{"params": decay, "weight_decay": conf.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=conf.lr, betas=conf.betas)


def make_schedule(opt: torch.optim.Optimizer, conf: TrainConfig, steps_per_epoch: int) -> torch.optim.lr_scheduler.LambdaLR:
    """Per-step LR factor: linear warmup, then cosine to 0 / step decay / constant."""
    total = max(1, conf.epochs * steps_per_epoch)
    warm = conf.warmup_steps

    def factor(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        if conf.schedule == "cosine":
            return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warm) / max(1, total - warm))))
        if conf.schedule == "step":
            return conf.step_gamma ** (step // max(1, conf.step_epochs * steps_per_epoch))
        return 1.0

    return torch.optim.lr_scheduler.LambdaLR(opt, factor)


def compute_loss(kind: str, model: nn.Module, batch: dict[str, Tensor], conf: TrainConfig) -> tuple[dict[str, Tensor], Any]:
    """Forward a batch (B, n, C) and its loss dict."""
    out = model(batch["points"].transpose(1, 2), batch["mask"])
    if kind == "vertex":
        losses = vertex_loss(out, batch["is_vertex"], batch["offset"], conf.w_class, conf.w_offset,
                             conf.w_score, conf.smooth_l1_beta)
    else:
        losses = edge_loss(out, batch["label"])
    return losses, out


@torch.no_grad()
def evaluate(kind: str, model: nn.Module, ds: PatchDataset, conf: TrainConfig, d: Dist,
             amp: AmpPolicy | None = None) -> dict[str, float]:
    """Validation loss, accuracy / precision / recall / F1, and (vertex) offset errors; summed over ranks.

    Runs under ``amp`` (the loop passes its own policy), by default ``amp_policy(d.device, conf.amp)``.
    """
    model.eval()
    rows = torch.arange(len(ds))[d.rank::d.world]
    keys = ["n", "loss", "tp", "fp", "fn", "tn", "n_pos", "err", "err_zero", "score_err"]
    acc = dict.fromkeys(keys, 0.0)
    amp = amp if amp is not None else amp_policy(d.device, conf.amp)
    for i in range(0, len(rows), conf.batch_size):
        batch = to_device(ds[rows[i:i + conf.batch_size]], d.device)
        with amp.autocast():
            losses, out = compute_loss(kind, model, batch, conf)
        y = (batch["is_vertex"] if kind == "vertex" else batch["label"]) > 0.5
        p = torch.sigmoid(out.logit.float()) >= conf.threshold
        b = len(y)
        acc["n"] += b
        acc["loss"] += float(losses["loss"]) * b
        acc["tp"] += float((p & y).sum())
        acc["fp"] += float((p & ~y).sum())
        acc["fn"] += float((~p & y).sum())
        acc["tn"] += float((~p & ~y).sum())
        if kind == "vertex" and y.any():
            gt = batch["offset"][y].float()
            err = torch.linalg.vector_norm(out.offset[y].float() - gt, dim=-1)
            acc["n_pos"] += float(y.sum())
            acc["err"] += float(err.sum())
            acc["err_zero"] += float(torch.linalg.vector_norm(gt, dim=-1).sum())
            acc["score_err"] += float((out.score[y].float() - err).abs().sum())
    s = dict(zip(keys, all_sum(torch.tensor([acc[k] for k in keys], dtype=torch.float64), d).tolist()))
    div = lambda a, b: a / b if b > 0 else float("nan")  # noqa: E731
    m = {
        "val_loss": div(s["loss"], s["n"]),
        "val_accuracy": div(s["tp"] + s["tn"], s["n"]),
        "val_precision": div(s["tp"], s["tp"] + s["fp"]),
        "val_recall": div(s["tp"], s["tp"] + s["fn"]),
    }
    m["val_f1"] = div(2 * s["tp"], 2 * s["tp"] + s["fp"] + s["fn"])
    if kind == "vertex":
        m["val_offset_err"] = div(s["err"], s["n_pos"])  # metres, mean L2 over true vertices
        m["val_offset_err_zero"] = div(s["err_zero"], s["n_pos"])  # the same for "no offset" (candidate centre)
        m["val_score_mae"] = div(s["score_err"], s["n_pos"])  # |score - actual offset error|
    return m
