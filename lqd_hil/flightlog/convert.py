"""From a tick of the docking core to the flight log's :class:`TickRecord`: one place for both
the offline simulator and the live runtime."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from lqd_hil.flightlog.record import TickRecord
from lqd_hil.tick import TickResult


def _opt(v: float) -> float | None:
    return None if (v is None or (isinstance(v, float) and math.isnan(v))) else float(v)


def tick_record(
    seq: int,
    result: TickResult,
    t_wall_s: float,
    *,
    z: tuple[float | None, ...],
    frame_id: int | None = None,
    frame_t_s: float | None = None,
    detection: Mapping[str, Any] | None = None,
    telemetry: Mapping[str, Any] | None = None,
    sent: Mapping[str, Any] | None = None,
    late: bool = False,
    truth: Mapping[str, Any] | None = None,
) -> TickRecord:
    """The record of one tick. ``z`` is the measurement handed to the core (None where absent):
    [beta - psi, psi, V], plus the size-based range as a 4th entry when ``estimator.size_range``
    is on (:func:`recorded_z`; :func:`core_inputs` is the inverse)."""
    est = result.estimate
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
    )


def recorded_z(
    z: tuple[float | None, float | None, float | None], range_m: float | None, size_range: bool
) -> tuple[float | None, ...]:
    """The ``z`` a tick record keeps: the 3-row measurement, plus the size-based range handed to
    the core as a 4th entry when ``estimator.size_range`` is on (the inverse of :func:`core_inputs`)."""
    return (*z, range_m) if size_range else z


def core_inputs(
    z: tuple[float | None, ...],
) -> tuple[tuple[float | None, float | None, float | None], float | None]:
    """A recorded ``z`` split into what :meth:`DockingCore.tick` takes: the 3-row measurement and
    the size-based range (None when the record has none)."""
    return (z[0], z[1], z[2]), (z[3] if len(z) == 4 else None)
