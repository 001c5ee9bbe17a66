"""Grading overhead: a full grading vs a bare nbclient execution of the same notebook.

    python bench/grading_overhead.py [-n 5] [NOTEBOOK]

Alternates, on the same machine in one run, N bare executions of the notebook (a plain
``nbclient.NotebookClient``, the same ``python3`` kernel, a fresh temporary folder as cwd
and output folder) with N full gradings (``grader.grade.grade_notebook``, the in-process
API: sandboxed kernel, every cell, every probe, every reference comparison, figure and
metrics checks). One untimed run of each comes first (imports, disk caches, the grader's
per-process caches of deterministic reference results). Each grading uses a new student
id, so its hidden cases (and their reference results) are new every time — as in a batch.

Prints the medians and their ratio; the goal is a ratio ≤ 1.3. Nothing here is a test:
speed depends on the machine.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

GOAL = 1.3


def bare_run(path: Path) -> float:
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    tmp = Path(tempfile.mkdtemp(prefix="day4-bench-bare-"))
    pp = os.environ.get("PYTHONPATH")
    env = {**os.environ, "PYTHONPATH": str(REPO) + (os.pathsep + pp if pp else ""),
           "MPLBACKEND": "Agg", "DAY4_OUTPUT_DIR": str(tmp)}
    shutil.copy(path, tmp / path.name)
    try:
        t0 = time.perf_counter()
        client = NotebookClient(nb, kernel_name="python3", timeout=600,
                                resources={"metadata": {"path": str(tmp)}})
        client.execute(env=env, stderr=subprocess.DEVNULL)  # as the grader: no kernel chatter
        return time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def graded_run(path: Path, student: str) -> tuple[float, object]:
    from grader.grade import grade_notebook

    t0 = time.perf_counter()
    r = grade_notebook(path, student)
    dt = time.perf_counter() - t0
    if r.grader_error or not r.passed:
        bad = [(c.id, c.message) for c in r.checks if not c.passed]
        raise SystemExit(f"grading did not pass: {r.grader_error or bad}")
    return dt, r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("notebook", nargs="?", type=Path,
                    default=REPO / "solutions" / "03_gravity_comp_lab.ipynb")
    ap.add_argument("-n", type=int, default=5, help="timed runs of each (default 5)")
    args = ap.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")

    t0 = time.perf_counter()
    graded_run(args.notebook, "bench-warmup")
    cold = time.perf_counter() - t0
    bare_run(args.notebook)

    bare, graded, checks = [], [], 0
    for i in range(args.n):
        bare.append(bare_run(args.notebook))
        dt, r = graded_run(args.notebook, f"bench-{i}")
        graded.append(dt)
        checks = len(r.checks)
        print(f"  run {i + 1}/{args.n}: bare {bare[-1]:.2f} s, graded {graded[-1]:.2f} s", flush=True)

    mb, mg = statistics.median(bare), statistics.median(graded)
    ratio = mg / mb
    print()
    print(f"notebook: {args.notebook.relative_to(REPO) if args.notebook.is_relative_to(REPO) else args.notebook}")
    print(f"{'':24}{'median':>9}{'min':>9}{'max':>9}")
    print(f"{'bare nbclient (s)':24}{mb:9.2f}{min(bare):9.2f}{max(bare):9.2f}")
    print(f"{'full grading (s)':24}{mg:9.2f}{min(graded):9.2f}{max(graded):9.2f}")
    print(f"{'ratio graded / bare':24}{ratio:9.2f}   goal ≤ {GOAL}  {'✓' if ratio <= GOAL else '✗'}")
    print(f"(first grading in a fresh process, untimed above: {cold:.2f} s; {checks} checks per grading)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
