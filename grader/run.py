"""Stage 3 — run: execute one submission in its sandbox and collect the evidence.

One kernel per submission, started by :mod:`grader.sandbox.launcher` (unless the grader was
told ``--no-sandbox``), talking over Jupyter's IPC transport (unix sockets in the
submission's own IPC folder: the kernel has no network at all). nbclient runs every code cell
in order with ``allow_errors=True``; then **one** probe cell calls every graded function at
the hidden cases (:mod:`day4.probe`). What can go wrong is recorded, never raised:

* an exception in a cell → a :class:`~grader.evidence.CellIssue`;
* a cell over its time limit → interrupted, and every other process of the sandbox stopped;
  if the kernel does not answer within a grace period it is killed. A cell's time is the
  kernel's own (wall time less its waits for a core), or the CPU of all the sandbox's
  processes and threads when that is more: what a notebook starts is its time, and only the
  machine's other work is discounted (at most WALL_FACTOR x a limit in wall time);
* the processes and threads besides the kernel's main thread over their CPU budget
  (``background_cpu``, default one cell's limit) → stopped, the cell that started them named
  and skipped in replays; at twice the budget the submission is halted;
* a dead kernel (``os._exit``, a segfault, a limit) → a fresh sandbox and kernel, the cells
  before the fatal one replayed (the fatal one skipped), at most ``max_restarts`` times;
* the probe hanging or killing the kernel → the check it was on fails, the checks after it
  are probed again in a fresh kernel;
* the work folder growing past its budget → the kernel is killed, the cell is told why;
* a malformed or oversized message → the kernel is stopped, the submission is told why.

Everything the judge uses arrives in one :class:`~grader.evidence.Evidence`: validated
records from this kernel's IOPub (only from cells this runner sent) and files read from the
work folder without following symlinks.
"""
from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import sys
import time
from queue import Empty
from dataclasses import dataclass
from pathlib import Path

import nbformat
import zmq
import zmq.asyncio
from jupyter_client.asynchronous.client import AsyncKernelClient
from jupyter_client.manager import AsyncKernelManager
from nbclient import NotebookClient
from nbclient.exceptions import CellTimeoutError, DeadKernelError
from traitlets import default

from day4 import probe as _probe

from . import evidence as ev
from .sandbox import box as sandbox_box
from .sandbox import launcher as sandbox_launcher
from .sandbox import policy, warm_client

KERNEL_ARGS = ["--HistoryManager.enabled=False", "--InteractiveShell.colors=nocolor"]
# Experiment cells no graded function, figure or metrics row depends on (the course marks
# them; tests/test_notebook_contract.py proves the independence): not run while grading.
# A student who tags a cell only skips their own code — every verdict is recomputed anyway.
SKIP_TAG = "skip-when-graded"


@dataclass
class Limits:
    """Time, memory and size limits of one submission (``[grading]`` in environment.toml)."""

    cell_timeout: float = 120.0
    total_timeout: float = 600.0
    probe_timeout: float = 120.0
    memory_mb: int = 4096
    startup_timeout: float = 60.0
    max_restarts: int = 2
    grace_s: float = 5.0          # after an interrupt, how long the kernel has to answer
    tmp_mb: int = 256             # the kernel's private /tmp (tmpfs)
    work_mb: int = 256            # the work area (work folder + HOME): a tmpfs of this size
    work_entries: int = 16384     # files and folders in the work area
    nproc: int = 64
    nofile: int = 512
    fsize_mb: int = 128
    # CPU of everything but the kernel's main thread (processes and threads the notebook
    # started), per submission: at this much they are stopped; at twice this, the submission
    background_cpu: float | None = None   # None: cell_timeout
    warm: bool = True             # fork kernels from a warm parent (same sandbox, faster)

    @classmethod
    def from_manifest(cls) -> "Limits":
        from day4 import manifest

        g = manifest.load().get("grading", {})
        return cls(cell_timeout=float(g.get("cell_timeout", 120)),
                   total_timeout=float(g.get("total_timeout", 600)),
                   probe_timeout=float(g.get("probe_timeout", 120)),
                   memory_mb=int(g.get("memory_limit_mb", 4096)),
                   tmp_mb=int(g.get("tmp_mb", 256)), work_mb=int(g.get("work_mb", 256)),
                   work_entries=int(g.get("work_entries", 16384)),
                   nproc=int(g.get("max_processes", 64)), nofile=int(g.get("max_open_files", 512)),
                   fsize_mb=int(g.get("max_file_mb", 128)),
                   background_cpu=float(g["background_cpu"]) if "background_cpu" in g else None)

    @property
    def background_limit(self) -> float:
        return self.cell_timeout if self.background_cpu is None else self.background_cpu

    def launcher(self) -> dict:
        # RLIMIT_AS is a sanity bound on one process's address space, not the memory limit
        # (the cgroup or the RSS watch bounds what all the processes really use): a warm kernel
        # starts with ~1.3 GB of mappings, and glibc's heap, tuned to reuse freed blocks
        # (kernel_boot.keep_freed_memory), grows it further for honest code that allocates a lot
        return {"memory_mb": max(3 * self.memory_mb, 12288), "cpu_s": int(self.total_timeout + 60),
                "nproc": self.nproc, "nofile": self.nofile, "fsize_mb": self.fsize_mb}


class KernelStartError(RuntimeError):
    """The kernel did not start before any student code ran: the environment, not the student."""


class SandboxUnavailable(KernelStartError):
    """The OS refused the sandbox; the grader refuses to grade (unless --no-sandbox)."""


