"""Train ``VertexNet`` or ``EdgeNet`` on patch shards, on one device or many (torchrun + DDP).

The stage in rooms: the data side is ``data.py`` (patch shards, point sampling, augmentation,
each rank's batches of an epoch), the device side ``distributed.py`` (torchrun's process group,
AMP, DataLoader start method), what a step and a validation pass compute ``step.py`` (AdamW, LR
schedule, loss, metrics); the curves are ``plots.py`` and ``--bench`` is ``bench.py``. This module
is the loop, its set-up and checkpoints, and the command line.

Data: a folder of ``*.safetensors`` shards written by ``dataset_gen.py`` (all files under it,
recursively), memory-mapped and read a batch at a time, so memory stays flat however large the
set (the keys of vertex and edge shards: ``data.py``).

Outputs under ``--out``: ``checkpoints/last.{safetensors,json}`` + ``last_optim.pt`` every
epoch (``--resume`` continues from them), ``checkpoints/best.*`` (lowest val loss),
``history.json`` + ``curves.png``, and ``KIND.{safetensors,json}`` (the best model, loadable by
``weights.load_model``).

On CUDA, training runs under autocast where the card supports it (bfloat16 on Ampere and newer,
float16 with a gradient scaler on Volta / Turing such as the T4), copies batches from pinned
memory without blocking, and starts DataLoader workers with ``spawn``. The loop looks
``amp_policy`` up in this module, so a caller (or a test) may replace it here.

    python -m s23dr.training.train vertex --data patches/vertex/train --val patches/vertex/val \\
        --config cpu --out runs/vertex_cpu
    python -m s23dr.training.train vertex --data runs/NAME/patches/vertex --config cpu --source-flag \\
        --out O     # a fused recipe's patches (the point-source flag: 12 channels)
    torchrun --standalone --nproc_per_node 2 -m s23dr.training.train edge --data D --out O
    python -m s23dr.training.train vertex --config paper --bench   # time forward+backward
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file
from torch import Tensor, nn
from torch.utils.data import DataLoader
from tqdm import tqdm

from ..pointnet.config import EDGE_FEATURES, EdgeNetConfig, VertexNetConfig, from_dict, to_dict
from ..pointnet.models import build_model
from ..pointnet.patches import VERTEX_CHANNELS
from ..pointnet.weights import jsonable, load_header, save_model
from .bench import benchmark
from .config import AUGMENTATIONS, CONFIGS, AugmentConfig, Preset, TrainConfig, get_preset
from .data import PatchDataset, balanced_pool, epoch_batches, split_tail
from ..workers import start_method
from .distributed import (AmpPolicy, Dist, all_sum, amp_policy, barrier, close_distributed, setup_distributed,
                          to_device)
from .plots import plot_history
from .step import compute_loss, evaluate, make_optimizer, make_schedule

log = logging.getLogger(__name__)



# ----------------------------------------------------------------------------- set-up


@dataclasses.dataclass(frozen=True)
class Start:
    """Where a run starts: its config, the last finished epoch, the history so far, the best (val loss, epoch) and
    the checkpoint folder it resumes from (None: a fresh start at epoch 0)."""

    preset: Preset
    epoch: int = 0
    history: list[dict[str, float]] = dataclasses.field(default_factory=list)
    best: tuple[float, int] = (math.inf, 0)
    checkpoint: Path | None = None


def resume_point(ckpt: Path, preset: Preset, resume: bool) -> Start:
    """A fresh start with ``preset``, or under ``resume`` the config, epoch, history and best of ``ckpt/last``."""
    resume_from = ckpt / "last.json" if resume and (ckpt / "last.json").exists() else None
    if resume and resume_from is None:
        log.warning("--resume: no checkpoint in %s, starting fresh", ckpt)
    if resume_from is None:
        return Start(preset)
    meta = load_header(resume_from)["meta"]
    preset = from_dict(Preset, meta["preset"])  # the run's own config wins over --config
    log.info("resuming with the checkpoint's config (epochs / overrides from the command line still apply)")
    best = (meta.get("best_val_loss") or float("inf"), meta.get("best_epoch") or 0)
    return Start(preset, meta["epoch"], meta["history"], best, ckpt)


def configure(preset: Preset, kind: str, epochs: int | None, augment: AugmentConfig | None,
              overrides: dict[str, Any] | None, model_overrides: dict[str, Any] | None) -> Preset:
    """``preset`` with the caller's epochs, augmentation and overrides of ``TrainConfig`` and of ``kind``'s net."""
    changes = dict(overrides or {})
    if epochs is not None:
        changes["epochs"] = epochs
    if augment is not None:
        changes["augment"] = augment
    tconf = dataclasses.replace(preset.train, **changes)
    mconf = dataclasses.replace(getattr(preset, kind), **(model_overrides or {}))
    return dataclasses.replace(preset, train=tconf, **{kind: mconf})


def make_datasets(kind: str, data: str | os.PathLike, val: str | os.PathLike | None,
                  mconf: VertexNetConfig | EdgeNetConfig, tconf: TrainConfig) -> tuple[PatchDataset, PatchDataset]:
    """Train and val sets (``val``'s shards, else the tail of ``data``), checked against the net's input channels."""
    full = PatchDataset(data, kind, mconf.n_points, tconf.augment, train=True)
    if val is not None:
        train_ds, val_ds = full, PatchDataset(val, kind, mconf.n_points, train=False)
    else:
        train_ds, val_ds = split_tail(full, tconf.val_fraction)
    if full.channels != mconf.in_channels:
        if kind == "edge":
            hint = (f" (features {mconf.features!r}: make the patches with dataset_gen --edge-features "
                    f"{mconf.features}, or train with --edge-features matching them)")
        elif full.channels == VERTEX_CHANNELS + 1:
            hint = " (patches with the point-source flag, as the fused recipes make them: train with --source-flag)"
        else:
            hint = ""
        raise ValueError(f"{kind} patches have {full.channels} channels, the model expects {mconf.in_channels}{hint}")
    return train_ds, val_ds


@dataclasses.dataclass(frozen=True)
class EpochPlan:
    """How every epoch is cut: ``batch`` patches per rank and step, ``steps`` per epoch, and the edge ``labels`` its
    balanced pool is drawn from (None: all training patches every epoch)."""

    batch: int
    steps: int
    labels: Tensor | None = None


def plan_epochs(kind: str, train_ds: PatchDataset, tconf: TrainConfig, d: Dist) -> EpochPlan:
    """The global batch split over the ranks, and the steps per epoch (of a balanced epoch for EdgeNet)."""
    batch = max(2, tconf.batch_size // d.world)
    labels = train_ds.tensors["label"][train_ds.rows] if kind == "edge" and tconf.balance_edges else None
    n_epoch = len(train_ds) if labels is None else len(balanced_pool(labels, 0, tconf.seed))
    steps = n_epoch // d.world // batch
    if steps == 0:
        raise ValueError(f"{len(train_ds)} training patches are fewer than one batch of {batch} per rank")
    return EpochPlan(batch, steps, labels)


@dataclasses.dataclass(frozen=True)
class Fit:
    """What a run trains with: the model (``net`` is it wrapped in DDP on several ranks), AdamW, the LR schedule, the
    AMP policy and its grad scaler."""

    model: nn.Module
    net: nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LambdaLR
    amp: AmpPolicy
    scaler: torch.amp.GradScaler

    @property
    def n_params(self) -> int:
        """Parameters of the model."""
        return sum(p.numel() for p in self.model.parameters())


def make_fit(kind: str, mconf: VertexNetConfig | EdgeNetConfig, tconf: TrainConfig, steps: int, d: Dist,
             start: Start) -> Fit:
    """The net on this rank's device with AdamW, schedule and AMP policy, restored from ``start``'s checkpoint."""
    model = build_model(kind, mconf).to(d.device)
    opt = make_optimizer(model, tconf)
    sched = make_schedule(opt, tconf, steps)
    amp = amp_policy(d.device, tconf.amp)  # looked up in this module (see the module docstring)
    scaler = amp.grad_scaler()
    if start.checkpoint is not None:
        restore_checkpoint(start.checkpoint, start.epoch, kind, model, opt, sched, scaler, d)
    net = nn.parallel.DistributedDataParallel(model, device_ids=[d.device.index] if d.device.type == "cuda" else None) \
        if d.world > 1 else model
    return Fit(model, net, opt, sched, amp, scaler)


# ----------------------------------------------------------------------------- one epoch


def epoch_loader(ds: PatchDataset, plan: EpochPlan, epoch: int, tconf: TrainConfig, d: Dist) -> DataLoader:
    """This rank's batches of ``epoch`` (of its balanced pool for EdgeNet), read by ``tconf.num_workers`` workers."""
    pool = None if plan.labels is None else balanced_pool(plan.labels, epoch, tconf.seed)
    return DataLoader(ds, batch_size=None, sampler=epoch_batches(len(ds), plan.batch, epoch, tconf.seed, d, pool),
                      num_workers=tconf.num_workers, pin_memory=d.device.type == "cuda",
                      multiprocessing_context=start_method(d.device.type == "cuda") if tconf.num_workers else None)


def optimiser_step(kind: str, fit: Fit, b: dict[str, Tensor], tconf: TrainConfig) -> dict[str, Tensor]:
    """Forward under autocast, scaled backward, optional gradient clipping, AdamW and schedule step; the losses."""
    with fit.amp.autocast():
        losses, _ = compute_loss(kind, fit.net, b, tconf)
    fit.opt.zero_grad(set_to_none=True)
    fit.scaler.scale(losses["loss"]).backward()
    if tconf.grad_clip > 0:
        fit.scaler.unscale_(fit.opt)
        nn.utils.clip_grad_norm_(fit.model.parameters(), tconf.grad_clip)
    fit.scaler.step(fit.opt)  # skipped (and the scale lowered) on inf / NaN gradients under float16
    fit.scaler.update()
    fit.sched.step()
    return losses


def train_epoch(kind: str, fit: Fit, ds: PatchDataset, plan: EpochPlan, epoch: int, tconf: TrainConfig,
                d: Dist) -> dict[str, float]:
    """One epoch of steps on this rank's batches; the mean losses over all ranks as ``train_*``."""
    fit.net.train()
    loader = epoch_loader(ds, plan, epoch, tconf, d)
    sums: dict[str, Tensor] = {}
    bar = tqdm(loader, desc=f"{kind} {epoch}/{tconf.epochs}", disable=not d.main, leave=False, dynamic_ncols=True,
               mininterval=0.5 if sys.stderr.isatty() else 60.0)  # sparse updates in log files
    for i, b in enumerate(bar):
        losses = optimiser_step(kind, fit, to_device(b, d.device), tconf)
        for k, v in losses.items():
            sums[k] = sums.get(k, 0.0) + v.detach().float()
        if d.main and (i % 10 == 0 or i == plan.steps - 1):
            bar.set_postfix(loss=f"{float(sums['loss']) / (i + 1):.4f}", lr=f"{fit.sched.get_last_lr()[0]:.2e}",
                            refresh=False)  # shown at the bar's own refresh, with its step count
    names = sorted(sums)
    mean = all_sum(torch.stack([sums[k] for k in names]).double().cpu(), d) / (plan.steps * d.world)
    return {f"train_{k}": float(v) for k, v in zip(names, mean)}


# ----------------------------------------------------------------------------- checkpoints


def _save_checkpoint(ckpt: Path, model: nn.Module, opt: torch.optim.Optimizer, sched: Any, meta: dict[str, Any],
                     scaler: torch.amp.GradScaler | None = None) -> None:
    """Optimizer state (torch.save, tensors + plain types only) then weights + JSON (the JSON marks it complete)."""
    tmp = ckpt / "last_optim.pt.tmp"
    state = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "epoch": meta["epoch"]}
    if scaler is not None and scaler.is_enabled():
        state["scaler"] = scaler.state_dict()
    torch.save(state, tmp)
    os.replace(tmp, ckpt / "last_optim.pt")
    save_model(model, ckpt / "last", meta)


