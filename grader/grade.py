"""Grade one submission: read, execute, probe, compare — the in-process API.

>>> from grader.grade import grade_notebook                       # doctest: +SKIP
>>> r = grade_notebook("alice/03_gravity_comp_lab.ipynb", "alice")  # doctest: +SKIP
>>> r.score, r.max_score                                          # doctest: +SKIP
(19.0, 19.0)

The pipeline, and what each stage trusts:

1. **read** the notebook (malformed JSON or an unknown assignment: a graded failure with
   the reason, never an exception);
2. **cases**: every function check's hidden cases, ``cases(rng, hidden=True)``, from a
   per-submission seed — sha256 of the salt (``$DAY4_SEED_SALT`` or ``[grading]
   seed_salt``), the student, the assignment and the notebook's code. Changing the code
   changes the inputs, so a table of answers precomputed for one seed is useless;
3. **reference** results for those cases (and the metrics recomputations) start in a
   thread of this process at once, overlapping the kernel;
4. **execute** the notebook in a sandboxed kernel (:mod:`grader.execute`), then probe
   each graded function in the same kernel (:mod:`day4.probe`);
5. **compare** in this process: the raw arrays the probe wrote (``allow_pickle=False``)
   against the reference, by each check's ``compare``; artifact checks by
   :mod:`grader.artifacts`. Nothing the kernel *says* (printed output, self-check lines)
   counts;
6. **integrity**: a static scan for ``grader.reference`` (a function using it fails, with
   the reason) and writes outside the grading folder (blocked by the sandbox, else
   detected in the submission's folder) add a failed, zero-point ``integrity`` entry.
"""
from __future__ import annotations

import concurrent.futures
import functools
import hashlib
import importlib
import json
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import nbformat
import numpy as np

from day4 import manifest
from . import artifacts, execute, sandbox
from .checks import registry
from .checks.base import Assignment, FunctionCheck

MAX_NPZ_BYTES = 512 * 1024 * 1024
MAX_ARRAY_ELEMENTS = 50_000_000
SALT_ENV = "DAY4_SEED_SALT"


@dataclass
class CheckResult:
    id: str
    title: str
    passed: bool
    points: float
    max_points: float
    message: str


@dataclass
class SubmissionReport:
    notebook: str
    student: str
    assignment: str
    score: float = 0.0
    max_score: float = 0.0
    checks: list[CheckResult] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    environment: dict[str, str] = field(default_factory=dict)
    duration_s: float = 0.0
    seed: int | None = None
    cell_errors: list[dict] = field(default_factory=list)
    sandbox: str = ""
    timings: dict[str, float] = field(default_factory=dict)   # s, per stage
    grader_error: str | None = None         # set: a grader bug (exit 2), not the student's
    figures: dict[str, bytes] = field(default_factory=dict, repr=False)   # check id → PNG (--html)

    @property
    def passed(self) -> bool:
        return self.grader_error is None and all(c.passed for c in self.checks)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("figures")
        d["score"] = round(self.score, 6)
        d["duration_s"] = round(self.duration_s, 3)
        return d


@dataclass
class Options:
    limits: execute.Limits = field(default_factory=execute.Limits.from_manifest)
    seed: int | None = None          # override the per-submission seed (tests)
    keep: bool = False               # keep the temporary folder (debugging)
    keep_figures: bool = False       # put the submitted PNGs in the report (for --html)


# ---------------------------------------------------------------------------
# Small pieces
# ---------------------------------------------------------------------------


@functools.cache
def environment() -> dict[str, str]:
    import mujoco

    from day4 import model

    drift: list[str] = []
    try:
        info = model.find_scene()
        sha = info.sha256
        drift = model.check_drift(info)   # prints a visible ⚠ DRIFT line per difference
    except Exception as exc:  # reported, grading still says what it can
        sha = f"unavailable ({exc})"
    env = {"python": platform.python_version(), "mujoco": mujoco.__version__, "model_sha256": sha}
    if drift:  # every reference number depends on the pinned mujoco and model files
        env["drift"] = "; ".join(drift)
    return env


def code_sources(nb) -> list[tuple[int, str]]:
    return [(i, c.source) for i, c in enumerate(nb.cells) if c.cell_type == "code"]


