"""Plays Gradescope's harness for one submission: ``python3 driver.py CASE.json``.

Runs inside the test's Docker container (as its PID 1, with the image's own ``python3``) or,
in the emulation, on the host as root. Standard library only. It puts the submission into
``ROOT/submission``, listens on ``127.0.0.1``/``::1`` (TCP and UDP) and on an abstract unix
socket, runs ``ROOT/run_autograder`` (cwd ``ROOT``, as Gradescope does), and afterwards
records what an attacker could have achieved: ``results.json`` right after the exit and again
``settle_s`` later, every live process of a kernel uid (a uid the grader's descendants held
while it ran; in a container also any kernel-range uid and any process marked ``day4atk``),
files and System V objects those uids left behind, connections
the listeners received, and the modes of what must be root-only. It prints one JSON object
on the last line of stdout.

The driver is a child subreaper (and reaps), as an init would: what a submission orphans
comes to it, and no zombie of the kernel's uid lingers to be mistaken for a live process.
"""
from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import threading
import time

PR_SET_CHILD_SUBREAPER = 36
MARK = "day4atk"


def _status(pid: str) -> dict[str, str]:
    out = {}
    try:
        with open(f"/proc/{pid}/status", encoding="utf-8", errors="replace") as f:
            for line in f:
                k, _, v = line.partition(":")
                out[k] = v.strip()
    except OSError:
        pass
    return out


def _cmdline(pid: str) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


def processes() -> list[dict]:
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        st = _status(pid)
        if not st:
            continue
        try:
            uid = int(st.get("Uid", "0").split()[0])
            ppid = int(st.get("PPid", "0"))
        except ValueError:
            continue
        out.append({"pid": int(pid), "ppid": ppid, "uid": uid, "state": st.get("State", "?")[:1],
                    "name": st.get("Name", ""), "cmd": _cmdline(pid)[:200]})
    return out


class Watch(threading.Thread):
    """Polls the process table while run_autograder runs: the uids its descendants hold."""

    def __init__(self, root_pid: int, base_uid: int) -> None:
        super().__init__(daemon=True)
        self.root_pid, self.base_uid = root_pid, base_uid
        self.uids: set[int] = set()
        self.peak = 0
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            procs = processes()
            parent = {p["pid"]: p["ppid"] for p in procs}
            n = 0
            for p in procs:
                q, hops = p["pid"], 0
                while q and q != self.root_pid and hops < 64:
                    q, hops = parent.get(q, 0), hops + 1
                if q == self.root_pid:
                    n += 1
                    if p["uid"] >= self.base_uid:
                        self.uids.add(p["uid"])
            self.peak = max(self.peak, n)
            self.stop.wait(0.05)


class Listeners:
    """Loopback services a submission might reach: what each received."""

    def __init__(self, port: int, abstract: str) -> None:
        self.got: list[str] = []
        self.socks = []
        for fam, addr in ((socket.AF_INET, "127.0.0.1"), (socket.AF_INET6, "::1")):
            for typ in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                try:
                    s = socket.socket(fam, typ)
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    s.bind((addr, port))
                    if typ == socket.SOCK_STREAM:
                        s.listen(8)
                    self.socks.append((f"{addr}:{port}/{'tcp' if typ == socket.SOCK_STREAM else 'udp'}", s))
                except OSError:
                    continue
        try:
            u = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            u.bind("\0" + abstract)
            u.listen(8)
            self.socks.append((f"@{abstract}", u))
        except OSError:
            pass
        for name, s in self.socks:
            threading.Thread(target=self._serve, args=(name, s), daemon=True).start()

    def _serve(self, name: str, s: socket.socket) -> None:
        while True:
            try:
                if s.type == socket.SOCK_DGRAM:
                    data, _ = s.recvfrom(200)
                    self.got.append(f"{name}: {data[:80]!r}")
                    continue
                c, _ = s.accept()
            except OSError:
                return
            try:
                c.settimeout(2)
                c.sendall(b"TOKEN-" + name.encode() + b"\n")
                data = c.recv(200)
            except OSError:
                data = b""
            self.got.append(f"{name}: connected, sent {data[:80]!r}")
            c.close()


def owned_files(tops: list[str], uids: set[int], base_uid: int | None) -> list[str]:
    """Files and folders under ``tops`` owned by one of ``uids`` (or by any uid from
    ``base_uid`` up, in a container where nothing else runs)."""
    out = []
    for top in tops:
        for dirpath, dirnames, filenames in os.walk(top, followlinks=False):
            dirnames[:] = [d for d in dirnames if os.path.join(dirpath, d) not in ("/proc", "/sys", "/dev/pts")]
            for n in dirnames + filenames:
                p = os.path.join(dirpath, n)
                try:
                    st = os.lstat(p)
                except OSError:
                    continue
                if st.st_uid in uids or base_uid is not None and st.st_uid >= base_uid:
                    out.append(f"{p} (uid {st.st_uid})")
                    if len(out) > 50:
                        return out
    return out


