"""VertexNet offset error and accuracy on held-out patches, for several test-time rotation counts.

    python benchmarks/vertex_tta.py --data data/patches/vertex --weights vertex_net --rotations 1 2 4 8

The patches are the tail ``--val-fraction`` of ``--data`` (the split ``train.py --val-fraction``
holds out), resampled deterministically to the net's ``n_points``; predictions go through
``PointNetPipeline.vertex_outputs``, the code inference uses.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.pointnet.patches import Patches  # noqa: E402
from s23dr.pointnet.predict import PipelineConfig, PointNetPipeline  # noqa: E402
from s23dr.training.data import PatchDataset, split_tail  # noqa: E402


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="vertex patch shards")
    ap.add_argument("--weights", default="vertex_net")
    ap.add_argument("--val-fraction", type=float, default=0.1)
    ap.add_argument("--rotations", type=int, nargs="+", default=[1, 2, 4, 8])
    args = ap.parse_args()
    pipes = {n: PointNetPipeline(PipelineConfig(vertex_weights=args.weights, tta_rotations=n, device="cpu"))
             for n in args.rotations}
    net = pipes[args.rotations[0]].vertex_net
    _, val = split_tail(PatchDataset(args.data, "vertex", net.conf.n_points), args.val_fraction)
    batch = val[list(range(len(val)))]
    patches = Patches(batch["points"].numpy(), batch["mask"].sum(dim=1).numpy())
    pos = batch["is_vertex"].numpy() > 0.5
    target = batch["offset"].numpy()
    print(f"{len(val)} val patches ({int(pos.sum())} true vertices); no offset: "
          f"{np.linalg.norm(target[pos], axis=1).mean():.4f} m")
    for n, pipe in pipes.items():
        offset, logit = pipe.vertex_outputs(net, patches)
        err = np.linalg.norm(offset[pos] - target[pos], axis=1).mean()
        acc = ((logit > 0) == pos).mean()
        print(f"{n} rotation(s): offset error {err:.4f} m, accuracy {acc:.4f}")


if __name__ == "__main__":
    main()
