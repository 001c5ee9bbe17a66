"""Gradescope benchmark (part of `make bench`): the goals of issue 18 item 4, measured in one run.

    python bench/gradescope_overhead.py [--reps 5] [--json FILE] [NOTEBOOK]

On this machine, with one lab submission (default ``solutions/03_gravity_comp_lab.ipynb``):

1. **run_autograder vs the CLI.** The autograder zip (built now, assignment of the notebook)
   unpacked into a temporary tree laid out like ``/autograder`` and installed by its own
   ``setup.sh``, offline (the venv a stand-in for what its PyPI step installs — hard links to
   ``.venv`` —, the compiled-model cache filled as on Gradescope:
   ``tests/gradescope_docker/tree.py``); then,
   alternating, ``ROOT/run_autograder`` started as Gradescope starts it and ``python -m grader
   NOTEBOOK --assignment A --gradescope FILE -q`` on a copy of the same notebook. Wall time of
   each process, median of ``--reps``. Goal: run_autograder at most 1 s slower than the CLI
   (faster is no miss).
2. **The container tier's added cost.** ``run_autograder`` in the same tree with
   ``$DAY4_SANDBOX_TIER=container``, with ``=full``, and with the zip switched to
   ``--no-sandbox`` (tier ``none``), alternating: the grading time results.json records
   (``extra_data.notebooks[].duration_s``). Goal: container − none ≤ 0.1 s; full − none is
   shown beside it. The container tier runs here only as root, with an interpreter
   every uid may run (the kernel's fresh uid must reach it): the tree's venv is made from the
   system's ``python3.X`` when there is one; otherwise the row says why it is n/a. Whole
   gradings of the same notebook differ by up to ±0.5 s on a shared machine, so the goal's
   figure is the tier's own work timed piece by piece (``bench/tier_cost.py``: its start,
   its end, its polling, each paired with what ``none`` does instead) — or, when every
   round's whole grading was slower than that by more, the smallest such difference. The
   whole gradings' paired difference (``container − none`` within a round, median and
   range) and the two tiers' kernel start and cells (results.json's timings) are printed
   beside it.

Every run must grade the solution to full marks (else the row is INVALID: a fast failure is no
speed-up). One untimed run of each kind comes first. Beside each wall-time difference the
table shows the CPU difference (each run's process tree, waited for), and the benchmark prints
the cores and the load average at its start and end (``bench/machine.py``): on a loaded
machine wall times stretch and CPU times do not. It prints a goal table and exits 1 when a
goal is missed. Nothing here is a test: speed depends on the machine.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
for p in (REPO, REPO / "tests", REPO / "bench"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import machine  # noqa: E402  (bench/machine.py: cores, load average, CPU)
import tier_cost  # noqa: E402  (bench/tier_cost.py: the container tier's own work, timed alone)

DEFAULT_NOTEBOOK = REPO / "solutions" / "03_gravity_comp_lab.ipynb"
TIER_ENV = "DAY4_SANDBOX_TIER"


# ---------------------------------------------------------------------------
# Goals: pure logic (tests/test_gradescope_bench.py)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Goal:
    key: str
    text: str
    limit: float
    unit: str


GOALS = (
    Goal("autograder_minus_cli_s", "run_autograder on one lab at most 1 s slower than the CLI", 1.0, "s"),
    Goal("container_minus_none_s", "the container tier adds ≤ 0.1 s per submission", 0.1, "s"),
)


@dataclass(frozen=True)
class Row:
    goal: Goal
    value: float | None
    status: str          # PASS, MISS, n/a, INVALID
    note: str = ""
    cpu: float | None = None   # the same difference in CPU seconds


def evaluate(measured: dict[str, float | None], notes: dict[str, str] | None = None,
             invalid: frozenset[str] | set[str] = frozenset(),
             cpu: dict[str, float | None] | None = None) -> list[Row]:
    """PASS when ``value ≤ limit``: both goals are one-sided (run_autograder faster than the CLI
    is no miss, nor is a container tier cheaper than none); MISS above; n/a when not measured;
    INVALID when a run behind it graded wrongly."""
    notes = notes or {}
    cpu = cpu or {}
    rows = []
    for g in GOALS:
        v = measured.get(g.key)
        note = notes.get(g.key, "")
        if g.key in invalid:
            status = "INVALID"
        elif v is None:
            status = "n/a"
        else:
            status = "PASS" if v <= g.limit else "MISS"
            c = cpu.get(g.key)
            if status == "MISS" and c is not None and c <= g.limit:
                note = "the CPU difference is within the goal: the wall time is the machine's load" + (
                    f"; {note}" if note else "")
        rows.append(Row(g, v, status, note, cpu.get(g.key)))
    return rows


def exit_code(rows: list[Row]) -> int:
    return 1 if any(r.status in ("MISS", "INVALID") for r in rows) else 0


def goal_table(rows: list[Row]) -> str:
    w = max(len(r.goal.text) for r in rows)
    lines = [f"{'goal (issue 18)':<{w}}  {'measured':>10}  {'CPU':>10}  {'goal':>8}  status", "-" * (w + 44)]
    for r in rows:
        v = "n/a" if r.value is None else f"{r.value:+.3f} s"
        c = "—" if r.cpu is None else f"{r.cpu:+.3f} s"
        lines.append(f"{r.goal.text:<{w}}  {v:>10}  {c:>10}  {'≤ ' + format(r.goal.limit, 'g') + ' s':>8}  {r.status}"
                     + (f"   ({r.note})" if r.note else ""))
    return "\n".join(lines)


def graded_in(results: dict) -> tuple[float | None, str | None, bool]:
    """``(duration_s, tier, full marks)`` of one results.json."""
    nbs = (results.get("extra_data") or {}).get("notebooks") or [{}]
    full = bool(results.get("tests")) and all(t["status"] == "passed" for t in results["tests"]
                                                if t.get("visibility") == "visible")
    return nbs[0].get("duration_s"), nbs[0].get("sandbox_tier"), full


def median_coverage(n: int) -> float:
    """The confidence that the true median lies between the smallest and largest of ``n``
    independent measurements (distribution-free: each falls below it with probability ½)."""
    return 1 - 2 * 0.5 ** n if n > 0 else 0.0


def timings_of(results: dict) -> dict[str, float]:
    """The grading's phases (``extra_data.notebooks[0].timings``: kernel_start, cells, ...)."""
    nbs = (results.get("extra_data") or {}).get("notebooks") or [{}]
    return {k: v for k, v in (nbs[0].get("timings") or {}).items() if isinstance(v, (int, float))}


