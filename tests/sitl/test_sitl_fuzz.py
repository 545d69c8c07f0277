"""Bad input: >= 10 000 random, truncated, corrupted, hostile frames; the vehicle keeps serving."""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

ML = mavutil.mavlink
pytestmark = pytest.mark.sitl

N_FRAMES = 12_000
BAD_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4e38)


def hostile_frames(rng: np.random.Generator, n: int) -> list[bytes]:
    enc = ML.MAVLink(None, srcSystem=255, srcComponent=190)
    frames: list[bytes] = []

    def pick() -> float:
        return float(BAD_FLOATS[rng.integers(len(BAD_FLOATS))])

    while len(frames) < n:
        kind = int(rng.integers(7))
        enc.srcSystem = int(rng.integers(1, 256))
        if kind == 0:
            frames.append(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8)
                          .tobytes())
            continue
        if kind == 1:
            m = enc.set_attitude_target_encode(0, 1, 1, int(rng.integers(0, 256)),
                                               [pick(), pick(), 0, 0], 0, 0, pick(), pick())
        elif kind == 2:
            m = enc.set_position_target_local_ned_encode(
                0, 1, 1, int(rng.integers(0, 22)), int(rng.integers(0, 4096)),
                pick(), pick(), 0, pick(), pick(), 0, 0, 0, 0, pick(), pick())
        elif kind == 3:  # commands for another system id: ignored, no ACK
            m = enc.command_long_encode(int(rng.integers(2, 255)), 1, ML.MAV_CMD_DO_SET_MODE, 0,
                                        1, 4, 0, 0, 0, 0, 0)
        elif kind == 4:
            m = enc.command_long_encode(1, 1, int(rng.integers(0, 65536)), 0, pick(), pick(),
                                        pick(), pick(), pick(), pick(), pick())
        elif kind == 5:
            m = enc.param_set_encode(1, 1, b"WP_SPEED", pick(), 9)
        else:
            m = enc.set_mode_encode(1, int(rng.integers(0, 256)), int(rng.integers(0, 2**32)))
        buf = bytearray(m.pack(enc))
        how = int(rng.integers(3))
        if how == 1:  # truncated
            buf = buf[: int(rng.integers(1, len(buf)))]
        elif how == 2:  # corrupted
            for _ in range(int(rng.integers(1, 4))):
                buf[int(rng.integers(len(buf)))] = int(rng.integers(256))
        frames.append(bytes(buf))
    return frames


def test_fuzz_never_stops_the_heartbeat(sitl_factory, client_factory) -> None:
    s = sitl_factory("--prearm-delay", "0", "--ekf-delay", "0")
    c = client_factory(s.tcp)
    c.wait_heartbeat()
    assert c.arm() == 0 and c.set_mode(15) == 0
    frames = hostile_frames(np.random.default_rng(1234), N_FRAMES)
    assert len(frames) >= 10_000

    sock = socket.create_connection(("127.0.0.1", s.info["tcp_port"]), timeout=5)
    stop = threading.Event()

    def drain() -> None:  # keep reading so the emulator never drops us as a slow reader
        sock.settimeout(0.1)
        while not stop.is_set():
            try:
                if not sock.recv(65536):
                    return
            except TimeoutError:
                continue
            except OSError:
                return

    t = threading.Thread(target=drain, daemon=True)
    t.start()
    beats: list[float] = []
    try:
        for i in range(0, len(frames), 200):
            sock.sendall(b"".join(frames[i:i + 200]))
            for m in c.drain(0.01):
                if m.get_type() == "HEARTBEAT":
                    beats.append(time.monotonic())
        end = time.monotonic() + 2.5
        while time.monotonic() < end:
            m = c.recv(0.05)
            if m is not None and m.get_type() == "HEARTBEAT":
                beats.append(time.monotonic())
    finally:
        stop.set()
        t.join(2)
        sock.close()
    assert len(beats) >= 2
    gaps = np.diff(beats)
    assert gaps.max() < 2.5, f"heartbeat gap {gaps.max():.2f} s"
    # still serving commands, state still finite
    assert c.set_mode(4) == ML.MAV_RESULT_ACCEPTED
    c.m.mav.param_request_read_send(1, 1, b"WP_SPEED", -1)
    pv = c.wait_msg("PARAM_VALUE", 3.0, lambda p: p.param_id == "WP_SPEED")
    assert math.isfinite(pv.param_value) and 0 <= pv.param_value <= 100
    rec = s.record()
    assert all(math.isfinite(p["north_m"]) and math.isfinite(p["yaw_ned_rad"])
               and abs(p["speed_m_s"]) < 20 for p in rec["track"])
    assert rec["stats"]["foreign_target"] > 0
