"""From a tick of the docking core to the flight log's :class:`TickRecord`: one place for both
the offline simulator and the live runtime."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from lqd_hil.estimation.estimate import Estimate
from lqd_hil.estimation.srekf import GYRO_BIAS, TRAVEL_OFFSET
from lqd_hil.flightlog.record import TickRecord
from lqd_hil.observation import Observation
from lqd_hil.tick import TickResult


def aux_record(est: Estimate, names: tuple[str, ...]) -> dict[str, float | None] | None:
    """The record's ``aux`` object: the auxiliary states named ``names`` (the filter's order)."""
    if not names:
        return None
    sd = est.aux_sd()
    out: dict[str, float | None] = {"travel_offset_rad": None, "travel_offset_sd_rad": None,
                                    "gyro_bias_rad_s": None, "gyro_bias_sd_rad_s": None}
    for i, name in enumerate(names):
        key = {TRAVEL_OFFSET: "travel_offset_rad", GYRO_BIAS: "gyro_bias_rad_s"}[name]
        out[key] = float(est.aux[i])
        out[key.replace("_rad", "_sd_rad")] = float(sd[i])
    return out


def _opt(v: float) -> float | None:
    return None if (v is None or (isinstance(v, float) and math.isnan(v))) else float(v)


def tick_record(
    seq: int,
    result: TickResult,
    t_wall_s: float,
    *,
    obs: Observation | None = None,
    frame_id: int | None = None,
    frame_t_s: float | None = None,
    detection: Mapping[str, Any] | None = None,
    telemetry: Mapping[str, Any] | None = None,
    sent: Mapping[str, Any] | None = None,
    late: bool = False,
    truth: Mapping[str, Any] | None = None,
    aux_names: tuple[str, ...] = (),
) -> TickRecord:
    """The record of one tick: the observation handed to the core (kept verbatim, replay feeds it
    back) and what the core made of it: ``z`` (the measurement the filter got, None where absent:
    [beta - psi, psi, V], plus the size-based range as a 4th entry when ``estimator.size_range``
    is on), the estimate with its auxiliary states, the command."""
    est = result.estimate
    z = result.z
    ctl = result.control
    solver = None
    gain = None
    if ctl is not None:
        gain = tuple(float(v) for v in ctl.K.ravel())
        fallback = ctl.status if ctl.status in ("held", "stop") else None
        solver = {"status": ctl.status, "fallback": fallback, "residual": float(ctl.residual)}
    det = None
    if detection is not None:
        det = {k: detection[k] for k in ("detected", "bearing_rad", "u_px", "v_px", "height_px",
                                         "range_m", "confidence")}
        for k in ("bearing_rad", "u_px", "v_px", "height_px", "range_m"):
            det[k] = _opt(det[k])
    if len(z) not in (3, 4):
        raise ValueError(f"z must have 3 or 4 entries, got {len(z)}")
    return TickRecord(
        seq=seq,
        t_s=result.t_s,
        t_wall_s=t_wall_s,
        phase=str(result.phase),
        frame_id=frame_id,
        frame_t_s=frame_t_s,
        detection=det,
        z=tuple(None if v is None else float(v) for v in z),
        telemetry=telemetry,
        x_hat=tuple(float(v) for v in est.x),  # type: ignore[arg-type]
        lam=tuple(float(v) for v in est.lam),
        trace_p=est.trace_p,
        gain=gain,
        u=(float(result.u[0]), float(result.u[1])),
        sent=sent,
        compute_ms=result.compute_s * 1e3,
        late=late,
        solver=solver,
        truth=truth,
        obs=None if obs is None else obs.to_dict(),
        aux=aux_record(est, aux_names),
    )
