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
# **What you build.** A torque controller that holds the Franka Panda still against gravity
# with MuJoCo's bias forces, with a joint-space PD on top rejecting a 1 N push on the hand;
# compared with the same PD *without* gravity compensation, then tested on a robot heavier than
# the controller believes (an unmodeled payload), which you then weigh from the error it leaves.
#
# **Time:** about 75 minutes, the course text's Hour 3; each heading gives its share, and the
# section after Step 10 is optional.
#
# **What you hand in.** This notebook, executed and committed (Step 10), with its figure
# `figures/day4_tracking_error.png` and three rows in `metrics/metrics.csv`. The grader calls
# your functions at hidden poses, gains, pushes and payloads and recomputes every number:
# printing the right line is not enough.
#
# **Exercises** (fill the body where it says `TODO`; a self-check cell follows each one):
#
# | function | signature (units, shapes) |
# |---|---|
# | `gravity_comp_torque` | `gravity_comp_torque(m: MjModel, d: MjData) -> np.ndarray  # (7,) N·m` |
# | `pd_torque` | `pd_torque(q, qd, q_des, kp, kd) -> np.ndarray  # (7,) N·m; q, q_des rad, qd rad/s` |
# | `run_controller` | `run_controller(use_grav_comp: bool, push_force: float = 1.0, *, q_home=Q_HOME, kp=KP, kd=KD, payload_mass: float = 0.0, duration: float = 5.0, actuation: bool = False) -> (t, err)` |
# | `steady_state_error` | `steady_state_error(t, err, window=(4.0, 5.0), joints=(1, 3)) -> float  # rad` |
# | `estimate_payload` | `estimate_payload(m: MjModel, d: MjData, err, kp, offset: float = PAYLOAD_OFFSET) -> float  # kg` |
#
# **Conventions.** The error is **e = q − q_home** everywhere (the `err` your runs record); the
# PD is τ = K_p (q_home − q) − K_d q̇ = −K_p e − K_d q̇, element-wise gains (arrays of 7); nq = nv
# = 9; N·m, rad, s. **Predict boxes**: your estimate in the answer cell first. Reading: Modern
# Robotics §11.4.2 (PD + gravity compensation).

import mujoco
import numpy as np
import matplotlib.pyplot as plt

from day4 import manifest, metrics, model, outputs, plots, predictions
from day4.selfcheck import check

LAB = manifest.lab()                       # every constant comes from environment.toml
Q_HOME, KP, KD = LAB.q_home, LAB.kp, LAB.kd
print(model.describe())
print("Q_HOME =", Q_HOME)
print("KP =", KP, " KD =", KD)


# ## Step 0 — switch the servos off (3 min)
#
# The Menagerie Panda is not a bare torque-controlled arm: each joint has a **position servo**
# (`<general>` actuator with `biastype="affine"`). With `ctrl = 0` they pull the arm towards
# q = 0 — in *both* of the lab's runs — and at `Q_HOME` they push at their force limits. Run the
# seed's code verbatim and the servos win: it prints `Improvement: 1.0x` (Step 8 shows exactly
# why). We write our own torques into `d.qfrc_applied`, so we disable actuation with the
# `mjDSBL_ACTUATION` flag (`model.load_model()` sets it; `actuation=True` keeps the servos):

m = model.load_model()                     # servos off: the model for the whole lab
print("actuators:", m.nu, "| servo stiffness kp (N·m/rad):", m.actuator_gainprm[:7, 0])
print("force range joints 1-7 (N·m):", m.actuator_forcerange[:7, 1])
off = bool(m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_ACTUATION)
print("actuation disabled in m:", off, "| timestep:", m.opt.timestep, "s")


# The lab holds the arm at `Q_HOME` and pushes the hand along world **x**. The side view (x to the
# right, z up) numbers the joints at their axes: joints 2, 4 and 6 pitch the arm in this plane,
# so gravity loads them; the lab grades joints 2 and 4:

