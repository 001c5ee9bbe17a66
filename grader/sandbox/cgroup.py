"""One control group per sandbox, where the machine lets the grader make one.

The kernel of Linux then enforces, over *every* process of the sandbox together (however
many it forks, double-forked or not):

* a CPU **share** equal to any other sandbox's (v1 ``cpu.shares``, v2 ``cpu.weight``): fifty
  busy processes in one sandbox get the CPU of one sandbox, not fifty times a neighbour's;
* **memory** (v1 ``memory.limit_in_bytes`` with swap, v2 ``memory.max`` + ``memory.swap.max``):
  over the limit the kernel's OOM killer kills inside the group, and the grader reads that it did;
* **processes** (``pids.max``);
* the **CPU time** the sandbox used, counted by the kernel of Linux as it runs (v1
  ``cpuacct.usage``, v2 ``cpu.stat`` ``usage_usec``): read after the sandbox has ended, it does
  not depend on how its processes were ended or reaped.

v1 (one hierarchy per controller, ``/sys/fs/cgroup/<controller>``) and v2 (the unified
hierarchy, below the grader's own group when that is writable and has the controllers
delegated) are both supported. Where neither is writable, :func:`create` returns a group with
no controllers and :meth:`Cgroup.describe` says which fallback the grader uses instead.
"""
from __future__ import annotations

import os
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path("/sys/fs/cgroup")
V1_CONTROLLERS = ("cpu", "cpuacct", "memory", "pids")
PARENT = "day4-grader"


def _write(path: Path, value: str) -> bool:
    try:
        with open(path, "w") as f:
            f.write(value)
        return True
    except OSError:
        return False


def _read(path: Path) -> str | None:
    try:
        return path.read_text()
    except OSError:
        return None


@dataclass
class Cgroup:
    """The sandbox's group(s): ``dirs`` maps a controller (or ``"unified"``) to its folder."""

    version: int = 0                         # 1, 2, or 0 (none could be made)
    dirs: dict[str, Path] = field(default_factory=dict)
    why_not: str = ""

    # -- what the launcher needs ----------------------------------------------------------

    def procs_files(self) -> list[str]:
        """The files the launcher writes its own pid to before it creates the sandbox."""
        return sorted({str(d / "cgroup.procs") for d in self.dirs.values()})

    @property
    def has_memory(self) -> bool:
        return "memory" in self.dirs or (self.version == 2 and "unified" in self.dirs and
                                         (self.dirs["unified"] / "memory.max").exists())

    @property
    def has_cpu(self) -> bool:
        return "cpuacct" in self.dirs or (self.version == 2 and "unified" in self.dirs)

    @property
    def has_pids(self) -> bool:
        return "pids" in self.dirs or (self.version == 2 and "unified" in self.dirs and
                                       (self.dirs["unified"] / "pids.max").exists())

    def describe(self) -> str:
        if not self.dirs:
            return (f"no cgroup ({self.why_not}): memory by an RSS watch over the sandbox's "
                    f"processes, CPU time sampled from them, no CPU share")
        what = []
        if "cpu" in self.dirs or self.version == 2:
            what.append("CPU share")
        if self.has_cpu:
            what.append("CPU time")
        if self.has_memory:
            what.append("memory")
        if self.has_pids:
            what.append("processes")
        return f"cgroup v{self.version}: " + ", ".join(what)

    # -- readings -------------------------------------------------------------------------

    def cpu_seconds(self) -> float | None:
        if "cpuacct" in self.dirs:
            v = _read(self.dirs["cpuacct"] / "cpuacct.usage")
            return int(v) / 1e9 if v and v.strip().isdigit() else None
        if self.version == 2 and "unified" in self.dirs:
            for line in (_read(self.dirs["unified"] / "cpu.stat") or "").splitlines():
                k, _, v = line.partition(" ")
                if k == "usage_usec":
                    return int(v) / 1e6
        return None

    def memory_bytes(self) -> int | None:
        if "memory" in self.dirs:
            v = _read(self.dirs["memory"] / "memory.usage_in_bytes")
        elif self.version == 2 and "unified" in self.dirs:
            v = _read(self.dirs["unified"] / "memory.current")
        else:
            return None
        return int(v) if v and v.strip().isdigit() else None

    def oom_kills(self) -> int:
        """How many processes the memory limit killed (or the limit was hit, on old kernels)."""
        if "memory" in self.dirs:
            d = self.dirs["memory"]
            for line in (_read(d / "memory.oom_control") or "").splitlines():
                k, _, v = line.partition(" ")
                if k == "oom_kill" and v.strip().isdigit():
                    return int(v)
            v = _read(d / "memory.memsw.failcnt") or _read(d / "memory.failcnt")
            return 1 if v and v.strip().isdigit() and int(v) > 0 else 0
        if self.version == 2 and "unified" in self.dirs:
            for line in (_read(self.dirs["unified"] / "memory.events") or "").splitlines():
                k, _, v = line.partition(" ")
                if k == "oom_kill" and v.strip().isdigit():
                    return int(v)
        return 0

    def pids_refused(self) -> int:
        d = self.dirs.get("pids") or self.dirs.get("unified")
        if d is None:
            return 0
        for line in (_read(d / "pids.events") or "").splitlines():
            k, _, v = line.partition(" ")
            if k == "max" and v.strip().isdigit():
                return int(v)
        return 0

    def pids(self) -> list[int]:
        out: set[int] = set()
        for d in self.dirs.values():
            for line in (_read(d / "cgroup.procs") or "").split():
                if line.isdigit():
                    out.add(int(line))
        return sorted(out)

    # -- the end --------------------------------------------------------------------------

    def kill_all(self, timeout: float = 10.0) -> bool:
        """SIGKILL every process in the group until none is left; True when it is empty."""
        import signal

        if not self.dirs:
            return True
        unified = self.dirs.get("unified")
        if unified is not None and (unified / "cgroup.kill").exists():
            _write(unified / "cgroup.kill", "1")
        deadline = time.monotonic() + timeout
        while True:
            left = self.pids()
            if not left:
                return True
            if time.monotonic() > deadline:
                return False
            for pid in left:
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
            time.sleep(0.01)

    def remove(self) -> None:
        for d in self.dirs.values():
            for _ in range(100):
                try:
                    os.rmdir(d)
                    break
                except FileNotFoundError:
                    break
                except OSError:   # EBUSY: a process is still exiting
                    time.sleep(0.01)


