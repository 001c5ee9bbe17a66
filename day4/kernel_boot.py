"""Start a grading kernel: ``python -m day4.kernel_boot -f CONNECTION_FILE [ipykernel args]``.

Runs inside the grader's sandbox, before ipykernel, in the kernel process itself. It only
*reports*, over the kernel's own Jupyter channel (a display message of type
:data:`day4.evidence.MIME`, which the grader reads only from this kernel's IOPub):

* every ``Figure.savefig`` — the target path, the saved file's sha256 and, for every Axes,
  each Line2D's gid, label, x and y data and the axes' scales;
* every ``day4.metrics.log_row`` call — the row it wrote.

Nothing here is trusted for a grade: the notebook controls this process and can forge or
suppress any of it. The grader uses these records only to find *which* lines of a figure to
compare with its own recomputation, and it awards figure and metrics points only when the
functions behind them pass at hidden inputs.
"""
from __future__ import annotations

import os
import sys

from . import evidence


class _HookedLoader:
    """Delegates to the real loader, then runs ``hook(module)`` (a post-import hook)."""

    def __init__(self, loader, hook):
        self._loader, self._hook = loader, hook

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        self._loader.exec_module(module)
        try:
            self._hook(module)
        except Exception:  # a capture hook never breaks the student's import
            pass

    def __getattr__(self, name):
        return getattr(self._loader, name)


class _PostImport:
    """Meta-path finder that wraps the loader of a few named modules with a hook."""

    def __init__(self, hooks: dict):
        self.hooks = dict(hooks)

    def find_spec(self, fullname, path=None, target=None):
        hook = self.hooks.get(fullname)
        if hook is None:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                break
        else:
            return None
        if spec.loader is not None and hasattr(spec.loader, "exec_module"):
            del self.hooks[fullname]
            spec.loader = _HookedLoader(spec.loader, hook)
        return spec

    def invalidate_caches(self) -> None:
        pass


def _series(values) -> "np.ndarray | None":
    """A plotted line's data as float64, at most ``MAX_POINTS`` of it; None if not numbers."""
    import numpy as np

    try:
        a = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError):
        return None
    return a[: evidence.MAX_POINTS]


def figure_record(fig, fname) -> dict:
    """What the grader reads of a saved figure: per line its gid and label, and its data.

    The data travel as one ``.npz`` (``a{axes}l{line}x`` / ``…y``, float64), not as JSON
    lists: the lab figure plots ~34 000 points, which as JSON cost both processes ~30 ms.
    """
    import hashlib

    target = None
    if isinstance(fname, (str, bytes, os.PathLike)):
        target = os.path.abspath(os.fsdecode(fname))
    elif isinstance(getattr(fname, "name", None), str):
        target = os.path.abspath(fname.name)
    digest = None
    if target and os.path.isfile(target):
        with open(target, "rb") as f:
            digest = hashlib.sha256(f.read()).hexdigest()
    axes, arrays = [], {}
    for i, ax in enumerate(fig.axes[: evidence.MAX_AXES]):
        lines = []
        for j, line in enumerate(ax.get_lines()[: evidence.MAX_LINES]):
            for xy, values in (("x", line.get_xdata(orig=True)), ("y", line.get_ydata(orig=True))):
                a = _series(values)
                if a is not None:
                    arrays[evidence.series_key(i, j, xy)] = a
            lines.append({"gid": line.get_gid(), "label": str(line.get_label())[:200]})
        axes.append({"xscale": ax.get_xscale(), "yscale": ax.get_yscale(), "lines": lines})
    return {"kind": "savefig", "path": target, "sha256": digest, "axes": axes,
            "npz": evidence.encode_arrays(arrays)}


def _hook_matplotlib(mod) -> None:
    import functools

    Figure = mod.Figure
    original = Figure.savefig

    @functools.wraps(original)  # pyplot checks the qualname when it wraps savefig
    def savefig(self, fname, *args, **kwargs):
        out = original(self, fname, *args, **kwargs)
        try:
            evidence.publish(figure_record(self, fname))
        except Exception:
            pass
        return out

    Figure.savefig = savefig


