"""The paper's figure panels (Figs. 7 and 8): trajectory, true and estimated range, Tr P."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from lqd_hil.sim.closed_loop import RunResult, Trace


def plot_comparison(runs: list[tuple[str, RunResult, Trace]], title: str, out: Path) -> Path:
    """One column per controller, rows: docking trajectory, range (true and estimated, with the
    1-sigma band), Tr P (log scale). Writes a PNG and returns its path."""
    fig, axes = plt.subplots(3, len(runs), figsize=(5.2 * len(runs), 10.5), squeeze=False)
    for col, (label, res, tr) in enumerate(runs):
        t = np.asarray(tr.t)
        truth = np.asarray(tr.truth)
        xh = np.asarray(tr.x_hat)
        est_xy = -xh[:, :1] * np.stack([np.cos(xh[:, 1]), np.sin(xh[:, 1])], axis=1)
        ax = axes[0, col]
        ax.plot(truth[:, 0], truth[:, 1], "b-", label="true path")
        ax.plot(est_xy[:, 0], est_xy[:, 1], "r--", lw=1, label="estimated")
        ax.plot([0], [0], "k^", ms=10, label="dock (pylon)")
        for r_circle, style in ((0.5, "g:"), (1.0, "g--")):
            a = np.linspace(np.pi / 2, 3 * np.pi / 2, 60)
            ax.plot(r_circle * np.cos(a), r_circle * np.sin(a), style, lw=0.8)
        ax.axvline(0.0, color="k", lw=0.5)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        verdict = "docked" if res.docked else ("collision" if res.collision else "not docked")
        ax.set_title(f"{label}: a) docking trajectory ({verdict})")
        ax.legend(loc="upper left", fontsize=8)
        ax = axes[1, col]
        rho_true = np.hypot(truth[:, 0], truth[:, 1])
        sig = np.asarray(tr.sigma_rho)
        ax.plot(t, rho_true, "b-", label="true range")
        ax.plot(t, xh[:, 0], "r--", label="estimated range")
        ax.fill_between(t, xh[:, 0] - sig, xh[:, 0] + sig, color="r", alpha=0.15, label="estimate ± 1σ")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("ρ (m)")
        ax.set_title(f"{label}: b) range")
        ax.legend(fontsize=8)
        ax = axes[2, col]
        ax.semilogy(t, tr.trace_p, "k-")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("Tr P")
        ax.set_title(f"{label}: c) uncertainty level Tr(P)")
        ax.grid(True, which="both", alpha=0.3)
    # Shared scales so that the columns compare at a glance (CE's flat Tr P against LQD's fall).
    for row in (1, 2):
        lo = min(ax.get_ylim()[0] for ax in axes[row])
        hi = max(ax.get_ylim()[1] for ax in axes[row])
        for ax in axes[row]:
            ax.set_ylim(lo, hi)
    xl = (min(ax.get_xlim()[0] for ax in axes[0]), max(ax.get_xlim()[1] for ax in axes[0]))
    yl = (min(ax.get_ylim()[0] for ax in axes[0]), max(ax.get_ylim()[1] for ax in axes[0]))
    half = max(xl[1] - xl[0], yl[1] - yl[0]) / 2 * 0.55
    mid = (yl[0] + yl[1]) / 2
    for ax in axes[0]:
        ax.set_xlim(*xl)
        ax.set_ylim(mid - half, mid + half)
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
