"""The runtime half of the checks (``day4.exercises``) and the public self-check data.

* ``day4/`` never imports ``grader`` and holds no statement of the reference physics;
* ``day4/public/`` is current (regenerated in memory and compared), small, and holds the
  public cases only;
* the self-check works with ``grader`` not importable;
* gravity compensation: g(q) alone (the textbook's) and the full bias (the notebook's) both
  pass ``gc_torque``, ``run_gc`` and ``run_payload``, each named; a one-step-stale bias fails
  against both references;
* ``steady_state_error``'s likely mistakes are named.
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from day4 import exercises, manifest
from day4.exercises import public as P
from grader import public as G
from grader import reference as R
from grader.checks import registry
from grader.checks import a03_gravity_comp_lab as A03M
from grader.checks.a03_gravity_comp_lab import ASSIGNMENT as A03

ROOT = Path(__file__).resolve().parent.parent
DAY4 = ROOT / "day4"


# --- day4/ is shippable on its own ------------------------------------------------

def _grader_imports(source: str, filename: str) -> list[str]:
    """Every import of ``grader`` in ``source``: statements, ``__import__``, import_module."""
    hits = []
    for node in ast.walk(ast.parse(source, filename)):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            f = node.func
            fname = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            if fname in ("__import__", "import_module") and isinstance(node.args[0].value, str):
                names = [node.args[0].value]
        hits += [f"{filename}:{node.lineno}: {n}" for n in names
                 if n == "grader" or n.startswith("grader.")]
    return hits


def test_the_import_scan_finds_grader_imports():
    src = ("import grader\nfrom grader.checks import registry\nimport importlib\n"
           "importlib.import_module('grader.reference')\n__import__('grader')\nimport graderx\n")
    assert len(_grader_imports(src, "x.py")) == 4


def test_day4_never_imports_grader():
    hits = []
    for p in sorted(DAY4.rglob("*.py")):
        hits += _grader_imports(p.read_text(encoding="utf-8"), str(p.relative_to(ROOT)))
    assert not hits, hits


MIN_STATEMENT = 40   # characters: shorter reference statements are generic MuJoCo calls
                     # (d = mujoco.MjData(m), mujoco.mj_forward(m, d), return out, …)


def _statements(tree: ast.AST) -> set[str]:
    out = set()
    for st in ast.walk(tree):
        if not isinstance(st, ast.stmt) or isinstance(st, (ast.FunctionDef, ast.ClassDef)):
            continue
        if isinstance(st, ast.Expr) and isinstance(st.value, ast.Constant):
            continue   # docstrings
        if isinstance(st, (ast.If, ast.For, ast.While, ast.With, ast.Try)):
            text = ast.unparse(st).splitlines()[0]   # the header only; the body is walked
        else:
            text = ast.unparse(st)
        out.add(" ".join(text.split()))
    return out


def reference_statements() -> set[str]:
    tree = ast.parse((ROOT / "grader" / "reference.py").read_text(encoding="utf-8"))
    out: set[str] = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for st in fn.body:
                out |= _statements(st)
    return {s for s in out if len(s) >= MIN_STATEMENT}


def _copied(source: str, ref: set[str]) -> set[str]:
    return _statements(ast.parse(source)) & ref


def test_reference_scan_finds_a_copied_line():
    ref = reference_statements()
    assert len(ref) > 20
    body = ("def f(m, d, q_des, qd_des, qdd_des, kp, kd):\n"
            "    tau = M[:dof, :dof] @ np.asarray(qdd_des) + d.qfrc_bias[:dof]"
            " + kp * e + kd * ed\n    return tau\n")
    assert _copied(body, ref)


def test_day4_holds_no_statement_of_the_reference():
    ref = reference_statements()
    found = {}
    for p in sorted(DAY4.rglob("*.py")):
        c = _copied(p.read_text(encoding="utf-8"), ref)
        if c:
            found[str(p.relative_to(ROOT))] = sorted(c)
    assert not found, found


# --- the public data ----------------------------------------------------------------

def test_public_data_are_current():
    problems = G.stale_problems()
    assert not problems, "day4/public is stale — run `make release` (python -m grader.public):\n" + \
        "\n".join(problems[:20])


def test_stale_detection_sees_a_changed_array(tmp_path):
    meta = json.loads(P.JSON.read_text(encoding="utf-8"))
    with np.load(P.NPZ, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    key = meta["checks"]["gc_torque"][0]["expected"][0]
    arrays[key] = arrays[key] + 1e-3
    (tmp_path / "c.json").write_text(json.dumps(meta), encoding="utf-8")
    np.savez(tmp_path / "c.npz", **arrays)
    problems = G.stale_problems(tmp_path / "c.json", tmp_path / "c.npz")
    assert any("gc_torque case 0: the expected result differs" in p for p in problems), problems


def test_public_data_hold_the_public_cases_of_every_function_check_only():
    data = P.load()
    checks = G.function_checks()
    assert set(data) == {c.id for c in checks} == {c.id for c in exercises.all_checks()}
    for chk in checks:
        public = chk.cases(np.random.default_rng(0), False)
        assert [pc.case for pc in data[chk.id]] == public, chk.id
        hidden = chk.cases(np.random.default_rng(12345), True)
        secret = [c for c in hidden if c not in public]
        assert secret, chk.id
        assert not any(c in [pc.case for pc in data[chk.id]] for c in secret), chk.id
        for pc in data[chk.id]:
            assert len(pc.expected) == exercises.find(chk.id).n_outputs, chk.id


def test_public_data_are_data_and_small():
    assert P.NPZ.stat().st_size < 5e6 and P.JSON.stat().st_size < 2e5
    with np.load(P.NPZ, allow_pickle=False) as z:          # no pickled objects
        assert all(z[k].dtype == np.float64 for k in z.files)
    assert sorted(p.name for p in (DAY4 / "public").iterdir()) == ["cases.json", "cases.npz"]


# --- the self-check without grader ----------------------------------------------------

SELFCHECK_WITHOUT_GRADER = r'''
import sys
sys.modules["grader"] = None          # `import grader…` raises ImportError
import mujoco, numpy as np
from day4.selfcheck import check, run

def bias_forces(m, d):
    mujoco.mj_forward(m, d)
    return d.qfrc_bias.copy()

def stale_bias(m, d):
    return d.qfrc_bias.copy()

def textbook_gc(m, d):
    g = mujoco.MjData(m)
    g.qpos[:] = d.qpos
    mujoco.mj_forward(m, g)
    return g.qfrc_bias[:7].copy()

def todo(m, d):
    raise NotImplementedError("gravity_comp_torque")

assert check("rne_bias", bias_forces)
assert not check("rne_bias", stale_bias)
assert check("gc_torque", textbook_gc)
assert not check("gc_torque", todo)
v = run("gc_torque", textbook_gc)
assert all(x.passed for x in v) and "textbook" in v[1].message, v[1].message
# every runtime compare, on the stored data, both ways (match; a wrong result → diagnoses)
from day4 import exercises
from day4.exercises import public
for rt in exercises.all_checks():
    for pc in public.cases(rt.id):
        assert rt.compare(pc.case, pc.expected, pc.expected, pc.alt).passed, rt.id
        wrong = tuple(np.asarray(a) + 1.0 for a in pc.expected)
        v = rt.compare(pc.case, pc.expected, wrong, pc.alt)
        assert not v.passed and v.message, rt.id
assert not any(m == "grader" or m.startswith("grader.") for m in sys.modules if sys.modules[m] is not None)
print("OK")
'''


def test_selfcheck_runs_with_grader_not_importable():
    r = subprocess.run([sys.executable, "-c", SELFCHECK_WITHOUT_GRADER], cwd=ROOT,
                       capture_output=True, text=True, timeout=300,
                       env={"PYTHONPATH": str(ROOT), "PATH": "", "MPLBACKEND": "Agg",
                            "HOME": str(Path.home())})
    assert r.returncode == 0 and r.stdout.strip().endswith("OK"), r.stdout + r.stderr
    out = r.stdout
    assert "✓ rne_bias" in out and "✗ rne_bias" in out and "Likely mistake: stale state" in out
    assert "⏳ `gravity_comp_torque` is not implemented yet" in out


def test_selfcheck_and_grader_compare_alike():
    """The stored alternatives give the same verdict as the grader's lazy ones."""
    from day4 import selfcheck

    def gravity_only(m, d):
        return np.asarray(R.gravity(m, d.qpos)[:9])   # the 9-dof gravity where 9 is asked

    chk = registry.find("rne_bias")
    vs = selfcheck.run("rne_bias", gravity_only)
    for case, v in zip(chk.cases(np.random.default_rng(0), False), vs):
        g = chk.compare(case, chk.expect(case), chk.call(gravity_only, case))
        assert (v.passed, v.message) == (g.passed, g.message)


