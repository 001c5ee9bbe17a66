"""The check framework shared by the notebooks' self-checks and the autograder.

A :class:`FunctionCheck` calls one student function at a list of cases and compares each
result with the reference physics. The *same* object serves both sides:

* in a notebook, ``day4.selfcheck.check(id, fn)`` runs ``cases(rng(0), hidden=False)``
  in the student's kernel and prints feedback at once;
* the grader draws ``cases(rng(seed), hidden=True)`` with a per-submission seed, sends
  them to the grading kernel, where only ``call`` runs (``day4.harness``), and compares
  the returned arrays in its own process, where ``expect`` runs.

``call`` is harness code (builds model and data, calls the student function); it never
touches ``grader.reference``. ``expect`` and ``compare`` import the reference lazily, so
importing a check module inside a grading kernel never reaches the reference.

An :class:`ArtifactCheck` is grader-only: a figure, a metrics row, a threshold on the
recomputed metrics. Its ``kind`` names the evaluator in ``grader.artifacts``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

Case = dict[str, Any]          # JSON-safe: floats, ints, bools, str, lists of floats
Result = tuple[np.ndarray, ...]


@dataclass
class Verdict:
    passed: bool
    message: str


@dataclass(frozen=True)
class FunctionCheck:
    id: str
    title: str
    points: float
    function: str                                   # the student function it calls
    cases: Callable[[np.random.Generator, bool], list[Case]]
    call: Callable[[Callable, Case], Any]           # kernel side: run the student function
    expect: Callable[[Case], Any]                   # grader side: the reference result
    compare: Callable[[Case, Result, Result], Verdict]
    depends: tuple[str, ...] = ()                   # other student functions it needs


@dataclass(frozen=True)
class ArtifactCheck:
    id: str
    title: str
    points: float
    kind: str                                       # evaluator name in grader.artifacts
    params: dict[str, Any] = field(default_factory=dict)


Check = FunctionCheck | ArtifactCheck


@dataclass(frozen=True)
class Exercise:
    """One function the student fills: its name, signature, units and shapes."""

    name: str
    signature: str
    doc: str


@dataclass(frozen=True)
class Assignment:
    name: str                                       # "03_gravity_comp_lab"
    title: str
    exercises: tuple[Exercise, ...]
    checks: tuple[Check, ...]

    @property
    def max_score(self) -> float:
        return float(sum(c.points for c in self.checks))

    def check(self, check_id: str) -> Check:
        for c in self.checks:
            if c.id == check_id:
                return c
        raise KeyError(f"{self.name} has no check {check_id!r}")


# ---------------------------------------------------------------------------
# Normalising and comparing results
# ---------------------------------------------------------------------------


class ResultError(ValueError):
    """A student function returned something that is not the documented array(s)."""


def as_result(value: Any, n: int = 1) -> Result:
    """Turn a student return value into ``n`` float arrays, or raise ResultError saying why."""
    if n == 1:
        value = (value,)
    elif not isinstance(value, (tuple, list)) or len(value) != n:
        raise ResultError(f"expected a tuple of {n} arrays, got {type(value).__name__}")
    out = []
    for v in value:
        if v is None:
            raise ResultError("got None — did you forget `return`?")
        try:
            a = np.array(v, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ResultError(f"expected numbers, got {type(v).__name__} ({exc})") from None
        out.append(a)
    return tuple(out)


def _fmt(a: np.ndarray) -> str:
    a = np.asarray(a)
    if a.size > 9:
        return f"array{a.shape} [{', '.join(f'{x:.4g}' for x in a.ravel()[:6])}, …]"
    return np.array2string(a, precision=4, suppress_small=True, max_line_width=120)


def close(expected: np.ndarray, got: np.ndarray, rtol: float, atol: float) -> bool:
    return expected.shape == got.shape and bool(np.allclose(got, expected, rtol=rtol, atol=atol))


Diagnosis = tuple[str, Callable[[Case], np.ndarray | None]]   # (likely mistake, what it gives)


def compare_arrays(
    case: Case,
    expected: np.ndarray,
    got: np.ndarray,
    *,
    what: str,
    unit: str,
    rtol: float,
    atol: float,
    diagnoses: tuple[Diagnosis, ...] = (),
) -> Verdict:
    """Match within tolerance, else say expected vs got and the likely mistake.

    ``diagnoses`` pairs a message with a function giving what that mistake would return
    for ``case``; the first one the student's result matches is named.
    """
    expected = np.asarray(expected, float)
    got = np.asarray(got, float)
    if got.shape != expected.shape:
        hint = ""
        if got.size == expected.size:
            hint = " (same size: reshape it)"
        elif expected.ndim >= 1 and got.ndim >= 1 and got.shape[-1] == 7 and expected.shape[-1] == 9:
            hint = " (all nv = 9 dofs are wanted, fingers included)"
        elif expected.ndim >= 1 and got.ndim >= 1 and got.shape[-1] == 9 and expected.shape[-1] == 7:
            hint = " (only the 7 arm joints are wanted: slice [:7])"
        return Verdict(False, f"{what}: expected shape {expected.shape}, got {got.shape}{hint}")
    if not np.all(np.isfinite(got)):
        return Verdict(False, f"{what}: got NaN or inf — {_fmt(got)}")
    if close(expected, got, rtol, atol):
        err = float(np.max(np.abs(got - expected))) if got.size else 0.0
        return Verdict(True, f"{what} matches the reference (max |Δ| {err:.1e} {unit})")
    hint = ""
    for message, alt in (("the sign is flipped", lambda c: -expected),) + tuple(diagnoses):
        try:
            a = alt(case)
        except Exception:  # a diagnosis that cannot be formed says nothing
            a = None
        if a is not None and close(np.asarray(a, float), got, max(rtol, 1e-6), max(atol, 1e-8)):
            hint = f" Likely mistake: {message}."
            break
    err = float(np.max(np.abs(got - expected)))
    return Verdict(
        False,
        f"{what}: expected {_fmt(expected)}, got {_fmt(got)} (max |Δ| {err:.3g} {unit}).{hint}",
    )


def tolerances() -> tuple[float, float]:
    from day4 import manifest

    th = manifest.thresholds()
    return th["rtol"], th["atol"]
