"""01 — the equation of motion with ``mj_rne``: call and compare (runtime half).

Every student function receives ``d`` as it looks after you assign ``d.qpos``/``d.qvel``
yourself (``harness.unforwarded_data``): the state is new, everything computed from it
describes another (decoy) state. A function that forgets ``mj_forward`` returns values of
the decoy; ``alt["stale_*"]`` holds what such a function returns on the same input.
"""
from __future__ import annotations

import numpy as np

from .. import harness
from .base import Case, RuntimeCheck, Verdict, as_result, compare_arrays, tolerances

STALE = ("stale state: d.qpos/d.qvel were set but nothing was computed for them — call "
         "mujoco.mj_forward(m, d) first (your values are those of the previous state)")


RNE_STALE_VELOCITY = (
    "d.qvel was zeroed but the velocity stage was not recomputed: mj_rne reads the body "
    "velocities (cvel) of the old q̇, not d.qvel, so it returns neither g(q) nor the bias — "
    "on a scratch MjData, zero qvel and call mj_forward before mj_rne")


def data(case: Case):
    m = harness.fresh_model()
    return m, harness.unforwarded_data(m, case["q"], case["qd"])


# --- bias_forces ----------------------------------------------------------------

def _bias_call(fn, case: Case):
    m, d = data(case)
    return as_result(fn(m, d))


def _bias_compare(case: Case, exp, got, alt) -> Verdict:
    rtol, atol = tolerances()
    return compare_arrays(
        case, exp[0], got[0], what="bias C(q, q̇)q̇ + g(q)", unit="N·m", rtol=rtol, atol=atol,
        alt=alt, diagnoses=(
            ("stale_no_forward", STALE, "stale_qfrc_bias"),
            ("stale_no_forward", STALE, "stale_rne"),
            ("gravity_only_bias", "gravity only — the bias also holds the Coriolis/centrifugal "
             "term C(q, q̇)q̇; keep d.qvel as given", "gravity_only"),
        ),
    )


# --- gravity_forces -------------------------------------------------------------

def _grav_call(fn, case: Case):
    m, d = data(case)
    g = as_result(fn(m, d))
    return g + (d.qvel.copy(),)


def _grav_compare(case: Case, exp, got, alt) -> Verdict:
    rtol, atol = tolerances()
    v = compare_arrays(
        case, exp[0], got[0], what="gravity g(q)", unit="N·m", rtol=rtol, atol=atol,
        alt=alt, diagnoses=(
            ("velocity_kept", "the velocity is still in: that is the whole bias C(q, q̇)q̇ + "
             "g(q); gravity alone is the bias at q̇ = 0 — zero d.qvel (on a scratch MjData) "
             "first", "with_velocity"),
            ("stale_no_forward", STALE, "stale_rne"),
            ("stale_no_forward", STALE, "stale_qfrc_bias"),
            ("rne_stale_velocity", RNE_STALE_VELOCITY, "rne_stale_velocity"),
        ),
    )
    if not v.passed:
        return v
    qvel_after = got[1]
    if qvel_after.shape != exp[1].shape or not np.array_equal(qvel_after, exp[1]):
        dq = float(np.max(np.abs(qvel_after - exp[1]))) if qvel_after.shape == exp[1].shape else np.nan
        return Verdict(False, f"g(q) is right, but you changed d.qvel (max |Δq̇| {dq:.3g} rad/s) "
                              "— restore it or use a scratch MjData: the caller's state is not "
                              "yours to change", "qvel_changed")
    return v


# --- inverse_dynamics -----------------------------------------------------------

def _id_call(fn, case: Case):
    m, d = data(case)
    return as_result(fn(m, d, np.array(case["qdd"], float)))


def _id_compare(case: Case, exp, got, alt) -> Verdict:
    rtol, atol = tolerances()
    v = compare_arrays(
        case, exp[0], got[0], what="inverse dynamics τ", unit="N·m", rtol=rtol, atol=atol,
        alt=alt, diagnoses=(
            ("armature_forgotten", "armature forgotten: mj_rne(flg_acc=1) excludes it — add "
             "armature ⊙ q̈ (m.dof_armature * qacc)", "no_armature"),
            ("stale_no_forward", STALE, "stale"),
            ("qacc_overwritten", "d.qacc was set before mj_forward, which overwrites it with "
             "the forward-dynamics acceleration — set d.qacc after mj_forward",
             "qacc_overwritten"),
            ("damping_added", "joint damping added: it is a passive force MuJoCo applies on "
             "its own, not part of M q̈ + C q̇ + g", "damping_added"),
            ("velocity_terms_missing", "the velocity terms are missing: τ needs C(q, q̇)q̇ too "
             "— keep d.qvel as given", "no_velocity"),
        ),
    )
    if got[0].shape == exp[0].shape and np.all(np.isfinite(got[0])):
        # The reference τ is M(q) q̈ + C(q, q̇)q̇ + g(q): the residual is the difference.
        res = float(np.max(np.abs(exp[0] - got[0])))
        v = v.with_message(f"{v.message} EOM residual max |M q̈ + C q̇ + g − τ| = "
                           f"{res:.2g} N·m.")
    return v


CHECKS = (
    RuntimeCheck("rne_bias", "bias forces C(q, q̇)q̇ + g(q)", "bias_forces", 1,
                 _bias_call, _bias_compare),
    RuntimeCheck("gravity", "gravity g(q) alone, d.qvel untouched", "gravity_forces", 2,
                 _grav_call, _grav_compare),
    RuntimeCheck("inverse_dynamics", "inverse dynamics M q̈ + C q̇ + g, armature included",
                 "inverse_dynamics", 1, _id_call, _id_compare),
)
