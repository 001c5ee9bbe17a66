"""The graded checks of 01_mj_rne and 02_mass_matrix: right answers pass, modelled mistakes
fail with the right diagnosis, and the notebooks match the exercises they are graded on.

The correct implementations are the solution notebooks' own exercise cells, so a broken
solution fails here too. Mistakes are small functions that make one error each.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mujoco
import nbformat
import numpy as np
import pytest

from day4 import selfcheck
from grader.checks import a01_mj_rne, a02_mass_matrix, registry
from grader.checks.base import FunctionCheck

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = {"01_mj_rne": a01_mj_rne, "02_mass_matrix": a02_mass_matrix}


def _notebook(name: str) -> nbformat.NotebookNode:
    return nbformat.read(ROOT / "solutions" / f"{name}.ipynb", as_version=4)


def _solutions(name: str) -> dict:
    """The functions defined by the notebook's exercise cells (its reference solutions)."""
    ns: dict = {"mujoco": mujoco, "np": np}
    for cell in _notebook(name).cells:
        if "exercise" in cell.metadata.get("tags", []):
            exec(compile(cell.source, f"{name}:exercise", "exec"), ns)
    return ns


SOL = {**_solutions("01_mj_rne"), **_solutions("02_mass_matrix")}


def grade(check_id: str, fn, seed: int = 12345, hidden: bool = True) -> list:
    """The grader's path for one check: hidden cases → call → expect → compare."""
    chk = registry.find(check_id)
    assert isinstance(chk, FunctionCheck)
    out = []
    for case in chk.cases(np.random.default_rng(seed), hidden):
        out.append(chk.compare(case, chk.expect(case), chk.call(fn, case)))
    return out


# --- correct implementations pass ------------------------------------------------

CHECK_FUNCTION = {
    "rne_bias": "bias_forces", "gravity": "gravity_forces",
    "inverse_dynamics": "inverse_dynamics", "mass_matrix": "mass_matrix",
    "mass_matrix_rne": "mass_matrix_from_rne", "kinetic_energy": "kinetic_energy",
}


@pytest.mark.parametrize("check_id", list(CHECK_FUNCTION))
@pytest.mark.parametrize("seed", [1, 2])
def test_solution_passes_hidden_cases(check_id, seed):
    verdicts = grade(check_id, SOL[CHECK_FUNCTION[check_id]], seed)
    assert verdicts and all(v.passed for v in verdicts), [v.message for v in verdicts]


@pytest.mark.parametrize("check_id", list(CHECK_FUNCTION))
def test_solution_passes_selfcheck(check_id, capsys):
    assert bool(selfcheck.check(check_id, SOL[CHECK_FUNCTION[check_id]])) is True
    assert capsys.readouterr().out.startswith("✓")


def test_alternative_correct_implementations_pass():
    """Other right answers: mj_rne instead of qfrc_bias; bias minus bias for the columns."""
    def bias_rne(m, d):
        mujoco.mj_forward(m, d)
        out = np.zeros(m.nv)
        mujoco.mj_rne(m, d, 0, out)
        return out

    def gravity_restore(m, d):
        qv = d.qvel.copy()
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)
        g = d.qfrc_bias.copy()
        d.qvel[:] = qv
        return g

    def id_fullM(m, d, qacc):
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        return M @ qacc + d.qfrc_bias

    def M_rne_with_velocity(m, d):  # columns rne(q, q̇, e_i) − rne(q, q̇, 0): C q̇ cancels
        mujoco.mj_forward(m, d)
        b = np.zeros(m.nv)
        mujoco.mj_rne(m, d, 0, b)
        cols = []
        for e in np.eye(m.nv):
            d.qacc[:] = e
            o = np.zeros(m.nv)
            mujoco.mj_rne(m, d, 1, o)
            cols.append(o - b)
        return np.column_stack(cols) + np.diag(m.dof_armature)

    def ke_energy(m, d):
        m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
        mujoco.mj_forward(m, d)
        return d.energy[1]

    for cid, fn in [("rne_bias", bias_rne), ("gravity", gravity_restore),
                    ("inverse_dynamics", id_fullM), ("mass_matrix_rne", M_rne_with_velocity),
                    ("kinetic_energy", ke_energy)]:
        vs = grade(cid, fn)
        assert all(v.passed for v in vs), (cid, [v.message for v in vs])


