"""The grading kernel's launcher: builds a world for the kernel, then takes away every power
to change it. Standard library and ctypes only (it runs before anything else).

``python -I -S -c BOOT CONFIG.json -- python -m day4.kernel_boot ...`` (:func:`command`; BOOT
imports this module and calls :func:`main`) is the kernel command the grader gives
jupyter_client. :func:`enter` does the work in-process, so a warm parent that has already
imported everything can fork and call it in the child:

1. **launcher** (the process jupyter_client started; trusted): closes every inherited file
   descriptor, enters new mount, PID, network, IPC and UTS namespaces (plus a user namespace
   when not root), and forks;
2. **init** (PID 1 of the new PID namespace; trusted): builds a new root on a tmpfs that holds
   only the read-only binds the grader listed (the OS, Python, the venv, the course runtime
   ``day4/``, the model assets), the writable binds (the submission's work folder, its state
   and IPC folders), a size-limited private ``/tmp``, a minimal ``/dev`` and a fresh ``/proc``;
   ``pivot_root`` into it, detaches the old root, and forks the kernel. init reaps, forwards
   nothing, and exits with the kernel — at which point the kernel of Linux kills every other
   process of the namespace (double-forked or not). init dies with the launcher
   (``PR_SET_PDEATHSIG``);
3. **kernel**: drops to an unprivileged uid (root: a per-kernel uid that owns nothing; not
   root: a nested user namespace, so it holds no capability over its mount namespace and the
   mounts it inherited are locked), clears every capability set, sets ``no_new_privs``, resource
   limits, and a seccomp filter that denies mount, umount, unshare, setns, ptrace, keyctl,
   bpf, namespace-creating clones and the like; then ``execve``.

Every step writes one line to the grader's status file (a descriptor opened before the
namespaces; the kernel's copy is closed before ``execve``). In strict mode any failed step
ends the launch with exit status 70: the grader then refuses to grade with that line, never
silently downgrades.
"""
from __future__ import annotations

import ctypes
import errno
import json
import os
import resource  # imported now: a kernel uid may not be able to read the interpreter's files
import select
import signal
import stat
import sys

from . import seccomp  # imported now: after pivot_root the grader's files are gone

# --- constants (linux/sched.h, linux/mount.h, linux/prctl.h) ----------------------------
CLONE_NEWNS, CLONE_NEWUTS, CLONE_NEWIPC = 0x00020000, 0x04000000, 0x08000000
CLONE_NEWUSER, CLONE_NEWPID, CLONE_NEWNET = 0x10000000, 0x20000000, 0x40000000
CLONE_NEWCGROUP = 0x02000000
MS_RDONLY, MS_NOSUID, MS_NODEV, MS_NOEXEC = 1, 2, 4, 8
MS_REMOUNT, MS_BIND, MS_REC, MS_PRIVATE = 32, 4096, 16384, 1 << 18
MS_NOATIME, MS_NODIRATIME, MS_RELATIME, MS_STRICTATIME = 1024, 2048, 1 << 21, 1 << 24
MNT_DETACH = 2
PR_SET_PDEATHSIG, PR_SET_DUMPABLE, PR_SET_NO_NEW_PRIVS = 1, 4, 38
PR_CAPBSET_DROP, PR_CAP_AMBIENT, PR_CAP_AMBIENT_CLEAR_ALL = 24, 47, 4
PR_SET_SECUREBITS = 28
_ST_TO_MS = ((2, MS_NOSUID), (4, MS_NODEV), (8, MS_NOEXEC), (1024, MS_NOATIME),
             (2048, MS_NODIRATIME), (4096, MS_RELATIME))
_SYSCALLS = {"x86_64": {"pivot_root": 155, "capset": 126},
             "aarch64": {"pivot_root": 41, "capset": 91}}
DEVICES = ("null", "zero", "full", "random", "urandom")
EXIT_SANDBOX_FAILED = 70
KERNEL_UID_BASE = 2_000_000      # root launches: the kernel's uid is BASE + slot (owns nothing)
KERNEL_UID_SLOTS = 1_000_000_000 # drawn at random: two graders on one machine never share one


def _load(soname: str, name: str) -> ctypes.CDLL:
    """``soname`` directly (no ``ctypes.util``: it imports subprocess and runs ldconfig, ~15 ms
    a launch); ``ctypes.util.find_library(name)`` only where that soname is missing."""
    try:
        return ctypes.CDLL(soname, use_errno=True)
    except OSError:
        import ctypes.util as cutil

        return ctypes.CDLL(cutil.find_library(name) or None, use_errno=True)


_libc = _load("libc.so.6", "c")
_libc.mount.argtypes = (ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_ulong,
                        ctypes.c_char_p)
_libc.umount2.argtypes = (ctypes.c_char_p, ctypes.c_int)
_libc.unshare.argtypes = (ctypes.c_int,)
_libc.prctl.argtypes = (ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong)
_libc.sethostname.argtypes = (ctypes.c_char_p, ctypes.c_size_t)


