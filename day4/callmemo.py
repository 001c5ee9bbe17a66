"""The notebook's own calls of its simulation functions, kept for the grader's probe.

A lab notebook runs ``run_controller`` at the defaults to make its figure and metrics rows;
the probe then calls it again at the very same arguments (the default cases) before the
hidden ones. In a grading kernel (``install``), after every cell each function named by a
check with ``reuse=True`` is wrapped so that its calls are recorded — arguments bound to
the signature with defaults applied, the result deep-copied — and :func:`reusing` answers
the probe's call from a recorded one when the arguments are equal.

This changes nothing that grading relies on. Every answer still comes from the student's
function, and the notebook can make that function return anything for any arguments it
knows, so a recorded call gives the notebook no power it did not have. Default cases are
public; the hidden cases are random and are always called afresh.

A record is kept only for the function object that made it: redefining the function in a
later cell starts afresh. Arguments that are not numbers, booleans, strings, None or
numeric arrays make a call unrecordable; such calls simply run.
"""
from __future__ import annotations

import copy
import functools
import inspect
from typing import Any, Callable

import numpy as np

ORIGINAL = "__day4_recorded__"   # the wrapper's attribute: the function it records
MAX_CALLS = 16                   # the newest calls kept per function
MAX_VALUES = 2_000_000           # numbers in one result: larger results are not kept

_records: dict[int, list[tuple[tuple, Any]]] = {}
_keep: dict[int, Callable] = {}   # keeps each recorded function alive: ids stay unique


def _value_key(v: Any) -> Any:
    if v is None or isinstance(v, (bool, np.bool_, str)):
        return (type(v).__name__, v if not isinstance(v, np.bool_) else bool(v))
    if isinstance(v, (int, float, np.integer, np.floating)):
        return ("num", float(v))
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise _Unkeyable from None
    if a.size > 10_000:
        raise _Unkeyable
    return ("array", a.shape, tuple(a.ravel().tolist()))


class _Unkeyable(Exception):
    pass


def call_key(fn: Callable, args: tuple, kwargs: dict) -> tuple | None:
    """The call's arguments, bound to ``fn``'s signature with defaults, as a hashable key
    (numbers compare as floats, arrays by shape and values); None when not comparable."""
    try:
        bound = inspect.signature(fn).bind(*args, **kwargs)
        bound.apply_defaults()
        return tuple((name, _value_key(v)) for name, v in bound.arguments.items())
    except (TypeError, ValueError, _Unkeyable):
        return None


def _size(result: Any) -> int:
    try:
        return sum(int(np.size(r)) for r in result) if isinstance(result, (tuple, list)) else int(np.size(result))
    except Exception:
        return MAX_VALUES + 1


def recorded(fn: Callable) -> Callable:
    """``fn``, recording each call it returns from."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        result = fn(*args, **kwargs)
        try:
            key = call_key(fn, args, kwargs)
            if key is not None and _size(result) <= MAX_VALUES:
                calls = _records.setdefault(id(fn), [])
                _keep[id(fn)] = fn
                calls.append((key, copy.deepcopy(result)))   # later in-place edits stay out
                del calls[:-MAX_CALLS]
        except Exception:   # recording never changes what the notebook gets
            pass
        return result

    setattr(wrapper, ORIGINAL, fn)
    return wrapper


def reusing(fn: Callable) -> Callable:
    """``fn`` for the probe: a call equal to one the notebook made returns a copy of its
    result; any other call runs."""
    original = getattr(fn, ORIGINAL, None)
    if not callable(original):
        return fn

    def call(*args, **kwargs):
        key = call_key(original, args, kwargs)
        if key is not None:
            for k, result in reversed(_records.get(id(original), [])):
                if k == key:
                    return copy.deepcopy(result)
        return fn(*args, **kwargs)

    return call


def wrap_namespace(namespace: dict, names: set[str]) -> None:
    """Wrap each function named in ``names`` that is not wrapped yet (after every cell)."""
    for name in names:
        fn = namespace.get(name)
        if inspect.isfunction(fn) and not hasattr(fn, ORIGINAL):
            namespace[name] = recorded(fn)


def install(shell) -> None:
    """Record the notebook's calls of every ``reuse`` check's function (grading kernels)."""
    from . import exercises

    names = {c.function for c in exercises.all_checks() if c.reuse}
    shell.events.register("post_run_cell", lambda *_: wrap_namespace(shell.user_ns, names))
