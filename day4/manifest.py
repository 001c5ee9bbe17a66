"""The reproducibility manifest (``environment.toml``), loaded once and served as typed values."""
from __future__ import annotations

import functools
import os
import tomllib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
MANIFEST_ENV = "DAY4_MANIFEST"


def manifest_path() -> Path:
    """``$DAY4_MANIFEST`` if set, else the repository's ``environment.toml``."""
    return Path(os.environ.get(MANIFEST_ENV, REPO_ROOT / "environment.toml"))


@functools.cache
def load(path: str | None = None) -> dict[str, Any]:
    """Parse the manifest (cached). Raises ``FileNotFoundError`` with the path when missing."""
    p = Path(path) if path else manifest_path()
    with open(p, "rb") as f:
        return tomllib.load(f)


@dataclass(frozen=True)
class LabConfig:
    """The gravity-compensation lab's constants (``[lab]``), as numpy arrays where vectors."""

    timestep: float
    duration: float
    q_home: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    push_force: float
    push_window: tuple[float, float]
    steady_window: tuple[float, float]
    error_joints: tuple[int, ...]
    payload_mass: float
    payload_offset: float
    payload_radius: float

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.timestep))


@dataclass(frozen=True)
class CTConfig:
    """The computed-torque side quest's constants (``[computed_torque]``)."""

    amplitude: float
    frequency: float
    duration: float
    settle_time: float
    torque_limit: np.ndarray
    mass_error: float


def lab() -> LabConfig:
    s = load()["lab"]
    return LabConfig(
        timestep=float(s["timestep"]),
        duration=float(s["duration"]),
        q_home=np.array(s["q_home"], dtype=float),
        kp=np.array(s["kp"], dtype=float),
        kd=np.array(s["kd"], dtype=float),
        push_force=float(s["push_force"]),
        push_window=tuple(s["push_window"]),
        steady_window=tuple(s["steady_window"]),
        error_joints=tuple(int(j) for j in s["error_joints"]),
        payload_mass=float(s["payload_mass"]),
        payload_offset=float(s["payload_offset"]),
        payload_radius=float(s["payload_radius"]),
    )


def computed_torque() -> CTConfig:
    s = load()["computed_torque"]
    return CTConfig(
        amplitude=float(s["amplitude"]),
        frequency=float(s["frequency"]),
        duration=float(s["duration"]),
        settle_time=float(s["settle_time"]),
        torque_limit=np.array(s["torque_limit"], dtype=float),
        mass_error=float(s["mass_error"]),
    )


def thresholds() -> dict[str, float]:
    return {k: float(v) for k, v in load()["thresholds"].items()}


def model_section() -> dict[str, Any]:
    return load()["model"]


def pins() -> dict[str, str]:
    """Every exact pin, all groups merged: ``{"mujoco": "4.0.1", ...}``."""
    out: dict[str, str] = {}
    for group in load()["packages"].values():
        out.update(group)
    return out


class DriftWarning(UserWarning):
    """The running environment differs from the manifest: reference numbers may not hold."""


# warn_drift already prints a visible line; the warning is for code (pytest.warns, -W error).
# Appended, so a user's own -W filter still takes precedence.
warnings.filterwarnings("ignore", category=DriftWarning, append=True)


def mujoco_drift() -> str | None:
    """A message when the running mujoco differs from the pinned one, else None."""
    import mujoco

    want = load()["packages"]["runtime"]["mujoco"]
    if mujoco.__version__ != want:
        return f"mujoco {mujoco.__version__} is running but environment.toml pins {want}"
    return None


def warn_drift(message: str) -> None:
    """Print a visible DRIFT line (students see it in the notebook) and raise a warning."""
    print(f"⚠ DRIFT: {message} — reference numbers in this module may not hold.")
    warnings.warn(message, DriftWarning, stacklevel=2)