class SandboxError(RuntimeError):
    pass


def _check(ret: int, what: str) -> None:
    if ret != 0:
        e = ctypes.get_errno()
        raise SandboxError(f"{what}: {os.strerror(e)} (errno {e})")


def _b(s: str | None) -> bytes | None:
    return None if s is None else os.fsencode(s)


def mount(src: str | None, dst: str, flags: int, fstype: str | None = None,
          data: str | None = None) -> None:
    _check(_libc.mount(_b(src), _b(dst), _b(fstype), flags, _b(data)),
           f"mount {src or fstype} on {dst}")


def _syscall(name: str, *args) -> int:
    nr = _SYSCALLS.get(os.uname().machine, {}).get(name)
    if nr is None:
        raise SandboxError(f"{name}: unsupported architecture {os.uname().machine}")
    return _libc.syscall(nr, *args)


class Status:
    """One JSON line per step into the grader's status file (a descriptor, not a path)."""

    def __init__(self, fd: int | None):
        self.fd = fd
        self.steps: list[str] = []

    def write(self, **record) -> None:
        if self.fd is None:
            return
        try:
            os.write(self.fd, (json.dumps(record) + "\n").encode())
        except OSError:
            pass

    def step(self, text: str) -> None:
        self.steps.append(text)

    def close(self) -> None:
        if self.fd is not None:
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = None


# --- step 1: the launcher -------------------------------------------------------------

def _close_inherited_fds(keep: set[int]) -> None:
    """jupyter_client starts kernels with close_fds=False: drop the grader's descriptors."""
    try:
        fds = [int(x) for x in os.listdir("/proc/self/fd")]
    except OSError:
        fds = list(range(3, 1024))
    for fd in fds:
        if fd > 2 and fd not in keep:
            try:
                os.close(fd)
            except OSError:
                pass


def _write_id_maps(uid_inside: int, uid_outside: int, gid_inside: int, gid_outside: int) -> None:
    with open("/proc/self/setgroups", "w") as f:
        f.write("deny")
    with open("/proc/self/uid_map", "w") as f:
        f.write(f"{uid_inside} {uid_outside} 1")
    with open("/proc/self/gid_map", "w") as f:
        f.write(f"{gid_inside} {gid_outside} 1")


def _mount_flags_of(path: str) -> int:
    """The flags a read-only remount must keep (a user namespace may not clear locked ones)."""
    flags = 0
    try:
        st = os.statvfs(path).f_flag
    except OSError:
        return flags
    for st_bit, ms_bit in _ST_TO_MS:
        if st & st_bit:
            flags |= ms_bit
    return flags


def _mkdirs(path: str, mode: int = 0o755) -> None:
    os.makedirs(path, mode=mode, exist_ok=True)


def _touch(path: str) -> None:
    _mkdirs(os.path.dirname(path))
    if not os.path.lexists(path):
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW, 0o644))


def _bind(new_root: str, src: str, *, writable: bool, status: Status) -> None:
    real = os.path.realpath(src)
    if not os.path.exists(real):
        raise SandboxError(f"bind source missing: {src}")
    dst = new_root + real
    if os.path.isdir(real):
        _mkdirs(dst)
    else:
        _touch(dst)
    mount(real, dst, MS_BIND)  # not MS_REC: submounts (e.g. a host tmpfs below) stay out
    flags = MS_REMOUNT | MS_BIND | MS_NOSUID | MS_NODEV | _mount_flags_of(real)
    if not writable:
        flags |= MS_RDONLY
    mount(None, dst, flags)
    if src != real and not os.path.lexists(new_root + os.path.abspath(src)):
        link = new_root + os.path.abspath(src)
        _mkdirs(os.path.dirname(link))
        os.symlink(real, link)


def _hide(new_root: str, path: str) -> None:
    dst = new_root + os.path.realpath(path)
    if not os.path.lexists(dst):
        return
    if os.path.isdir(dst):
        mount("tmpfs", dst, MS_RDONLY | MS_NOSUID | MS_NODEV | MS_NOEXEC, "tmpfs", "size=4k,mode=555")
    else:
        mount("/dev/null", dst, MS_BIND)


