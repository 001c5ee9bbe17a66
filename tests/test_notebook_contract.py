"""The solution notebooks, the check registry and the README agree on the exercises."""
from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest

from grader.checks import registry
from grader.checks.base import FunctionCheck
from grader.evidence import savefig_record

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


# --- conventions added with the teaching pass (renders, markdown solutions, figures) ---------

@pytest.mark.parametrize("name", NAMES)
def test_render_cells_are_never_compared_or_exported(name):
    """A render is for the eye: nbval ignores its output and the lab script leaves it out."""
    for c in _code(_nb(name)):
        if re.search(r"\brender\.(render|still|side_by_side|gif|sag_overlay|joint_map|mass_ellipsoids|tracking_gif)\(", c.source):
            tags = c.metadata.get("tags", [])
            assert "nbval-ignore-output" in tags, f"{name}: render cell not nbval-ignore-output"
            assert "no-script" in tags, f"{name}: render cell would run in the lab script"


@pytest.mark.parametrize("name", NAMES)
def test_markdown_solution_regions_are_balanced_and_released_without_them(name):
    from grader.release import MD_BEGIN, MD_END, student_notebook

    nb = _nb(name)
    for c in nb.cells:
        if c.cell_type == "markdown":
            assert c.source.count(MD_BEGIN) == c.source.count(MD_END), name
    released = student_notebook(nb, name)
    for c in released.cells:
        assert MD_BEGIN not in c.source and MD_END not in c.source


def test_the_release_keeps_the_hint_and_drops_the_recipe():
    """01's armature recipe and 04's loop recipe are solution-only; the hints stay."""
    from grader.release import student_notebook

    for name, recipe, hint in (("01_mj_rne", "m.dof_armature * qacc` (armature ⊙ q̈) to",
                                "its torque on joint i involves"),
                               ("04_computed_torque", "The solution's loop, step k",
                                "Hint: the loop has the lab's shape")):
        nb = _nb(name)
        md_sol = "\n".join(c.source for c in nb.cells if c.cell_type == "markdown")
        md_rel = "\n".join(c.source for c in student_notebook(nb, name).cells if c.cell_type == "markdown")
        assert recipe in md_sol and hint in md_sol, name
        assert recipe not in md_rel and hint in md_rel, name


def _tracking_record(**extras):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from day4 import kernel_boot, plots

    rng = np.random.default_rng(0)
    t = np.arange(2500) * 0.002
    e_no, e_gc = rng.normal(0, 0.1, (2500, 7)), rng.normal(0, 1e-3, (2500, 7))
    e_gc[:900] = 0.0                                   # below the floor: drawn at 1e-12
    fig = plots.plot_tracking_error(t, e_no, e_gc, **extras)
    rec = savefig_record(kernel_boot.figure_record(fig, "/nowhere/f.png"))   # as the grader reads it
    plt.close(fig)
    return t, e_no, e_gc, rec


@pytest.mark.parametrize("extras", [{}, "all"])
def test_lab_figure_keeps_the_four_graded_series_with_extra_lines(extras):
    """The grader reads j2_nogc, j2_gc, j4_nogc, j4_gc by gid (first line with that gid):
    the payload run, the predictions and the floor line must not shadow or alter them."""
    import numpy as np

    from day4 import plots

    if extras == "all":
        extras = dict(err_payload=np.full((2500, 7), 0.005), sag_pred=np.full(7, -0.1),
                      payload_pred=np.full(7, -0.005))
    t, e_no, e_gc, rec = _tracking_record(**extras)
    lines = [(ax["yscale"], ln) for ax in rec["axes"] for ln in ax["lines"]]
    gids = [ln["gid"] for _, ln in lines if isinstance(ln["gid"], str)]
    for j in (1, 3):
        for tag, e in (("nogc", e_no), ("gc", e_gc)):
            gid = f"j{j + 1}_{tag}"
            assert gids.count(gid) == 1, (gid, gids)
            scale, ln = next((s, ln) for s, ln in lines if ln["gid"] == gid)
            assert scale == "log"
            assert np.allclose(ln["x"], t)
            assert np.allclose(ln["y"], np.maximum(np.abs(e[:, j]), plots.FLOOR), rtol=0, atol=1e-15)
    if extras:
        assert {"j2_payload_mrad", "j4_nogc_pred", "j2_payload_pred"} <= set(gids)


