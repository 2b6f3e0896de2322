"""The ``clutter-shape`` command: one subcommand per job (spec section 3).

Every subcommand turns bad input into one line on stderr and exit status 2; an
interrupted long job says how to resume it and exits with 130.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from clutter_shape import __version__
from clutter_shape.cli import (
    demo_cmd,
    estimate_cmd,
    evaluate_cmd,
    library_cmd,
    predict_cmd,
    preview_cmd,
    segment_cmd,
    simulate_cmd,
    templates_cmd,
    train_cmd,
)
from clutter_shape.errors import ClutterShapeError

COMMANDS = (
    simulate_cmd,
    segment_cmd,
    estimate_cmd,
    predict_cmd,
    evaluate_cmd,
    train_cmd,
    templates_cmd,
    preview_cmd,
    library_cmd,
    demo_cmd,
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like every other input error
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="clutter-shape",
        description="Simulate cluttered RGB-D scenes, segment them and score the results. "
        "Run clutter-shape COMMAND --help for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"clutter-shape {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except ClutterShapeError as exc:
        print(f"clutter-shape {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # unwritable output, full disk, a file where a folder should be, ...
        where = f": {exc.filename}" if exc.filename else ""
        print(f"clutter-shape {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"clutter-shape {args.command}: interrupted; run the same command again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
