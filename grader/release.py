"""Generate the student files from the solutions — ``solutions/`` is the single source.

``python -m grader.release`` (``make release``) writes, for every ``solutions/NN_*.ipynb``:

* ``notebooks/NN_*.ipynb`` — the student notebook: in code cells every region from
  ``### BEGIN SOLUTION`` to ``### END SOLUTION`` becomes, at the marker's indentation::

      # TODO: implement this (see the text above)
      raise NotImplementedError("<enclosing def>")

  (the name is the innermost ``def`` around the region; outside a def the cell's first
  defined name; else ``"this exercise"``). Lines containing ``### SOLUTION ONLY`` are
  dropped. In markdown cells every ``<!-- BEGIN SOLUTION -->`` … ``<!-- END SOLUTION -->``
  region is removed (the recipe stays in the solution; the text around it is the hint).
  In code cells tagged ``prediction`` every ``my_prediction_<id> = <number>`` line keeps its
  name and comment and loses its number (``= ...``): the student writes their own;
  Outputs and execution counts are cleared; notebook and cell metadata are kept
  (except nbclient's per-cell ``execution`` timestamps, which describe the solution run);
* ``src/day4_grav_comp.py`` from ``solutions/03_gravity_comp_lab.ipynb`` — the seed's
  plain-script deliverable, exported with nbconvert's ``PythonExporter``: cells tagged
  ``no-script`` dropped, markdown kept as comments, solution markers removed.

The output is a pure function of the input (byte-identical on every run), so
``python -m grader.release --check`` can list stale files and exit 1 (a test runs it).

``python -m grader.release --execute [NOTEBOOK ...]`` (``make execute``) re-executes the
solutions in place with nbclient (kernel cwd = the notebook's folder, ``PYTHONPATH`` = the
repository, the inline matplotlib backend so figures are stored), storing outputs; a notebook whose execution
fails is left untouched.

Example:
    >>> print(strip_solution('def f(x):\\n    ### BEGIN SOLUTION\\n    return x\\n    ### END SOLUTION'))
    def f(x):
        # TODO: implement this (see the text above)
        raise NotImplementedError("f")
"""
from __future__ import annotations

import argparse
import ast
import copy
import os
import re
import sys
import time
from pathlib import Path

import nbformat

from day4 import predictions

REPO = Path(__file__).resolve().parent.parent
BEGIN = "### BEGIN SOLUTION"
END = "### END SOLUTION"
SOLUTION_ONLY = "### SOLUTION ONLY"
MD_BEGIN = "<!-- BEGIN SOLUTION -->"   # in markdown cells: a recipe the release leaves out
MD_END = "<!-- END SOLUTION -->"
TODO = "# TODO: implement this (see the text above)"
NO_SCRIPT_TAG = "no-script"
PREDICTION_TAG = predictions.TAG   # answer cells: `my_prediction_<id> = <number>` → `= ...`
NOTEBOOK_GLOB = "[0-9][0-9]_*.ipynb"
SCRIPT_SOURCE = "solutions/03_gravity_comp_lab.ipynb"
SCRIPT_TARGET = "src/day4_grav_comp.py"
VOLATILE_CELL_METADATA = ("execution",)   # nbclient's record_timing timestamps


class ReleaseError(ValueError):
    """A solution notebook's markers are malformed; the message names notebook and cell."""


# --- the student version of one cell -------------------------------------------

_DEF = re.compile(r"^(\s*)(?:async\s+)?def\s+([A-Za-z_]\w*)")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _enclosing_def_by_indent(lines: list[str], idx: int) -> str | None:
    """Fallback when the cell does not parse: walk up through the enclosing block headers."""
    limit = _indent(lines[idx])
    for line in reversed(lines[:idx]):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if _indent(line) < limit:
            if m := _DEF.match(line):
                return m.group(2)
            limit = _indent(line)
            if limit == 0:
                return None
    return None


