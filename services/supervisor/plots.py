"""Figures laid out like the paper's (matplotlib, Agg backend, no display needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from softhand import fitting  # noqa: E402


def calibration_fits(data: dict, fits: dict, title: str = "Internal force vs bend (free space)"):
    """Fig. 5 upper row: data dots and the fitted polynomial per finger."""
    fingers = sorted(fits)
    fig, axes = plt.subplots(1, len(fingers), figsize=(4.2 * len(fingers), 3.4), squeeze=False)
    for ax, i in zip(axes[0], fingers):
        bend, force = data[i]
        fit = fits[i]
        ax.plot(bend, force, ".", ms=2.5, alpha=0.5, color="tab:blue", label="measured")
        x = np.linspace(fit.bend_min_deg, fit.bend_max_deg, 300)
        model = fit.to_model(i)
        ax.plot(x, fitting.predict_array(model, x), "-", color="tab:red", lw=2,
                label=f"degree {fit.degree} fit, R²={fit.r2:.3f}")
        ax.set_title(f"Finger {i}")
        ax.set_xlabel("bend angle (deg)")
        ax.set_ylabel("force reading F_m (N)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def calibration_bic(fits: dict):
    """Fig. 5 lower row: BIC per polynomial degree, the chosen one marked."""
    fingers = sorted(fits)
    fig, axes = plt.subplots(1, len(fingers), figsize=(4.2 * len(fingers), 3.0), squeeze=False)
    for ax, i in zip(axes[0], fingers):
        fit = fits[i]
        d = np.arange(len(fit.bic))
        bic = np.array(fit.bic, dtype=float)
        ax.plot(d, bic, "o-", color="tab:blue")
        ax.plot([fit.degree], [bic[fit.degree]], "o", ms=11, mfc="none", mec="tab:red", mew=2,
                label=f"chosen: degree {fit.degree}")
        ax.set_title(f"Finger {i}")
        ax.set_xlabel("polynomial degree")
        ax.set_ylabel("BIC")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def estimation(rows: list[dict]):
    """Fig. 7: estimated contact force and the reference (scale) against the bend angle."""
    fig, ax = plt.subplots(figsize=(6, 3.8))
    bend = [r["bend_deg"] for r in rows]
    ax.plot(bend, [r["reference_n"] for r in rows], "s--", color="tab:green", label="reference (scale)")
    ax.plot(bend, [r["estimate_n"] for r in rows], "o-", color="tab:blue", label="estimated contact force")
    for r in rows:
        ax.annotate(f"{r['distance_mm']:g} mm", (r["bend_deg"], r["estimate_n"]), fontsize=7,
                    textcoords="offset points", xytext=(3, 6))
    ax.set_xlabel("bend angle (deg)")
    ax.set_ylabel("contact force (N)")
    lo = min(min(r["estimate_n"] for r in rows), min(r["reference_n"] for r in rows))
    hi = max(max(r["estimate_n"] for r in rows), max(r["reference_n"] for r in rows))
    ax.set_ylim(lo - 0.5, hi + 0.5)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Contact force estimation")
    fig.tight_layout()
    return fig


def step_response(t, force, target, duty=None, true_force=None, title: str = "Step response"):
    """Fig. 8: contact force following the step reference (0 -> 3 N -> 2 N)."""
    rows = 2 if duty is not None else 1
    fig, axes = plt.subplots(rows, 1, figsize=(8, 3.0 * rows), sharex=True, squeeze=False)
    ax = axes[0][0]
    ax.plot(t, force, "-", color="tab:blue", lw=1.2, label="estimated contact force")
    if true_force is not None:
        ax.plot(true_force[0], true_force[1], "-", color="tab:gray", lw=0.8, alpha=0.7, label="true force (sim)")
    ax.plot(t, target, "--", color="tab:red", lw=1.5, label="reference")
    ax.set_ylabel("force (N)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title)
    if duty is not None:
        a2 = axes[1][0]
        a2.plot(duty[0], duty[1], color="tab:purple", lw=1)
        a2.set_ylabel("duty (%)")
        a2.grid(alpha=0.3)
    axes[-1][0].set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def contact_switch(t_duty, duty, t_force, force, target_n, force_interval, settle_t=None, title="Contact switch"):
    """Fig. 9: duty (top) and contact force (bottom); force-controlled interval shaded, target dashed."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for ax in (a1, a2):
        if force_interval is not None:
            ax.axvspan(force_interval[0], force_interval[1], color="gold", alpha=0.3, lw=0,
                       label="force control active")
        ax.grid(alpha=0.3)
    a1.plot(t_duty, duty, color="tab:blue", lw=1.2, label="duty")
    a1.set_ylabel("duty cycle (%)")
    a1.legend(fontsize=8, loc="upper left")
    a1.set_title(title)
    a2.plot(t_force, force, color="tab:blue", lw=1.2, label="estimated contact force")
    a2.axhline(target_n, ls="--", color="tab:red", lw=1.5, label=f"target {target_n:g} N")
    if settle_t is not None and force_interval is not None:
        a2.annotate("", xy=(settle_t, target_n * 0.5), xytext=(force_interval[0], target_n * 0.5),
                    arrowprops=dict(arrowstyle="<->", color="tab:green", lw=2))
        a2.text((settle_t + force_interval[0]) / 2, target_n * 0.55, f"{settle_t - force_interval[0]:.2f} s",
                color="tab:green", ha="center", fontsize=8)
    a2.set_ylabel("contact force (N)")
    a2.set_xlabel("time (s)")
    a2.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return fig


def target_trace(t, cmds):
    tgt = np.zeros_like(t)
    for t_cmd, target in cmds:
        tgt[t >= t_cmd] = target
    return tgt
