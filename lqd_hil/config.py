"""Typed settings of lqd-hil, with Table 1 of Kim & Rock (2009) as the defaults.

One frozen dataclass per TOML section; :func:`load_config` reads a TOML file, rejects unknown keys,
wrong types and physically meaningless values with a :class:`ConfigError` that names the key.
Angles are degrees in the file (``*_deg`` keys) and radians everywhere inside (the ``*_rad``
properties). Every key is documented in the README's configuration table.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import numpy as np

from lqd_hil.vision.config import VisionConfig


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    ``key`` is the dotted TOML key (``estimator.initial_covariance``); ``str(err)`` is one line
    that names it and says what is wrong.
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self.message = message
        super().__init__(f"{key}: {message}")


class StartupError(ConfigError):
    """Something a run needs cannot be used: a file, device, URL or output path that does not
    exist, cannot be opened or is malformed. ``key`` names the setting (``link.url``, ``--log``);
    raised before anything is written or sent."""


def ensure_folder(option: str, path: Path) -> Path:
    """Create the output folder ``path`` (and its parents) for ``option``; a path that cannot be
    a folder is a :class:`StartupError` naming the option."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StartupError(option, f"cannot create the folder {path}: {exc.strerror or exc}") from None
    return path


@dataclass(frozen=True, slots=True)
class Range:
    """The accepted interval of a numeric key: ``lo < v`` (``lo_open``) or ``lo <= v``, and
    ``v <= hi``; NaN and infinities never fit. ``str()`` is the interval as the README lists it."""

    lo: float
    hi: float
    lo_open: bool = False

    def contains(self, value: float) -> bool:
        if not math.isfinite(value) or value > self.hi:  # hi may be math.inf: no upper bound
            return False
        return value > self.lo if self.lo_open else value >= self.lo

    def __str__(self) -> str:
        return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]"

    def describe(self) -> str:
        low = f"{'>' if self.lo_open else '>='} {self.lo:g}"
        return low if self.hi == math.inf else f"{low} and <= {self.hi:g}"


_TIMEOUT = Range(0.0, 3600.0, lo_open=True)

#: The accepted range of every bounded numeric key (for a list: of each entry). Values outside
#: are accepted by nothing downstream: a rate of 1e-300 Hz or a timeout of 1e300 s only fails
#: later, in the middle of a run. The README's "Value ranges" table lists exactly these.
RANGES: dict[str, Range] = {
    "vehicle.wheelbase_m": Range(0.05, 5.0),
    "vehicle.design_speed_m_s": Range(0.0, 5.0, lo_open=True),
    "vehicle.speed_time_constant_s": Range(0.01, 10.0),
    "estimator.process_noise": Range(0.0, 1e4),
    "estimator.measurement_noise": Range(1e-10, 1e4),
    "estimator.initial_covariance": Range(1e-10, 1e4),
    "estimator.initial_range_m": Range(0.0, 1000.0, lo_open=True),
    "estimator.range_floor_m": Range(0.0, 10.0, lo_open=True),
    "estimator.max_range_m": Range(1.0, 100.0),
    "estimator.hybrid_switch_range_m": Range(0.0, 1000.0, lo_open=True),
    "estimator.hybrid_max_relative_sd": Range(0.0, 10.0, lo_open=True),
    "camera.mount_yaw_deg": Range(-45.0, 45.0),
    "estimator.travel_offset_deg": Range(-30.0, 30.0),
    "estimator.ukf_alpha": Range(0.0, 10.0, lo_open=True),
    "estimator.ukf_beta": Range(0.0, 10.0),
    "estimator.ukf_kappa": Range(-10.0, 10.0),
    "estimator.travel_offset_sd_deg": Range(0.0, 30.0, lo_open=True),
    "estimator.travel_offset_drift_deg": Range(0.0, 10.0),
    "estimator.gyro_bias_sd_deg_s": Range(0.0, 30.0, lo_open=True),
    "estimator.gyro_bias_drift_deg_s": Range(0.0, 10.0),
    "estimator.track_offset_sd_deg": Range(0.0, 90.0, lo_open=True),
    "controller.state_weight": Range(0.0, 1e6),
    "controller.control_weight": Range(1e-6, 1e6),
    "controller.rate_hz": Range(1.0, 200.0),
    "controller.min_linearisation_range_m": Range(0.0, 100.0, lo_open=True),
    "controller.care_shift": Range(0.0, 1.0),
    "controller.pn_gain": Range(0.0, 20.0),
    "controller.pn_range_m": Range(0.0, 100.0),
    "docking.stopping_zone_m": Range(0.0, 100.0, lo_open=True),
    "docking.stop_range_m": Range(0.0, 100.0),
    "docking.terminal_range_m": Range(0.0, 100.0, lo_open=True),
    "docking.heading_time_constant_s": Range(0.0, 60.0, lo_open=True),
    "docking.max_duration_s": _TIMEOUT,
    "docking.target_lost_timeout_s": _TIMEOUT,
    "docking.telemetry_timeout_s": _TIMEOUT,
    "docking.terminal_lookahead_m": Range(0.0, 100.0),
    "docking.terminal_min_speed_m_s": Range(0.0, 5.0),
    "link.connect_timeout_s": _TIMEOUT,
    "link.link_timeout_s": _TIMEOUT,
    "link.mode_timeout_s": _TIMEOUT,
    "link.arm_timeout_s": _TIMEOUT,
    "runtime.wait_target_timeout_s": _TIMEOUT,
    "runtime.frame_max_age_s": _TIMEOUT,
    "runtime.acquire_frames": Range(1, 1000),
    "runtime.max_consecutive_late": Range(1, 10000),
    "runtime.late_factor": Range(1.0, 100.0),
    "runtime.dock_slide_m": Range(0.0, 1.0),
    "runtime.dock_align_deg": Range(0.0, 30.0),
}


