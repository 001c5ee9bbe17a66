"""Kernel side of a graded function check: call the student's function at hidden cases.

The grader appends one cell per :class:`~grader.checks.base.FunctionCheck` to the
executed notebook, in the same kernel::

    __import__("day4.probe").probe.run("gc_torque", CASES_JSON, OUT_BASE, globals())

:func:`run` looks the student's function up by name in the notebook's namespace, calls
``check.call(fn, case)`` (harness code, never the reference) for every case and writes

* ``OUT_BASE.npz`` — the raw result arrays, ``case{i}_out{j}`` (float64);
* ``OUT_BASE.json`` — per-case errors (exception type and message) or a missing function.

The grader reads both with ``allow_pickle=False``, validates every array and compares it
with its own reference; nothing this module writes is taken as a verdict.
"""
from __future__ import annotations

import copy
import json
import os
from typing import Any

MAX_MESSAGE = 600  # characters of an exception message kept for the report


def missing_message(name: str) -> str:
    return f"function {name} is not defined — was its cell deleted or renamed?"


def _describe(exc: BaseException) -> dict[str, str]:
    if isinstance(exc, NotImplementedError):
        return {"type": "NotImplementedError", "message": "not implemented yet"}
    msg = str(exc)
    if len(msg) > MAX_MESSAGE:
        msg = msg[:MAX_MESSAGE] + "…"
    return {"type": type(exc).__name__, "message": msg}


def run(check_id: str, cases_path: str, out_base: str, namespace: dict[str, Any]) -> None:
    """Call the student's function for every case of ``check_id``; write arrays and errors."""
    import numpy as np

    from grader.checks import registry

    report: dict[str, Any] = {"check": check_id, "missing": None, "errors": {}, "n_cases": 0}
    arrays: dict[str, np.ndarray] = {}
    try:
        chk = registry.find(check_id)
        fn = namespace.get(chk.function)
        with open(cases_path, encoding="utf-8") as f:
            cases = json.load(f)
        report["n_cases"] = len(cases)
        if not callable(fn):
            report["missing"] = missing_message(chk.function)
        else:
            for i, case in enumerate(cases):
                try:
                    result = chk.call(fn, copy.deepcopy(case))
                    for j, a in enumerate(result):
                        arrays[f"case{i}_out{j}"] = np.asarray(a, dtype=float)
                except KeyboardInterrupt:
                    raise  # the grader's timeout: let the cell end
                except BaseException as exc:  # SystemExit too: the student's, reported
                    report["errors"][str(i)] = _describe(exc)
    finally:
        np.savez(out_base + ".npz", **arrays)
        tmp = out_base + ".json.tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(report, f)
        os.replace(tmp, out_base + ".json")


def cell_source(check_id: str, cases_path: str, out_base: str) -> str:
    """The probe cell's code (one line; no names left in the student's namespace)."""
    return (f"__import__('day4.probe').probe.run({check_id!r}, {cases_path!r}, "
            f"{out_base!r}, globals())")
