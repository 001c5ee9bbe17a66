"""Gradescope autograder: build the zip, run inside it, write ``results.json``.

``python -m grader gradescope OUT.zip --assignment NAME`` writes an autograder zip for one
assignment. Gradescope unpacks it into ``/autograder/source``, runs ``setup.sh`` once (as
root, on its Ubuntu base image: it makes ``source/.venv`` with ``tools/bootstrap.py`` from the
pins of ``environment.toml`` — the model wheel included — installing from PyPI only — then
compiles the Panda's variants into the compiled-model cache ``source/.model-cache``), and runs
``run_autograder`` for every submission: that grades ``/autograder/submission/*.ipynb`` with
the full grader (hidden cases, the sandboxed kernel), reading the models from that cache
(``$DAY4_MODEL_CACHE``; ``extra_data.model_cache`` says whether anything was compiled), and
writes ``/autograder/results/results.json``.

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
``extra_data`` (``sandbox_tier``, the grader's version, per notebook its tier, seed, grader
error, duration and stage timings), ``tests`` — each with ``name``, ``number``, ``score``, ``max_score``, ``status``
(``"passed"``/``"failed"``), ``output``, ``visibility``.

What a student sees and what only staff see (Gradescope's visibility settings): the checks and
the top-level ``output`` are ``"visible"``; ``stdout`` (``results/stdout``) is ``"hidden"``
(staff only). When the grader itself fails — the sandbox refused, a bug — the student is told
that the autograder could not run and that staff will look (:data:`STUDENT_GRADER_ERROR`); the
details (tier, errno, advice, traceback) go to a ``"hidden"`` test and to stdout, never to the
student.

Inside Gradescope's container, before any kernel starts, :func:`lock_down` makes everything
under ``/autograder`` that the kernel has no business reading root-only (``results/``, the
secret, ``source/grader/``, ``submission/``, the submission metadata); the kernel keeps only
``source/day4/``, ``source/.venv`` and ``source/environment.toml``. ``results.json`` is written
only after :func:`reap_kernel_processes` found no process of the grading's kernel uids alive.
"""
from __future__ import annotations