def test_the_lab_figure_legends_show_no_literal_underscore():
    """A subscript written as plain text ("K_p") shows its underscore: every legend entry
    with one must be mathtext ($K_p^{-1}$), and that mathtext must parse."""
    import re

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.mathtext import MathTextParser

    from day4 import plots

    t = np.arange(600) * 0.002
    e = np.full((600, 7), 0.01)
    fig = plots.plot_tracking_error(t, e, e, err_payload=e, sag_pred=np.full(7, -0.1),
                                    payload_pred=np.full(7, -0.005), push_window=(0.4, 0.8))
    try:
        texts = [tx.get_text() for ax in fig.axes if ax.get_legend()
                 for tx in ax.get_legend().get_texts()]
    finally:
        plt.close(fig)
    preds = [s for s in texts if s.startswith("predicted ")]
    assert len(preds) == 2, texts
    parser = MathTextParser("agg")
    for s in texts:
        assert "_" not in re.sub(r"\$[^$]*\$", "", s), s       # outside mathtext
        for math in re.findall(r"\$[^$]*\$", s):
            parser.parse(math, dpi=72)                          # raises on a bad expression
    assert all("K_p^{-1}" in s for s in preds), preds


def test_computed_torque_figure_keeps_its_graded_series_with_extra_panels():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from day4 import kernel_boot, plots

    rng = np.random.default_rng(1)
    t = np.arange(2500) * 0.002
    e_ct, e_pdg, e_nd = (rng.normal(0, s, (2500, 7)) for s in (1e-4, 1e-2, 5e-3))
    fig = plots.plot_computed_torque(t, e_ct, e_pdg, err_nd=e_nd, q_des=rng.normal(size=(2500, 7)),
                                     tau=rng.normal(size=(2500, 7)), torque_limit=np.full(7, 12.0))
    rec = savefig_record(kernel_boot.figure_record(fig, "/nowhere/f.png"))   # as the grader reads it
    plt.close(fig)
    lines = [ln for ax in rec["axes"] for ln in ax["lines"]]
    gids = [ln["gid"] for ln in lines if isinstance(ln["gid"], str)]
    for j in (1, 3):
        for tag, e in (("ct", e_ct), ("pdg", e_pdg)):
            gid = f"j{j + 1}_{tag}"
            assert gids.count(gid) == 1, (gid, gids)
            ln = next(ln for ln in lines if ln["gid"] == gid)
            assert np.allclose(ln["y"], e[:, j], rtol=0, atol=0)
    assert {"j2_nd", "qdes_j2", "tau_j6"} <= set(gids)


