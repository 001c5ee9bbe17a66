"""The class at a glance: what a batch says about the class, not only about each student.

``python -m grader SUBMISSIONS --html DIR`` writes ``DIR/class.html`` beside ``index.html``
(``--json FILE`` carries the same numbers under ``"class"``). Per assignment:

- the score distribution (a histogram) and each check's pass rate;
- per check, the likely mistakes the feedback diagnosed, with their counts ("armature
  forgotten: 4 of 10"), each naming and linking the submissions it counts;
- the Predict boxes: the class's predicted values against the measured one;
- pairs of submissions whose exercise cells are the same code after renaming
  (:mod:`grader.similarity`) — evidence for a person to look at, never a penalty.

And for the batch: cell errors by kind, grading time per submission, submissions that hit a
limit (time, memory, sandbox refusal) or were re-run, the sandbox tier they ran in.

Statistics count one notebook per student and assignment — the one the gradebook counts
(the best); the copy check compares every notebook. Everything is ordered by student id and
check order, so a regrade with the same secret gives the same report (grading times aside).
"""
from __future__ import annotations

import io
import math
import statistics
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from . import similarity
from .untrusted import shorten

REPO = Path(__file__).resolve().parent.parent
PAGE = "class.html"
NOTE = ("The similarity list is evidence for a person to look at, never a penalty: it changes no "
        "score, and two honest solutions of a short exercise can look alike.")
MAX_NAMED = 200           # submissions named per line of the page (all of them are in the JSON)
MAX_PAIRS_SHOWN = 30      # pairs with a side-by-side view per assignment (all listed)


# ---------------------------------------------------------------------------
# Summary (the JSON)
# ---------------------------------------------------------------------------


def _ref(i: int, r) -> dict:
    return {"submission": i, "student": r.student, "notebook": r.notebook}


def counted(reports: list) -> dict[str, list[int]]:
    """``{assignment: [report index]}``: one notebook per student and assignment, the best
    (the gradebook's choice; ties: the first), in student order."""
    from .checks import registry

    known = set(registry.assignments())
    best: dict[tuple[str, str], int] = {}
    for i, r in enumerate(reports):
        if r.assignment not in known:
            continue
        k = (r.assignment, r.student)
        if k not in best or r.score > reports[best[k]].score:
            best[k] = i
    out: dict[str, list[int]] = defaultdict(list)
    for (a, s), i in sorted(best.items()):
        out[a].append(i)
    return dict(sorted(out.items()))


def _histogram(scores: list[float], max_score: float) -> list[list[float]]:
    """``[[score, count]]`` for every score from 0 to the maximum in steps of 1 (a half point
    when a score has one), counts 0 included: the figure's bars."""
    step = 0.5 if any(abs(s * 2 - round(s * 2)) < 1e-9 and abs(s - round(s)) > 1e-9 for s in scores) else 1.0
    n = int(round(max_score / step)) if max_score > 0 else 0
    counts = Counter(min(max(int(round(s / step)), 0), n) for s in scores)
    return [[round(k * step, 6), counts.get(k, 0)] for k in range(n + 1)]


def _check_stats(reports: list, idx: list[int], assignment) -> list[dict]:
    out = []
    for chk in assignment.checks:
        results = [(i, next((c for c in reports[i].checks if c.id == chk.id), None)) for i in idx]
        graded = [(i, c) for i, c in results if c is not None]
        passed = sum(c.passed for _, c in graded)
        mistakes: dict[str, list[int]] = defaultdict(list)
        labels: dict[str, str] = {}
        undiagnosed = []
        for i, c in graded:
            if c.passed:
                continue
            m = getattr(c, "mistake", None)
            if m:
                mistakes[m].append(i)
                labels[m] = getattr(c, "mistake_label", None) or m.replace("_", " ")
            else:
                undiagnosed.append(i)
        notes = Counter(getattr(c, "note", None) for _, c in graded if c.passed and getattr(c, "note", None))
        out.append({
            "id": chk.id, "title": chk.title, "points": float(chk.points), "of": len(graded),
            "passed": passed, "pass_rate": round(passed / len(graded), 4) if graded else None,
            "mistakes": [{"id": m, "label": labels[m], "count": len(v), "of": len(graded),
                          "submissions": [_ref(i, reports[i]) for i in v]}
                         for m, v in sorted(mistakes.items(), key=lambda kv: (-len(kv[1]), kv[0]))],
            "failed_undiagnosed": {"count": len(undiagnosed),
                                   "submissions": [_ref(i, reports[i]) for i in undiagnosed]},
            "accepted_variants": [{"note": n, "count": k} for n, k in sorted(notes.items(), key=lambda x: (-x[1], x[0]))],
        })
    return out


