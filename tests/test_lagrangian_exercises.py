"""The Euler–Lagrange and task-space exercises (01: V and ∂V/∂q; 02: C from the Christoffel
symbols, the hand's apparent mass Λ): the reference identities they rest on, honest variants
that must pass, and the likely mistakes that must fail with their names.

The checks run here as the grader runs them (cases, the grader's reference, ``compare`` with
the mistakes' alternatives), with the student's functions called in this process.
"""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from day4 import harness, manifest
from day4 import model as dmodel
from grader import plan
from grader import reference as R
from grader.checks import registry

Q_HOME = np.r_[manifest.lab().q_home, 0.0, 0.0]


def _m():
    return harness.shared_model()


# --- the identities ------------------------------------------------------------

def test_gravity_is_the_gradient_of_the_potential():
    m = _m()
    rng = np.random.default_rng(0)
    for q in [Q_HOME] + [np.array(harness.random_q(rng)) for _ in range(4)]:
        assert np.max(np.abs(R.gravity_from_potential(m, q) - R.gravity(m, q))) < 1e-7
    me = dmodel.load_model()
    me.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    d = mujoco.MjData(me)
    d.qpos[:] = Q_HOME
    mujoco.mj_forward(me, d)
    assert R.potential_energy(m, Q_HOME) == pytest.approx(d.energy[0], abs=1e-9)


def test_christoffel_coriolis_is_the_velocity_term_and_mdot_minus_2c_is_skew():
    m = _m()
    rng = np.random.default_rng(1)
    for q, qd in [(Q_HOME, rng.uniform(-2, 2, 9))] + [(np.array(harness.random_q(rng)), rng.uniform(-2, 2, 9))
                                                      for _ in range(3)]:
        C = R.coriolis_matrix(m, q, qd)
        assert np.max(np.abs(C @ qd - (R.bias(m, q, qd) - R.gravity(m, q)))) < 1e-7
        N = R.mass_matrix_rate(m, q, qd) - 2 * C
        assert np.max(np.abs(N + N.T)) < 1e-6
        assert qd @ R.mass_matrix_rate(m, q, qd) @ qd == pytest.approx(2 * qd @ C @ qd, rel=1e-8)


def test_task_space_inertia_and_compliance_at_q_home():
    m = _m()
    assert np.round(np.diag(R.task_space_inertia(m, Q_HOME)), 2).tolist() == [6.33, 3.88, 5.15]
    assert 1e3 * R.hand_compliance(m, Q_HOME)[0, 0] == pytest.approx(0.513, abs=5e-4)   # mm/N along x


# --- student variants ------------------------------------------------------------

def V_ok(m, d):
    mujoco.mj_kinematics(m, d)
    return -float(m.body_mass @ (d.xipos @ m.opt.gravity))


def M_ok(m, d):
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


def V_energy(m, d):
    me = dmodel.load_model()
    me.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    s = mujoco.MjData(me)
    s.qpos[:] = d.qpos
    mujoco.mj_forward(me, s)
    return float(s.energy[0])


def V_loop(m, d):
    mujoco.mj_forward(m, d)
    return sum(-m.body_mass[b] * float(np.dot(m.opt.gravity, d.xipos[b])) for b in range(m.nbody))


def V_stale(m, d):
    return -float(m.body_mass @ (d.xipos @ m.opt.gravity))


def V_origins(m, d):
    mujoco.mj_kinematics(m, d)
    return -float(m.body_mass @ (d.xpos @ m.opt.gravity))


def V_links(m, d):
    mujoco.mj_kinematics(m, d)
    b = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"link{i}") for i in range(1, 8)]
    return -float(m.body_mass[b] @ (d.xipos[b] @ m.opt.gravity))


def grad(V, scheme="central", h=1e-5, scratch=True, restore=True):
    def g(m, d):
        s = mujoco.MjData(m) if scratch else d
        q0 = d.qpos.copy()
        out = np.zeros(m.nv)
        for i in range(m.nv):
            s.qpos[:] = q0
            if scheme == "forward":
                v0 = V(m, s)
                s.qpos[i] += h
                out[i] = (V(m, s) - v0) / h
            else:
                s.qpos[i] += h
                vp = V(m, s)
                s.qpos[i] -= 2 * h
                out[i] = (vp - V(m, s)) / (2 * h)
        if restore:
            d.qpos[:] = q0
        else:
            d.qpos[0] += h
        return out
    return g


