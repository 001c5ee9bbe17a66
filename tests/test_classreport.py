"""The class report (grader/classreport.py) on batches built from fixtures — no kernel: what is
tested is the bookkeeping (counts, links, figures, escaping, stability), not the grading. The
real grader's batch is tests/test_classreport_e2e.py."""
from __future__ import annotations

import csv
import importlib.util
import json
import re
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

from grader import classreport, report
from grader.checks import registry
from grader.grade import CheckResult, SubmissionReport

REPO = Path(__file__).resolve().parent.parent
A1, A3 = "01_mj_rne", "03_gravity_comp_lab"


def _report(student: str, assignment: str, mistakes: dict[str, str] | None = None, *,
            failing: set[str] = frozenset(), duration: float = 5.0, **extra) -> SubmissionReport:
    """A graded report: the checks in ``mistakes`` fail with that named mistake, those in
    ``failing`` fail without one, the rest pass."""
    from day4.exercises.mistakes import LABELS

    mistakes = mistakes or {}
    a = registry.get(assignment)
    checks = []
    for c in a.checks:
        bad = c.id in mistakes or c.id in failing
        m = mistakes.get(c.id)
        checks.append(CheckResult(c.id, c.title, not bad, 0.0 if bad else float(c.points), float(c.points),
                                  "failed" if bad else "ok", m, LABELS[m] if m else None))
    r = SubmissionReport(notebook=f"/subs/{student}/{assignment}.ipynb", student=student, assignment=assignment,
                         checks=checks, max_score=a.max_score, duration_s=duration, **extra)
    r.score = sum(c.points for c in checks)
    return r


@pytest.fixture
def batch() -> list[SubmissionReport]:
    out = [_report(f"ok{i}", A1) for i in range(4)]
    out += [_report("arm1", A1, {"inverse_dynamics": "armature_forgotten"}),
            _report("arm2", A1, {"inverse_dynamics": "armature_forgotten", "rne_bias": "stale_no_forward"}),
            _report("arm3", A1, {"inverse_dynamics": "armature_forgotten"}, duration=40.0,
                    cell_errors=[{"cell": 3, "first_line": "x", "kind": "timeout", "ename": "", "evalue": "120 s"}]),
            _report("odd", A1, failing={"gravity"},
                    cell_errors=[{"cell": 2, "first_line": "y", "kind": "error", "ename": "NameError", "evalue": "q"}])]
    out += [_report("lab1", A3, {"run_gc": "servos_on", "run_nogc": "servos_on", "run_payload": "servos_on"}),
            _report("lab2", A3)]
    out[-1].limits_hit = [{"kind": "memory", "detail": "4096 MB"}]
    out[-1].sandbox_tier = "full"
    out[-2].predictions = [{"id": "sag_j4", "label": "joint 4 sag", "unit": "mrad", "value": -150.0, "measured": -146.8}]
    out[-1].predictions = [{"id": "sag_j4", "label": "joint 4 sag", "unit": "mrad", "value": None, "measured": -146.8}]
    return sorted(out, key=lambda r: r.student)


def _by_student(refs) -> list[str]:
    return sorted(r["student"] for r in refs)


def test_mistakes_are_counted_per_check_and_per_submission_with_who(batch):
    s = classreport.summarize(batch)
    a1 = s["assignments"][A1]
    assert a1["counted"] == 8
    inv = next(c for c in a1["checks"] if c["id"] == "inverse_dynamics")
    assert (inv["passed"], inv["of"]) == (5, 8)
    (arm,) = inv["mistakes"]
    assert (arm["id"], arm["label"], arm["count"], arm["of"]) == ("armature_forgotten", "armature forgotten", 3, 8)
    assert _by_student(arm["submissions"]) == ["arm1", "arm2", "arm3"]
    grav = next(c for c in a1["checks"] if c["id"] == "gravity")
    assert grav["mistakes"] == [] and _by_student(grav["failed_undiagnosed"]["submissions"]) == ["odd"]
    # each mistake once per submission, whichever checks it failed
    a3 = s["assignments"][A3]
    (servos,) = a3["mistakes"]
    assert servos["count"] == 1 and servos["of"] == 2 and servos["checks"] == ["run_nogc", "run_gc", "run_payload"]
    assert s["headlines"]["mistakes"][0]["id"] in ("armature_forgotten", "servos_on")