def _check_ranges(section: str, obj: Any) -> None:
    """Check every field of ``obj`` that :data:`RANGES` bounds (lists entry by entry)."""
    for f in dataclasses.fields(obj):
        key = f"{section}.{f.name}"
        rng = RANGES.get(key)
        if rng is None:
            continue
        value = getattr(obj, f.name)
        for i, v in enumerate(value) if isinstance(value, tuple) else [(None, value)]:
            if not rng.contains(v):
                each, where = ("", "") if i is None else (" (each entry)", f" entry {i}")
                raise ConfigError(key, f"must be a finite number {rng.describe()}{each}, got{where} {v!r}")


def _diag_pd(key: str, values: tuple[float, ...], n: int, *, semi: bool = False) -> None:
    """A diagonal covariance or weight given as its diagonal must be positive (semi)definite."""
    if len(values) != n:
        raise ConfigError(key, f"must have {n} entries (the diagonal), got {len(values)}")
    for i, v in enumerate(values):
        ok = math.isfinite(v) and (v >= 0.0 if semi else v > 0.0)
        if not ok:
            kind = "positive semidefinite" if semi else "positive definite"
            raise ConfigError(key, f"is not {kind}: entry {i} is {v!r}")


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """The rover (Table 1). Rear-wheel steering; the model point is the front axle."""

    wheelbase_m: float = 0.335
    max_steer_deg: float = 16.0
    design_speed_m_s: float = 0.3
    speed_time_constant_s: float = 0.2

    def __post_init__(self) -> None:
        _check_ranges("vehicle", self)
        if not (0.0 < self.max_steer_deg < 89.0):
            raise ConfigError("vehicle.max_steer_deg", f"must be in (0, 89) deg, got {self.max_steer_deg!r}")

    @property
    def max_steer_rad(self) -> float:
        return math.radians(self.max_steer_deg)


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Where the camera can see the target (Table 1: 30 deg half-view angle)."""

    half_view_deg: float = 30.0
    mount_yaw_deg: float = 0.0
    edge_margin_deg: float = 3.0

    def __post_init__(self) -> None:
        if not (0.0 < self.half_view_deg < 90.0):
            raise ConfigError("camera.half_view_deg", f"must be in (0, 90) deg, got {self.half_view_deg!r}")
        if not (math.isfinite(self.edge_margin_deg) and 0.0 <= self.edge_margin_deg < self.half_view_deg):
            raise ConfigError("camera.edge_margin_deg",
                              f"must be in [0, half_view_deg), got {self.edge_margin_deg!r}")

    @property
    def half_view_rad(self) -> float:
        return math.radians(self.half_view_deg)

    @property
    def mount_yaw_rad(self) -> float:
        """The camera axis relative to the rover's body axis, counter-clockwise (rad)."""
        return math.radians(self.mount_yaw_deg)

    @property
    def edge_margin_rad(self) -> float:
        return math.radians(self.edge_margin_deg)


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """Square-root EKF on x = [rho, beta, psi, V] (Table 1 noise and initial covariance).

    ``process_noise`` is the continuous spectral density Q_e (per second);
    ``measurement_noise`` the per-sample variances R_e of z = [beta - psi, psi, V] in rad^2, rad^2,
    (m/s)^2; ``initial_covariance`` the diagonal of P_0 in m^2, rad^2, rad^2, (m/s)^2. All three
    are given for [rho, beta, psi, V] whatever the ``parameterisation``: ``"range"`` runs the filter
    on rho itself (the paper), ``"inverse_range"`` on w = 1/rho (modified polar coordinates; the
    estimate is still reported as [rho, beta, psi, V] with its square root, see
    :mod:`lqd_hil.estimation.srekf`), ``"hybrid"`` on 1/rho once the estimated range is below
    ``hybrid_switch_range_m`` and its standard deviation below ``hybrid_max_relative_sd`` times
    the estimated range, on rho otherwise (a Gaussian prior in rho with 30 % spread maps to a
    poor Gaussian in 1/rho, while the bearing likelihood is near-Gaussian in 1/rho).

    ``size_range`` (off by default: the paper's filter is bearing-only) adds the range from the
    pylon's apparent height (``vision.pylon_height_m``) as a weak measurement every frame whose
    pylon does not touch the image border: standard deviation ``size_range_relative_sd`` times
    the range, gated out beyond ``size_range_gate_sd`` standard deviations of its innovation
    (0: no gate). See docs/size_range.md.

    ``max_range_m`` bounds the range estimate: a step whose mean ends beyond it is conditioned
    on ``rho <= max_range_m`` (a truncated Gaussian: mean and square root together), in either
    coordinate; in inverse range the range a filter reports (not its state) is kept a possible
    distribution within it (EKF: sigma_rho capped, UKF: moments conditioned on the bound where a
    sigma point lies beyond it); see docs/estimation.md, "The range bound".

    ``camera_gate_sd`` (0 = off, the default) gates the camera bearing row: an innovation
    beyond that many standard deviations of its predicted spread ``sqrt(h P h^T + r)`` is not
    applied (a wrong blob, a reflection); see docs/estimation.md, "Consistency".

    ``kind`` chooses the filter behind the one estimator interface
    (:mod:`lqd_hil.estimation.estimator`): ``"srekf"`` the square-root EKF (the default),
    ``"srukf"`` the square-root unscented filter (:mod:`lqd_hil.estimation.srukf`) with the
    scaled unscented transform's ``ukf_alpha`` (spread), ``ukf_beta`` (2: Gaussian prior) and
    ``ukf_kappa``; both run every option above (coordinate, size range, auxiliary states).
    """

    kind: Literal["srekf", "srukf"] = "srekf"

    process_noise: tuple[float, ...] = (1e-5, 1e-5, 1e-5, 1e-5)
    measurement_noise: tuple[float, ...] = (0.0012, 3.0462e-6, 1e-4)
    initial_covariance: tuple[float, ...] = (2.25, 0.0076, 0.0003, 0.01)
    initial_range_m: float = 5.0
    range_floor_m: float = 0.3
    max_range_m: float = 15.0
    parameterisation: Literal["range", "inverse_range", "hybrid"] = "inverse_range"
    hybrid_switch_range_m: float = 2.0
    hybrid_max_relative_sd: float = 0.25
    size_range: bool = False
    size_range_relative_sd: float = 0.15
    size_range_gate_sd: float = 4.0
    camera_gate_sd: float = 0.0
    travel_offset: bool = True
    travel_offset_deg: float = 0.0
    travel_offset_sd_deg: float = 3.0
    travel_offset_drift_deg: float = 0.05
    gyro_bias: bool = True
    gyro_bias_sd_deg_s: float = 0.5
    gyro_bias_drift_deg_s: float = 0.005
    track_offset_sd_deg: float = 2.0
    track_gate_sd: float = 4.0
    use_track_offset: bool = True
    ukf_alpha: float = 0.5
    ukf_beta: float = 2.0
    ukf_kappa: float = 0.0

    def __post_init__(self) -> None:
        _diag_pd("estimator.process_noise", self.process_noise, 4, semi=True)
        _diag_pd("estimator.measurement_noise", self.measurement_noise, 3)
        _diag_pd("estimator.initial_covariance", self.initial_covariance, 4)
        _check_ranges("estimator", self)
        if not (math.isfinite(self.size_range_relative_sd) and 0.0 < self.size_range_relative_sd <= 1.0):
            raise ConfigError("estimator.size_range_relative_sd",
                              f"must be in (0, 1], got {self.size_range_relative_sd!r}")
        if not self.max_range_m > self.initial_range_m:
            raise ConfigError("estimator.max_range_m",
                              f"must be > estimator.initial_range_m ({self.initial_range_m!r}), "
                              f"got {self.max_range_m!r}")
        for key in ("size_range_gate_sd", "camera_gate_sd", "track_gate_sd"):
            gate = getattr(self, key)
            if not (math.isfinite(gate) and (gate == 0.0 or gate >= 1.0)):
                raise ConfigError(f"estimator.{key}",
                                  f"must be 0 (no gate) or a finite number >= 1 (standard "
                                  f"deviations), got {gate!r}")

    @property
    def Q(self) -> np.ndarray:
        return np.diag(self.process_noise)

    @property
    def R(self) -> np.ndarray:
        return np.diag(self.measurement_noise)

    @property
    def P0(self) -> np.ndarray:
        return np.diag(self.initial_covariance)


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """LQD (eqs. 31-33) or the certainty-equivalence LQR baseline.

    ``state_weight`` is diag Q_c on [rho, beta, psi, V]; ``control_weight`` diag R_c on [delta, V_c];
    the uncertainty weight W_c follows from Q_c by eq. 19.
    """

    kind: Literal["lqd", "ce"] = "lqd"
    state_weight: tuple[float, ...] = (9.0, 1.0, 1.0, 1.0)
    control_weight: tuple[float, ...] = (100.0, 100.0)
    rate_hz: float = 20.0
    final_heading_deg: float = 0.0
    min_linearisation_range_m: float = 0.5
    care_shift: float = 1e-3
    lambda_ss: Literal["filter_are", "zero"] = "zero"
    pn_feedforward: bool = True
    pn_gain: float = 3.0
    pn_range_m: float = 1.5

    def __post_init__(self) -> None:
        _diag_pd("controller.state_weight", self.state_weight, 4, semi=True)
        _diag_pd("controller.control_weight", self.control_weight, 2)
        _check_ranges("controller", self)
        if not (math.isfinite(self.final_heading_deg) and abs(self.final_heading_deg) <= 180.0):
            raise ConfigError("controller.final_heading_deg", "must be in [-180, 180] deg")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def final_heading_rad(self) -> float:
        return math.radians(self.final_heading_deg)


