"""The runner's network filter as ``s23dr.submit.seccomp`` installs it: a real filter in the
kernel, probed from child processes started under the launcher."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from s23dr.submit import seccomp

LAUNCHER = Path(seccomp.__file__)

pytestmark = pytest.mark.skipif(seccomp.probe() is not None,
                                reason=f"the kernel refuses a seccomp filter here: {seccomp.probe()}")

#: a child that makes the calls itself: connect as a raw system call (ctypes ``syscall()``,
#: not libc's ``connect``), send/recv/sendmsg/recvmsg and the socket options on a socketpair,
#: and a pipe write (which the filter leaves alone); prints {call: errno or 0}
PROBE = textwrap.dedent("""
    import ctypes, errno, json, os, socket, struct, sys
    libc = ctypes.CDLL(None, use_errno=True)
    def raw(nr, *args):
        ctypes.set_errno(0)
        r = libc.syscall(ctypes.c_long(nr), *args)
        return 0 if r >= 0 else ctypes.get_errno()
    def py(fn):
        try:
            fn()
            return 0
        except OSError as e:
            return e.errno
    nr = json.loads(sys.argv[1])
    out = {}
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    addr = struct.pack("=HH4s8x", socket.AF_INET, socket.htons(9), socket.inet_aton("127.0.0.1"))
    out["connect (raw syscall)"] = raw(nr["connect"], ctypes.c_long(s.fileno()), ctypes.c_char_p(addr),
                                       ctypes.c_long(len(addr)))
    a, b = socket.socketpair()
    out["send"] = py(lambda: a.send(b"x"))
    out["recv"] = py(lambda: b.recv(1))
    out["sendmsg"] = py(lambda: a.sendmsg([b"x"]))
    out["recvmsg"] = py(lambda: b.recvmsg(1))
    out["setsockopt"] = py(lambda: a.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096))
    out["getsockopt"] = py(lambda: a.getsockopt(socket.SOL_SOCKET, socket.SO_TYPE))
    r, w = os.pipe()
    out["pipe write"] = py(lambda: os.write(w, b"y"))
    out["pipe read"] = 0 if os.read(r, 1) == b"y" else -1
    print(json.dumps(out))
""")
REFUSED = ("connect (raw syscall)", "send", "recv", "sendmsg", "recvmsg", "setsockopt", "getsockopt")


def _probe(cmd_prefix: list[str]) -> dict[str, int]:
    proc = subprocess.run([*cmd_prefix, sys.executable, "-I", "-c", PROBE, json.dumps(seccomp.syscall_numbers())],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_without_the_filter_every_call_goes_through():
    """The probe itself: outside the launcher nothing is EPERM (the connect is refused by the
    closed port, ECONNREFUSED, not by a filter)."""
    got = _probe([])
    assert got["connect (raw syscall)"] != 1 and all(got[k] == 0 for k in got if k != "connect (raw syscall)"), got


def test_a_child_under_the_launcher_gets_eperm_for_the_runners_calls():
    got = _probe([sys.executable, "-I", str(LAUNCHER), "--"])
    assert {k: got[k] for k in REFUSED} == {k: 1 for k in REFUSED}, got  # errno 1 = EPERM
    assert got["pipe write"] == 0 and got["pipe read"] == 0


def test_the_filter_survives_exec_of_a_grandchild():
    """The launcher execs a shell, the shell starts a new Python (fork + exec): the grandchild is
    under the same filter and cannot take it off (a second ``prctl`` only adds filters)."""
    shell = ["/bin/sh", "-c", 'exec "$0" "$@"']
    got = _probe([sys.executable, "-I", str(LAUNCHER), "--", *shell])
    assert {k: got[k] for k in REFUSED} == {k: 1 for k in REFUSED}, got
    nested = subprocess.run([sys.executable, "-I", str(LAUNCHER), "--", "/bin/sh", "-c",
                             f"{sys.executable} -I -c 'import json, socket; a, b = socket.socketpair(); "
                             f"print(json.dumps(a.send(b\"x\")))' ; echo exit=$?"],
                            capture_output=True, text=True, timeout=60)
    assert "PermissionError: [Errno 1] Operation not permitted" in nested.stderr and "exit=1" in nested.stdout


def test_the_program_is_the_runners_list():
    nums = seccomp.syscall_numbers("x86_64")
    assert list(nums) == ["connect", "accept", "send", "sendto", "sendmsg", "recv", "recvfrom", "recvmsg",
                          "setsockopt", "getsockopt"]
    assert nums["send"] == nums["sendto"] == 44 and nums["recv"] == nums["recvfrom"] == 45
    code = seccomp.program("x86_64")
    assert len(code) % 8 == 0 and len(code) // 8 == 4 + 2 + 8 + 2  # arch, x32, 8 distinct calls, 2 returns


def test_the_launcher_says_why_it_cannot_run_a_command():
    proc = subprocess.run([sys.executable, "-I", str(LAUNCHER), "--", "/nonexistent/prog"], capture_output=True,
                          text=True, timeout=30)
    assert proc.returncode == 127 and "cannot run /nonexistent/prog" in proc.stderr
