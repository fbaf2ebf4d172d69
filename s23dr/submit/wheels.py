"""``packages/``: the wheels of every runtime dependency but torch, for the target interpreter.

``pip download --only-binary=:all:`` resolves the submission repo's ``requirements.txt`` (less
torch, which the image brings) with every transitive dependency, for one Python version and a
set of platform tags. The platform matters: pycolmap >= 3.12 ships ``manylinux_2_28`` wheels
only, and for ``manylinux2014`` tags alone pip would fall back to pycolmap 0.6.1, an API this
code does not speak. The leaderboard image is Ubuntu 22.04 (glibc 2.35), so a Linux target gets
every manylinux tag its glibc accepts (``linux_tags``), ``manylinux_2_28`` among them. A
requirement with no wheel for the target stops the build with pip's own words.

pip evaluates the environment markers of a requirement (``exceptiongroup; python_version <
"3.11"``) for the interpreter that runs it, not for ``--python-version``. So ``closure`` walks
the wheels' own ``Requires-Dist`` with every marker evaluated for the target
(``target_environment``), downloads what is missing (pinned to what is already there) until
nothing is, and drops the wheels that only the building interpreter's markers asked for.
``prove`` then installs ``packages/`` into a fresh environment of the target interpreter that
holds nothing but pip and imports the entry's modules there.
"""
from __future__ import annotations

import email.parser
import json
import logging
import os
import platform
import re
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

try:
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name
    from packaging.version import Version
except ModuleNotFoundError:  # pip always carries its own copy
    from pip._vendor.packaging.requirements import Requirement  # type: ignore[no-redef]
    from pip._vendor.packaging.utils import canonicalize_name  # type: ignore[no-redef]
    from pip._vendor.packaging.version import Version  # type: ignore[no-redef]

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


def target_environment(version: str, platforms: tuple[str, ...] | None,
                       full_version: str | None = None) -> dict[str, str]:
    """The PEP 508 marker environment of a CPython ``version`` on ``platforms`` (pip tags; None:
    this machine). ``full_version``: the target's own (``3.10.13``) where known."""
    env = {"implementation_name": "cpython", "platform_python_implementation": "CPython",
           "python_version": version, "python_full_version": full_version or f"{version}.0",
           "implementation_version": full_version or f"{version}.0", "os_name": "posix",
           "sys_platform": sys.platform, "platform_system": platform.system(),
           "platform_machine": platform.machine(), "platform_release": "", "platform_version": ""}
    tag = (platforms or ("",))[0]
    if tag.startswith(("manylinux", "musllinux", "linux")):
        env.update(sys_platform="linux", platform_system="Linux",
                   platform_machine=re.sub(r"^(manylinux\d*|musllinux)(_\d+_\d+)?_|^linux_", "", tag))
    elif tag.startswith("macosx"):
        env.update(sys_platform="darwin", platform_system="Darwin", platform_machine=tag.rsplit("_", 1)[-1])
    elif tag.startswith("win"):
        env.update(sys_platform="win32", platform_system="Windows", os_name="nt",
                   platform_machine={"win_amd64": "AMD64", "win32": "x86", "win_arm64": "ARM64"}.get(tag, tag))
    return env


@dataclass(frozen=True)
class Wheel:
    """A wheel file: its distribution (canonical name), version and ``Requires-Dist`` lines."""

    path: Path
    name: str
    version: str
    requires: tuple[str, ...]


def read_wheel(path: Path) -> Wheel:
    """The name, version and requirements a wheel's ``*.dist-info/METADATA`` says."""
    with zipfile.ZipFile(path) as z:
        meta = next(n for n in z.namelist() if n.count("/") == 1 and n.endswith(".dist-info/METADATA"))
        msg = email.parser.Parser().parsestr(z.read(meta).decode("utf-8", "replace"), headersonly=True)
    return Wheel(path, canonicalize_name(msg["Name"]), msg["Version"], tuple(msg.get_all("Requires-Dist") or ()))


def _applies(req: Requirement, env: dict[str, str], extras: set[str]) -> bool:
    if req.marker is None:
        return True
    return any(req.marker.evaluate({**env, "extra": e}) for e in (extras or {""}))