# ## Step 1 — gravity compensation from the *current* state (15 min)
#
# `mj_rne(m, d, 0, out)` and `d.qfrc_bias` give the bias C(q, q̇)q̇ + g(q). Modern Robotics
# (§11.4.2) and the course text define gravity compensation as **τ = g(q)**; this lab's
# `gravity_comp_torque` returns the whole bias, which `qfrc_bias` hands you after `mj_step1`. At
# rest they are the same, and while the arm holds its pose the velocity term is negligible:
# either is accepted (the optional section after Step 10 runs both).
#
# The catch is *when* it is computed: `d.qfrc_bias` is filled in during `mj_step`'s first stage,
# so right after `mj_step` it describes the state **before** that step (notebook 01 §6). The fix
# is MuJoCo's split step:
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


# ## Step 2 — joint-space PD (3 min)
#
# τ_PD = K_p (q_des − q) − K_d q̇ = −K_p e − K_d q̇ pulls each joint toward its target and damps
# its velocity. Alone, it can hold a pose against gravity only by *being displaced*: at rest
# the steady error is whatever makes −K_p e equal the gravity torque.

def pd_torque(q, qd, q_des, kp, kd) -> np.ndarray:
    """τ = Kp (q_des − q) − Kd q̇ (N·m, shape (7,)); q, q_des in rad, qd in rad/s."""
    return kp * (q_des - q) - kd * qd


# ## Step 3 — the simulation loop (15 min)
#
# One run, as in the seed: start at `q_home` at rest, hold it for `duration` seconds, push the
# hand with `push_force` N along world x for t ∈ [2, 3) s; record `t[k] = k·dt` and the error
# after each step. (A push condition on `d.time` or a running `t += dt` is accepted too: the
# grader notes the one-step offset.)
#
# Two models, each with its own `MjData`: the **plant**,
# `model.shared_model(payload_mass=payload_mass, actuation=actuation)`, which may carry a payload
# at the hand, and the **controller's model**, `model.shared_model(actuation=actuation)`: the
# nominal Panda, which cannot know the payload. Every step the controller's model must see the
# plant's current state. Both models are read-only (the state lives in `MjData`). The push is
# `d.xfrc_applied[hand, :3]` on the plant, zero outside the window.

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


# ## Step 4 — one number per run (3 min)
#
# The seed measures the steady state as the mean |e| over the last second (t > 4 s), on the two
# joints gravity loads most and the figure shows: joints 2 and 4 (0-based indices 1 and 3).

def steady_state_error(t, err, window=(4.0, 5.0), joints=(1, 3)) -> float:
    """Mean |err| (rad) over window[0] < t ≤ window[1] on the given joints."""
    t, err = np.asarray(t), np.asarray(err)
    mask = (t > window[0]) & (t <= window[1])
    return float(np.mean(np.abs(err[mask][:, list(joints)])))


# ## Step 5 — with and without gravity compensation (6 min)
#
# Both runs use the same pose, gains and push; only `use_grav_comp` differs. Without compensation
# the PD holds the arm only by sagging: at rest −K_p e = g(q), so **e ≈ −K_p⁻¹ g(q_home)**,
# joint by joint (K_p is diagonal). The cell prints what you need:

d0 = mujoco.MjData(m)
d0.qpos[:7] = Q_HOME
mujoco.mj_forward(m, d0)                                 # at rest: the bias is g(q)
g_home = gravity_comp_torque(m, d0)
print("g(Q_HOME) (N·m):", np.round(g_home, 2) + 0.0)
print("K_p (N·m/rad):  ", KP)


# > **Predict.** Joint 4's sag e₄ without compensation (rad, with its sign); and with exact
# > compensation, the largest |e| before the push starts.

my_prediction_sag_j4 = -22.02 / 150    # rad: e₄ without gravity comp, with its sign
my_prediction_gc_hold = 0              # rad: max |e| before the push, exact gravity comp


t, err_no_gc = run_controller(use_grav_comp=False)     # run 1: PD only (no gravity comp)
_, err_gc = run_controller(use_grav_comp=True)         # run 2: PD + gravity compensation
a, b = steady_state_error(t, err_no_gc), steady_state_error(t, err_gc)
improvement = a / b
before = np.abs(err_gc[t < 2.0][:, [1, 3]]).max()
predictions.reveal("sag_j4", my_prediction_sag_j4, err_no_gc[-1, 3])
predictions.reveal("gc_hold", my_prediction_gc_hold, 0.0 if before < 1e-12 else before)
print(f"PD alone sags {a:.3g} rad (mean |e| of joints 2 and 4 over t ∈ (4, 5] s; joint 4 "
      f"{abs(err_no_gc[-1, 3]):.3g} rad, predicted {abs(g_home[3] / KP[3]):.3g}); gravity comp removes the sag")