def _build_root(cfg: dict, status: Status, as_root: bool) -> str:
    """Lay out the kernel's file system under a fresh tmpfs; return its path."""
    new_root = cfg["new_root"]
    mount(None, "/", MS_REC | MS_PRIVATE)  # nothing we do propagates back to the host
    _mkdirs(new_root)
    mount("tmpfs", new_root, MS_NOSUID | MS_NODEV, "tmpfs", "size=1m,mode=755")
    # merged-/usr symlinks (/bin -> usr/bin, ...) are recreated as symlinks
    for top in ("bin", "sbin", "lib", "lib32", "lib64", "libx32"):
        p = "/" + top
        if os.path.islink(p):
            os.symlink(os.readlink(p), new_root + p)
    uid, gid = cfg.get("kernel_uid"), cfg.get("kernel_gid")
    owner = f",uid={uid},gid={gid}" if as_root and uid is not None else ""
    # /tmp first: grading folders may live below the host's /tmp
    _mkdirs(new_root + "/tmp")
    mount("tmpfs", new_root + "/tmp", MS_NOSUID | MS_NODEV, "tmpfs",
          f"size={int(cfg.get('tmp_mb', 256))}m,mode=1777,nr_inodes=65536{owner}")
    binds = [(p, False) for p in cfg.get("ro", [])] + [(p, True) for p in cfg.get("rw", [])]
    binds.sort(key=lambda b: os.path.realpath(b[0]).count("/"))
    for src, writable in binds:
        _bind(new_root, src, writable=writable, status=status)
    for p in cfg.get("hide", []):
        _hide(new_root, p)
    for link, target in cfg.get("links", []):   # e.g. a .venv reached through a symlink
        dst = new_root + link
        if not os.path.lexists(dst):
            _mkdirs(os.path.dirname(dst))
            os.symlink(target, dst)
    if cfg.get("area"):
        _make_area(new_root, cfg, owner, as_root)
    # /dev: a few device nodes, shared memory, the std streams
    dev = new_root + "/dev"
    _mkdirs(dev)
    mount("tmpfs", dev, MS_NOSUID | MS_NOEXEC, "tmpfs", "size=64k,mode=755")
    for name in DEVICES:
        _touch(f"{dev}/{name}")
        mount(f"/dev/{name}", f"{dev}/{name}", MS_BIND)
    _mkdirs(dev + "/shm")
    mount("tmpfs", dev + "/shm", MS_NOSUID | MS_NODEV | MS_NOEXEC, "tmpfs",
          f"size={int(cfg.get('shm_mb', 64))}m,mode=1777{owner}")
    for name, target in (("fd", "/proc/self/fd"), ("stdin", "/proc/self/fd/0"),
                         ("stdout", "/proc/self/fd/1"), ("stderr", "/proc/self/fd/2")):
        os.symlink(target, f"{dev}/{name}")
    mount(None, dev, MS_REMOUNT | MS_NOSUID | MS_NOEXEC | MS_RDONLY, "tmpfs", "size=64k,mode=755")
    _mkdirs(new_root + "/proc")
    # before pivot_root: in a user namespace the kernel of Linux lets a new procfs be
    # mounted only while a fully visible one is still in the mount namespace
    status.step(_mount_proc(new_root + "/proc"))
    for d in cfg.get("mkdir", []):  # e.g. HOME inside /tmp is made by the kernel itself
        _mkdirs(new_root + d)
    return new_root


def _make_area(new_root: str, cfg: dict, owner: str, as_root: bool) -> None:
    """The submission's work area (its work folder and HOME): a tmpfs of its own, so the
    kernel of Linux bounds its bytes (held-open unlinked files included) and its entries, and
    it disappears with the sandbox's mount namespace. Seeded with the notebook and a few
    files from the grader (copied here, before any of the kernel's code runs)."""
    area = new_root + cfg["area"]
    _mkdirs(area)
    mb, inodes = int(cfg.get("area_mb", 256)), int(cfg.get("area_inodes", 16384))
    mount("tmpfs", area, MS_NOSUID | MS_NODEV, "tmpfs", f"size={mb}m,nr_inodes={inodes},mode=700{owner}")
    uid, gid = int(cfg.get("kernel_uid", 0)), int(cfg.get("kernel_gid", 0))
    for d in cfg.get("area_dirs", []):
        path = area + "/" + d
        os.mkdir(path, 0o700)
        if as_root:
            os.lchown(path, uid, gid)
    for src, rel in cfg.get("seed", []):
        with open(src, "rb") as f:
            data = f.read()
        fd = os.open(area + "/" + rel, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            if as_root:
                os.fchown(fd, uid, gid)
        finally:
            os.close(fd)


def _pivot(new_root: str) -> None:
    os.chdir(new_root)
    _check(_syscall("pivot_root", b".", b"."), "pivot_root")
    _check(_libc.umount2(b".", MNT_DETACH), "detach the old root")
    os.chdir("/")
    # the root tmpfs itself becomes read-only (mount points are already made)
    mount(None, "/", MS_REMOUNT | MS_BIND | MS_RDONLY | MS_NOSUID | MS_NODEV)


def _mount_proc(target: str) -> str:
    try:
        mount("proc", target, MS_NOSUID | MS_NODEV | MS_NOEXEC, "proc", "hidepid=0")
        return "own /proc"
    except SandboxError as exc:
        return f"no /proc ({exc})"


# --- step 3: the kernel -----------------------------------------------------------------

class _CapHeader(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]


class _CapData(ctypes.Structure):
    _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32),
                ("inheritable", ctypes.c_uint32)]


