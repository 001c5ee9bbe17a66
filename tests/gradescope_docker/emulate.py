"""Docker's default confinement without Docker: ``python3 emulate.py COMMAND...`` (as root).

For machines where ``dockerd`` cannot start. Before it execs ``COMMAND`` it gives this process
what root in a Docker-default container has (what Gradescope gives ``run_autograder``):

* a seccomp filter (libseccomp through ctypes) that denies what Docker's default profile
  denies to a container without ``CAP_SYS_ADMIN`` and that the grader's sandbox would need:
  ``unshare``, ``setns``, namespace-creating ``clone`` (``clone3``: ENOSYS, so glibc falls back
  to ``clone``, whose flags a filter can see), ``mount``/``umount2``/``pivot_root``, the new
  mount API, ``keyctl``, ``bpf``, ``perf_event_open``, ``ptrace`` — loaded while we still hold
  ``CAP_SYS_ADMIN``, so without ``no_new_privs`` (Docker does not set it either);
* then ``capsh --drop=…`` removes every capability outside Docker's default set (CapEff =
  CapBnd = ``a80425fb``: chown, dac_override, fowner, fsetid, kill, setgid, setuid, setpcap,
  net_bind_service, net_raw, sys_chroot, mknod, audit_write, setfcap) from the bounding set,
  so root's exec of ``COMMAND`` gets exactly those.

What differs from a real container: the PID, mount, network and IPC namespaces are the host's
(``/proc`` shows the host's processes, loopback is the host's). The test says which of the two
ran.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import shutil
import sys

DOCKER_CAPS = {"cap_chown", "cap_dac_override", "cap_fowner", "cap_fsetid", "cap_kill", "cap_setgid",
               "cap_setuid", "cap_setpcap", "cap_net_bind_service", "cap_net_raw", "cap_sys_chroot",
               "cap_mknod", "cap_audit_write", "cap_setfcap"}
DOCKER_CAP_MASK = 0xA80425FB
ALL_CAPS = ("cap_chown cap_dac_override cap_dac_read_search cap_fowner cap_fsetid cap_kill cap_setgid "
            "cap_setuid cap_setpcap cap_linux_immutable cap_net_bind_service cap_net_broadcast "
            "cap_net_admin cap_net_raw cap_ipc_lock cap_ipc_owner cap_sys_module cap_sys_rawio "
            "cap_sys_chroot cap_sys_ptrace cap_sys_pacct cap_sys_admin cap_sys_boot cap_sys_nice "
            "cap_sys_resource cap_sys_time cap_sys_tty_config cap_mknod cap_lease cap_audit_write "
            "cap_audit_control cap_setfcap cap_mac_override cap_mac_admin cap_syslog cap_wake_alarm "
            "cap_block_suspend cap_audit_read cap_perfmon cap_bpf cap_checkpoint_restore").split()
DENY = ("unshare", "setns", "mount", "umount2", "pivot_root", "fsopen", "fsconfig", "fsmount", "fspick",
        "move_mount", "open_tree", "mount_setattr", "keyctl", "add_key", "request_key", "bpf",
        "perf_event_open", "ptrace", "kexec_load", "init_module", "finit_module", "delete_module")
NAMESPACE_FLAGS = (0x00020000, 0x02000000, 0x04000000, 0x08000000, 0x10000000, 0x20000000,
                   0x40000000, 0x00000080)
SCMP_ACT_ALLOW, SCMP_CMP_MASKED_EQ, SCMP_FLTATR_CTL_NNP = 0x7FFF0000, 7, 3


class _Cmp(ctypes.Structure):
    _fields_ = [("arg", ctypes.c_uint), ("op", ctypes.c_int), ("a", ctypes.c_uint64), ("b", ctypes.c_uint64)]


def load_filter() -> None:
    lib = ctypes.CDLL(ctypes.util.find_library("seccomp") or "libseccomp.so.2", use_errno=True)
    lib.seccomp_init.restype = ctypes.c_void_p
    lib.seccomp_init.argtypes = (ctypes.c_uint32,)
    lib.seccomp_syscall_resolve_name.argtypes = (ctypes.c_char_p,)
    lib.seccomp_rule_add_array.argtypes = (ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int, ctypes.c_uint,
                                           ctypes.POINTER(_Cmp))
    lib.seccomp_load.argtypes = (ctypes.c_void_p,)
    ctx = lib.seccomp_init(SCMP_ACT_ALLOW)
    lib.seccomp_attr_set.argtypes = (ctypes.c_void_p, ctypes.c_int, ctypes.c_uint32)
    lib.seccomp_attr_set(ctx, SCMP_FLTATR_CTL_NNP, 0)   # Docker leaves no_new_privs off

    def rule(action: int, name: str, *cmps: _Cmp) -> None:
        nr = lib.seccomp_syscall_resolve_name(name.encode())
        if nr >= 0:
            arr = (_Cmp * max(1, len(cmps)))(*cmps)
            if lib.seccomp_rule_add_array(ctx, action, nr, len(cmps), arr) != 0:
                raise OSError(f"seccomp rule for {name}")

    eperm = 0x00050000 | errno.EPERM
    for name in DENY:
        rule(eperm, name)
    rule(0x00050000 | errno.ENOSYS, "clone3")
    for flag in NAMESPACE_FLAGS:
        rule(eperm, "clone", _Cmp(0, SCMP_CMP_MASKED_EQ, flag, flag))
    if lib.seccomp_load(ctx) != 0:
        raise OSError("seccomp_load failed")


def main(argv: list[str]) -> int:
    if os.geteuid() != 0:
        sys.exit("emulate.py: needs root (it plays root in a container)")
    capsh = shutil.which("capsh") or "/usr/sbin/capsh"
    drop = [c for c in ALL_CAPS[: int(open("/proc/sys/kernel/cap_last_cap").read()) + 1] if c not in DOCKER_CAPS]
    load_filter()
    os.execv(capsh, [capsh, "--drop=" + ",".join(drop), "--", "-c", 'exec "$0" "$@"', *argv])
    return 127


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
