"""The per-tick record and the event record of a flight log, with their JSON schema.

One record type, :class:`TickRecord`, is written by the runtime, the offline simulator and the
emulator's recorder, and read back by replay and the plots. Each field's type, unit and meaning is
declared once, in the ``spec`` metadata of the dataclass field; the JSON schema
(:func:`tick_json_schema`), the validation on construction and the JSON encoding are all derived
from that one declaration.

JSON encoding. Finite floats are written with ``repr`` (shortest round-trip form), so every finite
float, ``-0.0`` and subnormals included, reads back bit for bit. JSON has no NaN or infinity: those
are written as the strings ``"NaN"``, ``"Infinity"`` and ``"-Infinity"`` and read back as the
corresponding float (a NaN's payload bits are not kept: every NaN reads back as ``float("nan")``).
Tuples are JSON arrays; optional fields are ``null`` when absent.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, ClassVar

SCHEMA_VERSION = 2
"""Version of the flight-log schema (tick, event and channel layout). Bump on any change that an
older reader would misread; readers refuse logs whose version is newer than theirs."""

_NONFINITE_TO_JSON = {"nan": "NaN", "inf": "Infinity", "-inf": "-Infinity"}
_NONFINITE_FROM_JSON = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


class RecordError(ValueError):
    """A record field has the wrong type, shape or value (names the field path)."""


# ---------------------------------------------------------------------------------------------
# Field specifications: one small class per JSON shape. Each knows its JSON schema, how to
# validate/normalise a Python value, and how to encode to / decode from JSON values.
# ---------------------------------------------------------------------------------------------


class Spec:
    """A field shape: JSON schema, validation of Python values, JSON encoding and decoding."""

    description: str = ""

    def schema(self) -> dict[str, Any]:
        raise NotImplementedError

    def coerce(self, value: Any, path: str) -> Any:
        """Validate ``value`` and return its canonical immutable Python form."""
        raise NotImplementedError

    def encode(self, value: Any) -> Any:
        """Canonical Python value -> JSON-compatible value."""
        return value

    def decode(self, value: Any, path: str) -> Any:
        """JSON value -> canonical Python value (validated)."""
        return self.coerce(value, path)


class FloatSpec(Spec):
    """An IEEE double. By default non-finite values are allowed (encoded as strings);
    ``minimum`` makes the field finite and bounded below (used for times)."""

    def __init__(self, description: str = "", minimum: float | None = None) -> None:
        self.description = description
        self.minimum = minimum

    def schema(self) -> dict[str, Any]:
        out: dict[str, Any]
        if self.minimum is None:
            out = {"oneOf": [{"type": "number"}, {"enum": list(_NONFINITE_FROM_JSON)}]}
        else:
            out = {"type": "number", "minimum": self.minimum}
        if self.description:
            out["description"] = self.description
        return out

    def coerce(self, value: Any, path: str) -> float:
        if type(value) is not float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                # numpy float64 is a float subclass; float32 and numpy ints have __float__
                if not (type(value).__module__ == "numpy" and hasattr(value, "__float__")):
                    raise RecordError(
                        f"{path}: expected a float, got {type(value).__name__} {value!r}"
                    )
            value = float(value)
        if self.minimum is not None and not value >= self.minimum:  # also rejects NaN
            raise RecordError(f"{path}: {value!r} must be finite and >= {self.minimum}")
        if self.minimum is not None and value == math.inf:
            raise RecordError(f"{path}: {value!r} must be finite")
        return value

    def encode(self, value: float) -> float | str:
        if math.isfinite(value):
            return value
        return _NONFINITE_TO_JSON[repr(value)]

    def decode(self, value: Any, path: str) -> float:
        if isinstance(value, str):
            try:
                return _NONFINITE_FROM_JSON[value]
            except KeyError:
                raise RecordError(
                    f"{path}: string {value!r} is not a float (only NaN, Infinity, -Infinity)"
                ) from None
        return self.coerce(value, path)


class IntSpec(Spec):
    def __init__(self, description: str = "", minimum: int | None = None) -> None:
        self.description = description
        self.minimum = minimum

    def schema(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": "integer"}
        if self.minimum is not None:
            out["minimum"] = self.minimum
        if self.description:
            out["description"] = self.description
        return out

    def coerce(self, value: Any, path: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            if type(value).__module__ == "numpy" and hasattr(value, "__index__"):
                value = int(value)
            else:
                raise RecordError(f"{path}: expected an int, got {type(value).__name__} {value!r}")
        if self.minimum is not None and value < self.minimum:
            raise RecordError(f"{path}: {value} is below the minimum {self.minimum}")
        return int(value)


class BoolSpec(Spec):
    def __init__(self, description: str = "") -> None:
        self.description = description

    def schema(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": "boolean"}
        if self.description:
            out["description"] = self.description
        return out

    def coerce(self, value: Any, path: str) -> bool:
        if isinstance(value, bool):
            return value
        if type(value).__module__ == "numpy" and type(value).__name__ in ("bool", "bool_"):
            return bool(value)
        raise RecordError(f"{path}: expected a bool, got {type(value).__name__} {value!r}")


class StrSpec(Spec):
    def __init__(self, description: str = "", choices: Sequence[str] | None = None) -> None:
        self.description = description
        self.choices = tuple(choices) if choices is not None else None

    def schema(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": "string"}
        if self.choices is not None:
            out["enum"] = list(self.choices)
        if self.description:
            out["description"] = self.description
        return out

    def coerce(self, value: Any, path: str) -> str:
        if not isinstance(value, str):
            raise RecordError(f"{path}: expected a string, got {type(value).__name__} {value!r}")
        if self.choices is not None and value not in self.choices:
            raise RecordError(f"{path}: {value!r} is not one of {', '.join(self.choices)}")
        return value


class OptionalSpec(Spec):
    """``None`` (JSON null) or a value of the inner spec."""

    def __init__(self, inner: Spec, description: str = "") -> None:
        self.inner = inner
        self.description = description

    def schema(self) -> dict[str, Any]:
        out: dict[str, Any] = {"oneOf": [{"type": "null"}, self.inner.schema()]}
        if self.description:
            out["description"] = self.description
        return out

    def coerce(self, value: Any, path: str) -> Any:
        return None if value is None else self.inner.coerce(value, path)

    def encode(self, value: Any) -> Any:
        return None if value is None else self.inner.encode(value)

    def decode(self, value: Any, path: str) -> Any:
        return None if value is None else self.inner.decode(value, path)


class TupleSpec(Spec):
    """A tuple of items of one spec; ``lengths`` lists the allowed lengths."""

    def __init__(self, item: Spec, lengths: Sequence[int], description: str = "") -> None:
        self.item = item
        self.lengths = tuple(lengths)
        self.description = description

    def schema(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "type": "array",
            "items": self.item.schema(),
            "minItems": min(self.lengths),
            "maxItems": max(self.lengths),
        }
        if len(self.lengths) > 1:
            out["$comment"] = "length one of " + ", ".join(map(str, self.lengths))
        if self.description:
            out["description"] = self.description
        return out

    def _check_len(self, value: Any, path: str) -> None:
        if isinstance(value, str | bytes | Mapping) or not hasattr(value, "__len__"):
            raise RecordError(f"{path}: expected a sequence, got {type(value).__name__}")
        if len(value) not in self.lengths:
            allowed = " or ".join(map(str, self.lengths))
            raise RecordError(f"{path}: expected {allowed} items, got {len(value)}")

    def coerce(self, value: Any, path: str) -> tuple[Any, ...]:
        if type(value) is tuple and len(value) in self.lengths and isinstance(self.item, FloatSpec):
            if all(type(v) is float for v in value):
                return value
        self._check_len(value, path)
        coerce = self.item.coerce
        return tuple(coerce(v, f"{path}[{i}]") for i, v in enumerate(value))

    def encode(self, value: tuple[Any, ...]) -> list[Any]:
        enc = self.item.encode
        return [enc(v) for v in value]

    def decode(self, value: Any, path: str) -> tuple[Any, ...]:
        if not isinstance(value, list):
            raise RecordError(f"{path}: expected a JSON array, got {type(value).__name__}")
        self._check_len(value, path)
        dec = self.item.decode
        return tuple(dec(v, f"{path}[{i}]") for i, v in enumerate(value))


class ObjectSpec(Spec):
    """A mapping with exactly the declared keys; stored read-only (``MappingProxyType``)."""

    def __init__(self, props: Mapping[str, Spec], description: str = "") -> None:
        self.props = dict(props)
        self.description = description

    def schema(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "type": "object",
            "properties": {k: s.schema() for k, s in self.props.items()},
            "required": list(self.props),
            "additionalProperties": False,
        }
        if self.description:
            out["description"] = self.description
        return out

    def _check_keys(self, value: Any, path: str) -> None:
        if not isinstance(value, Mapping):
            raise RecordError(f"{path}: expected a mapping, got {type(value).__name__}")
        if value.keys() != self.props.keys():
            missing = sorted(set(self.props) - set(value))
            extra = sorted(set(value) - set(self.props))
            raise RecordError(f"{path}: missing keys {missing}, unknown keys {extra}")

    def coerce(self, value: Any, path: str) -> Mapping[str, Any]:
        self._check_keys(value, path)
        return MappingProxyType(
            {k: s.coerce(value[k], f"{path}.{k}") for k, s in self.props.items()}
        )

    def encode(self, value: Mapping[str, Any]) -> dict[str, Any]:
        return {k: s.encode(value[k]) for k, s in self.props.items()}

    def decode(self, value: Any, path: str) -> Mapping[str, Any]:
        self._check_keys(value, path)
        return MappingProxyType(
            {k: s.decode(value[k], f"{path}.{k}") for k, s in self.props.items()}
        )


class JsonValueSpec(Spec):
    """Free-form JSON object (str keys) or null; copied, floats must be finite."""

    def __init__(self, description: str = "") -> None:
        self.description = description

    def schema(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": ["object", "null"]}
        if self.description:
            out["description"] = self.description
        return out

    def coerce(self, value: Any, path: str) -> Any:
        if value is None:
            return None
        if not isinstance(value, Mapping):
            raise RecordError(f"{path}: expected a mapping or None, got {type(value).__name__}")
        return MappingProxyType(json_plain(value, path))

    def encode(self, value: Any) -> Any:
        return None if value is None else dict(value)


def json_plain(value: Any, path: str) -> Any:
    """Deep-copy ``value`` into plain JSON types (dict, list, str, int, float, bool, None).

    Raises :class:`RecordError` naming the path of anything JSON cannot hold exactly (non-finite
    floats, non-string keys, other objects)."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise RecordError(f"{path}: non-finite float {value!r} cannot be stored here")
        return float(value)
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise RecordError(f"{path}: key {k!r} is not a string")
            out[k] = json_plain(v, f"{path}.{k}")
        return out
    if isinstance(value, list | tuple):
        return [json_plain(v, f"{path}[{i}]") for i, v in enumerate(value)]
    if type(value).__module__ == "numpy":
        if hasattr(value, "tolist"):
            return json_plain(value.tolist(), path)
    raise RecordError(f"{path}: {type(value).__name__} is not JSON-serialisable")