def phase_medians(runs: list[dict]) -> dict[str, float]:
    """Median of each phase over ``runs`` (rows of the raw table)."""
    keys = {k for r in runs for k in r.get("timings", {})}
    return {k: statistics.median(r["timings"][k] for r in runs if k in r.get("timings", {})) for k in keys}


def median_difference(a: list[float], b: list[float]) -> float | None:
    return statistics.median(a) - statistics.median(b) if a and b else None


def paired_difference(a: list[float], b: list[float]) -> tuple[float, float, float] | None:
    """``(median, min, max)`` of ``a[i] − b[i]``: run i of each kind came in the same round
    of the alternation, so a drift of the machine's speed moves both (and cancels)."""
    d = [x - y for x, y in zip(a, b)]
    return (statistics.median(d), min(d), max(d)) if d else None


# ---------------------------------------------------------------------------
# Measurements
# ---------------------------------------------------------------------------


def make_tree(notebook: Path, work: Path, assignment: str, python: str | None) -> Path:
    from gradescope_docker import tree

    from grader import gradescope

    zip_path = gradescope.build(work / "autograder.zip", assignment)
    os.chmod(work, 0o755)
    root = work / "autograder"
    out, secs = tree.setup_offline(tree.unpack(zip_path, root), python)   # its setup.sh, no PyPI
    print(f"  setup.sh (offline: venv stood in; model cache filled) {secs:.1f} s", flush=True)
    return root


def _timed_process(cmd: list[str], **kw) -> tuple[float, float, subprocess.CompletedProcess]:
    """``(wall, CPU of the process and every descendant it waited for, the result)``."""
    c0, t0 = machine.cpu_seconds(), time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=1200, **kw)
    return time.perf_counter() - t0, machine.cpu_seconds() - c0, p