def test_scores_histogram_cell_errors_timing_limits_predictions(batch):
    s = classreport.summarize(batch)
    a1 = s["assignments"][A1]
    hist = dict((int(x), n) for x, n in a1["scores"]["histogram"])
    top = int(registry.get(A1).max_score)
    assert sum(hist.values()) == 8 and hist[top] == 4 and len(hist) == top + 1    # 0 … max, zeros too
    assert a1["scores"]["full_marks"] == 4
    kinds = {e["kind"]: _by_student(e["submissions"]) for e in s["cell_errors"]}
    assert kinds == {"timeout": ["arm3"], "NameError": ["odd"]}
    assert s["timing"]["slowest"][0]["student"] == "arm3" and s["timing"]["max_s"] == 40.0
    assert [(h["student"], h["kind"]) for h in s["limits_hit"]] == [("lab2", "memory")]
    (box,) = s["assignments"][A3]["predictions"]
    assert box["measured"] == -146.8 and [v["value"] for v in box["values"]] == [-150.0] and box["empty"] == 1
    assert box["within_10_percent"] == 1 and box["wrong_sign"] == 0
    assert s["sandbox_tiers"] == {"full": 1, "unknown": 9}


def test_statistics_count_the_notebook_the_gradebook_counts(batch):
    extra = _report("arm1", A1)                        # arm1's second notebook, a better one
    extra.notebook = "/subs/arm1/old.ipynb"
    s = classreport.summarize(sorted(batch + [extra], key=lambda r: (r.student, r.notebook)))
    a1 = s["assignments"][A1]
    assert a1["counted"] == 8 and a1["notebooks"] == 9
    inv = next(c for c in a1["checks"] if c["id"] == "inverse_dynamics")
    assert _by_student(inv["mistakes"][0]["submissions"]) == ["arm2", "arm3"]


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links, self.images, self.ids, self.text = [], [], set(), []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if a.get("id"):
            self.ids.add(a["id"])
        if tag == "a" and a.get("href"):
            self.links.append(a["href"])
        if tag == "img":
            self.images.append(a.get("src"))

    def handle_data(self, data):
        self.text.append(data)


def _parse(path: Path) -> _Page:
    p = _Page()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def test_every_link_of_the_class_page_resolves_and_every_figure_is_a_png(batch, tmp_path):
    pages = report.write_html(batch, tmp_path)
    page = tmp_path / classreport.PAGE
    assert page.is_file() and classreport.PAGE in (tmp_path / "index.html").read_text()
    p = _parse(page)
    assert len(p.images) == 4           # two assignments, the predictions of 03, the timing figure
    from PIL import Image

    for src in p.images:
        with Image.open(tmp_path / src) as im:
            assert im.format == "PNG" and im.size[0] > 400 and im.size[1] > 200
    for href in p.links:
        target, _, anchor = href.partition("#")
        if target:
            assert (tmp_path / target).is_file(), href
        if anchor:
            ids = p.ids if not target else _parse(tmp_path / target).ids
            assert anchor in ids, href
    # the mistake links go to the check on the student's page
    arm = [h for h in p.links if h.endswith("#check-inverse_dynamics")]
    assert len(arm) >= 3 and all(Path(h.split("#")[0]).name in {x.name for x in pages} for h in arm)
    text = " ".join(p.text)
    assert "armature forgotten: 3 of 8" in text and "never a penalty" in text
    # the sandbox tier is on every page (issue 18): the class page, the index, each feedback page
    lab2 = next(x for x in pages if x.name.startswith("lab2-"))
    assert "sandbox tier: <b>full</b>" in lab2.read_text() and "memory" in lab2.read_text()
    assert all("sandbox tier: <b>" in x.read_text() for x in pages)
    assert "sandbox: full 1, unknown 9" in page.read_text() and "full 1" in (tmp_path / "index.html").read_text()


HOSTILE = '<img src=x onerror=alert(1)>=HYPERLINK("http://evil/?"&A1)'