def missing_and_needed(roots: list[Requirement], wheels: list[Wheel],
                       env: dict[str, str]) -> tuple[list[Requirement], set[str]]:
    """Walk the requirements from ``roots`` through ``wheels`` with markers evaluated for ``env``:
    the requirements no wheel satisfies, and the distributions reached."""
    by_name = {w.name: w for w in wheels}
    extras: dict[str, set[str]] = {}
    todo = [r for r in roots if _applies(r, env, set())]
    missing: list[Requirement] = []
    reached: set[str] = set()
    while todo:
        req = todo.pop()
        name = canonicalize_name(req.name)
        wheel = by_name.get(name)
        if wheel is None or (req.specifier and not req.specifier.contains(Version(wheel.version), prereleases=True)):
            missing.append(req)
            continue
        new_extras = set(req.extras) - extras.get(name, set())
        if name in reached and not new_extras:
            continue
        extras.setdefault(name, set()).update(req.extras)
        reached.add(name)
        for line in wheel.requires:
            dep = Requirement(line)
            if _applies(dep, env, extras[name]):
                todo.append(dep)
    return missing, reached


def download(requirements: Path, out: Path, python_version: str | None = None,
             platforms: tuple[str, ...] | None = None) -> list[Path]:
    """Download the wheels of ``requirements`` (less torch) and of their whole dependency closure
    for the target into ``out``; the wheel files.

    ``python_version`` "3.10" (default: this interpreter's); ``platforms`` pip platform tags
    (default ``default_platforms()``). Raises ``WheelError`` when pip finds no wheel set.
    """
    out.mkdir(parents=True, exist_ok=True)
    version = python_version or f"{sys.version_info.major}.{sys.version_info.minor}"
    if not re.fullmatch(r"3\.\d+", version):
        raise WheelError(f"--python-version {version!r}: expected 3.N")
    platforms = platforms if platforms is not None else default_platforms()
    reqs = without_torch(requirements, out / ".requirements-without-torch.txt")
    tags = (f"platform tag {platforms[0]}" if len(platforms) == 1 else
            f"{len(platforms)} platform tags {platforms[0]} .. {platforms[-1]}") if platforms else "this machine's platform"
    where = f"Python {version}, {tags}"
    log.info("downloading the runtime wheels for %s into %s", where, out)
    try:
        _pip_download(["-r", str(reqs)], out, version, platforms, where)
        roots = [Requirement(l.strip()) for l in reqs.read_text().splitlines() if l.strip() and not l.startswith("#")]
    finally:
        reqs.unlink()
    closure(roots, out, version, platforms, where)
    wheels = sorted(out.glob("*.whl"))
    log.info("%d wheels, %.1f MB: %s", len(wheels), sum(w.stat().st_size for w in wheels) / 1e6,
             ", ".join(w.name.split("-")[0] + " " + w.name.split("-")[1] for w in wheels))
    return wheels


def closure(roots: list[Requirement], out: Path, version: str, platforms: tuple[str, ...] | None,
            where: str, rounds: int = 10) -> None:
    """Complete the wheels in ``out`` for the target's markers (see the module docstring)."""
    from .image import find_interpreter

    python = find_interpreter(version)
    full = _full_version(python) if python else None
    env = target_environment(version, platforms, full)
    for _ in range(rounds):
        wheels = [read_wheel(p) for p in sorted(out.glob("*.whl"))]
        missing, reached = missing_and_needed(roots, wheels, env)
        if not missing:
            for w in wheels:
                if w.name not in reached:
                    log.info("dropping %s: only the building interpreter's markers ask for it", w.path.name)
                    w.path.unlink()
            return
        log.info("for %s the wheels also need: %s", where, ", ".join(sorted({str(r) for r in missing})))
        pins = out / ".constraints.txt"
        again = {canonicalize_name(r.name) for r in missing}
        pins.write_text("".join(f"{w.name}=={w.version}\n" for w in wheels if w.name not in again))
        try:
            _pip_download(["-c", str(pins), *[str(_without_marker(r)) for r in missing]], out, version, platforms,
                          where)
        finally:
            pins.unlink()
    raise WheelError(f"the wheels for {where} were not complete after {rounds} rounds of downloads")


def _without_marker(req: Requirement) -> Requirement:
    """``req`` without its marker (evaluated already, for the target; pip would evaluate it again,
    for itself)."""
    return Requirement(str(req).split(";", 1)[0])


def _pip_download(args: list[str], out: Path, version: str, platforms: tuple[str, ...] | None, where: str) -> None:
    cmd = [sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--dest", str(out),
           "--disable-pip-version-check", "--no-input", "--progress-bar", "off",
           "--python-version", version, "--implementation", "cp", *args]
    for tag in platforms or ():
        cmd += ["--platform", tag]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        lines = [l.strip() for l in proc.stderr.splitlines() if l.strip()]
        why = next((l for l in lines if "No matching distribution" in l or "Could not find a version" in l),
                   lines[-1] if lines else f"pip exited {proc.returncode}")
        raise WheelError(f"no wheel set for {where}: {why}")


def _full_version(python: str) -> str | None:
    proc = subprocess.run([python, "-c", "import platform; print(platform.python_version())"],
                          capture_output=True, text=True)
    return proc.stdout.strip() if proc.returncode == 0 else None


