"""The training curves of a run (``curves.png``, rewritten every epoch beside ``history.json``)."""
from __future__ import annotations

import os

__all__ = ["plot_history"]


def plot_history(history: list[dict[str, float]], path: str | os.PathLike, kind: str) -> None:
    """Loss, classification metrics and (vertex) offset error per epoch as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]

    def series(key: str) -> list[float]:
        return [float("nan") if h.get(key) is None else h[key] for h in history]  # None: NaN read back from JSON

    panels = 3 if kind == "vertex" else 2
    fig, axes = plt.subplots(1, panels, figsize=(4.5 * panels, 3.5))
    axes[0].plot(ep, series("train_loss"), "o-", label="train")
    axes[0].plot(ep, series("val_loss"), "o-", label="val")
    axes[0].set(xlabel="epoch", ylabel="loss", title=f"{kind} loss")
    for k in ("val_accuracy", "val_precision", "val_recall", "val_f1"):
        axes[1].plot(ep, series(k), "o-", label=k[4:])
    axes[1].set(xlabel="epoch", title="validation classification", ylim=(0, 1.02))
    if kind == "vertex":
        axes[2].plot(ep, series("val_offset_err"), "o-", label="predicted offset")
        axes[2].plot(ep, series("val_offset_err_zero"), "--", label="no offset")
        axes[2].set(xlabel="epoch", ylabel="m", title="val vertex position error", ylim=(0, None))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
