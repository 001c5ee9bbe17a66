"""Instructor batch outputs on five students with mixed results: the gradebook CSV (one row
per student, a total column per assignment and a column per check) and the HTML index that
links every student's page. The reports are built from fixtures (no kernel): what is tested
is the bookkeeping, not the grading."""
from __future__ import annotations

import csv
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

from grader import report
from grader.checks import registry
from grader.cli import Submission, _missing_report
from grader.grade import CheckResult, SubmissionReport

A3, A4 = "03_gravity_comp_lab", "04_computed_torque"


def _report(student: str, assignment: str, failing: set[str] = frozenset(), *, notebook: str | None = None,
            grader_error: str | None = None) -> SubmissionReport:
    a = registry.get(assignment)
    checks = [CheckResult(c.id, c.title, c.id not in failing,
                          0.0 if c.id in failing else float(c.points), float(c.points),
                          "failed on purpose" if c.id in failing else "ok") for c in a.checks]
    r = SubmissionReport(notebook=notebook or f"/subs/{student}/{assignment}.ipynb", student=student,
                         assignment=assignment, checks=checks, max_score=a.max_score, duration_s=1.0,
                         grader_error=grader_error)
    r.score = sum(c.points for c in checks)
    return r


@pytest.fixture
def batch() -> list[SubmissionReport]:
    all3 = {c.id for c in registry.get(A3).checks}
    return [
        _report("alice", A3), _report("alice", A4),                          # everything right
        _report("bob", A3, {"run_gc", "figure"}),                            # partial, no 04
        _missing_report(Submission(Path("/subs/carol"), "carol")),           # submitted nothing
        _report("dave", A3, all3, notebook="/subs/dave/old.ipynb"),          # two notebooks for 03
        _report("dave", A3, {"metrics"}),
        _report("erin", A3, all3), _report("erin", A4, {c.id for c in registry.get(A4).checks},
                                           grader_error="RuntimeError: boom"),
    ]


def test_gradebook_one_row_per_student_total_and_check_columns(batch, tmp_path):
    path = tmp_path / "gradebook.csv"
    report.write_gradebook(batch, path)
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    header = path.read_text().splitlines()[0].split(",")
    assert [r["student"] for r in rows] == ["alice", "bob", "carol", "dave", "erin"]
    for a in (A3, A4):
        assert f"{a}:total" in header
        for c in registry.get(a).checks:
            assert f"{a}:{c.id}" in header
        # the total column comes first in its assignment's block
        assert header.index(f"{a}:total") < min(header.index(f"{a}:{c.id}") for c in registry.get(a).checks)
    by = {r["student"]: r for r in rows}
    m3, m4 = registry.get(A3).max_score, registry.get(A4).max_score
    pts = {c.id: c.points for c in registry.get(A3).checks}
    assert by["alice"][f"{A3}:total"] == f"{m3:g}" and by["alice"][f"{A4}:total"] == f"{m4:g}"
    assert by["alice"]["total"] == f"{m3 + m4:g}" and by["alice"]["max"] == f"{m3 + m4:g}"
    assert by["bob"][f"{A3}:total"] == f"{m3 - pts['run_gc'] - pts['figure']:g}"
    assert by["bob"][f"{A3}:run_gc"] == "0" and by["bob"][f"{A3}:pd_torque"] == f"{pts['pd_torque']:g}"
    assert by["bob"][f"{A4}:total"] == "" and by["bob"]["max"] == f"{m3:g}"     # no 04: empty, not 0
    assert by["carol"]["total"] == "0" and "submission" in by["carol"]["flags"]
    assert by["dave"][f"{A3}:total"] == f"{m3 - pts['metrics']:g}"              # the best of two
    assert "several notebooks" in by["dave"]["flags"]
    assert by["erin"][f"{A3}:total"] == "0" and "grader error" in by["erin"]["flags"]


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links: list[str] = []

    def handle_starttag(self, tag, attrs):
        if tag == "a":
            self.links.append(dict(attrs).get("href", ""))


def test_html_index_links_every_students_page(batch, tmp_path):
    pages = report.write_html(batch, tmp_path)
    report.write_gradebook(batch, tmp_path / "gradebook.csv")
    assert len(pages) == len(batch) and len({p.name for p in pages}) == len(batch)
    index = (tmp_path / "index.html").read_text()
    parser = _Links()
    parser.feed(index)
    for p in pages:
        assert p.name in parser.links, f"index.html does not link {p.name}"
    for href in parser.links:
        assert (tmp_path / href).is_file(), f"broken link {href}"
    block = index.split('id="students"')[1].split("</table>")[0]
    rows = re.findall(r'<tr class="student">\s*<td>([^<]+)</td>', block)
    assert rows == ["alice", "bob", "carol", "dave", "erin"]
    # each page links back and shows every check of its assignment
    for r, p in zip(batch, pages):
        html = p.read_text()
        assert 'href="index.html"' in html
        for c in r.checks:
            assert f'data-check="{c.id}"' in html
