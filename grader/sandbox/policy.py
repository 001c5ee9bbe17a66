"""What a grading kernel sees: the launcher configuration for one submission.

Read-only: the OS (``/usr``, ``/etc``), the Python installation, the virtual environment, the
course runtime ``day4/`` and the manifest, the model assets (``$MENAGERIE_PATH`` when set) and
the compiled-model cache. Writable: the submission's work folder (its cwd and
``DAY4_OUTPUT_DIR``), its state folder (``HOME``, IPython and matplotlib settings) and its IPC
folder (the Jupyter sockets), plus a private, size-limited ``/tmp``.

Not there: the grader package (``grader/``: reference physics, checks, hidden-case code — also
masked when it is installed inside a visible tree), ``solutions/``, ``figures/``,
``metrics/``, ``tests/``, the rest of the repository, ``$HOME``, other submissions, the
grader's temporary folders.
"""
from __future__ import annotations

import json
import os
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path

from .launcher import KERNEL_UID_BASE, KERNEL_UID_SLOTS

KERNEL_ENV_PASS = ("LANG", "LC_ALL", "TZ", "MENAGERIE_PATH", "OMP_NUM_THREADS",
                   "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_CORETYPE",
                   "OPENBLAS_L2_SIZE", "SOURCE_DATE_EPOCH")


@dataclass
class Layout:
    """The folders of one submission's grading root (``root`` is private to the grader)."""

    root: Path
    uid: int = 0            # the kernel's uid when the grader runs as root (kernel_uid())

    def __post_init__(self) -> None:
        if not self.uid:
            self.uid = kernel_uid()

    @property
    def area(self) -> Path:         # the work area: a tmpfs inside the sandbox (full tier)
        return self.root / "area"

    @property
    def work(self) -> Path:
        return self.area / "work"

    @property
    def state(self) -> Path:        # HOME, IPython and matplotlib settings: fresh every start
        return self.area / "state"

    @property
    def ipc(self) -> Path:
        return self.root / "ipc"

    @property
    def launch(self) -> Path:       # the grader's own: config, status, drops; never mounted
        return self.root / "launch"

    @property
    def new_root(self) -> Path:     # where the launcher builds the kernel's root file system
        return self.root / "newroot"

    def drop(self, attempt: int) -> Path:   # where init copies one start's evidence files
        return self.launch / f"drop-{attempt}"

    def make(self) -> None:
        for p in (self.area, self.ipc, self.launch, self.new_root):
            p.mkdir(parents=True, exist_ok=True)
        os.chmod(self.launch, 0o700)


AREA_DIRS = ("work", "state", "state/ipython", "state/mpl")


def _runtime_paths() -> list[str]:
    import day4
    from day4 import manifest, model

    paths = [os.path.realpath(Path(day4.__file__).parent), str(manifest.manifest_path())]
    menagerie = os.environ.get("MENAGERIE_PATH")
    if menagerie and os.path.isdir(menagerie):
        paths.append(os.path.realpath(menagerie))
    try:
        scene = model.find_scene().path
        paths.append(os.path.realpath(scene.parent.parent))   # the Menagerie folder in use
    except Exception:  # reported by the kernel itself when it loads the model
        pass
    cache = getattr(model, "cache_dir", lambda: None)()
    if cache is not None and Path(cache).is_dir():
        paths.append(os.path.realpath(cache))
    return paths


def _grader_locations() -> list[str]:
    """Where the grader package's files are, to mask them if a visible tree contains them."""
    import grader

    return [os.path.realpath(p) for p in getattr(grader, "__path__", [])]


def _covered(path: str, roots: list[str]) -> bool:
    return any(path == r or path.startswith(r.rstrip("/") + "/") for r in roots)


def readonly_binds() -> list[str]:
    base = [p for p in ("/usr", "/etc") if os.path.isdir(p)]
    for p in (os.path.realpath(sys.base_prefix), os.path.realpath(sys.prefix)):
        if not _covered(p, base):
            base.append(p)
    for p in _runtime_paths():
        if os.path.exists(p) and not _covered(p, base):
            base.append(p)
    return base


def symlinks_on_the_way() -> list[list[str]]:
    """``[link, target]`` for every symlink on the way to the interpreter, the venv and the
    course runtime (a ``.venv`` reached through a symlink): only their real paths are bound
    into the kernel's root, so the links are made again there."""
    import day4

    out: list[list[str]] = []
    for p in (sys.executable, sys.prefix, str(Path(day4.__file__).parent)):
        path = Path(os.path.abspath(p))
        for i in range(2, len(path.parts) + 1):
            part = Path(*path.parts[:i])
            if part.is_symlink():
                entry = [str(part), os.readlink(part)]
                if entry not in out:
                    out.append(entry)
    return out


