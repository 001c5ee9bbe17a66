"""Gradescope autograder: build the zip, run inside it, write ``results.json``.

``python -m grader gradescope OUT.zip --assignment NAME`` writes an autograder zip for one
assignment. Gradescope unpacks it into ``/autograder/source``, runs ``setup.sh`` once (as
root, on its Ubuntu base image: it makes ``source/.venv`` with ``tools/bootstrap.py`` from the
pins of ``environment.toml`` — the model wheel included — installing from PyPI only), and runs
``run_autograder`` for every submission: that grades ``/autograder/submission/*.ipynb`` with
the full grader (hidden cases, the sandboxed kernel) and writes
``/autograder/results/results.json``.

The zip holds ``grader/``, ``day4/``, ``tools/bootstrap.py``, ``environment.toml``,
``pyproject.toml``, ``setup.sh``, ``run_autograder``, ``day4-autograder.json`` (the
assignment) and ``day4-secret``: a hidden-case secret made fresh (``secrets.token_hex``)
every time the zip is built. It is never written anywhere else; keep the zip private (it is
the instructor's copy of the grader). The root ``/autograder`` can be moved with
``$DAY4_AUTOGRADER_ROOT`` (the tests run the zip in a temporary tree) and the interpreter
with ``$DAY4_AUTOGRADER_PYTHON``.

The assignment is fixed by the zip, never by the notebook: a notebook whose ``day4.assignment``
metadata or file name names *another* assignment is a graded failure with that reason
(``grader.grade.Options.assignment``). ``results.json`` follows Gradescope's autograder specification: top-level
``score``, ``execution_time`` (s), ``output``, ``visibility``, ``stdout_visibility``,
``tests`` — each with ``name``, ``number``, ``score``, ``max_score``, ``status``
(``"passed"``/``"failed"``), ``output``, ``visibility`` (``"visible"``).
"""
from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
import time
import traceback
import zipfile
from dataclasses import fields
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ROOT_ENV = "DAY4_AUTOGRADER_ROOT"
CONFIG = "day4-autograder.json"
SECRET = "day4-secret"
SECRET_ENV = "DAY4_SECRET_FILE"
ZIP_DATE = (2026, 1, 1, 0, 0, 0)
SKIP = {"__pycache__", ".ipynb_checkpoints", ".pytest_cache"}

SETUP_SH = r"""#!/usr/bin/env bash
# Gradescope runs this once, as root, when it builds the autograder image (Ubuntu).
# It installs the exact pins of environment.toml (the Panda model wheel included) from PyPI
# into source/.venv; nothing downloads when a submission is graded.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
ok() { "$1" -c 'import sys; sys.exit(not ((3, 11) <= sys.version_info[:2] < (3, 14)))' 2>/dev/null; }
PY=""
for c in python3.13 python3.12 python3.11 python3; do
  if command -v "$c" >/dev/null 2>&1 && ok "$c"; then PY="$c"; break; fi
done
if [ -z "$PY" ]; then   # Ubuntu 22.04 ships 3.10: its universe has 3.11
  apt-get update -q
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q python3.11 python3.11-venv
  PY=python3.11
fi
if ! "$PY" -m venv --help >/dev/null 2>&1 || ! "$PY" -c 'import ensurepip' >/dev/null 2>&1; then
  apt-get update -q
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q "$(basename "$PY")-venv" || \
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q python3-venv
fi
"$PY" tools/bootstrap.py --venv "$PWD/.venv"
.venv/bin/python -c "import grader, day4, mujoco; print('autograder ready: grader', grader.__version__, '· mujoco', mujoco.__version__)"
"""

RUN_AUTOGRADER = r"""#!/usr/bin/env bash
# Gradescope runs this for every submission (cwd /autograder). It grades
# $ROOT/submission/*.ipynb and writes $ROOT/results/results.json.
ROOT="${DAY4_AUTOGRADER_ROOT:-/autograder}"
SRC="$ROOT/source"
PY="${DAY4_AUTOGRADER_PYTHON:-$SRC/.venv/bin/python}"
cd "$SRC" || exit 1
export PYTHONPATH="$SRC${PYTHONPATH:+:$PYTHONPATH}" MPLBACKEND=Agg
exec "$PY" -m grader.gradescope run --root "$ROOT"
"""


# ---------------------------------------------------------------------------
# The assignment is fixed by where the notebook is submitted
# ---------------------------------------------------------------------------


def pinned(path: Path, student: str, assignment: str, options=None, *, secret: bytes | None = None):
    """Grade ``path`` as ``assignment`` and nothing else (``Options.assignment``): a notebook
    whose metadata or file name names another assignment fails every check of ``assignment``
    with the reason; one that names none is graded as ``assignment``."""
    from . import grade
    from .checks import registry

    registry.get(assignment)   # KeyError: a usage error of the caller
    opts = with_options(options or grade.Options(), assignment=assignment, secret=secret)
    return grade.grade_notebook(Path(path), student, opts)