print(f"Mean tracking error reduced from {a:.3g} rad to {b:.2g} rad ({improvement:.3g}× improvement)")


# The seed's line needs care: with an exact model the arm holds `Q_HOME` to machine precision
# until the push, so B is not a steady-state error but the tail of the push transient, still
# decaying in the [4, 5] s window; the huge ratio says only how far that tail has decayed:

before = np.abs(err_gc[t < 2.0][:, [1, 3]]).max()
at = lambda s: np.abs(err_gc[np.searchsorted(t, s), [1, 3]]).max()
held = "below 1e-12 rad (machine precision)" if before < 1e-12 else f"{before:.1g} rad"
print(f"with gravity comp, max |e| (joints 2, 4): before the push {held}, "
      f"t = 3 s {at(3.0):.1g} rad, t = 4 s {at(4.0):.1g} rad, end {np.abs(err_gc[-1, [1, 3]]).max():.1g} rad")
print(f"without, the sag: joint 2 {np.abs(err_no_gc[-1, 1]):.3f} rad, joint 4 {np.abs(err_no_gc[-1, 3]):.3f} rad; "
      f"mean over all 7 joints {np.mean(np.abs(err_no_gc[t > 4.0])):.3f} rad")


# The sag joint by joint against −K_p⁻¹ g(Q_HOME) (end of the run, the push died out), and g at
# the sagged pose:

sag_pred = -g_home / KP                                  # rad, (7,)
sag_sim = err_no_gc[-1]
print("predicted −K_p⁻¹ g (rad):", np.round(sag_pred, 4) + 0.0)
print("simulated sag      (rad):", np.round(sag_sim, 4) + 0.0)
for j in (1, 3):
    print(f"joint {j + 1}: predicted {sag_pred[j]:.4f}, simulated {sag_sim[j]:.4f} rad "
          f"({100 * (sag_sim[j] / sag_pred[j] - 1):+.1f} %)")
d0.qpos[:7] = Q_HOME + sag_sim
mujoco.mj_forward(m, d0)
g_sag = d0.qfrc_bias[:7].copy()
print(f"g at the sagged pose: g₂ = {g_sag[1]:.2f} N·m (at Q_HOME {g_home[1]:.2f}), "
      f"g₄ = {g_sag[3]:.2f} N·m (at Q_HOME {g_home[3]:.2f})")
print(f"there, −K_p e balances g to {np.max(np.abs(g_sag + KP * sag_sim)):.1g} N·m")


# On the elbow (joint 4) the estimate is within the printed per cent; on the shoulder (joint 2)
# it is a quarter off. Not a failure of the idea, but of freezing g at `Q_HOME`: joint 2's
# torque is small and the sagging elbow changes it a lot (the last lines: at the sagged pose
# −K_p e balances g exactly). The sag, overlaid on `Q_HOME` (translucent; the wedge at the
# elbow is joint 4's sag):

# A stiffer PD sags less, in proportion (double K_p and K_d: the sag halves), and never reaches
# zero: a PD without gravity compensation needs an error to produce torque:

print(" K_p ×  | joint 4 sag: simulated   predicted −g₄/K_p₄ (rad)")
for f in (0.5, 1.0, 2.0, 4.0):
    _, e_f = run_controller(False, push_force=0.0, kp=f * KP, kd=f * KD, duration=3.0)
    print(f"{f:6.2g} | {e_f[-1, 3]:20.4f}   {-g_home[3] / (f * KP[3]):14.4f}")


# The sag is real but smaller than the seed claims (the seed's "≥ 0.2 rad" is printed below
# beside what this model does with the seed's gains); the bar for "without" is set from
# measurement (`environment.toml`):

