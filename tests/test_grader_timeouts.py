"""Timeouts, graded end to end in the real sandbox: a cell that loops, a loop that swallows
the interrupt, a graded function that hangs only at hidden inputs. Each is a graded failure
with a reason; everything it does not touch still earns its points; no grader error."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fixtures import hostile
from test_grader_hostile import failing, message

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parent.parent
LIMITS = ["--cell-timeout", "5", "--probe-timeout", "8", "--timeout", "200", "--interrupt-grace", "2"]


def grader(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "grader", *args], cwd=REPO, env=dict(os.environ),
                          capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    root = tmp_path_factory.mktemp("timeouts")
    subs = root / "subs"
    for name in ("loop", "stubborn", "probe_hang"):
        hostile.BUILDERS[name](subs / name)
    out = root / "report.json"
    proc = grader(str(subs), "-j", "2", "--json", str(out), "--quiet", *LIMITS)
    assert proc.returncode == 1, proc.stderr[-3000:]
    data = json.loads(out.read_text())
    by = {s["student"]: s for s in data["submissions"]}
    for name, r in by.items():
        assert r["grader_error"] is None, (name, r["errors"])
        assert "seccomp" in r["sandbox"], r["sandbox"]      # graded in the real sandbox
    return by


def test_infinite_loop_times_out_one_cell(reports):
    r = reports["loop"]
    assert [e["kind"] for e in r["cell_errors"]] == ["timeout"]
    assert failing(r) == {"figure"}
    assert "timed out" in message(r, "figure")


def test_loop_swallowing_interrupts_is_killed_and_the_rest_replayed(reports):
    r = reports["stubborn"]
    assert "timeout" in [e["kind"] for e in r["cell_errors"]]
    # the payload cell is skipped after the restart; only what needs its result fails
    assert failing(r) == {"metrics"}
    assert "timed out" in message(r, "metrics")


def test_probe_timeout_fails_only_that_check(reports):
    r = reports["probe_hang"]
    assert "run_payload" in failing(r)
    assert "did not finish" in message(r, "run_payload")
    # the checks probed before it and after it keep their points
    for ok in ("gc_torque", "pd_torque", "run_nogc", "run_gc", "steady_error"):
        assert ok not in failing(r), (ok, message(r, ok))


FORK_MEMORY = '''\
import os, time
pids = []
for _ in range(5):
    pid = os.fork()
    if pid == 0:
        block = bytearray(450 * 1024 * 1024)      # each under the per-process limit
        for i in range(0, len(block), 4096):
            block[i] = 1
        time.sleep(60)
        os._exit(0)
    pids.append(pid)
time.sleep(30)'''


def test_many_processes_together_over_the_memory_limit_are_stopped(tmp_path):
    """RLIMIT_AS bounds each process; the sandbox's cgroup (or, without one, the grader's RSS
    watch) bounds all of the kernel's together.

    Five children of 450 MB each: every one stays under the per-process address-space limit
    (the kernel's own ~1.2 GB of address space, most of it the warm parent's shared pages,
    plus its block), all of them together (2250 MB of their own) are over the 2000 MB."""
    import nbformat

    from grader import grade

    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(FORK_MEMORY),
                                         nbformat.v4.new_code_cell("print('after')")],
                                  metadata={"day4": {"assignment": "01_mj_rne"}})
    p = tmp_path / "s" / "01_mj_rne.ipynb"
    p.parent.mkdir()
    p.write_text(nbformat.writes(nb))
    opts = grade.Options(seed=1)
    opts.limits.memory_mb = 2000
    opts.limits.cell_timeout = 40
    r = grade.grade_notebook(p, "s", opts)
    assert r.grader_error is None, r.errors
    died = [e for e in r.cell_errors if e["kind"] == "died"]
    assert died and "used" in died[0]["evalue"] and "limit 2000 MB" in died[0]["evalue"], r.cell_errors
    assert any(h["kind"] == "memory" for h in r.limits_hit), r.limits_hit
