"""Day 4 dynamics course package: model loading, reference physics, self-checks, autograder.

Students import ``grader.model`` (load the Panda) and ``grader.selfcheck`` (instant
feedback). ``grader.reference`` holds the reference physics; inside a grading kernel it
is not importable.
"""
from __future__ import annotations

__version__ = "1.0.0"
