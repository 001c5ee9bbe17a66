"""The reference physics against the measured facts (docs/course-text-vs-mujoco.md), and its own identities.

Tolerances: numbers the measurements give to 3–4 significant figures are matched to 1–2 %; the
6e-7 rad tail of the push transient (a decaying quantity) to 5 %. If MuJoCo or the model
drift, these fail first — which is what they are for.
"""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from day4 import harness, manifest, model
from grader import reference as R


def _states(m, n=6, seed=11):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield (np.array(harness.random_q(rng, m)), rng.uniform(-2, 2, m.nv),
               rng.uniform(-5, 5, m.nv))


# --- model facts ------------------------------------------------------------------

def test_model_facts(m):
    assert (m.nq, m.nv, m.nu) == (9, 9, 8)
    np.testing.assert_array_equal(m.dof_armature, 0.1)
    np.testing.assert_array_equal(m.dof_damping, 1.0)
    assert m.opt.timestep == 0.002
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_ACTUATION
    assert not model.load_model(actuation=True).opt.disableflags & mujoco.mjtDisableBit.mjDSBL_ACTUATION


def test_gravity_at_q_home(m, q_home):
    g = R.gravity(m, q_home)
    np.testing.assert_allclose(g[:7], [0, -4.000, -0.644, 22.022, 0.634, 2.278, 0], atol=1e-3)
    # the seed's printed values do not hold (joint 2 is off by ~5×)
    assert abs(g[1] - (-19.59)) > 10


def test_signs_are_mixed(m, q_home):
    g = R.gravity(m, q_home)
    assert g[1] < 0 < g[3]


def test_mass_matrix_at_q_home(m, q_home):
    M = R.mass_matrix(m, q_home)
    assert M[1, 1] == pytest.approx(1.654, abs=1e-3)
    assert M[0, 0] == pytest.approx(0.630, abs=1e-3)


def test_outstretched_arm_has_higher_shoulder_inertia(m, q_home):
    """02's poses: joint 2 at π/2, joint 4 at −0.07 (elbow straight)."""
    q_out = q_home.copy()
    q_out[1], q_out[3] = np.pi / 2, -0.07
    M0, M1 = R.mass_matrix(m, q_home), R.mass_matrix(m, q_out)
    assert M1[0, 0] == pytest.approx(3.525, abs=1e-3)
    assert M1[1, 1] == pytest.approx(3.567, abs=1e-3)
    assert M1[0, 0] / M0[0, 0] > 5 and M1[1, 1] / M0[1, 1] > 2


# --- identities ---------------------------------------------------------------------

def test_mass_matrix_from_rne_equals_fullM(m):
    for q, _, _ in _states(m):
        assert np.max(np.abs(R.mass_matrix_from_rne(m, q) - R.mass_matrix(m, q))) < 1e-12


def test_mass_matrix_symmetric_positive_definite(m):
    for q, _, _ in _states(m):
        M = R.mass_matrix(m, q)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M)[0] > 0.1  # armature 0.1 bounds it from below
        np.linalg.cholesky(M)


def test_armature_identity(m):
    """M q̈ + qfrc_bias − mj_rne(flg_acc=1) = armature ⊙ q̈ (mj_rne excludes armature)."""
    for q, qd, qdd in _states(m):
        lhs = R.inverse_dynamics(m, q, qd, qdd) - R.rne(m, q, qd, qdd)
        np.testing.assert_allclose(lhs, m.dof_armature * qdd, atol=1e-11)


def test_bias_is_gravity_plus_quadratic_velocity_term(m):
    for q, qd, _ in _states(m, 3):
        c1 = R.bias(m, q, qd) - R.gravity(m, q)
        c2 = R.bias(m, q, 2 * qd) - R.gravity(m, q)
        assert np.max(np.abs(c1)) > 1e-3
        np.testing.assert_allclose(c2, 4 * c1, atol=1e-11)


@pytest.mark.parametrize("variant", [{}, {"payload_mass": 0.3}, {"actuation": True}])
def test_bias_in_place_is_the_forward_stages_bias_bit_for_bit(variant):
    """The lab reference's controller takes qfrc_bias from kinematics → comPos → comVel →
    rne(flg_acc=0) instead of mj_fwdPosition + mj_fwdVelocity: exactly the same numbers,
    at rest, moving, and in poses where the links collide."""
    m = model.shared_model(**variant)
    fast, full = mujoco.MjData(m), mujoco.MjData(m)
    rng = np.random.default_rng(5)
    colliding = 0
    for i in range(60):
        q = np.array(harness.random_q(rng, m, margin=0.0))
        qd = np.zeros(m.nv) if i % 3 == 0 else rng.uniform(-3, 3, m.nv)
        full.qpos[:], full.qvel[:] = q, qd
        mujoco.mj_fwdPosition(m, full)
        mujoco.mj_fwdVelocity(m, full)
        fast.qpos[:], fast.qvel[:] = q, qd
        np.testing.assert_array_equal(R.bias_in_place(m, fast), full.qfrc_bias)
        colliding += full.ncon > 0
    assert colliding >= 3, "no pose with contacts: the comparison would miss that case"


def test_kinetic_energy_equals_mujoco_energy(m):
    me = model.load_model()
    me.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    for q, qd, _ in _states(me):
        d = mujoco.MjData(me)
        d.qpos[:], d.qvel[:] = q, qd
        mujoco.mj_forward(me, d)
        assert R.kinetic_energy(me, q, qd) == pytest.approx(d.energy[1], rel=1e-12)


