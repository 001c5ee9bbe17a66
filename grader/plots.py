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
            line, = ax.plot(t, np.maximum(np.abs(e), FLOOR), lw=1.6, **style)
            line.set_gid(f"j{j + 1}_{tag}")
            az.plot(t[zoom], 1e3 * (e[zoom] - e[k0]), lw=1.6, **style)
        for a in (ax, az):
            a.axvspan(t0, t1, color="0.5", alpha=0.18, lw=0, label=f"push [{t0:g}, {t1:g}) s")
            a.grid(alpha=0.3, which="both")
        ax.set_yscale("log")
        ax.set_ylim(FLOOR / 3, 1.0)
        ax.set_ylabel(f"joint {j + 1}  |q − q_home| (rad)")
        az.set_ylabel(f"joint {j + 1}  change from pre-push (mrad)")
    axes[0, 0].legend(loc="lower right", fontsize=9)
    axes[0, 1].set_title("zoom on the push", fontsize=10)
    axes[0, 0].set_title("whole run, log scale", fontsize=10)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