def _by_mistake(reports: list, idx: list[int]) -> list[dict]:
    """Each diagnosed mistake once per submission, whichever checks it failed."""
    subs: dict[str, list[int]] = defaultdict(list)
    checks: dict[str, list[str]] = defaultdict(list)
    labels: dict[str, str] = {}
    for i in idx:
        for c in reports[i].checks:
            m = getattr(c, "mistake", None)
            if not c.passed and m:
                if i not in subs[m]:
                    subs[m].append(i)
                if c.id not in checks[m]:
                    checks[m].append(c.id)
                labels[m] = getattr(c, "mistake_label", None) or m.replace("_", " ")
    return [{"id": m, "label": labels[m], "count": len(v), "of": len(idx), "checks": checks[m],
             "submissions": [_ref(i, reports[i]) for i in v]}
            for m, v in sorted(subs.items(), key=lambda kv: (-len(kv[1]), kv[0]))]


def _predictions(reports: list, idx: list[int]) -> list[dict]:
    boxes: dict[str, dict] = {}
    for i in idx:
        for p in getattr(reports[i], "predictions", None) or []:
            p = p if isinstance(p, dict) else vars(p)
            pid = str(p.get("id"))
            b = boxes.setdefault(pid, {"id": pid, "label": p.get("label") or pid, "unit": p.get("unit") or "",
                                       "measured": p.get("measured"), "values": [], "empty": 0})
            v = p.get("value")
            if isinstance(v, (int, float)) and math.isfinite(v):
                b["values"].append({"value": float(v), **_ref(i, reports[i])})
            else:
                b["empty"] += 1
            if b["measured"] is None and p.get("measured") is not None:
                b["measured"] = p.get("measured")
    out = []
    for b in boxes.values():
        vals = [v["value"] for v in b["values"]]
        meas = b["measured"]
        b["median"] = statistics.median(vals) if vals else None
        if meas is not None and vals and meas != 0:
            rel = [abs(v - meas) / abs(meas) for v in vals]
            b["within_10_percent"] = sum(r <= 0.10 for r in rel)
            b["off_by_10x_or_more"] = sum((v == 0) or abs(v / meas) >= 10 or abs(v / meas) <= 0.1 for v in vals)
            b["wrong_sign"] = sum(v * meas < 0 for v in vals)
        out.append(b)
    return out


def _release_sources(assignment: str) -> list[str] | None:
    """The code cells of the student release (what every student received), or None."""
    import nbformat

    nb_path = REPO / "notebooks" / f"{assignment}.ipynb"
    try:
        if nb_path.is_file():
            nb = nbformat.read(nb_path, as_version=4)
            return [c.source for c in nb.cells if c.cell_type == "code"]
        sol = REPO / "solutions" / f"{assignment}.ipynb"
        if sol.is_file():
            from .release import strip_solution

            nb = nbformat.read(sol, as_version=4)
            return [strip_solution(c.source) for c in nb.cells if c.cell_type == "code"]
    except Exception:
        return None
    return None


_release_cache: dict[str, tuple[set[int], bool]] = {}


def release_hashes(assignment: str) -> tuple[set[int], bool]:
    """(hashes of the release's code, whether the release was found)."""
    if assignment not in _release_cache:
        src = _release_sources(assignment)
        _release_cache[assignment] = (similarity.release_hashes(src or []), src is not None)
    return _release_cache[assignment]


def _exercise_cells(r) -> list[dict]:
    return list(getattr(r, "exercise_cells", None) or [])


