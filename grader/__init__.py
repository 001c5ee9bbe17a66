"""Day 4 autograder: reference physics, hidden cases, checks, sandboxed execution, reports.

Instructor side only. Notebooks import the course runtime ``day4``; a grading kernel sees
``day4`` and nothing of this package (see the sandbox in ``grader.sandbox``).
"""
from __future__ import annotations

__version__ = "1.1.0"

import day4 as _day4

_day4.skip_slow_uri_syntax()   # before nbformat (nbclient) loads: 0.75 s per grading process
