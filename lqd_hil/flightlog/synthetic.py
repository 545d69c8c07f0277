"""Realistic synthetic tick records for testing and benchmarking the log tooling.

The numbers are plausible for a docking run (every field filled, a 2×14 gain, truth present) but
come from a seeded random generator, not from the estimator: use them to exercise the log, never
as a result.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .record import TickRecord


def synthetic_tick(
    seq: int,
    t_s: float,
    rng: np.random.Generator,
    *,
    t_wall_s: float | None = None,
    phase: str = "approach",
    with_truth: bool = True,
) -> TickRecord:
    """One fully populated :class:`TickRecord` drawn from ``rng``."""
    r = rng.standard_normal(64)
    rho = 5.0 + abs(r[0])
    s = np.tril(rng.standard_normal((4, 4)) * 0.1) + np.diag([0.5, 0.05, 0.05, 0.02])
    lam = tuple(float(s[i, j]) for i in range(4) for j in range(i + 1))
    detected = bool(r[1] > -1.5)
    return TickRecord(
        seq=seq,
        t_s=t_s,
        t_wall_s=time.time() if t_wall_s is None else t_wall_s,
        phase=phase,
        frame_id=seq,
        frame_t_s=max(0.0, t_s - 0.03),
        detection={
            "detected": detected,
            "bearing_rad": float(r[2] * 0.2) if detected else None,
            "u_px": float(320 + 40 * r[3]) if detected else None,
            "v_px": float(240 + 10 * r[4]) if detected else None,
            "height_px": float(60 + 5 * r[5]) if detected else None,
            "range_m": float(rho + 0.3 * r[6]) if detected else None,
            "confidence": float(1 / (1 + math.exp(-r[7]))),
        },
        z=(float(r[8] * 0.2) if detected else None, float(r[9]), float(0.3 + 0.01 * r[10])),
        telemetry={
            "yaw_ned_rad": float(r[11]),
            "yaw_rate_ned_rad_s": float(0.1 * r[12]),
            "speed_m_s": float(0.3 + 0.01 * r[13]),
            "age_s": float(abs(0.02 * r[14])),
        },
        x_hat=(rho, float(r[15] * 0.2), float(r[16]), float(0.3 + 0.01 * r[17])),
        lam=lam,
        trace_p=float(np.sum(s * s)),
        gain=tuple(float(v) for v in r[18:46]),
        u=(float(0.3 * math.tanh(r[46])), 0.3),
        sent={"yaw_rate_ned_rad_s": float(0.1 * r[47]), "thrust": 0.3},
        compute_ms=float(4.0 + abs(r[48])),
        late=bool(r[49] > 2.5),
        solver={"status": "ok", "fallback": None, "residual": float(abs(r[50]) * 1e-12)},
        truth=(
            {
                "rho_m": rho + float(0.1 * r[51]),
                "beta_rad": float(r[52] * 0.2),
                "psi_rad": float(r[53]),
                "speed_m_s": float(0.3 + 0.01 * r[54]),
                "north_m": float(r[55]),
                "east_m": float(r[56]),
                "yaw_ned_rad": float(r[57]),
            }
            if with_truth
            else None
        ),
    )


def synthetic_jpeg(rng: np.random.Generator, width: int = 640, height: int = 480) -> bytes:
    """A JPEG of a noisy frame with an orange pylon-like blob (realistic size for the webcam)."""
    import cv2

    img = np.clip(rng.normal(110, 25, (height, width, 3)), 0, 255).astype(np.uint8)
    cx = int(width / 2 + rng.normal(0, width / 10))
    cv2.rectangle(img, (cx - 12, height // 2 - 40), (cx + 12, height // 2 + 40), (0, 110, 255), -1)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    if not ok:  # pragma: no cover - cv2 always encodes a uint8 image
        raise RuntimeError("JPEG encoding failed")
    return bytes(buf)
