"""Predict boxes: answer cells, the release's empty answers, the grader's report, make check.

A prediction is read from the notebook *file* (``day4.predictions.extract``), never by running
it: only a hand-written number (a literal or arithmetic on literals) counts; anything else is
"empty". The parser faces hostile notebooks, so it is attacked here too.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import nbformat
import pytest

from day4 import predictions as P
from grader import predictions as G

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("expr, value", [
    ("4", 4.0), ("-22.0 / 150", -22.0 / 150), ("11.85 * 9.81 * 0.034", 11.85 * 9.81 * 0.034),
    ("2 ** 3", 8.0), ("(1 + 2) * 3", 9.0), ("sqrt(2)", math.sqrt(2)), ("np.sqrt(16)", 4.0),
    ("math.pi / 2", math.pi / 2), ("1e-3", 1e-3), ("+5", 5.0), ("1_000", 1000.0),
])
def test_hand_written_numbers_are_read(expr, value):
    assert P.value_of(expr) == pytest.approx(value, rel=1e-15)


@pytest.mark.parametrize("expr", [
    "...", "", "None", "True", "'0.15'", "g[3] / KP[3]", "x", "float('nan')", "1 / 0",
    "10 ** 10 ** 10", "9 ** 9999", "2 ** 0.5j", "1j", "(-8) ** 0.5", "sqrt(-1)",
    "__import__('os').system('true')", "open('/etc/passwd').read()", "lambda: 3",
    "[1, 2]", "np.array(3)", "sqrt(1, 2)", "os.sqrt(4)", "1e309", "-1e309 * 0",
    "(" * 150 + "1" + ")" * 150, "1" + "+1" * 120, "9" * 400,
])
def test_anything_else_is_empty_and_nothing_runs(expr):
    assert P.value_of(expr) is None


def test_only_top_level_assignment_lines_count_and_the_last_wins():
    cells = [
        {"cell_type": "code", "source": "my_prediction_a = 1\nmy_prediction_b = 2  # N·m"},
        {"cell_type": "markdown", "source": "my_prediction_a = 99"},
        {"cell_type": "code", "source": ["def f():\n", "    my_prediction_c = 3\n", "my_prediction_a = 5\n"]},
        {"cell_type": "code", "source": "if True:\n    my_prediction_b = 7\nmy_prediction_d == 4"},
        {"cell_type": "code", "source": 12},
    ]
    assert P.extract(cells) == {"a": 5.0, "b": 2.0}


def test_the_release_empties_every_answer_and_keeps_its_comment():
    src = "my_prediction_sag_j4 = -22.0 / 150   # rad: joint 4's sag\nmy_prediction_x = 3"
    out = P.empty_source(src)
    assert out.splitlines() == ["my_prediction_sag_j4 = ...   # rad: joint 4's sag",
                                "my_prediction_x = ...   # your number"]
    assert P.extract([{"cell_type": "code", "source": out}]) == {"sag_j4": None, "x": None}


@pytest.mark.parametrize("name", ["01_mj_rne", "02_mass_matrix"])
def test_released_notebooks_hold_empty_answers_and_solutions_numbers(name):
    rel = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    sol = nbformat.read(ROOT / "solutions" / f"{name}.ipynb", as_version=4)
    ids = [p.id for p in G.catalog(name)]
    assert P.extract(rel.cells) == {i: None for i in ids}
    assert all(isinstance(P.extract(sol.cells)[i], float) for i in ids)


def test_reveal_says_what_is_missing(capsys):
    P.reveal("g2_home", ..., 4.0003)
    out = capsys.readouterr().out
    assert "none yet" in out and "my_prediction_g2_home" in out and "4.00 N·m" in out
    P.reveal("g2_home", 3.95, 4.0003)
    assert "1.3 % off" in capsys.readouterr().out
    P.reveal("g2_home", "4", 4.0003)   # text is not a number
    assert "none yet" in capsys.readouterr().out


def test_the_grader_reports_every_box_with_its_measured_value():
    sol = nbformat.read(ROOT / "solutions" / "01_mj_rne.ipynb", as_version=4)
    rep = G.report("01_mj_rne", sol)
    assert [r["id"] for r in rep] == [p.id for p in G.catalog("01_mj_rne")]
    assert set(rep[0]) == {"id", "label", "value", "measured", "unit"}
    by = {r["id"]: r for r in rep}
    assert by["g2_home"]["measured"] == pytest.approx(4.0003, abs=1e-4)
    assert by["g2_out"]["measured"] == pytest.approx(55.047, abs=1e-3)
    assert by["cq_ratio"]["measured"] == pytest.approx(4.0, abs=1e-9)
    assert all(isinstance(r["value"], float) for r in rep)
    json.dumps(rep, allow_nan=False)          # JSON-safe: no NaN, no inf
    assert all(r["value"] is None for r in G.report("01_mj_rne", None))
    assert G.report("no_such_assignment", sol) == []


def test_a_hostile_notebook_cannot_break_the_report():
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("my_prediction_g2_home = 10 ** 10 ** 10"),
                nbformat.v4.new_code_cell("my_prediction_g2_out = " + "(" * 5000),
                nbformat.v4.new_code_cell("my_prediction_cq_ratio = __import__('os').getpid()"),
                nbformat.v4.new_code_cell("my_prediction_extra_box = 1")]
    rep = G.report("01_mj_rne", nb)
    assert [r["value"] for r in rep] == [None, None, None]
    assert "extra_box" not in {r["id"] for r in rep}
    broken = {"cells": "not a list"}
    assert all(r["value"] is None for r in G.report("01_mj_rne", broken))


def test_the_catalogue_ships_to_the_notebooks_without_measured_values():
    cat = json.loads((ROOT / "day4" / "assignments.json").read_text())["assignments"]
    for name, a in cat.items():
        assert a["predictions"] == [p.public() for p in G.catalog(name)]
        for p in a["predictions"]:
            assert set(p) == {"id", "label", "unit"}


@pytest.mark.slow
def test_graded_json_carries_the_predictions(tmp_path):
    """The grader reads them from the submitted file: the solution's numbers, the release's
    empty boxes (null), each with the measured value — and no point depends on them."""
    import os
    import shutil
    import subprocess
    import sys

    for who, src in (("ann", ROOT / "solutions" / "01_mj_rne.ipynb"),
                     ("ben", ROOT / "notebooks" / "01_mj_rne.ipynb")):
        (tmp_path / "subs" / who).mkdir(parents=True)
        shutil.copy(src, tmp_path / "subs" / who / "01_mj_rne.ipynb")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "grader", str(tmp_path / "subs"), "--json",
                           str(tmp_path / "r.json"), "--cell-timeout", "120", "--timeout", "400"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    reports = {r["student"]: r for r in json.loads((tmp_path / "r.json").read_text())["submissions"]}
    assert reports["ann"]["score"] == reports["ann"]["max_score"], proc.stdout
    ann = {p["id"]: p for p in reports["ann"]["predictions"]}
    ben = {p["id"]: p for p in reports["ben"]["predictions"]}
    assert set(ann) == set(ben) == {p.id for p in G.catalog("01_mj_rne")}
    assert ann["g2_home"]["value"] == pytest.approx(11.85 * 9.81 * 0.034)
    assert all(p["value"] is None for p in ben.values())
    assert ben["g2_out"]["measured"] == ann["g2_out"]["measured"] == pytest.approx(55.047, abs=1e-3)


@pytest.mark.slow
def test_make_check_reminds_of_empty_predictions(tmp_path):
    import os
    import shutil
    import subprocess
    import sys

    nb = tmp_path / "02_mass_matrix.ipynb"
    shutil.copy(ROOT / "notebooks" / "02_mass_matrix.ipynb", nb)
    data = nbformat.read(nb, as_version=4)
    for c in data.cells:       # the student answered one box
        if "prediction" in c.metadata.get("tags", []) and "my_prediction_m00_ratio" in c.source:
            c.source = "my_prediction_m00_ratio = 6.5"
    nbformat.write(data, nb)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "day4.check", str(nb)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    out = proc.stdout
    assert "predictions: 1 of 3 written" in out, out
    assert "✎ my_prediction_lambda_x_home is empty" in out and "✎ my_prediction_lambda_x_out is empty" in out
    assert "my_prediction_m00_ratio is empty" not in out