@dataclass(frozen=True, slots=True)
class DockingConfig:
    """The docking supervisor: stopping zone, stop rule, terminal steering, limits and failsafes.

    Defaults are the best measured in docs/tuning.md (stop at an estimated 0.3 m, heading hold
    below 1 m), not the paper's (which gives no numbers for them).
    """

    stopping_zone_m: float = 0.5
    stop_range_m: float = 0.3
    camera_in_zone: bool = True
    terminal_steering: Literal["controller", "heading_hold"] = "heading_hold"
    terminal_range_m: float = 3.0
    heading_time_constant_s: float = 0.5
    terminal_lookahead_m: float = 3.0
    terminal_min_speed_m_s: float = 0.08
    max_duration_s: float = 60.0
    target_lost_timeout_s: float = 1.0
    telemetry_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        _check_ranges("docking", self)
        if self.stop_range_m >= self.stopping_zone_m:
            raise ConfigError("docking.stop_range_m", "must be smaller than docking.stopping_zone_m")


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """The MAVLink link to the autopilot (see the README's link section).

    ``system_id`` is the companion's MAVLink system id: ArduPilot's GCS failsafe counts only
    heartbeats from MAV_GCS_SYSID (default 255), so the default makes the autopilot hold when the
    companion goes silent.
    """

    url: str = "tcp:127.0.0.1:5760"
    system_id: int = 255
    signing_key_file: str | None = None
    connect_timeout_s: float = 30.0
    link_timeout_s: float = 3.0
    mode_timeout_s: float = 60.0
    arm_timeout_s: float = 90.0
    tlog: bool = True

    def __post_init__(self) -> None:
        if not self.url:
            raise ConfigError("link.url", "must not be empty")
        if not (1 <= self.system_id <= 255):
            raise ConfigError("link.system_id", f"must be 1..255, got {self.system_id!r}")
        _check_ranges("link", self)


