"""Camera latency from the data itself: which delay makes camera bearing plus heading smoothest.

A camera reports the pylon's bearing relative to the rover's heading at the moment of exposure,
some latency L before the frame arrives. The line of sight in the world, heading + bearing, moves
slowly (it turns only as the rover moves past the pylon), while the heading can change quickly.
Paired with the heading of the wrong moment, the quick heading changes leak into the line of sight:
``los_L(t) = bearing(t) + yaw(t - L)`` is smoothest at the true latency. The estimate searches L on
a grid for the smallest high-passed ``los_L`` (the residual from its moving average over
``window_s``), refines the minimum with a parabola, and gives a standard deviation from the
residual and the sensitivity (the high-passed yaw rate).

Only changes of the turn rate make L observable: in a steady turn or on a straight line a wrong L
only adds a constant to the line of sight. Too little of that ("not enough turning"), too few
frames, a minimum at the end of the search range or a standard deviation above ``max_sd_s`` give
``ok = False`` with the reason.

The rover's own translation turns the line of sight too, at ``V / rho * sin(bearing)`` (speed over
range), and that is in step with the heading when the rover swerves: without a correction the
estimate reads long by about (V/rho)/w^2 for swerves at angular frequency w (24 ms at 0.3 m/s,
5 m and a 4 s swerve). Pass ``speed_over_range_per_s`` per frame (the measured speed over the
estimated range) to take it out.

Pure function: no clocks, no I/O. Angles in radians; the bearing positive to the left
(counter-clockwise), the yaw counter-clockwise too unless ``yaw_clockwise`` (NED yaw).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["LatencyEstimate", "estimate_latency"]

Array = NDArray[np.float64]

#: half-width (s) of the central difference that measures the turning
PROBE_S = 0.2


@dataclass(frozen=True, slots=True)
class LatencyEstimate:
    """Result of :func:`estimate_latency`.

    Attributes:
        ok: the estimate is usable (``reason == "ok"``).
        latency_s: best latency (s) on the search range; NaN with too few frames or no turning.
        sd_s: its standard deviation (s): residual / sqrt(frames x turning^2); NaN when unknown.
        reason: "ok", "not_enough_frames", "not_enough_turning", "at_search_bound" or
            "too_uncertain".
        n_frames: frames the residual was taken over.
        turning_rad_s: rms of the high-passed yaw rate at those frames (what makes L observable),
            less the part the heading's sample noise contributes.
        residual_rad: rms of the high-passed line of sight at ``latency_s``.
        latencies_s, cost: the search grid and the mean squared residual at each point.
    """

    ok: bool
    latency_s: float
    sd_s: float
    reason: str
    n_frames: int
    turning_rad_s: float
    residual_rad: float
    latencies_s: Array = field(repr=False)
    cost: Array = field(repr=False)


def estimate_latency(
    t_frame_s: ArrayLike,
    bearing_rad: ArrayLike,
    t_yaw_s: ArrayLike,
    yaw_rad: ArrayLike,
    *,
    yaw_clockwise: bool = False,
    speed_over_range_per_s: ArrayLike | None = None,
    min_latency_s: float = 0.0,
    max_latency_s: float = 0.5,
    step_s: float = 0.005,
    window_s: float = 2.0,
    min_frames: int = 30,
    min_turning_rad_s: float = math.radians(0.25),
    max_sd_s: float = 0.02,
) -> LatencyEstimate:
    """The latency L (s) that makes ``bearing(t) + yaw(t - L)`` smoothest.

    Args:
        t_frame_s: time of each bearing, e.g. the frames' receive times (then L is what
            ``vision.frame_latency_s`` should be), on the clock of ``t_yaw_s``.
        bearing_rad: camera bearing of the pylon per frame, positive left; NaN = no detection
            (dropped).
        t_yaw_s, yaw_rad: the heading history (e.g. ATTITUDE at its receive times).
        yaw_clockwise: the yaw is clockwise (NED) and is negated first.
        speed_over_range_per_s: per frame, speed / range (1/s) to remove the line of sight's
            turning by the rover's own motion; None = not removed (fine when turning in place).
        min_latency_s, max_latency_s, step_s: the search grid.
        window_s: length of the moving average whose residual is minimised: longer than the
            heading changes, shorter than the line of sight's own changes.
        min_frames: fewest frames with a whole window inside the data.
        min_turning_rad_s: least rms high-passed yaw rate for an answer.
        max_sd_s: largest standard deviation of an answer.
    """
    if not (0.0 <= min_latency_s < max_latency_s and step_s > 0 and window_s > 0):
        raise ValueError("need 0 <= min_latency_s < max_latency_s, step_s > 0, window_s > 0")
    t = np.asarray(t_frame_s, dtype=float).ravel()
    b = np.asarray(bearing_rad, dtype=float).ravel()
    if t.shape != b.shape:
        raise ValueError("t_frame_s and bearing_rad differ in length")
    k = (np.zeros_like(t) if speed_over_range_per_s is None
         else np.broadcast_to(np.asarray(speed_over_range_per_s, dtype=float), t.shape).copy())
    ty = np.asarray(t_yaw_s, dtype=float).ravel()
    y = np.asarray(yaw_rad, dtype=float).ravel()
    if ty.shape != y.shape:
        raise ValueError("t_yaw_s and yaw_rad differ in length")
    grid = np.arange(min_latency_s, max_latency_s + 0.5 * step_s, step_s)
    empty = LatencyEstimate(False, math.nan, math.nan, "not_enough_frames", 0, math.nan, math.nan,
                            grid, np.full(grid.shape, np.nan))

    good = np.isfinite(ty) & np.isfinite(y)
    ty, y = ty[good], y[good]
    order = np.argsort(ty, kind="stable")
    ty, y = ty[order], np.unwrap(y[order])
    if yaw_clockwise:
        y = -y
    if ty.size < 2:
        return empty
    keep = (np.isfinite(t) & np.isfinite(b) & np.isfinite(k)  # heading known at every probe
            & (t - max_latency_s - PROBE_S >= ty[0]) & (t - min_latency_s + PROBE_S <= ty[-1]))
    t, b, k = t[keep], b[keep], k[keep]
    order = np.argsort(t, kind="stable")
    t, b, k = t[order], np.unwrap(b[order]), k[order]
    if t.size < 3:
        return empty
    # The line of sight turns at k sin(bearing) as the rover moves: integrate and take it out.
    rate = k * np.sin(b)
    own = np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))))
    base = b - own
    lo = np.searchsorted(t, t - 0.5 * window_s, side="left")
    hi = np.searchsorted(t, t + 0.5 * window_s, side="right")
    centre = np.flatnonzero((t - 0.5 * window_s >= t[0]) & (t + 0.5 * window_s <= t[-1]))
    n = int(centre.size)
    if n < max(min_frames, 3):
        return dataclasses.replace(empty, n_frames=n)

    def residual(latencies: Array) -> Array:
        """High-passed line of sight at the centre frames, one row per latency."""
        los = base[None, :] + np.interp(t[None, :] - latencies[:, None], ty, y)
        cs = np.concatenate((np.zeros((los.shape[0], 1)), np.cumsum(los, axis=1)), axis=1)
        mean = (cs[:, hi[centre]] - cs[:, lo[centre]]) / (hi[centre] - lo[centre])
        return los[:, centre] - mean

    cost = np.mean(residual(grid) ** 2, axis=1)
    i = int(np.argmin(cost))
    best = float(grid[i])
    if 0 < i < grid.size - 1:
        c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
        curv = c0 - 2.0 * c1 + c2
        if curv > 0:
            best -= step_s * 0.5 * (c2 - c0) / curv
    # Sensitivity: the high-passed yaw rate at the frames, a central difference over +-PROBE_S,
    # less what the heading's own sample noise puts into it (estimated from the yaw samples).
    r_best, r_late, r_early = residual(np.array([best, best + PROBE_S, best - PROBE_S]))
    sens = (r_late - r_early) / (2.0 * PROBE_S)
    noise_floor = 2.0 * _sample_noise_var(y) / (2.0 * PROBE_S) ** 2
    turning = math.sqrt(max(float(np.mean(sens**2)) - noise_floor, 0.0))
    resid = float(np.sqrt(np.mean(r_best**2)))
    sd = resid * math.sqrt(n / (n - 1)) / (math.sqrt(n) * turning) if turning > 0 else math.inf
    if turning < min_turning_rad_s:
        reason = "not_enough_turning"
        best = math.nan
    elif i == 0 or i == grid.size - 1:
        reason = "at_search_bound"
    elif sd > max_sd_s:
        reason = "too_uncertain"
    else:
        reason = "ok"
    return LatencyEstimate(reason == "ok", float(best), sd, reason, n, turning, resid, grid, cost)


def _sample_noise_var(y: Array) -> float:
    """Variance of the heading samples' noise: from their second differences (6 sigma^2 for white
    noise), a robust spread so that real turn-rate changes count little."""
    if y.size < 4:
        return 0.0
    d2 = np.diff(y, 2)
    mad = float(np.median(np.abs(d2 - np.median(d2))))
    return (1.4826 * mad) ** 2 / 6.0
