"""Models on disk as ``NAME.safetensors`` (tensors) + ``NAME.json`` (kind, config, metadata).

Loading reads only safetensors and JSON, so it never runs pickle. A bare name such as
``vertex_net`` is looked up in the working folder, then in ``s23dr.methods.weights_dir()``
(the repository's ``weights/`` unless ``--weights DIR`` chose another).
"""
from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from ..methods import weights_dir
from .config import from_dict, to_dict
from .models import CONFIG_CLASSES, build_model, model_kind

log = logging.getLogger(__name__)

FORMAT = "s23dr-pointnet/1"
WEIGHTS_DIR = Path(__file__).resolve().parents[2] / "weights"  # the shipped weights


def stem(path_or_name: str | os.PathLike) -> Path:
    """Path without suffix: ``a/b.safetensors``, ``a/b.json``, ``a/b`` -> ``a/b``; bare names -> ``weights_dir()/NAME``."""
    p = Path(path_or_name)
    if p.suffix in (".safetensors", ".json"):
        p = p.with_suffix("")
    folder = weights_dir()
    if not p.with_suffix(".json").exists() and p.parent == Path(".") and (folder / p.name).with_suffix(".json").exists():
        p = folder / p.name
    return p


def jsonable(obj: Any) -> Any:
    """``obj`` with NaN / inf floats replaced by None (strict JSON), tuples as lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    return obj


def state_dict(model: nn.Module) -> dict[str, torch.Tensor]:
    """Contiguous CPU copies of the model's tensors (DDP wrapper removed)."""
    model = getattr(model, "module", model)
    return {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}


def save_model(model: nn.Module, path: str | os.PathLike, meta: dict[str, Any] | None = None) -> Path:
    """Write ``path.safetensors`` + ``path.json`` (atomically, via temp files); returns the stem."""
    model = getattr(model, "module", model)
    p = stem(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    header = {"format": FORMAT, "kind": model_kind(model), "config": to_dict(model.conf), "meta": meta or {}}
    tmp_w, tmp_j = p.with_suffix(".safetensors.tmp"), p.with_suffix(".json.tmp")
    # one metadata key: safetensors writes several in no fixed order, and equal weights should be equal bytes
    save_file(state_dict(model), str(tmp_w), metadata={"s23dr": f"{FORMAT} {header['kind']}"})
    tmp_j.write_text(json.dumps(jsonable(header), indent=1, allow_nan=False))
    os.replace(tmp_w, p.with_suffix(".safetensors"))
    os.replace(tmp_j, p.with_suffix(".json"))
    return p


def load_header(path_or_name: str | os.PathLike) -> dict[str, Any]:
    """The JSON beside the weights: ``kind``, ``config``, ``meta``."""
    return json.loads(stem(path_or_name).with_suffix(".json").read_text())


def load_model(path_or_name: str | os.PathLike, device: str | torch.device = "cpu") -> nn.Module:
    """Build the model its JSON describes, load its safetensors (strict), move to ``device``, eval mode."""
    p = stem(path_or_name)
    header = load_header(p)
    kind = header["kind"]
    model = build_model(kind, from_dict(CONFIG_CLASSES[kind], header["config"]))
    model.load_state_dict(load_file(str(p.with_suffix(".safetensors"))), strict=True)
    log.debug("loaded %s model from %s", kind, p)
    return model.to(device).eval()
