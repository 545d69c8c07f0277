"""A Raspberry Pi 4-class computer approximated on this one: one core at 1/``factor`` of its time.

    with confined(PI4_FACTOR) as how:   # this process and whatever it starts meanwhile
        ...

Used by ``runtime_bench.py --small-computer`` and ``e2e_rate.py --small-computer`` around the
runtime only (the emulator, which stands in for the rover and its camera, runs outside).

How the process is confined, the first that works:

1. cgroup v2 (a ``cgroup2`` mount whose ``cgroup.controllers`` offers ``cpu``): a child group
   ``lqd-small-PID`` with ``cpu.max = "QUOTA PERIOD"``.
2. cgroup v1 (a ``cgroup`` mount with the ``cpu`` controller): a child group with
   ``cpu.cfs_period_us`` = PERIOD and ``cpu.cfs_quota_us`` = QUOTA.
3. Neither writable (no root, no delegated group): a duty cycle, a helper process that sends
   SIGSTOP and SIGCONT to this process and its descendants, running them QUOTA of every PERIOD.

QUOTA = CORES x PERIOD / ``factor`` (CORES = 1 unless asked), PERIOD = ``PERIOD_US`` (5 ms: short
against the 50 ms tick, so the throttling reads as a slower core rather than as long pauses; a
quota cannot be below 1 ms). A piece of work that runs into the end of its quota waits for the
next period: up to 4 ms more than a uniformly slower core would take, which shows most in back-to-back
computation (the offline part of ``runtime_bench.py``) and little in a tick that sleeps most
of its 50 ms.

In every case every thread of the process is pinned to the core(s) (``sched_setaffinity``);
processes started meanwhile (the vision worker) inherit the cores and the group. At exit the
process goes back to its group and core.

The factor. Published single-thread scores (Geekbench 5, single core) put a Raspberry Pi 4 Model B
(Cortex-A72 at 1.5 GHz) at about 250-280 and a Zen 3 EPYC server core, which this machine's is
(``cpu family 25``), at about 1100-1400: a ratio of 4-5.5. ``PI4_FACTOR`` = 5 takes the slow end.
This is an approximation: a quota slows the computation evenly but keeps this machine's caches,
memory bandwidth and SIMD units, which a Pi 4 does not have (its 1 MB L2 is all the cache), and
one core stands in for the Pi's four. SCHED_FIFO threads are not bound by a CFS quota (and a
cgroup v1 child group gets no real-time budget), so the confined runs use normal scheduling.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

PI4_FACTOR = 5.0
PERIOD_US = 5_000

_DUTY_CYCLE = r"""
import os, signal, sys, time
root, quota, period = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])

signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # run the finally: everything continued

def tree(skip=frozenset()):
    # root and its descendants, not this helper and not the subtrees of skip
    kids = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            kids.setdefault(ppid, []).append(int(d))
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        if p in skip or p == os.getpid():
            continue
        out.append(p)
        todo.extend(kids.get(p, []))
    return out

def send(pids, sig):
    for p in pids:
        try:
            os.kill(p, sig)
        except ProcessLookupError:
            pass

before = frozenset(tree()) - {root}  # started before the confinement (the emulator): left alone
pids, t_tree = tree(before), time.monotonic()
try:
    while os.getppid() == root:
        if time.monotonic() - t_tree > 0.1:  # new children (the vision worker)
            pids, t_tree = tree(before), time.monotonic()
        time.sleep(quota)
        send(pids, signal.SIGSTOP)
        time.sleep(period - quota)
        send(pids, signal.SIGCONT)
finally:
    send(pids, signal.SIGCONT)
