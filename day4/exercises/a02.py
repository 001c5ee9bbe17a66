"""02 — the mass matrix M(q): call and compare (runtime half).

As in 01, each student function receives ``d`` with new qpos/qvel and stale derived
quantities (``harness.unforwarded_data``); ``alt["stale"]`` is what forgetting
``mj_forward`` gives on the same input.
"""
from __future__ import annotations

import numpy as np

from .a01 import STALE, data
from .base import Case, RuntimeCheck, Verdict, as_result, compare_arrays, tolerances


def _M_call(fn, case: Case):
    m, d = data(case)
    return as_result(fn(m, d))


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
    mistake = v.mistake or ("not_symmetric" if problems[0].startswith("not symmetric")
                            else "not_positive_definite")
    return Verdict(False, f"{v.message} Your matrix is {' and '.join(problems)}; a mass matrix "
                          "is symmetric positive definite.", mistake)


def _M_compare(case: Case, exp, got, alt) -> Verdict:
    rtol, atol = tolerances()
    v = compare_arrays(
        case, exp[0], got[0], what="mass matrix M(q)", unit="kg·m²", rtol=rtol, atol=atol,
        alt=alt, diagnoses=(
            ("stale_no_forward", STALE, "stale"),
            ("armature_removed", "armature removed: mj_fullM already includes armature on the "
             "diagonal, and so does the M of the equation of motion — return it as is",
             "no_armature"),
        ),
    )
    return _with_properties(v, got[0])


def _Mrne_compare(case: Case, exp, got, alt) -> Verdict:
    rtol, atol = tolerances()
    v = compare_arrays(
        case, exp[0], got[0], what="M(q) from mj_rne", unit="kg·m²", rtol=rtol, atol=atol,
        alt=alt, diagnoses=(
            ("armature_forgotten", "armature forgotten: mj_rne excludes it — add "
             "np.diag(m.dof_armature)", "no_armature"),
            ("gravity_kept", "gravity not subtracted: mj_rne(q̈ = e_i) is M e_i + g(q); "
             "subtract g(q) (mj_rne at q̈ = 0) from every column", "gravity_kept"),
            ("gravity_kept_armature_forgotten", "gravity not subtracted and armature forgotten",
             "gravity_kept_no_armature"),
            ("velocity_kept", "q̇ not zeroed: each column still holds C(q, q̇)q̇ — set "
             "d.qvel = 0 (on a scratch MjData) before calling mj_rne", "velocity_kept"),
            ("stale_no_forward", STALE, "stale"),
        ),
    )
    return _with_properties(v, got[0])


def _ke_compare(case: Case, exp, got, alt) -> Verdict:
    rtol, atol = tolerances()
    e = got[0].reshape(()) if got[0].size == 1 else got[0]
    return compare_arrays(
        case, exp[0], e, what="kinetic energy", unit="J", rtol=rtol, atol=atol,
        alt=alt, diagnoses=(
            ("half_missing", "the ½ is missing: T = ½ q̇ᵀ M q̇", "no_half"),
            ("armature_forgotten", "armature-free M (mj_rne's): the rotor inertia moves too — "
             "use mj_fullM's M", "no_armature"),
            ("stale_no_forward", STALE, "stale"),
            ("energy_disabled", "d.energy[1] is 0 or stale: enable m.opt.enableflags |= "
             "mjENBL_ENERGY and call mj_forward — or compute ½ q̇ᵀ M q̇ yourself",
             "energy_disabled"),
            ("potential_energy", "d.energy[0] is the potential energy; the kinetic one is "
             "d.energy[1]", "potential"),
        ),
    )


CHECKS = (
    RuntimeCheck("mass_matrix", "M(q) from mj_fullM (symmetric, positive definite)",
                 "mass_matrix", 1, _M_call, _M_compare),
    RuntimeCheck("mass_matrix_rne", "M(q) column by column from mj_rne",
                 "mass_matrix_from_rne", 1, _M_call, _Mrne_compare),
    RuntimeCheck("kinetic_energy", "kinetic energy ½ q̇ᵀ M q̇", "kinetic_energy", 1,
                 _M_call, _ke_compare),
)
