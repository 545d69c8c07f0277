"""TickRecord / Event: exact JSON round trip, validation at construction, schema agreement."""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
import struct
from typing import Any

import jsonschema
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lqd_hil.flightlog import Event, RecordError, TickRecord
from lqd_hil.flightlog.record import SCHEMA_VERSION, event_json_schema, tick_json_schema
from lqd_hil.flightlog.synthetic import synthetic_tick


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def _json_round_trip(rec: TickRecord) -> TickRecord:
    text = json.dumps(rec.to_dict(), allow_nan=False)  # strict JSON: no NaN literals
    return TickRecord.from_dict(json.loads(text))


def _float_leaves(rec: TickRecord) -> list[float]:
    out: list[float] = []

    def walk(v: object) -> None:
        if isinstance(v, float):
            out.append(v)
        elif isinstance(v, tuple):
            for x in v:
                walk(x)
        elif hasattr(v, "values"):
            for x in v.values():
                walk(x)

    for f in dataclasses.fields(TickRecord):
        walk(getattr(rec, f.name))
    return out


def test_realistic_record_round_trips_exactly() -> None:
    rec = synthetic_tick(3, 0.15, np.random.default_rng(1), t_wall_s=1.7e9)
    back = _json_round_trip(rec)
    assert back == rec
    assert back.identical(rec)
    assert [_bits(x) for x in _float_leaves(back)] == [_bits(x) for x in _float_leaves(rec)]


any_float = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True, width=64)
subnormal = st.floats(min_value=-2.2250738585072014e-308, max_value=2.2250738585072014e-308,
                      allow_subnormal=True, exclude_min=True, exclude_max=True)
float_field = st.one_of(any_float, subnormal, st.sampled_from([0.0, -0.0, 5e-324, -5e-324]))
time_field = st.floats(min_value=0.0, max_value=1e12, allow_subnormal=True)


@settings(max_examples=150, deadline=None)
@given(
    seq=st.integers(0, 2**62),
    t=time_field,
    x=st.lists(float_field, min_size=4, max_size=4),
    lam=st.lists(float_field, min_size=10, max_size=10),
    gain=st.one_of(st.none(), st.lists(float_field, min_size=28, max_size=28),
                   st.lists(float_field, min_size=8, max_size=8)),
    z=st.lists(st.one_of(st.none(), float_field), min_size=3, max_size=3),
    scalars=st.lists(float_field, min_size=12, max_size=12),
    late=st.booleans(),
)
def test_any_floats_round_trip_bit_exact(seq: int, t: float, x: list[float], lam: list[float],
                                         gain: list[float] | None, z: list[float | None],
                                         scalars: list[float], late: bool) -> None:
    rec = TickRecord(
        seq=seq, t_s=t, t_wall_s=t, phase="approach", frame_id=None, frame_t_s=None,
        detection={"detected": True, "bearing_rad": scalars[0], "u_px": scalars[1],
                   "v_px": None, "height_px": scalars[2], "range_m": scalars[3],
                   "confidence": scalars[4]},
        z=tuple(z),  # type: ignore[arg-type]
        telemetry={"yaw_ned_rad": scalars[5], "yaw_rate_ned_rad_s": scalars[6],
                               "speed_m_s": scalars[7], "age_s": scalars[8]},
        x_hat=tuple(x),  # type: ignore[arg-type]
        lam=tuple(lam), trace_p=scalars[9],
        gain=None if gain is None else tuple(gain), u=(scalars[10], scalars[11]), sent=None,
        compute_ms=t, late=late, solver=None, truth=None,
    )
    back = _json_round_trip(rec)
    assert back.identical(rec)
    for a, b in zip(_float_leaves(rec), _float_leaves(back), strict=True):
        if math.isnan(a):
            assert math.isnan(b)
        else:
            assert _bits(a) == _bits(b)


def test_record_json_validates_against_its_schema() -> None:
    schema = tick_json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    rng = np.random.default_rng(2)
    for i in range(20):
        validator.validate(synthetic_tick(i, 0.05 * i, rng, with_truth=i % 2 == 0).to_dict())
    nonfinite = dataclasses.replace(synthetic_tick(0, 0.0, rng), trace_p=math.inf)
    validator.validate(json.loads(json.dumps(nonfinite.to_dict(), allow_nan=False)))
    bad = synthetic_tick(0, 0.0, rng).to_dict()
    bad["x_hat"] = bad["x_hat"][:3]
    with pytest.raises(jsonschema.ValidationError):
        validator.validate(bad)


