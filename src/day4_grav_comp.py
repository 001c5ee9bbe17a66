#!/usr/bin/env python
# GENERATED FILE: do not edit. Generated from solutions/03_gravity_comp_lab.ipynb by `make release`
# (python -m grader.release); edit the notebook and re-run `make release` instead.
#
# Run from the repository root:  .venv/bin/python src/day4_grav_comp.py
# It writes figures/ and metrics/metrics.csv under the repository root (day4.outputs).

import sys
from pathlib import Path

try:
    import grader  # noqa: F401  (installed into .venv, editable, by `make venv`)
except ImportError:  # a bare checkout: the package sits at the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


# # Day 4 · Lab — gravity compensation + joint-space PD on the Panda
#
# **What you build.** A torque controller that holds the Franka Panda still at a pose against gravity
# using MuJoCo's bias forces, with a joint-space PD on top that rejects a 1 N push on the hand.
# You compare it with the same PD *without* gravity compensation, then test it against a robot
# that is heavier than the controller believes (an unmodeled payload).
#
# **What you hand in.** This notebook, executed: the figure `figures/day4_tracking_error.png`
# (joint 2 and joint 4 error, with and without gravity comp), the console line
# *"Mean tracking error reduced from A rad to B rad (Z× improvement)"*, and two rows in
# `metrics/metrics.csv`. The autograder re-runs your notebook, calls your functions at hidden poses,
# gains, pushes and payloads, and recomputes every number — printing the right line is not enough.
#
# **Exercises** (fill the body where it says `TODO`; a self-check cell follows each one):
#
# | function | signature (units, shapes) | what it does |
# |---|---|---|
# | `gravity_comp_torque` | `gravity_comp_torque(m: MjModel, d: MjData) -> np.ndarray  # (7,) N·m` | Torques that cancel the bias C(q, q̇)q̇ + g(q) on the 7 arm joints at d's current state. d's position and velocity stages are already computed (after mj_step1). |
# | `pd_torque` | `pd_torque(q, qd, q_des, kp, kd) -> np.ndarray  # (7,) N·m; q, q_des rad, qd rad/s` | Joint-space PD toward a fixed target: Kp (q_des − q) − Kd q̇ (element-wise gains). |
# | `run_controller` | `run_controller(use_grav_comp: bool, push_force: float = 1.0, *, q_home=Q_HOME, kp=KP, kd=KD, payload_mass: float = 0.0, duration: float = 5.0, actuation: bool = False) -> (t, err)` | Simulate the lab: hold q_home with PD (+ gravity comp) while a push_force N push along world x acts on the hand for t ∈ [2, 3) s; the plant carries payload_mass kg that the controller does not know. t: (n,) s at the start of each step; err: (n, 7) rad, q − q_home after each step; n = duration / 0.002. actuation=True keeps the Menagerie servos on (only to reproduce the seed's bug). |
# | `steady_state_error` | `steady_state_error(t, err, window=(4.0, 5.0), joints=(1, 3)) -> float  # rad` | Mean |err| over samples with window[0] < t ≤ window[1] on the given joints (0-based: joints 2 and 4). |
#
# Conventions: `m`, `d` are `mujoco.MjModel`, `mujoco.MjData`; the Panda has nq = nv = 9
# (7 arm hinges + 2 finger slides); torques in N·m, angles in rad, time in s. Gains are
# element-wise arrays of 7.

import mujoco
import numpy as np
import matplotlib.pyplot as plt

from day4 import manifest, metrics, model, outputs, plots
from day4.selfcheck import check

LAB = manifest.lab()                       # every constant comes from environment.toml
Q_HOME, KP, KD = LAB.q_home, LAB.kp, LAB.kd
print(model.describe())
print("Q_HOME =", Q_HOME)
print("KP =", KP, " KD =", KD)


