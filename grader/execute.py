"""Run one submission headlessly in a sandboxed kernel, then probe its functions.

Everything runs in **one** kernel per submission (nbclient, ``allow_errors=True`` so every
cell runs): the notebook's code cells in order, then one probe cell per graded function
(:mod:`day4.probe`). What can go wrong is recorded, never raised:

* an exception in a cell → a :class:`CellIssue` (cell index, first line, exception);
* a cell over its time limit → interrupted; if the kernel does not come back within a
  grace period it is killed;
* a dead kernel (``os._exit``, a segfault, the memory limit) → the kernel is restarted and
  the cells before the fatal one are replayed (the fatal one is skipped), at most
  ``max_restarts`` times, so one bad cell cannot zero the whole notebook;
* a probe over its time limit or killing the kernel → only that check fails.

A total time limit bounds the whole submission. The kernel is started through
:mod:`grader.sandbox` (limits, read-only file system, reference block, plot capture).
"""
from __future__ import annotations

import asyncio
import glob
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import nbformat
from jupyter_client.manager import AsyncKernelManager
from nbclient import NotebookClient
from nbclient.exceptions import CellTimeoutError, DeadKernelError

from day4 import probe as _probe
from . import sandbox

KERNEL_NAME = "python3"
REPO_ROOT = Path(__file__).resolve().parent.parent     # where `grader` is importable from
KERNEL_ARGS = ["--HistoryManager.enabled=False", "--InteractiveShell.colors=nocolor"]
# The kernel's environment is a whitelist: a grader's environment may hold tokens, and
# student code can echo anything it reads into an error message on its feedback page.
KERNEL_ENV = ("PATH", "HOME", "USER", "LOGNAME", "SHELL", "LANG", "LANGUAGE", "TZ", "TERM",
              "VIRTUAL_ENV", "CONDA_PREFIX", "LD_LIBRARY_PATH", "MENAGERIE_PATH",
              "DAY4_MANIFEST", "MUJOCO_GL", "PYOPENGL_PLATFORM", "OMP_NUM_THREADS",
              "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "XDG_CACHE_HOME", "SOURCE_DATE_EPOCH")
KERNEL_ENV_PREFIXES = ("LC_", "PYTHON")


@dataclass
class Limits:
    """Time and memory limits of one submission (``[grading]`` in environment.toml)."""

    cell_timeout: float = 120.0
    total_timeout: float = 600.0
    probe_timeout: float = 120.0
    memory_mb: int = 4096
    startup_timeout: float = 60.0
    max_restarts: int = 2
    readonly_fs: bool = True
    grace_s: float = 5.0          # after an interrupt, how long the kernel has to answer

    @classmethod
    def from_manifest(cls) -> "Limits":
        from day4 import manifest

        g = manifest.load().get("grading", {})
        return cls(cell_timeout=float(g.get("cell_timeout", 120)),
                   total_timeout=float(g.get("total_timeout", 600)),
                   probe_timeout=float(g.get("probe_timeout", 120)),
                   memory_mb=int(g.get("memory_limit_mb", 4096)))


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
class ProbeRequest:
    check_id: str
    cases_path: Path
    out_base: Path
    status: str = "not run"      # "done" | "timeout" | "died" | "error" | "not run"
    message: str = ""


@dataclass
class Execution:
    """What one run produced; the files live under ``root`` until it is removed."""

    root: Path
    work: Path                    # cwd and DAY4_OUTPUT_DIR of the kernel
    capture: Path                 # savefig / log_row / probe records (outside `work`)
    started: float                # time.time() just before the kernel started
    issues: list[CellIssue] = field(default_factory=list)
    probes: dict[str, ProbeRequest] = field(default_factory=dict)
    restarts: int = 0
    sandbox: str = "unknown"
    duration_s: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)   # s: kernel start, cells, probes

    def records(self, kind: str) -> list[dict]:
        """Capture records of ``kind`` ("savefig", "metrics"), oldest first."""
        out = []
        for p in sorted(glob.glob(str(self.capture / f"{kind}-*.json"))):
            try:
                if os.path.getsize(p) > 256 * 1024 * 1024:
                    continue
                with open(p, encoding="utf-8") as f:
                    rec = json.load(f)
                if isinstance(rec, dict):
                    out.append(rec)
            except (OSError, ValueError):
                continue
        out.sort(key=lambda r: r.get("time", 0) if isinstance(r.get("time"), (int, float)) else 0)
        return out


