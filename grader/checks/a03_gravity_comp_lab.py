"""03 — the gravity-compensation lab: exercises and checks."""
from __future__ import annotations

import numpy as np

from day4 import harness, manifest
from .base import (
    ArtifactCheck,
    Assignment,
    Case,
    Exercise,
    FunctionCheck,
    Verdict,
    as_result,
    compare_arrays,
    tolerances,
)

NAME = "03_gravity_comp_lab"
FIGURE = "day4_tracking_error.png"
ARM = 7

EXERCISES = (
    Exercise(
        "gravity_comp_torque",
        "gravity_comp_torque(m: MjModel, d: MjData) -> np.ndarray  # (7,) N·m",
        "Torques that cancel the bias C(q, q̇)q̇ + g(q) on the 7 arm joints at d's current "
        "state. d's position and velocity stages are already computed (after mj_step1).",
    ),
    Exercise(
        "pd_torque",
        "pd_torque(q, qd, q_des, kp, kd) -> np.ndarray  # (7,) N·m; q, q_des rad, qd rad/s",
        "Joint-space PD toward a fixed target: Kp (q_des − q) − Kd q̇ (element-wise gains).",
    ),
    Exercise(
        "run_controller",
        "run_controller(use_grav_comp: bool, push_force: float = 1.0, *, q_home=Q_HOME, "
        "kp=KP, kd=KD, payload_mass: float = 0.0, duration: float = 5.0, "
        "actuation: bool = False) -> (t, err)",
        "Simulate the lab: hold q_home with PD (+ gravity comp) while a push_force N push "
        "along world x acts on the hand for t ∈ [2, 3) s; the plant carries payload_mass kg "
        "that the controller does not know. t: (n,) s at the start of each step; err: (n, 7) "
        "rad, q − q_home after each step; n = duration / 0.002. actuation=True keeps the "
        "Menagerie servos on (only to reproduce the seed's bug).",
    ),
    Exercise(
        "steady_state_error",
        "steady_state_error(t, err, window=(4.0, 5.0), joints=(1, 3)) -> float  # rad",
        "Mean |err| over samples with window[0] < t ≤ window[1] on the given joints "
        "(0-based: joints 2 and 4).",
    ),
)


# --- gravity_comp_torque -----------------------------------------------------

def _gc_cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
    lab = manifest.lab()
    home = list(lab.q_home) + [0.0, 0.0]
    cases = [{"q": home, "qd": [0.0] * 9}]
    for _ in range(4 if hidden else 2):
        cases.append({"q": harness.random_q(rng), "qd": harness.random_vec(rng, 9, 1.0)})
    return cases


def _gc_call(fn, case: Case):
    m = harness.fresh_model()
    d = harness.forwarded_data(m, case["q"], case["qd"])
    return as_result(fn(m, d))


def _gc_expect(case: Case):
    from .. import reference as R

    m = harness.fresh_model()
    return (R.bias(m, case["q"], case["qd"])[:ARM],)


def _gc_compare(case: Case, exp, got) -> Verdict:
    from .. import reference as R

    rtol, atol = tolerances()
    m = harness.fresh_model()
    return compare_arrays(
        case, exp[0], got[0], what="gravity-comp torque", unit="N·m", rtol=rtol, atol=atol,
        diagnoses=(
            ("gravity only — qfrc_bias also holds C(q, q̇)q̇; compensate the whole bias",
             lambda c: R.gravity(m, c["q"])[:ARM]),
        ),
    )


# --- pd_torque --------------------------------------------------------------

def _pd_cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
    lab = manifest.lab()
    cases = [{"q": list(lab.q_home + 0.01), "qd": [0.1] * ARM, "q_des": list(lab.q_home),
              "kp": list(lab.kp), "kd": list(lab.kd)}]
    for _ in range(3 if hidden else 2):
        cases.append({
            "q": harness.random_q(rng)[:ARM], "qd": harness.random_vec(rng, ARM, 1.0),
            "q_des": harness.random_q(rng)[:ARM],
            "kp": list(map(float, rng.uniform(20, 400, ARM))),
            "kd": list(map(float, rng.uniform(2, 40, ARM))),
        })
    return cases