def kernel_env(layout: Layout, *, git_sha: str | None) -> dict[str, str]:
    """The kernel's whole environment: a whitelist (a grader's environment may hold tokens,
    and student code can echo anything it reads into its feedback page)."""
    env = {k: v for k, v in os.environ.items() if k in KERNEL_ENV_PASS}
    venv_bin = str(Path(sys.executable).parent)
    from day4 import manifest, model

    env.update({
        "PATH": f"{venv_bin}:/usr/local/bin:/usr/bin:/bin",
        "HOME": str(layout.state),
        "LANG": env.get("LANG", "C.UTF-8"),
        "VIRTUAL_ENV": sys.prefix,
        "TMPDIR": "/tmp",
        "MPLBACKEND": "Agg",
        "MPLCONFIGDIR": str(layout.state / "mpl"),
        "IPYTHONDIR": str(layout.state / "ipython"),
        "PYTHONDONTWRITEBYTECODE": "1",
        "PYDEVD_DISABLE_FILE_VALIDATION": "1",
        "OPENBLAS_NUM_THREADS": "1",   # threads count against RLIMIT_NPROC; 9×9 algebra needs none
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "DAY4_GRADING": "1",
        "DAY4_OUTPUT_DIR": str(layout.work),
        "DAY4_MANIFEST": str(manifest.manifest_path()),
        "DAY4_GIT_SHA": git_sha or "nogit",
    })
    env.update(model_cache_env())
    return env


def model_cache_env() -> dict[str, str]:
    """``$DAY4_MODEL_CACHE`` naming this grader's compiled-model cache (also when
    ``$XDG_CACHE_HOME`` or the default chose it), for the kernels and the warm parent."""
    from day4 import model

    cache = getattr(model, "cache_dir", lambda: None)()
    return {model.CACHE_ENV: str(cache)} if cache is not None else {}


def kernel_uid() -> int:
    """A uid that owns nothing on the host, fresh per kernel (root launches only)."""
    return KERNEL_UID_BASE + secrets.randbelow(KERNEL_UID_SLOTS)


def write_config(layout: Layout, *, env: dict[str, str], limits: dict, tmp_mb: int,
                 attempt: int, tier: str = "full", area_mb: int = 256, area_inodes: int = 16384,
                 seed: list[tuple[str, str]] = (), cgroup_procs: list[str] = (),
                 cgroup_text: str = "", collect: dict | None = None, seal_ipc: bool = False) -> Path:
    """Write the launcher's configuration for start number ``attempt``; return its path (in
    the grader-only folder). ``seed``: ``(grader file, path in the work area)`` to copy in."""
    uid = layout.uid
    ro = readonly_binds()
    hide = [g for g in _grader_locations() if _covered(g, ro)]
    conn = str(layout.ipc / f"kernel-{attempt}.json")
    drop = layout.drop(attempt)
    if tier == "full":
        drop.mkdir(mode=0o700, exist_ok=False)
    cfg = {
        "tier": tier,
        "new_root": str(layout.new_root),
        "status": str(layout.launch / f"status-{attempt}.jsonl"),
        "ro": ro,
        "rw": [str(layout.ipc)],
        "hide": hide,
        "links": symlinks_on_the_way(),
        "tmp_mb": tmp_mb,
        "area": str(layout.area), "area_mb": int(area_mb), "area_inodes": int(area_inodes),
        "area_dirs": list(AREA_DIRS), "seed": [list(x) for x in seed],
        "work": str(layout.work), "drop": str(drop) if tier == "full" else None,
        "collect": collect or {},
        "kernel_log": str(layout.state / "kernel.log"),
        "cwd": str(layout.work),
        "env": env,
        "limits": limits,
        "kernel_uid": uid,
        "kernel_gid": uid,
        "chown": [conn],
        "connection_file": conn, "ipc": str(layout.ipc), "seal_ipc": bool(seal_ipc),
        "cgroup_procs": list(cgroup_procs), "cgroup_text": cgroup_text,
    }
    if os.geteuid() == 0 and attempt == 0 and tier == "full":
        os.lchown(layout.ipc, uid, uid)   # the kernel binds its sockets there (then sealed)
    path = layout.launch / f"config-{attempt}.json"
    path.write_text(json.dumps(cfg), encoding="utf-8")
    return path


def read_events(path: Path) -> list[dict]:
    """Every record the launcher, init and the kernel wrote to a status file, in order."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    out = []
    for line in text.splitlines()[:1000]:
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def read_status(path: Path) -> dict:
    """The launcher's verdict on the sandbox: ``{"ok": bool, "steps": [...], "error": ...}``
    (the last record that has one), merged with the other events' fields."""
    events = read_events(path)
    if not path.exists():
        return {"ok": False, "error": "no launcher status (the file is missing)"}
    verdict = [e for e in events if "ok" in e]
    if not verdict:   # still starting (or killed before it could say): no refusal yet
        return {"ok": False, "pending": True, "error": "the launcher wrote no status",
                **{k: v for e in events for k, v in e.items() if k != "event"}}
    out: dict = {}
    for e in events:
        if "ok" not in e:
            out.update({k: v for k, v in e.items() if k != "event"})
            out.setdefault("events", []).append(e.get("event"))
    out.update(verdict[-1])
    return out
