"""The copy check (grader/similarity.py): a renamed copy is found, independent honest work is not.

The honest pair is the repository's own solution against an independent one written for these
tests by another programmer (``tests/fixtures/classbatch.py``: other structure, other MuJoCo
calls; it scores full marks through the real grader in ``tests/test_classreport_e2e.py``).
No kernel here: the notebooks are built and compared, not run.
"""
from __future__ import annotations

import itertools

import pytest

from fixtures import classbatch as cb
from grader import classreport
from grader import similarity as S


def _text(src: str) -> list[str]:
    return [t.text for t in S.tokens(src)]


def _cells(p: cb.Planted) -> list[dict]:
    return S.exercise_cells(cb.filled(p.assignment, p.bodies), p.bodies)


@pytest.fixture(scope="module")
def planted() -> list[cb.Planted]:
    return cb.plan()


# -- normalisation --------------------------------------------------------------------------

def test_what_a_copier_changes_is_normalised_away():
    a = '''def f(m, d):
    """Docstring."""
    scratch = mujoco.MjData(m)   # a comment
    scratch.qvel[:] = 0.0
    return scratch.qfrc_bias[:7] * 2'''
    b = '''def g(model_, data_):
    # another comment, and a blank line

    tmp=mujoco.MjData( model_ )
    tmp.qvel[ : ]=0.
    return tmp.qfrc_bias[:7]*2.0   '''
    assert _text(a) == _text(b)
    assert "mj_step" not in _text(a) and "qfrc_bias" in _text(a) and "MjData" in _text(a)  # the API stays
    assert _text("x = 1e0") == _text("y = 1.0") == _text("z = 1") == _text("w = 0x1")
    assert _text("s = 'a' 'b'") == _text('t = "another text"')                 # strings are S
    assert _text("x = 2") != _text("x = 3") and _text("a + b") != _text("a - b")
    assert _text("len(x)") != _text("foo(x)")                                   # builtins kept


def test_cells_that_do_not_parse_or_hold_magics_are_compared_as_far_as_they_tokenize():
    assert _text("%matplotlib inline\n!ls\nx = 1") == _text("x = 1")
    assert S.tokens("def f(:\n    return (1,") != []                         # no exception
    assert [t.text for t in S.tokens('x = """unterminated')] == ["N", "=", "S"]
    assert isinstance(S.tokens("\x00\x1b[2K\ufeff"), list)                     # any bytes at all: no crash


def test_the_exercise_cells_are_the_tagged_ones_and_those_defining_a_graded_function():
    import nbformat

    nb = nbformat.v4.new_notebook(cells=[
        nbformat.v4.new_code_cell("import numpy", metadata={"tags": ["setup"]}),
        nbformat.v4.new_code_cell("def bias_forces(m, d):\n    return 1", metadata={"tags": ["exercise"]}),
        nbformat.v4.new_code_cell("def gravity_forces(m, d):\n    return 2"),      # the tag was lost
        nbformat.v4.new_markdown_cell("def bias_forces(m, d): text"),
        nbformat.v4.new_code_cell("x" * (S.MAX_CELL_CHARS + 10), metadata={"tags": ["exercise"]}),
    ])
    cells = S.exercise_cells(nb, ["bias_forces", "gravity_forces"])
    assert [c["cell"] for c in cells] == [1, 2, 4]
    assert len(cells[-1]["source"]) == S.MAX_CELL_CHARS


# -- the two promises of the issue ------------------------------------------------------------

@pytest.mark.parametrize("assignment", cb.ASSIGNMENTS)
def test_a_renamed_copy_scores_one_and_the_independent_solution_stays_far_below(planted, assignment):
    release, found = classreport.release_hashes(assignment)
    assert found, "the student release notebook is the code every student received"
    by = {p.student: p for p in planted}
    repo, indep = by[f"repo-{assignment[:2]}"], by[f"indep-{assignment[:2]}"]
    copy = next(p for p in planted if p.copy_of == indep.student)
    assert copy.bodies != indep.bodies                                        # it really was changed
    sim_copy = S.similarity(_cells(indep), _cells(copy), release)
    sim_honest = S.similarity(_cells(repo), _cells(indep), release)
    assert sim_copy >= 0.95, sim_copy
    assert sim_honest <= 0.25, f"{assignment}: the two honest solutions score {sim_honest:.2f}"
    assert sim_honest < S.THRESHOLD - 0.35                                    # a margin, not a knife edge