@pytest.mark.parametrize("which", ["lab", "computed_torque"])
def test_one_tight_layout_pass_lays_the_course_figures_out_as_the_default_two(which, monkeypatch):
    """plots._finish runs TightLayoutEngine(rect=None): one pass over the labels' extents.
    The default rect=(0, 0, 1, 1) makes a second pass; on both course figures (full set of
    panels, a long title) it must land on exactly the same subplot parameters."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.layout_engine import TightLayoutEngine

    from day4 import plots

    rng = np.random.default_rng(2)
    t = np.arange(2500) * 0.002
    e = [rng.normal(0, s, (2500, 7)) for s in (0.1, 1e-3, 5e-3)]
    title = ("PD alone sags 86.8 mrad (mean |e|, joints 2 and 4, t ∈ (4, 5] s); gravity comp "
             "holds the pose (0.25 kg payload: 16.2× less error)")   # the lab's title

    def layout(engine) -> dict:
        monkeypatch.setattr(plots, "TightLayoutEngine", engine)
        if which == "lab":
            fig = plots.plot_tracking_error(t, *e[:2], err_payload=e[2], sag_pred=np.full(7, -0.08),
                                            payload_pred=np.full(7, -0.005), title=title)
        else:
            fig = plots.plot_computed_torque(t, *e[:2], err_nd=e[2], q_des=e[0], tau=100 * e[0],
                                             torque_limit=np.full(7, 12.0), title=title)
        pars = {k: getattr(fig.subplotpars, k) for k in ("left", "right", "bottom", "top", "wspace", "hspace")}
        plt.close(fig)
        return pars

    calls = []

    def two_pass(**kw):
        calls.append(kw)
        return TightLayoutEngine()          # the default rect: two passes

    one = layout(TightLayoutEngine)
    two = layout(two_pass)
    assert calls, "plots._finish no longer uses TightLayoutEngine"
    assert one == two
    assert one["left"] > 0.02 and one["top"] < 0.97    # a real layout, not the defaults


_RENDER_PROBE = """
from day4 import render, model
m = model.load_model()
img = render.still(m, [0, -0.785, 0, -2.356, 0, 1.571, 0.785], width=64, height=48)
print("shape", None if img is None else img.shape)
print("side", render.side_by_side([img, img]) is None)
data = render.gif([img, img], None)
print("gif", None if data is None else data[:6])
"""


def _probe_render(env_extra: dict) -> list[str]:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "DAY4_GRADING")}
    env.update(env_extra)
    env["MPLBACKEND"] = "Agg"
    proc = subprocess.run([sys.executable, "-c", _RENDER_PROBE], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.splitlines()


def test_render_degrades_to_one_line_without_a_gl_backend():
    out = _probe_render({"MUJOCO_GL": "glfw"})          # no display: glfw cannot make a context
    notes = [ln for ln in out if ln.startswith("(rendering")]
    assert len(notes) == 1 and "unavailable" in notes[0], out
    assert "shape None" in out and "side True" in out and "gif None" in out


def test_render_is_skipped_while_grading():
    out = _probe_render({"DAY4_GRADING": "1"})
    assert out[0] == "(rendering skipped while grading)" and "shape None" in out, out


def test_render_headless_with_egl_when_available():
    out = _probe_render({})                              # render.py chooses egl itself
    if any(ln.startswith("(rendering unavailable") for ln in out):
        pytest.skip("no EGL on this machine: " + out[0])
    assert "shape (48, 64, 3)" in out and "gif b'GIF89a'" in out, out


@pytest.mark.slow
def test_an_unfinished_release_notebook_runs_to_the_end_headless(tmp_path):
    """`jupyter nbconvert --execute` on a fresh student notebook stops nowhere: every cell that
    needs an unfinished exercise prints the one-line ⏳ message, the next self-check still runs."""
    import os

    from nbclient import NotebookClient

    nb = nbformat.read(ROOT / "notebooks" / "01_mj_rne.ipynb", as_version=4)
    env_backup = dict(os.environ)
    os.environ.update({"DAY4_OUTPUT_DIR": str(tmp_path), "MPLBACKEND": "Agg",
                       "PYTHONPATH": str(ROOT)})
    try:
        NotebookClient(nb, timeout=300, kernel_name="python3",
                       resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    finally:
        os.environ.clear()
        os.environ.update(env_backup)
    texts = ["".join(o.get("text", "") for o in c.get("outputs", [])) for c in nb.cells
             if c.cell_type == "code"]
    assert not any(o.get("output_type") == "error" for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
    pending = [t for t in texts if "⏳" in t]
    assert len(pending) >= 3, texts                      # the three self-checks at least
    assert "not implemented yet" in texts[-1] or "⏳" in texts[-1]   # it reached the last cell


PREDICTED = NAMES   # every notebook's Predict boxes have answer cells


@pytest.mark.parametrize("name", NAMES)
def test_predict_then_run(name):
    """Each notebook asks for hand estimates ("> **Predict.**"), and the answer is never in
    the prose nor in the same cell: the prompt is followed by an answer cell (tag
    ``prediction``, one ``my_prediction_<id> = …`` per box) and then by the nbval-checked
    reveal, which measures and prints the student's number beside the measured one."""
    from day4 import predictions

    cells = _nb(name).cells
    idx = [i for i, c in enumerate(cells) if c.cell_type == "markdown" and "**Predict.**" in c.source]
    assert len(idx) >= 2, f"{name}: {len(idx)} Predict prompts"
    for i in idx:
        assert i + 1 < len(cells) and cells[i + 1].cell_type == "code", f"{name}: cell {i}"
        if name not in PREDICTED:
            assert "nbval-check-output" in cells[i + 1].metadata.get("tags", []), \
                f"{name}: the measurement after the Predict prompt in cell {i} is not nbval-checked"
            continue
        answer, reveal = cells[i + 1], cells[i + 2]
        assert "prediction" in answer.metadata.get("tags", []), f"{name}: cell {i + 1} is no answer cell"
        ids = [pid for pid, _ in predictions.assignments_in(answer.source)]
        assert ids and len(answer.source.strip().splitlines()) == len(ids), \
            f"{name}: cell {i + 1} must hold only my_prediction_<id> = … lines"
        assert reveal.cell_type == "code" and "nbval-check-output" in reveal.metadata.get("tags", [])
        for pid in ids:
            assert f'predictions.reveal("{pid}", my_prediction_{pid},' in reveal.source, (name, pid)