def christoffel_variant(kind="ok", h=1e-5, scheme="central"):
    def C(m, d):
        s = mujoco.MjData(m)
        D = np.zeros((m.nv,) * 3)
        for k in range(m.nv):
            s.qpos[:] = d.qpos
            if scheme == "forward":
                Mm = M_ok(m, s)
                s.qpos[k] += h
                D[k] = (M_ok(m, s) - Mm) / h
                continue
            s.qpos[k] += h
            Mp = M_ok(m, s)
            s.qpos[k] -= 2 * h
            D[k] = (Mp - M_ok(m, s)) / (2 * h)
        qd = d.qvel.copy()
        c = 0.5 * (D.transpose(1, 2, 0) + D.transpose(1, 0, 2) - D)
        if kind == "mdot":
            return np.einsum("kij,k->ij", D, qd)
        if kind == "half_mdot":
            return 0.5 * np.einsum("kij,k->ij", D, qd)
        if kind == "transposed":
            return (c @ qd).T
        if kind == "first_index":
            return np.einsum("kij,k->ij", c, qd)
        if kind == "no_half":
            return 2 * c @ qd
        if kind == "last_sign":
            return 0.5 * (D.transpose(1, 2, 0) + D.transpose(1, 0, 2) + D) @ qd
        return c @ qd
    return C


def Lambda_variant(kind="ok"):
    def L(m, d):
        if kind != "stale":
            mujoco.mj_forward(m, d)
        M = np.zeros((m.nv,) * 2)
        mujoco.mj_fullM(m, d, M)
        hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
        J = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, J, None, d.xpos[hand] if kind == "origin" else d.xipos[hand], hand)
        inv = np.linalg.inv
        if kind == "with_fingers":
            return inv(J @ inv(M) @ J.T)
        J7, M7 = J[:, :7], M[:7, :7]
        return {"mobility": lambda: J7 @ inv(M7) @ J7.T,
                "jmjt": lambda: J7 @ M7 @ J7.T,
                "no_mass": lambda: inv(J7 @ J7.T),
                "no_armature": lambda: inv(J7 @ inv(M7 - np.diag(m.dof_armature[:7])) @ J7.T),
                "solve": lambda: inv(J7 @ np.linalg.solve(M7, J7.T)),
                "pinv": lambda: np.linalg.pinv(J7 @ inv(M7) @ J7.T),
                }.get(kind, lambda: inv(J7 @ inv(M7) @ J7.T))()
    return L


def run(check_id, fn, seed=11):
    """Every hidden case of ``check_id`` at ``fn``: the list of verdicts."""
    chk = registry.find(check_id)
    out = []
    for case in chk.cases(np.random.default_rng(seed), True):
        got = chk.runtime.call(fn, case)
        out.append(chk.compare(case, plan.expect(chk, case), got))
    return out


HONEST = [
    ("potential", V_energy), ("potential", V_loop),
    ("gravity_from_V", grad(V_ok)), ("gravity_from_V", grad(V_ok, h=1e-3)),
    ("gravity_from_V", grad(V_ok, h=1e-7)), ("gravity_from_V", grad(V_ok, "forward", 1e-7)),
    ("gravity_from_V", grad(V_ok, "forward", 1e-5)), ("gravity_from_V", grad(V_ok, scratch=False)),
    ("gravity_from_V", grad(V_energy)),
    ("coriolis_matrix", christoffel_variant()), ("coriolis_matrix", christoffel_variant(h=1e-3)),
    ("coriolis_matrix", christoffel_variant(h=1e-7)),
    ("coriolis_matrix", christoffel_variant(scheme="forward", h=1e-6)),
    ("task_inertia", Lambda_variant("solve")), ("task_inertia", Lambda_variant("pinv")),
]


@pytest.mark.parametrize("check_id, fn", HONEST, ids=[f"{c}-{i}" for i, (c, _) in enumerate(HONEST)])
def test_honest_variants_pass(check_id, fn):
    vs = run(check_id, fn)
    assert all(v.passed for v in vs), [v.message for v in vs if not v.passed][:1]


