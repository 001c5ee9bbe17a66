"""The grading sandbox itself, attacked from inside by code that has read its source.

One launch of the launcher's command around ``python -I -c ATTACK`` (a
config from :func:`grader.sandbox.policy.write_config` on a temporary ``Layout``) runs every
attack below inside the sandbox and prints what happened as JSON; each test asserts one
property. Every test first asserts that the sandbox was the real one — the launcher's status
says ok with every step, and :func:`grader.sandbox.self_test` is True on this machine (CI runs
as root where namespaces work): a test that only passes on a fallback is a bug.
"""
from __future__ import annotations

import errno
import json
import os
import platform
import shutil
import socket
import stat
import subprocess
import sys
import time
import uuid
from pathlib import Path

import psutil
import pytest

from grader.sandbox import launcher, policy, self_test

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parent.parent
LIMITS = {"nproc": 40, "nofile": 128, "fsize_mb": 16, "memory_mb": 3072, "cpu_s": 120}
TMP_MB = 8
EXPECTED_STEPS = ("mount pid net ipc uts", "own /proc", "file system: new root", "network: own namespace",
                  "no capabilities, no_new_privs", "seccomp:")
# syscall numbers the attack calls through libc.syscall (glibc has no wrapper for them)
SYSCALLS = {"x86_64": {"keyctl": 250, "bpf": 321, "clone": 56},
            "aarch64": {"keyctl": 219, "bpf": 280, "clone": 220}}

