"""The Docker side of the Gradescope test: a Debian 12 image, the zip installed by its own
``setup.sh``, one fresh container per submission.

Three images, each cached while its inputs are unchanged:

* **base** ``day4-gs-base:<key>`` — ``mmdebstrap --variant=minbase`` of bookworm with Python,
  venv, pip, CA certificates, procps, libseccomp2 and unzip, ``docker import``-ed (Docker Hub
  is not reachable; Debian's mirror is). Key: the suite and package list.
* **deps** ``day4-gs-deps:<key>`` — a container of *base* into which a zip is unpacked at
  ``/autograder/source`` and whose ``setup.sh`` runs (the pins from PyPI into
  ``source/.venv``, ~90 s), committed. Key: base, ``environment.toml``, ``pyproject.toml``,
  ``tools/bootstrap.py`` and ``setup.sh`` — everything that decides the venv.
* **session** — per test run: a container of *deps* in which this run's zip replaces the
  sources (``.venv`` kept), and its ``setup.sh`` runs again (bootstrap finds the venv up to
  date), committed; removed at the end.

So ``setup.sh`` of the zip under test always runs in the image; the PyPI install itself is
reused while nothing that decides it changed. ``$DAY4_GS_FRESH=1`` rebuilds everything.
Containers run with Docker's default seccomp profile and capability set (profile
``default``, what Gradescope gives) or with the two that let namespaces work (``full``).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
import uuid
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SUITE = "bookworm"
PACKAGES = ("python3", "python3-venv", "python3-pip", "ca-certificates", "procps", "libseccomp2", "unzip")
CA_BUNDLE = "/etc/ssl/certs/ca-certificates.crt"
PROFILES = {"default": [], "full": ["--security-opt", "seccomp=unconfined", "--cap-add", "SYS_ADMIN"]}
MEMORY = "8g"          # the container's limit: above the grader's own per-kernel bound

INSTALL = r"""#!/bin/bash
# As Gradescope builds an autograder image: unpack the zip into /autograder/source, copy
# run_autograder to /autograder, run setup.sh from source/ as root.
set -euo pipefail
mkdir -p /autograder/source
cd /autograder/source
find . -mindepth 1 -maxdepth 1 ! -name .venv -exec rm -rf {} +
unzip -q -o /day4-test/autograder.zip -d /autograder/source
cp /autograder/source/run_autograder /autograder/run_autograder
chmod 755 /autograder/run_autograder
t0=$(date +%s.%N)
bash /autograder/source/setup.sh
awk "BEGIN { print \"DAY4_SETUP_SECONDS=\" $(date +%s.%N) - $t0 }"
rm -rf /day4-test
"""


class DockerError(RuntimeError):
    pass


def docker(*args: str, timeout: float = 600, check: bool = True, **kw) -> subprocess.CompletedProcess:
    try:
        p = subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout, **kw)
    except subprocess.TimeoutExpired as exc:
        raise DockerError(f"docker {' '.join(args[:3])} timed out after {timeout:.0f} s") from exc
    if check and p.returncode != 0:
        raise DockerError(f"docker {' '.join(args[:4])} failed ({p.returncode}): {(p.stderr or p.stdout)[-2000:]}")
    return p


def available(log_dir: Path) -> tuple[bool, str]:
    """Install and start Docker where that is possible (provision.sh); ``(ok, how or why not)``."""
    if os.environ.get("DAY4_GS_MODE") == "emulation":
        return False, "$DAY4_GS_MODE=emulation"
    p = subprocess.run(["bash", str(HERE / "provision.sh"), str(log_dir)], capture_output=True, text=True,
                       timeout=2400)
    if p.returncode != 0:
        return False, (p.stderr.strip().splitlines() or ["docker unavailable"])[-1]
    v = docker("version", "--format", "{{.Server.Version}}", check=False, timeout=30)
    return v.returncode == 0, f"dockerd {v.stdout.strip()}" if v.returncode == 0 else v.stderr.strip()


def _exists(tag: str) -> bool:
    return docker("image", "inspect", tag, check=False, timeout=60).returncode == 0


def _digest(*parts: bytes) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(len(part).to_bytes(8, "big") + part)
    return h.hexdigest()[:16]


def base_image(log) -> str:
    tag = f"day4-gs-base:{_digest(SUITE.encode(), ' '.join(PACKAGES).encode())}"
    if _exists(tag) and not os.environ.get("DAY4_GS_FRESH"):
        log(f"base image {tag} (cached)")
        return tag
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="day4-gs-rootfs-") as tmp:
        tar = Path(tmp) / "rootfs.tar"
        p = subprocess.run(["mmdebstrap", "--variant=minbase", "--include=" + ",".join(PACKAGES), SUITE, str(tar)],
                           capture_output=True, text=True, timeout=1800)
        if p.returncode != 0:
            raise DockerError(f"mmdebstrap failed ({p.returncode}): {p.stderr[-2000:]}")
        docker("import", "--change", "LABEL day4-gs=base", str(tar), tag, timeout=600)
    log(f"base image {tag}: mmdebstrap + import {time.monotonic() - t0:.0f} s")
    return tag


def _install(image: str, zip_path: Path, tag: str, label: str) -> float:
    """A container of ``image`` installs ``zip_path`` with its setup.sh; committed as ``tag``.
    Returns setup.sh's own seconds."""
    name = f"day4-gs-install-{uuid.uuid4().hex[:8]}"
    mounts = ["-v", f"{CA_BUNDLE}:{CA_BUNDLE}:ro"] if Path(CA_BUNDLE).is_file() else []
    docker("create", "--name", name, *mounts, image, "bash", "/day4-test/install.sh", timeout=120)
    try:
        with tempfile.TemporaryDirectory(prefix="day4-gs-in-") as tmp:
            stage = Path(tmp) / "day4-test"
            stage.mkdir()
            shutil.copy(zip_path, stage / "autograder.zip")
            (stage / "install.sh").write_text(INSTALL)
            docker("cp", str(stage), f"{name}:/", timeout=120)
        p = docker("start", "-a", name, timeout=1800, check=False)
        out = p.stdout + p.stderr
        if p.returncode != 0:
            raise DockerError(f"setup.sh failed in the image ({p.returncode}):\n{out[-3000:]}")
        secs = next((float(line.split("=", 1)[1]) for line in out.splitlines()
                     if line.startswith("DAY4_SETUP_SECONDS=")), float("nan"))
        docker("commit", "--change", f"LABEL day4-gs={label}", "--change", "WORKDIR /autograder",
               "--change", 'CMD ["/autograder/run_autograder"]', name, tag, timeout=600)
        return secs
    finally:
        docker("rm", "-f", name, check=False, timeout=120)


