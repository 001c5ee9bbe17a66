"""Write the public self-check data ``day4/public/cases.{json,npz}`` (``make release``).

For every function check: its public cases ``cases(np.random.default_rng(0), hidden=False)``,
the reference result of each, and every likely mistake's array from ``alternatives`` (what
the runtime ``compare`` needs to name the mistake). Hidden cases never go in; neither does
code. Identical arrays are stored once; a mistake that gives NaN/inf (it could never match a
finite result) or does not apply is left out. ``tests/test_exercises_runtime.py`` fails when
the files are stale.

    python -m grader.public [--check]      # --check: exit 1 when the files are stale
"""
from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from day4.exercises import public as P

from .checks import registry
from .checks.base import THIN, FunctionCheck

MIN_ARRAY = 64          # a list in a case with more numbers than this is stored as an array


class _Store:
    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] = {}
        self._by_hash: dict[str, str] = {}

    def put(self, a: Any) -> str:
        a = np.array(a, dtype=float, order="C")  # 0-d stays 0-d
        h = hashlib.sha256(str(a.shape).encode() + a.tobytes()).hexdigest()
        if h not in self._by_hash:
            key = f"a{len(self.arrays)}"
            self._by_hash[h] = key
            self.arrays[key] = a
        return self._by_hash[h]


def _encode_case(obj: Any, store: _Store) -> Any:
    if isinstance(obj, dict):
        return {k: _encode_case(v, store) for k, v in obj.items()}
    if isinstance(obj, list):
        try:
            a = np.asarray(obj, dtype=float)
        except (TypeError, ValueError):
            a = None
        if (a is not None and a.size > MIN_ARRAY and a.dtype == float
                and all(isinstance(x, float) for x in a.ravel().tolist())
                and a.tolist() == obj):
            return {P.ARRAY_REF: store.put(a)}
        return [_encode_case(v, store) for v in obj]
    return obj


def function_checks() -> list[FunctionCheck]:
    return [c for a in registry.assignments().values() for c in a.checks
            if isinstance(c, FunctionCheck)]


def build(checks: list[FunctionCheck] | None = None) -> tuple[dict, dict[str, np.ndarray]]:
    """(the JSON document, the arrays) — in memory."""
    store = _Store()
    out: dict[str, list] = {}
    for chk in checks or function_checks():
        entries = []
        for case in chk.cases(np.random.default_rng(0), False):
            expected = tuple(np.asarray(a, float) for a in chk.expect(case))
            alt = chk.alternatives(case, expected)
            alt_keys = {}
            for name in alt:
                a = alt[name]
                if a is None or not np.all(np.isfinite(a)):
                    continue
                alt_keys[name] = store.put(a)
            entries.append({"case": _encode_case(case, store),
                            "expected": [store.put(a) for a in expected], "alt": alt_keys})
        out[chk.id] = entries
    meta = {"format": P.FORMAT, "generated_by": "python -m grader.public (make release)",
            "thin": THIN, "checks": out}
    return meta, store.arrays


def json_text(meta: dict) -> str:
    return json.dumps(meta, indent=None, separators=(",", ":"), sort_keys=False) + "\n"


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write(json_path: Path = P.JSON, npz_path: Path = P.NPZ) -> tuple[int, int]:
    meta, arrays = build()
    json_path.parent.mkdir(parents=True, exist_ok=True)
    text = json_text(meta).encode("utf-8")
    blob = npz_bytes(arrays)
    _atomic_write(npz_path, blob)
    _atomic_write(json_path, text)
    return len(text), len(blob)


def stale_problems(json_path: Path = P.JSON, npz_path: Path = P.NPZ) -> list[str]:
    """What differs between the files and a fresh in-memory build ([] when current)."""
    try:
        stored = P.decode(json.loads(json_path.read_text(encoding="utf-8")),
                          dict(np.load(npz_path, allow_pickle=False)))
    except Exception as exc:  # missing, unreadable, old format
        return [f"cannot read the stored data: {type(exc).__name__}: {exc}"]
    meta, arrays = build()
    fresh = P.decode(meta, arrays)
    problems = []
    if set(stored) != set(fresh):
        problems.append(f"check ids differ: stored {sorted(stored)}, fresh {sorted(fresh)}")
    for cid in sorted(set(stored) & set(fresh)):
        s, f = stored[cid], fresh[cid]
        if len(s) != len(f):
            problems.append(f"{cid}: {len(s)} stored cases, {len(f)} fresh")
            continue
        for i, (a, b) in enumerate(zip(s, f)):
            if a.case != b.case:
                problems.append(f"{cid} case {i}: the case differs")
            if len(a.expected) != len(b.expected) or not all(
                    x.shape == y.shape and np.allclose(x, y, rtol=1e-9, atol=1e-12)
                    for x, y in zip(a.expected, b.expected)):
                problems.append(f"{cid} case {i}: the expected result differs")
            if set(a.alt) != set(b.alt):
                problems.append(f"{cid} case {i}: mistakes differ: {sorted(set(a.alt) ^ set(b.alt))}")
            for name in set(a.alt) & set(b.alt):
                x, y = a.alt[name], b.alt[name]
                if x.shape != y.shape or not np.allclose(x, y, rtol=1e-9, atol=1e-12):
                    problems.append(f"{cid} case {i}: mistake {name} differs")
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m grader.public", description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 when the stored files are stale")
    args = p.parse_args(argv)
    if args.check:
        problems = stale_problems()
        for line in problems:
            print(line)
        print("public self-check data: " + ("stale" if problems else "current"))
        return 1 if problems else 0
    n_json, n_npz = write()
    print(f"wrote {P.JSON.relative_to(P.DIR.parent.parent)} ({n_json / 1e3:.0f} kB) and "
          f"{P.NPZ.relative_to(P.DIR.parent.parent)} ({n_npz / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
