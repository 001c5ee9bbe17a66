"""grader.release: solutions/ → notebooks/ + src/day4_grav_comp.py, deterministic, staleness-checked."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest
from nbformat import v4

from grader import release

REPO = Path(__file__).resolve().parent.parent

EXERCISE = '''\
def area(r: float) -> float:
    """Area of a circle of radius r (m²)."""
    ### BEGIN SOLUTION
    return math.pi * r**2
    ### END SOLUTION


class Shape:
    def perimeter(self, r):
        if r < 0:
            raise ValueError(r)
        ### BEGIN SOLUTION
        return 2 * math.pi * r
        ### END SOLUTION'''

NESTED = '''\
def outer(x):
    def inner(y):
        ### BEGIN SOLUTION
        return y + 1
        ### END SOLUTION
    ### BEGIN SOLUTION
    return inner(x) * 2
    ### END SOLUTION'''

TOPLEVEL = '''\
RADIUS = 2.0
### BEGIN SOLUTION
AREA = math.pi * RADIUS**2
### END SOLUTION'''

NONAME = '''\
### BEGIN SOLUTION
print("unit area", round(area(1.0), 4))
### END SOLUTION'''

TIMING = {"iopub.execute_input": "2026-01-01T00:00:00.000000Z", "shell.execute_reply": "x"}


def tiny_notebook() -> nbformat.NotebookNode:
    nb = v4.new_notebook(metadata={
        "day4": {"assignment": "03_gravity_comp_lab"},
        "kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
    })
    out = [v4.new_output("stream", name="stdout", text="old output\n")]
    nb.cells = [
        v4.new_markdown_cell("# Tiny lab\n\nWhy before how.", metadata={"note": "kept"}, id="md0"),
        v4.new_code_cell("import math\nprint('setup')", execution_count=1, outputs=out,
                         metadata={"tags": ["nbval-ignore-output"]}, id="setup"),
        v4.new_code_cell(EXERCISE, execution_count=2, outputs=out, id="ex1",
                         metadata={"tags": ["exercise"], "custom": {"k": 1}, "execution": TIMING}),
        v4.new_code_cell("check_it(area)", metadata={"tags": ["selfcheck", "no-script"]}, id="chk"),
        v4.new_code_cell(NESTED, metadata={"tags": ["exercise"]}, id="ex2"),
        v4.new_code_cell(TOPLEVEL, id="ex3"),
        v4.new_code_cell(NONAME, id="ex4"),
        v4.new_code_cell("print('result', round(area(2.0), 4))  ### SOLUTION ONLY\nprint('done')",
                         execution_count=7, outputs=out, id="tail"),
    ]
    return nb


@pytest.fixture
def course(tmp_path: Path) -> Path:
    """A minimal checkout: one lab notebook in solutions/, empty notebooks/ and src/."""
    (tmp_path / "solutions").mkdir()
    nbformat.write(tiny_notebook(), tmp_path / release.SCRIPT_SOURCE)
    return tmp_path


# --- one cell --------------------------------------------------------------------------

def test_markers_replaced_at_the_same_indentation_with_the_enclosing_def():
    got = release.strip_solution(EXERCISE)
    assert "BEGIN SOLUTION" not in got and "math.pi" not in got
    lines = got.split("\n")
    i = lines.index("    " + release.TODO)
    assert lines[i + 1] == '    raise NotImplementedError("area")'
    j = lines.index("        " + release.TODO)
    assert lines[j + 1] == '        raise NotImplementedError("perimeter")'
    assert "            raise ValueError(r)" in lines             # code outside regions untouched
    ast.parse(got)                                               # still valid Python


def test_nested_defs_name_the_innermost_enclosing_one():
    got = release.strip_solution(NESTED)
    assert '        raise NotImplementedError("inner")' in got
    assert '    raise NotImplementedError("outer")' in got
    ast.parse(got)


def test_outside_a_def_the_first_defined_name_else_a_generic_one():
    assert release.strip_solution(TOPLEVEL) == (
        f'RADIUS = 2.0\n{release.TODO}\nraise NotImplementedError("RADIUS")')
    assert 'NotImplementedError("this exercise")' in release.strip_solution(NONAME)


def test_unparsable_cell_falls_back_to_indentation():
    src = "%time x = 1\ndef g(x):\n    if x:\n        ### BEGIN SOLUTION\n        return x\n        ### END SOLUTION"
    assert '        raise NotImplementedError("g")' in release.strip_solution(src)
    assert release.enclosing_name("%magic\nif True:\n    ### BEGIN SOLUTION", 2) == "this exercise"
    assert release.enclosing_name("%magic\nLIMIT: float = 2\n### BEGIN SOLUTION", 2) == "LIMIT"


def test_solution_only_lines_are_dropped():
    got = release.strip_solution("a = 1\nassert a == 1  ### SOLUTION ONLY\nb = 2")
    assert got == "a = 1\nb = 2"


@pytest.mark.parametrize("src,match", [
    ("def f():\n    ### BEGIN SOLUTION\n    return 1", "no matching"),
    ("def f():\n    return 1\n    ### END SOLUTION", "without"),
    ("### BEGIN SOLUTION\n### BEGIN SOLUTION\n### END SOLUTION", "no matching"),
])
def test_malformed_markers_are_errors(src, match):
    with pytest.raises(release.ReleaseError, match=match):
        release.strip_solution(src, "nb cell 3")


# --- one notebook ------------------------------------------------------------------------

def test_student_notebook_clears_outputs_and_keeps_metadata():
    src = tiny_notebook()
    nb = release.student_notebook(src)
    assert nb.metadata == src.metadata
    assert [c.id for c in nb.cells] == [c.id for c in src.cells]
    for cell, orig in zip(nb.cells, src.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None
            assert "BEGIN SOLUTION" not in cell.source and "SOLUTION ONLY" not in cell.source
        expected = {k: v for k, v in orig.metadata.items() if k != "execution"}
        assert cell.metadata == expected                         # tags, custom keys kept
    assert nb.cells[0].source == src.cells[0].source
    assert src.cells[2].outputs and src.cells[2].metadata["execution"]   # input not modified
    nbformat.validate(nb)


def test_markers_in_markdown_are_rejected():
    nb = tiny_notebook()
    nb.cells[0].source = "### BEGIN SOLUTION\nanswer\n### END SOLUTION"
    with pytest.raises(release.ReleaseError, match="code cells"):
        release.student_notebook(nb, "x.ipynb")


# --- a checkout ----------------------------------------------------------------------------

def test_release_writes_deterministic_files(course):
    written, total = release.write(course)
    nb_path = course / "notebooks" / "03_gravity_comp_lab.ipynb"
    script = course / release.SCRIPT_TARGET
    assert set(written) == {nb_path, script} and total == 2
    first = (nb_path.read_bytes(), script.read_bytes())
    assert release.write(course) == ([], 2)                      # nothing changed: nothing written
    assert release.targets(course) == release.targets(course)
    assert (nb_path.read_bytes(), script.read_bytes()) == first
    assert release.stale(course) == []


def test_script_is_generated_runnable_and_solution_complete(course):
    release.write(course)
    text = (course / release.SCRIPT_TARGET).read_text()
    assert text.startswith("#!/usr/bin/env python\n# GENERATED FILE: do not edit.")
    assert release.SCRIPT_SOURCE in "".join(text.splitlines()[:3])
    assert "check_it" not in text                                # the no-script cell is gone
    assert "SOLUTION" not in text and "return math.pi * r**2" in text
    assert "# # Tiny lab" in text                                 # markdown kept as comments
    run = subprocess.run([sys.executable, release.SCRIPT_TARGET], cwd=course,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split("\n") == ["setup", "unit area 3.1416", "result 12.5664", "done", ""]


def test_check_detects_stale_missing_and_orphan_files(course, monkeypatch, capsys):
    monkeypatch.setattr(release, "REPO", course)
    assert release.main(["--check"]) == 1
    assert "notebooks/03_gravity_comp_lab.ipynb: missing" in capsys.readouterr().out
    assert release.main([]) == 0
    assert release.main(["--check"]) == 0

    nb = nbformat.read(course / release.SCRIPT_SOURCE, as_version=4)
    nb.cells[0].source += "\nA new sentence."
    nbformat.write(nb, course / release.SCRIPT_SOURCE)         # the solution changed ...
    (course / "notebooks" / "99_orphan.ipynb").write_text("{}")
    capsys.readouterr()
    assert release.main(["--check"]) == 1                        # ... the release did not
    out = capsys.readouterr().out
    assert "notebooks/03_gravity_comp_lab.ipynb: out of date" in out
    assert "src/day4_grav_comp.py: out of date" in out
    assert "notebooks/99_orphan.ipynb: no solutions/99_orphan.ipynb" in out


# --- the real repository ---------------------------------------------------------------

@pytest.fixture(scope="module")
def real_solutions() -> list[Path]:
    found = release.solution_notebooks()
    if not found:
        pytest.skip("solutions/ has no NN_*.ipynb yet: nothing released to check")
    return found


def test_repository_release_is_up_to_date(real_solutions):
    problems = release.stale()
    assert problems == [], "stale generated files — run `make release`:\n" + "\n".join(problems)


def test_student_notebooks_hold_no_solutions_and_no_outputs(real_solutions):
    for src in real_solutions:
        path = REPO / "notebooks" / src.name
        if not path.is_file():
            pytest.fail(f"{path.relative_to(REPO)} missing — run `make release`")
        text = path.read_text(encoding="utf-8")
        for marker in (release.BEGIN, release.END, release.SOLUTION_ONLY):
            assert marker not in text, f"{path.name} contains {marker!r}"
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None
                ast.parse(cell.source)                           # no magics: also a plain script


def test_coalesce_streams_merges_chunked_prints():
    from nbformat.v4 import new_output

    from grader.release import coalesce_streams

    outs = [new_output("stream", name="stdout", text="a"), new_output("stream", name="stdout", text="\n"),
            new_output("stream", name="stderr", text="w\n"), new_output("stream", name="stdout", text="b\n")]
    merged = coalesce_streams(outs)
    assert [(o["name"], o["text"]) for o in merged] == [("stdout", "a\n"), ("stderr", "w\n"), ("stdout", "b\n")]
