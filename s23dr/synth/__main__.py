"""Command line: generate synthetic HoHo scenes and write them as tar shards.

    python -m s23dr.synth --out DIR --scenes N --seed S --variant {2025,2026}
                          [--image-size W H] [--shard-size K] [--workers J]

Scene ``k`` uses seed ``S * 1_000_003 + k`` (``s23dr.synth.scene_seed``) and order id
``synth{variant}_{seed:010d}``, so any scene can be regenerated alone and the shards do not
depend on ``--workers``. ``--image-size`` defaults to ``SynthConfig.default_image_size``
(512x384, half the real resolution; the real sizes are 1024x765 for 2025 and 768x576 for
2026). Shards are written by ``s23dr.data.write_shards``.
"""
from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
from functools import partial
from pathlib import Path
from typing import Iterator

from .config import SynthConfig
from .scene import VARIANTS, make_row

log = logging.getLogger("s23dr.synth")


def _row(k: int, seed: int, variant: str, image_size: tuple[int, int] | None, cfg: SynthConfig) -> dict:
    from . import scene_seed

    return make_row(scene_seed(seed, k), variant, image_size, cfg)


def iter_rows(n_scenes: int, seed: int = 0, variant: str = "2025", image_size: tuple[int, int] | None = None,
              workers: int = 1, cfg: SynthConfig = SynthConfig(), progress: bool = True) -> Iterator[dict]:
    """Rows of scenes ``0..n_scenes-1`` in order, computed by ``workers`` processes."""
    from tqdm import tqdm

    fn = partial(_row, seed=seed, variant=variant, image_size=image_size, cfg=cfg)
    bar = tqdm(total=n_scenes, desc=f"synth {variant}", unit="scene", disable=not progress)
    try:
        if workers <= 1:
            for k in range(n_scenes):
                yield fn(k)
                bar.update()
        else:
            with mp.get_context("fork").Pool(workers) as pool:
                for row in pool.imap(fn, range(n_scenes), chunksize=1):
                    yield row
                    bar.update()
    finally:
        bar.close()


def generate(out_dir: str | Path, n_scenes: int, seed: int = 0, variant: str = "2025",
             image_size: tuple[int, int] | None = None, shard_size: int = 64, workers: int = 1,
             cfg: SynthConfig = SynthConfig(), progress: bool = True) -> list[Path]:
    """Generate ``n_scenes`` scenes and write them to ``out_dir`` as shards; returns the shard paths."""
    from ..data import write_shards

    size = image_size or cfg.default_image_size
    log.info("generating %d %s scenes (seed %d, %dx%d, %d workers) into %s", n_scenes, variant, seed,
             size[0], size[1], workers, out_dir)
    rows = iter_rows(n_scenes, seed, variant, image_size, workers, cfg, progress)
    return write_shards(rows, out_dir, shard_size, prefix=f"synth{variant}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m s23dr.synth", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, type=Path, help="output folder for the .tar shards")
    p.add_argument("--scenes", type=int, default=16, help="number of scenes")
    p.add_argument("--seed", type=int, default=0, help="run seed (scene k uses seed*1_000_003 + k)")
    p.add_argument("--variant", choices=VARIANTS, default="2025", help="2025: Y-down, binary COLMAP; 2026: Y-up, text")
    p.add_argument("--image-size", type=int, nargs=2, metavar=("W", "H"), default=None,
                   help=f"rendered size (default {SynthConfig().default_image_size[0]}x"
                        f"{SynthConfig().default_image_size[1]}; real: 1024 765 / 768 576)")
    p.add_argument("--shard-size", type=int, default=64, help="scenes per shard")
    p.add_argument("--workers", type=int, default=1, help="processes")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    paths = generate(args.out, args.scenes, args.seed, args.variant,
                     tuple(args.image_size) if args.image_size else None, args.shard_size, args.workers)
    manifest = write_manifest(args.out, vars(args) | {"out": str(args.out), "shards": [p.name for p in paths]})
    log.info("done: %d shards; %s", len(paths), manifest)


MANIFEST = "synth_manifest.json"


def write_manifest(out_dir: str | Path, settings: dict) -> Path:
    """``OUT/synth_manifest.json``: the command's settings, the code version and the library versions that made
    the shards (the data readers take only shard and parquet files, so it travels beside them unread)."""
    import json

    from ..provenance import code_version, library_versions

    path = Path(out_dir) / MANIFEST
    path.write_text(json.dumps({"settings": settings, "code_version": code_version(),
                                "libraries": library_versions()}, indent=1))
    return path


if __name__ == "__main__":
    main()
