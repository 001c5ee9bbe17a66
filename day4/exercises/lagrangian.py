"""The Euler–Lagrange side of 01 and 02, and the task space of 02: call and compare.

01: ``potential_energy`` (V(q)) and ``gravity_from_potential`` (g = ∂V/∂q); 02:
``coriolis_matrix`` (C(q, q̇) from the Christoffel symbols of M) and ``task_space_inertia``
(the hand's apparent mass Λ). As in 01 and 02, ``d`` arrives with a new state and stale
derived quantities (``harness.unforwarded_data``).

Finite differences have a truncation error, so ∂V/∂q and C are compared with ``fd_rtol``
of the reference's own size (``environment.toml``), not with the exact-arithmetic ``rtol``.
"""
from __future__ import annotations

import numpy as np

from .a01 import STALE, data
from .base import Case, RuntimeCheck, Verdict, as_result, compare_arrays, tolerances


def fd_tolerance(reference: np.ndarray) -> float:
    """``fd_rtol`` × max |reference| + ``atol``: a finite-difference result's allowance."""
    from day4 import manifest

    th = manifest.thresholds()
    return th["fd_rtol"] * float(np.max(np.abs(reference))) + th["atol"]


def _unchanged(what: str, before: np.ndarray, after: np.ndarray, v: Verdict, mistake: str) -> Verdict:
    if not v.passed:
        return v
    if after.shape != before.shape or not np.array_equal(after, before):
        dq = float(np.max(np.abs(after - before))) if after.shape == before.shape else np.nan
        return Verdict(False, f"the result is right, but you left {what} changed (max |Δ| {dq:.3g}) "
                              f"— restore it, or perturb a scratch MjData: the caller's state is "
                              f"not yours to change", mistake)
    return v


# --- potential_energy (01) -------------------------------------------------------

def _V_call(fn, case: Case):
    m, d = data(case)
    return as_result(fn(m, d))


def _V_compare(case: Case, exp, got, alt) -> Verdict:
    rtol, atol = tolerances()
    e = got[0].reshape(()) if got[0].size == 1 else got[0]
    return compare_arrays(
        case, exp[0], e, what="potential energy V(q)", unit="J", rtol=rtol, atol=atol, alt=alt,
        diagnoses=(
            ("stale_no_forward", STALE.replace("mujoco.mj_forward(m, d)", "mujoco.mj_forward(m, d) (or mj_kinematics)"),
             "stale"),
            ("body_origins", "body origins used (d.xpos): a body's weight acts at its centre of mass, d.xipos",
             "body_origins"),
            ("links_only", "the hand and the fingers are missing: V sums every body that has mass", "links_only"),
        ),
    )


# --- gravity_from_potential (01) --------------------------------------------------

def _gV_call(fn, case: Case):
    m, d = data(case)
    g = as_result(fn(m, d))
    return g + (d.qpos.copy(),)


def _gV_compare(case: Case, exp, got, alt) -> Verdict:
    _, atol = tolerances()
    v = compare_arrays(
        case, exp[0], got[0], what="g(q) = ∂V/∂q", unit="N·m", rtol=0.0,
        atol=fd_tolerance(exp[0]), alt=alt, diagnoses=(
            ("potential_constant", "V never changed: after moving d.qpos, recompute the positions (mj_kinematics or "
             "mj_forward) before reading V again", "constant_V"),
            ("central_difference_twice", "the central difference divides by 2h, not h", "twice"),
                    ),
    )
    return _unchanged("d.qpos", np.asarray(exp[1]), np.asarray(got[1]), v, "qpos_changed")


# --- coriolis_matrix (02) ---------------------------------------------------------

def _C_call(fn, case: Case):
    m, d = data(case)
    c = as_result(fn(m, d))
    return c + (d.qpos.copy(), d.qvel.copy())