# --------------------------------------------------------------------------- the proof

@dataclass(frozen=True)
class Proof:
    """What ``prove`` found: ``ran`` False when the target interpreter is not on this machine
    (``note`` says so); else the interpreter, what pip installed, and the modules that import
    only with the image's torch."""

    ran: bool
    note: str
    python: str | None = None
    installed: tuple[str, ...] = ()
    need_torch: tuple[str, ...] = ()


IMPORT_ALL = """
import importlib, json, sys, traceback
out = {}
for name in sys.argv[1:]:
    try:
        importlib.import_module(name)
        out[name] = None
    except BaseException as exc:
        missing = getattr(exc, "name", None) if isinstance(exc, ModuleNotFoundError) else None
        out[name] = {"missing": missing, "error": "".join(traceback.format_exception_only(type(exc), exc)).strip()}
print(json.dumps(out))
"""


def prove(repo: Path, modules: list[str] | tuple[str, ...], version: str,
          platforms: tuple[str, ...] | None = None) -> Proof:
    """Install ``repo/packages/`` into a fresh environment of the target Python ``version`` that
    holds nothing but pip (``pip install --no-index --find-links packages/ -r requirements.txt``,
    less torch) and import each of ``modules`` there, in ``repo``. A module that fails only for
    want of torch is fine (the image brings torch); any other failure raises ``WheelError``."""
    from .bare import fresh, installed
    from .image import find_interpreter, image

    target = target_environment(version, platforms if platforms is not None else default_platforms())
    if (target["sys_platform"], target["platform_machine"]) != (sys.platform, platform.machine()):
        note = (f"NOT PROVEN: the target platform ({target['sys_platform']} {target['platform_machine']}) is not this "
                f"machine's, so packages/ cannot be installed here to prove it")
        log.warning("%s", note)
        return Proof(False, note)
    python = find_interpreter(version)
    if python is None:
        note = (f"NOT PROVEN: Python {version}, the target, is not on this machine, so the wheels were not installed "
                f"and the entry's modules not imported under it; install it (e.g. `pyenv install {version}`) and "
                f"build again")
        log.warning("%s", note)
        return Proof(False, note)
    with tempfile.TemporaryDirectory(prefix="s23dr-prove-") as tmp:
        work = Path(tmp)
        py = fresh(work, python, image("minimal"))
        reqs = without_torch(repo / "requirements.txt", work / "requirements.txt")
        before = set(installed(py))
        log.info("proving packages/: pip install --no-index into a fresh Python %s environment (%s)", version, py)
        proc = subprocess.run([str(py), "-m", "pip", "install", "--no-index", "--find-links", str(repo / "packages"),
                               "--disable-pip-version-check", "--no-input", "--quiet", "-r", str(reqs)],
                              capture_output=True, text=True,
                              env={"PATH": "/usr/bin:/bin", "HOME": tmp, "PIP_CONFIG_FILE": os.devnull})
        if proc.returncode != 0:
            lines = [l.strip() for l in proc.stderr.splitlines() if l.strip()]
            why = next((l for l in lines if "No matching distribution" in l), lines[-1] if lines else "")
            raise WheelError(f"packages/ does not install into a fresh Python {version} ({python}) holding only pip: "
                             f"{why}")
        have = installed(py)
        got = tuple(sorted(f"{d} {v}" for d, v in have.items() if d not in before))
        run = subprocess.run([str(py), "-c", IMPORT_ALL, *modules], cwd=repo, capture_output=True, text=True,
                             env={"PATH": "/usr/bin:/bin", "HOME": tmp, "PYTHONDONTWRITEBYTECODE": "1"})
        if run.returncode != 0:
            raise WheelError(f"importing the entry's modules under Python {version} failed: {run.stderr.strip()[-500:]}")
        result = json.loads(run.stdout.strip().splitlines()[-1])
    torch = tuple(sorted(m for m, r in result.items() if r and (r["missing"] or "").split(".")[0] == "torch"))
    bad = {m: r["error"] for m, r in result.items() if r and m not in torch}
    if bad:
        raise WheelError(f"with packages/ installed into a fresh Python {version} holding only pip, "
                         f"{len(bad)} of the entry's modules do not import: "
                         + "; ".join(f"{m}: {e}" for m, e in sorted(bad.items())[:5]))
    note = (f"proven: packages/ installs into a fresh Python {version} ({python}) holding only pip ({len(got)} "
            f"distributions) and {len(result) - len(torch)} of the entry's {len(result)} modules import there; "
            f"{len(torch)} need torch, which the image brings")
    log.info("%s", note)
    return Proof(True, note, python, got, torch)
