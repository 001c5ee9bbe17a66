"""Every row of the Common failures tables of 01_mj_rne and 02_mass_matrix, reproduced:
the symptom appears under the mistake and disappears under the fix.

``COVERED`` maps each table row (by the start of its symptom cell) to the test that
reproduces it; a row added to a notebook without a test here fails
``test_every_row_is_reproduced``.
"""
from __future__ import annotations

from pathlib import Path

import mujoco
import nbformat
import numpy as np
import pytest

from day4 import harness, model
from grader import reference as R

ROOT = Path(__file__).resolve().parent.parent


def _stale_data(m, q, qd=None):
    """d after assigning qpos/qvel yourself: computed fields describe another state."""
    return harness.unforwarded_data(m, q, qd)


# --- 01_mj_rne ------------------------------------------------------------------

def test_01_stale_bias_without_mj_forward(m, q_home):
    d = _stale_data(m, q_home)
    wrong = d.qfrc_bias.copy()
    assert np.max(np.abs(wrong - R.gravity(m, q_home))) > 1.0      # values of another pose
    d.qpos[:] = q_home + 0.1                                        # ... that don't follow qpos
    np.testing.assert_array_equal(d.qfrc_bias, wrong)
    d.qpos[:] = q_home
    mujoco.mj_forward(m, d)                                         # the fix
    np.testing.assert_allclose(d.qfrc_bias, R.gravity(m, q_home), atol=1e-12)


def test_01_inverse_dynamics_armature(m, q_home):
    qd, qdd = np.full(m.nv, 0.5), np.linspace(-3, 3, m.nv)
    d = R.state(m, q_home, qd)
    d.qacc[:] = qdd
    tau = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 1, tau)
    want = R.inverse_dynamics(m, q_home, qd, qdd)
    np.testing.assert_allclose(want - tau, 0.1 * qdd, atol=1e-11)  # off by exactly 0.1 q̈
    np.testing.assert_allclose(tau + m.dof_armature * qdd, want, atol=1e-11)


def test_01_qacc_set_before_mj_forward(m, q_home):
    qd = np.full(m.nv, 0.5)

    def tau(qdd, fixed: bool):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = q_home, qd
        if not fixed:
            d.qacc[:] = qdd
        mujoco.mj_forward(m, d)
        if fixed:
            d.qacc[:] = qdd
        out = np.zeros(m.nv)
        mujoco.mj_rne(m, d, 1, out)
        return out

    a, b = np.ones(m.nv), -2 * np.ones(m.nv)
    np.testing.assert_array_equal(tau(a, False), tau(b, False))     # τ ignores qacc
    assert np.max(np.abs(tau(a, True) - tau(b, True))) > 0.1         # fixed: it depends on it


def test_01_gravity_forces_zeroes_callers_qvel(m, q_home):
    qd = np.full(m.nv, 1.0)

    def bias_after(gravity_fn):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = q_home, qd
        gravity_fn(d)
        mujoco.mj_forward(m, d)
        return d.qfrc_bias.copy()

    def careless(d):
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)

    def careful(d):
        s = mujoco.MjData(m)
        s.qpos[:] = d.qpos
        mujoco.mj_forward(m, s)

    want = R.bias(m, q_home, qd)
    assert np.max(np.abs(bias_after(careless) - want)) > 0.1        # velocity term lost
    np.testing.assert_allclose(bias_after(careful), want, atol=1e-12)


def test_01_bias_stale_after_mj_step(m, q_home):
    d = mujoco.MjData(m)
    d.qpos[:] = q_home
    mujoco.mj_forward(m, d)
    for _ in range(100):
        mujoco.mj_step(m, d)
    assert np.max(np.abs(d.qfrc_bias - R.bias(m, d.qpos, d.qvel))) > 1e-3
    mujoco.mj_step1(m, d)
    assert np.max(np.abs(d.qfrc_bias - R.bias(m, d.qpos, d.qvel))) < 1e-12


def test_01_rne_output_length(m, q_home):
    d = R.state(m, q_home)
    with pytest.raises(TypeError, match="result should have length nv"):
        mujoco.mj_rne(m, d, 0, np.zeros(7))
    out = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 0, out)
    np.testing.assert_allclose(out, R.gravity(m, q_home), atol=1e-12)