import argparse
import json
import os
import secrets
import stat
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
# The compiled-model cache setup.sh fills and every grading reads ($DAY4_MODEL_CACHE, set by
# run_autograder): root-owned, readable (not writable) by the kernel's uid.
MODEL_CACHE = ".model-cache"
ZIP_DATE = (2026, 1, 1, 0, 0, 0)
SKIP = {"__pycache__", ".ipynb_checkpoints", ".pytest_cache"}
# What a grading kernel may read under /autograder/source; everything else there is root-only.
KERNEL_READABLE = frozenset({"day4", ".venv", "environment.toml", MODEL_CACHE})
STUDENT_GRADER_ERROR = ("The autograder could not run on this submission. This is a problem on "
                        "the course's side, not in your notebook: the course staff can see the "
                        "details and will look at it. You do not need to resubmit.")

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
# The compiled Panda (nominal, the lab's payload, the hidden cases' payloads) into the cache
# run_autograder points the grader at: no submission compiles it again (~0.5 s each quiet,
# seconds under load). Root-owned, 0755/0644: the kernel's uid reads it and cannot change it.
DAY4_MODEL_CACHE="$PWD/@MODEL_CACHE@" MPLBACKEND=Agg .venv/bin/python -m grader.gradescope warm
# The course runtime and the grader compiled into the image: every grading is a fresh container,
# and a kernel (a fresh uid that writes no bytecode) would compile what it imports of day4 from
# source every time. The caches inherit their folders' modes (grader/: root only).
.venv/bin/python -m compileall -q day4 grader >/dev/null
.venv/bin/python -c "import grader, day4, mujoco; print('autograder ready: grader', grader.__version__, '· mujoco', mujoco.__version__)"
""".replace("@MODEL_CACHE@", MODEL_CACHE)

RUN_AUTOGRADER = r"""#!/usr/bin/env bash
# Gradescope runs this for every submission (cwd /autograder). It grades
# $ROOT/submission/*.ipynb and writes $ROOT/results/results.json.
ROOT="${DAY4_AUTOGRADER_ROOT:-/autograder}"
SRC="$ROOT/source"
PY="${DAY4_AUTOGRADER_PYTHON:-$SRC/.venv/bin/python}"
cd "$SRC" || exit 1
export PYTHONPATH="$SRC${PYTHONPATH:+:$PYTHONPATH}" MPLBACKEND=Agg
export DAY4_MODEL_CACHE="$SRC/@MODEL_CACHE@"   # filled by setup.sh
exec "$PY" -m grader.gradescope run --root "$ROOT"
""".replace("@MODEL_CACHE@", MODEL_CACHE)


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


def sandbox_tier(r) -> str | None:
    """The tier ``r`` was graded in (``sandbox_tier`` of the report JSON: ``"full"``,
    ``"container"``, ``"none"``), ``None`` when no kernel ran under any (refused)."""
    tier = getattr(r, "sandbox_tier", None)
    if tier is not None or hasattr(r, "sandbox_tier"):
        return tier or None
    # a grader without the field: its sandbox description says which it was
    if r.sandbox.startswith("OFF"):
        return "none"
    return "full" if r.sandbox else None


def staff_details(r) -> str:
    """What only course staff see about ``r``: the grader error, the tier, every error line
    (the sandbox's advice included), the limits hit, the environment."""
    lines = [f"{r.assignment} — {Path(r.notebook).name} ({r.student}): {r.score:g}/{r.max_score:g}",
             f"grader error: {r.grader_error}" if r.grader_error else "grader error: none",
             f"sandbox tier: {sandbox_tier(r) or 'none could run (refused)'}"]
    if r.sandbox:
        lines.append(f"sandbox: {r.sandbox}")
    for hit in getattr(r, "limits_hit", None) or []:
        lines.append(f"limit hit: {hit.get('kind')}: {hit.get('detail')}")
    if r.seed is not None:
        lines.append(f"seed: {r.seed} (python -m grader NOTEBOOK --seed {r.seed} reproduces the cases)")
    lines += [f"{k}: {v}" for k, v in sorted(r.environment.items())]
    lines += ["error: " + e for e in r.errors]
    return "\n".join(lines)


def results(reports: list, *, extra_output: str = "") -> dict:
    """Gradescope's results.json for one submission (several notebooks: their checks in turn)."""
    from . import __version__

    tests = []
    out = []
    total = 0.0
    duration = 0.0
    several = len(reports) > 1
    for r in reports:
        total += r.score
        duration += r.duration_s
        name = Path(r.notebook).name
        prefix = f"{name}: " if several else ""
        if r.grader_error:
            out.append(f"{r.assignment} — {name}: not graded (the autograder could not run)")
        else:
            out.append(f"{r.assignment} — {name}: {r.score:g}/{r.max_score:g}"
                       + ("" if r.passed else f" ({sum(not c.passed for c in r.checks)} check(s) failing)"))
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
        if r.grader_error:
            # the student: what happened and that staff will look; staff: everything
            out.append("  " + STUDENT_GRADER_ERROR)
            tests.append({"name": f"{prefix}autograder", "number": str(len(tests) + 1), "score": 0.0,
                          "max_score": 0.0, "status": "failed", "visibility": "visible",
                          "output": STUDENT_GRADER_ERROR})
            tests.append({"name": f"{prefix}autograder error — details for course staff",
                          "number": str(len(tests) + 1), "score": 0.0, "max_score": 0.0,
                          "status": "failed", "visibility": "hidden", "output": staff_details(r)})
        else:
            for e in r.errors[:10]:
                out.append("  ! " + (e.splitlines()[0] if e else e))
    if not all(r.grader_error for r in reports):
        out.append("Functions were called at hidden inputs drawn for this submission; the figure "
                   "and metrics checks read what your notebook saved.")
    tiers = [sandbox_tier(r) for r in reports]
    ran = sorted({t for t in tiers if t})
    if ran:
        out.append(f"Graded by day4 grader {__version__} in the sandbox's {' and '.join(ran)} tier.")
    if extra_output:
        out.insert(0, extra_output)
    return {"score": round(total, 6), "execution_time": int(round(duration)),
            "output": "\n".join(out), "visibility": "visible", "stdout_visibility": "hidden",
            "extra_data": {"sandbox_tier": tiers[0] if len(set(tiers)) == 1 else tiers,
                           "grader_version": __version__,
                           "notebooks": [{"notebook": Path(r.notebook).name, "sandbox_tier": t,
                                          "seed": r.seed, "grader_error": r.grader_error,
                                          "duration_s": round(r.duration_s, 3), "timings": r.timings}
                                         for r, t in zip(reports, tiers)]},
            "tests": tests}


def failed_results(exc: BaseException, elapsed: float, tb: str) -> dict:
    """results.json when the autograder itself broke before any report existed."""
    from . import __version__

    detail = f"the autograder failed: {type(exc).__name__}: {exc}\n{tb}"
    return {"score": 0.0, "execution_time": int(round(elapsed)), "output": STUDENT_GRADER_ERROR,
            "visibility": "visible", "stdout_visibility": "hidden",
            "extra_data": {"sandbox_tier": None, "grader_version": __version__,
                           "grader_error": f"{type(exc).__name__}: {exc}"},
            "tests": [{"name": "autograder", "number": "1", "score": 0.0, "max_score": 0.0,
                       "status": "failed", "visibility": "visible", "output": STUDENT_GRADER_ERROR},
                      {"name": "autograder error — details for course staff", "number": "2",
                       "score": 0.0, "max_score": 0.0, "status": "failed", "visibility": "hidden",
                       "output": detail}]}


def write_results(data: dict, path: Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, ensure_ascii=False), encoding="utf-8")
    os.replace(tmp, path)