def run_autograder(root: Path, notebook: Path, *, tier: str | None = None,
                   sandbox: bool = True) -> tuple[float, float, dict]:
    for d in ("submission", "results"):
        shutil.rmtree(root / d, ignore_errors=True)
        (root / d).mkdir()
    shutil.copy(notebook, root / "submission" / notebook.name)
    cfg_path = root / "source" / "day4-autograder.json"
    cfg = json.loads(cfg_path.read_text())
    if cfg.get("sandbox", True) != sandbox:
        cfg["sandbox"] = sandbox
        os.chmod(cfg_path, 0o600)
        cfg_path.write_text(json.dumps(cfg))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("DAY4_", "PYTHONPATH"))}
    env["DAY4_AUTOGRADER_ROOT"] = str(root)
    if tier:
        env[TIER_ENV] = tier
    wall, cpu, p = _timed_process([str(root / "run_autograder")], cwd=root, env=env)
    try:
        return wall, cpu, json.loads((root / "results" / "results.json").read_text())
    except (OSError, ValueError):
        return wall, cpu, {"error": p.stdout[-2000:] + p.stderr[-2000:]}


def run_cli(notebook: Path, work: Path, assignment: str) -> tuple[float, float, dict]:
    d = work / "cli" / "student"
    shutil.rmtree(d.parent, ignore_errors=True)
    d.mkdir(parents=True)
    shutil.copy(notebook, d / notebook.name)
    out = work / "cli" / "results.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith("DAY4_")}
    # its own compiled-model cache (filled by the untimed first run), as run_autograder has
    # setup.sh's: other graders on a shared machine cannot evict it between two runs
    env["DAY4_MODEL_CACHE"] = str(work / "cli-models")
    wall, cpu, _ = _timed_process([sys.executable, "-m", "grader", str(d / notebook.name), "--assignment",
                                   assignment, "--gradescope", str(out), "-q"], cwd=REPO, env=env)
    try:
        return wall, cpu, json.loads(out.read_text())
    except (OSError, ValueError):
        return wall, cpu, {}


