"""The Predict boxes of every assignment, and what a submission predicted in them.

Each box has a stable id, a label, a unit and ``measured``: the number the notebook's reveal
cell measures, recomputed here from ``grader.reference`` at the default case (cached per
process). :func:`report` reads the student's values from the submitted notebook *file* with
``day4.predictions.extract`` — static parsing of a hand-written number, never executing
anything — and returns the report JSON's ``predictions`` list
``[{id, label, value, measured, unit}]`` (``value`` None when the box is empty or holds code
instead of a number). Predictions are participation: no points depend on them.

The catalogue without ``measured`` goes into ``day4/assignments.json``
(``python -m grader.bundle --catalog``), for the notebooks' reveal cells and ``make check``.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from day4 import predictions as P


@dataclass(frozen=True)
class Prediction:
    id: str
    label: str
    unit: str
    measured: Callable[[], float]

    def public(self) -> dict[str, str]:
        return {"id": self.id, "label": self.label, "unit": self.unit}


# --- what each box measures (reference physics at the default case) --------------------

def _R():
    from . import reference

    return reference


def _m():
    from day4 import model

    return model.shared_model()


def _home9() -> np.ndarray:
    from day4 import manifest

    return np.r_[manifest.lab().q_home, 0.0, 0.0]


def outstretched() -> np.ndarray:
    """The module's outstretched pose: Q_HOME with joint 2 at π/2 and joint 4 at −0.07 rad."""
    q = _home9()
    q[1], q[3] = np.pi / 2, -0.07
    return q


def _g2(q) -> float:
    return abs(float(_R().gravity(_m(), q)[1]))


def _cq_ratio() -> float:
    R, m, q = _R(), _m(), _home9()
    qd = np.r_[np.full(7, 0.5), 0.0, 0.0]
    c = lambda v: R.bias(m, q, v) - R.gravity(m, q)   # noqa: E731
    return float(np.linalg.norm(c(2 * qd)) / np.linalg.norm(c(qd)))


def _m00_ratio() -> float:
    R, m = _R(), _m()
    return float(R.mass_matrix(m, outstretched())[0, 0] / R.mass_matrix(m, _home9())[0, 0])


def _lambda_xx(q) -> float:
    return float(_R().task_space_inertia(_m(), q)[0, 0])


CATALOG: dict[str, tuple[Prediction, ...]] = {
    "01_mj_rne": (
        Prediction("g2_home", "|g₂| at Q_HOME: joint 2's gravity torque, folded", "N·m",
                   lambda: _g2(_home9())),
        Prediction("g2_out", "|g₂| outstretched: joint 2's gravity torque", "N·m",
                   lambda: _g2(outstretched())),
        Prediction("cq_ratio", "|C q̇| at 1 rad/s over |C q̇| at 0.5 rad/s", "", _cq_ratio),
    ),
    "02_mass_matrix": (
        Prediction("m00_ratio", "M[0,0] outstretched / folded", "", _m00_ratio),
        Prediction("lambda_x_home", "the hand's apparent mass along x at Q_HOME, Λ_xx", "kg",
                   lambda: _lambda_xx(_home9())),
        Prediction("lambda_x_out", "the hand's apparent mass along x outstretched, Λ_xx", "kg",
                   lambda: _lambda_xx(outstretched())),
    ),
}


def catalog(assignment: str) -> tuple[Prediction, ...]:
    return CATALOG.get(assignment, ())


@functools.cache
def measured(assignment: str, pid: str) -> float | None:
    """The box's measured number (cached per process), or None if it cannot be computed."""
    for p in catalog(assignment):
        if p.id == pid:
            try:
                v = float(p.measured())
            except Exception:
                return None
            return v if math.isfinite(v) else None
    return None


def warm_up(assignments: list[str] | None = None) -> None:
    """Compute every measured value once (the grader's warm-up; a batch then pays nothing)."""
    for name in assignments or list(CATALOG):
        for p in catalog(name):
            measured(name, p.id)


def report(assignment: str, nb: Any | None) -> list[dict[str, Any]]:
    """The report's ``predictions`` entries for a submission of ``assignment``.

    ``nb``: the parsed notebook (its cells are read as text), or None when the file could not
    be read — then every box is reported empty.
    """
    values: dict[str, float | None] = {}
    if nb is not None:
        try:
            values = P.extract(nb.get("cells", []) if isinstance(nb, dict) else nb.cells)
        except Exception:   # a malformed cell list: nothing predicted
            values = {}
    out = []
    for p in catalog(assignment):
        out.append({"id": p.id, "label": p.label, "value": values.get(p.id),
                    "measured": measured(assignment, p.id), "unit": p.unit})
    return out
