"""One split of a hub dataset to a local folder, for offline work.

``python -m s23dr.data download OWNER/NAME --split validation --out DIR`` fetches the split's
data files (the files ``hub.HubRepo.files_of`` assigns to it, plus the dataset card) with
``huggingface_hub.snapshot_download``: a progress bar per file, resumable, and files already
in ``DIR`` at the same revision are not fetched again. ``DIR`` is then a local source for
every command (``--data DIR``).
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

from .hub import hub_errors, open_repo

log = logging.getLogger("s23dr.data")

CARD = "README.md"


def download(repo_id: str, split: str | None, out: str | os.PathLike, revision: str | None = None,
             token: str | None = None) -> list[Path]:
    """Fetch the data files of ``split`` (the only split when None) into ``out``; their local paths."""
    from huggingface_hub import snapshot_download

    repo = open_repo(repo_id, revision, token)
    split, files = repo.files_of(split)
    patterns = files + ([CARD] if CARD in repo.files else [])
    log.info("%s: %d %s files to %s", repo_id, len(files), split, out)
    with hub_errors(repo_id, revision):
        snapshot_download(repo_id, repo_type="dataset", revision=revision, allow_patterns=patterns,
                          local_dir=str(out), token=repo.token)
    paths = [Path(out) / f for f in files]
    size = sum(p.stat().st_size for p in paths)
    log.info("%s split %s: %d files, %.1f MB in %s; read it with --data %s", repo_id, split, len(paths),
             size / 1e6, out, out)
    return paths
