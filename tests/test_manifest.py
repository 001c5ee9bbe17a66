"""environment.toml is the one source of the environment: pyproject, the venv and the lock agree."""
from __future__ import annotations

import importlib.metadata
import importlib.util
import platform
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from day4 import manifest

REPO = Path(__file__).resolve().parent.parent


def _load_bootstrap():
    spec = importlib.util.spec_from_file_location("day4_bootstrap", REPO / "tools" / "bootstrap.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


bootstrap = _load_bootstrap()


def _toml(name: str) -> dict:
    with open(REPO / name, "rb") as f:
        return tomllib.load(f)


MAN = _toml("environment.toml")
PYPROJECT = _toml("pyproject.toml")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _req(line: str) -> tuple[str, str]:
    name, version = line.split("==")
    return _norm(name.strip()), version.strip()


@pytest.fixture
def fresh_manifest_cache():
    """Clear the manifest cache before and after: a test may point DAY4_MANIFEST elsewhere."""
    manifest.load.cache_clear()
    yield
    manifest.load.cache_clear()


# --- pyproject.toml mirrors the manifest ------------------------------------------

def test_pyproject_dependencies_are_the_runtime_pins():
    deps = dict(_req(d) for d in PYPROJECT["project"]["dependencies"])
    want = {_norm(k): v for k, v in MAN["packages"]["runtime"].items()}
    assert deps == want


def test_pyproject_extras_are_the_other_groups():
    extras = PYPROJECT["project"]["optional-dependencies"]
    groups = {g for g in MAN["packages"] if g != "runtime"}
    assert set(extras) == groups
    for g in groups:
        assert dict(_req(d) for d in extras[g]) == {_norm(k): v for k, v in MAN["packages"][g].items()}


def test_pyproject_python_and_package():
    proj = PYPROJECT["project"]
    assert proj["name"] == "day4-dynamics"
    assert proj["requires-python"] == MAN["python"]["requires"]
    assert "grader" in PYPROJECT["tool"]["setuptools"]["packages"]["find"]["include"]
    # pytest alone runs tests/ only; the notebooks are run by `make test` explicitly
    assert PYPROJECT["tool"]["pytest"]["ini_options"]["testpaths"] == ["tests"]


def test_running_python_satisfies_the_manifest():
    assert bootstrap.satisfies(platform.python_version(), MAN["python"]["requires"])


# --- the installed environment -------------------------------------------------------

@pytest.mark.parametrize("name,version", sorted(manifest.pins().items()))
def test_installed_version_equals_pin(name, version):
    try:
        have = importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        pytest.fail(f"{name} is pinned to {version} but not installed: run `make venv`")
    assert have == version, f"{name} {have} installed, environment.toml pins {version}: run `make venv`"


def test_every_locked_version_supports_the_oldest_python_the_manifest_allows():
    """A locked release that needs a newer Python than ``[python] requires`` admits breaks
    `make venv` there (soupsieve 4.1.4 needs 3.11.5: Debian 12's python3 is 3.11.2).
    Read from the installed packages' own metadata (their Requires-Python)."""
    from packaging.specifiers import SpecifierSet

    oldest = re.search(r">=\s*([0-9.]+)", MAN["python"]["requires"]).group(1)
    oldest = ".".join((oldest.split(".") + ["0", "0"])[:3])
    bad = []
    for name, version in MAN["lock"].items():
        try:
            meta = importlib.metadata.metadata(name)
        except importlib.metadata.PackageNotFoundError:
            continue   # locked but not in this venv: nothing to read
        needs = meta.get("Requires-Python")
        if meta["Version"] == version and needs and oldest not in SpecifierSet(needs):
            bad.append(f"{name} {version} needs Python {needs}")
    assert not bad, f"the lock does not install on Python {oldest}: {bad}"


def test_lock_contains_every_pin_at_its_version():
    lock = {_norm(k): v for k, v in MAN["lock"].items()}
    for name, version in manifest.pins().items():
        assert lock.get(_norm(name)) == version, f"[lock] {name}: {lock.get(_norm(name))} vs pin {version}"
    assert "day4-dynamics" not in lock and "pip" not in lock
    assert "setuptools" in lock  # builds the editable install without build isolation


def test_lock_is_the_generated_last_section():
    text = (REPO / "environment.toml").read_text(encoding="utf-8")
    marker = text.index("\n" + bootstrap.LOCK_MARKER) + 1
    tail = text[marker:].splitlines()
    assert tail[0].startswith(bootstrap.LOCK_MARKER) and "make lock" in tail[0]
    assert "[lock]" in tail
    after = tail[tail.index("[lock]") + 1:]
    assert after and all(re.fullmatch(r'[a-z0-9-]+ = "[^"]+"', ln) for ln in after)


# --- tools/bootstrap.py (pure functions; the venv itself is built by `make venv`) ----

def test_render_lock_keeps_everything_above_byte_identical():
    text = (REPO / "environment.toml").read_text(encoding="utf-8")
    head = text[: text.index("\n" + bootstrap.LOCK_MARKER) + 1]
    new = bootstrap.render_lock(text, {"numpy": "9.9.9", "zzz-pkg": "1.0"}, note="test")
    assert new.startswith(head)
    assert tomllib.loads(new)["lock"] == {"numpy": "9.9.9", "zzz-pkg": "1.0"}
    assert bootstrap.render_lock(new, {"numpy": "9.9.9", "zzz-pkg": "1.0"}, note="test") == new
    # first generation: appended after one blank line, original text untouched
    fresh = bootstrap.render_lock(head.rstrip("\n") + "\n", {"a": "1"})
    assert fresh.startswith(head.rstrip("\n") + "\n\n" + bootstrap.LOCK_MARKER)


def test_render_lock_refuses_a_hand_written_lock():
    with pytest.raises(bootstrap.BootstrapError, match="marker"):
        bootstrap.render_lock('[python]\nrequires = ">=3.11"\n\n[lock]\na = "1"\n', {"a": "2"})


@pytest.mark.parametrize("version,ok", [
    ("3.11.7", True), ("3.13.0", True), ("3.10.12", False), ("3.14.0", False), ("3.14.1", False),
])
def test_python_requirement(version, ok):
    assert bootstrap.satisfies(version, ">=3.11,<3.14") is ok
    if not ok:
        with pytest.raises(bootstrap.BootstrapError, match="requires"):
            bootstrap.check_python({"python": {"requires": ">=3.11,<3.14"}}, version)


def test_bootstrap_rejects_a_range_pin():
    with pytest.raises(bootstrap.BootstrapError, match="exact"):
        bootstrap.pins({"packages": {"runtime": {"numpy": ">=2"}}})


# --- lab constants -----------------------------------------------------------------

def test_lab_constants_present_with_shapes():
    lab = manifest.lab()
    for vec in (lab.q_home, lab.kp, lab.kd):
        assert vec.shape == (7,) and vec.dtype == float
    assert np.all(lab.kp > 0) and np.all(lab.kd > 0)
    assert lab.timestep > 0 and lab.duration > 0
    assert lab.n_steps == 2500
    assert len(lab.push_window) == 2 and lab.push_window[0] < lab.push_window[1] <= lab.duration
    assert len(lab.steady_window) == 2 and lab.steady_window[0] < lab.steady_window[1] <= lab.duration
    assert lab.error_joints and all(0 <= j < 7 for j in lab.error_joints)
    assert lab.push_force > 0
    assert lab.payload_mass > 0 and lab.payload_offset > 0 and lab.payload_radius > 0


def test_computed_torque_constants_and_thresholds():
    ct = manifest.computed_torque()
    assert ct.torque_limit.shape == (7,) and np.all(ct.torque_limit > 0)
    assert ct.amplitude > 0 and ct.frequency > 0 and 0 < ct.settle_time < ct.duration
    assert 0 < ct.mass_error < 1
    th = manifest.thresholds()
    for key in ("gc_steady_max", "nogc_steady_min", "payload_improvement_min",
                "ct_improvement_min", "rtol", "atol", "traj_rtol", "metric_rtol"):
        assert key in th and th[key] > 0, key
    assert th["gc_steady_max"] < th["nogc_steady_min"]


def test_model_section():
    sec = manifest.model_section()
    assert sec["arm_dof"] == 7 and sec["scene"] == "scene.xml"
    assert set(sec["sha256"]) >= {"scene.xml", "panda.xml"}
    assert all(re.fullmatch(r"[0-9a-f]{64}", h) for h in sec["sha256"].values())


# --- drift -------------------------------------------------------------------------

def test_mujoco_drift_none_with_the_pinned_version(fresh_manifest_cache):
    assert manifest.mujoco_drift() is None


def test_mujoco_drift_message_when_the_pin_changes(tmp_path, monkeypatch, fresh_manifest_cache):
    import mujoco

    text = (REPO / "environment.toml").read_text(encoding="utf-8")
    edited, n = re.subn(r'(?m)^mujoco = "[^"]+"', 'mujoco = "0.0.1"', text, count=1)
    assert n == 1
    fake = tmp_path / "environment.toml"
    fake.write_text(edited, encoding="utf-8")
    monkeypatch.setenv(manifest.MANIFEST_ENV, str(fake))
    manifest.load.cache_clear()
    msg = manifest.mujoco_drift()
    assert msg is not None and "0.0.1" in msg and mujoco.__version__ in msg


def test_warn_drift_prints_a_visible_line(capsys):
    with pytest.warns(manifest.DriftWarning):
        manifest.warn_drift("something differs")
    assert "DRIFT: something differs" in capsys.readouterr().out