def _defs(source: str) -> tuple[list[ast.AST], list[str]] | None:
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return None
    funcs = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    names: list[str] = []
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.append(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names += [t.id for t in targets if isinstance(t, ast.Name)]
    return funcs, names


_TOP_NAME = re.compile(r"^(?:(?:async\s+)?def|class)\s+([A-Za-z_]\w*)|^([A-Za-z_]\w*)\s*(?::[^=]*)?=(?!=)")


def _first_name_by_regex(lines: list[str]) -> str | None:
    for line in lines:
        if m := _TOP_NAME.match(line):
            return m.group(1) or m.group(2)
    return None


def enclosing_name(source: str, line_index: int) -> str:
    """Name for the ``NotImplementedError`` of the region starting at ``line_index`` (0-based).

    The innermost ``def`` containing that line (by the AST when the cell parses — the
    markers are comments — else by indentation); outside any def the cell's first defined
    name; else ``"this exercise"``.
    """
    lines = source.split("\n")
    parsed = _defs(source)
    if parsed is not None:
        lineno = line_index + 1
        inner = [f for f in parsed[0] if f.lineno <= lineno <= (f.end_lineno or f.lineno)]
        if inner:
            return max(inner, key=lambda f: f.lineno).name
        return parsed[1][0] if parsed[1] else "this exercise"
    return (_enclosing_def_by_indent(lines, line_index) or _first_name_by_regex(lines)
            or "this exercise")


def strip_solution(source: str, where: str = "cell") -> str:
    """The student version of a code cell's source (see the module docstring)."""
    lines = source.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if END in line:
            raise ReleaseError(f"{where}: line {i + 1}: {END!r} without {BEGIN!r}")
        if BEGIN in line:
            j = next((k for k in range(i + 1, len(lines)) if END in lines[k] or BEGIN in lines[k]),
                     None)
            if j is None or BEGIN in lines[j]:
                raise ReleaseError(f"{where}: line {i + 1}: {BEGIN!r} has no matching {END!r}")
            pad = line[: _indent(line)]
            name = enclosing_name(source, i)
            out += [pad + TODO, f'{pad}raise NotImplementedError("{name}")']
            i = j + 1
            continue
        if SOLUTION_ONLY not in line:
            out.append(line)
        i += 1
    return "\n".join(out)


def strip_markdown_solution(source: str, where: str = "cell") -> str:
    """A markdown cell for the student: every ``<!-- BEGIN SOLUTION -->`` … ``<!-- END
    SOLUTION -->`` region (markers included) is removed. The solution notebook renders the
    region (the comments are invisible); the release keeps only the text around it — the
    idea and the hint, not the line-by-line recipe."""
    out, pos = [], 0
    while True:
        b, e = source.find(MD_BEGIN, pos), source.find(MD_END, pos)
        if b < 0:
            if e >= 0:
                raise ReleaseError(f"{where}: {MD_END!r} without {MD_BEGIN!r}")
            out.append(source[pos:])
            break
        if e < b:
            raise ReleaseError(f"{where}: {MD_END!r} without {MD_BEGIN!r}" if e >= 0
                               else f"{where}: {MD_BEGIN!r} has no matching {MD_END!r}")
        nxt = source.find(MD_BEGIN, b + len(MD_BEGIN))
        if 0 <= nxt < e:
            raise ReleaseError(f"{where}: {MD_BEGIN!r} has no matching {MD_END!r}")
        out.append(source[pos:b])
        pos = e + len(MD_END)
    text = "".join(out)
    return re.sub(r"\n{3,}", "\n\n", text).strip("\n")


def student_notebook(nb: nbformat.NotebookNode, name: str = "notebook") -> nbformat.NotebookNode:
    """A copy of ``nb`` with solutions stripped and outputs cleared; metadata kept."""
    nb = copy.deepcopy(nb)
    for k, cell in enumerate(nb.cells):
        where = f"{name} cell {k} (id {cell.get('id', '?')})"
        for key in VOLATILE_CELL_METADATA:
            cell.metadata.pop(key, None)
        if cell.cell_type == "code":
            cell.source = strip_solution(cell.source, where)
            if PREDICTION_TAG in cell.metadata.get("tags", []):
                cell.source = predictions.empty_source(cell.source)
            cell.outputs = []
            cell.execution_count = None
        elif BEGIN in cell.source or END in cell.source:
            raise ReleaseError(f"{where}: solution markers are only allowed in code cells "
                               f"(markdown uses {MD_BEGIN} … {MD_END})")
        elif cell.cell_type == "markdown":
            cell.source = strip_markdown_solution(cell.source, where)
    return nb


# --- the plain script ------------------------------------------------------------

def _script_header(source_rel: str) -> str:
    return f'''#!/usr/bin/env python
# GENERATED FILE: do not edit. Generated from {source_rel} by `make release`
# (python -m grader.release); edit the notebook and re-run `make release` instead.
#
# Run from the repository root:  .venv/bin/python {SCRIPT_TARGET}
# It writes figures/ and metrics/metrics.csv under the repository root (day4.outputs).

import sys
from pathlib import Path

try:
    import grader  # noqa: F401  (installed into .venv, editable, by `make venv`)
except ImportError:  # a bare checkout: the package sits at the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
'''


def _script_source(code: str) -> str:
    """A code cell for the script: solution markers removed, the code itself kept."""
    kept = []
    for line in code.split("\n"):
        if BEGIN in line or END in line:
            continue
        if SOLUTION_ONLY in line:
            line = re.sub(r"\s*#*\s*SOLUTION ONLY.*$", "", line)
            if not line.strip():
                continue
        kept.append(line)
    return "\n".join(kept)


def export_script(nb: nbformat.NotebookNode, source_rel: str = SCRIPT_SOURCE) -> str:
    """The notebook as a runnable Python script (nbconvert ``PythonExporter``)."""
    from nbconvert import PythonExporter
    from traitlets.config import Config

    nb = copy.deepcopy(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.source = _script_source(cell.source)
            cell.outputs, cell.execution_count = [], None
    cfg = Config()
    cfg.TagRemovePreprocessor.enabled = True
    cfg.TagRemovePreprocessor.remove_cell_tags = {NO_SCRIPT_TAG}
    cfg.TemplateExporter.exclude_input_prompt = True
    body, _ = PythonExporter(config=cfg).from_notebook_node(nb)
    lines = [ln.rstrip() for ln in body.split("\n")]
    while lines and (not lines[0] or lines[0].startswith(("#!", "# coding"))):
        lines.pop(0)  # nbconvert's own header; ours replaces it
    text = re.sub(r"\n{4,}", "\n\n\n", "\n".join(lines)).strip("\n")
    return _script_header(source_rel) + "\n\n" + text + "\n"


# --- all targets ------------------------------------------------------------------

def _dumps(nb: nbformat.NotebookNode) -> str:
    nbformat.validate(nb)
    text = nbformat.writes(nb, version=nbformat.NO_CONVERT)
    return text if text.endswith("\n") else text + "\n"


def solution_notebooks(repo: Path | None = None) -> list[Path]:
    return sorted(((repo or REPO) / "solutions").glob(NOTEBOOK_GLOB))


_README_BLOCK = re.compile(r"(<!-- exercises:(\S+) -->\n).*?(<!-- /exercises -->)", re.S)


def exercise_table(assignment: str) -> str:
    """The README's exercise table of one assignment, from the check registry."""
    from .checks import registry

    rows = ["| function | signature (units, shapes) | what it does |", "|---|---|---|"]
    for e in registry.get(assignment).exercises:
        doc = e.doc.replace("|", "\\|")  # a literal | would split the table cell
        rows.append(f"| `{e.name}` | `{e.signature}` | {doc} |")
    return "\n".join(rows) + "\n"


def readme_text(text: str) -> str:
    """README with every ``<!-- exercises:NAME -->`` block regenerated from the registry."""
    return _README_BLOCK.sub(lambda mt: mt.group(1) + exercise_table(mt.group(2)) + mt.group(3), text)


def targets(repo: Path | None = None) -> dict[Path, str]:
    """Every generated file (absolute path) and the exact text it must have."""
    repo = repo or REPO
    out: dict[Path, str] = {}
    for src in solution_notebooks(repo):
        nb = nbformat.read(src, as_version=4)
        out[repo / "notebooks" / src.name] = _dumps(student_notebook(nb, f"solutions/{src.name}"))
        if src == repo / SCRIPT_SOURCE:
            out[repo / SCRIPT_TARGET] = export_script(nb, SCRIPT_SOURCE)
    readme = repo / "README.md"
    if readme.is_file():  # its exercise tables are generated; the prose is not
        out[readme] = readme_text(readme.read_text(encoding="utf-8"))
    return out


def stale(repo: Path | None = None) -> list[str]:
    """Generated files that are missing, differ, or have no source: ``["path: why", ...]``."""
    repo = repo or REPO
    want = targets(repo)
    problems = []
    for path, text in want.items():
        rel = path.relative_to(repo)
        if not path.is_file():
            problems.append(f"{rel}: missing")
        elif path.read_text(encoding="utf-8") != text:
            problems.append(f"{rel}: out of date")
    for path in sorted((repo / "notebooks").glob(NOTEBOOK_GLOB)):
        if path not in want:
            problems.append(f"{path.relative_to(repo)}: no solutions/{path.name} (delete it)")
    return problems


def write(repo: Path | None = None) -> tuple[list[Path], int]:
    """Write every target whose content changed; return (paths written, number of targets)."""
    repo = repo or REPO
    written = []
    want = targets(repo)
    for path, text in want.items():
        if path.is_file() and path.read_text(encoding="utf-8") == text:
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text, encoding="utf-8")
        if path.suffix == ".py":
            os.chmod(tmp, 0o755)  # runnable as ./src/day4_grav_comp.py
        os.replace(tmp, path)
        written.append(path)
    for path in sorted((repo / "notebooks").glob(NOTEBOOK_GLOB)):
        if path not in want:
            print(f"warning: {path.relative_to(repo)} has no solutions/{path.name}; delete it")
    return written, len(want)


# --- re-executing the solutions --------------------------------------------------------

def _rel(path: Path, repo: Path) -> str:
    try:
        return str(path.relative_to(repo))
    except ValueError:
        return str(path)


def coalesce_streams(outputs: list) -> list:
    """Merge consecutive stream outputs of the same stream into one.

    How a kernel chunks printed text depends on timing; merged, the stored outputs of two
    runs are byte-identical, so re-executing leaves no diff when nothing changed.
    """
    merged: list = []
    for out in outputs:
        prev = merged[-1] if merged else None
        if (out.get("output_type") == "stream" and prev is not None
                and prev.get("output_type") == "stream" and prev.get("name") == out.get("name")):
            prev["text"] = prev["text"] + out["text"]
        else:
            merged.append(out)
    return merged


def execute(notebooks: list[Path] | None = None, repo: Path | None = None, timeout: int = 600) -> int:
    """Re-run each solution notebook in place (nbclient); return the number that failed."""
    repo = repo or REPO
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError

    paths = notebooks or solution_notebooks(repo)
    if os.environ.get("DAY4_OUTPUT_DIR"):
        print(f"note: DAY4_OUTPUT_DIR={os.environ['DAY4_OUTPUT_DIR']} is set: the reference "
              f"figures/ and metrics/ are written there, not under {repo}")
    # The kernel inherits this process's environment: let it import grader from the repo.
    # The inline backend stores the figures as images, so a reader of solutions/ sees them.
    # nbval runs under Agg and never compares images; the notebooks close each figure and
    # show it with display(fig), whose text part is the same under both backends.
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(repo)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
    failed = 0
    for path in paths:
        path = Path(path).resolve()
        nb = nbformat.read(path, as_version=4)
        start = time.perf_counter()
        client = NotebookClient(
            nb, timeout=timeout, record_timing=False,  # no timestamps: stable diffs
            kernel_name=nb.metadata.get("kernelspec", {}).get("name", "python3"),
            resources={"metadata": {"path": str(path.parent)}},
        )
        try:
            client.execute()
        except CellExecutionError as exc:
            failed += 1
            print(f"✗ {_rel(path, repo)}: a cell failed; notebook left unchanged\n{exc}",
                  file=sys.stderr)
            continue
        for cell in nb.cells:
            if cell.cell_type == "code":
                cell.outputs = coalesce_streams(cell.outputs)
        nbformat.write(nb, path)
        print(f"✓ {_rel(path, repo)} executed in {time.perf_counter() - start:.1f} s")
    return failed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m grader.release",
                                 description="Generate notebooks/ and the lab script from solutions/.")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true",
                      help="write nothing; exit 1 listing stale generated files")
    mode.add_argument("--execute", action="store_true",
                      help="re-execute solution notebooks in place (all, or those given)")
    ap.add_argument("notebooks", nargs="*", type=Path, help="with --execute: notebooks to run")
    args = ap.parse_args(argv)
    if args.notebooks and not args.execute:
        ap.error("notebook arguments are only used with --execute")
    try:
        if args.execute:
            return 1 if execute(args.notebooks or None) else 0
        if not solution_notebooks():
            print("no solutions/NN_*.ipynb: nothing to release")
            return 0
        if args.check:
            problems = stale()
            for p in problems:
                print(f"stale: {p}")
            if problems:
                print("run `make release` to regenerate them")
                return 1
            print("release is up to date with solutions/")
            return 0
        written, total = write()
        for p in written:
            print(f"wrote {p.relative_to(REPO)}")
        print(f"release up to date ({total} files, {len(written)} written)")
        return 0
    except ReleaseError as exc:
        print(f"release: ERROR: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
