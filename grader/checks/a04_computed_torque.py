"""04 — the computed-torque side quest: exercises and checks.

Tracking q_des(t) = Q_HOME + A sin(2π f t) with computed torque
τ = M(q) q̈_des + C(q, q̇)q̇ + g(q) + Kp e + Kd ė + damping ⊙ q̇, against PD + gravity comp.
"""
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

NAME = "04_computed_torque"
FIGURE = "day4_computed_torque.png"
ARM = 7

EXERCISES = (
    Exercise(
        "desired_trajectory",
        "desired_trajectory(t: float, q_home, amplitude: float = 0.3, frequency: float = 0.5) "
        "-> (q_des, qd_des, qdd_des)  # each (7,): rad, rad/s, rad/s²",
        "The side quest's reference: q_des = q_home + A sin(2π f t) on every arm joint, and its "
        "first and second time derivatives. t in s, q_home (7,) rad, A rad, f Hz.",
    ),
    Exercise(
        "computed_torque",
        "computed_torque(m: MjModel, d: MjData, q_des, qd_des, qdd_des, kp, kd) "
        "-> np.ndarray  # (7,) N·m",
        "τ = M(q) q̈_des + C(q, q̇)q̇ + g(q) + Kp e + Kd ė + damping ⊙ q̇ on the 7 arm joints, "
        "e = q_des − q, ė = q̇_des − q̇; M from mj_fullM (armature included), the bias from "
        "qfrc_bias, damping = m.dof_damping. d's position and velocity stages are current "
        "(after mj_step1). q_des, qd_des, qdd_des, kp, kd: (7,).",
    ),
    Exercise(
        "run_tracking",
        "run_tracking(controller: str = \"ct\", *, kp=KP, kd=KD, duration: float = 5.0, "
        "payload_mass: float = 0.0, mass_scale: float = 1.0, damping_comp: bool = True, "
        "start_on_trajectory: bool = False, clip_torque: bool = False) -> (t, err, tau)",
        "Track q_des(t) = Q_HOME + 0.3 sin(2π·0.5·t) with \"ct\" (computed torque; "
        "damping_comp=False drops the damping term) or \"pdg\" (Kp e + Kd ė + qfrc_bias). "
        "Start at q_des(0), at rest (or with q̇ = q̇_des(0) if start_on_trajectory). Each step: "
        "mj_step1 → τ from the controller's model at the plant's state → mj_step2. The "
        "controller's model is the nominal Panda with every body_mass and body_inertia "
        "× mass_scale; the plant carries payload_mass kg at the hand. clip_torque saturates "
        "the applied τ at ±(87, 87, 87, 87, 12, 12, 12) N·m. t: (n,) s, k·dt; err: (n, 7) rad, q after step k "
        "minus q_des(t_k + dt); tau: (n, 7) N·m commanded (before clipping); n = duration / 0.002.",
    ),
)


# --- desired_trajectory -------------------------------------------------------

def _des_cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
    lab, ct = manifest.lab(), manifest.computed_torque()
    cases = [{"t": 0.37, "q_home": list(lab.q_home), "amplitude": ct.amplitude,
              "frequency": ct.frequency}]
    for _ in range(3 if hidden else 2):
        cases.append({
            "t": float(rng.uniform(0.0, 5.0)),
            "q_home": harness.random_q(rng)[:ARM],
            "amplitude": float(rng.uniform(0.05, 0.5)),
            "frequency": float(rng.uniform(0.2, 2.0)),
        })
    return cases


def _des_call(fn, case: Case):
    return as_result(fn(case["t"], np.array(case["q_home"]), case["amplitude"],
                        case["frequency"]), 3)


def _des_expect(case: Case):
    from .. import reference as R

    return tuple(np.asarray(x, float) for x in
                 R.desired(case["t"], case["q_home"], case["amplitude"], case["frequency"]))


def _des_compare(case: Case, exp, got) -> Verdict:
    from .. import reference as R

    def ref(**over):
        c = {**case, **over}
        return R.desired(c["t"], c["q_home"], c["amplitude"], c["frequency"])

    f = case["frequency"]
    alts = (
        ("the frequency is used as an angular frequency: ω = 2π f (f in Hz)",
         lambda: ref(frequency=f / (2 * np.pi))),
        ("q̇_des is missing the chain-rule factor ω: d/dt sin(ωt) = ω cos(ωt)",
         lambda: (lambda q, v, a: (q, v / (2 * np.pi * f), a))(*ref())),
    )
    names = ("q_des", "qd_des", "qdd_des")
    units = ("rad", "rad/s", "rad/s²")
    for i in range(3):
        diagnoses = tuple((msg, (lambda a, j: lambda c: np.asarray(a()[j], float))(alt, i))
                          for msg, alt in alts)
        v = compare_arrays(case, exp[i], got[i], what=names[i], unit=units[i],
                           rtol=1e-9, atol=1e-12, diagnoses=diagnoses)
        if not v.passed:
            return v
    return Verdict(True, "q_des, qd_des, qdd_des match the reference")