class _CappedClient(AsyncKernelClient):
    """A kernel client whose sockets drop any message over the cap *before* it is decoded."""

    def start_channels(self, shell: bool = True, iopub: bool = True, stdin: bool = True,
                       hb: bool = True, control: bool = True) -> None:
        # No heartbeat thread. Liveness is the kernel manager's (the process, through
        # is_alive), never the heartbeat; and a heartbeat thread whose kernel died while it
        # was sending its ping waits for that send for ever, so stop_channels(), which joins
        # it, never returned: a kernel that died mid-run hung the grader before its restart.
        super().start_channels(shell=shell, iopub=iopub, stdin=stdin, hb=False, control=control)

    @default("context")
    def _capped_context(self) -> zmq.asyncio.Context:
        ctx = zmq.asyncio.Context()
        ctx.setsockopt(zmq.MAXMSGSIZE, ev.MAX_MESSAGE_BYTES)
        # the client connects before the kernel has bound its sockets; zmq retries every
        # 100 ms by default, a wait with nothing to do on every kernel start
        ctx.setsockopt(zmq.RECONNECT_IVL, 5)
        ctx.setsockopt(zmq.RECONNECT_IVL_MAX, 200)   # then backing off, for a kernel that is gone
        return ctx

    async def wait_for_ready(self, timeout: float | None = None) -> None:
        """jupyter_client's wait for a kernel_info reply, without its closing wait for 0.2 s
        of silence on IOPub: a fixed 0.2 s per kernel (a tenth of grading a lab). What the
        kernel sent while starting is drained; anything later belongs to no request the
        runner sends, and nbclient ignores it (it matches outputs to their request)."""
        deadline = time.monotonic() + (math.inf if timeout is None else timeout)
        while True:
            self.kernel_info()
            try:
                msg = await self.shell_channel.get_msg(timeout=1)
            except Empty:
                pass
            else:
                if msg["msg_type"] == "kernel_info_reply":
                    try:   # IOPub is connected once it carries the reply's status
                        await self.iopub_channel.get_msg(timeout=0.2)
                    except Empty:
                        pass
                    else:
                        self._handle_kernel_info_reply(msg)
                        break
            if not await self.is_alive():
                raise RuntimeError("Kernel died before replying to kernel_info")
            if time.monotonic() > deadline:
                raise RuntimeError(f"Kernel didn't respond in {timeout:.0f} seconds")
        while True:
            try:
                await self.iopub_channel.get_msg(timeout=0)
            except Empty:
                break


class _Manager(AsyncKernelManager):
    """Starts our command (launcher → day4.kernel_boot), not the kernelspec's; interrupts by
    message on the control channel (the kernel is in its own PID namespace, and a warm
    kernel is not even jupyter_client's child)."""

    kernel_cmd_override: list[str] = []

    async def _async_wait(self, pollinterval: float = 0.01) -> None:
        # jupyter_client polls a stopping kernel every 0.1 s: a tenth of a second per kernel
        await super()._async_wait(pollinterval=pollinterval)

    def format_kernel_cmd(self, extra_arguments=None):
        conn = self.connection_file
        return [a.replace("{connection_file}", conn) for a in self.kernel_cmd_override]

    async def interrupt_kernel(self) -> None:  # type: ignore[override]
        if self.has_kernel:
            msg = self.session.msg("interrupt_request", content={})
            self._connect_control_socket()
            self.session.send(self._control_socket, msg)


def first_line(source: str) -> str:
    for line in source.splitlines():
        if line.strip():
            s = line.strip()
            return s if len(s) <= 80 else s[:77] + "…"
    return ""


def _tail(path: Path, n: int = 1500) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return ""


def _mpl_font_cache() -> list[Path]:
    env = os.environ.get("MPLCONFIGDIR")
    xdg = os.environ.get("XDG_CACHE_HOME")
    folder = Path(env) if env else (Path(xdg) if xdg else Path.home() / ".cache") / "matplotlib"
    return sorted(folder.glob("fontlist-*.json"))[:4]


def prepare(layout: policy.Layout, notebook_json: str, notebook_name: str) -> list[tuple[str, str]]:
    """The grader's side of the submission's folders; returns what the sandbox's work area is
    seeded with: the notebook itself (its old figures and metrics stay behind: the run must
    make its own) and matplotlib's font cache (it saves a ~1 s font scan in every kernel)."""
    layout.make()
    nb = layout.launch / "notebook.ipynb"
    nb.write_text(notebook_json, encoding="utf-8")
    seed = [(str(nb), f"work/{notebook_name}")]
    seed += [(str(f), f"state/mpl/{f.name}") for f in _mpl_font_cache()]
    return seed