# --- gravity compensation: both definitions pass, each named --------------------------

def _textbook_gc(m, d):
    return R.gravity(m, d.qpos)[:7]


def _grade(check_id: str, fn, seed: int, hidden: bool = True):
    chk = registry.find(check_id)
    return [chk.compare(c, chk.expect(c), chk.call(fn, c))
            for c in chk.cases(np.random.default_rng(seed), hidden)]


@pytest.mark.parametrize("seed", [0, 7, 12345])
def test_gc_torque_accepts_g_alone_and_names_it(seed):
    vs = _grade("gc_torque", _textbook_gc, seed)
    assert all(v.passed for v in vs), [v.message for v in vs]
    assert all("textbook gravity compensation" in v.message for v in vs[1:])   # q̇ ≠ 0
    assert "full bias" in vs[0].message and "agrees" in vs[0].message        # q̇ = 0: both


def test_gc_torque_full_bias_is_named():
    vs = _grade("gc_torque", lambda m, d: d.qfrc_bias[:7].copy(), 3)
    assert all(v.passed and "matches the full bias" in v.message for v in vs)


def _textbook_run(use_grav_comp, push_force=1.0, **kw):
    return R.run_controller(use_grav_comp, push_force, compensation="gravity", **kw)


# g(q) alone moves the lab's runs by ≤ 0.1 % of the push response (C(q, q̇)q̇ is quadratic in
# q̇): inside the per-phase tolerance (1 %) on every case, default and hidden.
@pytest.mark.parametrize("check_id,seed", [("run_gc", 3), ("run_payload", 0)])
def test_run_with_g_alone_passes(check_id, seed):
    chk = registry.find(check_id)
    for c in chk.cases(np.random.default_rng(seed), True):
        v = chk.compare(c, chk.expect(c), chk.call(_textbook_run, c))
        assert v.passed and v.mistake is None, v.message


