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
# (joint 2 and joint 4 error, with and without gravity comp), the console lines (the sag first,
# then the seed's *"Mean tracking error reduced from A rad to B rad (Z× improvement)"*, once for
# the exact model and once with an unmodeled payload), and three rows in `metrics/metrics.csv` (the sag, the payload residual and their ratio);
# then you commit it (Step 10 shows what, and the deliverable checklist).
#
# The autograder re-runs your notebook, calls your functions at hidden poses,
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
# **How to work.** Before each experiment a **Predict** box asks for an estimate you can make
# by hand (a line of algebra with numbers the notebook has already printed); the next cell
# measures it. Write your estimate down first.
#
# Reading: Modern Robotics §11.4.2 (multi-joint motion control with torque inputs: PD + gravity
# compensation, τ = K_p e − K_d q̇ + g(q), and its Lyapunov argument) and §8.1 (g(q) is ∂P/∂q).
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
# The servos stay in the model (the next cell prints their gains from `m`): the flag only stops
# MuJoCo from applying them.

m = model.load_model()                     # servos off: the model for the whole lab
print("actuators:", m.nu, "| servo stiffness kp (N·m/rad):", m.actuator_gainprm[:7, 0])
print("force range joints 1-7 (N·m):", m.actuator_forcerange[:7, 1])
off = bool(m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_ACTUATION)
print("actuation disabled in m:", off, "| timestep:", m.opt.timestep, "s")


# ### See the robot
#
# The lab holds the arm at `Q_HOME` and pushes the hand along world **x**. The render below
# (a side view: world x to the right, z up) numbers the seven joints at their axes and draws
# the push. Joints 2, 4 and 6 pitch the arm in this plane, so gravity loads them; the lab
# grades joints 2 and 4. (A render is for your eyes only: it is not graded, and where no
# OpenGL backend exists the cell prints one line and the notebook carries on.)

