"""The runtime half of a function check: call the student's function, compare its result.

Runs in the student's kernel (the self-check) and in the grading kernel (the probe's
``call``); ``compare`` also runs in the grader's process. Nothing here knows the reference
physics: ``compare(case, expected, got, alt)`` gets the reference result in ``expected``
and, in ``alt``, what each likely mistake would have returned for the same case
(``{"gravity_only": array, "stale_bias": array, …}``; a missing or ``None`` entry is a
mistake that cannot happen for this case). The grader computes both from
``grader.reference``; the self-check reads them from ``day4/public/`` (precomputed for the
public cases only).

Trajectory mistakes are matched on every :data:`THIN`-th sample (``alt`` holds
``trajectory[::THIN]``): enough to recognise a mistake, a tenth of the data to ship.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping

import numpy as np

Case = dict[str, Any]          # JSON-safe: floats, ints, bools, str, lists of floats
Result = tuple[np.ndarray, ...]
Alternatives = Mapping[str, "np.ndarray | None"]

THIN = 10   # trajectory alternatives are stored and matched at rows ::THIN


@dataclass
class Verdict:
    """A check's outcome on one case.

    ``mistake``: the id of the likely mistake a failed result matches (``mistakes.LABELS``),
    else None. ``note``: a passing result that is an accepted variant says which (a clock
    one step late, g(q) alone), else None.
    """

    passed: bool
    message: str
    mistake: str | None = None
    note: str | None = None

    @property
    def mistake_label(self) -> str | None:
        from .mistakes import label

        return label(self.mistake)

    def with_message(self, message: str) -> "Verdict":
        """The same verdict (pass/fail, mistake, note) with another message."""
        return replace(self, message=message)


@dataclass(frozen=True)
class RuntimeCheck:
    """What the kernel and the self-check need of a function check (no reference physics)."""

    id: str
    title: str
    function: str                                        # the student function it calls
    n_outputs: int
    call: Callable[[Callable, Case], Result]             # build inputs, call, normalise
    compare: Callable[[Case, Result, Result, Alternatives], Verdict]
    # A simulation: while grading, a case the notebook itself already ran with the same
    # arguments is answered from that run (``day4.callmemo``); hidden cases always run.
    reuse: bool = False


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


def fmt(a: np.ndarray) -> str:
    a = np.asarray(a)
    if a.size > 9:
        return f"array{a.shape} [{', '.join(f'{x:.4g}' for x in a.ravel()[:6])}, …]"
    return np.array2string(a, precision=4, suppress_small=True, max_line_width=120)


_fmt = fmt


def close(expected: np.ndarray, got: np.ndarray, rtol: float, atol: float) -> bool:
    return expected.shape == got.shape and bool(np.allclose(got, expected, rtol=rtol, atol=atol))


# A diagnosis: (mistake id, message, what it gives). The id is a key of
# ``mistakes.LABELS``; "what it gives" is a key of ``alt``, an array, None (does not apply)
# or a function of the case giving one of those.
Diagnosis = tuple[str, str, Any]


def lookup(alt: Alternatives | None, key: str) -> np.ndarray | None:
    """``alt[key]`` as a float array, or None when absent (a lazy mapping may raise)."""
    if alt is None:
        return None
    try:
        a = alt.get(key)
    except Exception:  # a lazily computed mistake that cannot be formed says nothing
        return None
    return None if a is None else np.asarray(a, float)


def _resolve(source: Any, case: Case, alt: Alternatives | None) -> np.ndarray | None:
    if isinstance(source, str):
        return lookup(alt, source)
    if callable(source):
        try:
            source = source(case)
        except Exception:
            return None
    return None if source is None else np.asarray(source, float)


def matches(a: np.ndarray | None, got: np.ndarray, rtol: float, atol: float, thin: int = 1) -> bool:
    """Does ``got`` (thinned to rows ``::thin``) equal the mistake's result ``a``?"""
    if a is None:
        return False
    g = got[::thin] if thin > 1 and got.ndim >= 1 else got
    return close(a, g, max(rtol, 1e-6), max(atol, 1e-8))


def shape_problem(expected: np.ndarray, got: np.ndarray, what: str) -> Verdict | None:
    """A failing verdict when ``got`` has the wrong shape or is not finite, else None."""
    if got.shape != expected.shape:
        hint = ""
        if got.size == expected.size:
            hint = " (same size: reshape it)"
        elif expected.ndim >= 1 and got.ndim >= 1 and got.shape[-1] == 7 and expected.shape[-1] == 9:
            hint = " (all nv = 9 dofs are wanted, fingers included)"
        elif expected.ndim >= 1 and got.ndim >= 1 and got.shape[-1] == 9 and expected.shape[-1] == 7:
            hint = " (only the 7 arm joints are wanted: slice [:7])"
        return Verdict(False, f"{what}: expected shape {expected.shape}, got {got.shape}{hint}",
                       "wrong_shape")
    if not np.all(np.isfinite(got)):
        return Verdict(False, f"{what}: got NaN or inf — {fmt(got)}", "not_finite")
    return None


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
    alt: Alternatives | None = None,
    thin: int = 1,
) -> Verdict:
    """Match within tolerance, else say expected vs got and the likely mistake.

    ``diagnoses`` pairs a mistake (id, message) with what that mistake would return for
    ``case`` (a key of ``alt``, an array, or a function of the case); the first one the
    student's result matches is named (``Verdict.mistake``). ``thin`` > 1: the mistakes'
    arrays are rows ``::thin`` of theirs.
    """
    expected = np.asarray(expected, float)
    got = np.asarray(got, float)
    bad = shape_problem(expected, got, what)
    if bad is not None:
        return bad
    if close(expected, got, rtol, atol):
        err = float(np.max(np.abs(got - expected))) if got.size else 0.0
        return Verdict(True, f"{what} matches the reference (max |Δ| {err:.1e} {unit})")
    mistake, hint = diagnose(case, expected, got, rtol=rtol, atol=atol, diagnoses=diagnoses,
                             alt=alt, thin=thin)
    err = float(np.max(np.abs(got - expected)))
    return Verdict(
        False,
        f"{what}: expected {fmt(expected)}, got {fmt(got)} (max |Δ| {err:.3g} {unit}).{hint}",
        mistake,
    )


def diagnose(case: Case, expected: np.ndarray, got: np.ndarray, *, rtol: float, atol: float,
             diagnoses: tuple[Diagnosis, ...], alt: Alternatives | None = None,
             thin: int = 1) -> tuple[str | None, str]:
    """``(mistake id, " Likely mistake: ….")`` for the first diagnosis ``got`` matches, else
    ``(None, "")``."""
    flipped = -(expected[::thin] if thin > 1 and expected.ndim >= 1 else expected)
    for mistake, message, source in (("sign_flipped", "the sign is flipped", flipped),) + tuple(diagnoses):
        a = _resolve(source, case, alt)
        if matches(a, got, rtol, atol, thin):
            if message.startswith("Only a convention"):
                return mistake, f" {message}."
            return mistake, f" Likely mistake: {message}."
    return None, ""


def tolerances() -> tuple[float, float]:
    from day4 import manifest

    th = manifest.thresholds()
    return th["rtol"], th["atol"]
