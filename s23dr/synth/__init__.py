"""Procedural HoHo-format scenes: houses -> cameras -> renders -> COLMAP -> canonical row.

``make_row(seed, variant, image_size, cfg)`` returns one row exactly as a decoded hub row
(``docs/hoho_format.md`` §1); ``generate(out_dir, n_scenes, seed, variant, ...)`` writes many
as shards. ``python -m s23dr.synth --help`` is the command line.
"""
from __future__ import annotations

from .config import SynthConfig
from .scene import SynthScene, make_row, make_scene

__all__ = ["SynthConfig", "SynthScene", "make_row", "make_scene", "generate", "scene_seed"]


def scene_seed(seed: int, k: int) -> int:
    """Seed of scene ``k`` of a run started with ``seed``."""
    return int(seed) * 1_000_003 + int(k)


def generate(out_dir, n_scenes: int, seed: int = 0, variant: str = "2025",
             image_size: tuple[int, int] | None = None, shard_size: int = 64, workers: int = 1,
             cfg: SynthConfig = SynthConfig(), progress: bool = True):
    """Generate ``n_scenes`` rows (scene k from ``scene_seed(seed, k)``) and write them as shards."""
    from .__main__ import generate as _generate

    return _generate(out_dir, n_scenes, seed, variant, image_size, shard_size, workers, cfg, progress)