def _pd_call(fn, case: Case):
    a = {k: np.array(case[k]) for k in ("q", "qd", "q_des", "kp", "kd")}
    return as_result(fn(a["q"], a["qd"], a["q_des"], a["kp"], a["kd"]))


def _pd_expect(case: Case):
    a = {k: np.array(case[k]) for k in ("q", "qd", "q_des", "kp", "kd")}
    return (a["kp"] * (a["q_des"] - a["q"]) - a["kd"] * a["qd"],)


def _pd_compare(case: Case, exp, got) -> Verdict:
    rtol, atol = tolerances()
    a = {k: np.array(case[k]) for k in ("q", "qd", "q_des", "kp", "kd")}
    return compare_arrays(
        case, exp[0], got[0], what="PD torque", unit="N·m", rtol=rtol, atol=atol,
        diagnoses=(
            ("the damping term has the wrong sign: it must oppose q̇ (− Kd q̇)",
             lambda c: a["kp"] * (a["q_des"] - a["q"]) + a["kd"] * a["qd"]),
            ("the error is q − q_des; use q_des − q so the torque pulls toward the target",
             lambda c: a["kp"] * (a["q"] - a["q_des"]) - a["kd"] * a["qd"]),
        ),
    )


# --- run_controller ---------------------------------------------------------

def _run_cases(use_gc: bool, payload: bool):
    def cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
        lab = manifest.lab()
        default = {"use_grav_comp": use_gc, "push_force": lab.push_force,
                   "q_home": list(lab.q_home), "kp": list(lab.kp), "kd": list(lab.kd),
                   "payload_mass": lab.payload_mass if payload else 0.0,
                   "duration": lab.duration}
        out = [default]
        if payload:  # case 1: the same plant without gravity comp, for the improvement
            out.append({**default, "use_grav_comp": False})
        if hidden:
            s = float(rng.uniform(0.7, 1.4))
            out.append({
                "use_grav_comp": use_gc,
                "push_force": float(rng.choice([-1, 1]) * rng.uniform(0.5, 3.0)),
                "q_home": list(map(float, lab.q_home + rng.uniform(-0.15, 0.15, ARM))),
                "kp": list(map(float, lab.kp * s)), "kd": list(map(float, lab.kd * s)),
                "payload_mass": float(rng.uniform(0.1, 0.5)) if payload else 0.0,
                "duration": float(rng.choice([3.5, 4.0, 4.5])),
            })
        return out
    return cases


def _run_call(fn, case: Case):
    kw = dict(q_home=np.array(case["q_home"]), kp=np.array(case["kp"]), kd=np.array(case["kd"]),
              payload_mass=case["payload_mass"], duration=case["duration"])
    return as_result(fn(case["use_grav_comp"], case["push_force"], **kw), 2)


def _ref_kwargs(case: Case) -> dict:
    return dict(push_force=case["push_force"], q_home=case["q_home"], kp=case["kp"],
                kd=case["kd"], payload_mass=case["payload_mass"], duration=case["duration"])


def _run_expect(case: Case):
    from .. import reference as R

    return R.run_controller(case["use_grav_comp"], **_ref_kwargs(case))


def traj_tolerance(err_ref: np.ndarray) -> float:
    """Trajectory tolerance (rad): a fraction of the reference's own excursion.

    Scale-free, so a legitimate variant (gravity-only compensation, mj_forward + mj_rne)
    passes while a one-step-stale bias (≈10× larger deviation) does not.
    """
    th = manifest.thresholds()
    return th["traj_rtol"] * float(np.max(np.abs(err_ref))) + th["atol"]


