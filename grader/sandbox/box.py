"""A sandbox's life, in one place: start, limits, end, clean-up, and what is left.

:class:`Sandbox` owns one submission's sandbox over all its kernel starts (the first, and
each restart after a crash or a kill). The rule it exists to keep:

    **a sandbox ends when its last process is dead, and only then are its files touched —
    and never by path with the grader's authority.**

* **start** (:meth:`Sandbox.config`, :meth:`Sandbox.started`): a launcher configuration per
  start — a *fresh* work area and HOME every time (nothing one start plants reaches the next),
  the control group (:mod:`.cgroup`) the launcher joins before it makes the sandbox;
* **limits**, enforced by the kernel of Linux where the machine allows it: the work area is a
  size- and inode-limited tmpfs inside the sandbox's mount namespace (``full``); memory, a CPU
  share and processes by the cgroup; CPU and wall time read from the kernel's own accounts
  (:meth:`Sandbox.usage`: the CPU of all the sandbox's processes is the submission's time;
  time its kernel spent *waiting for a core* is not, when it waited for the machine's load).
  Where one is unavailable, :meth:`Sandbox.fallbacks` names what replaces it;
* **end** (:meth:`Sandbox.end`): the launcher is told to end; in ``full`` the namespace's init
  kills every other process, reaps them, and only then copies the evidence files out (opened
  ``O_NOFOLLOW`` relative to a descriptor, regular files only, size-capped) into a folder only
  the grader can reach, by a descriptor it opened before ``pivot_root``; in ``container`` the
  launcher kills every process of the kernel's uid (``kill(-1)`` as that uid, until none is
  left). Then the grader checks that nothing is left (the cgroup is empty, no process has the
  uid) before it reads anything;
* **what is left** (:meth:`Sandbox.collect`, :meth:`Sandbox.close`): the evidence files, read
  by descriptor; the grading folder removed by ``shutil.rmtree`` (descriptor-relative, it never
  follows a symlink) only once :meth:`ended` — and in ``container``, the uid's files in
  ``/tmp``, ``/var/tmp`` and ``/dev/shm``, each top-level entry checked by ``lstat`` for the
  uid and removed relative to the folder's descriptor.

Tiers: ``full`` (namespaces), ``container`` (no namespaces, root: a fresh uid), ``none``
(``--no-sandbox``, the instructor's explicit choice).
"""
from __future__ import annotations

import os
import select
import shutil
import signal
import stat
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import evidence as ev
from . import cgroup as cg
from . import policy
from . import procs

TIERS = ("full", "container", "none")
COLLECT = {"figures": {"suffixes": [".png"], "max_bytes": ev.MAX_PNG_BYTES},
           "metrics": {"suffixes": [".csv"], "max_bytes": ev.MAX_CSV_BYTES}}
TMP_FOLDERS = ("/tmp", "/var/tmp", "/dev/shm", "/run/lock", "/var/lock", "/dev/mqueue")
MAX_AREA_ENTRIES = 20_000     # the container tier's polled work area: more is over the budget


class SandboxRefused(RuntimeError):
    """No tier can run here (or the container tier would expose the grader's secrets)."""


@dataclass
class Usage:
    """The submission's time accounts so far, over all its starts (seconds).

    ``waited``/``main_cpu``: the kernel's main thread (the one that runs the cells) runnable
    but waiting for a core, and on a core (``schedstat``); ``cpu``: every process and thread
    of the sandbox together (the cgroup's count, else the launcher's tree)."""

    wall: float
    waited: float = 0.0
    main_cpu: float = 0.0
    cpu: float = 0.0

    def since(self, before: "Usage") -> "Usage":
        return Usage(self.wall - before.wall, self.waited - before.waited,
                     self.main_cpu - before.main_cpu, self.cpu - before.cpu)

    @property
    def own(self) -> float:
        """Wall time less the main thread's waiting for a core: the kernel's own time."""
        return self.wall - self.waited

    @property
    def charged(self) -> float:
        """The submission's time: its kernel's own time, or all its processes' CPU when that
        is more (busy processes or threads it started: their CPU is its time, while the
        waiting they cause the kernel is not a discount)."""
        return max(self.own, self.cpu)

    @property
    def background(self) -> float:
        """CPU of everything but the kernel's main thread (processes and threads it started)."""
        return max(0.0, self.cpu - self.main_cpu)