def _drop_bounding_set() -> None:
    """Empty the bounding set (needs CAP_SETPCAP: call while still privileged)."""
    last = 63
    try:
        with open("/proc/sys/kernel/cap_last_cap") as f:
            last = int(f.read())
    except (OSError, ValueError):
        pass
    for cap in range(last + 1):
        _check(_libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0), f"drop capability {cap} from the bounding set")
    _libc.prctl(PR_CAP_AMBIENT, PR_CAP_AMBIENT_CLEAR_ALL, 0, 0, 0)


def _drop_capabilities() -> None:
    hdr = _CapHeader(0x20080522, 0)
    data = (_CapData * 2)()
    _check(_syscall("capset", ctypes.byref(hdr), ctypes.byref(data)), "capset (drop all)")


def capabilities() -> dict[str, int]:
    """CapInh/CapPrm/CapEff/CapBnd/CapAmb of this process (for status and tests)."""
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("Cap"):
                k, v = line.split(":")
                out[k] = int(v.strip(), 16)
    return out


def _set_limits(lim: dict) -> None:
    mb = 1024 * 1024
    table = [(resource.RLIMIT_CORE, 0)]
    if lim.get("memory_mb"):
        table.append((resource.RLIMIT_AS, int(lim["memory_mb"]) * mb))
    if lim.get("cpu_s"):
        table.append((resource.RLIMIT_CPU, int(lim["cpu_s"])))
    if lim.get("nproc"):
        table.append((resource.RLIMIT_NPROC, int(lim["nproc"])))
    if lim.get("nofile"):
        table.append((resource.RLIMIT_NOFILE, int(lim["nofile"])))
    if lim.get("fsize_mb"):
        table.append((resource.RLIMIT_FSIZE, int(lim["fsize_mb"]) * mb))
    for which, value in table:
        soft, hard = resource.getrlimit(which)
        if hard != resource.RLIM_INFINITY:
            value = min(value, hard)
        resource.setrlimit(which, (value, value))  # hard = soft: the kernel cannot raise it


def _become_kernel(cfg: dict, status: Status, as_root: bool) -> None:
    if as_root:
        uid, gid = int(cfg["kernel_uid"]), int(cfg["kernel_gid"])
        _drop_bounding_set()
        os.setgroups([])
        os.setresgid(gid, gid, gid)
        os.setresuid(uid, uid, uid)       # uid 0 -> non-zero clears every capability set
        who = f"uid {uid}"
    else:
        # A nested user namespace, made after the mounts: the mount namespace is owned by the
        # parent one, so nothing here holds CAP_SYS_ADMIN over it, and the inherited mounts
        # are locked (read-only stays read-only, nothing can be unmounted to uncover a path).
        _check(_libc.unshare(CLONE_NEWUSER), "unshare(CLONE_NEWUSER) for the kernel")
        _write_id_maps(1000, 0, 1000, 0)
        _drop_bounding_set()
        os.setresgid(1000, 1000, 1000)
        os.setresuid(1000, 1000, 1000)
        who = "uid 1000 in a nested user namespace"
    _drop_capabilities()
    _check(_libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0), "no_new_privs")
    caps = capabilities()
    if any(caps.get(k, 0) for k in ("CapInh", "CapPrm", "CapEff", "CapAmb", "CapBnd")):
        raise SandboxError(f"capabilities remain after the drop: {caps}")
    status.step(who + ", no capabilities, no_new_privs")


def _join_cgroups(cfg: dict, status: Status) -> None:
    """Move this process (and so everything it will start) into the sandbox's groups."""
    for path in cfg.get("cgroup_procs", []):
        try:
            with open(path, "w") as f:
                f.write(str(os.getpid()))
        except OSError as exc:
            raise SandboxError(f"cannot join the sandbox's cgroup {path}: {exc.strerror}") from None


