"""Run a command under the seccomp restrictions a systemd unit declares.

    python tests/unit_sandbox.py UNIT_FILE -- COMMAND [ARGS...]

Without a running systemd (CI, containers) the tests cannot start the units
themselves, so this applies what systemd 252 would apply from the unit's
``[Service]`` section, with libseccomp through ctypes, then execs COMMAND:

- ``NoNewPrivileges=yes`` (prctl PR_SET_NO_NEW_PRIVS; libseccomp also sets it);
- ``SystemCallFilter=@set ...``: an allow-list of the sets' system calls
  (expanded with ``systemd-analyze syscall-filter``), every other call failing
  with ``SystemCallErrorNumber=`` (EPERM);
- ``RestrictAddressFamilies=AF_...``: socket() with any other family fails
  with EAFNOSUPPORT;
- ``MemoryDenyWriteExecute=yes``: as systemd's seccomp rules (src/shared/
  seccomp-util.c, seccomp_memory_deny_write_execute): mmap with both
  PROT_WRITE and PROT_EXEC, mprotect/pkey_mprotect adding PROT_EXEC, and
  shmat with SHM_EXEC fail with EPERM.

Only these; file-system, device and namespace options need a service manager.
"""

from __future__ import annotations

import ctypes
import errno
import functools
import os
import socket
import subprocess
import sys

SCMP_ACT_ALLOW = 0x7FFF0000
SCMP_CMP_EQ = 4
SCMP_CMP_GE = 5
SCMP_CMP_MASKED_EQ = 7
PROT_WRITE, PROT_EXEC = 0x2, 0x4
SHM_EXEC = 0o100000
PR_SET_NO_NEW_PRIVS = 38
AF_MAX = 46  # linux/socket.h (6.x)


def SCMP_ACT_ERRNO(e: int) -> int:
    return 0x00050000 | (e & 0xFFFF)


class ArgCmp(ctypes.Structure):
    _fields_ = [("arg", ctypes.c_uint), ("op", ctypes.c_int), ("datum_a", ctypes.c_uint64), ("datum_b", ctypes.c_uint64)]


@functools.lru_cache(maxsize=1)
def libseccomp() -> ctypes.CDLL:
    lib = ctypes.CDLL("libseccomp.so.2", use_errno=True)
    lib.seccomp_init.restype = ctypes.c_void_p
    lib.seccomp_init.argtypes = [ctypes.c_uint32]
    lib.seccomp_rule_add_array.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int, ctypes.c_uint, ctypes.POINTER(ArgCmp)]
    lib.seccomp_syscall_resolve_name.argtypes = [ctypes.c_char_p]
    lib.seccomp_load.argtypes = [ctypes.c_void_p]
    lib.seccomp_release.argtypes = [ctypes.c_void_p]
    return lib


def available() -> str | None:
    """None if the sandbox can be applied here, else the reason it cannot."""
    try:
        libseccomp()
    except OSError as e:
        return f"libseccomp.so.2 not loadable: {e}"
    try:
        subprocess.run(["systemd-analyze", "syscall-filter", "@default"], capture_output=True, check=True, timeout=30)
    except (OSError, subprocess.CalledProcessError) as e:
        return f"systemd-analyze syscall-filter unavailable: {e}"
    return None


def service_settings(unit_file: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    section = None
    for line in open(unit_file, encoding="utf-8"):
        line = line.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        if section == "Service":
            k, _, v = line.partition("=")
            out.setdefault(k.strip(), []).append(v.strip())
    return out


def expand(names: list[str], seen: set[str] | None = None) -> set[str]:
    """System call names in the given sets/names (recursively)."""
    seen = set() if seen is None else seen
    calls: set[str] = set()
    for n in names:
        if not n.startswith("@"):
            calls.add(n)
            continue
        if n in seen:
            continue
        seen.add(n)
        text = subprocess.run(["systemd-analyze", "syscall-filter", n], capture_output=True, text=True, check=True).stdout
        members = [l.strip() for l in text.splitlines()[1:] if l.strip() and not l.strip().startswith("#")]
        calls |= expand(members, seen)
    return calls


def _rule(lib, ctx, action: int, name: str, *cmps: tuple[int, int, int, int]) -> None:
    nr = lib.seccomp_syscall_resolve_name(name.encode())
    if nr < 0:
        return  # not a system call on this architecture
    arr = (ArgCmp * max(1, len(cmps)))(*[ArgCmp(*c) for c in cmps])
    rc = lib.seccomp_rule_add_array(ctx, action, nr, len(cmps), arr)
    if rc < 0:
        raise OSError(-rc, f"seccomp_rule_add({name})")


def _load(lib, ctx) -> None:
    rc = lib.seccomp_load(ctx)
    lib.seccomp_release(ctx)
    if rc < 0:
        raise OSError(-rc, "seccomp_load")


def apply(settings: dict[str, list[str]]) -> None:
    lib = libseccomp()
    if settings.get("NoNewPrivileges", ["no"])[-1] == "yes":
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "PR_SET_NO_NEW_PRIVS")
    err = getattr(errno, settings.get("SystemCallErrorNumber", ["EPERM"])[-1])
    allow: set[str] | None = None
    if "SystemCallFilter" in settings:
        names: list[str] = []
        for v in settings["SystemCallFilter"]:
            assert not v.startswith("~"), "deny-lists are not emulated"
            names += v.split()
        allow = expand(names)
    if "RestrictAddressFamilies" in settings:
        allowed = {getattr(socket, f) for v in settings["RestrictAddressFamilies"] for f in v.split()}
        ctx = lib.seccomp_init(SCMP_ACT_ALLOW)
        for af in range(AF_MAX):
            if af not in allowed:
                _rule(lib, ctx, SCMP_ACT_ERRNO(errno.EAFNOSUPPORT), "socket", (0, SCMP_CMP_EQ, af, 0))
        _rule(lib, ctx, SCMP_ACT_ERRNO(errno.EAFNOSUPPORT), "socket", (0, SCMP_CMP_GE, AF_MAX, 0))
        _load(lib, ctx)
    if settings.get("MemoryDenyWriteExecute", ["no"])[-1] == "yes":
        ctx = lib.seccomp_init(SCMP_ACT_ALLOW)
        wx = PROT_WRITE | PROT_EXEC
        for call in ("mmap", "mmap2"):
            _rule(lib, ctx, SCMP_ACT_ERRNO(errno.EPERM), call, (2, SCMP_CMP_MASKED_EQ, wx, wx))
        for call in ("mprotect", "pkey_mprotect"):
            _rule(lib, ctx, SCMP_ACT_ERRNO(errno.EPERM), call, (2, SCMP_CMP_MASKED_EQ, PROT_EXEC, PROT_EXEC))
        _rule(lib, ctx, SCMP_ACT_ERRNO(errno.EPERM), "shmat", (2, SCMP_CMP_MASKED_EQ, SHM_EXEC, SHM_EXEC))
        _load(lib, ctx)
    if allow is not None:
        # Last: loading a filter needs seccomp(2)/prctl(2), which the allow-list may refuse.
        ctx = lib.seccomp_init(SCMP_ACT_ERRNO(err))
        for call in sorted(allow):
            _rule(lib, ctx, SCMP_ACT_ALLOW, call)
        _load(lib, ctx)


def main(argv: list[str]) -> int:
    if len(argv) < 3 or argv[1] != "--":
        print(__doc__, file=sys.stderr)
        return 2
    settings = service_settings(argv[0])
    cmd = argv[2:]
    apply(settings)
    os.execv(cmd[0], cmd)
    return 127


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