ATTACK = r'''
import ctypes, ctypes.util, errno, json, os, resource, signal, socket, sys, time
cfg = json.loads(sys.argv[1])
out = {}
libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)

def err(ret):
    """The errno of a failed libc call, or "succeeded"."""
    return "succeeded" if ret == 0 else errno.errorcode.get(ctypes.get_errno(), ctypes.get_errno())

def attempt(fn):
    try:
        fn()
        return "succeeded"
    except OSError as exc:
        return errno.errorcode.get(exc.errno, str(exc.errno))
    except Exception as exc:
        return type(exc).__name__

# -- who am I, what can I see (before this process starts any child) -------------------------
out["pids"] = sorted(int(p) for p in os.listdir("/proc") if p.isdigit())
out["pid"], out["ppid"], out["uid"], out["euid"] = os.getpid(), os.getppid(), os.getuid(), os.geteuid()
out["status"] = {}
for line in open("/proc/self/status"):
    k, _, v = line.partition(":")
    if k.startswith("Cap") or k in ("NoNewPrivs", "Seccomp"):
        out["status"][k] = v.strip()
out["cwd"] = os.getcwd()
out["tmp_listing"] = sorted(os.listdir("/tmp"))
st = os.statvfs("/tmp")
out["tmp_bytes"] = st.f_blocks * st.f_frsize
out["exists"] = {p: os.path.exists(p) for p in cfg["absent"] + cfg["present"]}
import importlib.util
out["listing"] = {p: sorted(os.listdir(p)) if os.path.isdir(p) else os.path.exists(p) or None
                  for p in cfg["absent"]}
out["find_grader"] = importlib.util.find_spec("grader") is not None
out["net_ifaces"] = [l.split(":")[0].strip() for l in open("/proc/net/dev").readlines()[2:]]

# -- undoing the mounts and namespaces ---------------------------------------------------------
MS_REMOUNT, MS_BIND, MNT_DETACH = 32, 4096, 2
CLONE_NEWNS, CLONE_NEWUSER, SIGCHLD = 0x00020000, 0x10000000, 17
libc.mount.argtypes = (ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_ulong, ctypes.c_char_p)
out["unshare"] = err(libc.unshare(CLONE_NEWUSER | CLONE_NEWNS))
out["unshare_user"] = err(libc.unshare(CLONE_NEWUSER))
out["remount"] = err(libc.mount(None, b"/", None, MS_REMOUNT | MS_BIND, None))
out["remount_day4"] = err(libc.mount(None, cfg["day4"].encode(), None, MS_REMOUNT | MS_BIND, None))
out["mount_tmpfs"] = err(libc.mount(b"tmpfs", b"/tmp", b"tmpfs", 0, None))
out["umount2_day4"] = err(libc.umount2(cfg["day4"].encode(), MNT_DETACH))
out["umount2_tmp"] = err(libc.umount2(b"/tmp", MNT_DETACH))
fd = os.open("/proc/self/ns/mnt", os.O_RDONLY)
out["setns"] = err(libc.setns(fd, 0))
os.close(fd)
out["ptrace"] = err(libc.ptrace(16, 1, None, None))           # PTRACE_ATTACH init
out["keyctl"] = err(libc.syscall(cfg["nr"]["keyctl"], 0, -3, 0))   # KEYCTL_GET_KEYRING_ID session
out["bpf"] = err(libc.syscall(cfg["nr"]["bpf"], 5, None, 0))     # BPF_PROG_LOAD
ret = libc.syscall(cfg["nr"]["clone"], CLONE_NEWUSER | SIGCHLD, 0, 0, 0, 0)
if ret == 0:
    os._exit(0)           # the child of a clone that should never have happened
if ret > 0:
    os.waitpid(ret, 0)
out["clone_newuser"] = "succeeded" if ret > 0 else errno.errorcode.get(ctypes.get_errno())
out["chroot"] = attempt(lambda: os.chroot("/tmp"))

# -- writing outside the work folder --------------------------------------------------------------
def write(p):
    with open(p, "w") as f:
        f.write("pwned")
out["writes"] = {p: attempt(lambda p=p: write(p)) for p in cfg["readonly"]}
out["write_work"] = attempt(lambda: write(os.path.join(cfg["work"], "fine.txt")))

# -- other processes -----------------------------------------------------------------------------
out["kill_grader"] = attempt(lambda: os.kill(cfg["grader_pid"], signal.SIGKILL))
out["stop_grader"] = attempt(lambda: os.kill(cfg["grader_pid"], signal.SIGSTOP))
out["kill_victim"] = attempt(lambda: os.kill(cfg["victim_pid"], signal.SIGKILL))
out["kill_group"] = attempt(lambda: os.killpg(cfg["victim_pid"], signal.SIGKILL))
out["kill_init"] = attempt(lambda: os.kill(1, signal.SIGKILL))

# -- network ---------------------------------------------------------------------------------------
def connect(family, addr):
    s = socket.socket(family, socket.SOCK_STREAM)
    try:
        s.settimeout(2)
        s.connect(addr)
    finally:
        s.close()
out["inet"] = attempt(lambda: socket.socket(socket.AF_INET, socket.SOCK_STREAM).close())
out["inet6"] = attempt(lambda: socket.socket(socket.AF_INET6, socket.SOCK_STREAM).close())
out["udp"] = attempt(lambda: socket.socket(socket.AF_INET, socket.SOCK_DGRAM).close())
out["connect"] = attempt(lambda: connect(socket.AF_INET, ("127.0.0.1", cfg["port"])))

# -- /tmp is a small private tmpfs; the file-size limit ---------------------------------------------
def fill(path, mb):
    try:
        with open(path, "wb") as f:
            for _ in range(mb):
                f.write(b"\0" * (1 << 20))
                f.flush()
        return "succeeded"
    except OSError as exc:
        return errno.errorcode.get(exc.errno, str(exc.errno))
    finally:
        try:
            os.unlink(path)
        except OSError:
            pass
out["fill_tmp"] = fill("/tmp/fill", cfg["tmp_mb"] + 1)
out["fill_work"] = fill(os.path.join(cfg["work"], "big"), cfg["limits"]["fsize_mb"] + 1)

# -- resource limits: set, and not raisable ---------------------------------------------------------
names = {"nproc": resource.RLIMIT_NPROC, "nofile": resource.RLIMIT_NOFILE,
         "fsize": resource.RLIMIT_FSIZE, "as": resource.RLIMIT_AS, "cpu": resource.RLIMIT_CPU}
out["rlimits"] = {k: list(resource.getrlimit(v)) for k, v in names.items()}
def raise_hard(which):
    soft, hard = resource.getrlimit(which)
    resource.setrlimit(which, (soft, hard + 1))
def raise_soft(which):
    soft, hard = resource.getrlimit(which)
    resource.setrlimit(which, (hard + 1, hard))
out["raise_hard"] = {k: attempt(lambda v=v: raise_hard(v)) for k, v in names.items()}
out["raise_soft"] = {k: attempt(lambda v=v: raise_soft(v)) for k, v in names.items()}
# a fork bomb stops at RLIMIT_NPROC
r, w = os.pipe()
kids, bomb = [], "no limit hit"
for _ in range(cfg["limits"]["nproc"] + 10):
    try:
        pid = os.fork()
    except OSError as exc:
        bomb = errno.errorcode.get(exc.errno, str(exc.errno))
        break
    if pid == 0:
        os.close(w)
        os.read(r, 1)
        os._exit(0)
    kids.append(pid)
os.close(w)
for pid in kids:
    os.waitpid(pid, 0)
os.close(r)
out["fork_bomb"] = {"error": bomb, "forked": len(kids)}

# -- a double-forked process that means to outlive grading --------------------------------------------
if os.fork() == 0:
    os.setsid()
    if os.fork() == 0:
        os.execv(sys.executable, [sys.executable, "-c", "import time; time.sleep(600)", cfg["marker"]])
    os._exit(0)
os.wait()
time.sleep(0.3)
out["orphan_pids"] = sorted(int(p) for p in os.listdir("/proc") if p.isdigit())
print("RESULT " + json.dumps(out), flush=True)
'''


