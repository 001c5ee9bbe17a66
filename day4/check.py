"""``python -m day4.check [NOTEBOOK|FOLDER ...]`` — check my work (``make check``), public cases only.

The student's side of the grader, runnable from the student bundle alone (no ``grader``
package, no reference physics, no hidden cases):

1. executes every notebook headlessly with nbclient (a fresh kernel each, the Agg backend,
   figures and metrics written to a temporary folder, the notebook file itself untouched).
   A cell that needs an unfinished exercise is reported as "not implemented yet", not as a
   traceback;
2. runs the **public** self-check of every graded function — the same ``check(id, fn)`` the
   notebook's self-check cells call (``day4.selfcheck``: precomputed expected values of the
   public cases). A self-check cell that already ran on the notebook's final definition of
   the function is reused, not run twice; a deleted or stale one is re-run;
3. prints the same table the instructor's grader prints (check, points, message), marked
   "public cases only": hidden cases, the figure and the metrics row are graded only by the
   instructor's grader, so a full public score is necessary, not sufficient;
4. reminds of every Predict box left empty (``my_prediction_<id> = ...``; read from the file
   with ``day4.predictions.extract``, ungraded).

Exit status: 0 when every public check of every notebook passes, 1 otherwise, 2 for a usage
error. ``--json FILE`` writes the results; ``-j N`` runs N notebooks at once (default: the
number of CPUs, at most 4).

The points and titles of each assignment's checks come from ``day4/assignments.json``
(generated from the grader's registry by ``python -m grader.bundle --catalog``; a test fails
when it is stale).
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import copy
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from . import skip_slow_uri_syntax

skip_slow_uri_syntax()   # before nbclient loads nbformat

CATALOG = Path(__file__).resolve().parent / "assignments.json"
PUBLIC_ONLY = "public cases only"
SKIP_DIRS = {"figures", "metrics", "__pycache__", ".ipynb_checkpoints"}
MAX_MESSAGE = 400
KERNEL_ARGS = ["--HistoryManager.enabled=False", "--InteractiveShell.colors=nocolor",
               "--IPKernelApp.log_level=ERROR"]


# ---------------------------------------------------------------------------
# The table (shared with the instructor's grader: grader.report uses it too)
# ---------------------------------------------------------------------------


def table(title: str, rows: list[tuple[bool | None, str, str, str]]):
    """A rich Table: one row per check — (passed or None for "not checked here", check id,
    "points/max" or "—", message)."""
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=escape(title), title_justify="left", show_lines=False, expand=False)
    t.add_column("", width=1, no_wrap=True)
    t.add_column("check", no_wrap=True)
    t.add_column("points", justify="right", no_wrap=True)
    t.add_column("message", overflow="fold")
    for passed, cid, points, message in rows:
        mark = "[green]✓[/]" if passed else ("[dim]·[/]" if passed is None else "[red]✗[/]")
        t.add_row(mark, escape(cid), points, escape(message))
    return t


def console(file=None):
    from rich.console import Console

    return Console(file=file, highlight=False, soft_wrap=False)


# ---------------------------------------------------------------------------
# Catalogue
# ---------------------------------------------------------------------------


def catalog() -> dict[str, Any]:
    """``{assignment: {"checks": [{id, title, points, function|None, kind}]}}``."""
    with open(CATALOG, encoding="utf-8") as f:
        return json.load(f)["assignments"]


# ---------------------------------------------------------------------------
# Kernel side (runs inside the notebook's kernel)
# ---------------------------------------------------------------------------

_RECORD: dict[str, tuple[Any, bool, str]] = {}


class _Tee(io.TextIOBase):
    def __init__(self, *streams):
        self.streams = streams

    def write(self, s):
        for st in self.streams:
            st.write(s)
        return len(s)

    def flush(self):
        for st in self.streams:
            with contextlib.suppress(Exception):
                st.flush()


def _kernel_install() -> None:
    """First (hidden) cell: record every self-check the notebook runs — function, verdict, text."""
    import day4.selfcheck as sc

    if getattr(sc.check, "_day4_recording", False):
        return
    original = sc.check

    def check(check_id: str, fn: Callable):
        buf = io.StringIO()
        old = sys.stdout
        sys.stdout = _Tee(old, buf)
        try:
            out = original(check_id, fn)
        finally:
            sys.stdout = old
        _RECORD[check_id] = (fn, bool(out), buf.getvalue())
        return out

    check._day4_recording = True
    check._day4_original = original
    check.__doc__ = original.__doc__
    sc.check = check


def _summarise(text: str, check_id: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        return "the self-check printed nothing"
    head = lines[0].lstrip("✓✗ ").strip()
    if head.startswith(check_id):
        head = head[len(check_id):].lstrip(" —:-")
    msg = " — ".join([head] + lines[1:3])
    return msg if len(msg) <= MAX_MESSAGE else msg[:MAX_MESSAGE] + "…"


def _kernel_probe(assignment: str, out_path: str, namespace: dict[str, Any]) -> None:
    """Last (hidden) cell: the public verdict of every function check, written as JSON."""
    import day4.selfcheck as sc

    original = getattr(sc.check, "_day4_original", sc.check)
    results = {}
    for chk in catalog().get(assignment, {}).get("checks", []):
        if chk["kind"] != "function":
            continue
        cid, name = chk["id"], chk["function"]
        fn = namespace.get(name)
        if not callable(fn):
            results[cid] = {"passed": False, "state": "missing",
                            "message": f"function {name} is not defined — was its cell deleted or renamed?"}
            continue
        rec = _RECORD.get(cid)
        reused = rec is not None and rec[0] is fn
        if reused:
            passed, text = rec[1], rec[2]
        else:  # no self-check cell ran on this definition: run it now, quietly
            buf = io.StringIO()
            try:
                with contextlib.redirect_stdout(buf):
                    passed = bool(original(cid, fn))
            except Exception as exc:  # a bug of the self-check itself, reported
                passed = False
                buf.write(f"✗ {cid}: the self-check raised {type(exc).__name__}: {exc}")
            text = buf.getvalue()
        state = ("passed" if passed else
                 "not implemented" if "not implemented yet" in text else "failed")
        msg = (f"{name} is not implemented yet" if state == "not implemented"
               else _summarise(text, cid))
        results[cid] = {"passed": passed, "state": state, "message": msg, "reused": reused}
    tmp = out_path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(results, f)
    os.replace(tmp, out_path)


# ---------------------------------------------------------------------------
# Driver side
# ---------------------------------------------------------------------------


def assignment_of(nb, path: Path) -> str:
    meta = nb.metadata.get("day4") if nb is not None else None
    name = meta.get("assignment") if isinstance(meta, dict) else None
    return name if isinstance(name, str) and name else path.stem


def discover(args: list[str]) -> list[Path]:
    out: list[Path] = []
    for a in args:
        p = Path(a)
        if p.is_file():
            out.append(p.resolve())
        elif p.is_dir():
            for nb in sorted(p.rglob("*.ipynb")):
                rel = nb.relative_to(p).parts
                if any(x.startswith(".") or x in SKIP_DIRS for x in rel[:-1]) or rel[-1].startswith("."):
                    continue
                out.append(nb.resolve())
        else:
            raise FileNotFoundError(f"{a}: no such notebook or folder")
    return out


def _cell_problems(nb, first: int, last: int) -> list[str]:
    """One line per failed cell (no tracebacks); cells are numbered as in the notebook.

    After a real error (not an unfinished exercise), the NameErrors of later cells are its
    consequences: they are counted in one line instead of listed."""
    out = []
    broken = False
    consequences = 0
    for k in range(first, last):
        cell = nb.cells[k]
        if cell.cell_type != "code":
            continue
        n = k - first + 1
        if "selfcheck" not in cell.get("metadata", {}).get("tags", []):  # its row says it already
            for o in cell.get("outputs", []):
                if o.get("output_type") == "stream":
                    for ln in o.get("text", "").splitlines():
                        if ln.startswith("⏳"):  # day4.selfcheck's one-line hook
                            out.append(f"⏳ cell {n}: {ln[1:].split(' — ')[0].strip()}")
                            break
        for o in cell.get("outputs", []):
            if o.get("output_type") != "error":
                continue
            ename, evalue = o.get("ename", ""), str(o.get("evalue", "")).strip("`")
            if ename == "NotImplementedError":
                out.append(f"⏳ cell {n}: `{evalue or 'an exercise'}` is not implemented yet")
            elif ename == "NameError" and broken:
                consequences += 1
            elif ename == "NameError":
                out.append(f"⏳ cell {n}: {evalue} — a cell above that computes it did not finish "
                           f"(an exercise it needs not implemented yet?)")
            elif ename == "CellTimeoutError" or "timed out" in evalue.lower():
                out.append(f"✗ cell {n}: timed out")
            else:
                out.append(f"✗ cell {n}: {ename}: {evalue}"[:MAX_MESSAGE])
                broken = True
    if consequences:
        out.append(f"⏳ {consequences} later cell(s) could not run: a name they need comes from a "
                   f"cell that failed above")
    return out


async def _run_one(path: Path, sem: asyncio.Semaphore, cell_timeout: float) -> dict[str, Any]:
    import nbformat
    from nbclient import NotebookClient
    from nbclient.exceptions import CellTimeoutError, DeadKernelError

    t0 = time.perf_counter()
    res: dict[str, Any] = {"notebook": str(path), "assignment": path.stem, "checks": [],
                           "problems": [], "score": 0.0, "max_score": 0.0, "duration_s": 0.0}
    try:
        nb = nbformat.read(path, as_version=4)
    except Exception as exc:
        res["problems"].append(f"✗ cannot read {path.name}: {type(exc).__name__}: {exc}")
        return res
    name = assignment_of(nb, path)
    res["assignment"] = name
    cat = catalog()
    if name not in cat:
        res["problems"].append(f"✗ unknown assignment {name!r} (one of: {', '.join(cat)})")
        return res
    from . import predictions

    written = predictions.extract(nb.cells)
    res["predictions"] = [{**p, "value": written.get(p["id"])} for p in cat[name].get("predictions", [])]
    async with sem:
        with tempfile.TemporaryDirectory(prefix="day4-check-") as tmp:
            out_json = os.path.join(tmp, "public.json")
            run = copy.deepcopy(nb)
            n_cells = len(run.cells)
            run.cells.insert(0, nbformat.v4.new_code_cell("__import__('day4.check').check._kernel_install()"))
            run.cells.append(nbformat.v4.new_code_cell(
                f"__import__('day4.check').check._kernel_probe({name!r}, {out_json!r}, globals())"))
            env = {k: v for k, v in os.environ.items() if k != "DAY4_GRADING"}
            env.update(MPLBACKEND="Agg", DAY4_OUTPUT_DIR=os.path.join(tmp, "out"), PYTHONUNBUFFERED="1")
            client = NotebookClient(run, kernel_name="python3", timeout=cell_timeout, allow_errors=True,
                                    extra_arguments=KERNEL_ARGS,
                                    resources={"metadata": {"path": str(path.parent)}})
            try:
                await client.async_execute(env=env)
            except (CellTimeoutError, DeadKernelError) as exc:
                res["problems"].append(f"✗ execution stopped: {type(exc).__name__}: "
                                       f"{str(exc).splitlines()[0] if str(exc) else ''}")
            except Exception as exc:
                res["problems"].append(f"✗ could not execute the notebook: {type(exc).__name__}: {exc}")
            for o in run.cells[0].get("outputs", []):
                if o.get("output_type") == "error":
                    res["problems"].append(f"✗ the self-checks cannot run here: {o.get('ename')}: "
                                           f"{o.get('evalue')}")
            res["problems"] += _cell_problems(run, 1, 1 + n_cells)
            public = {}
            if os.path.isfile(out_json):
                with open(out_json, encoding="utf-8") as f:
                    public = json.load(f)
    for chk in cat[name]["checks"]:
        if chk["kind"] != "function":
            res["checks"].append({"id": chk["id"], "title": chk["title"], "passed": None,
                                  "points": 0.0, "max_points": 0.0, "instructor_points": float(chk["points"]),
                                  "message": "checked by the instructor's grader only"})
            continue
        v = public.get(chk["id"], {"passed": False, "message": "not checked (the notebook did not finish)"})
        pts = float(chk["points"])
        res["checks"].append({"id": chk["id"], "title": chk["title"], "passed": bool(v["passed"]),
                              "points": pts if v["passed"] else 0.0, "max_points": pts,
                              "message": v["message"],
                              "self_check_cell": bool(v.get("reused"))})   # False: re-run at the end
    res["score"] = sum(c["points"] for c in res["checks"])
    res["max_score"] = sum(c["max_points"] for c in res["checks"])
    res["duration_s"] = round(time.perf_counter() - t0, 3)
    return res


def passed(res: dict[str, Any]) -> bool:
    return bool(res["checks"]) and all(c["passed"] is not False for c in res["checks"])


def check_notebooks(paths: list[Path], jobs: int | None = None,
                    cell_timeout: float | None = None) -> list[dict[str, Any]]:
    if cell_timeout is None:
        try:
            from day4 import manifest

            cell_timeout = float(manifest.load().get("grading", {}).get("cell_timeout", 120))
        except Exception:
            cell_timeout = 120.0
    jobs = jobs or min(4, os.cpu_count() or 1)

    async def main():
        sem = asyncio.Semaphore(jobs)
        return await asyncio.gather(*(_run_one(p, sem, cell_timeout) for p in paths))

    return list(asyncio.run(main()))


def print_results(results: list[dict[str, Any]], file=None) -> None:
    con = console(file)
    for r in results:
        rows = [(c["passed"], c["id"], f"{c['points']:g}/{c['max_points']:g}" if c["passed"] is not None
                 else f"({c['instructor_points']:g})",
                 c["message"]) for c in r["checks"]]
        con.print(table(f"{r['assignment']} · {Path(r['notebook']).name} — {PUBLIC_ONLY}", rows))
        for p in r["problems"][:12]:
            con.print(f"  {p}", markup=False)
        if len(r["problems"]) > 12:
            con.print(f"  … {len(r['problems']) - 12} more cell problem(s)", markup=False)
        preds = r.get("predictions", [])
        empty = [p for p in preds if p["value"] is None]
        if preds:
            con.print(f"  predictions: {len(preds) - len(empty)} of {len(preds)} written (not graded: "
                      f"your instructor sees them)", markup=False)
            for p in empty:
                con.print(f"  ✎ my_prediction_{p['id']} is empty — {p['label']}", markup=False)
            if empty:
                con.print("    (write each number before the cell that measures it)", markup=False)
    for r in results:
        state = "[green]pass[/]" if passed(r) else "[red]fail[/]"
        later = sum(c.get("instructor_points", 0.0) for c in r["checks"])
        con.print(f"{state}  {r['assignment']}: {r['score']:g}/{r['max_score']:g} ({PUBLIC_ONLY}"
                  + (f"; +{later:g} by the instructor" if later else "") + f")  ({r['duration_s']:.1f} s)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m day4.check", description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="*", default=["notebooks"], metavar="NOTEBOOK",
                    help="notebooks or folders of notebooks (default: notebooks/)")
    ap.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    ap.add_argument("-j", "--jobs", type=int, metavar="N", help="notebooks executed at once")
    ap.add_argument("--cell-timeout", type=float, metavar="S", help="seconds per cell")
    args = ap.parse_args(argv)
    try:
        paths = discover(args.paths)
    except FileNotFoundError as exc:
        ap.error(str(exc))
    if not paths:
        ap.error("no notebooks found")
    os.environ.setdefault("MPLBACKEND", "Agg")
    results = check_notebooks(paths, args.jobs, args.cell_timeout)
    print_results(results)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"public_cases_only": True, "notebooks": results}, indent=1,
                                        ensure_ascii=False), encoding="utf-8")
    return 0 if results and all(passed(r) for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