# --- computed_torque ----------------------------------------------------------

def _ct_cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
    lab = manifest.lab()
    home = list(lab.q_home) + [0.02, 0.02]
    cases = [{"q": home, "qd": [0.4, -0.3, 0.2, 0.5, -0.6, 0.3, -0.2, 0.0, 0.0],
              "q_des": list(lab.q_home + 0.02), "qd_des": [0.3] * ARM,
              "qdd_des": [-1.5, 2.0, -1.0, 1.2, -2.5, 0.8, 1.6],
              "kp": list(lab.kp), "kd": list(lab.kd)}]
    for _ in range(4 if hidden else 2):
        q = harness.random_q(rng)
        cases.append({
            "q": q, "qd": harness.random_vec(rng, 9, 1.0),
            "q_des": list(map(float, np.array(q[:ARM]) + rng.uniform(-0.1, 0.1, ARM))),
            "qd_des": harness.random_vec(rng, ARM, 1.0),
            "qdd_des": harness.random_vec(rng, ARM, 3.0),
            "kp": list(map(float, rng.uniform(20, 400, ARM))),
            "kd": list(map(float, rng.uniform(2, 40, ARM))),
        })
    return cases


_CT_ARGS = ("q_des", "qd_des", "qdd_des", "kp", "kd")


def _ct_call(fn, case: Case):
    m = harness.fresh_model()
    d = harness.forwarded_data(m, case["q"], case["qd"])
    return as_result(fn(m, d, *(np.array(case[k]) for k in _CT_ARGS)))


def _ct_ref(case: Case, damping_comp: bool = True) -> np.ndarray:
    from .. import reference as R

    m = harness.fresh_model()
    d = harness.forwarded_data(m, case["q"], case["qd"])
    return R.computed_torque(m, d, *(np.array(case[k]) for k in _CT_ARGS),
                             damping_comp=damping_comp)


def _ct_expect(case: Case):
    return (_ct_ref(case),)


def _ct_compare(case: Case, exp, got) -> Verdict:
    from .. import reference as R

    rtol, atol = tolerances()
    m = harness.fresh_model()
    a = {k: np.array(case[k]) for k in _CT_ARGS}
    q, qd = np.array(case["q"]), np.array(case["qd"])
    tau = exp[0]
    fb = a["kp"] * (a["q_des"] - q[:ARM]) + a["kd"] * (a["qd_des"] - qd[:ARM])
    arm = m.dof_armature[:ARM] * a["qdd_des"]
    damp = m.dof_damping[:ARM] * qd[:ARM]
    bias = R.bias(m, q, qd)[:ARM]
    M = R.mass_matrix(m, q)[:ARM, :ARM]
    return compare_arrays(
        case, tau, got[0], what="computed torque", unit="N·m", rtol=rtol, atol=atol,
        diagnoses=(
            ("joint damping is not compensated — MuJoCo applies −damping ⊙ q̇ as a passive "
             "force (qfrc_passive), in neither qfrc_bias nor mj_rne; add m.dof_damping[:7] * q̇",
             lambda c: _ct_ref(c, damping_comp=False)),
            ("M lacks the armature — mj_rne (or M e_i from it) excludes dof_armature; use "
             "mj_fullM, or add m.dof_armature[:7] * q̈_des",
             lambda c: tau - arm),
            ("M lacks the armature and the damping term is missing: mj_rne(flg_acc=1) with "
             "qacc = q̈_des gives (M − diag(armature)) q̈_des + bias, nothing for damping",
             lambda c: tau - arm - damp),
            ("the bias C(q, q̇)q̇ + g(q) is missing: add d.qfrc_bias[:7]",
             lambda c: tau - bias),
            ("gravity only — C(q, q̇)q̇ is missing; qfrc_bias holds both, use all of it",
             lambda c: tau - bias + R.gravity(m, q)[:ARM]),
            ("the error has the wrong sign: e = q_des − q and ė = q̇_des − q̇",
             lambda c: tau - 2 * fb),
            ("the feedback is M-weighted, M (q̈_des + Kp e + Kd ė): this module's law (the "
             "seed's) adds Kp e + Kd ė unweighted, with Kp in N·m/rad",
             lambda c: tau - fb + M @ fb),
            ("the damping term has the wrong sign: + m.dof_damping ⊙ q̇ cancels the passive "
             "−damping ⊙ q̇",
             lambda c: tau - 2 * damp),
        ),
    )