def test_01_qfrc_gravcomp_is_not_gravity(m, q_home):
    d = R.state(m, q_home)
    mujoco.mj_forward(m, d)
    np.testing.assert_array_equal(d.qfrc_gravcomp, 0.0)
    assert np.max(np.abs(d.qfrc_bias)) > 20.0


def test_01_servos_fight_the_controller(q_home):
    ms = model.load_model(actuation=True)
    d = mujoco.MjData(ms)
    d.qpos[:] = q_home
    mujoco.mj_forward(ms, d)
    f = d.qfrc_actuator[:7]
    moved = np.abs(q_home[:7]) > 0.1
    assert np.all(np.sign(f[moved]) == -np.sign(q_home[:7][moved]))  # pulls toward q = 0
    assert np.max(np.abs(f)) == pytest.approx(87.0)
    m0, d0 = model.load()                                              # the fix: the default
    d0.qpos[:] = q_home
    mujoco.mj_forward(m0, d0)
    np.testing.assert_array_equal(d0.qfrc_actuator, 0.0)


# --- 02_mass_matrix ---------------------------------------------------------------

def test_02_qM_is_gone(m, q_home):
    d = R.state(m, q_home)
    with pytest.raises(AttributeError, match="qM"):
        d.qM  # noqa: B018
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    np.testing.assert_allclose(M, R.mass_matrix(m, q_home), atol=1e-14)


def test_02_fullM_output_shape(m, q_home):
    d = R.state(m, q_home)
    with pytest.raises(TypeError, match=r"dst should be of shape \(nv, nv\)"):
        mujoco.mj_fullM(m, d, np.zeros((7, 7)))
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    assert M[:7, :7].shape == (7, 7)


def test_02_stale_mass_matrix(m, q_home):
    d = _stale_data(m, q_home)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    assert np.max(np.abs(M - R.mass_matrix(m, q_home))) > 0.1
    d.qpos[:] = q_home + 0.2
    M2 = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M2)
    np.testing.assert_array_equal(M, M2)                            # doesn't follow qpos
    d.qpos[:] = q_home
    mujoco.mj_forward(m, d)
    mujoco.mj_fullM(m, d, M)
    np.testing.assert_allclose(M, R.mass_matrix(m, q_home), atol=1e-14)


def _columns(m, q, qd, subtract_g=True):
    d = R.state(m, q, qd)
    g = R.gravity(m, q) if subtract_g else 0.0
    cols = []
    for e in np.eye(m.nv):
        d.qacc[:] = e
        o = np.zeros(m.nv)
        mujoco.mj_rne(m, d, 1, o)
        cols.append(o - g)
    return np.column_stack(cols)


def test_02_rne_columns_miss_armature(m, q_home):
    M_rne = _columns(m, q_home, None)
    diff = R.mass_matrix(m, q_home) - M_rne
    np.testing.assert_allclose(diff, 0.1 * np.eye(m.nv), atol=1e-12)
    np.testing.assert_allclose(M_rne + np.diag(m.dof_armature), R.mass_matrix(m, q_home),
                               atol=1e-12)


def test_02_rne_columns_keep_gravity(m, q_home):
    diff = _columns(m, q_home, None, subtract_g=False) - (R.mass_matrix(m, q_home) - 0.1 * np.eye(m.nv))
    g = R.gravity(m, q_home)
    np.testing.assert_allclose(diff, np.tile(g[:, None], m.nv), atol=1e-12)  # same vector ≈ g
    assert np.max(np.abs(g)) > 20


def test_02_rne_columns_depend_on_qvel(m, q_home):
    still = _columns(m, q_home, None)
    moving = _columns(m, q_home, np.full(m.nv, 1.0))
    assert np.max(np.abs(moving - still)) > 0.1
    np.testing.assert_allclose(still + np.diag(m.dof_armature), R.mass_matrix(m, q_home),
                               atol=1e-12)