def _C_compare(case: Case, exp, got, alt) -> Verdict:
    v = compare_arrays(
        case, exp[0], got[0], what="C(q, q̇)", unit="N·m·s/rad", rtol=0.0,
        atol=fd_tolerance(exp[0]), alt=alt, diagnoses=(
            ("mdot_for_c", "that is Ṁ itself: C q̇ = Ṁ q̇ − ½ q̇ᵀ(∂M/∂q)q̇, so C takes the Christoffel "
             "combination of the derivatives, not ∂M/∂q_k q̇_k alone", "mdot"),
            ("half_mdot_for_c", "that is ½ Ṁ: it makes Ṁ − 2C zero, but C q̇ is then not the Coriolis/centrifugal "
             "force — use c_ijk = ½(∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i)", "half_mdot"),
            ("c_transposed", "the matrix is transposed: C_ij = Σ_k c_ijk q̇_k, row i is joint i's torque",
             "transposed"),
            ("christoffel_wrong_index", "q̇ contracted with the wrong index: C_ij = Σ_k c_ijk q̇_k sums over the third "
             "index (c_ijk is symmetric in j and k, not in i)", "first_index"),
            ("christoffel_half_missing", "the ½ of the Christoffel symbols is missing", "no_half"),
            ("christoffel_sign", "the third derivative's sign: it is − ∂M_jk/∂q_i", "last_sign"),
        ),
    )
    v = _unchanged("d.qpos", np.asarray(exp[1]), np.asarray(got[1]), v, "qpos_changed")
    return _unchanged("d.qvel", np.asarray(exp[2]), np.asarray(got[2]), v, "qvel_changed")


# --- task_space_inertia (02) ------------------------------------------------------

def _L_call(fn, case: Case):
    m, d = data(case)
    return as_result(fn(m, d))


def _L_compare(case: Case, exp, got, alt) -> Verdict:
    rtol, atol = tolerances()
    if got[0].shape == (6, 6):
        return Verdict(False, "Λ: expected the 3 × 3 linear part (the hand's centre of mass "
                              "pushed, not twisted), got 6 × 6", "wrong_shape")
    return compare_arrays(
        case, exp[0], got[0], what="Λ(q)", unit="kg", rtol=rtol, atol=atol, alt=alt,
        diagnoses=(
            ("stale_no_forward", STALE, "stale"),
            ("lambda_not_inverted", "that is J M⁻¹ Jᵀ, the hand's inverse inertia (its mobility): Λ is its inverse",
             "mobility"),
            ("lambda_m_not_inverted", "M enters inverted: Λ = (J M⁻¹ Jᵀ)⁻¹, not J M Jᵀ", "jmjt"),
            ("lambda_mass_missing", "M is missing: (J Jᵀ)⁻¹ only says how the joints move the hand, not how heavy it "
             "is", "no_mass"),
            ("point_frame_origin", "the point is the hand's frame origin (d.xpos): the push acts at its centre of "
             "mass, d.xipos", "origin"),
            ("fingers_included", "the finger slides are included: the contract holds them still (the 7 arm joints, "
             "M[:7, :7] and J[:, :7])", "with_fingers"),
            ("armature_forgotten", "the armature is missing from M (mj_rne's columns lack it): use the mass matrix "
             "with armature", "no_armature"),
        ),
    )


CHECKS = (
    RuntimeCheck("potential", "potential energy V(q)", "potential_energy", 1, _V_call, _V_compare),
    RuntimeCheck("gravity_from_V", "gravity g(q) = ∂V/∂q from the potential", "gravity_from_potential", 2,
                 _gV_call, _gV_compare),
    RuntimeCheck("coriolis_matrix", "C(q, q̇) from the Christoffel symbols of M", "coriolis_matrix", 3,
                 _C_call, _C_compare),
    RuntimeCheck("task_inertia", "the hand's apparent mass Λ = (J M⁻¹ Jᵀ)⁻¹", "task_space_inertia", 1,
                 _L_call, _L_compare),
)
