"""The interpreter images ``check --bare --image NAME`` lays out, and where their interpreters are.

- ``runner``: the leaderboard runner's image as ``runner_image.txt`` lists it (its source is
  named there): Python 3.10, torch 2.4.0, numpy < 2, and the runner's own requirements. Its
  ``#! env`` lines are the environment the image sets (``HOME``, ``HF_HOME``, ...).
- ``minimal``: the strictest base, the runner's interpreter and pip, nothing else; what the
  entry needs must come from the repo's ``packages/``.
- ``lean``: this checkout's torch pin with numpy, pandas, pyarrow, pillow and huggingface_hub
  over any interpreter: the quick base for a rehearsal on this machine's own Python.

Every image runs with the runner image's environment (``runner().environment(home)``): that is
the process the leaderboard starts, whatever its packages.
"""
from __future__ import annotations

import glob
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

RUNNER_IMAGE = Path(__file__).with_name("runner_image.txt")
LEAN: tuple[str, ...] = ("torch", "numpy", "pandas", "pyarrow", "pillow", "huggingface_hub")
NAMES: tuple[str, ...] = ("runner", "minimal", "lean")


class ImageError(RuntimeError):
    """The image cannot be laid out here; the message says why and what to do."""


@dataclass(frozen=True)
class Image:
    """An interpreter image: its name, the Python version it needs (None: any), its pip
    requirements, the environment it sets (``{home}`` templates) and where that was read."""

    name: str
    python: str | None
    requirements: tuple[str, ...]
    env: tuple[tuple[str, str], ...] = ()
    source: str = ""

    def environment(self, home: Path) -> dict[str, str]:
        """The environment variables the image sets, for a process whose ``HOME`` is ``home``."""
        return {k: v.replace("{home}", str(home)) for k, v in self.env}

    def describe(self) -> str:
        shown = ", ".join(self.requirements[:6]) + (f", ... ({len(self.requirements)} in all)"
                                                    if len(self.requirements) > 6 else "")
        what = shown if self.requirements else "nothing but pip"
        return f"image {self.name} (Python {self.python or 'any'}: {what}; from {self.source})"


def read_image(path: Path = RUNNER_IMAGE, name: str = "runner") -> Image:
    """The image a requirements file with ``#! python X.Y`` / ``#! env K=V`` lines describes."""
    python, env, reqs = None, [], []
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if line.startswith("#!"):
            word, _, rest = line[2:].strip().partition(" ")
            if word == "python":
                python = rest.strip()
            elif word == "env" and "=" in rest:
                key, _, value = rest.strip().partition("=")
                env.append((key, value))
            else:
                raise ImageError(f"{path}: unknown directive {line!r} (expected '#! python X.Y' or '#! env K=V')")
            continue
        line = line.split("#", 1)[0].strip()
        if line:
            reqs.append(line)
    if python is None:
        raise ImageError(f"{path} names no interpreter ('#! python X.Y')")
    return Image(name, python, tuple(reqs), tuple(env), str(path.name))


def runner() -> Image:
    return read_image(RUNNER_IMAGE, "runner")


def image(name: str, torch_pin: str = "torch") -> Image:
    """The image called ``name`` (``NAMES``); ``torch_pin`` is the lean image's torch line."""
    base = runner()
    if name == "runner":
        return base
    if name == "minimal":
        return Image("minimal", base.python, (), base.env, f"{base.source}'s interpreter")
    if name == "lean":
        return Image("lean", None, tuple(torch_pin if p == "torch" else p for p in LEAN), base.env,
                     "this checkout's requirements.txt")
    raise ImageError(f"--image {name!r}: expected one of {', '.join(NAMES)}")


def find_interpreter(version: str) -> str | None:
    """A CPython ``version`` ("3.10") on this machine: ``pythonX.Y`` on ``PATH``, else a pyenv
    install (``~/.pyenv/versions/X.Y.*``, ``PYENV_ROOT``), else None."""
    if not re.fullmatch(r"3\.\d+", version):
        raise ImageError(f"Python version {version!r}: expected 3.N")
    found = shutil.which(f"python{version}")
    if found and "/.pyenv/shims/" not in found:  # a shim answers for versions it does not hold
        return found
    roots = [os.environ.get("PYENV_ROOT"), str(Path.home() / ".pyenv"), "/root/.pyenv"]
    for root in [r for r in roots if r]:
        hits = sorted(glob.glob(os.path.join(root, "versions", f"{version}.*", "bin", f"python{version}")),
                      key=_version_key, reverse=True)
        if hits:
            return hits[0]
    return None


def _version_key(path: str) -> tuple[int, ...]:
    m = re.search(r"versions/(\d+)\.(\d+)\.(\d+)", path)
    return tuple(int(x) for x in m.groups()) if m else (0,)