def seed_for(student: str, assignment: str, nb) -> int:
    """Per-submission hidden-case seed (63 bits)."""
    salt = os.environ.get(SALT_ENV) or str(manifest.load().get("grading", {}).get("seed_salt", ""))
    h = hashlib.sha256()
    for part in (salt, student, assignment):
        h.update(part.encode())
        h.update(b"\0")
    for _, src in code_sources(nb):
        h.update(src.encode())
        h.update(b"\0")
    return int.from_bytes(h.digest()[:8], "big") >> 1


def check_rng(seed: int, check_id: str) -> np.random.Generator:
    """Independent stream per check, so adding a check never shifts another's cases."""
    return np.random.default_rng([seed, int.from_bytes(hashlib.sha256(check_id.encode()).digest()[:4], "big")])


class NotebookError(ValueError):
    """The file is not a readable notebook; the message says what to do."""


def read_notebook(path: Path) -> tuple[nbformat.NotebookNode, str]:
    """The notebook (normalised so every cell executes safely) and its raw JSON text."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise NotebookError(f"cannot read {path.name}: {exc.strerror or exc}") from None
    if len(raw) > 200 * 1024 * 1024:
        raise NotebookError(f"{path.name} is {len(raw) / 1e6:.0f} MB — clear its outputs and save again")
    try:
        text = raw.decode("utf-8")
        data = json.loads(text)
    except UnicodeDecodeError:
        raise NotebookError(f"{path.name} is not UTF-8 text — is it a notebook?") from None
    except json.JSONDecodeError as exc:
        raise NotebookError(f"{path.name} is not valid notebook JSON (line {exc.lineno}, column "
                            f"{exc.colno}: {exc.msg}) — open it in Jupyter, fix or re-download, "
                            f"and save again") from None
    if not isinstance(data, dict) or not isinstance(data.get("cells"), list):
        raise NotebookError(f"{path.name} is JSON but not a notebook (no list of cells)")
    if int(data.get("nbformat", 4) or 4) < 4:  # an old format: let nbformat convert it
        try:
            data = json.loads(nbformat.writes(nbformat.reads(text, as_version=4)))
        except Exception as exc:
            raise NotebookError(f"{path.name} is an old notebook format nbformat cannot convert "
                                f"({type(exc).__name__}: {exc})") from None
    # Rebuilt cell by cell rather than validated: a cell missing a key is still gradable.
    cells = []
    for c in data["cells"]:
        if not isinstance(c, dict):
            continue
        src = c.get("source", "")
        if isinstance(src, list):
            src = "".join(map(str, src))
        ctype = c.get("cell_type") if c.get("cell_type") in ("code", "markdown", "raw") else "raw"
        meta = c.get("metadata") if isinstance(c.get("metadata"), dict) else {}
        if ctype == "code":
            cells.append(nbformat.v4.new_code_cell(str(src), metadata=meta))
        elif ctype == "markdown":
            cells.append(nbformat.v4.new_markdown_cell(str(src), metadata=meta))
        else:
            cells.append(nbformat.v4.new_raw_cell(str(src), metadata=meta))
    meta = data.get("metadata") if isinstance(data.get("metadata"), dict) else {}
    nb = nbformat.v4.new_notebook(cells=cells, metadata=meta)
    return nb, text


def assignment_name(nb, path: Path) -> str:
    meta = nb.metadata.get("day4") if nb is not None else None
    name = meta.get("assignment") if isinstance(meta, dict) else None
    return name if isinstance(name, str) and name else path.stem


def check_module(assignment: Assignment):
    """The ``grader.checks.aNN_*`` module defining ``assignment`` (stat_/recompute_ live there)."""
    for mod_name in _check_modules():
        mod = importlib.import_module(mod_name)
        if getattr(mod, "ASSIGNMENT", None) is assignment:
            return mod
    raise artifacts.GraderBug(f"no check module defines assignment {assignment.name}")


@functools.cache
def _check_modules() -> tuple[str, ...]:
    import pkgutil

    from . import checks

    return tuple(f"grader.checks.{m.name}" for m in pkgutil.iter_modules(checks.__path__)
                 if m.name[:1] == "a" and m.name[1:3].isdigit())


def git_toplevel(folder: Path) -> Path | None:
    try:
        p = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=folder, capture_output=True,
                           text=True, timeout=10,
                           env={**os.environ, "GIT_TERMINAL_PROMPT": "0"})
    except (OSError, subprocess.SubprocessError):
        return None
    return Path(p.stdout.strip()) if p.returncode == 0 and p.stdout.strip() else None


def defined_functions(nb) -> dict[str, int]:
    """``{name: cell index}`` of the functions the notebook's code cells define at top level."""
    import ast

    out: dict[str, int] = {}
    for idx, src in code_sources(nb):
        try:
            tree = ast.parse(sandbox._strip_magics(src))
        except (SyntaxError, ValueError):
            continue
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                out[node.name] = idx
    return out


