"""03 — estimating the unmodeled payload from the steady-state error: cases, reference,
mistakes. The runtime half is ``day4.exercises.payload``.

A case is the arm at a steady-state pose q with the error e = q − q_home it shows there.
Case 0 is the lab's defaults (Q_HOME, K_p, the 0.25 kg payload at 0.1 m) with e built as
e = −K_p⁻¹ a(q) Δm plus a few per cent of model error per joint, so that one joint's
equation and the least-squares fit differ clearly; case 1 is the lab's own run (the end of
the compensated 5 s run with the payload, where every joint's estimate agrees to ~1e-6 kg);
hidden cases draw the pose, the gains, the mass and the offset the way case 0 is built.

At Q_HOME the hand's z axis points straight down: the payload's weight then acts along the
line of the offset, so its joint torques do not depend on the offset, and case 0 cannot tell
an ignored offset from a used one. The lab's run (case 1: its sag tilts the hand, and the
offset moves its torques by 0.4 %) and the hidden poses (15–26 %) do: a fit at the hand's
origin fails there as ``payload_point_origin``.
"""
from __future__ import annotations

import numpy as np

from day4 import harness, manifest
from .base import Case, Exercise, Lazy, function_check

ARM = 7

EXERCISES = (
    Exercise(
        "estimate_payload",
        "estimate_payload(m: MjModel, d: MjData, err, kp, offset: float = PAYLOAD_OFFSET) "
        "-> float  # kg",
        "The unmodeled payload's mass: the Δm that explains, in least squares over the 7 "
        "arm joints, the steady-state error err = q − q_home (7,) rad of PD + gravity comp "
        "with gains kp (7,) N·m/rad, for a point mass offset m along the hand's z axis from "
        "the hand's frame origin. m is the nominal Panda; d is at the steady-state pose "
        "(position stage computed).",
    ),
)


def _lab_run() -> Case:
    from .. import reference as R

    lab = manifest.lab()
    _, err = R.run_controller(True, payload_mass=lab.payload_mass)
    e = err[-1]
    return {"q": list(map(float, lab.q_home + e)) + [0.0, 0.0], "err": list(map(float, e)),
            "kp": list(map(float, lab.kp)), "offset": float(lab.payload_offset)}


_lab_case: list[Case] = []


def _synthetic(rng: np.random.Generator, q, kp, mass: float, offset: float) -> Case:
    """e = −K_p⁻¹ a(q) Δm with ±5 % model error per joint (and a trace on the unloaded ones)."""
    from .. import reference as R

    a = R.payload_torque_per_kg(harness.shared_model(), q, offset)
    e = -a * mass / kp
    e = e * (1.0 + rng.uniform(-0.05, 0.05, ARM)) + rng.uniform(-1e-4, 1e-4, ARM) * np.abs(e).max()
    return {"q": list(map(float, q)), "err": list(map(float, e)), "kp": list(map(float, kp)),
            "offset": float(offset)}


def _cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
    lab = manifest.lab()
    if not _lab_case:
        _lab_case.append(_lab_run())
    home = np.r_[lab.q_home, 0.0, 0.0]
    out = [_synthetic(np.random.default_rng(19), home, lab.kp, lab.payload_mass, lab.payload_offset),
           dict(_lab_case[0])]
    for _ in range(3 if hidden else 0):
        q = np.array(harness.random_q(rng))
        kp = lab.kp * float(rng.uniform(0.5, 2.0))
        out.append(_synthetic(rng, q, kp, float(rng.uniform(0.05, 1.5)), float(rng.uniform(0.05, 0.15))))
    return out


def _expect(case: Case):
    from .. import reference as R

    return (np.asarray(R.estimate_payload(harness.shared_model(), case["q"], case["err"],
                                          case["kp"], case["offset"])),)


def _alternatives(case: Case, expected=None) -> Lazy:
    from .. import reference as R

    m = harness.shared_model()
    q, off = np.array(case["q"]), case["offset"]
    e, kp = np.array(case["err"]), np.array(case["kp"])

    def fit(a, b):
        return np.asarray(float(a @ b / (a @ a)))

    a = lambda: R.payload_torque_per_kg(m, q, off)   # noqa: E731

    def at(point):
        return lambda: fit(R.hand_jacobian(m, q, point).T @ (-m.opt.gravity), -kp * e)

    def one_joint():
        aa = a()
        j = int(np.argmax(np.abs(aa)))
        return np.asarray(-kp[j] * e[j] / aa[j])

    def mean_of_ratios():
        aa = a()
        use = np.abs(aa) > 1e-6 * np.abs(aa).max()
        return np.asarray(float(np.mean(-kp[use] * e[use] / aa[use])))

    def at_q_home():
        q0 = q.copy()
        q0[:ARM] -= e
        return fit(R.payload_torque_per_kg(m, q0, off), -kp * e)

    return Lazy({
        "no_kp": lambda: fit(a(), -e),
        "no_g": lambda: fit(a() / float(np.linalg.norm(m.opt.gravity)), -kp * e),
        "hand_origin": at("origin"),
        "hand_com": at("com"),
        "at_q_home": at_q_home,
        "one_joint": one_joint,
        "mean_of_ratios": mean_of_ratios,
    })


CHECKS = (
    function_check("payload_estimate", 2, _cases, _expect, _alternatives),
)
