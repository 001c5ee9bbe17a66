"""grader.sandbox.procs and box.Usage: a sandbox's processes and CPU, as Linux accounts for them.

Real processes, no mocks: a busy child, a child that ends and is reaped (its CPU must still be
counted through its reaper), a setsid grandchild, and a pid that is not the sandbox's.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from grader.sandbox import procs
from grader.sandbox.box import Usage

BURN = "import time\nend = time.process_time() + {s}\nwhile time.process_time() < end: pass\n"


def test_usage_charges_the_sandboxs_cpu_when_it_is_more_than_the_kernels_own_time():
    a = Usage(wall=10.0, waited=1.0, main_cpu=2.0, cpu=3.0)
    b = Usage(wall=40.0, waited=25.0, main_cpu=3.0, cpu=33.0)
    d = b.since(a)
    assert (d.wall, d.waited, d.main_cpu, d.cpu) == (30.0, 24.0, 1.0, 30.0)
    assert d.own == 6.0                  # the kernel waited 24 s of 30 for a core…
    assert d.charged == 30.0             # …but its own processes used 30 s: that is its time
    assert d.background == 29.0
    quiet = Usage(wall=30.0, waited=24.0, main_cpu=1.0, cpu=1.5)   # the machine's other work
    assert quiet.charged == 6.0 and quiet.background == 0.5


def test_a_busy_child_is_in_the_tree_and_its_cpu_counts():
    p = subprocess.Popen([sys.executable, "-c", BURN.format(s=30)])
    try:
        deadline = time.monotonic() + 60
        while procs.cpu_s(p.pid)[0] < 0.3 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert p.pid in procs.tree(os.getpid())
        assert procs.alive(p.pid)
        assert procs.tree_cpu_s(os.getpid()) >= procs.cpu_s(p.pid)[0] >= 0.3
    finally:
        p.kill()
        p.wait()
    assert not procs.alive(p.pid)


def test_an_ended_and_reaped_process_is_counted_through_its_reaper():
    """A middle process runs a child that burns 0.5 s and reaps it: the tree rooted at the
    middle one still counts that CPU after the child is gone (cutime/cstime)."""
    r, w = os.pipe()
    code = (f"import os, subprocess, sys\n"
            f"subprocess.run([sys.executable, '-c', {BURN.format(s=0.5)!r}])\n"
            f"os.write({w}, b'x')\nimport time\ntime.sleep(60)\n")
    mid = subprocess.Popen([sys.executable, "-c", code], pass_fds=(w,))
    os.close(w)
    try:
        assert os.read(r, 1) == b"x"
        assert procs.children(mid.pid) == []           # the burner has ended and been reaped
        assert procs.cpu_s(mid.pid)[1] >= 0.4           # …into its reaper's accounts
        assert procs.tree_cpu_s(mid.pid) >= 0.4
    finally:
        os.close(r)
        mid.kill()
        mid.wait()


def test_a_setsid_grandchild_is_still_in_the_tree():
    code = ("import os, time\n"
            "if os.fork() == 0:\n    os.setsid()\n    time.sleep(60)\n    os._exit(0)\n"
            "time.sleep(60)\n")
    p = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 30
        while len(procs.tree(p.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        family = procs.tree(p.pid)
        assert len(family) == 2 and family[0] == p.pid
    finally:
        for pid in procs.tree(p.pid)[::-1]:
            os.kill(pid, signal.SIGKILL)
        p.wait()


def test_the_main_threads_schedstat():
    m = procs.main_thread(os.getpid())
    if m is None:
        pytest.skip("no /proc/PID/task/PID/schedstat on this kernel")
    run, waited = m
    end = time.process_time() + 0.2
    while time.process_time() < end:
        pass
    assert procs.main_thread(os.getpid())[0] >= run + 0.15
    assert procs.main_thread(None) is None and procs.main_thread(2 ** 22 + 12345) is None


def test_signal_if_signals_only_what_is_still_ours():
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        assert not procs.signal_if(p.pid, signal.SIGKILL, lambda pid: False)
        assert procs.alive(p.pid)
        assert procs.signal_if(p.pid, signal.SIGKILL, lambda pid: pid == p.pid)
        assert p.wait(timeout=30) == -signal.SIGKILL
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert not procs.signal_if(p.pid, signal.SIGKILL, lambda pid: True)   # gone: nothing sent
    assert procs.status_uid(os.getpid()) == os.getuid()


def test_a_polled_folder_is_counted_by_descriptor_never_through_a_link(tmp_path):
    from grader.sandbox import box

    area = tmp_path / "area"
    (area / "sub").mkdir(parents=True)
    (area / "sub" / "data").write_bytes(b"x" * 300_000)
    big = tmp_path / "outside.bin"
    big.write_bytes(b"y" * 3_000_000)
    (area / "link").symlink_to(big)                 # a link to a big file is one entry, 0 bytes
    (area / "dirlink").symlink_to(tmp_path, target_is_directory=True)
    total, seen = box._tree_bytes(area)
    assert seen == 4 and 300_000 <= total < 1_000_000
    fd = os.open(tmp_path, os.O_RDONLY | os.O_DIRECTORY)
    try:                                            # relative to a folder's descriptor, as polled
        assert box._tree_bytes("area", dir_fd=fd) == (total, seen)
    finally:
        os.close(fd)
    for i in range(30):
        (area / f"f{i}").touch()
    assert box._tree_bytes(area, stop_after=10)[1] > 10    # stops soon after the bound


def test_the_seccomp_filters_socket_families_are_linuxs():
    import socket

    from grader.sandbox import seccomp

    assert seccomp.INET_FAMILIES == (socket.AF_INET, socket.AF_INET6, socket.AF_PACKET, socket.AF_VSOCK)