def restore_checkpoint(ckpt: Path, epoch: int, kind: str, model: nn.Module, opt: torch.optim.Optimizer, sched: Any,
                       scaler: torch.amp.GradScaler, d: Dist) -> None:
    """``ckpt/last``'s weights and, when saved at the same ``epoch``, its optimiser, schedule and grad scaler state."""
    model.load_state_dict(load_file(str(ckpt / "last.safetensors")))
    state = torch.load(ckpt / "last_optim.pt", map_location=d.device, weights_only=True)
    if state["epoch"] == epoch:
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        if "scaler" in state and scaler.is_enabled():
            scaler.load_state_dict(state["scaler"])
    else:
        log.warning("optimizer state is from epoch %s, weights from %s: fresh optimizer", state["epoch"], epoch)
    log.info("resumed %s at epoch %d from %s", kind, epoch, ckpt)


def save_epoch(out: Path, kind: str, fit: Fit, history: list[dict[str, float]], best: tuple[float, int],
               about: dict[str, Any]) -> tuple[float, int]:
    """Rank 0 after an epoch: ``last`` (+ ``best`` on a lower val loss), ``history.json``, ``curves.png``; the best."""
    epoch = history[-1]["epoch"]
    vloss = history[-1].get("val_loss", float("nan"))
    if not math.isnan(vloss) and vloss < best[0]:
        best = (vloss, epoch)
    meta = {"epoch": epoch, "step": int(fit.sched.last_epoch), "preset": about["preset"], "history": history,
            "best_val_loss": best[0], "best_epoch": best[1], **{k: v for k, v in about.items() if k != "preset"}}
    ckpt = out / "checkpoints"
    _save_checkpoint(ckpt, fit.model, fit.opt, fit.sched, meta, fit.scaler)
    if best[1] == epoch:
        save_model(fit.model, ckpt / "best", meta)
    (out / "history.json").write_text(json.dumps(jsonable(history), indent=1))
    plot_history(history, out / "curves.png", kind)
    return best