def deps_image(base: str, zip_path: Path, setup_sh: str, log) -> tuple[str, float | None]:
    """``(tag, setup.sh seconds when it ran the PyPI install now, else None)``."""
    base_id = docker("image", "inspect", "--format", "{{.Id}}", base, timeout=60).stdout.strip()
    key = _digest(base_id.encode(), setup_sh.encode(),
                  *((REPO / f).read_bytes() for f in ("environment.toml", "pyproject.toml", "tools/bootstrap.py")))
    tag = f"day4-gs-deps:{key}"
    if _exists(tag) and not os.environ.get("DAY4_GS_FRESH"):
        log(f"deps image {tag} (cached: setup.sh's PyPI install of the same pins)")
        return tag, None
    secs = _install(base, zip_path, tag, "deps")
    log(f"deps image {tag}: setup.sh installed the pins from PyPI in {secs:.0f} s")
    # older deps images (other pins) are not worth their gigabyte
    old = docker("images", "--filter", "label=day4-gs=deps", "--format", "{{.Repository}}:{{.Tag}}",
                 check=False, timeout=60).stdout.split()
    for t in old:
        if t != tag:
            docker("rmi", t, check=False, timeout=120)
    return tag, secs


def session_image(deps: str, zip_path: Path, log) -> tuple[str, float]:
    tag = f"day4-gs-session:{os.getpid()}-{uuid.uuid4().hex[:6]}"
    secs = _install(deps, zip_path, tag, "session")
    log(f"session image {tag}: this run's zip, setup.sh again in {secs:.1f} s")
    return tag, secs


def remove(tag: str) -> None:
    docker("rmi", "-f", tag, check=False, timeout=300)


def run_case(image: str, profile: str, stage: Path, timeout: float = 1200) -> dict:
    """One submission in a fresh container of ``image``: ``stage`` (driver.py, case.json, the
    submission) is copied to ``/day4-test`` and the driver runs as the container's PID 1."""
    name = f"day4-gs-case-{uuid.uuid4().hex[:8]}"
    docker("create", "--name", name, "--memory", MEMORY, "--memory-swap", MEMORY, *PROFILES[profile],
           "-w", "/autograder", image, "python3", "/day4-test/driver.py", "/day4-test/case.json", timeout=120)
    try:
        docker("cp", str(stage), f"{name}:/", timeout=120)
        p = docker("start", "-a", name, timeout=timeout, check=False)
        last = (p.stdout.strip().splitlines() or [""])[-1]
        try:
            return json.loads(last)
        except ValueError:
            raise DockerError(f"the driver said no result ({p.returncode}):\n{(p.stdout + p.stderr)[-3000:]}") from None
    finally:
        docker("rm", "-f", name, check=False, timeout=120)
