"""Day 4 course runtime: what the notebooks import (and all a grading kernel can see).

``day4.model`` loads the Panda, ``day4.selfcheck`` gives instant feedback on the public
cases, ``day4.plots`` / ``day4.outputs`` / ``day4.metrics`` write the lab's figure and
metrics row. The grading side — reference physics, hidden cases, checks, the sandbox —
lives in the separate ``grader`` package, which is never mounted into a grading kernel
and never shipped in the student bundle.
"""
from __future__ import annotations

__version__ = "1.1.0"
