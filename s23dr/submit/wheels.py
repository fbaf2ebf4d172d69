"""``packages/``: the wheels of every runtime dependency but torch, for the target interpreter.

``pip download --only-binary=:all:`` resolves the submission repo's ``requirements.txt`` (less
torch, which the image brings) with every transitive dependency, for one Python version and a
set of platform tags. The platform matters: pycolmap >= 3.12 ships ``manylinux_2_28`` wheels
only, and for ``manylinux2014`` tags alone pip would fall back to pycolmap 0.6.1, an API this
code does not speak. The leaderboard image is Ubuntu 22.04 (glibc 2.35), so a Linux target gets
every manylinux tag its glibc accepts (``linux_tags``), ``manylinux_2_28`` among them. A
requirement with no wheel for the target stops the build with pip's own words.
"""
from __future__ import annotations

import logging
import platform
import re
import subprocess
import sys
from pathlib import Path

log = logging.getLogger("s23dr.submit")

#: the leaderboard image's C library (Ubuntu 22.04)
TARGET_GLIBC: tuple[int, int] = (2, 35)


class WheelError(RuntimeError):
    """pip found no wheel set for the target; the message says which requirement and target."""


def linux_tags(arch: str = "x86_64", glibc: tuple[int, int] = TARGET_GLIBC) -> tuple[str, ...]:
    """The platform tags a Linux of ``glibc`` accepts, newest first (PEP 600, and the legacy
    ``manylinux2014`` / ``2010`` / ``1`` names)."""
    major, minor = glibc
    tags = [f"manylinux_{major}_{m}_{arch}" for m in range(minor, 4, -1)]
    legacy = {17: "manylinux2014", 12: "manylinux2010", 5: "manylinux1"}
    tags += [f"{name}_{arch}" for m, name in legacy.items() if m <= minor]
    return tuple(tags) + (f"linux_{arch}",)


def default_platforms() -> tuple[str, ...] | None:
    """The target platforms when none is given: the leaderboard's Linux tags on a Linux machine
    (of this machine's architecture); None (this interpreter's own) elsewhere."""
    if sys.platform.startswith("linux"):
        return linux_tags(platform.machine() or "x86_64")
    return None


def without_torch(requirements: Path, dest: Path) -> Path:
    """A copy of ``requirements`` without the torch line (the image brings its own)."""
    lines = [l for l in requirements.read_text().splitlines()
             if not re.match(r"^\s*torch\b", l.split("#", 1)[0])]
    dest.write_text("\n".join(lines) + "\n")
    return dest


def download(requirements: Path, out: Path, python_version: str | None = None,
             platforms: tuple[str, ...] | None = None) -> list[Path]:
    """Download the wheels of ``requirements`` (less torch) into ``out``; the wheel files.

    ``python_version`` "3.10" (default: this interpreter's); ``platforms`` pip platform tags
    (default ``default_platforms()``). Raises ``WheelError`` when pip finds no wheel set.
    """
    out.mkdir(parents=True, exist_ok=True)
    version = python_version or f"{sys.version_info.major}.{sys.version_info.minor}"
    if not re.fullmatch(r"3\.\d+", version):
        raise WheelError(f"--python-version {version!r}: expected 3.N")
    platforms = platforms if platforms is not None else default_platforms()
    reqs = without_torch(requirements, out / ".requirements-without-torch.txt")
    cmd = [sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--dest", str(out),
           "--disable-pip-version-check", "--no-input", "--progress-bar", "off",
           "--python-version", version, "--implementation", "cp", "-r", str(reqs)]
    for tag in platforms or ():
        cmd += ["--platform", tag]
    tags = (f"platform tag {platforms[0]}" if len(platforms) == 1 else
            f"{len(platforms)} platform tags {platforms[0]} .. {platforms[-1]}") if platforms else "this machine's platform"
    where = f"Python {version}, {tags}"
    log.info("downloading the runtime wheels for %s into %s", where, out)
    proc = subprocess.run(cmd, capture_output=True, text=True)
    reqs.unlink()
    if proc.returncode != 0:
        lines = [l.strip() for l in proc.stderr.splitlines() if l.strip()]
        why = next((l for l in lines if "No matching distribution" in l or "Could not find a version" in l),
                   lines[-1] if lines else f"pip exited {proc.returncode}")
        raise WheelError(f"no wheel set for {where}: {why}")
    wheels = sorted(out.glob("*.whl"))
    log.info("%d wheels, %.1f MB: %s", len(wheels), sum(w.stat().st_size for w in wheels) / 1e6,
             ", ".join(w.name.split("-")[0] + " " + w.name.split("-")[1] for w in wheels))
    return wheels
