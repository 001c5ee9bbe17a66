"""Stage 2 — plan: the hidden cases of one submission and their reference results.

The seed of a submission's hidden cases is ``sha256(secret, student, assignment, the whole
notebook file)``. The secret is the instructor's: ``--secret-file``/``$DAY4_SECRET_FILE`` (a
file outside the repository), or ``$DAY4_SECRET``; when none is configured, a fresh random
nonce for this grading run. Nothing in the repository is an input, so a student who has
read every line of the grader still cannot predict a case; the seed is recorded in the
report, and ``--seed N`` reproduces a grade exactly.

The reference results are computed in a thread of the grader while the kernel runs, and
shared across a batch where the cases coincide (the default case of every check).
"""
from __future__ import annotations

import concurrent.futures
import hashlib
import json
import os
import secrets
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import artifacts
from .checks.base import Assignment, FunctionCheck

SECRET_ENV = "DAY4_SECRET"
SECRET_FILE_ENV = "DAY4_SECRET_FILE"
_nonce = secrets.token_bytes(32)   # this grading run's, when no secret is configured


@dataclass(frozen=True)
class Secret:
    value: bytes
    source: str           # "file /path", "$DAY4_SECRET", "a random nonce of this run"


def load_secret(secret_file: str | os.PathLike | None = None) -> Secret:
    """The instructor's secret (file > environment), else this run's random nonce."""
    path = secret_file or os.environ.get(SECRET_FILE_ENV)
    if path:
        try:
            data = Path(path).read_bytes().strip()
        except OSError as exc:
            raise ValueError(f"cannot read the secret file {path}: {exc.strerror or exc}") from None
        if len(data) < 16:
            raise ValueError(f"the secret file {path} holds {len(data)} bytes; use at least 16 "
                             f"(e.g. `python -c 'import secrets; print(secrets.token_hex(32))' > FILE`)")
        return Secret(data, f"file {path}")
    env = os.environ.get(SECRET_ENV)
    if env:
        return Secret(env.encode(), f"${SECRET_ENV}")
    return Secret(_nonce, "a random nonce of this grading run (no secret configured)")


def seed_for(secret: bytes, student: str, assignment: str, notebook: bytes) -> int:
    """Per-submission hidden-case seed (63 bits)."""
    h = hashlib.sha256()
    for part in (secret, student.encode(), assignment.encode()):
        h.update(len(part).to_bytes(8, "big"))
        h.update(part)
    h.update(hashlib.sha256(notebook).digest())
    return int.from_bytes(h.digest()[:8], "big") >> 1


def check_rng(seed: int, check_id: str) -> np.random.Generator:
    """Independent stream per check, so adding a check never shifts another's cases."""
    return np.random.default_rng([seed, int.from_bytes(hashlib.sha256(check_id.encode()).digest()[:4], "big")])


def cases_for(assignment: Assignment, seed: int) -> dict[str, list[dict]]:
    return {c.id: c.cases(check_rng(seed, c.id), True)
            for c in assignment.checks if isinstance(c, FunctionCheck)}


# --- reference results ---------------------------------------------------------------

_pool: concurrent.futures.ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_expect_cache: dict[tuple[str, str], Any] = {}
_CACHE_MAX_KEY = 20_000       # only small cases are worth caching (JSON length)
_CACHE_MAX_ITEMS = 512


def _reference_pool() -> concurrent.futures.ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="day4-reference")
        return _pool


def expect(chk: FunctionCheck, case: dict):
    key_json = json.dumps(case, sort_keys=True)
    key = (chk.id, key_json) if len(key_json) <= _CACHE_MAX_KEY else None
    if key is not None and key in _expect_cache:
        return _expect_cache[key]
    value = tuple(np.asarray(a, float) for a in chk.expect(case))
    if key is not None and len(_expect_cache) < _CACHE_MAX_ITEMS:
        _expect_cache[key] = value
    return value


def references(assignment: Assignment, module, cases: dict[str, list[dict]]):
    expected = {}
    for chk in assignment.checks:
        if isinstance(chk, FunctionCheck):
            expected[chk.id] = [expect(chk, c) for c in cases[chk.id]]
    recomputed = {name: artifacts.recompute(module, name) for name in artifacts.recompute_names(assignment)}
    return expected, recomputed


def start_references(assignment: Assignment, module, cases) -> concurrent.futures.Future:
    return _reference_pool().submit(references, assignment, module, cases)


_public_cache: dict[str, frozenset[str]] = {}


def public_cases(c: FunctionCheck) -> frozenset[str]:
    """JSON of the cases the notebook's self-check uses (``rng(0)``, not hidden)."""
    if c.id not in _public_cache:
        out = set()
        for case in c.cases(np.random.default_rng(0), False):
            j = json.dumps(case, sort_keys=True)
            if len(j) <= _CACHE_MAX_KEY:
                out.add(j)
        _public_cache[c.id] = frozenset(out)
    return _public_cache[c.id]


def is_public(c: FunctionCheck, case: dict) -> bool:
    pub = public_cases(c)
    if not pub:
        return False
    j = json.dumps(case, sort_keys=True)
    return len(j) <= _CACHE_MAX_KEY and j in pub