def _pairs(reports: list, assignment: str) -> tuple[list[dict], dict]:
    members = [i for i, r in enumerate(reports) if r.assignment == assignment and _exercise_cells(r)]
    docs = [similarity.Doc(i, reports[i].student, _exercise_cells(reports[i])) for i in members]
    release, found = release_hashes(assignment)
    pairs = similarity.find_pairs(docs, release)
    out = []
    for p in pairs:
        d = p.as_dict()
        d["a"], d["b"] = _ref(p.a, reports[p.a]), _ref(p.b, reports[p.b])
        out.append(d)
    info = {"compared": len(docs), "release_code_excluded": found,
            "common_code_limit": similarity.common_limit(len(docs)),
            "groups": _groups(reports, [(p.a, p.b) for p in pairs])}
    return out, info


def _groups(reports: list, edges: list[tuple[int, int]]) -> list[list[dict]]:
    """The connected groups of the listed pairs (three notebooks of one code are one group)."""
    parent: dict[int, int] = {}

    def find(x: int) -> int:
        parent.setdefault(x, x)
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in edges:
        parent[find(a)] = find(b)
    groups: dict[int, list[int]] = defaultdict(list)
    for x in list(parent):
        groups[find(x)].append(x)
    out = [sorted(g, key=lambda i: (reports[i].student, i)) for g in groups.values()]
    out.sort(key=lambda g: (-len(g), reports[g[0]].student))
    return [[_ref(i, reports[i]) for i in g] for g in out]


def _cell_errors(reports: list) -> list[dict]:
    kinds: dict[str, list[int]] = defaultdict(list)
    total: Counter = Counter()
    for i, r in enumerate(reports):
        for e in r.cell_errors or []:
            kind = e.get("kind", "error")
            key = (e.get("ename") or "error") if kind == "error" else kind
            key = shorten(str(key), 60)
            total[key] += 1
            if i not in kinds[key]:
                kinds[key].append(i)
    return [{"kind": k, "cells": total[k], "count": len(v), "submissions": [_ref(i, reports[i]) for i in v]}
            for k, v in sorted(kinds.items(), key=lambda kv: (-len(kv[1]), kv[0]))]


def _timing(reports: list) -> dict:
    times = [float(r.duration_s) for r in reports]
    if not times:
        return {"submissions": 0}
    q = sorted(times)
    slow = sorted(range(len(reports)), key=lambda i: (-times[i], reports[i].student))[:10]
    return {"submissions": len(times), "total_s": round(sum(times), 1), "median_s": round(statistics.median(q), 2),
            "p90_s": round(q[min(len(q) - 1, int(0.9 * len(q)))], 2), "max_s": round(q[-1], 2),
            "slowest": [{**_ref(i, reports[i]), "duration_s": round(times[i], 2)} for i in slow]}


def _limits(reports: list) -> list[dict]:
    out = []
    for i, r in enumerate(reports):
        for h in getattr(r, "limits_hit", None) or []:
            h = h if isinstance(h, dict) else vars(h)
            out.append({**_ref(i, r), "assignment": r.assignment, "kind": str(h.get("kind", "?")),
                        "detail": shorten(str(h.get("detail", "")), 300)})
    return out


