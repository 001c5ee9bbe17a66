"""01 — the equation of motion with ``mj_rne``: exercises and checks.

Every student function receives ``d`` as it looks after you assign ``d.qpos``/``d.qvel``
yourself (``harness.unforwarded_data``): the state is new, everything computed from it
describes another (decoy) state. A function that forgets ``mj_forward`` returns values of
the decoy; the diagnoses below recognise that by running the same mistake on the same input.
"""
from __future__ import annotations

import mujoco
import numpy as np

from day4 import harness, manifest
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

NAME = "01_mj_rne"
QD_SCALE = 2.0    # rad/s: hidden and self-check velocities are uniform in ±QD_SCALE
QDD_SCALE = 5.0   # rad/s²

EXERCISES = (
    Exercise(
        "bias_forces",
        "bias_forces(m: MjModel, d: MjData) -> np.ndarray  # (nv,) N·m",
        "C(q, q̇)q̇ + g(q) at d.qpos, d.qvel (mj_rne with flg_acc = 0, or qfrc_bias). d.qpos "
        "and d.qvel are set but nothing has been computed for them yet.",
    ),
    Exercise(
        "gravity_forces",
        "gravity_forces(m: MjModel, d: MjData) -> np.ndarray  # (nv,) N·m",
        "g(q) alone at d.qpos, whatever d.qvel is; d.qvel must be the same after the call.",
    ),
    Exercise(
        "inverse_dynamics",
        "inverse_dynamics(m: MjModel, d: MjData, qacc: np.ndarray) -> np.ndarray  # (nv,) N·m",
        "τ = M(q) q̈ + C(q, q̇)q̇ + g(q) at d.qpos, d.qvel for q̈ = qacc (rad/s²), "
        "armature included (mj_rne with flg_acc = 1 leaves it out).",
    ),
)


# --- inputs -------------------------------------------------------------------

def _home() -> list[float]:
    """The seed's Q_HOME with the fingers closed (q = 0 on both slides)."""
    return list(map(float, manifest.lab().q_home)) + [0.0, 0.0]


def _cases(with_qdd: bool, default_qd: float):
    """Default case at Q_HOME (q̇ = default_qd on every dof), then random in-range states."""
    def cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
        nv = len(_home())
        first: Case = {"q": _home(), "qd": [default_qd] * nv}
        out = [first]
        for _ in range(4 if hidden else 2):
            out.append({"q": harness.random_q(rng), "qd": harness.random_vec(rng, nv, QD_SCALE)})
        if with_qdd:
            for c in out:
                c["qdd"] = harness.random_vec(rng, nv, QDD_SCALE)
        return out
    return cases


def _data(case: Case) -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = harness.fresh_model()
    return m, harness.unforwarded_data(m, case["q"], case["qd"])


def _run_mistake(mistake, case: Case) -> np.ndarray:
    """What a mistaken implementation returns on the same input the student's got."""
    m, d = _data(case)
    args = (np.array(case["qdd"]),) if "qdd" in case else ()
    return np.asarray(mistake(m, d, *args), float)


# --- likely mistakes (run like student code, on the same inputs) ---------------

def _bias_no_forward(m, d, *_):
    """qfrc_bias read without mj_forward: the decoy state's bias."""
    return d.qfrc_bias.copy()


def _rne_no_forward(m, d, *_):
    """mj_rne without mj_forward: stale positions/velocities of the decoy, new qvel."""
    out = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 0, out)
    return out


def _gravity_no_forward(m, d, *_):
    """q̇ zeroed, then mj_rne without mj_forward."""
    d.qvel[:] = 0.0
    return _rne_no_forward(m, d)


def _id_no_forward(m, d, qacc):
    """Inverse dynamics with armature, but no mj_forward first."""
    d.qacc[:] = qacc
    out = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 1, out)
    return out + m.dof_armature * qacc


def _id_qacc_before_forward(m, d, qacc):
    """d.qacc set, then mj_forward (which overwrites it), then mj_rne."""
    d.qacc[:] = qacc
    mujoco.mj_forward(m, d)
    out = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 1, out)
    return out + m.dof_armature * qacc


STALE = ("stale state: d.qpos/d.qvel were set but nothing was computed for them — call "
         "mujoco.mj_forward(m, d) first (your values are those of the previous state)")


# --- bias_forces ----------------------------------------------------------------

def _bias_call(fn, case: Case):
    m, d = _data(case)
    return as_result(fn(m, d))


def _bias_expect(case: Case):
    from .. import reference as R

    return (R.bias(harness.fresh_model(), case["q"], case["qd"]),)


def _bias_compare(case: Case, exp, got) -> Verdict:
    from .. import reference as R

    rtol, atol = tolerances()
    m = harness.fresh_model()
    return compare_arrays(
        case, exp[0], got[0], what="bias C(q, q̇)q̇ + g(q)", unit="N·m", rtol=rtol, atol=atol,
        diagnoses=(
            (STALE, lambda c: _run_mistake(_bias_no_forward, c)),
            (STALE, lambda c: _run_mistake(_rne_no_forward, c)),
            ("gravity only — the bias also holds the Coriolis/centrifugal term C(q, q̇)q̇; "
             "keep d.qvel as given", lambda c: R.gravity(m, c["q"])),
        ),
    )


