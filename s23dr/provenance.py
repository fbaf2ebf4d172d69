"""Where a result came from: the code's git version and the versions of the libraries that shape the numbers.

The retrain recipe writes both into ``recipe.json``; the generator into each data folder's
``synth_manifest.json``, so that two generations of the same command can be told apart when the
unpinned libraries (numpy, scipy, OpenCV, pycolmap, Pillow) change what they compute.
"""
from __future__ import annotations

import platform
import subprocess
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: the distributions whose versions are recorded (those the generator and the pipeline compute with)
LIBRARIES: tuple[str, ...] = ("numpy", "scipy", "opencv-python-headless", "pycolmap", "pillow", "torch",
                              "webdataset", "datasets")


def code_version() -> dict[str, str | None]:
    """``git describe`` and the commit of the code, when it is a git checkout."""
    def git(*args: str) -> str | None:
        try:
            return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10,
                                  check=True).stdout.strip() or None
        except (OSError, subprocess.SubprocessError):
            return None

    return {"describe": git("describe", "--always", "--dirty", "--tags"), "commit": git("rev-parse", "HEAD")}


def library_versions(names: tuple[str, ...] = LIBRARIES) -> dict[str, str | None]:
    """Installed version of each distribution (``None``: not installed), and the Python's."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out