def _case_summary(case: dict) -> str:
    parts = []
    for k, v in case.items():
        if isinstance(v, bool) or isinstance(v, (int, str)):
            parts.append(f"{k}={v}")
        elif isinstance(v, float):
            parts.append(f"{k}={v:.4g}")
        elif isinstance(v, list) and 0 < len(v) <= 9 and all(isinstance(x, (int, float)) for x in v):
            parts.append(f"{k}=[{', '.join(f'{x:.3g}' for x in v)}]")
    s = ", ".join(parts)
    return s if len(s) <= 300 else s[:297] + "…"


# ---------------------------------------------------------------------------
# Reference results, computed in a thread while the kernel runs
# ---------------------------------------------------------------------------

_pool: concurrent.futures.ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_expect_cache: dict[tuple[str, str], Any] = {}
_CACHE_MAX_KEY = 20_000       # only small cases are worth caching (JSON length)
_CACHE_MAX_ITEMS = 512


def _reference_pool() -> concurrent.futures.ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="day4-reference")
        return _pool


def _expect(chk: FunctionCheck, case: dict):
    key_json = json.dumps(case, sort_keys=True)
    key = (chk.id, key_json) if len(key_json) <= _CACHE_MAX_KEY else None
    if key is not None and key in _expect_cache:
        return _expect_cache[key]
    value = tuple(np.asarray(a, float) for a in chk.expect(case))
    if key is not None and len(_expect_cache) < _CACHE_MAX_ITEMS:
        _expect_cache[key] = value
    return value


def _references(assignment: Assignment, module, cases: dict[str, list[dict]]):
    expected = {}
    for chk in assignment.checks:
        if isinstance(chk, FunctionCheck):
            expected[chk.id] = [_expect(chk, c) for c in cases[chk.id]]
    recomputed = {name: artifacts.recompute(module, name) for name in artifacts.recompute_names(assignment)}
    return expected, recomputed


def warm_up(assignment_names: list[str] | None = None) -> None:
    """Import what grading needs and fill the per-process caches (default cases,
    recomputations) — for long-running graders and the benchmark's untimed set-up."""
    environment()
    for name in assignment_names or list(registry.assignments()):
        a = registry.get(name)
        mod = check_module(a)
        for chk in a.checks:
            if isinstance(chk, FunctionCheck):
                _expect(chk, chk.cases(np.random.default_rng(0), True)[0])
        for n in artifacts.recompute_names(a):
            artifacts.recompute(mod, n)


# ---------------------------------------------------------------------------
# Reading what the probe wrote
# ---------------------------------------------------------------------------


