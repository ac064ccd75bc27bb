"""`safeacc` command line: one module per sub-command, each with `register(subparsers)` setting
`func(args) -> int`.

Bad input raises a `SafeACCError`; `main` prints its one-line message and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from safeacc.errors import SafeACCError

COMMANDS = ("evaluate", "certify", "stress", "train", "select", "reproduce")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]  # one line, exit 2
        self.exit(2, f"safeacc: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="safeacc", description=(__doc__ or "").splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(f"safeacc.cli.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except SafeACCError as exc:
        print(f"safeacc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("safeacc: interrupted", file=sys.stderr)
        return 130


