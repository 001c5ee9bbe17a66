"""The container tier's own work per submission, each piece timed alone (part of
``bench/gradescope_overhead.py``; root only, like the tier).

Grading the lab twice in a row on the same machine differs by up to ±0.5 s here (a shared
virtual machine: identical runs differ that much in CPU time too), so a difference of 0.1 s
between two tiers cannot be read off a few whole gradings. What the tier adds to a grading is
a short list of things the grader and the launcher do and ``--no-sandbox`` does not; each is
measured here many times, paired with what ``none`` does instead:

1. **start**: the sandbox's folders, the launcher's configuration, the launcher itself (a
   root process that forks, drops the kernel to a fresh uid, sets limits and the seccomp
   filter, then execs) until it reports the sandbox ready — against ``none``'s folders and
   the same program started directly. The program is ``/bin/sleep``, so only the wrapping
   is timed.
2. **end**: ``Sandbox.end`` (the launcher told to end, every process of the uid killed and
   checked), ``collect`` and ``close`` (the uid's files in the shared temporary folders
   removed) — against ``none``'s kill and wait of the same program.
3. **watch**: one round of what the grader polls every 0.25 s while a cell runs in this tier
   (the kernel's time accounts, the work area's size, the uid's files in /tmp, /var/tmp and
   /dev/shm, memory where no cgroup counts it), and one time-accounts read (two per cell),
   scaled to the lab: ``duration / 0.25`` rounds and ``2 × code cells`` reads.

The sum is the tier's own cost. What it does not include, a slower kernel inside the
restrictions (seccomp on every system call, the uid, rlimits), is small by construction
(a BPF filter of ~100 instructions per call) and shows, if it is ever large, in the
end-to-end comparison beside it.
"""
from __future__ import annotations

import os
import shutil
import signal
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

PROGRAM = ["/bin/sleep", "30"]   # reachable by every uid; ended by the grader, as a kernel is
POLL_S = 0.25                    # grader.run._Runner._watch_budget's period


def _sandbox(tier: str):
    from grader.sandbox import box, policy

    layout = policy.Layout(Path(tempfile.mkdtemp(prefix="day4-tiercost-")))
    return box.Sandbox(layout, tier), layout


def _wait_ready(status: Path, timeout: float = 20.0) -> None:
    from grader.sandbox import policy

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        st = policy.read_status(status) if status.exists() else {"pending": True}
        if st.get("ok"):
            return
        if not st.get("pending"):
            raise RuntimeError(f"the sandbox did not start: {st.get('error')}")
        time.sleep(0.0005)
    raise RuntimeError("the launcher reported nothing")


def one_lifecycle(tier: str) -> tuple[float, float]:
    """``(start s, end s)`` of one sandbox of ``tier`` (``container`` or ``none``) around
    :data:`PROGRAM`."""
    from grader.sandbox import box as sandbox_box
    from grader.sandbox.launcher import command

    t0 = time.perf_counter()
    box, layout = _sandbox(tier)
    box.prepare()
    if tier == "none":
        proc = subprocess.Popen(PROGRAM, cwd=str(layout.launch), stdin=subprocess.DEVNULL)
    else:
        cfg = box.config(0, {"PATH": "/usr/bin:/bin"}, {})
        proc = subprocess.Popen(command(str(cfg), PROGRAM), cwd=str(layout.launch),
                                stdin=subprocess.DEVNULL)
        _wait_ready(box.current.status)
        box.started()
    t1 = time.perf_counter()
    try:
        if tier == "none":
            proc.send_signal(signal.SIGKILL)    # jupyter_client's shutdown_kernel(now=True)
            proc.wait()
        else:
            box.end()
            proc.wait()
        box.collect()
    finally:
        box.close()
        sandbox_box.remove_root(box, layout.root)
    return t1 - t0, time.perf_counter() - t1


def watch_round_s(rounds: int = 20) -> tuple[float, float]:
    """``(one polling round, one time-accounts read)`` on a live container sandbox, medians."""
    from grader.sandbox import box as sandbox_box
    from grader.sandbox.launcher import command

    box, layout = _sandbox("container")
    box.prepare()
    cfg = box.config(0, {"PATH": "/usr/bin:/bin"}, {})
    proc = subprocess.Popen(command(str(cfg), PROGRAM), cwd=str(layout.launch), stdin=subprocess.DEVNULL)
    polls, reads = [], []
    try:
        _wait_ready(box.current.status)
        box.started()
        for _ in range(rounds):
            t = time.perf_counter()
            box.usage()
            if not box.cgroup.has_memory:
                box.memory_bytes()
            box.full_now()
            box.disk_bytes()
            box.outside_bytes()
            polls.append(time.perf_counter() - t)
            t = time.perf_counter()
            box.usage()
            reads.append(time.perf_counter() - t)
    finally:
        box.end()
        proc.wait()
        box.close()
        sandbox_box.remove_root(box, layout.root)
    return statistics.median(polls), statistics.median(reads)


def measure(duration_s: float, code_cells: int, rounds: int = 15) -> dict:
    """The tier's own cost for a grading of ``duration_s`` with ``code_cells`` code cells:
    ``{"start_s", "end_s", "watch_s", "total_s", "rounds"}`` (start and end: medians of the
    paired differences ``container − none`` over ``rounds`` alternating pairs)."""
    one_lifecycle("container"), one_lifecycle("none")     # untimed: caches
    d_start, d_end = [], []
    for i in range(rounds):
        order = ("container", "none") if i % 2 == 0 else ("none", "container")
        got = {tier: one_lifecycle(tier) for tier in order}
        d_start.append(got["container"][0] - got["none"][0])
        d_end.append(got["container"][1] - got["none"][1])
    poll, read = watch_round_s()
    watch = poll * duration_s / POLL_S + read * 2 * code_cells
    start, end = statistics.median(d_start), statistics.median(d_end)
    return {"start_s": start, "end_s": end, "watch_s": watch, "poll_round_s": poll,
            "accounts_read_s": read, "total_s": start + end + watch, "rounds": rounds,
            "start_range_s": [min(d_start), max(d_start)], "end_range_s": [min(d_end), max(d_end)]}


if __name__ == "__main__":
    import json
    import sys

    repo = Path(__file__).resolve().parent.parent
    sys.path.insert(0, str(repo))
    if os.geteuid() != 0 or shutil.which("sleep") is None:
        raise SystemExit("tier_cost: the container tier needs root")
    print(json.dumps(measure(float(sys.argv[1]) if len(sys.argv) > 1 else 3.5,
                             int(sys.argv[2]) if len(sys.argv) > 2 else 30), indent=1))
