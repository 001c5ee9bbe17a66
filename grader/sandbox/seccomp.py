"""A seccomp filter for the grading kernel, through libseccomp (ctypes; in the base image).

Default allow; the calls below fail with EPERM (ENOSYS for ``clone3``, so glibc falls back to
``clone``, whose flags a filter can inspect). They are the calls a notebook needs none of and
an escape needs one of: changing mounts or namespaces, tracing other processes, the kernel
keyring, BPF, loading modules, ``io_uring`` (which bypasses seccomp for its operations), the
new mount API, and internet, packet and vsock sockets (the kernel's only channel is
Jupyter's IPC transport; the network namespace has no interface anyway).
"""
from __future__ import annotations

import ctypes
import errno

SCMP_ACT_ALLOW = 0x7FFF0000
SCMP_CMP_NE, SCMP_CMP_EQ, SCMP_CMP_MASKED_EQ = 1, 4, 7


def SCMP_ACT_ERRNO(e: int) -> int:  # noqa: N802 - libseccomp's macro name
    return 0x00050000 | (e & 0xFFFF)


DENY = (
    "mount", "umount", "umount2", "pivot_root", "chroot", "unshare", "setns",
    "fsopen", "fsconfig", "fsmount", "fspick", "move_mount", "open_tree", "mount_setattr",
    "ptrace", "process_vm_readv", "process_vm_writev", "kcmp", "pidfd_getfd",
    "keyctl", "add_key", "request_key", "bpf", "perf_event_open", "userfaultfd",
    "io_uring_setup", "io_uring_enter", "io_uring_register",
    "init_module", "finit_module", "delete_module", "kexec_load", "kexec_file_load",
    "open_by_handle_at", "name_to_handle_at", "swapon", "swapoff", "reboot", "acct",
    "quotactl", "sethostname", "setdomainname", "iopl", "ioperm", "lookup_dcookie",
    "syslog", "vhangup", "settimeofday", "clock_settime", "clock_adjtime", "adjtimex",
    "nfsservctl", "personality", "uselib", "fanotify_init",
)
# AF_INET, AF_INET6, AF_PACKET, AF_VSOCK (linux/socket.h; literal: `socket` costs the launcher 3 ms)
INET_FAMILIES = (2, 10, 17, 40)
NAMESPACE_FLAGS = (0x00020000, 0x02000000, 0x04000000, 0x08000000, 0x10000000, 0x20000000,
                   0x40000000, 0x00000080)  # NEWNS, CGROUP, UTS, IPC, USER, PID, NET, TIME


class _ArgCmp(ctypes.Structure):
    _fields_ = [("arg", ctypes.c_uint), ("op", ctypes.c_int), ("datum_a", ctypes.c_uint64),
                ("datum_b", ctypes.c_uint64)]


def _lib():
    try:   # the soname first: ctypes.util runs ldconfig (~10 ms a kernel)
        lib = ctypes.CDLL("libseccomp.so.2", use_errno=True)
    except OSError:
        import ctypes.util as cutil

        lib = ctypes.CDLL(cutil.find_library("seccomp") or "libseccomp.so.2", use_errno=True)
    lib.seccomp_init.restype = ctypes.c_void_p
    lib.seccomp_init.argtypes = (ctypes.c_uint32,)
    lib.seccomp_syscall_resolve_name.argtypes = (ctypes.c_char_p,)
    lib.seccomp_rule_add_array.argtypes = (ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int,
                                           ctypes.c_uint, ctypes.POINTER(_ArgCmp))
    lib.seccomp_load.argtypes = (ctypes.c_void_p,)
    lib.seccomp_release.argtypes = (ctypes.c_void_p,)
    return lib


# Without an IPC namespace (the container tier) System V objects and POSIX message queues
# outlive their creator and hold memory no process's RSS shows: a notebook needs none of them.
NO_IPC_NAMESPACE = ("shmget", "msgget", "semget", "mq_open")


def install(extra: tuple[str, ...] = ()) -> str:
    """Load the filter into this process (needs no_new_privs). Returns a one-line status."""
    lib = _lib()
    ctx = lib.seccomp_init(SCMP_ACT_ALLOW)
    if not ctx:
        raise OSError("seccomp_init failed")
    denied = 0
    try:
        def rule(action: int, name: str, *cmps: _ArgCmp) -> bool:
            nr = lib.seccomp_syscall_resolve_name(name.encode())
            if nr < 0:
                return False   # not a call on this architecture
            arr = (_ArgCmp * max(1, len(cmps)))(*cmps)
            rc = lib.seccomp_rule_add_array(ctx, action, nr, len(cmps), arr)
            if rc != 0:
                raise OSError(-rc, f"seccomp rule for {name}: {errno.errorcode.get(-rc, rc)}")
            return True

        eperm = SCMP_ACT_ERRNO(errno.EPERM)
        for name in DENY + tuple(extra):
            denied += rule(eperm, name)
        rule(SCMP_ACT_ERRNO(errno.ENOSYS), "clone3")
        for flag in NAMESPACE_FLAGS:   # clone(flags, ...) that would make a namespace
            rule(eperm, "clone", _ArgCmp(0, SCMP_CMP_MASKED_EQ, flag, flag))
        # (AF_NETLINK stays: zmq's interface lookup needs it; the namespace has no interface)
        for family in INET_FAMILIES:
            rule(SCMP_ACT_ERRNO(errno.EACCES), "socket", _ArgCmp(0, SCMP_CMP_EQ, family, 0))
        # TIOCSTI would push input into a terminal the kernel may share with the grader
        rule(eperm, "ioctl", _ArgCmp(1, SCMP_CMP_EQ, 0x5412, 0))
        rc = lib.seccomp_load(ctx)
        if rc != 0:
            raise OSError(-rc, f"seccomp_load: {errno.errorcode.get(-rc, rc)}")
    finally:
        lib.seccomp_release(ctx)
    return f"seccomp: {denied} calls denied, namespace clones denied, inet sockets denied"