def _v2_base() -> Path | None:
    """This process's own v2 group, when the unified hierarchy is mounted at /sys/fs/cgroup."""
    if not (ROOT / "cgroup.controllers").exists():
        return None
    rel = None
    for line in (_read(Path("/proc/self/cgroup")) or "").splitlines():
        if line.startswith("0::"):
            rel = line[3:].strip()
    if rel is None:
        return None
    return ROOT / rel.lstrip("/")


def create(memory_mb: int, nproc: int, name: str | None = None) -> Cgroup:
    """A fresh group for one sandbox, with its limits set; a :class:`Cgroup` with no dirs
    (and the reason) when the machine does not let this process make one."""
    name = name or f"box-{os.getpid()}-{secrets.token_hex(4)}"
    mem = int(memory_mb) * 1024 * 1024
    base = _v2_base()
    if base is not None:
        # v2: a leaf below a group of ours (a process may not sit in an inner group that has
        # controllers enabled for its children): base/day4-grader/box-…
        parent = base / PARENT
        try:
            parent.mkdir(exist_ok=True)
            wanted = (_read(base / "cgroup.controllers") or "").split()
            _write(parent / "cgroup.subtree_control",
                   " ".join(f"+{c}" for c in ("cpu", "memory", "pids") if c in wanted))
            box = parent / name
            box.mkdir()
        except OSError as exc:
            return Cgroup(why_not=f"cgroup v2 not writable here ({exc.strerror})")
        _write(box / "memory.max", str(mem))
        _write(box / "memory.swap.max", "0")
        _write(box / "pids.max", str(int(nproc)))
        return Cgroup(2, {"unified": box})
    dirs: dict[str, Path] = {}
    made: dict[str, Path] = {}     # co-mounted controllers (cpu,cpuacct) share one folder
    problems = []
    for ctrl in V1_CONTROLLERS:
        top = ROOT / ctrl
        if not top.is_dir():
            problems.append(f"no {ctrl} controller")
            continue
        real = os.path.realpath(top)
        if real in made:
            dirs[ctrl] = made[real]
            continue
        try:
            (top / PARENT).mkdir(exist_ok=True)
            d = top / PARENT / name
            d.mkdir()
        except OSError as exc:
            problems.append(f"{ctrl}: {exc.strerror}")
            continue
        dirs[ctrl] = made[real] = d
    if "memory" in dirs:
        d = dirs["memory"]
        _write(d / "memory.limit_in_bytes", str(mem))
        _write(d / "memory.memsw.limit_in_bytes", str(mem))   # absent without swap accounting
        _write(d / "memory.swappiness", "0")
    if "pids" in dirs:
        _write(dirs["pids"] / "pids.max", str(int(nproc)))
    if not dirs:
        return Cgroup(why_not="; ".join(problems) or "no cgroup hierarchy")
    return Cgroup(1, dirs, "; ".join(problems))
