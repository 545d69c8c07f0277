"""A minimal Foxglove WebSocket protocol client, as the Foxglove app connects to the live view.

Used by the live view's tests and, as a process of its own (``python tests/live_client.py URL``:
subscribe to every channel, count the messages until standard input closes, print the counts as
JSON), by ``benchmarks/runtime_bench.py --live``. It speaks the
SDK's subprotocol ``foxglove.sdk.v1``: the server sends ``serverInfo`` and ``advertise`` (JSON
text); the client sends ``subscribe``; each message then arrives as a binary frame: opcode 0x01,
subscription id (uint32 LE), log time (uint64 LE, ns), payload.
"""

from __future__ import annotations

import contextlib
import json
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
_HEAD = struct.Struct("<BIQ")


@dataclass(frozen=True, slots=True)
class Received:
    topic: str
    log_time_ns: int
    payload: bytes

    def json(self) -> Any:
        return json.loads(self.payload)


class LiveClient:
    """Connects to ``url``, reads the server's info and channel advertisement (within
    ``timeout_s``); :meth:`subscribe` then :meth:`receive` or :meth:`collect`."""

    def __init__(self, url: str, timeout_s: float = 5.0) -> None:
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(url, subprotocols=[SUBPROTOCOL],
                                                    open_timeout=timeout_s, proxy=None,
                                                    max_size=None))
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self._topic_of: dict[int, str] = {}
        deadline = time.monotonic() + timeout_s
        while not (self.server_info and self.channels):
            msg = self.ws.recv(timeout=max(deadline - time.monotonic(), 0.0))
            if isinstance(msg, str):
                self._control(json.loads(msg))
        self.received: dict[str, list[Received]] = defaultdict(list)
        self._thread: threading.Thread | None = None

    def _control(self, op: dict[str, Any]) -> None:
        if op.get("op") == "serverInfo":
            self.server_info = op
        elif op.get("op") == "advertise":
            for ch in op["channels"]:
                self.channels[ch["topic"]] = ch

    def subscribe(self, topics: list[str] | None = None) -> None:
        """Subscribe to ``topics`` (default: every advertised channel)."""
        subs = []
        for topic in topics if topics is not None else list(self.channels):
            sub_id = len(self._topic_of) + 1
            self._topic_of[sub_id] = topic
            subs.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def receive(self, timeout_s: float) -> Received | None:
        """The next message on a subscribed channel, or None after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                msg = self.ws.recv(timeout=max(deadline - time.monotonic(), 0.0))
            except TimeoutError:
                return None
            if isinstance(msg, str):
                self._control(json.loads(msg))
                continue
            opcode, sub_id, t_ns = _HEAD.unpack_from(msg)
            if opcode == MESSAGE_DATA:
                return Received(self._topic_of[sub_id], t_ns, bytes(msg[_HEAD.size:]))

    def collect(self) -> LiveClient:
        """Receive in a background thread into :attr:`received` until :meth:`close`."""
        def run() -> None:
            try:
                while True:
                    r = self.receive(1.0)
                    if r is not None:
                        self.received[r.topic].append(r)
            except ConnectionClosed:
                return

        self._thread = threading.Thread(target=run, name="live-client", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stack.close()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def __enter__(self) -> LiveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextlib.contextmanager
def client_process(url: str, subscribed: Callable[[], bool],
                   timeout_s: float = 20.0) -> Iterator[dict[str, int]]:
    """This module's :func:`main` in a process of its own (as the Foxglove app on another
    machine) watching ``url``; enters once ``subscribed()`` says its subscriptions arrived and
    fills the yielded dict with its message counts per topic at exit."""
    counts: dict[str, int] = {}
    proc = subprocess.Popen([sys.executable, __file__, url], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout_s
        while not subscribed():
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"the live client did not subscribe within {timeout_s} s")
            time.sleep(0.05)
        yield counts
        time.sleep(0.5)  # the last messages reach the client
        out, _ = proc.communicate("", timeout=timeout_s)  # stdin closed: it prints its counts
        counts.update(json.loads(out))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def main(argv: list[str]) -> int:
    with LiveClient(argv[0]) as client:
        client.subscribe()
        client.collect()
        sys.stdin.read()  # until the parent closes it
    print(json.dumps({topic: len(got) for topic, got in client.received.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