def export_best(out: Path, kind: str, d: Dist) -> Path:
    """Rank 0 copies the best checkpoint (the last one when there was no validation) to ``out/KIND``; its stem."""
    final = out / kind
    if d.main:
        ckpt = out / "checkpoints"
        src = ckpt / ("best" if (ckpt / "best.json").exists() else "last")
        for suffix in (".safetensors", ".json"):
            shutil.copyfile(src.with_suffix(suffix), final.with_suffix(suffix))
        log.info("wrote %s.{safetensors,json} (from %s)", final, src.name)
    return final


# ----------------------------------------------------------------------------- the loop


def train(
    kind: str,
    data: str | os.PathLike,
    out: str | os.PathLike,
    preset: Preset | str = "paper",
    *,
    val: str | os.PathLike | None = None,
    epochs: int | None = None,
    resume: bool = False,
    augment: AugmentConfig | None = None,
    overrides: dict[str, Any] | None = None,
    model_overrides: dict[str, Any] | None = None,
    device: str | None = None,
) -> Path:
    """Train ``kind`` on the shards in ``data``; returns the exported model's stem (``out/KIND``).

    ``overrides`` replace ``TrainConfig`` fields, ``model_overrides`` fields of the net's config.
    """
    d = setup_distributed(device)
    out = Path(out)
    ckpt = out / "checkpoints"
    start = resume_point(ckpt, get_preset(preset) if isinstance(preset, str) else preset, resume)
    preset = configure(start.preset, kind, epochs, augment, overrides, model_overrides)
    tconf, mconf = preset.train, getattr(preset, kind)
    torch.manual_seed(tconf.seed + 7919 * d.rank + 104_729 * start.epoch)
    train_ds, val_ds = make_datasets(kind, data, val, mconf, tconf)
    plan = plan_epochs(kind, train_ds, tconf, d)
    fit = make_fit(kind, mconf, tconf, plan.steps, d, start)
    log.info("%s net: %d parameters, %d train / %d val patches, %d steps/epoch of %d x %d ranks on %s (autocast %s%s)",
             kind, fit.n_params, len(train_ds), len(val_ds), plan.steps, plan.batch, d.world, d.device,
             str(fit.amp.dtype).replace("torch.", "") if fit.amp.dtype else "off",
             ", grad scaler" if fit.amp.scaler else "")
    if d.main:
        ckpt.mkdir(parents=True, exist_ok=True)
    about = {"preset": to_dict(preset), "data": str(data), "val": str(val) if val else None, "world_size": d.world,
             "n_params": fit.n_params}  # the checkpoints' meta besides the epoch's own
    history, best = list(start.history), start.best
    for epoch in range(start.epoch + 1, tconf.epochs + 1):
        t0 = time.time()
        row: dict[str, float] = {"epoch": epoch, **train_epoch(kind, fit, train_ds, plan, epoch, tconf, d)}
        row.update(evaluate(kind, fit.model, val_ds, tconf, d, fit.amp) if len(val_ds) else {})
        row["lr"] = fit.sched.get_last_lr()[0]
        row["time_s"] = time.time() - t0
        history.append(row)
        log.info("epoch %d/%d %s", epoch, tconf.epochs,
                 " ".join(f"{k}={v:.4g}" for k, v in row.items() if k != "epoch"))
        if d.main:
            best = save_epoch(out, kind, fit, history, best, about)
        barrier(d)
    final = export_best(out, kind, d)
    close_distributed(d)
    return final


