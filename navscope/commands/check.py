"""``navscope check RUN.rrd CHECKS.toml [--junit FILE]``: evaluate headless checks on an .rrd."""

from __future__ import annotations

from navscope.checks import check_file


def register(sub) -> None:
    p = sub.add_parser("check", help="evaluate CHECKS.toml against a replayed .rrd")
    p.add_argument("rrd", metavar="RUN.rrd")
    p.add_argument("checks", metavar="CHECKS.toml")
    p.add_argument("--junit", metavar="FILE", help="also write a JUnit XML report")
    p.set_defaults(func=run)


def run(args) -> int:
    return check_file(args.rrd, args.checks, args.junit)