def _bits_equal(a: Any, b: Any) -> bool:
    """Structural equality where floats compare by sign and value (NaN == NaN)."""
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_bits_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_bits_equal(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


def _spec(spec: Spec, doc: str, since: int = 1) -> Any:
    """A record field; ``since``: the schema version that added it (later ones default to None)."""
    if since > 1:
        return field(default=None, metadata={"spec": spec, "doc": doc, "since": since})
    return field(metadata={"spec": spec, "doc": doc})


_F = FloatSpec
_OF = OptionalSpec(FloatSpec())
_TIME = FloatSpec(minimum=0.0)


# ---------------------------------------------------------------------------------------------
# The records
# ---------------------------------------------------------------------------------------------


class _Record:
    """Shared behaviour of the frozen, slotted record dataclasses below."""

    __slots__ = ()
    SCHEMA_NAME: ClassVar[str]
    _SPECS: ClassVar[tuple[tuple[str, Spec], ...]]
    _ADDED: ClassVar[frozenset[str]]

    def __post_init__(self) -> None:
        name = type(self).__name__
        for fname, spec in self._SPECS:
            object.__setattr__(self, fname, spec.coerce(getattr(self, fname), f"{name}.{fname}"))

    def __reduce__(self) -> tuple[Any, ...]:
        # MappingProxyType fields do not pickle; rebuild from the JSON form (exact).
        return (_rebuild, (type(self), self.to_dict()))

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible dict (non-finite floats as strings); ``json.dumps`` needs no options."""
        return {fname: spec.encode(getattr(self, fname)) for fname, spec in self._SPECS}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Any:
        """Inverse of :meth:`to_dict`; raises :class:`RecordError` on missing/unknown keys."""
        name = cls.__name__
        if not isinstance(data, Mapping):
            raise RecordError(f"{name}: expected a JSON object, got {type(data).__name__}")
        keys = [f for f, _ in cls._SPECS]
        if data.keys() != set(keys):
            # Fields added in later schema versions are optional: a log written before them
            # reads with None there.
            missing = sorted(f for f, s in cls._SPECS
                             if f not in data and not (f in cls._ADDED and isinstance(s, OptionalSpec)))
            extra = sorted(set(data) - set(keys))
            if missing or extra:
                raise RecordError(f"{name}: missing fields {missing}, unknown fields {extra}")
        obj = object.__new__(cls)
        for f, s in cls._SPECS:
            # decode() validates as coerce() does, so __post_init__ is not run a second time
            object.__setattr__(obj, f, s.decode(data[f], f"{name}.{f}") if f in data else None)
        return obj

    def identical(self, other: object) -> bool:
        """Bit-exact equality: like ``==`` but NaN equals NaN and ``-0.0`` differs from ``0.0``.

        NaN payload bits are not compared (JSON does not keep them)."""
        if type(other) is not type(self):
            return False
        return all(_bits_equal(getattr(self, f), getattr(other, f)) for f, _ in self._SPECS)

    @classmethod
    def json_schema(cls) -> dict[str, Any]:
        """JSON schema (draft 2020-12) of :meth:`to_dict`'s output."""
        props = {}
        for f in fields(cls):  # type: ignore[arg-type]
            s = f.metadata["spec"].schema()
            s.setdefault("description", f.metadata["doc"])
            props[f.name] = s
        return {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"urn:lqd-hil:flightlog:{cls.SCHEMA_NAME}:v{SCHEMA_VERSION}",
            "title": cls.SCHEMA_NAME,
            "description": (cls.__doc__ or "").strip().splitlines()[0],
            "type": "object",
            "properties": props,
            "required": list(props),
            "additionalProperties": False,
            "x-lqd-schema-version": SCHEMA_VERSION,
        }

    @classmethod
    def field_docs(cls) -> list[tuple[str, str]]:
        """(field name, description) pairs in declaration order, for documentation."""
        return [(f.name, f.metadata["doc"]) for f in fields(cls)]  # type: ignore[arg-type]


def _rebuild(cls: Any, data: dict[str, Any]) -> Any:
    return cls.from_dict(data)


def _finish(cls: Any) -> Any:
    cls._SPECS = tuple((f.name, f.metadata["spec"]) for f in fields(cls))
    cls._ADDED = frozenset(f.name for f in fields(cls) if f.metadata.get("since", 1) > 1)
    return cls


DETECTION_SPEC = ObjectSpec(
    {
        "detected": BoolSpec("a pylon was found in the frame"),
        "bearing_rad": OptionalSpec(_F(), "bearing of the pylon from the optical axis, rad, "
                                    "positive left of the image centre (the camera's beta - psi)"),
        "u_px": OptionalSpec(_F(), "pylon centre column, px"),
        "v_px": OptionalSpec(_F(), "pylon centre row, px"),
        "height_px": OptionalSpec(_F(), "pylon height in the image, px"),
        "range_m": OptionalSpec(_F(), "range from the pylon's apparent size, m (diagnostic)"),
        "confidence": OptionalSpec(_F(), "segmentation confidence, 0..1 (null: not a number)"),
    },
    "vision output for the frame used this tick",
)
TELEMETRY_SPEC = ObjectSpec(
    {
        "yaw_ned_rad": _F("autopilot yaw, NED (clockwise from north), rad"),
        "yaw_rate_ned_rad_s": _F("autopilot yaw rate, NED, rad/s"),
        "speed_m_s": _F("autopilot ground speed, m/s"),
        "age_s": _F("age of the newest telemetry at the tick, s"),
    },
    "newest autopilot telemetry at the tick",
)
SENT_SPEC = ObjectSpec(
    {
        "yaw_rate_ned_rad_s": _F("SET_ATTITUDE_TARGET body_yaw_rate sent, NED, rad/s"),
        "thrust": _F("SET_ATTITUDE_TARGET thrust sent (speed / WP_SPEED, -1..1)"),
    },
    "what was sent to the autopilot this tick",
)
SOLVER_SPEC = ObjectSpec(
    {
        "status": StrSpec("solver status, e.g. ok / ill_conditioned / failed"),
        "fallback": OptionalSpec(StrSpec(), "fallback used instead of the fresh gain, if any"),
        "residual": _F("relative CARE residual of the solution"),
    },
    "Riccati solver outcome",
)
_OPT_F = OptionalSpec(_F())
OBSERVATION_SPEC = ObjectSpec(
    {
        "t_s": _F("tick time on the run clock, s"),
        "bearing_rad": OptionalSpec(_F(), "usable camera bearing from the camera axis, rad, positive "
                                    "left (null: no fresh usable frame)"),
        "bearing_t_s": OptionalSpec(_F(), "estimated exposure time of that frame on the run clock, s"),
        "heading_rad": OptionalSpec(_F(), "autopilot body heading, dock frame (counter-clockwise), rad"),
        "heading_at_bearing_rad": OptionalSpec(_F(), "body heading at the frame's exposure time "
                                               "(telemetry history), dock frame, rad"),
        "yaw_rate_rad_s": OptionalSpec(_F(), "measured yaw rate, dock frame (counter-clockwise), rad/s"),
        "speed_m_s": OptionalSpec(_F(), "measured ground speed, m/s"),
        "track_offset_rad": OptionalSpec(_F(), "direction of travel minus body heading from the "
                                   "autopilot's positions, rad (null: none)"),
        "range_m": OptionalSpec(_F(), "size-based range of the frame, m (null: not usable)"),
        "target_seen": BoolSpec("the pylon was seen in a fresh frame this tick"),
    },
    "what the tick knew (lqd_hil.observation.Observation), verbatim: replay feeds it back",
)
AUX_SPEC = ObjectSpec(
    {
        "travel_offset_rad": _OPT_F,
        "travel_offset_sd_rad": _OPT_F,
        "gyro_bias_rad_s": _OPT_F,
        "gyro_bias_sd_rad_s": _OPT_F,
    },
    "auxiliary filter states: direction of travel minus camera axis (rad), gyro yaw-rate bias "
    "(rad/s, dock frame), with their standard deviations; null where not estimated",
)
TRUTH_SPEC = ObjectSpec(
    {
        "rho_m": _F("true range to the pylon, m"),
        "beta_rad": _F("true line-of-sight bearing (dock frame, counter-clockwise), rad"),
        "psi_rad": _F("true heading (dock frame, counter-clockwise), rad"),
        "speed_m_s": _F("true speed, m/s"),
        "north_m": _F("true position north, m"),
        "east_m": _F("true position east, m"),
        "yaw_ned_rad": _F("true yaw, NED, rad"),
    },
    "ground truth (simulator or emulator runs only)",
)


@_finish
@dataclass(frozen=True, slots=True)
class TickRecord(_Record):
    """One control tick: inputs, estimate, gain, command, timing (and truth in simulation)."""

    SCHEMA_NAME: ClassVar[str] = "lqd_hil.TickRecord"

    seq: int = _spec(IntSpec(minimum=0), "tick counter from 0")
    t_s: float = _spec(_TIME, "time of the tick on the run clock (monotonic or simulation), s")
    t_wall_s: float = _spec(_TIME, "wall-clock time of the tick, Unix epoch, s")
    phase: str = _spec(StrSpec(), "docking supervisor phase at the end of the tick")
    frame_id: int | None = _spec(
        OptionalSpec(IntSpec(minimum=0)), "id of the camera frame used (None: no new frame)"
    )
    frame_t_s: float | None = _spec(
        OptionalSpec(_TIME), "capture time of that frame on the run clock, s"
    )
    detection: Mapping[str, Any] | None = _spec(
        OptionalSpec(DETECTION_SPEC), "vision output (None: no new frame)"
    )
    z: tuple[float | None, ...] = _spec(
        TupleSpec(_OF, [3, 4]),
        "measurement used: [camera bearing-minus-heading rad, heading rad, speed m/s]; "
        "null where not used this tick; a 4th entry, only with estimator.size_range: the "
        "size-based range handed to the filter, m (null when dropped: pylon at the image border, "
        "not seen or no new frame)",
    )
    telemetry: Mapping[str, Any] | None = _spec(
        OptionalSpec(TELEMETRY_SPEC), "autopilot telemetry (None: none received yet)"
    )
    x_hat: tuple[float, float, float, float] = _spec(
        TupleSpec(_F(), [4]),
        "state estimate after the update: [rho_m, beta_rad, psi_rad, speed_m_s]",
    )
    lam: tuple[float, ...] = _spec(
        TupleSpec(_F(), [10]),
        "lower-triangular covariance square root S, row-wise: s11,s21,s22,s31,s32,s33,s41..s44 "
        "(units of the state: m, rad, rad, m/s)",
    )
    trace_p: float = _spec(_F(), "trace of P = S S^T (mixed units, as in the paper)")
    gain: tuple[float, ...] | None = _spec(
        OptionalSpec(TupleSpec(_F(), [28, 8])),
        "feedback gain K row-major, 2 rows (delta, speed): 2x14 [K_x K_lambda] for LQD, "
        "2x4 K_x for CE/LQG; None when no gain was computed",
    )
    u: tuple[float, float] = _spec(
        TupleSpec(_F(), [2]), "command after saturation: [delta_rad, speed_cmd_m_s]"
    )
    sent: Mapping[str, Any] | None = _spec(
        OptionalSpec(SENT_SPEC), "MAVLink setpoint sent (None: nothing sent, e.g. offline)"
    )
    compute_ms: float = _spec(FloatSpec(minimum=0.0), "compute time of the tick, ms")
    late: bool = _spec(BoolSpec(), "the tick missed its deadline")
    solver: Mapping[str, Any] | None = _spec(
        OptionalSpec(SOLVER_SPEC), "Riccati solver outcome (None: no solve this tick)"
    )
    truth: Mapping[str, Any] | None = _spec(
        OptionalSpec(TRUTH_SPEC), "ground truth, only in simulator/emulator runs"
    )
    obs: Mapping[str, Any] | None = _spec(
        OptionalSpec(OBSERVATION_SPEC), "the tick's observation (schema 2; null in older logs)", since=2
    )
    aux: Mapping[str, Any] | None = _spec(
        OptionalSpec(AUX_SPEC), "auxiliary filter states after the update (schema 2)", since=2
    )


EVENT_KINDS = ("phase_change", "failsafe", "error", "info")


@_finish
@dataclass(frozen=True, slots=True)
class Event(_Record):
    """A discrete event: phase change, failsafe, error or information."""

    SCHEMA_NAME: ClassVar[str] = "lqd_hil.Event"

    t_s: float = _spec(_TIME, "time on the run clock, s")
    kind: str = _spec(StrSpec(choices=EVENT_KINDS), "event kind")
    phase: str = _spec(StrSpec(), "phase after the event")
    reason: str = _spec(StrSpec(), "short machine-readable reason, e.g. target_lost")
    detail: Mapping[str, Any] | None = _spec(JsonValueSpec(), "free-form JSON detail, or null")


def tick_json_schema() -> dict[str, Any]:
    """JSON schema (draft 2020-12) of a :class:`TickRecord` message on ``/lqd/tick``."""
    return TickRecord.json_schema()


def event_json_schema() -> dict[str, Any]:
    """JSON schema (draft 2020-12) of an :class:`Event` message on ``/lqd/events``."""
    return Event.json_schema()


def _type_text(s: Spec) -> str:
    if isinstance(s, OptionalSpec):
        return _type_text(s.inner) + " or null"
    if isinstance(s, FloatSpec):
        return "float" if s.minimum is None else f"float ≥ {s.minimum:g}"
    if isinstance(s, IntSpec):
        return "int" if s.minimum is None else f"int ≥ {s.minimum}"
    if isinstance(s, BoolSpec):
        return "bool"
    if isinstance(s, StrSpec):
        return "string" if s.choices is None else " / ".join(s.choices)
    if isinstance(s, TupleSpec):
        return " or ".join(map(str, s.lengths)) + " × " + _type_text(s.item)
    if isinstance(s, ObjectSpec):
        return "object (below)"
    if isinstance(s, JsonValueSpec):
        return "JSON object or null"
    raise TypeError(type(s).__name__)


def schema_markdown() -> str:
    """The field tables of docs/flightlog.md, generated from the field specifications."""
    out: list[str] = []
    for cls in (TickRecord, Event):
        out += [f"#### `{cls.SCHEMA_NAME}`", "", "| field | type | meaning, units |",
                "|---|---|---|"]
        out += [f"| `{f.name}` | {_type_text(f.metadata['spec'])} | {f.metadata['doc']} |"
                for f in fields(cls)]
        out.append("")
    out += ["#### Objects inside `TickRecord`", "", "| object.key | type | meaning, units |",
            "|---|---|---|"]
    for name, spec in (("detection", DETECTION_SPEC), ("telemetry", TELEMETRY_SPEC),
                       ("sent", SENT_SPEC), ("solver", SOLVER_SPEC), ("truth", TRUTH_SPEC),
                       ("obs", OBSERVATION_SPEC), ("aux", AUX_SPEC)):
        for key, s in spec.props.items():
            doc = s.description or (s.inner.description if isinstance(s, OptionalSpec) else "")
            out.append(f"| `{name}.{key}` | {_type_text(s)} | {doc} |")
    return "\n".join(out) + "\n"
