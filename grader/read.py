"""Stage 1 — read: a submitted file becomes a notebook the runner can execute, or a reason.

Every size is checked before the part it bounds is parsed: the file (``MAX_FILE_BYTES``,
read through one ``O_NOFOLLOW`` descriptor: a symlinked submission is refused), the JSON
nesting depth (scanned on the raw text before ``json.loads``), the number of cells, each code
cell and all code together. Valid nbformat 3 and 4.x notebooks are converted and graded;
anything else — ``"nbformat": "four"``, a list, binary, deeply nested JSON — is a
:class:`NotebookError` whose message says what is wrong and what to do.

The assignment is decided by where the notebook was submitted (``--assignment``, the
Gradescope autograder) when that is given; the notebook's ``day4.assignment`` metadata and
its file name must then agree with it.
"""
from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path

import nbformat
from nbformat.corpus.words import generate_corpus_id

MAX_FILE_BYTES = 50 * 1024 * 1024     # a lab notebook with its figures inline is ~0.3 MB
MAX_DEPTH = 64                        # JSON nesting: a notebook needs 6
MAX_CELLS = 2_000
MAX_CELL_CODE = 256 * 1024            # characters in one code cell
MAX_TOTAL_CODE = 2 * 1024 * 1024      # characters of code in the whole notebook


MAX_SYNTAX_DEPTH = 200                # a code cell's syntax tree (honest cells: < 30); the
                                      # grader's own scans of the code recurse over it


class NotebookError(ValueError):
    """The file is not a gradable notebook; the message says what to do."""