def _hook_metrics(mod) -> None:
    import functools

    original = getattr(mod, "log_row", None)
    if original is None:
        return

    @functools.wraps(original)
    def log_row(*args, **kwargs):
        row = original(*args, **kwargs)
        try:
            safe = {str(k)[:100]: (v if isinstance(v, (str, int, float, bool, type(None))) else str(v))
                    for k, v in dict(row).items()} if row is not None else None
            evidence.publish({"kind": "metrics", "row": safe})
        except Exception:
            pass
        return row

    mod.log_row = log_row


HOOKS = {"matplotlib.figure": _hook_matplotlib, "day4.metrics": _hook_metrics}


def install_hooks() -> None:
    """Hook the modules below on import — or now, when a warm parent imported them already."""
    pending = {}
    for name, hook in HOOKS.items():
        mod = sys.modules.get(name)
        if mod is not None:
            try:
                hook(mod)
            except Exception:
                pass
        else:
            pending[name] = hook
    if pending:
        sys.meta_path.insert(0, _PostImport(pending))


def keep_freed_memory() -> bool:
    """Let glibc's malloc reuse freed memory instead of unmapping it (True when it could).

    A copy of the Panda model (``model.load_model``, ~40 MB) otherwise lands in fresh
    ``mmap`` pages every time, and faulting them in is two thirds of its ~15 ms; a lab
    notebook and the probe copy one for each fresh model they ask for. With ``mmap`` off and
    a high trim threshold the freed block is reused (~5 ms). The kernel's peak memory is
    unchanged; it just keeps it.
    """
    import ctypes

    M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4   # <malloc.h>
    try:
        libc = ctypes.CDLL(None)
        return bool(libc.mallopt(M_MMAP_MAX, 0)) and bool(libc.mallopt(M_TRIM_THRESHOLD, 1 << 30))
    except (OSError, AttributeError):   # not glibc: nothing to tune
        return False


def release_free_memory() -> None:
    """Return the heap's free pages to the system (``malloc_trim``; glibc only)."""
    import ctypes

    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _start_kernel(argv: list[str]) -> None:
    """ipykernel's app, as ``ipykernel_launcher`` starts it, with the notebook's calls of its
    simulations recorded for the probe (:mod:`day4.callmemo`)."""
    from ipykernel.kernelapp import IPKernelApp

    sys.argv = ["ipykernel_launcher", *argv]
    app = IPKernelApp.instance()
    app.initialize(argv)
    try:
        from . import callmemo

        callmemo.install(app.shell)
    except Exception:   # the probe then simply runs every case
        pass
    app.start()


def main(argv: list[str]) -> None:
    """A cold start: hooks, then the kernel as ``python -m ipykernel_launcher`` would run it."""
    keep_freed_memory()
    install_hooks()
    if sys.path and sys.path[0] in ("", os.getcwd()):
        sys.path.pop(0)  # as ipykernel_launcher does: the cwd is not a package source
    _start_kernel(argv)


def run_forked(argv: list[str], env: dict[str, str]) -> None:
    """A warm start, in a process forked from a parent that imported everything already:
    this submission's environment, fresh random state, hooks, then the kernel. Never returns."""
    import random

    os.environ.clear()
    os.environ.update(env)
    for name in [n for n in sys.modules if n == "grader" or n.startswith("grader.")]:
        del sys.modules[name]   # the warm parent's sandbox code: nothing the notebook needs
    random.seed()
    try:
        import numpy as np

        np.random.seed()
    except ImportError:
        pass
    install_hooks()
    code = 0
    try:
        _start_kernel(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 0
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except Exception:
            pass
        os._exit(code)


if __name__ == "__main__":
    main(sys.argv[1:])
