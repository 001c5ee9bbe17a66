"""The named likely mistakes: a stable snake_case id and a short label for each.

A failed check whose result matches what a known mistake gives carries the mistake's id
and label (``Verdict.mistake`` → ``CheckResult.mistake`` → ``checks[].mistake`` in the
grader's JSON), so a class report can count them. Ids are part of the JSON contract:
add new ones, never rename one. An *accepted* variant (a clock one step late, g(q)
instead of the whole bias) is not a mistake: it passes, with a ``note``.
"""
from __future__ import annotations

LABELS: dict[str, str] = {
    # generic (any check)
    "sign_flipped": "sign flipped",
    "wrong_shape": "wrong shape",
    "not_finite": "NaN or inf in the result",
    # 01 / 02: equation-of-motion terms
    "stale_no_forward": "mj_forward not called (stale state)",
    "gravity_only_bias": "gravity only, C(q, q̇)q̇ missing",
    "velocity_kept": "velocity not zeroed",
    "rne_stale_velocity": "mj_rne after zeroing d.qvel without recomputing the velocity stage",
    "qvel_changed": "caller's d.qvel changed",
    "armature_forgotten": "armature forgotten",
    "armature_removed": "armature removed from mj_fullM's M",
    "qacc_overwritten": "d.qacc set before mj_forward",
    "damping_added": "joint damping added to the inverse dynamics",
    "velocity_terms_missing": "velocity terms C(q, q̇)q̇ missing",
    "gravity_kept": "gravity not subtracted from the mj_rne columns",
    "gravity_kept_armature_forgotten": "gravity not subtracted and armature forgotten",
    "not_symmetric": "matrix not symmetric",
    "not_positive_definite": "matrix not positive definite",
    "half_missing": "the ½ missing from ½ q̇ᵀ M q̇",
    "energy_disabled": "energy flag off or d.energy stale",
    "potential_energy": "potential energy instead of kinetic",
    # 01 / 02: the Euler–Lagrange and task-space exercises (grader/checks/lagrangian.py)
    "body_origins": "body origins (xpos) instead of centres of mass (xipos)",
    "links_only": "hand and fingers left out of V",
    "potential_constant": "positions not recomputed: V never changed",
    "central_difference_twice": "central difference divided by h, not 2h",
    "qpos_changed": "caller's d.qpos changed",
    "mdot_for_c": "Ṁ used as C",
    "half_mdot_for_c": "½ Ṁ used as C",
    "c_transposed": "C transposed",
    "christoffel_wrong_index": "q̇ contracted with the wrong Christoffel index",
    "christoffel_half_missing": "the ½ of the Christoffel symbols missing",
    "christoffel_sign": "Christoffel symbols' last term with the wrong sign",
    "lambda_not_inverted": "J M⁻¹ Jᵀ not inverted",
    "lambda_m_not_inverted": "M not inverted in Λ",
    "lambda_mass_missing": "M left out of Λ",
    "point_frame_origin": "the hand's frame origin instead of its centre of mass",
    "fingers_included": "finger slides included (the contract holds them)",
    # 03: the lab
    "damping_sign": "PD damping term has the wrong sign",
    "error_sign": "error has the wrong sign (q − q_des)",
    "servos_on": "Menagerie servos left on",
    "stale_bias": "qfrc_bias one step stale (read after mj_step)",
    "grav_comp_flag_ignored": "use_grav_comp ignored",
    "gravity_sign_flipped": "gravity term subtracted",
    "payload_in_controller": "controller's model carries the payload",
    "payload_missing": "payload missing from the plant",
    "push_missing": "push not applied",
    "push_window_wrong": "push applied in the wrong time window",
    "all_joints": "mean over all joints, not the graded ones",
    "signed_mean": "signed errors averaged (no |err|)",
    "degrees": "result in degrees",
    "joints_off_by_one": "joint indices off by one",
    "window_ge_lo": "window includes its lower edge",
    "window_lt_hi": "window leaves out its upper edge",
    "window_half_open": "window lo ≤ t < hi",
    "window_last_samples": "window taken as the last samples, not by time",
    "time_end_of_step": "t is the end of each step, (k + 1)·dt",
    "time_grid_wrong": "t is not k·dt",
    "metric_not_own": "logged value not what the student's functions give",
    # 03: the payload estimate (grader/checks/payload.py)
    "kp_missing": "K_p left out of the payload estimate",
    "g_missing": "gravity's 9.81 left out of the payload estimate",
    "payload_point_origin": "Jacobian at the hand's origin, not the payload",
    "payload_point_com": "Jacobian at the hand's centre of mass, not the payload",
    "jacobian_at_q_home": "Jacobian at q_home, not at the arm's pose",
    "one_joint_only": "one joint's equation instead of least squares",
    "mean_of_ratios": "mean of per-joint estimates instead of least squares",
    # 04: computed torque
    "omega_is_f": "frequency used as angular frequency (ω = f)",
    "chain_rule_missing": "chain-rule factor ω missing",
    "damping_not_compensated": "joint damping not compensated",
    "armature_and_damping_missing": "armature and damping term missing",
    "bias_missing": "bias C(q, q̇)q̇ + g(q) missing",
    "feedback_m_weighted": "feedback M-weighted",
    "damping_comp_sign": "damping compensation has the wrong sign",
    "controller_swapped": "controllers swapped",
    "damping_comp_ignored": "damping_comp ignored",
    "start_ignored": "start_on_trajectory ignored",
    "stale_state": "M and qfrc_bias one step stale (read after mj_step)",
    "mass_scale_ignored": "mass_scale ignored",
    "mass_scale_on_plant": "mass_scale applied to the plant",
    "clip_ignored": "clip_torque ignored",
    "err_at_tk": "error measured against q_des(t_k), not q_des(t_k + dt)",
    "inertia_not_scaled": "only body_mass scaled, body_inertia not",
    "tau_clipped": "tau logged after clipping",
}


def label(mistake: str | None) -> str | None:
    """The short label of ``mistake`` (None for None); KeyError for an unknown id."""
    if mistake is None:
        return None
    try:
        return LABELS[mistake]
    except KeyError:
        raise KeyError(f"unknown mistake id {mistake!r}: add it to day4.exercises.mistakes") from None
