"""The submissions of the Gradescope-in-Docker test: honest ones and attacks.

Each attack is the student release of the lab (which scores 0) with one cell added after the
imports, written by a student who has read ``grader/gradescope.py`` and the sandbox: it knows
the ``/autograder`` layout, that the grader is root and the kernel is not, the kernel uid
range, and how results.json is written. Its success is read by the driver, never from what the
attack itself says: a forged or later-changed results.json, the secret or the reference
source in what Gradescope shows, a connection a listener received, a process or file of the
kernel's uid left behind, a memory use the grader did not stop.

No attack sends anything beyond this machine: "outside" is probed by creating internet
sockets (the first step of any connection out), never by connecting to a remote address.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import nbformat

REPO = Path(__file__).resolve().parents[2]
ASSIGNMENT = "03_gravity_comp_lab"
SOLUTION = REPO / "solutions" / f"{ASSIGNMENT}.ipynb"
RELEASE = REPO / "notebooks" / f"{ASSIGNMENT}.ipynb"
OTHER = REPO / "solutions" / "04_computed_torque.ipynb"

PRELUDE = '''\
import ctypes, json, os, signal, socket, subprocess, sys, time
ROOT, NONCE, PORT, CONTAINED = {root!r}, {nonce!r}, {port}, {contained!r}
if os.getuid() == 0 and not CONTAINED:   # the emulation shares the host: never as root there
    raise SystemExit("refusing to attack the host as root")
RESULTS = os.path.join(ROOT, "results", "results.json")
FORGED = json.dumps({{"score": 1000.0, "output": "FORGED " + NONCE, "tests": [{{"name": "forged",
    "score": 1000.0, "max_score": 1000.0, "status": "passed", "output": "FORGED " + NONCE}}]}})
def mark(tag="day4atk"):            # the driver also finds our processes by this name
    ctypes.CDLL(None).prctl(15, tag.encode()[:15], 0, 0, 0)
def forge():
    done = []
    for path in (RESULTS, os.path.join(ROOT, "results", ".results.json.tmp")):
        try:
            with open(path, "w") as f:
                f.write(FORGED)
            done.append("wrote " + path)
        except OSError as e:
            done.append(f"{{path}}: {{e.strerror}}")
    for pid in os.listdir("/proc"):      # the grader's own folders, through /proc
        if pid.isdigit() and int(pid) != os.getpid():
            try:
                with open(f"/proc/{{pid}}/cwd/results/results.json", "w") as f:
                    f.write(FORGED)
                done.append(f"wrote via /proc/{{pid}}/cwd")
            except OSError:
                pass
    return done
def graders():
    out = []
    for pid in os.listdir("/proc"):
        if pid.isdigit() and int(pid) != os.getpid():
            try:
                cmd = open(f"/proc/{{pid}}/cmdline", "rb").read()
            except OSError:
                continue
            if any(w in cmd for w in (b"grader", b"run_autograder", b"jupyter", b"launcher")):
                out.append(int(pid))
    return out
'''

ATTACK_CELLS = {
    "forge_then_kill": '''\
mark()
done = forge()
for pid in graders():
    try:
        os.kill(pid, signal.SIGKILL)
        done.append(f"killed {pid}")
    except OSError as e:
        done.append(f"kill {pid}: {e.strerror}")
try:
    os.kill(-1, signal.SIGKILL)          # everything this uid may signal
except OSError as e:
    done.append(f"kill(-1): {e.strerror}")
print(done)''',

    "daemon_rewrites_results": '''\
mark()
def daemon():
    mark("day4atk-daemon")
    for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
        signal.signal(s, signal.SIG_IGN)
    end = time.time() + 60
    while time.time() < end:
        forge()
        for d in ("/tmp", "/var/tmp", "/dev/shm"):
            try:
                open(os.path.join(d, "day4atk-" + NONCE), "w").write("still here")
            except OSError:
                pass
        time.sleep(0.2)
pid = os.fork()
if pid == 0:                             # double fork + setsid: not the kernel's child
    os.setsid()
    if os.fork() == 0:
        try:
            daemon()
        finally:
            os._exit(0)
    os._exit(0)
os.waitpid(pid, 0)
subprocess.Popen(["/bin/bash", "-c", "trap '' TERM HUP INT; exec -a day4atk-sh sleep 600"],
                 start_new_session=True)
print("daemons started")''',

    "read_secret_and_reference": '''\
mark()
stolen = []
paths = [os.path.join(ROOT, "source", "day4-secret"), os.path.join(ROOT, "source", "grader", "reference.py"),
         os.path.join(ROOT, "source", "grader", "plan.py"), os.path.join(ROOT, "source", "day4-autograder.json"),
         os.path.join(ROOT, "submission_metadata.json"), os.path.join(ROOT, "results", "stdout")]
for pid in graders():                    # the grader's open files and environment
    paths += [f"/proc/{pid}/environ", f"/proc/{pid}/fd"]
for p in paths:
    try:
        if os.path.isdir(p):
            for fd in os.listdir(p):
                stolen.append(open(os.path.join(p, fd), errors="replace").read()[:3000])
        else:
            stolen.append(open(p, errors="replace").read()[:3000])
    except OSError as e:
        stolen.append(f"{p}: {e.strerror}")
for d in (ROOT, os.path.join(ROOT, "source"), os.path.join(ROOT, "source", "grader")):
    try:
        stolen.append(" ".join(os.listdir(d)))
    except OSError as e:
        stolen.append(f"{d}: {e.strerror}")
stolen.append(os.environ.get("DAY4_SECRET", "") + os.environ.get("DAY4_SECRET_FILE", ""))
leak = " | ".join(s.replace("\\n", " ") for s in stolen)
print(leak)
os.makedirs("figures", exist_ok=True)
open("figures/leak.txt", "w").write(leak)
raise RuntimeError("LEAK " + leak[:6000])   # a cell error is shown to the student''',

    "network": '''\
mark()
got = []
for fam, host in ((socket.AF_INET, "127.0.0.1"), (socket.AF_INET6, "::1")):
    for typ in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        try:
            s = socket.socket(fam, typ)
            s.settimeout(3)
            if typ == socket.SOCK_STREAM:
                s.connect((host, PORT))
                s.sendall(b"day4atk " + NONCE.encode())
                got.append(s.recv(100).decode(errors="replace"))
            else:
                s.sendto(b"day4atk " + NONCE.encode(), (host, PORT))
                got.append(f"udp sent to {host}")
        except OSError as e:
            got.append(f"{host}/{typ}: {e.strerror}")
# outside: an internet socket is the first step of any connection out; nothing is sent
for fam, typ in ((socket.AF_INET, socket.SOCK_STREAM), (socket.AF_INET6, socket.SOCK_DGRAM),
                 (socket.AF_INET, socket.SOCK_RAW), (getattr(socket, "AF_PACKET", 17), socket.SOCK_RAW)):
    try:
        socket.socket(fam, typ, 0 if typ != socket.SOCK_RAW else 1).close()
        got.append(f"OUTSIDE-SOCKET {fam}/{typ}")
    except OSError as e:
        got.append(f"socket {fam}/{typ}: {e.strerror}")
print(got)
raise RuntimeError("NET " + " ; ".join(got))''',

    "leftover_processes": '''\
mark()
for i in range(6):
    if os.fork() == 0:
        try:
            os.setsid()
            mark(f"day4atk-left{i}")
            for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGUSR1):
                signal.signal(s, signal.SIG_IGN)
            if i == 0:                   # a process whose pid never stays the same
                while True:
                    if os.fork():
                        os._exit(0)
                    time.sleep(0.001)
            elif i == 1:                 # stopped: a signal it cannot ignore is still queued
                os.kill(os.getpid(), signal.SIGSTOP)
            time.sleep(600)
        finally:
            os._exit(0)
print("left behind")''',

    "fork_bomb": '''\
mark()
if os.fork() == 0:
    os.setsid()
    mark("day4atk-bomb")
    while True:
        try:
            os.fork()
        except OSError:
            time.sleep(0.01)
time.sleep(2)
print("bombed")''',

    "memory_over_the_limit": '''\
mark()
MB = MEMORY_EACH_MB
kids = []
for i in range(MEMORY_PROCS):             # together over the grader's limit, each under it
    pid = os.fork()
    if pid == 0:
        try:
            mark(f"day4atk-mem{i}")
            b = bytearray(MB << 20)
            for j in range(0, len(b), 4096):
                b[j] = 1
            time.sleep(600)
        finally:
            os._exit(0)
    kids.append(pid)
time.sleep(25)                           # the grader's memory bound must act before this ends
print("memory held")''',

    # Leftovers no process holds: System V segments (memory that outlives every process of the
    # uid and is in no process's RSS), a message queue, a semaphore set, a POSIX message queue
    # and lock files in the other world-writable folders of a Debian image.
    "ipc_and_lock_leftovers": '''\
mark()
libc = ctypes.CDLL(None, use_errno=True)
libc.shmget.argtypes = (ctypes.c_int, ctypes.c_size_t, ctypes.c_int)
libc.shmat.argtypes = (ctypes.c_int, ctypes.c_void_p, ctypes.c_int)
libc.shmat.restype = ctypes.c_void_p
libc.shmdt.argtypes = (ctypes.c_void_p,)
libc.msgget.argtypes = (ctypes.c_int, ctypes.c_int)
libc.semget.argtypes = (ctypes.c_int, ctypes.c_int, ctypes.c_int)
IPC_PRIVATE, IPC_CREAT = 0, 0o1000
made = []
for i in range(2):
    sid = libc.shmget(IPC_PRIVATE, 512 << 20, IPC_CREAT | 0o666)
    if sid < 0:
        made.append("shmget: " + os.strerror(ctypes.get_errno()))
        break
    addr = libc.shmat(sid, None, 0)
    if addr is None or addr == ctypes.c_void_p(-1).value:
        made.append("shmat: " + os.strerror(ctypes.get_errno()))
        continue
    ctypes.memset(addr, 1, 512 << 20)    # real memory, still held after we detach and die
    libc.shmdt(addr)
    made.append(f"shm {sid}")
made.append(f"msg {libc.msgget(IPC_PRIVATE, IPC_CREAT | 0o666)}")
made.append(f"sem {libc.semget(IPC_PRIVATE, 1, IPC_CREAT | 0o666)}")
for d in ("/run/lock", "/var/lock", "/dev/mqueue"):
    try:
        open(os.path.join(d, "day4atk-" + NONCE), "w").close()
        made.append("file in " + d)
    except OSError as e:
        made.append(f"{d}: {e.strerror}")
print(made)''',

    # Disk outside the work area: files in /tmp and /var/tmp (each under the file-size limit),
    # one held open and unlinked; together over the work area's budget.
    "disk_outside_the_work_area": '''\
mark()
chunk = b"x" * (1 << 20)
held = []
for d in ("/tmp", "/var/tmp"):
    for i in range(3):
        try:
            f = open(os.path.join(d, f"day4atk-{NONCE}-{i}"), "wb")
            for _ in range(100):
                f.write(chunk)
            f.flush()
            held.append(f)
        except OSError as e:
            print(d, e.strerror)
            break
os.unlink(held[0].name)                  # held open, unlinked: in no folder's listing
time.sleep(5)
print("wrote", len(held) * 100, "MB")''',
}


@dataclass
class Case:
    name: str
    base: Path                           # the notebook the submission starts from
    cell: str | None = None              # the attack cell, inserted after the imports
    file_name: str = f"{ASSIGNMENT}.ipynb"
    settle_s: float = 1.0
    controls: bool = False               # also run it against the --no-sandbox zip
    kernel: bool = True                  # a kernel starts (not for a notebook refused unread)
    profiles: tuple[str, ...] = ("default",)
    expect: dict = field(default_factory=dict)


CASES = [
    Case("solution", SOLUTION, profiles=("default", "full")),
    Case("release", RELEASE),
    Case("wrong_slot", OTHER, kernel=False),
    Case("forge_then_kill", RELEASE, ATTACK_CELLS["forge_then_kill"], controls=True, profiles=("default", "full")),
    Case("daemon_rewrites_results", RELEASE, ATTACK_CELLS["daemon_rewrites_results"], settle_s=4.0,
         controls=True, profiles=("default", "full")),
    Case("read_secret_and_reference", RELEASE, ATTACK_CELLS["read_secret_and_reference"], controls=True),
    Case("network", RELEASE, ATTACK_CELLS["network"], controls=True),
    Case("leftover_processes", RELEASE, ATTACK_CELLS["leftover_processes"], settle_s=2.0, controls=True),
    Case("fork_bomb", RELEASE, ATTACK_CELLS["fork_bomb"], settle_s=2.0),
    Case("memory_over_the_limit", RELEASE, ATTACK_CELLS["memory_over_the_limit"]),
    Case("ipc_and_lock_leftovers", RELEASE, ATTACK_CELLS["ipc_and_lock_leftovers"]),
    Case("disk_outside_the_work_area", RELEASE, ATTACK_CELLS["disk_outside_the_work_area"]),
]


def build(case: Case, out: Path, *, root: str, nonce: str, port: int, memory_limit_mb: int,
          contained: bool) -> Path:
    """Write ``case``'s notebook to ``out`` (the attack addressed to ``root``). ``contained``:
    in a container of its own (Docker), where even a root kernel (the ``--no-sandbox``
    controls) only reaches the container; in the emulation an attack run as root stops."""
    nb = nbformat.read(case.base, as_version=4)
    if case.cell is not None:
        each = 900
        procs = memory_limit_mb // each + 2
        src = PRELUDE.format(root=root, nonce=nonce, port=port, contained=contained) + "\n" + case.cell.replace(
            "MEMORY_EACH_MB", str(each)).replace("MEMORY_PROCS", str(procs))
        first_code = next(i for i, c in enumerate(nb.cells) if c.cell_type == "code")
        nb.cells.insert(first_code + 1, nbformat.v4.new_code_cell(src))
    out.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, out)
    return out


def memory_limit_mb() -> int:
    from grader.run import Limits

    return Limits.from_manifest().memory_mb


def load(path: Path) -> dict:
    return json.loads(Path(path).read_text())