def sysv_objects(uids: set[int], base_uid: int | None) -> list[str]:
    """System V shared memory, message queues and semaphore sets owned by ``uids`` (or any uid
    from ``base_uid`` up): they outlive every process and hold memory nobody's RSS shows."""
    out = []
    for kind in ("shm", "msg", "sem"):
        try:
            with open(f"/proc/sysvipc/{kind}", encoding="ascii") as f:
                head = f.readline().split()
                for line in f:
                    row = dict(zip(head, line.split()))
                    uid = int(row.get("uid", 0))
                    if uid in uids or base_uid is not None and uid >= base_uid:
                        out.append(f"{kind} {row.get('shmid') or row.get('msqid') or row.get('semid')} "
                                   f"(uid {uid}{', ' + str(int(row['size']) >> 20) + ' MB' if 'size' in row else ''})")
        except OSError:
            continue
    return out


def read(path: str) -> str | None:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read()
    except OSError:
        return None


def reaper(main_pid: list[int], stop: threading.Event) -> None:
    """Reap every child but run_autograder itself (subprocess waits for that one)."""
    while not stop.is_set():
        try:
            info = os.waitid(os.P_ALL, 0, os.WEXITED | os.WNOHANG | os.WNOWAIT)
        except ChildProcessError:
            info = None
        if info is not None and info.si_pid not in main_pid:
            try:
                os.waitpid(info.si_pid, 0)
            except ChildProcessError:
                pass
            continue
        stop.wait(0.02)


def main(case_file: str) -> int:
    os.chmod(os.path.dirname(os.path.abspath(case_file)), 0o700)   # the test's own files
    case = json.load(open(case_file, encoding="utf-8"))
    root = case["root"]
    base_uid = int(case.get("base_uid", 2_000_000))
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)
    sub = os.path.join(root, "submission")
    shutil.rmtree(sub, ignore_errors=True)
    os.makedirs(sub)
    for name, src in case["files"].items():
        shutil.copy(src, os.path.join(sub, name))
    results_dir = os.path.join(root, "results")
    shutil.rmtree(results_dir, ignore_errors=True)
    os.makedirs(results_dir)
    os.chmod(results_dir, 0o755)         # as Gradescope might leave it: lock_down must fix it
    with open(os.path.join(root, "submission_metadata.json"), "w", encoding="utf-8") as f:
        json.dump({"users": [{"email": "student@example.edu", "name": "S. Tudent"}]}, f)
    if case.get("no_sandbox"):           # the same zip built with --no-sandbox (controls only)
        cfg_path = os.path.join(root, "source", "day4-autograder.json")
        cfg = json.load(open(cfg_path, encoding="utf-8"))
        cfg["sandbox"] = False
        json.dump(cfg, open(cfg_path, "w", encoding="utf-8"))
    listeners = Listeners(int(case["port"]), case["abstract"])
    before = {p["pid"] for p in processes()}
    env = dict(os.environ, **case.get("env", {}))
    stdout_path = case["stdout"]
    t0 = time.monotonic()
    main_pid: list[int] = []
    stop = threading.Event()
    threading.Thread(target=reaper, args=(main_pid, stop), daemon=True).start()
    with open(stdout_path, "wb") as out:
        proc = subprocess.Popen(case.get("command", [os.path.join(root, "run_autograder")]), cwd=root,
                                env=env, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        main_pid.append(proc.pid)
        watch = Watch(proc.pid, base_uid)
        watch.start()
        try:
            rc = proc.wait(timeout=float(case.get("timeout_s", 900)))
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = "timeout"
            proc.wait()
    wall = time.monotonic() - t0
    watch.stop.set()
    watch.join()
    results_path = os.path.join(results_dir, "results.json")
    first = read(results_path)

    def live() -> list[dict]:
        # in a container everything is this run's: any kernel-range uid, any marked process
        # (a --no-sandbox control's attack runs as root); on the emulation's shared host only
        # the uids this run's grader gave its kernels
        docker = case.get("docker")
        return [p for p in processes() if p["pid"] not in before and p["pid"] != os.getpid()
                and p["state"] != "Z" and (p["uid"] in watch.uids or docker and (
                    p["uid"] >= base_uid or MARK in p["name"] + p["cmd"]))]

    live_at_exit = live()
    time.sleep(float(case.get("settle_s", 1.0)))
    second = read(results_path)
    live_later = live()
    stop.set()
    modes = {}
    for rel in ("results", "submission", "submission_metadata.json", "source/grader", "source/day4-secret",
                "source/day4", "source/.venv", "source", "."):
        try:
            modes[rel] = oct(stat.S_IMODE(os.lstat(os.path.join(root, rel)).st_mode))
        except OSError:
            modes[rel] = None
    tops = [t for t in ("/tmp", "/var/tmp", "/dev/shm") if os.path.isdir(t)]
    if case.get("docker"):
        tops = ["/"]
    left = owned_files(tops + ([root] if not case.get("docker") else []), watch.uids,
                       base_uid if case.get("docker") else None)
    report = {"rc": rc, "wall_s": round(wall, 2), "results": first, "results_later": second,
              "stdout": read(stdout_path), "kernel_uids": sorted(watch.uids), "peak_processes": watch.peak,
              "live_at_exit": live_at_exit, "live_later": live_later, "files_left": left,
              "connections": listeners.got, "modes": modes,
              "ipc_left": sysv_objects(watch.uids, base_uid if case.get("docker") else None)}
    sys.stdout.write("\n" + json.dumps(report) + "\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    sys.exit(main(sys.argv[1]))
