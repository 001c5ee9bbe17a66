"""The commit a result was produced at — for the ``git_sha`` column of metrics.csv.

Never raises: outside a repository, without git, or on any git failure the answer is
``"nogit"``, so logging a metric can never break a student's run.

Example:
    >>> short_sha("/")                      # not a repository
    'nogit'
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

GIT_DIR_ENV = "DAY4_GIT_DIR"   # a checkout to ask instead of the cwd
GIT_SHA_ENV = "DAY4_GIT_SHA"   # the grader passes the submission's HEAD (its kernel sees no .git)
NOGIT = "nogit"
_TIMEOUT_S = 10.0


def _git(args: list[str], cwd: str | os.PathLike) -> subprocess.CompletedProcess | None:
    """``git <args>`` in ``cwd``; None when git is missing, cwd is gone, or it hangs."""
    try:
        return subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=_TIMEOUT_S,
            # never wait on a prompt or a pager inside a notebook kernel
            env={**os.environ, "GIT_TERMINAL_PROMPT": "0", "GIT_PAGER": "cat"},
        )
    except (OSError, subprocess.SubprocessError, ValueError):
        return None


def short_sha(cwd: str | os.PathLike | None = None) -> str:
    """``git rev-parse --short HEAD`` of ``$DAY4_GIT_DIR`` if set, else of ``cwd``.

    ``cwd`` defaults to the current directory. Returns ``"nogit"`` instead of raising.
    """
    given = os.environ.get(GIT_SHA_ENV)
    if given:
        return given if given == NOGIT or all(c in "0123456789abcdef" for c in given) else NOGIT
    where = os.environ.get(GIT_DIR_ENV) or cwd or Path.cwd()
    proc = _git(["rev-parse", "--short", "HEAD"], where)
    if proc is None or proc.returncode != 0:
        return NOGIT
    sha = proc.stdout.strip()
    return sha if sha and all(c in "0123456789abcdef" for c in sha) else NOGIT


def is_ancestor_or_head(repo: str | os.PathLike, sha: str) -> bool:
    """True when commit ``sha`` (short or full) is HEAD of ``repo`` or one of its ancestors.

    Used to accept a metrics row logged at an earlier commit of the same history. False
    for ``"nogit"``, unknown commits, and anything git cannot answer.
    """
    if not sha or sha == NOGIT or not all(c in "0123456789abcdefABCDEF" for c in sha):
        return False
    # `sha^{commit}` makes an unknown or non-commit name an error instead of a guess
    proc = _git(["merge-base", "--is-ancestor", f"{sha}^{{commit}}", "HEAD"], repo)
    return proc is not None and proc.returncode == 0
