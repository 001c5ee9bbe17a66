"""``metrics/metrics.csv`` — one row per (run, commit, metric), written safely.

The course-wide results table (the seed's ``echo … >> metrics.csv``), with three
guarantees the ``echo`` lacks:

* **upsert** — re-running a cell replaces the row with the same ``(run_id, git_sha,
  metric)`` instead of appending a duplicate; rows of other runs, commits or metrics stay;
* **atomic** — the new table is written to a temp file in the same folder, fsync'ed and
  ``os.replace``'d over the old one: a crash mid-write leaves the old file, never half a file;
* **concurrent** — an exclusive lock on ``metrics.csv.lock`` serializes the
  read-modify-write, so two writers at once (two notebooks, the grader) lose nothing; the
  lock file is removed again when the write is done (no ``.lock`` debris in ``metrics/``).

A malformed existing file is never overwritten: it is moved aside to
``metrics.csv.corrupt-<YYYYmmddTHHMMSS>`` with a :class:`MetricsWarning`, and a fresh file
is started.

Columns (in this order; the header line is exactly ``",".join(COLUMNS)``):

==========  ======================================================================
column      meaning
==========  ======================================================================
run_id      stable name of the experiment run, e.g. ``day4_gc_pd`` (part of the key)
date        ISO date the row was written, ``YYYY-MM-DD`` (local time)
day         course day, ``4``
experiment  what was compared, e.g. ``grav_comp_vs_no``
git_sha     ``git rev-parse --short HEAD`` of the working copy, ``nogit`` outside a
            repository (part of the key: each commit keeps its own rows)
seed        RNG seed of the run (``0`` for the deterministic lab)
robot       ``Panda``
controller  controller name, e.g. ``pd_grav``
n_steps     simulation steps per run (the lab: 5 s / 0.002 s = 2500)
n_runs      how many runs the value aggregates (``1``)
metric      what ``value`` measures, e.g. ``improvement_x`` (part of the key)
value       the number, written with ``repr(float(value))``
notes       free text, e.g. gains ``kp200_kd20`` (no newlines)
==========  ======================================================================

Why ``repr`` for ``value``: it is the shortest text that reads back as the *same* float
(round-trip exact, up to 17 significant digits). ``f"{v:.6g}"`` would keep 6 digits —
enough against the grader's 2 % tolerance, but a re-read value would no longer equal the
computed one, and a ratio like 1.4e5 whose denominator is a decaying 6e-7 rad transient
tail is exactly where one wants every digit when comparing two machines.

Example:
    >>> row = log_row(run_id="day4_gc_pd", experiment="grav_comp_vs_no",
    ...               controller="pd_grav", n_steps=2500, metric="improvement_x",
    ...               value=16.2, notes="kp200_kd20")          # doctest: +SKIP
    >>> read_rows(outputs.metrics_path())[-1]["value"]           # doctest: +SKIP
    '16.2'
"""
from __future__ import annotations

import contextlib
import csv
import datetime as _dt
import io
import os
import tempfile
import time
import warnings
from pathlib import Path

from filelock import FileLock, Timeout

try:
    import fcntl
except ImportError:  # not POSIX: filelock alone (its lock file then stays behind)
    fcntl = None

from . import gitinfo, outputs

COLUMNS: tuple[str, ...] = (
    "run_id", "date", "day", "experiment", "git_sha", "seed", "robot", "controller",
    "n_steps", "n_runs", "metric", "value", "notes",
)
HEADER = ",".join(COLUMNS)
KEY: tuple[str, ...] = ("run_id", "git_sha", "metric")
LOCK_TIMEOUT_S = 120.0   # an fcntl lock dies with its process, so waiting this long means a live writer


class MetricsFormatError(ValueError):
    """An existing metrics.csv does not have the expected header/columns."""


class MetricsWarning(UserWarning):
    """A malformed metrics.csv was moved aside."""


def format_value(value: float) -> str:
    """``repr(float(value))``: exact round trip (``float(format_value(v)) == v``)."""
    return repr(float(value))


def _parse(text: str, where: Path | str) -> list[dict[str, str]]:
    """Rows of a metrics.csv text; :class:`MetricsFormatError` when it is not one."""
    if "\0" in text:
        raise MetricsFormatError(f"{where}: contains NUL bytes")
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader, None)
        if header is None:
            return []
        if tuple(header) != COLUMNS:
            raise MetricsFormatError(f"{where}: header is {','.join(header)!r}, expected {HEADER!r}")
        rows = []
        for row in reader:
            if not row:  # a blank line
                continue
            if len(row) != len(COLUMNS):
                raise MetricsFormatError(
                    f"{where}: line {reader.line_num} has {len(row)} fields, expected {len(COLUMNS)}"
                )
            rows.append(dict(zip(COLUMNS, row)))
    except csv.Error as exc:
        raise MetricsFormatError(f"{where}: not valid CSV ({exc})") from None
    return rows


def _read_text(path: Path) -> str | None:
    try:
        return path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        return None
    except UnicodeDecodeError as exc:
        raise MetricsFormatError(f"{path}: not UTF-8 ({exc})") from None