def _load_probe(req: execute.ProbeRequest, n_outputs: list[int]):
    """(results per case or None, errors per case, missing-function message, problem)."""
    n = len(n_outputs)
    results: list[tuple | None] = [None] * n
    errors: dict[int, str] = {}
    if req.status != "done":
        return results, errors, None, req.message or f"the probe did not run ({req.status})"
    jpath, npath = Path(str(req.out_base) + ".json"), Path(str(req.out_base) + ".npz")
    try:
        if jpath.stat().st_size > 10 * 1024 * 1024:
            raise ValueError("too large")
        info = json.loads(jpath.read_text(encoding="utf-8"))
        if not isinstance(info, dict):
            raise ValueError("not an object")
    except (OSError, ValueError):
        why = f": {req.message}" if req.message else ""
        return results, errors, None, f"the probe wrote no readable report{why}"
    if isinstance(info.get("missing"), str):
        return results, errors, info["missing"][:300], None
    raw_errors = info.get("errors") if isinstance(info.get("errors"), dict) else {}
    for k, v in raw_errors.items():
        try:
            i = int(k)
        except (TypeError, ValueError):
            continue
        if 0 <= i < n and isinstance(v, dict):
            etype, msg = str(v.get("type", "Exception"))[:80], str(v.get("message", ""))[:600]
            errors[i] = "not implemented yet" if etype == "NotImplementedError" else f"raised {etype}: {msg}"
    try:
        if npath.stat().st_size > MAX_NPZ_BYTES:
            return results, errors, None, "the results are implausibly large"
        with np.load(npath, allow_pickle=False) as z:
            names = set(z.files)
            for i, k_out in enumerate(n_outputs):
                if i in errors:
                    continue
                keys = [f"case{i}_out{j}" for j in range(k_out)]
                if not all(k in names for k in keys):
                    continue
                arrs = []
                for k in keys:
                    a = z[k]
                    if a.dtype.kind not in "biuf" or a.size > MAX_ARRAY_ELEMENTS:
                        arrs = None
                        errors[i] = "returned something that is not an array of numbers"
                        break
                    arrs.append(np.asarray(a, dtype=float))
                if arrs is not None:
                    results[i] = tuple(arrs)
    except Exception as exc:  # a forged or truncated file is the submission's problem
        return [None] * n, errors, None, f"the results file is unreadable ({type(exc).__name__})"
    return results, errors, None, None


# ---------------------------------------------------------------------------
# The grader
# ---------------------------------------------------------------------------


def _failed_all(report: SubmissionReport, assignment: Assignment | None, reason: str) -> SubmissionReport:
    if assignment is None:
        report.checks = [CheckResult("assignment", "the notebook names a known assignment", False, 0.0, 0.0, reason)]
    else:
        report.max_score = assignment.max_score
        report.checks = [CheckResult(c.id, c.title, False, 0.0, float(c.points), f"not graded: {reason}")
                         for c in assignment.checks]
    report.errors.append(reason)
    return report


def _snapshot_folder(folder: Path) -> dict:
    """The submission folder's own files and its figures/ and metrics/ (not whole trees)."""
    out = {}
    try:
        for p in folder.iterdir():
            if p.name.startswith("."):
                continue
            if p.is_file():
                st = p.stat()
                out[p.name] = (st.st_size, st.st_mtime_ns)
            elif p.name in ("figures", "metrics") and p.is_dir():
                out.update({f"{p.name}/{k}": v for k, v in sandbox.snapshot(p).items()})
    except OSError:
        pass
    return out


def grade_notebook(path: str | os.PathLike, student: str | None = None,
                   options: Options | None = None) -> SubmissionReport:
    """Grade one notebook; never raises for anything the submission does.

    A bug of the grader itself is returned as ``report.grader_error`` (exit 2).
    """
    opts = options or Options()
    path = Path(path).resolve()
    student = student or path.parent.name
    t0 = time.perf_counter()
    report = SubmissionReport(notebook=str(path), student=student, assignment=path.stem)
    try:
        report.environment = environment()
        _grade(path, report, opts)
    except Exception as exc:
        report.grader_error = f"{type(exc).__name__}: {exc}"
        report.errors.append("grader error (not your fault; tell the course staff): " +
                             "".join(traceback.format_exception_only(type(exc), exc)).strip())
        report.errors.append(traceback.format_exc(limit=6))
    report.score = float(sum(c.points for c in report.checks))
    report.duration_s = time.perf_counter() - t0
    return report