@dataclass(frozen=True, slots=True)
class RuntimeConfig:
    """The live loop on the companion computer: camera, acquisition, failsafe bounds."""

    camera: str = "0"
    wait_target_timeout_s: float = 60.0
    acquire_frames: int = 3
    min_confidence: float = 0.3
    initial_range: Literal["config", "size"] = "config"
    dock_axis_deg: float | None = None
    use_measured_yaw_rate: bool = True
    use_measured_speed: bool = True
    frame_max_age_s: float = 0.25
    max_consecutive_late: int = 10
    late_factor: float = 1.5
    hold_on_exit: bool = True
    realtime_priority: int = 10
    output: Literal["guided", "landing-target"] = "guided"
    dock_slide_m: float = 0.2
    dock_align_deg: float = 1.0

    def __post_init__(self) -> None:
        if not self.camera:
            raise ConfigError("runtime.camera", "must not be empty")
        _check_ranges("runtime", self)
        if not (0.0 <= self.min_confidence <= 1.0):
            raise ConfigError("runtime.min_confidence", "must be in [0, 1]")
        if self.dock_axis_deg is not None and not (math.isfinite(self.dock_axis_deg)
                                                   and abs(self.dock_axis_deg) <= 360.0):
            raise ConfigError("runtime.dock_axis_deg", "must be in [-360, 360] deg")
        if not (0 <= self.realtime_priority <= 99):
            raise ConfigError("runtime.realtime_priority", "must be 0 (off) or a SCHED_FIFO priority 1..99")


