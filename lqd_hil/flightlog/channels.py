"""Topics, schemas and metadata names of an lqd-hil flight log (MCAP), shared by writer and reader.

Every channel carries JSON messages described by a JSON schema (MCAP schema encoding
``jsonschema``, message encoding ``json``) so that generic viewers (Foxglove) can show them.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from typing import Any

from .record import SCHEMA_VERSION, Event, TickRecord, event_json_schema, tick_json_schema

TOPIC_TICK = "/lqd/tick"
TOPIC_CONFIG = "/lqd/config"
TOPIC_EVENTS = "/lqd/events"
TOPIC_IMAGE = "/camera/image"
TOPIC_MAVLINK = "/mavlink/raw"

META_NAME = "lqd_hil.meta"
"""MCAP metadata record written at start: software versions, schema version, caller's meta."""
RESULT_NAME = "lqd_hil.result"
"""MCAP metadata record written at close: result code, reason and writer counters."""

CHANNEL_VERSION_KEY = "lqd_schema_version"
"""Key of the schema version in every channel's metadata and in the meta record."""

MCAP_PROFILE = ""  # no ROS profile: plain JSON channels
LIBRARY_PREFIX = "lqd-hil"

DIRECTIONS = ("rx", "tx")

FOXGLOVE_COMPRESSED_IMAGE_SCHEMA: dict[str, Any] = {
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "$comment": "Foxglove's CompressedImage schema (JSON encoding: bytes as base64)",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of image",
        },
        "frame_id": {
            "type": "string",
            "description": "Frame of reference for the image. The origin of the frame is the "
            "optical center of the camera. +x points to the right in the image, +y points down, "
            "and +z points into the plane of the image.",
        },
        "data": {
            "type": "string",
            "contentEncoding": "base64",
            "description": "Compressed image data",
        },
        "format": {"type": "string", "description": "Image format"},
    },
}

MAVLINK_RAW_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": f"urn:lqd-hil:flightlog:lqd_hil.MavlinkRaw:v{SCHEMA_VERSION}",
    "title": "lqd_hil.MavlinkRaw",
    "description": "One raw MAVLink packet as it crossed the link",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "minimum": 0, "description": "run clock, s"},
        "t_wall_s": {"type": "number", "minimum": 0, "description": "Unix time, s"},
        "direction": {"enum": list(DIRECTIONS), "description": "rx: from autopilot; tx: to it"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "packet bytes"},
    },
    "required": ["t_s", "t_wall_s", "direction", "data"],
    "additionalProperties": False,
}

CONFIG_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": f"urn:lqd-hil:flightlog:lqd_hil.Config:v{SCHEMA_VERSION}",
    "title": "lqd_hil.Config",
    "description": "The run's configuration as loaded (SI units, radians), written once",
    "type": "object",
}

IMAGE_FRAME_ID = "camera"
"""Foxglove coordinate-frame name of the camera images. The integer frame id of the vision
pipeline is the MCAP message ``sequence`` of each image message."""


@dataclass(frozen=True, slots=True)
class ChannelDef:
    """One channel of the log: topic, schema name and JSON schema."""

    topic: str
    schema_name: str
    schema: dict[str, Any]

    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema, sort_keys=True).encode()


def channel_defs() -> tuple[ChannelDef, ...]:
    """All channels in registration order (the writer registers them in exactly this order)."""
    tick = tick_json_schema()
    event = event_json_schema()
    return (
        ChannelDef(TOPIC_CONFIG, "lqd_hil.Config", CONFIG_SCHEMA),
        ChannelDef(TOPIC_TICK, tick["title"], tick),
        ChannelDef(TOPIC_EVENTS, event["title"], event),
        ChannelDef(TOPIC_IMAGE, "foxglove.CompressedImage", FOXGLOVE_COMPRESSED_IMAGE_SCHEMA),
        ChannelDef(TOPIC_MAVLINK, "lqd_hil.MavlinkRaw", MAVLINK_RAW_SCHEMA),
    )


def record_message(record: TickRecord | Event) -> bytes:
    """The JSON message of a tick or event record as its channel carries it (log and live view)."""
    return json.dumps(record.to_dict(), separators=(",", ":"), allow_nan=False).encode()


def image_message(t_ns: int, jpeg: bytes) -> bytes:
    """The ``foxglove.CompressedImage`` JSON message of one JPEG frame stamped ``t_ns``.

    Assembled directly: base64 needs no escaping, and ``json.dumps`` would copy and scan the
    ~150 kB string once more."""
    head = json.dumps(
        {"timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
         "frame_id": IMAGE_FRAME_ID, "format": "jpeg"},
        separators=(",", ":"),
    ).encode()
    return b"".join((head[:-1], b',"data":"', base64.b64encode(jpeg), b'"}'))


def seconds_to_ns(t_s: float) -> int:
    """Run-clock seconds -> MCAP log_time nanoseconds (non-negative)."""
    return max(0, round(t_s * 1e9))


def tlog_path_for(mcap_path: str) -> str:
    """The ``.tlog`` written beside ``run.mcap`` is ``run.tlog``."""
    base = mcap_path[: -len(".mcap")] if mcap_path.endswith(".mcap") else mcap_path
    return base + ".tlog"
