"""Fair grading: physically equivalent code scores full marks, real mistakes fail by name.

``tests/fixtures/variants.py`` holds equivalent implementations of every graded function of
the four notebooks (other MuJoCo calls, other clocks, other loop shapes, scratch copies,
loaded models, float reordering). Fast tests run each through the grader's own compare at
hidden cases; the slow ones put them into the solution notebooks and grade those end to end
(sandboxed kernel, every check, figure and metrics included): full marks, no mistake named,
the accepted timing offsets noted.

Then the mistakes the issue found silent — each named now — and the tolerances' measured
margins (the numbers environment.toml's [thresholds] comments state).
"""
from __future__ import annotations

import functools
import json
from pathlib import Path

import mujoco
import nbformat
import numpy as np
import pytest

from day4 import manifest, model
from day4.exercises import a03 as rt03, a04 as rt04, trajectory as T
from grader import reference as R
from grader.checks import a03_gravity_comp_lab as A03, registry
from fixtures import variants as V

ROOT = Path(__file__).resolve().parent.parent
LAB, CT = manifest.lab(), manifest.computed_torque()
TH = manifest.thresholds()


def namespace() -> dict:
    """What a notebook's first cells define, for exec'ing exercise sources."""
    ns = {"mujoco": mujoco, "np": np, "model": model, "manifest": manifest, "LAB": LAB,
          "CT": CT, "Q_HOME": LAB.q_home, "KP": LAB.kp, "KD": LAB.kd,
          "TORQUE_LIMIT": CT.torque_limit}
    for name in ("01_mj_rne", "02_mass_matrix", "03_gravity_comp_lab", "04_computed_torque"):
        nb = nbformat.read(ROOT / "solutions" / f"{name}.ipynb", as_version=4)
        for c in nb.cells:   # the exercises, and the helper the side quest gives (PD + G)
            if c.cell_type == "code" and ("exercise" in c.metadata.get("tags", [])
                                          or "def pd_gravity_torque(" in c.source):
                exec(compile(c.source, name, "exec"), ns)
    return ns


def with_variants(*keys: str) -> dict:
    ns = namespace()
    for k in keys:
        exec(compile(V.VARIANTS[k], k, "exec"), ns)
    return ns


@functools.cache
def _expect(check_id: str, case_json: str):
    chk = registry.find(check_id)
    return tuple(np.asarray(a, float) for a in chk.expect(json.loads(case_json)))


def grade(check_id: str, fn, seed: int = 11, hidden: bool = True, only=None):
    chk = registry.find(check_id)
    cases = chk.cases(np.random.default_rng(seed), hidden)
    out = []
    for i, case in enumerate(cases):
        if only is not None and i not in only:
            continue
        out.append(chk.compare(case, _expect(check_id, json.dumps(case, sort_keys=True)),
                               chk.call(fn, case)))
    return out


# --- function checks: every equivalent variant passes at hidden cases -------------------

FUNCTION_VARIANTS = [
    ("rne_bias", "bias_forces"), ("gravity", "gravity_forces"),
    ("inverse_dynamics", "inverse_dynamics"), ("mass_matrix", "mass_matrix"),
    ("mass_matrix_rne", "mass_matrix_from_rne"), ("kinetic_energy", "kinetic_energy"),
    ("potential", "potential_energy"), ("gravity_from_V", "gravity_from_potential"),
    ("coriolis_matrix", "coriolis_matrix"), ("task_inertia", "task_space_inertia"),
    ("gc_torque", "gravity_comp_torque"), ("gc_torque", "gravity_comp_torque/textbook"),
    ("pd_torque", "pd_torque"), ("steady_error", "steady_state_error"),
    ("payload_estimate", "estimate_payload"),
    ("ct_desired", "desired_trajectory"), ("ct_torque", "computed_torque"),
]


@pytest.mark.parametrize("check_id,key", FUNCTION_VARIANTS, ids=[k for _, k in FUNCTION_VARIANTS])
@pytest.mark.parametrize("seed", [1, 2])
def test_equivalent_function_passes(check_id, key, seed):
    fn = with_variants(key)[V.function_name(key)]
    vs = grade(check_id, fn, seed)
    assert vs and all(v.passed and v.mistake is None for v in vs), [v.message for v in vs]


# --- run checks: other clocks, loops, models; each accepted, offsets noted ----------------

@pytest.mark.parametrize("key", ["run_controller/dtime", "run_controller/sum_before",
                                 "run_controller/while"])