SEED_CLAIM = 0.2        # rad: the course text's "without, it drifts to ≥ 0.2 rad", quoted
SEED_IMPROVEMENT = 18.0  # the course text's "~18×" improvement, quoted
print(f"seed: without gravity comp the error drifts to ≥ {SEED_CLAIM} rad; measured mean {a:.3g} rad, "
      f"joint 4 {abs(err_no_gc[-1, 3]):.3g} rad; grading threshold {manifest.thresholds()['nogc_steady_min']:g} rad")
print(f"seed: ~{SEED_IMPROVEMENT:g}× improvement (quoted; Common failures runs the seed's loop)")


# ## Step 6 — reality check: an unmodeled payload (10 min)
#
# Give the plant a payload the controller's model does not have (`payload_mass` kg, a small
# sphere `payload_offset` m beyond the hand along its z axis, both from `environment.toml`): the
# controller still cancels the arm's own gravity, so only the payload's weight is left for the
# PD. A point mass Δm at the payload's position p(q) needs the torques J_p(q)ᵀ (0, 0, Δm g)
# (J_p = ∂p/∂q, the 3 × 7 position Jacobian), and the PD supplies them by an error
# **K_p e = −J_pᵀ (0, 0, Δm g)**. The cell prints J_pᵀ (0, 0, Δm g) at `Q_HOME` (`mj_jac` on the
# plant's model):

pm = LAB.payload_mass
plant = model.shared_model(payload_mass=pm)             # the heavier robot (read only): the plant
dp = mujoco.MjData(plant)
dp.qpos[:7] = Q_HOME
mujoco.mj_forward(plant, dp)
pid = mujoco.mj_name2id(plant, mujoco.mjtObj.mjOBJ_BODY, "payload")
Jp = np.zeros((3, plant.nv))
mujoco.mj_jac(plant, dp, Jp, None, dp.xipos[pid], pid)  # ∂p/∂q at the payload's centre
g_payload = Jp[:, :7].T @ np.array([0.0, 0.0, pm * 9.81])
payload_pred = -g_payload / KP                            # rad, (7,): for the figure's dashed lines
print(f"payload {pm} kg, {LAB.payload_offset} m beyond the hand; J_pᵀ (0, 0, Δm g) (N·m):", np.round(g_payload, 3) + 0.0)


# > **Predict.** With gravity comp, the steady-state error the payload leaves: the mean of |e₂|
# > and |e₄| (rad), from the torques above and K_p.

my_prediction_payload_residual = (0.753 / 200 + 1.158 / 150) / 2    # rad: mean |e| of joints 2, 4


_, perr_no_gc = run_controller(False, payload_mass=pm)
_, perr_gc = run_controller(True, payload_mass=pm)
pa, pb = steady_state_error(t, perr_no_gc), steady_state_error(t, perr_gc)
payload_improvement = pa / pb
predictions.reveal("payload_residual", my_prediction_payload_residual, pb)
print(f"With an unmodeled {pm} kg payload:")
print(f"Mean tracking error reduced from {pa:.3g} rad to {pb:.2g} rad ({payload_improvement:.3g}× improvement)")
print(f"residual with gravity comp: predicted {np.mean(np.abs(payload_pred[[1, 3]])):.3g} rad, measured {pb:.3g} rad")


# Gravity comp still removes most of the error, and what is left is the prediction: the
# payload's torque divided, joint by joint, by the PD stiffness. So the ratio is not a property
# of the controller: the error *with* compensation grows in proportion to the mass, the error
# without it hardly changes:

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


# So "Z× improvement" needs its payload attached; the seed's "~18×" reproduces from neither its
# code nor this model. What holds is the mechanism: a wrong model leaves its gravity error,
# divided by the gains.
#
# ### Weigh the payload
#
# Turn Step 6 around: the arm holding something unknown shows a steady error e; what mass is it
# carrying? Each joint's equation K_p e = −J_pᵀ (0, 0, Δm g) tells about the one unknown Δm, no
# two exactly alike (the model's other errors, the push's tail).
#
# **Exercise 5.** Return the Δm that explains the steady-state error best in least squares over
# the 7 joints, for a point mass `offset` m along the hand's z axis from the hand's frame origin
# (that is where the lab's payload sits). `d` is the nominal model at the arm's pose, position
# stage computed.

PAYLOAD_OFFSET = LAB.payload_offset    # m


