"""A bare interpreter like the leaderboard image's, fresh for every rehearsal.

The image is Python 3.10 with conda's PyTorch; nothing says the rest of what the entry imports
is there. ``fresh(python)`` gives an environment that holds ``BARE`` (torch, numpy, pandas,
pyarrow, pillow, huggingface_hub) and nothing else the entry needs:

- a *base* virtual environment with those packages, made once per interpreter and cached
  (``~/.cache/s23dr/bare/``, or under ``S23DR_CACHE``): torch is the pin of this checkout's
  ``requirements.txt``;
- per rehearsal, a new virtual environment on top of it (a ``.pth`` file puts the base's
  site-packages after its own), so what the entry installs from ``packages/`` lands in the new
  one and the base stays bare for the next rehearsal.
"""
from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

log = logging.getLogger("s23dr.submit")

REPO = Path(__file__).resolve().parents[2]
#: what the leaderboard image is known to hold (docs/hoho_format.md §4)
BARE: tuple[str, ...] = ("torch", "numpy", "pandas", "pyarrow", "pillow", "huggingface_hub")
CACHE_ENV = "S23DR_CACHE"


def cache_root() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "s23dr") / "bare"


def _run(cmd: list[str], what: str) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
        raise RuntimeError(f"{what} failed ({' '.join(cmd[:4])} ...):\n{tail}")
    return proc.stdout


def _venv_python(venv: Path) -> Path:
    return venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def _site_packages(python: Path) -> str:
    return _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                "asking the site-packages folder").strip()


def torch_requirement(requirements: Path = REPO / "requirements.txt") -> str:
    """The torch line of this checkout's requirements (``torch==2.13.0``), else ``torch``."""
    for line in requirements.read_text().splitlines():
        if re.match(r"^\s*torch\b", line.split("#", 1)[0]):
            return line.split("#", 1)[0].strip()
    return "torch"


def base(python: str | None = None, packages: tuple[str, ...] = BARE) -> Path:
    """The cached base environment of ``python`` (default: this interpreter) with ``packages``."""
    python = python or sys.executable
    info = json.loads(_run([python, "-c", "import json, platform, sys; print(json.dumps("
                            "[platform.python_version(), sys.platform, platform.machine()]))"],
                           f"running {python}"))
    tag = "" if packages == BARE else "-" + "-".join(sorted(packages))
    folder = cache_root() / f"py{info[0]}-{info[1]}-{info[2]}{tag}"
    done = folder / "DONE"
    if done.is_file():
        return folder
    log.info("making the bare base environment %s from %s: %s", folder, python, ", ".join(packages))
    _run([python, "-m", "venv", "--clear", str(folder)], "making the base venv")
    pkgs = [torch_requirement() if p == "torch" else p for p in packages]
    _run([str(_venv_python(folder)), "-m", "pip", "install", "--disable-pip-version-check", "--quiet", *pkgs],
         "installing the bare packages")
    done.write_text(json.dumps({"python": info, "packages": pkgs}))
    return folder


def fresh(workdir: Path, python: str | None = None, packages: tuple[str, ...] = BARE) -> Path:
    """A new environment in ``workdir/venv`` over the bare base (of ``packages``); its interpreter."""
    root = base(python, packages)
    venv = workdir / "venv"
    _run([str(_venv_python(root)), "-m", "venv", "--clear", str(venv)], "making the rehearsal venv")
    py = _venv_python(venv)
    site = Path(_site_packages(py))
    (site / "_s23dr_bare_base.pth").write_text(_site_packages(_venv_python(root)) + "\n")
    return py