def enter(cfg: dict, status_fd: int | None = None, watch: int | None = None) -> Status:
    """Create the sandbox and return *in the kernel process* (the only one that returns).

    Must be called in a single-threaded process. On failure the caller's process exits with
    :data:`EXIT_SANDBOX_FAILED` after writing the reason to the status fd. ``watch``: a socket
    whose EOF ends the sandbox (the warm parent's clients); the exit status is sent on it.
    ``cfg["tier"]``: ``"full"`` (namespaces) or ``"container"`` (no namespaces: a fresh uid
    and this process as the reaper and killer of everything it runs).
    """
    status = Status(status_fd)
    if os.geteuid() == 0:  # e.g. the connection file jupyter_client wrote 0600 for root
        for p in cfg.get("chown", []):
            try:
                os.lchown(p, int(cfg["kernel_uid"]), int(cfg["kernel_gid"]))
            except OSError:
                pass
    strict = True   # never a silent downgrade: the grader's --no-sandbox skips the launcher
    as_root = os.geteuid() == 0
    try:
        if not sys.platform.startswith("linux"):
            raise SandboxError("not Linux")
        _join_cgroups(cfg, status)
    except (SandboxError, OSError) as exc:
        _fail(status, strict, str(exc))
        return status
    if cfg.get("tier") == "container":
        _enter_container(cfg, status, watch)
        return status
    flags = CLONE_NEWNS | CLONE_NEWPID | CLONE_NEWNET | CLONE_NEWIPC | CLONE_NEWUTS
    try:
        if as_root:
            _check(_libc.unshare(flags), "unshare(mount, pid, net, ipc, uts namespaces)")
        else:
            uid, gid = os.getuid(), os.getgid()
            _check(_libc.unshare(flags | CLONE_NEWUSER), "unshare(user, mount, pid, net, ipc, uts)")
            _write_id_maps(0, uid, 0, gid)
        status.step("namespaces: user" * (not as_root) + ("mount pid net ipc uts" if as_root else
                                                           ", mount, pid, net, ipc, uts"))
    except (SandboxError, OSError) as exc:
        _fail(status, strict, f"namespaces unavailable: {exc}")
        return status
    _fork_init(cfg, status, as_root, watch)
    return status


def _fail(status: Status, strict: bool, why: str) -> None:
    status.write(ok=False, error=why, steps=status.steps)
    if strict:
        status.close()
        os._exit(EXIT_SANDBOX_FAILED)


class _Ending(Exception):
    """Raised by a SIGTERM/SIGHUP handler: end the sandbox now (kill, reap, collect)."""


def _raise_ending(_signum=None, _frame=None) -> None:
    raise _Ending()


def _exit_code(st: int) -> int:
    return os.waitstatus_to_exitcode(st) if os.WIFEXITED(st) else 128 + os.WTERMSIG(st)


def _wait(child: int, watch: int | None, grace: float) -> int:
    """The launcher's wait for ``child`` (init, or the container tier's kernel is handled by
    :func:`_enter_container`). SIGTERM/SIGHUP, or ``watch`` (a socket to whoever owns this
    sandbox) reaching EOF, ends the sandbox through init: SIGTERM, and SIGKILL if init has not
    ended within ``grace`` seconds. Returns the exit status as a shell would, sent on ``watch``."""
    import select

    pidfd = None
    try:
        pidfd = os.pidfd_open(child)
    except (AttributeError, OSError):
        pass
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise_ending)
    poller = select.poll()
    if watch is not None:
        poller.register(watch, select.POLLIN | select.POLLHUP)
    if pidfd is not None:
        poller.register(pidfd, select.POLLIN)
    try:
        while True:
            events = poller.poll(None if pidfd is not None else 200)
            if watch is not None and any(fd == watch for fd, _ in events):
                try:
                    gone = os.read(watch, 1) == b""
                except OSError:
                    gone = True
                if gone:
                    break
            if pidfd is not None and any(fd == pidfd for fd, _ in events):
                break
            if pidfd is None and os.waitpid(child, os.WNOHANG)[0]:
                break
    except _Ending:
        pass
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    _end(child, pidfd, grace)
    while True:
        try:
            _, st = os.waitpid(child, 0)
            code = _exit_code(st)
            break
        except ChildProcessError:
            code = 1
            break
        except InterruptedError:
            continue
    if watch is not None:
        try:
            os.write(watch, bytes([code & 0xFF]))
        except OSError:
            pass
    return code


def _end(init: int, pidfd: int | None, grace: float) -> None:
    """End the sandbox through its init: on SIGTERM init kills every process of the PID
    namespace, reaps them, copies the evidence out and exits. SIGKILL after ``grace`` s."""
    import select

    _kill_quietly(init, signal.SIGTERM)
    if pidfd is not None:
        try:
            if select.select([pidfd], [], [], grace)[0]:
                return
        except (OSError, ValueError):
            pass
    _kill_quietly(init, signal.SIGKILL)


