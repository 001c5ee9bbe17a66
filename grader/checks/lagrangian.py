"""The Euler–Lagrange exercises of 01 and 02 and the task-space one of 02: cases,
reference, mistakes. The runtime half (``call``, ``compare``) is ``day4.exercises.lagrangian``.

01 computes V(q) and g(q) = ∂V/∂q, which meets ``mj_rne``'s bias at rest; 02 computes
C(q, q̇) from the Christoffel symbols of M(q), which meets ``qfrc_bias − g``, and the hand's
apparent mass Λ(q). Every student function gets ``d`` as after assigning ``d.qpos``/``d.qvel``
yourself: a forgotten ``mj_forward`` gives the decoy state's values, which the diagnoses name.
"""
from __future__ import annotations

import mujoco
import numpy as np

from day4 import harness, manifest
from day4.exercises.a01 import data as _data
from .base import Case, Exercise, Lazy, function_check

ARM = 7
QD_SCALE = 2.0   # rad/s, as in 01

EXERCISES_01 = (
    Exercise(
        "potential_energy",
        "potential_energy(m: MjModel, d: MjData) -> float  # J",
        "V(q): the gravitational potential energy of every body at d.qpos (zero at height "
        "z = 0). d.qpos is set but nothing has been computed for it yet.",
    ),
    Exercise(
        "gravity_from_potential",
        "gravity_from_potential(m: MjModel, d: MjData) -> np.ndarray  # (nv,) N·m",
        "g(q) = ∂V/∂q at d.qpos, from your potential_energy alone (no mj_rne, no "
        "qfrc_bias); d.qpos must be the same after the call.",
    ),
)

EXERCISES_02 = (
    Exercise(
        "coriolis_matrix",
        "coriolis_matrix(m: MjModel, d: MjData) -> np.ndarray  # (nv, nv) N·m·s/rad",
        "C(q, q̇) at d.qpos, d.qvel built from the Christoffel symbols of M(q) (the C for "
        "which Ṁ − 2C is skew-symmetric), from your mass_matrix alone; d.qpos and d.qvel "
        "must be the same after the call.",
    ),
    Exercise(
        "task_space_inertia",
        "task_space_inertia(m: MjModel, d: MjData) -> np.ndarray  # (3, 3) kg",
        "Λ(q): the apparent mass of the hand's centre of mass in linear motion (f = Λ ẍ from "
        "rest), the 7 arm joints moving and the finger slides held. d.qpos is set but "
        "nothing has been computed for it yet.",
    ),
)


def _home() -> list[float]:
    return list(map(float, manifest.lab().q_home)) + [0.0, 0.0]


def _cases(default_qd: float, n_hidden: int = 3, n_public: int = 1):
    def cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
        nv = len(_home())
        out: list[Case] = [{"q": _home(), "qd": [default_qd] * ARM + [0.0, 0.0]}]
        for _ in range(n_hidden if hidden else n_public):
            out.append({"q": harness.random_q(rng), "qd": harness.random_vec(rng, nv, QD_SCALE)})
        return out
    return cases


def _run_mistake(mistake, case: Case):
    m, d = _data(case)
    return np.asarray(mistake(m, d), float)


def _m():
    return harness.shared_model()


# --- potential_energy ----------------------------------------------------------

def _V(m, d, point: str = "xipos", bodies=None) -> float:
    """V from d's (possibly stale) positions: what a student's sum gives."""
    pos = getattr(d, point)
    b = slice(None) if bodies is None else bodies
    return -float(m.body_mass[b] @ (pos[b] @ m.opt.gravity))


def _links(m) -> list[int]:
    return [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"link{i}") for i in range(1, 8)]


def _V_expect(case: Case):
    from .. import reference as R

    return (np.asarray(R.potential_energy(_m(), case["q"])),)


def _V_alternatives(case: Case, expected=None) -> Lazy:
    def fresh(point="xipos", bodies=None):
        def f():
            m, d = _data(case)
            mujoco.mj_kinematics(m, d)
            return np.asarray(_V(m, d, point, bodies(m) if bodies else None))
        return f

    return Lazy({
        "stale": lambda: np.asarray(_run_mistake(lambda m, d: _V(m, d), case)),
        "body_origins": fresh("xpos"),
        "links_only": fresh(bodies=_links),
    })


