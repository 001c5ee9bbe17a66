"""The grader half of the checks: cases (hidden ones too), reference results, mistakes.

A :class:`FunctionCheck` pairs a runtime check (``day4.exercises.find(id)``: the student
function's name, ``call`` — harness code that builds the inputs and calls it — and
``compare``) with what only the grader has:

* ``cases(rng, hidden)`` — the self-check's public cases (``rng(0)``, not hidden) or a
  submission's hidden ones (a per-submission seed);
* ``expect(case)`` — the reference result (``grader.reference``);
* ``alternatives(case, expected)`` — a Mapping from a likely mistake's name to what that
  mistake would return for ``case`` (lazy: each one is computed when ``compare`` asks).

The grader sends the cases to the grading kernel, where only ``call`` runs
(``day4.probe``), and compares the returned arrays in its own process:
``chk.compare(case, expected, got)`` = ``runtime.compare(case, expected, got,
chk.alternatives(case, expected))``. The notebook's self-check runs the same runtime
``compare`` on the public cases with the expected results and alternatives precomputed in
``day4/public/`` (``python -m grader.public``), so nothing in the kernel needs this package.

``expect`` and ``alternatives`` import the reference lazily, so importing a check module
never reaches it.

An :class:`ArtifactCheck` is grader-only: a figure, a metrics row, a threshold on the
recomputed metrics. Its ``kind`` names the evaluator in ``grader.artifacts``.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from day4.exercises.base import (  # noqa: F401  (re-exported: the grader's callers use them)
    THIN,
    Case,
    Diagnosis,
    Result,
    ResultError,
    RuntimeCheck,
    Verdict,
    as_result,
    close,
    compare_arrays,
    fmt as _fmt,
    tolerances,
)


# Hidden payload masses (kg) come from this grid, not a continuum: every payload is a model
# compiled from XML (~0.5 s) and cached on disk (~40 MB), so a batch compiles each of these
# once instead of once per submission, and the grader's warm parent loads them all before it
# forks kernels (a kernel would spend ~0.08 s reading and verifying one). Three masses times
# the other random inputs (pose, gains, push, duration) still leave nothing to memorise.
HIDDEN_PAYLOADS = (0.1, 0.3, 0.5)


def hidden_payload(rng: np.random.Generator) -> float:
    """A payload mass (kg) for a hidden case, from :data:`HIDDEN_PAYLOADS`."""
    return float(HIDDEN_PAYLOADS[int(rng.integers(len(HIDDEN_PAYLOADS)))])


class Lazy(Mapping):
    """Mistake name → array, each computed on first access (None: does not apply here).

    A mistake whose computation raises is None too: a diagnosis that cannot be formed says
    nothing.
    """

    def __init__(self, thunks: dict[str, Callable[[], Any]]) -> None:
        self._thunks = dict(thunks)
        self._cache: dict[str, np.ndarray | None] = {}

    def __getitem__(self, key: str) -> np.ndarray | None:
        if key not in self._cache:
            thunk = self._thunks[key]  # KeyError: not a mistake of this check
            try:
                v = thunk()
            except Exception:
                v = None
            self._cache[key] = None if v is None else np.asarray(v, float)
        return self._cache[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._thunks)

    def __len__(self) -> int:
        return len(self._thunks)


def no_alternatives(case: Case, expected: Result | None = None) -> Mapping:
    return {}


def _runtime(check_id: str) -> RuntimeCheck:
    from day4 import exercises

    return exercises.find(check_id)


@dataclass(frozen=True)
class FunctionCheck:
    id: str
    title: str
    points: float
    function: str                                   # the student function it calls
    cases: Callable[[np.random.Generator, bool], list[Case]]
    call: Callable[[Callable, Case], Any]           # kernel side: run the student function
    expect: Callable[[Case], Any]                   # grader side: the reference result
    compare: Callable[..., Verdict]                 # (case, expected, got[, alt]) -> Verdict
    depends: tuple[str, ...] = ()                   # other student functions it needs
    alternatives: Callable[..., Mapping] = no_alternatives

    @property
    def runtime(self) -> RuntimeCheck:
        """The kernel-side half (``day4.exercises``), by this check's id."""
        return _runtime(self.id)


def function_check(check_id: str, points: float, cases, expect, alternatives=no_alternatives,
                   depends: tuple[str, ...] = ()) -> FunctionCheck:
    """A FunctionCheck whose title, function, ``call`` and ``compare`` are its runtime half's.

    ``compare(case, expected, got)`` builds ``alt`` from ``alternatives(case, expected)``
    (lazy); pass ``alt`` to compare with other alternatives (the self-check's stored ones).
    """
    rt = _runtime(check_id)

    def compare(case: Case, expected, got, alt: Mapping | None = None) -> Verdict:
        if alt is None:
            alt = alternatives(case, expected)
        return rt.compare(case, expected, got, alt)

    return FunctionCheck(check_id, rt.title, points, rt.function, cases, rt.call, expect,
                         compare, tuple(depends), alternatives)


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