# --- gravity_forces -------------------------------------------------------------

def _grav_call(fn, case: Case):
    m, d = _data(case)
    g = as_result(fn(m, d))
    return g + (d.qvel.copy(),)


def _grav_expect(case: Case):
    from .. import reference as R

    return (R.gravity(harness.fresh_model(), case["q"]), np.array(case["qd"], float))


def _grav_compare(case: Case, exp, got) -> Verdict:
    from .. import reference as R

    rtol, atol = tolerances()
    m = harness.fresh_model()
    v = compare_arrays(
        case, exp[0], got[0], what="gravity g(q)", unit="N·m", rtol=rtol, atol=atol,
        diagnoses=(
            ("the velocity is still in: that is the whole bias C(q, q̇)q̇ + g(q); gravity "
             "alone is the bias at q̇ = 0 — zero d.qvel (on a scratch MjData) first",
             lambda c: R.bias(m, c["q"], c["qd"])),
            (STALE, lambda c: _run_mistake(_gravity_no_forward, c)),
            (STALE, lambda c: _run_mistake(_bias_no_forward, c)),
        ),
    )
    if not v.passed:
        return v
    qvel_after = got[1]
    if qvel_after.shape != exp[1].shape or not np.array_equal(qvel_after, exp[1]):
        dq = float(np.max(np.abs(qvel_after - exp[1]))) if qvel_after.shape == exp[1].shape else np.nan
        return Verdict(False, f"g(q) is right, but you changed d.qvel (max |Δq̇| {dq:.3g} rad/s) "
                              "— restore it or use a scratch MjData: the caller's state is not "
                              "yours to change")
    return v


# --- inverse_dynamics -----------------------------------------------------------

def _id_call(fn, case: Case):
    m, d = _data(case)
    return as_result(fn(m, d, np.array(case["qdd"], float)))


def _id_expect(case: Case):
    from .. import reference as R

    return (R.inverse_dynamics(harness.fresh_model(), case["q"], case["qd"], case["qdd"]),)


def eom_residual(case: Case, tau: np.ndarray) -> float:
    """max |M(q) q̈ + C(q, q̇)q̇ + g(q) − τ| (N·m) with the reference M and bias."""
    from .. import reference as R

    m = harness.fresh_model()
    q, qd, qdd = case["q"], case["qd"], np.array(case["qdd"], float)
    return float(np.max(np.abs(R.mass_matrix(m, q) @ qdd + R.bias(m, q, qd) - tau)))


def _id_compare(case: Case, exp, got) -> Verdict:
    from .. import reference as R

    rtol, atol = tolerances()
    m = harness.fresh_model()
    v = compare_arrays(
        case, exp[0], got[0], what="inverse dynamics τ", unit="N·m", rtol=rtol, atol=atol,
        diagnoses=(
            ("armature forgotten: mj_rne(flg_acc=1) excludes it — add armature ⊙ q̈ "
             "(m.dof_armature * qacc)",
             lambda c: R.rne(m, c["q"], c["qd"], c["qdd"])),
            (STALE, lambda c: _run_mistake(_id_no_forward, c)),
            ("d.qacc was set before mj_forward, which overwrites it with the forward-dynamics "
             "acceleration — set d.qacc after mj_forward",
             lambda c: _run_mistake(_id_qacc_before_forward, c)),
            ("joint damping added: it is a passive force MuJoCo applies on its own, not part "
             "of M q̈ + C q̇ + g",
             lambda c: exp[0] + m.dof_damping * np.array(c["qd"])),
            ("the velocity terms are missing: τ needs C(q, q̇)q̇ too — keep d.qvel as given",
             lambda c: R.inverse_dynamics(m, c["q"], np.zeros(m.nv), c["qdd"])),
        ),
    )
    if got[0].shape == exp[0].shape and np.all(np.isfinite(got[0])):
        v = Verdict(v.passed, f"{v.message} EOM residual max |M q̈ + C q̇ + g − τ| = "
                              f"{eom_residual(case, got[0]):.2g} N·m.")
    return v


CHECKS = (
    FunctionCheck("rne_bias", "bias forces C(q, q̇)q̇ + g(q)", 3,
                  "bias_forces", _cases(False, 0.0), _bias_call, _bias_expect, _bias_compare),
    FunctionCheck("gravity", "gravity g(q) alone, d.qvel untouched", 2,
                  "gravity_forces", _cases(False, 1.0), _grav_call, _grav_expect, _grav_compare),
    FunctionCheck("inverse_dynamics", "inverse dynamics M q̈ + C q̇ + g, armature included", 3,
                  "inverse_dynamics", _cases(True, 0.5), _id_call, _id_expect, _id_compare),
)

ASSIGNMENT = Assignment(NAME, "The equation of motion with mj_rne", EXERCISES, CHECKS)
