"""Day 4 course runtime: what the notebooks import (and all a grading kernel can see).

``day4.model`` loads the Panda, ``day4.selfcheck`` gives instant feedback on the public
cases, ``day4.plots`` / ``day4.outputs`` / ``day4.metrics`` write the lab's figure and
metrics row. The grading side — reference physics, hidden cases, checks, the sandbox —
lives in the separate ``grader`` package, which is never mounted into a grading kernel
and never shipped in the student bundle.
"""
from __future__ import annotations

__version__ = "1.1.0"


def skip_slow_uri_syntax() -> None:
    """Keep ``rfc3987_syntax`` from loading in a process that only runs notebooks.

    jsonschema imports it when present (Jupyter's dependencies install it), and it builds
    38 parsers at import: 0.75 s of the 0.86 s that ``import nbformat`` takes. jsonschema
    uses it only for the "iri" formats, which notebook validation never checks. Call before
    anything imports nbformat; a no-op once it is loaded.
    """
    import sys

    sys.modules.setdefault("rfc3987_syntax", None)  # type: ignore[arg-type]  # None: ImportError