"""


def _pin_threads(cpus: set[int]) -> None:
    """Every thread of this process onto ``cpus`` (``sched_setaffinity(0)`` moves one thread)."""
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(int(tid), cpus)


def _cgroup_dirs() -> Iterator[tuple[str, Path, Path]]:
    """(kind, this process's group, the mount) for each cgroup hierarchy with the cpu controller."""
    own = {}
    for line in Path("/proc/self/cgroup").read_text().splitlines():
        _, ctrls, path = line.split(":", 2)
        own[ctrls] = path
    for line in Path("/proc/mounts").read_text().splitlines():
        _, mnt, fstype, opts, *_ = line.split()
        if fstype == "cgroup2":
            if "cpu" in (Path(mnt) / "cgroup.controllers").read_text().split():
                yield "cgroup2", Path(mnt) / own.get("", "/").lstrip("/"), Path(mnt)
        elif fstype == "cgroup" and "cpu" in opts.split(","):
            key = next((k for k in own if "cpu" in k.split(",")), None)
            if key is not None:
                yield "cgroup1", Path(mnt) / own[key].lstrip("/"), Path(mnt)


def _enter_cgroup(factor: float, cores: int) -> tuple[str, Path, Path] | None:
    """A new cpu group for this process; (description, its dir, the group it came from)."""
    quota = int(cores * PERIOD_US / factor)
    for kind, home, _mnt in _cgroup_dirs():
        group = home / f"lqd-small-{os.getpid()}"
        try:
            group.mkdir(exist_ok=True)
            if kind == "cgroup2":
                (group / "cpu.max").write_text(f"{quota} {PERIOD_US}")
            else:
                (group / "cpu.cfs_period_us").write_text(str(PERIOD_US))
                (group / "cpu.cfs_quota_us").write_text(str(quota))
            (group / "cgroup.procs").write_text(str(os.getpid()))
        except OSError:
            with contextlib.suppress(OSError):
                group.rmdir()
            continue
        return f"{kind} {group}: quota {quota} us per {PERIOD_US} us", group, home
    return None


@contextlib.contextmanager
def confined(factor: float = PI4_FACTOR, cores: int = 1,
             mechanism: str = "auto") -> Iterator[str]:
    """This process (and the processes it starts in the block) on ``cores`` cores (the last ones
    allowed) at 1/``factor`` of their time (module doc); yields how. ``mechanism``: ``auto`` (a
    cgroup, else the duty cycle) or ``duty`` (the duty cycle, which stops the processes
    together: with more than one core it approximates a 1/``factor`` share, not ``cores``)."""
    if not factor >= 1.0:
        raise ValueError(f"factor must be >= 1, got {factor}")
    old_cpus = os.sched_getaffinity(0)
    if not 1 <= cores <= len(old_cpus):
        raise ValueError(f"cores must be 1..{len(old_cpus)}, got {cores}")
    on = set(sorted(old_cpus)[-cores:])
    _pin_threads(on)
    entered = _enter_cgroup(factor, cores) if mechanism == "auto" else None
    helper: subprocess.Popen[bytes] | None = None
    if entered is not None:
        how = entered[0]
    else:
        quota_s = PERIOD_US / factor * 1e-6
        helper = subprocess.Popen([sys.executable, "-c", _DUTY_CYCLE, str(os.getpid()),
                                   repr(quota_s), repr(PERIOD_US * 1e-6)])
        # The helper must not throttle itself: it runs unpinned, outside the tree it stops.
        os.sched_setaffinity(helper.pid, old_cpus)
        how = f"duty cycle (SIGSTOP/SIGCONT): {quota_s * 1e6:.0f} us per {PERIOD_US} us"
    try:
        yield f"{cores} core(s) (cpu {','.join(map(str, sorted(on)))}), {how}"
    finally:
        if helper is not None:
            helper.send_signal(signal.SIGTERM)
            helper.wait(timeout=10)
            os.kill(os.getpid(), signal.SIGCONT)
        if entered is not None:
            _, group, home = entered
            deadline = time.monotonic() + 5.0
            while True:
                # This process and what it started in the group and left running (the
                # multiprocessing resource tracker stays for the process's lifetime) go back.
                for pid in (group / "cgroup.procs").read_text().split():
                    with contextlib.suppress(OSError):  # ended meanwhile
                        (home / "cgroup.procs").write_text(pid)
                try:
                    group.rmdir()
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        break
                    time.sleep(0.05)
        _pin_threads(old_cpus)