def test_schema_lists_every_field_with_version() -> None:
    schema = tick_json_schema()
    names = [f.name for f in dataclasses.fields(TickRecord)]
    assert list(schema["properties"]) == names
    assert schema["required"] == names
    assert schema["x-lqd-schema-version"] == SCHEMA_VERSION
    assert all(p.get("description") for p in schema["properties"].values())
    jsonschema.Draft202012Validator.check_schema(event_json_schema())


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"x_hat": (1.0, 2.0, 3.0)}, r"TickRecord.x_hat: expected 4 items, got 3"),
        ({"lam": (0.0,) * 9}, r"TickRecord.lam: expected 10 items"),
        ({"gain": (0.0,) * 27}, r"TickRecord.gain: expected 28 or 8 items"),
        ({"u": (True, 0.3)}, r"TickRecord.u\[0\]: expected a float, got bool"),
        ({"seq": -1}, r"TickRecord.seq: -1 is below the minimum 0"),
        ({"seq": 1.0}, r"TickRecord.seq: expected an int"),
        ({"t_s": math.nan}, r"TickRecord.t_s: nan must be finite and >= 0"),
        ({"t_s": -0.5}, r"TickRecord.t_s: -0.5 must be finite"),
        ({"t_wall_s": math.inf}, r"TickRecord.t_wall_s: inf must be finite"),
        ({"phase": 3}, r"TickRecord.phase: expected a string"),
        ({"late": 0}, r"TickRecord.late: expected a bool"),
        ({"sent": {"thrust": 0.1}}, r"TickRecord.sent: missing keys \['yaw_rate_ned_rad_s'\]"),
        ({"solver": {"status": "ok", "fallback": None, "residual": 0.0, "x": 1}},
         r"unknown keys \['x'\]"),
        ({"detection": {"detected": "yes", "bearing_rad": None, "u_px": None, "v_px": None,
                        "height_px": None, "range_m": None, "confidence": 0.5}},
         r"TickRecord.detection.detected: expected a bool"),
        ({"z": (0.1, "x", None)}, r"TickRecord.z\[1\]: expected a float, got str"),
    ],
)
def test_invalid_fields_raise_with_path(change: dict[str, Any], match: str) -> None:
    rec = synthetic_tick(0, 0.0, np.random.default_rng(3))
    with pytest.raises(RecordError, match=match):
        dataclasses.replace(rec, **change)


def test_from_dict_rejects_missing_unknown_and_bad_strings() -> None:
    d = synthetic_tick(0, 0.0, np.random.default_rng(4)).to_dict()
    with pytest.raises(RecordError, match=r"missing fields \['late'\]"):
        TickRecord.from_dict({k: v for k, v in d.items() if k != "late"})
    with pytest.raises(RecordError, match=r"unknown fields \['extra'\]"):
        TickRecord.from_dict({**d, "extra": 1})
    with pytest.raises(RecordError, match=r"TickRecord.trace_p: string 'nan' is not a float"):
        TickRecord.from_dict({**d, "trace_p": "nan"})
    with pytest.raises(RecordError, match=r"TickRecord.x_hat: expected a JSON array"):
        TickRecord.from_dict({**d, "x_hat": "1,2,3,4"})


def test_numpy_inputs_are_normalised_to_python_floats() -> None:
    base = synthetic_tick(0, 0.0, np.random.default_rng(5))
    numpy_values: dict[str, Any] = {
        "x_hat": np.array([1.0, 2.0, 3.0, 4.0]), "lam": np.arange(10, dtype=np.float32),
        "seq": np.int64(4), "late": np.bool_(True),
    }
    rec = dataclasses.replace(base, **numpy_values)
    assert rec.x_hat == (1.0, 2.0, 3.0, 4.0)
    assert all(type(v) is float for v in rec.x_hat + rec.lam)
    assert type(rec.seq) is int and rec.late is True


def test_records_are_frozen_readonly_and_picklable() -> None:
    rec = synthetic_tick(0, 0.0, np.random.default_rng(6))
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.seq = 2  # type: ignore[misc]
    with pytest.raises(TypeError):
        rec.detection["detected"] = False  # type: ignore[index]
    assert not hasattr(rec, "__dict__")
    assert pickle.loads(pickle.dumps(rec)).identical(rec)


def test_event_validation_and_round_trip() -> None:
    ev = Event(t_s=1.5, kind="failsafe", phase="hold", reason="telemetry_stale",
               detail={"age_s": 0.7, "limits": [0.5, 1.0]})
    assert Event.from_dict(json.loads(json.dumps(ev.to_dict()))).identical(ev)
    with pytest.raises(RecordError, match=r"Event.kind: 'crash' is not one of"):
        Event(t_s=0.0, kind="crash", phase="hold", reason="x", detail=None)
    with pytest.raises(RecordError, match=r"Event.detail.v: non-finite float nan"):
        Event(t_s=0.0, kind="error", phase="hold", reason="x", detail={"v": math.nan})
