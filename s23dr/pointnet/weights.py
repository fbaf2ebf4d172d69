"""Models on disk as ``NAME.safetensors`` (tensors) + ``NAME.json`` (kind, config, metadata).

Loading reads only safetensors and JSON, so it never runs pickle. A relative name such as
``vertex_net`` is found by the entry contract's one rule (``s23dr.entry.net_stem``: the working
folder, then the weights folder, then the research nets). ``save_tensors`` is the one atomic writer
of the pair, for every net of the project.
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

from ..entry import NET_SUFFIXES, net_stem
from .config import from_dict, to_dict
from .models import CONFIG_CLASSES, build_model, model_kind

log = logging.getLogger(__name__)

FORMAT = "s23dr-pointnet/1"
stem = net_stem  # where a net of this name is read from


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


def save_tensors(tensors: dict[str, torch.Tensor], header: dict[str, Any], path: str | os.PathLike) -> Path:
    """Write ``path.safetensors`` + ``path.json`` (``header``, strict JSON) atomically, via temp files; the
    path is taken as given (a suffix dropped), never searched; returns the stem."""
    p = Path(path)
    if p.suffix in NET_SUFFIXES:
        p = p.with_suffix("")
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp_w, tmp_j = p.with_suffix(".safetensors.tmp"), p.with_suffix(".json.tmp")
    # one metadata key: safetensors writes several in no fixed order, and equal weights should be equal bytes
    save_file(tensors, str(tmp_w), metadata={"s23dr": f"{header['format']} {header['kind']}"})
    tmp_j.write_text(json.dumps(jsonable(header), indent=1, allow_nan=False))
    os.replace(tmp_w, p.with_suffix(".safetensors"))
    os.replace(tmp_j, p.with_suffix(".json"))
    return p


def save_model(model: nn.Module, path: str | os.PathLike, meta: dict[str, Any] | None = None) -> Path:
    """Write a VertexNet / EdgeNet as ``path.safetensors`` + ``path.json`` (``save_tensors``); returns the stem."""
    model = getattr(model, "module", model)
    header = {"format": FORMAT, "kind": model_kind(model), "config": to_dict(model.conf), "meta": meta or {}}
    return save_tensors(state_dict(model), header, path)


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