class WarmParent:
    """This grader process's warm parent (:mod:`grader.sandbox.zygote`), started on first use.

    One per grading process (each ``-j`` worker has its own); it dies with this process.
    ``None`` from :meth:`get` when it cannot start: kernels then start cold (slower, the same
    sandbox).
    """

    _proc = None
    _socket: Path | None = None
    _failed = ""
    kernels = 0          # kernels this process has started (warm or cold)

    @classmethod
    def for_next_kernel(cls) -> Path | None:
        """The warm parent for the kernel about to start. A process's first kernel starts
        cold (``None``): the warm parent's preloading costs more than one cold start, and a
        process that grades one notebook (``run_autograder`` on Gradescope, the CLI on one
        file) starts one kernel. From the second kernel on, the warm parent serves them."""
        cls.kernels += 1
        if cls.kernels == 1 and not cls.running():
            return None
        return cls.get()

    @classmethod
    def running(cls) -> bool:
        return cls._proc is not None and cls._proc.poll() is None

    @classmethod
    def get(cls) -> Path | None:
        import atexit
        import subprocess
        import tempfile

        if cls.running():
            return cls._socket
        if cls._failed:
            return None
        folder = Path(tempfile.mkdtemp(prefix="day4-warm-"))
        sock = folder / "zygote.sock"
        env = {k: v for k, v in os.environ.items() if k in policy.KERNEL_ENV_PASS or k in ("PATH", "HOME")}
        env.update({"MPLBACKEND": "Agg", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
                    "MKL_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1",
                    "MPLCONFIGDIR": str(folder / "mpl")})
        env.update(policy.model_cache_env())   # the models it loads: the kernels' cache
        for f in _mpl_font_cache():
            (folder / "mpl").mkdir(exist_ok=True)
            import shutil

            shutil.copy2(f, folder / "mpl")
        log = open(folder / "zygote.log", "ab")
        try:
            proc = subprocess.Popen([sys.executable, "-I", "-m", "grader.sandbox.zygote", str(sock)],
                                    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=log,
                                    env=env, cwd=str(folder))
        except OSError as exc:
            cls._failed = str(exc)
            return None
        finally:
            log.close()
        line = proc.stdout.readline().decode(errors="replace").strip() if proc.stdout else ""
        if line != "ready":
            proc.kill()
            cls._failed = line or f"exit status {proc.wait()}"
            return None
        cls._proc, cls._socket = proc, sock

        def stop(p=proc, d=folder):
            import shutil

            p.kill()
            p.wait()
            shutil.rmtree(d, ignore_errors=True)
        atexit.register(stop)
        return sock

    @classmethod
    def rss_mb(cls) -> float | None:
        try:
            import psutil

            return psutil.Process(cls._proc.pid).memory_info().rss / 1e6 if cls._proc else None
        except Exception:
            return None


WALL_FACTOR = 4    # with the kernel's waiting for a busy machine discounted, wall time may reach 4x a limit


class _RestartFailed(Exception):
    """A restarted kernel did not come up: the submission's failure (its code has run)."""