# A one-step-stale bias (qfrc_bias read after mj_step) moves run_gc by ~0.1 % of the push
# response: the run check accepts it, the 1-point gc_current_state check names it.
@pytest.mark.parametrize("seed", [0, 3])
def test_stale_bias_passes_the_run_and_costs_only_gc_current_state(seed):
    chk = A03.check("run_gc")
    for c in chk.cases(np.random.default_rng(seed), True):
        kw = dict(push_force=c["push_force"], q_home=c["q_home"], kp=c["kp"], kd=c["kd"],
                  payload_mass=c["payload_mass"], duration=c["duration"])
        t, full = R.run_controller(True, **kw)
        _, g = R.run_controller(True, compensation="gravity", **kw)
        _, stale = R.run_controller(True, stale_bias=True, **kw)
        assert chk.compare(c, (t, full), (t, stale)).passed
        v = A03M.distinguish_stale_bias(c, (t, full), (t, stale))
        assert not v.passed and v.mistake == "stale_bias" and "one step stale" in v.message
        for honest in (full, g):
            assert A03M.distinguish_stale_bias(c, (t, full), (t, honest)).passed


# --- steady_state_error: likely mistakes named ----------------------------------------

def _ss_case() -> dict:
    """Samples on both window edges (t = 4.0 and 5.0 s exist), so window slips show."""
    rng = np.random.default_rng(5)
    t = np.arange(2600) * manifest.lab().timestep
    assert 4.0 in t and 5.0 in t
    return {"t": list(map(float, t)), "err": rng.normal(0, 0.05, (2600, 7)).tolist(),
            "window": [4.0, 5.0], "joints": [1, 3]}