def test_02_energy_flag_and_mj_forward(q_home):
    qd = np.r_[np.full(7, 0.5), 0.0, 0.0]
    T = R.kinetic_energy(model.load_model(), q_home, qd)

    def energy(flag: bool, forward: bool):
        me = model.load_model()
        if flag:
            me.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
        d = mujoco.MjData(me)
        d.qpos[:], d.qvel[:] = q_home, qd
        if forward:
            mujoco.mj_forward(me, d)
        else:
            mujoco.mj_fwdPosition(me, d)
            mujoco.mj_fwdVelocity(me, d)
        return d.energy.copy()

    np.testing.assert_array_equal(energy(False, True), 0.0)   # flag off
    np.testing.assert_array_equal(energy(True, False), 0.0)   # stages only
    assert energy(True, True)[1] == pytest.approx(T, rel=1e-12)


def test_02_kinetic_energy_twice(q_home):
    me = model.load_model()
    me.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    qd = np.r_[np.full(7, 0.5), 0.0, 0.0]
    d = mujoco.MjData(me)
    d.qpos[:], d.qvel[:] = q_home, qd
    mujoco.mj_forward(me, d)
    M = R.mass_matrix(me, q_home)
    assert qd @ M @ qd == pytest.approx(2 * d.energy[1], rel=1e-12)
    assert 0.5 * qd @ M @ qd == pytest.approx(d.energy[1], rel=1e-12)


# --- the tables and the tests agree ----------------------------------------------

COVERED = {
    "01_mj_rne": {
        "`bias_forces` returns values of another pose": test_01_stale_bias_without_mj_forward,
        "`inverse_dynamics` is off by exactly 0.1 q̈": test_01_inverse_dynamics_armature,
        "`inverse_dynamics` gives the same τ whatever `qacc` is": test_01_qacc_set_before_mj_forward,
        "after `gravity_forces`, other results change": test_01_gravity_forces_zeroes_callers_qvel,
        "a controller reading `qfrc_bias` is one step behind": test_01_bias_stale_after_mj_step,
        "`TypeError: result should have length nv`": test_01_rne_output_length,
        "`d.qfrc_gravcomp` is all zeros": test_01_qfrc_gravcomp_is_not_gravity,
        "the arm is pulled toward q = 0": test_01_servos_fight_the_controller,
    },
    "02_mass_matrix": {
        "`AttributeError: 'mujoco._structs.MjData' object has no attribute 'qM'`": test_02_qM_is_gone,
        "`TypeError: dst should be of shape (nv, nv)`": test_02_fullM_output_shape,
        "M belongs to another pose": test_02_stale_mass_matrix,
        "M from `mj_rne` is short by exactly 0.1": test_02_rne_columns_miss_armature,
        "every column of M from `mj_rne` is off by the same vector": test_02_rne_columns_keep_gravity,
        "M from `mj_rne` changes with q̇": test_02_rne_columns_depend_on_qvel,
        "`d.energy` stays `[0, 0]`": test_02_energy_flag_and_mj_forward,
        "kinetic energy is twice `d.energy[1]`": test_02_kinetic_energy_twice,
    },
}


# The Euler–Lagrange and task-space exercises' rows: reproduced in tests/test_lagrangian_exercises.py
from test_lagrangian_exercises import (  # noqa: E402
    test_row_c_twice_or_half_mdot,
    test_row_gravity_from_potential_zeros,
    test_row_lambda_tiny,
    test_row_potential_body_origins,
)

COVERED["01_mj_rne"].update({
    "`potential_energy` is a little off at every pose": test_row_potential_body_origins,
    "`gravity_from_potential` returns zeros": test_row_gravity_from_potential_zeros,
})
COVERED["02_mass_matrix"].update({
    "C q̇ is twice the velocity term, or C = ½Ṁ": test_row_c_twice_or_half_mdot,
    "Λ is tiny": test_row_lambda_tiny,
})


def _rows(name: str) -> list[str]:
    nb = nbformat.read(ROOT / "solutions" / f"{name}.ipynb", as_version=4)
    src = nb.cells[-1].source
    assert "## Common failures" in src
    rows = [ln for ln in src.splitlines() if ln.startswith("| ") and not ln.startswith("| symptom")]
    return [r[2:].split(" | ")[0] for r in rows]


@pytest.mark.parametrize("name", list(COVERED))
def test_every_row_is_reproduced(name):
    rows = _rows(name)
    assert len(rows) == len(COVERED[name])
    for row in rows:
        assert any(row.startswith(k) for k in COVERED[name]), f"no test reproduces: {row}"