# --- gravity_from_potential ----------------------------------------------------

def _gV_expect(case: Case):
    from .. import reference as R

    return (R.gravity_from_potential(_m(), case["q"]), np.array(case["q"], float))


def _gV_alternatives(case: Case, expected=None) -> Lazy:
    g = lambda: (expected[0] if expected is not None else _gV_expect(case)[0])  # noqa: E731
    return Lazy({
        "constant_V": lambda: np.zeros(_m().nv),
        "twice": lambda: 2.0 * g(),
    })


# --- coriolis_matrix -----------------------------------------------------------

def _C_expect(case: Case):
    from .. import reference as R

    return (R.coriolis_matrix(_m(), case["q"], case["qd"]), np.array(case["q"], float),
            np.array(case["qd"], float))


def _C_alternatives(case: Case, expected=None) -> Lazy:
    from .. import reference as R

    m, q, qd = _m(), case["q"], np.array(case["qd"], float)
    D = lambda: R.mass_matrix_gradient(m, q)   # noqa: E731  D[k, i, j] = ∂M_ij/∂q_k
    C = lambda: (expected[0] if expected is not None else _C_expect(case)[0])  # noqa: E731

    def mdot():
        return np.einsum("kij,k->ij", D(), qd)

    def christoffel(sign: float = -1.0):
        d = D()
        return 0.5 * (np.einsum("kij->ijk", d) + np.einsum("jik->ijk", d) + sign * d)

    return Lazy({
        "mdot": mdot,
        "half_mdot": lambda: 0.5 * mdot(),
        "transposed": lambda: C().T,
        "first_index": lambda: np.einsum("kij,k->ij", christoffel(), qd),
        "no_half": lambda: 2.0 * C(),
        "last_sign": lambda: christoffel(+1.0) @ qd,
    })


# --- task_space_inertia --------------------------------------------------------

def _L_expect(case: Case):
    from .. import reference as R

    return (R.task_space_inertia(_m(), case["q"]),)


def _L_alternatives(case: Case, expected=None) -> Lazy:
    from .. import reference as R

    m, q = _m(), case["q"]
    M = lambda: R.mass_matrix(m, q)                 # noqa: E731
    J = lambda: R.hand_jacobian(m, q)              # noqa: E731
    inv = np.linalg.inv

    def stale():
        m2, d = _data(case)
        hand = mujoco.mj_name2id(m2, mujoco.mjtObj.mjOBJ_BODY, manifest.model_section()["hand_body"])
        Jd = np.zeros((3, m2.nv))
        mujoco.mj_jac(m2, d, Jd, None, d.xipos[hand], hand)
        Md = np.zeros((m2.nv, m2.nv))
        mujoco.mj_fullM(m2, d, Md)
        return inv(Jd[:, :ARM] @ inv(Md[:ARM, :ARM]) @ Jd[:, :ARM].T)

    def with_fingers():
        hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, manifest.model_section()["hand_body"])
        d = R.state(m, q)
        Jf = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, Jf, None, d.xipos[hand], hand)
        return inv(Jf @ inv(M()) @ Jf.T)

    arm = lambda: M()[:ARM, :ARM]   # noqa: E731
    return Lazy({
        "stale": stale,
        "mobility": lambda: J() @ inv(arm()) @ J().T,
        "jmjt": lambda: J() @ arm() @ J().T,
        "no_mass": lambda: inv(J() @ J().T),
        "origin": lambda: R.task_space_inertia(m, q, point="origin"),
        "with_fingers": with_fingers,
        "no_armature": lambda: inv(J() @ inv(arm() - np.diag(m.dof_armature[:ARM])) @ J().T),
    })


CHECKS_01 = (
    function_check("potential", 1, _cases(0.0, 3, 2), _V_expect, _V_alternatives),
    function_check("gravity_from_V", 2, _cases(1.0, 3, 2), _gV_expect, _gV_alternatives,
                   depends=("potential_energy",)),
)

CHECKS_02 = (
    function_check("coriolis_matrix", 3, _cases(0.5), _C_expect, _C_alternatives,
                   depends=("mass_matrix",)),
    function_check("task_inertia", 2, _cases(0.0), _L_expect, _L_alternatives),
)