# ---------------------------------------------------------------------------
# Inside the autograder: the layout locked, the kernel's processes gone, then the results
# ---------------------------------------------------------------------------


def _open_nofollow(path: Path) -> int:
    return os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)


def _restrict(path: Path, *, traverse: bool = False) -> str | None:
    """Strip group and other bits from ``path`` (by descriptor, never through a symlink) —
    or, with ``traverse``, leave it searchable by others but not listable. Returns what was
    changed, or ``None`` when nothing was (or nothing is at ``path``)."""
    try:
        fd = _open_nofollow(path)
    except FileNotFoundError:
        return None
    except OSError as exc:   # a symlink (ELOOP) or a file we cannot open: remove access to it
        if exc.errno == 40:
            os.unlink(path)
            return f"{path.name}: a symbolic link, removed"
        raise
    try:
        st = os.fstat(fd)
        mode = stat.S_IMODE(st.st_mode)
        new = (mode & 0o700) | (0o011 if traverse and stat.S_ISDIR(st.st_mode) else 0)
        if new == mode:
            return None
        os.fchmod(fd, new)
        return f"{path.name}: {mode:o} → {new:o}"
    finally:
        os.close(fd)


def lock_down(root: Path) -> list[str]:
    """Make what a grading kernel must not read or write under ``root`` (``/autograder``)
    root-only, before any kernel starts; returns one line per entry changed.

    In the ``container`` tier a kernel differs from the grader only by its uid, so file modes
    are all that hides the grader: ``results/`` (else it writes its own results.json),
    ``source/day4-secret`` and ``source/grader/`` (the hidden cases, the reference physics),
    ``submission/`` and the submission metadata. ``root`` and ``source/`` stay searchable (not
    listable) so the kernel reaches what it runs on: ``source/day4/``, ``source/.venv`` and
    ``source/environment.toml`` (:data:`KERNEL_READABLE`), left as they are, and the
    compiled-model cache ``source/.model-cache``, made 0755/0644 (readable, never writable by
    the kernel's uid)."""
    root = Path(root)
    done = []
    results_dir = root / "results"
    if not results_dir.exists():
        results_dir.mkdir(mode=0o700)
    for path, traverse in ((root, True), (root / "source", True)):
        done.append(_restrict(path, traverse=traverse))
    for entry in sorted(os.listdir(root)):
        if entry not in ("source", "run_autograder"):
            done.append(_restrict(root / entry))
    for entry in sorted(os.listdir(root / "source")):
        if entry not in KERNEL_READABLE:
            done.append(_restrict(root / "source" / entry))
    done += _readable_not_writable(root / "source" / MODEL_CACHE)   # read by kernels, never written
    return [d for d in done if d]


