"""Kernel side of the graded function checks: call the student's functions at the grader's cases.

After the notebook's own cells, the grader runs **one** probe cell in the same kernel::

    __import__('day4.probe').probe.run_all(CASES_JSON, globals())

``CASES_JSON`` maps each check id to its list of cases (inputs only: the grader keeps the
expected results). :func:`run_all` looks each student function up by name in the notebook's
namespace, calls it through the check's runtime ``call`` (``day4.exercises``: harness code,
no reference physics) for every case, and publishes one evidence record per check as soon as
it is done (so a check that hangs or kills the kernel costs only itself):
``{"kind": "probe", "check", "n_cases", "missing", "errors", "npz"}`` — the raw result arrays
``case{i}_out{j}`` as an uncompressed ``.npz`` and per-case exceptions (type and message).

The grader validates every array and compares it with its own reference in its own process;
nothing this module sends is taken as a verdict.
"""
from __future__ import annotations

import copy
import json
from typing import Any

from . import evidence

MAX_MESSAGE = 600  # characters of an exception message kept for the report


def missing_message(name: str) -> str:
    return f"function {name} is not defined — was its cell deleted or renamed?"


def _describe(exc: BaseException) -> dict[str, str]:
    if isinstance(exc, NotImplementedError):
        return {"type": "NotImplementedError", "message": "not implemented yet"}
    msg = str(exc)
    if len(msg) > MAX_MESSAGE:
        msg = msg[:MAX_MESSAGE] + "…"
    return {"type": type(exc).__name__[:80], "message": msg}


def call_check(check_id: str, cases: list[dict], namespace: dict[str, Any]) -> dict:
    """The evidence record of one check: results as npz, errors per case, or a missing function."""
    from . import exercises

    chk = exercises.find(check_id)
    record: dict[str, Any] = {"kind": "probe", "check": check_id, "n_cases": len(cases),
                              "missing": None, "errors": {}, "npz": ""}
    fn = namespace.get(chk.function)
    if not callable(fn):
        record["missing"] = missing_message(chk.function)
        return record
    if chk.reuse:
        from . import callmemo

        fn = callmemo.reusing(fn)
    arrays = {}
    for i, case in enumerate(cases):
        try:
            result = chk.call(fn, copy.deepcopy(case))
            for j, a in enumerate(result):
                arrays[f"case{i}_out{j}"] = a
        except KeyboardInterrupt:
            raise  # the grader's timeout: let the cell end
        except BaseException as exc:  # SystemExit too: the student's, reported
            record["errors"][str(i)] = _describe(exc)
    record["npz"] = evidence.encode_arrays(arrays)
    return record


def run_all(cases_json: str, namespace: dict[str, Any]) -> None:
    """Probe every check in ``cases_json`` (``{check_id: [case, ...]}``), in order."""
    for check_id, cases in json.loads(cases_json).items():
        evidence.publish(call_check(check_id, cases, namespace))


def cell_source(cases: dict[str, list[dict]]) -> str:
    """The probe cell's code (one line; leaves no names in the student's namespace)."""
    return f"__import__('day4.probe').probe.run_all({json.dumps(cases)!r}, globals())"
