"""What one run of a submission produced — the only thing the judge looks at — and the
validation of everything that came from the kernel.

Two sources, both untrusted:

* the kernel's channel (``day4.evidence``): display messages of type
  :data:`day4.evidence.MIME` on this kernel's IOPub. Each message is size-capped by the
  socket before it is decoded (``MAX_MESSAGE_BYTES``); each record's fields are checked here;
  arrays arrive as an uncompressed ``.npz`` whose zip directory and ``.npy`` headers are read
  and bounded before any array is materialised (no pickle, no deflate: no zip bombs);
* files in the submission's work folder, read with :func:`read_work_file`: every path
  component opened with ``O_NOFOLLOW`` (a symlink anywhere is refused), regular files only,
  at most ``max_bytes``.
"""
from __future__ import annotations

import base64
import binascii
import io
import math
import os
import stat
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from day4.evidence import MAX_AXES, MAX_LINES, MAX_POINTS, MIME, series_key  # noqa: F401

MAX_MESSAGE_BYTES = 64 * 1024 * 1024      # one IOPub message (zmq MAXMSGSIZE)
MAX_NPZ_BYTES = 48 * 1024 * 1024          # one probe's arrays, decoded
MAX_ARRAY_ELEMENTS = 5_000_000            # one array
MAX_RECORDS = 256                         # savefig / metrics records per run
MAX_RECORD_BYTES = 128 * 1024 * 1024      # all records of a run together (their size on the wire)
MAX_PNG_BYTES = 50 * 1024 * 1024
MAX_CSV_BYTES = 10 * 1024 * 1024


@dataclass
class CellIssue:
    """Something that went wrong in one notebook cell."""

    cell: int            # 0-based index in the notebook (markdown cells count); shown 1-based
    first_line: str
    kind: str            # "error" | "timeout" | "died" | "not run"
    ename: str = ""
    evalue: str = ""

    def text(self) -> str:
        where = f"cell {self.cell + 1} (`{self.first_line}`)"
        if self.kind == "error":
            return f"{where}: {self.ename}: {self.evalue}"
        if self.kind == "timeout":
            return f"{where}: timed out — {self.evalue}"
        if self.kind == "died":
            return f"{where}: the kernel died — {self.evalue}"
        return f"{where}: not run — {self.evalue}"

    def as_dict(self) -> dict:
        return {"cell": self.cell, "first_line": self.first_line, "kind": self.kind,
                "ename": self.ename, "evalue": self.evalue}


@dataclass
class ProbeResult:
    """One function check's calls, as the kernel reported them (validated)."""

    check: str
    status: str = "not run"      # "done" | "timeout" | "died" | "not run" | "bad"
    message: str = ""
    results: list[tuple | None] = field(default_factory=list)
    errors: dict[int, str] = field(default_factory=dict)
    missing: str | None = None


@dataclass
class WorkFile:
    data: bytes
    mtime: float
    size: int


@dataclass
class Evidence:
    """Everything the judge may use from one run."""

    started: float                                  # epoch s, before the first kernel started
    issues: list[CellIssue] = field(default_factory=list)
    probes: dict[str, ProbeResult] = field(default_factory=dict)
    savefig: list[dict] = field(default_factory=list)   # validated records, oldest first
    metrics: list[dict] = field(default_factory=list)
    files: dict[str, WorkFile | str] = field(default_factory=dict)  # rel path → file or why not
    sandbox: str = ""
    tier: str = ""                                  # "full" | "container" | "none"
    restarts: int = 0
    cpu_accounting: str = ""                        # how timings["kernel_cpu_s"] was counted
    waited_s: float = 0.0                           # kernels' time waiting for a core (not counted)
    rerun_candidate: str = ""                       # a wall-clock timeout on a loaded machine
    timings: dict[str, float] = field(default_factory=dict)
    channel_problems: list[str] = field(default_factory=list)


class BadEvidence(ValueError):
    """A record from the kernel that is malformed or over a cap (the submission's problem)."""


# --- arrays -----------------------------------------------------------------------------