def summarize(reports: list) -> dict[str, Any]:
    """The class report's numbers (the ``"class"`` part of ``--json``); submissions are
    named by their index in the batch's ``"submissions"`` list, with student and notebook."""
    from .checks import registry

    reports = list(reports)
    groups = counted(reports)
    assignments = {}
    for name, idx in groups.items():
        a = registry.get(name)
        scores = [float(reports[i].score) for i in idx]
        pairs, info = _pairs(reports, name)
        assignments[name] = {
            "title": a.title, "max_score": a.max_score, "counted": len(idx),
            "notebooks": sum(r.assignment == name for r in reports),
            "scores": {"mean": round(statistics.fmean(scores), 3) if scores else None,
                       "median": statistics.median(scores) if scores else None,
                       "full_marks": sum(s >= a.max_score - 1e-9 for s in scores),
                       "zero": sum(s <= 1e-9 for s in scores),
                       "histogram": _histogram(scores, a.max_score)},
            "checks": _check_stats(reports, idx, a),
            "mistakes": _by_mistake(reports, idx),
            "predictions": _predictions(reports, idx),
            "similar_pairs": pairs, "similarity": info,
        }
    tiers = Counter(getattr(r, "sandbox_tier", None) or "unknown" for r in reports)
    headline_mistakes = sorted(
        ({"assignment": name, **{k: m[k] for k in ("id", "label", "count", "of")}}
         for name, a in assignments.items() for m in a["mistakes"]),
        key=lambda m: (-m["count"] / max(m["of"], 1), -m["count"], m["assignment"], m["id"]))[:8]
    hardest = sorted(
        ({"assignment": name, "id": c["id"], "title": c["title"], "passed": c["passed"], "of": c["of"],
          "pass_rate": c["pass_rate"]} for name, a in assignments.items() for c in a["checks"]
         if c["of"] and c["points"] > 0 and c["passed"] < c["of"]),
        key=lambda c: (c["pass_rate"], c["assignment"], c["id"]))[:8]
    return {
        "note": NOTE,
        "headlines": {"mistakes": headline_mistakes, "hardest_checks": hardest},
        "submissions": len(reports),
        "students": len({r.student for r in reports}),
        "assignments": assignments,
        "other_notebooks": [_ref(i, r) for i, r in enumerate(reports) if r.assignment not in groups],
        "cell_errors": _cell_errors(reports),
        "timing": _timing(reports),
        "limits_hit": _limits(reports),
        "reruns": [{**_ref(i, r), "why": shorten(str(r.rerun), 300)} for i, r in enumerate(reports)
                   if getattr(r, "rerun", None)],
        "grader_errors": [{**_ref(i, r), "error": shorten(str(r.grader_error), 300)}
                          for i, r in enumerate(reports) if r.grader_error],
        "sandbox_tiers": dict(sorted(tiers.items())),
        "similarity_method": {
            "what": "exercise cells (tagged `exercise`, or defining a graded function)",
            "normalised": "comments, whitespace, docstrings dropped; identifiers → N (attribute names, "
                          "keywords, builtins kept); strings → S; numbers by value",
            "k_tokens": similarity.K, "window": similarity.W, "threshold": similarity.THRESHOLD,
            "min_matched_tokens": similarity.MIN_TOKENS,
        },
    }


# ---------------------------------------------------------------------------
# Figures (matplotlib, the course's style: day4/plots.py)
# ---------------------------------------------------------------------------