@pytest.mark.parametrize("check_id", ["run_nogc", "run_gc", "run_payload"])
def test_equivalent_lab_run_passes_with_its_offset_noted(key, check_id):
    ns = with_variants(key)
    vs = grade(check_id, ns["run_controller"], seed=4)
    assert all(v.passed and v.mistake is None for v in vs), [v.message for v in vs]
    assert all(v.note and "accepted" in v.note for v in vs), [v.note for v in vs]
    if key.endswith("dtime"):
        assert "ends 1 step (2 ms) late" in vs[0].note
    elif key.endswith("while"):
        assert "one sample more" in vs[0].note
    else:
        assert "recorded 1 step" in vs[0].note and "end of each step" in vs[0].note


@pytest.mark.parametrize("check_id,only", [("track", [0, 1, 2]), ("track_options", [0, 2]),
                                           ("track_model_error", [0, 1, 2])])
def test_equivalent_tracking_run_passes(check_id, only):
    ns = with_variants("desired_trajectory", "computed_torque", "run_tracking")
    vs = grade(check_id, ns["run_tracking"], seed=4, only=only)
    assert all(v.passed and v.mistake is None for v in vs), [v.message for v in vs]
    assert all("recorded 1 step" in (v.note or "") for v in vs)
    # while d.time < duration: one step more, except where the sum lands on duration (2.0 s)
    assert any("one sample more" in v.note for v in vs)


def test_a_push_window_two_steps_late_is_accepted_three_is_not():
    t, ref = R.run_controller(True)
    case = registry.find("run_gc").cases(np.random.default_rng(0), False)[0]
    chk = registry.find("run_gc")
    for steps, ok in ((1, True), (2, True), (3, False)):
        w = (2.0 + (steps - 0.5) * LAB.timestep, 3.0 + (steps - 0.5) * LAB.timestep)
        _, e = R.run_controller(True, push_window=w)
        v = chk.compare(case, (t, ref), (t, e))
        assert v.passed is ok, (steps, v.message)
        if not ok:
            assert "time shift" in v.message and "3 steps" in v.message, v.message


# --- the mistakes the issue found silent, named -------------------------------------------

def test_steady_window_as_the_last_500_samples_is_named():
    vs = grade("steady_error", lambda t, err, window=(4.0, 5.0), joints=(1, 3):
               float(np.mean(np.abs(err[-500:][:, list(joints)]))), seed=0, hidden=False)
    bad = [v for v in vs if not v.passed]
    assert bad and bad[0].mistake == "window_last_samples", [v.message for v in vs]
    assert "last samples" in bad[0].message


def test_controller_with_the_payload_carrying_model_is_named():
    def run(use_grav_comp, push_force=1.0, *, payload_mass=0.0, **kw):
        return R.run_controller(use_grav_comp, push_force, payload_mass=payload_mass,
                                controller_payload=True, **kw)
    v = grade("run_payload", run, hidden=False, only=[0])[0]
    assert not v.passed and v.mistake == "payload_in_controller", v.message


def _rne_after_zeroing(m, d):
    mujoco.mj_forward(m, d)
    d.qvel[:] = 0.0                      # ... but cvel still holds the old q̇
    out = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 0, out)
    return out


@pytest.mark.parametrize("check_id,fn", [
    ("gravity", _rne_after_zeroing),
    ("gc_torque", lambda m, d: _rne_after_zeroing(m, d)[:7]),
])
def test_mj_rne_after_zeroing_qvel_without_the_velocity_stage_is_named(check_id, fn):
    vs = grade(check_id, fn, seed=0, hidden=False)
    bad = [v for v in vs if not v.passed]
    assert bad and bad[0].mistake == "rne_stale_velocity", [v.message for v in vs]
    assert "velocity stage" in bad[0].message


@pytest.mark.parametrize("fn,mistake", [
    (lambda q, qd, q_des, kp, kd: kp * (q - q_des) - kd * qd, "error_sign"),
    (lambda q, qd, q_des, kp, kd: kp * (q_des - q) + kd * qd, "damping_sign"),
    (lambda q, qd, q_des, kp, kd: kp * (q - q_des) + kd * qd, "sign_flipped"),
], ids=["P_sign", "D_sign", "both"])
def test_each_pd_sign_error_is_told_apart_on_the_public_cases(fn, mistake):
    for v in grade("pd_torque", fn, hidden=False):
        assert not v.passed and v.mistake == mistake, v.message


def test_stale_bias_costs_one_point_only():
    """Passes run_gc (and everything resting on it); gc_current_state alone names it."""
    chk = registry.find("run_gc")
    gc = registry.find("gc_current_state")
    assert gc.points == 1 and chk.points == 2
    for case in chk.cases(np.random.default_rng(5), True):
        t, ref = _expect("run_gc", json.dumps(case, sort_keys=True))
        kw = {k: case[k] for k in ("push_force", "q_home", "kp", "kd", "payload_mass", "duration")}
        _, stale = R.run_controller(True, stale_bias=True, **kw)
        assert chk.compare(case, (t, ref), (t, stale)).passed
        v = A03.distinguish_stale_bias(case, (t, ref), (t, stale))
        assert not v.passed and v.mistake == "stale_bias" and "all it costs" in v.message


