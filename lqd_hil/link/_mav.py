"""Import pymavlink's mavutil with MAVLink 2 selected (``MAVLINK20=1`` before the import).

Every module of the link imports ``mavutil`` and the dialect module ``mavlink`` from here, never
directly, so MAVLink 2 is guaranteed even when something imported pymavlink earlier.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # after the environment setting

if str(mavutil.mavlink.WIRE_PROTOCOL_VERSION) != "2.0":  # imported earlier without MAVLINK20
    mavutil.set_dialect(mavutil.current_dialect)

mavlink = mavutil.mavlink

__all__ = ["mavlink", "mavutil"]