# --- modelled mistakes fail with the right diagnosis ------------------------------

def bias_no_forward(m, d):
    return d.qfrc_bias.copy()


def bias_rne_no_forward(m, d):
    out = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 0, out)
    return out


def bias_gravity_only(m, d):
    s = mujoco.MjData(m)
    s.qpos[:] = d.qpos
    mujoco.mj_forward(m, s)
    return s.qfrc_bias.copy()


def bias_negated(m, d):
    return -SOL["bias_forces"](m, d)


def gravity_changes_qvel(m, d):
    d.qvel[:] = 0
    mujoco.mj_forward(m, d)
    return d.qfrc_bias.copy()


def gravity_with_velocity(m, d):
    mujoco.mj_forward(m, d)
    return d.qfrc_bias.copy()


def gravity_no_forward(m, d):
    return d.qfrc_bias.copy()


def id_no_armature(m, d, qacc):
    mujoco.mj_forward(m, d)
    d.qacc[:] = qacc
    out = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 1, out)
    return out


def id_no_forward(m, d, qacc):
    d.qacc[:] = qacc
    out = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 1, out)
    return out + m.dof_armature * qacc


def id_qacc_before_forward(m, d, qacc):
    d.qacc[:] = qacc
    mujoco.mj_forward(m, d)
    out = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 1, out)
    return out + m.dof_armature * qacc


def id_negated(m, d, qacc):
    return -SOL["inverse_dynamics"](m, d, qacc)


def id_with_damping(m, d, qacc):
    return SOL["inverse_dynamics"](m, d, qacc) + m.dof_damping * d.qvel


def M_no_forward(m, d):
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


def M_armature_removed(m, d):
    return SOL["mass_matrix"](m, d) - np.diag(m.dof_armature)


def M_upper_triangle(m, d):
    return np.triu(SOL["mass_matrix"](m, d))


def M_negated(m, d):
    return -SOL["mass_matrix"](m, d)


def _rne_columns(m, d, *, zero_qvel=True, subtract_g=True, armature=True, forward=True):
    if forward:
        work = mujoco.MjData(m)
        work.qpos[:] = d.qpos
        mujoco.mj_forward(m, work)
    else:  # everything on the caller's d, never forwarded
        work = d
        d.qvel[:] = 0.0
    g = np.zeros(m.nv)
    mujoco.mj_rne(m, work, 0, g)
    if not zero_qvel:
        work.qvel[:] = d.qvel
        mujoco.mj_forward(m, work)
    cols = []
    for e in np.eye(m.nv):
        work.qacc[:] = e
        o = np.zeros(m.nv)
        mujoco.mj_rne(m, work, 1, o)
        cols.append(o - (g if subtract_g else 0.0))
    M = np.column_stack(cols)
    return M + np.diag(m.dof_armature) if armature else M


def Mrne_no_armature(m, d):
    return _rne_columns(m, d, armature=False)


def Mrne_gravity_kept(m, d):
    return _rne_columns(m, d, subtract_g=False)


def Mrne_qvel_kept(m, d):
    return _rne_columns(m, d, zero_qvel=False)


def Mrne_no_forward(m, d):
    return _rne_columns(m, d, forward=False)


def ke_no_half(m, d):
    return 2.0 * SOL["kinetic_energy"](m, d)


def ke_no_armature(m, d):
    qd = d.qvel.copy()
    return 0.5 * qd @ (SOL["mass_matrix"](m, d) - np.diag(m.dof_armature)) @ qd


def ke_no_forward(m, d):
    qd = d.qvel.copy()
    return 0.5 * qd @ M_no_forward(m, d) @ qd


def ke_energy_flag_off(m, d):
    mujoco.mj_forward(m, d)
    return d.energy[1]


def ke_potential(m, d):
    m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    mujoco.mj_forward(m, d)
    return d.energy[0]


