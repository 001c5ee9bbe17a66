"""Instant feedback inside a notebook: ``check("rne_bias", bias_forces)``.

Runs the grader's own runtime check (``day4.exercises``: the same ``call`` and ``compare``
the grader uses) at the student's function on the public cases — the default case and a
few seeded others — with the reference results and the likely mistakes' arrays
precomputed in ``day4/public/`` (``python -m grader.public``). Nothing here needs the
``grader`` package. While grading (``DAY4_GRADING=1`` in the kernel) self-checks are
skipped: the grader recomputes everything itself at hidden inputs.
"""
from __future__ import annotations

import os
from typing import Callable

from . import exercises
from .exercises import public
from .exercises.base import ResultError, RuntimeCheck, Verdict

GRADING_ENV = "DAY4_GRADING"


def grading() -> bool:
    return os.environ.get(GRADING_ENV) == "1"


def not_implemented_message(name: str) -> str:
    return f"⏳ {name} is not implemented yet — fill it in where it says TODO, then re-run this cell."


def _check_id(check) -> str:
    return check if isinstance(check, str) else check.id


def run(check, fn: Callable) -> list[Verdict]:
    """Evaluate ``check`` (an id, or anything with ``.id``) at ``fn`` on its public cases."""
    rt: RuntimeCheck = exercises.find(_check_id(check))
    try:
        stored = public.cases(rt.id)
    except (public.MissingData, KeyError) as exc:  # a broken install: say so in one line
        return [Verdict(False, f"⚠ cannot self-check {rt.id}: {exc}")]
    verdicts = []
    for pc in stored:
        try:
            got = rt.call(fn, pc.case)
        except NotImplementedError:
            return [Verdict(False, not_implemented_message(f"`{rt.function}`"))]
        except ResultError as exc:
            verdicts.append(Verdict(False, f"{rt.function} returned the wrong kind of value: {exc}"))
            continue
        except Exception as exc:  # the student's bug, reported, never re-raised
            verdicts.append(Verdict(False, f"{rt.function} raised {type(exc).__name__}: {exc}"))
            continue
        if len(got) != len(pc.expected):
            verdicts.append(Verdict(False, f"expected {len(pc.expected)} outputs, got {len(got)}"))
            continue
        verdicts.append(rt.compare(pc.case, pc.expected, got, pc.alt))
    return verdicts


class CheckOutcome:
    """What :func:`check` returns: truthy when every case passed; displays nothing.

    A self-check cell's last expression is the ``check(...)`` call, so its value would be
    echoed as ``True``/``False`` under the report; this object keeps the output to the report.
    """

    __slots__ = ("check_id", "passed")

    def __init__(self, check_id: str, passed: bool) -> None:
        self.check_id, self.passed = check_id, passed

    def __bool__(self) -> bool:
        return self.passed

    def __repr__(self) -> str:
        return f"CheckOutcome({self.check_id!r}, passed={self.passed})"

    def _ipython_display_(self) -> None:  # the printed report already said it
        pass


def check(check_id: str, fn: Callable) -> CheckOutcome:
    """Print a ✓/✗ report for one exercise; the result is truthy when every case passed."""
    return CheckOutcome(check_id, _check(check_id, fn))


def _check(check_id: str, fn: Callable) -> bool:
    chk = exercises.find(check_id)  # KeyError: not a function check
    if grading():
        print(f"· {check_id}: self-check skipped while grading")
        return False
    verdicts = run(chk, fn)
    ok = all(v.passed for v in verdicts)
    n_ok = sum(v.passed for v in verdicts)
    if len(verdicts) == 1 and verdicts[0].message.startswith("⏳"):
        print(verdicts[0].message)
        return False
    head = "✓" if ok else "✗"
    print(f"{head} {check_id} — {chk.title}: {n_ok}/{len(verdicts)} cases pass")  # no timing: stored outputs stay stable
    for i, v in enumerate(verdicts):
        if not v.passed:
            print(f"   case {i}: {v.message}")
            break  # the first failure says enough; fix it and re-run
    else:  # all passed: an accepted variant says which (the grader notes it the same way)
        note = next((v.note for v in verdicts if v.note), None)
        if note:
            print(f"   note: {note}")
    return ok


def _short_not_implemented(shell, etype, value, tb, tb_offset=None):
    """One line instead of a traceback when a cell uses an unfinished exercise."""
    name = str(value).strip("`") or "an exercise this cell needs"
    msg = not_implemented_message(f"`{name}`")
    print(msg)
    return [msg]


def _short_name_error(shell, etype, value, tb, tb_offset=None):
    """A later cell whose input an unfinished exercise never produced: one line, not a traceback."""
    name = getattr(value, "name", None) or str(value)
    msg = (f"⏳ `{name}` is not defined — a cell above that computes it did not finish "
           f"(an exercise it needs not implemented yet?). Fix that cell, then run from there.")
    print(msg)
    return [msg]


_pending = {"seen": False}   # a NotImplementedError happened in this kernel


def _short(shell, etype, value, tb, tb_offset=None):
    if issubclass(etype, NotImplementedError):
        _pending["seen"] = True
        return _short_not_implemented(shell, etype, value, tb, tb_offset)
    return _short_name_error(shell, etype, value, tb, tb_offset)


def _continue_after_pending(result) -> None:
    """post_run_cell: a cell stopped only by an unfinished exercise (its NotImplementedError,
    or a NameError after one) counts as run, so Run All / ``jupyter nbconvert --execute``
    go on to the next self-check instead of stopping there. Other errors stay errors."""
    err = getattr(result, "error_in_exec", None)
    if isinstance(err, NotImplementedError) or (isinstance(err, NameError) and _pending["seen"]):
        result.error_in_exec = None


def install_not_implemented_hook() -> None:
    """In IPython, show NotImplementedError (and the NameErrors it causes in later cells) as
    one clear line each instead of a traceback."""
    try:
        from IPython import get_ipython
    except ImportError:
        return
    ip = get_ipython()
    if ip is not None and not grading():  # the grader wants the real errors, per cell
        ip.set_custom_exc((NotImplementedError, NameError), _short)
        if _continue_after_pending not in ip.events.callbacks.get("post_run_cell", []):
            ip.events.register("post_run_cell", _continue_after_pending)


install_not_implemented_hook()