def _ss_right(t, err, window=(4.0, 5.0), joints=(1, 3)):
    mask = (t > window[0]) & (t <= window[1])
    return float(np.mean(np.abs(err[mask][:, list(joints)])))


SS_MISTAKES = {
    "degrees": (lambda t, e, w, j: np.degrees(_ss_right(t, e, w, j)), "in degrees"),
    "joints_plus_one": (lambda t, e, w, j: _ss_right(t, e, w, [i + 1 for i in j]),
                        "off by one joint: you averaged columns [2, 4]"),
    "joints_minus_one": (lambda t, e, w, j: _ss_right(t, e, w, [i - 1 for i in j]),
                         "off by one joint: you averaged columns [0, 2]"),
    "window_ge_lo": (lambda t, e, w, j: float(np.mean(np.abs(e[(t >= w[0]) & (t <= w[1])][:, list(j)]))),
                     "the window includes t = 4 s"),
    "window_lt_hi": (lambda t, e, w, j: float(np.mean(np.abs(e[(t > w[0]) & (t < w[1])][:, list(j)]))),
                     "the window leaves out t = 5 s"),
    "all_joints": (lambda t, e, w, j: float(np.mean(np.abs(e[(t > w[0]) & (t <= w[1])]))),
                   "the mean is over all 7 joints"),
    "signed_mean": (lambda t, e, w, j: float(np.mean(e[(t > w[0]) & (t <= w[1])][:, list(j)])),
                    "signed errors were averaged"),
}


def test_steady_state_reference_variant_passes():
    chk = registry.find("steady_error")
    case = _ss_case()
    assert chk.compare(case, chk.expect(case), chk.call(_ss_right, case)).passed


@pytest.mark.parametrize("name", list(SS_MISTAKES))
def test_steady_state_mistake_is_named(name):
    chk = registry.find("steady_error")
    fn, words = SS_MISTAKES[name]
    case = _ss_case()
    v = chk.compare(case, chk.expect(case), chk.call(fn, case))
    assert not v.passed and words in v.message, v.message


def test_selfcheck_without_public_data_says_so_in_one_line(monkeypatch, tmp_path):
    from day4 import selfcheck

    read = P.load.__wrapped__   # uncached: the real reader, at paths that do not exist
    monkeypatch.setattr(P, "load", lambda: read(tmp_path / "missing.json", tmp_path / "missing.npz"))
    v = selfcheck.run("rne_bias", lambda m, d: None)
    assert len(v) == 1 and not v[0].passed and "make release" in v[0].message, v[0].message


def test_bias_model_is_reused_only_while_its_dynamics_are_unchanged(monkeypatch):
    """gc_torque's cases share one private model copy as long as the student's function leaves
    every parameter but the bulk mesh and texture data as it was; any change (a mass, gravity
    by 1e-12, an option, a mesh address) gives the next case a fresh copy, equal to the first."""
    from day4 import harness, model

    monkeypatch.setattr(harness, "_reused", {})
    first = harness.bias_model()
    assert harness.bias_model() is first and first is not model.shared_model()
    q = [0.3, -0.5, 0.2, -2.0, 0.1, 1.5, 0.4, 0.02, 0.02]

    def bias(m):
        return harness.forwarded_data(m, q, [0.2] * 9).qfrc_bias.copy()

    expected = bias(first)
    for change in (lambda m: m.body_mass.__setitem__(3, m.body_mass[3] * (1 + 1e-9)),
                   lambda m: m.opt.gravity.__setitem__(2, m.opt.gravity[2] + 1e-12),
                   lambda m: setattr(m.opt, "timestep", 0.01),
                   lambda m: m.dof_damping.__setitem__(0, 5.0),
                   lambda m: m.mesh_vertadr.__setitem__(0, m.mesh_vertadr[0] + 1)):
        used = harness.bias_model()
        change(used)
        again = harness.bias_model()
        assert again is not used
        assert (bias(again) == expected).all()
    used = harness.bias_model()
    used.mesh_vert[0] += 1.0            # bulk data: the bias never reads it
    assert harness.bias_model() is used and (bias(used) == expected).all()
