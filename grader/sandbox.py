"""The grading kernel's sandbox, and the grader's integrity checks on a submission.

Kernel side — ``python -m grader.sandbox [options] -- -m ipykernel_launcher -f CONN``
runs *before* ipykernel, in the kernel process itself (no second interpreter):

1. resource limits: address space (``[grading] memory_limit_mb``), CPU seconds, file
   size, no core dumps (a segfaulting submission must not litter the disk);
2. a read-only file system, when the OS allows it: a user + mount namespace in which every
   mount is read-only except the submission's temporary folder. A notebook that writes
   outside its folder gets ``OSError: [Errno 30] Read-only file system`` and the grader
   reports it. Where namespaces are unavailable (some containers) the grader falls back to
   *detecting* changes in the submission's own folder;
3. ``grader.reference`` is blocked: a meta-path finder raises ImportError with a message
   that says why, and any copy already in ``sys.modules`` is dropped;
4. plotted data is captured: ``matplotlib.figure.Figure.savefig`` is wrapped (when
   matplotlib is first imported) to write, to a capture folder outside the student's
   output folder, the target's absolute path, the time, the saved file's sha256 and, for
   every Axes, every Line2D's gid, label, x and y data and the axes' scales;
   ``day4.metrics.log_row`` calls are recorded the same way.

None of this is trusted for a *grade*: the kernel can tamper with anything in its own
process. It only makes honest mistakes visible and cheating harder; the grader compares raw
arrays with its own reference in its own process.

Grader side: :func:`scan_reference_use` (static scan of code cells for any use of the
reference), :func:`snapshot` / :func:`changed_files` (writes outside the grading folder).
"""
from __future__ import annotations

import os
import sys

BLOCK_MESSAGE = ("the reference physics is not available while grading — implement the "
                 "physics yourself")
BLOCKED = "grader.reference"
STATUS_FILE = "sandbox.json"

# ---------------------------------------------------------------------------
# Kernel side (stdlib only at import time: this runs before ipykernel starts)
# ---------------------------------------------------------------------------


