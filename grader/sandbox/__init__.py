"""The grading kernel's sandbox: a launcher the kernel cannot undo (:mod:`.launcher`), its
seccomp filter (:mod:`.seccomp`), what the kernel may see (:mod:`.policy`) and the static
checks on submitted code (:mod:`.scan`)."""


import functools


@functools.cache
def self_test() -> tuple[bool, str]:
    """Start the launcher once around a no-op; ``(True, steps)`` or ``(False, the reason)``."""
    import shutil
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from . import policy

    layout = policy.Layout(Path(tempfile.mkdtemp(prefix="day4-sandbox-test-")))
    try:
        layout.make()
        cfg = policy.write_config(layout, env={"PATH": "/usr/bin:/bin"}, limits={}, tmp_mb=16,
                                  attempt=0)
        cfg_data = __import__("json").loads(cfg.read_text())
        cfg_data["chown"] = []
        cfg.write_text(__import__("json").dumps(cfg_data))
        try:
            p = subprocess.run([sys.executable, "-I", "-m", "grader.sandbox.launcher", str(cfg), "--",
                                sys.executable, "-I", "-c", "pass"], capture_output=True, timeout=60,
                               cwd=str(layout.launch))
        except (OSError, subprocess.SubprocessError) as exc:
            return False, f"the sandbox launcher could not run ({exc})"
        status = policy.read_status(layout.launch / "status-0.jsonl")
        if p.returncode == 0 and status.get("ok"):
            return True, "; ".join(status.get("steps", []))
        return False, str(status.get("error") or p.stderr.decode(errors="replace")[-300:] or
                          f"exit status {p.returncode}")
    finally:
        shutil.rmtree(layout.root, ignore_errors=True)