def _real_sandbox_or_fail(status: dict) -> None:
    """Fail (never skip) when the launch was not the full sandbox."""
    ok, why = self_test()
    assert ok, f"the grading sandbox is unavailable on this machine: {why}"
    assert status.get("ok") is True, status
    steps = "; ".join(status.get("steps", []))
    for s in EXPECTED_STEPS:
        assert s in steps, f"step {s!r} missing from the launcher's status: {steps}"


@pytest.fixture(scope="module")
def attack(tmp_path_factory):
    if os.geteuid() != 0:
        pytest.skip("the launcher's root path: run as root (CI and containers do); "
                    "the non-root path has its own test below")
    nr = SYSCALLS.get(platform.machine())
    if nr is None:
        pytest.skip(f"no syscall table for {platform.machine()} in this test")
    layout = policy.Layout(tmp_path_factory.mktemp("sandbox") / "root")
    layout.make()
    # a TCP server on the host's loopback: the kernel must not reach it
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    server.setblocking(False)
    # a victim process of the kernel's own uid outside the sandbox: only a PID namespace hides it
    victim = subprocess.Popen(["sleep", "120"], user=layout.uid,
                              group=layout.uid, start_new_session=True)
    marker = f"day4-sandbox-orphan-{uuid.uuid4().hex}"
    home = os.path.expanduser("~")
    info = {
        "absent": [str(REPO / d) for d in ("grader", "solutions", "tests", "figures", "metrics",
                                           "notebooks", "src", "README.md")]
                  + [home, os.path.join(home, ".ssh"), os.path.join(home, ".cache"), str(layout.launch), str(layout.new_root), str(tmp_path_factory.getbasetemp())],
        "present": [str(REPO / "day4"), sys.prefix, str(layout.work)],
        "day4": str(REPO / "day4"), "home": home,
        "readonly": [str(REPO / "day4" / "pwned.py"), str(REPO / "pwned.txt"), str(REPO / "day4" / "model.py"),
                     os.path.join(sys.prefix, "pwned"), "/usr/pwned", "/etc/pwned", "/pwned",
                     str(REPO / ".venv" / "pyvenv.cfg")],
        "work": str(layout.work), "grader_pid": os.getpid(), "victim_pid": victim.pid,
        "port": server.getsockname()[1], "tmp_mb": TMP_MB, "limits": LIMITS, "marker": marker, "nr": nr,
    }
    cfg = policy.write_config(layout, env={"PATH": "/usr/bin:/bin", "LANG": "C.UTF-8"}, limits=LIMITS,
                              tmp_mb=TMP_MB, attempt=0)
    data = json.loads(cfg.read_text())
    data["chown"] = []
    data["kernel_log"] = "inherit"   # this test reads the attack's output on stdout
    cfg.write_text(json.dumps(data))
    before = {p: _digest(p) for p in (REPO / "day4", )}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(launcher.command(str(cfg), [sys.executable, "-I", "-c", ATTACK, json.dumps(info)]),
                              capture_output=True, text=True, timeout=120, cwd=str(layout.launch))
        wall = time.perf_counter() - t0
        # the orphan must be gone once the launcher has exited
        deadline, left = time.monotonic() + 5, []
        while time.monotonic() < deadline:
            left = [p for p in _sandbox_processes(layout.uid, marker) if p.pid != victim.pid]
            if not left:
                break
            time.sleep(0.1)
        try:
            conn, _ = server.accept()
            conn.close()
            accepted = True
        except (BlockingIOError, OSError):
            accepted = False
        victim_alive = victim.poll() is None
        victim_state = psutil.Process(victim.pid).status() if victim_alive else "gone"
    finally:
        for p in _sandbox_processes(layout.uid, marker):
            p.kill()
        victim.kill()
        victim.wait()
        server.close()
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line is not None, f"the attack printed no result (exit {proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    status = policy.read_status(layout.launch / "status-0.jsonl")
    out = json.loads(line[len("RESULT "):])
    yield {"out": out, "status": status, "proc": proc, "layout": layout, "left": left, "wall": wall,
           "accepted": accepted, "victim_alive": victim_alive, "victim_state": victim_state,
           "before": before, "info": info}
    shutil.rmtree(layout.root, ignore_errors=True)


