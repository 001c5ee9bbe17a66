"""Day 4 autograder: reference physics, hidden cases, checks, sandboxed execution, reports.

Instructor side only. Notebooks import the course runtime ``day4``; a grading kernel sees
``day4`` and nothing of this package (see the sandbox in ``grader.sandbox``).
"""
from __future__ import annotations

__version__ = "1.1.0"
