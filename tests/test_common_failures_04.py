"""Each Common failure that 04_computed_torque lists, reproduced: the symptom under the
mistake, gone under the fix (reference physics; the notebook's own code is tested in
test_checks_04.py)."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from day4 import manifest, model
from grader import reference as R
from grader.checks import a04_computed_torque as A


@pytest.fixture(scope="module")
def runs():
    return {"ct": R.run_tracking("ct"), "pdg": R.run_tracking("pdg")}


def settle() -> float:
    return manifest.computed_torque().settle_time


def test_without_damping_comp_ct_is_only_a_few_times_better(runs):
    T, bar = settle(), manifest.thresholds()["ct_improvement_min"]
    seed_law = R.run_tracking("ct", damping_comp=False)
    pdg = runs["pdg"].rms(T)
    assert pdg / seed_law.rms(T) < 3.0            # measured: 0.0146 / 0.0080 ≈ 1.8×
    assert pdg / runs["ct"].rms(T) > bar          # the fix: ≈ 87×


def test_seed_era_mass_matrix_api_fails_loudly():
    m, d = model.load()
    mujoco.mj_forward(m, d)
    with pytest.raises(AttributeError, match="qM"):
        d.qM  # noqa: B018
    with pytest.raises(TypeError, match="incompatible function arguments"):
        mujoco.mj_fullM(m, np.zeros((m.nv, m.nv)), d)
    with pytest.raises(TypeError, match=r"shape \(nv, nv\)"):
        mujoco.mj_fullM(m, d, np.zeros((7, 7)))
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)                      # the fix
    assert np.allclose(M, M.T) and np.all(np.diag(M) > 0)


def test_mass_matrix_from_mj_rne_lacks_exactly_the_armature():
    m = model.load_model()
    q = np.r_[manifest.lab().q_home, 0.0, 0.0]
    cols = [R.rne(m, q, np.zeros(m.nv), e) - R.gravity(m, q) for e in np.eye(m.nv)]
    diff = R.mass_matrix(m, q) - np.column_stack(cols)
    assert np.allclose(diff, np.diag(m.dof_armature), atol=1e-12)
    assert np.all(m.dof_armature[:7] > 0)


def test_starting_at_rest_causes_the_initial_transient(runs):
    T = settle()
    rest, on = runs["ct"], R.run_tracking("ct", start_on_trajectory=True)
    assert rest.rms() > 10 * on.rms()                       # 0.0051 vs 0.000167 rad
    assert on.rms() == pytest.approx(on.rms(T), rel=0.05)   # no transient left to exclude
    assert rest.rms(T) == pytest.approx(on.rms(T), rel=0.05)  # the floor is not the transient
    lim = manifest.computed_torque().torque_limit
    k_peak = np.unravel_index(np.argmax(np.abs(rest.tau) / lim), rest.tau.shape)[0]
    assert k_peak == 0                                      # the torque peak is at t = 0
    assert on.peak_torque_ratio() < rest.peak_torque_ratio()


def test_qfrc_applied_is_not_limited():
    m, d = model.load()
    d.qpos[:7] = manifest.lab().q_home
    lim = manifest.computed_torque().torque_limit[5]
    acc = []
    for tau in (lim, 4 * lim):
        d.qfrc_applied[5] = tau
        mujoco.mj_forward(m, d)
        assert d.qfrc_applied[5] == tau
        acc.append(d.qacc[5])
    assert acc[1] - acc[0] > 1.0                            # the extra 3×12 N·m acts in full


def test_higher_gains_exceed_the_limits_unless_started_on_the_trajectory(runs):
    lab = manifest.lab()
    assert runs["ct"].peak_torque_ratio() <= 1.0            # the seed's gains: 0.82
    fast = dict(kp=2 * lab.kp, kd=2 * lab.kd, duration=0.5)
    assert R.run_tracking("ct", **fast).peak_torque_ratio() > 1.0
    assert R.run_tracking("ct", start_on_trajectory=True, **fast).peak_torque_ratio() < 1.0


def over_tolerance(got: np.ndarray, ref: np.ndarray) -> float:
    """max over samples of |got − ref| / the track checks' per-sample tolerance."""
    from day4.exercises import a04, trajectory

    return float(np.max(trajectory.deviation(got, ref) / a04.track_tolerance({}, ref)))


def test_error_against_q_des_at_t_k_fails_the_trajectory_check(runs):
    ct = runs["ct"]
    dt = manifest.lab().timestep
    wrong = ct.err + np.array([R.desired(t + dt)[0] - R.desired(t)[0] for t in ct.t])
    cfg = manifest.computed_torque()
    a_w_dt = cfg.amplitude * 2 * np.pi * cfg.frequency * dt
    assert np.max(np.abs(wrong - ct.err)) == pytest.approx(a_w_dt, rel=1e-3)   # ~1.9 mrad
    assert over_tolerance(wrong, ct.err) > 10
    assert np.sqrt(np.mean(wrong[ct.t >= settle()] ** 2)) < 0.01    # the RMS still "looks right"


def test_stale_state_fails_the_trajectory_check_but_not_the_ratio(runs):
    stale = R.run_tracking("ct", stale_state=True)
    ct, pdg = runs["ct"], runs["pdg"]
    assert over_tolerance(stale.err, ct.err) > 5
    assert pdg.rms(settle()) / stale.rms(settle()) > manifest.thresholds()["ct_improvement_min"]


def test_scaling_mass_without_inertia_is_a_different_model():
    scale = 1 + manifest.computed_torque().mass_error
    right = R.run_tracking("ct", mass_scale=scale, duration=2.0)
    wrong = R.run_tracking("ct", mass_scale=scale, scale_inertia=False, duration=2.0)
    assert over_tolerance(wrong.err, right.err) > 5