def _kill_quietly(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except OSError:
        pass


def _fork_init(cfg: dict, status: Status, as_root: bool, watch: int | None) -> None:
    pid = os.fork()
    if pid:
        # The launcher: the grader's handle on the kernel (jupyter_client's process, or the
        # warm parent's child holding the warm client's socket). Interrupts are messages on
        # the kernel's control channel; SIGTERM/SIGHUP or the socket closing end the sandbox.
        status.write(event="launcher", launcher_pid=os.getpid(), init_pid=pid)
        status.close()
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        os._exit(_wait(pid, watch, float(cfg.get("end_grace_s", 10))))
    # init: PID 1 of the new PID namespace
    if watch is not None:
        os.close(watch)
    drop = None
    try:
        _libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)  # dies with the launcher
        new_root = _build_root(cfg, status, as_root)
        if cfg.get("drop"):   # the grader's folder for the evidence: reached by descriptor only
            drop = os.open(cfg["drop"], os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
        _pivot(new_root)
        status.step("file system: new root, only the listed binds; /tmp " +
                    f"{int(cfg.get('tmp_mb', 256))} MB; work area {int(cfg.get('area_mb', 256))} MB tmpfs")
        try:
            _libc.sethostname(b"day4-sandbox", 12)
        except OSError:
            pass
        status.step("network: own namespace, no interfaces up")
    except (SandboxError, OSError) as exc:
        _fail(status, True, f"file system: {exc}")
    kernel = os.fork()
    if kernel:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        code = _init_loop(cfg, status, kernel)
        report = _collect(cfg, drop)
        status.write(event="ended", code=code, **report)
        status.close()
        os._exit(code)   # PID 1 exits: the namespace is empty already
    # the kernel
    try:
        if drop is not None:
            os.close(drop)
        os.chdir(cfg.get("cwd", "/"))
        _become_kernel(cfg, status, as_root)
        _own_output(cfg)
        _set_limits(cfg.get("limits", {}))
        status.step(seccomp.install())
    except (SandboxError, OSError) as exc:
        _fail(status, True, f"dropping privileges: {exc}")
    status.write(ok=True, steps=status.steps, pid_in_namespace=os.getpid(),
                 uid=os.getuid(), caps=capabilities().get("CapEff", -1))
    status.close()


def _own_output(cfg: dict) -> None:
    """The kernel's stdout and stderr go to a file of its own (in its work area), never to a
    descriptor of the grader's: what the kernel prints can reach no grader text."""
    path = cfg.get("kernel_log")
    if path == "inherit":   # the launcher's own tests read the kernel's output directly
        return
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW, 0o600) if path \
        else os.open("/dev/null", os.O_WRONLY)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    if fd > 2:
        os.close(fd)


def _ipc_sockets(cfg: dict) -> list[str] | None:
    """The socket paths the kernel will bind (from the connection file jupyter_client wrote)."""
    conn = cfg.get("connection_file")
    if not conn or not cfg.get("seal_ipc"):
        return None
    try:
        with open(conn, encoding="utf-8") as f:
            info = json.load(f)
        return [f"{info['ip']}-{int(info[k])}" for k in
                ("shell_port", "iopub_port", "stdin_port", "control_port", "hb_port")]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _seal(path: str) -> None:
    """The IPC folder becomes read-only in the sandbox: its sockets are bound, and nothing the
    kernel does later can replace one with a symlink for the grader to follow, or fill it."""
    mount(None, path, MS_REMOUNT | MS_BIND | MS_RDONLY | MS_NOSUID | MS_NODEV | _mount_flags_of(path))


def _init_loop(cfg: dict, status: Status, kernel: int) -> int:
    """init's life: seal the IPC folder once the kernel's sockets exist; reap every child
    until the kernel exits or the launcher says end (SIGTERM/SIGHUP); then kill every other
    process of the namespace and reap them all. Returns the kernel's exit status."""
    import select

    code = 128 + signal.SIGKILL
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise_ending)
    try:
        sockets = _ipc_sockets(cfg)
        while sockets is not None:
            if all(_is_socket(p) for p in sockets):
                try:
                    _seal(cfg["ipc"])
                    status.write(event="sealed")
                except SandboxError as exc:
                    status.write(event="seal_failed", error=str(exc))
                break
            pid, st = os.waitpid(-1, os.WNOHANG)
            if pid == kernel:
                code = _exit_code(st)
                raise _Ending()
            select.select([], [], [], 0.002)
        while True:
            pid, st = os.wait()
            if pid == kernel:
                code = _exit_code(st)
                break
    except (_Ending, ChildProcessError):
        pass
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    _kill_quietly(-1, signal.SIGKILL)    # PID 1: every other process of the namespace
    return _reap_all(kernel, code)


def _is_socket(path: str) -> bool:
    try:
        return stat.S_ISSOCK(os.lstat(path).st_mode)
    except OSError:
        return False