# --- run_tracking -------------------------------------------------------------

_TRACK_KW = ("kp", "kd", "duration", "payload_mass", "mass_scale", "damping_comp",
             "start_on_trajectory", "clip_torque")


def _track_case(controller: str, **over) -> Case:
    lab, ct = manifest.lab(), manifest.computed_torque()
    c = {"controller": controller, "kp": list(lab.kp), "kd": list(lab.kd),
         "duration": ct.duration, "payload_mass": 0.0, "mass_scale": 1.0,
         "damping_comp": True, "start_on_trajectory": False, "clip_torque": False}
    c.update(over)
    return c


def _gains(rng: np.random.Generator) -> dict:
    lab = manifest.lab()
    s, r = float(rng.uniform(0.7, 1.5)), float(rng.uniform(0.8, 1.3))
    return {"kp": list(map(float, lab.kp * s)), "kd": list(map(float, lab.kd * s * r)),
            "duration": float(rng.choice([3.0, 3.5, 4.0]))}


def _track_cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
    """Case 0: computed torque at the defaults; case 1: PD + gravity comp at the defaults
    (ct_beats_pdg divides their RMS errors); hidden: both at other gains and durations."""
    out = [_track_case("ct"), _track_case("pdg")]
    if hidden:
        out.append(_track_case("ct", **_gains(rng), start_on_trajectory=bool(rng.random() < 0.5)))
        out.append(_track_case("pdg", **_gains(rng)))
    return out


def _options_cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
    """The pitfalls the notebook measures: no damping comp, start on the trajectory, clipping."""
    lab = manifest.lab()
    out = [_track_case("ct", damping_comp=False),
           _track_case("ct", start_on_trajectory=True),
           _track_case("ct", kp=list(lab.kp * 2), kd=list(lab.kd * 2), clip_torque=True,
                       duration=2.0)]
    if hidden:
        out.append(_track_case("pdg", **_gains(rng), start_on_trajectory=True))
        out.append(_track_case("ct", **_gains(rng), damping_comp=bool(rng.random() < 0.5),
                               clip_torque=True))
    return out


def _model_error_cases(rng: np.random.Generator, hidden: bool) -> list[Case]:
    """The controller's model is wrong: an unmodeled payload, link masses off by mass_error."""
    lab, ct = manifest.lab(), manifest.computed_torque()
    out = [_track_case("ct", payload_mass=lab.payload_mass),
           _track_case("ct", mass_scale=1.0 + ct.mass_error)]
    if hidden:
        out.append(_track_case("ct", payload_mass=float(rng.uniform(0.1, 0.5)),
                               mass_scale=float(rng.choice([-1, 1]) * rng.uniform(0.03, 0.15) + 1),
                               duration=float(rng.choice([3.0, 3.5, 4.0]))))
        out.append(_track_case("pdg", mass_scale=float(rng.uniform(0.85, 0.95)),
                               duration=3.0))
    return out


def _track_call(fn, case: Case):
    kw = {k: case[k] for k in _TRACK_KW}
    kw["kp"], kw["kd"] = np.array(case["kp"]), np.array(case["kd"])
    return as_result(fn(case["controller"], **kw), 3)


def _ref_kwargs(case: Case, **over) -> dict:
    kw = {k: case[k] for k in _TRACK_KW}
    kw.update(over)
    return kw


def _track_ref(case: Case, **over):
    from .. import reference as R

    kw = _ref_kwargs(case, **over)
    controller = kw.pop("controller", case["controller"])
    r = R.run_tracking(controller, **kw)
    return r.t, r.err, r.tau


def _track_expect(case: Case):
    return _track_ref(case)


def traj_tolerance(ref: np.ndarray) -> float:
    """Trajectory tolerance: ``traj_rtol`` of the reference's own excursion, plus ``atol``.

    Measured at the defaults (computed torque, max|e_ref| 0.057 rad from the start
    transient): a legitimate variant (a separate controller model refreshed with
    mj_forward) agrees bit for bit; a one-step-stale M and qfrc_bias is ~30× over.
    """
    th = manifest.thresholds()
    return th["traj_rtol"] * float(np.max(np.abs(ref))) + th["atol"]


