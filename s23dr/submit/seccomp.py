"""The leaderboard runner's network sandbox: a seccomp filter that answers EPERM to the socket
calls that move data, then ``exec`` of the command.

    python -m s23dr.submit.seccomp -- CMD ARGS...      (or: python s23dr/submit/seccomp.py -- ...)

The runner (``huggingface/competitions``' ``sandbox.c``, libseccomp) starts ``python script.py``
under a filter whose default action is ALLOW and which answers ``EPERM`` to ``connect``,
``accept``, ``send``, ``sendto``, ``sendmsg``, ``recv``, ``recvfrom``, ``recvmsg``,
``setsockopt`` and ``getsockopt``; ``socket``, ``bind`` and ``listen`` stay allowed (CUDA needs
them). This module writes the same filter as raw classic BPF and installs it with
``prctl(PR_SET_NO_NEW_PRIVS)`` and ``prctl(PR_SET_SECCOMP, SECCOMP_MODE_FILTER)`` through ctypes:
no compiler and no libseccomp. The kernel keeps a filter across ``fork``, ``clone`` and
``execve`` and no process can remove it, so every worker and every program the command starts
is under it, as on the leaderboard.

How each listed name maps to a system call (``SYSCALLS``):

- on x86_64 ``send`` and ``recv`` are not system calls: the C library's ``send(fd, buf, n, f)``
  is ``sendto(fd, buf, n, f, NULL, 0)`` and ``recv`` is ``recvfrom(..., NULL, NULL)``, so they
  are refused through ``sendto`` / ``recvfrom``, as libseccomp does (it resolves the two names to
  no x86_64 number). The others are their own calls: ``connect`` 42, ``accept`` 43, ``sendto``
  44, ``recvfrom`` 45, ``sendmsg`` 46, ``recvmsg`` 47, ``setsockopt`` 54, ``getsockopt`` 55;
- on aarch64 (the generic table) the same holds: ``accept`` 202, ``connect`` 203, ``sendto``
  206, ``recvfrom`` 207, ``setsockopt`` 208, ``getsockopt`` 209, ``sendmsg`` 211, ``recvmsg``
  212;
- not in the runner's list, so allowed here too: ``accept4``, ``sendmmsg``, ``recvmmsg``, and
  ``read`` / ``write`` on a socket (a pipe is never touched).

The filter checks the architecture word of every call first. A call made through another ABI of
the machine (i386 or x32 on an x86_64 kernel, which number their calls differently) kills the
process, as libseccomp's default for a foreign architecture does; without that check the i386
``socketcall`` would slip past the filter.

This file imports only the standard library so that it can run as a plain script by any
interpreter.
"""
from __future__ import annotations

import ctypes
import errno
import os
import platform
import struct
import sys

#: the runner's list, in its order
RUNNER_NAMES: tuple[str, ...] = ("connect", "accept", "send", "sendto", "sendmsg", "recv", "recvfrom",
                                 "recvmsg", "setsockopt", "getsockopt")
#: ``send`` / ``recv`` are library calls on both architectures: the call that implements each
ALIASES: dict[str, str] = {"send": "sendto", "recv": "recvfrom"}
#: machine -> (AUDIT_ARCH_* of the native ABI, name -> system call number)
SYSCALLS: dict[str, tuple[int, dict[str, int]]] = {
    "x86_64": (0xC000003E, {"connect": 42, "accept": 43, "sendto": 44, "recvfrom": 45, "sendmsg": 46,
                            "recvmsg": 47, "setsockopt": 54, "getsockopt": 55}),
    "aarch64": (0xC00000B7, {"accept": 202, "connect": 203, "sendto": 206, "recvfrom": 207,
                             "setsockopt": 208, "getsockopt": 209, "sendmsg": 211, "recvmsg": 212}),
}
MACHINE_ALIASES: dict[str, str] = {"amd64": "x86_64", "arm64": "aarch64"}
#: x86_64's x32 ABI: its calls carry the native architecture word and this bit in the number
X32_SYSCALL_BIT = 0x40000000

# <linux/filter.h>, <linux/seccomp.h>, <linux/prctl.h>
BPF_LD_W_ABS = 0x20
BPF_JEQ_K = 0x15
BPF_JGE_K = 0x35
BPF_RET_K = 0x06
SECCOMP_RET_KILL_PROCESS = 0x80000000
SECCOMP_RET_ERRNO = 0x00050000
SECCOMP_RET_ALLOW = 0x7FFF0000
OFFSET_NR, OFFSET_ARCH = 0, 4  # struct seccomp_data
PR_SET_NO_NEW_PRIVS = 38
PR_SET_SECCOMP = 22
SECCOMP_MODE_FILTER = 2

class SeccompError(OSError):
    """The filter cannot be installed here (not Linux, an unknown machine, or the kernel refused)."""


def machine() -> str:
    """This machine's architecture as ``SYSCALLS`` names it."""
    m = platform.machine().lower()
    return MACHINE_ALIASES.get(m, m)