def _collect(cfg: dict, drop: int | None) -> dict:
    """After every other process of the sandbox is dead: what its work area held, and a copy
    of the evidence files into the grader's drop folder. Everything is opened relative to a
    descriptor with O_NOFOLLOW; only regular files, each and all together size-capped."""
    out: dict = {}
    area = cfg.get("area")
    for key, path in (("area", area), ("tmp", "/tmp")):
        try:
            st = os.statvfs(path)
        except (OSError, TypeError):
            continue
        out[f"{key}_bytes"] = (st.f_blocks - st.f_bfree) * st.f_frsize
        out[f"{key}_full"] = st.f_bavail * st.f_frsize < (1 << 20) or st.f_favail < 16
    if drop is None or not cfg.get("work"):
        return out
    refused: dict[str, str] = {}
    copied, total, budget = 0, 0, int(cfg.get("collect_total", 128 << 20))
    flags_dir = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        wfd = os.open(cfg["work"], flags_dir)
    except OSError:
        return out
    try:
        for sub, rule in cfg.get("collect", {}).items():
            suffixes, cap = tuple(rule["suffixes"]), int(rule["max_bytes"])
            try:
                sfd = os.open(sub, flags_dir, dir_fd=wfd)
            except OSError:
                continue
            try:
                names = sorted(n for n in os.listdir(sfd) if n.endswith(suffixes))[:64]
                if not names:
                    continue
                os.mkdir(sub, 0o700, dir_fd=drop)
                dfd = os.open(sub, flags_dir, dir_fd=drop)
                try:
                    for name in names:
                        why, n = _copy_one(sfd, dfd, name, cap, budget - total)
                        if why:
                            refused[f"{sub}/{name}"] = why
                        else:
                            total += n
                            copied += 1
                finally:
                    os.close(dfd)
            except OSError:
                continue
            finally:
                os.close(sfd)
        log = cfg.get("kernel_log")
        if log and log != "inherit":   # the tail of the kernel's own output (for a kernel that fails to start)
            try:
                lfd = os.open(log, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
                try:
                    st = os.fstat(lfd)
                    if stat.S_ISREG(st.st_mode):
                        os.lseek(lfd, max(0, st.st_size - 4096), 0)
                        data = os.read(lfd, 4096)
                        ofd = os.open("kernel.log", os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW,
                                      0o600, dir_fd=drop)
                        os.write(ofd, data)
                        os.close(ofd)
                finally:
                    os.close(lfd)
            except OSError:
                pass
    finally:
        os.close(wfd)
    out.update(copied=copied, copied_bytes=total, refused=refused)
    return out


def _copy_one(sfd: int, dfd: int, name: str, cap: int, left: int) -> tuple[str, int]:
    """Copy ``name`` from ``sfd`` to ``dfd``: ``("", bytes)`` or ``(why it was refused, 0)``."""
    try:
        ffd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, dir_fd=sfd)
    except OSError as exc:
        return ("is a symlink — refused" if exc.errno == errno.ELOOP else exc.strerror or "unreadable"), 0
    try:
        st = os.fstat(ffd)
        if not stat.S_ISREG(st.st_mode):
            return "is not a regular file — refused", 0
        if st.st_size > cap:
            return f"is {st.st_size / 1e6:.0f} MB — over the {cap >> 20} MB limit", 0
        if st.st_size > left:
            return "was not collected: the evidence files together are over their size limit", 0
        ofd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC,
                      0o600, dir_fd=dfd)
        n = 0
        try:
            while n <= cap:
                b = os.read(ffd, min(1 << 20, cap + 1 - n))
                if not b:
                    break
                view = memoryview(b)
                while view:
                    view = view[os.write(ofd, view):]
                n += len(b)
        finally:
            os.close(ofd)
        os.utime(name, ns=(st.st_atime_ns, st.st_mtime_ns), dir_fd=dfd, follow_symlinks=False)
        return "", n
    finally:
        os.close(ffd)


# --- the container tier -------------------------------------------------------------------

PR_SET_CHILD_SUBREAPER = 36


def _enter_container(cfg: dict, status: Status, watch: int | None) -> None:
    """No namespaces (e.g. Docker's default seccomp profile refuses them), but root: the
    kernel runs as a fresh uid with no capability, no_new_privs, rlimits and the seccomp
    filter, in a private work folder; this process stays root as the sandbox's reaper
    (``PR_SET_CHILD_SUBREAPER``: orphans of the kernel come back to it) and, at the end, kills
    every process of the kernel's uid — ``kill(-1)`` *as that uid* until none is left."""
    if os.geteuid() != 0:
        _fail(status, True, "the container tier needs root (to give the kernel a fresh uid)")
    _check(_libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0), "PR_SET_CHILD_SUBREAPER")
    status.step("container tier: no namespaces; this launcher reaps and kills the kernel's uid")
    kernel = os.fork()
    if kernel:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        status.write(event="launcher", launcher_pid=os.getpid(), kernel_pid=kernel)
        code = _container_wait(kernel, watch, int(cfg["kernel_uid"]))
        status.write(event="ended", code=code)
        status.close()
        if watch is not None:
            try:
                os.write(watch, bytes([code & 0xFF]))
            except OSError:
                pass
        os._exit(code)
    try:
        if watch is not None:
            os.close(watch)
        _libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        os.chdir(cfg.get("cwd", "/"))
        _become_kernel(cfg, status, True)
        _own_output(cfg)
        _set_limits(cfg.get("limits", {}))
        status.step(seccomp.install(seccomp.NO_IPC_NAMESPACE) + ", System V IPC and message queues denied")
    except (SandboxError, OSError) as exc:
        _fail(status, True, f"dropping privileges: {exc}")
    status.write(ok=True, steps=status.steps, pid_in_namespace=os.getpid(),
                 uid=os.getuid(), caps=capabilities().get("CapEff", -1))
    status.close()