def test_in_the_whole_class_every_copy_is_listed_and_no_independent_pair(planted):
    """Per assignment: every planted copy is a listed pair with its original; every listed
    pair is one lineage (a copy, or a mistake planted in the same author's code); no pair
    of independent authors is listed."""
    for a in cb.ASSIGNMENTS:
        subs = [p for p in planted if p.assignment == a]
        docs = [S.Doc(i, p.student, _cells(p)) for i, p in enumerate(subs)]
        pairs = S.find_pairs(docs, classreport.release_hashes(a)[0])
        listed = {frozenset((subs[p.a].student, subs[p.b].student)) for p in pairs}
        for p in subs:
            if p.copy_of:
                assert frozenset((p.student, p.copy_of)) in listed, f"{a}: copy {p.student} not found"
        for pr in pairs:
            x, y = subs[pr.a], subs[pr.b]
            assert x.lineage == y.lineage, f"{a}: independent {x.student} and {y.student} listed ({pr.similarity:.2f})"


def test_release_code_alone_is_no_evidence():
    """Two students who wrote nothing (the release as handed out) share every token, all
    of it release code: not a pair, similarity 0."""
    a = "03_gravity_comp_lab"
    import nbformat

    nb = nbformat.read(cb.REPO / "notebooks" / f"{a}.ipynb", as_version=4)
    cells = S.exercise_cells(nb, ["gravity_comp_torque"])
    release = classreport.release_hashes(a)[0]
    assert S.similarity(cells, cells, release) == 0.0
    assert S.find_pairs([S.Doc(0, "x", cells), S.Doc(1, "y", cells)], release) == []
    assert S.similarity(cells, cells) == 1.0               # without the exclusion it would be a copy


def test_code_the_whole_class_shares_is_no_evidence_and_one_student_is_never_a_pair():
    shared = "\n".join(f"v{i} = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, 'b{i}') + {i}" for i in range(12))
    docs = [S.Doc(i, f"s{i}", [{"cell": 0, "source": shared + f"\nunique_{i} = np.zeros({i + 100})"}])
            for i in range(S.common_limit(12) + 2)]
    assert S.find_pairs(docs, set()) == []                  # in more than the limit: common code
    two = [S.Doc(0, "same", [{"cell": 0, "source": shared}]), S.Doc(1, "same", [{"cell": 0, "source": shared}])]
    assert S.find_pairs(two, set()) == []                   # two notebooks of one student
    two[1].student = "other"
    assert len(S.find_pairs(two, set())) == 1


def test_winnowing_keeps_a_fingerprint_of_every_long_enough_shared_run():
    import random

    rng = random.Random(1)
    for _ in range(200):
        hs = [rng.randrange(1 << 30) for _ in range(60)]
        fp = S.winnow(hs)
        for i in range(len(hs) - S.W + 1):
            assert set(hs[i:i + S.W]) & fp                  # every window holds a fingerprint


def test_matched_lines_point_at_the_copied_code(planted):
    a = "04_computed_torque"
    by = {p.student: p for p in planted}
    indep, copy = by["indep-04"], by["copier-indep-04"]
    docs = [S.Doc(0, "x", _cells(indep)), S.Doc(1, "y", _cells(copy))]
    (pair,) = S.find_pairs(docs, classreport.release_hashes(a)[0])
    lines = pair.lines_a
    src = {c["cell"]: c["source"].split("\n") for c in docs[0].cells}
    marked = [src[c][n - 1] for c, ns in lines.items() for n in ns]
    assert any("mj_getState" in l for l in marked)
    assert not any('"""' in l or "def run_tracking" in l for l in marked)   # the release's lines are not


def test_idioms_two_honest_solutions_share_are_not_counted_as_copied():
    """The same one-line idioms between otherwise different code make k-grams or two each,
    not a shared passage (≥ K + RUN − 1 tokens): they do not count."""
    idioms = ["for i in range(m.nv):", "mujoco.mj_forward(m, d)", "g = d.qfrc_bias.copy()"]
    mine = ["    M[i, i] = d.qvel[i] * 2", "t = np.linalg.solve(M, d.qfrc_bias)", "return t + 1"]
    theirs = ["    print(np.cos(d.qpos) ** i)", "if q.any() > 3: q += M @ d.qacc", "return float(q.sum())"]
    a = [{"cell": 0, "source": "\n".join(x for pair in zip(idioms, mine) for x in pair)}]
    b = [{"cell": 0, "source": "\n".join(x for pair in zip(idioms, theirs) for x in pair)}]
    assert S.similarity(a, b, run=1) > S.similarity(a, b) == 0.0
    assert S.similarity(a, a) == 1.0