class _Runner:
    def __init__(self, nb: nbformat.NotebookNode, box: sandbox_box.Sandbox, limits: Limits,
                 env: dict[str, str], cases: dict[str, list[dict]], n_outputs: dict[str, list[int]]):
        self.nb, self.box, self.layout, self.limits, self.env = nb, box, box.layout, limits, env
        self.cases, self.n_outputs = cases, n_outputs
        self.evidence = ev.Evidence(started=time.time())
        self.fatal: set[int] = set()
        self.replaying = False
        self.restarts = 0
        self.t_start = 0.0
        self.u0 = sandbox_box.Usage(time.monotonic())   # the accounts when the run began
        self.km: _Manager | None = None
        self.client: NotebookClient | None = None
        self.alive = False
        self.n_notebook = len(nb.cells)
        self.probe_cell: int | None = None
        self.probe_error = ""
        self.record_bytes = 0
        self.killed_for = ""
        self.attempt = 0
        self.discount = box.tier != "none" and box.can_discount_waiting()
        self._budget_out = False
        self._cell: tuple[sandbox_box.Usage, float] = (self.u0, math.inf)   # (accounts at its start, budget)
        self._check_mark: sandbox_box.Usage | None = None   # probe: accounts at the last check's result
        self._spent = sandbox_box.Usage(0.0)   # what the cell that ran out had used
        self.halted = ""              # why the rest of the submission is not run
        self.stopped: list[int] = []  # the other processes stopped when the last cell ran out
        self._origin: dict[int, int] = {}   # a process the cells left running → the cell
        self._background_stops = 0    # times the processes besides the kernel were stopped
        self._cell_idx = -1
        self.restart_failure = ""
        self._ooms = 0
        self._slow_start_retried = False

    # -- kernel lifecycle --------------------------------------------------

    def usage(self) -> sandbox_box.Usage:
        """The accounts now (``none``: the wall clock only)."""
        if self.box.tier == "none":
            return sandbox_box.Usage(time.monotonic())
        u = self.box.usage()
        if not self.discount:   # no schedstat: every second of wall time counts
            u.waited = 0.0
        return u

    def remaining(self) -> float:
        """The submission's time left (:attr:`Usage.charged`: its kernel's own time, or all
        its processes' CPU when that is more), and at most WALL_FACTOR x the limit in wall time."""
        lim = self.limits.total_timeout
        u = self.usage().since(self.u0)
        if not self.discount:
            return lim - max(u.wall, u.cpu)
        return min(lim - u.charged, WALL_FACTOR * lim - u.wall)

    def _command(self) -> list[str]:
        args = ["-f", "{connection_file}", *KERNEL_ARGS]
        kernel = [sys.executable, "-m", "day4.kernel_boot", *args]
        if self.box.tier == "none":
            return kernel
        cfg = self.box.config(self.attempt, self.env, self.limits.launcher())
        warm = WarmParent.for_next_kernel() if self.limits.warm else None
        # -I: these run as the grader; nothing in their cwd or environment may shadow them
        if warm is not None:
            self.evidence.timings["warm_parent_rss_mb"] = WarmParent.rss_mb() or 0.0
            # the relay is standard library only: run its file without site (-S), one per kernel
            return [sys.executable, "-I", "-S", str(Path(warm_client.__file__)), str(warm), str(cfg),
                    "--", *args]
        return sandbox_launcher.command(str(cfg), kernel)

    async def start(self, first_override: bool = False) -> None:
        first = self.attempt == 0 or first_override
        self._origin = {}     # pids of an ended start mean nothing now
        if self.attempt > 0:
            self.box.next_start()
        cmd = self._command()
        conn = self.layout.ipc / f"kernel-{self.attempt}.json"
        km = _Manager(transport="ipc", connection_file=str(conn))
        km.client_factory = _CappedClient
        km.kernel_cmd_override = cmd
        self.attempt += 1
        # the launcher's and init's own output (trusted writers: the kernel writes elsewhere)
        log = open(self.layout.launch / "launcher.log", "ab")
        try:
            await km.start_kernel(env=self.env, cwd=str(self.layout.launch), stdout=log, stderr=log)
        except Exception as exc:
            if not first:
                raise _RestartFailed(f"the kernel could not be started again ({type(exc).__name__})") from None
            raise KernelStartError(f"the grading kernel could not be started: {exc}") from exc
        finally:
            log.close()
        self.km = km
        if self.client is None:
            self.client = _Client(self, self.nb, km=km, allow_errors=True, record_timing=False,
                                  startup_timeout=int(self.limits.startup_timeout), iopub_timeout=2,
                                  shutdown_kernel="immediate")
            self.client.on_cell_executed = self._on_executed
        else:
            self.client.km = km
            self.client.kc = None
        problem = ""
        try:
            await self.client.async_start_new_kernel_client()
        except Exception as exc:
            problem = f"{type(exc).__name__}: {exc}"
        st = self.box.started() if self.box.tier != "none" else {"ok": True}
        if not problem and self.box.tier != "none":
            problem = await self.box.sealed()
        if problem or not st.get("ok"):
            await self.stop()
            if not first:   # the submission's code has run: its failure, never the grader's
                raise _RestartFailed("the kernel could not be started again (it did not answer: "
                                     "its earlier cells may have left it unable to start)")
            if st.get("pending") and not self._slow_start_retried:
                # no verdict from the launcher yet: a machine too busy to start it in time, not
                # a refusal — once more, with twice the time (no student code has run)
                self._slow_start_retried = True
                self.client.startup_timeout = 2 * int(self.limits.startup_timeout)
                return await self.start_again()
            if not st.get("ok"):
                raise SandboxUnavailable(f"the sandbox could not be created: {st.get('error')}")
            why = _tail(self.layout.launch / "launcher.log") + self.box.kernel_log(0)
            raise KernelStartError(f"the grading kernel did not start ({problem}); "
                                   f"its log ends with:\n{why[-1500:]}")
        if self.box.tier != "none":
            self.evidence.sandbox = "; ".join(st.get("steps", []))
        else:
            self.evidence.sandbox = "OFF (--no-sandbox): the kernel ran unconfined"
        self._watch_iopub()
        self.alive = True

    def _watch_iopub(self) -> None:
        """A message over the cap makes zmq cut the IOPub connection for good (nothing after it
        would arrive): watch for that, so the cell is told why and the run goes on."""
        self._iopub_monitor = None
        try:
            self._iopub_monitor = self.client.kc.iopub_channel.socket.get_monitor_socket(
                zmq.EVENT_DISCONNECTED)
        except Exception:
            pass

    async def _iopub_cut(self) -> bool:
        mon = getattr(self, "_iopub_monitor", None)
        if mon is None:
            return False
        try:
            if not await mon.poll(0):
                return False
            await mon.recv_multipart()
        except Exception:
            return False
        await asyncio.sleep(0.5)       # a kernel that exits also disconnects: is it still alive?
        try:
            return self.km is not None and bool(await self.km.is_alive())
        except Exception:
            return False

    async def start_again(self) -> None:
        """The first start once more, in a fresh sandbox (nothing of the submission has run)."""
        await self.start(first_override=True)

    async def _kill_km(self, km: _Manager) -> None:
        try:
            if km.has_kernel:
                await km.shutdown_kernel(now=True)
            await km.cleanup_resources()
        except Exception:
            pass

    async def _end_start(self) -> None:
        """End the current start (every process of its sandbox dead), then take its files."""
        if self.box.tier == "none":
            if self.km is not None and self.km.has_kernel:
                try:
                    await self.km.shutdown_kernel(now=True)
                except Exception:
                    pass
            return
        st = self.box.current
        if st is None or st.ended is not None:
            return
        await asyncio.to_thread(self.box.end)
        st.ended = st.ended or {}
        await asyncio.to_thread(self.box.collect)

    async def stop(self) -> None:
        if self.km is None:
            return
        try:
            if self.client is not None and self.client.kc is not None:
                kc = self.client.kc
                kc.stop_channels()
                kc.context.destroy(linger=0)
                self.client.kc = None
                self._iopub_monitor = None
        except Exception:
            pass
        await self._end_start()
        await self._kill_km(self.km)
        self.km = None
        self.alive = False

    async def restart(self) -> bool:
        await self.stop()
        if self.halted:
            return False
        if self.restarts >= self.limits.max_restarts or self.remaining() <= 1:
            if self.restarts >= self.limits.max_restarts:
                self.box.hit("restart", f"the kernel died or was stopped {self.restarts + 1} times "
                                        f"(at most {self.limits.max_restarts} restarts)")
            return False
        self.restarts += 1
        try:
            await self.start()
        except _RestartFailed as exc:
            self.restart_failure = str(exc)
            self.box.hit("restart", str(exc))
            return False
        return True

    # -- the channel -------------------------------------------------------

    def on_output(self, msg: dict, cell_index: int) -> None:
        """Every output message of a cell this runner sent; evidence records are kept."""
        content = msg.get("content") if isinstance(msg, dict) else None
        data = content.get("data") if isinstance(content, dict) else None
        if not isinstance(data, dict) or ev.MIME not in data:
            return
        record = data[ev.MIME]
        if not isinstance(record, dict):
            return
        kind = record.get("kind")
        if cell_index != self.probe_cell:   # the notebook's own records; the probe's are not
            self.record_bytes += len(json.dumps(record))   # crowded out by them
            if self.record_bytes > ev.MAX_RECORD_BYTES:
                problem = (f"the kernel sent more than {ev.MAX_RECORD_BYTES >> 20} MB of records; "
                           f"the rest were ignored")
                if problem not in self.evidence.channel_problems:
                    self.evidence.channel_problems.append(problem)
                return
        if kind == "probe" and cell_index == self.probe_cell:
            check = record.get("check")
            if check in self.cases and check not in self._probed:
                self._probed.add(check)
                self._check_mark = self.usage()   # the next check's time starts now
                self.evidence.probes[check] = ev.probe_result(check, self.n_outputs[check], record)
        elif kind == "savefig" and cell_index < self.n_notebook and len(self.evidence.savefig) < ev.MAX_RECORDS:
            r = ev.savefig_record(record)
            if r is not None:
                r["cell"] = cell_index
                self.evidence.savefig.append(r)
        elif kind == "metrics" and cell_index < self.n_notebook and len(self.evidence.metrics) < ev.MAX_RECORDS:
            r = ev.metrics_record(record)
            if r is not None:
                r["cell"] = cell_index
                self.evidence.metrics.append(r)

    _probed: set

    # -- execution ---------------------------------------------------------

    def _on_executed(self, cell, cell_index, execute_reply) -> None:
        content = (execute_reply or {}).get("content", {})
        if content.get("status") != "error" or self.replaying:
            return
        if cell_index >= self.n_notebook:
            self.probe_error = f"{content.get('ename', '')}: {content.get('evalue', '')}"[:600]
            return
        self.evidence.issues.append(ev.CellIssue(cell_index, first_line(cell.source), "error",
                                                 str(content.get("ename", ""))[:200],
                                                 str(content.get("evalue", ""))[:600]))

    async def run_cell(self, idx: int, timeout: float, per_check: float | None = None) -> str:
        """Run one cell with ``timeout`` seconds of the submission's time (:attr:`Usage.charged`);
        the probe cell also with ``per_check`` seconds for each check's calls. "ok", "timeout"
        (the processes the cell left running are stopped) or "died"."""
        assert self.client is not None
        wall = timeout * WALL_FACTOR if self.discount else timeout
        self.client.timeout = max(1, int(math.ceil(wall)))
        self._budget_out = False
        self._cell = (self.usage(), timeout)
        self._cell_idx = idx
        self._check_mark = self._cell[0] if per_check is not None else None
        self._per_check = per_check
        before = asyncio.all_tasks()
        monitor = asyncio.ensure_future(self._watch_budget())
        try:
            await self.client.async_execute_cell(self.nb.cells[idx], idx,
                                                 store_history=idx < self.n_notebook)
        except CellTimeoutError:
            return await self._timed_out()
        except DeadKernelError:
            if self._budget_out:
                return await self._timed_out()
            return await self._died()
        except (RecursionError, ValueError, KeyError, TypeError, UnicodeError) as exc:
            # a message jupyter_client could not read or verify: the kernel is not trusted any more
            self.killed_for = self._bad_message(exc)
            # nbclient's pollers first: with the client gone they would fail, unretrieved
            await _settle([t for t in asyncio.all_tasks() - before if t is not asyncio.current_task()])
            await self.stop()
            return "died"
        except RuntimeError as exc:
            if "Kernel" in str(exc) or self.killed_for:
                return await self._died()
            raise
        finally:
            monitor.cancel()
            await _settle([t for t in asyncio.all_tasks() - before if t is not asyncio.current_task()])
            self._note_origins(idx)
        if self.killed_for:
            return await self._died()
        return "ok"

    def _bad_message(self, exc: BaseException) -> str:
        """Why the kernel was stopped after a message jupyter_client refused (its own words,
        without a signature's hex digits), and what the sandbox was doing at the time."""
        what = str(exc).split(":", 1)[0].strip()[:80] or type(exc).__name__
        text = (f"the kernel sent a message that failed jupyter_client's check ({type(exc).__name__}: "
                f"{what}), so the grader stopped trusting it and stopped the kernel")
        if self.box.tier == "none":
            return text
        n = len(self.box.pids())
        if self.box.cgroup.pids_refused() or n >= self.limits.nproc - 2:
            # measured: a kernel at its limit of tasks sends broken messages (a thread it needs
            # cannot start); the same notebook below the limit does not
            text += (f" — the sandbox was at its limit of {self.limits.nproc} processes and "
                     f"threads ({n} processes running), which the kernel also needs for its own "
                     f"messages")
        elif n > 3:
            text += f" ({n} processes were running in its sandbox)"
        return text

    def _note_origins(self, idx: int) -> None:
        """Which cell each process left running in the sandbox came from (the cell that ran
        when it was first seen), to name that cell when the processes are stopped."""
        if self.box.tier == "none" or not self.alive:
            return
        for pid in self.box.others():
            self._origin.setdefault(pid, idx)

    async def _stop_others(self) -> list[int]:
        """Stop every process of the sandbox but the kernel's own; the cells that started
        them are skipped when the kernel's state is replayed."""
        if self.box.tier == "none":
            return []
        self._note_origins(self._cell_idx)
        pids = await asyncio.to_thread(self.box.stop_others)
        for pid in pids:
            self._origin.setdefault(pid, self._cell_idx)
        self.fatal.update(c for c in self._origins(pids) if c != self._cell_idx)
        return pids

    def _origins(self, pids: list[int]) -> list[int]:
        """The notebook cells that started ``pids``."""
        return sorted({self._origin[p] for p in pids if 0 <= self._origin.get(p, -1) < self.n_notebook})

    def _started_by(self, pids: list[int]) -> str:
        cells = self._origins(pids)
        if not cells or cells == [self._cell_idx]:
            return ""
        return " (started by cell" + "s" * (len(cells) > 1) + " " + ", ".join(str(c + 1) for c in cells) + ")"

    async def _timed_out(self) -> str:
        self._spent = self.usage().since(self._check_mark or self._cell[0])
        self.stopped = await self._stop_others()
        if not self.discount and os.getloadavg()[0] > (os.cpu_count() or 1):
            self.evidence.rerun_candidate = (f"a time limit was reached while the machine was loaded "
                                             f"(load average {os.getloadavg()[0]:.1f} on "
                                             f"{os.cpu_count()} cores)")
        return "timeout"

    async def _died(self) -> str:
        """The kernel is dead (or was stopped): end its sandbox, and say why when it is known."""
        self.alive = False
        before = len(self.box.limits_hit)
        await self._end_start()
        new = self.box.limits_hit[before:]
        if not self.killed_for:
            mem = next((h for h in new if h["kind"] == "memory"), None)
            if mem is not None:
                self.killed_for = (f"the kernel's processes used more than {self.limits.memory_mb} MB "
                                   f"of memory together (limit {self.limits.memory_mb} MB): the "
                                   f"kernel of Linux stopped them")
            else:
                st = self.box.current
                code = (st.ended or {}).get("code") if st is not None else None
                if code == 128 + signal.SIGXCPU:
                    self.killed_for = "the kernel used up its CPU time limit (RLIMIT_CPU)"
                    self.box.hit("cpu", self.killed_for)
        return "died"

    async def _watch_budget(self) -> None:
        """While a cell runs: its time (:attr:`Usage.charged`: the kernel's own time, or all the
        sandbox's CPU when that is more); the CPU of the processes and threads besides the
        kernel's (their budget: :meth:`_background_over`); stop the kernel when its channel was
        cut, its processes together use more memory than allowed (where no cgroup bounds it),
        or its area grows past its budget (where no tmpfs does)."""
        budget = self.limits.work_mb * 1024 * 1024
        u0, limit = self._cell
        while True:
            await asyncio.sleep(0.25)
            u = self.usage()
            over = u.since(u0).charged >= limit
            if self._check_mark is not None and self._per_check is not None:
                over = over or u.since(self._check_mark).charged >= self._per_check
            if over:
                self._budget_out = True
                task = getattr(self.client, "task_poll_for_reply", None)
                if task is not None:
                    task.cancel()
                return
            background = u.since(self.u0).background
            if self.box.tier != "none" and \
                    background >= self.limits.background_limit * (1 + self._background_stops):
                if await self._background_over(background):
                    return
            if await self._iopub_cut():
                return await self._kill(f"the kernel sent a message over {ev.MAX_MESSAGE_BYTES >> 20} MB "
                                        f"(an output or an evidence record): its channel to the grader "
                                        f"was cut, so the kernel was stopped")
            if self.box.tier == "none":
                continue
            if self.box.cgroup.has_memory and self.box.cgroup.oom_kills() > self._ooms:
                self._ooms = self.box.cgroup.oom_kills()
                self.box.hit("memory", f"the sandbox's processes together reached the memory limit "
                                       f"({self.limits.memory_mb} MB, cgroup)")
                return await self._kill(f"the kernel's processes used more than {self.limits.memory_mb} MB "
                                        f"of memory together (limit {self.limits.memory_mb} MB): the "
                                        f"kernel of Linux stopped one, and the kernel was stopped")
            if not self.box.cgroup.has_memory:
                rss = await asyncio.to_thread(self.box.memory_bytes)
                if rss > self.limits.memory_mb * 1024 * 1024:
                    self.box.hit("memory", f"{rss / 1e6:.0f} MB over all the sandbox's processes "
                                           f"(RSS watch; limit {self.limits.memory_mb} MB)")
                    return await self._kill(f"the kernel's processes used {rss / 1e6:.0f} MB of memory "
                                            f"together (limit {self.limits.memory_mb} MB)")
            for what in self.box.full_now():
                size = f"{self.limits.work_mb} MB, {self.limits.work_entries} entries" \
                    if what == "work area" else f"{self.limits.tmp_mb} MB"
                self.box.hit("disk", f"the {what} ({size}) was full")
            used = await asyncio.to_thread(self.box.disk_bytes)
            if used is not None and used > budget:
                self.box.hit("disk", f"the work area held {used / 1e6:.0f} MB (polled; limit "
                                     f"{self.limits.work_mb} MB)")
                return await self._kill(f"the submission wrote {used / 1e6:.0f} MB into its folder "
                                        f"(limit {self.limits.work_mb} MB)")
            if self.box.tier == "container":   # no private /tmp there: the shared ones, polled
                out = await asyncio.to_thread(self.box.outside_bytes)
                if out > self.limits.tmp_mb * 1024 * 1024:
                    where = "/tmp, /var/tmp and /dev/shm"
                    self.box.hit("disk", f"the kernel's files in {where} held {out / 1e6:.0f} MB (polled; "
                                         f"limit {self.limits.tmp_mb} MB)")
                    return await self._kill(f"the submission wrote {out / 1e6:.0f} MB into the machine's "
                                            f"temporary folders ({where}; limit {self.limits.tmp_mb} MB)")

    async def _background_over(self, used: float) -> bool:
        """The processes and threads besides the kernel's main thread used their CPU budget:
        the first time they are stopped (the kernel and the rest go on); the second time the
        submission is halted. True when the kernel was stopped."""
        lim = self.limits.background_limit
        what = (f"your processes used {used:.0f} s of CPU besides the kernel's own (the processes "
                f"and threads the notebook started; limit {lim:g} s per submission)")
        if self._background_stops == 0:
            self._background_stops = 1
            pids = await self._stop_others()
            n = len(pids)
            self.box.hit("cpu", f"{used:.0f} s of CPU besides the kernel's main thread (limit {lim:g} s): "
                                f"{n} other process{'es' * (n != 1)} stopped")
            cells = self._origins(pids) or ([self._cell_idx] if 0 <= self._cell_idx < self.n_notebook else [])
            for c in cells:
                k = sum(1 for p in pids if self._origin.get(p) == c)
                mine = (f"this cell left {k} process{'es' * (k != 1)} running; " if k and c != self._cell_idx
                        else "")
                text = (f"{mine}{what}: the {n} other process{'es' * (n != 1)} running in the sandbox "
                        f"{'were' if n != 1 else 'was'} stopped" if n else what)
                if c != self._cell_idx:
                    text += "; this cell is skipped if the kernel's state is replayed"
                self.evidence.issues.append(ev.CellIssue(c, first_line(self.nb.cells[c].source), "error",
                                                         "CPU limit", text))
            return False
        self.halted = (f"{what}; stopped once at {lim:g} s, they used as much again: the sandbox "
                       f"was stopped, and the rest of the notebook and the checks were not run")
        self.box.hit("cpu", f"{used:.0f} s of CPU besides the kernel's main thread (at most "
                            f"{2 * lim:g} s): the submission was stopped")
        await self._kill(self.halted)
        return True

    async def _kill(self, reason: str) -> None:
        self.killed_for = reason
        if self.box.tier == "none":
            if self.km is not None:
                try:
                    await self.km.shutdown_kernel(now=True)
                except Exception:
                    pass
            return
        await self._end_start()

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
        try:
            return await self.ping(min(self.limits.grace_s, max(self.remaining(), 0.5)))
        except Exception:
            return False

    async def replay(self, cells: list[int]) -> bool:
        """Re-run ``cells`` (minus the fatal ones) in a fresh kernel; False if impossible."""
        while True:
            self.killed_for = ""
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
        self.evidence.issues.append(ev.CellIssue(idx, first_line(self.nb.cells[idx].source), kind, "", text))

    async def main(self) -> None:
        try:
            await self._main()
        finally:
            await self.stop()

    async def _main(self) -> None:
        lim = self.limits
        self._probed = set()
        self.t_start = time.monotonic()
        self.u0 = self.usage()
        self.n_notebook = len(self.nb.cells)
        t0 = time.perf_counter()
        await self.start()
        t1 = time.perf_counter()
        self.evidence.timings["kernel_start"] = t1 - t0
        code = [i for i, c in enumerate(self.nb.cells)
                if c.get("cell_type") == "code" and str(c.get("source", "")).strip()
                and SKIP_TAG not in (c.get("metadata", {}).get("tags") or [])]
        usable = True
        for pos, idx in enumerate(code):
            if not usable:
                self.note(idx, "not run", self._no_restart())
                continue
            if self.remaining() <= 0:
                self.box.hit("time", f"the submission's total time limit ({lim.total_timeout:g} s)")
                self.note(idx, "not run", f"the submission's total time limit ({lim.total_timeout:g} s) was reached")
                continue
            budget = min(lim.cell_timeout, self.remaining())
            status = await self.run_cell(idx, budget)
            if status == "ok":
                continue
            self.fatal.add(idx)
            if status == "timeout":
                self.box.hit("time", f"cell {idx + 1}: {budget:.0f} s (limit {lim.cell_timeout:g} s per cell)")
                self.note(idx, "timeout", f"{self._used(budget, f'limit {lim.cell_timeout:g} s per cell')}; "
                                          f"interrupted{self._stopped()}")
                if await self.recover():
                    continue
            else:
                self.note(idx, "died", self.killed_for or
                          "the cell killed the kernel process (os._exit, a crash in compiled code, "
                          "or a resource limit); the kernel was restarted and the cells before it re-run")
            usable = await self.replay(code[:pos])
        t2 = time.perf_counter()
        self.evidence.timings["cells"] = t2 - t1
        self._sample_memory()
        await self._probe(code, usable)
        self.evidence.timings["probes"] = time.perf_counter() - t2
        self.evidence.restarts = self.restarts

    def _no_restart(self) -> str:
        if self.halted:
            return self.halted
        return "the kernel could not be restarted" + (f": {self.restart_failure}" if self.restart_failure else "")

    def _used(self, budget: float, limit: str) -> str:
        """What a cell (or a check's calls) that ran out of time had used, and the limit."""
        u = self._spent
        stretched = self.discount and u.wall >= WALL_FACTOR * budget - 1.0
        if u.cpu > u.own + 1.0 and u.cpu >= 0.5 * budget:
            text = (f"your processes used {u.cpu:.0f} s of CPU together in {u.wall:.0f} s ({limit}; "
                    f"the CPU of every process and thread in the sandbox counts")
        elif stretched:
            text = (f"still running after {u.wall:.0f} s, {max(0.0, u.own):.0f} s of it its own time "
                    f"({limit}; time waiting for the machine's other work is not counted")
        elif self.discount:
            text = (f"still running after {budget:.0f} s of its own time ({limit}; time waiting "
                    f"for the machine's other work is not counted")
        else:
            return f"still running after {budget:.0f} s ({limit})"
        if stretched:
            text += f", but at most {WALL_FACTOR}x the limit passes in wall time"
        return text + ")"

    def _stopped(self) -> str:
        n = len(self.stopped)
        return (f"; the {n} other process{'es' * (n != 1)} running in the sandbox"
                f"{self._started_by(self.stopped)} {'were' if n != 1 else 'was'} stopped") if n else ""

    def _sample_memory(self) -> None:
        """The kernel's own memory (USS: pages not shared with the warm parent), in MB."""
        st = self.box.current
        if st is None or not st.kernel_pid:
            return
        try:
            import psutil

            info = psutil.Process(int(st.kernel_pid)).memory_full_info()
            self.evidence.timings["kernel_uss_mb"] = info.uss / 1e6
            self.evidence.timings["kernel_rss_mb"] = info.rss / 1e6
        except Exception:  # a measurement, never a reason to fail
            pass

    async def _probe(self, code: list[int], usable: bool) -> None:
        """One probe cell for all checks; after a hang or a crash, the rest in a fresh kernel."""
        lim = self.limits
        todo = [c for c in self.cases]
        while todo:
            reason = ""
            if not usable or not self.alive:
                reason = self._no_restart()
            elif self.remaining() <= 0:
                reason = f"the submission's total time limit ({lim.total_timeout:g} s) was reached"
            if reason:
                for c in todo:
                    self.evidence.probes[c] = ev.ProbeResult(c, "not run", reason)
                return
            self.nb.cells.append(nbformat.v4.new_code_cell(
                _probe.cell_source({c: self.cases[c] for c in todo})))
            self.probe_cell = len(self.nb.cells) - 1
            self.probe_error = ""
            budget = min(lim.probe_timeout * len(todo), self.remaining())
            status = await self.run_cell(self.probe_cell, budget, per_check=lim.probe_timeout)
            done = [c for c in todo if c in self.evidence.probes]
            todo = [c for c in todo if c not in self.evidence.probes]
            if not todo:
                return
            culprit, todo = todo[0], todo[1:]
            if status == "ok":
                msg = (f"the probe stopped early ({self.probe_error})" if self.probe_error
                       else "the kernel sent no results for it")
                self.evidence.probes[culprit] = ev.ProbeResult(culprit, "bad", msg)
                if not todo:
                    return
                continue
            if status == "timeout":
                spent = min(budget, lim.probe_timeout)
                self.box.hit("time", f"probe of {culprit}: {spent:.0f} s")
                used = self._used(spent, f"probe limit {lim.probe_timeout:g} s per check")
                self.evidence.probes[culprit] = ev.ProbeResult(
                    culprit, "timeout", used.replace("still running after", "the calls did not finish within")
                    + self._stopped())
                if todo and await self.recover():
                    continue
            else:
                self.evidence.probes[culprit] = ev.ProbeResult(
                    culprit, "died", self.killed_for or "the kernel died while your function ran "
                                                        "(os._exit, a crash, or a resource limit)")
            if todo:
                usable = await self.replay(code)
            del done