MISTAKES = [
    ("rne_bias", bias_no_forward, "stale state"),
    ("rne_bias", bias_rne_no_forward, "stale state"),
    ("rne_bias", bias_gravity_only, "gravity only"),
    ("rne_bias", bias_negated, "sign is flipped"),
    ("gravity", gravity_changes_qvel, "you changed d.qvel"),
    ("gravity", gravity_with_velocity, "velocity is still in"),
    ("gravity", gravity_no_forward, "stale state"),
    ("inverse_dynamics", id_no_armature, "armature forgotten"),
    ("inverse_dynamics", id_no_forward, "stale state"),
    ("inverse_dynamics", id_qacc_before_forward, "set d.qacc after mj_forward"),
    ("inverse_dynamics", id_negated, "sign is flipped"),
    ("inverse_dynamics", id_with_damping, "joint damping added"),
    ("mass_matrix", M_no_forward, "stale state"),
    ("mass_matrix", M_armature_removed, "armature removed"),
    ("mass_matrix", M_upper_triangle, "not symmetric"),
    ("mass_matrix", M_negated, "sign is flipped"),
    ("mass_matrix_rne", Mrne_no_armature, "armature forgotten"),
    ("mass_matrix_rne", Mrne_gravity_kept, "gravity not subtracted"),
    ("mass_matrix_rne", Mrne_qvel_kept, "q̇ not zeroed"),
    ("mass_matrix_rne", Mrne_no_forward, "stale state"),
    ("kinetic_energy", ke_no_half, "½ is missing"),
    ("kinetic_energy", ke_no_armature, "armature-free"),
    ("kinetic_energy", ke_no_forward, "stale state"),
    ("kinetic_energy", ke_energy_flag_off, "d.energy[1] is 0"),
    ("kinetic_energy", ke_potential, "potential energy"),
]


@pytest.mark.parametrize("check_id,fn,diagnosis", MISTAKES, ids=[f.__name__ for _, f, _ in MISTAKES])
def test_mistake_fails_with_diagnosis(check_id, fn, diagnosis):
    verdicts = grade(check_id, fn)
    failed = [v for v in verdicts if not v.passed]
    assert failed, f"{fn.__name__} passed {check_id}"
    # Every failing case names the mistake (case 0, Q_HOME, may be blind to some mistakes).
    for v in failed:
        assert diagnosis in v.message, v.message


def test_not_symmetric_and_not_pd_are_named():
    chk = registry.find("mass_matrix")
    case = chk.cases(np.random.default_rng(0), False)[0]
    exp = chk.expect(case)
    M = exp[0].copy()
    M[0, 1] += 0.5
    assert "not symmetric" in chk.compare(case, exp, (M,)).message
    bad = exp[0] - 2.0 * np.eye(M.shape[0])
    msg = chk.compare(case, exp, (bad,)).message
    assert "not positive definite" in msg and "not symmetric" not in msg


def test_inverse_dynamics_reports_eom_residual():
    vs = grade("inverse_dynamics", id_no_armature)
    assert all("EOM residual" in v.message for v in vs)
    vs = grade("inverse_dynamics", SOL["inverse_dynamics"])
    assert all("EOM residual" in v.message and v.passed for v in vs)


@pytest.mark.parametrize("check_id", list(CHECK_FUNCTION))
def test_not_implemented_says_so(check_id):
    def todo(*_):
        raise NotImplementedError(CHECK_FUNCTION[check_id])

    verdicts = selfcheck.run(registry.find(check_id), todo)
    assert len(verdicts) == 1 and not verdicts[0].passed
    assert "not implemented yet" in verdicts[0].message


@pytest.mark.parametrize("check_id", list(CHECK_FUNCTION))
def test_wrong_kind_of_value_is_reported(check_id):
    verdicts = selfcheck.run(registry.find(check_id), lambda *_: None)
    assert verdicts and all("forget `return`" in v.message for v in verdicts)


# --- the checks' shape: cases, points, imports ------------------------------------

