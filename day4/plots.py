"""Course figures. Every data series carries a ``gid``: the grader reads plotted data by gid.

Used by the solution notebooks (students call the same functions) and by the grader's
HTML report for the reference figure. Pure plotting: no physics here.
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
from matplotlib import colors as mcolors
import numpy as np
from matplotlib.layout_engine import TightLayoutEngine
from matplotlib.ticker import FuncFormatter

# The course's palette, defined once: one colour per controller in every figure and render of
# 01–04 (a colour means the same controller everywhere; the legend still names it). Okabe & Ito's
# colour-blind-safe set (distinct under protanopia, deuteranopia and tritanopia, and in grey by
# lightness for the pairs drawn together: blue/sky blue, green/orange). Targets are black, limits and annotations grey:
# they are not controllers.
PALETTE: dict[str, str] = {
    "pd": "#D55E00",             # vermillion: PD only (03, the sagging arm)
    "pd_gc": "#0072B2",          # blue: PD + gravity comp holding a pose (03)
    "pd_gc_payload": "#56B4E9",  # sky blue: the same controller (lighter blue), plant with an unmodeled payload (03)
    "pd_tracking": "#CC79A7",    # reddish purple: PD + bias comp tracking a moving target (04)
    "ct": "#009E73",             # bluish green: computed torque (04)
    "ct_no_damping": "#E69F00",  # orange: computed torque without its D q̇ term (04, dashed)
    "target": "#000000",         # black: the reference/target (q_home, q_des(t), the target hand)
    "mass": "#F0E442",           # yellow: the hand's apparent-mass ellipsoid (02; not a controller)
}
LABELS: dict[str, str] = {
    "pd": "PD only",
    "pd_gc": "PD + gravity comp",
    "pd_gc_payload": "PD + gravity comp, unmodeled payload",
    "pd_tracking": "PD + gravity comp (tracking)",
    "ct": "computed torque",
    "ct_no_damping": "computed torque without D q̇",
    "target": "target",
    "mass": "apparent mass Λ",
}
LINESTYLES: dict[str, str] = {"ct_no_damping": "--"}
GREY = "0.35"                    # limits, floors, zero lines, annotations
COLORS = PALETTE                 # the older name


def style(controller: str, **overrides) -> dict:
    """Matplotlib line style of ``controller`` (a key of PALETTE): colour, label, dash.

    >>> style("ct")["color"] == PALETTE["ct"]
    True
    """
    out = {"color": PALETTE[controller], "label": LABELS[controller]}
    if controller in LINESTYLES:
        out["ls"] = LINESTYLES[controller]
    out.update(overrides)
    return out


def rgba(controller: str, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """The palette colour of ``controller`` as an (r, g, b, a) tuple in 0–1, for MuJoCo geoms."""
    r, g, b = mcolors.to_rgb(PALETTE[controller])
    return (r, g, b, float(alpha))


NO_GC = style("pd")
GC = style("pd_gc")
FLOOR = 1e-12  # rad: |e| below this is drawn at the floor of the log axis
DPI = 120       # the saved figures: 1800 × 768 px for the lab figure


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _decade_label(x: float, _pos=None) -> str:
    """``10⁻¹²`` at an exact power of ten, nothing elsewhere: log-axis labels as plain text.

    Matplotlib's default log labels are mathtext (``$10^{-12}$``), which costs the lab
    figure a sixth of its drawing time; the superscript digits look the same.
    """
    if not x > 0:
        return ""
    e = round(math.log10(x))
    return "10" + str(e).translate(_SUPERSCRIPT) if math.isclose(x, 10.0 ** e, rel_tol=1e-9) else ""


def _log_y(ax, lo: float, hi: float) -> None:
    ax.set_yscale("log")
    ax.set_ylim(lo, hi)
    ax.yaxis.set_major_formatter(FuncFormatter(_decade_label))


def _finish(fig, axes, column_titles: tuple[str, ...], title: str, path,
            legend_loc: str = "lower right") -> matplotlib.figure.Figure:
    """Shared layout of the two-column course figures: legends, titles, labels, save."""
    for ax in axes[:, 0]:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc=legend_loc, fontsize=9)
    for ax, text in zip(axes[0], column_titles):
        ax.set_title(text, fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    # tight_layout() without installing a layout engine on the figure: with one, savefig
    # draws the whole figure twice (a dry run to redo the layout), a third of the lab's plot.
    # rect=None: one pass over every label's extent instead of the default rect's two; the
    # second pass only re-derives the margins the first found (tests: identical layout).
    # Text laid out and drawn without FreeType's hinting (as matplotlib's own test images
    # are): a tenth of the lab figure's time, and at 120 dpi the glyphs look the same.
    with matplotlib.rc_context({"text.hinting": "no_hinting"}):
        if path is None:
            TightLayoutEngine(rect=None).execute(fig)
            return fig
        # Laid out at the dpi the file is saved at, savefig draws with the layout's own
        # renderer and reuses every label's measured extent (~0.015 s of the lab figure).
        shown = fig.dpi
        fig.set_dpi(DPI)
        try:
            TightLayoutEngine(rect=None).execute(fig)
            fig.savefig(path, dpi=DPI, **_png_options(path))
        finally:
            fig.set_dpi(shown)
    return fig


def _png_options(path) -> dict:
    """zlib level 1 for a PNG: ~0.02 s less per lab figure than PIL's default 6, ~7 % larger."""
    if isinstance(path, (str, Path)) and str(path).lower().endswith(".png"):
        return {"pil_kwargs": {"compress_level": 1}}
    return {}


