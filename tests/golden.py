"""The golden check: the shipped entry's wireframes on a fixed set of synthetic scenes, to the float.

``tests/data/golden_predictions.json`` holds, per scene and method, the vertices and edges the code
gave when it was written (``python -m tests.golden --write``), and a digest of each scene's inputs.
``tests/test_golden.py`` predicts the same scenes again and asks for the very same numbers: a change
meant to keep behaviour (a move, a rename, a speed-up that claims identical outputs) must pass it
unchanged. A change of the entry on purpose rewrites the file with ``--write`` and says so.

The scenes come from the generator (``s23dr.synth.make_row``, deterministic in its seed); the digest
tells a changed generator (or a library that computes the scenes) from a changed pipeline.

"To the float" holds for one numeric environment only: the same scenes drawn and predicted with other
library releases or on a CPU with other vector units (numpy's SIMD dispatch, torch's CPU kernels)
differ in the last bits, and those bits can move a pixel or a threshold decision. The file therefore
records ``environment()`` when written, and the test compares where it matches; elsewhere it skips and
names the difference (rewrite the file there from a trusted commit to use the check on that machine).
"""
from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from s23dr.entry import ABLATION

REPO = Path(__file__).resolve().parents[1]

GOLDEN = Path(__file__).resolve().parent / "data" / "golden_predictions.json"
#: (seed, variant) of the scenes, at ``IMAGE_SIZE``
SCENES: tuple[tuple[int, str], ...] = ((11, "2025"), (12, "2026"), (13, "2025"), (14, "2026"), (15, "2025"),
                                       (16, "2026"))
IMAGE_SIZE = (384, 288)
#: label -> method spec (``methods.method_spec``: NAME or NAME@WEIGHTS_FOLDER)
METHODS: dict[str, str] = {
    "entry": "pointnet-fused-tuned",
    "colmap-ablation": f"pointnet-tuned@{ABLATION}",
    "baseline-tuned": "baseline-tuned",
}


def environment() -> dict[str, str]:
    """The releases and CPU dispatch that decide the last bits of the scenes and the predictions."""
    import cv2
    import PIL
    import pycolmap
    import scipy
    import torch
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as features

    simd = ",".join(k for k in ("AVX2", "FMA3", "AVX512F", "AVX512_SKX", "AVX512_ICL", "AVX512_SPR") if features.get(k))
    return {"numpy": np.__version__, "numpy_simd": simd, "scipy": scipy.__version__, "opencv": cv2.__version__,
            "pillow": PIL.__version__, "pycolmap": pycolmap.__version__, "torch": torch.__version__,
            "torch_cpu": torch.backends.cpu.get_cpu_capability()}


def row_digest(row: dict[str, Any]) -> str:
    """SHA-256 over a row's arrays and image bytes, in key order (what the pipeline reads)."""
    h = hashlib.sha256()
    for key in sorted(row):
        value = row[key]
        values = value if isinstance(value, list) else [value]
        h.update(key.encode())
        for v in values:
            if hasattr(v, "tobytes") and not hasattr(v, "mode"):
                h.update(np.ascontiguousarray(v).tobytes())
            elif hasattr(v, "mode"):  # a PIL image
                h.update(np.asarray(v).tobytes())
            elif isinstance(v, bytes):
                h.update(v)
            else:
                h.update(repr(v).encode())
    return h.hexdigest()


def predictions() -> dict[str, Any]:
    """Digest and wireframe of every (scene, method), as ``GOLDEN`` stores them."""
    from s23dr.methods import method_spec
    from s23dr.sample import Scene
    from s23dr.synth import make_row

    methods = {label: method_spec(spec) for label, spec in METHODS.items()}
    out: dict[str, Any] = {}
    for seed, variant in SCENES:
        row = make_row(seed, variant=variant, image_size=IMAGE_SIZE)
        scene = Scene.from_row(row)
        entry: dict[str, Any] = {"digest": row_digest(row)}
        for label, method in methods.items():
            w = method.predict(scene)
            entry[label] = {"vertices": np.asarray(w.vertices, np.float64).tolist(),
                            "edges": np.asarray(w.edges, np.int64).tolist()}
        out[f"{variant}-{seed}"] = entry
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", action="store_true", help=f"(re)write {GOLDEN.name} from this code")
    a = ap.parse_args(argv)
    got = predictions()
    if a.write:
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(json.dumps({"image_size": IMAGE_SIZE, "methods": {k: v.replace(str(REPO) + "/", "") for k, v in METHODS.items()},
                                     "environment": environment(), "scenes": got}, indent=0) + "\n")
        print(f"wrote {GOLDEN}")
    else:
        print(json.dumps({k: {m: len(v[m]["vertices"]) for m in METHODS} for k, v in got.items()}, indent=1))


if __name__ == "__main__":
    main()
