"""Stage 3 — run: execute one submission in its sandbox and collect the evidence.

One kernel per submission, started by :mod:`grader.sandbox.launcher` (unless the grader was
told ``--no-sandbox``), talking over Jupyter's IPC transport (unix sockets in the
submission's own IPC folder: the kernel has no network at all). nbclient runs every code cell
in order with ``allow_errors=True``; then **one** probe cell calls every graded function at
the hidden cases (:mod:`day4.probe`). What can go wrong is recorded, never raised:

* an exception in a cell → a :class:`~grader.evidence.CellIssue`;
* a cell over its time limit → interrupted; if the kernel does not answer within a grace
  period it is killed;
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
from .sandbox import policy, warm_client

KERNEL_ARGS = ["--HistoryManager.enabled=False", "--InteractiveShell.colors=nocolor"]
WORK_FILES = {"figures": (".png",), "metrics": (".csv",)}   # what the judge may read back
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
    work_mb: int = 256            # the work folder + state folder, polled
    nproc: int = 64
    nofile: int = 512
    fsize_mb: int = 128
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
                   nproc=int(g.get("max_processes", 64)), nofile=int(g.get("max_open_files", 512)),
                   fsize_mb=int(g.get("max_file_mb", 128)))

    def launcher(self) -> dict:
        return {"memory_mb": self.memory_mb, "cpu_s": int(self.total_timeout + 60),
                "nproc": self.nproc, "nofile": self.nofile, "fsize_mb": self.fsize_mb}


class KernelStartError(RuntimeError):
    """The kernel did not start before any student code ran: the environment, not the student."""


class SandboxUnavailable(KernelStartError):
    """The OS refused the sandbox; the grader refuses to grade (unless --no-sandbox)."""


class _CappedClient(AsyncKernelClient):
    """A kernel client whose sockets drop any message over the cap *before* it is decoded."""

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


def _mpl_font_cache() -> list[Path]:
    env = os.environ.get("MPLCONFIGDIR")
    xdg = os.environ.get("XDG_CACHE_HOME")
    folder = Path(env) if env else (Path(xdg) if xdg else Path.home() / ".cache") / "matplotlib"
    return sorted(folder.glob("fontlist-*.json"))[:4]


def prepare(layout: policy.Layout, notebook_json: str, notebook_name: str) -> Path:
    """Lay out the submission's folders: only the notebook itself goes in (its old figures
    and metrics stay behind: the run must make its own)."""
    import shutil

    layout.make()
    (layout.work / notebook_name).write_text(notebook_json, encoding="utf-8")
    for f in _mpl_font_cache():  # saves matplotlib's font scan (~1 s) in every kernel
        shutil.copy2(f, layout.state / "mpl")
    return layout.work


class WarmParent:
    """This grader process's warm parent (:mod:`grader.sandbox.zygote`), started on first use.

    One per grading process (each ``-j`` worker has its own); it dies with this process.
    ``None`` from :meth:`get` when it cannot start: kernels then start cold (slower, the same
    sandbox).
    """

    _proc = None
    _socket: Path | None = None
    _failed = ""

    @classmethod
    def get(cls) -> Path | None:
        import atexit
        import subprocess
        import tempfile

        if cls._proc is not None and cls._proc.poll() is None:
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


class _Runner:
    def __init__(self, nb: nbformat.NotebookNode, layout: policy.Layout, limits: Limits,
                 env: dict[str, str], cases: dict[str, list[dict]], n_outputs: dict[str, list[int]],
                 sandbox: bool):
        self.nb, self.layout, self.limits, self.env = nb, layout, limits, env
        self.cases, self.n_outputs, self.use_sandbox = cases, n_outputs, sandbox
        self.evidence = ev.Evidence(started=time.time())
        self.fatal: set[int] = set()
        self.replaying = False
        self.restarts = 0
        self.deadline = 0.0
        self.km: _Manager | None = None
        self.client: NotebookClient | None = None
        self.alive = False
        self.n_notebook = len(nb.cells)
        self.probe_cell: int | None = None
        self.probe_error = ""
        self.record_bytes = 0
        self.killed_for = ""
        self.attempt = 0

    # -- kernel lifecycle --------------------------------------------------

    def remaining(self) -> float:
        return self.deadline - time.monotonic()

    def _command(self) -> tuple[list[str], Path | None]:
        args = ["-f", "{connection_file}", *KERNEL_ARGS]
        kernel = [sys.executable, "-m", "day4.kernel_boot", *args]
        if not self.use_sandbox:
            return kernel, None
        cfg = policy.write_config(self.layout, env=self.env, limits=self.limits.launcher(),
                                  tmp_mb=self.limits.tmp_mb, attempt=self.attempt)
        status = self.layout.launch / f"status-{self.attempt}.jsonl"
        warm = WarmParent.get() if self.limits.warm else None
        # -I: these run as the grader; nothing in their cwd or environment may shadow them
        if warm is not None:
            self.evidence.timings["warm_parent_rss_mb"] = WarmParent.rss_mb() or 0.0
            # the relay is standard library only: run its file without site (-S), one per kernel
            return [sys.executable, "-I", "-S", str(Path(warm_client.__file__)), str(warm), str(cfg),
                    "--", *args], status
        return [sys.executable, "-I", "-m", "grader.sandbox.launcher", str(cfg), "--", *kernel], status

    async def start(self) -> None:
        cmd, status = self._command()
        conn = self.layout.ipc / f"kernel-{self.attempt}.json"
        km = _Manager(transport="ipc", connection_file=str(conn))
        km.client_factory = _CappedClient
        km.kernel_cmd_override = cmd
        self.attempt += 1
        log = open(self.layout.launch / "kernel.log", "ab")
        try:
            await km.start_kernel(env=self.env, cwd=str(self.layout.launch), stdout=log, stderr=log)
        except Exception as exc:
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
        try:
            await self.client.async_start_new_kernel_client()
        except Exception as exc:  # no student code has run yet: the environment is broken
            why = ""
            if status is not None:
                st = policy.read_status(status)
                if not st.get("ok"):
                    await self._kill_km(km)
                    raise SandboxUnavailable(f"the sandbox could not be created: {st.get('error')}") from None
            try:
                why = (self.layout.launch / "kernel.log").read_text(errors="replace")[-1500:]
            except OSError:
                pass
            await self._kill_km(km)
            raise KernelStartError(f"the grading kernel did not start ({type(exc).__name__}: {exc}); "
                                   f"its log ends with:\n{why}") from exc
        if status is not None:
            st = policy.read_status(status)
            if not st.get("ok"):
                await self._kill_km(km)
                raise SandboxUnavailable(f"the sandbox could not be created: {st.get('error')}")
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

    async def _kill_km(self, km: _Manager) -> None:
        try:
            if km.has_kernel:
                await km.shutdown_kernel(now=True)
            await km.cleanup_resources()
        except Exception:
            pass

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
        await self._kill_km(self.km)
        self.km = None
        self.alive = False

    async def restart(self) -> bool:
        await self.stop()
        if self.restarts >= self.limits.max_restarts or self.remaining() <= 1:
            return False
        self.restarts += 1
        await self.start()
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

    async def run_cell(self, idx: int, timeout: float) -> str:
        assert self.client is not None
        self.client.timeout = max(1, int(math.ceil(timeout)))
        monitor = asyncio.ensure_future(self._watch_budget())
        try:
            await self.client.async_execute_cell(self.nb.cells[idx], idx,
                                                 store_history=idx < self.n_notebook)
        except CellTimeoutError:
            return "timeout"
        except DeadKernelError:
            self.alive = False
            return "died"
        except (RecursionError, ValueError, KeyError, TypeError, UnicodeError) as exc:
            # a message jupyter_client could not decode: the kernel is not trusted any more
            self.killed_for = f"the kernel sent a malformed message ({type(exc).__name__})"
            await self.stop()
            return "died"
        except RuntimeError as exc:
            if "Kernel" in str(exc) or self.killed_for:
                self.alive = False
                return "died"
            raise
        finally:
            monitor.cancel()
        if self.killed_for:
            return "died"
        return "ok"

    async def _watch_budget(self) -> None:
        """While a cell runs: stop the kernel when its channel was cut, its processes together
        use more memory than allowed, or its folders grow past their budget."""
        budget = self.limits.work_mb * 1024 * 1024
        while True:
            await asyncio.sleep(0.25)
            if await self._iopub_cut():
                return await self._kill(f"the kernel sent a message over {ev.MAX_MESSAGE_BYTES >> 20} MB "
                                        f"(an output or an evidence record): its channel to the grader "
                                        f"was cut, so the kernel was stopped")
            rss = self._kernel_memory()
            if rss > self.limits.memory_mb * 1024 * 1024:
                return await self._kill(f"the kernel's processes used {rss / 1e6:.0f} MB of memory "
                                        f"together (limit {self.limits.memory_mb} MB)")
            used = sum(ev.folder_bytes(p) for p in (self.layout.work, self.layout.state, self.layout.ipc))
            if used > budget:
                await self._kill(f"the submission wrote {used / 1e6:.0f} MB into its folder "
                                 f"(limit {self.limits.work_mb} MB)")
                self._free_folders()   # else every replay is over the budget at once
                return

    async def _kill(self, reason: str) -> None:
        self.killed_for = reason
        if self.km is not None:
            try:
                await self.km.shutdown_kernel(now=True)
            except Exception:
                pass

    def _free_folders(self) -> None:
        """Remove the files the run wrote (the replay writes its own again); keep the
        notebook, matplotlib's font cache and the folders (owned by the kernel's uid)."""
        keep = {p for p in self.layout.work.glob("*.ipynb")} | set((self.layout.state / "mpl").glob("fontlist-*.json"))
        keep |= set(self.layout.ipc.glob("kernel-*.json"))
        for top in (self.layout.work, self.layout.state, self.layout.ipc):
            for dirpath, _dirs, files in os.walk(top):
                for name in files:
                    p = Path(dirpath) / name
                    if p not in keep:
                        try:
                            p.unlink()
                        except OSError:
                            pass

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
        self.deadline = time.monotonic() + lim.total_timeout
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

    def _kernel_memory(self) -> int:
        """Resident bytes of all the kernel's processes together (root launches: they are the
        processes of its uid, which owns nothing else). RLIMIT_AS bounds each process; this
        bounds them all, so a fork of many large processes cannot press on the machine."""
        if os.geteuid() != 0 or not self.use_sandbox:
            return 0
        try:
            import psutil

            total = 0
            for p in psutil.process_iter(["uids", "memory_info"]):
                if p.info["uids"] and p.info["uids"].real == self.layout.uid and p.info["memory_info"]:
                    total += p.info["memory_info"].rss
            return total
        except Exception:
            return 0

    def _sample_memory(self) -> None:
        """The kernel's own memory (USS: pages not shared with the warm parent), in MB."""
        if os.geteuid() != 0 or not self.use_sandbox:
            return
        try:
            import psutil

            for p in psutil.process_iter(["uids"]):
                if p.info["uids"] and p.info["uids"].real == self.layout.uid:
                    info = p.memory_full_info()
                    self.evidence.timings["kernel_uss_mb"] = info.uss / 1e6
                    self.evidence.timings["kernel_rss_mb"] = info.rss / 1e6
                    return
        except Exception:  # a measurement, never a reason to fail
            pass

    async def _probe(self, code: list[int], usable: bool) -> None:
        """One probe cell for all checks; after a hang or a crash, the rest in a fresh kernel."""
        lim = self.limits
        todo = [c for c in self.cases]
        while todo:
            reason = ""
            if not usable or not self.alive:
                reason = "the kernel could not be restarted"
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
            status = await self.run_cell(self.probe_cell, budget)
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
                self.evidence.probes[culprit] = ev.ProbeResult(
                    culprit, "timeout", f"the calls did not finish within {budget:.0f} s "
                                        f"(probe limit {lim.probe_timeout:g} s per check)")
                if todo and await self.recover():
                    continue
            else:
                self.evidence.probes[culprit] = ev.ProbeResult(
                    culprit, "died", self.killed_for or "the kernel died while your function ran "
                                                        "(os._exit, a crash, or a resource limit)")
            if todo:
                usable = await self.replay(code)
            del done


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
    out: dict[str, ev.WorkFile | str] = {}
    for sub, suffixes in WORK_FILES.items():
        try:
            names = sorted(os.listdir(work / sub))[:64] if (work / sub).is_dir() and \
                not (work / sub).is_symlink() else []
        except OSError:
            names = []
        for name in names:
            if not name.endswith(suffixes):
                continue
            cap = ev.MAX_PNG_BYTES if name.endswith(".png") else ev.MAX_CSV_BYTES
            out[f"{sub}/{name}"] = ev.read_work_file(work, f"{sub}/{name}", cap)
    return out


def run(nb: nbformat.NotebookNode, layout: policy.Layout, limits: Limits, env: dict[str, str],
        cases: dict[str, list[dict]], n_outputs: dict[str, list[int]], *,
        sandbox: bool = True) -> ev.Evidence:
    """Execute ``nb`` (a copy the caller owns) in ``layout.work``; return the evidence."""
    runner = _Runner(nb, layout, limits, env, cases, n_outputs, sandbox)
    asyncio.run(runner.main())
    evidence = runner.evidence
    evidence.files = collect_files(layout.work)
    evidence.timings = {k: round(v, 3) for k, v in evidence.timings.items()}
    return evidence