def test_a_student_id_that_is_html_or_a_formula_is_shown_as_text(tmp_path):
    evil = [_report(HOSTILE, A1, {"inverse_dynamics": "armature_forgotten"}),
            _report("=1+1", A1, {"inverse_dynamics": "armature_forgotten"}), _report("bob", A1)]
    evil[0].exercise_cells = evil[1].exercise_cells = [{"cell": 0, "source": "\n".join(
        f"x{i} = np.full({i + 2}, len('</pre><script>alert({i})</script>')) * {i} - y[{i}] ** 2"
        for i in range(12))}]
    evil.sort(key=lambda r: r.student)
    report.write_html(evil, tmp_path)
    report.write_gradebook(evil, tmp_path / "gradebook.csv")
    html = (tmp_path / classreport.PAGE).read_text() + (tmp_path / "index.html").read_text()
    assert "<img src=x" not in html and "<script>" not in html
    assert "&lt;img src=x onerror=alert(1)&gt;" in html                    # shown, as text
    assert "&lt;/pre&gt;&lt;script&gt;" in html                             # the side-by-side too
    with open(tmp_path / "gradebook.csv", newline="") as f:
        ids = [row[0] for row in csv.reader(f)][1:]
    assert sorted(ids) == sorted(["'=1+1", "bob", HOSTILE.replace("<", "<")])   # '<' is no formula
    data = report.to_json(evil)
    json.dumps(data)
    assert {r["student"] for r in data["class"]["assignments"][A1]["mistakes"][0]["submissions"]} == {HOSTILE, "=1+1"}


def test_the_report_is_the_same_for_the_same_grades(batch, tmp_path):
    """A regrade with the same secret gives the same verdicts: the class report's numbers and
    pages are then the same, whatever the order the reports came in; only times differ."""
    import copy
    import random

    again = copy.deepcopy(batch)
    random.Random(3).shuffle(again)
    for r in again:
        r.duration_s *= 1.7                                     # another machine, another load
    again.sort(key=lambda r: (r.student, r.notebook))         # as the CLI sorts
    a, b = classreport.summarize(batch), classreport.summarize(again)
    a.pop("timing"), b.pop("timing")
    assert a == b
    report.write_html(batch, tmp_path / "one")
    report.write_html(again, tmp_path / "two")
    report.write_gradebook(batch, tmp_path / "one.csv")
    report.write_gradebook(again, tmp_path / "two.csv")
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "two.csv").read_bytes()
    assert sorted(p.name for p in (tmp_path / "one").iterdir()) == sorted(p.name for p in (tmp_path / "two").iterdir())
    for name in ("class-01_mj_rne.png", "class-03_gravity_comp_lab.png"):    # the figures without times
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()
    strip = lambda s: re.sub(r"<section id=\"batch\">.*", "", s, flags=re.S)
    assert strip((tmp_path / "one" / "class.html").read_text()) == strip((tmp_path / "two" / "class.html").read_text())


def test_the_json_summary_is_in_the_batch_json_and_the_page_can_be_rebuilt_from_it(batch, tmp_path):
    report.write_json(batch, tmp_path / "r.json")
    data = json.loads((tmp_path / "r.json").read_text())
    assert set(data) == {"submissions", "class"} and data["class"]["submissions"] == len(batch)
    for a in data["class"]["assignments"].values():
        for m in a["mistakes"]:
            for ref in m["submissions"]:
                assert data["submissions"][ref["submission"]]["student"] == ref["student"]
    assert classreport.main([str(tmp_path / "r.json"), "--html", str(tmp_path / "html")]) == 0
    again = json.loads(json.dumps(classreport.summarize(classreport.reports_from_json(data))))
    from dataclasses import fields

    if "predictions" not in {f.name for f in fields(SubmissionReport)}:   # until the field lands
        for a in (*again["assignments"].values(), *data["class"]["assignments"].values()):
            a.pop("predictions")
    assert again["assignments"] == data["class"]["assignments"]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("day4_bench_class", REPO / "bench" / "class_report.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


def test_the_benchmarks_synthetic_batch_finds_its_planted_copies(bench, tmp_path):
    """bench/class_report.py (``make bench``) at a small size: its batch is what the grader
    returns (the whole report is written from it) and its planted copies are found; the
    timing itself is the benchmark's, never a test's."""
    reports, planted = bench.synthetic_batch(120, copies=6, seed=2)
    s = classreport.summarize(reports)
    found = {frozenset((p["a"]["submission"], p["b"]["submission"]))
             for a in s["assignments"].values() for p in a["similar_pairs"]}
    assert all(frozenset(p) in found for p in planted) and len(planted) == 6
    assert len(found) <= len(planted) + 2                      # the rest is the students' own code
    report.write_html(reports, tmp_path, summary=s)
    assert (tmp_path / classreport.PAGE).stat().st_size > 10_000