def syscall_numbers(arch: str | None = None) -> dict[str, int]:
    """The runner's names -> the numbers refused on ``arch`` (``send`` / ``recv`` as ``ALIASES``)."""
    arch = arch or machine()
    if arch not in SYSCALLS:
        raise SeccompError(f"no system call table for machine {arch!r} (known: {', '.join(SYSCALLS)})")
    table = SYSCALLS[arch][1]
    return {name: table[ALIASES.get(name, name)] for name in RUNNER_NAMES}


def _insn(code: int, jt: int, jf: int, k: int) -> bytes:
    return struct.pack("=HBBI", code, jt, jf, k)


def program(arch: str | None = None, answer: int = errno.EPERM) -> bytes:
    """The filter as ``struct sock_filter`` records: the architecture check, then one jump per
    refused number to ``ERRNO(answer)``, else ALLOW."""
    arch = arch or machine()
    audit_arch = SYSCALLS[arch][0] if arch in SYSCALLS else None
    numbers = sorted(set(syscall_numbers(arch).values()))
    head = [_insn(BPF_LD_W_ABS, 0, 0, OFFSET_ARCH),
            _insn(BPF_JEQ_K, 1, 0, audit_arch),
            _insn(BPF_RET_K, 0, 0, SECCOMP_RET_KILL_PROCESS),
            _insn(BPF_LD_W_ABS, 0, 0, OFFSET_NR)]
    if arch == "x86_64":
        head += [_insn(BPF_JGE_K, 0, 1, X32_SYSCALL_BIT), _insn(BPF_RET_K, 0, 0, SECCOMP_RET_KILL_PROCESS)]
    # jump i (of n) lands on the ERRNO return, which follows the n jumps and the ALLOW return
    jumps = [_insn(BPF_JEQ_K, len(numbers) - i, 0, nr) for i, nr in enumerate(numbers)]
    tail = [_insn(BPF_RET_K, 0, 0, SECCOMP_RET_ALLOW), _insn(BPF_RET_K, 0, 0, SECCOMP_RET_ERRNO | (answer & 0xFFFF))]
    return b"".join(head + jumps + tail)


class _SockFprog(ctypes.Structure):
    _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.c_void_p)]


def install(arch: str | None = None) -> None:
    """Put this process (and all it starts from now on) under the filter; ``SeccompError`` if
    the kernel refuses. It cannot be undone."""
    if not sys.platform.startswith("linux"):
        raise SeccompError(f"seccomp is Linux-only (this is {sys.platform})")
    code = program(arch)
    buf = ctypes.create_string_buffer(code, len(code))
    prog = _SockFprog(len(code) // 8, ctypes.cast(buf, ctypes.c_void_p))
    libc = ctypes.CDLL(None, use_errno=True)
    prctl = libc.prctl
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    if prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
        e = ctypes.get_errno()
        raise SeccompError(e, f"prctl(PR_SET_NO_NEW_PRIVS) failed: {os.strerror(e)}")
    if prctl(PR_SET_SECCOMP, SECCOMP_MODE_FILTER, ctypes.addressof(prog), 0, 0) != 0:
        e = ctypes.get_errno()
        raise SeccompError(e, f"prctl(PR_SET_SECCOMP, SECCOMP_MODE_FILTER) failed: {os.strerror(e)}")


def describe(arch: str | None = None) -> str:
    """One line: what the filter refuses on ``arch``."""
    arch = arch or machine()
    nums = syscall_numbers(arch)
    return ("EPERM for " + ", ".join(f"{n} {nums[n]}" + (f" (={ALIASES[n]})" if n in ALIASES else "")
                                     for n in RUNNER_NAMES)
            + f" on {arch}; default allow; inherited by every child and across exec")


def probe() -> str | None:
    """None when the filter can be installed here and does its work (a child process under it
    fails to send on a socketpair with EPERM); else why not."""
    if not sys.platform.startswith("linux"):
        return f"seccomp is Linux-only (this is {sys.platform})"
    if machine() not in SYSCALLS:
        return f"no system call table for machine {machine()!r}"
    import subprocess

    code = ("import errno, socket, sys\n"
            "a, b = socket.socketpair()\n"
            "try:\n    a.send(b'x')\nexcept OSError as e:\n    sys.exit(0 if e.errno == errno.EPERM else 4)\n"
            "sys.exit(5)\n")
    proc = subprocess.run([sys.executable, "-I", os.path.abspath(__file__), "--", sys.executable, "-I", "-c", code],
                          capture_output=True, text=True)
    if proc.returncode == 0:
        return None
    if proc.returncode == 5:
        return "the filter was installed but a send on a socketpair still went through"
    return (proc.stderr.strip().splitlines() or [f"the probe exited {proc.returncode}"])[-1]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--describe"]:
        print("seccomp filter: " + describe())
        return 0
    if argv[:1] == ["--"]:
        argv = argv[1:]
    if not argv:
        print("usage: python -m s23dr.submit.seccomp [--describe] -- CMD ARGS...", file=sys.stderr)
        return 2
    try:
        install()
    except SeccompError as exc:
        print(f"s23dr.submit.seccomp: cannot install the filter: {exc}", file=sys.stderr)
        return 126
    try:
        os.execvp(argv[0], argv)
    except OSError as exc:
        print(f"s23dr.submit.seccomp: cannot run {argv[0]}: {exc.strerror}", file=sys.stderr)
        return 127


if __name__ == "__main__":
    sys.exit(main())