def estimate_payload(m: mujoco.MjModel, d: mujoco.MjData, err, kp, offset: float = PAYLOAD_OFFSET) -> float:
    """The unmodeled payload Δm (kg) from the steady-state error err = q − q_home (7,) rad.

    Least squares over the 7 joints of K_p e = −J_pᵀ (0, 0, Δm g), with J_p the 3 × 7 Jacobian
    of the point offset m along the hand's z axis, at d's pose. Example: the lab's run with
    the 0.25 kg payload gives 0.25 kg.
    """
    hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
    point = d.xpos[hand] + d.xmat[hand].reshape(3, 3)[:, 2] * offset
    J = np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, J, None, point, hand)
    a = J[:, :7].T @ -m.opt.gravity                 # N·m per kg of payload, (7,)
    b = -np.asarray(kp) * np.asarray(err)           # the torque the PD supplies, (7,)
    return float(a @ b / (a @ a))                   # argmin over Δm of |a Δm − b|²


# On the lab's own run, at its last sample:

d_ss = mujoco.MjData(m)
d_ss.qpos[:7] = Q_HOME + perr_gc[-1]
mujoco.mj_forward(m, d_ss)
print(f"estimated payload {estimate_payload(m, d_ss, perr_gc[-1], KP):.4f} kg (the plant carries {pm} kg)")


# **On a real Panda** libfranka compensates the arm's own gravity, and the payload enters
# through the load you configure (`franka::Robot::setLoad`): a wrong load setting is Step 6's
# residual, and this estimate finds the missing mass.
#
# ## Step 7 — the push, and the figure (5 min)
#
# With exact compensation the only stiffness is the PD's, so a hand force f deflects the joints
# by δq = K_p⁻¹ J_hᵀ f and the hand by **δx = J_h K_p⁻¹ J_hᵀ f**: J_h K_p⁻¹ J_hᵀ is the hand's
# compliance (m/N; Modern Robotics §8.6's task-space view of a joint-space controller; J_h the
# hand's position Jacobian at its centre of mass, where `xfrc_applied` pushes). At `Q_HOME`:

hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
d0.qpos[:7] = Q_HOME
mujoco.mj_forward(m, d0)
J_h = np.zeros((3, m.nv))
mujoco.mj_jac(m, d0, J_h, None, d0.xipos[hand], hand)
compliance = J_h[:, :7] @ np.diag(1.0 / KP) @ J_h[:, :7].T
with np.printoptions(precision=3, suppress=True):
    print("J_h K_p⁻¹ J_hᵀ (mm/N):\n", 1e3 * compliance)


# > **Predict.** How far (mm, along x) does the 1 N push move the compensated arm's hand?

my_prediction_push_dx = 0.513 * 1.0    # mm: the hand's x deflection under the push


def hand_x(e7):
    """The hand's centre-of-mass x (m) at the pose Q_HOME + e7."""
    d0.qpos[:7] = Q_HOME + e7
    mujoco.mj_forward(m, d0)
    return d0.xipos[hand][0]


k_pre, k_end = np.searchsorted(t, 1.99), np.searchsorted(t, 2.998)
push_dx = 1e3 * (hand_x(err_gc[k_end]) - hand_x(err_gc[k_pre]))
predictions.reveal("push_dx", my_prediction_push_dx, push_dx)


# A millimetre at the hand, about a milliradian at the joints: invisible next to the sag on one
# linear axis. So the figure uses three columns. Left: |e| on a log axis (the compensated arm
# sits at the labelled 1e-12 rad floor until the push). Middle: the sag in mrad for no
# compensation, exact compensation and the unmodeled payload, the predictions (−K_p⁻¹ g, −K_p⁻¹ J_pᵀ Δm g) dashed.
# Right: the push, as the change from each run's pre-push value.

title = (f"PD alone sags {1e3 * a:.3g} mrad (mean |e|, joints 2 and 4, t ∈ (4, 5] s); "
         f"gravity comp holds the pose ({pm} kg payload: {payload_improvement:.3g}× less error)")
fig_path = outputs.figure_path("day4_tracking_error.png")
fig = plots.plot_tracking_error(t, err_no_gc, err_gc, err_payload=perr_gc, sag_pred=sag_pred,
                                payload_pred=payload_pred, push_window=LAB.push_window,
                                title=title, path=fig_path)
