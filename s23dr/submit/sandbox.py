"""What the leaderboard does to the process it runs: the network filter, a fresh ``HOME``, a
kill at the time limit.

The runner (``huggingface/competitions``' ``evaluate.py``) starts ``sandbox python script.py``
(no shell) in the snapshot folder. ``sandbox`` installs a seccomp filter that answers EPERM to
``connect``, ``accept``, ``send(to/msg)``, ``recv(from/msg)``, ``set/getsockopt`` and then execs
the command, so every process the entry starts is under it too. The runner waits
``time_limit`` seconds and then kills it (SIGKILL: no handler runs). ``guard()`` gives the same
here, in this order of preference:

- ``seccomp``: the same filter, installed by ``seccomp.py`` (raw BPF through ``prctl``), where
  the kernel allows it (a probe runs a child under it first). A refused call is answered
  silently, as on the leaderboard, so attempts are not counted;
- ``shim``: only where seccomp cannot be installed, an ``LD_PRELOAD`` shim built from
  ``socket_kit.c`` with the system C compiler, whose ``connect()`` fails with ``ENETDOWN``
  (the runner's earlier guard). It cannot stop a call made without the C library's
  ``connect`` nor any of the other calls;
- ``python``: where there is no C compiler either, a ``sitecustomize`` that replaces
  ``socket.socket.connect``.

The shim and the Python guard log each attempt to ``S23DR_CONNECT_LOG`` so the report can say
whether the entry tried the network.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from . import seccomp

SHIM_SOURCE = Path(__file__).with_name("socket_kit.c")
LAUNCHER = Path(seccomp.__file__)
KINDS: tuple[str, ...] = ("auto", "seccomp", "shim", "python")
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
    """How the network is refused: ``kind`` "seccomp", "shim" (``LD_PRELOAD``) or "python";
    ``env`` to add; ``launcher``: the command words put before ``python script.py``;
    ``fallback``: why a stronger guard could not be used (empty when none was passed over)."""

    kind: str
    env: dict[str, str]
    detail: str
    launcher: tuple[str, ...] = ()
    fallback: str = ""

    @property
    def counts_attempts(self) -> bool:
        return self.kind != "seccomp"

    def describe(self) -> str:
        what = {"seccomp": "the runner's seccomp filter, " + seccomp.describe() + "; attempts are refused "
                           "silently, as on the leaderboard, and not counted",
                "shim": "an LD_PRELOAD shim (connect() -> ENETDOWN, every socket family; a raw system call, "
                        "send/recv and the socket options are not stopped)",
                "python": "a Python-level guard (socket.socket.connect -> ENETDOWN; connects from C are not "
                          "stopped)"}[self.kind]
        return f"guard {self.kind}: {what}: {self.detail}" + (f" [fallback: {self.fallback}]" if self.fallback else "")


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


def guard(folder: Path, kind: str = "auto", launcher_python: str | None = None) -> Guard:
    """The refusal of the network for a process started with ``Guard.launcher`` and ``Guard.env``
    (``kind``: one of ``KINDS``; "auto" takes the strongest that works here). ``launcher_python``
    runs the seccomp launcher (default: this interpreter; it needs only the standard library)."""
    if kind not in KINDS:
        raise ValueError(f"guard {kind!r}: expected one of {', '.join(KINDS)}")
    folder.mkdir(parents=True, exist_ok=True)
    passed_over = []
    if kind in ("auto", "seccomp"):
        why = seccomp.probe()
        if why is None:
            py = launcher_python or sys.executable
            return Guard("seccomp", {}, f"{py} {LAUNCHER}", (py, "-I", str(LAUNCHER), "--"))
        if kind == "seccomp":
            raise RuntimeError(f"cannot install the seccomp filter here: {why}")
        passed_over.append(f"seccomp cannot be installed here ({why})")
    if kind in ("auto", "shim"):
        shim = build_shim(folder)
        if shim is not None:
            return Guard("shim", {"LD_PRELOAD": str(shim)}, f"{shim} built from {SHIM_SOURCE.name}",
                         fallback="; ".join(passed_over))
        if kind == "shim":
            raise RuntimeError("cannot build the LD_PRELOAD shim: no working C compiler (cc, gcc, clang)")
        passed_over.append("no C compiler for the LD_PRELOAD shim")
    site = folder / "pyguard"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(_PY_GUARD)
    return Guard("python", {"PYTHONPATH": str(site)}, f"{site / 'sitecustomize.py'}", fallback="; ".join(passed_over))


def connect_attempts(log: Path) -> list[str]:
    """The attempts the guard logged (one line each)."""
    return log.read_text().splitlines() if log.is_file() else []


@dataclass(frozen=True)
class Finished:
    """How the process ended."""

    returncode: int | None  # None: killed at the time limit
    seconds: float
    killed: bool


def run_as_harness(python: str, cwd: Path, env: dict[str, str], time_limit: float, log: Path,
                   launcher: tuple[str, ...] = ()) -> Finished:
    """``[launcher...] python script.py`` in ``cwd`` (no shell, as the runner starts it); SIGKILL
    of its whole process group at ``time_limit`` (the runner kills the process; its workers go
    with it here so that nothing outlives the rehearsal). stdout and stderr go to ``log``."""
    t0 = time.monotonic()
    with open(log, "wb") as out:
        proc = subprocess.Popen([*launcher, python, "script.py"], cwd=cwd, env=env, stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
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