def _readable_not_writable(folder: Path) -> list[str]:
    """``folder`` (the compiled-model cache) 0755 and its files 0644, by descriptor: every uid
    reads it, only its owner (root) writes it. A symbolic link or anything but a regular file
    in it is removed. Returns one line per entry changed."""
    done = []
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return []
    try:
        if stat.S_IMODE(os.fstat(fd).st_mode) != 0o755:
            os.fchmod(fd, 0o755)
            done.append(f"{folder.name}: → 755")
        for name in os.listdir(fd):
            st = os.stat(name, dir_fd=fd, follow_symlinks=False)
            if stat.S_ISREG(st.st_mode):
                if stat.S_IMODE(st.st_mode) != 0o644:
                    f = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, dir_fd=fd)
                    try:
                        os.fchmod(f, 0o644)
                    finally:
                        os.close(f)
                    done.append(f"{folder.name}/{name}: {stat.S_IMODE(st.st_mode):o} → 644")
            elif not stat.S_ISDIR(st.st_mode):   # a link, a fifo: nothing the cache holds
                os.unlink(name, dir_fd=fd)
                done.append(f"{folder.name}/{name}: not a regular file, removed")
    finally:
        os.close(fd)
    return done


# Payload masses (kg) the graded cells of the course's notebooks load besides the lab's and the
# hidden cases': a kernel loads them while its notebook runs, and a kernel's uid cannot store a
# compiled entry, so without one it would compile the Panda again in every grading. None today
# (03's sweep over 0.1-1.0 kg is tagged skip-when-graded); tests/test_gradescope.py checks this
# against every mass written in the solutions' graded cells.
NOTEBOOK_PAYLOADS: tuple[float, ...] = ()


def model_variants() -> tuple[float, ...]:
    """The payload masses (kg; 0 = the nominal Panda) a grading loads the model with: the
    lab's and the hidden cases' — what the grader's warm parent preloads — then those the
    notebooks load themselves (:data:`NOTEBOOK_PAYLOADS`)."""
    from day4 import manifest

    from .checks.base import HIDDEN_PAYLOADS

    return tuple(dict.fromkeys((0.0, float(manifest.lab().payload_mass), *map(float, HIDDEN_PAYLOADS),
                                *NOTEBOOK_PAYLOADS)))


def warm_model_cache(folder: Path | None = None) -> list[dict]:
    """Fill the compiled-model cache ``folder`` (default: ``$DAY4_MODEL_CACHE``, as setup.sh
    sets it) with every variant of :func:`model_variants`, each read back from the folder;
    then the folder is 0755 and its entries 0644 (:func:`_readable_not_writable`): a kernel's
    fresh uid reads them, never writes them. Returns one row per variant (``compiled``: it was
    not in the folder yet)."""
    from day4 import model

    folder = Path(folder) if folder is not None else model.cache_dir()
    if folder is None:
        raise OSError(f"no compiled-model cache folder (set ${model.CACHE_ENV})")
    folder.mkdir(parents=True, exist_ok=True)
    rows = model.fill_cache(model_variants(), folder)
    _readable_not_writable(folder)
    return rows


def _model_cache_state() -> dict:
    """Before a grading: the cache folder, whether each variant's entry is there, its files."""
    from day4 import model

    folder = model.cache_dir()
    status = model.cache_status(model_variants(), folder) if folder is not None else []
    try:
        names = set(os.listdir(folder)) if folder is not None else set()
    except OSError:
        names = set()
    return {"dir": str(folder), "status": status, "names": names}