def _png(fig) -> bytes:
    import matplotlib
    import matplotlib.pyplot as plt
    from matplotlib.layout_engine import TightLayoutEngine

    from day4 import plots

    buf = io.BytesIO()
    with matplotlib.rc_context({"text.hinting": "no_hinting"}):
        fig.set_dpi(plots.DPI)
        TightLayoutEngine(rect=None).execute(fig)
        fig.savefig(buf, format="png", dpi=plots.DPI, pil_kwargs={"compress_level": 1},
                    metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _mpl():
    import matplotlib

    matplotlib.use("Agg")          # files only: never a window, whatever MPLBACKEND says
    import matplotlib.pyplot as plt

    return plt


def assignment_figure(name: str, a: dict) -> bytes:
    """Left: the score histogram. Right: each check's pass rate (bars), the share of the
    class with a named mistake drawn over it."""
    plt = _mpl()
    checks = a["checks"]
    fig, (ax, ay) = plt.subplots(1, 2, figsize=(11, max(3.0, 0.32 * len(checks) + 1.2)),
                                 gridspec_kw={"width_ratios": [1, 1.25]})
    xs = [h[0] for h in a["scores"]["histogram"]]
    ns = [h[1] for h in a["scores"]["histogram"]]
    width = (xs[1] - xs[0]) * 0.85 if len(xs) > 1 else 0.85
    ax.bar(xs, ns, width=width, color="C0")
    ax.set_xlabel(f"score (of {a['max_score']:g})")
    ax.set_ylabel("submissions")
    ax.set_title(f"{name}: score distribution ({a['counted']} counted)", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_xlim(-0.6 * (width / 0.85), a["max_score"] + 0.6 * (width / 0.85))
    ids = [c["id"] for c in checks][::-1]
    rate = [100 * (c["pass_rate"] or 0) for c in checks][::-1]
    named = [100 * sum(m["count"] for m in c["mistakes"]) / c["of"] if c["of"] else 0 for c in checks][::-1]
    y = range(len(ids))
    ay.barh(y, [100] * len(ids), color="0.92", height=0.7)
    ay.barh(y, rate, color="C2", height=0.7, label="passed")
    ay.barh(y, named, left=rate, color="C3", height=0.7, label="failed: named mistake")
    for yi, r in zip(y, rate):
        ay.text(101, yi, f"{r:.0f} %", va="center", fontsize=8)
    ay.set_yticks(list(y), ids, fontsize=8)
    ay.set_xlim(0, 112)
    ay.set_xlabel("% of counted submissions")
    ay.set_title("pass rate per check", fontsize=10, loc="left")
    ay.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=2, fontsize=8, frameon=False,
              borderaxespad=0.2)
    ay.grid(alpha=0.3, axis="x")
    return _png(fig)


def predictions_figure(name: str, boxes: list[dict]) -> bytes | None:
    """One panel per Predict box: the class's values (a histogram) and the measured value."""
    boxes = [b for b in boxes if b["values"]]
    if not boxes:
        return None
    import numpy as np

    plt = _mpl()
    cols = min(3, len(boxes))
    rows = math.ceil(len(boxes) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.9 * rows), squeeze=False)
    for ax, b in zip(axes.ravel(), boxes):
        vals = np.array([v["value"] for v in b["values"]], float)
        meas = b["measured"]
        lo, hi = np.percentile(vals, [2, 98]) if len(vals) > 4 else (vals.min(), vals.max())
        if meas is not None:
            lo, hi = min(lo, meas), max(hi, meas)
        pad = 0.08 * (hi - lo) if hi > lo else (abs(hi) * 0.1 or 1.0)
        lo, hi = lo - pad, hi + pad
        inside = vals[(vals >= lo) & (vals <= hi)]
        ax.hist(inside, bins=min(30, max(5, len(inside) // 3)), range=(lo, hi), color="C0", alpha=0.85)
        if meas is not None:
            ax.axvline(meas, color="C3", lw=1.6, label=f"measured {meas:.4g}")
            ax.legend(fontsize=7.5, loc="upper right")
        out = len(vals) - len(inside)
        unit = f" ({b['unit']})" if b["unit"] else ""
        ax.set_title(shorten(f"{b['label']}{unit}", 60), fontsize=9)
        ax.set_xlabel(f"{len(vals)} predictions, {b['empty']} empty" + (f", {out} off the axis" if out else ""),
                      fontsize=8)
        ax.grid(alpha=0.3)
        ax.yaxis.get_major_locator().set_params(integer=True)
    for ax in axes.ravel()[len(boxes):]:
        ax.set_visible(False)
    fig.suptitle(f"{name}: predictions against the measured value", fontsize=10)
    return _png(fig)


def timing_figure(summary: dict, reports: list) -> bytes | None:
    """Grading time per submission, fastest to slowest (one curve: a bar per submission
    would cost seconds at 1,000); the submissions that hit a limit marked in red."""
    if not reports:
        return None
    import numpy as np

    plt = _mpl()
    hit = {h["submission"] for h in summary["limits_hit"]}
    order = sorted(range(len(reports)), key=lambda i: (reports[i].duration_s, i))
    t = np.array([reports[i].duration_s for i in order], float)
    x = np.arange(1, len(t) + 1)
    fig, ax = plt.subplots(figsize=(11, 2.8))
    ax.fill_between(x, t, step="mid", color="C0", alpha=0.35, lw=0)
    ax.step(x, t, where="mid", color="C0", lw=1.4, label="grading time")
    red = [k for k, i in enumerate(order) if i in hit]
    if red:
        ax.plot(x[red], t[red], "o", color="C3", ms=5, label="hit a limit")
    med = summary["timing"]["median_s"]
    ax.axhline(med, color="0.3", ls=":", lw=1.0, label=f"median {med:g} s")
    ax.set_xlabel("submissions, fastest to slowest")
    ax.set_ylabel("grading time (s)")
    ax.set_xlim(0.5, len(t) + 0.5)
    ax.set_ylim(0, max(float(t.max()) * 1.08, 1.0))
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    return _png(fig)


# ---------------------------------------------------------------------------
# The page
# ---------------------------------------------------------------------------


@dataclass
class _Side:
    ref: dict
    cells: list[dict]        # [{"cell", "lines": [(no, text, matched)]}]


def _sides(pair: dict, reports: list) -> tuple[_Side, _Side]:
    out = []
    for side, key in ((0, "a"), (1, "b")):
        r = reports[pair[key]["submission"]]
        matched = {int(c): set(v) for c, v in pair["matched_lines"][side].items()}
        cells = []
        for c in _exercise_cells(r):
            lines = str(c.get("source", "")).split("\n")
            m = matched.get(int(c.get("cell", 0)), set())
            if not m:
                continue
            cells.append({"cell": int(c.get("cell", 0)),
                          "lines": [(n, text, n in m) for n, text in enumerate(lines, 1)]})
        out.append(_Side(pair[key], cells))
    return out[0], out[1]


def write(reports: list, folder: Path, stems: dict[int, str], summary: dict | None = None) -> Path:
    """``folder/class.html`` and its figures; ``stems``: the submission pages' file stems
    (:func:`grader.report.page_stems`), so every submission named links to its page."""
    from .report import _env

    summary = summary if summary is not None else summarize(reports)
    folder.mkdir(parents=True, exist_ok=True)
    images: dict[str, str] = {}

    def save(name: str, data: bytes | None) -> str | None:
        if data is None:
            return None
        (folder / name).write_bytes(data)
        images[name] = name
        return name

    from .untrusted import file_slug

    figs = {}
    for name, a in summary["assignments"].items():
        stem = file_slug(name)
        figs[name] = {"scores": save(f"class-{stem}.png", assignment_figure(name, a)),
                      "predictions": save(f"class-{stem}-predictions.png",
                                          predictions_figure(name, a["predictions"]))}
    timing = save("class-timing.png", timing_figure(summary, reports))

    def href(ref: dict, check: str | None = None) -> str:
        page = stems[id(reports[ref["submission"]])] + ".html"
        return page + (f"#check-{check}" if check else "")

    sides = {name: [_sides(p, reports) for p in a["similar_pairs"][:MAX_PAIRS_SHOWN]]
             for name, a in summary["assignments"].items()}
    page = folder / PAGE
    page.write_text(_env().get_template("class.html.j2").render(
        s=summary, figs=figs, timing=timing, href=href, sides=sides, max_named=MAX_NAMED,
        max_pairs=MAX_PAIRS_SHOWN), encoding="utf-8")
    return page


# ---------------------------------------------------------------------------
# From a --json file, without regrading
# ---------------------------------------------------------------------------


def reports_from_json(data: dict) -> list:
    """The batch's reports back from ``--json`` (figures are not in the JSON)."""
    from dataclasses import fields

    from .grade import CheckResult, SubmissionReport

    names = {f.name for f in fields(SubmissionReport)}
    cnames = {f.name for f in fields(CheckResult)}
    out = []
    for d in data["submissions"]:
        kw = {k: v for k, v in d.items() if k in names}
        kw["checks"] = [CheckResult(**{k: v for k, v in c.items() if k in cnames}) for c in d.get("checks", [])]
        r = SubmissionReport(**kw)
        for k in ("sandbox_tier", "limits_hit", "rerun", "predictions"):   # fields of other helpers
            if k in d and k not in names:
                setattr(r, k, d[k])
        out.append(r)
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m grader.classreport REPORT.json --html DIR``: the class report (and every
    submission's page, the index) again from a batch's ``--json``, without regrading."""
    import argparse
    import json

    from . import report

    p = argparse.ArgumentParser(prog="python -m grader.classreport", description=main.__doc__)
    p.add_argument("json", type=Path, help="the --json file of a graded batch")
    p.add_argument("--html", type=Path, required=True, metavar="DIR")
    args = p.parse_args(argv)
    reports = reports_from_json(json.loads(args.json.read_text(encoding="utf-8")))
    report.write_html(reports, args.html)
    print(f"{args.html / PAGE}: {len(reports)} submission(s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
