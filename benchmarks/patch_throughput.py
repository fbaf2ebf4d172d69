"""Patch generation speed per core, bytes per patch, the projection to a full data set, and training memory.

    python benchmarks/patch_throughput.py --data data/val25 --limit 12 [--scenes-projected 25000]
    python benchmarks/patch_throughput.py --memory 30000   # anonymous memory: mapped vs loaded patch shards

The first form runs the shipped recipe's two patch steps (``RECIPES["colmap"]``, the
``cpu`` config's points per patch; edge patches over the shipped ``weights/vertex_net``) in this
process with one worker and one thread, and reports CPU seconds per scene and per patch, bytes
per patch on disk and, scaled linearly, CPU hours and disk for ``--scenes-projected`` scenes.
The second writes ``--memory`` synthetic edge patches (256 points, 10 channels) and reads one
shuffled epoch of batches from them in a fresh process, once memory-mapped (``train.open_shards``)
and once loaded (``train.load_shards``), reporting the anonymous memory after the epoch
(``RssAnon``: what the process holds itself), the file pages it maps (``RssFile``: page cache,
shared and reclaimable) and the peak resident set (``VmHWM``).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def throughput(data: str, split: str | None, limit: int, projected: int) -> dict:
    import torch

    from s23dr.training import retrain
    from s23dr.training.recipe import RECIPES
    from s23dr.training.dataset_gen import generate, summarize_folder

    torch.set_num_threads(1)
    settings = retrain.Settings(RECIPES["colmap"], retrain.Sources(data, split))
    out: dict = {"data": data, "split": split, "scenes": limit, "config": settings.recipe.config}
    with tempfile.TemporaryDirectory() as tmp:
        run = retrain.Run(settings, Path(tmp), progress=False)
        for kind in ("vertex", "edge"):
            cfg = retrain._gen_config(run, kind)
            if kind == "edge":
                from dataclasses import replace

                cfg = replace(cfg, vertex_weights="vertex_net")  # the shipped VertexNet
            folder = Path(tmp) / kind
            c0, t0 = time.process_time(), time.perf_counter()
            generate(data, folder, (kind,), cfg, workers=1, progress=False, split=split, limit=limit)
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
            s = summarize_folder(folder)
            size = sum(p.stat().st_size for p in folder.rglob("*.safetensors"))
            n, scenes = s["n_patches"], s["scenes"]
            out[kind] = {"patches": n, "scenes": scenes, "cpu_s": cpu, "wall_s": wall,
                         "cpu_s_per_scene": cpu / scenes, "patches_per_cpu_s": n / cpu, "bytes_per_patch": size / n,
                         "points_per_patch": cfg.n_points,
                         "projected_cpu_hours": projected * cpu / scenes / 3600,
                         "projected_gb": projected * size / scenes / 1e9}
    out["scenes_projected"] = projected
    return out


def _epoch_peak(folder: str, mapped: bool) -> dict:
    """Child process: one shuffled epoch of 128-patch batches; memory in MB."""
    import torch

    from s23dr.training.data import PatchDataset, load_shards

    torch.set_num_threads(1)

    def status() -> dict[str, int]:
        rows = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines())
        return {k: int(rows[k].split()[0]) for k in ("VmHWM", "RssAnon", "RssFile")}

    before = status()
    ds = PatchDataset(folder if mapped else load_shards(folder, "edge"), "edge", train=True)
    t0 = time.perf_counter()
    perm = torch.randperm(len(ds))
    for i in range(0, len(ds) - 127, 128):
        ds[perm[i:i + 128]]
    after = status()
    return {"mapped": mapped, "patches": len(ds), "epoch_s": time.perf_counter() - t0,
            "rss_anon_mb": after["RssAnon"] / 1024, "rss_file_mb": after["RssFile"] / 1024,
            "rss_anon_mb_at_start": before["RssAnon"] / 1024, "peak_rss_mb": after["VmHWM"] / 1024}


def memory(n: int) -> dict:
    import torch

    from s23dr.training.data import synthetic_patches, write_shards

    with tempfile.TemporaryDirectory() as tmp:
        chunk = 5000
        for k, start in enumerate(range(0, n, chunk)):
            part = synthetic_patches("edge", min(chunk, n - start), 256, seed=k)
            part["points"] = torch.cat([part["points"], torch.rand(*part["points"].shape[:2], 4)], dim=-1)
            write_shards(part, Path(tmp) / f"part{k:03d}", shard_size=chunk)
        size = sum(p.stat().st_size for p in Path(tmp).rglob("*.safetensors"))
        res = {"patches": n, "bytes_on_disk": size}
        for mapped in (True, False):
            code = (f"import json, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import patch_throughput as m; "
                    f"print(json.dumps(m._epoch_peak({tmp!r}, {mapped})))")
            got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
            res["mapped" if mapped else "loaded"] = json.loads(got.stdout.strip().splitlines()[-1])
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", help="source with GT (folder, glob)")
    from s23dr.data import add_members_arg

    add_members_arg(ap)
    ap.add_argument("--split")
    ap.add_argument("--limit", type=int, default=12, help="scenes to time")
    ap.add_argument("--scenes-projected", type=int, default=25000)
    ap.add_argument("--memory", type=int, help="synthetic edge patches for the memory comparison")
    a = ap.parse_args()
    if a.data:
        print(json.dumps(throughput(a.data, a.split, a.limit, a.scenes_projected), indent=1))
    if a.memory:
        print(json.dumps(memory(a.memory), indent=1))


if __name__ == "__main__":
    main()