# ## Step 1 — gravity compensation from the *current* state
#
# `mj_rne(m, d, 0, out)` and `d.qfrc_bias` both give the bias force C(q, q̇)q̇ + g(q): the
# torque the joints must supply just to keep q̈ = 0.
#
# **Two definitions — know which one you use.** Modern Robotics (§11.4.2) and the course text's
# glossary define gravity compensation as **τ = g(q)**: the torque that holds the arm still
# against gravity, a pure function of the pose (in MuJoCo: the bias at q̇ = 0). This lab's
# `gravity_comp_torque` returns the whole bias **C(q, q̇)q̇ + g(q)**, because `qfrc_bias` hands
# you both at once after `mj_step1`. At rest the two are identical; while the arm moves they
# differ by the velocity term, which is quadratic in q̇: negligible while the lab holds its pose
# against a 1 N push, visible when the arm swings (Step 8 starts it 0.3 rad off target and
# measures the difference). They differ in one important way in theory: with τ = K_p e − K_d q̇ + g(q) the
# textbook Lyapunov function V = ½ q̇ᵀ M q̇ + ½ eᵀ K_p e obeys V̇ = −q̇ᵀ (K_d + D) q̇ ≤ 0
# (D the joints' damping; the skew-symmetry of Ṁ − 2C cancels the velocity terms), which proves convergence from any
# start; cancelling C q̇ as well leaves an extra ½ q̇ᵀ Ṁ q̇ in V̇ that has no sign. Either is
# correct gravity compensation for this lab: the grader compares your function with both
# references. Step 8 runs both.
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
    """The bias C(q, q̇)q̇ + g(q) on the 7 arm joints (N·m, shape (7,)), from d's current state.

    Gravity compensation in the form that also cancels the velocity term; the textbook form
    τ = g(q) (the bias at q̇ = 0) is equally accepted. d's position and velocity stages are
    current (called after mj_step1). At rest both forms are g(q)[:7] (at Q_HOME the elbow,
    joint 4, needs the most: the cell below Step 5's "Predict" prints it).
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
# the payload. With no payload both are the same model, but keep their `MjData` separate anyway.
#
# *How, in code (the idea; the exercise is yours):* the plant is
# `model.shared_model(payload_mass=payload_mass, actuation=actuation)` with its own `MjData`; the
# controller's model is `model.shared_model(actuation=actuation)` with a **second** `MjData`.
# The loop only reads the models — the state lives in `MjData` — so the process's shared,
# read-only models do; `model.load_model()` is for a model you change (a private copy of the
# whole Panda, meshes included, made on every call). Each
# step, after `mj_step1` on the plant, copy the plant's `qpos` and `qvel` into the controller's
# `MjData`, call `mj_forward` on the controller's model, and ask `gravity_comp_torque` there.
# The push is `d.xfrc_applied[hand, :3]` on the plant (zero it outside the window).

def run_controller(use_grav_comp: bool, push_force: float = 1.0, *, q_home=Q_HOME, kp=KP,
                   kd=KD, payload_mass: float = 0.0, duration: float = 5.0,
                   actuation: bool = False):
    """Hold q_home with PD (+ gravity comp) under a push; return (t, err).

    t: (n,) s, start time of each step; err: (n, 7) rad, q − q_home after each step.
    """
    # read only (the state lives in MjData): the shared models, no copy per call
    plant = model.shared_model(payload_mass=payload_mass, actuation=actuation)
    d = mujoco.MjData(plant)
    ctrl = model.shared_model(actuation=actuation)   # the controller's (nominal) model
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
#
# > **Predict.** Without compensation the PD holds the arm only by being displaced: at rest
# > K_p (q_home − q) = g(q), so the sag is **e = q − q_home ≈ −K_p⁻¹ g(q_home)**, joint by
# > joint (K_p is diagonal). The next cell prints g(Q_HOME) and K_p: divide the elbow's
# > torque by its gain. With exact compensation, predict the error before the push.

d0 = mujoco.MjData(m)
d0.qpos[:7] = Q_HOME
mujoco.mj_forward(m, d0)                                 # at rest: the bias is g(q)
g_home = gravity_comp_torque(m, d0)
sag_pred = -g_home / KP                                  # rad, (7,)
print("g(Q_HOME) (N·m):", np.round(g_home, 2) + 0.0)
print("K_p (N·m/rad):  ", KP)
print(f"predicted sag −K_p⁻¹ g: joint 4 = −{g_home[3]:.1f}/{KP[3]:g} = {sag_pred[3]:.3g} rad, "
      f"joint 2 = {sag_pred[1]:.3g} rad")


t, err_no_gc = run_controller(use_grav_comp=False)     # run 1: PD only (no gravity comp)
_, err_gc = run_controller(use_grav_comp=True)         # run 2: PD + gravity compensation
a, b = steady_state_error(t, err_no_gc), steady_state_error(t, err_gc)
improvement = a / b
print(f"PD alone sags {a:.3g} rad (mean |e| of joints 2 and 4 over t ∈ (4, 5] s; joint 4 "
      f"{abs(err_no_gc[-1, 3]):.3g} rad, predicted {abs(sag_pred[3]):.3g}); gravity comp removes the sag")
print(f"Mean tracking error reduced from {a:.3g} rad to {b:.2g} rad ({improvement:.3g}× improvement)")


# The *PD alone sags* line is the result: the sag, and how well the hand estimate predicted it.
# The line after it is the seed's, and its ratio needs care.
#
# Without compensation the PD sags until K_p e balances gravity, and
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


# The sag, joint by joint, against the prediction −K_p⁻¹ g(Q_HOME) (end of the run, after
# the push has died out):

sag_sim = err_no_gc[-1]
print("predicted −K_p⁻¹ g (rad):", np.round(sag_pred, 4) + 0.0)
print("simulated sag      (rad):", np.round(sag_sim, 4) + 0.0)
print(f"joint 4: predicted {sag_pred[3]:.4f}, simulated {sag_sim[3]:.4f} rad "
      f"({100 * (sag_sim[3] / sag_pred[3] - 1):.1f} % more)")
d0.qpos[:7] = Q_HOME + sag_sim
mujoco.mj_forward(m, d0)
print(f"at the sagged pose g₄ = {d0.qfrc_bias[3]:.2f} N·m and K_p₄ e₄ = {KP[3] * sag_sim[3]:.2f} N·m: "
      f"balanced to {abs(d0.qfrc_bias[3] + KP[3] * sag_sim[3]):.1g} N·m")


# The estimate is close on the loaded joints; the small remainder is not an error of the
# idea but of freezing g at `Q_HOME`: the sagged arm has a slightly different g (the last line:
# at the sagged pose K_p e balances g exactly). A stiffer PD sags less, in proportion:
#
# > **Predict.** Double K_p (and K_d): the sag should halve. Quarter it?

print(" K_p ×  | joint 4 sag: simulated   predicted −g₄/K_p₄ (rad)")
for f in (0.5, 1.0, 2.0, 4.0):
    _, e_f = run_controller(False, push_force=0.0, kp=f * KP, kd=f * KD, duration=3.0)
    print(f"{f:6.2g} | {e_f[-1, 3]:20.4f}   {-g_home[3] / (f * KP[3]):14.4f}")


# The sag scales as 1/K_p, as predicted (to the same few per cent as above), and it never
# reaches zero: a PD without gravity compensation needs an error to produce torque. Stiffer
# gains would shrink it, but they cost torque and bandwidth; gravity compensation removes it for
# free.

# The uncompensated sag is real but smaller than the seed claims (the seed says the arm drifts
# to at least the `SEED_CLAIM` value printed below; the cells above print what this model does
# with the seed's gains). The grading threshold for
# "without" is therefore set from measurement in `environment.toml`, not from the seed.

SEED_CLAIM = 0.2        # rad: the course text's "without, it drifts to ≥ 0.2 rad", quoted
SEED_IMPROVEMENT = 18.0  # the course text's "~18×" improvement, quoted
print(f"seed: without gravity comp the error drifts to ≥ {SEED_CLAIM} rad; measured mean {a:.3g} rad, "
      f"joint 4 {abs(err_no_gc[-1, 3]):.3g} rad; grading threshold {manifest.thresholds()['nogc_steady_min']:g} rad")
print(f"seed: ~{SEED_IMPROVEMENT:g}× improvement (quoted; Common failures runs the seed's loop)")


# ## Step 6 — reality check: an unmodeled payload
#
# Real robots carry things. Give the plant a payload the controller's model does not have
# (`payload_mass` kg, a small sphere `payload_offset` m beyond the hand, both from
# `environment.toml`; the next cell prints them): gravity compensation is now only
# approximately right, and the PD must absorb the rest.
#
# > **Predict.** The controller still cancels the arm's own gravity, so only the payload's
# > weight is left for the PD. A point mass m at the payload's position p(q) needs the joint
# > torques J_p(q)ᵀ (0, 0, m g) (J_p = ∂p/∂q, the 3 × 7 position Jacobian; g = 9.81 m/s²), and
# > the PD supplies them by an error **e ≈ −K_p⁻¹ J_pᵀ m g**. The next cell evaluates this at
# > `Q_HOME` with `mj_jac` on the plant's model.

pm = LAB.payload_mass
plant = model.shared_model(payload_mass=pm)             # the heavier robot (read only): the plant
dp = mujoco.MjData(plant)
dp.qpos[:7] = Q_HOME
mujoco.mj_forward(plant, dp)
pid = mujoco.mj_name2id(plant, mujoco.mjtObj.mjOBJ_BODY, "payload")
Jp = np.zeros((3, plant.nv))
mujoco.mj_jac(plant, dp, Jp, None, dp.xipos[pid], pid)  # ∂p/∂q at the payload's centre
g_payload = Jp[:, :7].T @ np.array([0.0, 0.0, pm * 9.81])
payload_pred = -g_payload / KP                            # rad, (7,)
print(f"payload {pm} kg, {LAB.payload_offset} m beyond the hand; J_pᵀ m g (N·m):", np.round(g_payload, 3) + 0.0)
print(f"predicted residual −K_p⁻¹ J_pᵀ m g on joints 2, 4 (rad): {np.round(payload_pred[[1, 3]], 5) + 0.0}; "
      f"mean |e| {np.mean(np.abs(payload_pred[[1, 3]])):.3g} rad")


_, perr_no_gc = run_controller(False, payload_mass=pm)
_, perr_gc = run_controller(True, payload_mass=pm)
pa, pb = steady_state_error(t, perr_no_gc), steady_state_error(t, perr_gc)
payload_improvement = pa / pb
print(f"With an unmodeled {pm} kg payload:")
print(f"Mean tracking error reduced from {pa:.3g} rad to {pb:.2g} rad ({payload_improvement:.3g}× improvement)")
print(f"residual with gravity comp: predicted {np.mean(np.abs(payload_pred[[1, 3]])):.3g} rad, measured {pb:.3g} rad")


# With the payload, gravity comp still removes most of the error (the ratio printed above), and
# what is left is the prediction: the payload's gravity torque J_pᵀ m g divided, joint by joint,
# by the PD stiffness K_p (the last line compares the two). The ratio is not a property of the
# controller: it depends on the payload you pick. The error *with* compensation grows in
# proportion to the mass, the error without it hardly changes, so the ratio falls:
#
# > **Predict.** Double the payload: the residual doubles, so the improvement roughly halves.

print("payload (kg) | no comp (rad) | comp (rad) | predicted K_p⁻¹ J_pᵀ m g | improvement")
for mass in (0.1, 0.25, 0.5, 1.0):
    plant_m = model.load_model(payload_mass=mass)
    dm_ = mujoco.MjData(plant_m)
    dm_.qpos[:7] = Q_HOME
    mujoco.mj_forward(plant_m, dm_)
    pid_m = mujoco.mj_name2id(plant_m, mujoco.mjtObj.mjOBJ_BODY, "payload")
    J_m = np.zeros((3, plant_m.nv))
    mujoco.mj_jac(plant_m, dm_, J_m, None, dm_.xipos[pid_m], pid_m)
    pred_m = np.mean(np.abs((J_m[:, :7].T @ [0.0, 0.0, mass * 9.81]) / KP)[[1, 3]])
    e0 = steady_state_error(t, run_controller(False, payload_mass=mass)[1])
    e1 = steady_state_error(t, run_controller(True, payload_mass=mass)[1])
    print(f"{mass:12.2f} | {e0:13.3g} | {e1:10.3g} | {pred_m:24.3g} | {e0 / e1:10.3g}×")


# So "Z× improvement" needs its payload attached: the table prints it for four masses (the
# lab logs the `payload_mass` of `environment.toml`). The seed's "~18×" (quoted in Step 5)
# reproduces from neither its code nor this model; what does hold is the mechanism: a wrong
# model leaves its own gravity error, divided by the gains.
#
# **On a real Panda.** libfranka's torque interface already compensates the arm's gravity
# inside the robot (you command τ on top of it, and add `franka::Model::coriolis()` yourself if
# you want C q̇); the payload enters through the end-effector load you configure
# (`franka::Robot::setLoad`, or Desk's end-effector settings). A wrong load setting is
# exactly this step: a gravity model that misses a mass, and a residual error K_p⁻¹ J_pᵀ Δm g.

# ## Step 7 — the figure
#
# A 1 N push moves the arm by about a milliradian (the right column, and the cell after the
# figure, measure it) — invisible next to the sag on one linear axis. Left: |error| on a log
# axis (the compensated arm sits at the labelled 1e-12 rad floor until the push). Middle: the
# sag in mrad for no compensation, exact compensation and compensation with the unmodeled
# payload, with the hand predictions −K_p⁻¹ g and −K_p⁻¹ J_pᵀ m g dashed. Right: the push, as
# the change from each run's pre-push value.

title = (f"PD alone sags {1e3 * a:.3g} mrad; gravity comp holds the pose "
         f"({pm} kg payload: {payload_improvement:.3g}× less error)")
fig_path = outputs.figure_path("day4_tracking_error.png")
fig = plots.plot_tracking_error(t, err_no_gc, err_gc, err_payload=perr_gc, sag_pred=sag_pred,
                                payload_pred=payload_pred, push_window=LAB.push_window,
                                title=title, path=fig_path)
plt.close(fig)   # shown once, by the next cell, whatever the matplotlib backend
print("Wrote", fig_path.relative_to(outputs.root()))


# ### Why the push deflects the two arms differently
#
# The right column shows different push deflections for the two controllers, though the push
# and the gains are the same. Two reasons, both predictable. At rest under a hand force f the
# joints feel J_hᵀ f (J_h the hand's position Jacobian, at its centre of mass where MuJoCo
# applies `xfrc_applied`), and:
#
# - **with exact compensation** the controller also cancels the *change* of gravity as the arm
#   moves, so the only stiffness is the PD's: **δq = K_p⁻¹ J_hᵀ f**, at `Q_HOME`;
# - **without it**, the arm sits at the sagged pose (another J_h) and gravity itself acts as a
#   spring: K_p (q_home − q) = g(q) − J_hᵀ f, so **δq = (K_p + ∂g/∂q)⁻¹ J_hᵀ f**. The
#   *gravity stiffness* ∂g/∂q can stiffen or soften a joint, depending on the pose.
#
# The cell computes both predictions (∂g/∂q by central differences) and the measured change
# just before the push ends (t = 3 s, the push's transient nearly settled):

hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
f_push = np.array([LAB.push_force, 0.0, 0.0])


def g_arm(q7):
    s = mujoco.MjData(m)
    s.qpos[:7] = q7
    mujoco.mj_forward(m, s)
    return s.qfrc_bias[:7].copy(), s


def push_deflection(q7, gravity_stiffness: bool):
    _, s = g_arm(q7)
    J = np.zeros((3, m.nv))
    mujoco.mj_jac(m, s, J, None, s.xipos[hand], hand)
    K = np.diag(KP)
    if gravity_stiffness:                       # ∂g/∂q by central differences
        h = 1e-6
        K = K + np.column_stack([(g_arm(q7 + h * e)[0] - g_arm(q7 - h * e)[0]) / (2 * h) for e in np.eye(7)])
    return np.linalg.solve(K, J[:, :7].T @ f_push)


k_pre, k_end = np.searchsorted(t, 1.99), np.searchsorted(t, 2.998)
for name, e, q7, gs in (("no comp", err_no_gc, Q_HOME + err_no_gc[k_pre], True),
                        ("exact comp", err_gc, Q_HOME, False)):
    pred = push_deflection(q7, gs)
    meas = e[k_end] - e[k_pre]
    print(f"{name:10s} joints 2, 4 (mrad): predicted {np.round(1e3 * pred[[1, 3]], 3) + 0.0}, "
          f"measured {np.round(1e3 * meas[[1, 3]], 3) + 0.0}")


# The predictions match the measured deflections closely (compare the two numbers in each row) (what is left is the
# push transient still decaying at t = 3 s): the difference between the controllers is the
# pose plus the gravity stiffness, not noise.
#
# ### See the sag
#
# The end states of the two runs side by side (same camera): without compensation the elbow
# (joint 4) has folded by the sag printed in Step 5, and the hand sits lower; with it the arm
# is at `Q_HOME`.

# ## Step 8 — energy, the two definitions, and the timestep
#
# **A Lyapunov function you can watch.** For a fixed target, V = ½ q̇ᵀ M(q) q̇ + ½ eᵀ K_p e
# (kinetic energy plus the PD's spring energy) is zero only at rest on target. With
# τ = K_p e − K_d q̇ + g(q) (the textbook form), V̇ = −q̇ᵀ (K_d + D) q̇ ≤ 0 exactly (D = the
# joints' damping); with the bias form (this lab's `gravity_comp_torque`) V̇ gains
# +½ q̇ᵀ Ṁ q̇, which has no sign. The helper below simulates the hold (no push) with either form,
# starting 0.3 rad off `Q_HOME` on every joint, and records V.
#
# > **Predict.** Does V ever rise in either run? How large is the extra ½ q̇ᵀ Ṁ q̇ next to the
# > dissipation q̇ᵀ (K_d + D) q̇ at this speed?

def gravity_only_torque(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """Textbook gravity compensation τ = g(q) on the arm (N·m, (7,)): the bias at q̇ = 0."""
    s = mujoco.MjData(m)
    s.qpos[:] = d.qpos
    mujoco.mj_forward(m, s)
    return s.qfrc_bias[:7].copy()


def simulate_hold(gc, q0, *, duration: float = 3.0, dt: float | None = None, kp=KP, kd=KD,
                  energy: bool = True):
    """PD (+ gc(m, d) if given) holding Q_HOME from q0 at rest, no push.

    Returns (t, err, V, extra, diss): V = ½q̇ᵀMq̇ + ½eᵀK_pe (J), extra = ½q̇ᵀṀq̇ and
    diss = q̇ᵀ(K_d + D)q̇ (W), each per step (zeros when energy=False: faster).
    """
    mm = model.load_model()
    if dt is not None:
        mm.opt.timestep = dt
    dd = mujoco.MjData(mm)
    dd.qpos[:7] = q0
    mujoco.mj_forward(mm, dd)
    n = int(round(duration / mm.opt.timestep))
    M, M_prev = np.zeros((mm.nv, mm.nv)), None
    err, V, extra, diss = np.zeros((n, 7)), np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(n):
        mujoco.mj_step1(mm, dd)
        tau = pd_torque(dd.qpos[:7], dd.qvel[:7], Q_HOME, kp, kd)
        dd.qfrc_applied[:7] = tau + (gc(mm, dd) if gc is not None else 0.0)
        mujoco.mj_step2(mm, dd)
        err[k] = dd.qpos[:7] - Q_HOME
        if not np.all(np.isfinite(err[k])) or np.abs(err[k]).max() > 10:
            err[k:] = np.inf
            V[k:] = np.inf
            break
        if not energy:
            continue
        mujoco.mj_forward(mm, dd)
        mujoco.mj_fullM(mm, dd, M)
        qd = dd.qvel[:7]
        V[k] = 0.5 * qd @ M[:7, :7] @ qd + 0.5 * err[k] @ (kp * err[k])
        diss[k] = qd @ ((kd + mm.dof_damping[:7]) * qd)
        if M_prev is not None:
            extra[k] = 0.5 * qd @ ((M[:7, :7] - M_prev) / mm.opt.timestep) @ qd
        M_prev = M[:7, :7].copy()
    return np.arange(n) * mm.opt.timestep, err, V, extra, diss


q_start = Q_HOME + 0.3
holds = {}
for name, gc in (("τ = PD + g(q)        ", gravity_only_torque), ("τ = PD + C q̇ + g(q)  ", gravity_comp_torque)):
    _, e_h, V, extra, diss = simulate_hold(gc, q_start)
    holds[name] = e_h
    moving = diss > 1e-6 * diss.max()
    print(f"{name}: V {V[0]:.3g} J → {'below 1e-9' if V[-1] < 1e-9 else f'{V[-1]:.3g}'} J after 3 s; "
          f"steps where V rose: {int((np.diff(V) > 1e-12).sum())}; "
          f"max |½q̇ᵀṀq̇| / q̇ᵀ(K_d+D)q̇ = {np.max(np.abs(extra[moving]) / diss[moving]):.2f}")
e_g, e_b = holds.values()
print(f"the two forms' trajectories differ by at most {np.abs(e_g - e_b).max():.2g} rad")


# V falls monotonically in both runs (the first two lines). For the textbook form that is a
# theorem; for the bias form it holds here because the extra term stays below the dissipation
# (the printed ratio is below 1: at these speeds Ṁ is small). Faster motions or lighter damping
# could break that, which is why MR's stability proof uses τ = g(q). The two forms' trajectories
# differ only by the amount printed on the last line.
#
# **The timestep.** The PD torque is computed once per step and held, so a too-large step
# makes the loop unstable.
#
# > **Predict.** Treat each joint as an inertia M_ii on a spring K_p and a damper K_d, all
# > explicit (the PD is in `qfrc_applied`). The semi-implicit Euler update is stable while
# > (K_p/M_ii) dt² + 2 (K_d/M_ii) dt < 4. Joint 5 has the smallest M_ii for its gains: solve
# > for dt with the M_ii the next cell prints.

d0.qpos[:7] = Q_HOME
d0.qvel[:] = 0.0
mujoco.mj_forward(m, d0)
Mfull = np.zeros((m.nv, m.nv))
mujoco.mj_fullM(m, d0, Mfull)
Mii = np.diag(Mfull)[:7]
a2, a1 = KP / Mii, 2 * KD / Mii                      # a2 dt² + a1 dt − 4 = 0
dt_max = (-a1 + np.sqrt(a1**2 + 16 * a2)) / (2 * a2)
print("M_ii at Q_HOME (kg·m²):", np.round(Mii, 3))
print("predicted stability limit per joint (s):", np.round(dt_max, 4))
print(f"smallest: joint {int(np.argmin(dt_max)) + 1}, dt < {dt_max.min():.3g} s "
      f"(the lab runs at {m.opt.timestep} s, {dt_max.min() / m.opt.timestep:.3g}× below it)")
print("  dt (s) | max |e| over the last second, PD + gravity comp started 0.05 rad off (rad)")
for dt in (0.002, 0.01, 0.02, 0.025, 0.0275, 0.03, 0.035):
    _, e_dt, *_ = simulate_hold(gravity_comp_torque, Q_HOME + 0.05, duration=3.0, dt=dt, energy=False)
    tail = np.abs(e_dt[-int(round(1.0 / dt)):]).max()
    print(f"{dt:8.4g} | " + ("holds: below 1e-6" if tail < 1e-6 else "UNSTABLE: above 0.05" if not tail < 0.05 else f"{tail:.1g}"))


# The loop holds up to the printed table's last stable step and blows up beyond it, close to
# the prediction from one joint's M_ii alone (the coupling in M and the implicit joint damping
# shift it a little). The lab's 0.002 s is far inside the stable region; a real Panda runs its
# torque loop at 1 kHz (dt = 0.001 s) for the same reason.

# ## Step 9 — log the result
#
# Each experiment appends one row to `metrics/metrics.csv` (columns: `run_id, date, day, experiment,
# git_sha, seed, robot, controller, n_steps, n_runs, metric, value, notes`). `metrics.log_row`
# writes it atomically and replaces the row of the same `run_id`, commit and metric when you re-run,
# instead of piling duplicates. `git_sha` is the current commit (`nogit` outside a repository).
#
# The lab logs the three numbers it is about: the PD-only sag (`day4_pd_sag`, Step 5's A), the
# residual that gravity comp leaves with the unmodeled payload (`day4_gc_payload_residual`,
# Step 6's K_p⁻¹ J_pᵀ m g), and that run's improvement ratio (`day4_gc_pd_payload`). The
# exact-model ratio of Step 5 is not logged: it says only how far the push transient has decayed.

n_steps = len(t)
rows = [
    metrics.log_row(run_id="day4_pd_sag", experiment="grav_comp_vs_no", controller="pd",
                    n_steps=n_steps, metric="steady_error_rad", value=a, notes="kp200_kd20"),
    metrics.log_row(run_id="day4_gc_payload_residual", experiment="grav_comp_payload",
                    controller="pd_grav", n_steps=n_steps, metric="steady_error_rad",
                    value=pb, notes=f"payload{pm}kg_kp200_kd20"),
    metrics.log_row(run_id="day4_gc_pd_payload", experiment="grav_comp_payload",
                    controller="pd_grav", n_steps=n_steps, metric="improvement_x",
                    value=payload_improvement, notes=f"payload{pm}kg_kp200_kd20"),
]
for r in rows:
    print(r["run_id"], r["metric"], r["value"], "→", outputs.metrics_path().relative_to(outputs.root()))


# ## Step 10 — commit your work
#
# The course text ends the lab with a commit. From the repository root (a terminal, not this
# notebook):
#
# ```bash
# git add notebooks/03_gravity_comp_lab.ipynb notebooks/figures/day4_tracking_error.png notebooks/metrics/metrics.csv
# git commit -m "Day 4: gravity compensation + PD (sag removed; payload residual = K_p⁻¹ J_pᵀ m g)"
# ```
#
# What you commit is the executed notebook (your functions and their outputs), the figure and
# the metrics rows your run wrote (in your own copy they sit next to the notebook, see the
# README's *Outputs*). The seed's `echo … >> metrics.csv` line is replaced by Step 9's
# `metrics.log_row`, which writes the same columns without duplicates. `git_sha` in the row is
# the commit you ran on: commit, re-run Step 9, and the row records it. The seed committed
# `src/day4_grav_comp.py`; here that script is generated from this notebook by the course's
# `make release`, so you hand in the notebook.
#
# **Deliverable checklist**
# - [ ] every self-check cell prints ✓;
# - [ ] the Step 5 cell prints the sag line and the *"Mean tracking error reduced from …"* line;
# - [ ] Step 6 prints the payload line, and its residual matches your K_p⁻¹ J_pᵀ m g estimate;
# - [ ] `figures/day4_tracking_error.png` exists and shows joints 2 and 4, with and without comp;
# - [ ] `metrics/metrics.csv` holds the rows `day4_pd_sag`, `day4_gc_payload_residual` and
#   `day4_gc_pd_payload`;
# - [ ] the notebook runs top to bottom (Kernel → Restart Kernel and Run All Cells) and is committed.
#
# **Why this lab matters.** Real torque-controlled robots (Franka, Universal Robots, KUKA iiwa)
# all run a gravity-compensation loop at 1 kHz under whatever higher-level controller you stack
# on top — learned policies included. A wrong gravity model shows up exactly as Step 6 showed:
# a steady error K_p⁻¹ Δg that no amount of tuning on top removes, only stiffer gains shrink.
# Recognising it saves days of debugging on hardware.

# ## Common failures
#
# **`Improvement: 1.0x` with the seed's code.** *Symptom:* both runs end at the same error. *Cause:*
# not `tau_gc` applied in both runs (the seed's guess) but the Menagerie position servos: with
# `ctrl = 0` they pull every joint toward 0 in both runs, and they are far stiffer than the PD (the cell prints the ratio, joint by joint).
# *Fix:* disable actuation (`mjDSBL_ACTUATION`, Step 0). The next cell reproduces it with your own
# `run_controller`.

# **Gravity comp one step stale.** *Symptom:* the compensated run is slightly off (about a
# thousandth of the push response: invisible in the figure, the thresholds pass) and the
# grader says "qfrc_bias one step stale". *Cause:* reading `d.qfrc_bias` after a plain
# `mj_step` — it describes the previous state. *Fix:*
# `mj_step1` → torques → `mj_step2` (Step 1); `01_mj_rne` measures the staleness.
#
# **The arm collapses / error explodes.** *Symptom:* errors of radians or NaN. *Cause:* the gravity
# term subtracted (τ = PD − qfrc_bias doubles gravity instead of cancelling it), or K_p far too high
# for dt = 0.002 s. *Fix:* `+ gravity_comp_torque(...)`; check `m.opt.timestep`.
#
# **No effect from the push.** *Symptom:* the right-hand panels are flat. *Cause:* `ee_body_id` is −1
# (the body name is wrong) or `xfrc_applied` is reset after being set. *Fix:* the body is `hand`;
# list names with `[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(m.nbody)]`.