def _container_wait(kernel: int, watch: int | None, uid: int) -> int:
    import select

    code = 128 + signal.SIGKILL
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise_ending)
    try:
        pidfd = os.pidfd_open(kernel)
    except (AttributeError, OSError):
        pidfd = None
    try:
        poller = select.poll()
        if watch is not None:
            poller.register(watch, select.POLLIN | select.POLLHUP)
        if pidfd is not None:
            poller.register(pidfd, select.POLLIN)
        done = False
        while not done:
            events = poller.poll(200 if pidfd is None else None)
            if watch is not None and any(fd == watch for fd, _ in events):
                try:
                    if os.read(watch, 1) == b"":
                        break
                except OSError:
                    break
            while True:   # reap the kernel and whatever orphans came back to this process
                pid, st = os.waitpid(-1, os.WNOHANG)
                if pid == 0:
                    break
                if pid == kernel:
                    code = _exit_code(st)
                    done = True
    except (_Ending, ChildProcessError):
        pass
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    kill_uid(uid)
    return _reap_all(kernel, code)


def _reap_all(kernel: int, code: int) -> int:
    """Wait for every child until none is left; the kernel's exit status if it is among them
    (else ``code``, the status already known)."""
    while True:
        try:
            pid, st = os.wait()
        except ChildProcessError:
            return code
        except InterruptedError:
            continue
        if pid == kernel:
            code = _exit_code(st)


def live_processes_of(uid: int, but: int = 0) -> list[int]:
    """Pids whose real uid is ``uid`` and that are not zombies (a zombie holds nothing, and
    ``kill`` still "succeeds" on it until its parent reaps it)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == but:
            continue
        try:
            with open(f"/proc/{d}/status") as f:
                state = real = None
                for line in f:
                    if line.startswith("State:"):
                        state = line.split()[1]
                    elif line.startswith("Uid:"):
                        real = int(line.split()[1])
                        break
        except (OSError, ValueError, IndexError):
            continue
        if real == uid and state != "Z":
            out.append(int(d))
    return out


def kill_uid(uid: int, timeout: float = 20.0) -> bool:
    """SIGKILL every process of ``uid``: a child of this (root) process becomes ``uid`` and
    calls ``kill(-1, SIGKILL)`` (which never signals the caller) until no live process of the
    uid but itself is left. This process reaps what comes back to it meanwhile. True when
    none is left."""
    import time

    killer = os.fork()
    if killer == 0:
        try:
            os.setgroups([])
            os.setresgid(uid, uid, uid)
            os.setresuid(uid, uid, uid)
            me = os.getpid()
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                try:
                    os.kill(-1, signal.SIGKILL)
                except ProcessLookupError:
                    os._exit(0)
                except OSError:
                    os._exit(2)
                if not live_processes_of(uid, but=me):
                    os._exit(0)
                time.sleep(0.002)
        except BaseException:
            os._exit(2)
        os._exit(1)
    while True:   # reap the zombies the kills make, until the killer is done
        try:
            pid, st = os.waitpid(-1, 0)
        except ChildProcessError:
            return False
        except InterruptedError:
            continue
        if pid == killer:
            return _exit_code(st) == 0


_BOOT = "import sys; sys.path.insert(0, {root!r}); from grader.sandbox.launcher import main; main(sys.argv[1:])"


def command(cfg_path: str, program: list[str]) -> list[str]:
    """The launcher's command line around ``program``: isolated (``-I``: nothing in the caller's
    cwd or environment may shadow it), without site-packages (``-S``: the launcher needs the
    standard library only; site and its ``.pth`` files cost ~20 ms a kernel), this package
    imported from its own root (compiled: ``__pycache__``, as ``-m`` would)."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return [sys.executable, "-I", "-S", "-c", _BOOT.format(root=root), cfg_path, "--", *program]


def main(argv: list[str]) -> None:
    if "--" not in argv or len(argv) < 3:
        raise SystemExit("usage: python -m grader.sandbox.launcher CONFIG.json -- PROGRAM ARGS...")
    split = argv.index("--")
    cfg_path, cmd = argv[0], argv[split + 1:]
    with open(cfg_path, encoding="utf-8") as f:
        cfg = json.load(f)
    status_fd = os.open(cfg["status"], os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC, 0o600)
    _close_inherited_fds({status_fd})
    status = enter(cfg, status_fd)
    status.close()
    env = {str(k): str(v) for k, v in cfg.get("env", {}).items()}
    try:
        os.execve(cmd[0], cmd, env)
    except OSError as exc:
        print(f"sandbox: cannot start {cmd[0]}: {exc}", file=sys.stderr)
        os._exit(127)


if __name__ == "__main__":
    main(sys.argv[1:])