PAYLOAD = style("pd_gc_payload")


def plot_tracking_error(
    t: np.ndarray,
    err_no_gc: np.ndarray,
    err_gc: np.ndarray,
    *,
    err_payload: np.ndarray | None = None,
    sag_pred: np.ndarray | None = None,
    payload_pred: np.ndarray | None = None,
    push_window: tuple[float, float] = (2.0, 3.0),
    joints: tuple[int, ...] = (1, 3),
    title: str = "",
    path: str | Path | None = None,
) -> matplotlib.figure.Figure:
    """The lab figure: the error of joints 2 and 4 with and without gravity comp.

    Left column: |q − q_home| on a log axis over the whole run — the uncompensated arm sags
    to a constant offset, the compensated one holds to machine precision (drawn at the
    labelled 1e-12 floor) until the push.
    Middle column (when ``err_payload`` is given): the signed error in mrad on a linear axis —
    no comp, exact comp, comp with the unmodeled payload — with the hand predictions dashed:
    ``sag_pred`` = −K_p⁻¹ g(q_home) and ``payload_pred`` = −K_p⁻¹ J_pᵀ Δm g (rad, (7,) each).
    Right column: the push itself, as the change from each run's pre-push value in mrad
    (the 1 N push is ~1 mrad, invisible next to the sag on any shared axis).
    Series gids: ``j2_nogc``, ``j2_gc``, ``j4_nogc``, ``j4_gc`` (the log-axis lines, |e| in
    rad); the other lines carry other gids (``…_mrad``, ``…_pred``) or none.
    """
    t = np.asarray(t)
    middle = err_payload is not None
    ncol = 3 if middle else 2
    fig, axes = plt.subplots(len(joints), ncol, figsize=(15 if middle else 11, 3.2 * len(joints)),
                             sharex="col", squeeze=False,
                             gridspec_kw={"width_ratios": [1.4, 1.2, 1] if middle else [1.6, 1]})
    t0, t1 = push_window
    k0 = max(int(np.searchsorted(t, t0)) - 1, 0)
    zoom = (t >= t0 - 0.5) & (t <= t1 + 1.5)
    runs = [(err_no_gc, NO_GC, "nogc"), (err_gc, GC, "gc")]
    if middle:
        runs.append((err_payload, PAYLOAD, "payload"))
    for row, j in enumerate(joints):
        ax, az = axes[row, 0], axes[row, -1]
        am = axes[row, 1] if middle else None
        for err, style, tag in runs:
            e = np.asarray(err)[:, j]
            if tag != "payload":
                line, = ax.plot(t, np.maximum(np.abs(e), FLOOR), lw=1.6, color=style["color"],
                                label=f"joint {j + 1} · {style['label']}")
                line.set_gid(f"j{j + 1}_{tag}")
            if am is not None:
                lm, = am.plot(t, 1e3 * e, lw=1.6, **style)
                lm.set_gid(f"j{j + 1}_{tag}_mrad")
            az.plot(t[zoom], 1e3 * (e[zoom] - e[k0]), lw=1.6, **style)
        ax.axhline(FLOOR, color=GREY, ls=":", lw=1.0)
        # short, at the right end: a compensated run leaves the floor at the push (t = 2 s),
        # and a longer label from t = 0 was crossed by that jump
        ax.annotate("1e-12 rad floor (machine precision)", (t[-1], FLOOR),
                    xytext=(-2, 4), textcoords="offset points", ha="right", fontsize=7.5, color="0.3")
        if am is not None:
            # mathtext for the subscripts (plain text would show "K_p" with its underscore)
            for pred, style, what in ((sag_pred, NO_GC, r"$-K_p^{-1}\,g(q)$"),
                                      (payload_pred, PAYLOAD, r"$-K_p^{-1}\,J_p^{\top}\,\Delta m\,g$")):
                if pred is not None:
                    lp = am.axhline(1e3 * float(np.asarray(pred)[j]), color=style["color"], ls="--",
                                    lw=1.2, label=f"predicted {what}")
                    lp.set_gid(f"j{j + 1}_{'nogc' if style is NO_GC else 'payload'}_pred")
            am.axhline(0.0, color="0.3", lw=0.6)
            am.set_ylabel(f"joint {j + 1}  q − q_home (mrad)")
            am.grid(alpha=0.3)
        for a in (ax, az):
            a.axvspan(t0, t1, color="0.5", alpha=0.18, lw=0, label=f"push [{t0:g}, {t1:g}) s")
            a.grid(alpha=0.3, which="both")
        _log_y(ax, FLOOR / 3, 1.0)
        ax.set_ylabel(f"joint {j + 1}  |q − q_home| (rad)")
        az.set_ylabel(f"joint {j + 1}  change from pre-push (mrad)")
    if middle:
        axes[0, 1].legend(loc="best", fontsize=7.5)
    cols = ("whole run, log scale",) + (("sag, mrad (dashed: prediction)",) if middle else ()) + (
        "zoom on the push",)
    return _finish(fig, axes, cols, title, path, legend_loc="center left")