def _run_compare(case: Case, exp, got) -> Verdict:
    from .. import reference as R

    t_ref, e_ref = exp
    t, e = got
    if t.shape != t_ref.shape:
        return Verdict(False, f"t: expected shape {t_ref.shape} (duration / timestep), got {t.shape}")
    if not np.allclose(t, t_ref, atol=1e-9):
        return Verdict(False, f"t: expected the start time of each step, k·dt from 0 to "
                              f"{t_ref[-1]:.3f} s; got {t[0]:.4g} … {t[-1]:.4g} s")
    atol = traj_tolerance(e_ref)
    gc = "with" if case["use_grav_comp"] else "without"
    kw = _ref_kwargs(case)
    diagnoses = (
        ("the Menagerie servos are still on — disable them (mjDSBL_ACTUATION): with "
         "ctrl = 0 they pull the arm to q = 0 and fight your controller",
         lambda c: R.run_controller(c["use_grav_comp"], actuation=True, **kw)[1]),
        ("qfrc_bias is one step stale — it was read after mj_step; use mj_step1 → set "
         "torques → mj_step2 so the bias describes the current state",
         lambda c: R.run_controller(c["use_grav_comp"], stale_bias=True, **kw)[1]),
        ("use_grav_comp is ignored: gravity comp is on in the run without it, or off in the run with it",
         lambda c: R.run_controller(not c["use_grav_comp"], **kw)[1]),
        ("the gravity term has the wrong sign: add + qfrc_bias, it cancels the bias force",
         lambda c: _flipped(kw)),
    )
    v = compare_arrays(case, e_ref, e, what=f"error trajectory {gc} gravity comp", unit="rad",
                       rtol=0.0, atol=atol, diagnoses=diagnoses)
    if not v.passed and case["use_grav_comp"] and e.shape == e_ref.shape:
        # Accepted variant: compensating g(q) alone differs by the C(q, q̇)q̇ term only.
        g_only = R.run_controller(True, compensation="gravity", **kw)[1]
        if np.all(np.isfinite(e)) and np.max(np.abs(e - g_only)) <= traj_tolerance(g_only):
            return Verdict(True, f"error trajectory {gc} gravity comp matches the reference for "
                                 f"gravity-only compensation g(q) (accepted; qfrc_bias also "
                                 f"cancels C(q, q̇)q̇)")
    return v


def _flipped(kw: dict) -> np.ndarray:
    """The trajectory a controller with τ = PD − qfrc_bias would give (rarely finite)."""
    from .. import reference as R

    return R.run_controller(True, gravity_sign=-1.0, **kw)[1]


# --- steady_state_error -----------------------------------------------------

def _ss_cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
    out = []
    for _ in range(3 if hidden else 2):
        n = int(rng.integers(1500, 2600))
        t = np.arange(n) * 0.002
        out.append({"t": list(map(float, t)), "err": rng.normal(0, 0.05, (n, ARM)).tolist(),
                    "window": [float(t[-1] - 1.0), float(t[-1])], "joints": [1, 3]})
    out[0]["window"] = [4.0, 5.0] if out[0]["t"][-1] > 4.0 else out[0]["window"]
    return out


def _ss_call(fn, case: Case):
    return as_result(fn(np.array(case["t"]), np.array(case["err"]), tuple(case["window"]),
                        tuple(case["joints"])))


def _ss_expect(case: Case):
    from .. import reference as R

    return (np.asarray(R.steady_state_error(case["t"], case["err"], case["window"], case["joints"])),)


def _ss_compare(case: Case, exp, got) -> Verdict:
    t, e = np.array(case["t"]), np.abs(np.array(case["err"]))
    lo, hi = case["window"]
    mask = (t > lo) & (t <= hi)
    return compare_arrays(
        case, exp[0], got[0].reshape(exp[0].shape) if got[0].size == 1 else got[0],
        what="steady-state error", unit="rad", rtol=1e-9, atol=1e-12,
        diagnoses=(
            ("the mean is over all 7 joints; the lab grades joints 2 and 4 (indices 1, 3)",
             lambda c: np.mean(e[mask])),
            ("signed errors were averaged; take |err| first",
             lambda c: np.mean(np.array(c["err"])[mask][:, c["joints"]])),
        ),
    )