def _grade(path: Path, report: SubmissionReport, opts: Options) -> None:
    nb, text = None, ""
    try:
        nb, text = read_notebook(path)
    except NotebookError as exc:
        try:
            a = registry.get(path.stem)
        except KeyError:
            a = None
        _failed_all(report, a, str(exc))
        return
    name = assignment_name(nb, path)
    report.assignment = name
    try:
        assignment = registry.get(name)
    except KeyError:
        known = ", ".join(registry.assignments())
        _failed_all(report, None, f"unknown assignment {name!r} (notebook metadata day4.assignment "
                                  f"or the file name must be one of: {known})")
        return
    module = check_module(assignment)
    report.max_score = assignment.max_score
    seed = opts.seed if opts.seed is not None else seed_for(report.student, name, nb)
    report.seed = seed
    fchecks = [c for c in assignment.checks if isinstance(c, FunctionCheck)]
    cases = {c.id: c.cases(check_rng(seed, c.id), True) for c in fchecks}
    refs = _reference_pool().submit(_references, assignment, module, cases)

    # integrity: static scan before running anything
    scan = sandbox.scan_reference_use(code_sources(nb))
    tainted: dict[str, dict] = {}
    for h in scan:
        if h["function"]:
            tainted.setdefault(h["function"], h)

    origin = path.parent
    root = Path(tempfile.mkdtemp(prefix="day4-grade-"))
    try:
        work = execute.prepare(root, text, path.name, origin)
        for c in fchecks:
            (root / "capture" / f"cases-{c.id}.json").write_text(json.dumps(cases[c.id]), encoding="utf-8")
        probes = [execute.ProbeRequest(c.id, root / "capture" / f"cases-{c.id}.json",
                                       root / "capture" / f"out-{c.id}") for c in fchecks]
        git_dir = git_toplevel(origin)
        before = _snapshot_folder(origin)
        env = execute.kernel_env(root, work, git_dir)
        ex = execute.run(nb, root, work, opts.limits, env, probes)
        changed = sandbox.changed_files(before, _snapshot_folder(origin))
        t_cmp = time.perf_counter()
        report.sandbox = ex.sandbox
        report.timings = dict(ex.timings)
        report.cell_errors = [i.as_dict() for i in ex.issues]
        report.errors += [i.text() for i in ex.issues]
        try:
            expected, recomputed = refs.result()
        except Exception as exc:
            raise artifacts.GraderBug(f"the reference failed: {type(exc).__name__}: {exc}") from exc

        # function checks
        defs = defined_functions(nb)
        student: dict[str, list] = {}
        student_errors: dict[str, dict[int, str]] = {}
        results: dict[str, CheckResult] = {}
        by_function: dict[str, list[str]] = {}
        for c in fchecks:
            by_function.setdefault(c.function, []).append(c.id)
        for c in fchecks:
            res, errs, missing, problem = _load_probe(ex.probes[c.id], [len(e) for e in expected[c.id]])
            student[c.id], student_errors[c.id] = res, errs
            if problem and not errs:
                student_errors[c.id] = {i: problem for i in range(len(res))}
            if missing:
                where = defs.get(c.function)
                issue = next((i for i in ex.issues if i.cell == where), None)
                if issue is not None:
                    missing = (f"function {c.function} is not defined: its cell failed — "
                               f"{issue.text()}")
                student_errors[c.id] = {i: missing for i in range(len(res))}
            results[c.id] = _function_verdict(c, cases[c.id], expected[c.id], res, errs, missing,
                                              problem, tainted)
        for c in fchecks:  # point at a failing dependency: fix that first
            r = results[c.id]
            if not r.passed and not r.message.startswith(("function ", "⛔")):
                bad = [d for d in c.depends
                       if any(not results[k].passed for k in by_function.get(d, []))]
                if bad:
                    r.message += f" (it uses {', '.join(bad)}, whose own check fails — fix that first)"

        # artifact checks
        hint = ""
        if ex.issues:
            hint = " — " + "; ".join(i.text() for i in ex.issues[:2])
            if len(ex.issues) > 2:
                hint += f"; and {len(ex.issues) - 2} more cell problem(s)"
        ctx = artifacts.Context(
            assignment=assignment, module=module, cases=cases, expected=expected, student=student,
            student_errors=student_errors, output_dir=work, started=ex.started,
            savefig=ex.records("savefig"), metrics_log=ex.records("metrics"), git_repo=git_dir,
            recomputed=recomputed, thresholds=manifest.thresholds(), hint=hint)
        for c in assignment.checks:
            if isinstance(c, FunctionCheck):
                report.checks.append(results[c.id])
                continue
            v = artifacts.evaluate(c, ctx)
            report.checks.append(CheckResult(c.id, c.title, bool(v.passed),
                                             float(c.points) if v.passed else 0.0, float(c.points),
                                             v.message))
            if opts.keep_figures and c.kind == "figure":
                f = work / "figures" / c.params["file"]
                if f.is_file() and f.stat().st_size <= artifacts.MAX_PNG_BYTES:
                    report.figures[c.id] = f.read_bytes()

        report.timings["compare"] = round(time.perf_counter() - t_cmp, 3)

        # integrity
        issues = [f"cell {h['cell'] + 1}, line {h['line']} uses grader.reference (`{h['what']}`)" for h in scan]
        outside = [r["path"] for r in ex.records("outside") if isinstance(r.get("path"), str)]
        if outside:
            blocked = ("blocked by the read-only sandbox" if ex.sandbox.startswith("read-only")
                       else "NOT blocked: the file-system sandbox is unavailable here")
            issues.append(f"the notebook tried to write outside its grading folder ({blocked}): " +
                          ", ".join(outside[:5]) + (" …" if len(outside) > 5 else ""))
        else:
            for i in ex.issues:
                if i.kind == "error" and "Read-only file system" in i.evalue:
                    issues.append(f"cell {i.cell + 1} tried to write outside its grading folder "
                                  f"(blocked): {i.ename}: {i.evalue}")
        if changed:
            issues.append("files in the submission's own folder changed during grading: " +
                          ", ".join(changed[:10]) + (" …" if len(changed) > 10 else ""))
        if issues:
            report.checks.append(CheckResult(
                "integrity", "stays inside its folder; no reference physics", False, 0.0, 0.0,
                "; ".join(issues)))
            report.errors += issues
    finally:
        if opts.keep:
            report.errors.append(f"(kept the grading folder {root})")
        else:
            shutil.rmtree(root, ignore_errors=True)


