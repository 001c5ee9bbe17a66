"""02 — the mass matrix M(q): exercises and checks.

As in 01, each student function receives ``d`` with new qpos/qvel and stale derived
quantities (``harness.unforwarded_data``); forgetting ``mj_forward`` gives the decoy
state's mass matrix, which the diagnoses recognise.
"""
from __future__ import annotations

import mujoco
import numpy as np

from day4 import harness
from .a01_mj_rne import QD_SCALE, STALE, _home
from .base import (
    Assignment,
    Case,
    Exercise,
    FunctionCheck,
    Verdict,
    as_result,
    compare_arrays,
    tolerances,
)

NAME = "02_mass_matrix"

EXERCISES = (
    Exercise(
        "mass_matrix",
        "mass_matrix(m: MjModel, d: MjData) -> np.ndarray  # (nv, nv) kg·m² (kg on the finger slides)",
        "M(q) at d.qpos from mj_fullM(m, d, M), armature included. d.qpos is set but nothing "
        "has been computed for it yet.",
    ),
    Exercise(
        "mass_matrix_from_rne",
        "mass_matrix_from_rne(m: MjModel, d: MjData) -> np.ndarray  # (nv, nv)",
        "M(q) column by column: M e_i = mj_rne(q, q̇ = 0, q̈ = e_i) − g(q), plus "
        "diag(armature) (mj_rne leaves armature out).",
    ),
    Exercise(
        "kinetic_energy",
        "kinetic_energy(m: MjModel, d: MjData) -> float  # J",
        "½ q̇ᵀ M(q) q̇ at d.qpos, d.qvel.",
    ),
)


# --- inputs -------------------------------------------------------------------

def _cases(default_qd: float):
    def cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
        nv = len(_home())
        out: list[Case] = [{"q": _home(), "qd": [default_qd] * nv}]
        for _ in range(3 if hidden else 1):
            out.append({"q": harness.random_q(rng), "qd": harness.random_vec(rng, nv, QD_SCALE)})
        return out
    return cases


def _data(case: Case) -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = harness.fresh_model()
    return m, harness.unforwarded_data(m, case["q"], case["qd"])


def _run_mistake(mistake, case: Case):
    m, d = _data(case)
    return np.asarray(mistake(m, d), float)


# --- likely mistakes (run like student code, on the same inputs) ---------------

def _fullM_no_forward(m, d):
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


def _rne_cols_no_forward(m, d):
    """The unit-vector method without mj_forward: stale positions of the decoy state."""
    d.qvel[:] = 0.0
    g = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 0, g)
    cols = []
    for e in np.eye(m.nv):
        d.qacc[:] = e
        out = np.zeros(m.nv)
        mujoco.mj_rne(m, d, 1, out)
        cols.append(out - g)
    return np.column_stack(cols) + np.diag(m.dof_armature)


def _ke_no_forward(m, d):
    qd = d.qvel.copy()
    return 0.5 * qd @ _fullM_no_forward(m, d) @ qd


# --- mass_matrix ----------------------------------------------------------------

def _M_call(fn, case: Case):
    m, d = _data(case)
    return as_result(fn(m, d))


def _M_expect(case: Case):
    from .. import reference as R

    return (R.mass_matrix(harness.fresh_model(), case["q"]),)


def matrix_properties(M: np.ndarray, rtol: float = 1e-9) -> list[str]:
    """What a mass matrix must be and ``M`` is not: [] when symmetric positive definite."""
    M = np.asarray(M, float)
    if M.ndim != 2 or M.shape[0] != M.shape[1] or not np.all(np.isfinite(M)):
        return []
    problems = []
    scale = max(float(np.max(np.abs(M))), 1e-300)
    asym = float(np.max(np.abs(M - M.T)))
    if asym > rtol * scale:
        problems.append(f"not symmetric (max |M − Mᵀ| = {asym:.3g})")
    lam = float(np.min(np.linalg.eigvalsh(0.5 * (M + M.T))))
    if lam <= 0.0:
        problems.append(f"not positive definite (smallest eigenvalue of the symmetric part "
                        f"{lam:.3g})")
    return problems


def _with_properties(v: Verdict, got: np.ndarray) -> Verdict:
    problems = matrix_properties(got)
    if v.passed or not problems:
        return v
    return Verdict(False, f"{v.message} Your matrix is {' and '.join(problems)}; a mass matrix "
                          "is symmetric positive definite.")