@dataclass(frozen=True, slots=True)
class Config:
    """All settings of one run. ``Config()`` is the paper's Table 1 set-up."""

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    docking: DockingConfig = field(default_factory=DockingConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    vision: VisionConfig = field(default_factory=VisionConfig)

    def replace(self, **sections: Mapping[str, Any]) -> Config:
        """A copy with some keys changed: ``cfg.replace(controller={"kind": "ce"})``.

        Values are validated exactly as in a file.
        """
        merged = to_dict(self)
        for name, values in sections.items():
            if name not in merged:
                raise ConfigError(name, "unknown section")
            merged[name] = {**merged[name], **dict(values)}
        return from_dict(merged)


def _convert(key: str, value: Any, hint: Any) -> Any:
    """Check ``value`` from TOML against the field type ``hint``; return the typed value."""
    origin = get_origin(hint)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"must be true or false, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(key, f"must be a number, got {type(value).__name__} {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"must be an integer, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"must be a string, got {value!r}")
        return value
    if origin is Literal:
        allowed = get_args(hint)
        if value not in allowed:
            raise ConfigError(key, f"must be one of {', '.join(map(repr, allowed))}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(key, f"must be a list of numbers, got {value!r}")
        (item,) = get_args(hint)[:1]
        return tuple(_convert(f"{key}[{i}]", v, item) for i, v in enumerate(value))
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(hint) if a is not type(None)]
        if value is None:
            return None
        return _convert(key, value, args[0])
    raise TypeError(f"unsupported config type {hint!r} for {key}")  # pragma: no cover


def _build(cls: type, key: str, values: Mapping[str, Any]) -> Any:
    if not isinstance(values, Mapping):
        raise ConfigError(key, f"must be a table, got {values!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k in values:
        if k not in names:
            raise ConfigError(f"{key}.{k}" if key else k, f"unknown key (known: {', '.join(sorted(names))})")
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        sub = f"{key}.{f.name}" if key else f.name
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            kwargs[f.name] = _build(hint, sub, values[f.name])  # type: ignore[arg-type]
        else:
            kwargs[f.name] = _convert(sub, values[f.name], hint)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as exc:  # a section's own validation (e.g. VisionConfig)
        text = str(exc)
        head, _, rest = text.partition(" ")
        if head.startswith(f"{key}.") and rest:
            raise ConfigError(head, rest) from None
        raise ConfigError(key, text) from None


def from_dict(values: Mapping[str, Any]) -> Config:
    """Build a validated :class:`Config` from nested mappings (missing keys take defaults)."""
    return typing.cast(Config, _build(Config, "", values))


def to_dict(cfg: Config) -> dict[str, dict[str, Any]]:
    """The config as nested plain dicts (lists for tuples): what a log records, TOML-shaped."""
    out: dict[str, dict[str, Any]] = {}
    for f in dataclasses.fields(cfg):
        section = getattr(cfg, f.name)
        out[f.name] = {
            g.name: list(v) if isinstance(v := getattr(section, g.name), tuple) else v
            for g in dataclasses.fields(section)
        }
    return out


def load_config(path: str | Path | None) -> Config:
    """Read a TOML config file; ``None`` gives the defaults.

    Raises :class:`ConfigError` (key ``<file>`` for unreadable, non-UTF-8 or malformed files). A
    UTF-8 byte-order mark at the start is accepted.
    """
    if path is None:
        return Config()
    p = Path(path)
    try:
        # utf-8-sig: the byte-order mark that editors on Windows put first is dropped.
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read config file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), f"not a UTF-8 text file (byte 0x{exc.object[exc.start]:02x} at "
                          f"offset {exc.start}); TOML files are UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), f"not valid TOML: {exc}") from None
    return from_dict(data)
