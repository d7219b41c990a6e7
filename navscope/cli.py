"""The ``navscope`` command line: one sub-command per module of ``navscope.commands``.

Each command module exposes ``register(subparsers)`` (adds its parser and sets ``func``) and a
``run(args) -> int``. Bad input raises :class:`navscope.errors.UserError`: printed as one line,
non-zero exit; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from navscope.errors import UserError

COMMANDS = ("record", "replay", "simulate", "acquire", "check", "info", "import", "sweep")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="navscope", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        try:
            module_name = "import_" if name == "import" else name
            module = importlib.import_module(f"navscope.commands.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("navscope.commands."):
                continue  # command not built yet: it does not exist rather than being a stub
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        return int(args.func(args) or 0)
    except UserError as exc:
        if debug:
            raise
        print(f"navscope: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("navscope: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - last line of defence: one line, not a traceback
        if debug:
            raise
        print(f"navscope: error: {type(exc).__name__}: {exc} (run with --debug for details)",
              file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
