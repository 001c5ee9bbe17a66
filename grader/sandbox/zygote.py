"""The warm parent: a process that has imported everything a notebook imports, and forks a
fresh sandboxed kernel per submission.

``python -I -m grader.sandbox.zygote SOCKET`` (started by :class:`grader.run.WarmParent`)
imports ipykernel (with its debugger), zmq, IPython, numpy, mujoco, matplotlib (Agg) and the
course runtime, loads the Panda and its payload variants once (the lab's and the hidden
cases': filling the compiled-model cache) and stocks one copy for a kernel's first
``model.load_model()`` (each kernel gets its own copy-on-write view of it), draws one tiny
figure (``day4.plots.warm_up``: fonts, the PNG writer), freezes the garbage collector's view
of those objects (so forked kernels keep sharing their pages), checks that it is still
single-threaded, prints ``ready``, and serves a unix socket in a folder only the grader can
reach. Each connection is one kernel:

1. the warm parent forks; the child (the *launcher* of this kernel) closes the listening
   socket and calls :func:`grader.sandbox.launcher.enter` — the same namespaces, new root,
   uid drop, capability drop, ``no_new_privs``, limits and seccomp filter as a cold launch,
   created *after* the fork, in the child;
2. in the kernel process that ``enter`` returns in, :func:`day4.kernel_boot.run_forked`
   swaps in the submission's environment, reseeds the random generators and starts the
   kernel in-process;
3. the connection is the kernel's lifeline: when the client (the process jupyter_client
   started, :mod:`grader.sandbox.warm_client`) goes away, the sandbox is killed; when the
   kernel ends, its exit status is sent back.

Every kernel is a new process forked from the same clean parent: nothing one submission does
(module globals, monkeypatches, files in its /tmp) can reach the next one.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import sys

from . import launcher  # noqa: F401  (imported before the fork: the sandbox code is loaded)

PRELOAD = ("ipykernel.kernelapp", "ipykernel.ipkernel", "ipykernel.debugger", "IPython", "zmq",
           "tornado", "jupyter_client.session", "numpy", "mujoco", "matplotlib", "matplotlib.pyplot",
           "day4.manifest", "day4.model", "day4.harness", "day4.outputs", "day4.metrics",
           "day4.plots", "day4.selfcheck", "day4.probe", "day4.evidence", "day4.exercises",
           "day4.exercises.a01", "day4.exercises.a02", "day4.exercises.a03", "day4.exercises.a04",
           "day4.callmemo", "day4.kernel_boot",
           # what a kernel's start and first cells import otherwise (ipykernel's debugger hooks,
           # IPython's inspector and store magic, psutil for the local interfaces, the asyncio
           # bridge; savez's zip names): ~0.01 s of every kernel
           "pdb", "IPython.core.debugger", "IPython.core.completerlib", "IPython.core.oinspect",
           "IPython.core.logger", "IPython.extensions.storemagic", "psutil", "faulthandler",
           "tornado.platform.asyncio", "importlib.readers", "importlib.resources.readers",
           "zmq.utils.garbage", "encodings.cp437")


def threads() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("Threads:"):
                return int(line.split()[1])
    return 1


def preload() -> None:
    import gc
    import importlib

    from day4 import kernel_boot

    kernel_boot.keep_freed_memory()   # before the heap grows: every forked kernel inherits it
    # ipykernel.debugger imports debugpy (~0.05 s a kernel otherwise), whose import-time check
    # of frozen modules would print a warning to the log every kernel shares
    os.environ.setdefault("PYDEVD_DISABLE_FILE_VALIDATION", "1")

    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except Exception:  # a missing optional piece only costs the kernel an import
            pass
    try:
        from day4 import manifest, model

        from grader.checks.base import HIDDEN_PAYLOADS

        # the nominal Panda, the lab's plant and the hidden cases' plants: compiled (or read
        # from the cache) once here, so no kernel reads one
        for mass in (0.0, manifest.lab().payload_mass, *HIDDEN_PAYLOADS):
            model.shared_model(payload_mass=mass)
        # a kernel's first load_model() (a lab notebook's `m`): shared pages, not 40 MB of new
        # ones (~25 ms); one copy, as the warm parent's memory budget allows
        model.stock_copies(1)
    except Exception:
        pass
    try:
        from day4 import plots

        plots.warm_up()   # fonts, glyph caches, the PNG writer: loaded on a first figure
    except Exception:
        pass
    gc.collect()
    gc.freeze()
    kernel_boot.release_free_memory()   # what loading freed: the children need none of it


def _serve_one(conn: socket.socket) -> None:
    """In the forked child: read the request, build the sandbox, become the kernel."""
    from . import launcher
    from day4 import kernel_boot

    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    buf = b""
    while not buf.endswith(b"\n") and len(buf) < 65536:
        chunk = conn.recv(65536)
        if not chunk:
            os._exit(1)
        buf += chunk
    req = json.loads(buf)
    with open(req["config"], encoding="utf-8") as f:
        cfg = json.load(f)
    # this sandbox's launcher and init write here (as a cold launch's do): the warm parent's
    # stdout is a pipe nobody drains after "ready" and its stderr a log every kernel shares;
    # the kernel itself writes to a file in its own work area (launcher._own_output)
    log = os.open(os.path.join(os.path.dirname(cfg["status"]), "launcher.log"),
                  os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC, 0o600)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    status_fd = os.open(cfg["status"], os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC, 0o600)
    status = launcher.enter(cfg, status_fd, watch=conn.fileno())
    status.close()   # only the kernel process gets here
    kernel_boot.run_forked(list(req["argv"]), {str(k): str(v) for k, v in cfg["env"].items()})


def _reap_children(_signum=None, _frame=None) -> None:
    while True:
        try:
            pid, _status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def serve(path: str) -> None:
    preload()
    n = threads()
    if n != 1:
        print(f"error: the warm parent has {n} threads; namespaces need one", flush=True)
        sys.exit(3)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(16)
    # Reaped here, not left to the kernel of Linux (SIGCHLD ignored): a child that is waited
    # for adds its CPU time, and its own waited-for children's, to this process's
    # RUSAGE_CHILDREN, so the grader's process tree accounts for every kernel exactly.
    signal.signal(signal.SIGCHLD, _reap_children)
    launcher._libc.prctl(launcher.PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    print("ready", flush=True)
    while True:
        try:
            conn, _ = listener.accept()
        except InterruptedError:
            continue
        pid = os.fork()
        if pid == 0:
            try:
                listener.close()
                _serve_one(conn)
            except BaseException:
                import traceback

                traceback.print_exc()
            os._exit(1)
        conn.close()


if __name__ == "__main__":
    serve(sys.argv[1])