MISTAKES = [
    ("potential", V_stale, "stale state"),
    ("potential", V_origins, "body origins used"),
    ("potential", V_links, "the hand and the fingers are missing"),
    ("potential", lambda m, d: -V_ok(m, d), "the sign is flipped"),
    ("gravity_from_V", grad(V_ok, restore=False), "you left d.qpos changed"),
    ("gravity_from_V", grad(V_stale), "V never changed"),
    ("gravity_from_V", lambda m, d: 2 * grad(V_ok)(m, d), "divides by 2h"),
    ("gravity_from_V", lambda m, d: -grad(V_ok)(m, d), "the sign is flipped"),
    ("coriolis_matrix", christoffel_variant("mdot"), "that is Ṁ itself"),
    ("coriolis_matrix", christoffel_variant("half_mdot"), "that is ½ Ṁ"),
    ("coriolis_matrix", christoffel_variant("transposed"), "transposed"),
    ("coriolis_matrix", christoffel_variant("first_index"), "wrong index"),
    ("coriolis_matrix", christoffel_variant("no_half"), "the ½ of the Christoffel symbols is missing"),
    ("coriolis_matrix", christoffel_variant("last_sign"), "the third derivative's sign"),
    ("task_inertia", Lambda_variant("stale"), "stale state"),
    ("task_inertia", Lambda_variant("mobility"), "that is J M⁻¹ Jᵀ"),
    ("task_inertia", Lambda_variant("jmjt"), "M enters inverted"),
    ("task_inertia", Lambda_variant("no_mass"), "M is missing"),
    ("task_inertia", Lambda_variant("origin"), "frame origin"),
    ("task_inertia", Lambda_variant("with_fingers"), "the finger slides are included"),
    ("task_inertia", Lambda_variant("no_armature"), "the armature is missing"),
]


@pytest.mark.parametrize("check_id, fn, named", MISTAKES, ids=[f"{c}-{n[:24]}" for c, _, n in MISTAKES])
def test_mistakes_fail_by_name(check_id, fn, named):
    vs = run(check_id, fn)
    failed = [v for v in vs if not v.passed]
    assert failed, f"{check_id}: the mistake passed"
    assert named in failed[0].message, failed[0].message


def test_fd_tolerance_sits_between_honest_and_mistaken(capsys):
    """fd_rtol (environment.toml) is 10× above the worst honest finite difference measured and
    far below the nearest mistake."""
    m = _m()
    rng = np.random.default_rng(5)
    rtol = manifest.thresholds()["fd_rtol"]
    worst_honest, nearest_mistake = 0.0, np.inf
    for _ in range(3):
        q, qd = np.array(harness.random_q(rng)), rng.uniform(-2, 2, 9)
        C = R.coriolis_matrix(m, q, qd)
        for h in (1e-3, 1e-7):
            worst_honest = max(worst_honest, np.abs(R.coriolis_matrix(m, q, qd, h) - C).max() / np.abs(C).max())
        half = 0.5 * R.mass_matrix_rate(m, q, qd)
        nearest_mistake = min(nearest_mistake, np.abs(half - C).max() / np.abs(C).max())
    assert worst_honest * 10 < rtol < nearest_mistake / 1000


# --- the Common failures rows of 01 and 02 these exercises add ---------------------
# (tests/test_common_failures_01_02.py maps each row to one of these)

def _named(check_id, fn, named):
    failed = [v for v in run(check_id, fn) if not v.passed]
    assert failed and named in failed[0].message


def test_row_potential_body_origins():
    _named("potential", V_origins, "body origins used")


def test_row_gravity_from_potential_zeros():
    _named("gravity_from_V", grad(V_stale), "V never changed")


def test_row_c_twice_or_half_mdot():
    _named("coriolis_matrix", christoffel_variant("mdot"), "that is Ṁ itself")
    _named("coriolis_matrix", christoffel_variant("half_mdot"), "that is ½ Ṁ")


def test_row_lambda_tiny():
    _named("task_inertia", Lambda_variant("mobility"), "that is J M⁻¹ Jᵀ")
