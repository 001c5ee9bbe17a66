"""The public self-check data: ``day4/public/cases.json`` + ``cases.npz``.

Written by ``python -m grader.public`` (``make release``): for every function check, its
public cases (``cases(rng(0), hidden=False)``), the reference result of each and every
likely mistake's array (``alt``). Data only — no code, no hidden case. The self-check
(``day4.selfcheck``) runs the student's function at these cases and compares with the
stored arrays, so a notebook needs nothing from the grader.

Format (``FORMAT`` = 1): the JSON holds ``{"format", "thin", "checks": {id: [{"case",
"expected": [key, …], "alt": {name: key}}]}}``; each key names an array of the npz
(identical arrays are stored once). A long list inside a case is stored as an array too:
``{"$array": key}`` in the JSON.
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = 1
DIR = Path(__file__).resolve().parent.parent / "public"
JSON = DIR / "cases.json"
NPZ = DIR / "cases.npz"
ARRAY_REF = "$array"


@dataclass(frozen=True)
class PublicCase:
    case: dict[str, Any]
    expected: tuple[np.ndarray, ...]
    alt: dict[str, np.ndarray]


class MissingData(RuntimeError):
    """The public data are missing or unreadable (run ``make release``)."""


def decode_case(obj: Any, arrays: Any) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {ARRAY_REF}:
            return np.asarray(arrays[obj[ARRAY_REF]]).tolist()
        return {k: decode_case(v, arrays) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode_case(v, arrays) for v in obj]
    return obj


def decode(meta: dict, arrays: Any) -> dict[str, list[PublicCase]]:
    if meta.get("format") != FORMAT:
        raise MissingData(f"public self-check data have format {meta.get('format')!r}, "
                          f"this code reads {FORMAT}")
    out: dict[str, list[PublicCase]] = {}
    for cid, entries in meta["checks"].items():
        out[cid] = [PublicCase(decode_case(e["case"], arrays),
                               tuple(np.asarray(arrays[k], float) for k in e["expected"]),
                               {name: np.asarray(arrays[k], float) for name, k in e["alt"].items()})
                    for e in entries]
    return out


@functools.cache
def load(json_path: Path = JSON, npz_path: Path = NPZ) -> dict[str, list[PublicCase]]:
    try:
        meta = json.loads(Path(json_path).read_text(encoding="utf-8"))
        with np.load(npz_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise MissingData(f"the public self-check data ({Path(json_path).name}, "
                          f"{Path(npz_path).name} in {Path(json_path).parent}) cannot be read: "
                          f"{exc} — regenerate them with `make release`") from None
    return decode(meta, arrays)


def cases(check_id: str) -> list[PublicCase]:
    data = load()
    if check_id not in data:
        raise KeyError(f"no public self-check data for {check_id!r} — regenerate them with "
                       f"`make release`")
    return data[check_id]