async def _settle(tasks: list[asyncio.Task]) -> None:
    """Cancel nbclient's pollers of a cell that ended early and collect how they ended, so
    none is left to report "Task exception was never retrieved" from the garbage collector."""
    for t in tasks:
        t.cancel()
    if not tasks:
        return
    done, _ = await asyncio.wait(tasks, timeout=2)
    for t in done:
        if not t.cancelled():
            t.exception()


class _Client(NotebookClient):
    """Drops cell outputs (the grader reads results from the channel, never from output)."""

    def __init__(self, runner: _Runner, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._runner = runner

    def output(self, outs, msg, display_id, cell_index):
        try:
            self._runner.on_output(msg, cell_index)
        except Exception:  # a record that breaks validation is the submission's problem
            self._runner.evidence.channel_problems.append("a record from the kernel could not be read")
        return None


def collect_files(work: Path) -> dict[str, ev.WorkFile | str]:
    """The figures and metrics the judge may read, each opened without following symlinks."""
    return sandbox_box._read_tree(work)


def run(nb: nbformat.NotebookNode, box: sandbox_box.Sandbox, limits: Limits, env: dict[str, str],
        cases: dict[str, list[dict]], n_outputs: dict[str, list[int]]) -> ev.Evidence:
    """Execute ``nb`` (a copy the caller owns) in ``box``; return the evidence. The files are
    those the sandbox's starts left, each collected after that start had ended."""
    runner = _Runner(nb, box, limits, env, cases, n_outputs)
    asyncio.run(runner.main())
    evidence = runner.evidence
    if box.tier == "none":
        box.collect()
    evidence.files = dict(box.files)
    evidence.tier = box.tier
    cpu, how = box.cpu_seconds()
    if cpu is not None:
        evidence.timings["kernel_cpu_s"] = cpu
    evidence.cpu_accounting = how
    spent = runner.usage().since(runner.u0)
    evidence.waited_s = spent.waited
    if box.tier != "none":
        evidence.timings["background_cpu_s"] = spent.background
    evidence.timings = {k: round(v, 3) for k, v in evidence.timings.items()}
    return evidence
