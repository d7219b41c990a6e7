"""``navscope info FILE.mcap``: topics, types, counts, rates, start/end, gaps, damage."""

from __future__ import annotations

import datetime as dt

import numpy as np

from navscope.source import open_recording


def register(sub) -> None:
    p = sub.add_parser("info", help="summarise an MCAP recording (topics, rates, gaps, damage)")
    p.add_argument("input", metavar="IN.mcap")
    p.set_defaults(func=run)


def _utc(ns: int) -> str:
    return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def describe(path) -> tuple[list[str], int]:
    """Lines of the summary and the number of messages read."""
    rec = open_recording(path)
    stats = rec.stats()
    lines = [f"{path}: {rec.size} bytes, {'finalised' if rec.finished else 'NOT finalised'}"]
    total = 0
    all_stamps = [s["stamps_ns"] for s in stats.values() if s["count"]]
    if all_stamps:
        t0 = min(int(s[0]) for s in all_stamps)
        t1 = max(int(s[-1]) for s in all_stamps)
        lines.append(f"start {_utc(t0)} UTC, end {_utc(t1)} UTC, duration {(t1 - t0) / 1e9:.1f} s")
    lines.append(f"{'topic':<24} {'type':<34} {'count':>8} {'rate Hz':>9}  gaps > 3x period")
    for topic in sorted(stats):
        s = stats[topic]
        stamps = s["stamps_ns"]
        total += s["count"]
        rate, gaps = "", ""
        if len(stamps) > 2:
            dt_s = np.diff(stamps) / 1e9
            period = float(np.median(dt_s))
            if period > 0:
                rate = f"{1.0 / period:9.2f}"
                big = np.flatnonzero(dt_s > 3 * period)
                if len(big):
                    worst = big[np.argmax(dt_s[big])]
                    gaps = (f"{len(big)} (longest {dt_s[worst]:.2f} s at "
                            f"{(stamps[worst] - stamps[0]) / 1e9:.1f} s)")
        lines.append(f"{topic:<24} {s['schema']:<34} {s['count']:>8} {rate:>9}  {gaps}")
    if rec.damage:
        lines.append(f"damaged regions skipped: {len(rec.damage)}")
        lines += [f"  {d}" for d in rec.damage]
    lines.append(f"{total} messages read")
    return lines, total


def run(args) -> int:
    lines, total = describe(args.input)
    print("\n".join(lines))
    return 0 if total > 0 else 1