CT = style("ct")
PDG = style("pd_tracking")


ND = style("ct_no_damping")


def plot_computed_torque(
    t: np.ndarray,
    err_ct: np.ndarray,
    err_pdg: np.ndarray,
    *,
    err_nd: np.ndarray | None = None,
    q_des: np.ndarray | None = None,
    tau: np.ndarray | None = None,
    torque_limit: np.ndarray | None = None,
    torque_joints: tuple[int, ...] = (4, 5, 6),
    joints: tuple[int, ...] = (1, 3),
    settle_time: float = 2.0,
    title: str = "",
    path: str | Path | None = None,
) -> matplotlib.figure.Figure:
    """The side-quest figure: tracking error of joints 2 and 4, computed torque vs PD + G.

    With ``q_des`` ((n, 7) rad) and ``tau`` ((n, 7) N·m, commanded) a top row shows the target
    itself and the commanded torque of ``torque_joints`` with the ±``torque_limit`` lines.
    Then one row per joint — left: the signed error q − q_des (rad) on a linear axis (PD +
    gravity comp lags the sine by a steady oscillation; computed torque only has the start
    transient; ``err_nd``, the run without the damping term, dashed); right: |q − q_des| on
    a log axis, where the steady states can all be read; the dotted line marks
    ``settle_time``, where the RMS window starts.
    Series gids: ``j2_ct``, ``j2_pdg``, ``j4_ct``, ``j4_pdg`` (the linear, untransformed lines);
    the extra lines carry ``j2_nd``, ``qdes_j2``, ``tau_j6`` … (never the graded four).
    """
    t = np.asarray(t)
    top = q_des is not None and tau is not None
    nrow = len(joints) + (1 if top else 0)
    fig, axes = plt.subplots(nrow, 2, figsize=(11, 3.0 * nrow), sharex=True, squeeze=False)
    if top:
        aq, at = axes[0]
        for j, ls in zip(joints, ("-", "--", ":")):
            lq, = aq.plot(t, np.asarray(q_des)[:, j], color=PALETTE["target"], ls=ls, lw=1.4,
                          label=f"joint {j + 1} q_des")
            lq.set_gid(f"qdes_j{j + 1}")
        aq.set_ylabel("q_des (rad)")
        for j, ls in zip(torque_joints, ("-", "--", ":", "-.")):     # computed torque's own τ
            lt, = at.plot(t, np.asarray(tau)[:, j], color=PALETTE["ct"], ls=ls, lw=1.2,
                          label=f"joint {j + 1}")
            lt.set_gid(f"tau_j{j + 1}")
        if torque_limit is not None:
            lim = float(np.asarray(torque_limit)[torque_joints[0]])
            for sgn in (1, -1):
                at.axhline(sgn * lim, color=GREY, ls=(0, (6, 3)), lw=1.0,
                           label=f"±{lim:g} N·m limit" if sgn > 0 else None)
        at.set_ylabel("commanded τ (N·m)")
        at.legend(loc="upper right", fontsize=8)
        for a in (aq, at):
            a.grid(alpha=0.3)
    rows = axes[1:] if top else axes
    for (ax, al), j in zip(rows, joints):
        series = [(err_pdg, PDG, "pdg"), (err_ct, CT, "ct")]
        if err_nd is not None:
            series.append((err_nd, ND, "nd"))
        for err, style, tag in series:
            e = np.asarray(err)[:, j]
            line, = ax.plot(t, e, lw=1.4, **style)
            line.set_gid(f"j{j + 1}_{tag}")
            al.plot(t, np.maximum(np.abs(e), FLOOR), lw=1.0, **style)
        for a in (ax, al):
            a.axvline(settle_time, color="0.4", ls=":", lw=1.2)
            a.grid(alpha=0.3, which="both")
        ax.axhline(0.0, color="0.3", lw=0.6)
        _log_y(al, 1e-7, 0.2)
        ax.set_ylabel(f"joint {j + 1}  q − q_des (rad)")
        al.set_ylabel(f"joint {j + 1}  |q − q_des| (rad)")
    if top:
        rows[0][0].set_title("signed error, linear", fontsize=10)
        rows[0][1].set_title(f"|error|, log scale (dotted: t = {settle_time:g} s)", fontsize=10)
        return _finish(fig, axes, ("the target q_des(t)", "computed torque's command, wrist joints"), title, path)
    return _finish(fig, axes, ("signed error, linear",
                               f"|error|, log scale (dotted: t = {settle_time:g} s)"), title, path)


def warm_up() -> None:
    """Draw one tiny throwaway figure to load what a process's first figure pays for.

    Fonts, glyph caches and the PNG writer load on first use (~0.05 s of the lab figure).
    The grader's warm parent calls this before it forks kernels, so each kernel inherits
    them. No pyplot figure is created (figure numbers stay as in a fresh process) and
    nothing is written.
    """
    import io

    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 2))
    ax = fig.subplots()
    ax.plot([0.0, 1.0], [FLOOR, 1.0], label="|q − q_home|")
    _log_y(ax, FLOOR / 3, 1.0)
    ax.legend(fontsize=9)
    ax.set_title("warm-up", fontsize=10)
    fig.suptitle("warm-up")
    fig.savefig(io.BytesIO(), format="png", dpi=40)