@pytest.mark.parametrize("name", PREDICTED)
def test_the_released_answer_cells_give_nothing_away(name):
    """The release empties every answer (``my_prediction_<id> = ...``) and keeps its comment: the
    comment names the quantity and its unit, never the working — no equation, no arithmetic on
    numbers (that belongs to the solution's right-hand side, which the release removes)."""
    from grader.release import student_notebook

    seen = 0
    for c in student_notebook(_nb(name), name).cells:
        if "prediction" not in c.metadata.get("tags", []):
            continue
        for ln in c.source.splitlines():
            code, _, comment = ln.partition("#")
            assert code.split("=", 1)[1].strip() == "...", (name, ln)
            assert "=" not in comment and not re.search(r"\d\s*[-+*/×²]|[-+*/×]\s*\d", comment), (name, ln)
            seen += 1
    assert seen >= 2, name

@pytest.mark.parametrize("name", PREDICTED)
def test_prediction_boxes_match_the_catalogue(name):
    """Every answer cell's id is in grader.predictions (which the report and make check use),
    and every catalogue entry has its answer cell — in the solution, with a number."""
    from day4 import predictions
    from grader import predictions as G

    nb = _nb(name)
    written = predictions.extract(nb.cells)
    want = [p.id for p in G.catalog(name)]
    assert sorted(written) == sorted(want), (name, sorted(written), want)
    assert all(v is not None for v in written.values()), f"{name}: a solution prediction is not a number"
    tagged = [c for c in nb.cells if "prediction" in c.metadata.get("tags", [])]
    assert sum(len(list(predictions.assignments_in(c.source))) for c in tagged) == len(want)


@pytest.mark.parametrize("name", PREDICTED)
def test_the_reveal_prints_what_the_grader_reports(name):
    """The measured number each reveal printed (stored output, nbval-checked) is the one the
    grader's report carries for that box, at the printed precision."""
    from day4.predictions import _fmt
    from grader import predictions as G

    text = "\n".join(o.get("text", "") for c in _nb(name).cells if c.cell_type == "code"
                     for o in c.get("outputs", []) if o.get("output_type") == "stream")
    for p in G.catalog(name):
        label = re.escape(p.label)
        mt = re.search(label + r"\n  your prediction: [^\n]*\n  measured: +(\S+)", text)
        assert mt, f"{name}: no reveal output for {p.id}"
        assert mt.group(1) == _fmt(G.measured(name, p.id)), (p.id, mt.group(1), G.measured(name, p.id))


_BUDGET = re.compile(r"^#+ .*\((\d+) min(, optional)?\)\s*$", re.M)
_TOTAL = re.compile(r"\*\*Time:\*\* about (\d+) minutes")


@pytest.mark.parametrize("name", PREDICTED)
def test_time_budgets_add_up(name):
    """The first cell states the notebook's time; its sections' "(N min)" add up to it
    (optional sections, "(N min, optional)", are not counted)."""
    cells = _nb(name).cells
    total = _TOTAL.search(cells[0].source)
    assert total, f"{name}: the first cell states no time budget"
    parts = [(int(n), bool(opt)) for c in cells if c.cell_type == "markdown" for n, opt in _BUDGET.findall(c.source)]
    assert parts, f"{name}: no section has a time budget"
    assert sum(n for n, opt in parts if not opt) == int(total.group(1)), (name, parts)


