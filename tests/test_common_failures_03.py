"""Each Common failure that 03_gravity_comp_lab lists, reproduced: symptom under the mistake,
gone under the fix."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from day4 import manifest, model
from grader import reference as R
from grader.checks import a03_gravity_comp_lab as A


@pytest.fixture(scope="module")
def exact():
    return R.compare()


def test_servos_left_on_give_no_improvement(exact):
    servos = R.compare(actuation=True)
    # Measured: the seed verbatim prints "Improvement: 1.0x" (0.2066 vs 0.2093 rad, all 7 joints)
    assert 0.8 < servos.improvement < 1.2
    assert exact.improvement > 1e3          # the fix: servos off


def test_seed_verbatim_numbers_with_servos_on():
    t, e0 = R.run_controller(False, actuation=True, stale_bias=True)
    _, e1 = R.run_controller(True, actuation=True, stale_bias=True)
    all7 = lambda e: float(np.mean(np.abs(e[t > 4.0])))
    assert all7(e0) == pytest.approx(0.2066, abs=5e-4)
    assert all7(e1) == pytest.approx(0.2093, abs=5e-4)
    assert all7(e0) / all7(e1) == pytest.approx(1.0, abs=0.05)   # prints "Improvement: 1.0x"


def _tol(err: np.ndarray) -> np.ndarray:
    from day4.exercises import a03

    return a03.run_tolerance({}, err)


def test_stale_bias_costs_only_gc_current_state(exact):
    kw = dict(push_force=1.0)
    t, stale = R.run_controller(True, stale_bias=True, **kw)
    dev = np.abs(stale - exact.err_gc).max(axis=1)
    assert np.all(dev < 0.2 * _tol(exact.err_gc))                  # the run check accepts it
    case = A.ASSIGNMENT.check("run_gc").cases(np.random.default_rng(0), False)[0]
    v = A.distinguish_stale_bias(case, (t, exact.err_gc), (t, stale))
    assert not v.passed and v.mistake == "stale_bias"              # gc_current_state names it
    assert R.steady_state_error(t, stale) < manifest.thresholds()["gc_steady_max"]  # the threshold passes
    # the notebook's Common failures: "about a thousandth of the push response"
    k0 = int(np.searchsorted(t, manifest.lab().push_window[0]))
    push = np.max(np.abs(exact.err_gc[k0:] - exact.err_gc[k0 - 1]))
    assert 3e-4 < np.max(np.abs(stale - exact.err_gc)) / push < 3e-3


def test_gravity_only_compensation_is_within_tolerance(exact):
    """The legitimate variant τ = PD + g(q) (no C q̇) passes the trajectory check."""
    lab = manifest.lab()
    m = model.load_model()
    d = mujoco.MjData(m)
    hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
    d.qpos[:7] = lab.q_home
    mujoco.mj_forward(m, d)
    err = np.zeros_like(exact.err_gc)
    for k, tk in enumerate(exact.t):
        mujoco.mj_step1(m, d)
        g = R.gravity(m, d.qpos)[:7]
        d.qfrc_applied[:7] = lab.kp * (lab.q_home - d.qpos[:7]) - lab.kd * d.qvel[:7] + g
        d.xfrc_applied[hand, :3] = (1.0, 0, 0) if 2.0 <= tk < 3.0 else 0.0
        mujoco.mj_step2(m, d)
        err[k] = d.qpos[:7] - lab.q_home
    assert np.all(np.abs(err - exact.err_gc).max(axis=1) < 0.2 * _tol(exact.err_gc))


def test_flipped_gravity_sign_collapses_the_arm(exact):
    t, e = R.run_controller(True, gravity_sign=-1.0, duration=2.0)
    worst = np.nanmax(np.abs(e)) if np.isfinite(e).any() else np.inf
    assert worst > 0.1                      # radians of error, not microradians
    assert np.max(np.abs(exact.err_gc)) < 2e-3


def test_hand_body_exists_for_the_push():
    m = model.load_model()
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand") > 0
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "gripper") == -1  # a wrong name gives -1


def test_push_is_visible_only_as_milliradians(exact):
    t, e = exact.t, exact.err_no_gc[:, [1, 3]]
    pre = e[np.searchsorted(t, 2.0) - 1]
    dev = np.max(np.abs(e[(t >= 2.0) & (t < 3.5)] - pre))
    assert 1e-4 < dev < 5e-3                 # ~1 mrad against a ~0.15 rad sag
    assert np.max(np.abs(e)) > 0.1
