"""A bare interpreter laid out as an image (``image.py``), fresh for every rehearsal.

``fresh(workdir, python, image)`` gives an environment that holds the image's packages and
nothing else the entry needs:

- a *base* virtual environment of the image, made once per interpreter and image and cached
  (``~/.cache/s23dr/bare/``, or under ``S23DR_CACHE``): the image's requirements installed by
  pip, or for the minimal image nothing but pip (the ``setuptools`` that ``venv`` adds on
  Python < 3.12 is taken out again);
- per rehearsal, a new virtual environment on top of it without a pip of its own (a ``.pth``
  file puts the base's site-packages after its own), so that what the entry installs from
  ``packages/`` lands in the new one and the base stays as the image has it.

Two rehearsals that need the same base at once make it once: the second waits on a lock beside
it (``venv --clear`` by the second would wipe the first's install half-way).
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

from .image import Image, image as image_named

log = logging.getLogger("s23dr.submit")

REPO = Path(__file__).resolve().parents[2]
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


def lean() -> Image:
    """The lean image over this checkout's torch pin."""
    return image_named("lean", torch_requirement())


def interpreter_info(python: str) -> list[str]:
    """``[version, platform, machine]`` of ``python``."""
    return json.loads(_run([python, "-c", "import json, platform, sys; print(json.dumps("
                            "[platform.python_version(), sys.platform, platform.machine()]))"],
                           f"running {python}"))


def base(python: str | None = None, img: Image | None = None) -> Path:
    """The cached base environment of ``python`` (default: this interpreter) laid out as ``img``
    (default: the lean image)."""
    python = python or sys.executable
    img = img or lean()
    info = interpreter_info(python)
    key = hashlib.sha256("\n".join(img.requirements).encode()).hexdigest()[:10]
    folder = cache_root() / f"py{info[0]}-{info[1]}-{info[2]}-{img.name}-{key}"
    done = folder / "DONE"
    if done.is_file():
        return folder
    folder.parent.mkdir(parents=True, exist_ok=True)
    with open(folder.parent / f"{folder.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another rehearsal making the same base: wait for it, then use it
        if not done.is_file():
            _make_base(folder, python, img, info)
    return folder


def _make_base(folder: Path, python: str, img: Image, info: list[str]) -> None:
    done = folder / "DONE"
    log.info("making the base environment %s from %s: %s", folder, python, img.describe())
    _run([python, "-m", "venv", "--clear", str(folder)], "making the base venv")
    py = str(_venv_python(folder))
    if img.requirements:
        _run([py, "-m", "pip", "install", "--disable-pip-version-check", "--quiet", *img.requirements],
             f"installing the packages of the {img.name} image")
    else:
        held = _run([py, "-m", "pip", "list", "--format=freeze", "--disable-pip-version-check"], "listing pip's")
        extra = [l.split("==")[0] for l in held.splitlines() if l and not l.lower().startswith("pip==")]
        if extra:
            _run([py, "-m", "pip", "uninstall", "-y", "--quiet", *extra], "leaving nothing but pip")
    frozen = _run([py, "-m", "pip", "list", "--format=freeze", "--disable-pip-version-check"], "listing the base")
    done.write_text(json.dumps({"python": info, "image": img.name, "requirements": list(img.requirements),
                                "installed": frozen.split()}, indent=1))


def fresh(workdir: Path, python: str | None = None, img: Image | None = None) -> Path:
    """A new environment in ``workdir/venv`` over the base of ``img``; its interpreter."""
    root = base(python, img)
    venv = workdir / "venv"
    _run([str(_venv_python(root)), "-m", "venv", "--clear", "--without-pip", str(venv)],
         "making the rehearsal venv")
    py = _venv_python(venv)
    site = Path(_site_packages(py))
    (site / "_s23dr_bare_base.pth").write_text(_site_packages(_venv_python(root)) + "\n")
    return py


def installed(python: Path) -> dict[str, str]:
    """Distribution name -> version of what ``python`` sees (its own and its base's)."""
    out = _run([str(python), "-c", "import importlib.metadata as m, json; print(json.dumps("
                "{d.metadata['Name']: d.version for d in m.distributions()}))"], "listing the packages")
    return json.loads(out)