def _M_compare(case: Case, exp, got) -> Verdict:
    rtol, atol = tolerances()
    m = harness.fresh_model()
    v = compare_arrays(
        case, exp[0], got[0], what="mass matrix M(q)", unit="kg·m²", rtol=rtol, atol=atol,
        diagnoses=(
            (STALE, lambda c: _run_mistake(_fullM_no_forward, c)),
            ("armature removed: mj_fullM already includes armature on the diagonal, and so "
             "does the M of the equation of motion — return it as is",
             lambda c: exp[0] - np.diag(m.dof_armature)),
        ),
    )
    return _with_properties(v, got[0])


# --- mass_matrix_from_rne -------------------------------------------------------

def _Mrne_compare(case: Case, exp, got) -> Verdict:
    from .. import reference as R

    rtol, atol = tolerances()
    m = harness.fresh_model()
    q, qd = case["q"], case["qd"]
    arm = np.diag(m.dof_armature)
    g = lambda: R.gravity(m, q)  # noqa: E731
    v = compare_arrays(
        case, exp[0], got[0], what="M(q) from mj_rne", unit="kg·m²", rtol=rtol, atol=atol,
        diagnoses=(
            ("armature forgotten: mj_rne excludes it — add np.diag(m.dof_armature)",
             lambda c: exp[0] - arm),
            ("gravity not subtracted: mj_rne(q̈ = e_i) is M e_i + g(q); subtract g(q) "
             "(mj_rne at q̈ = 0) from every column",
             lambda c: exp[0] + g()[:, None]),
            ("gravity not subtracted and armature forgotten",
             lambda c: exp[0] - arm + g()[:, None]),
            ("q̇ not zeroed: each column still holds C(q, q̇)q̇ — set d.qvel = 0 (on a "
             "scratch MjData) before calling mj_rne",
             lambda c: exp[0] + (R.bias(m, q, qd) - g())[:, None]),
            (STALE, lambda c: _run_mistake(_rne_cols_no_forward, c)),
        ),
    )
    return _with_properties(v, got[0])


# --- kinetic_energy -------------------------------------------------------------

def _ke_call(fn, case: Case):
    m, d = _data(case)
    return as_result(fn(m, d))


def _ke_expect(case: Case):
    from .. import reference as R

    return (np.asarray(R.kinetic_energy(harness.fresh_model(), case["q"], case["qd"])),)


def _ke_compare(case: Case, exp, got) -> Verdict:
    from .. import reference as R

    rtol, atol = tolerances()
    m = harness.fresh_model()
    qd = np.array(case["qd"], float)
    e = got[0].reshape(()) if got[0].size == 1 else got[0]
    return compare_arrays(
        case, exp[0], e, what="kinetic energy", unit="J", rtol=rtol, atol=atol,
        diagnoses=(
            ("the ½ is missing: T = ½ q̇ᵀ M q̇", lambda c: 2.0 * exp[0]),
            ("armature-free M (mj_rne's): the rotor inertia moves too — use mj_fullM's M",
             lambda c: exp[0] - 0.5 * float(qd @ (m.dof_armature * qd))),
            (STALE, lambda c: _run_mistake(_ke_no_forward, c)),
            ("d.energy[1] is 0 or stale: enable m.opt.enableflags |= mjENBL_ENERGY and "
             "call mj_forward — or compute ½ q̇ᵀ M q̇ yourself",
             lambda c: np.asarray(0.0)),
            ("d.energy[0] is the potential energy; the kinetic one is d.energy[1]",
             lambda c: _potential(c)),
        ),
    )


def _potential(case: Case) -> np.ndarray:
    m = harness.fresh_model()
    m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = case["q"], case["qd"]
    mujoco.mj_forward(m, d)
    return np.asarray(d.energy[0])


CHECKS = (
    FunctionCheck("mass_matrix", "M(q) from mj_fullM (symmetric, positive definite)", 3,
                  "mass_matrix", _cases(0.0), _M_call, _M_expect, _M_compare),
    FunctionCheck("mass_matrix_rne", "M(q) column by column from mj_rne", 3,
                  "mass_matrix_from_rne", _cases(1.0), _M_call, _M_expect, _Mrne_compare),
    FunctionCheck("kinetic_energy", "kinetic energy ½ q̇ᵀ M q̇", 2,
                  "kinetic_energy", _cases(1.0), _ke_call, _ke_expect, _ke_compare),
)

ASSIGNMENT = Assignment(NAME, "The mass matrix M(q)", EXERCISES, CHECKS)