def model_cache_report(before: dict) -> dict:
    """``extra_data.model_cache`` of results.json: was the compiled-model cache warm when the
    grading started (``warm``, ``missing_at_start``), what this process read from it
    (``read``) or compiled (``compiled``, ``compile_s``), and which entries any process of the
    grading (the grader, its warm parent) wrote into it (``written``). With the cache setup.sh
    warmed, a fresh container's first grading compiles nothing and writes nothing."""
    from day4 import model

    try:
        after = set(os.listdir(before["dir"]))
    except OSError:
        after = set()
    loads = model.disk_loads()
    return {"dir": before["dir"],
            "warm": bool(before["status"]) and all(s["present"] for s in before["status"]),
            "missing_at_start": [s["variant"] for s in before["status"] if not s["present"]],
            "read": [e["variant"] for e in loads if e["from"] == "cache"],
            "compiled": [e["variant"] for e in loads if e["from"] == "compiled"],
            "compile_s": round(sum(e["s"] for e in loads if e["from"] == "compiled"), 3),
            "written": sorted(n for n in after - before["names"] if n.startswith("panda-") and n.endswith(".mjb"))}


def reap_kernel_processes(uids) -> list[str]:
    """Before results.json is written: no process of this grading's kernel uids (``uids``,
    from the reports) may be alive. The sandbox ends them itself; a survivor here is a sandbox
    bug, killed (``kill(-1)`` as its uid until none is left) and reported to staff. Only these
    uids: on a shared machine other graders' kernels have uids from the same range. Returns one
    line per uid that still had a process."""
    uids = {int(u) for u in uids or ()}
    if os.geteuid() != 0 or not uids:
        return []
    found: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/status", encoding="ascii", errors="replace") as f:
                fields_ = dict(line.split(":", 1) for line in f if ":" in line)
            uid = int(fields_["Uid"].split()[0])
        except (OSError, KeyError, ValueError, IndexError):
            continue
        if uid in uids and not fields_.get("State", "").strip().startswith("Z"):
            found.setdefault(uid, []).append(int(d))
    lines = []
    for uid, pids in sorted(found.items()):
        gone = _kill_uid(uid)
        lines.append(f"uid {uid}: {len(pids)} process(es) still alive after grading "
                     f"({'killed' if gone else 'COULD NOT BE KILLED'})")
    return lines


def kernel_uids(report) -> list[int]:
    """The uids ``report``'s kernels ran as (``kernel_uids`` of the report, where the grader
    records them)."""
    return [int(u) for u in getattr(report, "kernel_uids", None) or []]


def _kill_uid(uid: int) -> bool:
    """SIGKILL every process of ``uid`` from a helper holding that uid (it never signals
    itself): ``kill(-1)`` until nothing is left to signal. True when none is left."""
    try:
        from .sandbox.box import kill_uid   # the sandbox's own, where it has one
    except ImportError:   # a grader before it: a forked child of this process does it
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                os.setgroups([])
                os.setgid(uid)
                os.setuid(uid)
                end = time.monotonic() + 20
                while time.monotonic() < end:
                    os.kill(-1, 9)
            except ProcessLookupError:
                code = 0
            finally:
                os._exit(code)
        return os.waitpid(pid, 0)[1] == 0
    return kill_uid(uid)


def _student(root: Path) -> str:
    try:
        meta = json.loads((root / "submission_metadata.json").read_text(encoding="utf-8"))
        u = (meta.get("users") or [{}])[0]
        return str(u.get("email") or u.get("name") or u.get("id") or "submission")
    except (OSError, ValueError, AttributeError, IndexError, TypeError):
        return "submission"


