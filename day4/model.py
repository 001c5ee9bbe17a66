"""Find, verify and load the Menagerie Panda.

Resolution order: ``$MENAGERIE_PATH`` (a user's own ``mujoco_menagerie`` clone, the seed's
layout) first, else the PyPI wheel named in ``environment.toml``. The XML files are
hashed against the manifest; a mismatch is a visible drift warning, not an error.
"""
from __future__ import annotations

import copy
import functools
import hashlib
import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco

from . import manifest

ENV_VAR = "MENAGERIE_PATH"


class ModelNotFoundError(FileNotFoundError):
    """No Panda scene could be found; the message says how to fix it."""


@dataclass(frozen=True)
class SceneInfo:
    path: Path           # scene.xml
    source: str          # "MENAGERIE_PATH" or the asset package name
    mismatches: tuple[str, ...]   # XML files whose sha256 differs from the manifest

    @property
    def sha256(self) -> str:
        """One digest over the hashed XML files (name-sorted), for reports."""
        h = hashlib.sha256()
        for name in sorted(manifest.model_section()["sha256"]):
            h.update(name.encode())
            h.update(_sha256(self.path.parent / name).encode())
        return h.hexdigest()


def _sha256(path: Path) -> str:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except FileNotFoundError:
        return "missing"


def _wheel_dir() -> Path | None:
    sec = manifest.model_section()
    spec = importlib.util.find_spec(sec["asset_package"])
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0]) / sec["asset_subdir"]


def verify(scene: Path) -> tuple[str, ...]:
    """Names of manifest-hashed XML files beside ``scene`` whose sha256 differs."""
    want = manifest.model_section()["sha256"]
    return tuple(n for n, h in sorted(want.items()) if _sha256(scene.parent / n) != h)


def find_scene() -> SceneInfo:
    """Resolve the Panda scene, check its hashes, and say exactly how to fix a miss."""
    sec = manifest.model_section()
    robot, scene = sec["robot"], sec["scene"]
    env = os.environ.get(ENV_VAR)
    if env:
        path = Path(env).expanduser() / robot / scene
        if not path.is_file():
            raise ModelNotFoundError(
                f"{ENV_VAR}={env} but {path} does not exist. Point {ENV_VAR} at the folder "
                f"that contains {robot}/ (your mujoco_menagerie clone), or unset it to use "
                f"the {sec['asset_package']} wheel."
            )
        source = ENV_VAR
    else:
        base = _wheel_dir()
        path = base / robot / scene if base else Path()
        if base is None or not path.is_file():
            pin = manifest.pins().get(sec["asset_package"].replace("_", "-"), "?")
            raise ModelNotFoundError(
                f"The Panda scene was not found. Either run `make lab` (it installs "
                f"{sec['asset_package'].replace('_', '-')}=={pin} into .venv), or "
                f"`pip install {sec['asset_package'].replace('_', '-')}=={pin}`, or set "
                f"{ENV_VAR} to your mujoco_menagerie clone (the folder containing {robot}/)."
            )
        source = sec["asset_package"]
    return SceneInfo(path=path, source=source, mismatches=verify(path))


def check_drift(info: SceneInfo | None = None) -> list[str]:
    """Drift messages (mujoco version, model hash); each is printed once per process."""
    info = info or find_scene()
    msgs = []
    if (m := manifest.mujoco_drift()) is not None:
        msgs.append(m)
    if info.mismatches:
        msgs.append(
            f"model files {', '.join(info.mismatches)} in {info.path.parent} differ from the "
            f"sha256 in environment.toml (Menagerie {manifest.model_section()['menagerie_version']})"
        )
    for m in msgs:
        if m not in _seen:
            _seen.add(m)
            manifest.warn_drift(m)
    return msgs


_seen: set[str] = set()  # drift messages already printed in this process


@functools.cache
def _compiled(path: str, payload_mass: float) -> mujoco.MjModel:
    if payload_mass == 0.0:
        return mujoco.MjModel.from_xml_path(path)
    lab = manifest.lab()
    spec = mujoco.MjSpec.from_file(path)
    hand = spec.body(manifest.model_section()["hand_body"])
    body = hand.add_body(name="payload", pos=[0.0, 0.0, lab.payload_offset])
    body.add_geom(
        name="payload",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[lab.payload_radius, 0.0, 0.0],
        mass=payload_mass,
        contype=0,
        conaffinity=0,
        rgba=[0.9, 0.3, 0.1, 1.0],
    )
    return spec.compile()


def load_model(*, payload_mass: float = 0.0, actuation: bool = False) -> mujoco.MjModel:
    """A fresh copy of the Panda scene model.

    Args:
        payload_mass: kg of a collision-free sphere ``payload_offset`` m along the hand's
            z axis (the lab's unmodeled payload); 0 for the nominal model.
        actuation: keep the Menagerie position servos. They are disabled by default
            (``mjDSBL_ACTUATION``): with ``ctrl = 0`` they pull the arm to q = 0 and fight
            any torque controller written on ``qfrc_applied``.

    Example:
        >>> m = load_model()
        >>> (m.nq, m.nv, m.nu, m.opt.timestep)
        (9, 9, 8, 0.002)
    """
    info = find_scene()
    check_drift(info)
    m = copy.copy(_compiled(str(info.path), float(payload_mass)))
    if not actuation:
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ACTUATION
    return m


def load(**kwargs) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """``(model, data)`` in one call; keyword arguments as for :func:`load_model`."""
    m = load_model(**kwargs)
    return m, mujoco.MjData(m)


def describe(info: SceneInfo | None = None) -> str:
    """One line for notebook headers and reports: versions, model source, hash status."""
    info = info or find_scene()
    check_drift(info)  # the visible warning comes first, at the top of every notebook
    status = "sha256 ok" if not info.mismatches else f"sha256 DIFFERS ({', '.join(info.mismatches)})"
    return (
        f"mujoco {mujoco.__version__} · Panda from {info.source} "
        f"(Menagerie {manifest.model_section()['menagerie_version']}, {status})"
    )