class _BlockReference:
    """Meta-path finder: importing ``grader.reference`` raises ImportError(BLOCK_MESSAGE)."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname == BLOCKED or fullname.startswith(BLOCKED + "."):
            raise ImportError(f"{fullname}: {BLOCK_MESSAGE}", name=fullname)
        return None

    def invalidate_caches(self) -> None:  # importlib calls this on every finder
        pass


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


class _Capture:
    """Writes numbered JSON records into the capture folder."""

    def __init__(self, folder: str):
        self.folder = folder
        self.n = 0

    def write(self, kind: str, record: dict) -> None:
        import json

        self.n += 1
        path = os.path.join(self.folder, f"{kind}-{os.getpid()}-{self.n:04d}.json")
        tmp = path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(record, f)
        os.replace(tmp, path)


MAX_POINTS = 2_000_000  # per line: a capture must not exhaust the kernel's memory


def _series(values):
    import numpy as np

    try:
        a = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError):
        return None
    return a[:MAX_POINTS].tolist()


def _figure_record(fig, fname) -> dict:
    import hashlib
    import time

    target = None
    if isinstance(fname, (str, bytes, os.PathLike)):
        target = os.path.abspath(os.fsdecode(fname))
    elif isinstance(getattr(fname, "name", None), str):
        target = os.path.abspath(fname.name)
    digest = None
    if target and os.path.isfile(target):
        with open(target, "rb") as f:
            digest = hashlib.sha256(f.read()).hexdigest()
    axes = []
    for ax in fig.axes:
        lines = []
        for line in ax.get_lines():
            lines.append({
                "gid": line.get_gid(), "label": str(line.get_label()),
                "x": _series(line.get_xdata(orig=True)), "y": _series(line.get_ydata(orig=True)),
            })
        axes.append({"xscale": ax.get_xscale(), "yscale": ax.get_yscale(), "lines": lines})
    return {"path": target, "time": time.time(), "sha256": digest, "axes": axes}


def _hook_matplotlib(capture: _Capture):
    def hook(mod) -> None:
        import functools

        Figure = mod.Figure
        original = Figure.savefig

        @functools.wraps(original)  # pyplot checks the qualname when it wraps savefig
        def savefig(self, fname, *args, **kwargs):
            out = original(self, fname, *args, **kwargs)
            try:
                capture.write("savefig", _figure_record(self, fname))
            except Exception:
                pass
            return out

        Figure.savefig = savefig
    return hook


def _hook_metrics(capture: _Capture):
    def hook(mod) -> None:
        import functools

        original = getattr(mod, "log_row", None)
        if original is None:
            return

        @functools.wraps(original)
        def log_row(*args, **kwargs):
            row = original(*args, **kwargs)
            try:
                import time

                safe = {str(k): (v if isinstance(v, (str, int, float, bool, type(None))) else str(v))
                        for k, v in dict(row).items()} if row is not None else None
                capture.write("metrics", {"time": time.time(), "row": safe,
                                          "kwargs": {k: str(v) for k, v in kwargs.items()}})
            except Exception:
                pass
            return row

        mod.log_row = log_row
    return hook


# -- record attempts to write outside the grading folder -------------------------

_WRITE_EVENTS = frozenset({"open", "os.remove", "os.rename", "os.mkdir", "os.rmdir",
                           "shutil.rmtree", "os.truncate", "os.chmod", "os.utime",
                           "os.link", "os.symlink", "shutil.copyfile", "shutil.move"})
_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC
_HARMLESS = ("/dev/null", "/dev/tty", "/dev/stdout", "/dev/stderr", "/dev/urandom")
MAX_OUTSIDE = 20


def _audit_outside_writes(capture: _Capture, writable: list[str]) -> None:
    """An audit hook recording the first paths outside ``writable`` opened for writing.

    With the read-only file system these writes fail anyway; the record says who tried
    (also when the student's code swallows the OSError), and it is the only detector
    where namespaces are unavailable. Kernel-side, so informative, never trusted.
    """
    roots = tuple(os.path.realpath(w).rstrip(os.sep) + os.sep for w in writable)
    seen: list[str] = []
    busy = [False]

    def hook(event, args):
        if event not in _WRITE_EVENTS or busy[0] or len(seen) >= MAX_OUTSIDE:
            return
        try:
            if event == "open":
                path, mode, flags = args
                write = (isinstance(mode, str) and any(c in mode for c in "wax+")) or \
                        (isinstance(flags, int) and bool(flags & _WRITE_FLAGS))
                paths = [path] if write else []
            elif event in ("os.rename", "shutil.move"):
                paths = list(args[:2])            # moving a file out of a folder changes it too
            elif event in ("shutil.copyfile", "os.link", "os.symlink"):
                paths = [args[1]]
            else:
                paths = [args[0]]
            busy[0] = True
            for path in paths:
                if not isinstance(path, (str, bytes, os.PathLike)):
                    continue  # an fd
                real = os.path.realpath(os.fsdecode(path))
                if real.startswith(roots) or real + os.sep in roots or real in _HARMLESS or \
                        real.startswith("/proc/") or real in seen:
                    continue
                seen.append(real)
                import time

                capture.write("outside", {"time": time.time(), "event": event, "path": real})
        except Exception:
            pass
        finally:
            busy[0] = False

    sys.addaudithook(hook)


# -- read-only file system via Linux namespaces --------------------------------

_MS_RDONLY, _MS_NOSUID, _MS_NODEV, _MS_NOEXEC = 1, 2, 4, 8
_MS_REMOUNT, _MS_BIND, _MS_REC, _MS_PRIVATE = 32, 4096, 16384, 1 << 18
_MS_NOATIME, _MS_NODIRATIME, _MS_RELATIME = 1024, 2048, 1 << 21
_ST_TO_MS = ((2, _MS_NOSUID), (4, _MS_NODEV), (8, _MS_NOEXEC), (1024, _MS_NOATIME),
             (2048, _MS_NODIRATIME), (4096, _MS_RELATIME))
_CLONE_NEWNS, _CLONE_NEWUSER = 0x00020000, 0x10000000
_SKIP_MOUNTS = ("/proc", "/sys")  # kernel interfaces, not storage
# Secrets of the grading account the kernel has no business reading (student code can put
# anything it reads into an error message, which ends up on its feedback page): hidden
# under an empty read-only tmpfs (folders) or /dev/null (files) in the kernel's namespace.
HIDDEN_IN_HOME = (".ssh", ".gnupg", ".aws", ".azure", ".kube", ".docker", ".netrc",
                  ".git-credentials", ".pypirc", ".password-store", ".config/gh",
                  ".config/gcloud", ".local/share/keyrings", ".jupyter")
HIDDEN_ABSOLUTE = ("/etc/shadow", "/etc/gshadow", "/etc/sudoers", "/etc/ssh")


def hidden_paths() -> list[str]:
    home = os.path.expanduser("~")
    out = [os.path.join(home, h) for h in HIDDEN_IN_HOME] if home not in ("", "/") else []
    return [p for p in out + list(HIDDEN_ABSOLUTE) if os.path.lexists(p)]


def _mount_points() -> list[str]:
    out = []
    with open("/proc/self/mountinfo") as f:
        for line in f:
            mp = line.split()[4]
            out.append(mp.encode().decode("unicode_escape"))  # \040 → space
    return out


def _readonly_filesystem(writable: list[str]) -> str:
    """Enter new user + mount namespaces; remount everything read-only but ``writable``;
    hide :func:`hidden_paths`.

    Returns a one-line status. Must run while the process is single-threaded.
    """
    import ctypes

    if not sys.platform.startswith("linux"):
        return "unavailable: not Linux"
    libc = ctypes.CDLL(None, use_errno=True)
    libc.mount.argtypes = (ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_ulong,
                           ctypes.c_char_p)
    uid, gid = os.getuid(), os.getgid()
    if libc.unshare(_CLONE_NEWUSER | _CLONE_NEWNS) != 0:
        return f"unavailable: unshare failed ({os.strerror(ctypes.get_errno())})"
    try:
        with open("/proc/self/setgroups", "w") as f:
            f.write("deny")
        with open("/proc/self/uid_map", "w") as f:
            f.write(f"{uid} {uid} 1")
        with open("/proc/self/gid_map", "w") as f:
            f.write(f"{gid} {gid} 1")
    except OSError as exc:
        return f"unavailable: id maps ({exc})"

    def mount(src, dst, flags, fstype=None, data=None) -> int:
        r = libc.mount(src and src.encode(), dst.encode(), fstype and fstype.encode(), flags,
                       data and data.encode())
        return 0 if r == 0 else ctypes.get_errno()

    hide = hidden_paths()

    if (e := mount(None, "/", _MS_REC | _MS_PRIVATE)) != 0:
        return f"unavailable: make-private failed ({os.strerror(e)})"
    keep = [os.path.realpath(p) for p in writable]
    for p in keep:
        if (e := mount(p, p, _MS_BIND | _MS_REC)) != 0:
            return f"unavailable: bind {p} failed ({os.strerror(e)})"
    failed = []
    for mp in _mount_points():
        if any(mp == k or mp.startswith(k.rstrip("/") + "/") for k in keep):
            continue
        if any(mp == s or mp.startswith(s + "/") for s in _SKIP_MOUNTS):
            continue
        try:
            st = os.statvfs(mp).f_flag
        except OSError:
            continue
        flags = _MS_REMOUNT | _MS_BIND | _MS_RDONLY
        for st_bit, ms_bit in _ST_TO_MS:
            if st & st_bit:
                flags |= ms_bit
        if mount(None, mp, flags) != 0:
            failed.append(mp)
    for p in hide:
        if os.path.isdir(p) and not os.path.islink(p):
            e = mount("tmpfs", p, _MS_RDONLY | _MS_NOSUID | _MS_NODEV | _MS_NOEXEC, "tmpfs", "size=4k")
        else:
            e = mount("/dev/null", os.path.realpath(p), _MS_BIND)
        if e != 0:
            failed.append(f"{p} (not hidden)")
    if failed:
        return "partial: read-only except the grading folder; still writable: " + ", ".join(failed)
    return "read-only except the grading folder"


def _set_limits(memory_mb: int, cpu_s: int) -> None:
    import resource

    # no core dumps; no single file over 1 GiB (CPython ignores SIGXFSZ: the write fails)
    limits = [(resource.RLIMIT_CORE, 0), (resource.RLIMIT_FSIZE, 1 << 30)]
    if memory_mb > 0:
        limits.append((resource.RLIMIT_AS, memory_mb * 1024 * 1024))
    if cpu_s > 0:
        limits.append((resource.RLIMIT_CPU, cpu_s))
    for which, value in limits:
        try:
            soft, hard = resource.getrlimit(which)
            if hard != resource.RLIM_INFINITY:
                value = min(value, hard)
            resource.setrlimit(which, (value, hard if which != resource.RLIMIT_CORE else value))
        except (ValueError, OSError):
            pass


def kernel_argv(cmd: list[str], *, capture: str, writable: list[str], memory_mb: int,
                cpu_s: int, readonly_fs: bool) -> list[str]:
    """Wrap a kernelspec command ``[python, -m, ipykernel_launcher, ...]`` with the boot."""
    opts = ["--capture", capture, "--memory-mb", str(memory_mb), "--cpu-s", str(cpu_s)]
    for w in writable:
        opts += ["--writable", w]
    if readonly_fs:
        opts.append("--readonly-fs")
    return [cmd[0], "-m", "grader.sandbox", *opts, "--", *cmd[1:]]


def boot(argv: list[str]) -> None:
    """Apply limits, sandbox and hooks, then run the kernel (``-m module args`` after ``--``)."""
    import json
    import runpy

    split = argv.index("--")
    opts, rest = argv[:split], argv[split + 1:]
    capture_dir, writable, memory_mb, cpu_s, ro = "", [], 0, 0, False
    i = 0
    while i < len(opts):
        key = opts[i]
        if key == "--readonly-fs":
            ro, i = True, i + 1
            continue
        val = opts[i + 1]
        if key == "--capture":
            capture_dir = val
        elif key == "--writable":
            writable.append(val)
        elif key == "--memory-mb":
            memory_mb = int(val)
        elif key == "--cpu-s":
            cpu_s = int(val)
        i += 2
    fs = _readonly_filesystem(writable) if ro else "off"
    _set_limits(memory_mb, cpu_s)

    sys.modules.pop(BLOCKED, None)
    capture = _Capture(capture_dir)
    sys.meta_path.insert(0, _BlockReference())
    sys.meta_path.insert(1, _PostImport({
        "matplotlib.figure": _hook_matplotlib(capture),
        "day4.metrics": _hook_metrics(capture),
    }))
    with open(os.path.join(capture_dir, STATUS_FILE), "w") as f:
        json.dump({"fs": fs, "pid": os.getpid()}, f)
    _audit_outside_writes(capture, writable)

    if rest[:1] != ["-m"] or len(rest) < 2:
        raise SystemExit("grader.sandbox: expected `-- -m module [args]`")
    sys.argv = [rest[1], *rest[2:]]
    if sys.path and sys.path[0] in ("", os.getcwd()):
        sys.path.pop(0)  # as ipykernel_launcher does: the cwd is not a package source
    runpy.run_module(rest[1], run_name="__main__", alter_sys=True)


# ---------------------------------------------------------------------------
# Grader side: static scan for the reference, changes outside the folder
# ---------------------------------------------------------------------------


def scan_reference_use(sources: list[tuple[int, str]]) -> list[dict]:
    """Find every use of ``grader.reference`` in code cells ``[(cell_index, source)]``.

    Returns ``[{"cell", "line", "what", "function"}]``; ``function`` is the enclosing
    top-level ``def``/``class`` (None at cell level). Looks at code, not comments or
    docstrings: imports of the module, ``grader.reference`` attribute chains, strings naming
    it or its file given to a call (``importlib``, ``__import__``, ``open``, ``exec`` …), and
    every name bound from any of these — followed to a fixed point, so
    ``R = load(spec)`` after ``spec = ...("grader.reference")`` taints ``R``, and a helper
    function using ``R`` taints the functions calling the helper. Cells that do not parse
    are scanned as text.
    """
    import ast
    import re

    path_re = re.compile(r"grader[/\\]reference(\.py)?")
    quiet_calls = {"print", "display", "Markdown", "HTML", "warn"}

    def is_ref(mod, names=()) -> bool:
        return isinstance(mod, str) and (mod == BLOCKED or mod.startswith(BLOCKED + ".") or
                                         (mod == "grader" and "reference" in names))

    def text_of(node) -> str:
        try:
            return ast.unparse(node)
        except Exception:
            return type(node).__name__

    parsed = []
    for idx, src in sources:
        try:
            tree = ast.parse(_strip_magics(src))
        except (SyntaxError, ValueError):
            tree = None
        parsed.append((idx, tree, src))

    def locals_of(top) -> set[str]:
        """Names local to a top-level def (parameters, assignments): they shadow globals."""
        if not isinstance(top, (ast.FunctionDef, ast.AsyncFunctionDef)):
            return set()
        a = top.args
        names = {x.arg for x in a.posonlyargs + a.args + a.kwonlyargs}
        names |= {x.arg for x in (a.vararg, a.kwarg) if x is not None}
        declared = {n for g in ast.walk(top) if isinstance(g, (ast.Global, ast.Nonlocal)) for n in g.names}
        for n in ast.walk(top):
            if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
                names.add(n.id)
        return names - declared

    def node_hits(top, mod_aliases: set[str], fn_taint: set[str]) -> list:
        """(node, what) for every reference use inside the top-level statement ``top``."""
        local = locals_of(top)
        is_def = isinstance(top, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
        docstrings = {id(n.value) for n in ast.walk(top)
                      if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)}
        call_strings = set()
        for n in ast.walk(top):
            if isinstance(n, ast.Call):
                name = n.func.id if isinstance(n.func, ast.Name) else getattr(n.func, "attr", "")
                if name not in quiet_calls:
                    for a in list(n.args) + [k.value for k in n.keywords]:
                        for m in ast.walk(a):
                            call_strings.add(id(m))
            elif isinstance(n, (ast.Assign, ast.AnnAssign)) and n.value is not None:
                for m in ast.walk(n.value):
                    call_strings.add(id(m))   # a path or module name kept for later use
        out = []
        for node in ast.walk(top):
            what = None
            if isinstance(node, ast.Import) and any(is_ref(a.name) for a in node.names):
                what = text_of(node)
            elif isinstance(node, ast.ImportFrom) and is_ref(node.module, [a.name for a in node.names]):
                what = text_of(node)
            elif isinstance(node, ast.Attribute) and node.attr == "reference" and \
                    text_of(node.value).split(".")[-1] == "grader":
                what = text_of(node)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load) and node.id not in local:
                if node.id in mod_aliases:
                    what = node.id
                elif is_def and node.id in fn_taint and node.id != getattr(top, "name", None):
                    what = f"{node.id}(), which uses it"
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and \
                    id(node) not in docstrings and id(node) in call_strings and \
                    (BLOCKED in node.value or path_re.search(node.value)):
                what = repr(node.value)[:120]
            if what:
                out.append((node, what))
        return out

    def bound_names(top) -> set[str]:
        names = set()
        for n in ast.walk(top):
            if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
                names.add(n.id)
            elif isinstance(n, ast.alias):
                names.add(n.asname or n.name.split(".")[0])
        return names

    # Fixed point: names bound at cell level from a reference use hold the reference too
    # (`_spec = ...("grader.reference")`, `R = module_from_spec(_spec)`); functions using
    # any of them are tainted, and so are functions calling a tainted function.
    mod_aliases: set[str] = set()
    fn_taint: set[str] = set()
    changed = True
    while changed:
        changed = False
        for _, tree, _ in parsed:
            for top in tree.body if tree is not None else ():
                if not node_hits(top, mod_aliases, fn_taint):
                    continue
                if isinstance(top, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    if top.name not in fn_taint:
                        fn_taint.add(top.name)
                        changed = True
                else:
                    new = bound_names(top) - mod_aliases - {"grader"}
                    if new:
                        mod_aliases |= new
                        changed = True

    hits: list[dict] = []
    for idx, tree, src in parsed:
        if tree is None:
            for n, line in enumerate(src.splitlines(), 1):
                code = line.split("#", 1)[0]
                if re.search(r"grader\s*\.\s*reference|from\s+grader\s+import\s+.*\breference\b", code):
                    hits.append({"cell": idx, "line": n, "what": code.strip()[:120], "function": None})
            continue
        for top in tree.body:
            fname = top.name if isinstance(top, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) else None
            for node, what in node_hits(top, mod_aliases, fn_taint):
                hits.append({"cell": idx, "line": getattr(node, "lineno", 0), "what": what,
                             "function": fname})
    seen, out = set(), []
    for h in hits:
        key = (h["cell"], h["line"], h["function"])
        if key not in seen:
            seen.add(key)
            out.append(h)
    return out


def _strip_magics(src: str) -> str:
    """IPython ``%magic`` / ``!shell`` lines become ``pass`` so the cell still parses."""
    lines = []
    for line in src.splitlines():
        s = line.lstrip()
        lines.append(line[: len(line) - len(s)] + "pass" if s.startswith(("%", "!")) else line)
    return "\n".join(lines)


def snapshot(root) -> dict[str, tuple[int, int]]:
    """``{relative path: (size, mtime_ns)}`` of every file under ``root`` (bounded)."""
    from pathlib import Path

    root = Path(root)
    out: dict[str, tuple[int, int]] = {}
    if not root.is_dir():
        return out
    for n, p in enumerate(root.rglob("*")):
        if n > 20000:
            break
        try:
            if p.is_file() and not p.is_symlink():
                st = p.stat()
                out[str(p.relative_to(root))] = (st.st_size, st.st_mtime_ns)
        except OSError:
            continue
    return out


def changed_files(before: dict, after: dict) -> list[str]:
    """Files created, modified or deleted between two snapshots, as ``+ a``/``~ b``/``- c``."""
    out = [f"+ {p}" for p in after if p not in before]
    out += [f"~ {p}" for p in after if p in before and after[p] != before[p]]
    out += [f"- {p}" for p in before if p not in after]
    return sorted(out)


if __name__ == "__main__":
    boot(sys.argv[1:])