def _label(case: Case) -> str:
    name = {"ct": "computed torque", "pdg": "PD + gravity comp"}.get(case["controller"],
                                                                      case["controller"])
    extra = [k for k in ("start_on_trajectory", "clip_torque") if case[k]]
    if case["controller"] == "ct" and not case["damping_comp"]:
        extra.append("damping_comp=False")
    if case["payload_mass"]:
        extra.append(f"payload {case['payload_mass']:.3g} kg")
    if case["mass_scale"] != 1.0:
        extra.append(f"mass ×{case['mass_scale']:.3g}")
    return name + (f" ({', '.join(extra)})" if extra else "")


def _err_diagnoses(case: Case, t: np.ndarray, e_ref: np.ndarray) -> tuple:
    """(message, the err trajectory that mistake gives); each runs the reference once, lazily."""
    from .. import reference as R

    def when(cond, **over):
        return lambda c: _track_ref(c, **over)[1] if cond else None

    def sampled_at_tk(c):
        now = np.array([R.desired(tk)[0] for tk in t])
        nxt = np.array([R.desired(tk + manifest.lab().timestep)[0] for tk in t])
        return e_ref + nxt - now

    other = {"ct": "pdg", "pdg": "ct"}.get(case["controller"], "ct")
    return (
        ("err is measured against q_des(t_k); after the step the arm is at t_k + dt, so "
         "compare with q_des(t_k + dt)", sampled_at_tk),
        (f"the controller is swapped: {case['controller']!r} ran the {other!r} law",
         when(True, controller=other)),
        ("damping_comp is ignored: with damping_comp=False leave out m.dof_damping ⊙ q̇, "
         "with True add it", when(case["controller"] == "ct", damping_comp=not case["damping_comp"])),
        ("start_on_trajectory is ignored: True starts with q̇ = q̇_des(0), False at rest",
         when(True, start_on_trajectory=not case["start_on_trajectory"])),
        ("M and qfrc_bias are one step stale — τ was computed after a plain mj_step; use "
         "mj_step1 → τ → mj_step2", when(True, stale_state=True)),
        ("mass_scale is ignored: the controller's model must have body_mass and body_inertia "
         "× mass_scale", when(case["mass_scale"] != 1.0, mass_scale=1.0)),
        ("only body_mass is scaled: scale body_inertia by mass_scale too",
         when(case["mass_scale"] != 1.0, scale_inertia=False)),
        ("the payload is missing from the plant: load it with model.load_model(payload_mass=…)",
         when(case["payload_mass"] > 0, payload_mass=0.0)),
        ("clip_torque is ignored: clip the applied τ to ±torque_limit when it is True, "
         "not otherwise", when(True, clip_torque=not case["clip_torque"])),
    )


def _tau_diagnoses(case: Case, tau_ref: np.ndarray) -> tuple:
    lim = manifest.computed_torque().torque_limit
    return (
        ("tau holds the clipped torque; return what the controller commanded, before clipping",
         lambda c: np.clip(tau_ref, -lim, lim)),
    )


def _track_compare(case: Case, exp, got) -> Verdict:
    t_ref, e_ref, tau_ref = exp
    t, e, tau = got
    if t.shape != t_ref.shape:
        return Verdict(False, f"t: expected shape {t_ref.shape} (duration / timestep), got {t.shape}")
    if not np.allclose(t, t_ref, atol=1e-9):
        return Verdict(False, f"t: expected the start time of each step, k·dt from 0 to "
                              f"{t_ref[-1]:.3f} s; got {t[0]:.4g} … {t[-1]:.4g} s")
    label = _label(case)
    v = compare_arrays(case, e_ref, e, what=f"error trajectory, {label}", unit="rad",
                       rtol=0.0, atol=traj_tolerance(e_ref),
                       diagnoses=_err_diagnoses(case, t_ref, e_ref))
    if not v.passed:
        return _where(v, t_ref, e_ref, e)
    vt = compare_arrays(case, tau_ref, tau, what=f"commanded torque, {label}", unit="N·m",
                        rtol=0.0, atol=traj_tolerance(tau_ref),
                        diagnoses=_tau_diagnoses(case, tau_ref))
    if not vt.passed:
        return _where(vt, t_ref, tau_ref, tau)
    return Verdict(True, f"{v.message}; {vt.message}")