class KernelStartError(RuntimeError):
    """The kernel did not start before any student code ran: an environment problem."""


class _SandboxedKernelManager(AsyncKernelManager):
    """Starts the kernelspec's command through ``python -m grader.sandbox``."""

    boot_options: dict = {}

    def format_kernel_cmd(self, extra_arguments=None):
        cmd = super().format_kernel_cmd(extra_arguments)
        return sandbox.kernel_argv(cmd, **self.boot_options)


class _QuietClient(NotebookClient):
    """Drops cell outputs: the grader reads results from files, never from output."""

    def output(self, outs, msg, display_id, cell_index):
        return None


def first_line(source: str) -> str:
    for line in source.splitlines():
        if line.strip():
            s = line.strip()
            return s if len(s) <= 80 else s[:77] + "…"
    return ""


def _mpl_cache_dir() -> Path | None:
    env = os.environ.get("MPLCONFIGDIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "matplotlib"


def kernel_env(root: Path, work: Path, git_dir: Path | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k in KERNEL_ENV or k.startswith(KERNEL_ENV_PREFIXES)}
    pp = env.get("PYTHONPATH")
    env.update({
        "PYTHONPATH": str(REPO_ROOT) + (os.pathsep + pp if pp else ""),
        "MPLBACKEND": "Agg",
        "DAY4_GRADING": "1",
        "DAY4_OUTPUT_DIR": str(work),
        "IPYTHONDIR": str(root / "ipython"),
        "MPLCONFIGDIR": str(root / "mpl"),
        "TMPDIR": str(root / "tmp"),
        "PYTHONDONTWRITEBYTECODE": "1",
    })
    env.pop("DAY4_GIT_DIR", None)
    if git_dir is not None:
        env["DAY4_GIT_DIR"] = str(git_dir)
    return env


def prepare(root: Path, notebook_json: str, notebook_name: str, origin: Path) -> Path:
    """Lay out a submission's temporary folder; return the kernel's working folder.

    ``root/work`` gets the notebook and the submission folder's existing ``figures/`` and
    ``metrics/`` (with their timestamps, so stale or forged files are recognisable).
    """
    work = root / "work"
    for sub in ("work", "capture", "ipython", "mpl", "tmp"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    (work / notebook_name).write_text(notebook_json, encoding="utf-8")
    for sub in ("figures", "metrics"):
        src = origin / sub
        if src.is_dir() and not src.is_symlink():
            shutil.copytree(src, work / sub, symlinks=False, dirs_exist_ok=True,
                            ignore_dangling_symlinks=True)
    cache = _mpl_cache_dir()
    if cache is not None:
        for f in glob.glob(str(cache / "fontlist-*.json")):
            shutil.copy2(f, root / "mpl")
    return work


class _Runner:
    def __init__(self, nb: nbformat.NotebookNode, root: Path, work: Path, limits: Limits,
                 env: dict[str, str], probes: list[ProbeRequest]):
        self.nb, self.root, self.work, self.limits, self.env = nb, root, work, limits, env
        self.capture = root / "capture"
        self.probes = probes
        self.issues: list[CellIssue] = []
        self.fatal: set[int] = set()
        self.replaying = False
        self.restarts = 0
        self.deadline = 0.0
        self.km: AsyncKernelManager | None = None
        self.client: _QuietClient | None = None
        self.alive = False
        self.n_notebook = len(nb.cells)
        self.probe_errors: dict[int, str] = {}
        self.timings: dict[str, float] = {}

    # -- kernel lifecycle --------------------------------------------------

    def remaining(self) -> float:
        return self.deadline - time.monotonic()

    async def start(self) -> None:
        km = _SandboxedKernelManager(kernel_name=KERNEL_NAME,
                                     connection_file=str(self.root / f"kernel-{self.restarts}.json"))
        km.boot_options = dict(capture=str(self.capture), writable=[str(self.root)],
                               memory_mb=self.limits.memory_mb,
                               cpu_s=int(self.limits.total_timeout + 60),
                               readonly_fs=self.limits.readonly_fs)
        # the kernel's own stderr (ipykernel warnings, crashes) goes to a log, not our terminal
        log = open(self.root / "kernel.log", "ab")
        try:
            await km.start_kernel(env=self.env, cwd=str(self.work), extra_arguments=list(KERNEL_ARGS),
                                  stdout=log, stderr=log)
        except Exception as exc:
            from jupyter_client.kernelspec import NoSuchKernel

            if isinstance(exc, NoSuchKernel):
                raise KernelStartError(
                    f"no Jupyter kernel named {KERNEL_NAME!r}: register the venv's with "
                    f"`{sys.executable} -m ipykernel install --sys-prefix --name {KERNEL_NAME}`") from None
            raise KernelStartError(f"the grading kernel could not be started: {exc}") from exc
        finally:
            log.close()
        self.km = km
        if self.client is None:
            self.client = _QuietClient(self.nb, km=km, kernel_name=KERNEL_NAME, allow_errors=True,
                                       record_timing=False, startup_timeout=int(self.limits.startup_timeout),
                                       iopub_timeout=2, shutdown_kernel="immediate")
            self.client.on_cell_executed = self._on_executed
        else:
            self.client.km = km
            self.client.kc = None
        try:
            await self.client.async_start_new_kernel_client()
        except Exception as exc:  # no student code has run yet: the environment is broken
            try:
                tail = (self.root / "kernel.log").read_text(errors="replace")[-1500:]
            except OSError:
                tail = ""
            raise KernelStartError(f"the grading kernel did not start ({type(exc).__name__}: {exc}); "
                                   f"its log ends with:\n{tail}") from exc
        self.alive = True

    async def stop(self) -> None:
        if self.km is None:
            return
        pid = getattr(self.km.provisioner, "pid", None) if self.km.provisioner else None
        children = []
        if pid:
            try:
                import psutil

                children = psutil.Process(pid).children(recursive=True)
            except Exception:
                children = []
        try:
            if self.client is not None and self.client.kc is not None:
                self.client.kc.stop_channels()
                self.client.kc = None
            if self.km.has_kernel:
                await self.km.shutdown_kernel(now=True)
        except Exception:
            pass
        for c in children:  # the kernel's own subprocesses (the student's), nothing else
            try:
                c.kill()
            except Exception:
                pass
        try:
            await self.km.cleanup_resources()
        except Exception:
            pass
        self.km = None
        self.alive = False

    async def restart(self) -> bool:
        await self.stop()
        if self.restarts >= self.limits.max_restarts or self.remaining() <= 1:
            return False
        self.restarts += 1
        await self.start()
        return True

    # -- execution ---------------------------------------------------------

    def _on_executed(self, cell, cell_index, execute_reply) -> None:
        content = (execute_reply or {}).get("content", {})
        if content.get("status") != "error" or self.replaying:
            return
        if cell_index >= self.n_notebook:
            self.probe_errors[cell_index] = f"{content.get('ename', '')}: {content.get('evalue', '')}"[:600]
            return
        self.issues.append(CellIssue(cell_index, first_line(cell.source), "error",
                                     str(content.get("ename", "")), str(content.get("evalue", ""))[:600]))

    async def run_cell(self, idx: int, timeout: float) -> str:
        assert self.client is not None
        self.client.timeout = max(1, int(math.ceil(timeout)))
        try:
            await self.client.async_execute_cell(self.nb.cells[idx], idx,
                                                 store_history=idx < self.n_notebook)
        except CellTimeoutError:
            return "timeout"
        except DeadKernelError:
            self.alive = False
            return "died"
        return "ok"

    async def ping(self, timeout: float) -> bool:
        """Is the kernel answering again (after an interrupt)?"""
        assert self.client is not None and self.client.kc is not None
        kc = self.client.kc
        msg_id = kc.execute("", silent=True, store_history=False)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                msg = await kc.shell_channel.get_msg(timeout=max(0.05, end - time.monotonic()))
            except Exception:
                if not await kc.is_alive():
                    return False
                continue
            if msg.get("parent_header", {}).get("msg_id") == msg_id:
                return True
        return False

    async def recover(self) -> bool:
        """After a timeout: interrupt; True when the same kernel is usable again."""
        assert self.km is not None
        try:
            await self.km.interrupt_kernel()
        except Exception:
            return False
        return await self.ping(min(self.limits.grace_s, max(self.remaining(), 0.5)))

    async def replay(self, cells: list[int]) -> bool:
        """Re-run ``cells`` (minus the fatal ones) in a fresh kernel; False if impossible."""
        while True:
            if not await self.restart():
                return False
            self.replaying = True
            try:
                for idx in cells:
                    if idx in self.fatal:
                        continue
                    status = await self.run_cell(idx, min(self.limits.cell_timeout, self.remaining()))
                    if status != "ok":
                        self.fatal.add(idx)
                        break
                else:
                    return True
            finally:
                self.replaying = False

    def note(self, idx: int, kind: str, text: str) -> None:
        self.issues.append(CellIssue(idx, first_line(self.nb.cells[idx].source), kind, "", text))

    async def main(self) -> None:
        try:
            await self._main()
        finally:
            await self.stop()

    async def _main(self) -> None:
        lim = self.limits
        self.deadline = time.monotonic() + lim.total_timeout
        self.n_notebook = len(self.nb.cells)
        t0 = time.perf_counter()
        await self.start()
        t1 = time.perf_counter()
        self.timings["kernel_start"] = t1 - t0
        code = [i for i, c in enumerate(self.nb.cells)
                if c.get("cell_type") == "code" and str(c.get("source", "")).strip()]
        usable = True
        for pos, idx in enumerate(code):
            if not usable:
                self.note(idx, "not run", "the kernel could not be restarted")
                continue
            if self.remaining() <= 0:
                self.note(idx, "not run", f"the submission's total time limit ({lim.total_timeout:g} s) was reached")
                continue
            budget = min(lim.cell_timeout, self.remaining())
            status = await self.run_cell(idx, budget)
            if status == "ok":
                continue
            self.fatal.add(idx)
            if status == "timeout":
                self.note(idx, "timeout", f"still running after {budget:.0f} s (limit {lim.cell_timeout:g} s per cell); interrupted")
                if await self.recover():
                    continue
            else:
                self.note(idx, "died", "the cell killed the kernel process (os._exit, a crash in "
                                       "compiled code, or the memory limit); the kernel was restarted "
                                       "and the cells before it re-run")
            usable = await self.replay(code[:pos])
        t2 = time.perf_counter()
        self.timings["cells"] = t2 - t1
        # probes: one cell each, appended to the notebook, in the same kernel
        for req in self.probes:
            if not usable or not self.alive:
                req.status, req.message = "not run", "the kernel could not be restarted"
                continue
            if self.remaining() <= 0:
                req.status = "not run"
                req.message = f"the submission's total time limit ({lim.total_timeout:g} s) was reached"
                continue
            self.nb.cells.append(nbformat.v4.new_code_cell(
                _probe.cell_source(req.check_id, str(req.cases_path), str(req.out_base))))
            idx = len(self.nb.cells) - 1
            budget = min(lim.probe_timeout, self.remaining())
            status = await self.run_cell(idx, budget)
            if status == "ok":
                req.status = "done"
                req.message = self.probe_errors.get(idx, "")
                continue
            if status == "timeout":
                req.status = "timeout"
                req.message = f"the calls did not finish within {budget:.0f} s (probe limit {lim.probe_timeout:g} s)"
                if await self.recover():
                    continue
            else:
                req.status = "died"
                req.message = "the kernel died while your function ran (os._exit, a crash, or the memory limit)"
            usable = await self.replay(code)
        self.timings["probes"] = time.perf_counter() - t2


def run(nb: nbformat.NotebookNode, root: Path, work: Path, limits: Limits, env: dict[str, str],
        probes: list[ProbeRequest]) -> Execution:
    """Execute ``nb`` (a copy the caller owns) in ``work``; return what happened."""
    ex = Execution(root=root, work=work, capture=root / "capture", started=time.time())
    t0 = time.perf_counter()
    runner = _Runner(nb, root, work, limits, env, probes)
    asyncio.run(runner.main())
    ex.issues = runner.issues
    ex.probes = {p.check_id: p for p in probes}
    ex.restarts = runner.restarts
    ex.timings = {k: round(v, 3) for k, v in runner.timings.items()}
    try:
        ex.sandbox = json.loads((ex.capture / sandbox.STATUS_FILE).read_text()).get("fs", "unknown")
    except (OSError, ValueError, AttributeError):
        ex.sandbox = "unknown"
    ex.duration_s = time.perf_counter() - t0
    return ex


if __name__ == "__main__":  # pragma: no cover - debugging aid
    print("use `python -m grader`", file=sys.stderr)