# --- where it differs, and how --------------------------------------------------------------

def _fail(e_ref, e, case=None):
    case = case or registry.find("run_gc").cases(np.random.default_rng(0), False)[0]
    t = np.arange(len(e_ref)) * LAB.timestep
    v = registry.find("run_gc").compare(case, (t, e_ref), (t, e))
    assert not v.passed
    return v.message


def test_failed_trajectory_says_where_and_how():
    t, ref = R.run_controller(True)
    msg = _fail(ref, R.run_controller(True, push_force=1.5)[1])
    assert "first leaves the tolerance at t = 2.0" in msg and "largest difference" in msg
    assert "scale of the push response" in msg and "1.5 ×" in msg, msg
    assert "expected array" not in msg                       # no equal previews
    drift = ref + 1e-4 * t[:, None] / t[-1]
    assert "drift" in _fail(ref, drift)
    assert "sign" in _fail(ref, -ref)


# --- the tolerances' measured margins (environment.toml [thresholds]) -----------------------

def _rel(case_kw: dict, e: np.ndarray, ref: np.ndarray) -> float:
    """max over samples of |e − ref| / (the run's per-phase scale), in units of traj_rtol."""
    tol = rt03.run_tolerance({}, ref) - TH["atol"]
    return float(np.max(T.deviation(e, ref) / tol))


def test_lab_tolerance_margins():
    t, ref = R.run_controller(True)
    stale = R.run_controller(True, stale_bias=True)[1]
    g = R.run_controller(True, compensation="gravity")[1]
    assert _rel({}, stale, ref) < 1 / 8          # ≥ 8× inside (0.09 % of the push response)
    assert _rel({}, g, ref) < 1 / 8
    # the nearest real mistakes: gains 10 % off (an ignored kp/kd at a hidden case), a 1.3 N
    # push taken as 1 N, the payload missing from the plant
    lab = manifest.lab()
    assert _rel({}, R.run_controller(True, kp=lab.kp * 0.9, kd=lab.kd * 0.9)[1], ref) > 8.0
    assert _rel({}, R.run_controller(True, push_force=1.3)[1], ref) > 10.0
    _, sag_payload = R.run_controller(False, payload_mass=LAB.payload_mass)
    _, sag_nominal = R.run_controller(False)
    assert _rel({}, sag_nominal, sag_payload) > 100.0


def test_track_tolerance_margin_to_inertia_not_scaled():
    case = {"controller": "ct", "mass_scale": 0.97, "payload_mass": 0.3}
    right = R.run_tracking("ct", mass_scale=0.97, payload_mass=0.3, duration=3.0)
    wrong = R.run_tracking("ct", mass_scale=0.97, payload_mass=0.3, duration=3.0, scale_inertia=False)
    tol = rt04.track_tolerance(case, right.err) - TH["atol"]
    assert float(np.max(T.deviation(wrong.err, right.err) / tol)) > 5.0


# --- end to end: the variants in the solution notebooks score full marks --------------------

def _variant_notebook(assignment: str, keys: list[str]) -> nbformat.NotebookNode:
    nb = nbformat.read(ROOT / "solutions" / f"{assignment}.ipynb", as_version=4)
    todo = {V.function_name(k): V.VARIANTS[k] for k in keys}
    for c in nb.cells:
        if c.cell_type == "code" and "exercise" in c.metadata.get("tags", []):
            for fn, src in list(todo.items()):
                if f"def {fn}(" in c.source:
                    c.source = src
                    del todo[fn]
    assert not todo, f"no exercise cell defines {sorted(todo)}"
    return nb


E2E = [(a, name, keys) for a, nbs in V.NOTEBOOKS.items() for name, keys in nbs.items()]


@pytest.mark.slow
@pytest.mark.parametrize("assignment,name,keys", E2E, ids=[n for _, n, _ in E2E])
def test_variant_notebook_scores_full_marks(tmp_path, assignment, name, keys):
    from grader.grade import Options, grade_notebook

    sub = tmp_path / name
    sub.mkdir()
    path = sub / f"{assignment}.ipynb"
    nbformat.write(_variant_notebook(assignment, keys), path)
    r = grade_notebook(path, name, Options(seed=21))
    lost = {c.id: c.message for c in r.checks if c.points < c.max_points}
    assert r.grader_error is None and r.score == r.max_score, lost
    assert not [c.id for c in r.checks if c.mistake], [c.mistake for c in r.checks]
    if name == "03_dtime":
        notes = {c.id: c.note for c in r.checks if c.note}
        assert {"run_nogc", "run_gc", "run_payload"} <= set(notes), notes