def _where(v: Verdict, t: np.ndarray, ref: np.ndarray, got: np.ndarray) -> Verdict:
    """Add where the largest difference is: the array previews show only the first samples."""
    if ref.shape != got.shape or not np.all(np.isfinite(got)):
        return v
    k, j = np.unravel_index(int(np.argmax(np.abs(got - ref))), ref.shape)
    return Verdict(False, f"{v.message} Largest difference at t = {t[k]:.3f} s, joint {j + 1}.")


CHECKS = (
    FunctionCheck("ct_desired", "desired trajectory and its derivatives", 1,
                  "desired_trajectory", _des_cases, _des_call, _des_expect, _des_compare),
    FunctionCheck("ct_torque", "computed-torque law from the current state", 3,
                  "computed_torque", _ct_cases, _ct_call, _ct_expect, _ct_compare),
    FunctionCheck("track", "computed torque and PD + gravity comp runs match the reference", 3,
                  "run_tracking", _track_cases, _track_call, _track_expect, _track_compare,
                  depends=("desired_trajectory", "computed_torque")),
    FunctionCheck("track_options", "damping comp off, start on the trajectory, clipping", 2,
                  "run_tracking", _options_cases, _track_call, _track_expect, _track_compare,
                  depends=("desired_trajectory", "computed_torque")),
    FunctionCheck("track_model_error", "the controller's model is wrong (payload, masses)", 2,
                  "run_tracking", _model_error_cases, _track_call, _track_expect,
                  _track_compare, depends=("desired_trajectory", "computed_torque")),
    # On the student's own default runs of `track`: case 0 computed torque, case 1 PD + G.
    ArtifactCheck("ct_beats_pdg", "computed torque tracks ≥ 10× better than PD + gravity comp "
                  "after the start transient", 1,
                  "ratio", {"from": "track", "num_case": 1, "den_case": 0,
                            "stat": "rms_after_settle", "label": "RMS error after t = 2 s", "min": "ct_improvement_min"}),
    ArtifactCheck("ct_torque_limits", "the default computed-torque run stays within the "
                  "Panda's torque limits", 1,
                  "threshold", {"from": "track", "case": 0, "stat": "peak_torque_ratio", "label": "peak |τ| / limit",
                                "max": "ct_torque_ratio_max"}),
    # y data of each gid = column `column` of err (output 1) of the reference result of
    # `check` case `case`, untransformed; x data = t (output 0).
    ArtifactCheck("ct_figure", "figures/day4_computed_torque.png shows the four series", 2,
                  "figure", {"file": FIGURE, "x_output": 0, "series": {
                      f"j{j + 1}_{tag}": {"check": "track", "case": case, "output": 1,
                                          "column": j, "transform": "raw"}
                      for j in (1, 3) for tag, case in (("ct", 0), ("pdg", 1))}}),
    ArtifactCheck("ct_metrics", "metrics.csv holds the side quest's row with the recomputed "
                  "value", 1,
                  "metrics", {"n_steps": 2500, "rows": {
                      "day4_ct": {"experiment": "computed_torque_vs_pdg",
                                  "controller": "computed_torque", "metric": "rms_ratio_x",
                                  "value": "rms_ratio"}}}),
)


def _tracking(result):
    from .. import reference as R

    t, err, tau = (np.asarray(x, float) for x in result)
    return R.TrackingResult(t, err, tau)


def stat_rms_after_settle(result) -> float:
    """RMS tracking error (rad, all 7 joints) for t ≥ settle_time of a run_tracking result."""
    return _tracking(result).rms(after=manifest.computed_torque().settle_time)


def stat_peak_torque_ratio(result) -> float:
    """max_k,i |τ_i| / limit_i of a run_tracking result (above 1: beyond the Panda's limits)."""
    return _tracking(result).peak_torque_ratio()


def recompute_rms_ratio() -> float:
    """rms_ratio_x at the manifest defaults: RMS after settle of PD + G over computed torque."""
    from .. import reference as R

    after = manifest.computed_torque().settle_time
    return R.run_tracking("pdg").rms(after) / R.run_tracking("ct").rms(after)


def student_rms_ratio(results) -> float:
    """rms_ratio_x from the student's own default runs (track case 1 over case 0)."""
    r = results["track"]
    return stat_rms_after_settle(r[1]) / stat_rms_after_settle(r[0])


ASSIGNMENT = Assignment(NAME, "Computed torque (side quest)", EXERCISES, CHECKS)
