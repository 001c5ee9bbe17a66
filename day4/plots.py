"""Course figures. Every data series carries a ``gid``: the grader reads plotted data by gid.

Used by the solution notebooks (students call the same functions) and by the grader's
HTML report for the reference figure. Pure plotting: no physics here.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

import matplotlib.pyplot as plt
import numpy as np

NO_GC = dict(color="C3", label="PD only")
GC = dict(color="C0", label="PD + gravity comp")
FLOOR = 1e-12  # rad: |e| below this is drawn at the floor of the log axis


def _finish(fig, axes, column_titles: tuple[str, str], title: str, path) -> matplotlib.figure.Figure:
    """Shared layout of the two-column course figures: legends, titles, labels, save."""
    for ax in axes[:, 0]:
        ax.legend(loc="lower right", fontsize=9)
    for ax, text in zip(axes[0], column_titles):
        ax.set_title(text, fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def plot_tracking_error(
    t: np.ndarray,
    err_no_gc: np.ndarray,
    err_gc: np.ndarray,
    *,
    push_window: tuple[float, float] = (2.0, 3.0),
    joints: tuple[int, ...] = (1, 3),
    title: str = "",
    path: str | Path | None = None,
) -> matplotlib.figure.Figure:
    """The lab figure: |error| of joints 2 and 4 with and without gravity comp.

    Left column: |q − q_home| on a log axis over the whole run — the uncompensated arm sags
    to a constant offset, the compensated one holds to machine precision until the push.
    Right column: the push itself, as the change from each run's pre-push value in mrad
    (the 1 N push is ~1 mrad, invisible next to a 0.15 rad sag on any shared axis).
    Series gids: ``j2_nogc``, ``j2_gc``, ``j4_nogc``, ``j4_gc`` (the log-axis lines).
    """
    t = np.asarray(t)
    fig, axes = plt.subplots(len(joints), 2, figsize=(11, 3.2 * len(joints)), sharex="col",
                             gridspec_kw={"width_ratios": [1.6, 1]}, squeeze=False)
    t0, t1 = push_window
    k0 = max(int(np.searchsorted(t, t0)) - 1, 0)
    zoom = (t >= t0 - 0.5) & (t <= t1 + 1.5)
    for row, j in enumerate(joints):
        ax, az = axes[row]
        for err, style, tag in ((err_no_gc, NO_GC, "nogc"), (err_gc, GC, "gc")):
            e = np.asarray(err)[:, j]
            line, = ax.plot(t, np.maximum(np.abs(e), FLOOR), lw=1.6, color=style["color"],
                            label=f"joint {j + 1} · {style['label']}")
            line.set_gid(f"j{j + 1}_{tag}")
            az.plot(t[zoom], 1e3 * (e[zoom] - e[k0]), lw=1.6, **style)
        for a in (ax, az):
            a.axvspan(t0, t1, color="0.5", alpha=0.18, lw=0, label=f"push [{t0:g}, {t1:g}) s")
            a.grid(alpha=0.3, which="both")
        ax.set_yscale("log")
        ax.set_ylim(FLOOR / 3, 1.0)
        ax.set_ylabel(f"joint {j + 1}  |q − q_home| (rad)")
        az.set_ylabel(f"joint {j + 1}  change from pre-push (mrad)")
    return _finish(fig, axes, ("whole run, log scale", "zoom on the push"), title, path)


CT = dict(color="C2", label="computed torque")
PDG = dict(color="C0", label="PD + gravity comp")


def plot_computed_torque(
    t: np.ndarray,
    err_ct: np.ndarray,
    err_pdg: np.ndarray,
    *,
    joints: tuple[int, ...] = (1, 3),
    settle_time: float = 2.0,
    title: str = "",
    path: str | Path | None = None,
) -> matplotlib.figure.Figure:
    """The side-quest figure: tracking error of joints 2 and 4, computed torque vs PD + G.

    Left column: the signed error q − q_des (rad) on a linear axis — PD + gravity comp lags
    the sine by a steady oscillation; computed torque only has the start transient.
    Right column: |q − q_des| on a log axis, where the two steady states (about two decades
    apart) can both be read; the dotted line marks ``settle_time``, where the RMS window starts.
    Series gids: ``j2_ct``, ``j2_pdg``, ``j4_ct``, ``j4_pdg`` (the linear, untransformed lines).
    """
    t = np.asarray(t)
    fig, axes = plt.subplots(len(joints), 2, figsize=(11, 3.2 * len(joints)), sharex=True,
                             squeeze=False)
    for row, j in enumerate(joints):
        ax, al = axes[row]
        for err, style, tag in ((err_pdg, PDG, "pdg"), (err_ct, CT, "ct")):
            e = np.asarray(err)[:, j]
            line, = ax.plot(t, e, lw=1.4, **style)
            line.set_gid(f"j{j + 1}_{tag}")
            al.plot(t, np.maximum(np.abs(e), FLOOR), lw=1.0, **style)
        for a in (ax, al):
            a.axvline(settle_time, color="0.4", ls=":", lw=1.2)
            a.grid(alpha=0.3, which="both")
        ax.axhline(0.0, color="0.3", lw=0.6)
        al.set_yscale("log")
        al.set_ylim(1e-7, 0.2)
        ax.set_ylabel(f"joint {j + 1}  q − q_des (rad)")
        al.set_ylabel(f"joint {j + 1}  |q − q_des| (rad)")
    return _finish(fig, axes, ("signed error, linear",
                               f"|error|, log scale (dotted: t = {settle_time:g} s)"), title, path)