CHECKS = (
    FunctionCheck("gc_torque", "gravity-comp torque from the current state", 2,
                  "gravity_comp_torque", _gc_cases, _gc_call, _gc_expect, _gc_compare),
    FunctionCheck("pd_torque", "joint-space PD torque", 1,
                  "pd_torque", _pd_cases, _pd_call, _pd_expect, _pd_compare),
    FunctionCheck("run_nogc", "PD-only run matches the reference trajectory", 2,
                  "run_controller", _run_cases(False, False), _run_call, _run_expect, _run_compare,
                  depends=("pd_torque",)),
    FunctionCheck("run_gc", "PD + gravity comp run matches the reference trajectory", 3,
                  "run_controller", _run_cases(True, False), _run_call, _run_expect, _run_compare,
                  depends=("pd_torque", "gravity_comp_torque")),
    FunctionCheck("run_payload", "unmodeled payload run matches the reference", 2,
                  "run_controller", _run_cases(True, True), _run_call, _run_expect, _run_compare,
                  depends=("pd_torque", "gravity_comp_torque")),
    FunctionCheck("steady_error", "steady-state error over the graded window", 1,
                  "steady_state_error", _ss_cases, _ss_call, _ss_expect, _ss_compare),
    # Thresholds on the student's own default runs (case 0), measured with the reference's
    # statistic (stat_<name> below), bounds from environment.toml [thresholds].
    ArtifactCheck("threshold_gc", "with gravity comp, steady-state |e| ≤ 0.01 rad", 1,
                  "threshold", {"from": "run_gc", "case": 0, "stat": "steady", "label": "steady-state |e|",
                                "max": "gc_steady_max"}),
    ArtifactCheck("threshold_nogc", "without gravity comp, the arm sags (≥ threshold)", 1,
                  "threshold", {"from": "run_nogc", "case": 0, "stat": "steady", "label": "steady-state |e|",
                                "min": "nogc_steady_min"}),
    ArtifactCheck("threshold_payload", "with an unmodeled payload, gravity comp still helps", 1,
                  "ratio", {"from": "run_payload", "num_case": 1, "den_case": 0,
                            "stat": "steady", "label": "steady-state |e|", "min": "payload_improvement_min"}),
    # The figure's plotted data, captured at savefig: each gid's y data must equal the
    # transform of column `column` of output `output` of the reference result of `check`
    # case `case`; x data equals output 0 (t).
    ArtifactCheck("figure", "figures/day4_tracking_error.png shows the four series", 2,
                  "figure", {"file": FIGURE, "x_output": 0, "series": {
                      f"j{j + 1}_{tag}": {"check": chk, "case": 0, "output": 1, "column": j,
                                          "transform": "abs"}
                      for j in (1, 3) for tag, chk in (("nogc", "run_nogc"), ("gc", "run_gc"))}}),
    # metrics.csv rows; `value` names a recompute_<name>() function of this module.
    ArtifactCheck("metrics", "metrics.csv holds the lab's rows with recomputed values", 2,
                  "metrics", {"n_steps": 2500, "rows": {
                      "day4_gc_pd": {"experiment": "grav_comp_vs_no", "controller": "pd_grav",
                                     "metric": "improvement_x", "value": "improvement"},
                      "day4_gc_pd_payload": {"experiment": "grav_comp_payload",
                                             "controller": "pd_grav", "metric": "improvement_x",
                                             "value": "payload_improvement"}}}),
)


def stat_steady(result) -> float:
    """Steady-state |e| (rad) of a run_controller result, by the reference definition."""
    from .. import reference as R

    return R.steady_state_error(result[0], result[1])


def recompute_improvement() -> float:
    """The lab's improvement_x at the manifest defaults (exact model)."""
    from .. import reference as R

    return R.compare().improvement


def recompute_payload_improvement() -> float:
    """improvement_x with the manifest's unmodeled payload on the plant."""
    from .. import reference as R

    return R.compare(payload_mass=manifest.lab().payload_mass).improvement

ASSIGNMENT = Assignment(NAME, "Gravity-compensation lab", EXERCISES, CHECKS)


# What the student's *own* functions give, from their results at the default cases: a
# logged value must match these too, so a literal typed into log_row(...) cannot pass.
def student_improvement(results) -> float:
    return stat_steady(results["run_nogc"][0]) / stat_steady(results["run_gc"][0])


def student_payload_improvement(results) -> float:
    r = results["run_payload"]
    return stat_steady(r[1]) / stat_steady(r[0])