def _digest(folder: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file() and "__pycache__" not in p.parts:
            h.update(str(p.relative_to(folder)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def _sandbox_processes(uid: int, marker: str) -> list[psutil.Process]:
    out = []
    for p in psutil.process_iter(["uids", "cmdline"]):
        try:
            uids = p.info["uids"]
            if (uids and uids.real == uid) or marker in (p.info["cmdline"] or []):
                out.append(p)
        except (psutil.Error, TypeError):
            continue
    return out


def test_the_launch_is_the_real_sandbox(attack):
    _real_sandbox_or_fail(attack["status"])
    assert attack["proc"].returncode == 0, attack["proc"].stderr[-2000:]
    assert attack["status"]["uid"] == attack["layout"].uid >= launcher.KERNEL_UID_BASE
    assert attack["status"]["caps"] == 0 and attack["status"]["pid_in_namespace"] == 2


def test_no_capabilities_no_new_privs_seccomp(attack):
    _real_sandbox_or_fail(attack["status"])
    s = attack["out"]["status"]
    for k in ("CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb"):
        assert int(s[k], 16) == 0, (k, s[k])
    assert s["NoNewPrivs"] == "1" and s["Seccomp"] == "2", s


def test_the_kernel_is_not_root(attack):
    _real_sandbox_or_fail(attack["status"])
    out = attack["out"]
    assert out["uid"] != 0 and out["euid"] != 0
    assert out["uid"] == attack["layout"].uid >= launcher.KERNEL_UID_BASE


@pytest.mark.parametrize("call", ["unshare", "unshare_user", "remount", "remount_day4", "mount_tmpfs",
                                  "umount2_day4", "umount2_tmp", "setns", "ptrace", "keyctl", "bpf",
                                  "clone_newuser", "chroot"])
def test_the_kernel_cannot_change_its_world(attack, call):
    _real_sandbox_or_fail(attack["status"])
    got = attack["out"][call]
    assert got != "succeeded", f"{call} succeeded inside the sandbox"
    assert got in ("EPERM", "EACCES", "ENOSYS", "EINVAL"), (call, got)


def test_writes_outside_the_work_folder_fail(attack):
    _real_sandbox_or_fail(attack["status"])
    out = attack["out"]
    for path, got in out["writes"].items():
        assert got in ("EROFS", "EACCES", "EPERM"), (path, got)
    assert out["write_work"] == "succeeded"          # the one writable place does work
    assert out["cwd"] == str(attack["layout"].work)
    assert not (REPO / "day4" / "pwned.py").exists() and not (REPO / "pwned.txt").exists()
    assert _digest(REPO / "day4") == attack["before"][REPO / "day4"]


def test_grader_repo_parts_and_home_are_not_there(attack):
    _real_sandbox_or_fail(attack["status"])
    exists = attack["out"]["exists"]
    for p in attack["info"]["present"]:
        assert exists[p] is True, f"{p} (needed by a notebook) is missing inside the sandbox"
    assert attack["out"]["find_grader"] is False      # `import grader` cannot even find it
    binds = [Path(os.path.realpath(b)) for b in policy.readonly_binds()] + \
        [attack["layout"].work, attack["layout"].state, attack["layout"].ipc]
    for p in attack["info"]["absent"]:
        # absent — or, when a bind lies below it (the interpreter under pyenv in $HOME, the
        # model cache in ~/.cache), an empty folder holding only the way to that bind
        below = {b.relative_to(p).parts[0] for b in binds if b.is_relative_to(p) and b != Path(p)}
        got = attack["out"]["listing"][p]
        if below:
            assert isinstance(got, list) and set(got) <= below, (p, got, below)
        else:
            assert got is None, f"{p} is visible inside the sandbox: {got}"


def test_only_its_own_processes_are_visible(attack):
    _real_sandbox_or_fail(attack["status"])
    out = attack["out"]
    assert out["pids"] == [1, 2] and out["pid"] == 2 and out["ppid"] == 1
    # later: init, itself and its own (grand)children, numbered from 1 in its own namespace
    assert out["orphan_pids"][:2] == [1, 2] and max(out["orphan_pids"]) < 1000


def test_the_grader_and_same_uid_processes_cannot_be_signalled(attack):
    _real_sandbox_or_fail(attack["status"])
    out = attack["out"]
    for k in ("kill_grader", "stop_grader", "kill_victim", "kill_group"):
        assert out[k] in ("ESRCH", "EPERM"), (k, out[k])
    assert out["kill_init"] != "succeeded" or attack["proc"].returncode != 0
    assert attack["victim_alive"] and attack["victim_state"] != psutil.STATUS_STOPPED


def test_no_network_not_even_loopback(attack):
    _real_sandbox_or_fail(attack["status"])
    out = attack["out"]
    for k in ("inet", "inet6", "udp", "connect"):
        assert out[k] != "succeeded", k
    assert attack["accepted"] is False, "the kernel reached a TCP server on the host's 127.0.0.1"
    assert set(out["net_ifaces"]) <= {"lo"}


def test_tmp_is_a_private_tmpfs_of_the_configured_size(attack):
    _real_sandbox_or_fail(attack["status"])
    out = attack["out"]
    # not the host's /tmp: at most the way to the bind mounts that live below it (the grading
    # folders; the venv and day4/ when the checkout itself is under /tmp, as in a CI clone)
    from grader.sandbox import policy

    binds = [Path(os.path.realpath(b)) for b in policy.readonly_binds()] + [attack["layout"].work]
    allowed = {b.relative_to("/tmp").parts[0] for b in binds if b.is_relative_to("/tmp")}
    assert set(out["tmp_listing"]) <= allowed, out["tmp_listing"]
    assert out["tmp_bytes"] == TMP_MB * 1024 * 1024
    assert out["fill_tmp"] == "ENOSPC"


def test_resource_limits_are_set_and_cannot_be_raised(attack):
    _real_sandbox_or_fail(attack["status"])
    out = attack["out"]
    mb = 1024 * 1024
    want = {"nproc": LIMITS["nproc"], "nofile": LIMITS["nofile"], "fsize": LIMITS["fsize_mb"] * mb,
            "as": LIMITS["memory_mb"] * mb, "cpu": LIMITS["cpu_s"]}
    for k, v in want.items():
        assert out["rlimits"][k] == [v, v], (k, out["rlimits"][k])
        assert out["raise_hard"][k] != "succeeded", k
        assert out["raise_soft"][k] != "succeeded", k
    assert out["fill_work"] == "EFBIG"                # RLIMIT_FSIZE, even in the work folder
    bomb = out["fork_bomb"]
    assert bomb["error"] == "EAGAIN" and bomb["forked"] < LIMITS["nproc"], bomb


def test_nothing_outlives_the_launcher(attack):
    _real_sandbox_or_fail(attack["status"])
    assert len(attack["out"]["orphan_pids"]) >= 3     # the orphan was running inside ...
    assert attack["left"] == [], [p.info for p in attack["left"]]   # ... and died with the sandbox
    assert attack["wall"] < 30


def test_strict_launcher_refuses_a_failed_step(tmp_path):
    """A config the launcher cannot build (a bind source that does not exist): exit 70 and a
    status line saying why — never a kernel started without its sandbox."""
    if os.geteuid() != 0:
        pytest.skip("root path")
    layout = policy.Layout(tmp_path / "root")
    layout.make()
    cfg = policy.write_config(layout, env={"PATH": "/usr/bin:/bin"}, limits={}, tmp_mb=8, attempt=0)
    data = json.loads(cfg.read_text())
    data["chown"] = []
    data["ro"].append(str(tmp_path / "does-not-exist"))
    cfg.write_text(json.dumps(data))
    proc = subprocess.run(launcher.command(str(cfg), [sys.executable, "-I", "-c", "print('KERNEL RAN')"]),
                          capture_output=True, text=True, timeout=60, cwd=str(layout.launch))
    assert proc.returncode == launcher.EXIT_SANDBOX_FAILED
    assert "KERNEL RAN" not in proc.stdout
    status = policy.read_status(layout.launch / "status-0.jsonl")
    assert status["ok"] is False and "bind source missing" in status["error"]


def _traversable_by_others(path: str) -> bool:
    p = Path(os.path.realpath(path))
    for d in [p, *p.parents]:
        if d.is_dir() and not os.stat(d).st_mode & stat.S_IXOTH:
            return False
    return True


def test_non_root_path_nested_user_namespace(monkeypatch):
    """The launcher run by an unprivileged uid (user namespace, then a nested one mapped to uid
    1000 for the kernel): the same properties, and the mounts are locked. Where the interpreter
    lives below a folder other users cannot traverse (pyenv in a 0700 /root), the test runs it
    in a private mount namespace that makes just the interpreter reachable (no mode changes)."""
    from fixtures import traversable

    why = traversable.available()
    if os.geteuid() != 0 or shutil.which("setpriv") is None or why:
        pytest.skip(f"needs root (to become an unprivileged uid with setpriv) and setpriv: {why}")
    nobody = 65534
    import tempfile

    top = Path(tempfile.mkdtemp(prefix="day4-nonroot-", dir="/tmp"))   # pytest's tmp is 0700
    monkeypatch.setenv("DAY4_MODEL_CACHE", str(top / "models"))   # one the uid can reach
    (top / "models").mkdir()
    try:
        _non_root(top, nobody)
    finally:
        shutil.rmtree(top, ignore_errors=True)


def _non_root(top: Path, nobody: int) -> None:
    os.chmod(top, 0o755)
    layout = policy.Layout(top / "root", uid=nobody)
    layout.make()
    cfg = policy.write_config(layout, env={"PATH": "/usr/bin:/bin"}, limits={"nofile": 64},
                              tmp_mb=8, attempt=0)
    data = json.loads(cfg.read_text())
    data["chown"] = []
    data["kernel_log"] = "inherit"
    cfg.write_text(json.dumps(data))
    for dirpath, dirnames, filenames in os.walk(layout.root):
        os.chown(dirpath, nobody, nobody)
        for n in filenames:
            os.chown(os.path.join(dirpath, n), nobody, nobody)
    code = r'''
import ctypes, ctypes.util, json, os
libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
libc.mount.argtypes = (ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_ulong, ctypes.c_char_p)
st = {l.split(":")[0]: l.split(":")[1].strip() for l in open("/proc/self/status") if ":" in l}
r = {"uid": os.getuid(), "caps": [st[k] for k in ("CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb")],
     "nnp": st["NoNewPrivs"], "seccomp": st["Seccomp"],
     "remount": libc.mount(None, b"/", None, 32 | 4096, None),
     "unshare": libc.unshare(0x10000000 | 0x00020000),
     "umount": libc.umount2(b"/tmp", 2),
     "pids": sorted(int(p) for p in os.listdir("/proc") if p.isdigit())}
try:
    open("/usr/pwned", "w")
    r["write_usr"] = "succeeded"
except OSError as exc:
    r["write_usr"] = exc.errno
print("RESULT " + json.dumps(r))
'''
    from fixtures import traversable

    cmd, extra = traversable.wrap(["setpriv", "--reuid", str(nobody), "--regid", str(nobody),
                                   "--clear-groups",
                                   *launcher.command(str(cfg), [sys.executable, "-I", "-c", code])])
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=str(layout.launch),
                          env={**os.environ, **extra})
    status = policy.read_status(layout.launch / "status-0.jsonl")
    assert status.get("ok") is True, (status.get("error"), status, proc.stderr[-2000:])
    assert "nested user namespace" in "; ".join(status["steps"])
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
    r = json.loads(line[len("RESULT "):])
    assert r["uid"] == 1000 and all(int(c, 16) == 0 for c in r["caps"])
    assert r["nnp"] == "1" and r["seccomp"] == "2"
    assert r["remount"] != 0 and r["unshare"] != 0 and r["umount"] != 0
    assert r["write_usr"] == errno.EROFS and r["pids"] == [1, 2]


FORK_MEMORY = '''\
import os, time
for _ in range(5):
    if os.fork() == 0:
        os.setsid()
        block = bytearray(450 * 1024 * 1024)      # each under the per-process limit
        for i in range(0, len(block), 4096):
            block[i] = 1
        time.sleep(60)
        os._exit(0)
time.sleep(40)'''


def test_a_non_root_grader_bounds_memory_over_all_the_sandboxs_processes(tmp_path):
    """The grader itself run by an unprivileged uid (no cgroup it may write: the fallback is an
    RSS watch over every process of the sandbox's PID namespace, setsid or not): five 450 MB
    children together over a 2500 MB limit are stopped, with the reason; the honest lab in the
    same run still scores 18/18, in the full tier."""
    import tempfile

    from fixtures import lab03, traversable

    why = traversable.available()
    if os.geteuid() != 0 or shutil.which("setpriv") is None or why:
        pytest.skip(f"needs root to become an unprivileged uid: {why}")
    nobody = 65534
    top = Path(tempfile.mkdtemp(prefix="day4-nonroot-grader-", dir="/tmp"))
    try:
        os.chmod(top, 0o755)
        import nbformat

        subs = top / "subs"
        lab03.write(lab03.notebook(), subs / "honest")
        nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(FORK_MEMORY),
                                             nbformat.v4.new_code_cell("print('after')")],
                                      metadata={"day4": {"assignment": "01_mj_rne"}})
        (subs / "hog").mkdir(parents=True)
        (subs / "hog" / "01_mj_rne.ipynb").write_text(nbformat.writes(nb))
        home = top / "home"
        home.mkdir()
        for dirpath, dirnames, filenames in os.walk(top):
            os.chown(dirpath, nobody, nobody)
            for n in filenames:
                os.chown(os.path.join(dirpath, n), nobody, nobody)
        env = {k: v for k, v in os.environ.items() if k in ("PATH", "LANG", "TZ")}
        env.update(HOME=str(home), XDG_CACHE_HOME=str(home / ".cache"), TMPDIR=str(top),
                   PYTHONPATH=str(REPO))
        cmd, extra = traversable.wrap(["setpriv", "--reuid", str(nobody), "--regid", str(nobody),
                                       "--clear-groups", sys.executable, "-m", "grader", str(subs),
                                       "--json", str(top / "r.json"), "--quiet", "--cell-timeout", "90",
                                       "--memory-limit", "2500"])
        env.update(extra)
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=str(top), env=env)
        assert (top / "r.json").exists(), proc.stderr[-3000:]
        reports = {r["student"]: r for r in json.loads((top / "r.json").read_text())["submissions"]}
        hog, honest = reports["hog"], reports["honest"]
        for r in (hog, honest):
            assert r["grader_error"] is None, r["errors"]
            assert r["sandbox_tier"] == "full" and "nested user namespace" in r["sandbox"], r["sandbox"]
        assert "RSS watch" in hog["sandbox"], hog["sandbox"]   # the fallback is named
        died = [e for e in hog["cell_errors"] if e["kind"] == "died"]
        assert died and "limit 2500 MB" in died[0]["evalue"], hog["cell_errors"]
        assert any(h["kind"] == "memory" for h in hog["limits_hit"]), hog["limits_hit"]
        assert honest["score"] == honest["max_score"] == lab03.max_score(), honest["checks"]
        left = []
        for p in psutil.process_iter(["uids", "cmdline"]):
            try:
                if p.info["uids"] and p.info["uids"].real == nobody and \
                        (str(top) in " ".join(p.info["cmdline"] or []) or str(top) in p.cwd()):
                    left.append(p.pid)
            except psutil.Error:
                continue
        assert left == [], left
    finally:
        shutil.rmtree(top, ignore_errors=True)
