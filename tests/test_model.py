"""day4.model: find the Panda (wheel or MENAGERIE_PATH), verify it, load it, say how to fix a miss."""
from __future__ import annotations

import shutil
from pathlib import Path

import mujoco
import pytest

from day4 import manifest, model

ROBOT = manifest.model_section()["robot"]
ASSET_PKG = manifest.model_section()["asset_package"]
HASHED = tuple(manifest.model_section()["sha256"])


@pytest.fixture(autouse=True)
def _no_user_menagerie(monkeypatch):
    """A user's own MENAGERIE_PATH must not change what these tests resolve."""
    monkeypatch.delenv(model.ENV_VAR, raising=False)


@pytest.fixture
def fresh_drift(monkeypatch):
    """check_drift prints each message once per process; start from none printed."""
    monkeypatch.setattr(model, "_seen", set())


@pytest.fixture(scope="module")
def wheel_robot() -> Path:
    base = model._wheel_dir()
    if base is None or not (base / ROBOT).is_dir():
        pytest.fail(f"{ASSET_PKG} is not installed: run `make venv`")
    return base / ROBOT


@pytest.fixture(scope="module")
def menagerie_copy(tmp_path_factory, wheel_robot) -> Path:
    """A copy of the wheel's robot folder laid out like a mujoco_menagerie clone (copied once)."""
    root = tmp_path_factory.mktemp("menagerie")
    shutil.copytree(wheel_robot, root / ROBOT)
    return root


def test_scene_found_from_the_wheel(wheel_robot):
    info = model.find_scene()
    assert info.source == ASSET_PKG
    assert info.path == wheel_robot / manifest.model_section()["scene"]
    assert info.mismatches == ()
    assert "sha256 ok" in model.describe(info)


def test_menagerie_path_to_a_copy_works(monkeypatch, menagerie_copy):
    monkeypatch.setenv(model.ENV_VAR, str(menagerie_copy))
    info = model.find_scene()
    assert info.source == model.ENV_VAR
    assert info.path == menagerie_copy / ROBOT / "scene.xml"
    assert info.mismatches == ()
    m = model.load_model()                      # meshes resolve from the copy too
    assert (m.nq, m.nv, m.nu) == (9, 9, 8)


def test_menagerie_path_to_an_empty_folder_says_how_to_fix(monkeypatch, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv(model.ENV_VAR, str(empty))
    with pytest.raises(model.ModelNotFoundError) as exc:
        model.find_scene()
    msg = str(exc.value)
    assert model.ENV_VAR in msg and str(empty) in msg
    assert f"contains {ROBOT}/" in msg and "unset it" in msg   # the two fixes


def test_edited_model_file_is_reported_as_drift(monkeypatch, tmp_path, wheel_robot, capsys, fresh_drift):
    clone = tmp_path / "clone"
    (clone / ROBOT).mkdir(parents=True)
    for name in HASHED:                          # hashing needs only the XML files
        shutil.copy2(wheel_robot / name, clone / ROBOT / name)
    panda = clone / ROBOT / "panda.xml"
    text = panda.read_text()
    assert "<!-- Visual meshes -->" in text
    panda.write_text(text.replace("<!-- Visual meshes -->", "<!-- Visual meshes (edited) -->", 1))
    monkeypatch.setenv(model.ENV_VAR, str(clone))

    info = model.find_scene()
    assert info.mismatches == ("panda.xml",)
    with pytest.warns(manifest.DriftWarning):
        msgs = model.check_drift(info)
    assert any("panda.xml" in m for m in msgs)
    out = capsys.readouterr().out
    assert "DRIFT" in out and "panda.xml" in out
    assert "DIFFERS (panda.xml)" in model.describe(info)


def test_missing_wheel_says_how_to_fix(monkeypatch):
    monkeypatch.setattr(model, "_wheel_dir", lambda: None)
    with pytest.raises(model.ModelNotFoundError) as exc:
        model.find_scene()
    msg = str(exc.value)
    pin = manifest.pins()[ASSET_PKG.replace("_", "-")]
    assert "make lab" in msg
    assert f"pip install {ASSET_PKG.replace('_', '-')}=={pin}" in msg
    assert model.ENV_VAR in msg


@pytest.fixture(scope="module")
def nominal() -> mujoco.MjModel:
    return model.load_model()


def test_load_model_disables_actuation_by_default(nominal):
    flag = mujoco.mjtDisableBit.mjDSBL_ACTUATION
    assert nominal.opt.disableflags & flag
    assert not model.load_model(actuation=True).opt.disableflags & flag
    assert (nominal.nq, nominal.nv, nominal.nu) == (9, 9, 8)


def test_load_model_returns_independent_copies(nominal):
    a = model.load_model()
    a.opt.timestep = 0.01
    assert model.load_model().opt.timestep == nominal.opt.timestep == manifest.lab().timestep


def _same_model(a: mujoco.MjModel, b: mujoco.MjModel) -> bool:
    import numpy as np

    arrays = [n for n in dir(a) if not n.startswith("_") and isinstance(getattr(a, n, None), np.ndarray)]
    assert len(arrays) > 100
    return all(np.array_equal(getattr(a, n), getattr(b, n)) for n in arrays) and \
        a.opt.timestep == b.opt.timestep and a.opt.disableflags == b.opt.disableflags


def test_stocked_copies_are_handed_out_once_each_and_equal_fresh_copies(monkeypatch):
    """model.stock_copies (the warm parent's, before it forks): load_model() hands out each
    stocked copy once, then copies again; a stocked copy is what a fresh copy would be."""
    monkeypatch.setattr(model, "_spares", {})
    fresh = model.load_model()
    model.stock_copies(2)
    key = next(iter(model._spares))
    stocked = list(model._spares[key])
    a, b = model.load_model(), model.load_model(actuation=True)
    assert {id(a), id(b)} == {id(m) for m in stocked}
    assert model._spares[key] == []
    c = model.load_model()
    assert all(c is not m for m in stocked) and c is not model.shared_model()
    assert _same_model(a, fresh) and _same_model(c, fresh)
    assert not b.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_ACTUATION   # actuation=True still applies
    a.opt.timestep = 0.01                                                  # a copy, not the shared model
    assert model.shared_model().opt.timestep == manifest.lab().timestep
    d1, d2 = mujoco.MjData(a), mujoco.MjData(fresh)
    a.opt.timestep = fresh.opt.timestep
    for d in (d1, d2):
        d.qpos[:7] = manifest.lab().q_home
        for _ in range(200):
            mujoco.mj_step(a if d is d1 else fresh, d)
    assert (d1.qpos == d2.qpos).all() and (d1.qvel == d2.qvel).all()


def test_payload_model_has_one_more_body_with_the_payload_mass(nominal):
    mass = manifest.lab().payload_mass
    heavy = model.load_model(payload_mass=mass)
    assert heavy.nbody == nominal.nbody + 1
    assert heavy.body("payload").mass[0] == pytest.approx(mass, rel=1e-12)
    assert heavy.body("payload").parentid[0] == heavy.body(manifest.model_section()["hand_body"]).id
    assert (heavy.nq, heavy.nv) == (nominal.nq, nominal.nv)   # no new joint: welded to the hand
    with pytest.raises(KeyError):
        nominal.body("payload")
    m, d = model.load(payload_mass=mass)
    assert m.nbody == heavy.nbody and d.qpos.shape == (9,)