_public_cache: dict[str, frozenset[str]] = {}


def public_cases(c: FunctionCheck) -> frozenset[str]:
    """JSON of the cases the notebook's self-check uses (``rng(0)``, not hidden)."""
    if c.id not in _public_cache:
        out = set()
        for case in c.cases(np.random.default_rng(0), False):
            j = json.dumps(case, sort_keys=True)
            if len(j) <= _CACHE_MAX_KEY:
                out.add(j)
        _public_cache[c.id] = frozenset(out)
    return _public_cache[c.id]


def _is_public(c: FunctionCheck, case: dict) -> bool:
    pub = public_cases(c)
    if not pub:
        return False
    j = json.dumps(case, sort_keys=True)
    return len(j) <= _CACHE_MAX_KEY and j in pub


def _function_verdict(c: FunctionCheck, cases, expected, results, errors, missing, problem,
                      tainted: dict[str, dict]) -> CheckResult:
    def fail(msg: str) -> CheckResult:
        return CheckResult(c.id, c.title, False, 0.0, float(c.points), msg)

    for fn in (c.function, *c.depends):
        if fn in tainted:
            h = tainted[fn]
            return fail(f"⛔ {fn} uses grader.reference (cell {h['cell'] + 1}, line {h['line']}: "
                        f"`{h['what']}`) — {sandbox.BLOCK_MESSAGE}")
    if missing:
        return fail(missing)
    if problem:
        return fail(f"{c.function}: {problem}")
    n = len(cases)
    last = ""
    public = [_is_public(c, case) for case in cases]
    for i in range(n):
        summary = _case_summary(cases[i])
        label = f"case {i + 1}/{n}" + (" (the self-check's inputs)" if public[i] else
                                       f" (hidden inputs{': ' + summary if summary else ''})")
        if i in errors:
            why = errors[i]
            if why == "not implemented yet":
                return fail(f"{c.function} is not implemented yet")
            return fail(f"{label}: {c.function} {why}")
        got = results[i]
        if got is None:
            return fail(f"{label}: {c.function} gave no result")
        if len(got) != len(expected[i]):
            return fail(f"{label}: expected {len(expected[i])} outputs, got {len(got)}")
        try:
            v = c.compare(cases[i], expected[i], got)
        except Exception as exc:
            raise artifacts.GraderBug(f"{c.id}.compare raised {type(exc).__name__}: {exc} "
                                      f"(a check-module bug)") from exc
        if not v.passed:
            passed = f" ({i} of {n} cases passed before it)" if i else ""
            return fail(f"{label}: {v.message}{passed}")
        last = v.message
    hidden = n - sum(public)
    return CheckResult(c.id, c.title, True, float(c.points), float(c.points),
                       f"{n}/{n} cases pass ({hidden} hidden) — {last}")
