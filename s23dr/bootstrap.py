"""The entry's own packages, in an image that may lack them: checked before any is imported.

The leaderboard runs ``python script.py`` in its own image (Python 3.10 with PyTorch; nothing
says pycolmap, opencv, webdataset, datasets, safetensors or scipy are there), under a seccomp
filter that refuses ``connect``, ``send``/``recv`` and the socket options. So ``script.py`` calls ``ensure()`` first, before it imports
anything that is not in the standard library:

- each package of ``RUNTIME`` is looked up without importing it (``importlib.util.find_spec``)
  and its version read from its metadata; one that is missing or older than the floor of the
  repo's ``requirements.txt`` is *wanted*;
- where the repo has ``packages/`` (``python -m s23dr.submit build --wheels``), the wanted
  packages are installed from it with ``pip install --no-index --find-links packages/``: no
  network, and the log says what was installed;
- what is still wanted after that is named in one line with the command that makes the
  wheels. The ``REQUIRED`` packages stop the run (nothing can be read or predicted without
  them); the others only take away the methods that need them (torch: the PointNet entry,
  which then falls back to the tuned baseline, as ``script.py`` logs).

This module imports nothing outside the standard library.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import logging
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("s23dr.bootstrap")

REPO = Path(__file__).resolve().parents[1]
#: where ``s23dr.submit build --wheels`` puts the wheels of a submission repo
PACKAGES = REPO / "packages"

#: the packages the entry imports: distribution name -> module name
RUNTIME: dict[str, str] = {
    "numpy": "numpy", "scipy": "scipy", "pillow": "PIL", "pyarrow": "pyarrow",
    "opencv-python-headless": "cv2", "pycolmap": "pycolmap", "webdataset": "webdataset",
    "datasets": "datasets", "huggingface-hub": "huggingface_hub", "tqdm": "tqdm",
    "safetensors": "safetensors", "torch": "torch",
}
#: without these nothing is read or predicted; without the others, some methods are unavailable
REQUIRED: frozenset[str] = frozenset(RUNTIME) - {"safetensors", "torch"}
#: the distributions a module may be installed as (``cv2`` also comes as ``opencv-python``)
ALTERNATIVES: dict[str, tuple[str, ...]] = {
    "opencv-python-headless": ("opencv-python-headless", "opencv-python", "opencv-contrib-python",
                               "opencv-contrib-python-headless"),
    "pillow": ("pillow", "Pillow"),
    "huggingface-hub": ("huggingface-hub", "huggingface_hub"),
}

_FLOOR = re.compile(r"^\s*([A-Za-z0-9_.-]+)\s*(?:==|>=)\s*([0-9][0-9.]*)")


@dataclass(frozen=True)
class Wanted:
    """A runtime package that is missing (``have`` None) or older than ``floor``."""

    dist: str
    have: str | None
    floor: str | None

    def __str__(self) -> str:
        if self.have is None:
            return self.dist
        return f"{self.dist} {self.have} (< {self.floor})"

    @property
    def requirement(self) -> str:
        return f"{self.dist}>={self.floor}" if self.floor else self.dist


def floors(requirements: Path = REPO / "requirements.txt") -> dict[str, str]:
    """``name>=x`` / ``name==x`` floors of a requirements file (lower-case names)."""
    out: dict[str, str] = {}
    if requirements.is_file():
        for line in requirements.read_text().splitlines():
            m = _FLOOR.match(line.split("#", 1)[0])
            if m:
                out[m[1].lower().replace("_", "-")] = m[2]
    return out


def _version_tuple(text: str) -> tuple[int, ...]:
    return tuple(int(p) for p in re.findall(r"\d+", text.split("+")[0])[:3])


def installed_version(dist: str) -> str | None:
    """The version of the first installed distribution of ``dist``'s alternatives, or None."""
    for name in ALTERNATIVES.get(dist, (dist,)):
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return None


def importable(module: str) -> bool:
    """Whether ``module`` can be imported, found without importing it."""
    if module in sys.modules:
        return sys.modules[module] is not None
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def wanted(dists: list[str] | None = None, requirements: Path = REPO / "requirements.txt") -> list[Wanted]:
    """The runtime packages that are missing or too old, without importing any of them."""
    need = floors(requirements)
    out = []
    for dist in dists or list(RUNTIME):
        if not importable(RUNTIME[dist]):
            out.append(Wanted(dist, None, need.get(dist)))
            continue
        have, floor = installed_version(dist), need.get(dist)
        if have and floor and dist != "torch" and _version_tuple(have) < _version_tuple(floor):
            out.append(Wanted(dist, have, floor))
    return out


def wheels_for(dist: str, folder: Path = PACKAGES) -> list[Path]:
    """The wheels of ``dist`` in ``folder`` (names normalised as pip does)."""
    key = re.sub(r"[-_.]+", "_", dist).lower()
    return sorted(p for p in folder.glob("*.whl") if re.sub(r"[-_.]+", "_", p.name.split("-")[0]).lower() == key)


def install(missing: list[Wanted], folder: Path = PACKAGES) -> list[Wanted]:
    """``pip install --no-index --find-links folder`` the wanted packages that have a wheel there;
    returns those installed."""
    have = [w for w in missing if wheels_for(w.dist, folder)]
    if not have:
        return []
    cmd = [sys.executable, "-m", "pip", "install", "--no-index", "--find-links", str(folder),
           "--disable-pip-version-check", "--no-input", "--quiet", *(w.requirement for w in have)]
    log.info("installing %s from %s (pip --no-index: no network)", ", ".join(map(str, have)), folder)
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = " | ".join(proc.stderr.strip().splitlines()[-3:])
        log.error("pip could not install %s from %s: %s", ", ".join(w.dist for w in have), folder, tail)
        return []
    importlib.invalidate_caches()
    return have


def ensure(folder: Path = PACKAGES) -> list[str]:
    """Check the runtime packages and install the wanted ones from ``folder``; returns the
    distributions still unavailable. Raises ``SystemExit(3)`` when a ``REQUIRED`` one is."""
    missing = wanted()
    if not missing:
        return []
    if folder.is_dir():
        install(missing, folder)
        missing = wanted([w.dist for w in missing])
    if not missing:
        return []
    names = ", ".join(map(str, missing))
    where = (f"{folder} has no wheel for them" if folder.is_dir() else f"this repo has no {folder.name}/ folder")
    hard = [w for w in missing if w.dist in REQUIRED]
    if hard:
        log.error("missing packages: %s (%s); build the submission repo with its wheels: python -m s23dr.submit "
                  "build --out DIR --wheels, or pip install them", names, where)
        raise SystemExit(3)
    log.warning("missing packages: %s (%s); the methods that need them are unavailable%s", names, where,
                " (torch is never in packages/: the leaderboard image brings its own)"
                if any(w.dist == "torch" for w in missing) else "")
    return [w.dist for w in missing]
