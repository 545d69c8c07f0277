"""Plots of a flight log: the paper's panels for any run (``lqd-hil plot LOG --out DIR``).

``trajectory.png``  estimated path in the dock frame (and the true one when the log has truth or an
                    emulator record is given), the dock and the 0.5 m / 1 m docking circles;
``overview.png``    range with its 1-sigma band (and truth), Tr P, commands, phases, tick timing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from lqd_hil.estimation.estimate import sqrt_from_lam
from lqd_hil.flightlog.reader import FlightLog
from lqd_hil.link import frames


class EmulatorRecordError(ValueError):
    """An emulator record (``--sitl-record``) that is not one."""


def _dock_axis(log: FlightLog) -> float | None:
    for ev in log.events:
        if ev.reason == "acquired" and ev.detail and "dock_axis_ned_rad" in ev.detail:
            return float(ev.detail["dock_axis_ned_rad"])
    return None


def emulator_track_dock_xy(
    record: Mapping[str, Any], alpha: float, pylon_ned: tuple[float, float] | None = None
) -> np.ndarray:
    """The emulator record's true track as dock-frame (x, y), (N, 2), for dock axis ``alpha``.

    Raises :class:`EmulatorRecordError` when ``record`` lacks ``config.scene`` (the pylon) or a
    ``track`` of ``north_m``/``east_m`` points (e.g. another JSON file given as a record)."""
    try:
        scene = record["config"]["scene"]
        pn, pe = pylon_ned or (float(scene["pylon_north_m"]), float(scene["pylon_east_m"]))
        pts = [frames.ned_offset_to_dock_xy(float(p["north_m"]) - pn, float(p["east_m"]) - pe, alpha)
               for p in record["track"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise EmulatorRecordError(f"not an emulator record (needs config.scene.pylon_north_m/"
                                  f"pylon_east_m and a track of north_m/east_m points): "
                                  f"{type(exc).__name__} {exc}") from None
    return np.asarray(pts, dtype=float).reshape(-1, 2)


def plot_trajectory(
    log: FlightLog, out: Path, true_xy: np.ndarray | None = None, title: str = ""
) -> Path:
    """Estimated (and true) path in the dock frame."""
    ticks = [t for t in log.ticks if t.phase not in ("WAIT_LINK", "WAIT_TARGET")]
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    if ticks:
        xh = np.array([t.x_hat for t in ticks])
        ax.plot(-xh[:, 0] * np.cos(xh[:, 1]), -xh[:, 0] * np.sin(xh[:, 1]), "r--", lw=1.2,
                label="estimated")
    if true_xy is None and ticks and ticks[0].truth is not None:
        true_xy = np.array([[-t.truth["rho_m"] * math.cos(t.truth["beta_rad"]),
                             -t.truth["rho_m"] * math.sin(t.truth["beta_rad"])]
                            for t in ticks if t.truth is not None])
    if true_xy is not None and len(true_xy):
        ax.plot(true_xy[:, 0], true_xy[:, 1], "b-", lw=1.5, label="true")
        ax.plot(true_xy[-1, 0], true_xy[-1, 1], "bo", ms=5)
    ax.plot([0], [0], "k^", ms=11, label="pylon (dock)")
    a = np.linspace(math.pi / 2, 3 * math.pi / 2, 80)
    for r, style in ((0.5, "g:"), (1.0, "g--")):
        ax.plot(r * np.cos(a), r * np.sin(a), style, lw=0.8)
    ax.axvline(0.0, color="k", lw=0.5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x along the dock axis (m)")
    ax.set_ylabel("y, left of the axis (m)")
    result = f" — {log.result.code} ({log.result.reason})" if log.result is not None else ""
    ax.set_title((title or "docking trajectory") + result)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def plot_overview(log: FlightLog, out: Path) -> Path:
    """Range (with 1-sigma band), Tr P, commands, phase and tick timing against time."""
    ticks = log.ticks
    fig, axes = plt.subplots(5, 1, figsize=(9, 12), sharex=True)
    if not ticks:
        axes[0].text(0.5, 0.5, "no ticks in this log", ha="center", transform=axes[0].transAxes)
    else:
        t = np.array([r.t_s for r in ticks])
        xh = np.array([r.x_hat for r in ticks])
        sig = np.array([math.sqrt(max((sqrt_from_lam(np.array(r.lam)) ** 2).sum(axis=1)[0], 0.0))
                        for r in ticks])
        ax = axes[0]
        ax.plot(t, xh[:, 0], "r--", label="estimated range")
        ax.fill_between(t, xh[:, 0] - sig, xh[:, 0] + sig, color="r", alpha=0.15, label="± 1σ")
        truth = [(r.t_s, r.truth["rho_m"]) for r in ticks if r.truth is not None]
        if truth:
            tt, rr = zip(*truth, strict=True)
            ax.plot(tt, rr, "b-", label="true range")
        ax.set_ylabel("ρ (m)")
        ax.legend(fontsize=8)
        axes[1].semilogy(t, [max(r.trace_p, 1e-12) for r in ticks], "k-")
        axes[1].set_ylabel("Tr P")
        u = np.array([r.u for r in ticks])
        axes[2].plot(t, np.degrees(u[:, 0]), label="δ (deg)")
        axes[2].plot(t, u[:, 1] * 100, label="V_c (cm/s)")
        axes[2].set_ylabel("command")
        axes[2].legend(fontsize=8)
        names: list[str] = []
        for r in ticks:
            if r.phase not in names:
                names.append(r.phase)
        axes[3].step(t, [names.index(r.phase) for r in ticks], where="post")
        axes[3].set_yticks(range(len(names)), names, fontsize=8)
        axes[3].set_ylabel("phase")
        axes[4].plot(t, [r.compute_ms for r in ticks], "k.", ms=2, label="compute")
        late = [(r.t_s, r.compute_ms) for r in ticks if r.late]
        if late:
            lt, lc = zip(*late, strict=True)
            axes[4].plot(lt, lc, "rx", label="late tick")
        axes[4].set_ylabel("tick (ms)")
        axes[4].set_xlabel("t (s)")
        axes[4].legend(fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(Path(log.path).name)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def plot_log(path: Path, out_dir: Path, emulator_record: Mapping[str, Any] | None = None) -> Sequence[Path]:
    """All panels of one log into ``out_dir``; returns the files written."""
    log = FlightLog.open(path)
    true_xy = None
    alpha = _dock_axis(log)
    if emulator_record is not None and alpha is not None:
        true_xy = emulator_track_dock_xy(emulator_record, alpha)
    return [plot_trajectory(log, out_dir / "trajectory.png", true_xy),
            plot_overview(log, out_dir / "overview.png")]