def _names(src: str) -> tuple[set[str], set[str]]:
    """(names a cell binds at any level, names it reads) — comprehension variables excluded."""
    import ast

    tree = ast.parse(src)
    local = {n.id for c in ast.walk(tree) if isinstance(c, (ast.ListComp, ast.SetComp, ast.DictComp,
                                                             ast.GeneratorExp))
             for g in c.generators for n in ast.walk(g.target) if isinstance(n, ast.Name)}
    stores, loads = set(), set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Name):
            (stores if isinstance(n.ctx, ast.Store) else loads).add(n.id)
        elif isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            stores.add(n.name)
        elif isinstance(n, ast.alias):
            stores.add((n.asname or n.name).split(".")[0])
    return stores, loads - local


@pytest.mark.parametrize("name", NAMES)
def test_cells_skipped_while_grading_feed_nothing_graded(name):
    """`skip-when-graded` cells (experiments) are not run by the grader: no exercise, self-check,
    figure or metrics cell may be one, and no cell the grader runs may read a name whose last
    definition before it is in a skipped cell."""
    from grader.run import SKIP_TAG

    last: dict[str, int] = {}
    skipped = set()
    for i, c in enumerate(_code(_nb(name))):
        tags = c.metadata.get("tags", [])
        stores, loads = _names(c.source)
        if SKIP_TAG in tags:
            skipped.add(i)
            assert not ({"exercise", "selfcheck"} & set(tags)), f"{name}: cell {i} is graded"
            assert "savefig" not in c.source and "log_row" not in c.source, \
                f"{name}: cell {i} writes the figure or metrics but is skipped while grading"
        else:
            leaks = sorted(x for x in loads if last.get(x) in skipped)
            assert not leaks, f"{name}: cell {i} reads {leaks}, last set in a skipped cell"
        for x in stores:
            last[x] = i


def test_the_lab_skips_its_experiments_while_grading():
    from grader.run import SKIP_TAG

    tagged = [c for c in _code(_nb("03_gravity_comp_lab")) if SKIP_TAG in c.metadata.get("tags", [])]
    assert len(tagged) >= 5


def test_plots_warm_up_leaves_no_figure_and_no_file(tmp_path, monkeypatch):
    """The warm parent calls plots.warm_up() before forking kernels: a kernel must not see
    an open pyplot figure (figure numbers start at 1) nor any file it wrote."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from day4 import plots

    monkeypatch.chdir(tmp_path)
    before = plt.get_fignums()
    plots.warm_up()
    assert plt.get_fignums() == before
    assert list(tmp_path.iterdir()) == []


WORD_BUDGET = 9000   # the releases' markdown, all four notebooks (issue 19: "about 9,000")


def test_the_notebooks_fit_their_word_budget():
    """Reference material lives in docs/; the notebooks' markdown stays about 9,000 words."""
    from grader.release import student_notebook

    words = {n: sum(len(c.source.split()) for c in student_notebook(_nb(n), n).cells
                    if c.cell_type == "markdown") for n in NAMES}
    assert sum(words.values()) <= WORD_BUDGET, words


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_an_unfinished_release_shows_no_figure_but_the_renders(name, tmp_path):
    """Run as a student who has written nothing yet, with the inline backend: the only images
    are the robot renders (cells calling day4.render) — no empty axes, no stale figure (an
    earlier render's) shown as "the figure"."""
    import os

    from nbclient import NotebookClient

    from grader.release import student_notebook

    nb = student_notebook(_nb(name), name)
    env = {**os.environ, "MPLBACKEND": "module://matplotlib_inline.backend_inline",
           "DAY4_OUTPUT_DIR": str(tmp_path), "PYTHONPATH": str(ROOT)}
    env.pop("DAY4_GRADING", None)
    old = dict(os.environ)
    os.environ.update(env)
    try:
        NotebookClient(nb, timeout=600, allow_errors=True, kernel_name="python3",
                       resources={"metadata": {"path": str(tmp_path)}}).execute()
    finally:
        os.environ.clear()
        os.environ.update(old)
    shown = [c.source.splitlines()[0] for c in nb.cells if c.cell_type == "code"
             and "render." not in c.source
             and any("image/png" in o.get("data", {}) for o in c.get("outputs", []))]
    assert not shown, f"{name}: unfinished, these cells still show a figure: {shown}"