def read_bytes(path: Path, limit: int = MAX_FILE_BYTES) -> bytes:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK)
    except OSError as exc:
        if exc.errno == 40:
            raise NotebookError(f"{path.name} is a symbolic link — submit the notebook file itself") from None
        raise NotebookError(f"cannot read {path.name}: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise NotebookError(f"{path.name} is not a regular file")
        if st.st_size > limit:
            raise NotebookError(f"{path.name} is {st.st_size / 1e6:.0f} MB (limit {limit / 1e6:.0f} MB) "
                                f"— clear its outputs and save again")
        data = os.read(fd, limit + 1)
        while len(data) <= limit:
            more = os.read(fd, limit + 1 - len(data))
            if not more:
                break
            data += more
        if len(data) > limit:
            raise NotebookError(f"{path.name} is over {limit / 1e6:.0f} MB — clear its outputs and save again")
        return data
    finally:
        os.close(fd)


# A JSON string (or one left open at the end of the text), escapes included; and a bracket.
_JSON_STRING = re.compile(r'"[^"\\]*(?:\\[\s\S][^"\\]*)*(?:"|\\?\Z)')
_BRACKET = re.compile(r"[\[\]{}]")


def json_depth(text: str, limit: int = MAX_DEPTH) -> int:
    """Maximum nesting of ``[``/``{`` outside strings, stopping early past ``limit``.

    The strings go first (one regex pass), then only the brackets are walked: a lab
    notebook with its outputs is ~0.7 MB, which a loop over every character takes 17 ms for.
    """
    depth = best = 0
    for ch in _BRACKET.findall(_JSON_STRING.sub("", text)):
        if ch in "[{":
            depth += 1
            if depth > best:
                best = depth
                if best > limit:
                    return best
        else:
            depth -= 1
    return best


def syntax_depth(src: str) -> int:
    """Depth of the cell's syntax tree (iteratively); a cell Python cannot even parse for its
    nesting counts as too deep, one with a syntax error (or magics) as 0 (the kernel says)."""
    import ast

    from .sandbox import scan

    try:
        tree = scan.parse_cell(src)
    except (RecursionError, MemoryError):
        return MAX_SYNTAX_DEPTH + 1
    if tree is None:
        return 0
    best, stack = 0, [(tree, 1)]
    while stack:
        node, d = stack.pop()
        if d > best:
            best = d
            if best > MAX_SYNTAX_DEPTH:
                return best
        stack.extend((c, d + 1) for c in ast.iter_child_nodes(node))
    return best


def _source(value) -> str:
    if isinstance(value, list):
        return "".join(x for x in value if isinstance(x, str))
    return value if isinstance(value, str) else ""


def parse(raw: bytes, name: str) -> tuple[nbformat.NotebookNode, str]:
    """The notebook (rebuilt cell by cell so every cell executes safely) and its JSON text."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise NotebookError(f"{name} is not UTF-8 text — is it a notebook?") from None
    if json_depth(text) > MAX_DEPTH:
        raise NotebookError(f"{name} nests JSON deeper than {MAX_DEPTH} levels — not a notebook")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise NotebookError(f"{name} is not valid notebook JSON (line {exc.lineno}, column "
                            f"{exc.colno}: {exc.msg}) — open it in Jupyter, fix or re-download, "
                            f"and save again") from None
    except RecursionError:
        raise NotebookError(f"{name} nests JSON too deeply — not a notebook") from None
    if not isinstance(data, dict):
        raise NotebookError(f"{name} is JSON but not a notebook (a {type(data).__name__}, not an object)")
    major = data.get("nbformat", 4)
    if isinstance(major, bool) or not isinstance(major, int):
        raise NotebookError(f"{name}: \"nbformat\" is {json.dumps(major)[:40]}, not a number — "
                            f"save it again from Jupyter")
    if major not in (3, 4):
        raise NotebookError(f"{name}: nbformat {major} is not a notebook format this grader reads (3 or 4)")
    if major == 3:
        try:
            data = json.loads(nbformat.writes(nbformat.reads(text, as_version=4)))
        except Exception as exc:
            raise NotebookError(f"{name} is an nbformat 3 notebook that cannot be converted "
                                f"({type(exc).__name__}: {str(exc)[:200]})") from None
    cells_in = data.get("cells")
    if not isinstance(cells_in, list):
        raise NotebookError(f"{name} is JSON but not a notebook (no list of cells)")
    if len(cells_in) > MAX_CELLS:
        raise NotebookError(f"{name} has {len(cells_in)} cells (limit {MAX_CELLS})")
    cells, total = [], 0
    for i, c in enumerate(cells_in):
        if not isinstance(c, dict):
            continue
        src = _source(c.get("source", ""))
        ctype = c.get("cell_type") if c.get("cell_type") in ("code", "markdown", "raw") else "raw"
        meta = c.get("metadata") if isinstance(c.get("metadata"), dict) else {}
        meta = {k: v for k, v in meta.items() if k in ("tags", "day4")}  # nothing else is used
        if "tags" in meta:   # the schema's form (unique strings), whatever the file said
            tags = meta["tags"] if isinstance(meta["tags"], list) else []
            meta["tags"] = list(dict.fromkeys(t for t in tags if isinstance(t, str)))
        if ctype == "code":
            if len(src) > MAX_CELL_CODE:
                raise NotebookError(f"{name}: code cell {i + 1} has {len(src)} characters "
                                    f"(limit {MAX_CELL_CODE}) — no honest exercise needs that much")
            total += len(src)
            if total > MAX_TOTAL_CODE:
                raise NotebookError(f"{name}: over {MAX_TOTAL_CODE} characters of code in all")
            if syntax_depth(src) > MAX_SYNTAX_DEPTH:
                raise NotebookError(f"{name}: code cell {i + 1} nests its code deeper than "
                                    f"{MAX_SYNTAX_DEPTH} levels — not an exercise solution")
            cells.append(_cell("code", src, meta, execution_count=None, outputs=[]))
        elif ctype == "markdown":
            cells.append(_cell("markdown", src, meta))
        else:
            cells.append(_cell("raw", src, meta))
    meta = data.get("metadata") if isinstance(data.get("metadata"), dict) else {}
    day4 = meta.get("day4") if isinstance(meta.get("day4"), dict) else {}
    nb = nbformat.v4.new_notebook(cells=cells, metadata={"day4": day4} if day4 else {})
    try:
        nbformat.validate(nb)   # once for the whole notebook (per cell cost 10 ms a lab)
    except nbformat.ValidationError as exc:
        raise NotebookError(f"{name}: its cells do not form a valid notebook "
                            f"({str(exc).splitlines()[0][:200]})") from None
    return nb, nbformat.v4.writes_json(nb)   # validated just above


def _cell(kind: str, source: str, metadata: dict, **fields) -> nbformat.NotebookNode:
    """A fresh cell, as ``nbformat.v4.new_*_cell`` makes it, without its validation."""
    return nbformat.NotebookNode(id=generate_corpus_id(), cell_type=kind, source=source,
                                 metadata=nbformat.NotebookNode(metadata), **fields)


def assignment_named(nb, path: Path) -> str:
    """What the notebook itself says it is: its ``day4.assignment`` metadata, else its file name."""
    meta = nb.metadata.get("day4") if nb is not None else None
    name = meta.get("assignment") if isinstance(meta, dict) else None
    return name if isinstance(name, str) and name else path.stem


def assignment_conflict(nb, path: Path, fixed: str, known: set[str]) -> str | None:
    """Why a notebook submitted for ``fixed`` names another assignment, or None."""
    meta = nb.metadata.get("day4") if nb is not None else None
    said = meta.get("assignment") if isinstance(meta, dict) else None
    if isinstance(said, str) and said and said != fixed:
        return (f"this notebook is assignment {said!r} (its metadata says so) but it was submitted "
                f"for {fixed!r} — submit the {fixed} notebook")
    if path.stem in known and path.stem != fixed:
        return (f"this notebook is named {path.name} but it was submitted for {fixed!r} — submit "
                f"the {fixed} notebook")
    return None
