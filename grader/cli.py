"""``python -m grader SUBMISSION... [--json FILE] [--html DIR] [--gradebook FILE] [--gradescope FILE] [-j N]``

``python -m grader gradescope OUT.zip --assignment NAME`` builds a Gradescope autograder
(:mod:`grader.gradescope`).

SUBMISSION is a notebook, a folder of notebooks, or a folder of student folders. The
student id is the student folder's name; a bare notebook's student is its parent folder
when the file is named after its assignment (``alice/03_gravity_comp_lab.ipynb``), else its
stem (``alice.ipynb``).

Exit status: 0 when every graded check of every submission passes, 1 when any fails
(including a notebook that cannot be read or names no known assignment), 2 only for a
usage error or a bug of the grader itself.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path

from .untrusted import for_terminal, shorten

SKIP_DIRS = {"figures", "metrics", "__pycache__", ".ipynb_checkpoints"}


class UsageError(Exception):
    pass


@dataclass(frozen=True)
class Submission:
    notebook: Path
    student: str


def _known_assignments() -> set[str]:
    from .checks import registry

    return set(registry.assignments())


def _notebooks_in(folder: Path) -> list[Path]:
    out = []
    for p in sorted(folder.rglob("*.ipynb")):
        rel = p.relative_to(folder).parts
        if any(part.startswith(".") or part in SKIP_DIRS for part in rel[:-1]) or rel[-1].startswith("."):
            continue
        out.append(p)
    return out


def _student_of(nb: Path, known: set[str]) -> str:
    return nb.parent.name if nb.stem in known else nb.stem


def discover(paths: list[str]) -> tuple[list[Submission], list[Submission]]:
    """(submissions to grade, student folders without any notebook)."""
    known = _known_assignments()
    subs: list[Submission] = []
    empty: list[Submission] = []
    for arg in paths:
        p = Path(arg)
        if not p.exists():
            raise UsageError(f"{arg}: no such file or folder")
        if p.is_file():
            if p.suffix != ".ipynb":
                raise UsageError(f"{arg}: not a notebook (.ipynb)")
            subs.append(Submission(p.resolve(), _student_of(p.resolve(), known)))
            continue
        p = p.resolve()
        direct = sorted(x for x in p.glob("*.ipynb") if not x.name.startswith("."))
        for nb in direct:
            subs.append(Submission(nb, _student_of(nb, known)))
        folders = sorted(x for x in p.iterdir() if x.is_dir() and not x.name.startswith(".")
                         and x.name not in SKIP_DIRS)
        found_any = bool(direct)
        student_folders = []
        for f in folders:
            nbs = _notebooks_in(f)
            student_folders.append((f, nbs))
            found_any = found_any or bool(nbs)
        if not found_any:
            raise UsageError(f"{arg}: no notebooks in this folder or its student folders")
        if not direct:  # a folder of student folders: an empty one is a missing submission
            for f, nbs in student_folders:
                if not nbs:
                    empty.append(Submission(f, f.name))
        for f, nbs in student_folders:
            for nb in nbs:
                subs.append(Submission(nb, f.name))
    seen, unique = set(), []
    for s in subs:
        if s.notebook not in seen:
            seen.add(s.notebook)
            unique.append(s)
    return unique, empty


def _missing_report(sub: Submission):
    from .grade import CheckResult, SubmissionReport

    return SubmissionReport(notebook=str(sub.notebook), student=sub.student, assignment="",
                            checks=[CheckResult("submission", "a notebook was submitted", False, 0.0,
                                                0.0, "no notebook (.ipynb) in this student folder")],
                            errors=["no notebook (.ipynb) in this student folder"])


def _grade_one(args):
    notebook, student, options = args[:3]
    from .grade import grade_notebook

    return grade_notebook(notebook, student, options)


def _worker_init() -> None:
    os.environ.setdefault("MPLBACKEND", "Agg")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m grader",
        description="Grade Day 4 notebooks: execute headlessly in a sandboxed kernel, call the "
                    "student's functions at hidden inputs, check the figure and metrics.csv.")
    p.add_argument("submissions", nargs="+", metavar="SUBMISSION",
                   help="a notebook, a folder of notebooks, or a folder of student folders")
    p.add_argument("--json", type=Path, metavar="FILE", help="write the full results as JSON")
    p.add_argument("--html", type=Path, metavar="DIR", help="write one feedback page per submission")
    p.add_argument("--gradebook", type=Path, metavar="FILE",
                   help="CSV: a row per student, a column per assignment total and per check "
                        "(default with --html and several submissions: DIR/gradebook.csv)")
    p.add_argument("--gradescope", type=Path, metavar="FILE",
                   help="write Gradescope's results.json for the graded submission(s)")
    p.add_argument("--assignment", metavar="NAME",
                   help="grade every notebook as this assignment: one whose metadata or file name "
                        "names another is a failure with that reason")
    p.add_argument("--secret-file", type=Path, metavar="PATH",
                   help="the hidden-case secret (default: $DAY4_SECRET_FILE / $DAY4_SECRET, else a "
                        "fresh random nonce for this run; the report records each seed, --seed "
                        "reproduces it)")
    p.add_argument("--no-sandbox", action="store_true",
                   help="run the kernel without the grading sandbox (debugging only)")
    p.add_argument("-j", "--jobs", type=int, default=1, metavar="N",
                   help="grade N submissions in parallel (each in its own process and kernel)")
    p.add_argument("--seed", type=int, help="override the per-submission hidden-case seed")
    p.add_argument("--quiet", "-q", action="store_true", help="one summary line per submission")
    p.add_argument("--cell-timeout", type=float, metavar="S", help="override [grading] cell_timeout")
    p.add_argument("--timeout", type=float, metavar="S", help="override [grading] total_timeout")
    p.add_argument("--probe-timeout", type=float, metavar="S", help="override [grading] probe_timeout")
    p.add_argument("--memory-limit", type=int, metavar="MB",
                   help="override [grading] memory_limit_mb (all of a kernel's processes together)")
    p.add_argument("--interrupt-grace", type=float, metavar="S",
                   help="seconds a kernel gets to answer after a timeout interrupt before it is "
                        "killed and restarted (default 5)")
    p.add_argument("--keep", action="store_true", help="keep each submission's temporary folder")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["gradescope"]:
        from . import gradescope

        return gradescope.main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("-j must be at least 1")
    for name in ("cell_timeout", "timeout", "probe_timeout", "interrupt_grace", "memory_limit"):
        v = getattr(args, name)
        if v is not None and v <= 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    try:
        subs, empty = discover(args.submissions)
    except UsageError as exc:
        parser.error(str(exc))
    if args.assignment and args.assignment not in _known_assignments():
        parser.error(f"--assignment {args.assignment}: unknown (one of: {', '.join(sorted(_known_assignments()))})")
    secret = None
    if args.secret_file:
        from .gradescope import use_secret

        try:
            secret = use_secret(args.secret_file)
        except (OSError, ValueError) as exc:
            parser.error(f"--secret-file: {exc}")

    from . import report as rep
    from .run import Limits
    from .grade import Options

    limits = Limits.from_manifest()
    if args.cell_timeout:
        limits = replace(limits, cell_timeout=args.cell_timeout)
    if args.timeout:
        limits = replace(limits, total_timeout=args.timeout)
    if args.probe_timeout:
        limits = replace(limits, probe_timeout=args.probe_timeout)
    if args.interrupt_grace:
        limits = replace(limits, grace_s=args.interrupt_grace)
    if args.memory_limit:
        limits = replace(limits, memory_mb=args.memory_limit)
    options = Options(limits=limits, seed=args.seed, keep=args.keep, keep_figures=args.html is not None)
    if args.no_sandbox:
        options = replace(options, sandbox=False)
        print("⚠ --no-sandbox: student code runs WITHOUT isolation; every report says so",
              file=sys.stderr)
    else:
        from .sandbox import choose_tier

        tier, why = choose_tier()
        if tier is None:
            print(f"grader: refusing to grade: no kernel sandbox can run here ({why}). Run where "
                  f"user namespaces are allowed or as root in a container, or pass --no-sandbox "
                  f"to grade without isolation.", file=sys.stderr)
            return 2
        options = replace(options, tier=tier)
    if secret is None:  # one nonce for the whole run, shared by every worker
        from .plan import load_secret

        try:
            secret = load_secret().value
        except ValueError as exc:
            parser.error(str(exc))
    if secret is not None or args.assignment:
        from .gradescope import with_options

        options = with_options(options, secret=secret, assignment=args.assignment)

    work = [(s.notebook, s.student, options) for s in subs]   # options.assignment fixes the assignment
    reports = [_missing_report(s) for s in empty]
    show_progress = len(work) > 1 and not args.quiet and sys.stderr.isatty()
    try:
        reports += _run(work, args.jobs, show_progress)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 2
    reports.sort(key=lambda r: (r.student, r.notebook))

    rep.print_reports(reports, quiet=args.quiet)
    # Each output is written on its own: one that fails (a full disk, a bug) is reported and
    # the others are still written — no notebook's metadata may cost the batch its gradebook.
    failed = False

    def output(what: str, write) -> None:
        nonlocal failed
        try:
            write()
        except Exception as exc:
            failed = True
            print(f"grader: could not write {what}: {type(exc).__name__}: "
                  f"{for_terminal(str(exc))}", file=sys.stderr)

    summary: dict | None = None      # the class report's numbers: computed once for both

    def class_summary() -> dict:
        nonlocal summary
        if summary is None:
            from . import classreport

            summary = classreport.summarize(reports)
        return summary

    if args.json:
        output(f"--json {args.json}", lambda: rep.write_json(reports, args.json, summary=class_summary()))
    if args.html:
        output(f"--html {args.html}", lambda: rep.write_html(reports, args.html, summary=class_summary()))
    gradebook = args.gradebook
    if gradebook is None and args.html and len(reports) > 1:
        gradebook = args.html / "gradebook.csv"
    if gradebook:
        output(f"the gradebook {gradebook}", lambda: rep.write_gradebook(reports, gradebook))
    if args.gradescope:
        from .gradescope import results, write_results

        output(f"--gradescope {args.gradescope}", lambda: write_results(
            results([r for r in reports if r.notebook and Path(r.notebook).suffix == ".ipynb"]
                    or reports), args.gradescope))
    if failed or any(r.grader_error for r in reports):
        return 2
    return 0 if reports and all(r.passed for r in reports) else 1


def _shown(student: str) -> str:
    """A student id as the progress bar shows it: no escape sequence, no rich markup."""
    from rich.markup import escape

    return escape(for_terminal(shorten(student, 40)))


def _run(work: list, jobs: int, progress: bool) -> list:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.console import Console

    bar = Progress(TextColumn("grading"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TextColumn("{task.description}"), console=Console(stderr=True), disable=not progress,
                   transient=True)
    out = []
    with bar:
        task = bar.add_task("", total=len(work))
        if jobs == 1 or len(work) <= 1:
            for item in work:
                bar.update(task, description=_shown(item[1]))
                out.append(_grade_one(item))
                bar.advance(task)
            return out
        out += _pool_grade(work, jobs, lambda item: (bar.update(task, description=_shown(item[1])),
                                                     bar.advance(task)))
    return out


def _worker_died(item, why: str):
    from .grade import CheckResult, SubmissionReport

    msg = (f"the grading worker died while grading this notebook ({why}); it was graded alone in "
           f"a fresh worker and died again — a graded failure, the other submissions are unaffected")
    return SubmissionReport(notebook=str(item[0]), student=item[1], assignment="",
                            checks=[CheckResult("submission", "the notebook could be graded", False,
                                                0.0, 0.0, msg)], errors=[msg])


def _pool_grade(work: list, jobs: int, done) -> list:
    """Grade ``work`` in ``jobs`` worker processes; survive any worker dying.

    A dead worker breaks the whole pool (``BrokenProcessPool``): the submissions that had no
    report yet are graded again in a fresh pool; a submission that is in flight when a pool
    breaks twice is graded alone, and if it kills its own worker too, that is its graded
    failure. No report is lost; every worker's temporary folders live below one folder that is
    removed at the end whatever happened.
    """
    import shutil
    import tempfile
    from concurrent.futures.process import BrokenProcessPool

    from .grade import SubmissionReport

    ctx = multiprocessing.get_context("spawn")   # no fork of a process with threads
    scratch = tempfile.mkdtemp(prefix="day4-batch-")
    old_tmp = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = scratch               # the workers' tempfile.gettempdir()
    out: list = []
    strikes: dict[int, int] = {}
    pending = list(range(len(work)))
    try:
        while pending:
            alone = [i for i in pending if strikes.get(i, 0) >= 2]
            group = [i for i in pending if i not in alone]
            batches = ([group] if group else []) + [[i] for i in alone]
            pending = []
            for batch in batches:
                n = 1 if len(batch) == 1 else min(jobs, len(batch))
                finished: set[int] = set()
                broken = False
                with concurrent.futures.ProcessPoolExecutor(n, mp_context=ctx,
                                                            initializer=_worker_init) as pool:
                    futures = {pool.submit(_grade_one, work[i]): i for i in batch}
                    for fut in concurrent.futures.as_completed(futures):
                        i = futures[fut]
                        try:
                            out.append(fut.result())
                        except BrokenProcessPool:
                            broken = True
                            continue
                        except Exception as exc:  # a worker-side failure is the grader's problem
                            out.append(SubmissionReport(
                                notebook=str(work[i][0]), student=work[i][1], assignment="",
                                grader_error=f"worker failed: {type(exc).__name__}: {exc}",
                                errors=[f"grader worker failed: {exc}"]))
                        finished.add(i)
                        done(work[i])
                if broken:
                    lost = [i for i in batch if i not in finished]
                    for i in lost:
                        strikes[i] = strikes.get(i, 0) + (2 if len(batch) == 1 else 1)
                        if len(batch) == 1 and strikes[i] >= 3:
                            out.append(_worker_died(work[i], "killed"))
                            done(work[i])
                        else:
                            pending.append(i)
    finally:
        if old_tmp is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = old_tmp
        shutil.rmtree(scratch, ignore_errors=True)
    return out