# ## Step 0 — switch the servos off
#
# The Menagerie Panda is not a bare torque-controlled arm: each joint has a **position servo**
# (`<general>` actuator with `biastype="affine"`). With `ctrl = 0` those servos pull the arm towards
# q = 0 — in *both* of the lab's runs — and they are far stiffer than our PD. Run the seed's code
# verbatim and the servos win: it prints `Improvement: 1.0x` (see *Common failures* below).
#
# We write our own torques into `d.qfrc_applied`, so we disable actuation entirely with the
# `mjDSBL_ACTUATION` flag. `model.load_model()` does that by default; `actuation=True` keeps them.

servo = model.load_model(actuation=True)
print("actuators:", servo.nu, "| servo stiffness kp (N·m/rad):", servo.actuator_gainprm[:7, 0])
print("force range joints 1-7 (N·m):", servo.actuator_forcerange[:7, 1])
m = model.load_model()                     # servos off: the model for the whole lab
off = bool(m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_ACTUATION)
print("actuation disabled in m:", off, "| timestep:", m.opt.timestep, "s")


# ## Step 1 — gravity compensation from the *current* state
#
# `mj_rne(m, d, 0, out)` and `d.qfrc_bias` both give the bias force C(q, q̇)q̇ + g(q): the
# torque the joints must supply just to keep q̈ = 0. Applying exactly that cancels gravity (and the
# small velocity coupling), so whatever else we command acts on a "weightless" arm.
#
# The catch is *when* it is computed. `d.qfrc_bias` is filled in during `mj_step`'s first stage, so
# right after `mj_step` it describes the state **before** that step. The fix is MuJoCo's split step:
#
# ```
# mj_step1(m, d)      # position + velocity stages at the current state → qfrc_bias is current
# d.qfrc_applied = …  # your torques, computed from that state
# mj_step2(m, d)      # acceleration stage + integration
# ```
#
# So your function receives a `d` whose position and velocity stages are already current.