def _candidates(sub: Path) -> list[Path]:
    """The submitted notebooks: regular files only, hidden folders and symbolic links (a file's
    or a folder's: a submission from a repository may hold them) never followed."""
    out = []
    for dirpath, dirnames, filenames in os.walk(sub, followlinks=False):
        rel = Path(dirpath).relative_to(sub).parts
        if any(x.startswith(".") or x in SKIP for x in rel):
            dirnames[:] = []
            continue
        for n in filenames:
            p = Path(dirpath) / n
            if n.endswith(".ipynb") and not n.startswith(".") and not p.is_symlink() and p.is_file():
                out.append(p)
    return sorted(out)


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
    """Grade the submission under ``root`` (``/autograder``) and write its results.json.

    Order: the layout locked (:func:`lock_down`) before anything is graded; then the grading;
    then every process of its kernels' uids dead (:func:`reap_kernel_processes`); only then results.json
    (written through a temporary file in the root-only ``results/``). Staff read the details
    on stdout; the student reads results.json."""
    t0 = time.perf_counter()
    src = root / "source"
    out_path = root / "results" / "results.json"
    staff: list[str] = []
    uids: list[int] = []
    cache_before: dict | None = None
    try:
        if os.geteuid() == 0:   # on Gradescope; a non-root run has no kernel uid to hide from
            staff += ["locked: " + line for line in lock_down(root)]
        try:
            cache_before = _model_cache_state()
        except Exception as exc:  # noqa: BLE001 - a report line, never a reason not to grade
            staff.append(f"model cache: could not be checked ({type(exc).__name__}: {exc})")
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
            uids = kernel_uids(r)
            if not sandbox:
                note = ("⚠ graded WITHOUT the kernel sandbox (autograder built with --no-sandbox)"
                        + ("\n" + note if note else ""))
            data = results([r], extra_output=note)
            staff.append(staff_details(r))
    except Exception as exc:  # never leave Gradescope without a results.json
        data = failed_results(exc, time.perf_counter() - t0, traceback.format_exc())
        staff.append(data["tests"][-1]["output"])
    try:
        staff += reap_kernel_processes(uids)
    except Exception as exc:  # noqa: BLE001 - reported; results.json is still written
        staff.append(f"checking for kernel processes failed: {type(exc).__name__}: {exc}")
    if cache_before is not None:
        try:
            mc = model_cache_report(cache_before)
            data["extra_data"]["model_cache"] = mc
            staff.append(f"model cache {mc['dir']}: {'warm' if mc['warm'] else 'NOT warm'} at the start"
                         + (f" (missing {', '.join(mc['missing_at_start'])})" if mc["missing_at_start"] else "")
                         + f"; read {len(mc['read'])}, compiled {', '.join(mc['compiled']) or 'none'}"
                         + (f" in {mc['compile_s']:g} s" if mc["compiled"] else "")
                         + (f", written {len(mc['written'])}" if mc["written"] else ""))
        except Exception as exc:  # noqa: BLE001
            staff.append(f"model cache: could not be reported ({type(exc).__name__}: {exc})")
    data["execution_time"] = max(data["execution_time"], int(round(time.perf_counter() - t0)))
    write_results(data, out_path)
    # stdout is Gradescope's results/stdout: staff only (stdout_visibility "hidden")
    print(json.dumps({k: v for k, v in data.items() if k != "tests"}, ensure_ascii=False))
    for t in data["tests"]:
        print(f"  {t['status']:6}  {t['score']:g}/{t['max_score']:g}  {t['name']}")
    print("--- for course staff ---")
    print("\n".join(staff))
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
    w = sub.add_parser("warm", help="in setup.sh: fill the compiled-model cache the grader reads "
                                    "($DAY4_MODEL_CACHE), readable and not writable by the kernel")
    w.add_argument("--cache", type=Path, help="default: $DAY4_MODEL_CACHE")
    if argv and argv[0] == "run":
        args = ap.parse_args(argv)
        run(args.root)
        return 0   # the verdict is in results.json; a non-zero exit only hides it
    if argv and argv[0] == "warm":
        args = ap.parse_args(argv)
        t0 = time.perf_counter()
        rows = warm_model_cache(args.cache)
        for r in rows:
            print(f"model cache: {r['variant']:16} {'compiled' if r['compiled'] else 'already there':14} "
                  f"{r['s']:6.2f} s  {r['entry']}")
        print(f"model cache: {len(rows)} variants ready in {time.perf_counter() - t0:.1f} s")
        return 0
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