def read_rows(path: str | os.PathLike | None = None) -> list[dict[str, str]]:
    """All rows of ``path`` (default ``outputs.metrics_path()``) as dicts of strings.

    A missing file is ``[]``; a malformed one raises :class:`MetricsFormatError` (reading
    never moves files — only a writer does).
    """
    p = Path(path) if path is not None else outputs.metrics_path()
    text = _read_text(p)
    return [] if text is None else _parse(text, p)


def _move_aside(path: Path, reason: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%dT%H%M%S")
    dest = path.with_name(f"{path.name}.corrupt-{stamp}")
    n = 1
    while dest.exists():
        dest = path.with_name(f"{path.name}.corrupt-{stamp}-{n}")
        n += 1
    os.replace(path, dest)
    warnings.warn(
        f"{reason}. The file was moved aside to {dest.name} (nothing deleted) and a fresh "
        f"{path.name} was started.",
        MetricsWarning,
        stacklevel=3,
    )
    return dest


def _write_atomic(path: Path, rows: list[dict[str, str]]) -> None:
    """Write ``rows`` to a temp file beside ``path``, fsync, then ``os.replace`` it in."""
    try:
        mode = path.stat().st_mode & 0o777
    except FileNotFoundError:
        mode = 0o644  # (reading the umask is not thread-safe: os.umask sets it)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS, lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # mkstemp makes 0600; keep the file as readable as before
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable (POSIX); harmless where unsupported
        dfd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def _field(name: str, value: object) -> str:
    s = str(value)
    if "\n" in s or "\r" in s:
        raise ValueError(f"metrics.csv {name} must be one line, got {s!r}")
    return s


@contextlib.contextmanager
def _exclusive(lock_file: str, timeout: float = LOCK_TIMEOUT_S):
    """Hold an exclusive lock on ``lock_file`` and delete it on release (no debris left).

    POSIX: ``flock`` on the file, then check the locked descriptor is still the file at that
    path (a previous holder may have unlinked it while we waited); if not, retry. The holder
    unlinks the file *while* holding it, so every writer always locks the same live inode.
    Elsewhere: :class:`filelock.FileLock`. Raises :class:`filelock.Timeout` after ``timeout`` s.
    """
    if fcntl is None:
        with FileLock(lock_file, timeout=timeout):
            yield
        return
    deadline = time.monotonic() + timeout
    while True:
        fd = os.open(lock_file, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            if time.monotonic() > deadline:
                raise Timeout(lock_file) from None
            time.sleep(0.01)
            continue
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock_file))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # we locked an unlinked inode: take the live one
    try:
        yield
    finally:
        try:
            os.unlink(lock_file)
        except OSError:
            pass
        os.close(fd)  # releases the flock


def log_row(
    *,
    run_id: str,
    experiment: str,
    controller: str,
    n_steps: int,
    metric: str,
    value: float,
    notes: str,
    seed: int = 0,
    n_runs: int = 1,
    robot: str = "Panda",
    day: int = 4,
    date: str | _dt.date | None = None,
    git_sha: str | None = None,
    path: str | os.PathLike | None = None,
) -> dict[str, str]:
    """Insert or replace one row of metrics.csv and return it (as written: strings).

    The row with the same ``(run_id, git_sha, metric)`` is replaced in place; otherwise the
    row is appended. ``date`` defaults to today (ISO), ``git_sha`` to
    :func:`day4.gitinfo.short_sha`, ``path`` to :func:`day4.outputs.metrics_path`.
    """
    for name, v in (("run_id", run_id), ("experiment", experiment), ("metric", metric)):
        if not str(v).strip():
            raise ValueError(f"metrics.csv {name} must not be empty")
    if isinstance(date, _dt.date):
        date = date.isoformat()
    row = {
        "run_id": run_id, "date": date or _dt.date.today().isoformat(), "day": int(day),
        "experiment": experiment, "git_sha": git_sha or gitinfo.short_sha(), "seed": int(seed),
        "robot": robot, "controller": controller, "n_steps": int(n_steps),
        "n_runs": int(n_runs), "metric": metric, "value": format_value(value), "notes": notes,
    }
    row = {k: _field(k, row[k]) for k in COLUMNS}
    p = Path(path) if path is not None else outputs.metrics_path()
    p.parent.mkdir(parents=True, exist_ok=True)
    lock_file = str(p) + ".lock"
    try:
        with _exclusive(lock_file):
            try:
                text = _read_text(p)
                rows = [] if text is None else _parse(text, p)
            except MetricsFormatError as exc:
                _move_aside(p, f"{exc}")
                rows = []
            key = tuple(row[k] for k in KEY)
            out, placed = [], False
            for r in rows:
                if tuple(r[k] for k in KEY) == key:
                    if not placed:  # replace the first, drop any older duplicates
                        out.append(row)
                        placed = True
                else:
                    out.append(r)
            if not placed:
                out.append(row)
            _write_atomic(p, out)
    except Timeout:
        raise TimeoutError(
            f"another process has held {lock_file} for {LOCK_TIMEOUT_S:.0f} s while "
            f"writing {p.name}; is a notebook or the grader stuck?"
        ) from None
    return row