def gravity_comp_torque(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """Torques (N·m, shape (7,)) cancelling C(q, q̇)q̇ + g(q) on the arm joints.

    d's position and velocity stages are current (called after mj_step1).
    Example: at Q_HOME with q̇ = 0 this is g(q)[:7].
    """
    return d.qfrc_bias[:7].copy()


# ## Step 2 — joint-space PD
#
# τ_PD = K_p (q_des − q) − K_d q̇ pulls each joint toward its target and damps its velocity.
# Alone, it can only hold a pose against gravity by *being displaced*: the steady-state error is
# whatever deflection makes K_p e equal the gravity torque.

def pd_torque(q, qd, q_des, kp, kd) -> np.ndarray:
    """τ = Kp (q_des − q) − Kd q̇ (N·m, shape (7,)); q, q_des in rad, qd in rad/s."""
    return kp * (q_des - q) - kd * qd


# ## Step 3 — the simulation loop
#
# One run of the lab, as in the seed: start at `q_home` at rest, hold it for `duration` seconds,
# and push the hand with `push_force` newtons along world x for t ∈ [2, 3) s
# (`d.xfrc_applied` on body `hand`). Record `t[k] = k·dt` and the error after each step.
#
# Two models: the **plant** (what is simulated, possibly carrying `payload_mass` kg at the hand)
# and the **controller's model** (the nominal Panda). The gravity term must come from the
# controller's model evaluated at the plant's current state — a real controller cannot know about
# the payload. With no payload both are the same model, but keep them separate anyway.

def run_controller(use_grav_comp: bool, push_force: float = 1.0, *, q_home=Q_HOME, kp=KP,
                   kd=KD, payload_mass: float = 0.0, duration: float = 5.0,
                   actuation: bool = False):
    """Hold q_home with PD (+ gravity comp) under a push; return (t, err).

    t: (n,) s, start time of each step; err: (n, 7) rad, q − q_home after each step.
    """
    plant = model.load_model(payload_mass=payload_mass, actuation=actuation)
    d = mujoco.MjData(plant)
    ctrl = model.load_model(actuation=actuation)   # the controller's (nominal) model
    cd = mujoco.MjData(ctrl)
    hand = mujoco.mj_name2id(plant, mujoco.mjtObj.mjOBJ_BODY, "hand")
    assert hand >= 0, "no body named 'hand'"

    d.qpos[:7] = q_home
    mujoco.mj_forward(plant, d)
    dt = plant.opt.timestep
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    err = np.zeros((n, 7))
    for k in range(n):
        mujoco.mj_step1(plant, d)                  # stages at the current state
        tau = pd_torque(d.qpos[:7], d.qvel[:7], q_home, kp, kd)
        if use_grav_comp:
            cd.qpos[:], cd.qvel[:] = d.qpos, d.qvel
            mujoco.mj_forward(ctrl, cd)            # controller's model, plant's state
            tau = tau + gravity_comp_torque(ctrl, cd)
        d.qfrc_applied[:7] = tau
        d.xfrc_applied[hand, :3] = (push_force, 0.0, 0.0) if 2.0 <= t[k] < 3.0 else 0.0
        mujoco.mj_step2(plant, d)
        err[k] = d.qpos[:7] - q_home
    return t, err


# ## Step 4 — one number per run
#
# The seed measures the steady state as the mean |error| over the last second (t > 4 s). We grade
# the two joints gravity loads most and that the figure shows: joints 2 and 4 (0-based indices 1
# and 3).

def steady_state_error(t, err, window=(4.0, 5.0), joints=(1, 3)) -> float:
    """Mean |err| (rad) over window[0] < t ≤ window[1] on the given joints."""
    t, err = np.asarray(t), np.asarray(err)
    mask = (t > window[0]) & (t <= window[1])
    return float(np.mean(np.abs(err[mask][:, list(joints)])))


# ## Step 5 — with and without gravity compensation
#
# Both runs use the same pose, gains and push; only `use_grav_comp` differs.

print("Run 1: PD only (no gravity comp)...")
t, err_no_gc = run_controller(use_grav_comp=False)
print("Run 2: PD + gravity compensation...")
_, err_gc = run_controller(use_grav_comp=True)
a, b = steady_state_error(t, err_no_gc), steady_state_error(t, err_gc)
improvement = a / b
print(f"Mean tracking error reduced from {a:.3g} rad to {b:.2g} rad ({improvement:.3g}× improvement)")


# Read that ratio with care. Without compensation the PD sags until K_p e balances gravity, and
# it stays there. *With* compensation the controller's model is exact, so the arm holds `Q_HOME`
# exactly — the error stays at machine precision until the push. B is not a "steady-state error"
# at all: it is the tail of the push transient, still decaying through the [4, 5] s window. The
# huge ratio says only how far that tail has decayed. The next cell measures it.

before = np.abs(err_gc[t < 2.0][:, [1, 3]]).max()
at = lambda s: np.abs(err_gc[np.searchsorted(t, s), [1, 3]]).max()
held = "below 1e-12 rad (machine precision)" if before < 1e-12 else f"{before:.1g} rad"
print(f"with gravity comp, max |e| (joints 2, 4): before the push {held}, "
      f"t = 3 s {at(3.0):.1g} rad, t = 4 s {at(4.0):.1g} rad, end {np.abs(err_gc[-1, [1, 3]]).max():.1g} rad")
print(f"without, the sag: joint 2 {np.abs(err_no_gc[-1, 1]):.3f} rad, joint 4 {np.abs(err_no_gc[-1, 3]):.3f} rad; "
      f"mean over all 7 joints {np.mean(np.abs(err_no_gc[t > 4.0])):.3f} rad")


# The uncompensated sag is real but smaller than the seed claims (it says the arm drifts to ≥ 0.2
# rad; the cell above prints what this model does with the seed's gains). The grading threshold for
# "without" is therefore set from measurement in `environment.toml`, not from the seed.
#
# ## Step 6 — the figure
#
# A 1 N push moves the arm by about a milliradian — invisible next to a 0.15 rad sag on one linear
# axis. The left column uses a log |error| axis (the compensated arm sits at the floor, 1e-12 rad,
# until the push); the right column zooms on the push as the change from each run's pre-push
# value.

title = (f"Joint-tracking error: PD only vs PD + gravity comp — "
         f"{a:.3g} → {b:.2g} rad ({improvement:.3g}× improvement)")
fig_path = outputs.figure_path("day4_tracking_error.png")
fig = plots.plot_tracking_error(t, err_no_gc, err_gc, push_window=LAB.push_window, title=title,
                                path=fig_path)
plt.close(fig)   # shown once, by the next cell, whatever the matplotlib backend
print("Wrote", fig_path.relative_to(outputs.root()))


# ## Step 7 — reality check: an unmodeled payload
#
# Real robots carry things. Give the plant a 0.25 kg mass 0.1 m beyond the hand that the controller's
# model does not have (`payload_mass`): gravity compensation is now only approximately right, and the
# PD must absorb the rest.

pm = LAB.payload_mass
_, perr_no_gc = run_controller(False, payload_mass=pm)
_, perr_gc = run_controller(True, payload_mass=pm)
pa, pb = steady_state_error(t, perr_no_gc), steady_state_error(t, perr_gc)
payload_improvement = pa / pb
print(f"With an unmodeled {pm} kg payload:")
print(f"Mean tracking error reduced from {pa:.3g} rad to {pb:.2g} rad ({payload_improvement:.3g}× improvement)")


# That is the honest version of the seed's "~18×": a controller whose model is slightly wrong
# still removes most of the gravity error, and what is left is the payload's own weight divided by
# the PD stiffness.
#
# ## Step 8 — log the result
#
# Each experiment appends one row to `metrics/metrics.csv` (columns: `run_id, date, day, experiment,
# git_sha, seed, robot, controller, n_steps, n_runs, metric, value, notes`). `metrics.log_row`
# writes it atomically and replaces the row of the same `run_id`, commit and metric when you re-run,
# instead of piling duplicates. `git_sha` is the current commit (`nogit` outside a repository).

n_steps = len(t)
rows = [
    metrics.log_row(run_id="day4_gc_pd", experiment="grav_comp_vs_no", controller="pd_grav",
                    n_steps=n_steps, metric="improvement_x", value=improvement, notes="kp200_kd20"),
    metrics.log_row(run_id="day4_gc_pd_payload", experiment="grav_comp_payload",
                    controller="pd_grav", n_steps=n_steps, metric="improvement_x",
                    value=payload_improvement, notes=f"payload{pm}kg_kp200_kd20"),
]
for r in rows:
    print(r["run_id"], r["metric"], r["value"], "→", outputs.metrics_path().relative_to(outputs.root()))


# ## Common failures
#
# **`Improvement: 1.0x` with the seed's code.** *Symptom:* both runs end at the same error. *Cause:*
# not `tau_gc` applied in both runs (the seed's guess) but the Menagerie position servos: with
# `ctrl = 0` they pull every joint toward 0 in both runs, and they are 20× stiffer than the PD.
# *Fix:* disable actuation (`mjDSBL_ACTUATION`, Step 0). The next cell reproduces it with your own
# `run_controller`.

# **Gravity comp one step stale.** *Symptom:* the compensated run is slightly worse than it
# should be and the grader's `run_gc` check fails while the thresholds pass. *Cause:* reading
# `d.qfrc_bias` after a plain `mj_step` — it describes the previous state. *Fix:*
# `mj_step1` → torques → `mj_step2` (Step 1); `01_mj_rne` measures the staleness.
#
# **The arm collapses / error explodes.** *Symptom:* errors of radians or NaN. *Cause:* the gravity
# term subtracted (τ = PD − qfrc_bias doubles gravity instead of cancelling it), or K_p far too high
# for dt = 0.002 s. *Fix:* `+ gravity_comp_torque(...)`; check `m.opt.timestep`.
#
# **No effect from the push.** *Symptom:* the right-hand panels are flat. *Cause:* `ee_body_id` is −1
# (the body name is wrong) or `xfrc_applied` is reset after being set. *Fix:* the body is `hand`;
# list names with `[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(m.nbody)]`.
