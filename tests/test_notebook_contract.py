"""The solution notebooks, the check registry and the README agree on the exercises."""
from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest

from grader.checks import registry
from grader.checks.base import FunctionCheck

ROOT = Path(__file__).resolve().parent.parent
NAMES = ["01_mj_rne", "02_mass_matrix", "03_gravity_comp_lab", "04_computed_torque"]


def _nb(name: str):
    return nbformat.read(ROOT / "solutions" / f"{name}.ipynb", as_version=4)


def _code(nb) -> list:
    return [c for c in nb.cells if c.cell_type == "code"]


def test_every_assignment_is_registered_with_exercises_and_points():
    assert sorted(registry.assignments()) == NAMES
    for a in registry.assignments().values():
        assert a.exercises, a.name
        assert a.max_score > 0, a.name
        ids = [c.id for c in a.checks]
        assert len(ids) == len(set(ids)), f"duplicate check ids in {a.name}"
        fn_names = {e.name for e in a.exercises}
        for c in a.checks:
            if isinstance(c, FunctionCheck):
                assert c.function in fn_names, (a.name, c.id)


def test_check_ids_are_unique_across_assignments():
    ids = [c.id for a in registry.assignments().values() for c in a.checks]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("name", NAMES)
def test_metadata_names_the_assignment(name):
    assert _nb(name).metadata["day4"]["assignment"] == name


@pytest.mark.parametrize("name", NAMES)
def test_first_cell_lists_every_exercise_signature(name):
    first = _nb(name).cells[0]
    assert first.cell_type == "markdown"
    for e in registry.get(name).exercises:
        assert e.signature in first.source, f"{name}: first cell lacks `{e.signature}`"


@pytest.mark.parametrize("name", NAMES)
def test_readme_lists_every_exercise_signature(name):
    readme = (ROOT / "README.md").read_text()
    for e in registry.get(name).exercises:
        assert e.signature in readme, f"README lacks `{e.signature}`"


@pytest.mark.parametrize("name", NAMES)
def test_each_exercise_is_one_marked_function_followed_by_its_selfcheck(name):
    cells = _code(_nb(name))
    a = registry.get(name)
    for e in a.exercises:
        defs = [i for i, c in enumerate(cells)
                if re.search(rf"^def {e.name}\(", c.source, re.M) and "### BEGIN SOLUTION" in c.source]
        assert len(defs) == 1, f"{name}: `{e.name}` must be defined once, in a marked exercise cell"
        i = defs[0]
        assert "exercise" in cells[i].metadata.get("tags", []), f"{e.name} cell not tagged exercise"
        ids = [c.id for c in a.checks if isinstance(c, FunctionCheck) and c.function == e.name]
        nxt = cells[i + 1].source if i + 1 < len(cells) else ""
        for cid in ids:
            assert f'check("{cid}"' in nxt, f"{name}: the cell after `{e.name}` lacks check(\"{cid}\", ...)"


@pytest.mark.parametrize("name", NAMES)
def test_no_reference_import_and_no_magics(name):
    for c in _code(_nb(name)):
        src = c.source
        assert "grader.reference" not in src and "import reference" not in src, name
        assert not re.search(r"^\s*[%!]", src, re.M), f"{name}: magics/shell lines are not allowed"


@pytest.mark.parametrize("name", NAMES)
def test_balanced_solution_markers(name):
    for c in _code(_nb(name)):
        assert c.source.count("### BEGIN SOLUTION") == c.source.count("### END SOLUTION")