def test_damping_is_passive_not_bias(m, q_home):
    qd = np.full(m.nv, 0.5)
    d = R.state(m, q_home, qd)
    np.testing.assert_allclose(d.qfrc_passive, -m.dof_damping * qd, atol=1e-12)
    # the bias is the same with damping zeroed
    m0 = model.load_model()
    m0.dof_damping[:] = 0.0
    np.testing.assert_allclose(R.bias(m0, q_home, qd), R.bias(m, q_home, qd), atol=1e-12)


# --- the gravity-compensation lab -------------------------------------------------

@pytest.fixture(scope="module")
def lab():
    return R.compare()


def test_lab_exact_model(lab):
    assert lab.mean_no_gc == pytest.approx(0.0868, rel=0.01)
    assert lab.mean_gc == pytest.approx(6.0e-7, rel=0.05)
    th = manifest.thresholds()
    assert lab.mean_gc <= th["gc_steady_max"] and lab.mean_no_gc >= th["nogc_steady_min"]


def test_lab_holds_q_home_before_the_push(lab):
    before = lab.t < manifest.lab().push_window[0]
    assert np.max(np.abs(lab.err_gc[before])) < 1e-12


def test_lab_push_transient_decays(lab):
    """~1e-3 rad at t = 3 s, ~1e-7 rad at t = 5 s: the 6e-7 is the tail still decaying."""
    e = np.max(np.abs(lab.err_gc[:, list(manifest.lab().error_joints)]), axis=1)
    at = lambda t: e[np.argmin(np.abs(lab.t - t))]  # noqa: E731
    assert 1e-4 < at(3.0) < 1e-2
    assert at(5.0 - 0.002) < 1e-6 < at(4.0)


def test_lab_nogc_offsets(lab):
    """Joint 4 settles at 0.149 rad, joint 2 at 0.025 rad; mean over 7 joints 0.030 rad."""
    t = lab.t
    late = t > 4.0
    assert np.mean(np.abs(lab.err_no_gc[late, 3])) == pytest.approx(0.149, abs=1e-3)
    assert np.mean(np.abs(lab.err_no_gc[late, 1])) == pytest.approx(0.025, abs=1e-3)
    assert np.mean(np.abs(lab.err_no_gc[late])) == pytest.approx(0.030, abs=1e-3)


@pytest.mark.parametrize("payload,no_gc,gc,ratio", [
    (0.25, 0.0924, 0.00572, 16.2),
    (0.5, 0.0978, 0.0114, 8.6),
])
def test_lab_unmodeled_payload(payload, no_gc, gc, ratio):
    r = R.compare(payload_mass=payload)
    assert r.mean_no_gc == pytest.approx(no_gc, rel=0.01)
    assert r.mean_gc == pytest.approx(gc, rel=0.01)
    assert r.improvement == pytest.approx(ratio, rel=0.01)
    if payload == manifest.lab().payload_mass:
        assert r.improvement >= manifest.thresholds()["payload_improvement_min"]


def test_lab_servos_left_on():
    """The seed's bug: with the Menagerie servos on, gravity comp changes next to nothing."""
    r = R.compare(actuation=True)
    assert r.improvement == pytest.approx(0.96, abs=0.02)


def test_lab_stale_bias_is_distinguishable(lab):
    """The one-step-stale qfrc_bias is inside the run check's tolerance (~0.1 % of the push
    response) but 14× closer to itself than the exact run is: gc_current_state tells them apart."""
    from grader.checks import a03_gravity_comp_lab as A

    _, e_stale = R.run_controller(True, stale_bias=True)
    case = A.ASSIGNMENT.check("run_gc").cases(np.random.default_rng(0), False)[0]
    assert A.ASSIGNMENT.check("run_gc").compare(case, (lab.t, lab.err_gc), (lab.t, e_stale)).passed
    assert not A.distinguish_stale_bias(case, (lab.t, lab.err_gc), (lab.t, e_stale)).passed
    assert A.distinguish_stale_bias(case, (lab.t, lab.err_gc), (lab.t, lab.err_gc)).passed


# --- computed torque ----------------------------------------------------------------

@pytest.fixture(scope="module")
def tracking():
    return {
        "pdg": R.run_tracking("pdg"),
        "ct": R.run_tracking("ct"),
        "ct_nodamp": R.run_tracking("ct", damping_comp=False),
        "ct_start": R.run_tracking("ct", start_on_trajectory=True),
        "ct_mass": R.run_tracking("ct", mass_scale=1.0 + manifest.computed_torque().mass_error),
        "ct_payload": R.run_tracking("ct", payload_mass=manifest.lab().payload_mass),
    }


@pytest.mark.parametrize("run,overall,after", [
    ("pdg", 0.0152, 0.0146),
    ("ct", 0.0051, 0.000168),
    ("ct_nodamp", 0.0095, 0.0080),
    ("ct_start", 0.000167, 0.000168),
    ("ct_mass", 0.0078, 0.0061),
    ("ct_payload", 0.0065, 0.0035),
])
def test_tracking_rms(tracking, run, overall, after):
    settle = manifest.computed_torque().settle_time
    r = tracking[run]
    assert r.rms() == pytest.approx(overall, rel=0.02)
    assert r.rms(settle) == pytest.approx(after, rel=0.02)


def test_computed_torque_improvement(tracking):
    settle = manifest.computed_torque().settle_time
    ratio = tracking["pdg"].rms(settle) / tracking["ct"].rms(settle)
    assert ratio == pytest.approx(87, rel=0.02)
    assert ratio >= manifest.thresholds()["ct_improvement_min"]
    # without damping compensation, computed torque is barely better than PD + gravity comp
    assert tracking["pdg"].rms(settle) / tracking["ct_nodamp"].rms(settle) < 2


def test_peak_torque_ratio(tracking):
    assert tracking["ct"].peak_torque_ratio() == pytest.approx(0.82, abs=0.01)
