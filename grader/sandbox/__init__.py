"""The grading kernel's sandbox: a launcher the kernel cannot undo (:mod:`.launcher`), its
seccomp filter (:mod:`.seccomp`), its life from start to clean-up (:mod:`.box`), its control
group (:mod:`.cgroup`), what the kernel may see (:mod:`.policy`) and the static checks on
submitted code (:mod:`.scan`).

Tiers (:func:`choose_tier`): ``full`` — namespaces — where the OS allows them; ``container``
where it does not but the grader is root (e.g. Docker's default profile, as on Gradescope);
otherwise the grader refuses. ``none`` only by the instructor's explicit ``--no-sandbox``.
``$DAY4_SANDBOX_TIER`` (``full`` or ``container``) asks for one tier and refuses without it.

Choosing costs ~1 ms where namespaces are refused (as in Docker's default profile, where
Gradescope starts a fresh grader for every submission): a forked child's ``unshare`` answers
EPERM, and the full tier's self-test (a launcher and an interpreter, ~0.3 s) is not run. The
container tier has no self-test of its own: each kernel's real start is one — its launcher
reports every step, and a refused step is a refused sandbox before any student code runs.
"""


import functools
import os

TIER_ENV = "DAY4_SANDBOX_TIER"


@functools.cache
def self_test(tier: str = "full") -> tuple[bool, str]:
    """Start the launcher once around a no-op; ``(True, steps)`` or ``(False, the reason)``."""
    import json
    import shutil
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from . import policy
    from .launcher import command

    layout = policy.Layout(Path(tempfile.mkdtemp(prefix="day4-sandbox-test-")))
    try:
        layout.make()
        if tier == "container":
            if os.geteuid() != 0:
                return False, "the container tier needs root"
            for d in policy.AREA_DIRS:
                (layout.area / d).mkdir(parents=True, exist_ok=True)
                os.lchown(layout.area / d, layout.uid, layout.uid)
            os.chmod(layout.area, 0o711)
            os.chmod(layout.root, 0o711)
        cfg = policy.write_config(layout, env={"PATH": "/usr/bin:/bin"}, limits={}, tmp_mb=16,
                                  attempt=0, tier=tier, area_mb=4)
        cfg_data = json.loads(cfg.read_text())
        cfg_data["chown"] = []
        cfg_data["kernel_log"] = "inherit"   # its own no-op: its error, if any, is the reason
        cfg.write_text(json.dumps(cfg_data))
        try:
            p = subprocess.run(command(str(cfg), [sys.executable, "-I", "-c", "pass"]),
                               capture_output=True, timeout=60, cwd=str(layout.launch))
        except (OSError, subprocess.SubprocessError) as exc:
            return False, f"the sandbox launcher could not run ({exc})"
        status = policy.read_status(layout.launch / "status-0.jsonl")
        if p.returncode == 0 and status.get("ok"):
            return True, "; ".join(status.get("steps", []))
        if status.get("ok"):
            return False, ("the sandbox was made, but the interpreter could not run inside it "
                           f"(exit status {p.returncode}): "
                           + (p.stderr.decode(errors="replace").strip()[-300:] or "no message"))
        return False, str(status.get("error") or p.stderr.decode(errors="replace")[-300:] or
                          f"exit status {p.returncode}")
    finally:
        shutil.rmtree(layout.root, ignore_errors=True)


@functools.cache
def namespaces_refused() -> str:
    """Why this machine refuses the full tier's namespaces ("" when ``unshare`` works): a
    forked child calls it and exits with the errno, nothing else (~1 ms)."""
    import errno

    from .launcher import (CLONE_NEWIPC, CLONE_NEWNET, CLONE_NEWNS, CLONE_NEWPID, CLONE_NEWUSER,
                           CLONE_NEWUTS, _libc)

    flags = CLONE_NEWNS | CLONE_NEWPID | CLONE_NEWNET | CLONE_NEWIPC | CLONE_NEWUTS
    if os.geteuid() != 0:
        flags |= CLONE_NEWUSER
    pid = os.fork()
    if pid == 0:
        code = 0
        try:
            if _libc.unshare(flags) != 0:
                code = min(max(1, __import__("ctypes").get_errno()), 255)
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    if code == 0:
        return ""
    name = errno.errorcode.get(code, str(code))
    return f"namespaces unavailable: unshare: {name} ({os.strerror(code)})"


@functools.cache
def choose_tier() -> tuple[str | None, str]:
    """``(tier, what it does)`` for this machine, or ``(None, why every tier is refused)``."""
    from .box import grader_secrets, secrets_readable_by_other_uids, unreachable_runtime

    wanted = os.environ.get(TIER_ENV, "").strip()
    if wanted and wanted not in ("full", "container"):
        return None, f"${TIER_ENV}={wanted!r}: not a tier (full or container)"
    reasons = []
    if wanted in ("", "full"):
        refused = namespaces_refused()
        ok, why = (False, refused) if refused else self_test("full")
        if ok:
            return "full", why
        reasons.append(f"full tier: {why}")
    if wanted in ("", "container"):
        if os.geteuid() != 0:
            reasons.append("container tier: needs a root grader (it gives the kernel a fresh uid)")
        else:
            readable = secrets_readable_by_other_uids(grader_secrets())
            missing = unreachable_runtime()
            if missing:
                reasons.append("container tier: the kernel's uid cannot reach "
                               + ", ".join(missing[:3]) + " (a folder above it is not "
                               "traversable by other users)")
            elif readable:
                reasons.append("container tier: without mount namespaces only file permissions hide "
                               "the grader from the kernel, and another uid could read "
                               + ", ".join(readable[:3]) + " (make the grader, the secret and the "
                               "solutions readable by root only)")
            else:   # each kernel's start is the test (its launcher reports every step)
                return "container", ("container tier: a fresh uid, no capabilities, no_new_privs, "
                                     "seccomp; every step checked as each kernel starts")
    return None, "; ".join(reasons)
