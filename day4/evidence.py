"""The kernel's side of the one channel from a grading kernel to the grader.

Everything the grader takes from a kernel — the probe's results, the plotted data captured at
``savefig``, the rows ``log_row`` wrote — is one display message of type :data:`MIME` on this
kernel's own Jupyter IOPub socket (unix sockets in a folder only this kernel and the grader
see). The grader caps each message's size before decoding it, reads only messages whose
parent is a cell it knows, and validates every field (``grader.evidence``). Arrays travel as
an uncompressed ``.npz`` (no pickle), base64-encoded.
"""
from __future__ import annotations

import base64
import io
from typing import Any

MIME = "application/x-day4-evidence+json"
MAX_POINTS = 20_000       # per plotted line: a lab trajectory has 2 500
MAX_LINES = 64            # per Axes
MAX_AXES = 16             # per figure


def series_key(axes: int, line: int, xy: str) -> str:
    """The name of one plotted line's x or y data in a savefig record's ``npz``."""
    return f"a{axes}l{line}{xy}"


def encode_arrays(arrays: dict[str, Any]) -> str:
    import numpy as np

    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v, dtype=float) for k, v in arrays.items()})
    return base64.b64encode(buf.getvalue()).decode("ascii")


def publish(record: dict) -> None:
    """Send ``record`` (JSON types only) to the grader; outside a kernel, do nothing."""
    try:
        from IPython.display import publish_display_data
    except ImportError:
        return
    publish_display_data({MIME: record})