plt.close(fig)   # shown once, by the next cell
print("Wrote", fig_path.relative_to(outputs.root()))


# ## Step 8 — what goes wrong, and why (10 min)
#
# **`Improvement: 1.0x` with the seed's code.** *Symptom:* both runs end at the same error.
# *Cause:* not the seed's guess (`tau_gc` applied in both runs) but the Menagerie position servos:
# with `ctrl = 0` they pull every joint toward 0 in both runs. At `Q_HOME` joints 2, 4, 6 and 7
# are far from 0 and their servos saturate at the force limits (87 N·m, 12 N·m), so the arm
# settles where the PD balances the saturated servo: **K_p e = the force limit**, whatever the
# gravity compensation. *Fix:* disable actuation (`mjDSBL_ACTUATION`, Step 0). Reproduced with
# your own `run_controller`:

# On the four joints far from q = 0 the error *is* the force limit divided by K_p; joints 1, 3
# and 5 sit at q = 0 in `Q_HOME`, where their servos push nothing.
#
# **Gravity comp one step stale.** *Symptom:* nothing you can see: the compensated run is off by
# about a thousandth of the push response (invisible in the figure; the self-checks and the
# thresholds pass), and only the grader's 1-point `gc_current_state` check says "qfrc_bias is one
# step stale". *Cause:* `d.qfrc_bias` read after a plain `mj_step` describes the previous state.
# *Fix:* `mj_step1` → torques → `mj_step2` (Step 1; 01 §6 measures the lag).
#
# **The arm collapses / error explodes.** *Symptom:* errors of radians or NaN. *Cause:* the
# gravity term subtracted (τ = PD − qfrc_bias doubles gravity instead of cancelling it), or K_p
# far too high for dt = 0.002 s. *Fix:* `+ gravity_comp_torque(...)`; check `m.opt.timestep`.
#
# **No effect from the push.** *Symptom:* the right-hand panels are flat. *Cause:* `ee_body_id` is
# −1 (the body name is wrong) or `xfrc_applied` is reset after being set. *Fix:* the body is
# `hand`; list names with `[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(m.nbody)]`.

# ## Step 9 — log the result (2 min)
#
# Each experiment appends rows to `metrics/metrics.csv`; `metrics.log_row` replaces the row of the same `run_id`, commit and metric when you
# re-run. `git_sha` is the current commit (`nogit` outside a repository). The lab logs the
# three numbers it is about: the PD-only sag (`day4_pd_sag`, Step 5's A), the residual gravity
# comp leaves with the unmodeled payload (`day4_gc_payload_residual`, Step 6), and that run's
# improvement ratio (`day4_gc_pd_payload`). Step 5's exact-model ratio is not logged: it says
# only how far the push transient has decayed.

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


# ## Step 10 — commit your work (3 min)
#
# The course text ends with a commit. Your course folder is a git repository (the README's
# *Committing your work*); from its root, in a terminal:
#
# ```bash
# git add notebooks/03_gravity_comp_lab.ipynb notebooks/figures/day4_tracking_error.png notebooks/metrics/metrics.csv
# git commit -m "Day 4: gravity compensation + PD (sag removed; payload residual = K_p⁻¹ J_pᵀ Δm g)"
# ```
#
# The figure and the metrics file sit next to the notebook (the README's *Outputs*); Step 9's
# `log_row` replaces the seed's `echo … >> metrics.csv`, and `git_sha` records the commit you ran
# on (commit, re-run Step 9, and the row records it).
#
# **Deliverable checklist**
# - [ ] every self-check cell prints ✓;
# - [ ] Step 5 prints the sag line and the *"Mean tracking error reduced from …"* line;
# - [ ] Step 6 prints the payload line, and your `estimate_payload` weighs the payload;
# - [ ] `figures/day4_tracking_error.png` shows joints 2 and 4, with and without comp;
# - [ ] `metrics/metrics.csv` holds the rows `day4_pd_sag`, `day4_gc_payload_residual` and
#   `day4_gc_pd_payload`;
# - [ ] the notebook runs top to bottom (Kernel → Restart Kernel and Run All Cells) and is committed.
#
# **Why it matters.** Torque-controlled arms (Franka's, KUKA's iiwa) run gravity compensation
# under whatever controller sits on top, learned policies included. A wrong gravity model shows
# up as in Step 6, a steady error K_p⁻¹ Δg that tuning does not remove; weighing the mass it
# points to saves days on hardware.