@dataclass
class Start:
    """One kernel start in the sandbox."""

    attempt: int
    status: Path
    launcher_pid: int | None = None
    init_pid: int | None = None
    kernel_pid: int | None = None          # the kernel's pid as the grader sees it
    ended: dict | None = None
    main: tuple[float, float] = (0.0, 0.0)   # the kernel's main thread, last read: (cpu, waited)
    tree_cpu: float = 0.0                    # the launcher's tree's CPU, last read (no cgroup)


@dataclass
class Sandbox:
    layout: policy.Layout
    tier: str
    memory_mb: int = 4096
    nproc: int = 64
    area_mb: int = 256
    area_inodes: int = 16384
    tmp_mb: int = 256
    seed: list[tuple[str, str]] = field(default_factory=list)   # (grader file, path in the area)
    starts: list[Start] = field(default_factory=list)
    files: dict[str, ev.WorkFile | str] = field(default_factory=dict)
    limits_hit: list[dict] = field(default_factory=list)
    cgroup: cg.Cgroup = field(default_factory=cg.Cgroup)
    _closed: bool = False
    _dead_through: int = -1   # len(starts) when an end last found none of their processes left

    def __post_init__(self) -> None:
        if self.tier not in TIERS:
            raise ValueError(f"unknown sandbox tier {self.tier!r}")
        if self.tier != "none":
            self.cgroup = cg.create(self.memory_mb, self.nproc)
        else:
            self.cgroup = cg.Cgroup(why_not="no sandbox")

    # -- start ---------------------------------------------------------------------------

    def prepare(self) -> None:
        """The grading folders. ``full``: the work area exists only inside the sandbox (a tmpfs
        init seeds); ``container``/``none``: a host folder, private to the kernel's uid."""
        self.layout.make()
        if self.tier == "container":
            os.chmod(self.layout.root, 0o711)   # the kernel's uid reaches its area, nothing else
        if self.tier != "full":
            self._fresh_area()

    def _fresh_area(self) -> None:
        """(container, none) An empty work area with the seed files, owned by the kernel's uid.
        Called before the first start and after each start has *ended*."""
        area = self.layout.area
        if area.exists():
            _remove_contents(area)
        uid = self.layout.uid if self.tier == "container" else None
        os.chmod(area, 0o711 if uid is not None else 0o700)
        for d in (*policy.AREA_DIRS, "tmp"):   # tmp: the kernel's TMPDIR (container, none)
            p = area / d
            p.mkdir(mode=0o700)
            if uid is not None:
                os.lchown(p, uid, uid)
        for src, rel in self.seed:
            data = Path(src).read_bytes()
            dfd = os.open(area / os.path.dirname(rel), os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
            try:
                fd = os.open(os.path.basename(rel), os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW,
                             0o600, dir_fd=dfd)
                try:
                    view = memoryview(data)
                    while view:
                        view = view[os.write(fd, view):]
                    if uid is not None:
                        os.fchown(fd, uid, uid)
                finally:
                    os.close(fd)
            finally:
                os.close(dfd)
        if self.tier == "container":
            # the IPC folder: the kernel may create its sockets there until it is sealed
            os.lchown(self.layout.ipc, 0, self.layout.uid)
            os.chmod(self.layout.ipc, 0o770)

    def config(self, attempt: int, env: dict[str, str], launcher_limits: dict) -> Path:
        """The launcher's configuration for start ``attempt``."""
        st = Start(attempt, self.layout.launch / f"status-{attempt}.jsonl")
        self.starts.append(st)
        if self.tier == "container":   # no private /tmp: temporary files go to the work area
            env = {**env, "TMPDIR": str(self.layout.area / "tmp")}
        return policy.write_config(
            self.layout, env=env, limits=launcher_limits, tmp_mb=self.tmp_mb, attempt=attempt,
            tier=self.tier, area_mb=self.area_mb, area_inodes=self.area_inodes,
            seed=self.seed if self.tier == "full" else [], cgroup_procs=self.cgroup.procs_files(),
            cgroup_text=self.cgroup.describe(), collect=COLLECT, seal_ipc=self.tier == "full")

    @property
    def current(self) -> Start | None:
        return self.starts[-1] if self.starts else None

    def started(self) -> dict:
        """After the kernel answered: the launcher's verdict, and the processes' pids."""
        st = self.current
        assert st is not None
        status = policy.read_status(st.status)
        st.launcher_pid = status.get("launcher_pid")
        st.init_pid = status.get("init_pid")
        st.kernel_pid = status.get("kernel_pid")
        if st.kernel_pid is None and st.init_pid:
            kids = procs.children(int(st.init_pid))   # init's only child before any cell runs
            st.kernel_pid = kids[0] if len(kids) == 1 else None
        self.usage()
        return status

    async def sealed(self, timeout: float = 10.0) -> str:
        """Wait until the IPC folder is sealed (full: init remounted it read-only in the
        sandbox; container: the grader makes it root's). '' when sealed, else why not."""
        import asyncio

        st = self.current
        assert st is not None
        if self.tier == "container":
            os.chmod(self.layout.ipc, 0o750)
            return ""
        if self.tier != "full":
            return ""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            events = [e.get("event") for e in policy.read_events(st.status)]
            if "sealed" in events:
                return ""
            if "seal_failed" in events or "ended" in events:
                break
            await asyncio.sleep(0.002)
        return "the kernel's IPC folder could not be sealed"

    # -- limits --------------------------------------------------------------------------

    def pids(self) -> list[int]:
        """The sandbox's processes now: the cgroup's members, else every process of the
        current start's launcher tree (its reaper: orphans come back to it). No scan of the
        machine's process table."""
        if self.cgroup.dirs:
            return self.cgroup.pids()
        st = self.current
        if st is None or st.ended is not None and not procs.alive(st.launcher_pid):
            return []
        return procs.tree(st.launcher_pid or st.init_pid)

    def processes(self) -> list:
        """The sandbox's live processes (psutil)."""
        import psutil

        out = []
        for pid in self.pids():
            try:
                out.append(psutil.Process(pid))
            except psutil.Error:
                pass
        return out

    def memory_bytes(self) -> int:
        """Memory of all the sandbox's processes together: the cgroup's count, else RSS summed."""
        if self.cgroup.has_memory:
            return self.cgroup.memory_bytes() or 0
        total, page = 0, os.sysconf("SC_PAGE_SIZE")
        for pid in self.pids():
            try:
                with open(f"/proc/{pid}/statm") as f:
                    total += int(f.read().split()[1]) * page
            except (OSError, ValueError, IndexError):
                continue
        return total

    def disk_bytes(self) -> int | None:
        """(container, none) Bytes of the work area, walked by descriptor (``os.fwalk``: never
        through a symlink), plus files the processes hold open after unlinking them. None where
        the kernel of Linux bounds the area itself (full: a tmpfs)."""
        if self.tier == "full":
            return None
        total, seen = _tree_bytes(self.layout.area)
        if seen > MAX_AREA_ENTRIES:
            return 1 << 62
        for pid in self.pids():
            try:
                fds = os.listdir(f"/proc/{pid}/fd")
            except OSError:
                continue
            for fd in fds:
                try:
                    if not os.readlink(f"/proc/{pid}/fd/{fd}").endswith(" (deleted)"):
                        continue
                    st = os.stat(f"/proc/{pid}/fd/{fd}")
                except OSError:
                    continue
                if stat.S_ISREG(st.st_mode) and st.st_nlink == 0:
                    total += st.st_blocks * 512
        return total

    def outside_bytes(self) -> int:
        """(container) Bytes the kernel's uid holds in the machine's shared temporary folders
        (/tmp, /var/tmp, /dev/shm, …): its entries there, walked by descriptor, never through
        a symlink. 0 in the other tiers (``full`` has a private, size-limited /tmp)."""
        if self.tier != "container":
            return 0
        uid, total, seen = self.layout.uid, 0, 0
        for folder in TMP_FOLDERS:
            try:
                fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
            except OSError:
                continue
            try:
                for name in os.listdir(fd):
                    try:
                        st = os.stat(name, dir_fd=fd, follow_symlinks=False)
                    except OSError:
                        continue
                    if st.st_uid != uid:
                        continue
                    total, seen = total + st.st_blocks * 512, seen + 1
                    if stat.S_ISDIR(st.st_mode):
                        more, n = _tree_bytes(name, dir_fd=fd, stop_after=MAX_AREA_ENTRIES - seen)
                        total, seen = total + more, seen + n
                    if seen > MAX_AREA_ENTRIES:
                        return 1 << 62
            finally:
                os.close(fd)
        return total

    def full_now(self) -> list[str]:
        """(full) Which of the kernel's size-limited file systems are full right now: the work
        area and /tmp, measured (``statvfs`` only) through init's root."""
        st = self.current
        if self.tier != "full" or st is None or not st.init_pid or st.ended is not None:
            return []
        out = []
        for what, path in (("work area", str(self.layout.area)), ("/tmp", "/tmp")):
            try:
                v = os.statvfs(f"/proc/{int(st.init_pid)}/root{path}")
            except OSError:
                continue
            if v.f_bavail * v.f_frsize < (1 << 20) or v.f_favail < 16:
                out.append(what)
        return out

    def usage(self) -> Usage:
        """The submission's time accounts now, over every start so far (the kernel's main
        thread read from ``schedstat``; all processes' CPU from the cgroup, else the tree)."""
        now = time.monotonic()
        main_cpu = waited = tree = 0.0
        for st in self.starts:
            if st.ended is None:
                m = procs.main_thread(st.kernel_pid)
                if m is not None:
                    st.main = m
                if not self.cgroup.has_cpu:
                    st.tree_cpu = max(st.tree_cpu, procs.tree_cpu_s(st.launcher_pid or st.init_pid))
            main_cpu += st.main[0]
            waited += st.main[1]
            tree += st.tree_cpu
        cpu = self.cgroup.cpu_seconds() if self.cgroup.has_cpu else None
        return Usage(now, waited, main_cpu, tree if cpu is None else cpu)

    @staticmethod
    def can_discount_waiting() -> bool:
        return os.path.exists("/proc/self/schedstat")

    def others(self) -> list[int]:
        """The sandbox's live processes but its launcher, init and kernel: what cells started."""
        st = self.current
        if st is None or st.ended is not None or self.tier == "none":
            return []
        keep = {p for p in (st.launcher_pid, st.init_pid, st.kernel_pid) if p}
        return [p for p in self.pids() if p not in keep and procs.alive(p)]

    def stop_others(self) -> list[int]:
        """SIGKILL every process of the sandbox but its launcher, init and kernel (what the
        cells left running); returns their pids. Each is stopped first, so none forks
        meanwhile, and signalled through a pidfd after checking it is still the sandbox's.
        (A killed child of the kernel stays a zombie, holding its process slot, until the
        kernel reaps it or ends.)"""
        st = self.current
        if st is None or st.ended is not None or self.tier == "none":
            return []
        keep = {p for p in (st.launcher_pid, st.init_pid, st.kernel_pid) if p}
        mine = self._ours()
        hit: set[int] = set()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:   # until no new one appears (a stopped one forks none)
            fresh = [p for p in self.pids() if p not in keep and p not in hit and procs.alive(p)]
            if not fresh:
                break
            for pid in fresh:
                if procs.signal_if(pid, signal.SIGSTOP, mine):
                    hit.add(pid)
        for pid in hit:
            procs.signal_if(pid, signal.SIGKILL, mine)
        return sorted(hit)

    def _ours(self):
        """A test that a pid is (still) one of this sandbox's processes, for signalling it."""
        uid = self.layout.uid if os.geteuid() == 0 else None
        group = [str(d) for d in self.cgroup.dirs.values()]

        def check(pid: int) -> bool:
            if uid is not None:
                return procs.status_uid(pid) == uid
            if group:
                return pid in self.cgroup.pids()
            st = self.current
            return st is not None and pid in procs.tree(st.launcher_pid or st.init_pid)
        return check

    def fallbacks(self) -> list[str]:
        """What replaces a mechanism the machine does not offer (said in every report)."""
        out = []
        if not self.cgroup.has_memory:
            out.append("memory: an RSS watch over the sandbox's processes every 0.25 s")
        if not self.cgroup.has_cpu:
            out.append("CPU time: read from the launcher's process tree (ended processes through "
                       "their reaper's accounts)")
        if "cpu" not in self.cgroup.dirs and self.cgroup.version != 2:
            out.append("no per-sandbox CPU share")
        if not self.cgroup.has_pids:
            out.append("processes: RLIMIT_NPROC only")
        if self.tier != "full":
            out.append("disk: the work area polled every 0.25 s (by descriptor), RLIMIT_FSIZE per file")
        if self.tier == "container":
            out.append(f"shared /tmp, /var/tmp, /dev/shm: TMPDIR is in the work area; the kernel's "
                       f"files there polled every 0.25 s ({self.tmp_mb} MB)")
        if not self.can_discount_waiting():
            out.append("time: wall clock (no schedstat); a timeout on a loaded machine is re-run once")
        return out

    def hit(self, kind: str, detail: str) -> None:
        entry = {"kind": kind, "detail": detail[:300]}
        if entry not in self.limits_hit:
            self.limits_hit.append(entry)

    # -- end -----------------------------------------------------------------------------

    def end(self, grace: float = 15.0) -> dict:
        """End the current start: every process of the sandbox dead, the evidence copied out
        (full). Returns the end record (``{}`` when the sandbox had to be killed outright)."""
        st = self.current
        if st is None or self.tier == "none":
            return {}
        if st.ended is None:
            self.usage()    # the kernel's last accounts, before it is gone
            self._tell_launcher_to_end(st)
        deadline, rounds = time.monotonic() + grace, 0
        exited = _pidfd(st.launcher_pid)   # wakes the wait below the moment the launcher exits
        try:
            while rounds < 3:
                if st.ended is None:
                    ended = [e for e in policy.read_events(st.status) if e.get("event") == "ended"]
                    st.ended = ended[-1] if ended else None
                if not self._start_alive(st):
                    break
                if time.monotonic() > deadline:
                    self._kill_everything(st)
                    deadline, rounds = time.monotonic() + 5.0, rounds + 1
                if select.select([exited] if exited is not None else [], [], [], 0.005)[0]:
                    os.close(exited)   # it has exited: plain 5 ms waits from now on
                    exited = None
        finally:
            if exited is not None:
                os.close(exited)
        if self._kill_everything(st):  # normally nothing: make sure, by the kernel's accounts
            self._dead_through = len(self.starts)
        end = st.ended or {}
        if end.get("area_full"):
            self.hit("disk", f"the work area ({self.area_mb} MB, {self.area_inodes} entries) was full")
        if end.get("tmp_full"):
            self.hit("disk", f"the private /tmp ({self.tmp_mb} MB) was full")
        if self.cgroup.oom_kills():
            self.hit("memory", f"the sandbox's processes together reached the memory limit "
                               f"({self.memory_mb} MB); the kernel of Linux killed one")
        if self.cgroup.pids_refused():
            self.hit("processes", f"the sandbox reached its limit of {self.nproc} processes")
        return end

    def _tell_launcher_to_end(self, st: Start) -> None:
        if st.launcher_pid:
            try:
                os.kill(int(st.launcher_pid), signal.SIGTERM)
            except OSError:
                pass

    @staticmethod
    def _pid_alive(pid) -> bool:
        try:
            with open(f"/proc/{int(pid)}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0] != "Z"
        except (OSError, IndexError, ValueError, TypeError):
            return False

    def _launcher_alive(self, st: Start) -> bool:
        return bool(st.launcher_pid) and self._pid_alive(st.launcher_pid)

    def _start_alive(self, st: Start) -> bool:
        """Is any process of this start alive (its launcher, init, kernel, or a cgroup member)?"""
        if any(p and self._pid_alive(p) for p in (st.launcher_pid, st.init_pid, st.kernel_pid)):
            return True
        if self.cgroup.dirs and self.cgroup.pids():
            return True
        return self.tier == "container" and bool(uid_processes(self.layout.uid))

    def _kill_everything(self, st: Start) -> bool:
        """SIGKILL whatever is left, by the strongest handle the tier has, until none is. True
        when none of the sandbox's processes is left, by that handle's accounts."""
        none_left = True
        if self.cgroup.dirs:
            self.cgroup.kill_all()
            none_left = not self.cgroup.pids()
        if st.init_pid and self._pid_alive(st.init_pid):
            try:
                os.kill(int(st.init_pid), signal.SIGKILL)   # the PID namespace dies with it
            except OSError:
                pass
            none_left = False
        if self.tier == "container":
            none_left = kill_uid(self.layout.uid) and none_left
        if st.launcher_pid and self._pid_alive(st.launcher_pid):
            try:
                os.kill(int(st.launcher_pid), signal.SIGKILL)
            except OSError:
                pass
            none_left = False
        return none_left and not (st.kernel_pid and self._pid_alive(st.kernel_pid))

    def ended(self) -> bool:
        """True when no process of the sandbox is alive (the precondition of touching files)."""
        if self.tier == "none" or self._dead_through == len(self.starts):
            return True   # (the end of the last start found none left: none can come back)
        if self.cgroup.dirs and self.cgroup.pids():
            return False
        if self.tier == "container" and uid_processes(self.layout.uid):
            return False
        return not any(self._pid_alive(p) for s in self.starts
                       for p in (s.init_pid, s.kernel_pid) if p)

    def _alive_text(self) -> str:
        alive = [p for s in self.starts for p in (s.launcher_pid, s.init_pid, s.kernel_pid)
                 if p and self._pid_alive(p)]
        uidp = []
        if self.tier == "container":
            for pid in uid_processes(self.layout.uid):
                try:
                    with open(f"/proc/{pid}/stat") as f:
                        uidp.append(f.read()[:80])
                except OSError:
                    pass
        return f"alive: {alive}, cgroup: {self.cgroup.pids()}, tier {self.tier}, uid's: {uidp}"

    # -- what is left --------------------------------------------------------------------

    def collect(self) -> None:
        """The current start's evidence files, merged over the earlier starts' (a file the
        later start wrote again replaces the earlier one). Only after :meth:`end`."""
        st = self.current
        if st is None and self.tier != "none":
            return
        if not self.ended():
            raise RuntimeError("the sandbox's files are touched only after it has ended "
                               f"({self._alive_text()})")
        if self.tier == "full":
            drop = self.layout.drop(st.attempt)
            got = _read_tree(drop)
            for rel, why in ((st.ended or {}).get("refused") or {}).items():
                if isinstance(rel, str) and isinstance(why, str):
                    got[rel[:300]] = f"{rel[:300]} {why[:200]}"
        else:
            got = _read_tree(self.layout.work)
        self.files.update(got)

    def kernel_log(self, attempt: int = 0) -> str:
        """The tail of a start's own output (full: copied out by init), for a kernel that did
        not start: shown only for the first start, before any of the submission's code ran."""
        r = ev.read_work_file(self.layout.drop(attempt), "kernel.log", 8192)
        return r.data.decode(errors="replace") if isinstance(r, ev.WorkFile) else ""

    def next_start(self) -> None:
        """Between two starts (the last one ended): a fresh area in the host tiers."""
        if not self.ended():
            raise RuntimeError("a start may begin only once the previous one has ended")
        if self.tier in ("container", "none"):
            self._fresh_area()

    def cpu_seconds(self) -> tuple[float | None, str]:
        """CPU time of every process the sandbox ever ran, and how it was counted."""
        v = self.cgroup.cpu_seconds() if self.cgroup.has_cpu else None
        if v is not None:
            return v, f"cgroup v{self.cgroup.version} accounting"
        if any(st.tree_cpu for st in self.starts):
            return (sum(st.tree_cpu for st in self.starts),
                    "the launcher's process tree, read while it ran (a lower bound)")
        return None, "not measured"

    def close(self) -> None:
        """The end of the sandbox: nothing left alive, the uid's temporary files removed, the
        cgroup removed. The grading folder itself is removed by :func:`remove_root`."""
        if self._closed:
            return
        self._closed = True
        for st in self.starts:
            if st.ended is None:
                self._kill_everything(st)
        if self.tier == "container":
            kill_uid(self.layout.uid)
            for folder in TMP_FOLDERS:
                remove_owned(folder, self.layout.uid)
        self.cgroup.remove()


def remove_root(sandbox: Sandbox | None, root: Path) -> None:
    """Remove a grading folder — only once its sandbox has ended, and descriptor-relative."""
    if sandbox is not None and not sandbox.ended():
        sandbox.close()
        if not sandbox.ended():
            return    # left for the machine's owner rather than touched while alive
    assert shutil.rmtree.avoids_symlink_attacks
    shutil.rmtree(root, ignore_errors=True)


# --- helpers ------------------------------------------------------------------------------

def _read_tree(top: Path) -> dict[str, ev.WorkFile | str]:
    out: dict[str, ev.WorkFile | str] = {}
    for sub, rule in COLLECT.items():
        try:
            fd = os.open(top / sub, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
        except OSError:
            continue
        try:
            names = sorted(n for n in os.listdir(fd) if n.endswith(tuple(rule["suffixes"])))[:64]
        finally:
            os.close(fd)
        for name in names:
            out[f"{sub}/{name}"] = ev.read_work_file(top, f"{sub}/{name}", int(rule["max_bytes"]))
    return out


def _remove_contents(folder: Path) -> None:
    """Remove everything inside ``folder`` relative to its descriptor (never following a link)."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
    try:
        for name in os.listdir(fd):
            _remove_at(fd, name)
    finally:
        os.close(fd)


def _remove_at(dfd: int, name: str) -> None:
    try:
        st = os.stat(name, dir_fd=dfd, follow_symlinks=False)
    except OSError:
        return
    if stat.S_ISDIR(st.st_mode):
        try:
            sub = os.open(name, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW, dir_fd=dfd)
        except OSError:
            return
        try:
            for n in os.listdir(sub):
                _remove_at(sub, n)
        finally:
            os.close(sub)
        try:
            os.rmdir(name, dir_fd=dfd)
        except OSError:
            pass
    else:
        try:
            os.unlink(name, dir_fd=dfd)
        except OSError:
            pass


def remove_owned(folder: str, uid: int) -> int:
    """Remove the top-level entries of ``folder`` that belong to ``uid`` (and everything below
    them), by descriptor. Only after every process of ``uid`` is dead. Returns how many."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
    except OSError:
        return 0
    n = 0
    try:
        for name in os.listdir(fd):
            try:
                if os.stat(name, dir_fd=fd, follow_symlinks=False).st_uid != uid:
                    continue
            except OSError:
                continue
            _remove_at(fd, name)
            n += 1
    finally:
        os.close(fd)
    return n


def _pidfd(pid) -> int | None:
    try:
        return os.pidfd_open(int(pid)) if pid else None
    except (AttributeError, OSError, ValueError, TypeError):
        return None


def _tree_bytes(top, *, dir_fd: int | None = None, stop_after: int = MAX_AREA_ENTRIES) -> tuple[int, int]:
    """``(bytes allocated, entries)`` below ``top``, walked by descriptor (``os.fwalk``, never
    through a symlink); stops once more than ``stop_after`` entries were seen."""
    total, seen = 0, 0
    for _root, dirs, files, dfd in os.fwalk(top, dir_fd=dir_fd, follow_symlinks=False):
        for name in files + dirs:
            seen += 1
            try:
                total += os.stat(name, dir_fd=dfd, follow_symlinks=False).st_blocks * 512
            except OSError:
                pass
        if seen > stop_after:
            break
    return total, seen


def uid_processes(uid: int) -> list[int]:
    """Live (not zombie) processes whose real uid is ``uid``."""
    from .launcher import live_processes_of

    return live_processes_of(uid)


KILL_UID = r"""
import os, signal, time
def live(uid, me):
    for d in os.listdir("/proc"):
        if d.isdigit() and int(d) != me:
            try:
                with open(f"/proc/{d}/status") as f:
                    text = f.read(2048)
            except OSError:
                continue
            fields = dict(l.split(":", 1) for l in text.splitlines() if ":" in l)
            if int(fields.get("Uid", "-1 ").split()[0]) == uid and fields.get("State", "").split()[:1] != ["Z"]:
                return True
    return False
me, end = os.getpid(), time.monotonic() + 20
while time.monotonic() < end:
    try:
        os.kill(-1, signal.SIGKILL)
    except ProcessLookupError:
        raise SystemExit(0)
    if not live(os.getuid(), me):
        raise SystemExit(0)
    time.sleep(0.002)
raise SystemExit(1)
"""


def kill_uid(uid: int) -> bool:
    """Every process of ``uid`` SIGKILLed (``kill(-1)`` as that uid, until no live one is
    left), from the grader (root): a helper process with that uid, which never signals itself
    — the interpreter run afresh when the uid can reach it, else a forked child of this process
    that only makes system calls. True when none is left."""
    if not uid_processes(uid):
        return True        # one scan (~25 µs a process): none left, none can appear — only root
    if os.geteuid() != 0:  # gives a process this uid, and its launcher has ended
        return False
    try:
        subprocess.run([sys.executable, "-I", "-S", "-c", KILL_UID], user=uid, group=uid,
                       extra_groups=[], timeout=30, stdin=subprocess.DEVNULL,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd="/")
    except (OSError, subprocess.SubprocessError):
        pass
    if uid_processes(uid):
        from .launcher import live_processes_of

        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                os.setgroups([])
                os.setresgid(uid, uid, uid)
                os.setresuid(uid, uid, uid)
                me, end = os.getpid(), time.monotonic() + 20
                while time.monotonic() < end:
                    try:
                        os.kill(-1, signal.SIGKILL)
                    except ProcessLookupError:
                        code = 0
                        break
                    if not live_processes_of(uid, but=me):
                        code = 0
                        break
                    time.sleep(0.002)
            finally:
                os._exit(code)
        try:
            os.waitpid(pid, 0)
        except ChildProcessError:
            pass
    return not uid_processes(uid)


# --- which tier ---------------------------------------------------------------------------

def secrets_readable_by_other_uids(paths: list[str]) -> list[str]:
    """Of ``paths`` (files or folders), those a uid that is neither their owner nor in their
    group could read: a folder that some ancestor does not let 'others' traverse is safe."""
    bad = []
    for p in paths:
        real = os.path.realpath(p)
        if not os.path.exists(real):
            continue
        if not _reachable_by_others(real):
            continue
        if os.path.isdir(real):
            for dirpath, dirnames, filenames in os.walk(real):
                if not os.stat(dirpath).st_mode & stat.S_IXOTH:
                    dirnames[:] = []
                    continue
                for n in filenames:
                    fp = os.path.join(dirpath, n)
                    try:
                        st = os.stat(fp, follow_symlinks=False)
                    except OSError:
                        continue
                    if stat.S_ISREG(st.st_mode) and st.st_mode & stat.S_IROTH:
                        bad.append(fp)
                        break
                if bad and bad[-1].startswith(real):
                    break
        elif os.stat(real).st_mode & stat.S_IROTH:
            bad.append(real)
    return bad


def unreachable_runtime() -> list[str]:
    """What the kernel needs (the interpreter, the venv, the course runtime) and another uid
    cannot reach: the container tier cannot start a kernel there."""
    import day4

    need = [sys.executable, os.path.realpath(sys.executable), sys.base_prefix, sys.prefix,
            os.path.dirname(os.path.realpath(day4.__file__))]
    return [p for p in dict.fromkeys(need) if os.path.exists(p) and not _reachable_by_others(p + "/x")]


def _reachable_by_others(path: str) -> bool:
    for d in Path(path).parents:
        try:
            if not os.stat(d).st_mode & stat.S_IXOTH:
                return False
        except OSError:
            return False
    return True


def grader_secrets() -> list[str]:
    """What the kernel must not read: the grader package (reference physics, checks, hidden
    cases), the secret file, the course solutions."""
    import grader

    out = [os.path.realpath(p) for p in getattr(grader, "__path__", [])]
    secret = os.environ.get("DAY4_SECRET_FILE")
    if secret:
        out.append(secret)
    repo = Path(out[0]).parent if out else None
    if repo is not None and (repo / "solutions").is_dir():
        out.append(str(repo / "solutions"))
    return out