def decode_npz(b64: object, max_bytes: int = MAX_NPZ_BYTES) -> dict[str, np.ndarray]:
    """Arrays of a base64 ``.npz``; every size checked before anything is inflated or copied."""
    if not isinstance(b64, str):
        raise BadEvidence("the arrays are not a base64 string")
    if len(b64) > (max_bytes // 3 + 1) * 4:
        raise BadEvidence(f"the arrays are over {max_bytes >> 20} MB")
    if not b64:
        return {}
    try:
        raw = base64.b64decode(b64, validate=True)
    except (binascii.Error, ValueError):
        raise BadEvidence("the arrays are not valid base64") from None
    try:
        zf = zipfile.ZipFile(io.BytesIO(raw))
        infos = zf.infolist()
    except (zipfile.BadZipFile, ValueError, OSError, EOFError):
        raise BadEvidence("the arrays are not a readable .npz") from None
    if len(infos) > 10_000:
        raise BadEvidence("too many arrays")
    total = 0
    out: dict[str, np.ndarray] = {}
    for info in infos:
        if info.compress_type != zipfile.ZIP_STORED:
            raise BadEvidence("compressed arrays are not accepted")
        total += info.file_size
        if info.file_size > max_bytes or total > max_bytes:
            raise BadEvidence(f"the arrays are over {max_bytes >> 20} MB")
        name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        try:
            with zf.open(info) as f:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
                elif version == (2, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    raise BadEvidence(f"{name}: unsupported .npy version {version}")
                if dtype.hasobject or dtype.kind not in "biuf":
                    raise BadEvidence(f"{name}: not an array of numbers ({dtype})")
                n = math.prod(shape)
                if n > MAX_ARRAY_ELEMENTS or n * dtype.itemsize > info.file_size:
                    raise BadEvidence(f"{name}: shape {shape} is implausible")
                data = f.read(n * dtype.itemsize)
                if len(data) != n * dtype.itemsize:
                    raise BadEvidence(f"{name}: truncated")
                a = np.frombuffer(data, dtype=dtype).reshape(shape, order="F" if fortran else "C")
                out[name] = np.array(a, dtype=float)
        except BadEvidence:
            raise
        except Exception as exc:  # a forged header: the submission's problem, said plainly
            raise BadEvidence(f"{name}: unreadable array ({type(exc).__name__})") from None
    return out


def probe_result(check: str, n_outputs: list[int], record: dict) -> ProbeResult:
    """Validate one probe record against the number of cases and outputs the grader expects."""
    n = len(n_outputs)
    res = ProbeResult(check, "done", results=[None] * n)
    if isinstance(record.get("missing"), str) and record["missing"]:
        res.missing = record["missing"][:300]
        return res
    raw_errors = record.get("errors") if isinstance(record.get("errors"), dict) else {}
    for k, v in list(raw_errors.items())[:n]:
        try:
            i = int(k)
        except (TypeError, ValueError):
            continue
        if 0 <= i < n and isinstance(v, dict):
            etype, msg = str(v.get("type", "Exception"))[:80], str(v.get("message", ""))[:600]
            res.errors[i] = ("not implemented yet" if etype == "NotImplementedError"
                             else f"raised {etype}: {msg}")
    try:
        arrays = decode_npz(record.get("npz", ""))
    except BadEvidence as exc:
        return ProbeResult(check, "bad", f"its results could not be accepted: {exc}", [None] * n)
    for i, k_out in enumerate(n_outputs):
        if i in res.errors:
            continue
        keys = [f"case{i}_out{j}" for j in range(k_out)]
        if all(k in arrays for k in keys):
            res.results[i] = tuple(arrays[k] for k in keys)
    return res


# --- savefig and metrics records ---------------------------------------------------------

def _series(arrays: dict[str, np.ndarray], key: str) -> np.ndarray | None:
    a = arrays.get(key)
    return a if a is not None and a.ndim == 1 and a.size <= MAX_POINTS else None


def savefig_record(record: dict) -> dict | None:
    """A validated savefig record (each line's x, y as arrays from its ``npz``), or None."""
    path, sha = record.get("path"), record.get("sha256")
    if not isinstance(path, str) or len(path) > 4096:
        return None
    if sha is not None and not (isinstance(sha, str) and len(sha) == 64):
        return None
    axes_in = record.get("axes")
    if not isinstance(axes_in, list) or len(axes_in) > MAX_AXES:
        return None
    try:
        arrays = decode_npz(record.get("npz", ""))
    except BadEvidence:
        return None
    axes = []
    for i, ax in enumerate(axes_in):
        if not isinstance(ax, dict) or not isinstance(ax.get("lines"), list) or \
                len(ax["lines"]) > MAX_LINES:
            return None
        lines = []
        for j, line in enumerate(ax["lines"]):
            if not isinstance(line, dict):
                return None
            gid = line.get("gid")
            lines.append({"gid": gid if isinstance(gid, str) and len(gid) <= 100 else None,
                          "label": str(line.get("label", ""))[:200],
                          "x": _series(arrays, series_key(i, j, "x")),
                          "y": _series(arrays, series_key(i, j, "y"))})
        axes.append({"xscale": str(ax.get("xscale", ""))[:20], "yscale": str(ax.get("yscale", ""))[:20],
                     "lines": lines})
    return {"path": path, "sha256": sha, "axes": axes}


def metrics_record(record: dict) -> dict | None:
    row = record.get("row")
    if not isinstance(row, dict) or len(row) > 64:
        return None
    return {"row": {str(k)[:100]: str(v)[:1000] for k, v in row.items()}}


# --- files in the work folder ------------------------------------------------------------

def read_work_file(root: Path, rel: str, max_bytes: int) -> WorkFile | str:
    """``root/rel`` without following any symlink: a regular file of at most ``max_bytes``,
    or a one-line reason why not."""
    parts = [p for p in rel.split("/") if p]
    if not parts or any(p in (".", "..") for p in parts):
        return f"{rel}: not a plain relative path"
    flags_dir = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        fd = os.open(root, flags_dir)
    except OSError as exc:
        return f"the work folder cannot be read ({exc.strerror})"
    try:
        for p in parts[:-1]:
            try:
                nfd = os.open(p, flags_dir, dir_fd=fd)
            except FileNotFoundError:
                return "missing"
            except OSError as exc:
                return (f"{rel}: {p} is a symlink or not a folder — refused"
                        if exc.errno in (40, 20) else f"{rel}: {exc.strerror}")
            os.close(fd)
            fd = nfd
        try:
            ffd = os.open(parts[-1], os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK,
                          dir_fd=fd)
        except FileNotFoundError:
            return "missing"
        except OSError as exc:
            return (f"{rel} is a symlink — refused" if exc.errno == 40 else f"{rel}: {exc.strerror}")
        try:
            st = os.fstat(ffd)
            if not stat.S_ISREG(st.st_mode):
                return f"{rel} is not a regular file — refused"
            if st.st_size > max_bytes:
                return f"{rel} is {st.st_size / 1e6:.0f} MB — over the {max_bytes >> 20} MB limit"
            chunks, left = [], max_bytes + 1
            while left > 0:
                b = os.read(ffd, min(left, 1 << 20))
                if not b:
                    break
                chunks.append(b)
                left -= len(b)
            data = b"".join(chunks)
            if len(data) > max_bytes:
                return f"{rel} grew past the {max_bytes >> 20} MB limit while it was read"
            return WorkFile(data, st.st_mtime, len(data))
        finally:
            os.close(ffd)
    finally:
        os.close(fd)


def folder_bytes(root: Path, max_entries: int = 100_000) -> int:
    """Bytes under ``root`` (not following symlinks), counting at most ``max_entries`` entries."""
    total, seen, stack = 0, 0, [str(root)]
    while stack and seen < max_entries:
        try:
            with os.scandir(stack.pop()) as it:
                for e in it:
                    seen += 1
                    try:
                        st = e.stat(follow_symlinks=False)
                    except OSError:
                        continue
                    total += st.st_blocks * 512 if hasattr(st, "st_blocks") else st.st_size
                    if stat.S_ISDIR(st.st_mode):
                        stack.append(e.path)
        except OSError:
            continue
    return total
