"""03 — estimating the unmodeled payload from the steady-state error: call and compare.

The inverse of the lab's Step 6: Step 6 predicts the residual K_p⁻¹ J_pᵀ Δm g from a known
mass; ``estimate_payload`` recovers Δm from a residual. ``d`` arrives at the arm's
steady-state pose with its position stage computed (``harness.forwarded_data``).
"""
from __future__ import annotations

import numpy as np

from .. import harness
from .base import Case, RuntimeCheck, Verdict, as_result, compare_arrays, tolerances


def _call(fn, case: Case):
    m = harness.bias_model()   # private: what the function changes stays with it
    d = harness.forwarded_data(m, case["q"])
    return as_result(fn(m, d, np.array(case["err"], float), np.array(case["kp"], float),
                        float(case["offset"])))


def _compare(case: Case, exp, got, alt) -> Verdict:
    rtol, atol = tolerances()
    e = got[0].reshape(()) if got[0].size == 1 else got[0]
    v = compare_arrays(
        case, exp[0], e, what="estimated payload Δm", unit="kg", rtol=rtol, atol=atol, alt=alt,
        diagnoses=(
            ("kp_missing", "K_p is missing: the error is a torque only once multiplied by the gains, "
             "K_p e = −J_pᵀ Δm g", "no_kp"),
            ("g_missing", "g is missing: J_pᵀ (0, 0, Δm·9.81) is the payload's torque, per kilogram it is "
             "J_pᵀ (0, 0, 9.81)", "no_g"),
            ("payload_point_origin", "the Jacobian is the hand's frame origin: the payload hangs offset m further along "
             "the hand's z axis", "hand_origin"),
            ("payload_point_com", "the Jacobian is the hand's centre of mass (d.xipos): the payload is offset m "
             "along the hand's z axis from the hand's frame origin", "hand_com"),
            ("jacobian_at_q_home", "the Jacobian was taken at q_home = qpos − err: the payload hangs where the arm "
             "is, at d's pose", "at_q_home"),
            ("one_joint_only", "one joint's equation alone: every loaded joint carries the payload — fit Δm to "
             "all 7 equations in least squares", "one_joint"),
            ("mean_of_ratios", "the mean of the per-joint estimates: the least-squares Δm weights each joint "
             "by its lever, Δm = −aᵀK_p e / aᵀa", "mean_of_ratios"),
        ),
    )
    return v


CHECKS = (
    RuntimeCheck("payload_estimate", "the unmodeled payload from the steady-state error",
                 "estimate_payload", 1, _call, _compare),
)