def tier_available() -> tuple[bool, str]:
    import grader.sandbox as sb

    if not hasattr(sb, "choose_tier"):
        return False, "this grader has no container tier"
    if os.geteuid() != 0:
        return False, "the container tier needs a root grader"
    return True, ""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("notebook", nargs="?", type=Path, default=DEFAULT_NOTEBOOK)
    ap.add_argument("--reps", type=int, default=5,
                    help="timed rounds (each runs every kind once, alternating; default 5)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    started, line = machine.header("bench/gradescope_overhead.py")
    print(line, flush=True)
    from gradescope_docker import tree

    import nbformat

    assignment = nbformat.read(args.notebook, as_version=4).metadata["day4"]["assignment"]
    ok_tier, why_not = tier_available()
    python = tree.reachable_python() if ok_tier else None
    if ok_tier and python is None:
        ok_tier, why_not = False, "no system interpreter every uid may run (the venv's is under a 0700 home)"
    work = Path(tempfile.mkdtemp(prefix="day4-bench-gs-", dir="/tmp"))
    measured: dict[str, float | None] = {}
    cpu: dict[str, float | None] = {}
    notes: dict[str, str] = {}
    invalid: set[str] = set()
    raw: dict[str, list] = {"autograder": [], "cli": [], "container": [], "full": [], "none": []}
    try:
        root = make_tree(args.notebook, work, assignment, python)
        kinds = [("autograder", lambda: run_autograder(root, args.notebook)),
                 ("cli", lambda: run_cli(args.notebook, work, assignment))]
        if ok_tier:
            kinds += [("container", lambda: run_autograder(root, args.notebook, tier="container")),
                      ("full", lambda: run_autograder(root, args.notebook, tier="full")),
                      ("none", lambda: run_autograder(root, args.notebook, sandbox=False))]
        for name, fn in kinds:            # untimed: disk caches, the compiled-model cache
            fn()
        for rep in range(args.reps):
            for name, fn in kinds:
                wall, cpu_s, res = fn()
                dur, tier, full = graded_in(res)
                mc = (res.get("extra_data") or {}).get("model_cache") or {}
                raw[name].append({"wall_s": wall, "cpu_s": cpu_s, "duration_s": dur, "tier": tier,
                                  "full_marks": full, "model_compiled": mc.get("compiled"),
                                  "timings": timings_of(res)})
                print(f"  rep {rep + 1}: {name:10} wall {wall:6.2f} s  CPU {cpu_s:6.2f} s  graded "
                      f"{dur if dur is not None else 'n/a'} s  tier {tier}  "
                      f"{'full marks' if full else 'NOT FULL MARKS'}"
                      + (f"  compiled {mc['compiled']}" if mc.get("compiled") else ""), flush=True)
        a = [r["wall_s"] for r in raw["autograder"]]
        c = [r["wall_s"] for r in raw["cli"]]
        measured["autograder_minus_cli_s"] = median_difference(a, c)
        cpu["autograder_minus_cli_s"] = median_difference([r["cpu_s"] for r in raw["autograder"]],
                                                          [r["cpu_s"] for r in raw["cli"]])
        notes["autograder_minus_cli_s"] = (f"run_autograder {statistics.median(a):.2f} s, CLI "
                                           f"{statistics.median(c):.2f} s, medians of {args.reps}")
        if not all(r["full_marks"] for k in ("autograder", "cli") for r in raw[k]):
            invalid.add("autograder_minus_cli_s")
        if ok_tier:
            d = {k: [r["duration_s"] for r in raw[k] if r["duration_s"] is not None] for k in ("container", "full", "none")}
            cn = paired_difference(d["container"], d["none"])
            cells = sum(1 for c in nbformat.read(args.notebook, as_version=4).cells if c.cell_type == "code")
            own = tier_cost.measure(statistics.median(d["container"]), cells)
            raw["tier_cost"] = own
            # the goal's figure: the tier's own work, timed piece by piece — unless every round's
            # whole grading was slower than that by more (the paired range's lower end), a cost
            # the pieces miss: then that lower end, a bound the true difference exceeds
            measured["container_minus_none_s"] = max(own["total_s"], cn[1]) if cn else own["total_s"]
            cc = paired_difference([r["cpu_s"] for r in raw["container"]], [r["cpu_s"] for r in raw["none"]])
            cpu["container_minus_none_s"] = cc[0] if cc else None
            fn = paired_difference(d["full"], d["none"])
            parts = {k: phase_medians(raw[k]) for k in ("container", "none")}
            notes["container_minus_none_s"] = (
                f"the tier's own work: start {own['start_s']:+.3f} s, end {own['end_s']:+.3f} s, "
                f"watch {own['watch_s']:+.3f} s ({own['rounds']} pairs; bench/tier_cost.py); whole gradings, "
                + "graded: " + ", ".join(f"{k} {statistics.median(v):.2f} s" for k, v in d.items() if v)
                + (f"; container − none paired by round: median {cn[0]:+.2f} s, range {cn[1]:+.2f} … {cn[2]:+.2f} s "
                   f"over {len(d['none'])} rounds (the range "
                   f"holds the true median with {100 * median_coverage(len(d['none'])):.0f} % confidence)"
                   if cn else "")
                + (f"; full − none {fn[0]:+.3f} s" if fn is not None else "")
                + "".join(f"; {ph} {parts['container'][ph]:.2f} vs {parts['none'][ph]:.2f} s"
                          for ph in ("kernel_start", "cells") if ph in parts["container"] and ph in parts["none"]))
            wrong = [k for k, want in (("container", "container"), ("full", "full"), ("none", "none"))
                     if any(r["tier"] != want or not r["full_marks"] for r in raw[k])]
            if wrong:
                invalid.add("container_minus_none_s")
                notes["container_minus_none_s"] += f"; wrong tier or marks in: {', '.join(wrong)}"
        else:
            notes["container_minus_none_s"] = why_not
    finally:
        shutil.rmtree(work, ignore_errors=True)
    ended, line = machine.footer(started)
    rows = evaluate(measured, notes, invalid, cpu)
    print(goal_table(rows))
    print(line)
    if args.json:
        args.json.write_text(json.dumps({"measured": measured, "cpu": cpu, "notes": notes, "raw": raw,
                                         "machine": machine.to_json(started, ended)}, indent=1))
    return exit_code(rows)


if __name__ == "__main__":
    sys.exit(main())