@pytest.mark.parametrize("check_id", list(CHECK_FUNCTION))
def test_cases_are_json_safe_and_sized(check_id):
    chk = registry.find(check_id)
    hidden = chk.cases(np.random.default_rng(3), True)
    shown = chk.cases(np.random.default_rng(0), False)
    assert 3 <= len(hidden) <= 5 and 2 <= len(shown) <= 3
    json.dumps(hidden)
    home = list(map(float, a01_mj_rne.manifest.lab().q_home)) + [0.0, 0.0]
    assert shown[0]["q"] == home and hidden[0]["q"] == home  # the default case is Q_HOME
    # Hidden cases differ between seeds (a per-submission seed changes them).
    other = chk.cases(np.random.default_rng(4), True)
    assert hidden[1]["q"] != other[1]["q"]
    assert chk.points in (2, 3)


def test_check_modules_do_not_import_reference():
    code = ("import sys, grader.checks.a01_mj_rne, grader.checks.a02_mass_matrix; "
            "sys.exit(int('grader.reference' in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert r.returncode == 0, r.stderr or "a check module imported grader.reference"


def test_call_never_reaches_reference():
    """The kernel side (cases + call) runs without grader.reference."""
    code = (
        "import sys, numpy as np, mujoco\n"
        "from grader.checks import registry\n"
        "def f(m, d, *a):\n"
        "    mujoco.mj_forward(m, d); return d.qfrc_bias.copy()\n"
        "for cid in ('rne_bias','gravity','inverse_dynamics','mass_matrix','mass_matrix_rne'):\n"
        "    c = registry.find(cid)\n"
        "    for case in c.cases(np.random.default_rng(0), True): c.call(f, case)\n"
        "sys.exit(int('grader.reference' in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert r.returncode == 0, r.stderr or "call() imported grader.reference"


# --- the notebooks match their exercises -----------------------------------------

@pytest.mark.parametrize("name", list(NOTEBOOKS))
def test_first_cell_lists_every_exercise(name):
    nb = _notebook(name)
    first = nb.cells[0]
    assert first.cell_type == "markdown"
    for ex in NOTEBOOKS[name].EXERCISES:
        assert ex.signature in first.source, ex.signature
    assert nb.metadata["day4"]["assignment"] == name == NOTEBOOKS[name].ASSIGNMENT.name
    assert nb.metadata["kernelspec"]["name"] == "python3"


@pytest.mark.parametrize("name", list(NOTEBOOKS))
def test_exercise_cells_and_selfchecks(name):
    nb = _notebook(name)
    mod = NOTEBOOKS[name]
    by_function = {c.function: c.id for c in mod.CHECKS}
    cells = nb.cells
    exercises = [i for i, c in enumerate(cells) if "exercise" in c.metadata.get("tags", [])]
    assert len(exercises) == len(mod.EXERCISES)
    for i, ex in zip(exercises, mod.EXERCISES):
        src = cells[i].source
        assert f"def {ex.name}(" in src
        assert "    ### BEGIN SOLUTION" in src and "    ### END SOLUTION" in src
        nxt = cells[i + 1]
        assert "selfcheck" in nxt.metadata.get("tags", [])
        assert nxt.source.strip() == f'check("{by_function[ex.name]}", {ex.name})'


@pytest.mark.parametrize("name", list(NOTEBOOKS))
def test_notebook_conventions(name):
    nb = _notebook(name)
    code_cells = [c for c in nb.cells if c.cell_type == "code"]
    setup = code_cells[0].source
    for line in ("from day4.selfcheck import check", "m, d = model.load()",
                 "print(model.describe())"):
        assert line in setup
    for c in code_cells:
        assert "grader.reference" not in c.source and "import reference" not in c.source
        for line in c.source.splitlines():
            assert not line.lstrip().startswith(("%", "!")), line
    assert "## Common failures" in nb.cells[-1].source
    # executed, outputs stored, no errors
    assert all(c.get("execution_count") for c in code_cells)
    for c in code_cells:
        assert not any(o.get("output_type") == "error" for o in c.outputs), c.source[:60]
        if "nbval-check-output" in c.metadata.get("tags", []):
            assert c.outputs, "a compared cell must have output"