# ## Optional · energy, convergence, and the timestep (10 min, optional)
#
# **A Lyapunov function you can watch.** For a fixed target, V = ½ q̇ᵀ M(q) q̇ + ½ eᵀ K_p e is
# zero only at rest on target. With τ = g(q) − K_p e − K_d q̇ (the textbook form),
# V̇ = −q̇ᵀ (K_d + D) q̇ ≤ 0 (D the joints' damping; the skew-symmetry of Ṁ − 2C, notebook 02,
# cancels the velocity terms). V̇ is only *negative semi-definite* (zero whenever q̇ = 0), which
# gives stability, not convergence; **LaSalle's invariance principle** finishes it: trajectories
# approach the largest invariant set with V̇ = 0, where q̇ ≡ 0, so q̈ ≡ 0 and the equation of
# motion leaves −K_p e = 0. With the bias form V̇ gains +½ q̇ᵀ Ṁ q̇, which has no sign. The helper
# simulates the hold with either form, 0.3 rad off `Q_HOME` on every joint, recording V:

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


# V falls monotonically in both runs; for the bias form only because the extra term stays below
# the dissipation (the printed ratio, below 1 at these speeds). The two forms' trajectories
# differ only by the amount printed last.
#
# **The timestep.** The PD torque is computed once per step and held, so a too-large step makes
# the loop unstable. Treat each joint as an inertia M_ii on a spring K_p and a damper K_d, all
# explicit (the PD is in `qfrc_applied`): the update is stable while
# (K_p/M_ii) dt² + 2 (K_d/M_ii) dt < 4. The diagonal of M at `Q_HOME`:

d0.qpos[:7] = Q_HOME
d0.qvel[:] = 0.0
mujoco.mj_forward(m, d0)
Mfull = np.zeros((m.nv, m.nv))
mujoco.mj_fullM(m, d0, Mfull)
Mii = np.diag(Mfull)[:7]
print("M_ii at Q_HOME (kg·m²):", np.round(Mii, 3))


# > **Predict.** The largest stable timestep (s): solve the inequality for the joint with the
# > smallest M_ii for its gains.

my_prediction_dt_max = (-2 * 8 / 0.143 + np.sqrt((2 * 8 / 0.143) ** 2 + 16 * 80 / 0.143)) / (2 * 80 / 0.143)    # s: the largest stable timestep


a2, a1 = KP / Mii, 2 * KD / Mii                      # a2 dt² + a1 dt − 4 = 0
dt_max = (-a1 + np.sqrt(a1**2 + 16 * a2)) / (2 * a2)
print("predicted stability limit per joint (s):", np.round(dt_max, 4))
print("  dt (s) | max |e| over the last second, PD + gravity comp started 0.05 rad off (rad)")
stable = []
for dt in (0.002, 0.01, 0.02, 0.025, 0.0275, 0.03, 0.035):
    _, e_dt, *_ = simulate_hold(gravity_comp_torque, Q_HOME + 0.05, duration=3.0, dt=dt, energy=False)
    tail = np.abs(e_dt[-int(round(1.0 / dt)):]).max()
    stable.append(tail < 1e-6)
    print(f"{dt:8.4g} | " + ("holds: below 1e-6" if tail < 1e-6 else "UNSTABLE: above 0.05" if not tail < 0.05 else f"{tail:.1g}"))
largest = max(dt for dt, ok in zip((0.002, 0.01, 0.02, 0.025, 0.0275, 0.03, 0.035), stable) if ok)
predictions.reveal("dt_max", my_prediction_dt_max, largest)


# The loop holds up to the table's last stable step (the measured value above) and blows up
# beyond, close to the one-joint prediction (the coupling in M and the implicit joint damping
# shift it a little); the lab's 0.002 s is far inside. This bound belongs to the simulation —
# a torque held over an explicitly integrated step. A real Panda's 1 kHz torque loop is not
# chosen by it: there the limits come from sensing, communication and actuation delays.