# ----------------------------------------------------------------------------- CLI


def parse_augment(names: list[str] | None) -> AugmentConfig | None:
    """``--augment`` names -> AugmentConfig (None: keep the config's)."""
    if names is None:
        return None
    if names == ["all"]:
        names = list(AUGMENTATIONS)
    if names == ["none"]:
        names = []
    return AugmentConfig(**{k: True for k in names})


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description="Train the S23DR vertex / edge PointNet on patch shards.")
    ap.add_argument("kind", choices=["vertex", "edge"])
    ap.add_argument("--data", type=Path, help="folder of *.safetensors patch shards")
    ap.add_argument("--val", type=Path, help="validation shards (default: the tail --val-fraction of --data)")
    ap.add_argument("--val-fraction", type=float)
    ap.add_argument("--config", default="paper", choices=sorted(CONFIGS))
    ap.add_argument("--out", type=Path)
    ap.add_argument("--epochs", type=int, help="total epochs (also when resuming)")
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--lr", type=float)
    ap.add_argument("--smooth-l1-beta", type=float, help="vertex offset/score Smooth L1 beta in metres")
    ap.add_argument("--w-offset", type=float, help="weight of the vertex offset loss")
    ap.add_argument("--edge-features", choices=sorted(EDGE_FEATURES),
                    help="EdgeNet patch features (default: the config's, xyz_rgb as the paper)")
    ap.add_argument("--source-flag", action="store_true",
                    help="VertexNet: patches with the point-source flag (12 channels, as the fused recipes make them)")
    ap.add_argument("--n-points", type=int, help="points per patch fed to the net (default: the config's)")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints/last")
    ap.add_argument("--augment", nargs="+", choices=[*AUGMENTATIONS, "all", "none"])
    ap.add_argument("--num-workers", type=int)
    ap.add_argument("--device", help="cpu | cuda (default: cuda when available)")
    ap.add_argument("--threads", type=int, help="torch CPU threads")
    ap.add_argument("--bench", action="store_true", help="only time forward+backward on random patches")
    ap.add_argument("--reps", type=int, default=5, help="--bench repetitions")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if int(os.environ.get("RANK", "0")) == 0 else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.bench:
        dev = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
        print(json.dumps(benchmark(args.kind, args.config, args.batch_size or 128, args.reps, dev)))
        return
    if args.data is None or args.out is None:
        ap.error("--data and --out are required (unless --bench)")
    overrides = {k: v for k, v in {"batch_size": args.batch_size, "lr": args.lr, "val_fraction": args.val_fraction,
                                   "num_workers": args.num_workers,
                                   "smooth_l1_beta": args.smooth_l1_beta, "w_offset": args.w_offset}.items() if v is not None}
    model_overrides = {}
    if args.edge_features:
        if args.kind != "edge":
            ap.error("--edge-features is for the edge net")
        model_overrides = {"features": args.edge_features, "in_channels": EDGE_FEATURES[args.edge_features]}
    if args.source_flag:
        if args.kind != "vertex":
            ap.error("--source-flag is for the vertex net (the edge net's is in --edge-features)")
        model_overrides["in_channels"] = VERTEX_CHANNELS + 1
    if args.n_points:
        model_overrides["n_points"] = args.n_points
    train(args.kind, args.data, args.out, args.config, val=args.val, epochs=args.epochs, resume=args.resume,
          augment=parse_augment(args.augment), overrides=overrides, model_overrides=model_overrides,
          device=args.device)


if __name__ == "__main__":
    main()
