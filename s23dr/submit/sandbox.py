"""What the leaderboard does to the process it runs: ``connect()`` refused, a fresh ``HOME``,
a kill at the time limit.

The harness (``huggingface/competitions``' ``evaluate.py``) starts ``python script.py`` through
a shell in the snapshot folder with ``LD_PRELOAD`` of its ``socket-kit.so``, whose ``connect()``
always fails with ``ENETDOWN``, waits ``time_limit`` seconds and then kills it (SIGKILL: no
handler runs). ``guard()`` gives the same refusal here: the shim built from ``socket_kit.c``
with the system C compiler, or, where there is none, a Python-level guard (a ``sitecustomize``
that replaces ``socket.socket.connect``; it cannot stop a connect made from C). Both log each
attempt to ``S23DR_CONNECT_LOG`` so the report can say whether the entry tried the network.
"""
from __future__ import annotations

import os
import shlex
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

SHIM_SOURCE = Path(__file__).with_name("socket_kit.c")
CONNECT_LOG_ENV = "S23DR_CONNECT_LOG"

_PY_GUARD = '''"""s23dr.submit check: connect() refused at the Python level (no C compiler for the shim)."""
import errno as _errno
import os as _os
import socket as _socket


def _note(address):
    path = _os.environ.get("{env}")
    if path:
        with open(path, "a") as f:
            f.write("%s %s\\n" % (getattr(address, "__class__", type(address)).__name__, address))


def _connect(self, address):
    _note(address)
    raise OSError(_errno.ENETDOWN, "Network is down")


def _connect_ex(self, address):
    _note(address)
    return _errno.ENETDOWN


_socket.socket.connect = _connect
_socket.socket.connect_ex = _connect_ex
'''.replace("{env}", CONNECT_LOG_ENV)


@dataclass(frozen=True)
class Guard:
    """How ``connect()`` is refused: ``kind`` "shim" (``LD_PRELOAD``) or "python"; ``env`` to add."""

    kind: str
    env: dict[str, str]
    detail: str

    def describe(self) -> str:
        return {"shim": "the harness's LD_PRELOAD shim (connect() -> ENETDOWN, every socket family)",
                "python": "a Python-level guard (socket.socket.connect -> ENETDOWN; connects from C are not "
                          "stopped)"}[self.kind] + f": {self.detail}"


def build_shim(folder: Path) -> Path | None:
    """``socket_kit.so`` built in ``folder`` with the system C compiler; None when there is none
    or it fails."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        return None
    out = folder / "socket-kit.so"
    proc = subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(out), str(SHIM_SOURCE)],
                          capture_output=True, text=True)
    return out if proc.returncode == 0 and out.is_file() else None


def guard(folder: Path, kind: str = "auto") -> Guard:
    """The refusal of every ``connect()`` for a process started with ``Guard.env`` (``kind``:
    "shim", "python", or "auto": the shim where it builds)."""
    folder.mkdir(parents=True, exist_ok=True)
    if kind in ("auto", "shim"):
        shim = build_shim(folder)
        if shim is not None:
            return Guard("shim", {"LD_PRELOAD": str(shim)}, f"{shim} built from {SHIM_SOURCE.name}")
        if kind == "shim":
            raise RuntimeError("cannot build the LD_PRELOAD shim: no working C compiler (cc, gcc, clang)")
    site = folder / "pyguard"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(_PY_GUARD)
    return Guard("python", {"PYTHONPATH": str(site)}, f"{site / 'sitecustomize.py'}")


def connect_attempts(log: Path) -> list[str]:
    """The attempts the guard logged (one line each)."""
    return log.read_text().splitlines() if log.is_file() else []


@dataclass(frozen=True)
class Finished:
    """How the process ended."""

    returncode: int | None  # None: killed at the time limit
    seconds: float
    killed: bool


def run_as_harness(python: str, cwd: Path, env: dict[str, str], time_limit: float, log: Path) -> Finished:
    """``python script.py`` in ``cwd`` through a shell, as the harness starts it; SIGKILL of its
    whole process group at ``time_limit`` (the harness kills the process; its workers go with it
    here so nothing outlives the rehearsal). stdout and stderr go to ``log``."""
    t0 = time.monotonic()
    with open(log, "wb") as out:
        proc = subprocess.Popen(f"{shlex.quote(python)} script.py", cwd=cwd, shell=True, env=env,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            code: int | None = proc.wait(timeout=time_limit)
            killed = False
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            code, killed = None, True
    try:  # workers the entry left behind
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    return Finished(code, time.monotonic() - t0, killed)
