"""``lqd-hil log info LOG [--json]``: what a flight log holds, at a glance."""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

from .errors import FlightLogError
from .reader import FlightLog

_VERSION_KEYS = ("lqd_hil", "python", "numpy", "scipy", "mcap", "schema_version")
#: The event the runtime writes after negotiating the telemetry rates (its detail is
#: ``lqd_hil.link.ardupilot.RateReport.to_dict()``).
RATES_EVENT = "message_rates"
_HIDDEN_META = (*_VERSION_KEYS, "lqd_schema_version", "started_wall_s")


def log_summary(log: FlightLog) -> dict[str, Any]:
    """The facts ``log info`` prints, as a JSON-compatible dict."""
    ticks = log.ticks
    kinds = Counter(e.kind for e in log.events)
    phases: list[str] = []
    for t in ticks:
        if not phases or phases[-1] != t.phase:
            phases.append(t.phase)
    return {
        "path": log.path,
        "finalised": log.finalised,
        "result": (None if log.result is None
                   else {"code": log.result.code, "reason": log.result.reason}),
        "duration_s": log.duration_s,
        "ticks": len(ticks),
        "late_ticks": sum(1 for t in ticks if t.late),
        "missing_ticks": [list(g) for g in log.missing_seqs],
        "max_compute_ms": max((t.compute_ms for t in ticks), default=None),
        "phases": phases,
        "events": dict(kinds),
        "failsafes": [
            {"t_s": e.t_s, "phase": e.phase, "reason": e.reason}
            for e in log.events if e.kind == "failsafe"
        ],
        "errors": [
            {"t_s": e.t_s, "phase": e.phase, "reason": e.reason}
            for e in log.events if e.kind == "error"
        ],
        "message_rates": next(
            (_plain(e.detail) for e in reversed(log.events)
             if e.reason == RATES_EVENT and isinstance(e.detail, Mapping)), None),
        "frames": log.frame_count,
        "mavlink_packets": len(log.mavlink),
        "versions": {k: log.meta[k] for k in _VERSION_KEYS if k in log.meta},
        "started_utc": _utc(log.meta.get("started_wall_s")),
        "meta": {k: v for k, v in log.meta.items() if k not in _HIDDEN_META},
        "channels": [
            {"topic": c.topic, "schema": c.schema_name, "encoding": c.message_encoding,
             "messages": c.message_count}
            for c in log.channels
        ],
        "damage": [{"offset": d.offset, "length": d.length, "kind": d.kind, "message": d.message}
                   for d in log.damage],
    }


def _plain(v: Any) -> Any:
    """A record's frozen JSON value (mappings, tuples) as plain dicts and lists."""
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return v


def _utc(wall_s: str | None) -> str | None:
    try:
        t = float(wall_s) if wall_s is not None else None
    except ValueError:
        return None
    if t is None:
        return None
    return datetime.datetime.fromtimestamp(t, datetime.UTC).isoformat(timespec="seconds")


def _format(s: dict[str, Any]) -> str:
    res = s["result"]
    if res is None:
        result = "none (the run did not close its log)"
    else:
        result = res["code"] + (": " + res["reason"] if res["reason"] else "")
    lines = [
        f"log       {s['path']}" + ("" if s["finalised"] else "   (not finalised)"),
        f"result    {result}",
        f"started   {s['started_utc'] or 'unknown'}",
        f"duration  {s['duration_s']:.2f} s",
        f"ticks     {s['ticks']}, late {s['late_ticks']}"
        + (f", max compute {s['max_compute_ms']:.2f} ms" if s["max_compute_ms"] is not None
           else ""),
        f"phases    {' -> '.join(s['phases']) or '-'}",
        f"events    {', '.join(f'{k} {v}' for k, v in sorted(s['events'].items())) or 'none'}",
    ]
    if s["missing_ticks"]:
        lines.append("missing   ticks " + ", ".join(
            f"{a}" if a == b else f"{a}-{b}" for a, b in s["missing_ticks"]))
    for f in s["failsafes"]:
        lines.append(f"failsafe  t={f['t_s']:.2f} s  phase {f['phase']}: {f['reason']}")
    for e in s["errors"]:
        lines.append(f"error     t={e['t_s']:.2f} s  phase {e['phase']}: {e['reason']}")
    lines.extend(_format_rates(s["message_rates"]))
    lines.append(f"frames    {s['frames']}   mavlink packets {s['mavlink_packets']}")
    lines.append("versions  " + ", ".join(f"{k} {v}" for k, v in s["versions"].items()))
    if s["meta"]:
        lines.append("meta      " + ", ".join(f"{k}={v}" for k, v in s["meta"].items()))
    lines.append("channels")
    for c in s["channels"]:
        lines.append(f"  {c['topic']:<15} {c['schema']:<26} {c['messages']:>7} messages")
    for d in s["damage"]:
        lines.append(f"DAMAGE    {d['message']}")
    return "\n".join(lines)


def _hz(v: Any) -> str:
    return "-" if not isinstance(v, int | float) else f"{v:.1f}"


def _format_rates(rates: dict[str, Any] | None) -> list[str]:
    """The achieved telemetry rates: asked, granted, measured (Hz), and the autopilot's texts."""
    if not rates:
        return []
    window = rates.get("window_s")
    head = f"rates     {'message':<20} {'asked':>6} {'granted':>8} {'measured':>9}"
    lines = [head + (f"   (Hz; measured over {window:g} s)" if isinstance(window, int | float)
                     else "   (Hz)")]
    for m in rates.get("messages", []):
        flags = []
        if m.get("required"):
            flags.append("required")
        if not m.get("usable", True):
            if m.get("required"):
                flags.append("NOT USABLE")
            else:
                flags.append("not streamed" if not m.get("measured_hz") else "slow")
        texts = m.get("texts") or []
        lines.append(
            f"          {m.get('name', '?'):<20} {_hz(m.get('requested_hz')):>6} "
            f"{_hz(m.get('granted_hz')):>8} {_hz(m.get('measured_hz')):>9}"
            + (f"   {', '.join(flags)}" if flags else "")
            + (f"   {'; '.join(texts)}" if texts else ""))
    return lines


def info_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``lqd-hil log info``; returns the exit code (0 ok, 2 unreadable log)."""
    parser = argparse.ArgumentParser(prog="lqd-hil log info",
                                     description="Summarise an lqd-hil flight log (MCAP).")
    parser.add_argument("log", help="flight log file (.mcap)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = parser.parse_args(argv)
    try:
        log = FlightLog.open(args.log, warn=False)
    except FlightLogError as exc:
        print(f"lqd-hil log info: {exc}", file=sys.stderr)
        return 2
    summary = log_summary(log)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(_format(summary))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(info_main())