def with_options(options, **extra):
    """``options`` with the fields the grader's Options has (assignment, secret, sandbox …)."""
    from dataclasses import replace

    have = {f.name for f in fields(options)}
    return replace(options, **{k: v for k, v in extra.items() if k in have and v is not None})


def use_secret(secret_file: Path) -> bytes:
    """Make ``secret_file`` the hidden-case secret of this process and of its workers
    (``$DAY4_SECRET_FILE``, read by :func:`grader.plan.load_secret`); returns the secret."""
    from .plan import load_secret

    data = load_secret(secret_file).value   # ValueError: unreadable or too short
    os.environ[SECRET_ENV] = str(Path(secret_file).resolve())
    return data


# ---------------------------------------------------------------------------
# results.json
# ---------------------------------------------------------------------------


def results(reports: list, *, extra_output: str = "") -> dict:
    """Gradescope's results.json for one submission (several notebooks: their checks in turn)."""
    tests = []
    out = []
    total = 0.0
    duration = 0.0
    several = len(reports) > 1
    for r in reports:
        total += r.score
        duration += r.duration_s
        prefix = f"{Path(r.notebook).name}: " if several else ""
        out.append(f"{r.assignment} — {Path(r.notebook).name}: {r.score:g}/{r.max_score:g}"
                   + (" (grader error)" if r.grader_error else "" if r.passed
                      else f" ({sum(not c.passed for c in r.checks)} check(s) failing)"))
        for c in r.checks:
            tests.append({
                "name": f"{prefix}{c.id} — {c.title}",
                "number": str(len(tests) + 1),
                "score": round(float(c.points), 6),
                "max_score": round(float(c.max_points), 6),
                "status": "passed" if c.passed else "failed",
                "output": c.message,
                "visibility": "visible",
            })
        for e in r.errors[:10]:
            out.append("  ! " + (e.splitlines()[0] if e else e))
        if r.grader_error:
            out.append("  grader error (not your fault; tell the course staff): " + r.grader_error)
            tests.append({"name": f"{prefix}grader", "number": str(len(tests) + 1), "score": 0.0,
                          "max_score": 0.0, "status": "failed", "visibility": "visible",
                          "output": "the grader failed on this submission — course staff will regrade"})
    out.append("Functions were called at hidden inputs drawn for this submission; the figure "
               "and metrics checks read what your notebook saved.")
    if extra_output:
        out.insert(0, extra_output)
    return {"score": round(total, 6), "execution_time": int(round(duration)),
            "output": "\n".join(out), "visibility": "visible", "stdout_visibility": "hidden",
            "tests": tests}


def write_results(data: dict, path: Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, ensure_ascii=False), encoding="utf-8")
    os.replace(tmp, path)


# ---------------------------------------------------------------------------
# Inside the autograder
# ---------------------------------------------------------------------------


def _student(root: Path) -> str:
    try:
        meta = json.loads((root / "submission_metadata.json").read_text(encoding="utf-8"))
        u = (meta.get("users") or [{}])[0]
        return str(u.get("email") or u.get("name") or u.get("id") or "submission")
    except (OSError, ValueError, AttributeError, IndexError, TypeError):
        return "submission"


def _candidates(sub: Path) -> list[Path]:
    out = []
    for p in sorted(sub.rglob("*.ipynb")):
        rel = p.relative_to(sub).parts
        if any(x.startswith(".") or x in SKIP for x in rel[:-1]) or rel[-1].startswith("."):
            continue
        out.append(p)
    return out


def choose(notebooks: list[Path], assignment: str) -> Path | None:
    """The submitted notebook to grade: the one named after the assignment, else the only one,
    else the first whose metadata names it, else the first."""
    if not notebooks:
        return None
    for p in notebooks:
        if p.stem == assignment:
            return p
    if len(notebooks) == 1:
        return notebooks[0]
    for p in notebooks:
        try:
            if json.loads(p.read_text(encoding="utf-8")).get("metadata", {}).get("day4", {}).get(
                    "assignment") == assignment:
                return p
        except (OSError, ValueError, AttributeError):
            continue
    return notebooks[0]


