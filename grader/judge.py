"""Stage 4 — judge: every check's verdict, from the evidence and the reference alone.

Function checks compare the arrays the probe returned at the hidden cases with the reference
results computed in this process (``check.compare``: tolerances and likely mistakes).
Artifact checks (figure, thresholds, ratio, metrics row) are awarded only when the function
checks whose results they rest on pass: a figure or a metrics value is compared with the
student's *verified* results, so data the kernel made up earns nothing. Integrity entries
(zero points) report the use of the reference physics, code pasted from it, and channel
problems. Nothing the notebook printed counts.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType
from typing import Any

from day4 import manifest
from day4.exercises.mistakes import label as mistake_label

from . import artifacts, plan
from .checks.base import ArtifactCheck, Assignment, FunctionCheck
from .evidence import Evidence, ProbeResult
from .sandbox import scan


@dataclass
class CheckResult:
    """One check's line of the report (``checks[]`` in the JSON).

    ``mistake``/``mistake_label``: the named likely mistake of a failed check
    (``day4.exercises.mistakes``: a stable snake_case id and a short label), else None.
    ``note``: a passed check whose answer is an accepted variant says which, else None.
    """

    id: str
    title: str
    passed: bool
    points: float
    max_points: float
    message: str
    mistake: str | None = None
    mistake_label: str | None = None
    note: str | None = None


def case_summary(case: dict) -> str:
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


def function_verdict(c: FunctionCheck, cases, expected, probe: ProbeResult,
                     tainted: dict[str, dict]) -> CheckResult:
    def fail(msg: str, mistake: str | None = None) -> CheckResult:
        return CheckResult(c.id, c.title, False, 0.0, float(c.points), msg, mistake,
                           mistake_label(mistake))

    for fn in (c.function, *c.depends):
        if fn in tainted:
            h = tainted[fn]
            return fail(f"⛔ {fn} uses grader.reference (cell {h['cell'] + 1}, line {h['line']}: "
                        f"`{h['what']}`) — {scan.BLOCK_MESSAGE}")
    if probe.missing:
        return fail(probe.missing)
    if probe.status != "done":
        return fail(f"{c.function}: {probe.message or 'the probe did not run'}")
    n = len(cases)
    last = ""
    notes: list[str] = []
    public = [plan.is_public(c, case) for case in cases]
    for i in range(n):
        summary = case_summary(cases[i])
        label = f"case {i + 1}/{n}" + (" (the self-check's inputs)" if public[i] else
                                       f" (hidden inputs{': ' + summary if summary else ''})")
        if i in probe.errors:
            why = probe.errors[i]
            if why == "not implemented yet":
                return fail(f"{c.function} is not implemented yet")
            return fail(f"{label}: {c.function} {why}")
        got = probe.results[i] if i < len(probe.results) else None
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
            return fail(f"{label}: {v.message}{passed}", v.mistake)
        last = v.message
        if v.note and v.note not in notes:
            notes.append(v.note)
    hidden = n - sum(public)
    return CheckResult(c.id, c.title, True, float(c.points), float(c.points),
                       f"{n}/{n} cases pass ({hidden} hidden) — {last}",
                       note="; ".join(notes) or None)


class _Recorder(dict):
    """A results mapping that remembers which checks a ``student_*`` function read."""

    def __init__(self, data: dict):
        super().__init__(data)
        self.read: set[str] = set()

    def __getitem__(self, key):
        self.read.add(key)
        return super().__getitem__(key)

    def get(self, key, default=None):
        self.read.add(key)
        return super().get(key, default)


def artifact_dependencies(chk: ArtifactCheck, module: ModuleType, student: dict) -> set[str]:
    """The function checks whose results ``chk`` rests on."""
    p = chk.params
    deps: set[str] = set()
    if chk.kind in ("threshold", "ratio", "not_mistake"):
        deps.add(p["from"])
    elif chk.kind == "figure":
        deps |= {s["check"] for s in p["series"].values()}
    elif chk.kind == "metrics":
        for spec in p.get("rows", {}).values():
            own = getattr(module, f"student_{spec['value']}", None)
            if callable(own):
                rec = _Recorder(student)
                try:
                    own(rec)
                except Exception:
                    pass
                deps |= rec.read
    return deps


def judge(assignment: Assignment, module: ModuleType, cases: dict[str, list[dict]],
          expected: dict[str, list], recomputed: dict[str, float], evidence: Evidence,
          code: list[tuple[int, str]], defined: dict[str, int], git_repo, work) -> list[CheckResult]:
    """Every check of ``assignment`` (in its order), then integrity entries if any."""
    hits = scan.scan_reference_use(code)
    tainted: dict[str, dict] = {}
    for h in hits:
        if h["function"]:
            tainted.setdefault(h["function"], h)
    fchecks = [c for c in assignment.checks if isinstance(c, FunctionCheck)]
    results: dict[str, CheckResult] = {}
    student: dict[str, list[Any]] = {}
    student_errors: dict[str, dict[int, str]] = {}
    by_function: dict[str, list[str]] = {}
    for c in fchecks:
        by_function.setdefault(c.function, []).append(c.id)
    for c in fchecks:
        probe = evidence.probes.get(c.id) or ProbeResult(c.id, "not run", "the probe did not run")
        if probe.missing:
            where = defined.get(c.function)
            issue = next((i for i in evidence.issues if i.cell == where), None)
            if issue is not None:
                probe.missing = (f"function {c.function} is not defined: its cell failed — "
                                 f"{issue.text()}")
        results[c.id] = function_verdict(c, cases[c.id], expected[c.id], probe, tainted)
        student[c.id] = probe.results if probe.results else [None] * len(cases[c.id])
        errs = dict(probe.errors)
        why = probe.missing or (probe.message if probe.status != "done" else "")
        if why:
            errs = {i: why for i in range(len(cases[c.id]))}
        student_errors[c.id] = errs
    for c in fchecks:  # point at a failing dependency: fix that first
        r = results[c.id]
        if not r.passed and not r.message.startswith(("function ", "⛔")):
            bad = [d for d in c.depends if any(not results[k].passed for k in by_function.get(d, []))]
            if bad:
                r.message += f" (it uses {', '.join(bad)}, whose own check fails — fix that first)"

    copied = scan.copied_reference(code)
    copied_names = {h["function"] for h in copied}
    for c in fchecks:
        r = results[c.id]
        used = copied_names & {c.function, *c.depends}
        if used and r.passed:
            r.passed, r.points, r.note = False, 0.0, None
            r.message = (f"⛔ not awarded: {', '.join(sorted(used))} is the reference "
                         f"implementation pasted in, not your own code")

    hint = ""
    if evidence.issues:
        hint = " — " + "; ".join(i.text() for i in evidence.issues[:2])
        if len(evidence.issues) > 2:
            hint += f"; and {len(evidence.issues) - 2} more cell problem(s)"
    ctx = artifacts.Context(
        assignment=assignment, module=module, cases=cases, expected=expected, student=student,
        student_errors=student_errors, files=evidence.files, work=work, started=evidence.started,
        savefig=evidence.savefig, metrics_log=evidence.metrics, git_repo=git_repo,
        recomputed=recomputed, thresholds=manifest.thresholds(), hint=hint)
    out: list[CheckResult] = []
    for c in assignment.checks:
        if isinstance(c, FunctionCheck):
            out.append(results[c.id])
            continue
        deps = artifact_dependencies(c, module, student)
        failing = sorted(d for d in deps if d in results and not results[d].passed)
        if failing:
            out.append(CheckResult(c.id, c.title, False, 0.0, float(c.points),
                                   f"not awarded: it rests on {', '.join(failing)}, whose own "
                                   f"check fails — the artifact can only be trusted once the "
                                   f"functions behind it are right"))
            continue
        v = artifacts.evaluate(c, ctx)
        mistake = None if v.passed else v.mistake
        out.append(CheckResult(c.id, c.title, bool(v.passed), float(c.points) if v.passed else 0.0,
                               float(c.points), v.message, mistake, mistake_label(mistake),
                               v.note if v.passed else None))

    issues = [f"cell {h['cell'] + 1}, line {h['line']} uses grader.reference (`{h['what']}`)" for h in hits]
    issues += [f"cell {h['cell'] + 1}, line {h['line']}: {h['function']} is a copy of the "
               f"reference implementation ({h['reference']})" for h in copied]
    for i in evidence.issues:
        if i.kind == "error" and "Read-only file system" in i.evalue:
            issues.append(f"cell {i.cell + 1} tried to write outside its grading folder "
                          f"(blocked): {i.ename}: {i.evalue}")
    issues += evidence.channel_problems[:3]
    if issues:
        out.append(CheckResult("integrity", "stays inside its folder; no reference physics", False,
                               0.0, 0.0, "; ".join(issues)))
    return out
