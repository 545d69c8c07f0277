"""The emulator's servers against a hostile or unlucky peer: out of file descriptors, bursts of
connections, UDP floods (sitl.netguard, sitl.mavlink_server, sitl.http)."""

from __future__ import annotations

import errno
import os
import select
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from waiting import wait_for

from sitl.firmware import stop_process
from sitl.http import CameraServer
from sitl.mavlink_server import MavlinkServer
from sitl.mjpeg_client import http_get

REPO = Path(__file__).resolve().parents[2]
HEARTBEAT_INTERVALS = {mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0}


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _heartbeat_bytes(sysid: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=190)
    return mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                0).pack(mav)


@pytest.fixture
def udp_server() -> Iterator[MavlinkServer]:
    server = MavlinkServer(1, "127.0.0.1", None, 0, False, None, HEARTBEAT_INTERVALS,
                           udp_peer_timeout_s=0.5, max_udp_peers=4)
    try:
        yield server
    finally:
        server.close()


def _udp_sockets(n: int) -> list[socket.socket]:
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    return socks


def test_udp_datagrams_without_a_message_make_no_peers(udp_server: MavlinkServer) -> None:
    """The one-byte flood from many source ports: no links, so no telemetry to any of them."""
    port = udp_server.endpoints.udp_port
    socks = _udp_sockets(300)
    try:
        for i, s in enumerate(socks):
            s.sendto(b"\xfd" if i % 2 else b"x", ("127.0.0.1", port))
            if i % 50 == 49:  # in batches: the socket's receive buffer holds a few hundred

                def _read(n: int = i + 1) -> bool:
                    udp_server.poll(0.01)
                    return udp_server.udp_rejected >= n

                wait_for(_read, 5.0, "the datagrams read")
        assert udp_server.udp_rejected == 300
        assert udp_server.links == []
    finally:
        for s in socks:
            s.close()


def test_udp_peers_are_bounded_and_expire_when_idle(udp_server: MavlinkServer) -> None:
    port = udp_server.endpoints.udp_port
    socks = _udp_sockets(7)
    try:
        for i, s in enumerate(socks[:6]):
            s.sendto(_heartbeat_bytes(200 + i), ("127.0.0.1", port))

        def _read(n_links: int, refused: int) -> bool:
            udp_server.poll(0.01)
            return len(udp_server.links) == n_links and udp_server.udp_refused == refused

        wait_for(lambda: _read(4, 2), 5.0, "four peers, two refused")
        # the first peer keeps talking; the other three fall silent and expire
        t_end = time.monotonic() + 1.2
        while time.monotonic() < t_end:
            socks[0].sendto(_heartbeat_bytes(200), ("127.0.0.1", port))
            udp_server.poll(0.1)
        assert [lk.name for lk in udp_server.links] == [f"udp:127.0.0.1:{socks[0].getsockname()[1]}"]
        socks[6].sendto(_heartbeat_bytes(206), ("127.0.0.1", port))  # room again
        wait_for(lambda: _read(2, 2), 5.0, "a new peer accepted")
    finally:
        for s in socks:
            s.close()


def _burst_connect(port: int, n: int, within_s: float) -> int:
    """Open ``n`` connections at once; how many complete within ``within_s``."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setblocking(False)
            assert s.connect_ex(("127.0.0.1", port)) in (0, errno.EINPROGRESS)
            socks.append(s)
        pending = set(socks)
        done = 0
        deadline = time.monotonic() + within_s
        while pending and time.monotonic() < deadline:
            _, writable, _ = select.select([], list(pending), [], deadline - time.monotonic())
            for s in writable:
                pending.discard(s)
                done += s.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) == 0
        return done
    finally:
        for s in socks:
            s.close()


@pytest.mark.parametrize("kind", ["mavlink", "http"])
def test_a_burst_of_connections_is_queued_not_delayed(kind: str) -> None:
    """100 connections at once all complete at once: none waits for a SYN retry (1 s) because
    the listen backlog was full. The MAVLink server is not even polled meanwhile."""
    if kind == "mavlink":
        mav = MavlinkServer(1, "127.0.0.1", 0, None, False, None, HEARTBEAT_INTERVALS)
        port, close = mav.endpoints.tcp_port or 0, mav.close
    else:
        cam = CameraServer("127.0.0.1", 0, lambda: b"", lambda: {}, lambda on: None)
        cam.start()
        port, close = cam.port, cam.stop
    try:
        assert _burst_connect(port, 100, 0.5) == 100
    finally:
        close()


@pytest.mark.parametrize("kind", ["mavlink", "http"])
def test_out_of_file_descriptors_backs_off_and_recovers(kind: str, tmp_path: Path) -> None:
    """With its file descriptors used up, ``accept`` fails while the connection stays queued.
    The server must neither spin nor flood its log, and must accept again once descriptors are
    free."""
    err = tmp_path / "stderr.txt"
    with open(err, "wb") as errf:
        proc = subprocess.Popen([sys.executable, str(REPO / "tests" / "netguard_child.py"), kind,
                                 "4"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=errf, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))
    conns: list[socket.socket] = []
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 30.0)
        assert ready, "the child did not start"
        port = int(proc.stdout.readline().split()[1])
        for _ in range(12):  # 4 are accepted, the rest stay queued
            conns.append(socket.create_connection(("127.0.0.1", port), timeout=2.0))
        wait_for(lambda: "accept failed" in err.read_text(), 10.0, "the accept failure logged")
        cpu0, t0 = _cpu_s(proc.pid), time.monotonic()
        time.sleep(2.0)  # the measurement window
        cpu = (_cpu_s(proc.pid) - cpu0) / (time.monotonic() - t0)
        text = err.read_text()
        assert cpu < 0.2, f"the server spins: {cpu:.0%} of a core"
        assert text.count("accept failed") <= 2, text[-2000:]
        for c in conns:
            c.close()
        conns.clear()
        wait_for(lambda: "accepting connections again" in err.read_text(), 10.0,
                 "accepting again")
        if kind == "http":
            assert http_get(f"http://127.0.0.1:{port}/truth")[0] == 200
        else:
            conns.append(socket.create_connection(("127.0.0.1", port), timeout=2.0))
            wait_for(lambda: err.read_text().count("connected tcp:") >= 5, 10.0,
                     "a new connection accepted")
    finally:
        for c in conns:
            c.close()
        if proc.stdin is not None:
            proc.stdin.close()
        stop_process(proc, 10.0)
        if proc.stdout is not None:
            proc.stdout.close()