def run(root: Path) -> dict:
    """Grade the submission under ``root`` (``/autograder``) and write its results.json."""
    t0 = time.perf_counter()
    src = root / "source"
    out_path = root / "results" / "results.json"
    try:
        cfg = json.loads((src / CONFIG).read_text(encoding="utf-8"))
        assignment = cfg["assignment"]
        secret = use_secret(src / SECRET)
        from . import grade

        nbs = _candidates(root / "submission")
        nb = choose(nbs, assignment)
        if nb is None:
            from .checks import registry

            r = grade.SubmissionReport(notebook="(none)", student=_student(root), assignment=assignment)
            grade._failed_all(r, registry.get(assignment), f"no notebook (.ipynb) was submitted — "
                                                           f"upload {assignment}.ipynb")
            data = results([r])
        else:
            note = ""
            if len(nbs) > 1:
                note = (f"{len(nbs)} notebooks were submitted; graded {nb.relative_to(root / 'submission')} "
                        f"(submit only {assignment}.ipynb)")
            sandbox = bool(cfg.get("sandbox", True))
            opts = with_options(grade.Options(), sandbox=False) if not sandbox else grade.Options()
            r = pinned(nb, _student(root), assignment, opts, secret=secret)
            if not sandbox:
                note = ("⚠ graded WITHOUT the kernel sandbox (autograder built with --no-sandbox)"
                        + ("\n" + note if note else ""))
            data = results([r], extra_output=note)
    except Exception as exc:  # never leave Gradescope without a results.json
        data = {"score": 0.0, "execution_time": int(round(time.perf_counter() - t0)),
                "output": f"the autograder failed (not your fault; tell the course staff): "
                          f"{type(exc).__name__}: {exc}",
                "visibility": "visible", "stdout_visibility": "hidden", "tests": []}
        traceback.print_exc()
    data["execution_time"] = max(data["execution_time"], int(round(time.perf_counter() - t0)))
    write_results(data, out_path)
    print(json.dumps({k: v for k, v in data.items() if k != "tests"}, ensure_ascii=False))
    for t in data["tests"]:
        print(f"  {t['status']:6}  {t['score']:g}/{t['max_score']:g}  {t['name']}")
    return data


# ---------------------------------------------------------------------------
# Building the zip
# ---------------------------------------------------------------------------


def _files(folder: Path):
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder)
        if any(part in SKIP or part.startswith(".") for part in rel.parts) or p.suffix in (".pyc", ".pyo"):
            continue
        if p.is_file():
            yield p, rel


def build(out: Path, assignment: str, repo: Path = REPO, *, sandbox: bool = True) -> Path:
    """Write the autograder zip for ``assignment`` to ``out``; returns ``out``.

    ``sandbox=False`` (``--no-sandbox``) makes the autograder grade without the kernel sandbox:
    only for an image where user namespaces are refused, and every results.json says so."""
    from . import __version__
    from .checks import registry

    if assignment not in registry.assignments():
        raise KeyError(f"unknown assignment {assignment!r} (one of: {', '.join(registry.assignments())})")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")

    def put(z, arc: str, data: bytes, mode: int = 0o644) -> None:
        info = zipfile.ZipInfo(arc, ZIP_DATE)
        info.external_attr = (0o100000 | mode) << 16
        info.compress_type = zipfile.ZIP_DEFLATED
        z.writestr(info, data)

    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        put(z, "setup.sh", SETUP_SH.encode(), 0o755)
        put(z, "run_autograder", RUN_AUTOGRADER.encode(), 0o755)
        for pkg in ("grader", "day4"):
            for p, rel in _files(repo / pkg):
                put(z, f"{pkg}/{rel.as_posix()}", p.read_bytes())
        for rel in ("environment.toml", "pyproject.toml", "tools/bootstrap.py"):
            put(z, rel, (repo / rel).read_bytes(), 0o755 if rel.endswith(".py") else 0o644)
        put(z, CONFIG, json.dumps({"assignment": assignment, "grader_version": __version__,
                                   "max_score": registry.get(assignment).max_score,
                                   "sandbox": bool(sandbox)}, indent=1).encode())
        put(z, SECRET, (secrets.token_hex(32) + "\n").encode(), 0o600)
    os.replace(tmp, out)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m grader gradescope",
                                 description="Build a Gradescope autograder zip for one assignment "
                                             "(or, with `run`, grade inside one).")
    sub = ap.add_subparsers(dest="cmd")
    r = sub.add_parser("run", help="inside the autograder: grade ROOT/submission, write ROOT/results/results.json")
    r.add_argument("--root", type=Path, default=Path(os.environ.get(ROOT_ENV, "/autograder")))
    if argv and argv[0] == "run":
        args = ap.parse_args(argv)
        run(args.root)
        return 0   # the verdict is in results.json; a non-zero exit only hides it
    bp = argparse.ArgumentParser(prog="python -m grader gradescope")
    bp.add_argument("out", type=Path, metavar="OUT.zip")
    bp.add_argument("--assignment", required=True, metavar="NAME")
    bp.add_argument("--no-sandbox", action="store_true",
                    help="grade without the kernel sandbox (only for an image that refuses user "
                         "namespaces; every results.json then says so)")
    args = bp.parse_args(argv)
    try:
        path = build(args.out, args.assignment, sandbox=not args.no_sandbox)
    except KeyError as exc:
        bp.error(str(exc).strip("'\""))
    print(f"gradescope: {path} ({path.stat().st_size / 1e6:.1f} MB) for {args.assignment}; "
          f"a fresh hidden-case secret is inside — keep the zip private")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
