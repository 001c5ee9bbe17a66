"""Kernel-side helpers that set up the inputs of student functions.

Runs inside the student's (and the grading) kernel; never imports ``grader.reference``.
"""
from __future__ import annotations

import mujoco
import numpy as np

from . import model as _model


def fresh_model(payload_mass: float = 0.0, actuation: bool = False) -> mujoco.MjModel:
    """A private copy of the Panda model (student code may change options on it)."""
    return _model.load_model(payload_mass=payload_mass, actuation=actuation)


# Above this size a model array is bulk data: the meshes' vertices, normals and faces, the
# textures' pixels, the bounding volumes (~40 MB of the Panda's ~40.4 MB).
_BULK_BYTES = 64 * 1024
_reused: dict = {}


def _dynamics_digest(m: mujoco.MjModel) -> bytes:
    """A digest of every model array of at most ``_BULK_BYTES`` (the bulk data's addresses and
    counts included), and of the options and statistics: ~50 kB, ~0.5 ms."""
    import hashlib

    names = _reused.get("names")
    if names is None:
        names = _reused["names"] = [n for n in dir(m) if not n.startswith("_")
                                    and isinstance(getattr(m, n, None), np.ndarray)
                                    and getattr(m, n).nbytes <= _BULK_BYTES]
    h = hashlib.blake2b(digest_size=16)
    for n in names:
        h.update(getattr(m, n).tobytes())
    for struct in (m.opt, m.stat):
        for n in dir(struct):
            if not n.startswith("_"):
                v = getattr(struct, n)
                if isinstance(v, (int, float, np.ndarray)):
                    h.update(n.encode() + np.asarray(v, dtype=float).tobytes())
    return h.digest()


def bias_model() -> mujoco.MjModel:
    """A private copy of the nominal Panda for one call of a student's bias/gravity function.

    The copy the previous call got when that call left every parameter but the bulk data
    (mesh vertices and faces, texture pixels, bounding volumes) as it was, compared by
    :func:`_dynamics_digest`; else a fresh one. A function that changes its model's dynamics
    never reaches the next case, and one that does not costs no 40 MB copy per case
    (~10–40 ms). The bias at a pose never reads the bulk data (inertias are compiled into
    ``body_inertia``), so every case gets what a fresh copy would give it.
    """
    m = _reused.get("model")
    if m is not None and _dynamics_digest(m) == _reused["digest"]:
        return m
    m = fresh_model()
    _reused.update(model=m, digest=_dynamics_digest(m))
    return m


def shared_model(payload_mass: float = 0.0, actuation: bool = False) -> mujoco.MjModel:
    """The process's read-only Panda (no copy): for code that never changes the model."""
    return _model.shared_model(payload_mass=payload_mass, actuation=actuation)


def unforwarded_data(m: mujoco.MjModel, q, qd=None, seed: int = 7) -> mujoco.MjData:
    """MjData whose qpos/qvel are (q, q̇) but whose computed quantities describe another state.

    This is what ``d`` looks like after you assign ``d.qpos`` yourself: positions and
    velocities are new, everything derived from them (xpos, cinert, qfrc_bias, …) is
    stale. A function that forgets ``mj_forward`` returns values of the decoy state.
    """
    d = mujoco.MjData(m)
    d.qpos[:] = decoy_q(m, seed)
    d.qvel[:] = 0.3
    mujoco.mj_forward(m, d)
    d.qpos[:] = q
    d.qvel[:] = 0.0 if qd is None else qd
    return d


def forwarded_data(m: mujoco.MjModel, q, qd=None) -> mujoco.MjData:
    """MjData at (q, q̇) with position and velocity stages computed (as after ``mj_step1``)."""
    d = mujoco.MjData(m)
    d.qpos[:] = q
    d.qvel[:] = 0.0 if qd is None else qd
    mujoco.mj_fwdPosition(m, d)
    mujoco.mj_fwdVelocity(m, d)
    return d


def decoy_q(m: mujoco.MjModel, seed: int = 7) -> np.ndarray:
    """A fixed in-range configuration, far from typical test poses."""
    rng = np.random.default_rng(seed)
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    return lo + (hi - lo) * rng.uniform(0.2, 0.8, size=m.nq)


def random_q(rng: np.random.Generator, m: mujoco.MjModel | None = None, margin: float = 0.1) -> list[float]:
    """A uniformly random in-range configuration (arm and fingers), as a JSON-safe list."""
    m = m or _model.shared_model()
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    span = hi - lo
    return list(map(float, rng.uniform(lo + margin * span, hi - margin * span)))


def random_vec(rng: np.random.Generator, n: int, scale: float) -> list[float]:
    return list(map(float, rng.uniform(-scale, scale, size=n)))
